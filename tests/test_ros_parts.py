"""ROS node pieces that need no DDS: parameter validation, ship/tow-point kinematics, message contents."""

import math

import numpy as np
import pytest

from ros2_node.config import DEFAULT_SCENARIO, ConfigError, validate
from ros2_node.kinematics import (ShipState, quat_from_yaw, quat_to_matrix, quats_along, ship_wrench,
                                  yaw_of)


def test_defaults_and_integer_numbers_accepted():
    cfg = validate({"publish_rate": 50, "tow_point_offset": [-10, 0, 2]})
    assert cfg.publish_rate == 50.0 and isinstance(cfg.publish_rate, float)
    assert cfg.tow_point_offset == (-10.0, 0.0, 2.0)
    assert cfg.scenario == str(DEFAULT_SCENARIO)
    assert cfg.timeout_action == "stop" and cfg.world_frame == "world"


@pytest.mark.parametrize("values, name, words", [
    ({"publish_rate": 0.0}, "publish_rate", "(0, 1000]"),
    ({"publish_rate": float("nan")}, "publish_rate", "finite"),
    ({"publish_rate": "fast"}, "publish_rate", "number"),
    ({"physics_dt": 2.0}, "physics_dt", "[0, 1]"),
    ({"tow_point_offset": [1.0, 2.0]}, "tow_point_offset", "3 numbers"),
    ({"timeout_action": "explode"}, "timeout_action", "stop, hold"),
    ({"world_frame": " "}, "world_frame", "non-empty"),
    ({"scenario": "/no/such.toml"}, "scenario", "no such file"),
    ({"scenario_overrides": "cable.length=3"}, "scenario_overrides", "list of strings"),
    ({"max_sped": 3.0}, "max_sped", "allowed"),
])
def test_bad_parameters_name_the_parameter_and_range(values, name, words):
    with pytest.raises(ConfigError) as info:
        validate(values)
    assert info.value.name == name
    assert name in str(info.value) and words in str(info.value)


def test_tow_point_velocity_includes_the_lever_arm():
    # stern tow point 10 m behind the reference point, heading north (yaw = 90 deg)
    ship = ShipState(5.0, 7.0, math.pi / 2, (-10.0, 0.0, 1.0))
    np.testing.assert_allclose(ship.tow_point(), [5.0, -3.0, 1.0], atol=1e-12)
    ship.linear = np.array([2.0, 0.0, 0.0])
    ship.angular = np.array([0.0, 0.0, 0.1])
    # ship frame: (2, 0, 0) + (0, 0, 0.1) x (-10, 0, 1) = (2, -1, 0); rotated by +90 deg: (1, 2, 0)
    np.testing.assert_allclose(ship.tow_velocity(), [1.0, 2.0, 0.0], atol=1e-12)


def test_constant_turn_closes_the_circle():
    ship = ShipState(0.0, 0.0, 0.0, (0.0, 0.0, 0.0))
    ship.linear, ship.angular = np.array([2.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.2])
    steps, dt = 1000, 2 * math.pi / 0.2 / 1000
    for k in range(steps):
        ship.advance(*ship.predict(dt), dt)
        if k == steps // 2 - 1:   # half way round a circle of radius u / r = 10 m, turning left
            np.testing.assert_allclose(ship.p, [0.0, 20.0, 0.0], atol=1e-3)
            assert abs(abs(yaw_of(ship.q)) - math.pi) < 1e-9
    np.testing.assert_allclose(ship.p, [0.0, 0.0, 0.0], atol=1e-3)


def test_measured_pose_is_approached_without_a_jump():
    # the true ship starts 0.36 m and 0.1 rad off the node's pose; both move at 1 m/s along their heading
    ship = ShipState(0.0, 0.0, 0.0, (-10.0, 0.0, 0.0), correction_time=0.5)
    ship.linear = np.array([1.0, 0.0, 0.0])
    start, heading = np.array([0.3, -0.2, 0.0]), np.array([math.cos(0.1), math.sin(0.1), 0.0])
    dt, tow_prev, fastest = 0.02, ship.tow_point(), 0.0
    for k in range(150):                                       # 3 s = 6 time constants
        if k % 5 == 0:                                         # odometry at 10 Hz
            ship.set_target(start + heading * k * dt, quat_from_yaw(0.1))
        ship.advance(*ship.predict(dt), dt)
        fastest = max(fastest, np.linalg.norm(ship.tow_point() - tow_prev) / dt)
        tow_prev = ship.tow_point()
    np.testing.assert_allclose(ship.p, start + heading * 3.0, atol=0.01)
    assert yaw_of(ship.q) == pytest.approx(0.1, abs=1e-3)
    # no jump: the tow point never moves faster than 1 m/s plus the error over the correction time
    # (0.36 m, and 10 m lever arm x 0.1 rad = 1 m, over 0.5 s)
    assert fastest < 1.0 + (0.36 + 1.0) / 0.5


