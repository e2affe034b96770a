"""Profile the core with pyinstrument on a benchmark case (default: towed 120 m at 1.543 m/s), printed
(not asserted), with the run's work counters (Simulation.work); or, with --step-cost, time one implicit
step on the compiled path (fresh Newton, and with the Newton matrix kept across steps:
solver.reuse_newton_matrix) against the numpy path in the same process (ratios: the machine is shared),
and split the compiled step's time into the compiled call, the integrator's Python and the bookkeeping.

Usage: python bench/profile_core.py [--case towed|mooring] [--integrator implicit|rk4] [--elements 20]
                                    [--dt 0.05] [--time 20] [--numpy] [--html results/bench/profile.html]
       python bench/profile_core.py --step-cost [--scenario scenarios/paper_release_1p543.toml]
                                    [--length 120] [--elements 24] [--time 20]
"""
import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
sys.path.insert(0, ROOT)

import cases  # noqa: E402
from engines import work_line  # noqa: E402
from timing import replaced, timed_step, warm_simulation  # noqa: E402


def step_cost(args):
    """Time the first `args.time` s of the scenario (the transient from its start) on both paths."""
    import cable_core
    overrides = {"cable.elements": args.elements, "solver.duration": args.time}
    if args.length:
        overrides["cable.length"] = args.length
    sc = cable_core.load_scenario(args.scenario, overrides=overrides)
    print(f"{sc.name} ({os.path.relpath(args.scenario, ROOT)}), {args.elements + 1} nodes, dt "
          f"{sc.solver.dt:g} s, {args.time:g} s from the start; load average {os.getloadavg()[0]:.2f}")
    rows = {}
    kept = sc.with_overrides({"solver.reuse_newton_matrix": True})
    for compiled, reuse in ((True, False), (True, True), (False, False)):
        sim = warm_simulation(cable_core, kept if reuse else sc, compiled)
        timed = timed_step(sim, args.time)
        wall, cpu, work, steps = timed["wall"], timed["cpu"], timed["work"], timed["steps"]
        rows[compiled, reuse] = cpu / steps
        path = ("compiled, kept matrix" if reuse else "compiled step (numba)") if compiled else "numpy reference"
        print(f"  {path:22s} {1e6 * wall / steps:7.0f} us wall, {1e6 * cpu / steps:7.0f} us CPU per step, "
              f"{args.time / cpu:6.0f}x real time (CPU); {work_line(work)}; status {sim.status}; "
              f"tension_top {sim.outputs()['tension_top']:.6f} N")
    print(f"  numpy / compiled CPU per step: {rows[False, False] / rows[True, False]:.1f}; kept matrix "
          f"(solver.reuse_newton_matrix) / fresh: {rows[True, True] / rows[True, False]:.2f}")
    split_compiled_step(sc, args.time)


def split_compiled_step(sc, duration: float) -> None:
    """Print where a compiled step's wall time goes, in a run of its own (the timers add ~1 us a step):
    the compiled call kernels._alpha_step (argument typing included), the integrator's Python around
    it (GeneralizedAlpha.step) and the Simulation's per-step bookkeeping (the rest of Simulation.step)."""
    import cable_core
    from cable_core import integrators, kernels
    spent = {"kernel": 0.0, "integrator": 0.0}

    def timed(name, function):
        def wrapper(*a, **k):
            start = time.perf_counter()
            try:
                return function(*a, **k)
            finally:
                spent[name] += time.perf_counter() - start
        return wrapper
    sim = warm_simulation(cable_core, sc, compiled=True)
    with replaced(kernels, "_alpha_step", lambda kernel: timed("kernel", kernel)), \
            replaced(integrators.GeneralizedAlpha, "step", lambda step: timed("integrator", step)):
        run = timed_step(sim, duration)
    wall, steps = run["wall"], run["steps"]
    us = {name: 1e6 * value / steps for name, value in spent.items()}
    print(f"  compiled step split (wall, timed run): {1e6 * wall / steps:.0f} us = compiled call {us['kernel']:.0f} "
          f"+ integrator's Python {us['integrator'] - us['kernel']:.0f} + Simulation's bookkeeping "
          f"{1e6 * wall / steps - us['integrator']:.0f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="towed", choices=("towed", "mooring"))
    ap.add_argument("--integrator", default="implicit", choices=("implicit", "rk4"))
    ap.add_argument("--elements", type=int, default=None, help="default 20; 24 with --step-cost (5 m)")
    ap.add_argument("--dt", type=float, default=None, help="s (default 0.05 implicit, 1e-3 rk4)")
    ap.add_argument("--time", type=float, default=20.0, help="simulated seconds (default 20)")
    ap.add_argument("--numpy", action="store_true", help="the numpy path instead of the numba kernel")
    ap.add_argument("--html", default=None, help="also write an HTML profile here")
    ap.add_argument("--step-cost", action="store_true",
                    help="time the compiled and the numpy implicit step on --scenario (no profiler)")
    ap.add_argument("--scenario", default=os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"))
    ap.add_argument("--length", type=float, default=120.0, help="m, with --step-cost (0: the scenario's)")
    args = ap.parse_args(argv)
    if args.step_cost:
        args.elements = args.elements or 24
        step_cost(args)
        return
    args.elements = args.elements or 20
    import cable_core
    from pyinstrument import Profiler
    dt = args.dt or (0.05 if args.integrator == "implicit" else 1e-3)
    case = cases.towed(1.543, args.time) if args.case == "towed" else cases.mooring(1)
    case["solver"]["duration"] = args.time
    sc = cable_core.load_scenario(cases.with_settings(case, args.elements, dt, args.integrator))
    t0 = time.perf_counter()
    sim = cable_core.Simulation(sc, compiled=False if args.numpy else None)
    init = time.perf_counter() - t0
    prof = Profiler(interval=0.0005)
    prof.start()
    t0 = time.perf_counter()
    sim.run()
    wall = time.perf_counter() - t0
    prof.stop()
    print(f"{sc.name}, {args.integrator}, {sim.model.evaluation}, {args.elements} elements, "
          f"dt {dt:g} s, {args.time:g} s simulated: run {wall:.2f} s ({wall / args.time:.4f} s per sim s), "
          f"set-up {init:.2f} s")
    print(f"work: {work_line(sim.work)}; status {sim.status}")
    print(prof.output_text(unicode=False, color=False, show_all=False))
    if args.html:
        os.makedirs(os.path.dirname(os.path.abspath(args.html)), exist_ok=True)
        with open(args.html, "w") as f:
            f.write(prof.output_html())


if __name__ == "__main__":
    main()
