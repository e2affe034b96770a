"""pythonfmu slave ``CableTow``: FMI 2.0 co-simulation wrapper of ``cable_core.Simulation``.

This file is copied into the FMU's resources/ by ``fmu.build.build_fmu`` as ``cabletow_slave_<tag>.py``
together with ``cable_core`` (as ``cabletow_core_<tag>``), the bundled scenarios and
``cabletow_build.json`` (the default scenario's name and the tag); <tag> is unique to the build, because
pythonfmu imports modules by name into the process-wide sys.modules.

Parameters are dotted scenario keys (``cable.EA`` -> override ``cable.EA``); only the parameters the
master sets to a value other than their start value override the chosen scenario. Ranges come from the
scenario schema. The model is built in ``exit_initialization_mode``. Refused parameters and states are
logged with status error and the call returns normally: the FMU's loader binary (fmu/shim) then returns
fmi2Error (an exception would be pythonfmu's fmi2Fatal).
Units: SI (m, s, kg, N); world frame x, y horizontal, z up; depth positive down.
"""
import dataclasses
import functools
import importlib
import json
import math
import struct
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

# One build, one namespace: inside an FMU this module is ``cabletow_slave_<tag>`` and its core the
# package ``cabletow_core_<tag>`` (a copy of cable_core renamed at build time, <tag> unique to the
# build), so two builds -- or an FMU and a cable_core of the host's own -- coexist in one process.
# Imported from the project (``fmu.cabletow_fmu_slave``) it uses the installed cable_core.
SLAVE_PREFIX, CORE_PREFIX = "cabletow_slave_", "cabletow_core_"
BUILD_TAG = __name__[len(SLAVE_PREFIX):] if __name__.startswith(SLAVE_PREFIX) else ""
cable_core = importlib.import_module(CORE_PREFIX + BUILD_TAG if BUILD_TAG else "cable_core")
_schema = importlib.import_module(cable_core.__name__ + ".scenario")
CableSimError, ScenarioError = cable_core.CableSimError, cable_core.ScenarioError

# The core runs its numba kernel when numba imports in the host and CABLE_CORE_JIT is not "0" (then on
# numpy, as without numba). The bundled core is a fresh copy at every extraction; its numba cache is
# per user and keyed on the code's content (numba_cache.py), so only the first start of a build compiles.
_kernels = importlib.import_module(cable_core.__name__ + ".kernels")
_numba_cache = importlib.import_module(cable_core.__name__ + ".numba_cache")


def kernel_note() -> str:
    """Why the core runs where it runs, and where its numba cache is: one line for the FMU's log."""
    if _kernels.numba is None:
        return "numba is not importable in this host: the numpy path (2-3x slower per step)"
    if not _kernels.ENABLED:
        return "CABLE_CORE_JIT=0 in the host's environment: the numpy path"
    return _numba_cache.STATUS


@dataclass(frozen=True)
class Var:
    """One FMI variable: name, unit, range and description (all the modelDescription patcher needs).

    ``key`` is the scenario key a parameter overrides (``index`` picks a vector component) or the
    core output name an output reads; ``kind`` is "real", "int" or "str". ``min``/``max`` are the
    inclusive bounds written to the XML; ``lo_open``/``hi_open`` mark a bound the value may not equal.
    """
    name: str
    key: str
    unit: str = ""
    description: str = ""
    kind: str = "real"
    index: Optional[int] = None
    min: Optional[float] = None
    max: Optional[float] = None
    display_unit: Optional[str] = None
    missing: float = 0.0        # an output's value when the core does not give it for this scenario
    lo_open: bool = False
    hi_open: bool = False
    valid: tuple = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self):
        # the valid numbers as a closed interval of floats [lower, upper]: an open bound moved to the next
        # float inside; without both bounds, every finite float (NaN and infinities fall outside)
        if self.min is None or self.max is None:
            lower, upper = -sys.float_info.max, sys.float_info.max
        else:
            lower = math.nextafter(self.min, math.inf) if self.lo_open else self.min
            upper = math.nextafter(self.max, -math.inf) if self.hi_open else self.max
        object.__setattr__(self, "valid", (lower, upper))


