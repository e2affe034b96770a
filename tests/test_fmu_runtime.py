"""CableTow.fmu at run time in fmpy: core agreement, steps, rollback, serialisation, reset, instances,
bad inputs and failures. Coarse mesh and short runs keep it fast."""
import gc
import math
import re
import shutil

import numpy as np
import pytest

pytest.importorskip("pythonfmu")
fmpy = pytest.importorskip("fmpy")

import cable_core  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE  # noqa: E402
from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE  # noqa: E402
from fmpy.fmi2 import calloc, free  # noqa: E402

from fmu.build import DEFAULT_SCENARIO, build_fmu  # noqa: E402
from cable_core import kernels  # noqa: E402  (the FMU runs the kernel when the host can: kernels.ENABLED)

FAST = {"cable.elements": 4, "solver.dt": 0.1}
DRIVE_OFF = {"winch.max_acceleration": 0.0}      # no winch drive: the payout input is the rate (exact lengths)
OUTPUT_KEYS = {"cable.tension_top": "tension_top", "cable.force_x": "force_top_x",
               "cable.force_z": "force_top_z", "cable.tension_min": "tension_min",
               "vehicle.depth": "body_depth", "vehicle.x": "body_x", "cable.layback": "layback",
               "cable.unstretched_length": "cable_length", "ship.tow_point_x": "top_x"}
U = 1.543


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    path = build_fmu(out_dir=tmp_path_factory.mktemp("fmu_rt"))
    unzip = fmpy.extract(str(path))
    yield path, unzip
    shutil.rmtree(unzip, ignore_errors=True)


class Instance:
    """An FMU2Slave with value references by name and the log messages it sent."""

    def __init__(self, fmu_dir, name="cable", params=None, start=0.0, init=True):
        path, unzip = fmu_dir
        self.md = fmpy.read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.messages = []

        def log(_env, _name, status, _category, message):
            self.messages.append((status, message.decode()))
            print(f"[{name} status {status}] {message.decode()}")    # shown by pytest on failure

        self._callbacks = fmi2CallbackFunctions(
            logger=fmi2CallbackLoggerTYPE(log), allocateMemory=fmi2CallbackAllocateMemoryTYPE(calloc),
            freeMemory=fmi2CallbackFreeMemoryTYPE(free))
        self.s = FMU2Slave(guid=self.md.guid, unzipDirectory=unzip, modelIdentifier="CableTow",
                           instanceName=name)
        self.s.instantiate(callbacks=self._callbacks, loggingOn=True)
        self.t = start
        if init:
            self.initialise(params, start)

    def initialise(self, params=None, start=0.0):
        self.s.setupExperiment(startTime=start)
        self.s.enterInitializationMode()
        for key, value in {**FAST, **(params or {})}.items():
            self.set(key, value)
        self.s.exitInitializationMode()
        self.t = start

    def set(self, name, value):
        kind = self.types[name]
        if kind == "Integer":
            self.s.setInteger([self.vr[name]], [value])
        elif kind == "String":
            self.s.setString([self.vr[name]], [value])
        else:
            self.s.setReal([self.vr[name]], [value])

    def get(self, name):
        return (self.s.getInteger if self.types[name] == "Integer" else self.s.getReal)([self.vr[name]])[0]

    def outputs(self):
        return {name: self.get(name) for name in OUTPUT_KEYS}

    def inputs(self, vx=U, payout=0.0):
        self.set("ship.velocity_x", vx)
        self.set("winch.payout_rate", payout)

    def step(self, h):
        self.s.doStep(currentCommunicationPoint=self.t, communicationStepSize=h)
        self.t += h

    def close(self):
        self.s.terminate()
        self.s.freeInstance()


def assert_discarded(inst, t, h, *fragments):
    """doStep(t, h) must return fmi2Discard with a logged discard message containing every fragment,
    and leave the outputs as they were."""
    before = inst.outputs()
    with pytest.raises(FMICallException) as err, np.errstate(all="ignore"):
        inst.s.doStep(currentCommunicationPoint=t, communicationStepSize=h)
    assert err.value.status == 2                               # fmi2Discard
    assert any(status == 2 and all(f in msg for f in fragments) for status, msg in inst.messages), \
        inst.messages
    assert inst.outputs() == before


def _core(overrides=None):
    sc = cable_core.load_scenario(DEFAULT_SCENARIO, overrides={**FAST, "solver.t_start": 0.0,
                                                               **(overrides or {})})
    return cable_core.Simulation(sc)


def _core_outputs(sim):
    out = sim.outputs()
    return {name: out[key] for name, key in OUTPUT_KEYS.items()}


def test_outputs_at_start_equal_the_core_initial_condition(fmu_dir):
    inst = Instance(fmu_dir)
    assert inst.outputs() == _core_outputs(_core())
    path = "numba" if kernels.ENABLED else "numpy"
    # the FMU's own core, under the build's name, from its own extraction (not the checkout's cable_core)
    assert any(re.search(rf"cable core cabletow_core_[0-9a-f]{{12}} \({re.escape(str(fmu_dir[1]))}/resources/"
                         rf"cabletow_core_[0-9a-f]{{12}}\) on {path}", m) for _s, m in inst.messages), inst.messages
    # hanging vertically at rest: depth = unstretched length + a tiny elastic stretch, no layback
    out = inst.outputs()
    assert out["vehicle.depth"] == pytest.approx(60.0, rel=1e-3)
    assert abs(out["cable.layback"]) < 1e-6
    assert inst.get("cable.n_nodes") == FAST["cable.elements"] + 1
    inst.close()


