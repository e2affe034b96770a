"""The node's input time line: commands placed at their own ROS times, replayed as the physics advances.

No ROS here (unit-tested in tests/test_ros_parts.py). Every accepted input becomes an event at a time t
on the node's ROS clock: a stamped message (``TwistStamped``, ``Odometry``) at its header stamp, an
unstamped one (``Twist``, ``Float64``) at the node-clock time it was received. The simulation asks for
the ship's motion over a step [ta, tb] of ROS time; the events inside the step split it into pieces, so
the pose reached at tb is the commanded one however late the node computes the step (a node that falls
behind replays the same commands and ends up on the same track).

Command time-out, also in ROS time: ``timeout`` s after the last ship command (cmd_vel or odom), the ship
decelerates at ``decel`` (m/s^2, speed magnitude) and ``yaw_decel`` (rad/s^2) to rest under
``action = "stop"``, or keeps the last twist under ``"hold"``; a payout command older than ``timeout``
is zeroed under "stop".
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from .kinematics import ShipState


@dataclass(order=True)
class Event:
    """One input at ROS time ``t`` (s): kind 'twist' (linear, angular: ship-frame arrays), 'odom'
    (position, quaternion (w, x, y, z), linear, angular) or 'payout' (rate, m/s)."""
    t: float
    seq: int
    kind: str = field(compare=False)
    data: tuple = field(compare=False)


class CommandTimeline:
    """Pending input events and the command state in force at the simulation's ROS time.

    A fresh odometry (younger than ``timeout``) takes precedence over cmd_vel; when it goes stale a fresh
    cmd_vel takes over, else the time-out applies.
    """

    def __init__(self, timeout: float, action: str, decel: float, yaw_decel: float):
        self.timeout, self.action = float(timeout), action
        self.decel, self.yaw_decel = float(decel), float(yaw_decel)
        self.events: list[Event] = []
        self._seq = 0
        self.clear()

    def clear(self) -> None:
        """Forget every command (reset): at rest, no source."""
        self.events.clear()
        self.linear, self.angular = np.zeros(3), np.zeros(3)
        self.payout = 0.0
        self.payout_time = None
        self._last = {"cmd_vel": None, "odom": None}   # kind -> (t, linear, angular) of the last one applied
        self.source = "none"                           # 'none', 'cmd_vel', 'odom', 'timeout'
        self.odom_target = None                        # (position, quaternion) of the last odometry

    def rebase(self, now: float) -> None:
        """A new time line (the clock jumped backwards): drop pending events, the last commands count
        as given at ``now``."""
        self.events.clear()
        for kind, last in self._last.items():
            if last is not None:
                self._last[kind] = (now, *last[1:])
        if self.payout_time is not None:
            self.payout_time = now

    def add(self, t: float, kind: str, *data) -> None:
        """Queue an input at ROS time t (events at equal times keep their arrival order)."""
        self._seq += 1
        bisect.insort(self.events, Event(float(t), self._seq, kind, data))

    def last_time(self, kind: str):
        """ROS time of the last applied 'cmd_vel' or 'odom' command (None if none yet)."""
        last = self._last[kind]
        return None if last is None else last[0]

    def next_time(self, after: float) -> float:
        """ROS time of the next change of the motion after ``after``: an event or a time-out (inf if none)."""
        times = [e.t for e in self.events[:1] if e.t > after]
        times += [last[0] + self.timeout for last in self._last.values()
                  if last is not None and last[0] + self.timeout > after]
        return min(times, default=math.inf)

    def apply_due(self, now: float) -> bool:
        """Apply every event at or before ``now`` and choose the source; True when odometry arrived
        (its pose is then in ``odom_target``)."""
        got_odom = False
        while self.events and self.events[0].t <= now:
            e = self.events.pop(0)
            if e.kind == "payout":
                self.payout, self.payout_time = float(e.data[0]), e.t
                continue
            if e.kind == "odom":
                self.odom_target = (np.asarray(e.data[0], float), np.asarray(e.data[1], float))
                e.data = e.data[2:]
                got_odom = True
            self._last[e.kind] = (e.t, np.asarray(e.data[0], float), np.asarray(e.data[1], float))
        for kind in ("odom", "cmd_vel"):
            last = self._last[kind]
            if last is not None and not self._stale(last[0], now):
                self.source = kind
                self.linear, self.angular = last[1].copy(), last[2].copy()
                break
        else:
            if self.source != "none":
                self.source = "timeout"
        if self.action == "stop" and self.payout_time is not None and self._stale(self.payout_time, now):
            self.payout = 0.0
        return got_odom

    def _stale(self, t_command: float, now: float) -> bool:
        return now - t_command >= self.timeout - 1e-12

    def decelerating(self) -> bool:
        return (self.source == "timeout" and self.action == "stop"
                and bool(np.any(self.linear) or np.any(self.angular)))

    def decelerate(self, dt: float) -> None:
        """Reduce speed and yaw rate towards rest over dt (while timed out under action 'stop')."""
        if not self.decelerating():
            return
        speed = float(np.linalg.norm(self.linear))
        if speed > 0.0:
            self.linear = self.linear * (max(speed - self.decel * dt, 0.0) / speed)
        rate = float(np.linalg.norm(self.angular))
        if rate > 0.0:
            self.angular = self.angular * (max(rate - self.yaw_decel * dt, 0.0) / rate)


def advance_ship(ship: ShipState, commands: CommandTimeline, ta: float, tb: float,
                 max_piece: float, on_odom=None) -> float:
    """Move ``ship`` from ROS time ta to tb under the commands; returns the mean payout rate (m/s).

    The interval is cut at every event and at the time-out, and into pieces no longer than
    ``max_piece`` s (each piece at its mid-interval twist, which is exact for a constant deceleration;
    a turn is integrated to the midpoint rule's accuracy whatever the lengths of the calls). Odometry poses are handed to ``ship.set_target`` when they become due
    (``on_odom(error_m)`` is then called with the position error).
    """
    t, payout_integral = ta, 0.0
    while t < tb - 1e-12:
        if commands.apply_due(t):
            error = ship.set_target(*commands.odom_target)
            if on_odom is not None:
                on_odom(error)
        end = min(tb, commands.next_time(t), t + max_piece)
        h = end - t
        if commands.decelerating():
            commands.decelerate(0.5 * h)
            ship.linear, ship.angular = commands.linear, commands.angular
            ship.advance(*ship.predict(h), h)
            commands.decelerate(0.5 * h)
        else:
            ship.linear, ship.angular = commands.linear, commands.angular
            ship.advance(*ship.predict(h), h)
        payout_integral += commands.payout * h
        t = end
    if commands.apply_due(tb):
        error = ship.set_target(*commands.odom_target)
        if on_odom is not None:
            on_odom(error)
    ship.linear, ship.angular = commands.linear, commands.angular
    return payout_integral / (tb - ta) if tb > ta else commands.payout
