"""Dynamics against analytic solutions and conservation laws, the two integrators against each other,
robustness (slack cable, divergence) and state save / restore."""
import numpy as np
import pytest
from scipy.special import j0, jn_zeros

import cable_core
from cable_core.integrators import GeneralizedAlpha, StepFailure
from cable_core.simulation import MAX_STEP_HALVINGS
from support import linear_modes, release_case, restart_at_rest, scenario, wet_weight_per_length

# --------------------------------------------------------------------------- hanging chain
CHAIN_L = 10.0


def chain_case(elements, **solver):
    return scenario(cable={"length": CHAIN_L, "diameter": 0.02, "mass_per_length": 2.0, "EA": 1e7, "EI": 0.0,
                           "elements": elements, "cd_normal": 0.0, "cd_tangential": 0.0, "ca_normal": 0.0},
                    top={"type": "fixed", "position": [0, 0, 0]},
                    bottom={"type": "free"},
                    environment={"water_density": 1000.0},
                    solver=solver)


def chain_exact(sc, n):
    """omega_n = (j_{0,n} / 2) sqrt(g_eff / L), g_eff = wet weight / mass per length."""
    g_eff = wet_weight_per_length(sc) / sc.cable.mass_per_length
    return jn_zeros(0, n) / 2.0 * np.sqrt(g_eff / CHAIN_L)


@pytest.mark.parametrize("elements, tols", [(10, (1e-4, 1e-3, 1e-2)), (20, (5e-5, 1e-4, 5e-4))])
def test_hanging_chain_frequencies(elements, tols):
    """First three pendulum modes of a hanging chain (Bessel J0 zeros). Tolerances from the measured
    errors (10 elements: 1e-5, 9e-5, 6.0e-3; 20: 1.5e-5, 1.9e-5, 9.4e-5) with margin: the consistent
    spline mass converges as h^4, a lumped mass gave 0.5 %, 5.6 % and 10 % with 10 elements."""
    sc = chain_case(elements)
    err = linear_modes(sc, component=0, n_modes=3) / chain_exact(sc, 3) - 1.0
    assert np.all(np.abs(err) < np.array(tols)), err


def test_hanging_chain_swings_at_its_fundamental_in_time():
    """End-to-end: released from a small displacement shaped as the first mode, the free end swings
    at omega_1 (zero crossings over 3 periods, implicit integrator without numerical damping);
    0.3 % covers the 10-element discretisation and the period estimate from 0.01 s steps."""
    sc = chain_case(10, integrator="implicit", rho_inf=1.0, dt=0.01)
    w1 = chain_exact(sc, 1)[0]
    sim = cable_core.Simulation(sc)
    s = np.concatenate([[0.0], np.cumsum(sim.model.L)])
    sim.state.q[:, 0] = 0.02 * j0(jn_zeros(0, 1)[0] * np.sqrt((CHAIN_L - s) / CHAIN_L))
    sim.state.q[0, 0] = 0.0
    period = 2 * np.pi / w1
    xs, ts = [], []
    while sim.time < 3.2 * period:
        sim.step(0.01)
        xs.append(sim.state.q[-1, 0])
        ts.append(sim.time)
    xs, ts = np.array(xs), np.array(ts)
    i = np.where(np.sign(xs[1:]) != np.sign(xs[:-1]))[0]
    crossings = ts[i] - xs[i] * (ts[i + 1] - ts[i]) / (xs[i + 1] - xs[i])
    measured = 2.0 * np.mean(np.diff(crossings))
    assert measured == pytest.approx(period, rel=3e-3)


