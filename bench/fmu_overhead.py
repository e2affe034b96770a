"""FMU do_step overhead over the bare core (printed, never asserted).

Builds CableTow.fmu (fmu.build.build_fmu) from a scenario, then advances the same scenario for the same
simulated time with the same communication step h two ways:
  core: Simulation.set_inputs(...); step(h); outputs()            (what the FMU does inside)
  fmu:  fmpy FMU2Slave setReal(inputs); doStep(h); getReal(outputs)  (what a master does)
and prints the CPU (process) time per step of each and the difference (the FMU's overhead per do_step);
process time, because the machine is shared.
Each is run --repeat times, interleaved, and the fastest run of each kept. Both run the core on numpy,
as the FMU does by default, or both on the numba kernel with --compiled (CABLE_CORE_JIT=1 for the FMU).
Usage: python bench/fmu_overhead.py [--scenario FILE] [--time 60] [--h 0.1] [--repeat 3] [--compiled]
"""
import argparse
import os
import shutil
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)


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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"))
    ap.add_argument("--time", type=float, default=60.0, help="simulated seconds (default 60)")
    ap.add_argument("--h", type=float, default=0.1, help="communication step, s (default 0.1)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each, best kept (default 3)")
    ap.add_argument("--compiled", action="store_true", help="both on the numba kernel (default: numpy)")
    args = ap.parse_args(argv)
    if args.compiled:
        os.environ["CABLE_CORE_JIT"] = "1"       # read by the FMU's slave when it is imported
    if not os.path.isdir(os.path.join(ROOT, "fmu")):
        print("fmu/ does not exist: nothing to measure")
        return
    import cable_core
    from fmu.build import build_fmu
    sc = cable_core.load_scenario(args.scenario)
    schedule = sc.top.velocity_schedule
    velocity = tuple(schedule[-1][1:]) if len(schedule) else (0.0, 0.0, 0.0)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        fmu_path = str(build_fmu(args.scenario, tmp))
        build_wall = time.perf_counter() - t0
        core_step = fmu_step = float("inf")
        for _ in range(args.repeat):        # interleaved, best of each: the cores are shared
            c, core_out = time_core(args.scenario, args.time, args.h, velocity, args.compiled)
            f, fmu_out = time_fmu(fmu_path, args.time, args.h, velocity)
            core_step, fmu_step = min(core_step, c), min(fmu_step, f)
    print(f"scenario {os.path.basename(args.scenario)}, {args.time:g} s simulated, h = {args.h:g} s, "
          f"ship velocity {velocity} m/s, core on {'the numba kernel' if args.compiled else 'numpy'} "
          f"(FMU build {build_wall:.1f} s)")
    print("| path | CPU ms per step | CPU s per sim s |")
    print("|---|---|---|")
    print(f"| bare core (set_inputs + step + outputs) | {1e3 * core_step:.3f} | {core_step / args.h:.4f} |")
    print(f"| FMU via fmpy (setReal + doStep + getReal of all Real outputs) | {1e3 * fmu_step:.3f} | {fmu_step / args.h:.4f} |")
    print(f"| overhead per do_step | {1e3 * (fmu_step - core_step):.3f} | "
          f"{(fmu_step - core_step) / args.h:.4f} |")
    print(f"check: tension_top core {core_out['tension_top']:.6g} N, FMU {fmu_out['cable.tension_top']:.6g} N")


if __name__ == "__main__":
    main()
