"""Slack, compression and snap loads (issue 9): the tension-only axial law, snap loads against energy
balances, the shipped slack scenarios, the slack outputs, and the statics of every scenario on the numba
and numpy paths."""
from pathlib import Path

import numpy as np
import pytest

import cable_core
from cable_core.axial import NEWTON_SLOPE_FLOOR, axial_energy, axial_force, axial_tension
from cable_core.model import CableModel
from support import G, RHO_W, outputs_gap, restart_at_rest, scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
SLACK_SCENARIOS = sorted((ROOT / "scenarios").glob("slack_*.toml"))


# --------------------------------------------------------------------------- the law
def test_axial_law_is_tension_only_exact_outside_its_band_and_c1():
    """T = 0 for strain <= 0 and EA*strain for strain >= width, never negative, below EA*strain by at
    most 4/27 EA width in the band; the slope is the derivative of T (central differences, 1e-6
    relative) and continuous; the energy's derivative is T; 'elastic' (width 0) is linear."""
    EA, w = 2e7, 1e-5
    eps = np.linspace(-3 * w, 4 * w, 7001)
    T, slope = axial_tension(eps, EA, w)
    assert np.all(T >= 0.0) and np.all(T[eps <= 0] == 0.0)
    np.testing.assert_allclose(T[eps >= w], EA * eps[eps >= w], rtol=1e-12)
    band = (eps > 0) & (eps < w)
    assert np.max(EA * eps[band] - T[band]) == pytest.approx(4 / 27 * EA * w, rel=1e-3)
    h = 1e-3 * w
    fd = (axial_tension(eps + h, EA, w)[0] - axial_tension(eps - h, EA, w)[0]) / (2 * h)
    smooth = (np.abs(eps) > 2 * h) & (np.abs(eps - w) > 2 * h)     # the second derivative jumps at the joints
    np.testing.assert_allclose(np.maximum(fd, NEWTON_SLOPE_FLOOR * EA)[smooth], slope[smooth], rtol=1e-6,
                               atol=1e-6 * EA)
    assert np.max(np.abs(np.diff(slope))) < 1e-2 * EA                       # no jump in the slope
    energy_fd = (axial_energy(eps + h, EA, w) - axial_energy(eps - h, EA, w)) / (2 * h)
    np.testing.assert_allclose(energy_fd, T, rtol=1e-6, atol=1e-6 * EA * w)
    T_el, slope_el = axial_tension(eps, EA, 0.0)
    np.testing.assert_allclose(T_el, EA * eps)
    np.testing.assert_allclose(slope_el, EA)


def test_damped_law_is_kelvin_voigt_when_taut_and_never_pushes():
    """With damping c: a taut element carries EA eps + c eps_dot exactly, a retracting one goes to
    zero, never below."""
    EA, w, c = 2e7, 1e-5, 5e4
    T, _, dT_drate = axial_force(np.array([1e-3, 1e-3, 0.0]), np.array([0.1, -1e3, -5.0]), EA, w, c)
    assert T[0] == pytest.approx(EA * 1e-3 + c * 0.1, rel=1e-12)
    assert T[1] == 0.0 and T[2] == 0.0
    assert dT_drate[0] == pytest.approx(c, rel=1e-12)


# --------------------------------------------------------------------------- snap loads
W_BODY, M_BODY, L_LINE, EA_LINE = 500.0, 100.0, 10.0, 1e5     # N, kg, m, N: k = EA / L = 1e4 N/m
# line diameter (m) that gives the 0.01 kg/m line the body's W/M in water: both fall alike while slack
D_LINE = float(np.sqrt(4.0 / np.pi * 0.01 * (1.0 - W_BODY / M_BODY / G) / RHO_W))


def drop_case(compression="none", elements=10, dt=0.002):
    """A 100 kg body (500 N in water, no drag) on a light 10 m line (0.1 kg in all, no drag, no added
    mass, falling like the body when slack) under a fixed top; the line starts straight and vertical.
    The default axial damping (critical for each element's own axial mode, which keeps the light
    line's nodes from rattling) is 0.3 % of critical for the body's bounce on the line: the undamped
    references hold to about that."""
    return scenario(cable={"length": L_LINE, "diameter": D_LINE, "mass_per_length": 0.01, "EA": EA_LINE,
                           "EI": 1e-4, "elements": elements, "cd_normal": 0.0, "cd_tangential": 0.0,
                           "ca_normal": 0.0, "compression": compression},
                    top={"type": "fixed", "position": [0, 0, 0]}, bottom={"type": "body"},
                    body={"mass": M_BODY, "wet_weight": W_BODY, "drag_model": "none"},
                    initial={"method": "straight"}, solver={"dt": dt, "rho_inf": 0.9})


