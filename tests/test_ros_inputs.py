"""The cable_sim node beside a vessel simulator: stamped commands, time-out deceleration, run-time
parameters, status in /diagnostics, the latched description, body outputs, start-up signals.

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a test-specific ROS_DOMAIN_ID and
ROS_LOG_DIR in a temporary folder (ros2_node.harness). Physics runs on /clock in lock-step, so nothing
here depends on the machine's speed; waits are on messages, with generous time-outs.

The node's inputs are best effort (the newest command counts), and DDS may drop a sample when a loaded
machine starves the reader: a lost command in mid-stream changes nothing (Lockstep re-sends it the next
step), but a lost first or last command of a stream shifts the motion by exactly one step. Those tests
accept exactly the two outcomes (received, or lost and its neighbour one step away applies), each to
1e-6 m (the ship's motion is integrated exactly for piecewise-constant commands and a constant
deceleration on the physics grid), not a band around them.
"""

import json
import math
import os
import signal
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseArray, Twist  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from ros2_node.harness import (Lockstep, NodeProcess, diagnostic_values, isolated, participant,  # noqa: E402
                               running, stamp_seconds, tow_and_body, wait_diagnostics)

DOMAIN = 100 + os.getpid() % 40
# the paper's release case, 30 m in 5 m elements; no winch drive, so a payout command is the rate at once
COARSE = ["cable.length=30", "cable.elements=6", "winch.max_acceleration=0"]
LENGTH, BODY_WET_WEIGHT = 30.0, 1200.0
TOW_X = 5.0                  # initial_ship_pose [10, 0, 0] with tow_point_offset [-5, 0, 0]
TIMEOUT, DECEL = 1.0, 0.5    # s, m/s^2


@pytest.fixture(scope="module", autouse=True)
def local_dds(tmp_path_factory):
    """This process's ROS clients stay on this machine too; the variables are restored afterwards."""
    with isolated(DOMAIN, tmp_path_factory.mktemp("ros_log")):
        yield


@pytest.fixture(scope="module")
def vessel(tmp_path_factory):
    """A use_sim_time node with cmd_vel_type 'auto' and a client sending TwistStamped in lock-step."""
    params = {"scenario_overrides": COARSE, "use_sim_time": True, "publish_rate": 20.0, "physics_dt": 0.05,
              "command_timeout": TIMEOUT, "timeout_decel": DECEL, "world_frame": "sea", "ship_frame": "vessel",
              "initial_ship_pose": [10.0, 0.0, 0.0], "tow_point_offset": [-5.0, 0.0, 0.0]}
    with running(tmp_path_factory.mktemp("vessel"), DOMAIN, "/v", params, sim_time=True,
                 stamped=True) as (proc, client):
        lock = Lockstep(client)
        lock.start()
        yield proc, client, lock


def ship_x_at(client, stamp):
    """x (m) of the cable/ship_pose stamped ``stamp`` (waits for it)."""
    def found():
        return [m.pose.position.x for _, m in client.received["cable/ship_pose"]
                if abs(stamp_seconds(m.header) - stamp) < 1e-6]
    client.spin_until(found, 10.0, f"cable/ship_pose at {stamp}")
    return found()[0]


def test_twist_stamped_drives_the_ship(vessel):
    proc, client, lock = vessel
    lock.run(0.5)
    x0 = tow_and_body(client.latest("cable/poses"))[0][0]
    assert x0 == pytest.approx(TOW_X, abs=1e-9)
    lock.run(10.0, surge=2.0)            # stamped from two steps on (Lockstep): 9.9 s at 2 m/s
    tow, body = tow_and_body(client.latest("cable/poses"))
    moved = tow[0] - x0                  # or 9.85 s if the first command was lost (module docstring)
    assert min(abs(moved - 2.0 * (10.0 - k * lock.dt)) for k in (2, 3)) < 1e-6, moved
    assert body[0] < tow[0]                                    # trails astern
    values = wait_diagnostics(client, lambda v: True, timeout=10.0)
    assert values["cmd_vel_type"] == "TwistStamped" and values["command_source"] == "cmd_vel"
    assert values["input_cmd_vel"] == "ok"
    assert "subscribing as TwistStamped" in proc.output()