def schema_spec(key: str):
    """The scenario schema's ``Spec`` of a dotted key (``cable.EA``): the one source of the ranges."""
    table, _, name = key.partition(".")
    for field in dataclasses.fields(_schema.TABLES[table]):
        if field.name == name:
            return field.metadata["spec"]
    raise KeyError(key)


def _param(name, key, unit, description, kind="real", index=None, display_unit=None) -> Var:
    """A parameter whose range is the schema's range of ``key``."""
    spec = schema_spec(key)
    return Var(name, key, unit, description, kind, index, spec.lo, spec.hi, display_unit,
               spec.lo_open, spec.hi_open)


def input_ranges() -> dict:
    """{"ship_velocity": (lo, hi), "payout_rate": (lo, hi)} in m/s: ``cable_core.scenario.input_limits()``."""
    lim = _schema.input_limits()
    return {k: (float(lim[k]["lo"]), float(lim[k]["hi"])) for k in ("ship_velocity", "payout_rate")}


SCENARIO_PARAMETER = "scenario"

PARAMETERS = [
    Var(SCENARIO_PARAMETER, "", kind="str",
        description="bundled scenario name (e.g. paper_release_1p543) or path of a scenario TOML file"),
    _param("cable.length", "cable.length", "m", "initial unstretched cable length"),
    _param("cable.diameter", "cable.diameter", "m", "hydrodynamic cable diameter"),
    _param("cable.mass_per_length", "cable.mass_per_length", "kg/m", "cable mass per unstretched length"),
    _param("cable.EA", "cable.EA", "N", "axial stiffness", display_unit="kN"),
    _param("cable.EI", "cable.EI", "N.m2", "bending stiffness"),
    _param("cable.GJ", "cable.GJ", "N.m2", "torsional stiffness"),
    _param("cable.cd_normal", "cable.cd_normal", "1", "normal drag coefficient"),
    _param("cable.cd_tangential", "cable.cd_tangential", "1", "tangential drag coefficient (diameter basis)"),
    _param("cable.ca_normal", "cable.ca_normal", "1", "normal added-mass coefficient"),
    _param("cable.ca_tangential", "cable.ca_tangential", "1", "tangential added-mass coefficient"),
    _param("cable.elements", "cable.elements", "", "number of cubic-spline elements", kind="int"),
    _param("body.mass", "body.mass", "kg", "towed body mass"),
    _param("body.wet_weight", "body.wet_weight", "N", "towed body weight in water (positive sinks)",
           display_unit="kN"),
    _param("body.added_mass", "body.added_mass", "kg", "towed body added mass"),
    _param("body.cda", "body.cda", "m2", "towed body drag area Cd*A (quadratic drag model)"),
    _param("body.drag_force", "body.drag_force", "N", "towed body drag force (constant drag model)",
           display_unit="kN"),
    _param("environment.water_density", "environment.water_density", "kg/m3", "sea water density"),
    *[_param(f"environment.current_{c}", "environment.current", "m/s", f"uniform current, {c} component",
             index=i, display_unit="kn") for i, c in enumerate("xyz")],
    *[_param(f"initial.ship_velocity_{c}", "initial.ship_velocity", "m/s",
             f"steady tow velocity of the initial equilibrium, {c} component", index=i, display_unit="kn")
      for i, c in enumerate("xyz")],
    _param("winch.min_length", "winch.min_length", "m", "shortest cable length reel-in may reach"),
    _param("winch.max_acceleration", "winch.max_acceleration", "m/s2",
           "acceleration limit of the winch drive (0: none); winch.payout_rate is its setpoint"),
    _param("winch.time_constant", "winch.time_constant", "s",
           "time constant of the winch drive's speed loop (0: a pure acceleration limit)"),
    _param("winch.element_length", "winch.element_length", "m",
           "nominal length of the elements inserted during payout"),
    _param("solver.dt", "solver.dt", "s", "internal time step (do_step sub-steps)"),
    Var("solver.integrator", "solver.integrator", kind="str", description='"implicit" or "rk4"'),
]

