"""End conditions: prescribed motion of fixed / ship (fairlead) ends, and the towed body at the bottom end."""
from __future__ import annotations

import bisect
import math
from typing import NamedTuple

import numpy as np

from .hydro import quadratic, wet_fraction

# Relative speed (m/s) below which the constant-force body drag is smoothed out (keeps it differentiable).
CONSTANT_DRAG_FADE = 0.05


class Schedule:
    """A schedule table rows[:, 0] = time, rows[:, 1:] = values, interpolated linearly and held beyond
    its ends; it keeps its last look-up (a step asks for the value at its end, and the next step for the
    same time at its start)."""

    def __init__(self, rows: np.ndarray):
        self.rows = rows
        self._times = rows[:, 0].tolist()
        self._slopes = rows[1:, 1:] - rows[:-1, 1:]     # value change over each interval
        self._last = (math.nan, None)       # (time s, value)

    def at(self, t: float) -> np.ndarray:
        """The values at time t (s), a new array."""
        if t != self._last[0]:
            self._last = (t, self._interpolate(t))
        return self._last[1].copy()

    def rate(self, t: float) -> np.ndarray:
        """The values' rate of change at time t (s; per second): right-sided at the breakpoints, zero
        before the first and from the last."""
        times = self._times
        if len(times) < 2 or not times[0] <= t < times[-1]:
            return np.zeros(self.rows.shape[1] - 1)
        i = bisect.bisect_right(times, t) - 1
        return self._slopes[i] / (times[i + 1] - times[i])

    def _interpolate(self, t: float) -> np.ndarray:
        rows, times = self.rows, self._times
        if not times:
            return np.zeros(rows.shape[1] - 1)
        if t <= times[0]:
            return rows[0, 1:].copy()
        if t >= times[-1]:
            return rows[-1, 1:].copy()
        i = bisect.bisect_right(times, t) - 1
        return rows[i, 1:] + (t - times[i]) / (times[i + 1] - times[i]) * self._slopes[i]


class EndMotion:
    """World-frame motion of a 'fixed' or 'prescribed' end (m, m/s).

    position(t) = base + integral of the commanded velocity from base_time to t (trapezoidal) +
    A sin(2 pi (t - t0) / period); the commanded velocity is the velocity schedule, or the input set by
    ``set_velocity`` (held, or linear in time from when it was set). ``advance`` moves (base, base_time) along.
    """

    def __init__(self, spec, t0: float):
        self.prescribed = spec.type == "prescribed"
        self.base = np.array(spec.position, dtype=float)
        self.schedule = Schedule(np.asarray(spec.velocity_schedule, dtype=float).reshape(-1, 4) if self.prescribed
                                 else np.zeros((0, 4)))
        self.amplitude = np.array(spec.oscillation_amplitude if self.prescribed else (0.0, 0.0, 0.0), float)
        self.omega = 2.0 * np.pi / spec.oscillation_period if self.prescribed else 0.0
        self.oscillates = bool(np.any(self.amplitude != 0.0))
        self.commanded: np.ndarray | None = None       # set_inputs override of the schedule (m/s) ...
        self.commanded_slope = np.zeros(3)              # ... changing at this rate (m/s^2) ...
        self.commanded_time = float(t0)                 # ... from this time (s)
        # the oscillation is measured from t0 so the end starts at its given position
        self.t0 = float(t0)
        self.base_time = float(t0)

    def set_velocity(self, v, t: float, slope=(0.0, 0.0, 0.0)) -> None:
        """Override the velocity schedule from time t (s) on with the commanded velocity v (m/s),
        changing linearly at ``slope`` (m/s^2; zero: held)."""
        self.commanded = np.array(v, dtype=float)
        self.commanded_slope = np.array(slope, dtype=float)
        self.commanded_time = float(t)

    def commanded_velocity(self, t: float) -> np.ndarray:
        """Velocity of the integrated (non-oscillating) part at time t (m/s)."""
        if self.commanded is not None:
            return self.commanded + self.commanded_slope * (t - self.commanded_time)
        return self.schedule.at(t)

    def _travel(self, t: float) -> np.ndarray:
        """Integral of the commanded velocity from base_time to t (trapezoidal: exact for a held
        input and within a linear piece of the schedule)."""
        return 0.5 * (t - self.base_time) * (self.commanded_velocity(self.base_time) + self.commanded_velocity(t))

    def position(self, t: float) -> np.ndarray:
        """Position at time t (s), m: a new array."""
        if not self.prescribed:
            return self.base.copy()
        p = self.base + self._travel(t) if t != self.base_time else self.base.copy()
        return p + self.amplitude * math.sin(self.omega * (t - self.t0)) if self.oscillates else p

    def velocity(self, t: float) -> np.ndarray:
        """Velocity at time t (s), m/s: a new array."""
        if not self.prescribed:
            return np.zeros(3)
        v = self.commanded_velocity(t)
        return v + self.amplitude * (self.omega * math.cos(self.omega * (t - self.t0))) if self.oscillates else v

    def acceleration(self, t: float) -> np.ndarray:
        """Acceleration at time t (m/s^2): the schedule's or the input's slope plus the oscillation's;
        right-sided at schedule breakpoints."""
        acc = -self.amplitude * self.omega**2 * np.sin(self.omega * (t - self.t0))
        if self.commanded is not None:
            return acc + self.commanded_slope
        return acc + self.schedule.rate(t)

    def advance(self, t: float, h: float) -> None:
        """Move the integrated position from t (= base_time) to t + h."""
        if self.prescribed:
            self.base = self.base + self._travel(t + h)
            self.base_time = t + h


