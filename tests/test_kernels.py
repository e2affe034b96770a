"""The compiled kernel (cable_core/kernels.py) against the numpy reference (element.py), and the package
without numba.

The kernel implements the same equations with another summation order, so the two agree to round-off:
measured 1e-14 relative; the tolerance 1e-11 leaves room for other compilers and BLAS builds while any
wrong term (a sign, a missing factor, a transposed block) shows up at 1e-3 or more.
"""
import os
import subprocess
import sys

import numpy as np
import pytest

import cable_core
from cable_core import kernels
from cable_core.integrators import GeneralizedAlpha, StepFailure, accelerations
from cable_core.model import CableModel
from cable_core.integrators import rk4_stable_step
from support import outputs_gap, scenario

pytestmark = pytest.mark.skipif(kernels.numba is None, reason="numba not installed")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIELDS = ("f", "tension", "tangents", "end_forces", "H_X", "H_V", "H_A")

CASES = {
    # towed body, sheared current, clamped top, free-swivel twist, two point loads
    "body_shear_clamped": dict(
        cable={"length": 40.0, "diameter": 0.02, "mass_per_length": 1.2, "EA": 2e6, "EI": 20.0,
               "elements": 7, "cd_normal": 1.5, "cd_tangential": 0.03, "ca_normal": 1.0, "ca_tangential": 0.1,
               "point_loads": [[2, 10.0, 0.0, -50.0], [0, 0.0, 5.0, 20.0]]},
        top={"type": "prescribed", "position": [0, 0, 0], "bending": "clamped", "tangent": [0.3, 0, -1]},
        bottom={"type": "body"},
        body={"mass": 50.0, "wet_weight": 300.0, "cda": 0.2},
        environment={"current_profile": [[-40.0, 0.2, 0.0, 0.0], [-10.0, 1.0, 0.3, 0.0], [0.0, 1.2, 0.3, 0.0]]}),
    # torque from prescribed end rotations, not-a-knot ends, uniform current
    "torque_pinned": dict(
        cable={"length": 30.0, "diameter": 0.03, "mass_per_length": 2.0, "EA": 1e6, "EI": 50.0, "GJ": 30.0,
               "elements": 5, "cd_normal": 1.2, "cd_tangential": 0.02},
        top={"type": "fixed", "position": [0, 0, 0], "twist": "fixed"},
        bottom={"type": "fixed", "position": [20.0, 0.0, -20.0], "twist": "fixed", "rotation": 1.5},
        environment={"current": [0.5, -0.2, 0.0]}),
    # a towed body on a sloping seabed with anisotropic friction (contact at the quadrature points)
    "seabed_friction": dict(
        cable={"length": 40.0, "diameter": 0.02, "mass_per_length": 1.2, "EA": 2e6, "EI": 20.0, "elements": 7},
        top={"type": "prescribed", "position": [0, 0, 0]}, bottom={"type": "body"},
        body={"mass": 50.0, "wet_weight": 300.0, "cda": 0.2},
        seabed={"depth": 20.0, "slope_x": 0.1, "friction_axial": 0.5, "friction_lateral": 0.8}),
    # a tow point 3 m above the water: elements cross the waterline (wet fraction through the surface)
    "waterline": dict(
        cable={"length": 30.0, "diameter": 0.5, "mass_per_length": 3.0, "EA": 1e6, "EI": 20.0, "elements": 6,
               "ca_normal": 1.0},
        top={"type": "prescribed", "position": [0, 0, 3.0]}, bottom={"type": "body"},
        body={"mass": 50.0, "wet_weight": 300.0, "cda": 0.2}),
    # the smallest mesh the kernel takes (2 elements, natural ends)
    "two_elements": dict(
        cable={"length": 10.0, "diameter": 0.01, "mass_per_length": 0.3, "EA": 1e5, "EI": 1.0, "elements": 2},
        top={"type": "fixed", "position": [0, 0, 0]},
        bottom={"type": "free"}),
}


def _state(model, seed):
    """A random, cable-like state: nodes along a wavy line with random velocities and accelerations."""
    rng = np.random.default_rng(seed)
    n = model.n_nodes
    s = np.concatenate([[0.0], np.cumsum(model.L)])
    q = np.stack([0.6 * s, rng.normal(0, 0.05, n) * s, -0.8 * s], 1) + rng.normal(0, 0.2, (n, 3))
    return q, rng.normal(0, 0.7, (n, 3)), rng.normal(0, 0.3, (n, 3))


