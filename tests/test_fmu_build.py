"""FMU build and modelDescription.xml patch: validation, units, structure, GUID, start values."""
import json
import os
import re
import subprocess
import sys
import tomllib
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest

pytest.importorskip("pythonfmu")
fmpy_validation = pytest.importorskip("fmpy.validation")

import cable_core  # noqa: E402
from fmu.build import build_fmu, build_ship_fmu, python_runtime  # noqa: E402
from fmu.model_description import VariableInfo, patch_model_description  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "paper_release_1p543.toml"
KNOT = 1852.0 / 3600.0  # m/s, by definition of the nautical mile


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmu_build")
    return build_fmu(out_dir=out), build_ship_fmu(out)


def _md(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


def _variables(root):
    return {sv.get("name"): sv for sv in root.find("ModelVariables")}


def test_fmpy_validate_passes(built):
    for fmu in built:
        assert fmpy_validation.validate_fmu(str(fmu)) == []


def test_fmu_manipulation_toolbox_finds_nothing_to_report(built):
    """A second, independent checker: FMU Manipulation Toolbox's -check validates modelDescription.xml
    against the FMI 2.0 XSD schema and runs its semantic checks; every log line must be INFO."""
    pytest.importorskip("fmu_manipulation_toolbox")
    for fmu in built:
        run = subprocess.run([sys.executable, "-m", "fmu_manipulation_toolbox", "-input", str(fmu), "-check"],
                             capture_output=True, text=True, timeout=120)
        log = run.stdout + run.stderr
        assert run.returncode == 0, log
        assert "compliant with FMI-2.0" in log and "No semantic error" in log, log
        levels = {line.split("|")[0].strip() for line in log.splitlines() if "|" in line}
        assert levels == {"INFO"}, log


def _tag(fmu):
    return json.loads(zipfile.ZipFile(fmu).read("resources/cabletow_build.json"))["tag"]


def test_fmu_contents_bundle_core_and_scenarios(built):
    names = set(zipfile.ZipFile(built[0]).namelist())
    tag = _tag(built[0])
    assert re.fullmatch("[0-9a-f]{12}", tag)
    # the FMU's own loader in front of pythonfmu's binary (renamed)
    assert {"binaries/linux64/CableTow.so", "binaries/linux64/cabletow_pythonfmu.so"} <= names
    # one build, one namespace: core and slave under names unique to the build
    assert f"resources/cabletow_core_{tag}/simulation.py" in names
    assert f"resources/cabletow_slave_{tag}.py" in names
    assert not any(n.startswith("resources/cable_core/") for n in names)
    assert f"resources/cabletow_core_{tag}/cli.py" not in names          # imports the project by name
    assert "resources/scenarios/paper_release_1p543.toml" in names
    module = zipfile.ZipFile(built[0]).read("resources/slavemodule.txt").decode().strip()
    assert module == f"cabletow_{tag}"
    assert f"from cabletow_slave_{tag} import CableTow" in zipfile.ZipFile(built[0]).read(
        f"resources/{module}.py").decode()
    assert not any("__pycache__" in n for n in names)
    ship = set(zipfile.ZipFile(built[1]).namelist())                    # the example ship has the loader too
    assert {"binaries/linux64/ShipSurge.so", "binaries/linux64/cabletow_pythonfmu.so"} <= ship


def test_every_build_has_its_own_namespace(built, tmp_path):
    assert _tag(build_fmu(out_dir=tmp_path)) != _tag(built[0])


def test_the_loader_needs_nothing_but_libc_and_records_the_python(built, tmp_path):
    zipfile.ZipFile(built[0]).extractall(tmp_path)
    shim = tmp_path / "binaries" / "linux64" / "CableTow.so"
    needed = subprocess.run(["readelf", "-d", str(shim)], capture_output=True, text=True).stdout
    libs = re.findall(r"\(NEEDED\).*\[(.+)\]", needed)
    assert libs and all(re.match(r"lib(c|dl|pthread)\.so", lib) for lib in libs), libs
    runtime = python_runtime()
    data = shim.read_bytes()
    assert runtime["libpython"].encode() in data and runtime["search_path"].encode() in data


def test_capability_flags_and_default_experiment(built):
    root = _md(built[0])
    cs = root.find("CoSimulation")
    assert cs.get("modelIdentifier") == "CableTow"
    assert cs.get("needsExecutionTool") == "false"
    assert cs.get("canGetAndSetFMUstate") == "true"
    assert cs.get("canSerializeFMUstate") == "true"
    assert cs.get("canHandleVariableCommunicationStepSize") == "true"
    # first input derivatives (the loader's fmi2SetRealInputDerivatives), no output derivatives
    assert cs.get("canInterpolateInputs") == "true" and cs.get("maxOutputDerivativeOrder") == "0"
    raw = tomllib.loads(SCENARIO.read_text())
    exp = root.find("DefaultExperiment")
    assert float(exp.get("startTime")) == raw["solver"].get("t_start", 0.0)
    assert float(exp.get("stopTime")) == raw["solver"]["duration"]
    assert float(exp.get("stepSize")) > 0


def test_every_real_has_a_defined_unit_and_display_units_convert(built):
    root = _md(built[0])
    units = {u.get("name"): u for u in root.find("UnitDefinitions")}
    for name, sv in _variables(root).items():
        real = sv.find("Real")
        if real is not None:
            assert real.get("unit") in units, name
    kn = units["m/s"].find("DisplayUnit")
    assert kn.get("name") == "kn" and float(kn.get("factor")) * KNOT == pytest.approx(1.0, rel=1e-12)
    kN = units["N"].find("DisplayUnit")
    assert kN.get("name") == "kN" and float(kN.get("factor")) * 1000.0 == pytest.approx(1.0)
    assert units["N"].find("BaseUnit").attrib == {"kg": "1", "m": "1", "s": "-2"}
    v = _variables(root)
    assert v["ship.velocity_x"].find("Real").get("displayUnit") == "kn"
    assert v["cable.tension_top"].find("Real").get("unit") == "N"
    assert v["cable.tension_top"].find("Real").get("displayUnit") == "kN"
    assert v["vehicle.depth"].find("Real").get("unit") == "m"
    pay = v["winch.payout_rate"].find("Real")
    assert (float(pay.get("min")), float(pay.get("max"))) == (-20.0, 20.0)


def test_interface_names_causalities_and_descriptions(built):
    v = _variables(_md(built[0]))
    for name in ["ship.velocity_x", "ship.velocity_y", "ship.velocity_z", "winch.payout_rate"]:
        assert v[name].get("causality") == "input"
        assert v[f"{name}_derivative"].get("causality") == "local"      # where its derivative goes
    assert v["winch.payout_rate_actual"].get("causality") == "output"
    for name in ["cable.tension_top", "vehicle.depth", "cable.force_x", "cable.force_y", "cable.force_z",
                 "vehicle.x", "vehicle.y", "cable.layback", "cable.unstretched_length", "cable.tension_min"]:
        assert v[name].get("causality") == "output"
    for name in ["scenario", "cable.length", "cable.diameter", "cable.mass_per_length", "cable.EA",
                 "cable.EI", "cable.GJ", "cable.cd_normal", "cable.ca_normal", "body.mass", "cable.elements",
                 "solver.dt", "environment.current_x"]:
        assert v[name].get("causality") == "parameter"
        assert v[name].get("variability") == "fixed"
    assert all(sv.get("description") for sv in v.values())


def test_parameter_start_values_come_from_the_scenario_file(built):
    raw = tomllib.loads(SCENARIO.read_text())
    v = _variables(_md(built[0]))
    assert v["scenario"].find("String").get("start") == "paper_release_1p543"
    for key in ["length", "diameter", "mass_per_length", "EA", "EI", "cd_normal", "cd_tangential"]:
        assert float(v[f"cable.{key}"].find("Real").get("start")) == raw["cable"][key]
    assert int(v["cable.elements"].find("Integer").get("start")) == raw["cable"]["elements"]
    assert float(v["body.wet_weight"].find("Real").get("start")) == raw["body"]["wet_weight"]
    assert float(v["solver.dt"].find("Real").get("start")) == raw["solver"]["dt"]


def test_model_structure_has_no_direct_feedthrough(built):
    root = _md(built[0])
    svs = list(root.find("ModelVariables"))
    outputs = [i + 1 for i, sv in enumerate(svs) if sv.get("causality") == "output"]
    params = [i + 1 for i, sv in enumerate(svs) if sv.get("causality") == "parameter"]
    ms = root.find("ModelStructure")
    listed = [int(u.get("index")) for u in ms.find("Outputs")]
    assert listed == outputs
    assert all(u.get("dependencies") == "" for u in ms.find("Outputs"))
    initial = ms.find("InitialUnknowns")
    assert [int(u.get("index")) for u in initial] == outputs
    for u in initial:
        assert [int(i) for i in u.get("dependencies").split()] == params


def test_fresh_guid_per_build(built, tmp_path):
    again = build_fmu(out_dir=tmp_path)
    g1, g2 = _md(built[0]).get("guid"), _md(again).get("guid")
    pattern = r"\{[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}\}"
    assert re.fullmatch(pattern, g1) and re.fullmatch(pattern, g2) and g1 != g2


def test_custom_default_scenario(tmp_path):
    other = REPO / "scenarios" / "paper_release_3p086.toml"
    fmu = build_fmu(other, tmp_path)
    v = _variables(_md(fmu))
    assert v["scenario"].find("String").get("start") == "paper_release_3p086"
    raw = tomllib.loads(other.read_text())
    assert float(_md(fmu).find("DefaultExperiment").get("stopTime")) == raw["solver"]["duration"]


def test_bad_scenario_is_refused_with_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENARIO.read_text().replace("EA = 2.0e7", "EA = -5.0"))
    with pytest.raises(cable_core.ScenarioError) as err:
        build_fmu(bad, tmp_path / "out")
    assert err.value.key == "cable.EA"
    assert not (tmp_path / "out" / "CableTow.fmu").exists()


