"""Scenario files: the TOML schema as frozen dataclasses, validation, `load_scenario` and `--set` overrides.

Every key is declared exactly once, as a dataclass field carrying a `Spec` (type, unit, default, range,
meaning). One generic validator (`_convert`) checks every value against its spec, and `schema_markdown()`
renders the tables of docs/scenarios.md from the same specs. The few rules that involve several keys
(exclusive pairs, end types, schedules, body/winch consistency) are in the `_resolve_*` functions.

All values are SI (m, s, kg, N, rad); world frame x, y horizontal, z up, surface z = 0.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ScenarioError

__all__ = ["Environment", "Cable", "End", "Body", "Seabed", "Winch", "Initial", "Solver", "Scenario",
           "load_scenario", "schema_markdown", "TABLES"]


class _Sentinel:
    def __init__(self, name: str):
        self.name = name

    def __repr__(self) -> str:
        return self.name


REQUIRED = _Sentinel("REQUIRED")  # must be given
DERIVED = _Sentinel("DERIVED")    # default computed from other keys (Spec.default_doc says how)
ONE_OF = _Sentinel("ONE_OF")      # exactly one key of an exclusive pair must be given


@dataclass(frozen=True)
class Col:
    """One column of a table-valued key (rows of numbers): name, unit, closed range, integer-only flag."""

    name: str
    unit: str
    lo: float
    hi: float
    integer: bool = False


@dataclass(frozen=True)
class Spec:
    """What one scenario key may hold.

    kind: "float" | "int" | "bool" | "str" | "choice" | "vec3" | "rows".
    lo/hi (with lo_open/hi_open) bound floats, ints and each vec3 component. `when = (sibling, values)`
    means the key only has an effect when the sibling key of the same table has one of `values`;
    giving it a non-default value otherwise is an error (it would be silently ignored).
    """

    kind: str
    unit: str
    doc: str
    default: Any = REQUIRED
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    columns: tuple[Col, ...] = ()
    increasing: bool = False    # rows: first column strictly increasing
    min_rows: int = 0           # rows: minimum number of rows when not empty
    unit_vector: bool = False   # vec3: must be non-zero, stored normalised
    when: tuple[str, tuple[str, ...]] | None = None
    default_doc: str = ""       # how a DERIVED / ONE_OF default is obtained


def _key(kind: str, unit: str, doc: str, default: Any = REQUIRED, **kw: Any) -> Any:
    """A dataclass field carrying its Spec in metadata; sentinel defaults make it a required argument."""
    spec = Spec(kind, unit, doc, default, **kw)
    if isinstance(default, _Sentinel):
        return dataclasses.field(metadata={"spec": spec})
    return dataclasses.field(default=default, metadata={"spec": spec})


_T = Col("t", "s", -1e7, 1e7)
_BIG = 1e7


@dataclass(frozen=True, kw_only=True)
class Environment:
    """Water and gravity."""

    medium: str = _key("choice", "-", "what the cable is in: 'water' (the sea below z = 0, air above it: no "
                       "buoyancy, drag or added mass there) or 'air' (everywhere: no fluid loads at all)", "water",
                       choices=("water", "air"))
    water_density: float = _key("float", "kg/m^3", "water density", 1025.0, lo=500.0, hi=2000.0,
                                when=("medium", ("water",)))
    gravity: float = _key("float", "m/s^2", "gravitational acceleration (acts along -z)", 9.80665,
                          lo=0.0, hi=20.0)
    current: tuple[float, float, float] = _key(
        "vec3", "m/s", "uniform current velocity (world frame)", (0.0, 0.0, 0.0), lo=-10.0, hi=10.0)
    current_profile: tuple[tuple[float, ...], ...] = _key(
        "rows", "m, m/s", "depth-dependent current: rows [z, ux, uy, uz], z strictly increasing and <= 0; "
        "linear in z, held constant beyond the first/last row; excludes a non-zero `current`", (),
        columns=(Col("z", "m", -1e5, 0.0), Col("ux", "m/s", -10.0, 10.0), Col("uy", "m/s", -10.0, 10.0),
                 Col("uz", "m/s", -10.0, 10.0)), increasing=True, min_rows=2)


@dataclass(frozen=True, kw_only=True)
class Cable:
    """Cable properties (uniform along the line). Drag and added mass are referred to the diameter d."""

    length: float = _key("float", "m", "unstretched length at t_start", lo=0.01, hi=1e5)
    diameter: float = _key("float", "m", "hydrodynamic diameter d (buoyancy, drag and added-mass reference)",
                           lo=1e-5, hi=2.0)
    mass_per_length: float = _key("float", "kg/m", "mass per unstretched length in air", ONE_OF,
                                  lo=1e-6, hi=1e4,
                                  default_doc="give exactly one of mass_per_length / density")
    density: float = _key("float", "kg/m^3", "material density; mass_per_length = density*pi*d^2/4", ONE_OF,
                          lo=1.0, hi=2e4,
                          default_doc="give exactly one of mass_per_length / density")
    EA: float = _key("float", "N", "axial stiffness; element tension T = EA*strain (tension-only unless "
                     "compression = 'elastic')", lo=1.0, hi=1e12)
    compression: str = _key(
        "choice", "-", "axial law in compression: 'none' (rope, wire, umbilical: T = EA*max(strain, 0), "
        "smoothed over slack_smoothing) or 'elastic' (hose, rod: T = EA*strain for every strain)", "none",
        choices=("none", "elastic"))
    slack_smoothing: float = _key(
        "float", "-", "strain width of the C1 cubic that replaces the kink of the tension-only law: T = 0 for "
        "strain <= 0, EA*strain for strain >= width, at most 4/27*EA*width below EA*strain in between",
        1e-6, lo=1e-9, hi=1e-2, when=("compression", ("none",)))
    axial_damping_ratio: float = _key(
        "float", "-", "Kelvin-Voigt axial damping T_d = c*d(strain)/dt of each element, as a fraction of its "
        "critical damping c = 2*L_e*sqrt(EA*m) (MoorDyn's negative BA); acts on taut elements only", 1.0,
        lo=0.0, hi=10.0)
    EI: float = _key("float", "N m^2", "bending stiffness", 0.0, lo=0.0, hi=1e9)
    GJ: float = _key("float", "N m^2", "torsional stiffness", 0.0, lo=0.0, hi=1e9)
    cd_normal: float = _key("float", "-", "normal drag coefficient: 0.5*rho*d*Cdn*|vn|*vn per length", 1.2,
                            lo=0.0, hi=10.0)
    cd_tangential: float = _key("float", "-", "tangential drag coefficient: 0.5*rho*d*Cdt*|vt|*vt per length",
                                0.01, lo=0.0, hi=10.0)
    cd_tangential_basis: str = _key(
        "choice", "-", "reference of cd_tangential: 'diameter' (the paper's, area d per length) or "
        "'circumference' (MoorDyn's CdAx, area pi*d); a circumference value is stored as pi*value with basis "
        "'diameter'", "diameter", choices=("diameter", "circumference"))
    ca_normal: float = _key("float", "-", "normal added-mass coefficient: Can*rho*pi*d^2/4 per length", 1.0,
                            lo=0.0, hi=10.0)
    ca_tangential: float = _key("float", "-", "tangential added-mass coefficient", 0.0, lo=0.0, hi=10.0)
    elements: int = _key("int", "-", "number of elements at t_start (nodes = elements + 1)", 20, lo=1, hi=1000)
    point_loads: tuple[tuple[float, ...], ...] = _key(
        "rows", "-, N", "constant world-frame nodal forces: rows [node_from_bottom, fx, fy, fz]; node 0 is the "
        "bottom end node, so a load stays on its material point during payout; node <= elements", (),
        columns=(Col("node_from_bottom", "-", 0, 1000, integer=True), Col("fx", "N", -1e9, 1e9),
                 Col("fy", "N", -1e9, 1e9), Col("fz", "N", -1e9, 1e9)))


@dataclass(frozen=True, kw_only=True)
class End:
    """One end of the line ([top] = node 0, ship/fairlead/winch side; [bottom] = node N)."""

    type: str = _key("choice", "-", "'fixed' (anchor), 'prescribed' (moved by velocity_schedule / inputs), "
                     "'free', or 'body' (bottom only, needs [body])",
                     choices=("fixed", "prescribed", "free", "body"))
    position: tuple[float, float, float] | None = _key(
        "vec3", "m", "world position at t_start; required for fixed/prescribed, not allowed for free/body",
        DERIVED, lo=-1e6, hi=1e6, default_doc="required for fixed/prescribed; none for free/body")
    velocity_schedule: tuple[tuple[float, ...], ...] = _key(
        "rows", "s, m/s", "prescribed end velocity: rows [t, vx, vy, vz], t strictly increasing, linear in "
        "t, held beyond the ends; empty = at rest", (),
        columns=(_T, Col("vx", "m/s", -100.0, 100.0), Col("vy", "m/s", -100.0, 100.0),
                 Col("vz", "m/s", -100.0, 100.0)), increasing=True, when=("type", ("prescribed",)))
    oscillation_amplitude: tuple[float, float, float] = _key(
        "vec3", "m", "displacement A*sin(2*pi*(t - t_start)/period) added to the integrated velocity", (0.0, 0.0, 0.0),
        lo=-1e3, hi=1e3, when=("type", ("prescribed",)))
    oscillation_period: float = _key("float", "s", "period of the oscillation", 10.0, lo=1e-3, hi=1e5,
                                     when=("type", ("prescribed",)))
    bending: str = _key("choice", "-", "'pinned' (zero moment, r'' = 0) or 'clamped' (prescribed tangent; "
                        "fixed/prescribed ends only)", "pinned", choices=("pinned", "clamped"))
    tangent: tuple[float, float, float] = _key(
        "vec3", "-", "clamped end direction of increasing s (top -> bottom); normalised by the loader",
        (0.0, 0.0, -1.0), lo=-1e6, hi=1e6, unit_vector=True, when=("bending", ("clamped",)))
    twist: str = _key("choice", "-", "'free' (swivel, zero torque) or 'fixed' (prescribed rotation)", "free",
                      choices=("free", "fixed"))
    rotation: float = _key("float", "rad", "end rotation about the tangent at t_start (angle = rotation + "
                           "rotation_rate*(t - t_start))", 0.0, lo=-1e6, hi=1e6, when=("twist", ("fixed",)))
    rotation_rate: float = _key("float", "rad/s", "end rotation rate", 0.0, lo=-1e3, hi=1e3,
                                when=("twist", ("fixed",)))


@dataclass(frozen=True, kw_only=True)
class Body:
    """Point body (towed body / ROV / clump weight) at the bottom end."""

    mass: float = _key("float", "kg", "mass in air", lo=1e-6, hi=1e7)
    volume: float = _key("float", "m^3", "displaced volume", ONE_OF, lo=0.0, hi=1e7,
                         default_doc="give exactly one of volume / wet_weight")
    wet_weight: float = _key("float", "N", "weight in water (mass - water_density*volume)*gravity, "
                             "positive = sinks", ONE_OF, lo=-1e9, hi=1e9,
                             default_doc="give exactly one of volume / wet_weight")
    added_mass: float = _key("float", "kg", "added mass (isotropic)", 0.0, lo=0.0, hi=1e7)
    drag_model: str = _key("choice", "-", "'quadratic' (0.5*rho*CdA*|v_rel|*v_rel), 'constant' (drag_force "
                           "opposed to the relative flow) or 'none'", "quadratic",
                           choices=("quadratic", "constant", "none"))
    cda: float = _key("float", "m^2", "drag area Cd*A of the quadratic model", 0.0, lo=0.0, hi=1e4,
                      when=("drag_model", ("quadratic",)))
    drag_force: float = _key("float", "N", "drag magnitude of the constant model", 0.0, lo=0.0, hi=1e8,
                             when=("drag_model", ("constant",)))
    thrust: tuple[float, float, float] = _key("vec3", "N", "constant thrust (world frame)", (0.0, 0.0, 0.0),
                                              lo=-1e8, hi=1e8)


@dataclass(frozen=True, kw_only=True)
class Seabed:
    """Flat (optionally sloped) seabed: z_b(x, y) = -depth + slope_x*x + slope_y*y. Contact acts on the
    cable at its quadrature points and on the body (docs/model.md, "Seabed contact")."""

    depth: float = _key("float", "m", "water depth at x = y = 0 (the seabed is at z = -depth there)", lo=0.0,
                        lo_open=True, hi=1e5)
    slope_x: float = _key("float", "-", "seabed gradient dz/dx (positive: shallower towards +x)", 0.0,
                          lo=-1.0, hi=1.0)
    slope_y: float = _key("float", "-", "seabed gradient dz/dy", 0.0, lo=-1.0, hi=1.0)
    stiffness: float = _key("float", "N/m^2", "contact stiffness per metre of cable: normal force per length = "
                            "stiffness*penetration", DERIVED, lo=0.0, lo_open=True, hi=1e12,
                            default_doc="3e6 Pa/m * cable.diameter (MoorDyn's kBot)")
    damping: float = _key("float", "N s/m^2", "contact damping per metre of cable (Hunt-Crossley: normal force "
                          "stiffness*penetration*(1 - damping/stiffness*v_n), v_n the velocity out of the seabed)",
                          DERIVED, lo=0.0, hi=1e12, default_doc="3e5 Pa s/m * cable.diameter (MoorDyn's cBot)")
    friction_axial: float = _key("float", "-", "Coulomb friction coefficient for sliding along the cable", 0.0,
                                 lo=0.0, hi=10.0)
    friction_lateral: float = _key("float", "-", "Coulomb friction coefficient for sliding across the cable", 0.0,
                                   lo=0.0, hi=10.0)
    friction_velocity: float = _key("float", "m/s", "sliding speed below which friction is smoothed (ramps "
                                    "linearly through zero, like a damper; sharper than ~0.05 m/s stalls "
                                    "Newton when the line nearly sticks at 20-50 ms steps)", 0.05, lo=1e-6, hi=10.0)
    body_stiffness: float = _key("float", "N/m", "contact stiffness of the towed body (a point) on the seabed",
                                 DERIVED, lo=0.0, lo_open=True, hi=1e12, default_doc="stiffness * 1 m")

    def depth_at(self, x, y):
        """Depth (m, positive down) of the seabed plane under the horizontal position x, y (m; floats or
        arrays, which broadcast): depth - slope_x x - slope_y y, i.e. -z_b(x, y)."""
        return self.depth - self.slope_x * x - self.slope_y * y

    def normal(self) -> tuple[float, float, float]:
        """The plane's upward unit normal (-slope_x, -slope_y, 1) / sqrt(1 + slope_x^2 + slope_y^2)."""
        norm = math.sqrt(1.0 + self.slope_x**2 + self.slope_y**2)
        return (-self.slope_x / norm, -self.slope_y / norm, 1.0 / norm)

    def height(self, x, y, z):
        """Height (m) of the point(s) x, y, z (m; floats or arrays, which broadcast) above the plane,
        measured along its normal (negative below it)."""
        return (z + self.depth_at(x, y)) * self.normal()[2]


