"""rclpy node ``cable_sim``: cable_core.Simulation in real time beside a vessel simulator.

Run: ``cable-ros --ros-args --params-file FILE -r __ns:=/tow`` (see docs/ros2.md). The ship pose is
integrated from ``ship/cmd_vel`` (or taken from ``ship/odom``); each control tick advances the cable to
the node clock's time in fixed physics sub-steps, feeding the tow point's world velocity, and publishes
poses, tension, body pose/depth and markers stamped with the simulated state's time.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray, PoseStamped, Twist, WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64, Header
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

import cable_core

from . import messages
from .config import SPECS, ConfigError, validate
from .kinematics import ShipState

NODE_NAME = "cable_sim"
SUB_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)
PUB_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
WARN_THROTTLE = 2.0   # s between repeats of the same warning


def build_scenario(cfg):
    """Load cfg.scenario with the node's overrides: physics step, tow point at the initial pose, at rest.

    The scenario's top.position is replaced by the tow point of ``initial_ship_pose``,
    initial.ship_velocity and top.oscillation_amplitude by zero (the ship starts at rest and its
    motion comes from the topics only); top.type must be "prescribed".
    """
    overrides = list(cfg.scenario_overrides)
    given = cable_core.load_scenario(cfg.scenario, overrides=overrides)
    if given.top.type != "prescribed":
        raise ConfigError("scenario", f"top.type must be 'prescribed' (the ship's tow point), "
                                      f"got {given.top.type!r} in {cfg.scenario}")
    x, y, yaw = cfg.initial_ship_pose
    top = [float(v) for v in ShipState(x, y, yaw, cfg.tow_point_offset).tow_point()]
    if cfg.physics_dt > 0:
        overrides.append(f"solver.dt={cfg.physics_dt!r}")
    overrides += [f"top.position=[{top[0]!r}, {top[1]!r}, {top[2]!r}]",
                  "initial.ship_velocity=[0.0, 0.0, 0.0]", "top.oscillation_amplitude=[0.0, 0.0, 0.0]"]
    return cable_core.load_scenario(cfg.scenario, overrides=overrides)


class CableNode(Node):
    """The cable simulation node; see the module docstring and docs/ros2.md."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self.cfg = validate({s.name: self._declare(s) for s in SPECS})
        self.sc = build_scenario(self.cfg)
        self.sim = cable_core.Simulation(self.sc)
        self.dt = float(self.sc.solver.dt)
        self.period = 1.0 / self.cfg.publish_rate
        self._initial_state = self.sim.get_state()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        offset_norm = float(np.linalg.norm(self.cfg.tow_point_offset))
        self._v_cap = self.cfg.max_speed + self.cfg.max_yaw_rate * offset_norm
        self._msgs = messages.StateMessages(
            self.cfg.world_frame, self.cfg.ship_frame, self.cfg.marker_line_width,
            self.cfg.body_marker_size if self.sc.bottom.type == "body" else None)
        self._reset_run_state()
        self._last_now = -math.inf      # node-clock time of the last tick (s)
        self._last_stamp = -math.inf    # stamp of the last published state (s), kept across resets
        self._overruns = 0
        self._dropped = 0.0
        self._rejected = 0
        self._last_reject_warning = {}
        self._diag_window = self._new_window()

        self.create_subscription(Twist, "ship/cmd_vel", self._on_cmd_vel, SUB_QOS)
        self.create_subscription(Odometry, "ship/odom", self._on_odom, SUB_QOS)
        self.create_subscription(Float64, "winch/payout_rate", self._on_payout, SUB_QOS)
        self._pub = {
            "poses": self.create_publisher(PoseArray, "cable/poses", PUB_QOS),
            "tension": self.create_publisher(WrenchStamped, "cable/tension", PUB_QOS),
            "body_pose": self.create_publisher(PoseStamped, "body/pose", PUB_QOS),
            "body_depth": self.create_publisher(Float64, "body/depth", PUB_QOS),
            "ship_pose": self.create_publisher(PoseStamped, "cable/ship_pose", PUB_QOS),
            "markers": self.create_publisher(MarkerArray, "cable/markers", PUB_QOS),
        }
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", PUB_QOS)
        self.create_service(Trigger, "~/reset", self._on_reset)
        if self.get_parameter("use_sim_time").value:
            # ticks follow the /clock messages themselves (a ROS-time timer was seen to stall on a
            # stepped /clock); the node clock follows the same messages
            self._next_tick = -math.inf
            self.create_subscription(ClockMsg, "/clock", self._on_clock, SUB_QOS)
        else:
            self.create_timer(self.period, self._on_tick)
        self.create_timer(1.0, self._on_diagnostics, clock=self._steady)
        if self.dt > self.period * (1 + 1e-9):
            self.get_logger().warning(f"physics step {self.dt:g} s is longer than the publish period "
                                      f"{self.period:g} s: states are published at most at {1 / self.dt:g} Hz")
        self.get_logger().info(
            f"scenario {self.cfg.scenario}: {self.sim.outputs()['n_nodes']:.0f} nodes, "
            f"cable {self.sim.outputs()['cable_length']:g} m, physics step {self.dt:g} s, "
            f"publish {self.cfg.publish_rate:g} Hz")

    # ---------------------------------------------------------------- set-up helpers
    def _declare(self, spec):
        descriptor = ParameterDescriptor(description=spec.doc, read_only=True, dynamic_typing=True)
        return self.declare_parameter(spec.name, None, descriptor).value

    def _reset_run_state(self):
        """Ship at its initial pose at rest, no commands, clock anchor cleared, solver status OK."""
        x, y, yaw = self.cfg.initial_ship_pose
        self.ship = ShipState(x, y, yaw, self.cfg.tow_point_offset, self.cfg.odom_correction_time)
        self._twist = self._twist_time = None
        self._payout = 0.0
        self._payout_time = None
        self._odom_time = None
        self._source = "none"
        self._failure = None
        self._reel_in_blocked = False
        self._t0_ros = None
        self._t0_sim = None

    def _new_window(self):
        """Statistics of one diagnostics window: steady start time, simulated and node-clock time
        advanced (s), per-tick computation times (s), overruns, dropped time (s)."""
        return {"wall": self._steady_now(), "sim": 0.0, "ros": 0.0, "compute": [], "overruns": 0,
                "dropped": 0.0}

    def _steady_now(self) -> float:
        return self._steady.now().nanoseconds * 1e-9

    def _reject(self, what: str, why: str):
        """Count a rejected input; warn at most every WARN_THROTTLE seconds per topic."""
        self._rejected += 1
        now = self._steady_now()
        if now - self._last_reject_warning.get(what, -math.inf) >= WARN_THROTTLE:
            self._last_reject_warning[what] = now
            self.get_logger().warning(f"rejected {what}: {why}")

    # ---------------------------------------------------------------- inputs
    def _on_cmd_vel(self, msg: Twist):
        values = (msg.linear.x, msg.linear.y, msg.linear.z, msg.angular.x, msg.angular.y, msg.angular.z)
        if not all(math.isfinite(v) for v in values):
            return self._reject("ship/cmd_vel", "non-finite value")
        if math.hypot(msg.linear.x, msg.linear.y) > self.cfg.max_speed:
            return self._reject("ship/cmd_vel", f"speed above max_speed = {self.cfg.max_speed:g} m/s")
        if abs(msg.angular.z) > self.cfg.max_yaw_rate:
            return self._reject("ship/cmd_vel", f"yaw rate above max_yaw_rate = {self.cfg.max_yaw_rate:g} rad/s")
        self._twist = (np.array([msg.linear.x, msg.linear.y, 0.0]), np.array([0.0, 0.0, msg.angular.z]))
        self._twist_time = self._steady_now()

    def _on_payout(self, msg: Float64):
        if not math.isfinite(msg.data):
            return self._reject("winch/payout_rate", "non-finite value")
        if abs(msg.data) > self.cfg.max_payout_rate:
            return self._reject("winch/payout_rate",
                                f"|rate| above max_payout_rate = {self.cfg.max_payout_rate:g} m/s")
        self._payout = float(msg.data)
        self._payout_time = self._steady_now()
        if self._payout >= 0.0:
            self._reel_in_blocked = False

    def _on_odom(self, msg: Odometry):
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        pos = np.array([p.x, p.y, p.z])
        quat = np.array([o.w, o.x, o.y, o.z])
        v, w = np.array([lin.x, lin.y, lin.z]), np.array([ang.x, ang.y, ang.z])
        if not all(np.isfinite(a).all() for a in (pos, quat, v, w)):
            return self._reject("ship/odom", "non-finite value")
        if not 0.5 < np.linalg.norm(quat) < 1.5:
            return self._reject("ship/odom", "orientation is not a unit quaternion")
        if np.linalg.norm(v) > self.cfg.max_speed or np.linalg.norm(w) > self.cfg.max_yaw_rate:
            return self._reject("ship/odom", "speed above max_speed or turn rate above max_yaw_rate")
        if msg.header.frame_id and msg.header.frame_id != self.cfg.world_frame:
            self.get_logger().warning(f"ship/odom frame '{msg.header.frame_id}' is not world_frame "
                                      f"'{self.cfg.world_frame}': used as if it were",
                                      throttle_duration_sec=10.0)
        error = self.ship.set_target(pos, quat / np.linalg.norm(quat))
        self.ship.linear, self.ship.angular = v, w
        if error > 1.0:
            self.get_logger().warning(
                f"ship/odom pose is {error:.3g} m from the node's ship pose (is initial_ship_pose the "
                f"vessel's start?): converging with time constant {self.cfg.odom_correction_time:g} s",
                throttle_duration_sec=WARN_THROTTLE)
        self._odom_time = self._steady_now()

    def _apply_commands(self):
        """Choose the ship's twist and the payout for this tick: odom, else cmd_vel, else timeout."""
        now, timeout = self._steady_now(), self.cfg.command_timeout
        stop = self.cfg.timeout_action == "stop"
        if self._odom_time is not None and now - self._odom_time <= timeout:
            self._source = "odom"
        elif self._twist_time is not None and now - self._twist_time <= timeout:
            self._source = "cmd_vel"
            self.ship.linear, self.ship.angular = (a.copy() for a in self._twist)
        elif self._source in ("odom", "cmd_vel"):
            self.get_logger().warning(f"ship commands stale (> {timeout:g} s): "
                                      f"{'stopping' if stop else 'holding the last command'}")
            self._source = "timeout"
            if stop:
                self.ship.linear, self.ship.angular = np.zeros(3), np.zeros(3)
        if stop and self._payout_time is not None and now - self._payout_time > timeout:
            self._payout = 0.0

    # ---------------------------------------------------------------- real-time loop
    def _on_clock(self, msg: ClockMsg):
        """Under use_sim_time: tick once the clock has advanced a period (or jumped backwards)."""
        now = msg.clock.sec + 1e-9 * msg.clock.nanosec
        if now >= self._next_tick - 1e-9 or now < self._last_now:
            self._next_tick = now + self.period
            self._on_tick(now)

    def _on_tick(self, now: float | None = None):
        """Control tick at node-clock time ``now`` (s; default: read the clock)."""
        if now is None:
            now = self.get_clock().now().nanoseconds * 1e-9
        if self._failure is not None or now <= 0.0:   # diverged (wait for reset) / no /clock yet
            return
        if now < self._last_now:   # e.g. a restarted /clock: a new time line, stamps start over
            self.get_logger().warning("node clock jumped backwards: re-anchoring simulated time")
            self._t0_ros, self._last_now, self._last_stamp = None, -math.inf, -math.inf
        if self._t0_ros is None:   # (re)start: tie the simulated time to the clock, publish the state
            self._t0_ros, self._t0_sim = now, self.sim.time
            self._publish()
        if self._last_now > -math.inf:
            self._diag_window["ros"] += max(now - self._last_now, 0.0)
        self._last_now = now
        lag = self._t0_sim + (now - self._t0_ros) - self.sim.time
        if lag > self.cfg.max_lag:
            self._dropped += lag
            self._diag_window["dropped"] += lag
            self.get_logger().warning(f"simulation {lag:.3g} s behind the clock (max_lag "
                                      f"{self.cfg.max_lag:g} s): backlog dropped",
                                      throttle_duration_sec=WARN_THROTTLE)
            self._t0_ros, self._t0_sim, lag = now, self.sim.time, 0.0
        self._apply_commands()
        start = time.perf_counter()
        steps = 0
        for _ in range(int(math.floor(lag / self.dt + 1e-6))):
            if not self._substep():
                break
            steps += 1
            if time.perf_counter() - start > self.period:
                break
        if steps:
            self._publish()
        elapsed = time.perf_counter() - start
        window = self._diag_window
        window["compute"].append(elapsed)
        window["sim"] += steps * self.dt
        if elapsed > self.period:
            self._overruns += 1
            window["overruns"] += 1

    def _substep(self) -> bool:
        """One physics step of self.dt; False (state kept) on solver divergence or reel-in limit."""
        p_new, q_new = self.ship.predict(self.dt)
        top = self.sim.node_positions()[0]
        velocity = (self.ship.tow_point(p_new, q_new) - top) / self.dt
        speed = float(np.linalg.norm(velocity))
        if speed > self._v_cap:
            velocity *= self._v_cap / speed
        payout = max(self._payout, 0.0) if self._reel_in_blocked else self._payout
        try:
            self.sim.set_inputs(ship_velocity=tuple(float(v) for v in velocity), payout_rate=payout)
            self.sim.step(self.dt)
        except cable_core.ReelInLimitError as err:
            self._reel_in_blocked = True
            self.get_logger().warning(f"{err}: reel-in stopped", throttle_duration_sec=WARN_THROTTLE)
            return False
        except cable_core.SolverDivergence as err:
            self._failure = f"{err.cause} (t = {err.time:g} s, element {err.element})"
            self.get_logger().error(f"{err}; simulation frozen at t = {self.sim.time:g} s, "
                                    f"call ~/reset to restart")
            return False
        self.ship.advance(p_new, q_new, self.dt)
        return True

    def _publish(self):
        """Publish the current state once, stamped with its time on the node clock."""
        stamp = self._t0_ros + (self.sim.time - self._t0_sim)
        if stamp <= self._last_stamp:
            return
        self._last_stamp = stamp
        self._send(stamp, self.sim.node_positions(), self.sim.node_tangents(), self.sim.outputs())

    def _send(self, stamp: float, positions: np.ndarray, tangents: np.ndarray, out: dict):
        """Fill and publish every state message from the simulation's arrays and outputs."""
        force = (out["force_top_x"], out["force_top_y"], out["force_top_z"])
        self._msgs.update(stamp, positions, tangents, force, self.ship.p, self.ship.q, self.cfg.tow_point_offset)
        for name, msg in self._msgs.all().items():
            self._pub[name].publish(msg)

    # ---------------------------------------------------------------- services and diagnostics
    def _on_reset(self, request, response):
        self.sim.set_state(self._initial_state)
        self._reset_run_state()
        self.get_logger().info(f"reset to the initial state (t = {self.sim.time:g} s)")
        response.success = True
        response.message = f"reset to t = {self.sim.time:g} s"
        return response

    def _on_diagnostics(self):
        window, self._diag_window = self._diag_window, self._new_window()
        wall = max(self._diag_window["wall"] - window["wall"], 1e-9)
        compute = np.array(window["compute"]) if window["compute"] else np.zeros(1)
        keep_up = window["sim"] / window["ros"] if window["ros"] > 0 else 1.0
        out = self.sim.outputs()
        if self._failure is not None:
            level, message = DiagnosticStatus.ERROR, f"solver diverged: {self._failure}; call ~/reset"
        elif self._t0_ros is None and self.get_clock().now().nanoseconds == 0:
            level, message = DiagnosticStatus.WARN, "waiting for /clock (use_sim_time)"
        elif window["overruns"] > 0.1 * len(window["compute"]) or window["dropped"] > 0 or keep_up < 0.9:
            level, message = DiagnosticStatus.WARN, "solver cannot keep up with the clock"
        elif self._reel_in_blocked:
            level, message = DiagnosticStatus.WARN, "reel-in stopped at winch.min_length"
        else:
            level, message = DiagnosticStatus.OK, "running"
        values = {
            "real_time_factor": window["sim"] / wall,
            "clock_tracking": keep_up,
            "step_time_mean_ms": 1e3 * float(compute.mean()),
            "step_time_max_ms": 1e3 * float(compute.max()),
            "period_load": float(compute.sum()) / wall,
            "overruns": self._overruns,
            "overruns_window": window["overruns"],
            "dropped_time_s": self._dropped,
            "sim_time_s": float(self.sim.time),
            "cable_length_m": float(out["cable_length"]),
            "n_nodes": int(out["n_nodes"]),
            "tension_top_N": float(out["tension_top"]),
            "body_depth_m": float(out["body_depth"]),
            "command_source": self._source,
            "rejected_commands": self._rejected,
            "solver_status": "diverged" if self._failure else "ok",
            "evaluation": self.sim.model.evaluation,
        }
        status = messages.diagnostic_status(f"{self.get_name()}: cable simulation",
                                            self.get_fully_qualified_name(), level, message, values)
        self._diag_pub.publish(DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()),
                                               status=[status]))


def main(args=None) -> int:
    """Console script ``cable-ros``: run the node until SIGINT/SIGTERM (exit 0); 2 on bad parameters."""
    rclpy.init(args=args)
    node = None
    try:
        node = CableNode()
        rclpy.spin(node)
    except (ConfigError, cable_core.CableSimError) as err:
        print(f"cable-ros: {err}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:   # start-up or a callback cut short by SIGINT/SIGTERM fails on the closed context
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