def _close(a, b):
    if isinstance(a, tuple):
        return all(_close(x, y) for x, y in zip(a, b))
    scale = max(np.max(np.abs(a)), 1e-300)
    return np.max(np.abs(a - b)) <= 1e-11 * scale


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("want_jacobian, lagged", [(False, False), ("mass", False), (True, False), (True, True)])
def test_kernel_equals_numpy_evaluation(case, want_jacobian, lagged):
    """Forces, tensions, tangents, end forces and every Jacobian block, for random states, with non-uniform
    element lengths (as after payout); lagged: with the seabed friction's lagged Jacobian (Newton's
    fallback)."""
    sc = scenario(**CASES[case])
    compiled, reference = CableModel(sc, compiled=True), CableModel(sc, compiled=False)
    L = compiled.L * np.linspace(0.7, 1.3, compiled.L.size)
    for m in (compiled, reference):
        m.set_lengths(L)
    for seed in range(3):
        q, v, acc = _state(compiled, seed)
        a = compiled.evaluate(q, v, acc, 2.0, want_jacobian=want_jacobian, lagged_friction=lagged)
        b = reference.evaluate(q, v, acc, 2.0, want_jacobian=want_jacobian, lagged_friction=lagged)
        for name in FIELDS:
            x, y = getattr(a, name), getattr(b, name)
            assert (x is None) == (y is None), name
            if x is not None:
                assert _close(x, y), (name, seed)


def test_compiled_and_numpy_simulations_agree():
    """A 30 s run of the mooring scenario (impulsive start, 24 implicit steps per period) gives the same
    tension history on both paths: round-off only, amplified by Newton's stop at 1e-6 L at most to
    ~1e-7 of the tension."""
    path = os.path.join(ROOT, "scenarios", "mooring_oscillating_fairlead.toml")
    sc = cable_core.load_scenario(path, overrides={"cable.elements": 4, "solver.dt": 0.5,
                                                   "solver.duration": 30.0, "solver.output_interval": 0.5})
    runs = [cable_core.Simulation(sc, compiled=flag).run() for flag in (True, False)]
    a, b = (r.outputs["tension_top"] for r in runs)
    assert a.size == b.size == 61
    np.testing.assert_allclose(a, b, rtol=1e-7)


def _python(code, **env):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, **env}, timeout=120)


def test_without_numba_the_package_runs_on_numpy():
    """With numba unimportable, cable_core imports, reports the numpy path and simulates."""
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'numba' or name.startswith('numba.'):\n"
        "            raise ImportError('numba blocked for this test')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import cable_core\n"
        "from cable_core import kernels\n"
        "assert kernels.numba is None and not kernels.ENABLED\n"
        "sc = cable_core.load_scenario('scenarios/mooring_oscillating_fairlead.toml', overrides={\n"
        "    'cable.elements': 3, 'solver.dt': 0.5, 'solver.duration': 2.0})\n"
        "sim = cable_core.Simulation(sc)\n"
        "assert not sim.model.compiled\n"
        "print(sim.run().outputs['tension_top'][-1])\n")
    run = _python(code)
    assert run.returncode == 0, run.stderr
    assert float(run.stdout) > 1000.0


def test_environment_switch_turns_the_kernel_off():
    run = _python("from cable_core import kernels; print(kernels.ENABLED)", CABLE_CORE_JIT="0")
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "False"


SHIPPED = sorted(f for f in os.listdir(os.path.join(ROOT, "scenarios")) if f.endswith(".toml"))
STATE_FIELDS = ("q", "v", "acc", "a")


def _pair(path, **overrides):
    """The compiled and the numpy Simulation of one scenario, both at the compiled one's start state."""
    sc = cable_core.load_scenario(path, overrides=overrides or None)
    compiled, reference = cable_core.Simulation(sc, compiled=True), cable_core.Simulation(sc, compiled=False)
    reference.rollback(compiled.checkpoint())
    return compiled, reference


def _state_gap(a, b):
    """Largest difference of the two simulations' nodal states in units of the cable length L: q in L,
    v in L / dt, accelerations in L / dt^2 (the scales of a Newton correction; a state at rest has
    velocities of round-off size, which a relative measure would blow up)."""
    length, dt = float(b.model.L.sum()), b.scenario.solver.dt
    scale = {"q": length, "v": length / dt, "acc": length / dt**2, "a": length / dt**2}
    return max(np.max(np.abs(getattr(a.state, k) - getattr(b.state, k))) / scale[k] for k in STATE_FIELDS)


