"""The three codes (ours, MoorDyn, CableDyn) behind one interface: ``run(engine, scenario, n, dt, duration=None) -> dict``.

Engines: "moordyn" (MoorDyn-C RK2, lumped mass), "cabledyn" (CableDyn, Fortran finite elements,
implicit generalized-alpha), "ours-implicit" and "ours-rk4" (cable_core with solver.integrator
"implicit" / "rk4") and "ours-adaptive" (the implicit integrator with error-controlled steps: its setting
`dt` is a pair (longest step s, solver.tolerance m), see ADAPTIVE_TOLERANCES). Every result dict has time
(s), tension_top (N), body_depth (m or None), wall and cpu (s of wall clock and of process time, time
stepping only), init_wall (s, set-up incl. the static initial condition) and diverged (False or a short
reason); ours also work (Simulation.work, printed by work_line). Also the step-size ladders each engine
is searched over.
"""
import math
import os
import sys
import time
import warnings

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from cases import with_settings  # noqa: E402

ENGINES = ("moordyn", "cabledyn", "ours-implicit", "ours-rk4", "ours-adaptive")
IMPLICIT = ("ours-implicit", "cabledyn")    # searched over fixed steps, not fractions of the wave time
IMPLICIT_STEPS = (1.0, 0.5, 0.2, 0.1, 0.05, 0.02, 0.01)     # s, the implicit codes' ladder
# ours-adaptive: solver.tolerance (m, loosest first) with the implicit ladder's longest step as solver.dt
ADAPTIVE_TOLERANCES = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6)


def not_modelled(engine, scenario):
    """None if `engine` can run `scenario`, else why not (one line): only CableDyn's deck writer refuses."""
    if engine != "cabledyn":
        return None
    import cabledyn_model
    return cabledyn_model.translatable(scenario)


def axial_wave_time(scenario, n):
    """Time (s) an axial wave needs to cross one of n segments: (L/n) / sqrt(EA / m)."""
    c = scenario["cable"]
    m_l = c.get("mass_per_length") or c["density"] * math.pi * c["diameter"] ** 2 / 4
    return float(c["length"]) / n / math.sqrt(float(c["EA"]) / float(m_l))


def dt_ladder(engine, scenario, n):
    """Candidate step sizes (s), largest first. Explicit codes: fractions of the axial wave crossing time
    of one segment (their stability limit); the implicit integrator: fixed steps; ours-adaptive:
    (longest step s, tolerance m) pairs, loosest tolerance first."""
    if engine in IMPLICIT:
        return list(IMPLICIT_STEPS)
    if engine == "ours-adaptive":
        return [(IMPLICIT_STEPS[0], tol) for tol in ADAPTIVE_TOLERANCES]
    tau = axial_wave_time(scenario, n)
    fractions = (1.0, 0.7, 0.5, 0.35, 0.25, 0.18, 0.12) if engine == "moordyn" else \
        (2.0, 1.4, 1.0, 0.7, 0.5, 0.35, 0.25, 0.18, 0.12, 0.08)
    return [f * tau for f in fractions]


def longest_step(dt) -> float:
    """The longest step (s) of a step setting of dt_ladder: the step, or an ours-adaptive pair's first."""
    return float(dt[0]) if isinstance(dt, (tuple, list)) else float(dt)


def setting_label(dt) -> str:
    """A step setting of dt_ladder for the logs and tables: "0.05" (s), or "tol 0.0001 m, dt <= 1" (s)."""
    if isinstance(dt, (tuple, list)):
        return f"tol {dt[1]:g} m, dt <= {dt[0]:g}"
    return f"{dt:.3g}"


def work_line(work: dict) -> str:
    """Simulation.work (our runs' work counters) in one line, per accepted step where it is a rate."""
    steps = max(work["steps"], 1)
    return (f"{work['steps']} steps, {work['rejected_steps']} rejected (halved); per step "
            f"{work['newton_iterations'] / steps:.2f} Newton iterations, {work['lu_factorizations'] / steps:.2f} "
            f"LU factorizations, {work['function_evaluations'] / steps:.2f} force evaluations")


def _run_ours(scenario, n, dt, integrator, duration, tolerance=0.0):
    import cable_core
    sc_dict = with_settings(scenario, n, dt, integrator)
    if tolerance:
        sc_dict["solver"]["tolerance"] = float(tolerance)
    if duration is not None:
        sc_dict["solver"]["duration"] = float(duration)
    t0 = time.perf_counter()
    try:
        sim = cable_core.Simulation(cable_core.load_scenario(sc_dict))
    except cable_core.CableSimError as e:
        return {"diverged": f"init: {type(e).__name__}: {e}"[:120], "wall": 0.0,
                "init_wall": time.perf_counter() - t0}
    init_wall = time.perf_counter() - t0
    t1, c1 = time.perf_counter(), time.process_time()
    diverged = False
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            res = sim.run()
        times, out = res.time, res.outputs
    except (cable_core.CableSimError, FloatingPointError, np.linalg.LinAlgError) as e:
        diverged = f"{type(e).__name__}: {e}"[:120]
        times, out = np.array([0.0]), {"tension_top": np.array([np.nan]), "body_depth": np.array([np.nan])}
    wall, cpu = time.perf_counter() - t1, time.process_time() - c1
    tt = np.asarray(out["tension_top"], float)
    if not diverged and not np.all(np.isfinite(tt)):
        diverged = "non-finite tension"
    has_body = scenario["bottom"]["type"] == "body"
    return {"time": np.asarray(times, float), "tension_top": tt, "work": sim.work, "evaluation": sim.model.evaluation,
            "body_depth": np.asarray(out["body_depth"], float) if has_body else None,
            "wall": wall, "cpu": cpu, "init_wall": init_wall, "diverged": diverged,
            "duration": float(times[-1]) if len(times) else 0.0}


def run(engine, scenario, n, dt, duration=None):
    """Run `scenario` with n elements/segments and step dt (s; ours-adaptive: (longest step s, tolerance m))
    in `engine`; see the module docstring."""
    if engine == "moordyn":
        import moordyn_model
        r = moordyn_model.run(scenario, n, dt, duration=duration)
        # The force MoorDyn hands to the attachment: top segment tension plus the end node's own lumped
        # loads (the segment-only rebuild is kept as tension_top_segment for the docs).
        r["tension_top_segment"] = r["tension_top"]
        r["tension_top"] = r["tension_top_node"]
        return r
    if engine == "cabledyn":
        import cabledyn_model
        return cabledyn_model.run(scenario, n, dt, duration=duration)
    if engine == "ours-implicit":
        return _run_ours(scenario, n, dt, "implicit", duration)
    if engine == "ours-rk4":
        return _run_ours(scenario, n, dt, "rk4", duration)
    if engine == "ours-adaptive":
        return _run_ours(scenario, n, dt[0], "implicit", duration, tolerance=dt[1])
    raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