def _side_by_side(inst, sim):
    """15 steps of 0.2 s at the tow speed, paying out 0.5 m/s from the 6th, in the FMU and in the core:
    yields their outputs after each step."""
    for k in range(15):
        payout = 0.5 if k >= 5 else 0.0
        inst.inputs(U, payout)
        inst.step(0.2)
        sim.set_inputs(ship_velocity=(U, 0.0, 0.0), payout_rate=payout)
        sim.step(0.2)
        yield inst.outputs(), _core_outputs(sim)


def test_fmu_matches_core_bit_for_bit(fmu_dir):
    inst, sim = Instance(fmu_dir), _core()
    for fmu, core in _side_by_side(inst, sim):
        assert fmu == core
    # the default winch drive (0.5 m/s^2, 1 s) takes the 0.5 m/s step within its linear band: the rate
    # closes in as 0.5 (1 - exp(-t)) over the last 2 s, paying out 0.5 (2 - (1 - exp(-2))) m
    assert inst.get("cable.unstretched_length") == pytest.approx(60.0 + 0.5 * (1.0 + math.exp(-2.0)), rel=1e-12)
    inst.close()


def test_parameters_set_by_the_master_take_effect(fmu_dir):
    inst = Instance(fmu_dir, params={"cable.length": 80.0, "cable.elements": 8})
    assert inst.get("cable.unstretched_length") == 80.0
    assert inst.get("cable.length") == 80.0
    assert inst.get("cable.n_nodes") == 9
    assert inst.get("vehicle.depth") == pytest.approx(80.0, rel=1e-3)
    inst.close()
    other = Instance(fmu_dir, params={"scenario": "paper_release_3p086"})
    assert other.s.getString([other.vr["scenario"]])[0] == b"paper_release_3p086"
    other.close()


def test_bad_parameters_are_refused_at_initialisation(fmu_dir):
    for params, words in [({"cable.EA": -1.0}, ["cable.EA"]),
                          ({"scenario": "no_such_scenario"}, ["scenario", "paper_release_1p543"]),
                          ({"solver.dt": math.nan}, ["solver.dt", "finite"])]:
        inst = Instance(fmu_dir, init=False)
        with pytest.raises(FMICallException):
            inst.initialise(params)
        text = " ".join(m for _s, m in inst.messages)
        assert all(w in text for w in words), text
        inst.s.freeInstance()       # pythonfmu releases the failed instance's objects a second time here
        del inst
        gc.collect()                # ... which must not corrupt the interpreter (see _fatal_guard)
    healthy = Instance(fmu_dir)
    healthy.inputs(U, 0.0)
    healthy.step(0.2)
    healthy.close()


def test_jittered_steps_from_simulate_fmu_match_exact_steps(fmu_dir):
    path, _ = fmu_dir
    messages = []

    def logger(_c, _n, status, _cat, message):
        messages.append(message.decode())

    # rows at t <= 0 only: fmpy holds the last row, so the input is exactly U (interpolating between
    # two equal values can be off in the last bit)
    signal = np.array([(-1.0, U, 0.0), (0.0, U, 0.0)],
                      dtype=[("time", float), ("ship.velocity_x", float), ("winch.payout_rate", float)])
    res = fmpy.simulate_fmu(str(path), start_time=0.0, stop_time=3.0, output_interval=0.1, input=signal,
                            start_values=FAST, output=["cable.tension_top", "vehicle.depth"],
                            logger=logger, debug_logging=True)
    sim = _core()
    sim.set_inputs(ship_velocity=(U, 0.0, 0.0), payout_rate=0.0)
    for _ in range(30):
        sim.step(0.1)
    assert res["time"][-1] == pytest.approx(3.0)
    # the FMU rounds each step to whole nanoseconds: fmpy's jittered steps integrate exactly like 0.1 s
    assert res["cable.tension_top"][-1] == sim.outputs()["tension_top"]
    assert res["vehicle.depth"][-1] == sim.outputs()["body_depth"]
    assert not [m for m in messages if "differs from the FMU time" in m]


def test_steps_differing_in_the_last_bit_give_identical_results(fmu_dir):
    a, b = Instance(fmu_dir, "a"), Instance(fmu_dir, "b")
    for x in (a, b):
        x.inputs(U, 0.5)
    jitter = [0.19999999999999996, 0.20000000000000007, 0.2, 0.20000000000000018]
    for k in range(12):
        a.step(0.2)
        b.s.doStep(currentCommunicationPoint=b.t, communicationStepSize=jitter[k % 4])
        b.t = (k + 1) * 0.2
    assert a.outputs() == b.outputs()
    a.close()
    b.close()


def test_steps_below_the_clock_resolution_change_nothing(fmu_dir):
    inst = Instance(fmu_dir)
    inst.inputs(U, 0.0)
    before = inst.outputs()
    inst.s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-10)
    assert inst.outputs() == before
    inst.close()


def test_one_long_step_equals_many_short_steps(fmu_dir):
    a, b = Instance(fmu_dir, "a"), Instance(fmu_dir, "b")
    a.inputs(U, 0.3)
    b.inputs(U, 0.3)
    a.step(2.0)
    for _ in range(10):
        b.step(0.2)
    assert a.outputs() == b.outputs()       # the same 20 internal steps of solver.dt = 0.1 s
    a.close()
    b.close()


def test_rollback_restores_and_repeats_bit_identically(fmu_dir):
    inst = Instance(fmu_dir)
    inst.inputs(U, 0.0)
    inst.step(1.0)
    state, t = inst.s.getFMUstate(), inst.t
    before = inst.outputs()
    inst.inputs(U, 2.0)             # 8 m of payout: grows the top element past 5 m, inserts a node
    for _ in range(4):
        inst.step(1.0)
    first, nodes = inst.outputs(), inst.get("cable.n_nodes")
    assert nodes > FAST["cable.elements"] + 1
    inst.s.setFMUstate(state)
    inst.t = t
    assert inst.outputs() == before and inst.get("cable.n_nodes") == FAST["cable.elements"] + 1
    inst.inputs(U, 2.0)
    for _ in range(4):
        inst.step(1.0)
    assert inst.outputs() == first and inst.get("cable.n_nodes") == nodes
    inst.s.freeFMUstate(state)
    inst.close()