# --------------------------------------------------------------------------- taut string
def test_taut_string_frequencies_with_bending_correction():
    """Pinned-pinned pre-tensioned beam-string, no gravity: omega_n = k_n sqrt((T + EI k_n^2) / mu')
    with k_n = n pi / l on the stretched length l and mass per stretched length mu' (string waves plus
    the bending correction, 1 % / 4 % / 8 % here). 8 elements: within 0.1 %, 0.3 %, 1.5 %."""
    L, mu, EA, T, EI = 10.0, 1.0, 1e6, 1000.0, 200.0
    eps = T / EA
    sc = scenario(cable={"length": L, "diameter": 0.02, "mass_per_length": mu, "EA": EA, "EI": EI,
                         "elements": 8, "cd_normal": 0.0, "cd_tangential": 0.0, "ca_normal": 0.0},
                  top={"type": "fixed", "position": [0, 0, 0]},
                  bottom={"type": "fixed", "position": [L * (1 + eps), 0, 0]},
                  environment={"gravity": 0.0})
    measured = linear_modes(sc, component=1, n_modes=3)
    ell, mu_s = L * (1 + eps), mu / (1 + eps)
    k = np.arange(1, 4) * np.pi / ell
    exact = k * np.sqrt((T + EI * k**2) / mu_s)
    string_only = k * np.sqrt(T / mu_s)
    assert np.all(exact / string_only - 1 > 0.009)          # the bending correction is material here
    err = np.abs(measured / exact - 1)
    assert np.all(err < [1e-3, 3e-3, 1.5e-2]), err


# --------------------------------------------------------------------------- sinking cable
def sinking_case():
    return scenario(cable={"length": 20.0, "diameter": 0.03, "mass_per_length": 3.0, "EA": 1e6, "EI": 1.0,
                           "elements": 4, "cd_normal": 1.2, "cd_tangential": 0.0, "ca_normal": 1.0},
                    top={"type": "free"}, bottom={"type": "free"},
                    initial={"method": "straight", "direction": [1, 0, 0]},
                    solver={"dt": 0.002})


def test_sinking_cable_added_mass_and_terminal_velocity():
    """A horizontal cable released broadside in still water: initial acceleration w / (m + Ca rho A)
    (added mass; drag is still zero), then terminal velocity sqrt(2 w / (rho d Cdn)) (drag).
    1 %: the first 0.02 s already include a little drag (v / v_t ~ 1 %... its effect on a is ~ 1e-4).
    (A free cable starts at z = 0, the waterline: it is lowered 10 m into the water first.)"""
    sc = sinking_case()
    c, rho = sc.cable, sc.environment.water_density
    w = wet_weight_per_length(sc)
    area = np.pi * c.diameter**2 / 4
    a0 = w / (c.mass_per_length + c.ca_normal * rho * area)
    v_t = np.sqrt(2 * w / (rho * c.diameter * c.cd_normal))
    sim = cable_core.Simulation(sc)
    restart_at_rest(sim, sim.state.q - [0.0, 0.0, 10.0])
    sim.step(0.02)
    assert -sim.state.v[:, 2].mean() / 0.02 == pytest.approx(a0, rel=1e-2)
    sim.step(30.0 * v_t / a0)       # thirty time constants
    np.testing.assert_allclose(-sim.state.v[:, 2], v_t, rtol=1e-3)


# --------------------------------------------------------------------------- energy
def swinging_chain(integrator, dt, rho_inf=1.0):
    return scenario(cable={"length": 10.0, "diameter": 0.02, "mass_per_length": 2.0, "EA": 1e5, "EI": 1.0,
                           "elements": 10, "cd_normal": 0.0, "cd_tangential": 0.0, "ca_normal": 0.0},
                    top={"type": "fixed", "position": [0, 0, 0]},
                    bottom={"type": "free"},
                    environment={"water_density": 1000.0},
                    initial={"method": "straight", "direction": [0.5, 0.0, -0.8660254]},
                    solver={"integrator": integrator, "dt": dt, "rho_inf": rho_inf})


def energy_history(sc, duration, every):
    sim = cable_core.Simulation(sc)
    m = sim.model
    out = []
    while sim.time < duration - 1e-9:
        sim.step(every)
        out.append(m.kinetic_energy(sim.state.q, sim.state.v) + m.potential_energy(sim.state.q))
    e0 = m.kinetic_energy(cable_core.Simulation(sc).state.q, 0 * sim.state.v) + m.potential_energy(
        cable_core.Simulation(sc).state.q)
    return e0, np.array(out), sim


@pytest.mark.parametrize("integrator, dt, tol", [("rk4", 1e-3, 1e-4), ("implicit", 2e-3, 3e-3)])
def test_energy_is_conserved_without_drag(integrator, dt, tol):
    """A chain released 30 deg from vertical swings with no drag: kinetic + strain + gravity energy
    stays constant. The tolerance is relative to the potential energy released at the bottom of the
    swing. RK4 (1 ms): measured drift ~1e-6. Generalized-alpha with rho_inf = 1 (the trapezoidal rule,
    energy-conserving only for linear problems): measured ~1e-3."""
    e0, e, sim = energy_history(swinging_chain(integrator, dt), 1.5, 0.05)
    released = e0 - sim.model.potential_energy(cable_core.solve_static(chain_case(10)).positions)
    assert released > 0
    assert np.abs(e - e0).max() < tol * released


