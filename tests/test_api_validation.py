"""The Python API refuses misuse with an InputError naming the field and the allowed range, through
the same schema as the scenario files, and a refused call leaves the Simulation exactly as it was."""
from __future__ import annotations

import io
import math
import pickle
import zipfile

import numpy as np
import pytest

import cable_core
from cable_core import scenario as schema
from cable_core.outputs import tension_range
from cable_core.validation import STATE_FORMAT, STATE_VERSION, scenario_fingerprint
from support import release_case


def release(**overrides):
    """The paper's release case in 5 elements, 2 s."""
    return release_case(5, **{"solver.output_interval": 0.5, "solver.duration": 2.0, **overrides})


def fingerprint_of(sim) -> tuple:
    """Everything observable about a simulation's state, to prove that nothing changed."""
    cp = sim.checkpoint()
    return (sim.time, sim.steps, sim.model.n_nodes, sim.payout_rate(sim.time),
            tuple(sorted((k, v.tobytes()) for k, v in cp.items())))


@pytest.fixture(scope="module")
def sim():
    s = cable_core.Simulation(release())
    s.step(0.5)
    return s


# ------------------------------------------------------------------------- the limits are the schema's

def test_input_limits_come_from_the_scenario_specs():
    limits = schema.input_limits()
    end = {f.name: f.metadata["spec"] for f in schema.dataclasses.fields(schema.End)}
    winch = {f.name: f.metadata["spec"] for f in schema.dataclasses.fields(schema.Winch)}
    solver = {f.name: f.metadata["spec"] for f in schema.dataclasses.fields(schema.Solver)}
    vx = end["velocity_schedule"].columns[1]
    assert (limits["ship_velocity"]["lo"], limits["ship_velocity"]["hi"]) == (vx.lo, vx.hi) == (-100.0, 100.0)
    rate = winch["payout_schedule"].columns[1]
    assert (limits["payout_rate"]["lo"], limits["payout_rate"]["hi"]) == (rate.lo, rate.hi) == (-20.0, 20.0)
    assert limits["duration"]["hi"] == solver["duration"].hi == 1e7 and limits["duration"]["lo_open"]
    assert limits["ship_velocity"]["shape"] == (3,) and limits["payout_rate"]["unit"] == "m/s"


# ------------------------------------------------------------------------- set_inputs

@pytest.mark.parametrize("kwargs, field, words", [
    ({"ship_velocity": (1.0, 0.0)}, "ship_velocity", "3 numbers"),
    ({"ship_velocity": (1.0, 0.0, 0.0, 0.0)}, "ship_velocity", "3 numbers"),
    ({"ship_velocity": np.zeros((3, 1))}, "ship_velocity", "3 numbers"),
    ({"ship_velocity": (1000.0, 0.0, 0.0)}, "ship_velocity", "[-100, 100] m/s"),
    ({"ship_velocity": (0.0, 0.0, -100.5)}, "ship_velocity", "[-100, 100] m/s"),
    ({"ship_velocity": (np.nan, 0.0, 0.0)}, "ship_velocity", "[-100, 100] m/s"),
    ({"ship_velocity": "1,0,0"}, "ship_velocity", "str"),
    ({"ship_velocity": ("1", 0, 0)}, "ship_velocity", "str"),
    ({"ship_velocity": 1.0}, "ship_velocity", "3 numbers"),
    ({"ship_velocity": (True, 0, 0)}, "ship_velocity", "bool"),
    ({"payout_rate": 100.0}, "payout_rate", "[-20, 20] m/s"),
    ({"payout_rate": -20.001}, "payout_rate", "[-20, 20] m/s"),
    ({"payout_rate": "1"}, "payout_rate", "str"),
    ({"payout_rate": np.inf}, "payout_rate", "[-20, 20] m/s"),
    ({"payout_rate": [1.0]}, "payout_rate", "list"),
    ({"payout_rate": True}, "payout_rate", "bool"),
    # a good value next to a bad one: neither is applied
    ({"ship_velocity": (1.0, 0.0, 0.0), "payout_rate": 50.0}, "payout_rate", "[-20, 20] m/s"),
    ({"ship_velocity": (1.0, 0.0), "payout_rate": 1.0}, "ship_velocity", "3 numbers"),
])
def test_set_inputs_refuses_by_name_and_changes_nothing(sim, kwargs, field, words):
    before = fingerprint_of(sim)
    with pytest.raises(cable_core.InputError) as info:
        sim.set_inputs(**kwargs)
    assert info.value.field == field and str(info.value).startswith(f"{field}: ")
    assert words in str(info.value)
    assert "\n" not in str(info.value)
    assert fingerprint_of(sim) == before


