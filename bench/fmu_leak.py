"""Memory over instantiate/free cycles of CableTow.fmu in fmpy: RSS and gc object counts.

    python bench/fmu_leak.py [--cycles 100] [--warm-up 10] [--fmu build/fmu/CableTow.fmu]

Each cycle instantiates the FMU, initialises it (4 elements), does one 0.2 s step, terminates and
frees it. After --warm-up cycles it records the resident set size (/proc/self/statm), the number of
objects the garbage collector tracks (after gc.collect()) and the length of sys.path, and prints their
growth per cycle. Prints, never asserts (tests/test_fmu_runtime.py has a short version).
"""
import argparse
import gc
import os
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import fmpy  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402


def rss_bytes() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def one_cycle(fmu_path: str, unzip: str, md, vr):
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="CableTow", instanceName="leak")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setInteger([vr["cable.elements"]], [4])
    s.exitInitializationMode()
    s.setReal([vr["ship.velocity_x"]], [1.543])
    s.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.2)
    s.getReal([vr["cable.tension_top"]])
    s.terminate()
    s.freeInstance()
    # fmpy unloads the shared library in freeInstance (dlclose); the next cycle loads it again


def measure(fmu_path: str, cycles: int, warm_up: int):
    """{'rss': [...], 'objects': [...], 'sys_path': [...]} after each measured cycle."""
    unzip = fmpy.extract(fmu_path)
    md = fmpy.read_model_description(fmu_path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    try:
        for _ in range(warm_up):
            one_cycle(fmu_path, unzip, md, vr)
        rows = {"rss": [], "objects": [], "sys_path": []}
        for _ in range(cycles):
            one_cycle(fmu_path, unzip, md, vr)
            gc.collect()
            rows["rss"].append(rss_bytes())
            rows["objects"].append(len(gc.get_objects()))
            rows["sys_path"].append(len(sys.path))
        return rows
    finally:
        shutil.rmtree(unzip, ignore_errors=True)


def per_cycle(values) -> float:
    """Least-squares slope per cycle (robust to one-off jumps at the start and end)."""
    n = len(values)
    mean_x, mean_y = (n - 1) / 2, sum(values) / n
    num = sum((i - mean_x) * (v - mean_y) for i, v in enumerate(values))
    den = sum((i - mean_x) ** 2 for i in range(n))
    return num / den if den else 0.0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=100)
    parser.add_argument("--warm-up", type=int, default=10)
    parser.add_argument("--fmu", help="an existing CableTow.fmu (default: build one)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="cabletow_leak_") as tmp:
        if args.fmu:
            path = args.fmu
        else:
            from fmu.build import build_fmu
            path = str(build_fmu(out_dir=tmp))
        rows = measure(path, args.cycles, args.warm_up)
    rss, objects = rows["rss"], rows["objects"]
    print(f"{args.cycles} instantiate/initialise/step/free cycles after {args.warm_up} of warm-up:")
    print(f"  RSS {rss[0] / 1e6:.1f} -> {rss[-1] / 1e6:.1f} MB: {per_cycle(rss) / 1e3:+.2f} kB per cycle "
          f"(fit), {(rss[-1] - rss[0]) / 1e3 / max(1, len(rss) - 1):+.2f} kB per cycle (end to end)")
    print(f"  gc objects {objects[0]} -> {objects[-1]}: {per_cycle(objects):+.2f} per cycle")
    print(f"  sys.path length {rows['sys_path'][0]} -> {rows['sys_path'][-1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