def test_timeout_decelerates_instead_of_stopping(vessel):
    proc, client, lock = vessel
    lock.run(2.0, surge=2.0)
    t_last = round(lock.t + lock.dt, 9)                        # stamp of the last command
    x_last = ship_x_at(client, lock.t) + 2.0 * lock.dt
    lock.run(8.0, surge=None)                                  # no more commands

    def travelled(after):       # 2 m/s for the 1 s time-out, then 0.5 m/s^2 to rest: 4 m more in 4 s
        coast = min(max(after - TIMEOUT, 0.0), 2.0 / DECEL)
        return 2.0 * min(after, TIMEOUT) + 2.0 * coast - 0.5 * DECEL * coast ** 2
    moved = {after: ship_x_at(client, round(t_last + after, 9)) - x_last for after in (0.5, 1.5, 2.0, 5.0, 7.0)}
    # the last command received, or lost (module docstring): then the time-out runs from one step earlier
    errors = [max(abs(x - (travelled(after + k * lock.dt) - 2.0 * k * lock.dt)) for after, x in moved.items())
              for k in (0, 1)]
    assert min(errors) < 1e-6, moved                           # an instant stop would be 4 m short
    tow = tow_and_body(client.latest("cable/poses"))[0]
    assert tow[0] == pytest.approx(ship_x_at(client, lock.t) - 5.0, abs=1e-6)   # the cable follows the ship
    values = wait_diagnostics(client, lambda v: v["command_source"] == "timeout", timeout=10.0,
                              what="command_source timeout")
    assert values["level"] == 1 and "ship commands stale" in values["message"]
    assert float(values["cmd_age_s"]) > 0


def test_paused_clock_is_stale_and_resumes(vessel):
    proc, client, lock = vessel
    lock.run(0.5, surge=0.0)
    values = wait_diagnostics(client, lambda v: v["level"] == 3, timeout=10.0, what="diagnostics STALE")
    assert "/clock stalled" in values["message"] and values["clock"] == "stalled"
    seen = len(client.received["/diagnostics"])

    def resumed():                                             # a report while the clock runs again
        return [v for v in map(diagnostic_values, (m for _, m in client.received["/diagnostics"][seen:]))
                if v["level"] != 3 and v["clock"] == "ok"]
    deadline = time.monotonic() + 20.0     # diagnostics come at 1 Hz of wall time: wait for them, do not count
    while not resumed() and time.monotonic() < deadline:
        lock.run(0.5, surge=0.0)
    assert resumed(), "no diagnostics without STALE after the clock resumed"
    assert resumed()[0]["command_source"] == "cmd_vel"


def test_start_up_parameters_are_refused_at_run_time(vessel):
    proc, client, lock = vessel
    service = client.node.create_client(SetParameters, "cable_sim/set_parameters")
    client.spin_until(service.service_is_ready, 10.0, "the set_parameters service")
    request = SetParameters.Request(parameters=[Parameter("use_sim_time", value=False).to_parameter_msg()])
    future = service.call_async(request)
    client.spin_until(future.done, 10.0, "the set_parameters response")
    result = future.result().results[0]
    assert not result.successful and "start-up only" in result.reason and "use_sim_time" in result.reason
    request = SetParameters.Request(parameters=[Parameter("publish_rate", value=5.0).to_parameter_msg()])
    future = service.call_async(request)
    client.spin_until(future.done, 10.0, "the set_parameters response")
    result = future.result().results[0]
    assert not result.successful and "publish_rate" in result.reason
    lock.run(0.5)                                              # still on /clock
    assert lock.latest_stamp() == pytest.approx(lock.t, abs=1e-9)


def test_non_finite_input_is_reported(vessel):
    proc, client, lock = vessel
    client.send_twist(math.nan, stamp=lock.t)
    client.send_payout(math.inf)
    values = wait_diagnostics(client, lambda v: int(v["nonfinite_inputs"]) >= 2, timeout=10.0,
                              what="non-finite inputs counted")
    assert values["level"] == 1 and "non-finite" in values["message"]
    assert values["input_cmd_vel"] == "rejected: non-finite value"
    assert values["input_payout"] == "rejected: non-finite value"
    assert values["solver_status"] == "ok"


def test_description_is_latched(vessel):
    proc, client, lock = vessel
    late = []                                   # a subscriber that joins after the node has published
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    sub = client.node.create_subscription(String, "cable/description", lambda m: late.append(m.data), qos)
    client.spin_until(lambda: late, 10.0, "the latched cable/description")
    d = json.loads(late[-1])
    assert d["scenario"] == "paper_release_1p543" and d["cable_length_m"] == pytest.approx(LENGTH)
    assert d["n_nodes"] == 7 and d["bottom"] == "body"
    assert (d["world_frame"], d["ship_frame"]) == ("sea", "vessel")
    assert d["tow_point_offset_m"] == [-5.0, 0.0, 0.0]
    assert d["units"]["length"] == "m" and d["units"]["force"] == "N" and "down" in d["units"]["depth"]
    client.node.destroy_subscription(sub)


