"""The cost of the core's per-step exchange calls (printed, never asserted): Simulation.set_inputs and
Simulation.outputs(), which the FMU and the ROS node call at every step.

Times, in microseconds per call (perf_counter over --reps calls; the median and the least of --rounds
rounds, the versions alternating in each round; the load average printed before and after):
  set_inputs v, p        ship_velocity = a tuple of 3 floats changing at every call (x alternately 1e-4
                         larger, as in a coupled run) and payout_rate = a float: the FMU's call
  set_inputs v array     the same velocity as a float array (3,)
  set_inputs p           payout_rate alone
  outputs, new state     outputs() of a state not yet asked for, with its evaluation at hand (as after a
                         compiled step, which hands it on): two states of the run taken alternately, the
                         swap's own cost (timed alone) subtracted
  outputs, same state    outputs() again for the same state
With --against DIR, another copy of the package (e.g. main's: git archive main cable_core | tar -x -C
/tmp/b, then mv /tmp/b/cable_core /tmp/b/cable_core_main; DIR = /tmp/b/cable_core_main) is timed beside
this tree's, alternating, with the ratios.

--compare DIR checks instead that this tree's outputs() equal the copy's in DIR to the bit (== and the
sign; NaN where NaN) on every shipped scenario, on both paths (compiled and numpy), over --steps steps of
solver.dt with the ship velocity (a prescribed top) and the payout rate set at every step, then after
rollback() to a checkpoint and after set_state(get_state()); and the extremes and the work counters.

Usage: python bench/io_cost.py [--scenario FILE] [--numpy] [--reps 20000] [--rounds 7] [--against DIR]
       python bench/io_cost.py --compare DIR [--steps 5]
"""
import argparse
import glob
import math
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

import cable_core  # noqa: E402
from kernel_split import load_package  # noqa: E402
from timing import warm_simulation  # noqa: E402


def jobs(core, scenario: str, compiled: bool) -> dict:
    """name -> job(reps) timing one kind of call on a Simulation of ``core`` run for 2 s of ``scenario``."""
    sim = warm_simulation(core, core.load_scenario(scenario), compiled)
    sim.step(2.0)
    states = []
    for _ in range(2):
        sim.step(sim.scenario.solver.dt)
        states.append((sim.state, (sim.state, sim.model.L), sim._evaluation()))
    velocities = [(1.543, 0.0, 0.0), (1.543 + 1e-4, 0.0, 0.0)]
    arrays = [np.array(v) for v in velocities]

    def set_inputs(reps):
        for k in range(reps):
            sim.set_inputs(ship_velocity=velocities[k & 1], payout_rate=0.5)

    def set_inputs_array(reps):
        for k in range(reps):
            sim.set_inputs(ship_velocity=arrays[k & 1], payout_rate=0.5)

    def set_payout(reps):
        for k in range(reps):
            sim.set_inputs(payout_rate=0.5)

    def swap(reps):
        for k in range(reps):
            sim.state, sim._cache_key, sim._cached = states[k & 1]

    def swap_outputs(reps):
        for k in range(reps):
            sim.state, sim._cache_key, sim._cached = states[k & 1]
            sim.outputs()

    def outputs(reps):
        for _ in range(reps):
            sim.outputs()
    return {"set_inputs v, p": set_inputs, "set_inputs v array": set_inputs_array, "set_inputs p": set_payout,
            "(state swap)": swap, "(swap + outputs)": swap_outputs, "outputs, same state": outputs}


