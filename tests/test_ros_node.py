"""The cable_sim node as a separate process, driven over DDS kept on this machine.

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a test-specific ROS_DOMAIN_ID and
ROS_LOG_DIR in a temporary folder (ros2_node.harness). Waits are on discovery or messages.
Expected values come from the scenario's inputs (weights, integrated payout), not from the node.
"""

import math
import os
import signal
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

import cable_core  # noqa: E402
from cable_core import kernels  # noqa: E402
from ros2_node.config import DEFAULT_SCENARIO  # noqa: E402
from ros2_node.harness import (Client, Lockstep, NodeProcess, diagnostic_values,  # noqa: E402
                               isolated, stamp_seconds, tow_and_body, wait_diagnostics)
from ros2_node.harness import running as running_in  # noqa: E402
from ros2_node.sim_node import STEP_DELAY_ENV  # noqa: E402

DOMAIN = 60 + os.getpid() % 40
# the paper's release scenario, shortened to 30 m in six 5 m elements to be quick
COARSE = ["cable.length=30", "cable.elements=6"]
LENGTH = 30.0
# its inputs: 1.0 kg/m cable of 20 mm in 1025 kg/m^3 sea water, a 1200 N (wet) body
G, RHO, MASS_PER_M, DIAMETER, BODY_WET_WEIGHT = 9.80665, 1025.0, 1.0, 0.020, 1200.0
WET_WEIGHT_PER_M = (MASS_PER_M - RHO * math.pi * DIAMETER ** 2 / 4) * G
TOW_POINT = np.array([5.0, 0.0, 0.0])   # initial_ship_pose [10, 0, 0] with tow_point_offset [-5, 0, 0]


# a node that cannot keep up on any machine, fast or busy: 1 ms physics steps, each after a 2 ms sleep
# (sim_node.STEP_DELAY_ENV), so fine steps advance at most half as fast as the clock
SLOW_DT, SLOW_ENV = 0.001, {STEP_DELAY_ENV: "0.002"}


def running(workdir, ns, params, sim_time=False, first_topic="cable/poses", env=None):
    return running_in(workdir, DOMAIN, ns, params, sim_time=sim_time, first_topic=first_topic, env=env)


@pytest.fixture(scope="module", autouse=True)
def local_dds(tmp_path_factory):
    """This process's ROS clients stay on this machine too; the variables are restored afterwards."""
    with isolated(DOMAIN, tmp_path_factory.mktemp("ros_log")):
        yield


def polyline_length(msg):
    p = np.array([[q.position.x, q.position.y, q.position.z] for q in msg.poses])
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


# ------------------------------------------------------------------ real time (wall clock)
@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    params = {"scenario_overrides": COARSE, "world_frame": "sea", "ship_frame": "vessel",
              "publish_rate": 50, "initial_ship_pose": [10.0, 0.0, 0.0],
              "tow_point_offset": [-5.0, 0.0, 0.0], "command_timeout": 0.5,
              "timeout_decel": 20.0}
    with running(tmp_path_factory.mktemp("rt"), "/rt", params) as pair:
        yield pair


def test_stamps_and_frames(realtime):
    # behaviour, not speed: every output keeps coming, stamps increase on the physics grid, frames are
    # right (rates and periods are measured by bench/ros_rates.py, never asserted here)
    proc, client = realtime
    counts = {topic: len(client.received[topic]) for topic in ("cable/poses", "cable/tension", "body/pose",
                                                                "cable/markers", "/diagnostics")}
    client.spin_until(lambda: all(len(client.received[t]) >= n + 3 for t, n in counts.items()), 30.0,
                      "three more messages on every output")
    stamps = np.array([stamp_seconds(m.header) for _, m in client.received["cable/poses"]])
    assert np.all(np.diff(stamps) > 0)
    steps = (stamps - stamps[0]) / 0.02              # physics_dt 0.02 s; stamps ~1.8e9 s: ns rounding
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-4)
    assert client.latest("cable/poses").header.frame_id == "sea"
    assert client.latest("body/pose").header.frame_id == "sea"
    assert client.latest("cable/tension").header.frame_id == "vessel"
    markers = client.latest("cable/markers").markers
    assert markers[0].header.frame_id == "sea"
    assert len(markers[0].points) == len(client.latest("cable/poses").poses) == 7
    status = client.latest("/diagnostics").status[0]
    assert status.name == "cable_sim: cable simulation" and status.hardware_id == "/rt/cable_sim"