_RANGES = input_ranges()
INPUTS = [
    *[Var(f"ship.velocity_{c}", f"ship_v{c}", "m/s",
          f"velocity of the ship tow point, world frame (z up), {c} component", display_unit="kn",
          min=_RANGES["ship_velocity"][0], max=_RANGES["ship_velocity"][1])
      for c in "xyz"],
    Var("winch.payout_rate", "payout_rate", "m/s", "commanded winch payout rate (the drive's setpoint), "
        "positive = cable paid out", min=_RANGES["payout_rate"][0], max=_RANGES["payout_rate"][1]),
]
# Each input's first time derivative over the next communication step (locals: the master sets them
# through fmi2SetRealInputDerivatives, order 1, which the FMU's loader turns into fmi2SetReal on them;
# canInterpolateInputs = true). ``key`` is the input's name.
_LIMITS = _schema.input_limits()
INPUT_DERIVATIVES = [
    Var(f"{var.name}_derivative", var.name, "m/s2", f"time derivative of {var.name} over the next communication "
        "step (set with fmi2SetRealInputDerivatives, order 1; 0 again after each step)",
        min=slope["lo"], max=slope["hi"])
    for var in INPUTS
    for slope in [_LIMITS["payout_rate_derivative" if var.key == "payout_rate" else "ship_velocity_derivative"]]
]

OUTPUTS = [
    Var("cable.tension_top", "tension_top", "N", "tow tension at the ship (magnitude of the force on the ship)",
        min=0, display_unit="kN"),
    *[Var(f"cable.force_{c}", f"force_top_{c}", "N",
          f"force the cable exerts on the ship tow point, world frame, {c} component", display_unit="kN")
      for c in "xyz"],
    Var("cable.tension_bottom", "tension_bottom", "N", "tension at the towed body", min=0, display_unit="kN"),
    Var("cable.tension_min", "tension_min", "N", "minimum axial tension EA*strain along the cable",
        display_unit="kN"),
    Var("cable.tension_max", "tension_max", "N", "maximum axial tension EA*strain along the cable",
        display_unit="kN"),
    Var("cable.unstretched_length", "cable_length", "m", "current unstretched cable length (grows with payout)",
        min=0),
    Var("cable.layback", "layback", "m", "horizontal distance from the tow point to the towed body", min=0),
    Var("cable.twist_torque", "twist_torque", "N.m", "torque carried by the cable"),
    Var("cable.n_nodes", "n_nodes", "", "number of cable nodes", kind="int", min=2),
    Var("winch.payout_rate_actual", "payout_rate_actual", "m/s",
        "actual winch payout rate: winch.payout_rate followed by the drive (winch.max_acceleration)"),
    Var("vehicle.depth", "body_depth", "m", "towed body depth below the surface (positive down)"),
    Var("vehicle.x", "body_x", "m", "towed body position, world x"),
    Var("vehicle.y", "body_y", "m", "towed body position, world y"),
    Var("vehicle.z", "body_z", "m", "towed body position, world z (up)"),
    *[Var(f"ship.tow_point_{c}", f"top_{c}", "m", f"ship tow point position, world {c}") for c in "xyz"],
    # from the core's slack outputs
    Var("cable.slack_length", "slack_length", "m", "unstretched length of the cable carrying no tension",
        min=0),
    Var("cable.slack_fraction", "slack_fraction", "1", "fraction of the cable length carrying no tension",
        min=0, max=1),
    Var("cable.tension_min_s", "tension_min_s", "m", "arc length from the top where the tension is lowest",
        min=0),
    # from the core's seabed outputs: a scenario without [seabed] has nothing on the bottom (0) and no
    # touchdown or altitude (NaN)
    Var("cable.grounded_length", "grounded_length", "m", "unstretched length of cable lying on the seabed", min=0),
    Var("cable.seabed_force", "seabed_force_total", "N", "magnitude of the seabed's total force on cable and body",
        min=0),
    Var("cable.touchdown_x", "touchdown_x", "m", "first point of the cable on the seabed, world x (NaN: none)",
        missing=math.nan),
    Var("cable.touchdown_y", "touchdown_y", "m", "first point of the cable on the seabed, world y (NaN: none)",
        missing=math.nan),
    Var("vehicle.altitude", "body_altitude", "m", "height of the bottom end above the seabed (NaN: no seabed)",
        missing=math.nan),
]
# core outputs that are NaN by definition in some states (no touchdown yet, no seabed): not a divergence
NAN_ALLOWED = frozenset(v.key for v in OUTPUTS if math.isnan(v.missing))