def test_module_command_line(tmp_path):
    run = subprocess.run([sys.executable, "-m", "fmu.build", "--out", str(tmp_path), "--ship"], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "CableTow.fmu").is_file() and (tmp_path / "ShipSurge.fmu").is_file()
    run = subprocess.run([sys.executable, "-m", "fmu.build", "--scenario", str(tmp_path / "none.toml")],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "no such file" in run.stderr


MINIMAL_XML = b"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="M" guid="old">
  <CoSimulation modelIdentifier="M" needsExecutionTool="true"/>
  <ModelVariables>
    <ScalarVariable name="p" valueReference="0" causality="parameter" variability="fixed" initial="exact">
      <Real start="1"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="1" causality="input"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="2" causality="output"><Real/></ScalarVariable>
    <ScalarVariable name="n" valueReference="3" causality="output"><Integer/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="3"/><Unknown index="4"/></Outputs></ModelStructure>
</fmiModelDescription>"""


def test_patch_on_minimal_description():
    info = {"p": VariableInfo("kg", None, 0.0, 10.0), "u": VariableInfo("m/s", "kn"),
            "y": VariableInfo("N", "kN", 0.0), "n": VariableInfo("", None, 2)}
    root = ET.fromstring(patch_model_description(MINIMAL_XML, info, start_time=1.0, stop_time=3.0,
                                                 step_size=0.5, can_handle_state=False))
    assert root.get("guid") != "old"
    assert root.find("CoSimulation").get("needsExecutionTool") == "false"
    assert root.find("CoSimulation").get("canGetAndSetFMUstate") == "false"
    assert root.find("CoSimulation").get("canInterpolateInputs") == "false"       # unless asked for
    order = [child.tag for child in root]
    assert order == ["CoSimulation", "UnitDefinitions", "DefaultExperiment", "ModelVariables", "ModelStructure"]
    assert sorted(u.get("name") for u in root.find("UnitDefinitions")) == ["N", "kg", "m/s"]
    v = _variables(root)
    assert v["p"].find("Real").attrib == {"start": "1", "unit": "kg", "min": "0.0", "max": "10.0"}
    assert v["n"].find("Integer").get("min") == "2"
    ms = root.find("ModelStructure")
    assert [(u.get("index"), u.get("dependencies")) for u in ms.find("Outputs")] == [("3", ""), ("4", "")]
    assert [(u.get("index"), u.get("dependencies")) for u in ms.find("InitialUnknowns")] == [("3", "1"), ("4", "1")]
    exp = root.find("DefaultExperiment").attrib
    assert exp == {"startTime": "1.0", "stopTime": "3.0", "stepSize": "0.5"}


def test_patch_refuses_an_unknown_unit():
    with pytest.raises(ValueError, match="furlong"):
        patch_model_description(MINIMAL_XML, {"y": VariableInfo("furlong")}, start_time=0, stop_time=1,
                                step_size=0.1, can_handle_state=True)
    with pytest.raises(ValueError, match="mph"):
        patch_model_description(MINIMAL_XML, {"u": VariableInfo("m/s", "mph")}, start_time=0, stop_time=1,
                                step_size=0.1, can_handle_state=True)


def _schema_range(key):
    import dataclasses

    table, _, name = key.partition(".")
    spec = next(f.metadata["spec"] for f in dataclasses.fields(cable_core.scenario.TABLES[table]) if f.name == name)
    return spec.lo, spec.hi


def test_parameter_ranges_are_the_scenario_schema_ranges(built):
    """One source of truth: every parameter's XML min/max is its scenario key's range."""
    from fmu.cabletow_fmu_slave import PARAMETERS

    v = _variables(_md(built[0]))
    checked = 0
    for var in PARAMETERS:
        node = v[var.name][0]
        if node.tag not in ("Real", "Integer"):
            continue
        assert (float(node.get("min")), float(node.get("max"))) == _schema_range(var.key), var.name
        checked += 1
    assert checked == len(PARAMETERS) - 2                 # all but the two strings
    assert float(v["cable.EA"].find("Real").get("min")) == 1.0
    assert float(v["cable.length"].find("Real").get("min")) == 0.01
    assert float(v["solver.dt"].find("Real").get("min")) == 1e-6


def test_input_ranges_are_the_schedules_ranges(built):
    v = _variables(_md(built[0]))
    limits = getattr(cable_core.scenario, "input_limits", None)
    if limits:
        velocity = (limits()["ship_velocity"]["lo"], limits()["ship_velocity"]["hi"])
    else:      # the velocity columns of top.velocity_schedule, as input_limits() reads them
        import dataclasses
        spec = next(f.metadata["spec"] for f in dataclasses.fields(cable_core.scenario.End)
                    if f.name == "velocity_schedule")
        velocity = (max(c.lo for c in spec.columns[1:]), min(c.hi for c in spec.columns[1:]))
    for c in "xyz":
        real = v[f"ship.velocity_{c}"].find("Real")
        assert (float(real.get("min")), float(real.get("max"))) == velocity == (-100.0, 100.0)


def test_slack_outputs_are_declared(built):
    v = _variables(_md(built[0]))
    for name, unit in [("cable.slack_length", "m"), ("cable.slack_fraction", "1"), ("cable.tension_min_s", "m")]:
        assert v[name].get("causality") == "output"
        assert v[name].find("Real").get("unit") == unit


def test_missing_compiler_is_a_clear_error(tmp_path):
    run = subprocess.run([sys.executable, "-m", "fmu.build", "--out", str(tmp_path)], cwd=REPO,
                         env={**os.environ, "CC": str(tmp_path / "no-such-gcc")}, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 1 and "needs a C compiler" in run.stderr, run.stderr
    assert not (tmp_path / "CableTow.fmu").exists()