def test_numerical_damping_only_removes_energy():
    """With rho_inf = 0.5 the implicit integrator damps the high axial modes: energy never grows."""
    e0, e, _ = energy_history(swinging_chain("implicit", 0.01, rho_inf=0.5), 1.5, 0.05)
    assert e.max() <= e0 * (1 + 1e-9) + 1e-9


# --------------------------------------------------------------------------- integrators agree
def soft_tow(integrator, dt):
    return scenario(cable={"length": 60.0, "diameter": 0.02, "mass_per_length": 1.0, "EA": 1e5, "EI": 20.0,
                           "elements": 6, "cd_normal": 1.5, "cd_tangential": 0.03},
                    top={"type": "prescribed", "position": [0, 0, 0],
                         "velocity_schedule": [[0, 0, 0, 0], [5, 1.5, 0, 0]]},
                    bottom={"type": "body"},
                    body={"mass": 200.0, "wet_weight": 1200.0, "cda": 0.21},
                    solver={"integrator": integrator, "dt": dt, "output_interval": 0.1})


def test_implicit_and_explicit_integrators_agree():
    """The ship accelerates from rest and tows for 10 s: RK4 at 5 ms and generalized-alpha at 20 ms
    give the same top tension within 0.1 % and body position within 1 mm (measured 0.03 % and
    0.1 mm; generalized-alpha damps the axial ringing a little, RK4 not at all)."""
    a = cable_core.Simulation(soft_tow("rk4", 0.005)).run(10.0).outputs
    b = cable_core.Simulation(soft_tow("implicit", 0.02)).run(10.0).outputs
    assert np.abs(a["tension_top"] - b["tension_top"]).max() < 1e-3 * a["tension_top"].max()
    assert np.abs(a["body_depth"] - b["body_depth"]).max() < 1e-3
    assert np.abs(a["layback"] - b["layback"]).max() < 1e-3
    assert a["layback"][-1] > 5.0          # the case does move


def test_newton_stop_leaves_less_than_its_tolerance():
    """Each of 40 implicit steps of the mooring case (impulsive start, 0.5 s steps, 4 elements), taken
    from the same state once with the default newton_tol = 1e-6 and once converged to 1e-13: the
    accepted positions differ by less than newton_tol x cable length (0.1 mm), the bound the stop
    criterion promises (the last correction, or its contraction-rate estimate, below it), and the top
    tension of this stiff line (EA = 7.5e7 N) by less than 0.1 %. Measured: 1.3e-5 m at worst (0.13 of
    the bound) and 9e-5 of the tension."""
    sc = cable_core.load_scenario("scenarios/mooring_oscillating_fairlead.toml",
                                  overrides={"cable.elements": 4, "solver.dt": 0.5})
    sim = cable_core.Simulation(sc)
    default = sim.integrator
    tight = GeneralizedAlpha(sc.solver.rho_inf, 1e-13, 50)
    bound = sc.solver.newton_tol * sc.cable.length
    worst, worst_tension = 0.0, 0.0
    for _ in range(40):
        start = sim.checkpoint()
        sim.integrator = tight
        sim.step(0.5)
        q_tight, tension_tight = sim.state.q, sim.outputs()["tension_top"]
        sim.rollback(start)
        sim.integrator = default
        sim.step(0.5)
        worst = max(worst, np.abs(sim.state.q - q_tight).max())
        worst_tension = max(worst_tension, abs(sim.outputs()["tension_top"] / tension_tight - 1.0))
    assert worst < bound
    assert worst_tension < 1e-3


