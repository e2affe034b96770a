"""Accuracy against cost of error-controlled steps (solver.tolerance) and of fixed steps on the towed
case (bench/cases.py: 120 m, 20 elements, ship 0 -> 1.5 m/s over 5 s, then towing), against a converged
reference of fixed 1 ms steps (docs/performance.md, "Error-controlled steps"). Prints a table: the
largest node-position error (m) and top-tension error (relative to its peak) over samples every 0.5 s,
internal steps (rejected ones apart), Newton iterations and CPU seconds.

    python bench/adaptive_steps.py [--duration 30] [--max-step 0.5]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import cable_core
from cases import towed

SAMPLE = 0.5          # s between the compared samples


def run(duration: float, dt: float, tolerance: float = 0.0) -> dict:
    """Positions (m) and top tension (N) every SAMPLE s, the work counts and the CPU seconds of one run."""
    case = towed(1.5, duration)
    case["solver"].update(dt=dt, tolerance=tolerance)
    sim = cable_core.Simulation(cable_core.load_scenario(case))
    q, tension = [], []
    start = time.process_time()
    for _ in range(round(duration / SAMPLE)):
        sim.step(SAMPLE)
        q.append(sim.node_positions())
        tension.append(sim.outputs()["tension_top"])
    return {"cpu": time.process_time() - start, "q": np.array(q), "tension": np.array(tension), "work": sim.work}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="simulated seconds")
    parser.add_argument("--max-step", type=float, default=0.5, help="solver.dt of the error-controlled runs (s)")
    args = parser.parse_args()
    cable_core.warm_up()
    ref = run(args.duration, 1e-3)
    print(f"reference: fixed 1 ms, {ref['work']['steps']} steps, {ref['cpu']:.2f} s CPU")
    print(f"{'steps':18s} {'position err m':>15s} {'tension err':>12s} {'steps':>7s} {'rejected':>9s} "
          f"{'Newton':>7s} {'CPU s':>7s}")
    runs = [(f"fixed dt {dt:g} s", dt, 0.0) for dt in (0.1, 0.05, 0.02, 0.01)]
    runs += [(f"tolerance {tol:g} m", args.max_step, tol) for tol in (1e-3, 1e-4, 1e-5, 1e-6)]
    for label, dt, tol in runs:
        r = run(args.duration, dt, tol)
        w = r["work"]
        print(f"{label:18s} {np.abs(r['q'] - ref['q']).max():15.2e} "
              f"{np.abs(r['tension'] - ref['tension']).max() / np.abs(ref['tension']).max():12.2e} "
              f"{w['steps']:7d} {w['rejected_steps']:9d} {w['newton_iterations']:7d} {r['cpu']:7.3f}")


if __name__ == "__main__":
    main()
