"""The winch drive (cable_core/drive.py) against its analytic solutions, its effect on the paid-out
length, its save / restore, and linearly changing inputs (input derivatives)."""
import math

import numpy as np
import pytest

import cable_core
from cable_core.drive import follow
from support import release_case


def small(**over):
    """The paper's cable and body hanging below a ship at rest, in 4 elements (cheap)."""
    return release_case(4, **{"top.velocity_schedule": [], "winch.payout_schedule": [],
                              "winch.element_length": 15.0, "solver.output_interval": 0.1, **over})


def drive_run(a, tau, h, steps, setpoint=1.0):
    """Rates at the step ends and distances paid out (integral of the rate) of the drive started at
    rest under a step setpoint."""
    r, dist, rates, dists = 0.0, 0.0, [], []
    for _ in range(steps):
        r, mean = follow(r, setpoint, setpoint, h, a, tau)
        dist += mean * h
        rates.append(r)
        dists.append(dist)
    return np.arange(1, steps + 1) * h, np.array(rates), np.array(dists)


def test_rate_limit_turns_a_step_command_into_the_analytic_ramp():
    """tau = 0, a = 0.5 m/s^2, a step to 1 m/s in steps of 0.03 s (which do not divide the 2 s ramp):
    the rate is min(a t, 1) at every step end and the distance its integral (rounding only: 1e-12);
    the rate never changes faster than a, never passes 1, and is exactly 1 from the first step end
    after 2 s on."""
    a, h = 0.5, 0.03
    t, r, d = drive_run(a, 0.0, h, 150)
    np.testing.assert_allclose(r, np.minimum(a * t, 1.0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(d, np.where(t < 2.0, 0.5 * a * t**2, 1.0 + (t - 2.0)), rtol=0, atol=1e-12)
    assert np.all(np.abs(np.diff(np.r_[0.0, r])) <= a * h * (1 + 1e-12))
    assert r.max() <= 1.0
    assert np.all(r[t > 2.0] == 1.0) and np.all(r[t < 2.0 - 1e-9] < 1.0)


def test_first_order_drive_follows_its_analytic_solution():
    """a = 0.5 m/s^2, tau = 1 s, step to S = 1 m/s: the rate ramps at a until the gap is a tau
    (t1 = (S - a tau)/a = 1 s), then closes in as S - a tau exp(-(t - t1)/tau); the distance is the
    integral of that. Piecewise-analytic steps: equal to rounding (1e-12) at every step end, also with
    steps (0.07 s) that straddle t1; the rate stays below S and changes by at most a h per step."""
    a, tau, S, h = 0.5, 1.0, 1.0, 0.07
    t, r, d = drive_run(a, tau, h, 100)
    t1 = (S - a * tau) / a
    late = t > t1
    r_exact = np.where(late, S - a * tau * np.exp(-(t - t1) / tau), a * t)
    d_exact = np.where(late, 0.5 * a * t1**2 + S * (t - t1) - a * tau**2 * (1 - np.exp(-(t - t1) / tau)),
                       0.5 * a * t**2)
    np.testing.assert_allclose(r, r_exact, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d, d_exact, rtol=0, atol=1e-12)
    assert np.all(r < S) and np.all(np.abs(np.diff(np.r_[0.0, r])) <= a * h * (1 + 1e-12))


def test_drive_follows_a_ramp_faster_than_its_limit_at_the_limit():
    """A setpoint ramping at 2 m/s^2 from 0 with a = 0.5 m/s^2, tau = 0.5 s: the linear phase lets the
    gap grow to a tau in a finite time, after which the rate ramps at exactly a (the gap then grows
    at 1.5 m/s^2); checked against a fine explicit integration of dr/dt = clip((s - r)/tau, -a, a)
    (RK4, 1e-5 s steps: error ~1e-12)."""
    a, tau, k, h = 0.5, 0.5, 2.0, 0.1
    r, rates = 0.0, []
    for i in range(30):
        r, _ = follow(r, k * i * h, k * (i + 1) * h, h, a, tau)
        rates.append(r)

    def f(t, x):
        return min(max((k * t - x) / tau, -a), a)
    x, dt, ref = 0.0, 1e-5, []
    for i in range(300000):
        t = i * dt
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if (i + 1) % 10000 == 0:
            ref.append(x)
    np.testing.assert_allclose(rates, ref, rtol=0, atol=1e-9)
    assert np.diff(rates)[-5:] == pytest.approx(a * h, rel=1e-12)


def test_the_simulation_pays_out_what_the_drive_delivers():
    """A commanded 1 m/s (set_inputs) with a pure rate limit of 0.5 m/s^2: payout_rate stays the
    command, payout_rate_actual ramps as 0.5 t to 1 m/s at 2 s, and the cable length is 60 m plus the
    ramp's integral at every output (the bookkeeping is exact: 1e-9 m)."""
    sim = cable_core.Simulation(small(**{"winch.max_acceleration": 0.5, "winch.time_constant": 0.0}))
    sim.set_inputs(payout_rate=1.0)
    t, length, actual, command = [], [], [], []
    for _ in range(30):
        sim.step(0.1)
        out = sim.outputs()
        t.append(out["time"]), length.append(out["cable_length"])
        actual.append(out["payout_rate_actual"]), command.append(out["payout_rate"])
    t = np.array(t)
    np.testing.assert_allclose(actual, np.minimum(0.5 * t, 1.0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(length, 60.0 + np.where(t < 2.0, 0.25 * t**2, 1.0 + (t - 2.0)), rtol=0, atol=1e-9)
    assert set(command) == {1.0}


def test_drive_off_keeps_the_command_as_the_rate():
    """max_acceleration = 0: no drive (whatever the time constant), the actual rate is the command."""
    sim = cable_core.Simulation(small(**{"winch.max_acceleration": 0.0, "winch.time_constant": 2.0}))
    sim.set_inputs(payout_rate=2.0)
    sim.step(0.1)
    assert sim.outputs()["payout_rate_actual"] == 2.0
    assert sim.outputs()["cable_length"] == pytest.approx(60.2, abs=1e-12)


def test_drive_state_and_input_slopes_restore_bit_identically_mid_ramp():
    """get_state in the middle of a drive ramp (default drive), with a ship velocity changing linearly:
    a restored copy continues bit-identically (positions, rates, tension)."""
    sc = small(**{"top.velocity_schedule": [[0.0, 0.0, 0.0, 0.0]]})
    a = cable_core.Simulation(sc)
    a.set_inputs(payout_rate=1.5, ship_velocity=(0.2, 0.0, 0.0), ship_velocity_derivative=(0.1, 0.0, 0.0))
    a.step(1.0)
    assert 0.0 < a.payout_rate_actual < 1.5            # mid-ramp
    blob = a.get_state()
    a.step(1.0)
    b = cable_core.Simulation(sc)
    b.set_state(blob)
    b.step(1.0)
    assert np.array_equal(a.node_positions(), b.node_positions())
    assert a.outputs() == b.outputs()


def test_input_derivatives_reproduce_a_schedule_ramp():
    """Drive off: a payout schedule ramping 0 -> 1 m/s over 0.5-2.5 s, run continuously, against the
    same ramp fed every 0.1 s as set_inputs(payout_rate=s(t), payout_rate_derivative=s'(t)) (a master
    interpolating its inputs): the same command at every internal step, so the length agrees to
    rounding (1e-9 m) and the top tension to 1e-6 relative (round-off amplified by the Newton solves);
    the ship velocity, fed the same way against a schedule ramp, moves the top end by its integral."""
    rows = [[0.0, 0.0], [0.5, 0.0], [2.5, 1.0]]
    off = {"winch.max_acceleration": 0.0}
    ref = cable_core.Simulation(small(**off, **{"winch.payout_schedule": rows,
                                                "top.velocity_schedule": [[0.0, 0.0, 0.0, 0.0], [3.0, 0.0, 0.03, 0.0]]}))
    fed = cable_core.Simulation(small(**off, **{"top.velocity_schedule": [[0.0, 0.0, 0.0, 0.0]]}))
    S = np.array(rows)
    for i in range(30):
        t = 0.1 * i
        slope = 0.5 if 0.5 <= t < 2.5 else 0.0
        fed.set_inputs(payout_rate=float(np.interp(t, S[:, 0], S[:, 1])), payout_rate_derivative=slope,
                       ship_velocity=(0.0, 0.01 * t, 0.0), ship_velocity_derivative=(0.0, 0.01, 0.0))
        fed.step(0.1)
        ref.step(0.1)
        assert fed.outputs()["cable_length"] == pytest.approx(ref.outputs()["cable_length"], abs=1e-9)
        assert fed.outputs()["tension_top"] == pytest.approx(ref.outputs()["tension_top"], rel=1e-6)
    assert fed.outputs()["top_y"] == pytest.approx(0.5 * 0.01 * 3.0**2, abs=1e-12)


def test_bad_drive_and_derivative_inputs_are_refused_by_name():
    """Out-of-range drive keys name the key and range; a derivative without its input, out of range,
    or ramping the input out of its range within a step is an InputError naming it, with the
    simulation unchanged."""
    with pytest.raises(cable_core.ScenarioError, match=r"winch.max_acceleration.*\[0, 100\]"):
        small(**{"winch.max_acceleration": -1.0})
    with pytest.raises(cable_core.ScenarioError, match=r"winch.time_constant.*\[0, 100\]"):
        small(**{"winch.time_constant": math.inf})
    sim = cable_core.Simulation(small())
    with pytest.raises(cable_core.InputError, match="payout_rate_derivative: needs payout_rate"):
        sim.set_inputs(payout_rate_derivative=0.1)
    with pytest.raises(cable_core.InputError, match=r"payout_rate_derivative.*\[-1000, 1000\] m/s\^2"):
        sim.set_inputs(payout_rate=0.0, payout_rate_derivative=2e3)
    sim.set_inputs(payout_rate=19.0, payout_rate_derivative=2.0)
    before = sim.get_state()
    with pytest.raises(cable_core.InputError, match=r"payout_rate_derivative: takes payout_rate to 21"):
        sim.step(1.0)
    assert sim.get_state() == before
    sim.step(0.4)                                   # 19.8 m/s: still in range
    assert sim.outputs()["payout_rate"] == pytest.approx(19.8)


def test_reel_in_limit_is_an_error_for_the_command_and_a_brake_for_the_drive():
    """Reeling in towards winch.min_length (59 m of 60): a command that reels in past it raises
    ReelInLimitError with the state kept; once the command stops reeling in, the drive (still at
    -1 m/s, 2 s from rest at 0.5 m/s^2) would run on past the limit: the winch brakes to rest
    instead (rate 0 at once), above the limit, and stays there."""
    sim = cable_core.Simulation(small(**{"winch.min_length": 59.0, "winch.time_constant": 0.0}))
    sim.set_inputs(payout_rate=-1.0)
    with pytest.raises(cable_core.ReelInLimitError):
        for _ in range(40):
            sim.step(0.1)
    assert sim.payout_rate_actual == -1.0 and sim.outputs()["cable_length"] >= 59.0
    sim.set_inputs(payout_rate=0.0)
    sim.step(0.1)
    assert sim.payout_rate_actual == 0.0
    length = sim.outputs()["cable_length"]
    assert 59.0 <= length < 59.0 + 0.1
    sim.step(1.0)
    assert sim.outputs()["cable_length"] == length