def test_body_tension_and_stamped_depth(vessel):
    proc, client, lock = vessel
    lock.reset()
    poses = client.latest("cable/poses")
    client.spin_until(lambda: all(stamp_seconds(client.latest(t).header) == stamp_seconds(poses.header)
                                  for t in ("body/tension", "body/depth_stamped")), 10.0, "the same state's messages")
    body_tension, depth = client.latest("body/tension"), client.latest("body/depth_stamped")
    assert depth.header.frame_id == body_tension.header.frame_id == "sea"
    assert depth.vector.z == pytest.approx(-tow_and_body(poses)[1][2], abs=1e-9)
    assert depth.vector.z == pytest.approx(client.latest("body/depth").data, abs=1e-9)
    f = body_tension.wrench.force                               # at rest the cable holds the body up
    assert (f.x, f.y) == pytest.approx((0.0, 0.0), abs=1.0)
    assert f.z == pytest.approx(BODY_WET_WEIGHT, rel=5e-3)


def test_incompatible_publisher_type_is_warned_once(vessel):
    proc, client, lock = vessel
    with participant(DOMAIN, "wrong_type", "/v") as other:
        pub = other.create_publisher(Twist, "ship/cmd_vel", 10)
        client.spin_until(lambda: "has type geometry_msgs/msg/Twist" in proc.output(), 10.0, "the type warning")
        for _ in range(20):
            pub.publish(Twist())
            client.spin_for(0.05)
        assert proc.output().count("has type geometry_msgs/msg/Twist") == 1
        lock.run(0.5, surge=1.0)                 # the TwistStamped publisher still drives it
        values = wait_diagnostics(client, lambda v: True, timeout=10.0)
        assert values["cmd_vel_type"] == "TwistStamped" and values["command_source"] == "cmd_vel"


def test_slack_is_reported(vessel):
    import cable_core
    from ros2_node.config import DEFAULT_SCENARIO
    sc = cable_core.load_scenario(DEFAULT_SCENARIO, overrides=COARSE)
    if "slack_length" not in cable_core.Simulation(sc).outputs():
        pytest.skip("the core has no slack_length output yet")
    proc, client, lock = vessel
    lock.reset()
    lock.run(3.0, payout=5.0)                    # paid out faster than the body sinks: slack at the top
    values = wait_diagnostics(client, lambda v: float(v["slack_length_m"]) > 0 or int(v["slack_events"]) > 0,
                              timeout=10.0, what="slack in diagnostics")
    assert values["level"] >= 1 and ("slack" in values["message"] or "snap" in values["message"])


def test_signal_during_start_up_exits_cleanly(tmp_path):
    for sig in (signal.SIGINT, signal.SIGTERM):
        proc = NodeProcess(tmp_path / sig.name, DOMAIN, {"scenario_overrides": COARSE}, ns="/early")
        deadline = time.monotonic() + 60.0
        while "starting" not in proc.output():   # printed once the handlers are in place
            assert proc.proc.poll() is None and time.monotonic() < deadline, proc.output()
            time.sleep(0.01)
        assert proc.stop(sig, timeout=30.0) == 0, proc.output()
        out = proc.output()
        assert "Traceback" not in out and out.count(f"stopped by {sig.name}") == 1, out


def test_ship_pose_is_on_the_stamped_track(vessel):
    proc, client, lock = vessel
    lock.reset()
    first = len(client.received["cable/ship_pose"])
    lock.run(3.0, surge=1.5)
    xs = np.array([m.pose.position.x for _, m in client.received["cable/ship_pose"][first:]])
    stamps = np.array([stamp_seconds(m.header) for _, m in client.received["cable/ship_pose"][first:]])
    speeds = np.diff(xs) / np.diff(stamps)
    moving = int(np.argmax(speeds > 0.75))         # the first command is stamped two steps on (a step more
    assert 2 <= moving <= 3                        # if best effort lost it on a loaded machine)
    np.testing.assert_allclose(speeds[:moving], 0.0, atol=1e-9)
    np.testing.assert_allclose(speeds[moving:], 1.5, atol=1e-6)


def test_incompatible_output_subscribers_are_warned_once(vessel):
    # polled from the graph (no QoS event handlers): a transient-local subscriber of a volatile output
    # and a subscriber of another type each get one warning naming the topic
    proc, client, lock = vessel
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    latched = client.node.create_subscription(PoseArray, "cable/poses", lambda m: None, qos)
    try:
        with participant(DOMAIN, "wrong_type", "/v") as other:
            other.create_subscription(Twist, "cable/tension", lambda m: None, 10)
            qos_warning = "a subscriber of /v/cable/poses (/v/cable_test_client) asks for an incompatible QoS"
            type_warning = "a subscriber of /v/cable/tension has type geometry_msgs/msg/Twist"
            client.spin_until(lambda: qos_warning in proc.output() and type_warning in proc.output(), 10.0,
                              "the output warnings")
            assert "Volatile publisher and transient local subscription" in proc.output()
            lock.run(1.0)                        # more states ...
            client.spin_for(0.6)                 # ... and at least two more graph checks (0.25 s steady timer): no repeats
            assert proc.output().count(qos_warning) == 1 and proc.output().count(type_warning) == 1
    finally:
        client.node.destroy_subscription(latched)
