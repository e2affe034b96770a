"""FMU overhead over the bare core, split by call and by layer (printed, never asserted).

Builds CableTow.fmu (fmu.build.build_fmu) from a scenario and a do-nothing FMU with the same variables built
the same way (pythonfmu, the project's loader, the patched XML; fmu.build.build_slave_fmu): its do_step
returns True, get_real a list of zeros, set_real nothing, so its calls cost what any pythonfmu FMU costs at
least, in this host. Then advances the scenario for the same simulated time with the same communication
step h and times, in CPU (process) time per call, the machine being shared:
  core       Simulation.set_inputs(...); step(h); outputs()   (what the FMU's do_step does inside), and
             step(h); outputs() with the inputs set once (held: the FMU skips set_inputs for inputs the core holds)
  exchange   fmpy FMU2Slave setReal(3 ship velocity inputs); doStep(h); getReal(every Real output), the
             inputs the same every step, and again with the velocity changing every step (as in a coupled run:
             then the FMU passes the inputs to the core at every step, as the core's loop does)
  doStep     doStep(h) alone (the inputs set once before: they are held)
  setReal, getReal   each alone, after the steps
each call three ways: through fmpy (a master's usual path); "raw", the same ctypes function of the FMU's
binary called with prebuilt arrays (fmpy's Python wrapper left out); and the slave's own Python method
called in this process on an instance of the slave class (no binary at all; for CableTow, the project's
fmu.cabletow_fmu_slave with the FMU's resources, on the same core as the bare core). So
  fmpy's wrapper   = fmpy - raw               (the host's Python: arrays, status check)
  binary layers    = raw - Python method      (ctypes, the loader, pythonfmu's C++: argument lists, GIL,
                                               log queue)
  slave's Python   = the Python method, for doStep less the core's set_inputs + step + outputs.
Each kind of loop runs --repeat times, interleaved with the others, and the fastest run of each is kept.
--baseline DIR also builds the FMU of another checkout (e.g. /work/main, in a subprocess with that tree on
PYTHONPATH) and times it through fmpy alternating with this one, in the same process.
Both run the numba kernel, as the FMU does by default, or both numpy with --numpy (CABLE_CORE_JIT=0).
Unless --no-start, it also times the FMU's first start in a new process (fresh extraction; instantiate,
initialise, first doStep; wall and CPU seconds, python start-up and imports included) with an empty kernel
cache (cold: the kernel compiles) and again (warm: loaded from the per-user cache), in a temporary cache root.
Usage: python bench/fmu_overhead.py [--scenario FILE] [--time 60] [--h 0.05] [--repeat 3] [--numpy]
       [--baseline DIR] [--no-start] [--json F]
"""
import argparse
import ctypes
import importlib
import json
import os
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from run_benchmark import machine  # noqa: E402

CALLS = 20000                       # calls per timed loop of setReal / getReal alone

FLOOR_SLAVE = '''"""Do-nothing pythonfmu slave with CableTow's variables (bench/fmu_overhead.py): the floor of a call."""
from pythonfmu import Fmi2Slave, Integer, Real, String
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Variability

VARIABLES = {variables!r}   # (name, type, causality, variability, initial)
TYPES = {{"Real": (Real, 0.0), "Integer": (Integer, 0), "String": (String, "")}}


class {name}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, kind, causality, variability, initial in VARIABLES:
            cls, zero = TYPES[kind]
            self.register_variable(cls(name, causality=Fmi2Causality[causality],
                                       variability=Fmi2Variability[variability],
                                       initial=Fmi2Initial[initial] if initial else None,
                                       getter=lambda zero=zero: zero, setter=lambda value: None))

    def do_step(self, current_time, step_size):
        return True

    def get_real(self, vrs):
        return [0.0] * len(vrs)

    def set_real(self, vrs, values):
        pass
'''


def build_floor_fmu(cable_fmu, out_dir):
    """The do-nothing FMU with the variables of the built ``cable_fmu`` (names, types, causality,
    variability, initial as in its XML, units and ranges as CableTow's); returns (path, class name)."""
    from fmpy import read_model_description
    from fmu.build import _cable_variables, build_slave_fmu
    md = read_model_description(cable_fmu)
    variables = [(v.name, v.type, v.causality, v.variability, v.initial) for v in md.modelVariables]
    name = f"CableTowFloor{uuid.uuid4().hex[:8]}"        # pythonfmu imports by name: unique per build
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    script = Path(out_dir) / f"{name.lower()}.py"
    script.write_text(FLOOR_SLAVE.format(variables=variables, name=name))
    return str(build_slave_fmu(script, name, _cable_variables(), out_dir, stop_time=60.0,
                               can_handle_state=False)), name