def dropped(sc, height):
    """The Simulation of ``sc`` with its line shortened by ``height`` (m) along the vertical: the body
    at rest ``height`` above the point where the line becomes taut, the line slack (or, elastic,
    compressed)."""
    sim = cable_core.Simulation(sc)
    q = sim.state.q.copy()
    s = np.concatenate([[0.0], np.cumsum(sim.model.L)])
    q[:, 2] = -(L_LINE - height) / L_LINE * s            # the unstretched line, evenly shortened
    restart_at_rest(sim, q)
    return sim


def drop_peak(sc, height, duration):
    """Peak top tension (N) and the times (s) of the local tension maxima of a drop."""
    sim = dropped(sc, height)
    t, T = [], []
    while sim.time < duration - 1e-9:
        sim.step(sc.solver.dt)
        t.append(sim.time)
        T.append(sim.outputs()["tension_top"])
    t, T = np.array(t), np.array(T)
    peaks = np.flatnonzero((T[1:-1] > T[:-2]) & (T[1:-1] >= T[2:]) & (T[1:-1] > W_BODY)) + 1
    return T.max(), t[peaks]


def test_drop_onto_a_slack_line_meets_the_energy_balance():
    """A mass dropping h = 0.5 m onto a slack light line: T_max = W + sqrt(W^2 + 2 W k h) (energy:
    W (h + d) = k d^2 / 2), 2791 N. 1 % covers the line's mass (1e-3 of the body's), its damping (0.3 %
    of critical for the bounce), the peak sampled at 2 ms steps (rel. (w dt)^2 / 8 = 5e-5) and
    generalized-alpha's damping at w dt = 0.02 (measured -0.5 %). Allowed to push, the compressed line (5 % short) springs the body down: the peak is then
    far off, so the test fails if compression comes back."""
    k, h = EA_LINE / L_LINE, 0.5
    expected = W_BODY + np.sqrt(W_BODY**2 + 2 * W_BODY * k * h)
    peak, _ = drop_peak(drop_case(), h, 0.9)
    assert peak == pytest.approx(expected, rel=1e-2)
    peak_elastic, _ = drop_peak(drop_case("elastic"), h, 0.9)
    assert abs(peak_elastic / expected - 1.0) > 0.2


def test_rebound_period_and_height():
    """The body bounces: it is caught, thrown back up at its impact speed v0 = sqrt(2 g h)
    (g = W/M), flies 2 v0 / g and is caught again. Time between the first two tension peaks: the
    contact's (2/w)(pi - atan(v0 w / g)) minus the rise to the peak, plus the flight, i.e. exactly one
    bounce period t_c + 2 v0 / g (w = sqrt(k / M)); 2 % (measured -1.0 %: the line's damping, 0.3 % of
    critical, takes about 2 % of the energy in each contact, and the rebound is that much lower). The
    second peak equals the first within 2 %."""
    k, h, g = EA_LINE / L_LINE, 0.5, W_BODY / M_BODY
    w, v0 = np.sqrt(k / M_BODY), np.sqrt(2 * g * h)
    period = (2 / w) * (np.pi - np.arctan(v0 * w / g)) + 2 * v0 / g
    sc = drop_case()
    sim = dropped(sc, h)
    t, T = [], []
    while sim.time < 2.6:
        sim.step(sc.solver.dt)
        t.append(sim.time)
        T.append(sim.outputs()["tension_top"])
    t, T = np.array(t), np.array(T)
    peaks = np.flatnonzero((T[1:-1] > T[:-2]) & (T[1:-1] >= T[2:]) & (T[1:-1] > 2 * W_BODY)) + 1
    assert len(peaks) >= 2
    assert t[peaks[1]] - t[peaks[0]] == pytest.approx(period, rel=2e-2)
    assert T[peaks[1]] == pytest.approx(T[peaks[0]], rel=2e-2)
    assert len(sim.slack_events) >= 2 and sim.slack_events[0]["snap_tension"] == pytest.approx(
        T[peaks[0]], rel=1e-9)