def test_serialized_state_continues_identically_in_a_fresh_instance(fmu_dir):
    a = Instance(fmu_dir, "a", params={"cable.EA": 1.5e7})
    a.inputs(U, 0.5)
    a.step(1.5)
    blob = a.s.serializeFMUstate(a.s.getFMUstate())
    a.inputs(0.8 * U, 0.2)
    a.step(1.0)
    b = Instance(fmu_dir, "b", init=False)
    b.initialise()                              # default parameters: the state carries EA
    b.s.setFMUstate(b.s.deSerializeFMUstate(bytes(blob)))
    b.t = 1.5
    assert b.get("cable.EA") == 1.5e7
    b.inputs(0.8 * U, 0.2)
    b.step(1.0)
    assert b.outputs() == a.outputs()
    a.close()
    b.close()


def test_reset_returns_to_the_fresh_initial_state(fmu_dir):
    inst = Instance(fmu_dir, params={"cable.length": 70.0})
    inst.inputs(U, 1.0)
    inst.step(2.0)
    inst.s.reset()
    inst.initialise()
    fresh = Instance(fmu_dir, "fresh")
    assert inst.outputs() == fresh.outputs()
    assert inst.get("cable.length") == 60.0
    inst.close()
    fresh.close()


def test_two_instances_are_independent(fmu_dir):
    alone = Instance(fmu_dir, "alone")
    alone.inputs(U, 0.0)
    alone.step(1.0)
    reference = alone.outputs()
    alone.close()
    a = Instance(fmu_dir, "a")
    b = Instance(fmu_dir, "b", params={"cable.length": 70.0, "cable.elements": 4, **DRIVE_OFF})
    a.inputs(U, 0.0)
    b.inputs(-U, 1.0)
    for _ in range(5):
        a.step(0.2)
        b.step(0.2)
    assert a.outputs() == reference
    assert b.get("cable.unstretched_length") == pytest.approx(71.0)
    a.close()
    b.close()


def test_load_run_unload_and_load_again(fmu_dir):
    results = []
    for _ in range(2):
        inst = Instance(fmu_dir)
        inst.inputs(U, 0.0)
        inst.step(0.5)
        results.append(inst.outputs())
        inst.close()
        del inst
    assert results[0] == results[1]


@pytest.mark.parametrize("name,value,h,expect", [
    ("winch.payout_rate", math.nan, 0.5, "winch.payout_rate = nan"),
    ("ship.velocity_x", math.inf, 0.5, "ship.velocity_x = inf"),
    ("ship.velocity_x", U, 0.0, "step size"),
    ("ship.velocity_x", U, -0.1, "step size"),
])
def test_bad_input_or_step_is_discarded_and_leaves_the_state(fmu_dir, name, value, h, expect):
    inst, clean = Instance(fmu_dir, "bad"), Instance(fmu_dir, "clean")
    for x in (inst, clean):
        x.inputs(U, 0.0)
        x.step(0.5)
    inst.set(name, value)
    assert_discarded(inst, inst.t, h, expect)
    inst.inputs(U, 0.0)
    inst.step(0.5)
    clean.step(0.5)
    assert inst.outputs() == clean.outputs()
    inst.close()
    clean.close()


def test_reel_in_past_the_limit_is_discarded_at_the_pre_step_state(fmu_dir):
    inst = Instance(fmu_dir, params=DRIVE_OFF)
    inst.inputs(U, 0.0)
    inst.step(0.5)
    inst.inputs(U, -20.0)           # 100 m of reel-in from a 60 m cable
    assert_discarded(inst, inst.t, 5.0, "min_length")
    inst.inputs(U, -1.0)            # a feasible retry
    inst.step(1.0)
    assert inst.get("cable.unstretched_length") == pytest.approx(59.0)
    inst.close()


def test_after_a_discarded_command_the_inputs_held_before_hold_again(fmu_dir):
    """A step Discarded with a new input leaves the core at the commands of the step before: setting
    those inputs again (values the core holds, so the FMU does not pass them to it again) continues
    exactly like an instance that never saw the refused command."""
    inst, clean = Instance(fmu_dir, "retry", params=DRIVE_OFF), Instance(fmu_dir, "clean", params=DRIVE_OFF)
    for x in (inst, clean):
        x.inputs(U, 0.0)
        x.step(0.5)
    inst.inputs(U, -20.0)           # 100 m of reel-in from a 60 m cable
    assert_discarded(inst, inst.t, 5.0, "min_length")
    inst.inputs(U, 0.0)
    for x in (inst, clean):
        for _ in range(3):
            x.step(0.5)
    assert inst.outputs() == clean.outputs()
    inst.close()
    clean.close()


def test_after_a_reel_in_discard_a_stop_command_brakes_the_drive(fmu_dir):
    """With the winch drive on (a pure 0.5 m/s^2 limit), reeling in at 1 m/s towards winch.min_length =
    59.5 m is Discarded at the limit; the master's retries with payout 0 succeed although the drive,
    2 s and 1 m from rest, would run on past the limit: the winch brakes to rest (payout_rate_actual
    0) above the limit and stays there."""
    inst = Instance(fmu_dir, params={"winch.min_length": 59.5, "winch.time_constant": 0.0})
    inst.inputs(U, -1.0)
    with pytest.raises(FMICallException):
        for _ in range(20):
            inst.step(0.5)
    assert any(status == 2 and "min_length" in m for status, m in inst.messages)
    inst.inputs(U, 0.0)
    for _ in range(4):
        inst.step(0.5)
        assert inst.get("cable.unstretched_length") >= 59.5
    assert inst.get("winch.payout_rate_actual") == 0.0
    assert inst.get("cable.unstretched_length") < 59.5 + 0.5
    inst.close()