def build_baseline_fmu(tree, scenario, out_dir):
    """CableTow.fmu built by another checkout ``tree`` (its fmu.build and cable_core), in a subprocess."""
    env = {**os.environ, "PYTHONPATH": tree}
    subprocess.run([sys.executable, "-m", "fmu.build", "--scenario", scenario, "--out", out_dir], cwd=tree,
                   env=env, check=True, capture_output=True, text=True, timeout=600)
    return os.path.join(out_dir, "CableTow.fmu")


def _cpu(loop, n):
    """CPU seconds per iteration of ``loop()``, which runs n iterations."""
    t0 = time.process_time()
    loop()
    return (time.process_time() - t0) / n


def _per_call(call, *args):
    """CPU seconds per call of ``call(*args)``, over CALLS calls."""
    t0 = time.process_time()
    for _ in range(CALLS):
        call(*args)
    return (time.process_time() - t0) / CALLS


def velocities(velocity, n):
    """The ship velocity of each of n steps when it changes every step, as in a coupled run: ``velocity``
    with its x component alternately 1e-4 larger."""
    return [[velocity[0] * (1.0 + 1e-4 * (k % 2)), *velocity[1:]] for k in range(n)]


def time_core(scenario, sim_time, h, velocity, compiled):
    """CPU seconds per communication step of the bare core: set_inputs + step + outputs ("exchange"; with a
    velocity changing every step, "changing"), and step + outputs with the inputs set once before ("held")."""
    import cable_core
    n = int(round(sim_time / h))

    def exchange(sequence):
        for v in sequence:
            sim.set_inputs(ship_velocity=v, payout_rate=0.0)
            sim.step(h)
            sim.outputs()

    def held():
        for _ in range(n):
            sim.step(h)
            sim.outputs()

    figures = {}
    for name, sequence in (("exchange", [velocity] * n), ("changing", velocities(velocity, n))):
        sim = cable_core.Simulation(cable_core.load_scenario(scenario), compiled=compiled)
        figures[name] = _cpu(lambda: exchange(sequence), n)
        if name == "exchange":
            out = sim.outputs()
    sim = cable_core.Simulation(cable_core.load_scenario(scenario), compiled=compiled)
    sim.set_inputs(ship_velocity=velocity, payout_rate=0.0)
    figures["held"] = _cpu(held, n)
    return figures, out


class Host:
    """One fmpy FMU2Slave of an extracted FMU, initialised, with its input and Real output references."""

    def __init__(self, fmu_path, unzip):
        from fmpy import read_model_description
        from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference
        md = read_model_description(fmu_path)
        refs = {v.name: v.valueReference for v in md.modelVariables}
        real_out = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        self.names = [v.name for v in real_out]
        self.outputs = [v.valueReference for v in real_out]
        self.inputs = [refs[f"ship.velocity_{c}"] for c in "xyz"]
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName="bench")
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t = 0.0
        self.raw_in = (fmi2ValueReference * 3)(*self.inputs)
        self.raw_out = (fmi2ValueReference * len(self.outputs))(*self.outputs)
        self.raw_values = (fmi2Real * len(self.outputs))()

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def time_fmu(fmu_path, unzip, sim_time, h, velocity, raw=True):
    """CPU seconds per call of the FMU in fmpy: {exchange, changing (the exchange with a velocity changing every
    step), doStep, setReal, getReal} through fmpy, and with
    ``raw`` the same through the binary's ctypes functions with prebuilt arrays ({raw_...}); and the last
    Real outputs by name. A fresh instance for the exchange, another for the calls alone."""
    from fmpy.fmi2 import fmi2Real
    n = int(round(sim_time / h))
    velocity = list(velocity)
    figures = {}

    def exchange(sequence):
        t = 0.0
        for v in sequence:
            fmu.setReal(vin, v)
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            values = fmu.getReal(vout)
            t += h
        host.values = values

    for name, sequence in (("exchange", [velocity] * n), ("changing", velocities(velocity, n))):
        host = Host(fmu_path, unzip)
        fmu, vin, vout = host.fmu, host.inputs, host.outputs
        try:
            figures[name] = _cpu(lambda: exchange(sequence), n)
            if name == "exchange":
                last = dict(zip(host.names, host.values))
        finally:
            host.close()
    host = Host(fmu_path, unzip)
    fmu = host.fmu
    c, raw_in, raw_out, raw_values = fmu.component, host.raw_in, host.raw_out, host.raw_values
    raw_velocity = (fmi2Real * 3)(*velocity)
    n_out = len(vout)
    dll = fmu.dll
    set_real, get_real, do_step = dll.fmi2SetReal, dll.fmi2GetReal, dll.fmi2DoStep

    def steps():
        t = 0.0
        for _ in range(n):
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            t += h

    def raw_steps():                        # the same steps, continued from steps()'s end
        t = n * h
        ct, ch = ctypes.c_double, ctypes.c_double(h)
        for _ in range(n):
            do_step(c, ct(t), ch, 1)
            t += h

    try:
        fmu.setReal(vin, velocity)
        figures["doStep"] = _cpu(steps, n)
        if raw:
            figures["raw_doStep"] = _cpu(raw_steps, n)
        figures["setReal"] = _per_call(fmu.setReal, vin, velocity)
        figures["getReal"] = _per_call(fmu.getReal, vout)
        if raw:
            figures["raw_setReal"] = _per_call(set_real, c, raw_in, 3, raw_velocity)
            figures["raw_getReal"] = _per_call(get_real, c, raw_out, n_out, raw_values)
    finally:
        host.close()
    return figures, last