@pytest.mark.parametrize("name", SHIPPED)
def test_compiled_step_equals_numpy_step_on_shipped_scenarios(name):
    """Ten implicit steps of every shipped scenario from one state: the compiled step (kernels._alpha_step,
    with its own band LU) and the numpy step (LAPACK dgbsv) give the same states, outputs and work.
    The two differ by round-off only (the element sums' order, FMA in the LU): measured at most
    1e-11 of the scales of _state_gap (slack_rov_loops, whose ill-conditioned slack steps amplify
    round-off: 1e-13 on the others), for which 1e-10 leaves room for other builds while a wrong term,
    a missed body or seabed force or another Newton path shows at 1e-6 or more. The outputs are
    compared at one state (the compiled one's, whose evaluation the compiled step hands on) to 1e-6
    of max(|value|, 1 N or 1 m): a tension is EA times a strain, so round-off in the positions
    reaches it as ~EA * 1e-15 (measured at most 1.3e-8 of that scale)."""
    compiled, reference = _pair(os.path.join(ROOT, "scenarios", name))
    assert compiled.model.evaluation == "numba" and reference.model.evaluation == "numpy"
    duration = 10 * compiled.scenario.solver.dt
    for sim in (compiled, reference):
        sim.step(duration)
    assert _state_gap(compiled, reference) <= 1e-10
    work_n = reference.work
    reference.rollback(compiled.checkpoint())
    gap, name = outputs_gap(compiled.outputs(), reference.outputs())
    assert gap <= 1e-6, name
    work_c = compiled.work
    for key in ("steps", "rejected_steps", "newton_iterations", "lu_factorizations", "jacobian_evaluations"):
        assert work_c[key] == work_n[key], key


def test_compiled_step_follows_payout_and_node_insertion():
    """5 s of paying out 2 m/s on the towed case with 10 m elements: the first element grows, nodes are
    inserted, and both paths step through it alike (same node count, states to 1e-10 as above)."""
    compiled, reference = _pair(os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"),
                                **{"cable.elements": 6, "winch.payout_schedule": [[0, 0.0], [1, 2.0]]})
    for sim in (compiled, reference):
        sim.step(5.0)
    assert compiled.model.n_nodes == reference.model.n_nodes > 7
    assert _state_gap(compiled, reference) <= 1e-10
    assert compiled.work == reference.work


@pytest.mark.parametrize("node", [2, 4])
def test_compiled_step_reports_failures_as_the_numpy_step(node):
    """Three broken steps on 10 m elements, each raising the numpy step's StepFailure (cause and node)
    from the compiled step too: a node thrown sideways at 100 m/s (it moves 13 m in a 0.5 s step: the
    node is named), a non-finite velocity (a non-finite residual; the curvature solve of eq. 31 spreads
    it to every node, so the first is named) and a Newton allowed one iteration at a tight tolerance."""
    compiled, reference = _pair(os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"),
                                **{"cable.elements": 6})
    failures = []
    for sim in (compiled, reference):
        causes = []
        for speed, iterations, tol in ((100.0, 50, 1e-6), (np.nan, 50, 1e-6), (0.0, 1, 1e-14)):
            state = sim.state.copy()
            state.v[node, 1] = speed
            with np.errstate(all="ignore"), pytest.raises(StepFailure) as failure:
                GeneralizedAlpha(0.8, tol, iterations).step(sim.model, state, sim.time, 0.5, 0.0,
                                                            (sim.ends.kinematics(sim.time + 0.5, sim.model.n_nodes),))
            causes.append((failure.value.cause, failure.value.node))
        failures.append(causes)
    assert failures[0] == failures[1]
    (moved, moved_node), (nan, nan_node), (unconverged, _) = failures[0]
    assert "moved 13" in moved and moved_node == node
    assert "non-finite" in nan and nan_node == 0
    assert "did not converge in 1 iterations" in unconverged