def test_master_start_time_is_the_model_time(fmu_dir):
    inst = Instance(fmu_dir, start=100.0)
    inst.inputs(U, 0.0)
    for _ in range(3):
        inst.step(0.5)
    assert not [m for _s, m in inst.messages if "differs" in m]
    inst.close()


def test_parameter_change_after_initialisation_is_ignored_with_a_warning(fmu_dir):
    inst = Instance(fmu_dir)
    inst.s.setReal([inst.vr["cable.EA"]], [1.0e6])
    assert inst.get("cable.EA") == 2.0e7
    assert any(status == 1 and "cable.EA" in msg for status, msg in inst.messages)
    inst.close()


def test_diverging_solve_is_discarded_and_a_smaller_step_succeeds(fmu_dir):
    # explicit RK4 on 5 m elements with EA = 2e7 N (wave speed 4.5 km/s) and the default axial damping
    # (critical per element) is stable only below ~0.2 ms (docs/model.md)
    params = {"solver.integrator": "rk4", "solver.dt": 0.5, "cable.elements": 12}
    inst = Instance(fmu_dir, params=params)
    inst.inputs(U, 0.0)
    before = inst.outputs()
    assert_discarded(inst, 0.0, 1.0, "diverged")             # back at t = 0, not at t = 0.5
    for _ in range(5):
        inst.step(0.0002)
    assert all(math.isfinite(v) for v in inst.outputs().values())
    assert inst.get("cable.tension_top") == pytest.approx(before["cable.tension_top"], rel=0.05)
    inst.close()


def test_scenario_parameter_accepts_a_file_path(fmu_dir, tmp_path):
    own = tmp_path / "my_tow.toml"
    own.write_text(DEFAULT_SCENARIO.read_text().replace("length = 60.0", "length = 40.0"))
    inst = Instance(fmu_dir, params={"scenario": str(own)})
    assert inst.get("cable.unstretched_length") == 40.0
    assert inst.get("cable.length") == 40.0                 # parameters show the scenario in use
    inst.close()


@pytest.mark.parametrize("name", sorted(p.stem for p in DEFAULT_SCENARIO.parent.glob("*.toml")))
def test_every_bundled_scenario_runs_with_the_inputs_left_unset(fmu_dir, name):
    inst = Instance(fmu_dir, params={"scenario": name})
    sc = cable_core.load_scenario(DEFAULT_SCENARIO.parent / f"{name}.toml")
    assert inst.get("ship.velocity_x") == sc.initial.ship_velocity[0]
    assert inst.get("winch.payout_rate") == 0.0
    inst.step(0.2)
    assert inst.get("cable.unstretched_length") == pytest.approx(sc.cable.length)
    inst.close()


def test_fixed_top_scenario_discards_a_ship_velocity(fmu_dir):
    inst = Instance(fmu_dir, params={"scenario": "paper_flume"})
    inst.set("ship.velocity_x", 1.0)
    assert_discarded(inst, 0.0, 0.1, "'fixed'", "ship velocity")
    inst.close()


# ---- issue 11: the FMU in any host ----------------------------------------------------------------

def _start_values(md):
    return {v.name: v.start for v in md.modelVariables if v.causality == "parameter"}


def _set_all(inst, values):
    for name, start in values.items():
        kind = inst.types[name]
        inst.set(name, start if kind == "String" else int(start) if kind == "Integer" else float(start))


@pytest.mark.parametrize("scenario", ["rov_umbilical", "paper_flume"])
def test_a_host_writing_every_start_value_gets_the_chosen_scenario(fmu_dir, scenario):
    """Hosts that write every parameter's XML start value (the default scenario's) and pick another
    scenario get that scenario's values: a parameter set to its start value does not override."""
    inst = Instance(fmu_dir, init=False)
    inst.s.setupExperiment(startTime=0.0)
    inst.s.enterInitializationMode()
    _set_all(inst, {**_start_values(inst.md), "scenario": scenario})
    inst.s.exitInitializationMode()
    sc = cable_core.load_scenario(DEFAULT_SCENARIO.parent / f"{scenario}.toml")
    assert inst.get("cable.unstretched_length") == sc.cable.length
    assert inst.get("cable.length") == sc.cable.length
    assert inst.get("cable.n_nodes") == sc.cable.elements + 1
    inst.close()


def test_start_values_as_written_in_the_xml_count_as_start_values(tmp_path):
    """pythonfmu writes 16 significant digits: paper_flume's winch.min_length 0.18300000000000002 reads back
    as 0.183 from the XML; a host writing that still gets the chosen scenario's values."""
    path = build_fmu(DEFAULT_SCENARIO.parent / "paper_flume.toml", tmp_path)
    unzip = fmpy.extract(str(path))
    inst = Instance((path, unzip), init=False)
    starts = {v.name: v.start for v in fmpy.read_model_description(str(path)).modelVariables
              if v.causality == "parameter"}
    assert starts["winch.min_length"] == "0.183"
    inst.s.setupExperiment(startTime=0.0)
    inst.s.enterInitializationMode()
    _set_all(inst, {**starts, "scenario": "paper_release_1p543"})
    inst.s.exitInitializationMode()
    sc = cable_core.load_scenario(DEFAULT_SCENARIO)
    assert inst.get("cable.unstretched_length") == sc.cable.length
    assert inst.get("winch.min_length") == sc.winch.min_length
    inst.close()
    shutil.rmtree(unzip, ignore_errors=True)


def test_a_value_other_than_the_start_value_still_overrides(fmu_dir):
    inst = Instance(fmu_dir, params={"scenario": "rov_umbilical", "cable.length": 90.0})
    assert inst.get("cable.unstretched_length") == 90.0
    inst.close()


