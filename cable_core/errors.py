"""Exceptions raised by the cable model: bad input and failed solves, each saying what and where."""


class CableSimError(Exception):
    """Base class of every error this package raises on purpose."""


class ScenarioError(CableSimError, ValueError):
    """A scenario value is missing, unknown, of the wrong type or out of range.

    ``key`` is the dotted scenario key (e.g. ``"cable.diameter"``) the message is about.
    """

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"{key}: {message}")


class InputError(CableSimError, ValueError):
    """A run-time input (``Simulation.set_inputs``, ``Simulation.step``) is invalid; ``field`` names it."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}")


class SolverDivergence(CableSimError, RuntimeError):
    """A solve failed: non-finite state, Newton failure, or a blown-up step.

    ``time`` (s) is the simulation time of the failed step, ``element`` the index of the element
    (0 = at the top end) below the node where the state or the residual of the free nodes was worst
    (kernels._worst_node: the prescribed rows hold end reactions), ``cause`` a short reason (with RK4
    above its stable step, also solver.dt and the estimate).
    The simulation that raised it stays at its last good state.
    """

    def __init__(self, time: float, element: int, cause: str):
        self.time = float(time)
        self.element = int(element)
        self.cause = cause
        super().__init__(f"solver diverged at t = {self.time:.6g} s near element {self.element}: {cause}")


class ReelInLimitError(CableSimError, ValueError):
    """Reel-in would shorten the cable below ``winch.min_length``."""

    def __init__(self, time: float, length: float, min_length: float):
        self.time = float(time)
        self.length = float(length)
        self.min_length = float(min_length)
        super().__init__(
            f"winch.payout_rate: reel-in at t = {self.time:.6g} s would shorten the cable to "
            f"{self.length:.6g} m, below winch.min_length = {self.min_length:.6g} m")
