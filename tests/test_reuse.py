"""solver.reuse_newton_matrix: the Newton matrix's LU kept across steps (simplified Newton): agreement
with fresh Newton, the work it saves (counted from outside the integrator), the kept factors as part
of the state (snapshot, checkpoint, get_state / set_state), and the compiled step against the numpy one."""
import numpy as np
import pytest

import cable_core
from support import ROOT

TOWED = ("paper_release_1p543.toml", {"cable.length": 120.0, "cable.elements": 24})
MOORING = ("mooring_oscillating_fairlead.toml", {"cable.elements": 20, "solver.dt": 0.02})


def load(case, **solver):
    name, overrides = case
    return cable_core.load_scenario(ROOT / "scenarios" / name,
                                    overrides={**overrides, **{f"solver.{k}": v for k, v in solver.items()}})


def history(case, seconds=20, compiled=True, **solver):
    """Node positions (m) and tension_max (N) every second, and the run's work counters."""
    sim = cable_core.Simulation(load(case, **solver), compiled=compiled)
    q, tension = [], []
    for _ in range(seconds):
        sim.step(1.0)
        q.append(sim.state.q.copy())
        tension.append(sim.outputs()["tension_max"])
    return np.array(q), np.array(tension), sim.work


@pytest.mark.parametrize("case", [TOWED, MOORING], ids=["towed", "mooring"])
def test_reused_matrix_agrees_with_fresh_newton_within_what_the_tolerance_moves(case):
    """20 s of the towed case (24 elements, 0.05 s steps) and of the mooring case (20 elements, 0.02 s)
    with the kept matrix and with fresh Newton, both at newton_tol 1e-6: positions and tension_max
    (every second) differ by no more than fresh Newton's own results at 1e-6 and at 1e-9 do (what
    the tolerance already moves them: fresh Newton converges quadratically far below its tolerance, so
    a reused iterate must be accepted far below it too: kernels.REUSE_FRACTION). Measured: towed 4.8e-6
    m and 3.1e-4 N against 7.4e-6 m and 1.4e-3 N; mooring 4.7e-6 m and 0.02 N against 5.8e-6 m and 0.11
    N. Accepting reused iterates at 1e-3 of the tolerance instead leaves the towed tension 7e-3 N off
    (five times the bound). The matrix is kept for most steps (fewer than a third factorize)."""
    fresh_q, fresh_t, _ = history(case)
    tight_q, tight_t, _ = history(case, newton_tol=1e-9)
    reused_q, reused_t, work = history(case, reuse_newton_matrix=True)
    assert np.abs(reused_q - fresh_q).max() <= np.abs(tight_q - fresh_q).max()
    assert np.abs(reused_t - fresh_t).max() <= np.abs(tight_t - fresh_t).max()
    assert work["lu_factorizations"] < work["steps"] / 3


def test_work_counters_show_the_saving():
    """The numpy path's work counters with the kept matrix against counts taken outside the integrator
    (every band factorization, Jacobian evaluation and evaluation without Jacobians inside the steps,
    each counted by a wrapper): Newton iterations = evaluations, LU factorizations = factorizations,
    Jacobian evaluations = evaluations with Jacobians; and over the first 10 s of the towed case (the
    ship accelerating for 5 s) fewer than half the steps factorize (measured 77 of 200), where fresh
    Newton factorizes in every iteration."""
    sim = cable_core.Simulation(load(TOWED, reuse_newton_matrix=True), compiled=False)
    calls = {"factor": 0, True: 0, False: 0}
    inside = [False]
    evaluate, factor, step = sim.model.evaluate, sim.model.newton_factors, sim.integrator.step

    def counted_evaluate(*args, want_jacobian=False, **kwargs):
        if inside[0]:
            calls[want_jacobian] += 1
        return evaluate(*args, want_jacobian=want_jacobian, **kwargs)

    def counted_factor(*args):
        calls["factor"] += 1
        return factor(*args)

    def counted_step(*args):
        inside[0] = True
        try:
            return step(*args)
        finally:
            inside[0] = False
    sim.model.evaluate, sim.model.newton_factors, sim.integrator.step = counted_evaluate, counted_factor, counted_step
    start = sim.work
    sim.step(10.0)
    work = {k: v - start[k] for k, v in sim.work.items()}
    assert work["lu_factorizations"] == calls["factor"] < work["steps"] / 2
    assert work["jacobian_evaluations"] == calls[True]
    assert work["newton_iterations"] == work["function_evaluations"] == calls[True] + calls[False]
    fresh = cable_core.Simulation(load(TOWED), compiled=False)
    fresh.step(10.0)
    assert fresh.work["lu_factorizations"] > fresh.work["steps"]


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
def test_a_restore_continues_on_the_kept_matrix_bit_identically(compiled):
    """The towed case (8 elements) with the kept matrix, saved at 3 s (accelerating ship: the matrix
    matters, a fresh one moves the continuation by ~1e-7 m) as a snapshot (by reference), a checkpoint
    and a get_state blob: 2 s run on from each, into the same and a new Simulation, give identical
    states and outputs, and the first step after the save does start on the kept matrix (it factors
    nothing). Fails if a step factors into the kept arrays (the snapshot's would change), if the
    blob drops the factors, or if restore ignores them."""
    sc = load(("paper_release_1p543.toml", {"cable.length": 120.0, "cable.elements": 8}), reuse_newton_matrix=True)
    sim = cable_core.Simulation(sc, compiled=compiled)
    sim.step(3.0)
    snapshot, checkpoint, blob = sim.snapshot(), sim.checkpoint(), sim.get_state()
    before = sim.work["lu_factorizations"]
    sim.step(sc.solver.dt)
    assert sim.work["lu_factorizations"] == before          # the first step reused the kept matrix
    sim.restore(snapshot)

    def run_on(s):
        s.step(2.0)
        return s.state.q.copy(), s.outputs()
    q0, out0 = run_on(sim)
    fresh_matrix = cable_core.Simulation(sc, compiled=compiled)
    fresh_matrix.set_state(blob)
    fresh_matrix.integrator.kept = None
    q_fresh, _ = run_on(fresh_matrix)
    assert np.abs(q_fresh - q0).max() > 0.0                 # (the kept matrix does change the numbers)
    for restart in (lambda s: s.restore(snapshot), lambda s: s.rollback(checkpoint), lambda s: s.set_state(blob)):
        for target in (sim, cable_core.Simulation(sc, compiled=compiled)):
            restart(target)
            q, out = run_on(target)
            assert np.array_equal(q, q0) and out == out0


