"""Build ``CableTow.fmu`` (and the example ``ShipSurge.fmu``) with pythonfmu, then patch the XML.

``build_fmu`` bundles ``cable_core``, the project's scenarios and the chosen default scenario in the
FMU's resources/, so the host only needs a Python with numpy and scipy. Command line:
``cable-sim build-fmu [--scenario FILE] [--out DIR] [--ship]`` or ``python -m fmu.build``.
"""
import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import cable_core

from .model_description import VariableInfo, patch_model_description

HERE = Path(__file__).resolve().parent
DEFAULT_SCENARIO = HERE.parent / "scenarios" / "paper_release_1p543.toml"
SLAVE_SCRIPT = HERE / "cabletow_fmu_slave.py"
SHIP_SCRIPT = HERE / "cabletow_ship_slave.py"
SHIM_SOURCE = HERE / "shim" / "cabletow_shim.c"
INNER_BINARY = "cabletow_pythonfmu.so"     # pythonfmu's own binary, renamed, next to the shim
COMMUNICATION_STEP = 0.1
# modules of the core the FMU does not need (the command line, the plots and the sweeps import the project by name)
CORE_EXCLUDED = ("__pycache__", "*.pyc", "cli.py", "plotting.py", "sweep.py", "__main__.py")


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


def _rewrite(fmu: Path, target: Path, patch, linux_binary: Path | None = None) -> Path:
    """Copy the zip ``fmu`` to ``target`` with modelDescription.xml replaced by ``patch(xml)`` and, with
    ``linux_binary``, binaries/linux64/<id>.so replaced by it (pythonfmu's moved to INNER_BINARY)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(".fmu.part")
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = patch(data)
            elif linux_binary is not None and item.filename.startswith("binaries/linux64/") \
                    and item.filename.endswith(".so"):
                inner = zipfile.ZipInfo(f"binaries/linux64/{INNER_BINARY}", item.date_time)
                inner.external_attr, inner.compress_type = item.external_attr, zipfile.ZIP_DEFLATED
                dst.writestr(inner, data)
                data = linux_binary.read_bytes()
            dst.writestr(item, data)
    tmp.replace(target)
    return target


def python_runtime() -> dict:
    """What the shim records about the Python running this build: libpython, home, sys.path, version."""
    libdir, ldlibrary = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    libpython = Path(libdir or "") / (ldlibrary or "")
    if libpython.suffix != ".so" or not libpython.is_file():
        raise RuntimeError(f"the FMU's loader needs a shared libpython (Python built with --enable-shared); "
                           f"this Python has {libpython}")
    paths = sysconfig.get_paths()
    version = f"{sys.version_info.major}.{sys.version_info.minor}"
    # the installation's own entries of sys.path (stdlib zip, stdlib, lib-dynload), then site-packages
    base = [p for p in sys.path if p and os.path.abspath(p).startswith(os.path.abspath(sys.base_prefix) + os.sep)
            and "site-packages" not in p]
    search = [p for p in dict.fromkeys([*base, paths["purelib"], paths["platlib"]])
              if p.endswith(".zip") or os.path.isdir(p)]
    if any(":" in p for p in search):
        raise RuntimeError(f"a Python path contains ':', which the loader's path list cannot hold: {search}")
    return {"libpython": str(libpython), "home": sys.base_prefix, "search_path": ":".join(search),
            "version": version, "include": paths["include"]}


def input_derivative_references(fmu: Path) -> list[tuple[int, int]]:
    """(input, its derivative's local) value-reference pairs of a built FMU: each input X that has a
    local X_derivative (fmi2SetRealInputDerivatives on X sets it)."""
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    refs = {sv.get("name"): (sv.get("causality"), int(sv.get("valueReference")))
            for sv in root.iter("ScalarVariable")}
    return [(vr, refs[f"{name}_derivative"][1]) for name, (causality, vr) in refs.items()
            if causality == "input" and refs.get(f"{name}_derivative", ("",))[0] == "local"]


def compile_shim(out: Path, runtime: dict | None = None, class_name: str = "CableTow",
                 input_derivatives=()) -> Path:
    """Compile fmu/shim/cabletow_shim.c into ``out`` (a .so) for this Python and the slave class
    ``class_name`` (the FMU's model identifier); ``input_derivatives``: (input, derivative local)
    value-reference pairs for fmi2SetRealInputDerivatives (none: the call is pythonfmu's, unsupported).
    Needs gcc (or $CC)."""
    runtime = runtime or python_runtime()
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if not cc:
        raise RuntimeError(f"building {class_name}.fmu needs a C compiler (gcc) for its loader")
    header = out.with_suffix(".h")
    header.write_text("".join(f"#define CT_{name} {json.dumps(runtime[key], ensure_ascii=False)}\n" for name, key in
                              [("LIBPYTHON", "libpython"), ("PYTHONHOME", "home"), ("SEARCH_PATH", "search_path"),
                               ("PY_VERSION", "version")]) + f'#define CT_INNER "{INNER_BINARY}"\n'
                      + f"#define CT_CLASS {json.dumps(class_name)}\n"
                      + "#define CT_INPUT_DERIVATIVES " + "".join(f"{{{a}u, {b}u}}, " for a, b in input_derivatives)
                      + "\n",
                      encoding="utf-8")
    cmd = [cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-I", runtime["include"], "-include", str(header),
           "-o", str(out), str(SHIM_SOURCE), "-ldl", "-lpthread"]
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except OSError as exc:
        raise RuntimeError(f"building {class_name}.fmu needs a C compiler (gcc) for its loader: {exc}") from None
    if run.returncode != 0:
        raise RuntimeError(f"compiling the FMU's loader failed ({' '.join(cmd)}):\n{run.stderr}")
    return out


def _cable_variables():
    from . import cabletow_fmu_slave as slave

    return {v.name: VariableInfo(v.unit if v.kind == "real" else "", v.display_unit, v.min, v.max)
            for v in [*slave.PARAMETERS, *slave.INPUTS, *slave.OUTPUTS, *slave.INPUT_DERIVATIVES]}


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
        # one build, one namespace: the core, the slave and pythonfmu's module carry a tag of this build
        tag = uuid.uuid4().hex[:12]
        core = stage / f"cabletow_core_{tag}"
        shutil.copytree(Path(cable_core.__file__).parent, core, ignore=shutil.ignore_patterns(*CORE_EXCLUDED))
        slave = stage / f"cabletow_slave_{tag}.py"
        shutil.copy2(SLAVE_SCRIPT, slave)
        info = stage / "cabletow_build.json"
        info.write_text(json.dumps({"default_scenario": scenario.stem, "tag": tag}))
        # pythonfmu's binary re-executes its module's source at every fmi2Instantiate (and leaks a few
        # objects per class it finds there): its module is this one line
        script = Path(tmp) / f"cabletow_{tag}.py"
        script.write_text(f'"""CableTow.fmu build {tag}: pythonfmu\'s entry module."""\n'
                          f"from cabletow_slave_{tag} import CableTow  # noqa: F401\n")
        sys.path.insert(0, str(stage))
        try:
            built = _pythonfmu_build(script, stage, [core, scenarios, info, slave], Path(tmp) / "out")
        finally:
            sys.path.remove(str(stage))
        shim = compile_shim(Path(tmp) / "CableTow.so", input_derivatives=input_derivative_references(built))
        variables = _cable_variables()
        t0 = float(sc.solver.t_start)
        return _rewrite(built, out_dir / "CableTow.fmu", lambda xml: patch_model_description(
            xml, variables, start_time=t0, stop_time=t0 + float(sc.solver.duration),
            step_size=COMMUNICATION_STEP, can_handle_state=True, can_interpolate_inputs=True,
            description=f"Underwater towed cable (cable_core), default scenario {scenario.stem}"),
            linux_binary=shim)


def build_slave_fmu(script: Path, class_name: str, variables, out_dir=".", *, stop_time: float,
                    can_handle_state: bool = True) -> Path:
    """Build ``out_dir/<class_name>.fmu`` from a self-contained pythonfmu slave script (nothing bundled):
    pythonfmu's build, the loader and the XML patch (``variables``: name -> VariableInfo; DefaultExperiment
    0 to ``stop_time`` s). The example ship and bench/fmu_overhead.py's do-nothing FMU are built this way."""
    with tempfile.TemporaryDirectory(prefix=f"{class_name}_build_") as tmp:
        stage = Path(tmp) / "stage"
        stage.mkdir()
        built = _pythonfmu_build(Path(script), stage, [], Path(tmp) / "out")
        shim = compile_shim(Path(tmp) / f"{class_name}.so", class_name=class_name)
        return _rewrite(built, Path(out_dir) / f"{class_name}.fmu", lambda xml: patch_model_description(
            xml, variables, start_time=0.0, stop_time=stop_time, step_size=COMMUNICATION_STEP,
            can_handle_state=can_handle_state), linux_binary=shim)


def build_ship_fmu(out_dir=".", stop_time=480.0) -> Path:
    """Build ``out_dir/ShipSurge.fmu``, the example ship surge model (see cabletow_ship_slave.py)."""
    from .cabletow_ship_slave import SHIP_VARIABLES

    variables = {name: VariableInfo(unit, display, lo, hi)
                 for name, (_c, unit, _d, lo, hi, display) in SHIP_VARIABLES.items()}
    return build_slave_fmu(SHIP_SCRIPT, "ShipSurge", variables, out_dir, stop_time=stop_time)


def add_arguments(parser: argparse.ArgumentParser, default_out: str) -> None:
    """The build's command-line options, shared by ``python -m fmu.build`` and ``cable-sim build-fmu``."""
    parser.add_argument("--scenario", help="scenario TOML built into the FMU as its default "
                        "(default: paper_release_1p543.toml)")
    parser.add_argument("--out", default=default_out, metavar="DIR", help=f"output folder (default: {default_out})")
    parser.add_argument("--ship", action="store_true", help="also build the example ShipSurge.fmu")


def run(args: argparse.Namespace) -> int:
    """Build from parsed arguments and print the FMU paths. Exit status 0; 2 for a scenario that does
    not load (the ScenarioError names the key); 1 when this machine cannot build (no C compiler, no
    shared libpython, the loader did not compile)."""
    try:
        print(build_fmu(args.scenario, args.out))
        if args.ship:
            print(build_ship_fmu(args.out))
    except cable_core.ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


def add_command(subparsers, formatter_class=argparse.HelpFormatter) -> None:
    """``cable-sim build-fmu``: registered through the ``cable_sim.commands`` entry point
    (pyproject.toml), so that the core's command line has no import of fmu in its source."""
    p = subparsers.add_parser("build-fmu", help="build the FMI 2.0 co-simulation FMU (needs the [fmu] extra)",
                              description=__doc__.splitlines()[0], formatter_class=formatter_class,
                              epilog="exit status: 0 built; 1 this machine cannot build it (no C compiler, "
                                     "no shared libpython); 2 a scenario that does not load")
    add_arguments(p, "build/fmu")
    p.set_defaults(func=run)


def main(argv=None) -> int:
    """``python -m fmu.build [--scenario FILE] [--out DIR] [--ship]``: prints the built FMU paths."""
    parser = argparse.ArgumentParser(prog="python -m fmu.build", description=__doc__.splitlines()[0])
    add_arguments(parser, ".")
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
