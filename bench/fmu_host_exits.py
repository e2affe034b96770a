"""CableTow.fmu in a plain C host with an empty environment: clean exits and load/unload cycles.

    python bench/fmu_host_exits.py [--runs 100] [--cycles 20] [--steps 5]

Builds the FMU, unpacks it into a folder whose path has a space, 'ø', '#' and '%', compiles
fmu/c_host/cabletow_host.c (which returns from main and dlcloses the FMU's binary) and runs it under
`env -i` --runs times (one load, one instance each), then once with --cycles load / instantiate / run /
free / unload cycles in one process, and --fmpy-runs fresh Python processes that run the FMU with
fmpy.simulate_fmu from the same folder and exit normally. Prints how many exits were clean (status 0, nothing on stderr
but the FMU's own log lines, the expected CSV) and the figures; never asserts (tests/test_fmu_hosts.py
has a short version).
"""
import argparse
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fmu.build import build_fmu  # noqa: E402

ODD_FOLDER = "unpack a b ø#%"


def prepare(tmp: Path):
    """(host executable, unpack folder, guid, value references by name)."""
    fmu = build_fmu(out_dir=tmp)
    unzip = tmp / ODD_FOLDER / "CableTow"
    zipfile.ZipFile(fmu).extractall(unzip)
    exe = tmp / "cabletow_host"
    subprocess.run(["cc", "-O2", "-o", str(exe), str(REPO / "fmu" / "c_host" / "cabletow_host.c"), "-ldl"],
                   check=True, timeout=120)
    root = ET.parse(unzip / "modelDescription.xml").getroot()
    vr = {sv.get("name"): sv.get("valueReference") for sv in root.find("ModelVariables")}
    return exe, unzip, root.get("guid"), vr


def host_command(exe, unzip, guid, vr, steps, cycles=1):
    return ["env", "-i", str(exe), "--cycles", str(cycles), str(unzip), guid, str(steps), "0.2",
            f"{vr['ship.velocity_x']}=1.543", f"{vr['solver.dt']}=0.1", "--",
            vr["cable.tension_top"], vr["vehicle.depth"]]


def clean(run, rows_expected) -> bool:
    """Status 0, the expected number of CSV rows, stderr only the FMU's log lines."""
    other = [line for line in run.stderr.splitlines() if not line.startswith("[c_host ")]
    return run.returncode == 0 and len(run.stdout.split()) == rows_expected and not other


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--cycles", type=int, default=20)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--fmpy-runs", type=int, default=30)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="cabletow_exits_") as tmp:
        exe, unzip, guid, vr = prepare(Path(tmp))
        rows = args.steps + 1
        statuses, bad, t0 = {}, [], time.perf_counter()
        first = None
        for _ in range(args.runs):
            run = subprocess.run(host_command(exe, unzip, guid, vr, args.steps), capture_output=True, text=True,
                                 timeout=300)
            statuses[run.returncode] = statuses.get(run.returncode, 0) + 1
            first = first or run.stdout
            if not clean(run, rows) or run.stdout != first:
                bad.append(run)
        wall = time.perf_counter() - t0
        print(f"unpack folder: {unzip}")
        print(f"{args.runs - len(bad)} of {args.runs} runs exited cleanly under env -i "
              f"(exit statuses {statuses}; {wall / args.runs:.2f} s wall per run)")
        for run in bad[:3]:
            print(f"  status {run.returncode}: {run.stderr.strip()[-400:]}")
        run = subprocess.run(host_command(exe, unzip, guid, vr, args.steps, args.cycles), capture_output=True,
                             text=True, timeout=600)
        same = run.stdout == first * args.cycles
        print(f"{args.cycles} load/instantiate/free/unload cycles in one process: exit status {run.returncode}, "
              f"{'clean' if clean(run, rows * args.cycles) else 'NOT clean'}, every cycle's output "
              f"{'identical' if same else 'DIFFERENT'}")
        script = ("import sys, fmpy; r = fmpy.simulate_fmu(sys.argv[1], stop_time=1.0, output_interval=0.2, "
                  "start_values={'cable.elements': 4}, output=['cable.tension_top']); print(repr(r[-1][1]))")
        outs, fmpy_statuses = set(), {}
        for _ in range(args.fmpy_runs):
            run = subprocess.run([sys.executable, "-c", script, str(unzip)], capture_output=True, text=True,
                                 timeout=300)
            fmpy_statuses[run.returncode] = fmpy_statuses.get(run.returncode, 0) + 1
            outs.add(run.stdout.strip() if run.returncode == 0 else f"status {run.returncode}: {run.stderr[-200:]}")
        print(f"{fmpy_statuses.get(0, 0)} of {args.fmpy_runs} fmpy.simulate_fmu processes exited cleanly "
              f"(exit statuses {fmpy_statuses}; {len(outs)} distinct result(s))")
    return 0


if __name__ == "__main__":
    sys.exit(main())