def test_at_rest_tension_is_the_hanging_weight(realtime):
    proc, client = realtime
    expected = BODY_WET_WEIGHT + WET_WEIGHT_PER_M * LENGTH          # 1399.5 N straight down
    f = client.latest("cable/tension").wrench.force
    assert (f.x, f.y) == pytest.approx((0.0, 0.0), abs=1e-3 * expected)
    assert f.z == pytest.approx(-expected, rel=2e-3)
    sc = cable_core.load_scenario(DEFAULT_SCENARIO, overrides=COARSE)
    assert math.sqrt(f.x ** 2 + f.y ** 2 + f.z ** 2) == pytest.approx(
        cable_core.solve_static(sc).outputs["tension_top"], rel=2e-3)
    tow, body = tow_and_body(client.latest("cable/poses"))
    np.testing.assert_allclose(tow, TOW_POINT, atol=1e-6)
    np.testing.assert_allclose(body, TOW_POINT - (0.0, 0.0, LENGTH), atol=0.05)
    assert client.latest("body/depth").data == pytest.approx(LENGTH, abs=0.05)
    quat = client.latest("cable/poses").poses[3].orientation   # x axis along the tangent: straight down
    assert 2 * (quat.x * quat.z - quat.w * quat.y) == pytest.approx(-1.0, abs=1e-3)


def test_bad_commands_do_not_reach_the_solver(realtime):
    proc, client = realtime
    before = diagnostic_values(client.latest("/diagnostics"))
    for surge in (math.nan, math.inf, 1000.0):
        client.send_twist(surge)
    client.send_twist(0.0, 0.0, yaw_rate=50.0)
    client.send_payout(math.nan)
    client.send_payout(-100.0)
    values = wait_diagnostics(client, lambda v: int(v["rejected_commands"]) >= int(before["rejected_commands"]) + 4,
                              what="the rejected commands to be counted")
    assert values["solver_status"] == "ok" and values["command_source"] == "none"
    assert values["evaluation"] == ("numba" if kernels.ENABLED else "numpy")   # same environment
    tow, _ = tow_and_body(client.latest("cable/poses"))
    np.testing.assert_allclose(tow, TOW_POINT, atol=1e-9)
    assert float(values["cable_length_m"]) == LENGTH
    assert "rejected ship/cmd_vel" in proc.output() and "rejected winch/payout_rate" in proc.output()
    assert proc.proc.poll() is None


def test_stale_command_times_out_and_reset_restores(realtime):
    proc, client = realtime
    start = time.monotonic()
    while time.monotonic() - start < 1.5:             # 2 m/s ahead, streamed at about 50 Hz
        client.send_twist(2.0)
        client.spin_for(0.02)
    last_sent = time.time()                           # the node clock is the system clock

    def settled():                                    # states stamped well after the time-out and the
        return [m for _, m in client.received["cable/poses"]   # stop (0.5 s, then 0.1 s at 20 m/s^2)
                if stamp_seconds(m.header) > last_sent + 3.0]
    client.spin_until(lambda: len(settled()) >= 5, 30.0, "states after the command time-out")
    xs = [tow_and_body(m)[0][0] for m in settled()]
    assert xs[0] - TOW_POINT[0] > 2.0
    assert max(xs) - min(xs) < 1e-9                   # at rest
    wait_diagnostics(client, lambda v: v["command_source"] == "timeout", what="command_source timeout")
    n_before = len(client.received["cable/poses"])
    response = client.reset()
    assert response.success

    def back_home():
        return [m for _, m in client.received["cable/poses"][n_before:]
                if np.allclose(tow_and_body(m)[0], TOW_POINT, atol=1e-9)]
    client.spin_until(back_home, 5.0, "the tow point back at its initial position")
    np.testing.assert_allclose(tow_and_body(back_home()[0])[1], TOW_POINT - (0.0, 0.0, LENGTH), atol=0.05)
    stamps = [stamp_seconds(m.header) for _, m in client.received["cable/poses"]]
    assert np.all(np.diff(stamps) > 0)


def test_sigterm_exits_cleanly(realtime):
    proc, client = realtime
    assert proc.stop(signal.SIGTERM, timeout=10.0) == 0
    assert "Traceback" not in proc.output()


# ------------------------------------------------------------------ simulated time (/clock)
@pytest.fixture(scope="module")
def simtime(tmp_path_factory):
    params = {"scenario_overrides": COARSE, "use_sim_time": True, "publish_rate": 20.0,
              "physics_dt": 0.05, "command_timeout": 5.0,
              "initial_ship_pose": [10.0, 0.0, 0.0], "tow_point_offset": [-5.0, 0.0, 0.0]}
    with running(tmp_path_factory.mktemp("st"), "/st", params, sim_time=True) as (proc, client):
        lock = Lockstep(client)
        lock.start()
        yield proc, client, lock