START_TIME = Var("solver.t_start", "solver.t_start", "s", "start time given by the master (setup_experiment)")
PARAMETER_BY_NAME = {v.name: v for v in [*PARAMETERS, START_TIME]}
STATE_MAGIC = b"CableTowFMUstate1\n"
NS = 1_000_000_000                 # clock ticks per second
BUILD_INFO_FILE = "cabletow_build.json"
HELD = struct.Struct("<4d")         # do_step's record of held inputs: ship velocity x, y, z, payout rate


def _resolved_value(sc, var: Var):
    """Value of parameter ``var`` in the loaded scenario ``sc`` (0 for body keys without a body)."""
    obj = sc
    for part in var.key.split("."):
        if obj is None:
            return 0.0
        obj = getattr(obj, part)
    if var.index is not None:
        return float(obj[var.index])
    if var.kind == "int":
        return int(obj)
    return obj if var.kind == "str" else float(obj)


_FATAL_KEEPALIVE = []


def _fatal_guard(method):
    """Log an escaping exception's message (fmi2Fatal) and keep the instance's Python objects alive.

    pythonfmu 0.7.0 turns an exception into fmi2Fatal and then releases the instance's class, object
    and log queue twice (once at the error, again in fmi2FreeInstance), which corrupts the host's
    memory; one extra reference each, kept for the life of the process, makes that release safe.
    """
    @functools.wraps(method)
    def guarded(self, *args):
        try:
            return method(self, *args)
        except Exception as exc:
            _FATAL_KEEPALIVE.append((type(self), self, self.log_queue))
            self.log(f"CableTow {method.__name__} failed: {exc}", Fmi2Status.fatal)
            raise
    return guarded


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def _is_start_value(value, start) -> bool:
    """``value`` is the XML start value: ``start`` itself or as pythonfmu writes it (16 significant
    digits, which does not round-trip every double, e.g. 5.1000000000000005 -> 5.100000000000001)."""
    if value == start:
        return True
    return isinstance(start, float) and isinstance(value, float) and value == float(f"{start:.16g}")


def range_text(var: Var) -> str:
    """``[lo, hi]`` (``(`` / ``)`` for an open end) with the unit, as the messages print it."""
    unit = f" {var.unit}" if var.unit and var.unit != "1" else ""
    return (f"{'(' if var.lo_open else '['}{var.min:g}, {var.max:g}{')' if var.hi_open else ']'}{unit}")


def _range_problem(var: Var, value) -> Optional[str]:
    """None if ``value`` is valid for ``var`` (a finite number within its range, open ends excluded;
    a string for a string), else a message naming the variable (and its range)."""
    if var.kind == "str":
        return None if isinstance(value, str) else f"{var.name} must be a string, got {value!r}"
    lower, upper = var.valid
    if isinstance(value, (int, float)) and lower <= value <= upper:
        return None
    if not _finite(value) or var.min is None or var.max is None:
        return f"{var.name} must be a finite number, got {value!r}"
    return f"{var.name} = {value!r} is outside its range {range_text(var)}"