# the end types whose motion is prescribed (a position, fixed or moving); "free" and "body" ends move freely
PRESCRIBED_TYPES = ("fixed", "prescribed")


def prescribed_nodes(top_prescribed: bool, bottom_prescribed: bool, n_nodes: int) -> tuple[int, ...]:
    """The indices of the prescribed nodes of a cable of n_nodes nodes (node 0 the top end, n_nodes - 1
    the bottom end), top first: the one rule of the model (CableModel.prescribed_nodes) and the end
    motions (EndMotions.kinematics)."""
    return tuple(node for node, fixed in ((0, top_prescribed), (n_nodes - 1, bottom_prescribed)) if fixed)


class EndKinematics(NamedTuple):
    """The prescribed nodes' motion at one time, as the integrators take it: node indices (k,) int64,
    positions (k, 3) m, velocities (k, 3) m/s and accelerations (k, 3) m/s^2 (None unless asked for)."""
    nodes: np.ndarray
    q: np.ndarray
    v: np.ndarray
    acc: np.ndarray | None = None


class EndMotions:
    """The motions of the top and bottom ends of scenario ``sc`` (EndMotion, or None for a free end or a
    body), owned by the Simulation: it commands and advances them, snapshots them with its state, and
    hands their kinematics to the integrators as data (``kinematics``)."""

    # what state() gives and restore() takes back of each moving end: attribute -> shape (a float: ());
    # UNSET: the attributes that are None while no input is set
    STATE = {"base": (3,), "base_time": (), "commanded": (3,), "commanded_slope": (3,), "commanded_time": ()}
    UNSET = ("commanded",)

    def __init__(self, sc):
        t0 = sc.solver.t_start
        self.top = EndMotion(sc.top, t0) if sc.top.type in PRESCRIBED_TYPES else None
        self.bottom = EndMotion(sc.bottom, t0) if sc.bottom.type in PRESCRIBED_TYPES else None
        named = [(name, motion) for name, motion in (("top", self.top), ("bottom", self.bottom)) if motion is not None]
        self._motions = tuple(motion for _, motion in named)
        # (motion, ((state key, attribute), ...)) for state() and restore()
        self._fields = tuple((motion, self.state_keys(name)) for name, motion in named)
        self._nodes = {}                    # node count -> the prescribed nodes (int64 array)

    @classmethod
    def state_keys(cls, name: str) -> tuple[tuple[str, str], ...]:
        """((state key, attribute), ...) of end `name` ("top" or "bottom") in state(): "top_base", ..."""
        return tuple((f"{name}_{key}", key) for key in cls.STATE)

    def kinematics(self, t: float, n_nodes: int, acceleration: bool = False) -> EndKinematics:
        """The prescribed nodes' positions and velocities (and accelerations if asked) at time t (s), for
        a cable of n_nodes nodes (node 0 the top end, n_nodes - 1 the bottom end)."""
        nodes = self._nodes.get(n_nodes)
        if nodes is None:
            nodes = self._nodes[n_nodes] = np.array(
                prescribed_nodes(self.top is not None, self.bottom is not None, n_nodes), dtype=np.int64)
        motions = self._motions
        if len(motions) == 1:           # (the usual case, without stacking)
            motion, = motions
            return EndKinematics(nodes, motion.position(t).reshape(1, 3), motion.velocity(t).reshape(1, 3),
                                 motion.acceleration(t).reshape(1, 3) if acceleration else None)
        q = np.array([motion.position(t) for motion in motions]).reshape(-1, 3)
        v = np.array([motion.velocity(t) for motion in motions]).reshape(-1, 3)
        acc = np.array([motion.acceleration(t) for motion in motions]).reshape(-1, 3) if acceleration else None
        return EndKinematics(nodes, q, v, acc)

    def advance(self, t: float, h: float) -> None:
        """Move the integrated positions from t to t + h (EndMotion.advance)."""
        for motion in self._motions:
            motion.advance(t, h)

    def state(self) -> dict:
        """The motions' state by reference ("top_base", ... for each of STATE; a step replaces these
        arrays, never writes into them): what restore() takes back."""
        return {field: getattr(motion, key) for motion, fields in self._fields for field, key in fields}

    def restore(self, d: dict) -> None:
        """Take back a state() (its arrays as they are: copy them first if they may change)."""
        for motion, fields in self._fields:
            for field, key in fields:
                setattr(motion, key, d[field])


