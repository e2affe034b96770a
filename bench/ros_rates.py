"""Rates, periods and delays of the ROS 2 cable node in real time; prints figures, asserts nothing.

    python bench/ros_rates.py [--seconds 10]

The test suite checks the node's behaviour, ordering and content only (tests/test_ros_node.py); the
wall-clock figures live here because they depend on the machine and its load. Measured, with the
node as its own process (the 30 m, six-element case of the tests, 50 Hz, physics step 0.02 s):

- the receive rate of every output topic and the spread of the intervals between messages;
- the stamp step of cable/poses (0.02 s when every tick advances exactly one physics step);
- the /diagnostics interval (about 1 s on the steady clock);
- the delay from the last cmd_vel to the node reporting command_source = timeout (command_timeout 0.5 s);
- with 0.2 ms physics steps (the node cannot keep up): the lag it reports and its catch-up.

DDS stays on this machine (LOCALHOST discovery, a private domain id, logs in a temporary folder).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ros2_node.harness import Client, NodeProcess, diagnostic_values, isolate_environment, stamp_seconds  # noqa: E402

COARSE = ["cable.length=30", "cable.elements=6"]
RATE = 50.0


def _intervals(times) -> str:
    d = 1e3 * np.diff(times)
    return f"median {np.median(d):6.2f} ms, p95 {np.percentile(d, 95):6.2f} ms, max {d.max():7.2f} ms"


def real_time(workdir: Path, domain_id: int, seconds: float) -> None:
    params = {"scenario_overrides": COARSE, "publish_rate": RATE, "command_timeout": 0.5,
              "initial_ship_pose": [10.0, 0.0, 0.0], "tow_point_offset": [-5.0, 0.0, 0.0]}
    proc = NodeProcess(workdir / "rt", domain_id, params, ns="/bench")
    client = Client(domain_id, ns="/bench")
    try:
        client.wait_ready(proc)
        start = time.monotonic()
        while time.monotonic() - start < seconds:       # commanded at about 50 Hz, as a vessel would
            client.send_twist(1.0)
            client.spin_for(1.0 / RATE)
        last_cmd = time.monotonic()
        client.spin_until(lambda: diagnostic_values(client.latest("/diagnostics"))["command_source"] == "timeout",
                          30.0, "command_source timeout")
        timeout_seen = next(t for t, m in client.received["/diagnostics"]
                            if t > last_cmd and diagnostic_values(m)["command_source"] == "timeout")
        print(f"A. real time, {seconds:g} s commanded at 1 m/s ({RATE:g} Hz node, physics step 0.02 s)")
        print("| topic | messages | rate (Hz) | intervals |")
        print("|---|---|---|---|")
        for topic in ("cable/poses", "cable/tension", "body/pose", "body/depth", "cable/markers", "/diagnostics"):
            times = [t for t, _ in client.received[topic] if start + 0.5 <= t <= last_cmd]
            if len(times) > 2:
                rate = (len(times) - 1) / (times[-1] - times[0])
                print(f"| {topic} | {len(times)} | {rate:6.2f} | {_intervals(times)} |")
        stamps = np.array([stamp_seconds(m.header) for t, m in client.received["cable/poses"]
                           if start + 0.5 <= t <= last_cmd])
        steps = np.diff(stamps)
        print(f"cable/poses stamp steps: median {1e3 * np.median(steps):.2f} ms, "
              f"{np.mean(steps > 0.0201):.1%} of them longer than one physics step (a late tick)")
        print(f"last cmd_vel -> diagnostics command_source=timeout: {timeout_seen - last_cmd:.2f} s "
              f"(timeout 0.5 s + up to one 1 s diagnostics window)")
        rows = [diagnostic_values(m) for t, m in client.received["/diagnostics"] if start + 1.5 <= t <= last_cmd]
        for key in ("period_load", "real_time_factor", "lag_s"):
            vals = [float(v[key]) for v in rows if key in v]
            if vals:
                print(f"diagnostics {key}: {min(vals):.3g} .. {max(vals):.3g}")
    finally:
        client.close()
        proc.stop()


def falling_behind(workdir: Path, domain_id: int, seconds: float) -> None:
    params = {"scenario_overrides": COARSE, "physics_dt": 0.0002, "publish_rate": RATE, "max_lag": 0.5}
    proc = NodeProcess(workdir / "slow", domain_id, params, ns="/bench_slow")
    client = Client(domain_id, ns="/bench_slow")
    try:
        client.wait_ready(proc)
        start = time.monotonic()
        client.spin_for(seconds)
        rows = [diagnostic_values(m) for t, m in client.received["/diagnostics"] if t > start]
        print(f"\nB. physics step 0.2 ms at {RATE:g} Hz (cannot keep up), {len(rows)} diagnostics windows")
        keys = [k for k in ("lag_s", "lag_max_s", "catchup_steps", "dropped_time_s", "clock_tracking",
                            "real_time_factor", "overruns_window") if rows and k in rows[0]]
        print("| window | level | " + " | ".join(keys) + " |")
        print("|---|---|" + "---|" * len(keys))
        for i, v in enumerate(rows):
            print(f"| {i} | {v['level']} | " + " | ".join(v[k] for k in keys) + " |")
    finally:
        client.close()
        proc.stop()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each measurement (s)")
    args = parser.parse_args(argv)
    domain_id = 200 + os.getpid() % 30
    print(f"{os.cpu_count()} CPUs; load average {os.getloadavg()[0]:.2f} at start\n")
    with tempfile.TemporaryDirectory() as tmp:
        isolate_environment(domain_id, Path(tmp) / "log")
        real_time(Path(tmp), domain_id, args.seconds)
        falling_behind(Path(tmp), domain_id, args.seconds)
    print(f"\nload average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
