"""CPU per internal step with and without solver.reuse_newton_matrix (the Newton matrix's LU kept across
steps), both settings alternating in one process on the compiled path (ratios: the machine is shared),
with the work counters per step and how far the two runs' outputs are apart. Printed, not asserted.

Usage: python bench/reuse_matrix.py [--time 20] [--chunk 2] [--cases towed,mooring,...] [--numpy]
"""
import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

SCENARIOS = os.path.join(ROOT, "scenarios")
# name: (scenario file, overrides): the short steps of docs/performance.md ("The Newton matrix kept across steps"), and 1 s steps
CASES = {
    "towed": ("paper_release_1p543.toml", {"cable.length": 120.0, "cable.elements": 24, "solver.dt": 0.05}),
    "mooring": ("mooring_oscillating_fairlead.toml", {"cable.elements": 20, "solver.dt": 0.02}),
    "flume": ("paper_flume.toml", {"cable.elements": 10, "solver.dt": 0.005}),
    "catenary": ("mooring_catenary_seabed.toml", {"cable.elements": 40, "solver.dt": 0.05}),
    "towed_1s": ("paper_release_1p543.toml", {"cable.length": 120.0, "cable.elements": 24, "solver.dt": 1.0}),
    "mooring_1s": ("mooring_oscillating_fairlead.toml", {"cable.elements": 20, "solver.dt": 1.0}),
}


def compare(name, duration, chunk, compiled):
    """Run case `name` for `duration` s with reuse off and on, alternating `chunk` s of each."""
    import cable_core
    path, overrides = CASES[name]
    sims, cpu, work0, gap = {}, {False: 0.0, True: 0.0}, {}, {"tension_max": 0.0, "q": 0.0}
    for reuse in (False, True):
        sc = cable_core.load_scenario(os.path.join(SCENARIOS, path),
                                      overrides={**overrides, "solver.reuse_newton_matrix": reuse})
        sims[reuse] = cable_core.Simulation(sc, compiled=compiled)
        sims[reuse].step(sc.solver.dt)            # compiled (or loaded from the cache) before timing
        work0[reuse] = sims[reuse].work
    for _ in range(max(1, round(duration / chunk))):
        for reuse in (False, True):
            start = time.process_time()
            sims[reuse].step(chunk)
            cpu[reuse] += time.process_time() - start
        a, b = sims[False], sims[True]
        gap["tension_max"] = max(gap["tension_max"], abs(a.outputs()["tension_max"] - b.outputs()["tension_max"]))
        if a.state.q.shape == b.state.q.shape:
            gap["q"] = max(gap["q"], float(np.abs(a.state.q - b.state.q).max()))
    rows = {}
    for reuse in (False, True):
        w = {k: v - work0[reuse][k] for k, v in sims[reuse].work.items()}
        steps = max(w["steps"], 1)
        rows[reuse] = 1e6 * cpu[reuse] / steps
        print(f"  {name:11s} reuse {'on ' if reuse else 'off'} {rows[reuse]:7.1f} us CPU/step; per step "
              f"{w['newton_iterations'] / steps:.2f} iterations, {w['lu_factorizations'] / steps:.2f} LU, "
              f"{w['jacobian_evaluations'] / steps:.2f} Jacobians, {w['function_evaluations'] / steps:.2f} force "
              f"evaluations; {w['steps']} steps, {w['rejected_steps']} rejected")
    print(f"  {name:11s} on/off CPU {rows[True] / rows[False]:.2f}; largest gap over the chunk ends: tension_max "
          f"{gap['tension_max']:.3g} N, positions {gap['q']:.3g} m")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time", type=float, default=20.0, help="simulated seconds per case and setting")
    ap.add_argument("--chunk", type=float, default=2.0, help="seconds run by one setting before the other")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated: " + ", ".join(CASES))
    ap.add_argument("--numpy", action="store_true", help="the numpy path instead of the compiled step")
    args = ap.parse_args(argv)
    print(f"reuse_newton_matrix off / on, {'numpy' if args.numpy else 'compiled'} path, {args.time:g} s each in "
          f"{args.chunk:g} s chunks; load average {os.getloadavg()[0]:.2f}")
    for name in args.cases.split(","):
        compare(name, args.time, args.chunk, not args.numpy)
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
