"""Profile the core with pyinstrument on a benchmark case (default: towed 120 m at 1.543 m/s), printed
(not asserted).

Usage: python bench/profile_core.py [--case towed|mooring] [--integrator implicit|rk4] [--elements 20]
                                    [--dt 0.05] [--time 20] [--numpy] [--html results/bench/profile.html]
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="towed", choices=("towed", "mooring"))
    ap.add_argument("--integrator", default="implicit", choices=("implicit", "rk4"))
    ap.add_argument("--elements", type=int, default=20)
    ap.add_argument("--dt", type=float, default=None, help="s (default 0.05 implicit, 1e-3 rk4)")
    ap.add_argument("--time", type=float, default=20.0, help="simulated seconds (default 20)")
    ap.add_argument("--numpy", action="store_true", help="the numpy path instead of the numba kernel")
    ap.add_argument("--html", default=None, help="also write an HTML profile here")
    args = ap.parse_args(argv)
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
    print(f"{sc.name}, {args.integrator}, {'numpy' if args.numpy else 'kernel'}, {args.elements} elements, "
          f"dt {dt:g} s, {args.time:g} s simulated: run {wall:.2f} s ({wall / args.time:.4f} s per sim s), "
          f"set-up {init:.2f} s")
    print(prof.output_text(unicode=False, color=False, show_all=False))
    if args.html:
        os.makedirs(os.path.dirname(os.path.abspath(args.html)), exist_ok=True)
        with open(args.html, "w") as f:
            f.write(prof.output_html())


if __name__ == "__main__":
    main()