def test_parameter_out_of_its_schema_range_is_an_error_naming_it(fmu_dir):
    """fmi2Error (not fmi2Fatal) with the variable and its range from the scenario schema; the
    instance is still usable (reset, then a valid initialisation)."""
    inst = Instance(fmu_dir, init=False)
    inst.s.setupExperiment(startTime=0.0)
    inst.s.enterInitializationMode()
    with pytest.raises(FMICallException) as err:
        inst.set("cable.EA", 0.5)
    assert err.value.status == 3                                # fmi2Error
    assert any(s == 3 and "cable.EA = 0.5 is outside its range [1, 1e+12] N" in m for s, m in inst.messages)
    inst.s.exitInitializationMode()                             # the refused value was not taken
    assert inst.get("cable.EA") == 2.0e7
    inst.close()


def test_bad_scenario_is_an_error_and_reset_recovers(fmu_dir):
    inst = Instance(fmu_dir, init=False)
    inst.s.setupExperiment(startTime=0.0)
    inst.s.enterInitializationMode()
    inst.set("scenario", "no_such_scenario")
    with pytest.raises(FMICallException) as err:
        inst.s.exitInitializationMode()
    assert err.value.status == 3
    with pytest.raises(FMICallException) as err:
        inst.s.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
    assert err.value.status == 3
    inst.s.reset()
    inst.initialise()
    inst.inputs(U, 0.0)
    inst.step(0.2)
    assert inst.get("cable.unstretched_length") == 60.0
    inst.close()


@pytest.mark.parametrize("name,value,text", [
    ("winch.payout_rate", 25.0, "winch.payout_rate = 25.0 is outside its range [-20, 20] m/s"),
    ("ship.velocity_y", -150.0, "ship.velocity_y = -150.0 is outside its range [-100, 100] m/s"),
])
def test_input_out_of_its_range_is_discarded_naming_it(fmu_dir, name, value, text):
    inst = Instance(fmu_dir)
    inst.inputs(U, 0.0)
    inst.set(name, value)
    assert_discarded(inst, 0.0, 0.2, text)
    terminated = fmpy.fmi2.fmi2Boolean()
    inst.s.fmi2GetBooleanStatus(inst.s.component, fmpy.fmi2.fmi2Terminated, terminated)
    assert not terminated.value                                 # a Discard does not ask to stop
    inst.set(name, 0.0)
    inst.inputs(U, 0.0)
    inst.step(0.2)
    inst.close()


def test_input_derivative_out_of_its_range_is_discarded_naming_it(fmu_dir):
    """An input derivative is checked like an input (its local's range), and after the Discard it
    still holds for the retry until the master sets a valid one."""
    inst = Instance(fmu_dir)
    inst.inputs(U, 0.0)
    inst.s.setRealInputDerivatives([inst.vr["winch.payout_rate"]], [1], [2000.0])
    text = "winch.payout_rate_derivative = 2000.0 is outside its range [-1000, 1000] m/s2"
    assert_discarded(inst, 0.0, 0.2, text)
    assert_discarded(inst, 0.0, 0.2, text)
    inst.s.setRealInputDerivatives([inst.vr["winch.payout_rate"]], [1], [0.0])
    inst.step(0.2)
    inst.close()


def test_a_state_taken_with_an_input_out_of_range_restores_it(fmu_dir):
    """The inputs are part of the FMU state, checked again when it is restored: a state taken with an
    input out of its range Discards the next step after fmi2SetFMUstate, as it did before."""
    inst = Instance(fmu_dir)
    inst.inputs(U, 25.0)
    state = inst.s.getFMUstate()
    inst.inputs(U, 0.0)
    inst.step(0.2)
    inst.s.setFMUstate(state)
    inst.t = 0.0
    assert_discarded(inst, 0.0, 0.2, "winch.payout_rate = 25.0 is outside its range [-20, 20] m/s")
    inst.inputs(U, 0.0)
    inst.step(0.2)
    inst.s.freeFMUstate(state)
    inst.close()


def test_simulate_fmu_continues_after_a_discard(fmu_dir):
    """fmpy.simulate_fmu retries a discarded step (fmi2Terminated is false); the master fixes the input
    in step_finished and the run reaches the stop time (before: 3 rows, no exception)."""
    path, _ = fmu_dir
    inst = Instance(fmu_dir, init=False)
    fixed = []

    def step_finished(time, _recorder):
        if not fixed and any(s == 2 and "winch.payout_rate" in m for s, m in inst.messages):
            inst.set("winch.payout_rate", 0.5)
            fixed.append(time)
        return True

    res = fmpy.simulate_fmu(str(path), start_time=0.0, stop_time=1.0, output_interval=0.1, fmu_instance=inst.s,
                            start_values={**FAST, **DRIVE_OFF, "winch.payout_rate": 25.0, "ship.velocity_x": U},
                            output=["cable.unstretched_length"], step_finished=step_finished, terminate=False)
    assert fixed == [0.0]
    assert res["time"][-1] == pytest.approx(1.0)
    assert res["cable.unstretched_length"][-1] == pytest.approx(60.5, rel=1e-9)
    inst.s.freeInstance()


# a new process's FMU instance, initialised with the default parameters: argv[1] the FMU, argv[2] "log" for
# fmpy's printing logger; then the test's own lines
PROCESS_SCRIPT = """
import json, sys
import fmpy
from fmpy.fmi2 import FMU2Slave
fmu = sys.argv[1]
unzip = fmpy.extract(fmu)
md = fmpy.read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="CableTow", instanceName="process")
s.instantiate(loggingOn=sys.argv[2] == "log")
s.setupExperiment(startTime=0.0)
s.enterInitializationMode()
"""
STATE_SCRIPT = PROCESS_SCRIPT + """
blob, t = open(sys.argv[3], "rb").read(), float(sys.argv[4])
s.exitInitializationMode()
s.setFMUstate(s.deSerializeFMUstate(blob))
s.setReal([vr["ship.velocity_x"], vr["winch.payout_rate"]], [json.loads(sys.argv[5]), 0.2])
s.doStep(currentCommunicationPoint=t, communicationStepSize=1.0)
print(json.dumps({n: s.getReal([vr[n]])[0] for n in json.loads(sys.argv[6])}))
s.terminate()
s.freeInstance()
"""