@dataclass(frozen=True, kw_only=True)
class Winch:
    """Payout / reel-in at the top end (positive rate = cable paid out)."""

    payout_schedule: tuple[tuple[float, ...], ...] = _key(
        "rows", "s, m/s", "commanded payout rate (the drive's setpoint, see max_acceleration): rows [t, rate], t "
        "strictly increasing, linear in t, held beyond the ends; needs a fixed or prescribed top", (),
        columns=(_T, Col("rate", "m/s", -20.0, 20.0)), increasing=True)
    max_acceleration: float = _key(
        "float", "m/s^2", "acceleration limit a of the winch drive: the actual payout rate r follows the commanded "
        "rate s (payout_schedule, or the payout input of the API, FMU and ROS node) as dr/dt = clip((s - r)/"
        "time_constant, -a, a), integrated exactly; 0 = no drive (the rate is the command). The default is an "
        "oceanographic winch's (the paper's 0 -> 1 m/s in 2 s)", 0.5, lo=0.0, hi=100.0)
    time_constant: float = _key(
        "float", "s", "time constant of the winch drive's speed loop (see max_acceleration): within "
        "max_acceleration*time_constant of the setpoint the rate closes in exponentially, smoothing the ramp's "
        "ends; 0 = a pure rate limit (a step command gives a linear ramp ending exactly on it); unused when "
        "max_acceleration = 0", 1.0, lo=0.0, hi=100.0)
    min_length: float = _key("float", "m", "reel-in below this length is an error; <= cable.length", DERIVED,
                             lo=1e-6, hi=1e5, default_doc="0.05*cable.length")
    element_length: float = _key("float", "m", "nominal element length used when nodes are inserted / merged",
                                 DERIVED, lo=1e-5, hi=1e5,
                                 default_doc="cable.length/cable.elements")