def test_snap_peak_converges_with_time_step_and_mesh():
    """The drop's peak converges as the step shrinks: steps of 50, 20, 8 and 1 ms (the snap step
    halved down to 1/16 of them, where that reaches the elements' 2 ms axial period: not at 50 ms)
    give peaks within 3.5 %, 0.6 % and 0.1 % of the 1 ms one (measured -1.92 %, -0.43 %, -0.013 %). The
    20 and 8 ms peaks come from halved steps, and which steps are halved is a discrete decision (the snap
    check at each halved step's end) that any perturbation can flip: over 25 values of newton_tol from
    1e-6 to 1e-14 they scatter by -0.44..+0.40 % and -0.07..+0.05 % (53-94 and 95-128 retried steps),
    without settling as the tolerance tightens (1e-14: +0.08 %, -0.001 %), while the 50 and 1 ms peaks,
    never halved, do not move (< 1e-3 %). A tight newton_tol pinned here would not narrow that, so the
    bounds cover the scatter: 0.6 % and 0.1 % (0.05 % had held only at the default newton_tol).
    With 5, 10 and 20 elements the
    peak approaches the energy balance at first order (measured -1.0, -0.50, -0.24 %): the default
    damping is critical for each element, so its share of the bounce's damping halves with the
    element length; each halving must at least divide the error by 1.7."""
    k, h = EA_LINE / L_LINE, 0.5
    expected = W_BODY + np.sqrt(W_BODY**2 + 2 * W_BODY * k * h)
    peaks = np.array([drop_peak(drop_case(dt=dt), h, 0.9)[0] for dt in (0.05, 0.02, 0.008, 0.001)])
    errors = np.abs(peaks[:-1] / peaks[-1] - 1.0)
    assert np.all(errors < [3.5e-2, 6e-3, 1e-3]), errors
    meshes = np.array([drop_peak(drop_case(elements=n), h, 0.9)[0] for n in (5, 10, 20)])
    mesh_errors = np.abs(meshes / expected - 1.0)
    assert np.all(mesh_errors[1:] * 1.7 <= mesh_errors[:-1]) and mesh_errors[-1] < 3e-3, mesh_errors


def test_a_snap_the_halved_steps_cannot_follow_is_not_halved():
    """The paper's flume on 2 elements at 0.1 s: the 3 kn current's start rings the unresolved axial
    mode (the sinker on 1.83 m elements, axial period 2.7 ms) and an element goes slack once. Steps
    halved to 6.25 ms still cannot follow that snap; halving them only changed the step size and rang
    the mode on (12 slack events in 3 s, peaks of 442 N). They are accepted unhalved: no rejected
    step, and the peak top tension within 5 % of a 20-element run at 5 ms, which never goes slack
    (15.75 N; measured +2.0 %). That snaps the halvings do reach are still halved is the drop's
    convergence test above (without halving its 8 ms peak is 3 % off)."""
    path = ROOT / "scenarios" / "paper_flume.toml"
    peaks = []
    for elements, dt in ((2, 0.1), (20, 0.005)):
        sc = cable_core.load_scenario(path, overrides=[f"cable.elements={elements}", f"solver.dt={dt}",
                                                       "solver.output_interval=0.1"])
        sim = cable_core.Simulation(sc)
        sim.run(3.0)
        peaks.append(sim.extremes["tension_top"]["max"])
        if elements == 2:
            assert sim.work["rejected_steps"] == 0 and len(sim.slack_events) <= 1
        else:
            assert not sim.slack_events
    assert peaks[0] == pytest.approx(peaks[1], rel=5e-2)


# --------------------------------------------------------------------------- the slack scenarios
def run_watching_the_ship(path, overrides=(), duration=None):
    """Run a scenario step by step; returns the simulation and the most negative force on the top end
    along the cable's direction there (N; negative = the cable pushes on the ship)."""
    sc = cable_core.load_scenario(path, overrides=list(overrides))
    sim = cable_core.Simulation(sc)
    worst = np.inf
    end = sc.solver.t_start + (duration or sc.solver.duration)
    while sim.time < end - 1e-9:
        sim.step(sc.solver.dt)
        o = sim.outputs()
        pull = np.dot([o["force_top_x"], o["force_top_y"], o["force_top_z"]], sim.node_tangents()[0])
        worst = min(worst, pull)
        assert np.all(np.isfinite(sim.state.q)) and np.isfinite(o["tension_top"])
    return sim, worst


def euler_load(sc) -> float:
    """pi^2 EI / L_e^2 of the nominal element (N): the compression an element's bending can carry."""
    return np.pi**2 * sc.cable.EI / sc.winch.element_length**2


