"""Benchmark cases as plain scenario dicts (the TOML schema of docs/scenarios.md), shared by both codes.

Each case is a dict with:
  scenario   the scenario dict for ``cable_core.load_scenario`` (our core) and for the MoorDyn deck writer
  metrics    names of the figures compared for the 1 % criterion (see ``measure``)
  window     (t0, t1) s, the time window the metrics are taken from
  history    (times, names): the second criterion, the whole time history sampled at `times` (s),
             error = max |x - x_ref| / max |x_ref| over those times (1 % of the peak value)
The same physical inputs go to MoorDyn (bench/moordyn_model.py translates the dict, including the
tangential-drag convention: ours is on d, MoorDyn's CdAx on pi*d).
"""
import copy
import math
import os
import tomllib

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
G = 9.80665
# Where the mooring scenario of the project lives (used when a helper has committed it).
MOORING_TOML = os.path.join(ROOT, "scenarios", "mooring_oscillating_fairlead.toml")


def towed(speed, duration):
    """Paper example 2 at fixed length 120 m: ship accelerates 0 -> speed (m/s) over 0-5 s, tows to `duration` s."""
    return {
        "name": f"towed_120m_{speed:g}",
        "environment": {"water_density": 1025.0, "gravity": G},
        "cable": {"length": 120.0, "diameter": 0.020, "mass_per_length": 1.0, "EA": 2.0e7, "EI": 20.0,
                  "cd_normal": 1.5, "cd_tangential": 0.03, "ca_normal": 1.0, "ca_tangential": 0.0,
                  "elements": 20},
        "top": {"type": "prescribed", "position": [0.0, 0.0, 0.0],
                "velocity_schedule": [[0.0, 0.0, 0.0, 0.0], [5.0, speed, 0.0, 0.0]]},
        "bottom": {"type": "body"},
        "body": {"mass": 200.0, "wet_weight": 1200.0, "drag_model": "quadratic", "cda": 0.21},
        "initial": {"method": "static"},
        "solver": {"duration": float(duration), "dt": 0.02, "output_interval": 0.1},
    }


def deep_tow(length, duration):
    """A deep-water tow for the scale benchmark (bench/scale.py): `length` m of the towed case's cable
    (2 cm, 1 kg/m, EA 2e7 N, EI 20 N m^2) with its 1200 N body, from the static start hanging straight
    down; the ship accelerates 0 -> 1 m/s over 10 s, then tows at 1 m/s for the rest of `duration` s."""
    sc = towed(1.0, duration)
    sc["name"] = f"deep_tow_{length:g}m"
    sc["cable"]["length"] = float(length)
    sc["top"]["velocity_schedule"] = [[0.0, 0.0, 0.0, 0.0], [10.0, 1.0, 0.0, 0.0]]
    sc["solver"]["output_interval"] = 0.5
    return sc


def flume(duration=12.0):
    """Paper example 1: 3.66 m cable hanging at rest, uniform 3 kn current switched on at t = 0.

    The end weight is 8.9 N in water; its mass (1.040 kg, as scenarios/paper_flume.toml) is an assumption.
    """
    return {
        "name": "flume_3p66m",
        "environment": {"water_density": 1000.0, "gravity": G, "current": [1.5433, 0.0, 0.0]},
        "cable": {"length": 3.66, "diameter": 0.00305, "mass_per_length": 0.040, "EA": 7.0e5, "EI": 0.05,
                  "cd_normal": 1.2, "cd_tangential": 0.03, "ca_normal": 1.0, "ca_tangential": 0.0,
                  "elements": 20},
        "top": {"type": "fixed", "position": [0.0, 0.0, 0.0]},
        "bottom": {"type": "body"},
        "body": {"mass": 1.040, "wet_weight": 8.9, "drag_model": "none"},
        "initial": {"method": "static", "with_current": False},
        "solver": {"duration": float(duration), "dt": 0.01, "output_interval": 0.05},
    }