def test_serialized_state_restores_in_a_fresh_process_and_extraction(fmu_dir, tmp_path):
    """The state carries the scenario file's content: after the extraction it came from is deleted, a new
    process with its own extraction continues bit-identically (a parameter differs from the defaults)."""
    import json
    import subprocess
    import sys
    path, _ = fmu_dir
    own = fmpy.extract(str(path))
    a = Instance((path, own), "a", params={"cable.EA": 1.5e7, "scenario": "paper_release_3p086"})
    a.inputs(U, 0.5)
    a.step(1.5)
    (tmp_path / "state.bin").write_bytes(bytes(a.s.serializeFMUstate(a.s.getFMUstate())))
    a.inputs(0.8 * U, 0.2)
    a.step(1.0)
    expected = a.outputs()
    a.close()
    shutil.rmtree(own)
    run = subprocess.run([sys.executable, "-c", STATE_SCRIPT, str(path), "quiet", str(tmp_path / "state.bin"), "1.5",
                          json.dumps(0.8 * U), json.dumps(list(OUTPUT_KEYS))], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout.splitlines()[-1]) == expected


def test_a_foreign_state_is_an_error_not_fatal(fmu_dir):
    inst = Instance(fmu_dir)
    with pytest.raises(FMICallException) as err:
        inst.s.setFMUstate(inst.s.deSerializeFMUstate(b"not a state"))
    assert err.value.status == 3
    inst.inputs(U, 0.0)
    inst.step(0.2)                                              # the instance carries on
    inst.close()


def test_two_builds_run_their_own_core_in_one_process(fmu_dir, tmp_path):
    other = build_fmu(out_dir=tmp_path)
    unzip = fmpy.extract(str(other))
    a, b = Instance(fmu_dir, "a"), Instance((other, unzip), "b")
    names = [re.search(r"cable core (cabletow_core_[0-9a-f]{12}) \((.*)\) on", m).groups()
             for inst in (a, b) for _s, m in inst.messages if "cable core" in m]
    assert len(names) == 2 and names[0][0] != names[1][0]
    assert names[0][1].startswith(str(fmu_dir[1])) and names[1][1].startswith(str(unzip))
    import sys
    assert {names[0][0], names[1][0]} <= set(sys.modules)
    for x in (a, b):
        x.inputs(U, 0.0)
        x.step(0.2)
    assert a.outputs() == b.outputs()
    a.close()
    b.close()
    shutil.rmtree(unzip, ignore_errors=True)


def test_slack_outputs_are_exposed(fmu_dir):
    inst = Instance(fmu_dir)
    inst.inputs(U, 0.0)
    inst.step(0.2)
    core = _core()
    core.set_inputs(ship_velocity=(U, 0.0, 0.0), payout_rate=0.0)
    core.step(0.2)
    out = core.outputs()
    for name, key in [("cable.slack_length", "slack_length"), ("cable.slack_fraction", "slack_fraction"),
                      ("cable.tension_min_s", "tension_min_s")]:
        assert inst.get(name) == out.get(key, 0.0)
    inst.close()


def test_instantiate_free_cycles_leave_no_python_objects_behind(fmu_dir):
    """gc-tracked objects and sys.path stay flat over instantiate/initialise/step/free cycles
    (bench/fmu_leak.py measures 100 cycles and the RSS)."""
    import sys

    def cycle():
        inst = Instance(fmu_dir, "leak")
        inst.inputs(U, 0.0)
        inst.step(0.2)
        inst.close()
        del inst

    for _ in range(3):
        cycle()
    gc.collect()
    objects, path = len(gc.get_objects()), list(sys.path)
    for _ in range(20):
        cycle()
    gc.collect()
    assert len(gc.get_objects()) - objects < 20          # issue 11 measured +136 per cycle before
    assert sys.path == path


def test_fmpy_in_an_unpack_folder_with_odd_characters(fmu_dir, tmp_path):
    """fmpy percent-encodes the resource URI (%20, %C3%B8, %23, %25): the FMU decodes all of it."""
    path, _ = fmu_dir
    odd = tmp_path / "unpack a b ø#%" / "CableTow"
    fmpy.extract(str(path), unzipdir=str(odd))
    inst = Instance((path, str(odd)), "odd")
    inst.inputs(U, 0.0)
    inst.step(0.2)
    reference = Instance(fmu_dir, "plain")
    reference.inputs(U, 0.0)
    reference.step(0.2)
    assert inst.outputs() == reference.outputs()
    # messages are printf formats with every '%' doubled: this raw ctypes logger sees '%%' (fmpy's own
    # logger proxy, used by simulate_fmu, formats them back to '%')
    assert any(f"resources {odd}/resources".replace("%", "%%") in m for _s, m in inst.messages)
    inst.close()
    reference.close()


def test_logging_off_still_reports_warnings_discards_and_errors(fmu_dir):
    inst = Instance(fmu_dir, init=False)
    inst.s.setDebugLogging(False, [])
    inst.initialise()
    assert not [m for _s, m in inst.messages if "cable core" in m]      # an OK message: logging is off
    inst.set("winch.payout_rate", math.nan)
    assert_discarded(inst, 0.0, 0.2, "winch.payout_rate = nan")
    inst.s.setDebugLogging(True, ["logStatusError"])                  # only that category (and >= warning)
    inst.s.reset()
    inst.messages.clear()
    inst.initialise()
    assert not [m for _s, m in inst.messages if "cable core" in m]
    inst.close()


