"""Scenario loading: shipped files, every error path (the key it names), overrides, round trips, docs."""

import copy
import math
import tomllib

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from cable_core.errors import ScenarioError
from cable_core.scenario import TABLES, Scenario, load_scenario, schema_markdown
from support import G, ROOT

SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))

KEYS_DOTTED = st.sampled_from(sorted(f"{t}.{k}" for t, cls in TABLES.items() for k in cls.__dataclass_fields__))

BASE = {
    "cable": {"length": 60.0, "diameter": 0.02, "mass_per_length": 1.0, "EA": 2e7},
    "top": {"type": "prescribed", "position": [0.0, 0.0, 0.0]},
    "bottom": {"type": "body"},
    "body": {"mass": 200.0, "wet_weight": 1200.0, "cda": 0.21},
}
DELETE = object()


def with_(path: str, value, base=BASE):
    """A copy of `base` with the dotted key set to value (value DELETE removes it)."""
    d = copy.deepcopy(base)
    parts = path.split(".")
    node = d
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    if value is DELETE:
        node.pop(parts[-1], None)
    else:
        node[parts[-1]] = value
    return d


def error_key(source, overrides=None) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(source, overrides)
    assert str(info.value).startswith(info.value.key + ": ")
    return info.value.key


# ------------------------------------------------------------------------------------------- shipped files

def test_all_shipped_scenarios_load():
    names = {p.stem for p in SCENARIOS}
    assert {"paper_flume", "paper_release_1p543", "paper_release_3p086", "mooring_oscillating_fairlead",
            "rov_umbilical"} <= names
    for p in SCENARIOS:
        sc = load_scenario(p)
        assert sc.name == p.stem
        assert sc.source_path == str(p)
        assert p.read_text().lstrip().startswith("#"), f"{p.name} needs a header comment"


@pytest.mark.parametrize("stem", ["paper_flume", "paper_release_1p543", "paper_release_3p086"])
def test_paper_files_state_the_drag_basis(stem):
    raw = tomllib.loads((ROOT / "scenarios" / f"{stem}.toml").read_text())
    assert raw["cable"]["cd_tangential_basis"] == "diameter"


@pytest.mark.parametrize("stem,speed", [("paper_release_1p543", 1.543), ("paper_release_3p086", 3.086)])
def test_release_cases_match_issue(stem, speed):
    sc = load_scenario(ROOT / "scenarios" / f"{stem}.toml")
    assert sc.top.velocity_schedule[-1] == (5.0, speed, 0.0, 0.0)
    sched = sc.winch.payout_schedule
    paid = sum(0.5 * (r0[1] + r1[1]) * (r1[0] - r0[0]) for r0, r1 in zip(sched, sched[1:]))
    assert sc.cable.length + paid == pytest.approx(120.0)
    assert sc.body.mass == 200.0 and sc.body.wet_weight == 1200.0
    # CdA = 0.2100 m^2 gives 1025 N at 3.086 m/s in sea water (issue 2)
    assert 0.5 * 1025.0 * sc.body.cda * 3.086 ** 2 == pytest.approx(1025.0, rel=2e-3)


def test_flume_sinker_is_physical():
    sc = load_scenario(ROOT / "scenarios" / "paper_flume.toml")
    assert sc.body.wet_weight == 8.9 and sc.body.drag_model == "none"
    assert sc.body.volume > 0.0
    assert sc.environment.current == (1.5433, 0.0, 0.0) and not sc.initial.with_current


def _catenary_length_vertex_at(h: float, v: float) -> float:
    """Length of the inextensible catenary over span h, rise v whose lowest point is its lower end."""
    a = brentq(lambda a: a * (math.cosh(h / a) - 1.0) - v, h / 50.0, 1e6)
    return a * math.sinh(h / a)


def test_mooring_line_never_sags_below_the_anchor_nor_overstretches():
    sc = load_scenario(ROOT / "scenarios" / "mooring_oscillating_fairlead.toml")
    anchor, fair, amp = sc.bottom.position, sc.top.position, sc.top.oscillation_amplitude
    for sign in (-1.0, 1.0):
        h = math.hypot(fair[0] + sign * amp[0] - anchor[0], fair[1] + sign * amp[1] - anchor[1])
        v = fair[2] + sign * amp[2] - anchor[2]
        assert sc.cable.length > math.hypot(h, v)  # never taut beyond elastic stretch
        assert sc.cable.length < _catenary_length_vertex_at(h, v)  # lowest point never below the anchor


# ------------------------------------------------------------------------------------------- resolved values

