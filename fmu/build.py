"""Build ``CableTow.fmu`` (and the example ``ShipSurge.fmu``) with pythonfmu, then patch the XML.

``build_fmu`` bundles ``cable_core``, the project's scenarios and the chosen default scenario in the
FMU's resources/, so the host only needs a Python with numpy and scipy. Command line:
``cable-sim build-fmu [--scenario FILE] [--out DIR]`` or ``python -m fmu.build``.
"""
import argparse
import contextlib
import json
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path

import cable_core

from .model_description import VariableInfo, patch_model_description

HERE = Path(__file__).resolve().parent
DEFAULT_SCENARIO = HERE.parent / "scenarios" / "paper_release_1p543.toml"
SLAVE_SCRIPT = HERE / "cabletow_fmu_slave.py"
SHIP_SCRIPT = HERE / "cabletow_ship_slave.py"
COMMUNICATION_STEP = 0.1


@contextlib.contextmanager
def _isolated_import_state():
    """pythonfmu edits sys.path and imports the slave module: undo both after the build so the
    process that built the FMU loads the FMU's own copy of the slave when it runs it."""
    path, modules = list(sys.path), set(sys.modules)
    try:
        yield
    finally:
        sys.path[:] = path
        for name in set(sys.modules) - modules:
            if name.startswith("cabletow_"):
                del sys.modules[name]


def _pythonfmu_build(script: Path, stage: Path, project_files, out: Path) -> Path:
    from pythonfmu.builder import FmuBuilder

    shutil.copy2(script, stage / script.name)
    with _isolated_import_state():
        return Path(FmuBuilder.build_FMU(stage / script.name, dest=out, project_files=project_files,
                                         needsExecutionTool=False, canGetAndSetFMUstate=True,
                                         canSerializeFMUstate=True))


def _rewrite(fmu: Path, target: Path, patch) -> Path:
    """Copy the zip ``fmu`` to ``target`` with modelDescription.xml replaced by ``patch(xml)``."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(".fmu.part")
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = patch(data)
            dst.writestr(item, data)
    tmp.replace(target)
    return target


def _cable_variables():
    from . import cabletow_fmu_slave as slave

    return {v.name: VariableInfo(v.unit if v.kind == "real" else "", v.display_unit, v.min, v.max)
            for v in [*slave.PARAMETERS, *slave.INPUTS, *slave.OUTPUTS]}


def build_fmu(scenario_path=None, out_dir=".") -> Path:
    """Build ``out_dir/CableTow.fmu`` with ``scenario_path`` (default: paper_release_1p543.toml) as
    the default scenario; returns the FMU's path. Raises ``cable_core.ScenarioError`` on a bad scenario."""
    scenario = Path(scenario_path) if scenario_path is not None else DEFAULT_SCENARIO
    sc = cable_core.load_scenario(scenario)
    out_dir = Path(out_dir)
    with tempfile.TemporaryDirectory(prefix="cabletow_build_") as tmp:
        stage = Path(tmp) / "stage"
        scenarios = stage / "scenarios"
        scenarios.mkdir(parents=True)
        for path in sorted(DEFAULT_SCENARIO.parent.glob("*.toml")):
            shutil.copy2(path, scenarios / path.name)
        shutil.copy2(scenario, scenarios / f"{scenario.stem}.toml")
        core = stage / "cable_core"
        shutil.copytree(Path(cable_core.__file__).parent, core,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        info = stage / "cabletow_build.json"
        info.write_text(json.dumps({"default_scenario": scenario.stem}))
        built = _pythonfmu_build(SLAVE_SCRIPT, stage, [core, scenarios, info], Path(tmp) / "out")
        variables = _cable_variables()
        t0 = float(sc.solver.t_start)
        return _rewrite(built, out_dir / "CableTow.fmu", lambda xml: patch_model_description(
            xml, variables, start_time=t0, stop_time=t0 + float(sc.solver.duration),
            step_size=COMMUNICATION_STEP, can_handle_state=True,
            description=f"Underwater towed cable (cable_core), default scenario {scenario.stem}"))


def build_ship_fmu(out_dir=".", stop_time=480.0) -> Path:
    """Build ``out_dir/ShipSurge.fmu``, the example ship surge model (see cabletow_ship_slave.py)."""
    from .cabletow_ship_slave import SHIP_VARIABLES

    variables = {name: VariableInfo(unit, display, lo, hi)
                 for name, (_c, unit, _d, lo, hi, display) in SHIP_VARIABLES.items()}
    with tempfile.TemporaryDirectory(prefix="cabletow_ship_build_") as tmp:
        stage = Path(tmp) / "stage"
        stage.mkdir()
        built = _pythonfmu_build(SHIP_SCRIPT, stage, [], Path(tmp) / "out")
        return _rewrite(built, Path(out_dir) / "ShipSurge.fmu", lambda xml: patch_model_description(
            xml, variables, start_time=0.0, stop_time=stop_time, step_size=COMMUNICATION_STEP,
            can_handle_state=True))


def main(argv=None) -> int:
    """``python -m fmu.build [--scenario FILE] [--out DIR] [--ship]``: prints the built FMU paths."""
    parser = argparse.ArgumentParser(prog="python -m fmu.build", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", help="default scenario TOML (default: paper_release_1p543.toml)")
    parser.add_argument("--out", default=".", help="output folder (default: .)")
    parser.add_argument("--ship", action="store_true", help="also build the example ShipSurge.fmu")
    args = parser.parse_args(argv)
    try:
        print(build_fmu(args.scenario, args.out))
        if args.ship:
            print(build_ship_fmu(args.out))
    except cable_core.ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
