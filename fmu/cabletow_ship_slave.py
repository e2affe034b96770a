"""pythonfmu slave ``ShipSurge``: example 1-DOF ship surge model to couple with the CableTow FMU.

    (mass) du/dt = thrust - resistance_coefficient * u * |u| + tow_force_x ,   dx/dt = u

u is the ship's surge velocity (m/s, world x), thrust the propeller thrust (N), tow_force_x the x
component of the force the cable exerts on the ship (N, connect ``CableTow.cable.force_x``; negative
when towing). Integrated with classical RK4 in sub-steps of at most ``MAX_SUBSTEP`` seconds, the input
held over the communication step, the step rounded to whole nanoseconds. Self-contained: needs only
pythonfmu.
"""
import math

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

MAX_SUBSTEP = 0.05

# name -> (causality, unit, description, min, max, display unit)
SHIP_VARIABLES = {
    "mass": ("parameter", "kg", "ship mass including surge added mass", 0.0, None, None),
    "resistance_coefficient": ("parameter", "N.s2/m2", "quadratic hull resistance R = k*u*|u|",
                               0.0, None, None),
    "initial_velocity": ("parameter", "m/s", "surge velocity at the start time", None, None, "kn"),
    "thrust": ("input", "N", "propeller thrust along +x", None, None, "kN"),
    "tow_force_x": ("input", "N", "x force the tow cable exerts on the ship", None, None, "kN"),
    "velocity_x": ("output", "m/s", "ship surge velocity (world x)", None, None, "kn"),
    "position_x": ("output", "m", "ship position (world x)", None, None, None),
}


class ShipSurge(Fmi2Slave):
    """Ship surge dynamics with quadratic resistance, driven by thrust and the cable's tow force."""

    author = "cable_core project"
    description = "Example 1-DOF ship surge model (thrust, quadratic resistance, tow force)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.mass = 5.0e4
        self.resistance_coefficient = 2100.0
        self.initial_velocity = 1.543
        self.thrust = 5000.0
        self.tow_force_x = 0.0
        self.velocity_x = self.initial_velocity
        self.position_x = 0.0
        for name, (causality, _unit, text, *_rest) in SHIP_VARIABLES.items():
            cause = getattr(Fmi2Causality, causality)
            fixed = causality == "parameter"
            setter = self._set_initial_velocity if name == "initial_velocity" else None
            self.register_variable(Real(
                name, causality=cause, description=text, setter=setter,
                variability=Fmi2Variability.fixed if fixed else Fmi2Variability.continuous,
                initial=Fmi2Initial.exact if fixed else None), nested=False)

    def _set_initial_velocity(self, value: float):
        """The velocity output shows the initial velocity during initialisation (m/s)."""
        self.initial_velocity = self.velocity_x = value

    def exit_initialization_mode(self):
        self.velocity_x = self.initial_velocity

    def _acceleration(self, u: float) -> float:
        return (self.thrust - self.resistance_coefficient * u * abs(u) + self.tow_force_x) / self.mass

    def do_step(self, current_time, step_size):
        """RK4 over [t, t + h] in equal sub-steps <= MAX_SUBSTEP s; fmi2Discard on a bad step or input."""
        values = (step_size, self.thrust, self.tow_force_x)
        if not all(math.isfinite(v) for v in values) or step_size <= 0:
            self.log(f"ShipSurge do_step discarded: need h > 0 and finite inputs, got h = {step_size!r}, "
                     f"thrust = {self.thrust!r}, tow_force_x = {self.tow_force_x!r}", Fmi2Status.discard)
            return False
        step_ns = round(step_size * 1e9)    # whole nanoseconds: jittered steps integrate identically
        n = max(1, math.ceil(step_ns / (MAX_SUBSTEP * 1e9) - 1e-9))
        dt = step_ns / 1e9 / n
        u, x = self.velocity_x, self.position_x
        for _ in range(n):
            k1 = self._acceleration(u)
            k2 = self._acceleration(u + 0.5 * dt * k1)
            k3 = self._acceleration(u + 0.5 * dt * k2)
            k4 = self._acceleration(u + dt * k3)
            x += dt * (u + dt / 6.0 * (k1 + k2 + k3))
            u += dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.velocity_x, self.position_x = u, x
        return True