def test_first_iteration_springs_change_the_path_not_the_answer():
    """24 steps of 1 s of the mooring case on 4 elements (the benchmark's cheapest setting), each taken
    from the same state with the first Newton iteration's springs (elements taut at the start push back
    where the predictor compresses them), without them, and converged to 1e-13: with the springs every
    step stops within newton_tol x cable length (0.1 mm) of the tight answer, the bound the stop
    criterion promises (measured 9e-6 m at worst; without them 1.05e-4 m, the criterion's estimate
    just short once), in fewer iterations (measured 133 against 189: the predictor, centimetres off a
    line stretched by millimetres, leaves elements slack, and exact Newton throws the nodes metres)."""
    sc = cable_core.load_scenario("scenarios/mooring_oscillating_fairlead.toml",
                                  overrides={"cable.elements": 4, "solver.dt": 1.0})
    sim = cable_core.Simulation(sc)
    bound = sc.solver.newton_tol * sc.cable.length
    iterations = {}
    for _ in range(24):
        taut = sim._evaluation().tension > 0.0
        start = sim.checkpoint()
        sim.ends.advance(sim.time, 1.0)
        ends = (sim.ends.kinematics(sim.time + 1.0, sim.model.n_nodes),)
        tight = GeneralizedAlpha(sc.solver.rho_inf, 1e-13, 50).step(sim.model, sim.state, sim.time, 1.0, 0.0, ends,
                                                                    taut)
        for name, mask in (("springs", taut), ("none", None)):
            integrator = GeneralizedAlpha(sc.solver.rho_inf, sc.solver.newton_tol, sc.solver.max_newton_iterations)
            state = integrator.step(sim.model, sim.state, sim.time, 1.0, 0.0, ends, mask)
            iterations[name] = iterations.get(name, 0) + integrator.counters.newton_iterations
            if mask is not None:
                assert np.abs(state.q - tight.q).max() < bound
        sim.rollback(start)
        sim.step(1.0)
    assert iterations["springs"] < 0.8 * iterations["none"], iterations


def test_an_iteration_with_a_compressed_spring_does_not_end_newton():
    """Where the springs are compressed the first iteration solves other equations, so it cannot end
    the loop however small its correction: a mooring step (4 elements, 1 s, after 24 s) allowed one
    iteration at a tolerance of 1 m is refused although that correction is 6 cm (the predictor slackens
    an element), and accepted with a second, exact iteration."""
    sc = cable_core.load_scenario("scenarios/mooring_oscillating_fairlead.toml",
                                  overrides={"cable.elements": 4, "solver.dt": 1.0})
    sim = cable_core.Simulation(sc)
    sim.step(24.0)
    taut = sim._evaluation().tension > 0.0
    sim.ends.advance(sim.time, 1.0)
    ends = (sim.ends.kinematics(sim.time + 1.0, sim.model.n_nodes),)
    tolerance = 1e-2 * sc.cable.length
    with pytest.raises(StepFailure, match="did not converge in 1 iterations") as refused:
        GeneralizedAlpha(sc.solver.rho_inf, 1e-2, 1).step(sim.model, sim.state, sim.time, 1.0, 0.0, ends, taut)
    correction = float(refused.value.cause.split("last correction ")[1].split(" m")[0])
    assert correction < 0.1 * tolerance
    GeneralizedAlpha(sc.solver.rho_inf, 1e-2, 2).step(sim.model, sim.state, sim.time, 1.0, 0.0, ends, taut)


