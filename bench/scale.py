"""Cost and memory against cable length and element count (printed, never asserted).

The deep-water tow of bench/cases.py (deep_tow: the towed case's cable and body, ship 0 -> 1 m/s over
10 s) at 1000 m with 25, 50, 100, 200 and 400 elements and at 2000 m with 400 elements, in our core
(implicit) and in CableDyn at the same elements and step, and in MoorDyn at its stability-limited step
(half the axial wave crossing time of a segment; a shorter run). Each run is a fresh process, so that
its peak resident memory is its own: reported are the CPU and wall seconds per simulated second of
time stepping (static start excluded) and the peak RSS (MB) with the run's growth over the process
after imports and set-up. The growth of the cost with the element count is the least-squares exponent
p of cost ~ n^p over the 1000 m meshes.
Usage: python bench/scale.py [--engines ours-implicit,cabledyn,moordyn] [--time 20] [--dt 0.05] [--json F]
"""
import argparse
import json
import os
import resource
import subprocess
import sys

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")     # one core for every code

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import cases  # noqa: E402
import engines  # noqa: E402
from run_benchmark import machine  # noqa: E402

RUNS = [(1000.0, 25), (1000.0, 50), (1000.0, 100), (1000.0, 200), (1000.0, 400), (2000.0, 400)]
MOORDYN_STEPS = 4000          # MoorDyn's run is cut to this many of its (sub-millisecond) steps


def _maxrss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def worker(engine, length, n, dt, sim_time):
    """One run in this process: prints a JSON line with the timings, the memory and the final tension."""
    scenario = cases.deep_tow(length, sim_time)
    engines.run(engine, cases.deep_tow(50.0, 1.0), 3, dt, duration=2 * dt)   # imports, kernel load
    before = _maxrss_mb()
    r = engines.run(engine, scenario, n, dt, duration=sim_time)
    print(json.dumps({"engine": engine, "length": length, "n": n, "dt": dt, "time": sim_time,
                      "cpu_per_s": r.get("cpu", float("nan")) / sim_time, "wall_per_s": r["wall"] / sim_time,
                      "init_wall": r.get("init_wall"), "peak_rss_mb": _maxrss_mb(), "rss_growth_mb": _maxrss_mb() - before,
                      "tension_top": float(r["tension_top"][-1]) if not r["diverged"] else None,
                      "body_depth": float(r["body_depth"][-1]) if not r["diverged"] else None,
                      "diverged": r["diverged"]}))


def settings(engine, length, n, dt, sim_time):
    """(dt, simulated time) of a run: the given ones for the implicit codes; MoorDyn at half its segment's
    axial wave crossing time, for at most MOORDYN_STEPS steps."""
    if engine in engines.IMPLICIT:
        return dt, sim_time
    step = 0.5 * engines.axial_wave_time(cases.deep_tow(length, sim_time), n)
    return step, min(sim_time, MOORDYN_STEPS * step)


def exponent(rows):
    """Least-squares p of cpu_per_s ~ n^p over rows of one length."""
    ok = [(r["n"], r["cpu_per_s"]) for r in rows if not r["diverged"]]
    if len(ok) < 2:
        return None
    n, c = np.log(np.array(ok)).T
    return float(np.polyfit(n, c, 1)[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engines", default="ours-implicit,cabledyn,moordyn")
    ap.add_argument("--time", type=float, default=20.0, help="simulated seconds (default 20)")
    ap.add_argument("--dt", type=float, default=0.05, help="implicit step, s (default 0.05)")
    ap.add_argument("--json", help="write the rows and exponents to this file")
    ap.add_argument("--worker", nargs=5, metavar=("ENGINE", "LENGTH", "N", "DT", "TIME"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        e, length, n, dt, t = args.worker
        worker(e, float(length), int(n), float(dt), float(t))
        return
    info = machine()
    load = info["load_average"]
    rows = []
    for engine in [e.strip() for e in args.engines.split(",") if e.strip()]:
        for length, n in RUNS:
            dt, sim_time = settings(engine, length, n, args.dt, args.time)
            run = subprocess.run([sys.executable, __file__, "--worker", engine, str(length), str(n), repr(dt),
                                  repr(sim_time)], capture_output=True, text=True, timeout=3600)
            if run.returncode != 0:
                row = {"engine": engine, "length": length, "n": n, "dt": dt, "diverged": run.stderr[-300:]}
            else:
                row = json.loads(run.stdout.splitlines()[-1])
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(f"\ndeep-water tow, commit {info['commit']}, {info['cpu']}, "
          f"load average at start {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, at end "
          + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    print("| code | length (m) | elements | dt (s) | simulated (s) | CPU s per sim s | wall s per sim s "
          "| peak RSS (MB) | growth (MB) | top tension (N) | body depth (m) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if r["diverged"]:
            print(f"| {r['engine']} | {r['length']:g} | {r['n']} | {r['dt']:.3g} | – | failed: {r['diverged'][:80]} "
                  "| – | – | – | – | – |")
            continue
        print(f"| {r['engine']} | {r['length']:g} | {r['n']} | {r['dt']:.3g} | {r['time']:.3g} | {r['cpu_per_s']:.4f} "
              f"| {r['wall_per_s']:.4f} | {r['peak_rss_mb']:.0f} | {r['rss_growth_mb']:.1f} | {r['tension_top']:.1f} "
              f"| {r['body_depth']:.2f} |")
    exponents = {e: exponent([r for r in rows if r["engine"] == e and r["length"] == 1000.0])
                 for e in dict.fromkeys(r["engine"] for r in rows)}
    print("\ncost ~ n^p over 25-400 elements (1000 m): "
          + ", ".join(f"{e} p = {p:.2f}" if p is not None else f"{e} p = –" for e, p in exponents.items()))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"machine": info, "load_average_end": os.getloadavg(), "rows": rows, "exponents": exponents},
                      fh, indent=1)


if __name__ == "__main__":
    main()