def time_python(slave, outputs, sim_time, h, velocity):
    """CPU seconds per call of the slave's own Python methods in this process (no binary):
    {doStep, setReal, getReal} (getReal of the variables named ``outputs``); ``slave`` is a fresh
    instance of the slave class."""
    vref = {v.name: v.value_reference for v in slave.vars.values()}
    vin, vout = [vref[f"ship.velocity_{c}"] for c in "xyz"], [vref[name] for name in outputs]
    n = int(round(sim_time / h))
    velocity = list(velocity)
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    slave.set_real(vin, velocity)

    def steps():
        t = 0.0
        for _ in range(n):
            slave.do_step(t, h)
            t += h

    return {"doStep": _cpu(steps, n), "setReal": _per_call(slave.set_real, vin, velocity),
            "getReal": _per_call(slave.get_real, vout)}


FIRST_START = """
import sys, time
t0, c0 = time.perf_counter(), time.process_time()
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
fmu_path, h = sys.argv[1], float(sys.argv[2])
md = read_model_description(fmu_path)
unzip = extract(fmu_path)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="first")
t1, c1 = time.perf_counter(), time.process_time()
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
fmu.exitInitializationMode()
fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
t2, c2 = time.perf_counter(), time.process_time()
print(t2 - t0, c2 - c0, t2 - t1, c2 - c1)
fmu.terminate()
fmu.freeInstance()
"""


def time_first_start(fmu_path, h, cache_root):
    """A new process's first start of the FMU with the kernel cache under cache_root: {wall, cpu} seconds
    from the script's start (fmpy import, extraction) and {fmu_wall, fmu_cpu} from instantiate to the end
    of the first doStep (the FMU's own start: the core's and numba's imports, the kernel's load or compile)."""
    run = subprocess.run([sys.executable, "-c", FIRST_START, fmu_path, str(h)], capture_output=True, text=True,
                         env={**os.environ, "CABLE_CORE_CACHE_DIR": cache_root}, check=True, timeout=600)
    return dict(zip(("wall", "cpu", "fmu_wall", "fmu_cpu"), map(float, run.stdout.split()[-4:])))


def _us(seconds):
    return f"{1e6 * seconds:.1f}"