def test_no_stop_on_the_contraction_estimate_across_the_slack_kink():
    """The first 13 s of test_seabed's line lowered onto a flat bottom (10 elements, 0.05 s steps; its
    grounded part piles up slack), numpy path, every Jacobian evaluation of every step watched from
    outside the integrator: no step ends on the contraction estimate (its last correction, the
    accepted state minus the last iterate evaluated, larger than newton_tol x length) in an iteration
    whose evaluation has another set of taut elements than the one before (the correction before it
    crossed the tension-only law's kink, so the contraction measured over it says nothing: such a
    stop once left 2.2 kN of residual). Without the kink test in kernels._newton_test: 3 such stops by
    13 s (the first at 11.9 s; 105 in the case's 91 s)."""
    sc = scenario(cable={"length": 30.0, "diameter": 0.03, "mass_per_length": 3.0, "EA": 5e7, "EI": 10.0,
                         "elements": 10},
                  top={"type": "prescribed", "position": [0.0, 0.0, -5.0],
                       "velocity_schedule": [[0.0, 0.0, 0.0, 0.0], [2.0, 0.4, 0.0, -0.5], [30.0, 0.4, 0.0, -0.5],
                                             [30.5, 0.0, 0.0, 0.0]]},
                  bottom={"type": "free"},
                  seabed={"depth": 40.0, "friction_axial": 0.5, "friction_lateral": 0.9}, solver={"dt": 0.05})
    sim = cable_core.Simulation(sc, compiled=False)
    evaluate, iterates = sim.model.evaluate, []

    def watched(q, *args, want_jacobian=False, **kwargs):
        ev = evaluate(q, *args, want_jacobian=want_jacobian, **kwargs)
        if want_jacobian is True:
            iterates.append((q.copy(), ev.tension > 0.0))
        return ev
    sim.model.evaluate = watched
    tol = sc.solver.newton_tol * sc.cable.length
    estimate_stops = 0
    for _ in range(260):
        iterates.clear()
        sim.step(0.05)
        (_, taut_before), (q_last, taut_last) = iterates[-2] if len(iterates) > 1 else iterates[-1], iterates[-1]
        if np.abs(sim.state.q - q_last).max() > tol:
            estimate_stops += 1
            assert np.array_equal(taut_before, taut_last), f"stop across the kink at {sim.time:.2f} s"
    assert estimate_stops > 10          # (the estimate does end steps here)


# --------------------------------------------------------------------------- error-controlled steps
def tow_positions(dt, tolerance=0.0, duration=10.0, every=0.5):
    """Node positions (m) of the soft tow every `every` s, and the work counts of the run."""
    sim = cable_core.Simulation(soft_tow("implicit", dt).with_overrides({"solver.tolerance": tolerance}))
    out = []
    for _ in range(round(duration / every)):
        sim.step(every)
        out.append(sim.node_positions())
    return np.array(out), sim.work


def test_error_controlled_steps_converge_in_the_tolerance():
    """The soft tow (ship accelerating from rest for 5 s, a kink in its acceleration at 5 s, then
    towing) with error-controlled steps up to 0.5 s, against fixed 2 ms steps (the reference: its own
    error, from the dt^2 convergence of the fixed steps, ~4e-7 m, 80 times below the smallest error
    checked). Each step's local error is below the tolerance, and a stable scheme adds them at most
    linearly: the global error stays below (steps taken) x tolerance. A 10 times tighter tolerance
    must give an error at least 3 times smaller (h ~ tol^(1/3) and a second-order scheme: tol^(2/3),
    4.6; measured 4.4). At 1e-6 m the error (measured 3.4e-5 m) is below that of fixed 20 ms steps
    (4.2e-5 m) with fewer steps, rejected ones included (measured 333 against 500)."""
    ref, _ = tow_positions(2e-3)
    errors = {}
    for tol in (1e-5, 1e-6):
        q, work = tow_positions(0.5, tol)
        errors[tol] = np.abs(q - ref).max()
        assert work["rejected_steps"] > 0                  # the controller was exercised
        assert errors[tol] < work["steps"] * tol
    assert errors[1e-6] < errors[1e-5] / 3.0
    q, fixed = tow_positions(0.02)
    _, work = tow_positions(0.5, 1e-6)
    assert errors[1e-6] < np.abs(q - ref).max()
    assert work["steps"] + work["rejected_steps"] < fixed["steps"]


def test_error_controlled_steps_land_on_every_step_end():
    """Calls of step(dt) of several lengths (an FMU's or a node's own dt, shorter and longer than the
    controller's steps) end exactly on their end times; no internal step is longer than solver.dt or
    more than 1.5 times the accepted one before it (the controller's ratio bound)."""
    sim = cable_core.Simulation(soft_tow("implicit", 0.3).with_overrides({"solver.tolerance": 1e-5}))
    accepted = []
    observe = sim.monitor.observe
    sim.monitor.observe = lambda t, out: (accepted.append(t), observe(t, out))
    end = sim.time
    for dt in (0.01, 0.01, 0.37, 2.0, 0.05, 1.3, 0.7):
        end += dt
        sim.step(dt)
        assert sim.time == end and accepted[-1] == end
    h = np.diff([0.0] + accepted)
    assert h.max() <= 0.3 * (1 + 1e-12)
    assert np.all(h[1:] <= 1.5 * h[:-1] * (1 + 1e-9))
    assert sim.work["steps"] == len(accepted)