@dataclass(frozen=True, kw_only=True)
class Initial:
    """Initial condition at t_start."""

    method: str = _key("choice", "-", "'static' (equilibrium) or 'straight' (straight line along direction, "
                       "at rest)", "static", choices=("static", "straight"))
    with_current: bool = _key("bool", "-", "include the current in the initial equilibrium", False)
    ship_velocity: tuple[float, float, float] = _key(
        "vec3", "m/s", "steady top velocity of the initial equilibrium (towing)", (0.0, 0.0, 0.0),
        lo=-100.0, hi=100.0)
    direction: tuple[float, float, float] = _key(
        "vec3", "-", "direction from the top end of the straight start / initial guess when the bottom end "
        "is free or a body; normalised", (0.0, 0.0, -1.0), lo=-1e6, hi=1e6, unit_vector=True)


@dataclass(frozen=True, kw_only=True)
class Solver:
    """Time integration and output settings."""

    integrator: str = _key("choice", "-", "'implicit' (generalized-alpha + Newton) or 'rk4' (explicit)",
                           "implicit", choices=("implicit", "rk4"))
    dt: float = _key("float", "s", "internal time step; with a tolerance, the longest one", 0.02, lo=1e-6, hi=10.0)
    tolerance: float = _key("float", "m", "local error tolerance of error-controlled steps: each internal step's "
                            "estimated position error (largest over the free nodes) is kept below it, with steps "
                            "chosen up to dt; 0: fixed steps of dt (docs/model.md)", 0.0, lo=0.0, hi=1.0,
                            when=("integrator", ("implicit",)))
    t_start: float = _key("float", "s", "start time (schedules use absolute time)", 0.0, lo=-1e7, hi=1e7)
    duration: float = _key("float", "s", "default run length", 10.0, lo=0.0, lo_open=True, hi=1e7)
    rho_inf: float = _key("float", "-", "generalized-alpha spectral radius at infinite frequency", 0.7,
                          lo=0.0, hi=1.0)
    newton_tol: float = _key("float", "-", "Newton convergence tolerance: the node position error left after an "
                             "iteration (its correction, or the estimate from the contraction rate), relative "
                             "to the cable length", 1e-6, lo=1e-14, hi=1e-2)
    max_newton_iterations: int = _key("int", "-", "Newton iterations per step before divergence is reported",
                                      20, lo=1, hi=200)
    reuse_newton_matrix: bool = _key("bool", "-", "keep the Newton matrix's LU factors across steps of the same "
                                     "length while every element is taut (simplified Newton, redone on a fresh "
                                     "matrix where it converges slowly; docs/model.md)", False,
                                     when=("integrator", ("implicit",)))
    gauss_points: int = _key("int", "-", "Gauss points per element", 4, lo=2, hi=6)
    output_interval: float = _key("float", "s", "time between recorded outputs (recorded at step ends)", 0.1,
                                  lo=0.0, lo_open=True, hi=1e5)
    snapshot_interval: float = _key("float", "s", "time between node-position snapshots", 10.0, lo=0.0,
                                    lo_open=True, hi=1e7)


