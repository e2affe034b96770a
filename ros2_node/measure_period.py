"""Computation per control period of the cable node at 50 Hz; prints tables, asserts nothing.

    python -m ros2_node.measure_period [--seconds 20] [--set cable.elements=24 ...] [--subscribe T1,T2]

Default case: the paper's towed cable at its full 120 m (scenarios/paper_release_1p543.toml with
cable.length=120, cable.elements=24, i.e. the scenario's 5 m elements), towed at 1.543 m/s, physics
step 0.02 s, publish rate 50 Hz. Two measurements:

A. in this process: the node's own per-period work (one physics sub-step, reading tangents and
   outputs from the core, building every message; none is published, as no reader is matched here:
   B has the publishing to a live reader), timed piece by piece over
   ``seconds`` of simulated time, twice: periods back to back (warm caches), then with the rest of
   each 20 ms period idle, as in real time (what the node process meets: the same work costs about
   twice as much after sleeping on a shared machine);
B. the node as a separate process in real time, driven by cmd_vel at 50 Hz from a client that
   also subscribes to every output; its /diagnostics report the period load and overruns, and the
   process's CPU time (all its threads: ticks, executor, DDS) is read from /proc (``--subscribe``: the
   client keeps only these topics, e.g. ``cable/tension,/diagnostics`` as a vessel simulator would);
C. the floor, with the same client: an rclpy process with nothing but one 50 Hz timer publishing a
   PoseArray of as many poses and one ship/cmd_vel subscription, spun by the same executor. Its CPU is
   what any rclpy node with the same traffic costs before it computes anything.

DDS stays on this machine (LOCALHOST discovery, a private domain id, logs in a temporary folder).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .harness import REPO, Client, NodeProcess, diagnostic_values, isolate_environment

PAPER_120M = ["cable.length=120", "cable.elements=24"]
SPEED = 1.543      # m/s, the paper's lower tow speed
RATE = 50.0        # Hz


def _row(name: str, samples) -> str:
    a = 1e3 * np.asarray(samples)
    period = 1e3 / RATE
    return (f"| {name:<26} | {a.mean():7.2f} | {np.median(a):7.2f} | {np.percentile(a, 95):7.2f} | "
            f"{a.max():7.2f} | {100 * a.mean() / period:5.1f} % |")


def _periods(node, count: int, idle: bool):
    """Per-period times (s) of physics sub-step, reading the core, messages; idle: sleep out each period."""
    step, read, send = [], [], []
    sim = node.sim
    for _ in range(count):
        t0 = time.perf_counter()
        node._advance(sim, node.dt)
        t1 = time.perf_counter()
        state = sim.node_positions(), sim.node_tangents(), sim.outputs()
        t2 = time.perf_counter()
        node._send(sim.time, *state)
        t3 = time.perf_counter()
        step.append(t1 - t0)
        read.append(t2 - t1)
        send.append(t3 - t2)
        if idle:
            time.sleep(max(1.0 / RATE - (t3 - t0), 0.0))
    return step, read, send


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time (s) of process pid, all threads (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def floor_node(n_poses: int) -> None:
    """Measurement C's process: one 50 Hz timer publishing a PoseArray of n_poses poses on cable/poses
    and one ship/cmd_vel subscription (namespace /tow), SingleThreadedExecutor; until SIGTERM."""
    import rclpy
    from geometry_msgs.msg import Pose, PoseArray, Twist
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from .sim_node import PUB_QOS, SUB_QOS
    rclpy.init()
    node = rclpy.create_node("floor", namespace="/tow")
    pub = node.create_publisher(PoseArray, "cable/poses", PUB_QOS)
    msg = PoseArray(poses=[Pose() for _ in range(n_poses)])
    msg.header.frame_id = "world"

    def tick():
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)
    node.create_timer(1.0 / RATE, tick)
    node.create_subscription(Twist, "ship/cmd_vel", lambda m: None, SUB_QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def floor(n_poses: int, seconds: float, domain_id: int, workdir: Path) -> None:
    """Measurement C: the floor process's CPU time with the same client commanding at 50 Hz."""
    env = isolate_environment(domain_id, workdir / "floor_log", dict(os.environ))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [env.get("PYTHONPATH"), str(REPO)]))
    proc = subprocess.Popen([sys.executable, "-m", "ros2_node.measure_period", "--floor-node", str(n_poses)],
                            env=env)
    client = Client(domain_id)
    try:
        client.spin_until(lambda: client.received["cable/poses"], 60.0, "the floor node's first PoseArray")
        client.spin_for(1.0)
        cpu = _drive(client, proc.pid, seconds)
        print(f"\nC. floor: an rclpy process with one 50 Hz timer publishing {n_poses} poses and one cmd_vel "
              f"subscription: {100 * cpu:.1f} % of a core over {seconds:g} s")
    finally:
        client.close()
        proc.terminate()
        proc.wait(15)


