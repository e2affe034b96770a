"""rclpy node ``cable_sim``: cable_core.Simulation in real time (or on /clock) beside a vessel simulator.

The inputs become events on the node's ROS time line (``commands.CommandTimeline``): stamped messages
at their header stamp, unstamped ones when received. Each control tick advances the cable to the clock
in physics sub-steps; the ship's pose over a sub-step is integrated from the commands in force over that
interval of ROS time, and the cable's top end is driven to the tow point of that pose, so a node that
computes late still follows the commanded track. More than two periods behind, it catches up in
coarse steps of up to ``catchup_step`` on a second Simulation of the same scenario (state handed over with
checkpoint / rollback; the step length ramps up and down by at most a factor 2 per step); beyond
``max_lag`` the backlog is dropped. See docs/ros2.md.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, Twist, TwistStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSCompatibility, QoSProfile, ReliabilityPolicy,
                       qos_check_compatible)
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64, Header, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

import cable_core

from . import messages, status
from .commands import CommandTimeline, advance_ship
from .config import SPECS, ConfigError, validate
from .kinematics import ShipState

NODE_NAME = "cable_sim"
# Inputs are best effort and volatile with the default deadline and liveliness: every publisher's QoS is
# compatible with them. The outputs' subscribers are checked by polling the graph (_check_graph), not
# by QoS event handlers: each handler is a waitable that rclpy's executor adds to every wait (28 of them
# cost about a quarter of the node process's CPU at 50 Hz, docs/performance.md).
NO_EVENTS = {"use_default_callbacks": False}
SUB_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)
PUB_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
WARN_THROTTLE = 2.0      # s between repeats of the same warning
CLOCK_STALL = 1.0        # s (steady) without a /clock advance before diagnostics say STALE
STAMP_WINDOW = 10.0      # s: header stamps further than this from the node clock are not trusted
CATCHUP_LAG = 2.0        # catch up in coarse steps when more than this many periods (or physics steps) behind
SHIP_PIECE = 0.02        # s, longest piece of the ship's pose integration (midpoint rule)
RAMP = 2.0               # catch-up step lengths change by at most this factor from one step to the next:
                         # jumping the generalized-alpha integrator between steps 500x (or 10x four times
                         # over) apart diverged at rest; a factor 2 (or 4) held for 300 ramps up and down
CMD_VEL_TYPES = {"Twist": Twist, "TwistStamped": TwistStamped}
TYPE_NAMES = {"Twist": "geometry_msgs/msg/Twist", "TwistStamped": "geometry_msgs/msg/TwistStamped"}
INPUT_TYPES = {"ship/odom": "nav_msgs/msg/Odometry", "winch/payout_rate": "std_msgs/msg/Float64"}
START_UP_ONLY = tuple(s.name for s in SPECS) + ("use_sim_time",)
STEP_DELAY_ENV = "CABLE_SIM_STEP_DELAY"   # test hook: wall-clock seconds slept before every physics step,
                                         # so that a node falls behind the clock on any machine
UNITS = {"length": "m", "time": "s", "force": "N", "torque": "N m", "speed": "m/s", "angle": "rad",
         "depth": "m, positive down"}


def build_scenario(cfg, dt: float | None = None):
    """Load cfg.scenario with the node's overrides: physics step (``dt``, default cfg.physics_dt), tow
    point at the initial pose, at rest.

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
    dt = cfg.physics_dt if dt is None else dt
    if dt > 0:
        overrides.append(f"solver.dt={dt!r}")
    overrides += [f"top.position=[{top[0]!r}, {top[1]!r}, {top[2]!r}]",
                  "initial.ship_velocity=[0.0, 0.0, 0.0]", "top.oscillation_amplitude=[0.0, 0.0, 0.0]"]
    return cable_core.load_scenario(cfg.scenario, overrides=overrides)


def _step_delay() -> float:
    """The test hook's delay (s) from the environment; 0 if unset."""
    text = os.environ.get(STEP_DELAY_ENV, "0")
    try:
        delay = float(text)
    except ValueError:
        delay = math.nan
    if not 0.0 <= delay <= 1.0:
        raise ConfigError(STEP_DELAY_ENV, f"(environment variable, a test hook) must be seconds in [0, 1], "
                                          f"got {text!r}")
    return delay