def mooring(periods):
    """Mooring line with an oscillating fairlead, run for `periods` oscillation periods.

    Taken from scenarios/mooring_oscillating_fairlead.toml when it exists (its solver/duration keys are
    replaced); otherwise this stand-in: 100 m line anchored at [-80, 0, -50], fairlead at [0, 0, 0]
    oscillating 2 m surge / 1 m heave with a 12 s period, no seabed.
    """
    if os.path.exists(MOORING_TOML):
        with open(MOORING_TOML, "rb") as f:
            sc = tomllib.load(f)
        sc.setdefault("solver", {})
    else:
        sc = {
            "name": "mooring_standin",
            "environment": {"water_density": 1025.0, "gravity": G},
            "cable": {"length": 100.0, "diameter": 0.05, "mass_per_length": 8.0, "EA": 5.0e7, "EI": 50.0,
                      "cd_normal": 1.2, "cd_tangential": 0.03, "ca_normal": 1.0, "ca_tangential": 0.0,
                      "elements": 20},
            "top": {"type": "prescribed", "position": [0.0, 0.0, 0.0],
                    "oscillation_amplitude": [2.0, 0.0, 1.0], "oscillation_period": 12.0},
            "bottom": {"type": "fixed", "position": [-80.0, 0.0, -50.0]},
            "initial": {"method": "static"},
            "solver": {"dt": 0.02, "output_interval": 0.05},
        }
    period = float(sc["top"].get("oscillation_period", 10.0))
    sc["solver"]["duration"] = periods * period
    sc["solver"]["output_interval"] = min(0.05, period / 100.0)
    return sc


def all_cases(quick=False):
    """The benchmark cases: name -> case dict (shorter runs with quick=True).

    ``ours_reference`` is the (elements, dt) of our core's converged reference run (implicit), shared by
    both of our integrators since they discretise the same spatial model.
    """
    t_tow = 200.0 if quick else 400.0
    ref_tow = (20, 0.02) if quick else (40, 0.02)
    both = ("tension_top", "body_depth")
    cases = {
        "towed 1.543 m/s": {"scenario": towed(1.543, t_tow), "metrics": both,
                            "window": (t_tow - 10.0, t_tow), "ours_reference": ref_tow,
                            "history": (np.arange(5.0, t_tow + 1e-9, 5.0), both)},
        "towed 3.086 m/s": {"scenario": towed(3.086, t_tow), "metrics": both,
                            "window": (t_tow - 10.0, t_tow), "ours_reference": ref_tow,
                            "history": (np.arange(5.0, t_tow + 1e-9, 5.0), both)},
        "flume 3 kn": {"scenario": flume(12.0), "metrics": both, "window": (11.0, 12.0),
                       "ours_reference": (20, 0.005) if quick else (40, 0.002),
                       "history": (np.arange(1.0, 12.0 + 1e-9, 1.0), both)},
    }
    periods = 3 if quick else 5
    m = mooring(periods)
    p = float(m["top"].get("oscillation_period", 10.0))
    cases["mooring fairlead"] = {"scenario": m, "metrics": ("tension_top_max", "tension_top_min"),
                                 "window": ((periods - 2) * p, periods * p),
                                 "ours_reference": (20, 0.01) if quick else (40, 0.005),
                                 # the impulsive start rings the line axially (our core has no
                                 # structural damping): compare the history after it, as the extremes
                                 "history": (np.arange((periods - 2) * p, periods * p + 1e-9, 0.5),
                                             ("tension_top",))}
    return cases


def peer_inputs(scenario, seed_stretch=1.0):
    """The scenario's physical inputs in the vocabulary of the MoorDyn-v2-style decks of the other codes
    (bench/moordyn_model.py, bench/cabledyn_model.py): rho (kg/m^3), g (m/s^2), d (m), m_l (kg/m), cdt
    (tangential drag coefficient on pi*d, theirs; ours is on d), p_top (m), and the bottom point as
    (kind "Free" or "Fixed", position (m), mass (kg), volume (m^3, from the wet weight), CdA (m^2),
    Ca = added_mass / (rho V)); a body is seeded at seed_stretch times the length below the top along
    initial.direction."""
    env = scenario.get("environment", {})
    rho = float(env.get("water_density", 1025.0))
    g = float(env.get("gravity", 9.80665))
    c = scenario["cable"]
    d = float(c["diameter"])
    m_l = float(c["mass_per_length"]) if "mass_per_length" in c else float(c["density"]) * math.pi * d * d / 4
    cdt = float(c.get("cd_tangential", 0.01))
    if c.get("cd_tangential_basis", "diameter") == "diameter":
        cdt = cdt / math.pi
    p_top = np.array(scenario["top"].get("position", [0.0, 0.0, 0.0]), float)
    bot = scenario["bottom"]
    if bot["type"] == "body":
        b = scenario["body"]
        mass = float(b["mass"])
        vol = float(b["volume"]) if "volume" in b else (mass - float(b["wet_weight"]) / g) / rho
        cda = float(b.get("cda", 0.0)) if b.get("drag_model", "quadratic") == "quadratic" else 0.0
        ca = float(b.get("added_mass", 0.0)) / (rho * vol) if vol > 0 else 0.0
        direction = np.array(scenario.get("initial", {}).get("direction", [0.0, 0.0, -1.0]), float)
        p0 = p_top + seed_stretch * float(c["length"]) * direction / np.linalg.norm(direction)
        bottom = ("Free", p0, mass, vol, cda, ca)
    elif bot["type"] == "fixed":
        bottom = ("Fixed", np.array(bot["position"], float), 0.0, 0.0, 0.0, 0.0)
    else:
        raise ValueError(f"bottom.type {bot['type']!r} not translated to the other codes")
    return {"rho": rho, "g": g, "d": d, "m_l": m_l, "cdt": cdt, "p_top": p_top, "bottom": bottom}


