"""The outputs of a cable state, shared by the dynamic simulation (simulation.py) and the statics
(static.py): names and units (OUTPUT_UNITS), the full dict, and the few the run monitor reads after
every internal step."""
from __future__ import annotations

import math

import numpy as np

from .model import CableModel

OUTPUT_UNITS = {
    "time": "s",
    "tension_top": "N", "force_top_x": "N", "force_top_y": "N", "force_top_z": "N",
    "tension_bottom": "N", "tension_min": "N", "tension_max": "N",
    "top_x": "m", "top_y": "m", "top_z": "m",
    "body_x": "m", "body_y": "m", "body_z": "m", "body_depth": "m",
    "layback": "m", "cable_length": "m", "n_nodes": "-",
    "payout_rate": "m/s", "payout_rate_actual": "m/s", "ship_vx": "m/s", "ship_vy": "m/s", "ship_vz": "m/s",
    "twist_torque": "N m",
    "slack_length": "m", "slack_fraction": "-", "tension_min_s": "m",
    # only with a [seabed] (SEABED_OUTPUTS; touchdown NaN while the cable does not touch it):
    "touchdown_x": "m", "touchdown_y": "m", "grounded_length": "m", "seabed_force_total": "N",
    "body_altitude": "m",
}
SEABED_OUTPUTS = ("touchdown_x", "touchdown_y", "grounded_length", "seabed_force_total", "body_altitude")


def tension_range(tension: np.ndarray) -> tuple[float, float]:
    """The least and the greatest element tension (N) of ``tension``, to the bit those of numpy's
    reductions np.minimum.reduce and np.maximum.reduce: through a list (a third of their cost at a few
    dozen elements) where that cannot differ, i.e. all finite and neither extreme zero (the one value
    whose sign the reductions may pick otherwise among equal ones); else the reductions."""
    values = tension.tolist()
    least, greatest = min(values), max(values)
    total = sum(values)
    if total - total == 0.0 and least != 0.0 and greatest != 0.0:    # (inf or NaN make total - total NaN)
        return least, greatest
    return float(np.minimum.reduce(tension)), float(np.maximum.reduce(tension))


def monitored_outputs(model: CableModel, q, ev) -> dict:
    """The outputs RunMonitor observes after every internal step (monitor.EXTREME_OUTPUTS; names and
    units in OUTPUT_UNITS) from the model's evaluation ev of positions q: the few of compute_outputs
    the monitor needs, without the rest's cost."""
    # force the cable exerts on an end attachment: the cable's generalized force (inertia included)
    # on the end node, i.e. the end reaction of the weak form (eq. 19)
    force_top, force_bottom = ev.end_forces
    tension = ev.tension
    tension_min, tension_max = tension_range(tension)
    # the unstretched elements' length (axial.py: T = 0 iff strain <= 0); none if the least tension is positive
    slack_length = 0.0 if tension_min > 0.0 else float(model.L[tension <= 0.0].sum())
    return {"tension_top": math.hypot(*force_top.tolist()), "tension_bottom": math.hypot(*force_bottom.tolist()),
            "tension_min": tension_min, "tension_max": tension_max,
            "body_depth": -float(q[-1, 2]), "slack_length": slack_length}


def compute_outputs(model: CableModel, q, v, acc, t, ship_velocity, payout_rate, payout_rate_actual,
                    ev=None) -> dict:
    """The output dict (names and units in OUTPUT_UNITS) of state (q, v, acc) at time t with the ship's
    velocity (a float array (3,), m/s) and the commanded and the actual payout rate (m/s); ``ev`` is the
    model's evaluation of that state if already at hand."""
    if ev is None:
        ev = model.evaluate(q, v, acc, t)
    return with_inputs(state_outputs(model, q, v, ev), t, ship_velocity, payout_rate, payout_rate_actual)


def state_outputs(model: CableModel, q, v, ev) -> dict:
    """compute_outputs' dict without time and the inputs (time, payout_rate, payout_rate_actual, ship_vx,
    ship_vy, ship_vz: None, in their places; see with_inputs): the outputs of the state (q, v) alone, from the model's evaluation ev of it, which a
    Simulation computes once per state."""
    m = monitored_outputs(model, q, ev)
    fx, fy, fz = ev.end_forces[0].tolist()      # (Python floats, exact)
    tx, ty, tz = q[0].tolist()
    bx, by, bz = q[-1].tolist()
    L, length = model.L, model.length           # (model.length: float(L.sum()), set with L)
    slack_length = m["slack_length"]
    lowest = int(ev.tension.argmin())
    return {
        "time": None,
        "tension_top": m["tension_top"], "force_top_x": fx, "force_top_y": fy, "force_top_z": fz,
        "tension_bottom": m["tension_bottom"],
        "tension_min": m["tension_min"], "tension_max": m["tension_max"],
        "top_x": tx, "top_y": ty, "top_z": tz,
        "body_x": bx, "body_y": by, "body_z": bz,
        "body_depth": m["body_depth"],
        "layback": math.hypot(bx - tx, by - ty),
        "cable_length": length,
        "n_nodes": float(model.n_nodes),
        "payout_rate": None, "payout_rate_actual": None, "ship_vx": None, "ship_vy": None, "ship_vz": None,
        "twist_torque": float(ev.torque),
        "slack_length": slack_length,
        "slack_fraction": slack_length / length,
        "tension_min_s": float(np.add.reduce(L[:lowest]) + 0.5 * L[lowest]),    # (ndarray.sum's reduction)
        **(model.seabed_contact(q, v) if model.seabed is not None else {}),
    }


def with_inputs(state: dict, t, ship_velocity, payout_rate, payout_rate_actual) -> dict:
    """A new dict: the state_outputs ``state`` with time t (s) and the inputs filled in, the ship's velocity a float array (3,) in m/s, the commanded and the actual payout rate in m/s."""
    out = state.copy()
    out["time"], out["payout_rate"], out["payout_rate_actual"] = float(t), float(payout_rate), \
        float(payout_rate_actual)
    out["ship_vx"], out["ship_vy"], out["ship_vz"] = ship_velocity.tolist()
    return out
