"""Where the time of one compiled implicit step goes, inside the compiled call (printed, never asserted).

Runs the scenario for --warm s, captures the arguments of the next kernels._alpha_step call and then times,
each in a compiled loop of its own (no dispatcher in the timing), with the same inputs: the whole step,
the evaluation with all Jacobians (the zeroing of its arrays included), the evaluation without Jacobians,
the assembly of the banded matrix, its factorization (with the copy of the assembled band it starts from,
timed separately and subtracted) and the solve. The loops alternate over --rounds rounds (the machine is
shared): reported are the medians in microseconds per call, with the load average.

With --against, a second copy of the package (e.g. HEAD's: git archive HEAD cable_core | tar -x -C /tmp/b,
then mv /tmp/b/cable_core /tmp/b/cable_core_b) is timed in the same process, alternating, with the ratios;
--simulate T also times the whole Simulation.step of each version over T s of the scenario.

Usage: python bench/kernel_split.py [--scenario scenarios/paper_release_1p543.toml] [--length 120]
                                    [--elements 24] [--warm 10] [--reps 2000] [--rounds 7] [--against DIR]
                                    [--simulate 20]
"""
import argparse
import importlib
import inspect
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

import numba  # noqa: E402

import cable_core  # noqa: E402
import cases  # noqa: E402
from timing import spied, timed_step, warm_simulation  # noqa: E402


def capture(core, sc, warm: float) -> tuple:
    """The arguments of the first kernels._alpha_step call after `warm` s of the scenario, in package `core`."""
    sim = core.Simulation(sc, compiled=True)
    sim.step(warm)
    seen = []
    with spied(core.kernels, "_alpha_step",
               before=lambda args: seen.append(tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args))):
        sim.step(sc.solver.dt)
    return seen[0]


def loops(kernels):
    """The compiled timing loops over the functions of one kernels module."""
    Mesh, Material, Hydro, Seabed, Body, Band = (kernels.Mesh, kernels.Material, kernels.Hydro, kernels.Seabed,
                                                 kernels.Body, kernels.Band)
    alpha_step, nodal_forces, assemble = kernels._alpha_step, kernels._nodal_forces, kernels._assemble
    band_factor, band_solve = kernels._band_factor, kernels._band_solve

    @numba.njit
    def step(reps, args):
        for _ in range(reps):
            alpha_step(*args)

    # the step zeroes the element Jacobians before each evaluation, or the evaluation does (newer versions)
    zero_jacobians = "H_X[:] = 0.0" in inspect.getsource(alpha_step.py_func)

    @numba.njit
    def evaluate(reps, H_X, H_V, H_A, nodal, args):
        for _ in range(reps):
            if zero_jacobians:
                H_X[:] = 0.0
                H_V[:] = 0.0
                H_A[:] = 0.0
            nodal[:] = 0.0
            nodal_forces(*args)

    @numba.njit
    def assembly(reps, H_X, H_V, H_A, nodal, c_v, beta_p, band_fields, ab):
        band = Band(*band_fields)
        for _ in range(reps):
            assemble(H_X, H_V, H_A, nodal[0], nodal[1], nodal[2], c_v, beta_p, band, ab)

    @numba.njit
    def factor(reps, source, ab, ipiv, band_fields, work, also_factor):
        band = Band(*band_fields)
        for _ in range(reps):
            ab[:] = source
            if also_factor:
                band_factor(ab, band.kl, band.ku, ipiv, band.row_end, *work)

    @numba.njit
    def solve(reps, ab, ipiv, band_fields, work, rhs, x):
        band = Band(*band_fields)
        for _ in range(reps):
            x[:] = rhs
            band_solve(ab, band.kl, band.ku, ipiv, *work, x)
    return step, evaluate, assembly, factor, solve


