"""Run a benchmark scenario dict (bench/cases.py) in CableDyn (PyPI `cabledyn` 0.3: Fortran finite elements,
implicit generalized-alpha), in process through its C interface (``cabledyn.CableDyn``).

Translation of our inputs to CableDyn's deck (MoorDyn v2 vocabulary, one line of one section):
  - the line runs from point 1 (our bottom end) to point 2 (our top end);
  - tangential drag: CableDyn's Cd_t is on the wetted perimeter pi*d (its Morison module), ours on d:
    Cd_t = cd_tangential / pi; added mass rho A (Can normal, Cat tangential) as ours;
  - EI as given (CableDyn's cubic-Hermite finite-bending elements), except with a towed body: a deck with a
    finite-EI line may not carry a Free point, so there EI = 0 (its tension-only elements; the cases'
    EI = 20 N m^2 under ~1 kN is a bending length sqrt(EI/T) of 0.13 m, far below an element);
  - axial damping BA = -cable.axial_damping_ratio (a negative BA is a damping ratio, as in MoorDyn);
  - towed body / end weight -> a Free point with mass, displaced volume from the wet weight, CdA and
    Ca = added_mass / (rho V), in a still-water point fluid field (density rho, waterline z = 0: without
    one, CableDyn applies no drag or added mass to the point); a prescribed top -> a Coupled point, whose position, velocity and
    acceleration at t + dt are given at every step (cases.top_motion, acceleration by central differences);
  - water depth 1e4 m (no seabed contact; without a WtrDpth row CableDyn applies no drag to the line at
    all); generalized-alpha with its default spectral radius (rhoInf 0.4).
Not translated (``NotTranslated``): a current (CableDyn applies a deck current in its static initial
condition as well, so the flume's current switched on at t = 0 over a line hanging at rest cannot be
set up), payout (no node insertion or length change), a fixed top (its reaction is not a coupled load).
Top tension = |force the line exerts on the coupled top point| (``calc_output``), as our tension_top.
"""
import math
import os
import tempfile
import time

import numpy as np

import cabledyn

from cases import peer_inputs, point_rows, top_motion

RHO_INF = 0.4          # CableDyn's default generalized-alpha spectral radius


class NotTranslated(ValueError):
    """The scenario uses something the CableDyn deck writer cannot express (the message says what)."""


def translatable(scenario):
    """None if the scenario can be written as a CableDyn deck, else the reason (one line)."""
    env = scenario.get("environment", {})
    if np.any(np.array(env.get("current", [0.0, 0.0, 0.0]), float)) or env.get("current_profile"):
        return "a current switched on after a still-water static start (CableDyn's current enters its statics)"
    if scenario.get("winch", {}).get("payout_schedule"):
        return "payout (no node insertion or length change)"
    if scenario["top"]["type"] != "prescribed":
        return f"top.type {scenario['top']['type']!r} (only a coupled, prescribed top gives the top load)"
    if scenario["bottom"]["type"] not in ("body", "fixed"):
        return f"bottom.type {scenario['bottom']['type']!r}"
    return None


def deck(scenario, segments, dt, duration):
    """CableDyn deck text for the scenario with `segments` elements, time step dt (s) and run length
    `duration` (s; the deck needs one for a dynamic run)."""
    why = translatable(scenario)
    if why:
        raise NotTranslated(why)
    # seeded 1 % beyond the unstretched length: from a slack seed (at the length) CableDyn's static point
    # equilibrium stops with the body's whole weight unbalanced
    inp = peer_inputs(scenario, seed_stretch=1.01)
    rho, g, d, m_l, cdt, bottom = inp["rho"], inp["g"], inp["d"], inp["m_l"], inp["cdt"], inp["bottom"]
    c = scenario["cable"]
    zeta = float(c.get("axial_damping_ratio", 1.0))
    points = [bottom, ("Coupled", inp["p_top"], 0.0, 0.0, 0.0, 0.0)]
    ei = 0.0 if bottom[0] == "Free" else float(c.get("EI", 0.0))
    lines = [
        "--------------------- CableDyn Input File ------------------------------------",
        f"cable-sim benchmark {scenario.get('name', '')}",
        "--------------------- LINE TYPES ---------------------------------------",
        "TypeName Diam MassDenInAir EA BA/-zeta EI Cd_n Cd_t Ca_n Ca_t",
        "(-) (m) (kg/m) (N) (N-s/-) (N-m^2) (-) (-) (-) (-)",
        f"cable {d!r} {m_l!r} {float(c['EA'])!r} {-zeta!r} {ei!r} "
        f"{float(c.get('cd_normal', 1.2))!r} {cdt!r} {float(c.get('ca_normal', 1.0))!r} "
        f"{float(c.get('ca_tangential', 0.0))!r}",
        "--------------------- POINTS -------------------------------------------",
        "ID Type X Y Z Mass Vol CdA Ca",
        "(-) (-) (m) (m) (m) (kg) (m^3) (m^2) (-)",
    ]
    lines += point_rows(points)
    lines += [
        "--------------------- LINES --------------------------------------------",
        "ID NodeA NodeB Outputs", "(-) (-) (-) (-)", "1 1 2 -",
        "--------------------- SECTIONS -----------------------------------------",
        "LineID LineType Length NumSegs", "(-) (-) (m) (-)", f"1 cable {float(c['length'])!r} {int(segments)}",
        "--------------------- OPTIONS ------------------------------------------",
        f"{g!r} g", f"{rho!r} rhoW", "10000.0 WtrDpth", f"{float(dt)!r} dtM", f"{float(duration)!r} TMax", f"{RHO_INF!r} rhoInf",
        "--------------------- OUTPUTS ------------------------------------------",
        '"FairTen1"',
        "--------------------- need this line -----------------------------------",
    ]
    return "\n".join(lines) + "\n"