def point_rows(points):
    """POINTS table rows "ID Type X Y Z Mass Volume CdA Ca" of (kind, position, mass, volume, CdA, Ca) tuples."""
    return [f"{i} {kind} " + " ".join(repr(float(v)) for v in (*p, mass, vol, cda, ca))
            for i, (kind, p, mass, vol, cda, ca) in enumerate(points, 1)]


def with_settings(scenario, elements, dt, integrator=None):
    """A copy of `scenario` with cable.elements, solver.dt (s) and optionally solver.integrator set."""
    sc = copy.deepcopy(scenario)
    sc["cable"]["elements"] = int(elements)
    sc["solver"]["dt"] = float(dt)
    # Simulation.run steps at most one output interval at a time: never let it cap the step size
    sc["solver"]["output_interval"] = max(float(sc["solver"].get("output_interval", 0.1)), float(dt))
    if integrator is not None:
        sc["solver"]["integrator"] = integrator
    return sc


def shipped_settings(path, length):
    """(elements, dt s, integrator) of the scenario file `path` for its cable at `length` m: the element
    count its element length gives (winch.element_length, the length of the elements payout inserts;
    by default cable.length / cable.elements), its solver.dt and solver.integrator."""
    import cable_core
    sc = cable_core.load_scenario(path)
    return round(length / sc.winch.element_length), sc.solver.dt, sc.solver.integrator


def measure(t, tension_top, body_depth, window):
    """Figures of merit over the time window (t0, t1): means of top tension (N) and body depth (m), and
    the extremes of the top tension (N)."""
    t = np.asarray(t)
    sel = (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)
    if not np.any(sel):
        raise ValueError(f"no samples in window {window}")
    tt = np.asarray(tension_top)[sel]
    out = {"tension_top": float(np.mean(tt)), "tension_top_max": float(np.max(tt)),
           "tension_top_min": float(np.min(tt))}
    if body_depth is not None:
        out["body_depth"] = float(np.mean(np.asarray(body_depth)[sel]))
    return out


def sample_history(t, series, times):
    """`series` (name -> array over t) linearly interpolated at `times` (s)."""
    return {k: np.interp(times, t, v) for k, v in series.items() if v is not None}


def history_errors(values, reference, metrics):
    """max |v - ref| / max |ref| over the sampled times, per metric, and their maximum ('max')."""
    errs = {m: float(np.max(np.abs(values[m] - reference[m])) / np.max(np.abs(reference[m])))
            for m in metrics}
    errs["max"] = max(errs.values())
    return errs


def rel_errors(values, reference, metrics):
    """Relative errors |v - ref| / |ref| per metric, and their maximum (key 'max')."""
    errs = {m: abs(values[m] - reference[m]) / abs(reference[m]) for m in metrics}
    errs["max"] = max(errs.values())
    return errs


def top_motion(scenario, t):
    """Top-end position (m) at time t (s) of a fixed or prescribed top: start position + integral of the
    piecewise-linear velocity schedule (held beyond its ends) + amplitude * sin(2 pi t / period)."""
    top = scenario["top"]
    p = np.array(top.get("position", [0.0, 0.0, 0.0]), float)
    if top["type"] != "prescribed":
        return p
    sched = np.array(top.get("velocity_schedule", []), float).reshape(-1, 4)
    if len(sched):
        ts, vs = sched[:, 0], sched[:, 1:]
        if t <= ts[0]:
            p = p + vs[0] * t
        else:
            p = p + vs[0] * max(ts[0], 0.0)
            for i in range(len(ts) - 1):
                a, b = ts[i], min(ts[i + 1], t)
                if b <= a:
                    break
                va = vs[i]
                vb = vs[i] + (vs[i + 1] - vs[i]) * (b - a) / (ts[i + 1] - ts[i])
                p = p + 0.5 * (va + vb) * (b - a)
            if t > ts[-1]:
                p = p + vs[-1] * (t - ts[-1])
    amp = np.array(top.get("oscillation_amplitude", [0.0, 0.0, 0.0]), float)
    period = float(top.get("oscillation_period", 10.0))
    return p + amp * math.sin(2.0 * math.pi * t / period)
