"""Newton iterations per implicit step, CPU seconds per simulated second and the least pull on the ship
for the shipped scenarios, stepped at their own solver.dt (docs/performance.md, "The tension-only
law's cost"). Prints a table; run it on two checkouts (PYTHONPATH) to compare them.

    python bench/slack_cost.py [SCENARIO ...]      # default: every scenarios/*.toml, 60 s each
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import cable_core

ROOT = Path(__file__).resolve().parents[1]


def measure(path: Path, duration: float) -> dict:
    """Iterations (mean, max), steps, CPU s per simulated s and the least pull along the cable (N)."""
    sc = cable_core.load_scenario(path)
    sim = cable_core.Simulation(sc)
    iterations = []
    step = sim.integrator.step

    def counting(*args, **kwargs):
        state = step(*args, **kwargs)
        iterations.append(getattr(sim.integrator, "last_iterations", 1))
        return state

    sim.integrator.step = counting
    pull, status = np.inf, "ok"
    start = time.process_time()
    try:
        while sim.time < sc.solver.t_start + duration - 1e-9:
            sim.step(sc.solver.dt)
            o = sim.outputs()
            force = np.array([o["force_top_x"], o["force_top_y"], o["force_top_z"]])
            pull = min(pull, float(force @ sim.node_tangents()[0]))
    except cable_core.CableSimError as err:
        status = f"failed at {sim.time:.1f} s: {err}"
    cpu = time.process_time() - start
    return {"iterations": (float(np.mean(iterations)), int(max(iterations))), "steps": len(iterations),
            "cpu_per_s": cpu / max(sim.time - sc.solver.t_start, 1e-9), "pull": pull, "status": status}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", type=Path)
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per scenario")
    args = parser.parse_args()
    paths = args.scenarios or sorted((ROOT / "scenarios").glob("*.toml"))
    print(f"{'scenario':32s} {'iterations':>12s} {'steps':>7s} {'CPU s/s':>9s} {'pull N':>10s}  status")
    for path in paths:
        r = measure(path, args.duration)
        mean, most = r["iterations"]
        print(f"{path.stem:32s} {mean:7.3f} /{most:3d} {r['steps']:7d} {r['cpu_per_s']:9.4f} {r['pull']:10.1f}  "
              f"{r['status']}")


if __name__ == "__main__":
    main()