def test_defaults_and_derived_values():
    sc = load_scenario(BASE)
    assert sc.cable.density == pytest.approx(1.0 / (math.pi * 0.02 ** 2 / 4))
    assert sc.body.volume == pytest.approx((200.0 - 1200.0 / G) / 1025.0)
    assert sc.winch.min_length == pytest.approx(3.0)
    assert sc.winch.element_length == pytest.approx(3.0)  # 60 m / 20 default elements
    assert sc.solver.dt == 0.02 and sc.solver.integrator == "implicit"
    assert sc.bottom.position is None
    assert isinstance(sc.top.position, tuple) and all(isinstance(c, float) for c in sc.top.position)


def test_density_gives_mass_per_length():
    sc = load_scenario(with_("cable.density", 1500.0, with_("cable.mass_per_length", DELETE)))
    assert sc.cable.mass_per_length == pytest.approx(1500.0 * math.pi * 0.02 ** 2 / 4)


def test_volume_gives_wet_weight():
    d = with_("body.volume", 0.05, with_("body.wet_weight", DELETE))
    assert load_scenario(d).body.wet_weight == pytest.approx((200.0 - 1025.0 * 0.05) * G)


def test_circumference_basis_is_converted_to_diameter():
    sc = load_scenario(with_("cable.cd_tangential_basis", "circumference", with_("cable.cd_tangential", 0.008)))
    assert sc.cable.cd_tangential == pytest.approx(math.pi * 0.008)
    assert sc.cable.cd_tangential_basis == "diameter"


def test_unit_vectors_are_normalised():
    d = with_("top.bending", "clamped", with_("top.tangent", [3.0, 0.0, -4.0]))
    assert load_scenario(d).top.tangent == pytest.approx((0.6, 0.0, -0.8))


def test_frozen():
    sc = load_scenario(BASE)
    with pytest.raises(AttributeError):
        sc.cable.length = 1.0


# ------------------------------------------------------------------------------------------- error paths

@pytest.mark.parametrize("path,value,key", [
    ("cable.colour", "red", "cable.colour"),                      # unknown key
    ("bogus", {}, "bogus"),                                       # unknown table
    ("cable.length", -1.0, "cable.length"),                       # out of range
    ("cable.length", 0.0, "cable.length"),                        # below the lower bound
    ("cable.diameter", 2.5, "cable.diameter"),
    ("cable.length", "60", "cable.length"),                       # wrong type
    ("cable.length", True, "cable.length"),                       # bool is not a number
    ("cable.length", float("nan"), "cable.length"),               # NaN
    ("cable.EA", float("inf"), "cable.EA"),
    ("cable.elements", 20.0, "cable.elements"),                   # int required
    ("cable.elements", True, "cable.elements"),
    ("cable.elements", 0, "cable.elements"),
    ("cable.EA", DELETE, "cable.EA"),                             # missing required
    ("cable.mass_per_length", DELETE, "cable.mass_per_length"),   # neither mass_per_length nor density
    ("cable.density", 1500.0, "cable.density"),                   # both
    ("cable.cd_tangential_basis", "area", "cable.cd_tangential_basis"),
    ("cable.point_loads", [[21, 0, 0, 1]], "cable.point_loads"),  # node beyond elements
    ("cable.point_loads", [[1.5, 0, 0, 1]], "cable.point_loads"),  # node not an int
    ("environment.current", [0, 0], "environment.current"),
    ("environment.current", [0, 0, 11], "environment.current"),
    ("environment.water_density", 400, "environment.water_density"),
    ("environment", [1, 2], "environment"),                       # table of the wrong type
    ("environment.current_profile", [[0, 1, 0, 0]], "environment.current_profile"),  # one row
    ("environment.current_profile", [[-10, 1, 0, 0], [-20, 0, 0, 0]], "environment.current_profile"),
    ("environment.current_profile", [[-10, 1, 0, 0], [5, 0, 0, 0]], "environment.current_profile"),  # z > 0
    ("top.velocity_schedule", [[0, 0, 0, 0], [0, 1, 0, 0]], "top.velocity_schedule"),  # t not increasing
    ("top.velocity_schedule", [[0, 0, 0]], "top.velocity_schedule"),                  # row too short
    ("top.type", "body", "top.type"),
    ("top.type", "anchor", "top.type"),
    ("top.position", DELETE, "top.position"),
    ("bottom.position", [0, 0, -10], "bottom.position"),          # not allowed for a body end
    ("bottom.bending", "clamped", "bottom.bending"),
    ("top.tangent", [0, 0, 1], "top.tangent"),                    # only used when clamped
    ("top.rotation", 1.0, "top.rotation"),                        # only used with twist fixed
    ("bottom.type", "free", "body"),                              # [body] without a body end
    ("body", DELETE, "body"),                                     # body end without [body]
    ("body.mass", DELETE, "body.mass"),
    ("body.volume", 0.05, "body.wet_weight"),                     # both volume and wet_weight
    ("body.wet_weight", DELETE, "body.volume"),                   # neither
    ("body.wet_weight", 3000.0, "body.wet_weight"),               # heavier than mass*g: negative volume
    ("body.drag_force", 10.0, "body.drag_force"),                 # only used with drag_model constant
    ("body.drag_model", "none", "body.cda"),                      # cda given but not used
    ("winch.payout_schedule", [[0, 0], [10, 25]], "winch.payout_schedule"),
    ("winch.min_length", 70.0, "winch.min_length"),
    ("solver.integrator", "euler", "solver.integrator"),
    ("solver.dt", 0, "solver.dt"),
    ("solver.gauss_points", 7, "solver.gauss_points"),
    ("initial.with_current", 1, "initial.with_current"),
    ("initial.direction", [0, 0, 0], "initial.direction"),
    ("name", 3, "name"),
])
def test_error_names_the_key(path, value, key):
    assert error_key(with_(path, value)) == key


