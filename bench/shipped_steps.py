"""The shipped scenario's whole run at other step settings against 5 ms steps: CPU, and the largest gaps of
the top tension (relative to its peak; also outside the payout window) and of the body depth, sampled every
0.5 s (docs/performance.md, "The shipped scenario with error-controlled steps").

    python bench/shipped_steps.py [scenarios/paper_release_1p543.toml] [--reference-dt 0.005]
"""
import argparse
import os
import time

import numpy as np

import cable_core

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = 0.5            # s between samples (the scenarios' output interval)
PAYOUT = (355.0, 440.0)  # s, the paper cases' payout window with its settling
SETTINGS = ({"solver.dt": 0.05}, {"solver.dt": 0.25}, {"solver.dt": 0.5},
            {"solver.dt": 0.5, "solver.tolerance": 1e-4}, {"solver.dt": 0.5, "solver.tolerance": 3e-5})


def run(path: str, overrides: dict) -> tuple[np.ndarray, float, dict]:
    """(samples (k, 2): top tension N, body depth m), CPU s and work counters of the whole run."""
    sc = cable_core.load_scenario(path, overrides=overrides)
    cable_core.Simulation(sc).step(SAMPLE)             # the kernels compiled or loaded before timing
    sim = cable_core.Simulation(sc)
    cpu = time.process_time()
    samples = []
    for _ in range(int(round(sc.solver.duration / SAMPLE))):
        sim.step(SAMPLE)
        out = sim.outputs()
        samples.append((out["tension_top"], out["body_depth"]))
    return np.array(samples), time.process_time() - cpu, sim.work


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"))
    ap.add_argument("--reference-dt", type=float, default=0.005)
    args = ap.parse_args()
    print(f"{os.path.relpath(args.scenario, ROOT)}; load average {os.getloadavg()[0]:.2f}")
    reference, cpu, _ = run(args.scenario, {"solver.dt": args.reference_dt})
    print(f"  reference dt {args.reference_dt:g} s: {cpu:.2f} s CPU")
    t = SAMPLE * np.arange(1, len(reference) + 1)
    outside = (t < PAYOUT[0]) | (t > PAYOUT[1])
    peak = reference[:, 0].max()
    for overrides in SETTINGS:
        samples, cpu, work = run(args.scenario, overrides)
        gap = np.abs(samples - reference)
        print(f"  {overrides}: {cpu:.2f} s CPU ({t[-1] / cpu:.0f}x real time); top tension gap {gap[:, 0].max() / peak:.2e} "
              f"of its peak ({gap[outside, 0].max() / peak:.2e} outside the payout, at "
              f"{t[outside][np.argmax(gap[outside, 0])]:g} s); body depth gap {gap[:, 1].max():.2e} m; "
              f"{work['steps']} steps, {work['rejected_steps']} rejected, {work['newton_iterations']} Newton")


if __name__ == "__main__":
    main()