def test_band_lu_solves_a_sparse_band_with_pivoting_and_fill():
    """kernels._band_factor / _band_solve against numpy's dense solve on a random band (n 60, kl 5, ku 4)
    with about half its entries exact zeros and a weak diagonal, so that rows are interchanged and fill
    grows past the rows' structural ends (the case the factors' column extents must cover: 52
    interchanges, U's columns reach above their structural rows in 58 of 60). The condition number is
    1.5e3 (printed on failure): the two solutions agree to 1.8e-15 relative (measured); 1e-10 leaves
    room, while one row of L or U cut from the extents gives errors of order 1 (measured 0.9 and 1.9)."""
    rng = np.random.default_rng(7)
    n, kl, ku = 60, 5, 4
    dense = np.zeros((n, n))
    for i in range(n):
        for j in range(max(0, i - kl), min(n, i + ku + 1)):
            if i == j or rng.random() < 0.5:
                dense[i, j] = rng.standard_normal() * (0.1 if i == j else 1.0)
    row_end = np.array([max(np.flatnonzero(dense[i])) for i in range(n)], dtype=np.int64)
    ab = np.zeros((n, 2 * kl + ku + 1))                     # entry (i, j) at ab[j, kl + ku + i - j]
    for i, j in zip(*np.nonzero(dense)):
        ab[j, kl + ku + i - j] = dense[i, j]
    ipiv, lower, top = (np.empty(n, dtype=np.int64) for _ in range(3))
    assert kernels._band_factor(ab, kl, ku, ipiv, row_end, lower, top) == 0
    assert np.any(ipiv != np.arange(n))                     # rows were interchanged
    b = rng.standard_normal(n)
    x = b.copy()
    kernels._band_solve(ab, kl, ku, ipiv, lower, top, x)
    reference = np.linalg.solve(dense, b)
    assert np.max(np.abs(x - reference)) <= 1e-10 * np.max(np.abs(reference)), np.linalg.cond(dense)


@pytest.mark.parametrize("name", SHIPPED)
def test_compiled_and_numpy_outputs_agree_along_their_own_runs(name):
    """Ten implicit steps of every shipped scenario, each path on its own states (no rollback): the
    outputs after every step agree. The compiled path reads them from the evaluation its step hands on,
    the numpy path evaluates its own state again, so this checks the hand-on along the run, which the
    shared-state comparison above cannot. The bound, per step: the shared-state one (1e-6 of max(|value|,
    1 N or 1 m), round-off in the evaluation) plus what the two states' difference explains, 2 (EA / L_e
    dq + M da) over the 1 N floor of that scale (a tension is EA times a strain and an end reaction
    carries the inertia of the total mass M: cable, added mass and body; dq, da the largest gaps of
    positions and accelerations over the nodes at that step; the 2 covers the two nodes of an element).
    Measured: at most 1.4e-8 (slack_pendulum_release) on all but slack_rov_loops, 8.1e-7 there (its
    slack steps amplify round-off, states 6e-11 m apart, bound 1.5e-4): at most 0.9 % of the bound. A
    handed-on evaluation of a state 1e-7 m off exceeds it 85 to 9e5 times, on every scenario."""
    compiled, reference = _pair(os.path.join(ROOT, "scenarios", name))
    p, model = reference.model.props, reference.model
    mass = (p.mass_per_length + p.ca_n * p.rho_area) * model.length + (model.body.mass if model.body else 0.0)
    for _ in range(10):
        for sim in (compiled, reference):
            sim.step(compiled.scenario.solver.dt)
        dq = np.abs(compiled.state.q - reference.state.q).max()
        da = np.abs(compiled.state.acc - reference.state.acc).max()
        explained = 2.0 * (p.EA / model.L.min() * dq + mass * da) / 1.0
        gap, key = outputs_gap(compiled.outputs(), reference.outputs())
        assert gap <= 1e-6 + explained, (key, compiled.time, gap, explained)


@pytest.mark.parametrize("node", [2, 4])
def test_a_failed_newton_names_the_element_where_it_failed(node):
    """A step whose Newton may take one iteration at a tight tolerance fails wherever the state is; with
    one node of the towed case thrown sideways at 1 m/s, the SolverDivergence (after the halvings) names
    the element below that node, on both paths. The rule (kernels._worst_node, both paths) skips the
    prescribed rows of the residual: they hold the end's reaction (the top tension here), and named
    element 0 for every failure before."""
    for compiled in (True, False):
        sc = cable_core.load_scenario(os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"),
                                      overrides={"cable.elements": 6, "solver.max_newton_iterations": 1,
                                                 "solver.newton_tol": 1e-14})
        sim = cable_core.Simulation(sc, compiled=compiled)
        sim.state.v[node, 1] = 1.0
        with pytest.raises(cable_core.SolverDivergence) as failure:
            sim.step(0.5)
        assert "did not converge in 1 iterations" in failure.value.cause and "stable step" not in failure.value.cause
        assert failure.value.element == node, compiled