def test_error_message_has_range_and_unit():
    with pytest.raises(ScenarioError, match=r"cable\.length: must be a number in \[0.01, 100000\] \(m\), got -1"):
        load_scenario(with_("cable.length", -1.0))
    with pytest.raises(ScenarioError, match="unknown key; allowed: length, diameter"):
        load_scenario(with_("cable.colour", "red"))


def test_line_without_a_held_end_needs_a_straight_start():
    d = with_("top.type", "free", with_("top.position", DELETE, with_("bottom.type", "free",
                                                                      with_("body", DELETE))))
    assert error_key(d) == "initial.method"
    assert load_scenario(with_("initial.method", "straight", d)).top.position is None
    assert error_key(with_("top.type", "free", with_("top.position", DELETE))) == "initial.method"


def test_payout_needs_a_held_top():
    d = with_("top.type", "free", with_("top.position", DELETE, with_("bottom.type", "fixed",
              with_("bottom.position", [0, 0, -50], with_("body", DELETE)))))
    load_scenario(d)
    assert error_key(with_("winch.payout_schedule", [[0, 0], [10, 1]], d)) == "winch.payout_schedule"


def test_current_and_profile_are_exclusive():
    d = with_("environment.current", [1, 0, 0],
              with_("environment.current_profile", [[-50, 0, 0, 0], [0, 1, 0, 0]]))
    assert error_key(d) == "environment.current_profile"


def test_circumference_conversion_range_checked():
    d = with_("cable.cd_tangential_basis", "circumference", with_("cable.cd_tangential", 5.0))
    assert error_key(d) == "cable.cd_tangential"


def test_wet_weight_needs_gravity():
    assert error_key(with_("environment.gravity", 0.0)) == "body.wet_weight"


def test_file_errors(tmp_path):
    assert error_key(tmp_path / "missing.toml") == str(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[cable]\nlength = 60\ndiameter = = 3\n")
    with pytest.raises(ScenarioError, match="line 3") as info:
        load_scenario(bad)
    assert info.value.key == str(bad)
    assert error_key(42) == "<source>"


# ------------------------------------------------------------------------------------------- overrides

def test_overrides_strings_and_dict():
    sc = load_scenario(BASE, ["cable.length=120", "solver.integrator=rk4", 'name="x"',
                              "top.position=[1, 2, -3]", "initial.with_current=true"])
    assert sc.cable.length == 120.0 and sc.solver.integrator == "rk4" and sc.name == "x"
    assert sc.top.position == (1.0, 2.0, -3.0) and sc.initial.with_current is True
    assert sc.winch.min_length == pytest.approx(6.0)  # derived default follows the new length
    assert load_scenario(BASE, {"cable.elements": 7}).cable.elements == 7
    assert load_scenario(BASE).with_overrides(["solver.dt=0.1"]).solver.dt == 0.1


def test_override_of_an_exclusive_pair_replaces_the_other_half():
    sc = load_scenario(BASE, ["cable.density=1500", "body.volume=0.05"])
    assert sc.cable.density == 1500.0 and sc.body.volume == 0.05


def test_overrides_do_not_touch_the_source_dict():
    d = copy.deepcopy(BASE)
    load_scenario(d, ["cable.length=120", "solver.dt=0.1"])
    assert d == BASE


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(KEYS_DOTTED, st.text(max_size=12)).map("=".join) | st.text(max_size=20), max_size=3))
def test_random_overrides_load_or_raise_scenario_error(overrides):
    try:
        load_scenario(BASE, overrides)
    except ScenarioError as exc:
        assert exc.key


def test_override_on_a_file_keeps_source_path():
    p = ROOT / "scenarios" / "paper_release_1p543.toml"
    sc = load_scenario(p, ["cable.length=120"])
    assert sc.cable.length == 120.0 and sc.source_path == str(p)


