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


def monitored_outputs(model: CableModel, q, ev) -> dict:
    """The outputs RunMonitor observes after every internal step (monitor.EXTREME_OUTPUTS; names and
    units in OUTPUT_UNITS) from the model's evaluation ev of positions q: the few of compute_outputs
    the monitor needs, without the rest's cost."""
    # force the cable exerts on an end attachment: the cable's generalized force (inertia included)
    # on the end node, i.e. the end reaction of the weak form (eq. 19)
    force_top, force_bottom = ev.end_forces
    tension = ev.tension
    tension_min = float(np.minimum.reduce(tension))     # (ndarray.min's reduction, without its wrapper)
    # the unstretched elements' length (axial.py: T = 0 iff strain <= 0); none if the least tension is positive
    slack_length = 0.0 if tension_min > 0.0 else float(model.L[tension <= 0.0].sum())
    return {"tension_top": math.hypot(*force_top.tolist()), "tension_bottom": math.hypot(*force_bottom.tolist()),
            "tension_min": tension_min, "tension_max": float(np.maximum.reduce(tension)),
            "body_depth": -float(q[-1, 2]), "slack_length": slack_length}


def compute_outputs(model: CableModel, q, v, acc, t, ship_velocity, payout_rate, payout_rate_actual,
                    ev=None) -> dict:
    """The output dict (names and units in OUTPUT_UNITS) of state (q, v, acc) at time t with the
    commanded and the actual payout rate (m/s); ``ev`` is the model's evaluation of that state if
    already at hand."""
    if ev is None:
        ev = model.evaluate(q, v, acc, t)
    m = monitored_outputs(model, q, ev)
    force_top = ev.end_forces[0]
    top, bottom = q[0], q[-1]
    slack_length = m["slack_length"]
    lowest = int(np.argmin(ev.tension))
    return {
        "time": float(t),
        "tension_top": m["tension_top"],
        "force_top_x": float(force_top[0]), "force_top_y": float(force_top[1]),
        "force_top_z": float(force_top[2]),
        "tension_bottom": m["tension_bottom"],
        "tension_min": m["tension_min"], "tension_max": m["tension_max"],
        "top_x": float(top[0]), "top_y": float(top[1]), "top_z": float(top[2]),
        "body_x": float(bottom[0]), "body_y": float(bottom[1]), "body_z": float(bottom[2]),
        "body_depth": m["body_depth"],
        "layback": math.hypot(bottom[0] - top[0], bottom[1] - top[1]),
        "cable_length": float(model.L.sum()),
        "n_nodes": float(model.n_nodes),
        "payout_rate": float(payout_rate),
        "payout_rate_actual": float(payout_rate_actual),
        "ship_vx": float(ship_velocity[0]), "ship_vy": float(ship_velocity[1]),
        "ship_vz": float(ship_velocity[2]),
        "twist_torque": float(ev.torque),
        "slack_length": slack_length,
        "slack_fraction": slack_length / float(model.L.sum()),
        "tension_min_s": float(model.L[:lowest].sum() + 0.5 * model.L[lowest]),
        **(model.seabed_contact(q, v) if model.seabed is not None else {}),
    }