def test_set_inputs_accepts_the_limits_and_numpy_values():
    s = cable_core.Simulation(release())
    s.set_inputs(ship_velocity=np.array([100.0, -100.0, 0.0]), payout_rate=np.float32(-20.0))
    assert s.payout_rate(s.time) == -20.0
    s.set_inputs(ship_velocity=[1, 0, 0], payout_rate=2)     # ints are numbers
    assert s.outputs()["ship_vx"] == 1.0 and s.payout_rate(s.time) == 2.0


# every refused value of each set_inputs field, in each form the checks take at once (floats, a tuple or
# list of floats, float64 and float32 arrays): the field named, with its range; a component refused at
# each position. (field, its range's text, the bounds, the keyword arguments that go with it)
INPUT_FIELDS = [
    ("ship_velocity", "[-100, 100] m/s", 100.0, {}),
    ("ship_velocity_derivative", "[-1000, 1000] m/s^2", 1e3, {"ship_velocity": (1.0, 0.0, 0.0)}),
    ("payout_rate", "[-20, 20] m/s", 20.0, {}),
    ("payout_rate_derivative", "[-1000, 1000] m/s^2", 1e3, {"payout_rate": 1.0}),
]


def bad_values(bound: float) -> list:
    """Floats just outside [-bound, bound], far outside and the non-finite ones."""
    return [math.nextafter(bound, math.inf), math.nextafter(-bound, -math.inf), 1.5 * bound, 1e300, math.nan,
            math.inf, -math.inf]


@pytest.mark.parametrize("field, range_words, bound, extra", INPUT_FIELDS, ids=[f[0] for f in INPUT_FIELDS])
def test_each_refused_input_names_its_field_and_range_in_every_form(sim, field, range_words, bound, extra):
    before = fingerprint_of(sim)
    for bad in bad_values(bound):
        if field.startswith("ship"):
            forms = []
            for i in range(3):
                c = [0.5, -0.5, 0.0]
                c[i] = bad
                forms += [tuple(c), c, np.array(c)]
                with np.errstate(over="ignore"):
                    single = np.array(c, dtype=np.float32)
                if not abs(single[i]) <= bound:         # (where float32 keeps it outside: not next to a bound)
                    forms.append(single)
        else:
            forms = [bad, np.float64(bad)]
        for value in forms:
            with pytest.raises(cable_core.InputError) as info:
                sim.set_inputs(**extra, **{field: value})
            message = str(info.value)
            assert info.value.field == field and message.startswith(f"{field}: "), (value, message)
            assert range_words in message and "got " in message and "\n" not in message, (value, message)
    assert fingerprint_of(sim) == before


@pytest.mark.parametrize("field, range_words, bound, extra", INPUT_FIELDS, ids=[f[0] for f in INPUT_FIELDS])
def test_inputs_at_their_bounds_are_taken_exactly(field, range_words, bound, extra):
    """The bounds themselves, -0.0 with its sign, float32 values converted exactly; a vector input is
    copied (changing the caller's array afterwards changes nothing)."""
    s = cable_core.Simulation(release())
    for value in (bound, -bound, -0.0, float(np.float32(0.1)), 0.1):
        if field.startswith("ship"):
            given = np.array([value, -value, 0.1], dtype=np.float32 if value == float(np.float32(0.1)) else float)
            for form in (tuple(given.tolist()), given.tolist(), given):
                s.set_inputs(**extra, **{field: form})
                top = s.ends.top
                held = top.commanded if field == "ship_velocity" else top.commanded_slope
                assert held.dtype == float and held.tolist() == given.tolist()
                assert [math.copysign(1.0, c) for c in held.tolist()] == [math.copysign(1.0, c) for c in
                                                                          given.tolist()]
                if form is given:
                    given[0] = 7.0
                    assert held[0] != 7.0
                    given[0] = value
        else:
            s.set_inputs(**extra, **{field: value})
            held = s._payout_command if field == "payout_rate" else s._payout_slope
            assert type(held) is float and held == value and math.copysign(1.0, held) == math.copysign(1.0, value)