@pytest.mark.parametrize("override,key", [
    ("cable.colour=red", "cable.colour"),
    ("cabel.length=3", "cabel.length"),
    ("length=3", "length"),
    ("cable.length.x=3", "cable.length.x"),
    ("cable.length", "cable.length"),          # no '='
    ("cable.length=-5", "cable.length"),       # parsed, then range-checked
    ("cable.length=abc", "cable.length"),      # bare word is a string: wrong type
    ("cable.length=nan", "cable.length"),
])
def test_bad_overrides_name_the_key(override, key):
    assert error_key(BASE, [override]) == key


# ------------------------------------------------------------------------------------------- round trip, docs

def test_round_trip_of_shipped_files():
    for p in SCENARIOS:
        sc = load_scenario(p)
        again = load_scenario(sc.to_dict())
        _close(again, sc)
        assert load_scenario(again.to_dict()) == again  # exact fixed point after one pass


def _close(a: Scenario, b: Scenario) -> bool:
    """Equal up to round-off in the derived halves of exclusive pairs."""
    da, db = a.to_dict(), b.to_dict()
    for table in TABLES:
        assert (table in da) == (table in db)
        for k, v in da.get(table, {}).items():
            w = db[table][k]
            if isinstance(v, float):
                assert v == pytest.approx(w, rel=1e-12, abs=1e-300), f"{table}.{k}"
            else:
                assert v == w, f"{table}.{k}"
    return True


def test_docs_contain_the_generated_schema():
    doc = (ROOT / "docs" / "scenarios.md").read_text()
    assert schema_markdown() in doc, "regenerate the tables in docs/scenarios.md from schema_markdown()"
    for cls in TABLES.values():
        for name in cls.__dataclass_fields__:
            assert f"`{name}`" in doc


# ------------------------------------------------------------------------------------------- properties

NUMERIC = [(t, f.name, f.metadata["spec"]) for t, cls in TABLES.items() if t != "bottom"
           for f in cls.__dataclass_fields__.values() if f.metadata["spec"].kind in ("float", "int")]
ANY_VALUE = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-10 ** 400, max_value=10 ** 400)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12)
KEYS = st.sampled_from(sorted({k for cls in TABLES.values() for k in cls.__dataclass_fields__} | set(TABLES)))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(KEYS | st.text(max_size=6),
                       st.dictionaries(KEYS | st.text(max_size=6), ANY_VALUE, max_size=6) | ANY_VALUE,
                       max_size=6))
def test_random_dicts_load_or_raise_scenario_error(raw):
    try:
        load_scenario(raw)
    except ScenarioError as exc:
        assert exc.key


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(NUMERIC), ANY_VALUE)
def test_random_values_for_numeric_keys(entry, value):
    table, name, spec = entry
    d = copy.deepcopy(BASE)
    for a, b in (("cable", "density"), ("body", "volume")):  # use the pair's other half when needed
        if (table, name) == (a, b):
            d[a].pop({"density": "mass_per_length", "volume": "wet_weight"}[b])
    d.setdefault(table, {})[name] = value
    try:
        sc = load_scenario(d)
    except ScenarioError as exc:
        assert exc.key
        return
    stored = getattr(getattr(sc, table), name)
    assert isinstance(stored, (int, float)) and not isinstance(stored, bool) and math.isfinite(stored)
    assert spec.lo <= value <= spec.hi


UNUSED_IN_BASE = {("cable", "density"), ("body", "volume"),  # other halves of pairs BASE already gives
                  ("body", "drag_force"), ("top", "rotation"), ("top", "rotation_rate")}  # inactive in BASE


def _valid_values():
    """Strategy: a dict of in-range values for several keys of BASE."""
    def num(spec):
        if spec.kind == "int":
            return st.integers(int(spec.lo), int(spec.hi))
        return st.floats(spec.lo, spec.hi, exclude_min=spec.lo_open, exclude_max=spec.hi_open)
    return st.fixed_dictionaries({}, optional={f"{t}.{n}": num(s) for t, n, s in NUMERIC
                                               if (t, n) not in UNUSED_IN_BASE})


@settings(max_examples=200, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(_valid_values(), st.sampled_from(["diameter", "circumference"]))
def test_valid_random_scenarios_round_trip(values, basis):
    values["cable.cd_tangential_basis"] = basis
    try:
        sc = load_scenario(BASE, values)
    except ScenarioError:
        assume(False)  # a cross-key rule (e.g. min_length > length) rejected the combination
    for key, value in values.items():
        table, name = key.split(".")
        stored = getattr(getattr(sc, table), name)
        if name == "cd_tangential" and basis == "circumference":
            assert stored == pytest.approx(math.pi * value)
        elif name != "cd_tangential_basis":
            assert stored == value
    again = load_scenario(sc.to_dict())
    _close(again, sc)
    assert load_scenario(again.to_dict()) == again