def jobs(core, sc, warm: float) -> tuple:
    """(description, {part: function of the repetitions}) for package `core` on the scenario."""
    a = capture(core, sc, warm)
    step, evaluate, assembly, factor, solve = loops(core.kernels)
    named = dict(zip(inspect.signature(core.kernels._alpha_step.py_func).parameters, a))
    q_n, h, alpha_m, alpha_f, beta, gamma = (named[k] for k in ("q_n", "h", "alpha_m", "alpha_f", "beta", "gamma"))
    records, band_fields, counters = named["records"], named["band_fields"], named["counters"]
    q, v, acc, nodal = named["q"], named["v"], named["acc"], named["nodal"]
    n = q_n.shape[0]
    band = core.kernels.Band(*band_fields)
    beta_p = h * h * beta * (1.0 - alpha_f) / (1.0 - alpha_m)
    ratio = h * gamma * (1.0 - alpha_f) / (1.0 - alpha_m) / beta_p
    counters[:] = 0
    step(1, a)                                           # the step's state, as the evaluations' inputs
    iterations = int(counters[0])
    shape = (n - 1, 4, 4, 3, 3)
    H_X, H_V, H_A = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    empty = np.zeros((0, 4, 4, 3, 3))
    k = core.kernels
    inputs = {**named, "q": q.copy(), "v": v.copy(), "acc": acc.copy(), "mesh": k.Mesh(*records[0]),
              "material": k.Material(*records[1]), "hydro": k.Hydro(*records[2]), "seabed": k.Seabed(*records[3]),
              "body": k.Body(*records[4]), "springs": np.zeros(n - 1, dtype=np.bool_), "f": np.empty((n, 3)),
              "tension": np.empty(n - 1), "strain": np.empty(n - 1), "p_nodes": np.empty((n, 3)),
              "end_forces": np.empty((2, 3)), "nodal_dq": nodal[0], "nodal_dv": nodal[1], "nodal_da": nodal[2]}
    names = list(inspect.signature(k._nodal_forces.py_func).parameters)     # (this version's arguments)

    def evaluation(mode, jacobians):
        return tuple({**inputs, "mode": np.int64(mode), "H_X": jacobians[0], "H_V": jacobians[1],
                      "H_A": jacobians[2]}[name] for name in names)
    with_jacobians, without = evaluation(2, (H_X, H_V, H_A)), evaluation(0, (empty, empty, empty))
    evaluate(1, H_X, H_V, H_A, nodal, with_jacobians)
    ab = np.empty((n * 9, 2 * band.kl + band.ku + 1))
    assembly(1, H_X, H_V, H_A, nodal, ratio, beta_p, band_fields, ab)
    source, work_ab = ab.copy(), ab.copy()
    ipiv = np.empty(n * 9, dtype=np.int64)
    # the factor's work arrays, if this version's factor takes them (its extra arguments)
    extra = core.kernels._band_factor.py_func.__code__.co_argcount - 5
    work = tuple(np.empty(n * 9, dtype=np.int64) for _ in range(extra))
    rhs = np.random.default_rng(1).standard_normal(n * 9)
    x = np.empty(n * 9)
    factor(1, source, work_ab, ipiv, band_fields, work, True)
    title = (f"{sc.name}, {n} nodes, band kl {band.kl} ku {band.ku} ({ab.shape[1]} columns), dt {h:g} s, "
             f"{iterations} Newton iteration(s) in the captured step")
    return title, iterations, {
        "whole step (_alpha_step)": lambda r: step(r, a),
        "evaluation + Jacobians": lambda r: evaluate(r, H_X, H_V, H_A, nodal, with_jacobians),
        "evaluation, no Jacobian": lambda r: evaluate(r, empty, empty, empty, nodal, without),
        "assembly": lambda r: assembly(r, H_X, H_V, H_A, nodal, ratio, beta_p, band_fields, ab),
        "band copy": lambda r: factor(r, source, work_ab, ipiv, band_fields, work, False),
        "band copy + factor": lambda r: factor(r, source, work_ab, ipiv, band_fields, work, True),
        "solve": lambda r: solve(r, work_ab, ipiv, band_fields, work, rhs, x),
    }


def load_package(folder: str):
    """Another copy of the package (a folder such as /tmp/base/cable_core_b, holding HEAD's cable_core
    under another name), imported beside this one."""
    folder = os.path.abspath(folder)
    sys.path.insert(0, os.path.dirname(folder))
    return importlib.import_module(os.path.basename(folder))