def test_ship_velocity_of_a_fixed_top_is_refused():
    s = cable_core.Simulation(release(**{"top.type": "fixed", "top.velocity_schedule": []}))
    before = fingerprint_of(s)
    with pytest.raises(cable_core.InputError, match="ship_velocity.*'fixed'"):
        s.set_inputs(ship_velocity=(1.0, 0.0, 0.0), payout_rate=1.0)
    assert fingerprint_of(s) == before


# ------------------------------------------------------------------------- run, step

BAD_SECONDS = [0, 0.0, -5, math.nan, math.inf, -math.inf, 1e9, "3", None, True, [1.0], complex(1, 0)]


@pytest.mark.parametrize("value", BAD_SECONDS, ids=repr)
def test_step_refuses_bad_dt_by_name(sim, value):
    before = fingerprint_of(sim)
    with pytest.raises(cable_core.InputError) as info:
        sim.step(value)
    assert info.value.field == "dt" and "(0, 1e+07] s" in str(info.value)
    assert fingerprint_of(sim) == before


@pytest.mark.parametrize("value", [v for v in BAD_SECONDS if v is not None], ids=repr)
def test_run_refuses_bad_duration_by_name(sim, value):
    before = fingerprint_of(sim)
    with pytest.raises(cable_core.InputError) as info:
        sim.run(duration=value)
    assert info.value.field == "duration" and "(0, 1e+07] s" in str(info.value)
    assert fingerprint_of(sim) == before


def test_run_records_with_the_shared_rule():
    """Rows at t0, every output_interval and at the end; snapshots every snapshot_interval and at the end."""
    s = cable_core.Simulation(release(**{"solver.snapshot_interval": 1.0}))
    res = s.run(2.2)
    np.testing.assert_allclose(res.time, [0.0, 0.5, 1.0, 1.5, 2.0, 2.2], atol=1e-9)
    np.testing.assert_allclose(res.snapshot_times, [0.0, 1.0, 2.0, 2.2], atol=1e-9)
    assert len(res.snapshots) == 4 and res.snapshots[0].shape == (6, 3)


# ------------------------------------------------------------------------- set_state