def test_sim_time_stamps_follow_clock(simtime):
    proc, client, lock = simtime
    first = len(client.received["cable/poses"])
    lock.run(1.0)
    stamps = np.array([stamp_seconds(m.header) for _, m in client.received["cable/poses"][first:]])
    assert np.all(np.diff(stamps) > 0)
    steps = (stamps - 100.0) / lock.dt
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)   # states at clock ticks only
    assert stamps[-1] == pytest.approx(lock.t, abs=1e-9)


def test_under_way_body_trails_and_rises(simtime):
    proc, client, lock = simtime
    results = {}
    for speed in (1.0, 2.0):
        lock.run(40.0, surge=speed)
        tow, body = tow_and_body(client.latest("cable/poses"))
        force = client.latest("cable/tension").wrench.force
        results[speed] = (tow, body, math.sqrt(force.x ** 2 + force.y ** 2 + force.z ** 2), force.x)
    (tow1, body1, t1, fx1), (tow2, body2, t2, fx2) = results[1.0], results[2.0]
    assert tow2[0] - tow1[0] == pytest.approx(80.0, abs=0.5)         # 40 s at 2 m/s
    for tow, body in ((tow1, body1), (tow2, body2)):
        assert body[0] < tow[0] - 3.0                                  # trails astern
        assert abs(body[1]) < 1e-6                                     # straight ahead: no sideways
    assert -body2[2] < -body1[2] - 1.0                                 # faster: shallower
    assert tow2[0] - body2[0] > tow1[0] - body1[0]                     # and a longer layback
    assert fx1 < 0 and fx2 < fx1                                       # drag pulls the ship astern
    assert t2 > t1


def test_payout_lengthens_cable_and_adds_poses(simtime):
    proc, client, lock = simtime
    lock.reset()
    n0 = len(client.latest("cable/poses").poses)
    assert polyline_length(client.latest("cable/poses")) == pytest.approx(LENGTH, rel=2e-3)
    lock.run(12.0, payout=1.0)
    lock.run(0.5)
    # 12 s commanded at 1 m/s, through the core's winch drive (0.5 m/s^2, 1 s; the scenario defaults):
    # 0.25 m ramping to 0.5 m/s in the first second, 11 - 0.5 (1 - e^-11) m closing in on 1 m/s over the
    # next 11, then 0.4375 m braking at 0.5 m/s^2 over the last 0.5 s once the command is 0
    paid = 0.25 + 11.0 - 0.5 * (1.0 - math.exp(-11.0)) + 0.4375
    msg = client.latest("cable/poses")
    assert polyline_length(msg) == pytest.approx(LENGTH + paid, abs=0.15)
    assert len(msg.poses) >= n0 + 2                                           # 5 m elements
    values = wait_diagnostics(client, lambda v: True)
    assert float(values["cable_length_m"]) == pytest.approx(LENGTH + paid, abs=0.1)
    # the command is 0 now; the drive, braking at 0.5 m/s^2 for 0.5 s from 1 - 0.5 e^-11 m/s, is at 0.75 m/s
    assert float(values["payout_rate_mps"]) == 0.0
    assert float(values["payout_rate_actual_mps"]) == pytest.approx(0.75 - 0.5 * math.exp(-11.0), abs=1e-3)
    assert client.latest("body/depth").data == pytest.approx(LENGTH + paid, abs=0.2)


# ------------------------------------------------------------------ failures
def test_bad_parameters_exit_with_a_clear_message(tmp_path):
    cases = {"rate": ({"publish_rate": -5.0}, "publish_rate"),
             "key": ({"scenario_overrides": ["cable.lenght=3"]}, "cable.lenght"),
             "action": ({"timeout_action": "panic"}, "timeout_action"),
             "fixed_top": ({"scenario": str(DEFAULT_SCENARIO.parent / "paper_flume.toml")},
                           "top.type must be 'prescribed'")}
    procs = {name: NodeProcess(tmp_path / name, DOMAIN, params, ns="/bad")
             for name, (params, _) in cases.items()}
    for name, proc in procs.items():
        proc.proc.wait(60)
        assert proc.stop() == 2
        words = cases[name][1]
        assert words in proc.output() and "Traceback" not in proc.output(), proc.output()


