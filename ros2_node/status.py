"""The node's /diagnostics verdict from plain facts (no ROS; unit-tested in tests/test_ros_parts.py).

Levels as in diagnostic_msgs/DiagnosticStatus: 0 OK, 1 WARN, 2 ERROR, 3 STALE. ERROR: the solver
diverged. STALE: nothing is advancing because of the clock (waiting for the first /clock, or /clock
stalled or paused). WARN, every reason that applies joined with "; ": behind the clock, catching up or
dropping time, ship commands timed out, inputs rejected (non-finite or out of range), reel-in stopped,
cable slack, a snap load since the last report. OK: "running".
"""

from __future__ import annotations

from dataclasses import dataclass

OK, WARN, ERROR, STALE = 0, 1, 2, 3


@dataclass
class Facts:
    """What one diagnostics window saw; times in s, lengths in m, forces in N."""
    failure: str | None = None          # solver divergence text
    waiting_for_clock: bool = False
    clock_stalled_s: float | None = None   # steady seconds without a /clock advance, if stalled
    behind: bool = False                # overruns / tracking below 90 % / lag beyond a period
    lag_s: float = 0.0
    catching_up: bool = False
    dropped_s: float = 0.0              # time dropped in this window
    command_timeout: bool = False
    cmd_age_s: float | None = None
    rejected: dict | None = None        # topic -> reason of inputs rejected in this window
    reel_in_blocked: bool = False
    slack_length: float = 0.0
    slack_fraction: float = 0.0
    snap: tuple | None = None           # (tension N, time s) of a snap load new in this window


def verdict(f: Facts) -> tuple[int, str]:
    """(level, message) for the facts."""
    if f.failure is not None:
        return ERROR, f"solver diverged: {f.failure}; call ~/reset"
    if f.waiting_for_clock:
        return STALE, "waiting for /clock (use_sim_time)"
    if f.clock_stalled_s is not None:
        return STALE, f"/clock stalled or paused: no advance for {f.clock_stalled_s:.1f} s"
    reasons = []
    if f.dropped_s > 0:
        reasons.append(f"solver cannot keep up with the clock: {f.dropped_s:.3g} s dropped")
    elif f.behind or f.catching_up:
        reasons.append(f"solver cannot keep up with the clock: {f.lag_s:.3g} s behind"
                       + (", catching up in coarse steps" if f.catching_up else ""))
    if f.command_timeout:
        age = "" if f.cmd_age_s is None else f" (last {f.cmd_age_s:.1f} s ago)"
        reasons.append(f"ship commands stale{age}")
    for topic, why in sorted((f.rejected or {}).items()):
        reasons.append(f"rejected {topic}: {why}")
    if f.reel_in_blocked:
        reasons.append("reel-in stopped at winch.min_length")
    if f.slack_length > 0:
        reasons.append(f"cable slack: {f.slack_length:.3g} m ({100 * f.slack_fraction:.3g} % of its length)")
    if f.snap is not None:
        reasons.append(f"snap load {f.snap[0]:.4g} N at t = {f.snap[1]:.4g} s")
    if reasons:
        return WARN, "; ".join(reasons)
    return OK, "running"