def report(best, loads, args, velocity, compiled, build_wall, starts):
    """Print the tables (µs of CPU per call)."""
    core, ours, floor = best["core"], best["fmu"], best["floor"]
    py, floor_py = best["python"], best["floor_python"]
    path = "the numba kernel" if compiled else "numpy"
    print(f"scenario {os.path.basename(args.scenario)}, {args.time:g} s simulated, h = {args.h:g} s, ship velocity "
          f"{velocity} m/s, core and FMU on {path} (FMU build {build_wall:.1f} s), best of {args.repeat}; load "
          f"average {' '.join(f'{x:.2f}' for x in loads[0])} at the start, "
          f"{' '.join(f'{x:.2f}' for x in loads[1])} at the end")
    print(f"bare core: set_inputs + step(h) + outputs() {_us(core['exchange'])} µs; step(h) + outputs() with the "
          f"inputs held {_us(core['held'])} µs (CPU per call)")
    print("| call (µs of CPU) | CableTow via fmpy | raw ctypes | slave's Python | do-nothing FMU via fmpy "
          "| raw ctypes | its Python |")
    print("|---|---|---|---|---|---|---|")
    for call, label in (("setReal", "setReal (3 inputs)"), ("doStep", f"doStep ({args.h:g} s)"),
                        ("getReal", f"getReal ({len(best['names'])} Real outputs)")):
        print(f"| {label} | {_us(ours[call])} | {_us(ours['raw_' + call])} | {_us(py[call])} "
              f"| {_us(floor[call])} | {_us(floor['raw_' + call])} | {_us(floor_py[call])} |")
    print(f"| setReal + doStep + getReal in one loop | {_us(ours['exchange'])} | | | {_us(floor['exchange'])} | | |")
    print(f"| the same, the velocity changing every step | {_us(ours['changing'])} | | | {_us(floor['changing'])} "
          "| | |")
    print("Split (µs): fmpy's wrapper (fmpy - raw) / binary layers: ctypes, loader, pythonfmu's C++ (raw - Python) "
          "/ the slave's Python")
    own = {}
    for call in ("setReal", "getReal"):
        own[call] = py[call]
        print(f"  {call}: {_us(ours[call] - ours['raw_' + call])} / {_us(ours['raw_' + call] - py[call])} / "
              f"{_us(py[call])}   (do-nothing FMU: {_us(floor[call] - floor['raw_' + call])} / "
              f"{_us(floor['raw_' + call] - floor_py[call])} / {_us(floor_py[call])})")
    # doStep: the core's ~100 µs make raw - Python too noisy; the do-nothing FMU's doStep is the fixed part
    own["doStep"] = py["doStep"] - core["held"]
    print(f"  doStep: fmpy + binary layers (the do-nothing FMU's doStep) {_us(floor['doStep'])}; the slave's "
          f"do_step in Python less the core's step + outputs {_us(own['doStep'])} (less set_inputs + step + "
          f"outputs {_us(py['doStep'] - core['exchange'])}); the rest (the FMU's own copy of the core and its "
          f"kernel, caches) {_us(ours['doStep'] - floor['doStep'] - py['doStep'])}")
    step_ratio = ours["doStep"] / core["exchange"]
    exchange_ratio = ours["exchange"] / core["exchange"]
    floor_ratio = (core["exchange"] + floor["exchange"]) / core["exchange"]
    print(f"doStep alone / the core's set_inputs + step + outputs: {step_ratio:.3f} "
          f"({1e6 * (ours['doStep'] - core['exchange']):+.1f} µs); / its step + outputs with the inputs held: "
          f"{ours['doStep'] / core['held']:.3f}")
    print(f"setReal + doStep + getReal / set_inputs + step + outputs: {exchange_ratio:.3f} "
          f"(+{_us(ours['exchange'] - core['exchange'])} µs); the velocity changing every step (a coupled run): "
          f"{ours['changing'] / core['changing']:.3f} (+{_us(ours['changing'] - core['changing'])} µs; core "
          f"{_us(core['changing'])} µs)")
    print(f"floor of the exchange for any pythonfmu FMU in fmpy: core + the do-nothing FMU's exchange = "
          f"{floor_ratio:.3f} x the core (+{_us(floor['exchange'])} µs)")
    if "baseline" in best:
        base = best["baseline"]
        print(f"baseline {args.baseline}: doStep {_us(base['doStep'])} µs ({base['doStep'] / core['exchange']:.3f} x), "
              f"setReal {_us(base['setReal'])}, getReal {_us(base['getReal'])}, exchange {_us(base['exchange'])} µs "
              f"({base['exchange'] / core['exchange']:.3f} x), changing {_us(base['changing'])} µs "
              f"({base['changing'] / core['changing']:.3f} x); this tree: doStep {_us(ours['doStep'])}, setReal "
              f"{_us(ours['setReal'])}, getReal {_us(ours['getReal'])}, exchange {_us(ours['exchange'])}, changing "
              f"{_us(ours['changing'])} µs")
    print(f"check: tension_top core {best['core_out']['tension_top']:.6g} N, FMU {best['last']['cable.tension_top']:.6g} N")
    if starts:
        print("FMU first start in a new process: instantiate, initialise, first doStep (and with fmpy's import "
              "and the extraction):")
        for name, t in starts.items():
            print(f"  {name} kernel cache: {t['fmu_wall']:.2f} s wall, {t['fmu_cpu']:.2f} s CPU "
                  f"({t['wall']:.2f} s wall, {t['cpu']:.2f} s CPU)")
    return {"doStep_over_core": step_ratio, "exchange_over_core": exchange_ratio, "floor_exchange_over_core": floor_ratio,
            "slave_python": own}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"))
    ap.add_argument("--time", type=float, default=60.0, help="simulated seconds (default 60)")
    ap.add_argument("--h", type=float, default=0.05, help="communication step, s (default 0.05)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each, best kept (default 3)")
    ap.add_argument("--numpy", action="store_true", help="both on numpy (default: the numba kernel)")
    ap.add_argument("--baseline", metavar="DIR", help="also time the FMU built by this checkout (e.g. /work/main)")
    ap.add_argument("--no-start", action="store_true", help="skip the first-start timings")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    if args.numpy:
        os.environ["CABLE_CORE_JIT"] = "0"       # read by the core (and the FMU's copy) when imported
    if not os.path.isdir(os.path.join(ROOT, "fmu")):
        print("fmu/ does not exist: nothing to measure")
        return
    import cable_core
    from cable_core import kernels
    from fmpy import extract
    from fmu.build import build_fmu
    from fmu.cabletow_fmu_slave import CableTow
    compiled = kernels.ENABLED
    load_start = os.getloadavg()
    sc = cable_core.load_scenario(args.scenario)
    schedule = sc.top.velocity_schedule
    velocity = tuple(schedule[-1][1:]) if len(schedule) else (0.0, 0.0, 0.0)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        fmu_path = str(build_fmu(args.scenario, tmp))
        build_wall = time.perf_counter() - t0
        floor_path, floor_class = build_floor_fmu(fmu_path, os.path.join(tmp, "floor"))
        fmus = {"fmu": fmu_path, "floor": floor_path}
        if args.baseline:
            fmus["baseline"] = build_baseline_fmu(os.path.abspath(args.baseline), args.scenario,
                                                  os.path.join(tmp, "baseline"))
        unzip = {name: extract(path, os.path.join(tmp, f"unzip_{name}")) for name, path in fmus.items()}
        starts = {}
        if not args.no_start:
            cache_root = os.path.join(tmp, "cache")
            starts = ({"cold": time_first_start(fmu_path, args.h, cache_root),
                       "warm": time_first_start(fmu_path, args.h, cache_root)} if compiled
                      else {"numpy": time_first_start(fmu_path, args.h, cache_root)})
        best = {}

        def keep(name, figures):
            best[name] = {k: min(v, best.get(name, {}).get(k, float("inf"))) for k, v in figures.items()}

        sys.path.insert(0, os.path.join(unzip["floor"], "resources"))
        floor_module = importlib.import_module(floor_class.lower())
        for i in range(args.repeat):        # interleaved, best of each: the cores are shared
            figures, best["core_out"] = time_core(args.scenario, args.time, args.h, velocity, compiled)
            keep("core", figures)
            for name in (["fmu", "baseline"] if i % 2 == 0 else ["baseline", "fmu"]):    # each first in turn
                if name in fmus:
                    figures, last = time_fmu(fmus[name], unzip[name], args.time, args.h, velocity,
                                             raw=name == "fmu")
                    keep(name, figures)
                    if name == "fmu":
                        best["last"] = last
            keep("floor", time_fmu(fmus["floor"], unzip["floor"], args.time, args.h, velocity)[0])
            slave = CableTow(instance_name="direct", resources=os.path.join(unzip["fmu"], "resources"))
            keep("python", time_python(slave, list(best["last"]), args.time, args.h, velocity))
            floor = getattr(floor_module, floor_class)(instance_name="direct")
            keep("floor_python", time_python(floor, list(best["last"]), args.time, args.h, velocity))
        best["names"] = list(best["last"])
    loads = (load_start, os.getloadavg())
    ratios = report(best, loads, args, velocity, compiled, build_wall, starts)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"machine": machine(), "load_average_start": loads[0], "load_average_end": loads[1],
                       "scenario": os.path.basename(args.scenario), "h": args.h, "simulated": args.time,
                       "evaluation": "numba" if compiled else "numpy", "repeat": args.repeat,
                       "cpu_per_call": {k: best[k] for k in ("core", "fmu", "floor", "python", "floor_python",
                                                              "baseline") if k in best},
                       **ratios, "first_start": starts}, fh, indent=1)


if __name__ == "__main__":
    main()