RAMP = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 1.0], [6.0, 1.0], [8.0, 0.0]])   # payout setpoint [t, m/s]


def _ramp_runs(fmu_dir, params, derivatives=False, seconds=10.0, h=0.1):
    """Top tensions of the FMU fed RAMP at steps of h s (hanging case, ship at rest), its value at each
    communication point held (or, with ``derivatives``, interpolated through fmi2SetRealInputDerivatives)
    and of the core running the same RAMP as its continuous schedule, at the same times."""
    inst = Instance(fmu_dir, params=params)
    sim = _core({**params, "top.velocity_schedule": [], "winch.payout_schedule": RAMP.tolist()})
    fmu_T, core_T = [], []
    for k in range(round(seconds / h)):
        t = k * h
        inst.inputs(0.0, float(np.interp(t, RAMP[:, 0], RAMP[:, 1])))
        if derivatives:
            i = np.searchsorted(RAMP[:, 0], t, side="right") - 1
            slope = (RAMP[i + 1, 1] - RAMP[i, 1]) / (RAMP[i + 1, 0] - RAMP[i, 0]) if i + 1 < len(RAMP) else 0.0
            inst.s.setRealInputDerivatives([inst.vr["winch.payout_rate"]], [1], [slope])
        inst.step(h)
        sim.step(h)
        fmu_T.append(inst.get("cable.tension_top"))
        core_T.append(sim.outputs()["tension_top"])
    lengths = inst.get("cable.unstretched_length"), sim.outputs()["cable_length"]
    inst.close()
    return np.array(fmu_T), np.array(core_T), lengths


def test_held_payout_ramp_at_0p1_s_reproduces_the_continuous_ramp_through_the_winch_drive(fmu_dir):
    """A 0 -> 1 m/s -> 0 payout ramp (2 s ramps) fed at the default 0.1 s communication step, each value
    held (a staircase of 0.05 m/s jumps), against the core's run of the same ramp as a schedule. With the
    default drive (0.5 m/s^2, 1 s) the rate cannot jump: the held staircase is the ramp delayed by half a
    step on average, and the tension, which follows the payout's acceleration smoothly over the drive's
    time constant, differs by about its rate of change times that delay: under 1 % of the peak
    (measured 0.71 %; 0.52 % with the paper's 12 elements while towing). Without the drive each jump
    sends an axial wave of m c dv ~ 220 N: the same feed then differs by 13 %."""
    fmu_T, core_T, (fmu_L, core_L) = _ramp_runs(fmu_dir, {})
    assert fmu_L == pytest.approx(core_L, abs=0.01)             # both 65 m less the drive's tail (~6 cm)
    assert np.abs(fmu_T - core_T).max() < 0.01 * core_T.max()
    fmu_T, core_T, _ = _ramp_runs(fmu_dir, DRIVE_OFF)
    assert np.abs(fmu_T - core_T).max() > 0.05 * core_T.max()


def test_input_derivatives_reproduce_the_ramp_without_the_drive(fmu_dir):
    """The same ramp with the drive off, each communication point giving the value and its slope
    (fmi2SetRealInputDerivatives, order 1): the FMU's command is the schedule's own line over every
    step, so the tension matches the core's to round-off (1e-5 relative, measured 7e-7: the command's
    last bits differ, p + dp (t - t0) against the schedule's interpolation, and node insertion
    amplifies them), where the held staircase differed by 13 % (test above)."""
    fmu_T, core_T, (fmu_L, core_L) = _ramp_runs(fmu_dir, DRIVE_OFF, derivatives=True)
    assert fmu_L == pytest.approx(65.0, abs=1e-9) and core_L == pytest.approx(65.0, abs=1e-9)
    np.testing.assert_allclose(fmu_T, core_T, rtol=1e-5)


def test_input_derivatives_are_refused_unless_first_order_of_an_input(fmu_dir):
    """Order 2, or a derivative of an output, is fmi2Error with a message, and nothing is set: the next
    step holds the input (no slope). A derivative holds for one step only."""
    inst = Instance(fmu_dir, params=DRIVE_OFF)
    inst.inputs(0.0, 0.0)
    rate = inst.vr["winch.payout_rate"]
    for vrs, order, text in (([rate], [2], "only first derivatives"),
                             ([rate, inst.vr["cable.tension_top"]], [1, 1], "not a continuous real input")):
        with pytest.raises(FMICallException) as err:
            inst.s.setRealInputDerivatives(vrs, order, [1.0] * len(vrs))
        assert err.value.status == 3 and any(text in m for _s, m in inst.messages), inst.messages
    inst.step(1.0)
    assert inst.get("cable.unstretched_length") == 60.0
    inst.s.setRealInputDerivatives([rate], [1], [0.5])
    assert inst.get("winch.payout_rate_derivative") == 0.5
    inst.step(1.0)                                           # 0 -> 0.5 m/s over the step: 0.25 m
    assert inst.get("winch.payout_rate_derivative") == 0.0
    inst.step(1.0)                                           # held at 0 again
    assert inst.get("cable.unstretched_length") == pytest.approx(60.25, abs=1e-12)
    inst.close()


def test_state_mid_drive_ramp_with_a_pending_derivative_restores_bit_identically(fmu_dir):
    """getFMUstate in the middle of a drive ramp with an input derivative set for the next step:
    restoring it and repeating the steps gives bit-identical outputs (the drive's rate included)."""
    inst = Instance(fmu_dir)
    inst.inputs(U, 1.5)
    inst.step(1.0)
    inst.s.setRealInputDerivatives([inst.vr["ship.velocity_x"]], [1], [0.05])
    state, t = inst.s.getFMUstate(), inst.t
    actual = inst.get("winch.payout_rate_actual")
    assert 0.0 < actual < 1.5

    def steps():
        for _ in range(3):
            inst.step(0.5)
        return {**inst.outputs(), "rate": inst.get("winch.payout_rate_actual")}
    first = steps()
    inst.s.setFMUstate(state)
    inst.t = t
    assert inst.get("winch.payout_rate_actual") == actual
    assert steps() == first
    inst.s.freeFMUstate(state)
    inst.close()