def test_divergence_is_reported_and_node_stays_resettable(tmp_path):
    # explicit RK4 at 0.05 s on a stiff cable (axial wave crosses a 5 m element in 1 ms) blows up
    params = {"scenario_overrides": COARSE + ["solver.integrator=rk4"], "physics_dt": 0.05,
              "publish_rate": 20.0}
    with running(tmp_path, "/div", params, first_topic="/diagnostics") as (proc, client):
        values = wait_diagnostics(client, lambda v: v["level"] == 2, timeout=10.0, what="diagnostics ERROR")
        assert "diverged" in values["message"] and values["solver_status"] == "diverged"
        assert "diverged" in proc.output()
        assert client.reset().success
        assert proc.proc.poll() is None
        assert proc.stop(signal.SIGINT) == 0
        assert "Traceback" not in proc.output()


def commanded_x(stamp, x0, t_first, t_stop, speed):
    """Tow-point x (m) at ``stamp`` for commands of ``speed`` m/s stamped from t_first, 0 from t_stop."""
    return x0 + speed * (min(max(stamp, t_first), t_stop) - t_first)


def send_schedule(client, speeds, lead):
    """Send a whole TwistStamped surge schedule at once: [(seconds after the first stamp, speed m/s), ...],
    the first stamped ``lead`` s from now (each three times: best effort may lose one). The node queues
    stamped commands and applies them at their stamps (commands.CommandTimeline), so nothing the test
    process does (or fails to do, starved on a busy machine) after this call changes the commanded
    track. Returns the first stamp (s)."""
    first = time.time() + lead
    for _ in range(3):
        for offset, speed in speeds:
            client.send_twist(speed, stamp=first + offset)
    return first


# the catch-up test's schedule: 1 m/s from the first stamp, stopped 3 s later; sent 5 s before the first
# stamp (the node trusts stamps up to sim_node.STAMP_WINDOW = 10 s from its clock: the last is 8 s ahead)
CATCH_UP_LEAD, CATCH_UP_RUN = 5.0, 3.0


def test_falling_behind_keeps_the_commanded_track(tmp_path):
    # fine steps at half the clock's pace at most (SLOW_ENV): the node catches up in coarse steps (up to
    # 0.1 s, each also after the 2 ms sleep, so about 40x faster than real time) and the tow point stays
    # on the commanded track. Deterministic in what the test does: the whole schedule is sent at once,
    # CATCH_UP_LEAD s before its first stamp (the node applies stamped commands at their stamps however far
    # behind it is), instead of streamed at 20 Hz for 5 s with each command 1 s ahead (which a test process
    # starved for over 1 s turned into a late command). What is left to the machine: the six messages
    # arrive within CATCH_UP_LEAD s, and the node is never starved longer than max_lag (60 s, the
    # parameter's largest) so that no backlog is dropped. command_timeout 5 s: the 1 m/s command must not go
    # stale (in ROS time) before the stop 3 s later.
    # The track is then followed to round-off, not to a period of motion (20 mm, the streamed version's
    # bound): ROS times near 1.8e9 s carry 2.4e-7 s ulps, and at 1 m/s the tow point and ship pose were
    # 2.4e-7 to 4.8e-7 m off the commanded track (three runs at load 2.9-3.2); 1e-5 m, while a command
    # applied one fine step (1 ms) late is 1e-3 m off
    params = {"scenario_overrides": COARSE, "physics_dt": SLOW_DT, "publish_rate": 50.0, "max_lag": 60.0,
              "initial_ship_pose": [10.0, 0.0, 0.0], "tow_point_offset": [-5.0, 0.0, 0.0],
              "command_timeout": 5.0}
    proc = NodeProcess(tmp_path, DOMAIN, params, ns="/slow", env=SLOW_ENV)
    client = Client(DOMAIN, ns="/slow", stamped=True)
    try:
        client.wait_ready(proc)
        # the node follows the publishers' type in its graph check; a command sent before it subscribes as
        # TwistStamped is lost (streamed commands hid that: later ones got through)
        wait_diagnostics(client, lambda v: v["cmd_vel_type"] == "TwistStamped", timeout=30.0,
                         what="the node subscribed to ship/cmd_vel as TwistStamped")
        client.spin_until(lambda: client.cmd_vel.get_subscription_count() > 0, 30.0, "the TwistStamped subscription")
        t_first = send_schedule(client, [(0.0, 1.0), (CATCH_UP_RUN, 0.0)], lead=CATCH_UP_LEAD)
        t_stop = t_first + CATCH_UP_RUN
        values = wait_diagnostics(client, lambda v: int(v["catchup_steps"]) > 0 and v["level"] == 1,
                                  timeout=30.0, what="diagnostics WARN with catch-up steps")
        assert "keep up" in values["message"] and float(values["lag_max_s"]) > 0
        client.spin_until(lambda: stamp_seconds(client.latest("cable/poses").header) > t_stop + 0.5, 60.0,
                          "states after the stop command")
        poses = [m for _, m in client.received["cable/poses"] if stamp_seconds(m.header) >= t_first - 0.5]
        ships = [m for _, m in client.received["cable/ship_pose"] if stamp_seconds(m.header) >= t_first - 0.5]
        assert len(poses) > 20
        x0 = TOW_POINT[0]
        tow_errors = [tow_and_body(m)[0][0] - commanded_x(stamp_seconds(m.header), x0, t_first, t_stop, 1.0)
                      for m in poses]
        ship_errors = [m.pose.position.x - commanded_x(stamp_seconds(m.header), 10.0, t_first, t_stop, 1.0)
                       for m in ships]
        worst = max(np.abs(tow_errors).max(), np.abs(ship_errors).max())
        assert worst <= 1e-5, worst
        assert tow_and_body(poses[-1])[0][0] == pytest.approx(x0 + CATCH_UP_RUN, abs=1e-5)
        assert float(diagnostic_values(client.latest("/diagnostics"))["dropped_time_s"]) == 0.0
    finally:
        client.close()
        proc.stop()