@pytest.mark.parametrize("path", SLACK_SCENARIOS, ids=lambda p: p.stem)
def test_slack_scenarios_run_through_and_the_cable_never_pushes(path):
    """Each slack case runs to its end (no divergence, no NaN), goes slack at least once, and the force
    on the ship along the cable never points away from it by more than what bending can carry: the
    Euler load of one element plus 50 N for the spline's coupling of the nodal forces (measured: at
    most 40 N on the fast payout, 11 N in the loop; with compression allowed the payout case pushed
    with 7.8 kN and the issue measured up to 200 kN)."""
    sim, worst = run_watching_the_ship(path)
    assert sim.slack_events, "the case never went slack"
    assert worst >= -(euler_load(sim.scenario) + 50.0), worst
    assert sim.extremes["tension_min"]["min"] >= 0.0


def test_allowing_compression_makes_the_fast_payout_push_on_the_ship():
    """The same fast payout with cable.compression = 'elastic' (the old law) pushes on the ship with
    hundreds of newtons (measured 389 N), several times the check above's allowance (58 N): that check
    would fail if compression came back. (It pushed with 5.5 kN while node insertions split the first
    element at its geometric place, which compressed one piece: docs/performance.md, "The tension blip at a node insertion".)"""
    _, worst = run_watching_the_ship(ROOT / "scenarios" / "slack_fast_payout.toml",
                                     ["cable.compression=elastic"], duration=80.0)
    assert worst < -200.0


# --------------------------------------------------------------------------- outputs
def test_slack_outputs_measure_the_unstretched_elements():
    """A line hanging at rest is taut; compress its lower half and slack_length is that half (m),
    slack_fraction 0.5 and the minimum tension (0) lies in it; the event log opens at once."""
    sc = drop_case()
    sim = cable_core.Simulation(sc)
    o = sim.outputs()
    assert o["slack_length"] == 0.0 and o["slack_fraction"] == 0.0
    q = sim.state.q
    half = sim.model.n_nodes // 2
    q[half:, 2] = q[half, 2] + 0.9 * (q[half:, 2] - q[half, 2])
    sim._cache_key = None
    o = sim.outputs()
    assert o["slack_length"] == pytest.approx(L_LINE / 2, rel=1e-12)
    assert o["slack_fraction"] == pytest.approx(0.5, rel=1e-12)
    assert o["tension_min"] == 0.0 and o["tension_min_s"] > L_LINE / 2
    sim.step(sc.solver.dt)
    assert sim.slack_events and sim.slack_events[0]["end"] is None


# --------------------------------------------------------------------------- one physics, two paths
@pytest.mark.skipif(not cable_core.model.kernels.ENABLED, reason="numba kernel not available")
@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_kernel_and_numpy_statics_agree_on_every_scenario(path):
    """The static initial condition of every shipped scenario solved on the numba kernel and on numpy
    (test_kernels compares the dynamic steps from one shared state, not the statics): the same Newton
    or relaxation path (iteration count), positions to 1e-12 of the cable length and every output to
    1e-6 of max(|value|, 1 N or 1 m) (support.outputs_gap). The paths differ by round-off only: measured
    3e-16 L, and at most 7e-9 of that output scale (rov_touchdown; a tension is EA times a strain, so
    round-off in the positions reaches it amplified by EA)."""
    sc = cable_core.load_scenario(path)
    a, b = (cable_core.solve_static(sc, CableModel(sc, compiled=flag)) for flag in (True, False))
    assert a.iterations == b.iterations
    assert np.abs(a.positions - b.positions).max() <= 1e-12 * sc.cable.length
    gap, name = outputs_gap(a.outputs, b.outputs)
    assert gap <= 1e-6, name


@pytest.mark.parametrize("compiled", [True, False])
def test_gravity_free_static_with_a_free_bottom(compiled):
    """A cable with no gravity, no current and a free bottom is at rest in its straight start: zero
    tension, slack everywhere on both paths (the kernel once failed with 'residual 0 N')."""
    sc = scenario(cable={"length": 10.0, "diameter": 0.01, "mass_per_length": 0.3, "EA": 1e5, "EI": 1.0,
                         "elements": 5},
                  top={"type": "fixed", "position": [0, 0, 0]}, bottom={"type": "free"},
                  environment={"gravity": 0.0}, initial={"direction": [1.0, 0.0, 0.0]})
    st = cable_core.solve_static(sc, CableModel(sc, compiled=compiled))
    np.testing.assert_allclose(st.positions[:, 0], np.linspace(0.0, 10.0, 6), atol=1e-9)
    assert np.all(st.tension == 0.0) and st.outputs["slack_fraction"] == 1.0