def test_pose_orientation_points_along_tangent():
    tangents = np.array([[0.0, 0.0, -2.0], [1.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.3, -0.2, -0.9]])
    quats = quats_along(tangents)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-12)
    for q, t in zip(quats, tangents):
        np.testing.assert_allclose(quat_to_matrix(q)[:, 0], t / np.linalg.norm(t), atol=1e-12)


def test_tension_wrench_in_ship_frame():
    # ship heading north; the cable pulls south (astern) and down: in the ship frame -x and -z
    force, torque = ship_wrench((0.0, -300.0, -400.0), quat_from_yaw(math.pi / 2), (-10.0, 0.0, 0.0))
    np.testing.assert_allclose(force, [-300.0, 0.0, -400.0], atol=1e-9)
    # (-10, 0, 0) x (-300, 0, -400) = (0, -4000, 0): the pull down at the stern pitches the bow up
    np.testing.assert_allclose(torque, [0.0, -4000.0, 0.0], atol=1e-9)


def test_state_messages_follow_the_node_count():
    pytest.importorskip("rclpy")
    from ros2_node.messages import StateMessages
    msgs = StateMessages("sea", "vessel", 0.1, 1.0)
    for n in (4, 6):                                   # payout adds nodes: lists grow
        positions = np.column_stack([np.zeros(n), np.zeros(n), -np.arange(n, dtype=float)])
        tangents = np.tile([0.0, 0.0, -1.0], (n, 1))
        msgs.update(12.5, positions, tangents, (0.0, 0.0, -100.0), (1.0, 2.0, 0.0),
                    quat_from_yaw(0.0), (-5.0, 0.0, 0.0))
        assert len(msgs.poses.poses) == len(msgs.markers.markers[0].points) == n
        assert msgs.poses.poses[-1].position.z == -(n - 1) and msgs.depth.data == n - 1
        assert msgs.markers.markers[1].pose.position.z == -(n - 1)
    assert msgs.poses.header.frame_id == "sea" and msgs.tension.header.frame_id == "vessel"
    assert (msgs.poses.header.stamp.sec, msgs.poses.header.stamp.nanosec) == (12, 500_000_000)
    assert msgs.tension.header.stamp == msgs.markers.markers[0].header.stamp == msgs.poses.header.stamp
    assert (msgs.ship.pose.position.x, msgs.ship.pose.position.y) == (1.0, 2.0)
    assert msgs.tension.wrench.force.z == -100.0


def test_example_params_file_is_valid():
    yaml = pytest.importorskip("yaml")
    from ros2_node.config import SPECS
    path = DEFAULT_SCENARIO.parents[1] / "ros2_node" / "params.example.yaml"
    params = yaml.safe_load(path.read_text())["/**"]["ros__parameters"]
    params.pop("use_sim_time")
    assert set(params) == {s.name for s in SPECS}      # every parameter documented in the example
    cfg = validate(params)
    assert cfg.tow_point_offset == (-30.0, 0.0, 0.0)


def test_every_parameter_is_documented():
    from ros2_node.config import SPECS
    doc = (DEFAULT_SCENARIO.parents[1] / "docs" / "ros2.md").read_text()
    missing = [s.name for s in SPECS if f"| `{s.name}` |" not in doc]
    assert not missing, f"parameters missing from docs/ros2.md: {missing}"


# ------------------------------------------------------------------ input time line and status (no DDS)
def _timeline(timeout=1.0, action="stop", decel=0.5, yaw_decel=0.1):
    from ros2_node.commands import CommandTimeline
    return CommandTimeline(timeout, action, decel, yaw_decel)


def _drive(chunks, events):
    """Ship x, y (m) at t = 10 s, the time line advanced in pieces of the given lengths (s)."""
    from ros2_node.commands import advance_ship
    ship, commands = ShipState(0.0, 0.0, 0.0, (-5.0, 0.0, 0.0)), _timeline(timeout=3.0)
    for t, surge, yaw_rate in events:
        commands.add(t, "cmd_vel", np.array([surge, 0.0, 0.0]), np.array([0.0, 0.0, yaw_rate]))
    t = 0.0
    for h in chunks:
        advance_ship(ship, commands, t, t + h, 0.02)
        t += h
    assert t == pytest.approx(10.0)
    return ship.p[:2]