@pytest.mark.parametrize("over, message", [({"solver.tolerance": -1e-3}, r"solver\.tolerance.*\[0, 1\]"),
                                           ({"solver.tolerance": 2.0}, r"solver\.tolerance.*\[0, 1\]"),
                                           ({"solver.tolerance": 1e-4, "solver.integrator": "rk4"},
                                            r"solver\.tolerance.*implicit")])
def test_bad_tolerance_is_refused_by_name(over, message):
    with pytest.raises(cable_core.ScenarioError, match=message):
        soft_tow("implicit", 0.02).with_overrides(over)


# --------------------------------------------------------------------------- robustness
def test_slack_and_snap_stays_finite():
    """Heave the tow point down at 5 m/s for 4 s - faster than the 1200 N body sinks (3.3 m/s) - then
    back up: the cable goes slack and into compression, then snaps taut. Every output stays finite,
    the solver does not fail, and the snap load exceeds the static tension."""
    sim = cable_core.Simulation(release_case())
    static_top = sim.outputs()["tension_top"]
    minimum, maximum = np.inf, 0.0
    for vz in (-5.0, 5.0):
        sim.set_inputs(ship_velocity=(0.0, 0.0, vz))
        for _ in range(16):
            sim.step(0.25)
            o = sim.outputs()
            assert all(np.isfinite(v) for v in o.values())
            minimum, maximum = min(minimum, o["tension_min"]), max(maximum, o["tension_top"])
    assert minimum < 0.05 * static_top          # it really went slack
    assert maximum > static_top


def test_divergence_is_reported_and_the_last_good_state_kept():
    """RK4 with a step far above its stability limit (EA = 2e7, 10 m elements) must raise
    SolverDivergence naming time, element and cause, and leave the simulation at a finite state."""
    sim = cable_core.Simulation(release_case(**{"solver.integrator": "rk4", "solver.dt": 0.05}))
    with pytest.raises(cable_core.SolverDivergence) as info:
        sim.step(5.0)
    err = info.value
    assert 0.0 <= err.time < 5.0 and 0 <= err.element < 6 and err.cause
    assert sim.time == pytest.approx(err.time)
    assert np.all(np.isfinite(sim.state.q)) and np.all(np.isfinite(sim.state.v))


def test_newton_failure_is_a_typed_error():
    """An implicit solver allowed one Newton iteration at a tight tolerance cannot converge: the error
    says so, and the run's partial result survives on the exception."""
    sim = cable_core.Simulation(release_case(**{"solver.max_newton_iterations": 1, "solver.newton_tol": 1e-14,
                                                "solver.output_interval": 0.5}))
    with pytest.raises(cable_core.SolverDivergence, match="Newton") as info:
        sim.run(5.0)
    assert info.value.result.time[0] == 0.0


# --------------------------------------------------------------------------- state
def at_the_boundaries():
    """The grounding tow with its tow point 3 m above the water, slowed to 0.3 m/s over a 38 m deep
    seabed and paying out at 2 m/s: the body is on the bottom from the start, the first element
    crosses the waterline, and by 5 s cable lies on the seabed too."""
    return cable_core.load_scenario("scenarios/towed_body_grounding.toml", overrides={
        "top.position": [0.0, 0.0, 3.0], "top.velocity_schedule": [[0.0, 0.3, 0.0, 0.0]],
        "initial.ship_velocity": [0.3, 0.0, 0.0], "seabed.depth": 38.0,
        "winch.payout_schedule": [[0, 0.0], [1, 2.0]]})


@pytest.mark.parametrize("case, t_save", [
    (lambda: release_case(**{"winch.payout_schedule": [[0, 0.0], [1, 2.0]]}), 2.0),
    (at_the_boundaries, 5.0),
    (lambda: release_case(**{"winch.payout_schedule": [[0, 0.0], [1, 2.0]], "solver.tolerance": 1e-5,
                             "solver.dt": 0.2}), 2.0)], ids=["payout", "seabed_waterline", "error_controlled"])