TABLES: dict[str, type] = {"environment": Environment, "cable": Cable, "top": End, "bottom": End,
                           "body": Body, "winch": Winch, "initial": Initial, "solver": Solver, "seabed": Seabed}
_OPTIONAL_TABLES = ("body", "seabed")     # a scenario without the table has no body / no seabed
_REQUIRED_TABLES = ("cable", "top", "bottom")
_TOP_KEYS = {"name": Spec("str", "-", "scenario name", "unnamed"),
             "description": Spec("str", "-", "free text", "")}
_EXCLUSIVE = {"cable": ("mass_per_length", "density"), "body": ("volume", "wet_weight")}
_TO_DICT_DROP = {"cable": "density", "body": "wet_weight"}  # derived halves of the exclusive pairs


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A complete, validated scenario (all defaults and derived values filled in)."""

    name: str = "unnamed"
    description: str = ""
    environment: Environment
    cable: Cable
    top: End
    bottom: End
    body: Body | None
    winch: Winch
    initial: Initial
    solver: Solver
    seabed: Seabed | None = None
    source_path: str | None = dataclasses.field(default=None, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (TOML-able, lists not tuples) that `load_scenario` turns back into this scenario.

        Resolved values are written; of each exclusive pair only one half is kept (cable.mass_per_length,
        body.volume), and keys without a value (position of a free end, an absent body) are left out.
        """
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        for table in TABLES:
            obj = getattr(self, table)
            if obj is None:
                continue
            d = {}
            for f in dataclasses.fields(obj):
                v = getattr(obj, f.name)
                if v is None or _TO_DICT_DROP.get(table) == f.name:
                    continue
                d[f.name] = _plain(v)
            out[table] = d
        return out

    def with_overrides(self, overrides: list[str] | dict[str, Any]) -> Scenario:
        """A new scenario with `--set`-style overrides applied (see `load_scenario`)."""
        return load_scenario(self, overrides)


def _plain(v: Any) -> Any:
    return [_plain(x) for x in v] if isinstance(v, tuple) else v


# ----------------------------------------------------------------------------------------------- validation

def _g(x: float) -> str:
    return f"{x:g}"


