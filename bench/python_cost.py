"""The Python around each compiled implicit step, per internal step (printed, never asserted).

For the towed 120 m case (cases.towed) at the given settings, three CPU (process) times per internal
step, each the best of --repeat runs of `Simulation.step(duration)`:
  step      the whole internal step as it runs;
  kernel    the compiled calls kernels._alpha_step alone, replayed afterwards with the recorded arguments
            (numba's argument unboxing included; caches warmer than in the run, so a lower bound);
  python    the run again with the compiled call replaced by one that writes the recorded results into
            its output arrays (the simulation takes the same path), less the time of those copies: the
            Python of the step (Simulation bookkeeping, end motions, monitor, the integrator's wrapper).
Usage: python bench/python_cost.py [--elements 24] [--dt 0.05] [--time 20] [--repeat 5]
"""
import argparse
import inspect
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

import numpy as np  # noqa: E402

import cases  # noqa: E402
from timing import replaced, spy, timed_step, warm_simulation  # noqa: E402


def outputs_slice(kernels):
    """kernels._alpha_step's positional arguments that are the output arrays it fills (q ... counters)."""
    names = inspect.signature(kernels._alpha_step.py_func).parameters
    names = list(names)
    return slice(names.index("q"), names.index("counters") + 1)


def per_step(sc, duration, repeat, make):
    """Best CPU s per internal step of `repeat` runs of step(duration) after one step of solver.dt, with
    kernels._alpha_step set to make(the compiled call) (a fresh callable per run) during the timed part."""
    import cable_core
    from cable_core import kernels
    best = np.inf
    for _ in range(repeat):
        sim = warm_simulation(cable_core, sc)
        with replaced(kernels, "_alpha_step", make):
            timed = timed_step(sim, duration)
        best = min(best, timed["cpu"] / timed["steps"])
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--elements", type=int, default=24)
    ap.add_argument("--dt", type=float, default=0.05, help="s")
    ap.add_argument("--time", type=float, default=20.0, help="simulated seconds (default 20)")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    import cable_core
    from cable_core import kernels
    if not kernels.ENABLED:
        print("numba is not available: there is no compiled step to measure")
        return
    sc = cable_core.load_scenario(cases.with_settings(cases.towed(1.543, args.time), args.elements, args.dt,
                                                      "implicit"))
    real, outputs = kernels._alpha_step, outputs_slice(kernels)
    calls = []
    whole = per_step(sc, args.time, args.repeat, lambda compiled: compiled)
    per_step(sc, args.time, 1, lambda compiled: spy(compiled, after=lambda a, status: calls.append(
        (a, status, [x.copy() for x in a[outputs]]))))

    def replaying(compiled):
        recorded = iter(calls)

        def fake(*a):
            _, status, results = next(recorded)
            for target, values in zip(a[outputs], results):
                np.copyto(target, values)
            return status
        return fake
    with_copies = per_step(sc, args.time, args.repeat, replaying)
    copies = kernel = np.inf
    targets = [np.empty_like(x) for x in calls[0][2]]
    for _ in range(args.repeat):
        cpu = time.process_time()
        for _, _, outputs in calls:
            for target, values in zip(targets, outputs):
                np.copyto(target, values)
        copies = min(copies, (time.process_time() - cpu) / len(calls))
        cpu = time.process_time()
        for a, _, _ in calls:
            real(*a)
        kernel = min(kernel, (time.process_time() - cpu) / len(calls))
    load = os.getloadavg()
    print(f"{sc.name}: {args.elements + 1} nodes, dt {args.dt:g} s, {args.time:g} s from the start, "
          f"{len(calls)} internal steps; CPU per internal step, best of {args.repeat}; load average "
          f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(f"  step {1e6 * whole:.1f} us = compiled call (replayed alone) {1e6 * kernel:.1f} us "
          f"+ the rest {1e6 * (whole - kernel):.1f} us")
    print(f"  Python of the step (compiled call replaced by its recorded results): "
          f"{1e6 * (with_copies - copies):.1f} us ({1e6 * with_copies:.1f} us less {1e6 * copies:.1f} us of copies)")


if __name__ == "__main__":
    main()