def test_state_restore_is_bit_identical(case, t_save):
    """Save, run 5 s with inputs and payout, restore, repeat: identical outputs and positions; the
    saved state loaded into a fresh Simulation continues identically too, and so do a rollback to
    an in-memory checkpoint and a restore of a snapshot (by reference: the steps between must
    replace the state's arrays, never write into them). Also with seabed contact (body and cable) and an element through the
    waterline, and with error-controlled steps (the controller's next step is part of the state)."""
    sc = case()
    sim = cable_core.Simulation(sc)
    sim.step(t_save)
    sim.set_inputs(ship_velocity=(1.0, 0.2, 0.0))
    blob = sim.get_state()

    def continue_run(s):
        rows = []
        for _ in range(10):
            s.step(0.5)
            rows.append(s.outputs())
        return rows, s.node_positions()

    first, q1 = continue_run(sim)
    sim.set_state(blob)
    second, q2 = continue_run(sim)
    fresh = cable_core.Simulation(sc)
    fresh.set_state(blob)
    third, q3 = continue_run(fresh)
    fresh.set_state(blob)
    checkpoint = fresh.checkpoint()           # the in-memory variant used for retry-on-failure
    continue_run(fresh)
    fresh.rollback(checkpoint)
    fourth, q4 = continue_run(fresh)
    fresh.set_state(blob)
    snapshot = fresh.snapshot()               # by reference: holds only if no step writes into its arrays
    continue_run(fresh)
    fresh.restore(snapshot)
    fifth, q5 = continue_run(fresh)
    def values(rows):               # (an output may be NaN: touchdown_x while nothing lies on the seabed)
        return np.array([[row[key] for key in first[0]] for row in rows])
    for rows in (second, third, fourth, fifth):
        assert [list(row) for row in rows] == [list(row) for row in first]
        assert np.array_equal(values(rows), values(first), equal_nan=True)
    assert all(np.array_equal(q1, q) for q in (q2, q3, q4, q5))
    assert first[-1]["n_nodes"] > sc.cable.elements + 1     # payout inserted nodes on the way
    if sc.seabed is not None:
        assert max(row["grounded_length"] for row in first) > 0.0 and first[0]["body_altitude"] < 0.0


@pytest.mark.parametrize("kwargs, field", [({"ship_velocity": (np.nan, 0, 0)}, "ship_velocity"),
                                           ({"payout_rate": np.inf}, "payout_rate")])
def test_bad_inputs_are_refused_by_name(kwargs, field):
    sim = cable_core.Simulation(release_case())
    with pytest.raises(cable_core.InputError, match=field):
        sim.set_inputs(**kwargs)
    with pytest.raises(cable_core.InputError, match="dt"):
        sim.step(-1.0)


def test_work_counters_count_the_work_done():
    """Simulation.work against counts taken outside the integrator (the numpy path's model calls, each
    counted by a wrapper): Newton iterations = Jacobian evaluations = Newton-matrix solves of the steps;
    force evaluations add the mass solves of the consistent start. A step that cannot converge is
    halved MAX_STEP_HALVINGS times (each a rejected step) and then fails: status "failed"."""
    sim = cable_core.Simulation(release_case(), compiled=False)
    calls = {True: 0, "mass": 0, "solve": 0}
    evaluate, solve = sim.model.evaluate, sim.model.newton_solve

    def counted_evaluate(*args, want_jacobian=False, **kwargs):
        if want_jacobian in calls:
            calls[want_jacobian] += 1
        return evaluate(*args, want_jacobian=want_jacobian, **kwargs)

    def counted_solve(*args):
        calls["solve"] += 1
        return solve(*args)
    sim.model.evaluate, sim.model.newton_solve = counted_evaluate, counted_solve
    start = sim.work
    assert sim.status == "ready" and start["function_evaluations"] == start["lu_factorizations"] == 1
    sim.step(2.0)
    work = {k: v - start[k] for k, v in sim.work.items()}
    assert sim.status == "running" and work["steps"] == 40 and work["rejected_steps"] == 0
    assert work["newton_iterations"] == work["jacobian_evaluations"] == calls[True] >= 40
    assert work["lu_factorizations"] == calls["solve"]
    assert work["function_evaluations"] == calls[True] + calls["mass"]
    sim.integrator.max_iterations, sim.integrator.newton_tol = 1, 1e-14
    with pytest.raises(cable_core.SolverDivergence):
        sim.step(0.05)
    assert sim.status == "failed" and sim.work["rejected_steps"] == MAX_STEP_HALVINGS