def foreign_blobs(sim):
    """(name, blob, words expected in the message) for every kind of wrong state."""
    other = cable_core.Simulation(release(**{"cable.elements": 12}))
    good = sim.get_state()
    with np.load(io.BytesIO(good)) as z:
        arrays = {k: z[k] for k in z.files}

    def npz(**changes):
        d = {**arrays, **changes}
        d = {k: v for k, v in d.items() if v is not None}
        buf = io.BytesIO()
        np.savez(buf, **d)
        return buf.getvalue()

    pickled = io.BytesIO()
    np.save(pickled, np.array([{"q": 1}], dtype=object), allow_pickle=True)
    zipped = io.BytesIO()
    with zipfile.ZipFile(zipped, "w") as zf:
        zf.writestr("q.npy", b"not an array")
    return [
        ("another scenario (12 elements into 5)", other.get_state(), "another scenario"),
        ("another body mass", cable_core.Simulation(release(**{"body.mass": 300.0})).get_state(),
         "another scenario"),
        ("garbage bytes", b"\x00garbage" * 10, "not a cable-sim state"),
        ("empty", b"", "not a cable-sim state"),
        ("truncated", good[: len(good) // 2], "not a cable-sim state"),
        ("a pickle", pickle.dumps({"q": np.zeros((6, 3))}), "not a cable-sim state"),
        ("an object array", pickled.getvalue(), "not a cable-sim state"),
        ("a bad zip member", zipped.getvalue(), "not a cable-sim state"),
        ("an old untagged state", npz(format=None, version=None, fingerprint=None), "format tag"),
        ("wrong format tag", npz(format=np.array("something-else")), "format tag"),
        ("future version", npz(version=np.array(99)), "version"),
        ("node count mismatch", npz(q=np.zeros((13, 3))), "13 nodes"),
        ("short velocity array", npz(v=np.zeros((5, 3))), "'v'"),
        ("non-finite positions", npz(q=np.full((6, 3), np.nan)), "'q'"),
        ("zero element length", npz(L=np.zeros(5)), "positive"),
        ("missing time", npz(time=None), "'time'"),
        ("missing top motion", npz(top_base=None), "'top_base'"),
        ("a str", "state", "bytes"),
        ("None", None, "bytes"),
    ]


def test_set_state_refuses_every_foreign_state_and_changes_nothing(sim):
    for name, blob, words in foreign_blobs(sim):
        before = fingerprint_of(sim)
        with pytest.raises(cable_core.InputError) as info:
            sim.set_state(blob)
        assert info.value.field == "state", name
        assert words in str(info.value), (name, str(info.value))
        assert "\n" not in str(info.value), name
        assert fingerprint_of(sim) == before, name
    sim.step(0.5)           # and it still runs normally
    assert np.all(np.isfinite(sim.node_positions()))


def test_state_is_tagged_and_restores_across_run_lengths():
    sc = release()
    s = cable_core.Simulation(sc)
    s.step(1.0)
    blob = s.get_state()
    with np.load(io.BytesIO(blob), allow_pickle=False) as z:
        assert str(z["format"]) == STATE_FORMAT and int(z["version"]) == STATE_VERSION == 3
        assert str(z["fingerprint"]) == scenario_fingerprint(sc)
    longer = cable_core.Simulation(sc.with_overrides({"solver.duration": 700.0, "solver.output_interval": 1.0,
                                                      "name": "renamed"}))
    longer.set_state(blob)
    assert longer.time == s.time
    assert np.array_equal(longer.node_positions(), s.node_positions())


def test_run_refuses_a_progress_that_is_not_callable(sim):
    before = fingerprint_of(sim)
    with pytest.raises(cable_core.InputError, match="progress"):
        sim.run(1.0, progress=0.5)
    assert fingerprint_of(sim) == before
    seen = []
    cable_core.Simulation(release()).run(1.0, progress=seen.append)
    assert seen == [0.5, 1.0]


# ------------------------------------------------------------------------- outputs (cached per state)

def test_outputs_follow_the_inputs_and_return_a_new_dict():
    """outputs() computes the state's part once per state: the inputs set without a step still show, and
    a caller changing the dict it got (the FMU adds its missing outputs) changes nothing it gets next."""
    s = cable_core.Simulation(release())
    s.step(0.5)
    first = s.outputs()
    s.set_inputs(ship_velocity=(0.25, 0.5, -0.125), payout_rate=0.75)
    out = s.outputs()
    assert (out["ship_vx"], out["ship_vy"], out["ship_vz"], out["payout_rate"]) == (0.25, 0.5, -0.125, 0.75)
    assert {k: v for k, v in out.items() if k not in ("ship_vx", "ship_vy", "ship_vz", "payout_rate")} == \
        {k: v for k, v in first.items() if k not in ("ship_vx", "ship_vy", "ship_vz", "payout_rate")}
    out["tension_top"] = -1.0
    out["extra"] = 1.0
    again = s.outputs()
    assert again is not out and again["tension_top"] == first["tension_top"] and "extra" not in again
    assert list(again) == ["time"] + [k for k in cable_core.OUTPUT_UNITS if k in again and k != "time"]


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
def test_outputs_after_rollback_and_set_state_are_those_of_the_restored_state(compiled):
    s = cable_core.Simulation(release(), compiled=compiled)
    s.step(0.5)
    saved, blob, expected = s.checkpoint(), s.get_state(), s.outputs()
    s.set_inputs(ship_velocity=(0.5, 0.0, 0.0), payout_rate=0.5)
    s.step(0.5)
    moved = s.outputs()
    assert moved["tension_top"] != expected["tension_top"] and moved["time"] != expected["time"]
    s.rollback(saved)
    assert s.outputs() == expected
    s.step(0.5)
    s.set_state(blob)
    assert s.outputs() == expected


def test_tension_range_is_numpys_reductions_to_the_bit():
    """The list path of outputs.tension_range against np.minimum.reduce / np.maximum.reduce, sign of zero
    and NaN included (the two pick differently among +0 and -0)."""
    rng = np.random.default_rng(7)
    cases = [[0.0, -0.0], [-0.0, 0.0], [1.0, 0.0, -0.0, 2.0], [-1.0, -0.0, 0.0] + [-3.0] * 20, [0.0] * 5,
             [1.0, math.nan, 2.0], [math.nan, 1.0], [1.0, math.inf], [-math.inf, 1.0], [1e308, 1e308, -5.0],
             [5.0], *(rng.normal(0.0, 1e3, n) for n in (2, 12, 24, 100))]
    bits = lambda x: np.float64(x).tobytes()     # noqa: E731
    for values in cases:
        tension = np.array(values, dtype=float)
        least, greatest = tension_range(tension)
        assert type(least) is float and type(greatest) is float
        assert bits(least) == bits(np.minimum.reduce(tension)), values
        assert bits(greatest) == bits(np.maximum.reduce(tension)), values