def test_a_state_without_factors_or_with_bad_ones():
    """A state saved without reuse restores into a simulation with reuse (starting on a fresh matrix);
    one with reuse into one without (its factors ignored); a back-off running without a kept matrix
    (a step after a give-up that needed several fresh iterations) travels in the blob and the
    snapshot; a blob whose pivots leave the band is refused by name (a back-substitution on it would
    read outside the arrays)."""
    plain, kept = (cable_core.Simulation(load(TOWED, reuse_newton_matrix=r)) for r in (False, True))
    for sim in (plain, kept):
        sim.step(1.0)
    kept.set_state(plain.get_state())
    assert kept.integrator.kept is None
    kept.step(1.0)
    plain.set_state(kept.get_state())
    plain.step(0.5)
    waiting = cable_core.Simulation(load(TOWED, reuse_newton_matrix=True))
    kept.integrator.kept, kept.integrator.wait, kept.integrator.next_wait = None, 3, 8
    for restart in (lambda s: s.set_state(kept.get_state()), lambda s: s.restore(kept.snapshot())):
        waiting.integrator.wait = waiting.integrator.next_wait = 1
        restart(waiting)
        assert (waiting.integrator.kept, waiting.integrator.wait, waiting.integrator.next_wait) == (None, 3, 8)
    kept.step(1.0)
    arrays = kept.checkpoint()
    arrays["newton_ipiv"] = arrays["newton_ipiv"] + 10 ** 6
    with pytest.raises(cable_core.InputError, match="newton_ipiv"):
        kept.set_state(cable_core.validation.encode_state(arrays, kept.scenario))


def test_compiled_step_equals_numpy_step_with_the_kept_matrix():
    """2 s of the towed case (24 elements) with the kept matrix on both paths from one state: the same
    decisions (every work counter equal) and the same states to 1e-10 of the scales of test_kernels'
    _state_gap (the paths differ by round-off: the LU's operation order)."""
    sc = load(TOWED, reuse_newton_matrix=True)
    compiled, reference = cable_core.Simulation(sc, compiled=True), cable_core.Simulation(sc, compiled=False)
    reference.rollback(compiled.checkpoint())
    for sim in (compiled, reference):
        sim.step(2.0)
    assert compiled.work == reference.work
    assert compiled.work["lu_factorizations"] < compiled.work["steps"] / 2
    length, dt = float(sc.cable.length), sc.solver.dt
    for name, scale in (("q", length), ("v", length / dt), ("acc", length / dt ** 2), ("a", length / dt ** 2)):
        assert np.abs(getattr(compiled.state, name) - getattr(reference.state, name)).max() <= 1e-10 * scale


def test_a_new_step_length_or_mesh_makes_a_fresh_matrix():
    """With the matrix kept at 50 ms steps, the first step of another length does not try it (one
    evaluation, one factorization: trying the other length's matrix costs evaluations first), the
    next steps of that length reuse the new one, and every step that pays out factorizes in each
    iteration (a new mesh each step); the bool key is validated by name."""
    sim = cable_core.Simulation(load(TOWED, reuse_newton_matrix=True))
    sim.step(2.0)
    for h in (0.03, 0.05):
        before = sim.work
        sim.step(h)
        assert sim.work["lu_factorizations"] == before["lu_factorizations"] + 1
        assert sim.work["function_evaluations"] == before["function_evaluations"] + 1
        sim.step(10 * h)
        assert sim.work["lu_factorizations"] < before["lu_factorizations"] + 6
    sim.set_inputs(payout_rate=1.0)
    sim.step(1.0)                                      # (the winch drive ramps up)
    before = sim.work
    sim.step(1.0)
    assert sim.model.n_nodes > 25 or sim.model.L[0] > 5.5
    assert sim.work["lu_factorizations"] - before["lu_factorizations"] == \
        sim.work["newton_iterations"] - before["newton_iterations"] >= 20
    with pytest.raises(cable_core.ScenarioError, match="reuse_newton_matrix"):
        load(TOWED, reuse_newton_matrix="yes")