def _kinematics(scenario, t, h=1e-4):
    """Top position (m), velocity (m/s) and acceleration (m/s^2) at t, by central differences of
    cases.top_motion (exact for its piecewise-quadratic and sinusoidal motions to O(h^2))."""
    xm, x0, xp = (top_motion(scenario, t + k * h) for k in (-1.0, 0.0, 1.0))
    return x0, (xp - xm) / (2 * h), (xp - 2 * x0 + xm) / (h * h)


def run(scenario, segments, dt, duration=None):
    """Run the scenario in CableDyn with `segments` elements and step dt (s); returns a dict with time (s),
    tension_top (N), body_depth (m or None), wall and cpu (s, time stepping only, excluding the deck's
    static solve; cpu = process time), init_wall (s), and diverged (False or the error text)."""
    duration = float(duration or scenario["solver"]["duration"])
    nsteps = int(round(duration / dt))
    has_body = scenario["bottom"]["type"] == "body"
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "cable.dat")
        with open(path, "w") as f:
            f.write(deck(scenario, segments, dt, duration))
        t0 = time.perf_counter()
        try:
            model = cabledyn.CableDyn(path)
        except cabledyn.CableDynError as e:
            return {"diverged": f"init: {e}"[:400], "wall": 0.0, "init_wall": time.perf_counter() - t0}
        if has_body:   # still water at the points: without a point fluid field CableDyn leaves out the
            # body's drag and added mass (a 4 % deeper towed body than ours and MoorDyn's; with it, 0.1 %)
            n_points = model.n_points
            model.update_point_fluid_fields(np.zeros(3 * n_points), np.zeros(3 * n_points), np.zeros(n_points),
                                            float(scenario.get("environment", {}).get("water_density", 1025.0)))
        init_wall = time.perf_counter() - t0
        body = model.point(1) if has_body else None
        top = model.host_dofs()                  # the top point's 3 DOFs in the coupled vector
        q, v, a = model.get_coupled_motion()     # the other DOFs (the body's) are CableDyn's own

        def record(t):
            times.append(t)
            tens.append(float(np.linalg.norm(model.calc_output()[top])))
            depth.append(-float(body.position()[2]) if has_body else np.nan)

        times, tens, depth = [], [], []
        record(0.0)
        diverged = False
        start, cpu_start = time.perf_counter(), time.process_time()
        try:
            for k in range(nsteps):
                t_next = (k + 1) * dt
                q[top], v[top], a[top] = _kinematics(scenario, t_next)
                model.step(dt, q, v, a)
                record(t_next)
                if not math.isfinite(tens[-1]):
                    raise cabledyn.CableDynError("step", -1, "non-finite tension")
        except (cabledyn.CableDynError, cabledyn.ConvergenceError) as e:
            diverged = str(e)[:120] or "CableDyn error"
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
        model.close()
    return {"time": np.array(times), "tension_top": np.array(tens),
            "body_depth": np.array(depth) if has_body else None, "wall": wall, "cpu": cpu,
            "init_wall": init_wall, "diverged": diverged, "segments": segments, "dt": dt,
            "duration": times[-1]}