def step_costs(versions: dict, args, overrides: dict) -> None:
    """Print the whole Simulation.step per step (wall and CPU, us) of each version, from the start of the
    scenario, in chunks of 1 s simulated run alternately (the same trajectory in each version)."""
    sims = {}
    for label, core in versions.items():
        sc = core.load_scenario(args.scenario, overrides={**overrides, "solver.duration": args.simulate + 1.0})
        sims[label] = warm_simulation(core, sc, compiled=True)
    spent = {label: [0.0, 0.0, 0] for label in sims}
    for _ in range(int(args.simulate)):
        for label, sim in sims.items():
            timed = timed_step(sim, 1.0)
            cost = spent[label]
            cost[0] += timed["wall"]
            cost[1] += timed["cpu"]
            cost[2] += timed["steps"]
    for label, (wall, cpu, steps) in spent.items():
        sim = sims[label]
        print(f"  {label}: Simulation.step {1e6 * wall / steps:.1f} us wall, {1e6 * cpu / steps:.1f} us CPU per step "
              f"over {steps} steps ({sim.work['newton_iterations'] / sim.steps:.2f} Newton iterations per step); "
              f"tension_top {sim.outputs()['tension_top']:.9f} N")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"))
    ap.add_argument("--length", type=float, default=120.0, help="m (0: the scenario's)")
    ap.add_argument("--deep-tow", action="store_true",
                    help="bench/scale.py's deep tow (cases.deep_tow at --length, dt 0.05 s) instead of --scenario")
    ap.add_argument("--elements", type=int, default=24)
    ap.add_argument("--warm", type=float, default=10.0, help="s simulated before the captured step")
    ap.add_argument("--reps", type=int, default=2000, help="calls per timed loop")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--simulate", type=float, default=0.0,
                    help="s: also time Simulation.step over this long a run of each version, alternately")
    ap.add_argument("--against", default=None,
                    help="a folder holding another copy of cable_core under another name, timed alternately")
    args = ap.parse_args(argv)
    if args.deep_tow:
        args.scenario = cases.with_settings(cases.deep_tow(args.length, 1.0), args.elements, 0.05)
    overrides = {"cable.elements": args.elements, "solver.duration": args.warm + 1.0}
    if args.length:
        overrides["cable.length"] = args.length
    versions = {"this": cable_core}
    if args.against:
        versions["against"] = load_package(args.against)
    if args.simulate:
        print(f"load average {os.getloadavg()[0]:.2f}; {args.simulate:g} s of the scenario from its start")
        step_costs(versions, args, overrides)
    runs = {}
    for label, core in versions.items():
        sc = core.load_scenario(args.scenario, overrides=overrides)
        runs[label] = jobs(core, sc, args.warm)
    times = {(label, name): [] for label, (_, _, js) in runs.items() for name in js}
    for _ in range(args.rounds):
        for label, (_, _, js) in runs.items():
            for name, job in js.items():
                wall = time.perf_counter()
                job(args.reps)
                times[label, name].append(1e6 * (time.perf_counter() - wall) / args.reps)
    print(f"load average {os.getloadavg()[0]:.2f}; median (min) us per call over {args.rounds} alternating rounds")
    for label, (title, iterations, js) in runs.items():
        print(f"{label} ({versions[label].__file__}): {title}")
        med = {name: float(np.median(times[label, name])) for name in js}
        for name, value in med.items():
            ratio = (f"  this/against {value / np.median(times['against', name]):.2f} (min "
                     f"{min(times[label, name]) / min(times['against', name]):.2f})"
                     if label == "this" and "against" in runs else "")
            print(f"  {name:26s} {value:8.2f} us  (min {min(times[label, name]):.2f}){ratio}")
        factor = med["band copy + factor"] - med["band copy"]
        parts = iterations * (med["evaluation + Jacobians"] + med["assembly"] + factor + med["solve"]) \
            + med["evaluation, no Jacobian"]
        print(f"  factor alone {factor:.2f} us; {iterations} x (evaluation + Jacobians + assembly + factor + solve)"
              f" + final evaluation = {parts:.2f} us; rest of the step (predictor, allocations, checks) "
              f"{med['whole step (_alpha_step)'] - parts:.2f} us")


if __name__ == "__main__":
    main()