def test_falling_behind_without_catch_up_drops_the_backlog(tmp_path):
    # fine steps at half the clock's pace at most (SLOW_ENV), no catch-up: the lag passes max_lag within
    # about a second and the backlog is dropped
    params = {"scenario_overrides": COARSE, "physics_dt": SLOW_DT, "publish_rate": 50.0, "max_lag": 0.5,
              "catchup_step": 0.0}
    with running(tmp_path, "/drop", params, env=SLOW_ENV) as (proc, client):
        values = wait_diagnostics(client, lambda v: v["level"] == 1 and float(v["dropped_time_s"]) > 0,
                                  timeout=30.0, what="diagnostics WARN with dropped time")
        assert "keep up" in values["message"] and int(values["overruns"]) > 0
        assert float(values["clock_tracking"]) < 0.9 and int(values["catchup_steps"]) == 0
        assert "backlog dropped" in proc.output()
        stamps = [stamp_seconds(m.header) for _, m in client.received["cable/poses"]]
        assert np.all(np.diff(stamps) > 0)


def test_odometry_overrides_cmd_vel(simtime):
    proc, client, lock = simtime
    lock.reset()
    t_start = lock.t
    # odometry: the ship moves at 1 m/s from its initial pose, while cmd_vel asks for 3 m/s
    lock.run(10.0, surge=3.0, odom=lambda t: ((10.0 + (t - t_start), 0.0, 0.0), 0.0, 1.0))
    tow, _ = tow_and_body(client.latest("cable/poses"))
    np.testing.assert_allclose(tow, TOW_POINT + (10.0, 0.0, 0.0), atol=0.06)   # within a step at 1 m/s
    assert wait_diagnostics(client, lambda v: True)["command_source"] == "odom"


def test_reel_in_stops_at_the_minimum_length(simtime):
    proc, client, lock = simtime
    lock.reset()
    lock.run(15.0, payout=-3.0)                     # would be 35.75 m of reel-in (the drive): stops at 1.5 m
    values = wait_diagnostics(client, lambda v: v["level"] == 1, what="diagnostics WARN")
    assert "reel-in stopped" in values["message"]
    min_length = 0.05 * LENGTH                      # the scenario default winch.min_length
    assert min_length <= float(values["cable_length_m"]) < min_length + 0.5
    assert lock.latest_stamp() == pytest.approx(lock.t, abs=1e-9)   # still advancing
    lock.run(3.0, payout=1.0)                       # paying out again lifts the block (1.8 m: the drive)
    # (the status may stay WARN for another reason: paying out after a fast reel-in slackens the line)
    values = wait_diagnostics(client, lambda v: "reel-in stopped" not in v["message"],
                              what="diagnostics without the reel-in block")
    assert float(values["cable_length_m"]) > min_length + 0.9
    assert "reel-in stopped" in proc.output()


def test_restarted_clock_starts_a_new_time_line(simtime):
    proc, client, lock = simtime
    lock.restart(50.0)                              # behind the last stamp (about 130 s)
    lock.run(1.0)
    stamps = [stamp_seconds(m.header) for _, m in client.received["cable/poses"][lock.since:]]
    assert 50.0 <= stamps[0] < 51.0 and stamps[-1] == pytest.approx(lock.t, abs=1e-9)
    assert len(stamps) >= 10 and np.all(np.diff(stamps) > 0)
    assert "jumped backwards" in proc.output()