def test_late_computation_replays_the_same_track():
    # commands at their own times; advanced in 500 steps of 20 ms or in four late lumps: the same pose
    # (to 0.1 mm after 10 s and two turns; the lumps are integrated on a grid shifted by 10 ms)
    events = [(0.5, 1.0, 0.0), (2.03, 1.5, 0.05), (4.71, 1.5, -0.02), (7.0, 0.5, 0.0)]
    fine = _drive([0.02] * 500, events)
    lumps = _drive([2.5, 0.01, 4.99, 2.5], events)
    np.testing.assert_allclose(lumps, fine, atol=1e-4)
    np.testing.assert_allclose(_drive([2.5] * 4, events), fine, atol=1e-9)   # the same grid: identical
    # straight: 1 m/s from 0.5 s, timed out at 3.5 s (3 s time-out), 0.5 m/s^2 to rest at 5.5 s (1 m),
    # 0.5 m/s from 7 s: 3 + 1 + 1.5 m
    straight = _drive([1.0] * 10, [(0.5, 1.0, 0.0), (7.0, 0.5, 0.0)])
    np.testing.assert_allclose(straight, [5.5, 0.0], atol=1e-12)


def test_time_out_decelerates_at_the_configured_rate():
    from ros2_node.commands import advance_ship
    ship, commands = ShipState(0.0, 0.0, 0.0, (0.0, 0.0, 0.0)), _timeline(timeout=1.0, decel=0.5)
    commands.add(0.0, "cmd_vel", np.array([2.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0]))
    xs = {}
    for k in range(1, 81):                      # 8 s in steps of 0.1 s
        advance_ship(ship, commands, (k - 1) * 0.1, k * 0.1, 0.1)
        xs[round(k * 0.1, 6)] = ship.p[0]
    # 2 m/s until the 1 s time-out, then -0.5 m/s^2: at rest after 4 s more, 4 m further
    assert xs[1.0] == pytest.approx(2.0, abs=1e-12) and commands.source == "timeout"
    assert xs[3.0] == pytest.approx(2.0 + 2.0 * 2.0 - 0.25 * 4.0, abs=1e-12)
    assert xs[5.0] == pytest.approx(6.0, abs=1e-12) and xs[8.0] == pytest.approx(6.0, abs=1e-12)
    hold = _timeline(timeout=1.0, action="hold")
    hold.add(0.0, "cmd_vel", np.array([2.0, 0.0, 0.0]), np.zeros(3))
    ship = ShipState(0.0, 0.0, 0.0, (0.0, 0.0, 0.0))
    advance_ship(ship, hold, 0.0, 5.0, 0.1)
    assert ship.p[0] == pytest.approx(10.0) and hold.source == "timeout"


def test_fresh_odometry_overrides_cmd_vel_then_falls_back():
    commands = _timeline(timeout=1.0)
    commands.add(0.0, "cmd_vel", np.array([3.0, 0.0, 0.0]), np.zeros(3))
    commands.add(0.1, "odom", np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.zeros(3))
    assert commands.apply_due(0.2) and commands.source == "odom" and commands.linear[0] == 1.0
    commands.add(0.6, "cmd_vel", np.array([3.0, 0.0, 0.0]), np.zeros(3))
    commands.apply_due(0.9)
    assert commands.source == "odom"             # odometry still fresh
    commands.apply_due(1.2)
    assert commands.source == "cmd_vel" and commands.linear[0] == 3.0
    commands.apply_due(1.7)
    assert commands.source == "timeout"


@pytest.mark.parametrize("facts, level, words", [
    ({}, 0, "running"),
    ({"failure": "Newton failed"}, 2, "diverged"),
    ({"waiting_for_clock": True}, 3, "waiting for /clock"),
    ({"clock_stalled_s": 2.5}, 3, "/clock stalled"),
    ({"behind": True, "lag_s": 0.3}, 1, "0.3 s behind"),
    ({"catching_up": True, "lag_s": 0.6}, 1, "catching up"),
    ({"dropped_s": 1.2}, 1, "1.2 s dropped"),
    ({"command_timeout": True, "cmd_age_s": 3.0}, 1, "ship commands stale (last 3.0 s ago)"),
    ({"rejected": {"ship/cmd_vel": "non-finite value"}}, 1, "rejected ship/cmd_vel: non-finite"),
    ({"slack_length": 4.5, "slack_fraction": 0.15}, 1, "cable slack: 4.5 m (15 %"),
    ({"snap": (5300.0, 61.25)}, 1, "snap load 5300 N at t = 61.25 s"),
    ({"slack_length": 1.0, "command_timeout": True}, 1, "ship commands stale; cable slack"),
])
def test_diagnostics_verdict(facts, level, words):
    from ros2_node.status import Facts, verdict
    got_level, message = verdict(Facts(**facts))
    assert got_level == level and words in message, message
