"""Payout and reel-in (the paper's Section 5): length and mass bookkeeping, re-meshing without
tension spikes, a round trip, and the minimum-length guard."""
import numpy as np
import pytest

import cable_core
from support import wet_weight_per_length


def hanging(schedule, **over):
    """The paper's 60 m cable with its 1200 N body hanging below a ship at rest (5 m elements); the
    winch drive off, so the schedule is the actual payout rate (the drive: tests/test_winch.py)."""
    return cable_core.load_scenario("scenarios/paper_release_1p543.toml", overrides={
        "top.velocity_schedule": [], "winch.payout_schedule": schedule, "solver.output_interval": 0.25,
        "winch.max_acceleration": 0.0, **over})


def schedule_integral(schedule, t):
    """Integral (m) of a piecewise-linear rate schedule from 0 to t, by fine trapezoids."""
    rows = np.array(schedule, dtype=float)
    ts = np.linspace(0.0, t, 200001)
    rate = np.interp(ts, rows[:, 0], rows[:, 1])
    return float(np.sum(0.5 * (rate[1:] + rate[:-1]) * np.diff(ts)))


def test_length_and_mass_follow_the_paid_out_cable():
    """Ramp to 1 m/s over 1-3 s, hold, ramp down over 20-22 s: the length is L0 plus the integral of
    the rate (19 m) at every output time, the mass is mass_per_length times it, and a node has been
    inserted each time the first element outgrew 1.5 nominal lengths."""
    schedule = [[0, 0.0], [1, 0.0], [3, 1.0], [20, 1.0], [22, 0.0]]
    sim = cable_core.Simulation(hanging(schedule))
    res = sim.run(25.0)
    expected = np.array([60.0 + schedule_integral(schedule, t) for t in res.time])
    np.testing.assert_allclose(res.outputs["cable_length"], expected, atol=1e-9)
    assert sim.model.cable_mass() == pytest.approx(1.0 * (60.0 + 19.0), rel=1e-12)
    # 60 m in 12 elements; the first element grows from 5 m and splits off a 5 m element each time it
    # passes 7.5 m: at 2.5, 7.5, 12.5 and 17.5 m paid out
    assert res.outputs["n_nodes"][-1] == 13 + 4
    assert sim.model.L[0] == pytest.approx(4.0)
    assert np.all(sim.model.L[1:] == pytest.approx(5.0))


def test_remeshing_makes_no_tension_spike():
    """Slow payout (ramp to 0.2 m/s over 20 s) below a hanging body, two node insertions: after the
    ramp the top tension follows the quasi-static T0 + w * paid length up to a constant offset (the
    drag of the descending line and body, about -5 N), varying by less than 0.1 % of T0 through the
    insertions (measured 0.04 %); no output-to-output jump exceeds 0.25 % of T0 (measured 0.17 %).
    Before the inserted node took the material velocity (winch velocity + payout along the tangent)
    the insertions rang the axial mode at +-100 N."""
    sc = hanging([[0, 0.0], [20, 0.2]])
    res = cable_core.Simulation(sc).run(60.0)
    T, t = res.outputs["tension_top"], res.time
    T0 = T[0]
    deviation = T - (T0 + wet_weight_per_length(sc) * (res.outputs["cable_length"] - 60.0))
    assert res.outputs["n_nodes"][-1] == 15
    after_ramp = deviation[t > 25.0]
    assert after_ramp.max() - after_ramp.min() < 1e-3 * T0
    assert np.abs(np.diff(T)).max() < 2.5e-3 * T0


def towed_payout(dt, compiled):
    """A 30 m line (six 5 m elements) with the paper's 1200 N body, towed at 1.543 m/s (in the ship's
    frame: a current past the fixed tow point, so the run starts in its steady state), paying out from
    rest to 1 m/s over 0-0.5 s (drive off); the first node is inserted at 2.75 s. Returns the time
    (s), top tension (N) and node count after every step of dt s up to 3.5 s, on the compiled kernel
    or the numpy reference (both re-mesh through payout.change_length)."""
    sc = cable_core.load_scenario("scenarios/paper_release_1p543.toml", overrides={
        "top.velocity_schedule": [], "environment.current": [-1.543, 0.0, 0.0], "initial.with_current": True,
        "cable.length": 30.0, "cable.elements": 6, "winch.payout_schedule": [[0.0, 0.0], [0.5, 1.0]],
        "winch.max_acceleration": 0.0, "solver.dt": dt})
    sim = cable_core.Simulation(sc, compiled=compiled)
    rows = []
    while sim.time < 3.5 - 1e-9:
        sim.step(dt)
        o = sim.outputs()
        rows.append((sim.time, o["tension_top"], o["n_nodes"]))
    return np.array(rows).T


@pytest.mark.parametrize("dt, compiled", [(0.005, True), (0.02, True), (0.02, False)])
def test_node_insertion_in_a_tow_makes_no_tension_blip(dt, compiled):
    """Paying out steadily in a steady tow, the top tension varies smoothly (by < 0.05 N per 5 ms step
    away from the insertion): across the node insertion no step changes it by more than 1 % of T
    (measured 0.29 % at both steps and on both paths, a step of the tension level as element 1 goes from
    7.5 m to 2.5 m, not a transient: it does not grow as the step shrinks). The inserted node used to
    sit at the geometric place 1 - nominal / L_1 on the spline, where |r'| is not uniform: the pieces'
    strains differed by ~4e-5 (800 N at EA = 2e7 N) and the next step snapped them back, a blip that
    grew as the step shrank (98 N at 50 ms, 330 N at 20 ms, 700-1500 N at 5 ms, 1800 N at 2.5 ms)."""
    t, T, n = towed_payout(dt, compiled)
    k = np.flatnonzero(np.diff(n))[0] + 1
    assert t[k] == pytest.approx(2.75, abs=0.02)
    near = (t > t[k] - 0.1) & (t < t[k] + 0.5)
    assert np.abs(np.diff(T[near])).max() < 0.01 * T[k - 1]


def test_payout_then_reel_in_round_trip():
    """Pay out 20 m at 1 m/s, hold, reel the same 20 m back in, settle: length and node count return
    exactly, and the top tension returns to its static value within 0.1 %."""
    schedule = [[0, 0.0], [1, 1.0], [20, 1.0], [21, 0.0], [30, 0.0], [31, -1.0], [50, -1.0], [51, 0.0]]
    sim = cable_core.Simulation(hanging(schedule))
    T0 = sim.outputs()["tension_top"]
    peak_nodes = 0
    while sim.time < 90.0 - 1e-9:
        sim.step(1.0)
        peak_nodes = max(peak_nodes, sim.outputs()["n_nodes"])
    o = sim.outputs()
    assert peak_nodes > 13
    assert o["cable_length"] == pytest.approx(60.0, abs=1e-9)
    assert o["n_nodes"] == 13
    assert o["tension_top"] == pytest.approx(T0, rel=1e-3)


def test_reel_in_below_minimum_length_is_refused():
    """Reel in at 1 m/s with winch.min_length = 50 m: ReelInLimitError at t ~ 10 s naming the key,
    and the simulation stays at its last good state (length >= 50 m, finite)."""
    sim = cable_core.Simulation(hanging([[0, -1.0]], **{"winch.min_length": 50.0}))
    with pytest.raises(cable_core.ReelInLimitError, match="winch.min_length") as info:
        sim.step(20.0)
    assert info.value.time == pytest.approx(10.0, abs=0.06)
    assert sim.outputs()["cable_length"] >= 50.0
    assert np.all(np.isfinite(sim.node_positions()))
