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
