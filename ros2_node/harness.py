"""Start the node as a separate process and talk to it from an in-process rclpy client.

Used by tests/test_ros_*.py, ros2_node/measure_period.py and bench/ros_rates.py. DDS stays on this machine:
every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, the given ROS_DOMAIN_ID and a ROS_LOG_DIR
in a temporary folder. Waits are on conditions (matched subscriptions, received messages) with a
steady-clock time-out, never fixed sleeps.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, Twist, TwistStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

REPO = Path(__file__).resolve().parents[1]
TOPICS = {"cable/poses": PoseArray, "cable/tension": WrenchStamped, "body/pose": PoseStamped,
          "body/depth": Float64, "cable/ship_pose": PoseStamped, "cable/markers": MarkerArray,
          "body/depth_stamped": Vector3Stamped, "body/tension": WrenchStamped, "/diagnostics": DiagnosticArray}


def isolate_environment(domain_id: int, log_dir: str | Path, env: dict | None = None) -> dict:
    """Set (in ``env``, default os.environ) the variables that keep DDS local; returns env."""
    env = os.environ if env is None else env
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_LOG_DIR"] = str(log_dir)
    return env


@contextmanager
def isolated(domain_id: int, log_dir: str | Path):
    """This process's ROS clients stay on this machine (isolate_environment on os.environ) until the
    end of the block; the previous variables are restored afterwards."""
    saved = dict(os.environ)
    isolate_environment(domain_id, log_dir)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


def write_params(path: Path, params: dict) -> Path:
    """Params file keyed ``/**:`` (so it applies in any namespace); JSON is valid YAML."""
    path.write_text(json.dumps({"/**": {"ros__parameters": params}}, indent=1))
    return path


class NodeProcess:
    """``python -m ros2_node.node`` in namespace ``ns`` with a params file and the environment variables
    ``env`` added (e.g. sim_node.STEP_DELAY_ENV); stdout/stderr to files."""

    def __init__(self, workdir: Path, domain_id: int, params: dict, ns: str = "/tow",
                 extra_args: tuple = (), env: dict | None = None):
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        env = isolate_environment(domain_id, self.workdir / "log", {**os.environ, **(env or {})})
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [env.get("PYTHONPATH"), str(REPO)]))
        env["PYTHONUNBUFFERED"] = "1"
        params_file = write_params(self.workdir / "params.yaml", params)
        self.out_path = self.workdir / "node.out"
        self._out = open(self.out_path, "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ros2_node.node", "--ros-args", "--params-file", str(params_file),
             "-r", f"__ns:={ns}", *extra_args],
            env=env, stdout=self._out, stderr=subprocess.STDOUT, cwd=self.workdir)

    def output(self) -> str:
        """Everything the node printed so far (stdout and stderr)."""
        if not self._out.closed:
            self._out.flush()
        return self.out_path.read_text()

    def stop(self, sig=signal.SIGTERM, timeout: float = 15.0) -> int:
        """Send ``sig`` and wait for the exit code (kills it, and fails, after ``timeout`` s)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                raise
        self._out.close()
        return self.proc.returncode


class Client:
    """rclpy test client in namespace ``ns``: records every output message, publishes commands
    (``ship/cmd_vel`` as TwistStamped if ``stamped``, else Twist)."""

    def __init__(self, domain_id: int, ns: str = "/tow", stamped: bool = False):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("cable_test_client", namespace=ns, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received = {name: [] for name in TOPICS}
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.subscriptions = {name: self.node.create_subscription(kind, name, self._recorder(name), reliable)
                              for name, kind in TOPICS.items()}
        self.stamped = stamped
        self.cmd_vel = self.node.create_publisher(TwistStamped if stamped else Twist, "ship/cmd_vel", 10)
        self.payout = self.node.create_publisher(Float64, "winch/payout_rate", 10)
        self.clock = self.node.create_publisher(ClockMsg, "/clock", 10)
        self.odom = self.node.create_publisher(Odometry, "ship/odom", 10)
        self.reset_client = self.node.create_client(Trigger, "cable_sim/reset")

    def _recorder(self, name):
        def record(msg):
            self.received[name].append((time.monotonic(), msg))
        return record

    def spin_until(self, predicate, timeout: float, what: str):
        """Spin until predicate() is true; AssertionError naming ``what`` after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds: float):
        """Process callbacks for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.01, max(end - time.monotonic(), 0.0)))

    def wait_ready(self, process: NodeProcess, timeout: float = 60.0, first_topic: str = "cable/poses",
                   sim_time: bool = False):
        """Wait until the node and this client have discovered each other's topics (and /clock if
        sim_time) and, if given, first_topic has a message; fails at once if the node process exits."""
        publishers = [self.cmd_vel, self.payout] + ([self.clock] if sim_time else [])

        def discovered():
            if process.proc.poll() is not None:
                raise AssertionError(f"node exited with {process.proc.returncode}:\n{process.output()}")
            return (all(p.get_subscription_count() > 0 for p in publishers)
                    and all(s.get_publisher_count() > 0 for s in self.subscriptions.values()))
        self.spin_until(discovered, timeout, "discovery of the node's topics")
        if first_topic:
            self.spin_until(lambda: self.received[first_topic], timeout, f"a first {first_topic} message")

    def send_twist(self, surge: float = 0.0, sway: float = 0.0, yaw_rate: float = 0.0,
                   stamp: float | None = None):
        """A ship command; stamped (TwistStamped client) with ``stamp`` (s), default this client's clock."""
        msg = TwistStamped() if self.stamped else Twist()
        twist = msg.twist if self.stamped else msg
        twist.linear.x, twist.linear.y, twist.angular.z = float(surge), float(sway), float(yaw_rate)
        if self.stamped:
            t = time.time() if stamp is None else stamp
            ns = int(round(t * 1e9))
            msg.header.stamp.sec, msg.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        self.cmd_vel.publish(msg)

    def send_payout(self, rate: float):
        self.payout.publish(Float64(data=float(rate)))

    def send_odom(self, position, yaw: float, surge: float = 0.0, yaw_rate: float = 0.0,
                  frame_id: str = "world", stamp: float | None = None):
        """Odometry of a ship at position (m) heading yaw (rad), body-frame surge and yaw rate, stamped
        ``stamp`` (s) if given (else unstamped: the node uses its arrival time)."""
        msg = Odometry()
        if stamp is not None:
            ns = int(round(stamp * 1e9))
            msg.header.stamp.sec, msg.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        msg.header.frame_id, msg.child_frame_id = frame_id, "base_link"
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = map(float, position)
        msg.pose.pose.orientation.w, msg.pose.pose.orientation.z = math.cos(yaw / 2), math.sin(yaw / 2)
        msg.twist.twist.linear.x, msg.twist.twist.angular.z = float(surge), float(yaw_rate)
        self.odom.publish(msg)

    def send_clock(self, seconds: float):
        ns = int(round(seconds * 1e9))
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        self.clock.publish(msg)

    def reset(self, timeout: float = 10.0):
        """Call ``cable_sim/reset`` and return the Trigger response."""
        self.spin_until(lambda: self.reset_client.service_is_ready(), timeout, "the reset service")
        future = self.reset_client.call_async(Trigger.Request())
        self.spin_until(future.done, timeout, "the reset response")
        return future.result()

    def latest(self, name: str):
        return self.received[name][-1][1]

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def stamp_seconds(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def diagnostic_values(msg: DiagnosticArray) -> dict:
    """{key: value text} of the first status of a DiagnosticArray, plus 'level' and 'message'."""
    status = msg.status[0]
    values = {kv.key: kv.value for kv in status.values}
    values["level"], values["message"] = status.level[0], status.message
    return values


def tow_and_body(msg):
    return (np.array([msg.poses[0].position.x, msg.poses[0].position.y, msg.poses[0].position.z]),
            np.array([msg.poses[-1].position.x, msg.poses[-1].position.y, msg.poses[-1].position.z]))


def wait_diagnostics(client, predicate, timeout=5.0, what="diagnostics"):
    """Values of the first newly received diagnostics message for which predicate(values) holds."""
    seen = len(client.received["/diagnostics"])

    def matching():
        return [v for v in (diagnostic_values(m) for _, m in client.received["/diagnostics"][seen:]) if predicate(v)]
    client.spin_until(matching, timeout, what)
    return matching()[0]


@contextmanager
def running(workdir, domain_id, ns, params, sim_time=False, first_topic="cable/poses", stamped=False,
            env=None):
    """A node process in namespace ns (with the environment variables ``env`` added) and a client beside
    it (TwistStamped commands if ``stamped``); both stopped at the end."""
    proc = NodeProcess(workdir, domain_id, params, ns=ns, env=env)
    client = Client(domain_id, ns=ns, stamped=stamped)
    try:
        client.wait_ready(proc, sim_time=sim_time, first_topic=None if sim_time else first_topic)
        yield proc, client
    finally:
        client.close()
        if proc.proc.poll() is None:
            proc.stop()


@contextmanager
def participant(domain_id: int, name: str, ns: str):
    """An rclpy node in its own context (its own DDS participant: one topic name carries one type per
    participant), destroyed at the end of the block."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node(name, namespace=ns, context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


class Lockstep:
    """Drives a use_sim_time node: publish /clock one physics step at a time, wait for its state."""

    def __init__(self, client, dt=0.05, t=100.0):
        self.client, self.dt, self.t = client, dt, t
        self.since = 0          # index of the first cable/poses message of the current time line

    def latest_stamp(self):
        poses = self.client.received["cable/poses"][self.since:]
        return stamp_seconds(poses[-1][1].header) if poses else -math.inf

    def restart(self, t):
        """Restart the clock at t (behind the node's time): advance it until a new state comes."""
        self.since, self.t = len(self.client.received["cable/poses"]), t
        deadline = time.monotonic() + 20.0
        while self.latest_stamp() == -math.inf:
            assert time.monotonic() < deadline, "timed out waiting for a state on the restarted clock"
            self.client.send_clock(self.t)
            self.client.spin_for(0.05)
            self.t = round(self.t + self.dt, 9)

    def _wait(self, done, what):
        start = time.monotonic()
        resent = start
        while not done():                            # /clock is best effort: re-send while waiting
            now = time.monotonic()
            assert now - start < 20.0, f"timed out waiting for {what} (latest state {self.latest_stamp():.3f} s)"
            if now - resent > 0.2:
                self.client.send_clock(self.t)
                resent = now
            self.client.executor.spin_once(timeout_sec=0.005)

    def reset(self):
        """Reset the node (``~/reset``) and run half a second at rest from there."""
        assert self.client.reset().success
        self.run(0.5)

    def start(self):
        self.client.send_clock(self.t)
        self._wait(lambda: self.latest_stamp() >= self.t - 1e-9, "the first state")

    def run(self, seconds, surge=0.0, payout=0.0, odom=None):
        """Advance the clock by `seconds` with the given commands (re-sent every step; surge None:
        no cmd_vel); odom(t) -> (position, yaw) also sends ship/odom."""
        for _ in range(round(seconds / self.dt)):
            self.t = round(self.t + self.dt, 9)
            if surge is not None:   # stamped: one step ahead of need, so that it has surely arrived before
                self.client.send_twist(surge, stamp=round(self.t + self.dt, 9))   # the step that uses it
            self.client.send_payout(payout)
            if odom is not None:    # the pose at this clock, stamped with it
                self.client.send_odom(*odom(self.t), stamp=self.t)
            self.client.send_clock(self.t)
            self._wait(lambda: self.latest_stamp() >= self.t - self.dt - 1e-9, f"the state at {self.t:g} s")
        self._wait(lambda: self.latest_stamp() >= self.t - 1e-9, f"the state at {self.t:g} s")