class TowedBody:
    """Point body at the bottom end: mass, added mass, wet weight, drag and thrust (world frame, SI)."""

    def __init__(self, spec, water_density: float, gravity: float):
        self.mass = spec.mass + spec.added_mass                     # kg (inertia incl. added mass)
        self.weight = np.array([0.0, 0.0, -spec.wet_weight])        # N, in water
        self.buoyancy = water_density * spec.volume * gravity       # N, lost above the water
        # height (m) over which the body leaves the water: its volume's sphere diameter, at least 0.1 m
        self.size = max((6.0 * spec.volume / math.pi) ** (1.0 / 3.0), 0.1)
        self.thrust = np.array(spec.thrust, dtype=float)            # N
        self.model = spec.drag_model
        self.half_rho_cda = 0.5 * water_density * spec.cda          # kg/m
        self.drag_force = spec.drag_force                           # N

    def force(self, v_rel: np.ndarray, z: float):
        """Total external force on the body (N) at height z (m), its derivative with respect to the
        body velocity and d(force_z)/dz (above the water the body has no buoyancy and no drag; its
        added mass is kept)."""
        wet, dwet_dz = wet_fraction(z, self.size)
        wet, dwet_dz = float(wet), float(dwet_dz)
        if self.model == "quadratic":
            q, J = quadratic(v_rel)
            drag, d_dv = self.half_rho_cda * q, -self.half_rho_cda * J
        elif self.model == "constant":
            speed = np.sqrt(v_rel @ v_rel + CONSTANT_DRAG_FADE**2)
            drag = self.drag_force * v_rel / speed
            d_dv = -self.drag_force * (np.eye(3) / speed - np.outer(v_rel, v_rel) / speed**3)
        else:
            drag, d_dv = np.zeros(3), np.zeros((3, 3))
        lift = np.array([0.0, 0.0, -(1.0 - wet) * self.buoyancy])
        return self.weight + lift + self.thrust + wet * drag, wet * d_dv, self.buoyancy * dwet_dz
