"""FMU do_step overhead over the bare core (printed, never asserted).

Builds CableTow.fmu (fmu.build.build_fmu) from a scenario, then advances the same scenario for the same
simulated time with the same communication step h two ways:
  core: Simulation.set_inputs(...); step(h); outputs()            (what the FMU does inside)
  fmu:  fmpy FMU2Slave setReal(inputs); doStep(h); getReal(outputs)  (what a master does)
and prints the CPU (process) time per step of each and the difference (the FMU's overhead per do_step);
process time, because the machine is shared.
Each is run --repeat times, interleaved, and the fastest run of each kept. Both run the numba kernel,
as the FMU does by default, or both numpy with --numpy (CABLE_CORE_JIT=0).
It also times the FMU's first start in a new process (fresh extraction; instantiate, initialise, first
doStep; wall and CPU seconds, python start-up and imports included) with an empty kernel cache (cold:
the kernel compiles) and again (warm: loaded from the per-user cache), in a temporary cache root.
Usage: python bench/fmu_overhead.py [--scenario FILE] [--time 60] [--h 0.05] [--repeat 3] [--numpy] [--json F]
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from run_benchmark import machine  # noqa: E402


def time_core(scenario, sim_time, h, velocity, compiled):
    """CPU seconds per communication step of the bare core."""
    import cable_core
    sim = cable_core.Simulation(cable_core.load_scenario(scenario), compiled=compiled)
    n = int(round(sim_time / h))
    t0 = time.process_time()
    for _ in range(n):
        sim.set_inputs(ship_velocity=velocity, payout_rate=0.0)
        sim.step(h)
        sim.outputs()
    return (time.process_time() - t0) / n, sim.outputs()


def time_fmu(fmu_path, sim_time, h, velocity):
    """CPU seconds per do_step of the FMU in fmpy (inputs set and all outputs read every step; the
    pythonfmu FMU runs inside this process, so process time covers it)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(fmu_path)
    refs = {v.name: v.valueReference for v in md.modelVariables}
    real_out = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    outputs = [v.valueReference for v in real_out]
    unzip = extract(fmu_path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="bench")
    try:
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        vin = [refs[f"ship.velocity_{c}"] for c in "xyz"]
        n = int(round(sim_time / h))
        t = 0.0
        t0 = time.process_time()
        for _ in range(n):
            fmu.setReal(vin, list(velocity))
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            values = fmu.getReal(outputs)
            t += h
        per_step = (time.process_time() - t0) / n
        last = dict(zip([v.name for v in real_out], values))
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzip, ignore_errors=True)
    return per_step, last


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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"))
    ap.add_argument("--time", type=float, default=60.0, help="simulated seconds (default 60)")
    ap.add_argument("--h", type=float, default=0.05, help="communication step, s (default 0.05)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each, best kept (default 3)")
    ap.add_argument("--numpy", action="store_true", help="both on numpy (default: the numba kernel)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    if args.numpy:
        os.environ["CABLE_CORE_JIT"] = "0"       # read by the core (and the FMU's copy) when imported
    if not os.path.isdir(os.path.join(ROOT, "fmu")):
        print("fmu/ does not exist: nothing to measure")
        return
    import cable_core
    from cable_core import kernels
    from fmu.build import build_fmu
    compiled = kernels.ENABLED
    load = os.getloadavg()
    sc = cable_core.load_scenario(args.scenario)
    schedule = sc.top.velocity_schedule
    velocity = tuple(schedule[-1][1:]) if len(schedule) else (0.0, 0.0, 0.0)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        fmu_path = str(build_fmu(args.scenario, tmp))
        build_wall = time.perf_counter() - t0
        starts = {}
        if compiled:
            cache_root = os.path.join(tmp, "cache")
            starts = {"cold": time_first_start(fmu_path, args.h, cache_root),
                      "warm": time_first_start(fmu_path, args.h, cache_root)}
        else:
            starts = {"numpy": time_first_start(fmu_path, args.h, os.path.join(tmp, "cache"))}
        core_step = fmu_step = float("inf")
        for _ in range(args.repeat):        # interleaved, best of each: the cores are shared
            c, core_out = time_core(args.scenario, args.time, args.h, velocity, compiled)
            f, fmu_out = time_fmu(fmu_path, args.time, args.h, velocity)
            core_step, fmu_step = min(core_step, c), min(fmu_step, f)
    path = "the numba kernel" if compiled else "numpy"
    print(f"scenario {os.path.basename(args.scenario)}, {args.time:g} s simulated, h = {args.h:g} s, "
          f"ship velocity {velocity} m/s, core and FMU on {path} (FMU build {build_wall:.1f} s), "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print("| path | CPU ms per step | CPU s per sim s |")
    print("|---|---|---|")
    print(f"| bare core (set_inputs + step + outputs) | {1e3 * core_step:.3f} | {core_step / args.h:.4f} |")
    print(f"| FMU via fmpy (setReal + doStep + getReal of all Real outputs) | {1e3 * fmu_step:.3f} | {fmu_step / args.h:.4f} |")
    print(f"| overhead per do_step | {1e3 * (fmu_step - core_step):.3f} "
          f"({100 * (fmu_step / core_step - 1):+.0f} %) | {(fmu_step - core_step) / args.h:.4f} |")
    print(f"check: tension_top core {core_out['tension_top']:.6g} N, FMU {fmu_out['cable.tension_top']:.6g} N")
    print("FMU first start in a new process: instantiate, initialise, first doStep (and with fmpy's import "
          "and the extraction):")
    for name, t in starts.items():
        print(f"  {name} kernel cache: {t['fmu_wall']:.2f} s wall, {t['fmu_cpu']:.2f} s CPU "
              f"({t['wall']:.2f} s wall, {t['cpu']:.2f} s CPU)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"machine": machine(), "load_average_start": load, "scenario": os.path.basename(args.scenario),
                       "h": args.h, "simulated": args.time, "evaluation": "numba" if compiled else "numpy",
                       "core_cpu_per_step": core_step, "fmu_cpu_per_step": fmu_step,
                       "ratio": fmu_step / core_step,
                       "first_start": starts}, fh, indent=1)


if __name__ == "__main__":
    main()