def _seconds(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


class CableNode(Node):
    """The cable simulation node; see the module docstring and docs/ros2.md."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self.cfg = validate({s.name: self._declare(s) for s in SPECS})
        self.sc = build_scenario(self.cfg)
        self.sim = cable_core.Simulation(self.sc)
        self.dt = float(self.sc.solver.dt)
        self.period = 1.0 / self.cfg.publish_rate
        self._fine, self._coarse = self.sim, None     # self.sim is one of them (see _coarse_mode)
        self._h_prev = self.dt          # length of the last catch-up step (s)
        if self.cfg.catchup_step > self.dt * (1 + 1e-9):
            self._coarse = cable_core.Simulation(build_scenario(self.cfg, dt=self.cfg.catchup_step))
        self._initial_state = self.sim.get_state()
        self._step_delay = _step_delay()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        offset_norm = float(np.linalg.norm(self.cfg.tow_point_offset))
        self._v_cap = self.cfg.max_speed + self.cfg.max_yaw_rate * offset_norm
        self._msgs = messages.StateMessages(
            self.cfg.world_frame, self.cfg.ship_frame, self.cfg.marker_line_width,
            self.cfg.body_marker_size if self.sc.bottom.type == "body" else None)
        self.commands = CommandTimeline(self.cfg.command_timeout, self.cfg.timeout_action,
                                        self.cfg.timeout_decel, self.cfg.timeout_yaw_decel)
        self._reset_run_state()
        self._last_now = -math.inf      # node-clock time of the last tick (s)
        self._last_stamp = -math.inf    # stamp of the last published state (s), kept across resets
        self._overruns = 0
        self._dropped = 0.0
        self._catchup_steps = 0
        self._rejected = 0
        self._nonfinite = 0
        self._last_reject_warning = {}
        self._warned_once = set()
        self._received = {}             # topic -> steady time of the last accepted message
        self._clock_advance = None      # steady time of the last /clock advance (use_sim_time)
        self._clock_value = -math.inf
        self._reported_snap = None
        self._described = None
        self._diag_window = self._new_window()

        self._use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self._cmd_vel_type = "Twist" if self.cfg.cmd_vel_type == "auto" else self.cfg.cmd_vel_type
        self._cmd_vel_sub = None
        self._subscribe_cmd_vel(self._cmd_vel_type)
        self.create_subscription(Odometry, "ship/odom", self._on_odom, SUB_QOS,
                                 event_callbacks=SubscriptionEventCallbacks(**NO_EVENTS))
        self.create_subscription(Float64, "winch/payout_rate", self._on_payout, SUB_QOS,
                                 event_callbacks=SubscriptionEventCallbacks(**NO_EVENTS))
        outputs = {"poses": (PoseArray, "cable/poses"), "tension": (WrenchStamped, "cable/tension"),
                   "body_pose": (PoseStamped, "body/pose"), "body_depth": (Float64, "body/depth"),
                   "body_depth_stamped": (Vector3Stamped, "body/depth_stamped"),
                   "body_tension": (WrenchStamped, "body/tension"),
                   "ship_pose": (PoseStamped, "cable/ship_pose"), "markers": (MarkerArray, "cable/markers")}
        self._pub = {key: self._publisher(kind, topic, PUB_QOS) for key, (kind, topic) in outputs.items()}
        self._description_pub = self._publisher(String, "cable/description", LATCHED_QOS)
        self._diag_pub = self._publisher(DiagnosticArray, "/diagnostics", PUB_QOS)
        self._subscriber_counts = {}    # output topic -> subscriber count at the last graph check
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if self._use_sim_time:
            # ticks follow the /clock messages themselves (a ROS-time timer was seen to stall on a
            # stepped /clock); the node clock follows the same messages
            self._next_tick = -math.inf
            self.create_subscription(ClockMsg, "/clock", self._on_clock, SUB_QOS,
                                     event_callbacks=SubscriptionEventCallbacks(**NO_EVENTS))
        else:
            self.create_timer(self.period, self._on_tick)
        self.create_timer(1.0, self._on_diagnostics, clock=self._steady)
        self.create_timer(0.25, self._check_graph, clock=self._steady)
        if self.dt > self.period * (1 + 1e-9):
            self.get_logger().warning(f"physics step {self.dt:g} s is longer than the publish period "
                                      f"{self.period:g} s: states are published at most at {1 / self.dt:g} Hz")
        self._describe()
        self.get_logger().info(
            f"scenario {self.cfg.scenario}: {self.sim.outputs()['n_nodes']:.0f} nodes, "
            f"cable {self.sim.outputs()['cable_length']:g} m, physics step {self.dt:g} s, "
            f"publish {self.cfg.publish_rate:g} Hz, ship/cmd_vel as {self.cfg.cmd_vel_type}")

    @property
    def _coarse_mode(self) -> bool:
        """Catching up: self.sim is the coarse Simulation."""
        return self.sim is self._coarse

    # ---------------------------------------------------------------- set-up helpers
    def _declare(self, spec):
        descriptor = ParameterDescriptor(description=spec.doc, read_only=True, dynamic_typing=True)
        return self.declare_parameter(spec.name, None, descriptor).value

    def _on_set_parameters(self, params):
        """Refuse run-time changes of start-up parameters (all of ours, and use_sim_time)."""
        for p in params:
            if p.name in START_UP_ONLY and self.has_parameter(p.name) and p.value != self.get_parameter(p.name).value:
                reason = (f"'{p.name}' is read at start-up only; restart the node to change it "
                          f"(-p {p.name}:=...)")
                self.get_logger().warning(f"refused run-time change of {p.name} to {p.value!r}: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _warn_once(self, key, text: str):
        if key not in self._warned_once:
            self._warned_once.add(key)
            self.get_logger().warning(text)

    def _publisher(self, kind, topic: str, qos: QoSProfile):
        """A publisher without QoS event handlers (its subscribers are checked by _check_outputs)."""
        return self.create_publisher(kind, topic, qos, event_callbacks=PublisherEventCallbacks(**NO_EVENTS))

    def _subscribe_cmd_vel(self, type_name: str):
        if self._cmd_vel_sub is not None:
            self.destroy_subscription(self._cmd_vel_sub)
        self._cmd_vel_type = type_name
        self._cmd_vel_sub = self.create_subscription(
            CMD_VEL_TYPES[type_name], "ship/cmd_vel", self._on_cmd_vel, SUB_QOS,
            event_callbacks=SubscriptionEventCallbacks(**NO_EVENTS))

    def _check_graph(self):
        """Every 0.25 s (steady): the input publishers' types and the output subscribers' QoS and types."""
        self._check_input_publishers()
        self._check_outputs()

    def _check_outputs(self):
        """Warn once per output topic on which a subscriber has an incompatible QoS or another type (it
        receives nothing); an output's endpoints are read only when its subscriber count changed."""
        for pub in (*self._pub.values(), self._description_pub, self._diag_pub):
            topic = pub.topic_name
            count = self.count_subscribers(topic)
            if count == self._subscriber_counts.get(topic):
                continue
            own = next((info for info in self.get_publishers_info_by_topic(topic)
                        if (info.node_name, info.node_namespace) == (self.get_name(), self.get_namespace())), None)
            if own is None:     # not in the graph yet: next time
                continue
            self._subscriber_counts[topic] = count
            for info in self.get_subscriptions_info_by_topic(topic):
                compatibility, reason = qos_check_compatible(own.qos_profile, info.qos_profile)
                if compatibility == QoSCompatibility.ERROR:
                    self._warn_once(("qos", topic), f"a subscriber of {topic} ({info.node_namespace.rstrip('/')}/"
                                                    f"{info.node_name}) asks for an incompatible QoS "
                                                    f"({reason.rstrip(';')}): it receives nothing")
                if info.topic_type != own.topic_type:
                    self._warn_once(("type", topic, info.topic_type),
                                    f"a subscriber of {topic} has type {info.topic_type}, but the node publishes "
                                    f"{own.topic_type} there: it receives nothing")

    def _check_input_publishers(self):
        """Follow the publishers' type on ship/cmd_vel ('auto'); warn once per publisher type that
        cannot be received on an input topic."""
        expected = dict(INPUT_TYPES)
        expected["ship/cmd_vel"] = TYPE_NAMES[self._cmd_vel_type]
        for topic, wanted in expected.items():
            types = {info.topic_type for info in self.get_publishers_info_by_topic(self.resolve_topic_name(topic))}
            if topic == "ship/cmd_vel" and self.cfg.cmd_vel_type == "auto" and wanted not in types:
                other = next((name for name, full in TYPE_NAMES.items() if full in types), None)
                if other is not None:
                    self.get_logger().info(f"ship/cmd_vel publishers are {other}: subscribing as {other}")
                    self._subscribe_cmd_vel(other)
                    wanted = TYPE_NAMES[other]
            for kind in sorted(types - {wanted}):
                self._warn_once(("type", topic, kind),
                                f"a publisher on {self.resolve_topic_name(topic)} has type {kind}, but the node "
                                f"takes {wanted} there: its messages are not received")

    def _reset_run_state(self):
        """Ship at its initial pose at rest, no commands, clock anchor cleared, solver status OK."""
        x, y, yaw = self.cfg.initial_ship_pose
        self.ship = ShipState(x, y, yaw, self.cfg.tow_point_offset, self.cfg.odom_correction_time)
        self.commands.clear()
        self._failure = None
        self._reel_in_blocked = False
        self._t0_ros = None
        self._t0_sim = None
        self._ship_t = None     # ROS time the ship state (self.ship) is at
        self._lag = 0.0

    def _new_window(self):
        """Statistics of one diagnostics window: steady start time, simulated and node-clock time
        advanced (s), per-tick computation times (s), overruns, dropped time (s), largest lag (s),
        rejected inputs (topic -> reason)."""
        return {"wall": self._steady_now(), "sim": 0.0, "ros": 0.0, "compute": [], "overruns": 0,
                "dropped": 0.0, "lag_max": 0.0, "rejected": {}, "catchup": 0}

    def _steady_now(self) -> float:
        return self._steady.now().nanoseconds * 1e-9

    def _now(self) -> float:
        """Node-clock time (s); under use_sim_time the latest /clock seen by the ticks (rclpy's own
        clock subscription may be a message ahead or behind)."""
        if self._use_sim_time and self._clock_value > -math.inf:
            return self._clock_value
        return self.get_clock().now().nanoseconds * 1e-9

    def _reject(self, what: str, why: str, nonfinite: bool = False):
        """Count a rejected input; warn at most every WARN_THROTTLE seconds per topic."""
        self._rejected += 1
        self._nonfinite += nonfinite
        self._diag_window["rejected"][what] = why
        now = self._steady_now()
        if now - self._last_reject_warning.get(what, -math.inf) >= WARN_THROTTLE:
            self._last_reject_warning[what] = now
            self.get_logger().warning(f"rejected {what}: {why}")

    def _event_time(self, topic: str, header) -> float:
        """ROS time of a message: its header stamp if set and near the node clock, else now."""
        now = self._now()
        if header is None or (header.stamp.sec == 0 and header.stamp.nanosec == 0):
            return now
        t = _seconds(header.stamp)
        if abs(t - now) > STAMP_WINDOW:
            self._warn_once(("stamp", topic), f"{topic} stamps are {t - now:+.3g} s from the node clock "
                                              f"(another clock? use_sim_time?): using the arrival time")
            return now
        return t

    # ---------------------------------------------------------------- inputs
    def _on_cmd_vel(self, msg):
        header, twist = (msg.header, msg.twist) if isinstance(msg, TwistStamped) else (None, msg)
        lin, ang = twist.linear, twist.angular
        if not all(math.isfinite(v) for v in (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)):
            return self._reject("ship/cmd_vel", "non-finite value", nonfinite=True)
        if math.hypot(lin.x, lin.y) > self.cfg.max_speed:
            return self._reject("ship/cmd_vel", f"speed above max_speed = {self.cfg.max_speed:g} m/s")
        if abs(ang.z) > self.cfg.max_yaw_rate:
            return self._reject("ship/cmd_vel", f"yaw rate above max_yaw_rate = {self.cfg.max_yaw_rate:g} rad/s")
        self.commands.add(self._event_time("ship/cmd_vel", header), "cmd_vel",
                          np.array([lin.x, lin.y, 0.0]), np.array([0.0, 0.0, ang.z]))
        self._received["ship/cmd_vel"] = self._steady_now()

    def _on_payout(self, msg: Float64):
        if not math.isfinite(msg.data):
            return self._reject("winch/payout_rate", "non-finite value", nonfinite=True)
        if abs(msg.data) > self.cfg.max_payout_rate:
            return self._reject("winch/payout_rate",
                                f"|rate| above max_payout_rate = {self.cfg.max_payout_rate:g} m/s")
        self.commands.add(self._now(), "payout", float(msg.data))
        self._received["winch/payout_rate"] = self._steady_now()
        if msg.data >= 0.0:
            self._reel_in_blocked = False

    def _on_odom(self, msg: Odometry):
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        pos = np.array([p.x, p.y, p.z])
        quat = np.array([o.w, o.x, o.y, o.z])
        v, w = np.array([lin.x, lin.y, lin.z]), np.array([ang.x, ang.y, ang.z])
        if not all(np.isfinite(a).all() for a in (pos, quat, v, w)):
            return self._reject("ship/odom", "non-finite value", nonfinite=True)
        if not 0.5 < np.linalg.norm(quat) < 1.5:
            return self._reject("ship/odom", "orientation is not a unit quaternion")
        if np.linalg.norm(v) > self.cfg.max_speed or np.linalg.norm(w) > self.cfg.max_yaw_rate:
            return self._reject("ship/odom", "speed above max_speed or turn rate above max_yaw_rate")
        if msg.header.frame_id and msg.header.frame_id != self.cfg.world_frame:
            self.get_logger().warning(f"ship/odom frame '{msg.header.frame_id}' is not world_frame "
                                      f"'{self.cfg.world_frame}': used as if it were",
                                      throttle_duration_sec=10.0)
        self.commands.add(self._event_time("ship/odom", msg.header), "odom", pos, quat / np.linalg.norm(quat), v, w)
        self._received["ship/odom"] = self._steady_now()

    def _on_odom_applied(self, error: float):
        if error > 1.0:
            self.get_logger().warning(
                f"ship/odom pose is {error:.3g} m from the node's ship pose (is initial_ship_pose the "
                f"vessel's start?): converging with time constant {self.cfg.odom_correction_time:g} s",
                throttle_duration_sec=WARN_THROTTLE)

    # ---------------------------------------------------------------- real-time loop
    def _on_clock(self, msg: ClockMsg):
        """Under use_sim_time: tick once the clock has advanced a period (or jumped backwards)."""
        now = _seconds(msg.clock)
        if now != self._clock_value:
            self._clock_advance = self._steady_now()
        self._clock_value = now
        if now >= self._next_tick - 1e-9 or now < self._last_now:
            self._next_tick = now + self.period
            self._on_tick(now)

    def _sim_ros(self) -> float:
        """ROS time of the simulation's current state."""
        return self._t0_ros + (self.sim.time - self._t0_sim)

    def _on_tick(self, now: float | None = None):
        """Control tick at node-clock time ``now`` (s; default: read the clock)."""
        if now is None:
            now = self._now()
        if self._failure is not None or now <= 0.0:   # diverged (wait for reset) / no /clock yet
            return
        if now < self._last_now:   # e.g. a restarted /clock: a new time line, stamps start over
            self.get_logger().warning("node clock jumped backwards: re-anchoring simulated time")
            self._t0_ros, self._last_now, self._last_stamp = None, -math.inf, -math.inf
            self.commands.rebase(now)
            self._ship_t = None
        if self._t0_ros is None:   # (re)start: tie the simulated time to the clock, publish the state
            self._t0_ros, self._t0_sim, self._ship_t = now, self.sim.time, now
            self._publish()
        window = self._diag_window
        if self._last_now > -math.inf:
            window["ros"] += max(now - self._last_now, 0.0)
        self._last_now = now
        start = time.perf_counter()
        sim_before = self.sim.time
        if self._coarse_mode or (self._coarse is not None
                                 and now - self._sim_ros() > CATCHUP_LAG * max(self.period, self.dt)):
            self._catch_up(now, start)
        while (not self._coarse_mode and now - self._sim_ros() >= self.dt * (1 - 1e-6)
               and time.perf_counter() - start <= self.period):
            if not self._advance(self.sim, self.dt):
                break
        lag = now - self._sim_ros()
        if lag > self.cfg.max_lag:
            self._drop(now, lag)
            lag = 0.0
        self._lag = lag
        window["lag_max"] = max(window["lag_max"], lag)
        if self.sim.time > sim_before:
            self._publish()
        elapsed = time.perf_counter() - start
        window["compute"].append(elapsed)
        window["sim"] += self.sim.time - sim_before
        if elapsed > self.period:
            self._overruns += 1
            window["overruns"] += 1

    def _catch_up(self, now: float, start: float):
        """Coarse steps on the second Simulation (it becomes self.sim) within this tick's time: lengths
        ramp up by RAMP per step to catchup_step, never beyond half the remaining lag, so they ramp down
        again as the clock comes near; back on the fine Simulation once within a period of the clock
        with a step of at most RAMP physics steps. The state goes over by checkpoint / rollback."""
        if not self._coarse_mode:
            self.get_logger().warning(f"simulation {now - self._sim_ros():.3g} s behind the clock: catching up "
                                      f"in steps of up to {self.cfg.catchup_step:g} s",
                                      throttle_duration_sec=WARN_THROTTLE)
            self._coarse.rollback(self.sim.checkpoint())
            self.sim, self._h_prev = self._coarse, self.dt
        steps = 0
        while self._coarse_mode and time.perf_counter() - start <= self.period:
            lag = now - self._sim_ros()
            if lag <= self.period and self._h_prev <= RAMP * self.dt * (1 + 1e-9):
                self._leave_coarse()
                break
            n = min(math.floor(RAMP * self._h_prev / self.dt + 1e-6), math.floor(self.cfg.catchup_step / self.dt + 1e-6),
                    math.floor(0.5 * lag / self.dt + 1e-6))
            if n < 1:
                if lag < self.dt * (1 - 1e-6):
                    break                                   # wait for the clock
                n = 1
            if not self._advance(self.sim, n * self.dt):
                break
            self._h_prev = n * self.dt
            steps += 1
        self._catchup_steps += steps
        self._diag_window["catchup"] += steps

    def _leave_coarse(self):
        """Back to the fine Simulation with the coarse one's state."""
        if self._coarse_mode:
            self._fine.rollback(self._coarse.checkpoint())
            self.sim = self._fine

    def _drop(self, now: float, lag: float):
        """Drop the backlog: the ship still moves as commanded over it, the cable's top end follows at
        up to the speed cap; the simulated time is re-tied to the clock."""
        self._move_ship(now)
        self._dropped += lag
        self._diag_window["dropped"] += lag
        self.get_logger().warning(f"simulation {lag:.3g} s behind the clock (max_lag {self.cfg.max_lag:g} s): "
                                  f"backlog dropped", throttle_duration_sec=WARN_THROTTLE)
        self._t0_ros, self._t0_sim = now, self.sim.time

    def _move_ship(self, t: float) -> float:
        """Advance the ship state to ROS time t (if it is not there yet); returns the mean payout rate
        commanded since it was last moved (the current one if it was already there: a retried step)."""
        if t <= self._ship_t + 1e-12:
            return self.commands.payout
        payout = advance_ship(self.ship, self.commands, self._ship_t, t, max(self.dt, SHIP_PIECE), self._on_odom_applied)
        self._ship_t = t
        return payout

    def _advance(self, sim, h: float) -> bool:
        """Move the ship over the next h s of ROS time and step ``sim`` by h with the tow point's
        velocity (a step that would reel in below winch.min_length is taken without reel-in);
        False (cable state kept) on solver divergence."""
        payout = self._move_ship(self._t0_ros + (sim.time - self._t0_sim) + h)
        velocity = (self.ship.tow_point() - sim.node_positions()[0]) / h
        speed = float(np.linalg.norm(velocity))
        if speed > self._v_cap:
            velocity *= self._v_cap / speed
        if self._reel_in_blocked:
            payout = max(payout, 0.0)
        if self._step_delay:
            time.sleep(self._step_delay)
        try:
            sim.set_inputs(ship_velocity=tuple(float(v) for v in velocity), payout_rate=payout)
            try:
                sim.step(h)
            except cable_core.ReelInLimitError as err:   # the same step again without reel-in
                self._reel_in_blocked = True
                self.get_logger().warning(f"{err}: reel-in stopped", throttle_duration_sec=WARN_THROTTLE)
                sim.set_inputs(payout_rate=max(payout, 0.0))
                sim.step(h)
        except cable_core.SolverDivergence as err:
            if self._coarse_mode:   # catching up failed: drop the backlog instead from now on
                self.get_logger().warning(f"catch-up step of {h:g} s failed ({err.cause}): catch-up disabled, "
                                          f"the backlog will be dropped beyond max_lag")
                self._leave_coarse()
                self._coarse = None
                return False
            self._failure = f"{err.cause} (t = {err.time:g} s, element {err.element})"
            self.get_logger().error(f"{err}; simulation frozen at t = {self.sim.time:g} s, "
                                    f"call ~/reset to restart")
            return False
        return True

    def _publish(self):
        """Publish the current state once, stamped with its time on the node clock."""
        stamp = self._sim_ros()
        if stamp <= self._last_stamp:
            return
        self._last_stamp = stamp
        self._send(stamp, self.sim.node_positions(), self.sim.node_tangents(), self.sim.outputs())

    def _send(self, stamp: float, positions: np.ndarray, tangents: np.ndarray, out: dict):
        """Fill and publish every state message from the simulation's arrays and outputs."""
        force = (out["force_top_x"], out["force_top_y"], out["force_top_z"])
        self._msgs.update(stamp, positions, tangents, force, self.ship.p, self.ship.q, self.cfg.tow_point_offset,
                          out["tension_bottom"])
        for name, msg in self._msgs.all().items():
            publisher = self._pub[name]
            if publisher.get_subscription_count():   # converting and serializing a message costs up to
                publisher.publish(msg)               # 0.12 ms; with no matched reader nobody would get it
        if self._described is None or int(out["n_nodes"]) != self._described[1]:
            self._describe(out)

    def _describe(self, out: dict | None = None):
        """Publish the latched cable/description (JSON in a std_msgs/String)."""
        out = self.sim.outputs() if out is None else out
        self._described = (float(out["cable_length"]), int(out["n_nodes"]))
        text = json.dumps({
            "scenario": self.sc.name, "scenario_file": self.cfg.scenario,
            "cable_length_m": self._described[0], "n_nodes": self._described[1],
            "diameter_m": float(self.sc.cable.diameter),
            "bottom": self.sc.bottom.type, "world_frame": self.cfg.world_frame, "ship_frame": self.cfg.ship_frame,
            "tow_point_offset_m": list(self.cfg.tow_point_offset), "physics_dt_s": self.dt,
            "publish_rate_hz": self.cfg.publish_rate, "cmd_vel_type": self._cmd_vel_type,
            "poses_order": "tow point first, body last", "frames": "world ENU z up, surface z = 0; "
                                                                   "ship x forward, y port, z up",
            "units": UNITS})
        self._description_pub.publish(String(data=text))

    # ---------------------------------------------------------------- services and diagnostics
    def _on_reset(self, request, response):
        self._leave_coarse()
        self.sim.set_state(self._initial_state)
        self._reset_run_state()
        self.get_logger().info(f"reset to the initial state (t = {self.sim.time:g} s)")
        self._describe()
        response.success = True
        response.message = f"reset to t = {self.sim.time:g} s"
        return response

    def _input_status(self, steady_now: float, window: dict) -> dict:
        """{topic: 'none' | 'ok' | 'stale' | 'rejected: why' | 'ignored (odom fresh)'}."""
        result = {}
        for topic in ("ship/cmd_vel", "ship/odom", "winch/payout_rate"):
            last = self._received.get(topic)
            if topic in window["rejected"]:
                result[topic] = f"rejected: {window['rejected'][topic]}"
            elif last is None:
                result[topic] = "none"
            elif steady_now - last > self.cfg.command_timeout:
                result[topic] = "stale"
            elif topic == "ship/cmd_vel" and self.commands.source == "odom":
                result[topic] = "ignored (odom fresh)"
            else:
                result[topic] = "ok"
        return result

    def _snap(self):
        """(tension N, time s) of the latest snap load, if new since the last report."""
        snaps = [e for e in self.sim.slack_events if e.get("snap_tension") is not None]
        if not snaps:
            return None, None
        latest = (float(snaps[-1]["snap_tension"]), float(snaps[-1]["time_of_snap"]))
        new = latest if latest != self._reported_snap else None
        self._reported_snap = latest
        return latest, new

    def _on_diagnostics(self):
        window, self._diag_window = self._diag_window, self._new_window()
        steady_now = self._diag_window["wall"]
        wall = max(steady_now - window["wall"], 1e-9)
        compute = np.array(window["compute"]) if window["compute"] else np.zeros(1)
        keep_up = window["sim"] / window["ros"] if window["ros"] > 0 else 1.0
        out = self.sim.outputs()
        ages = [steady_now - self._received[t] for t in ("ship/cmd_vel", "ship/odom") if t in self._received]
        cmd_age = min(ages) if ages else None
        stalled = None
        if self._use_sim_time and self._clock_advance is not None and steady_now - self._clock_advance > CLOCK_STALL:
            stalled = steady_now - self._clock_advance
        latest_snap, new_snap = self._snap()
        facts = status.Facts(
            failure=self._failure,
            waiting_for_clock=self._t0_ros is None and self.get_clock().now().nanoseconds == 0,
            clock_stalled_s=stalled,
            behind=(window["overruns"] > 0.1 * len(window["compute"]) or keep_up < 0.9
                    or window["lag_max"] > max(2 * self.period, 2 * self.dt)),
            lag_s=max(window["lag_max"], self._lag), catching_up=self._coarse_mode or window["catchup"] > 0,
            dropped_s=window["dropped"], command_timeout=self.commands.source == "timeout", cmd_age_s=cmd_age,
            rejected=window["rejected"], reel_in_blocked=self._reel_in_blocked,
            slack_length=float(out.get("slack_length", 0.0)), slack_fraction=float(out.get("slack_fraction", 0.0)),
            snap=new_snap)
        level, message = status.verdict(facts)
        inputs = self._input_status(steady_now, window)
        values = {
            "real_time_factor": window["sim"] / wall,
            "clock_tracking": keep_up,
            "lag_s": float(self._lag),
            "lag_max_s": float(window["lag_max"]),
            "catchup_steps": self._catchup_steps,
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
            "tension_bottom_N": float(out["tension_bottom"]),
            "body_depth_m": float(out["body_depth"]),
            "payout_rate_mps": float(out["payout_rate"]),
            "payout_rate_actual_mps": float(out["payout_rate_actual"]),
            "slack_length_m": float(out.get("slack_length", 0.0)),
            "slack_fraction": float(out.get("slack_fraction", 0.0)),
            "tension_min_s_m": float(out.get("tension_min_s", math.nan)),
            # seabed (scenarios with a [seabed] only; NaN / 0 otherwise)
            "body_altitude_m": float(out.get("body_altitude", math.nan)),
            "grounded_length_m": float(out.get("grounded_length", 0.0)),
            "touchdown_x_m": float(out.get("touchdown_x", math.nan)),
            "touchdown_y_m": float(out.get("touchdown_y", math.nan)),
            "slack_events": len(self.sim.slack_events),
            "last_snap_tension_N": math.nan if latest_snap is None else latest_snap[0],
            "last_snap_time_s": math.nan if latest_snap is None else latest_snap[1],
            "command_source": self.commands.source,
            "cmd_age_s": math.inf if cmd_age is None else float(cmd_age),
            "cmd_vel_type": self._cmd_vel_type,
            "input_cmd_vel": inputs["ship/cmd_vel"],
            "input_odom": inputs["ship/odom"],
            "input_payout": inputs["winch/payout_rate"],
            "clock": ("wall" if not self._use_sim_time else "stalled" if stalled is not None
                      else "waiting" if self._clock_advance is None else "ok"),
            "rejected_commands": self._rejected,
            "nonfinite_inputs": self._nonfinite,
            "solver_status": "diverged" if self._failure else "ok",
            "evaluation": self.sim.model.evaluation,
        }
        diag = messages.diagnostic_status(f"{self.get_name()}: cable simulation",
                                          self.get_fully_qualified_name(), bytes([level]), message, values)
        self._diag_pub.publish(DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()),
                                               status=[diag]))
        if self._described is not None and abs(float(out["cable_length"]) - self._described[0]) > 1e-3:
            self._describe(out)