def timings(args) -> None:
    versions = {"this": cable_core}
    if args.against:
        versions["against"] = load_package(args.against)
    runs = {label: jobs(core, args.scenario, not args.numpy) for label, core in versions.items()}
    times = {(label, name): [] for label, js in runs.items() for name in js}
    load = os.getloadavg()[0]
    for _ in range(args.rounds):
        for label, js in runs.items():
            for name, job in js.items():
                wall = time.perf_counter()
                job(args.reps)
                times[label, name].append(1e6 * (time.perf_counter() - wall) / args.reps)
    print(f"{os.path.basename(args.scenario)}, {'numpy' if args.numpy else 'compiled'}; load average {load:.2f} "
          f"-> {os.getloadavg()[0]:.2f}; median (least) us per call over {args.rounds} alternating rounds of "
          f"{args.reps} calls")
    for label in runs:
        t = {name: np.array(v) for (lab, name), v in times.items() if lab == label}
        t["outputs, new state"] = t.pop("(swap + outputs)") - t.pop("(state swap)")
        runs[label] = t
    for label, t in runs.items():
        print(f"{label} ({versions[label].__file__})")
        for name, values in t.items():
            ratio = ""
            if label == "this" and "against" in runs:
                other = runs["against"][name]
                ratio = f"   this/against {np.median(values) / np.median(other):.2f} (least {values.min() / other.min():.2f})"
            print(f"  {name:22s} {np.median(values):7.2f} us  ({values.min():.2f}){ratio}")


def same(a, b) -> bool:
    """a and b are the same float to the bit (NaN: both NaN)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


def differences(a: dict, b: dict) -> list:
    """Names whose values differ between output dicts a and b (or the key order, "order")."""
    if list(a) != list(b):
        return ["order"]
    return [k for k in a if not same(a[k], b[k])]


def compare(args) -> int:
    other = load_package(args.compare)
    bad = 0
    for path in sorted(glob.glob(os.path.join(ROOT, "scenarios", "*.toml"))):
        try:
            scs = (cable_core.load_scenario(path), other.load_scenario(path))
        except cable_core.ScenarioError:
            print(f"{os.path.basename(path)}: not a single scenario, skipped")
            continue
        for compiled in (True, False):
            sims = [core.Simulation(sc, compiled=compiled) for core, sc in zip((cable_core, other), scs)]
            found = []

            def check(when):
                diff = differences(*(s.outputs() for s in sims))
                if diff:
                    found.append(f"{when}: {diff}")
            check("start")
            prescribed = sims[0].ends.top is not None and sims[0].ends.top.prescribed
            dt = scs[0].solver.dt
            saved = None
            for k in range(args.steps):
                for s in sims:
                    s.set_inputs(ship_velocity=(0.5 + 1e-3 * k, 0.0, 0.01) if prescribed else None,
                                 payout_rate=0.05 * (k % 3))
                check(f"step {k} inputs set")
                for s in sims:
                    s.step(dt)
                check(f"step {k}")
                if k == 1:
                    saved = [s.checkpoint() for s in sims]
                    blobs = [s.get_state() for s in sims]
            for what, restored in (("rollback", saved), ("set_state", blobs)):
                for s, d in zip(sims, restored):
                    s.rollback(d) if what == "rollback" else s.set_state(d)
                check(what)
                for s in sims:
                    s.step(dt)
                check(f"{what} + step")
            if sims[0].extremes != sims[1].extremes or sims[0].work != sims[1].work:
                found.append("extremes or work counters")
            bad += bool(found)
            print(f"{os.path.basename(path)} ({'compiled' if compiled else 'numpy'}, {sims[0].model.n_nodes} nodes, "
                  f"{len(sims[0].outputs())} outputs): {'; '.join(found) if found else 'identical'}")
    print("all identical" if not bad else f"{bad} runs differ")
    return 1 if bad else 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"))
    ap.add_argument("--numpy", action="store_true", help="the numpy path (default: the numba kernel)")
    ap.add_argument("--reps", type=int, default=20000, help="calls per timed loop")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--against", default=None,
                    help="a folder holding another copy of cable_core under another name, timed alternately")
    ap.add_argument("--compare", default=None, metavar="DIR",
                    help="check instead that the outputs equal those of the copy in DIR, to the bit")
    ap.add_argument("--steps", type=int, default=5, help="--compare: steps per scenario and path")
    args = ap.parse_args(argv)
    if args.compare:
        return compare(args)
    timings(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
