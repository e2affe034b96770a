"""What a run went through, observed after every internal solver step: the extremes of the key outputs
and the log of slack and snap events (docs/model.md, "Axial law and slack").

A slack event starts at the first step with a slack element (tension <= 0, i.e. strain <= 0) and ends
at the first step with none. Its snap tension is the peak line tension, max(tension_max, tension_top,
tension_bottom), from the end of the event over the next SNAP_WINDOW seconds (or until the next event
starts): the load of the line snapping taut again.
"""
from __future__ import annotations

import math

SNAP_WINDOW = 5.0          # s after a slack event in which its snap (peak re-tensioning) load is sought
EXTREME_OUTPUTS = ("tension_top", "tension_bottom", "tension_min", "tension_max", "body_depth", "slack_length")


def line_tension_peak(outputs: dict) -> float:
    """The largest tension anywhere on the line (N): the element tensions' maximum or an end reaction."""
    return max(outputs["tension_max"], outputs["tension_top"], outputs["tension_bottom"])


class RunMonitor:
    """Extremes over every observed step (``extremes[name]`` = {"min", "time_of_min", "max",
    "time_of_max"}) and ``slack_events``, a list of {"start", "end", "max_slack_length",
    "snap_tension", "time_of_snap"} (s, s or None while slack, m, N or None, s or None)."""

    def __init__(self):
        self.extremes: dict[str, dict] = {}
        self.slack_events: list[dict] = []
        self._snap_until = -math.inf

    def observe(self, t: float, outputs: dict) -> None:
        """Take the outputs (OUTPUT_UNITS) of the state reached at time t (s)."""
        for name in EXTREME_OUTPUTS:
            value = outputs[name]
            e = self.extremes.get(name)
            if e is None:
                self.extremes[name] = {"min": value, "time_of_min": t, "max": value, "time_of_max": t}
                continue
            if value < e["min"]:
                e["min"], e["time_of_min"] = value, t
            if value > e["max"]:
                e["max"], e["time_of_max"] = value, t
        slack = outputs["slack_length"] > 0.0
        event = self.slack_events[-1] if self.slack_events else None
        if slack:
            if event is None or event["end"] is not None:
                event = {"start": t, "end": None, "max_slack_length": 0.0, "snap_tension": None,
                         "time_of_snap": None}
                self.slack_events.append(event)
                self._snap_until = -math.inf
            event["max_slack_length"] = max(event["max_slack_length"], outputs["slack_length"])
            return
        if event is not None and event["end"] is None:
            event["end"] = t
            self._snap_until = t + SNAP_WINDOW
        if event is not None and t <= self._snap_until:
            peak = line_tension_peak(outputs)
            if event["snap_tension"] is None or peak > event["snap_tension"]:
                event["snap_tension"], event["time_of_snap"] = peak, t