class CableTow(Fmi2Slave):
    """Towed-cable co-simulation slave: ship velocity and payout in, tow force and body position out."""

    author = "cable_core project"
    description = "Cubic-spline finite-element underwater cable (Fang et al. 2013) with payout, FMI 2.0 CS"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        resources = Path(self.resources or Path(__file__).parent)
        self._resources = resources
        info = json.loads((resources / BUILD_INFO_FILE).read_text())
        self._params = {SCENARIO_PARAMETER: info["default_scenario"]}
        self._set = set()             # names of parameters/inputs the master has set
        self._in_init = False
        self._initialized = False
        self._sim = None
        self._t_ns = 0                # FMU time in integer nanoseconds: jitter-free, drift-free
        self._spec = None             # (scenario file, overrides) the current Simulation was built from
        self._raw = None              # that scenario file's content (TOML as a dict): states carry it
        self._error = None            # why the parameters were refused (fmi2Error until a reset)
        self._out = {}                # the last outputs, with the value when missing of those the core lacks
        self._missing = {}            # {output key: value when missing} of the outputs this model lacks
        self._prescribed_top = True   # whether the model's top end follows the ship velocity inputs
        self._held = None             # the inputs the core holds (HELD-packed) when set_inputs can be skipped
        self._output_keys = {}        # value reference -> output key of the Real outputs (get_real's table)
        self._input_vars = {}         # value reference -> Var of the inputs (set_real's table)
        base = cable_core.load_scenario(self._scenario_file(info["default_scenario"]))
        self._fill_unset_from(base)
        # the XML start values (pythonfmu reads them from a fresh instance at build time): a master that
        # sets a parameter to its start value leaves the chosen scenario's value in place
        self._start = dict(self._params)
        self._inputs = self._default_inputs(base)
        self._derivatives = {var.key: 0.0 for var in INPUT_DERIVATIVES}    # input name -> d/dt (this step)
        self._recheck_inputs()        # self._invalid: the inputs and derivatives (names) do_step Discards
        for var in PARAMETERS:
            self._register(var, Fmi2Causality.parameter, self._param_getter(var), self._param_setter(var))
        for var in INPUTS:
            reference = self._register(var, Fmi2Causality.input, self._input_getter(var),
                                       lambda value, var=var: self._set_inputs((var,), (value,)))
            self._input_vars[reference] = var
        for var in OUTPUTS:
            reference = self._register(var, Fmi2Causality.output, self._output_getter(var), None)
            if var.kind == "real":
                self._output_keys[reference] = var.key
        for var in INPUT_DERIVATIVES:
            self._register(var, Fmi2Causality.local, self._derivative_getter(var),
                           functools.partial(self._set_derivative, var))

    # ---- variable plumbing ---------------------------------------------------------------------

    def _register(self, var: Var, causality, getter, setter) -> int:
        """Register var with pythonfmu; returns its value reference."""
        cls = {"real": Real, "int": Integer, "str": String}[var.kind]
        fixed = causality == Fmi2Causality.parameter
        scalar = cls(var.name, causality=causality, description=var.description or None,
                     variability=Fmi2Variability.fixed if fixed else Fmi2Variability.continuous
                     if var.kind == "real" else Fmi2Variability.discrete,
                     initial=Fmi2Initial.exact if fixed else None, getter=getter, setter=setter)
        self.register_variable(scalar)
        return scalar.value_reference

    @_fatal_guard
    def get_real(self, vrs):
        """pythonfmu's get_real, with the Real outputs (a master reads them all after every step) read
        from the last outputs by a table of value references; during initialisation, before it, and for
        the other variables, through their getters."""
        if not self._in_init:
            try:
                return list(map(self._out.__getitem__, map(self._output_keys.__getitem__, vrs)))
            except KeyError:                 # not only Real outputs, or no model yet
                pass
        return super().get_real(vrs)

    @_fatal_guard
    def set_real(self, vrs, values):
        """pythonfmu's set_real, with the inputs (a master sets them before every step) found by a table
        of value references; the other variables through their setters."""
        try:
            variables = list(map(self._input_vars.__getitem__, vrs))
        except KeyError:                     # not only inputs
            return Fmi2Slave.set_real(self, vrs, values)
        self._set_inputs(variables, values)

    def _param_getter(self, var):
        return lambda: self._params[var.name]

    def _param_setter(self, var):
        def setter(value):
            if self._initialized:
                self.log(f"parameter {var.name} is fixed: setting it after initialisation is ignored",
                         Fmi2Status.warning)
                return
            problem = _range_problem(var, value)
            if problem:                       # refused (fmi2Error), the previous value stays
                self.log(f"CableTow: parameter {problem}; the value is refused", Fmi2Status.error)
                return
            self._params[var.name] = value
            if var.name in self._start and _is_start_value(value, self._start[var.name]):
                self._set.discard(var.name)   # its start value: the chosen scenario's value applies
            else:
                self._set.add(var.name)
        return setter

    def _input_getter(self, var):
        return lambda: self._inputs[var.name]

    def _set_inputs(self, variables, values):
        """Each input of ``variables`` = its value, checked at once: a value outside its range is kept,
        and the next do_step Discards it (naming it) unless the master sets a valid one first."""
        inputs, given, invalid = self._inputs, self._set, self._invalid
        for var, value in zip(variables, values):
            name = var.name
            inputs[name] = value
            given.add(name)
            if _range_problem(var, value) is None:
                invalid.discard(name)
            else:
                invalid.add(name)

    def _derivative_getter(self, var):
        return lambda: self._derivatives[var.key]

    def _set_derivative(self, var, value):
        """Derivative ``var`` (of the input ``var.key``) = ``value``, checked like an input."""
        self._derivatives[var.key] = value
        if _range_problem(var, value) is None:
            self._invalid.discard(var.name)
        else:
            self._invalid.add(var.name)

    def _input_values(self):
        """(Var, value) of each input, then of each input derivative."""
        return [*((var, self._inputs[var.name]) for var in INPUTS),
                *((var, self._derivatives[var.key]) for var in INPUT_DERIVATIVES)]

    def _recheck_inputs(self):
        """Check every input and derivative again (after they were replaced together)."""
        self._invalid = {var.name for var, value in self._input_values() if _range_problem(var, value)}

    def _input_problems(self) -> str:
        """Why do_step Discards the inputs: the non-finite ones, or else those outside their ranges."""
        values = self._input_values()
        bad = [f"{var.name} = {value!r}" for var, value in values if not _finite(value)]
        if bad:
            return "non-finite input " + ", ".join(bad)
        return "input " + "; ".join(problem for var, value in values if (problem := _range_problem(var, value)))

    def _output_getter(self, var):
        cast = int if var.kind == "int" else float

        def getter():
            if self._in_init and self._error is None:
                try:
                    if self._needs_build():
                        self._build()
                except (CableSimError, ValueError, OSError) as exc:
                    self._fail(exc)
            return cast(self._out.get(var.key, var.missing))
        return getter

    def _fail(self, exc):
        """Refuse the parameters: log an error (the FMU's binary returns fmi2Error) until fmi2Reset."""
        self._error = f"CableTow: the parameters are refused: {exc}"
        self.log(self._error, Fmi2Status.error)

    # ---- scenario and model construction ------------------------------------------------------

    def _scenario_file(self, name: str) -> Path:
        """Path of the scenario named by the ``scenario`` parameter (bundled name or file path)."""
        bundled = self._resources / "scenarios"
        candidate = Path(name)
        if candidate.suffix == "":
            candidate = candidate.with_suffix(".toml")
        if len(candidate.parts) == 1 and (bundled / candidate).is_file():
            return bundled / candidate
        if candidate.is_file():
            return candidate
        names = sorted(p.stem for p in bundled.glob("*.toml"))
        raise ScenarioError(SCENARIO_PARAMETER, f"no bundled scenario or file named {name!r}; bundled: {names}")

    def _fill_unset_from(self, sc):
        """Show the scenario's values in the parameters the master has not set."""
        for var in PARAMETERS[1:]:
            if var.name not in self._set:
                self._params[var.name] = _resolved_value(sc, var)

    def _default_inputs(self, sc):
        """Inputs the master leaves unset: the scenario's initial tow velocity and no payout."""
        vel = sc.initial.ship_velocity
        return {"ship.velocity_x": float(vel[0]), "ship.velocity_y": float(vel[1]),
                "ship.velocity_z": float(vel[2]), "winch.payout_rate": 0.0}

    def _requested_spec(self):
        """(scenario file, {name: value} of the parameters the master set), checked for finiteness."""
        path = self._scenario_file(str(self._params[SCENARIO_PARAMETER]))
        chosen = {}
        for name in sorted(self._set):
            var = PARAMETER_BY_NAME.get(name)
            if var is None or var.name == SCENARIO_PARAMETER:
                continue
            value = self._params[name]
            if var.kind != "str" and not _finite(value):
                raise ScenarioError(var.key, f"parameter {name} must be a finite number, got {value!r}")
            chosen[name] = value
        return str(path), chosen

    @staticmethod
    def _overrides(base, chosen: dict) -> dict:
        """Scenario overrides (dotted keys) from the chosen parameters; vector components the
        master did not set keep the ``base`` scenario's values."""
        overrides = {}
        for name, value in chosen.items():
            var = PARAMETER_BY_NAME[name]
            if var.index is None:
                overrides[var.key] = value
                continue
            vec = overrides.setdefault(var.key, [_resolved_value(base, PARAMETER_BY_NAME[f"{name[:-2]}_{c}"])
                                                 for c in "xyz"])
            vec[var.index] = value
        return overrides

    def _needs_build(self) -> bool:
        return self._sim is None or self._spec != self._requested_spec()

    def _build(self, spec=None, raw=None):
        """Build the Simulation from ``spec`` (default: the current parameters) and the scenario file's
        content ``raw`` (default: read the file); fills the outputs."""
        path, chosen = spec or self._requested_spec()
        if raw is None:
            cable_core.load_scenario(path)            # a bad file is refused naming its key
            with open(path, "rb") as fh:
                raw = tomllib.load(fh)
        base = cable_core.load_scenario(raw)
        sc = cable_core.load_scenario(raw, overrides=self._overrides(base, chosen)) if chosen else base
        self._fill_unset_from(sc)
        for name, value in self._default_inputs(sc).items():
            if name not in self._set:
                self._inputs[name] = value
        self._recheck_inputs()
        self._sim = cable_core.Simulation(sc)
        self.log(f"CableTow: cable core {cable_core.__name__} ({Path(cable_core.__file__).parent}) on "
                 f"{self._sim.model.evaluation} ({kernel_note()}); resources {self._resources}")
        self._t_ns = round(sc.solver.t_start * NS)
        self._spec = (path, chosen)
        self._raw = raw
        self._prescribed_top = sc.top.type == "prescribed"
        self._held = None
        out = self._sim.outputs()
        self._missing = {var.key: var.missing for var in OUTPUTS if var.key not in out}   # (the seabed's)
        out.update(self._missing)
        self._out = out

    # ---- FMI life cycle ------------------------------------------------------------------------

    get_integer = _fatal_guard(Fmi2Slave.get_integer)
    get_string = _fatal_guard(Fmi2Slave.get_string)
    set_integer = _fatal_guard(Fmi2Slave.set_integer)
    set_string = _fatal_guard(Fmi2Slave.set_string)

    @_fatal_guard
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        """The model starts at the master's start time (s)."""
        self._params[START_TIME.name] = float(start_time)
        self._set.add(START_TIME.name)

    def enter_initialization_mode(self):
        self._in_init = True

    @_fatal_guard
    def exit_initialization_mode(self):
        self._in_init = False
        if self._error is not None:
            self.log(self._error, Fmi2Status.error)
            return
        try:
            if self._needs_build():
                self._build()
        except (CableSimError, ValueError, OSError) as exc:
            self._fail(exc)
            return
        self._initialized = True

    @_fatal_guard
    def do_step(self, current_time, step_size):
        """Advance t -> t + h with the inputs held, or changing linearly at the derivatives the master
        set for this step (then reset to 0); False (fmi2Discard) leaves the pre-step state.

        h is rounded to whole nanoseconds and the time kept as an integer nanosecond count, so the
        jittered step sizes of masters (0.10000000000000003 s) integrate exactly like 0.1 s."""
        if self._error is not None:
            self.log(f"do_step refused: {self._error}", Fmi2Status.error)
            return False
        if self._sim is None:
            self.log("do_step before initialisation: initialising with the current parameters",
                     Fmi2Status.warning)
            self.exit_initialization_mode()
            if self._error is not None:
                return False
        if not (_finite(step_size) and step_size > 0):
            return self._discard(current_time, step_size,
                                 f"step size must be a finite positive number of seconds, got {step_size!r}")
        if self._invalid:
            return self._discard(current_time, step_size, self._input_problems())
        t_own = self._t_ns / NS
        if abs(current_time - t_own) > 1e-6 * max(1.0, abs(t_own)):
            self.log(f"do_step current time {current_time!r} s differs from the FMU time {t_own!r} s; "
                     "integrating from the FMU time", Fmi2Status.warning)
        step_ns = round(step_size * NS)
        if step_ns == 0:
            return True                 # below the clock's 1 ns resolution: nothing to integrate
        inputs, slopes = self._inputs, self._derivatives
        velocity = (inputs["ship.velocity_x"], inputs["ship.velocity_y"], inputs["ship.velocity_z"])
        acceleration = (slopes["ship.velocity_x"], slopes["ship.velocity_y"], slopes["ship.velocity_z"])
        payout, payout_slope = inputs["winch.payout_rate"], slopes["winch.payout_rate"]
        prescribed_top = self._prescribed_top
        if not prescribed_top and (any(velocity) or any(acceleration)):
            return self._discard(current_time, step_size,
                                 f"the scenario's top end is {self._sim.scenario.top.type!r}, not 'prescribed': "
                                 f"the ship velocity inputs and their derivatives must stay 0, got {velocity}, "
                                 f"{acceleration}")
        # held inputs (no derivative) that the core already holds, to the bit: set_inputs again would
        # change nothing but the time the core's commands were given (a held command is the same at any time)
        ramp = payout_slope or any(acceleration)
        held = None if ramp else HELD.pack(*velocity, payout)
        before = self._sim.snapshot()         # by reference: a step replaces the arrays, never writes into them
        try:
            if held is None or held != self._held:
                # (a zero derivative as None: the same held input, without checking the zeros)
                self._sim.set_inputs(ship_velocity=velocity if prescribed_top else None,
                                     ship_velocity_derivative=acceleration if prescribed_top and any(acceleration)
                                     else None, payout_rate=payout, payout_rate_derivative=payout_slope or None)
            self._sim.step(step_ns / NS)
            out = self._sim.outputs()
            if not math.isfinite(sum(out.values())):         # (a NaN touchdown: look closer)
                bad = [k for k, v in out.items() if not _finite(v) and k not in NAN_ALLOWED]
                if bad:
                    raise ArithmeticError(f"non-finite outputs {bad}")
        except (CableSimError, ArithmeticError, np.linalg.LinAlgError) as exc:
            self._sim.restore(before)         # (with the commands it held before: self._held still applies)
            return self._discard(current_time, step_size, str(exc))
        out.update(self._missing)
        self._out = out
        self._held = held
        self._t_ns += step_ns
        self._derivatives = dict.fromkeys(self._derivatives, 0.0)        # they held for this step only
        return True

    def _discard(self, current_time, step_size, why: str) -> bool:
        self.log(f"CableTow do_step(t = {current_time!r} s, h = {step_size!r} s) discarded: {why}. "
                 f"The instance stays at t = {self._t_ns / NS!r} s; retry with valid inputs or a smaller step.",
                 Fmi2Status.discard)
        return False

    # ---- FMU state: everything that affects the future -----------------------------------------

    @_fatal_guard
    def _get_fmu_state(self):
        """Immutable bytes: header JSON (parameters, inputs, spec) + the core's complete state."""
        header = {"params": self._params, "set": sorted(self._set), "inputs": self._inputs,
                  "derivatives": self._derivatives, "t_ns": self._t_ns,
                  "spec": list(self._spec) if self._spec else None, "raw": self._raw,
                  "initialized": self._initialized}
        head = json.dumps(header).encode()
        core = self._sim.get_state() if self._sim is not None else b""
        return STATE_MAGIC + struct.pack("<Q", len(head)) + head + core

    @_fatal_guard
    def _set_fmu_state(self, state):
        """Restore a state of ``_get_fmu_state``: self-contained (it carries the scenario file's content),
        so it restores in another process, another extraction folder, another instance. A state that
        does not fit is refused with an error (fmi2Error), the instance unchanged."""
        if not isinstance(state, bytes) or not state.startswith(STATE_MAGIC):
            self.log("CableTow: fmi2SetFMUstate refused: not a CableTow FMU state", Fmi2Status.error)
            return
        start = len(STATE_MAGIC)
        (n,) = struct.unpack_from("<Q", state, start)
        header = json.loads(state[start + 8:start + 8 + n])
        spec = (header["spec"][0], header["spec"][1]) if header["spec"] else None
        raw = header.get("raw")
        if spec is None:
            self._sim, self._spec, self._raw, self._out = None, None, None, {}
        else:
            try:
                if self._sim is None or self._spec != spec or self._raw != raw:
                    self._build(spec, raw)
                self._sim.set_state(state[start + 8 + n:])
            except (CableSimError, ValueError, OSError) as exc:
                self.log(f"CableTow: fmi2SetFMUstate refused: {exc}", Fmi2Status.error)
                return
            self._out = self._sim.outputs()
            self._out.update(self._missing)
        self._held = None                     # the restored core holds its own commands
        self._params = header["params"]
        self._set = set(header["set"])
        self._inputs = header["inputs"]
        self._derivatives = header["derivatives"]
        self._recheck_inputs()
        self._t_ns = header["t_ns"]
        self._initialized = header["initialized"]

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return state

    @staticmethod
    def _fmu_state_from_bytes(state: bytes):
        return bytes(state)
