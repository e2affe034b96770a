"""cable_core: cubic-spline finite-element dynamics of underwater cables (Fang et al. 2013,
after Buckham et al. 2004), with towed bodies, payout / reel-in, statics and two integrators.

Public API (see docs/architecture.md): load_scenario, Scenario, Simulation, Result, solve_static,
StaticSolution, OUTPUT_UNITS, warm_up and the errors CableSimError, ScenarioError, InputError,
SolverDivergence, ReelInLimitError.
"""
from .errors import CableSimError, InputError, ReelInLimitError, ScenarioError, SolverDivergence
from .scenario import Scenario, load_scenario
from .outputs import OUTPUT_UNITS
from .simulation import Result, Simulation, warm_up
from .static import StaticSolution, solve_static

__all__ = ["CableSimError", "InputError", "ReelInLimitError", "ScenarioError", "SolverDivergence", "Scenario",
           "load_scenario", "OUTPUT_UNITS", "Result", "Simulation", "StaticSolution", "solve_static",
           "warm_up"]
