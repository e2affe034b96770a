"""1,000 static towed cases of the paper's cable on dask.distributed (docs/sweep.md, "Speed"): 10 tow speeds
x 10 cable lengths x 10 body weights, in a LocalCluster of 1 and of 2 worker processes, one case per task
and batched; the engine's own per-task cost (no-op tasks); the serial time of the same cases in this
process. Prints a table (wall and CPU seconds, load average); nothing is asserted. Target: < 60 s for
the 1,000 cases on 2 cores.

    python bench/sweep_static.py              # the full grid (about 2-4 min in all)
    python bench/sweep_static.py --quick      # 10 x 5 x 4 = 200 cases
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import psutil
from distributed import Client, LocalCluster, wait

import cable_core
from cable_core import sweep

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper_release_1p543.toml"
FULL = ["tow.speed=0.5:5:0.5", "cable.length=30:300:30", "body.wet_weight=180:1800:180"]
QUICK = ["tow.speed=0.5:5:0.5", "cable.length=60:300:60", "body.wet_weight=450:1800:450"]


def noop(i):
    return i


def worker_cpu() -> float:
    """CPU seconds used so far by this process's children (the worker processes and their nannies)."""
    total = 0.0
    for p in psutil.Process().children(recursive=True):
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.Error:
            pass
    return total


def engine_overhead(client, n: int = 2000) -> float:
    """Seconds per no-op task, submitted at once and gathered (scheduling, transfer, bookkeeping)."""
    client.submit(noop, -1, pure=False).result()
    start = time.perf_counter()
    futures = [client.submit(noop, i, pure=False) for i in range(n)]
    wait(futures)
    del futures
    return (time.perf_counter() - start) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="200 cases instead of 1,000")
    ap.add_argument("--serial-sample", type=int, default=5, help="time every Nth case serially (default 5)")
    args = ap.parse_args()
    base = cable_core.load_scenario(SCENARIO)
    axes = [sweep.parse_vary(v) for v in (QUICK if args.quick else FULL)]
    start = time.perf_counter()
    cases = sweep.plan(base, axes, "static")
    plan_s = time.perf_counter() - start
    print(f"{len(cases)} static cases ({', '.join(QUICK if args.quick else FULL)}); "
          f"validated in {plan_s:.2f} s; load average {os.getloadavg()[0]:.2f} at start")

    sample = cases[::args.serial_sample]
    sweep.run_case(sample[0].scenario.to_dict(), "static")        # numba cache load
    t0, c0 = time.perf_counter(), time.process_time()
    for c in sample:
        sweep.run_case(c.scenario.to_dict(), "static")
    serial = (time.perf_counter() - t0) / len(sample)
    serial_cpu = (time.process_time() - c0) / len(sample)
    print(f"serial, in this process: {serial * 1e3:.1f} ms wall / {serial_cpu * 1e3:.1f} ms CPU per case "
          f"(every {args.serial_sample}th case) -> {serial * len(cases):.1f} s for all")

    rows = []
    for workers in (1, 2):
        t = time.perf_counter()
        with LocalCluster(**sweep.local_cluster_kwargs(workers)) as cluster, Client(cluster) as client:
            client.run(lambda: sweep.run_case(cases[0].scenario.to_dict(), "static"))   # warm the workers
            startup = time.perf_counter() - t
            overhead = engine_overhead(client)
            for batch in (1, None):
                with tempfile.TemporaryDirectory() as out:
                    cpu0, own0, load0 = worker_cpu(), time.process_time(), os.getloadavg()[0]
                    res = sweep.run_sweep(base, axes, out, client=client, batch=batch, cases=cases)
                    cpu, own = worker_cpu() - cpu0, time.process_time() - own0
                rows.append((workers, res.batch, res.wall_time_s, cpu, own, overhead, startup, load0))
                print(f"  {workers} worker(s), {res.batch:3d} case(s)/task: {res.wall_time_s:6.2f} s wall, "
                      f"{cpu:6.2f} s worker CPU, {own:5.2f} s client + scheduler CPU, {res.failed} failed, "
                      f"load {load0:.2f}", flush=True)

    print(f"\n{'workers':>7} {'batch':>5} {'wall s':>7} {'CPU s':>7} {'client s':>8} {'cases/s':>8} "
          f"{'speed-up':>8} {'task cost ms':>12} {'start s':>7} {'load':>5}")
    for i, (n, b, wall, cpu, own, overhead, startup, load) in enumerate(rows):
        one = rows[i % 2][2]            # 1 worker, the same batching choice
        print(f"{n:7d} {b:5d} {wall:7.2f} {cpu:7.2f} {own:8.2f} {len(cases) / wall:8.1f} {one / wall:8.2f} "
              f"{overhead * 1e3:12.2f} {startup:7.2f} {load:5.2f}")
    print(f"load average at end {os.getloadavg()[0]:.2f}; {os.cpu_count()} CPUs; per-task cost = "
          "no-op tasks submitted at once; speed-up against 1 worker with the same batching")


if __name__ == "__main__":
    main()