def _drive(client, pid: int, seconds: float) -> float:
    """Command at 50 Hz for ``seconds``; the CPU share (of one core) process pid used meanwhile."""
    start, cpu_start = time.monotonic(), _cpu_seconds(pid)
    while time.monotonic() - start < seconds:
        client.send_twist(SPEED)
        client.spin_for(1.0 / RATE)
    return (_cpu_seconds(pid) - cpu_start) / (time.monotonic() - start)


def in_process(overrides: list[str], seconds: float, domain_id: int) -> None:
    """Measurement A: time the pieces of a CableNode's tick without spinning it."""
    import rclpy
    from rclpy.parameter import Parameter

    from .sim_node import CableNode
    rclpy.init(domain_id=domain_id)
    try:
        node = CableNode(parameter_overrides=[Parameter("scenario_overrides", value=overrides),
                                              Parameter("publish_rate", value=RATE)])
        node._t0_ros, node._t0_sim, node._ship_t = 0.0, node.sim.time, 0.0
        node.commands.add(0.0, "cmd_vel", np.array([SPEED, 0.0, 0.0]), np.zeros(3))
        node.commands.timeout = float("inf")
        for idle in (False, True):
            step, read, send = _periods(node, int(round(seconds * RATE)), idle)
            total = np.add(np.add(step, read), send)
            how = "each followed by idle time to fill the period" if idle else "back to back"
            print(f"A. in-process, {len(step)} periods {how}, {node.sim.outputs()['n_nodes']:.0f} nodes, "
                  f"physics step {node.dt:g} s (ms; share = mean / {1e3 / RATE:g} ms period)")
            print("| part                       |    mean |  median |     p95 |     max | share   |")
            print("|---|---|---|---|---|---|")
            print(_row("physics sub-step", step))
            print(_row("tangents + outputs (core)", read))
            print(_row("build messages (no reader)", send))
            print(_row("whole period", total))
            print()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()


def as_process(overrides: list[str], seconds: float, domain_id: int, workdir: Path,
               subscribe: list[str] | None = None) -> int:
    """Measurement B: the node process in real time, its own /diagnostics; returns the node count.
    subscribe: the topics the client keeps (default all; /diagnostics always)."""
    proc = NodeProcess(workdir / "node", domain_id, {"scenario_overrides": overrides, "publish_rate": RATE})
    client = Client(domain_id)
    try:
        client.wait_ready(proc)
        for name, sub in client.subscriptions.items():
            if subscribe and name not in subscribe and name != "/diagnostics":
                client.node.destroy_subscription(sub)
        start = time.monotonic()
        cpu = _drive(client, proc.proc.pid, seconds)
        rows = [diagnostic_values(m) for t, m in client.received["/diagnostics"] if t > start + 1.5]
        print(f"node process evaluates on {rows[0]['evaluation'] if rows else '?'}")
        print(f"\nB. node process in real time for {seconds:g} s, {len(rows)} diagnostics windows "
              f"(period_load = compute / wall time)")
        print("| window | period_load | step_time_mean_ms | step_time_max_ms | overruns | real_time_factor |")
        print("|---|---|---|---|---|---|")
        for i, v in enumerate(rows):
            print(f"| {i} | {v['period_load']} | {v['step_time_mean_ms']} | {v['step_time_max_ms']} | "
                  f"{v['overruns_window']} | {v['real_time_factor']} |")
        print(f"node process CPU time (all threads): {100 * cpu:.1f} % of a core over {seconds:g} s, client "
              f"subscribed to {', '.join(subscribe) if subscribe else 'every output'}")
        times = [t for t, _ in client.received["cable/poses"] if t > start + 1.5]
        if len(times) > 1:
            print(f"cable/poses received at {(len(times) - 1) / (times[-1] - times[0]):.1f} Hz")
        return len(client.latest("cable/poses").poses)
    finally:
        client.close()
        proc.stop()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each measurement (s)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="extra scenario override (repeatable)")
    parser.add_argument("--subscribe", default="", metavar="T1,T2",
                        help="B: the client keeps only these output topics (default: all)")
    parser.add_argument("--floor-node", type=int, metavar="N", help=argparse.SUPPRESS)   # C's process
    args = parser.parse_args(argv)
    if args.floor_node:
        return floor_node(args.floor_node)
    overrides = PAPER_120M + args.set
    domain_id = 150 + os.getpid() % 50
    print(f"scenario overrides: {overrides}; {os.cpu_count()} CPUs; "
          f"load average {os.getloadavg()[0]:.2f} at start\n")
    with tempfile.TemporaryDirectory() as tmp:
        isolate_environment(domain_id, Path(tmp) / "log")
        in_process(overrides, args.seconds, domain_id)
        subscribe = [t for t in args.subscribe.split(",") if t]
        n_poses = as_process(overrides, args.seconds, domain_id, Path(tmp), subscribe)
        floor(n_poses, args.seconds, domain_id, Path(tmp))
    print(f"\nload average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