def _range_text(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> str:
    return f"{'(' if lo_open else '['}{_g(lo)}, {_g(hi)}{')' if hi_open else ']'}"


def _unit_text(unit: str) -> str:
    return "" if unit in ("-", "") else f" ({unit})"


def _number(key: str, what: str, v: Any, lo: float, hi: float, integer: bool = False,
            lo_open: bool = False, hi_open: bool = False, unit: str = "") -> float | int:
    """Check one number: type (bool is never a number), finiteness, range. Returns float (or int)."""
    expect = f"{'an integer' if integer else 'a number'} in {_range_text(lo, hi, lo_open, hi_open)}"
    expect += _unit_text(unit)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        raise ScenarioError(key, f"{what}must be {expect}, got {v!r} ({type(v).__name__})")
    if not integer:
        try:
            v = float(v)
        except OverflowError:
            raise ScenarioError(key, f"{what}must be {expect}, got {v!r}") from None
        if not math.isfinite(v):
            raise ScenarioError(key, f"{what}must be finite, {expect}, got {v!r}")
    if v < lo or v > hi or (lo_open and v == lo) or (hi_open and v == hi):
        raise ScenarioError(key, f"{what}must be {expect}, got {v!r}")
    return v


def _convert(key: str, spec: Spec, v: Any) -> Any:
    """Validate one given value against its spec; returns the stored form (floats, tuples)."""
    kind = spec.kind
    if kind in ("float", "int"):
        return _number(key, "", v, spec.lo, spec.hi, kind == "int", spec.lo_open, spec.hi_open, spec.unit)
    if kind == "bool":
        if not isinstance(v, bool):
            raise ScenarioError(key, f"must be true or false, got {v!r}")
        return v
    if kind == "str":
        if not isinstance(v, str):
            raise ScenarioError(key, f"must be a string, got {v!r}")
        return v
    if kind == "choice":
        if not isinstance(v, str) or v not in spec.choices:
            allowed = ", ".join(repr(c) for c in spec.choices)
            raise ScenarioError(key, f"must be one of {allowed}, got {v!r}")
        return v
    if kind == "vec3":
        if not isinstance(v, (list, tuple)) or len(v) != 3:
            raise ScenarioError(key, f"must be a list of 3 numbers [x, y, z]{_unit_text(spec.unit)}, got {v!r}")
        vec = tuple(_number(key, f"component {i}: ", c, spec.lo, spec.hi, unit=spec.unit)
                    for i, c in enumerate(v))
        if spec.unit_vector:
            norm = math.sqrt(sum(c * c for c in vec))
            if not norm > 0.0 or not math.isfinite(norm):
                raise ScenarioError(key, f"must be a non-zero direction, got {v!r}")
            vec = tuple(c / norm for c in vec)
        return vec
    if kind == "rows":
        return _rows(key, spec, v)
    raise AssertionError(f"unknown spec kind {kind!r}")  # a bug in the spec table, not bad input


def _rows(key: str, spec: Spec, v: Any) -> tuple[tuple[float, ...], ...]:
    cols = spec.columns
    shape = "[" + ", ".join(c.name for c in cols) + "]"
    if not isinstance(v, (list, tuple)):
        raise ScenarioError(key, f"must be a list of rows {shape}, got {v!r}")
    rows = []
    for i, row in enumerate(v):
        if not isinstance(row, (list, tuple)) or len(row) != len(cols):
            raise ScenarioError(key, f"row {i}: must be a row of {len(cols)} numbers {shape}, got {row!r}")
        rows.append(tuple(_number(key, f"row {i}, {c.name}: ", x, c.lo, c.hi, c.integer, unit=c.unit)
                          for c, x in zip(cols, row)))
    if rows and len(rows) < spec.min_rows:
        raise ScenarioError(key, f"needs at least {spec.min_rows} rows {shape} (or none), got {len(rows)}")
    if spec.increasing:
        for i in range(1, len(rows)):
            if not rows[i][0] > rows[i - 1][0]:
                raise ScenarioError(key, f"{cols[0].name} must be strictly increasing, but row {i} has "
                                         f"{cols[0].name} = {_g(rows[i][0])} after {_g(rows[i - 1][0])}")
    return tuple(rows)


def _name(k: Any) -> str:
    """A key as it appears in messages (quoted when it is not a plain non-empty string)."""
    return k if isinstance(k, str) and k.strip() == k and k else repr(k)


def _specs(cls: type) -> dict[str, Spec]:
    return {f.name: f.metadata["spec"] for f in dataclasses.fields(cls)}


def _read_table(raw: dict[str, Any], table: str) -> tuple[dict[str, Any], set[str]]:
    """Validate the keys of one table; returns (values with plain defaults filled in, keys given)."""
    specs = _specs(TABLES[table])
    data = raw.get(table, {})
    if not isinstance(data, dict):
        raise ScenarioError(table, f"must be a table [{table}], got {data!r}")
    for k in data:
        if k not in specs:
            raise ScenarioError(f"{table}.{_name(k)}", f"unknown key; allowed: {', '.join(specs)}")
    values = {}
    for k, spec in specs.items():
        if k in data:
            values[k] = _convert(f"{table}.{k}", spec, data[k])
        elif spec.default is REQUIRED:
            raise ScenarioError(f"{table}.{k}", f"required key missing ({spec.doc}{_unit_text(spec.unit)})")
        else:
            values[k] = spec.default
    for k, spec in specs.items():
        if spec.when and k in data and values[k] != spec.default:
            other, allowed = spec.when
            if values[other] not in allowed:
                raise ScenarioError(f"{table}.{k}", f"only used when {table}.{other} is "
                                    f"{' or '.join(repr(a) for a in allowed)} (it is {values[other]!r}); "
                                    "remove it")
    pair = _EXCLUSIVE.get(table)
    if pair:
        a, b = pair
        if a in data and b in data:
            raise ScenarioError(f"{table}.{b}", f"give either {table}.{a} or {table}.{b}, not both")
        if a not in data and b not in data:
            raise ScenarioError(f"{table}.{a}", f"required: give {table}.{a}{_unit_text(specs[a].unit)} or "
                                f"{table}.{b}{_unit_text(specs[b].unit)}")
    return values, set(data)


def _derived(given_key: str, key: str, spec: Spec, value: float) -> float:
    """Range-check a value derived from `given_key` (so that to_dict() output always reloads)."""
    if value < spec.lo or value > spec.hi or (spec.lo_open and value == spec.lo) or not math.isfinite(value):
        raise ScenarioError(given_key, f"gives {key} = {_g(value)}, outside "
                            f"{_range_text(spec.lo, spec.hi, spec.lo_open, spec.hi_open)}{_unit_text(spec.unit)}")
    return value


def _resolve_environment(v: dict[str, Any]) -> Environment:
    if v["current_profile"] and any(c != 0.0 for c in v["current"]):
        raise ScenarioError("environment.current_profile", "give either current or current_profile")
    return Environment(**v)


def _resolve_cable(v: dict[str, Any], given: set[str]) -> Cable:
    specs = _specs(Cable)
    area = math.pi * v["diameter"] ** 2 / 4.0
    if "density" in given:
        v["mass_per_length"] = _derived("cable.density", "cable.mass_per_length", specs["mass_per_length"],
                                        v["density"] * area)
    else:
        v["density"] = _derived("cable.mass_per_length", "cable.density", specs["density"],
                                v["mass_per_length"] / area)
    if v["cd_tangential_basis"] == "circumference":
        v["cd_tangential"] = _derived("cable.cd_tangential", "the diameter-basis cd_tangential (pi*value)",
                                      specs["cd_tangential"], math.pi * v["cd_tangential"])
        v["cd_tangential_basis"] = "diameter"
    for i, row in enumerate(v["point_loads"]):
        if row[0] > v["elements"]:
            raise ScenarioError("cable.point_loads", f"row {i}: node_from_bottom must be in "
                                f"[0, {v['elements']}] (cable.elements = {v['elements']}), got {row[0]}")
    return Cable(**v)


def _resolve_end(which: str, v: dict[str, Any], given: set[str]) -> End:
    kind = v["type"]
    if which == "top" and kind == "body":
        raise ScenarioError("top.type", "must be one of 'fixed', 'prescribed', 'free' (a body can only be at "
                                        "the bottom end), got 'body'")
    if kind in ("fixed", "prescribed"):
        if "position" not in given:
            raise ScenarioError(f"{which}.position", f"required for a {kind} end (world frame, m)")
    else:
        if "position" in given:
            raise ScenarioError(f"{which}.position", f"not allowed for a {kind} end (its position follows "
                                                     "from the initial condition); remove it")
        v["position"] = None
    if v["bending"] == "clamped" and kind not in ("fixed", "prescribed"):
        raise ScenarioError(f"{which}.bending", f"'clamped' needs a fixed or prescribed end, not {kind!r}")
    if v["twist"] == "fixed" and kind == "free":
        raise ScenarioError(f"{which}.twist", "'fixed' twist needs an end that is not free")
    return End(**v)


def _resolve_body(v: dict[str, Any], given: set[str], env: Environment) -> Body:
    specs = _specs(Body)
    rho, g = (env.water_density if env.medium == "water" else 0.0), env.gravity
    if rho == 0.0 and "volume" not in given:
        if abs(v["wet_weight"] - v["mass"] * g) > 1e-9 * max(1.0, v["mass"] * g):
            raise ScenarioError("body.wet_weight", f"in air the weight is mass*gravity = {_g(v['mass'] * g)} N, "
                                f"got {_g(v['wet_weight'])}; give body.volume instead")
        v["volume"] = 0.0
        return Body(**v)
    if "volume" in given:
        v["wet_weight"] = (v["mass"] - rho * v["volume"]) * g
    else:
        if g == 0.0:
            raise ScenarioError("body.wet_weight", "cannot define the volume when environment.gravity = 0; "
                                               "give body.volume")
        if v["wet_weight"] > v["mass"] * g:
            raise ScenarioError("body.wet_weight", f"must be <= mass*gravity = {_g(v['mass'] * g)} N (the "
                                f"weight in air), got {_g(v['wet_weight'])}")
        v["volume"] = _derived("body.wet_weight", "body.volume", specs["volume"],
                               (v["mass"] - v["wet_weight"] / g) / rho)
    return Body(**v)


def _resolve_seabed(v: dict[str, Any], cable: Cable, top: End, bottom: End) -> Seabed:
    if v["stiffness"] is DERIVED:
        v["stiffness"] = 3e6 * cable.diameter
    if v["damping"] is DERIVED:
        v["damping"] = 3e5 * cable.diameter
    if v["body_stiffness"] is DERIVED:
        v["body_stiffness"] = v["stiffness"] * 1.0
    sb = Seabed(**v)
    for which, end in (("top", top), ("bottom", bottom)):
        if end.position is not None:
            height = sb.height(*(float(c) for c in end.position))
            if height < -1e-3:
                raise ScenarioError(f"{which}.position", f"is {_g(-height)} m below the seabed (seabed.depth = "
                                    f"{_g(sb.depth)} m, slopes {_g(sb.slope_x)}, {_g(sb.slope_y)}); put it on "
                                    "or above the seabed")
    return sb


def _resolve_winch(v: dict[str, Any], cable: Cable, top: End) -> Winch:
    if v["min_length"] is DERIVED:
        v["min_length"] = 0.05 * cable.length
    if v["element_length"] is DERIVED:
        v["element_length"] = cable.length / cable.elements
    if v["min_length"] > cable.length:
        raise ScenarioError("winch.min_length", f"must be <= cable.length = {_g(cable.length)} m, "
                                                f"got {_g(v['min_length'])}")
    if v["payout_schedule"] and top.type not in ("fixed", "prescribed"):
        raise ScenarioError("winch.payout_schedule", f"payout needs top.type 'fixed' or 'prescribed', "
                                                     f"not {top.type!r}")
    return Winch(**v)


def _build(raw: dict[str, Any], source_path: str | None) -> Scenario:
    """Validate a raw nested dict (as read from TOML) into a Scenario."""
    if not isinstance(raw, dict):
        raise ScenarioError("<scenario>", f"must be a table of tables, got {type(raw).__name__}")
    allowed = list(_TOP_KEYS) + list(TABLES)
    for k in raw:
        if k not in allowed:
            raise ScenarioError(_name(k), f"unknown key; allowed: {', '.join(allowed)}")
    for t in _REQUIRED_TABLES:
        if t not in raw:
            raise ScenarioError(t, f"required table [{t}] missing")
    top_values = {k: (_convert(k, s, raw[k]) if k in raw else s.default) for k, s in _TOP_KEYS.items()}
    read = {t: _read_table(raw, t) for t in TABLES if t not in _OPTIONAL_TABLES}
    env = _resolve_environment(read["environment"][0])
    cable = _resolve_cable(*read["cable"])
    top = _resolve_end("top", *read["top"])
    bottom = _resolve_end("bottom", *read["bottom"])
    if top.type == "free" and bottom.type in ("free", "body") and read["initial"][0].get("method") != "straight":
        raise ScenarioError("initial.method", "a cable with no fixed or prescribed end has no static "
                            "equilibrium: use initial.method = 'straight'")
    body = None
    if bottom.type == "body":
        if "body" not in raw:
            raise ScenarioError("body", "a [body] table is required when bottom.type = 'body'")
        body = _resolve_body(*_read_table(raw, "body"), env)
    elif "body" in raw:
        raise ScenarioError("body", f"[body] is only used when bottom.type = 'body' (it is {bottom.type!r})")
    seabed = _resolve_seabed(_read_table(raw, "seabed")[0], cable, top, bottom) if "seabed" in raw else None
    return Scenario(**top_values, environment=env, cable=cable, top=top, bottom=bottom, body=body, seabed=seabed,
                    winch=_resolve_winch(read["winch"][0], cable, top),
                    initial=Initial(**read["initial"][0]), solver=Solver(**read["solver"][0]),
                    source_path=source_path)


# ------------------------------------------------------------------------------------------ loading, overrides

def parse_value(text: str) -> Any:
    """A `--set` value: any TOML value (120, [0,0,0], "rk4", true); anything else is taken as a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def key_unit(key: str) -> str:
    """The unit of a dotted scenario key as the schema gives it ("m", "N", "-", ...); ScenarioError
    naming the key when there is no such key."""
    table, _, name = str(key).partition(".")
    if not name:
        if key in _TOP_KEYS:
            return _TOP_KEYS[key].unit
    elif table in TABLES and name in _specs(TABLES[table]):
        return _specs(TABLES[table])[name].unit
    raise ScenarioError(_name(key), "unknown key; use table.key as for --set (docs/scenarios.md)")


def _apply_overrides(raw: dict[str, Any], overrides: list[str] | dict[str, Any]) -> None:
    if isinstance(overrides, dict):
        items = list(overrides.items())
    elif isinstance(overrides, (list, tuple)):
        items = []
        for item in overrides:
            if not isinstance(item, str) or "=" not in item:
                raise ScenarioError(_name(item), "override must be 'dotted.key=value', e.g. cable.length=120")
            k, text = item.split("=", 1)
            items.append((k.strip(), parse_value(text)))
    else:
        raise ScenarioError("<overrides>", f"must be a list of 'key=value' strings or a dict, got {overrides!r}")
    for key, value in items:
        parts = str(key).split(".")
        if len(parts) == 1 and key in _TOP_KEYS:
            raw[key] = value
            continue
        if len(parts) != 2 or parts[0] not in TABLES:
            raise ScenarioError(_name(key), "unknown key; use table.key with table one of "
                                f"{', '.join(TABLES)} (or name, description)")
        if parts[1] not in _specs(TABLES[parts[0]]):
            raise ScenarioError(_name(key), f"unknown key; allowed: {', '.join(_specs(TABLES[parts[0]]))}")
        table, name = parts
        section = raw.setdefault(table, {})
        if not isinstance(section, dict):
            raise ScenarioError(table, f"must be a table [{table}], got {section!r}")
        pair = _EXCLUSIVE.get(table, ())
        if name in pair:  # setting one half of an exclusive pair replaces the other
            for other in pair:
                section.pop(other, None)
        section[name] = value


def load_scenario(source: str | Path | dict[str, Any] | Scenario,
                  overrides: list[str] | dict[str, Any] | None = None) -> Scenario:
    """Load and validate a scenario.

    source: path of a TOML file, a nested dict of the same structure, or a Scenario.
    overrides: ["cable.length=120", "solver.integrator=rk4", ...] (values parsed as TOML, bare words as
    strings) or {"cable.length": 120}. Raises ScenarioError naming the offending key on any bad input.
    """
    source_path = None
    if isinstance(source, Scenario):
        raw, source_path = source.to_dict(), source.source_path
    elif isinstance(source, dict):
        raw = copy.deepcopy(source)
    elif isinstance(source, (str, Path)):
        source_path = str(source)
        try:
            with open(source, "rb") as fh:
                raw = tomllib.load(fh)
        except FileNotFoundError:
            raise ScenarioError(source_path, "no such file") from None
        except OSError as exc:
            raise ScenarioError(source_path, f"cannot read: {exc.strerror or exc}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ScenarioError(source_path, f"not valid TOML: {exc}") from None
    else:
        raise ScenarioError("<source>", f"must be a file path, a dict or a Scenario, got {type(source).__name__}")
    if overrides:
        if not isinstance(raw, dict):
            raise ScenarioError("<scenario>", f"must be a table of tables, got {type(raw).__name__}")
        _apply_overrides(raw, overrides)
    return _build(raw, source_path)


# --------------------------------------------------------------------------------------------------- docs

def _spec_type(spec: Spec) -> str:
    if spec.kind == "choice":
        return " \\| ".join(f'"{c}"' for c in spec.choices)
    if spec.kind == "rows":
        return "rows [" + ", ".join(c.name for c in spec.columns) + "]"
    return {"float": "float", "int": "int", "bool": "bool", "str": "string", "vec3": "[x, y, z]"}[spec.kind]


def _spec_default(spec: Spec) -> str:
    d = spec.default
    if d is REQUIRED:
        return "**required**"
    if isinstance(d, _Sentinel):
        return spec.default_doc
    if isinstance(d, bool):
        return "true" if d else "false"
    if isinstance(d, str):
        return f'"{d}"'
    if isinstance(d, tuple):
        return "[" + ", ".join(_g(x) for x in d) + "]" if d else "[]"
    return _g(d)


def _spec_range(spec: Spec) -> str:
    if spec.kind in ("float", "int"):
        return _range_text(spec.lo, spec.hi, spec.lo_open, spec.hi_open)
    if spec.kind == "vec3":
        text = f"each in {_range_text(spec.lo, spec.hi)}"
        return text + ", non-zero, normalised" if spec.unit_vector else text
    if spec.kind == "rows":
        return "; ".join(f"{c.name} {'int ' if c.integer else ''}in {_range_text(c.lo, c.hi)}"
                         for c in spec.columns)
    return ""


def schema_markdown() -> str:
    """Markdown tables of every key (type, unit, default, range, meaning), one per TOML table."""
    out = ["### Top level", "", "| key | type | unit | default | range | meaning |", "|---|---|---|---|---|---|"]
    out += [f"| `{k}` | {_spec_type(s)} | – | {_spec_default(s)} | | {s.doc} |" for k, s in _TOP_KEYS.items()]
    titles = {"top": "[top] and [bottom] (ends)", "body": "[body] (only with bottom.type = \"body\")",
              "seabed": "[seabed] (optional: no table, no seabed)"}
    for table, cls in TABLES.items():
        if table == "bottom":
            continue
        out += ["", f"### {titles.get(table, f'[{table}]')}", "",
                "| key | type | unit | default | range | meaning |", "|---|---|---|---|---|---|"]
        for k, s in _specs(cls).items():
            unit = "–" if s.unit == "-" else s.unit
            doc = s.doc + (f" (only used when `{s.when[0]}` = "
                           f"{' or '.join(repr(a) for a in s.when[1])})" if s.when else "")
            doc = doc.replace("|", "\\|")
            out.append(f"| `{k}` | {_spec_type(s)} | {unit} | {_spec_default(s)} | {_spec_range(s)} | {doc} |")
    return "\n".join(out) + "\n"


# ------------------------------------------------------------------------------------------ run-time inputs

# |slope| (m/s^2) of a linearly changing run-time input (100 g): beyond any ship's or winch's
INPUT_DERIVATIVE_LIMIT = 1e3


def input_limits() -> dict[str, dict[str, Any]]:
    """Allowed ranges of the run-time inputs, derived from the schema's specs so that the Python API
    (``Simulation.set_inputs``, ``run``, ``step``), the CLI's ``--duration``, the FMU and the ROS node
    accept exactly what a scenario file may hold.

    name -> {"lo", "hi", "lo_open", "hi_open", "unit", "shape", "source"}; ``shape`` is () for a number,
    (3,) for a world-frame vector (the range bounds each component); ``source`` is the scenario key the
    range comes from:

    - ``ship_velocity``: the velocity columns of ``top.velocity_schedule`` (m/s, each component);
    - ``payout_rate``: the rate column of ``winch.payout_schedule`` (m/s, positive = paid out);
    - ``duration``: ``solver.duration`` (s), also the bound of one ``Simulation.step``;
    - ``ship_velocity_derivative``, ``payout_rate_derivative``: the slopes (m/s^2) of inputs that change
      linearly in time, each within +-INPUT_DERIVATIVE_LIMIT (the inputs themselves stay in their ranges).
    """
    velocity = _specs(End)["velocity_schedule"].columns[1:]
    rate = _specs(Winch)["payout_schedule"].columns[1]
    duration = _specs(Solver)["duration"]
    slope = {"lo": -INPUT_DERIVATIVE_LIMIT, "hi": INPUT_DERIVATIVE_LIMIT, "lo_open": False, "hi_open": False,
             "unit": "m/s^2"}
    return {
        "ship_velocity": {"lo": max(c.lo for c in velocity), "hi": min(c.hi for c in velocity),
                          "lo_open": False, "hi_open": False, "unit": velocity[0].unit, "shape": (3,),
                          "source": "top.velocity_schedule"},
        "payout_rate": {"lo": rate.lo, "hi": rate.hi, "lo_open": False, "hi_open": False, "unit": rate.unit,
                        "shape": (), "source": "winch.payout_schedule"},
        "ship_velocity_derivative": {**slope, "shape": (3,), "source": "INPUT_DERIVATIVE_LIMIT"},
        "payout_rate_derivative": {**slope, "shape": (), "source": "INPUT_DERIVATIVE_LIMIT"},
        "duration": {"lo": duration.lo, "hi": duration.hi, "lo_open": duration.lo_open,
                     "hi_open": duration.hi_open, "unit": duration.unit, "shape": (), "source": "solver.duration"},
    }