def test_the_fmu_runs_compiled_by_default_and_equals_the_numpy_path(fmu_dir):
    """With numba in the host, the FMU runs the numba kernel (its log says so) and its outputs over 15 steps
    with payout equal the core on numpy to 1e-7 relative (+1e-6 N or m absolute): the parity of
    tests/test_kernels.py's simulation test (round-off, amplified by Newton's stop); a wrong term would
    differ by 1e-3 or more."""
    if not kernels.ENABLED:
        pytest.skip("numba not importable or CABLE_CORE_JIT=0: the FMU runs on numpy")
    inst = Instance(fmu_dir)
    assert any(re.search(r"cable core cabletow_core_\w+ \(.*\) on numba \(numba cache ", m)
               for _s, m in inst.messages), inst.messages
    sim = cable_core.Simulation(cable_core.load_scenario(DEFAULT_SCENARIO, overrides={**FAST, "solver.t_start": 0.0}),
                                compiled=False)
    assert sim.model.evaluation == "numpy"
    for fmu, core in _side_by_side(inst, sim):
        np.testing.assert_allclose([fmu[n] for n in OUTPUT_KEYS], [core[n] for n in OUTPUT_KEYS],
                                   rtol=1e-7, atol=1e-6)
    inst.close()


STEP_SCRIPT = PROCESS_SCRIPT + """
from numba.core.registry import CPUDispatcher
s.setInteger([vr["cable.elements"]], [4])
s.exitInitializationMode()
s.setReal([vr["ship.velocity_x"]], [1.543])
s.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.2)
core = [m for n, m in sys.modules.items() if n.startswith("cabletow_core_") and n.endswith(".kernels")]
dispatchers = [f for m in core for f in vars(m).values() if isinstance(f, CPUDispatcher)]
print(json.dumps({"unzip": str(unzip), "folder": str(sys.modules[core[0].__name__[:-8] + ".numba_cache"].CACHE_DIR),
                  "hits": sum(sum(f.stats.cache_hits.values()) for f in dispatchers),
                  "misses": sum(sum(f.stats.cache_misses.values()) for f in dispatchers)}))
s.terminate()
s.freeInstance()
"""


def _cache_listing(folder):
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in folder.iterdir()}


def test_a_new_process_with_a_fresh_extraction_loads_the_kernel_from_the_cache(fmu_dir):
    """The per-user numba cache is keyed on the bundled code's content, not on where it was extracted: after
    this process has run the FMU (compiling its kernel once), a new process extracting the same FMU to a
    new folder loads every kernel function from the cache (numba counts hits, no misses) and writes no
    cache file (names, inodes and mtimes unchanged). Counts, not times."""
    import json
    import subprocess
    import sys
    from pathlib import Path
    if not kernels.ENABLED:
        pytest.skip("numba not importable or CABLE_CORE_JIT=0: the FMU runs on numpy")
    inst = Instance(fmu_dir)
    inst.inputs(U, 0.0)
    inst.step(0.2)
    inst.close()
    tag = json.loads((Path(fmu_dir[1]) / "resources" / "cabletow_build.json").read_text())["tag"]
    folder = sys.modules[f"cabletow_core_{tag}.numba_cache"].CACHE_DIR
    assert folder is not None, sys.modules[f"cabletow_core_{tag}.numba_cache"].STATUS
    before = _cache_listing(folder)
    run = subprocess.run([sys.executable, "-c", STEP_SCRIPT, str(fmu_dir[0]), "quiet"], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout.splitlines()[-1])
    shutil.rmtree(out["unzip"], ignore_errors=True)
    assert out["unzip"] != str(fmu_dir[1]) and out["folder"] == str(folder)
    assert out["misses"] == 0 and out["hits"] >= 1, out
    assert _cache_listing(folder) == before


BLOCK_NUMBA = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name == "numba" or name.startswith("numba."):
            raise ImportError("numba blocked for this test")
sys.meta_path.insert(0, Block())
"""
NUMPY_SCRIPT = PROCESS_SCRIPT + """
s.setInteger([vr["cable.elements"]], [4])
s.exitInitializationMode()
s.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.2)
print("numba imported:", "numba" in sys.modules, "tension", s.getReal([vr["cable.tension_top"]])[0])
s.terminate()
s.freeInstance()
"""


@pytest.mark.parametrize("how, reason", [("block", "numba is not importable in this host"),
                                         ("env", "CABLE_CORE_JIT=0 in the host's environment")])
def test_without_numba_or_with_cable_core_jit_0_the_fmu_runs_numpy_and_says_why(fmu_dir, how, reason):
    """Without numba in the host (imports blocked) or with CABLE_CORE_JIT=0, the FMU runs the numpy path,
    logs which and why, and steps (the static tension of the 60 m tow is about 1.2 kN)."""
    import os
    import subprocess
    import sys
    env = {**os.environ, "CABLE_CORE_JIT": "0"} if how == "env" else dict(os.environ)
    script = BLOCK_NUMBA + NUMPY_SCRIPT if how == "block" else NUMPY_SCRIPT
    run = subprocess.run([sys.executable, "-c", script, str(fmu_dir[0]), "log"], capture_output=True,
                         text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr
    assert re.search(rf"on numpy \({re.escape(reason)}", run.stdout), run.stdout
    assert ("numba imported: False" in run.stdout) == (how == "block")
    assert 1000.0 < float(run.stdout.split("tension")[-1]) < 3000.0