def _rk4_stable_step_of_the_linearised_model(sim) -> float:
    """The longest step (s) for which RK4 is stable on the model linearised about sim's state: the
    eigenvalues of d(q, v)/dt from central differences of integrators.accelerations (independent of the
    closed form of integrators.rk4_stable_step), put into |R(h lambda)| <= 1 by bisection."""
    model, s, t = sim.model, sim.state, sim.time
    ends = sim.ends.kinematics(t, model.n_nodes, acceleration=True)
    rows = [(k, c) for k in range(model.n_nodes) if k not in model.prescribed_nodes() for c in range(3)]
    n = len(rows)
    J = np.zeros((2 * n, 2 * n))
    J[:n, n:] = np.eye(n)
    for j, (k, c) in enumerate(rows):
        for block, step in ((0, 1e-7 * model.length), (1, 1e-4 * model.length)):
            columns = []
            for sign in (1.0, -1.0):
                q, v = s.q.copy(), s.v.copy()
                (q, v)[block][k, c] += sign * step
                columns.append(accelerations(model, q, v, t, ends))
            d = (columns[0] - columns[1]) / (2.0 * step)
            J[n:, block * n + j] = [d[kk, cc] for kk, cc in rows]
    lam = np.linalg.eigvals(J)
    lo, hi = 0.0, 4.0 / np.abs(lam).max()
    for _ in range(50):
        h = 0.5 * (lo + hi)
        z = h * lam
        stable = np.all(np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24) <= 1.0 + 1e-12)
        lo, hi = (h, hi) if stable else (lo, h)
    return lo


@pytest.mark.parametrize("damping", [0.0, 1.0])
def test_rk4_stable_step_estimate_against_the_linearised_model(damping):
    """integrators.rk4_stable_step, a closed form for the highest axial mode of the shortest element, against
    the eigenvalues of the linearised towed case: on 48 elements (the fine-mesh limit the closed form
    takes) within 3 % below them (measured 0.5 % undamped, 1.0 % with the default damping: 0.99 and 0.176
    L_e / c), on 12 elements below them (conservative: measured 0.91 and 0.83 of them)."""
    for elements, low in ((48, 0.97), (12, 0.5)):
        sc = cable_core.load_scenario(os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"),
                                      overrides={"cable.elements": elements, "cable.axial_damping_ratio": damping,
                                                 "solver.integrator": "rk4", "solver.dt": 1e-5})
        sim = cable_core.Simulation(sc)
        reference = _rk4_stable_step_of_the_linearised_model(sim)
        assert low * reference <= rk4_stable_step(sim.model) <= reference, (elements, reference)


@pytest.mark.parametrize("dt", [0.01, 0.002])
def test_rk4_divergence_says_the_step_is_above_its_stable_step(dt):
    """RK4 at 10 or 2 ms on the paper's towed case (50 and 10 times its stable step with the default axial
    damping) diverges within 25 ms on both paths, and the SolverDivergence names solver.dt and the
    estimate; the implicit integrator's failures (above) carry no such note. A failed RK4 step above the
    stable step is not halved: at 2 ms the halved steps (down to 0.125 ms, stable) used to carry on from
    the state the unstable ones had left, and the numpy path ran on for seconds with the cable crumpled
    to 3 % of its length and the top tension at 6 N instead of 1.6 kN, reporting nothing."""
    sc = cable_core.load_scenario(os.path.join(ROOT, "scenarios", "paper_release_1p543.toml"),
                                  overrides={"solver.integrator": "rk4", "solver.dt": dt})
    for compiled in (True, False):
        sim = cable_core.Simulation(sc, compiled=compiled)
        with np.errstate(all="ignore"), pytest.raises(cable_core.SolverDivergence) as failure:
            sim.step(1.0)
        assert failure.value.time <= 0.025
        estimate = rk4_stable_step(sim.model)
        assert f"solver.dt = {dt:g} s is above RK4's stable step estimate {estimate:.3g} s" in str(failure.value)
        assert 1.5e-4 < estimate < 2.5e-4                     # docs/model.md: about 0.2 ms
