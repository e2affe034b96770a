"""Time integration of the equations of motion f(q, q_t, q_tt, t) = 0 at the free nodes (eq. 32; f
includes the consistent cable mass and the body's inertia, see model.py).

* ``RK4``: the paper's explicit fourth-order Runge-Kutta on the first-order form (Sec. 4, Fig. 3).
  Conditionally stable: the step must resolve the axial wave crossing the shortest element.
* ``GeneralizedAlpha``: implicit generalized-alpha (Chung & Hulbert 1993, in the form of Arnold &
  Bruls 2007 that enforces the equations of motion exactly at t_{n+1}) with Newton iterations on the
  banded augmented system of model.py. Second-order accurate, unconditionally stable for linear
  problems, with controllable high-frequency damping rho_inf, so that stiff axial modes
  (EA/m up to 1e8 m^2/s^2) do not force microsecond steps.

Both work on a ``DynamicState``; the prescribed nodes' motion comes in as data (ends.EndKinematics at
the times the integrator's ``stages`` name, computed by the Simulation, which owns the end motions), in
the manner of MoorDyn's Step(x, xd, t, dt).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernels
from .ends import EndKinematics
from .model import Evaluation

# a kept Newton matrix given up (solver.reuse_newton_matrix) is not tried again for 1, then 2, 4 ... up
# to this many steps after consecutive give-ups
MAX_REUSE_WAIT = 16
# the factors of a step whose fresh Newton took more iterations than this are not kept: the next step,
# as nonlinear, would give them up (at 1 s steps; without the rule the 20-element mooring at 1 s made
# 7.38 force evaluations a step against fresh Newton's 7.17, with it 7.17, and the towed case 2.88
# against 2.77, 2.98 with two iterations allowed)
KEEP_ITERATIONS = 1
# Simulation state entries of a kept Newton matrix (GeneralizedAlpha.saved)
MATRIX_KEYS = ("newton_h", "newton_ab", "newton_ipiv", "newton_lower", "newton_top", "newton_wait",
               "newton_next_wait")


@dataclass
class DynamicState:
    """Nodal state (all (N+1, 3)): positions q (m), velocities v (m/s), accelerations acc (m/s^2) and
    the generalized-alpha algorithmic acceleration a (m/s^2)."""
    q: np.ndarray
    v: np.ndarray
    acc: np.ndarray
    a: np.ndarray

    def copy(self) -> "DynamicState":
        return DynamicState(self.q.copy(), self.v.copy(), self.acc.copy(), self.a.copy())


@dataclass
class WorkCounters:
    """Work done by an integrator (cumulative, rejected steps included): Newton iterations, LU
    factorizations of the Newton (or mass) matrix, force evaluations (nfev) and Jacobian evaluations
    (njev), as scipy's OdeSolver counts them."""
    newton_iterations: int = 0
    lu_factorizations: int = 0
    function_evaluations: int = 0
    jacobian_evaluations: int = 0


class StepFailure(Exception):
    """An integration step failed; ``node`` is where the residual was worst."""

    def __init__(self, cause: str, node: int):
        self.cause = cause
        self.node = node
        super().__init__(cause)


# the causes of a failed step, by the status code of the compiled step (kernels.STEP_*)
CAUSES = {kernels.STEP_NONFINITE_RESIDUAL: "non-finite residual in Newton iteration",
          kernels.STEP_SINGULAR: "singular Newton matrix",
          kernels.STEP_NONFINITE_STATE: "non-finite positions or velocities"}


def unconverged(max_iterations: int, correction: float) -> str:
    """The cause of a Newton that did not converge; correction: its last (m)."""
    return f"Newton did not converge in {max_iterations} iterations (last correction {correction:.3g} m)"


def moved_too_far(distance: float, longest: float) -> str:
    """The cause of a step in which a node moved `distance` (m), over the longest element (m)."""
    return (f"a node moved {distance:.3g} m in one step, more than an element length ({longest:.3g} m): "
            "the step is unstable")


def _worst_node(f: np.ndarray, fixed: list[int]) -> int:
    """The node a failed Newton iteration names, by the compiled step's rule (kernels._worst_node: the
    first non-finite row of f, else the free row with the largest residual); fixed: the prescribed nodes."""
    mask = np.zeros(f.shape[0], dtype=np.bool_)
    mask[fixed] = True
    return int(kernels._worst_node(f, mask))


def check_step(model, old_q: np.ndarray, q: np.ndarray, v: np.ndarray) -> None:
    """Reject a step whose result is not a cable state: non-finite values, or a node that moved
    farther than the longest element in one step (an explicit blow-up that is still finite)."""
    if not np.isfinite(q.sum() + v.sum()):
        bad = ~np.all(np.isfinite(q) & np.isfinite(v), axis=1)
        raise StepFailure(CAUSES[kernels.STEP_NONFINITE_STATE], int(np.argmax(bad)))
    d = q - old_q
    moved2 = np.einsum("kc,kc->k", d, d)
    node = int(np.argmax(moved2))
    longest = model.L.max()
    if moved2[node] > longest * longest:
        raise StepFailure(moved_too_far(np.sqrt(moved2[node]), longest), node)


def accelerations(model, q: np.ndarray, v: np.ndarray, t: float, ends: EndKinematics, payout_rate: float = 0.0,
                  counters: WorkCounters | None = None) -> np.ndarray:
    """Nodal accelerations (m/s^2) solving the equations of motion f(q, v, q_tt) = 0, which are linear
    in q_tt (banded mass system); prescribed nodes get their kinematic acceleration ends.acc (ends: their
    kinematics at t, with accelerations). payout_rate (m/s) as for CableModel.evaluate; counters, if
    given, counts the evaluation and the factorization."""
    acc = np.zeros_like(q)
    acc[ends.nodes] = ends.acc
    ev = model.evaluate(q, v, acc, t, want_jacobian="mass", payout_rate=payout_rate)
    fixed = model.prescribed_nodes()
    f = ev.f
    f[fixed] = 0.0
    if counters is not None:
        counters.function_evaluations += 1
        counters.lu_factorizations += 1
    try:
        return acc + model.newton_solve(ev.H_A, -ev.nodal_da, f, fixed)
    except np.linalg.LinAlgError:
        raise StepFailure("singular mass matrix", 0) from None


@dataclass(frozen=True)
class KeptMatrix:
    """The LU factors of a Newton matrix kept for later steps (solver.reuse_newton_matrix): the step h (s)
    and element lengths L (m) it was made for, and the factors, never written into (a new factorization
    makes new arrays): on the compiled path kernels._band_factor's (ab (nb, 2kl+ku+1), ipiv, lower, top),
    on the numpy path LAPACK dgbtrf's (ab (2kl+ku+1, nb), ipiv as scipy gives it, 0-based; lower, top
    empty)."""
    h: float
    L: np.ndarray
    ab: np.ndarray
    ipiv: np.ndarray
    lower: np.ndarray
    top: np.ndarray


# RK4's stable step (rk4_stable_step): the highest axial mode of a chain of spline elements of length L_e
# has omega = RK4_AXIAL_KAPPA c / L_e, c = sqrt(EA / m_axial) (the limit of many elements; measured from the
# eigenvalues of the linearised model: 2.62 at 12 elements, 2.81 at 24, 2.87 at 48 and 96)
RK4_AXIAL_KAPPA = 2.87


def rk4_stable_step(model) -> float:
    """Estimate of the longest stable RK4 step (s) of ``model``'s cable: the highest axial mode of its
    shortest element, omega = RK4_AXIAL_KAPPA c / L_e with the Kelvin-Voigt damping's share of critical
    RK4_AXIAL_KAPPA zeta there (zeta = cable.axial_damping_ratio), put into RK4's stability region
    |1 + z + z^2/2 + z^3/6 + z^4/24| <= 1 (docs/model.md, "Time integration": 0.18 L_e / c with the
    default damping, 1 L_e / c without). The limit of fine meshes, and so low for coarse ones (0.21
    L_e / c at 12 elements)."""
    p = model.props
    c = math.sqrt(p.EA / (p.mass_per_length + p.ca_t * p.rho_area))
    zeta = RK4_AXIAL_KAPPA * p.damping_ratio
    lam = -RK4_AXIAL_KAPPA * c / float(model.L.min()) * (zeta + np.sqrt(complex(zeta * zeta - 1.0)))
    lo, hi = 0.0, 4.0 / abs(lam)        # (the region reaches 2.83 along the imaginary, 2.79 the real axis)
    for _ in range(50):
        h = 0.5 * (lo + hi)
        z = h * lam
        lo, hi = (h, hi) if abs(1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0)))) <= 1.0 else (lo, h)
    return lo


class RK4:
    """Classical explicit Runge-Kutta, the paper's integrator. Its step takes the end kinematics, with
    accelerations, at t, t + h/2 and t + h (``stages``, in steps)."""

    name = "rk4"
    stages = (0.0, 0.5, 1.0)
    end_accelerations = True

    def __init__(self):
        self.counters = WorkCounters()
        self.last_evaluation = None      # (only the compiled implicit step hands its last one on)

    def saved(self) -> dict:
        """The integrator's part of Simulation.snapshot (GeneralizedAlpha's; none here)."""
        return {}

    def restore(self, d: dict, model) -> None:
        """Return to saved()'s entries in d (none here)."""

    def _derivative(self, model, q, v, t, payout_rate, ends: EndKinematics):
        q, v = q.copy(), v.copy()
        q[ends.nodes], v[ends.nodes] = ends.q, ends.v
        return v, accelerations(model, q, v, t, ends, payout_rate, self.counters)

    def step(self, model, s: DynamicState, t: float, h: float, payout_rate: float, ends: tuple,
             taut: np.ndarray | None = None) -> DynamicState:
        """The state at t + h (s) from s at t; ends: the EndKinematics at t + c h for c in stages; taut is
        GeneralizedAlpha.step's (not used here)."""
        start, middle, end = ends
        k1q, k1v = self._derivative(model, s.q, s.v, t, payout_rate, start)
        k2q, k2v = self._derivative(model, s.q + 0.5 * h * k1q, s.v + 0.5 * h * k1v, t + 0.5 * h, payout_rate, middle)
        k3q, k3v = self._derivative(model, s.q + 0.5 * h * k2q, s.v + 0.5 * h * k2v, t + 0.5 * h, payout_rate, middle)
        k4q, k4v = self._derivative(model, s.q + h * k3q, s.v + h * k3v, t + h, payout_rate, end)
        q = s.q + h / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
        v = s.v + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        q[end.nodes], v[end.nodes] = end.q, end.v
        check_step(model, s.q, q, v)
        # at the new state: the end reactions need it
        acc = accelerations(model, q, v, t + h, end, payout_rate, self.counters)
        return DynamicState(q, v, acc, acc.copy())


class GeneralizedAlpha:
    """Implicit generalized-alpha with Newton iterations (see module docstring).

    rho_inf in [0, 1]: spectral radius at infinite step (1 = no numerical damping, trapezoidal rule).
    Newton stops when the position error left after a correction, the correction itself or its
    estimate from the contraction rate of the last two, is below newton_tol * cable length (m).
    The first iteration lets the elements that were taut at the step's start push back elastically
    where the predictor compresses them (T = EA x instead of the tension-only law's 0): a nearly
    inextensible line is stretched by millimetres, the predictor is off by centimetres, and an element
    it leaves slack has no axial stiffness, so exact Newton threw the nodes metres away from there
    (mooring, 25 m elements at 1 s: 7.4 iterations a step, 4.5 with the springs). That iteration
    solves other equations only if a spring is compressed at it; only an iteration that solved the true
    ones may end the loop, so the converged state is the tension-only law's.
    Where the corrections stop contracting (from iteration kernels.LAG_ITERATION on, by less than
    kernels.LAG_CONTRACTION), the rest of the step takes the seabed friction's Jacobian at a fixed sliding
    speed (seabed.contact_load's lagged): exact Newton cycles where friction outweighs the inertia
    (a line landing on the seabed), the lagged one converges; the equations solved are the same.
    The unknowns are the accelerations at t_{n+1}; corrections are solved for as position increments
    dq = beta' d(q_tt), with beta' = h^2 beta (1 - alpha_f) / (1 - alpha_m).
    With reuse (solver.reuse_newton_matrix), a step of the same h on the same mesh, every element taut at
    its start, first iterates on the last factored matrix's LU (simplified Newton, Hairer & Wanner II
    Sec. IV.8): each iteration one evaluation without Jacobians and one back-substitution, an iterate
    accepted when the error left in it, from its residual's correction and the contraction, is below
    kernels.REUSE_FRACTION x the tolerance (kernels._reuse_test); where that gives up, the step is
    redone from the predictor on a fresh matrix, and the kept one is not tried for 1, 2, 4 ...
    MAX_REUSE_WAIT steps. The kept factors are part of the state (saved / restore).

    On the compiled path (model.evaluation == "numba") the whole step is one call of
    kernels._alpha_step (the same predictor, Newton loop, stopping test and checks, with a band LU of
    its own); otherwise it runs here on numpy and LAPACK, the reference. Its step takes the end
    kinematics at t + h (``stages``, in steps), without accelerations.
    """

    name = "implicit"
    stages = (1.0,)
    end_accelerations = False

    def __init__(self, rho_inf: float, newton_tol: float, max_iterations: int, reuse: bool = False):
        self.reuse = reuse
        self.kept: KeptMatrix | None = None     # the factors reuse starts on
        self.wait = 0                   # steps before the kept matrix is tried again (after a give-up)
        self.next_wait = 1              # the wait after the next give-up
        self.alpha_m = (2.0 * rho_inf - 1.0) / (rho_inf + 1.0)
        self.alpha_f = rho_inf / (rho_inf + 1.0)
        self.gamma = 0.5 + self.alpha_f - self.alpha_m
        self.beta = 0.25 * (self.gamma + 0.5) ** 2
        self.newton_tol = newton_tol
        self.max_iterations = max_iterations
        self.last_iterations = 0
        self.counters = WorkCounters()
        self.last_evaluation = None      # the compiled step's evaluation of the state it returned
        self._counts = np.zeros(5, dtype=np.int64)     # the compiled step's counts of one call
        self._info = np.zeros(2)
        self._factors = None            # the compiled step's factor arrays for its next factorization

    def saved(self) -> dict:
        """The integrator's part of Simulation.snapshot: the kept matrix (by reference; MATRIX_KEYS, h 0
        and empty arrays for none) and the back-off; empty without reuse."""
        if not self.reuse:
            return {}
        m = self.kept
        none = np.zeros(0), np.zeros(0, dtype=np.int64)
        ab, ipiv, lower, top = (none[0], none[1], none[1], none[1]) if m is None else (m.ab, m.ipiv, m.lower, m.top)
        return dict(zip(MATRIX_KEYS, (0.0 if m is None else m.h, ab, ipiv, lower, top, self.wait, self.next_wait)))

    def restore(self, d: dict, model) -> None:
        """Return to saved()'s entries in d (for model's current mesh); without them (a state saved
        without reuse), or with factors of another shape (the other path's, another mesh's): no kept
        matrix (the back-off is restored wherever it is given)."""
        if not self.reuse:
            return
        self.kept = None
        self.wait, self.next_wait = (int(d["newton_wait"]), int(d["newton_next_wait"])) if "newton_wait" in d else (0, 1)
        if "newton_h" not in d or not d["newton_h"] > 0.0:
            return
        band = model.plain_band()
        nb, width = 9 * model.n_nodes, 2 * band[0] + band[1] + 1
        ab, lower = d["newton_ab"], d["newton_lower"]
        compiled = model.evaluation == "numba"
        if ab.shape != ((nb, width) if compiled else (width, nb)) or lower.size != (nb if compiled else 0):
            return
        self.kept = KeptMatrix(float(d["newton_h"]), model.L, ab, d["newton_ipiv"], lower, d["newton_top"])

    def _reusable(self, model, h: float, taut: np.ndarray | None) -> bool:
        """Whether a step of h s starts on the kept matrix: reuse on, not waiting after a give-up, made
        for this h and these element lengths, every element taut at the start (on the tension-only law:
        the kept matrix is an all-taut one)."""
        m = self.kept
        if not self.reuse or m is None or self.wait > 0 or m.h != h:
            return False
        if m.L is not model.L and not np.array_equal(m.L, model.L):
            return False
        return model.props.slack_width <= 0.0 or (taut is not None and taut.size == m.L.size and bool(taut.all()))

    def _keep(self, model, h: float, tried: bool, gave_up: bool, factors: tuple | None, theta: float,
              fresh: int) -> None:
        """After a step (reuse on): the back-off (a give-up waits 1, 2, 4 ... MAX_REUSE_WAIT steps,
        doubling while they follow each other; a reused step resets it) and the factors of the step's
        last factorization (None: none made), kept for the next steps if its fresh Newton took at most
        KEEP_ITERATIONS iterations (fresh), else none; a reused step accepted at a contraction theta
        above kernels.REUSE_REFRESH_CONTRACTION drops the kept matrix (the next step makes a fresh one)."""
        if gave_up:
            self.wait, self.next_wait = self.next_wait, min(2 * self.next_wait, MAX_REUSE_WAIT)
        elif tried:
            self.next_wait = 1
            if theta > kernels.REUSE_REFRESH_CONTRACTION:
                self.kept = None
        elif self.wait > 0:
            self.wait -= 1
        if factors is not None:
            self.kept = KeptMatrix(h, model.L, *factors) if fresh <= KEEP_ITERATIONS else None

    def step(self, model, s: DynamicState, t: float, h: float, payout_rate: float, ends: tuple,
             taut: np.ndarray | None = None) -> DynamicState:
        """The state at t + h (s) from s at t, the first element growing at payout_rate (m/s); ends: (the
        EndKinematics at t + h,); taut (ne,) bool: the elements taut at the start (the first iteration's
        springs; None: none)."""
        self.last_evaluation = None
        kin, = ends
        reuse = self._reusable(model, h, taut)
        if taut is None or model.props.slack_width <= 0.0 or taut.size != model.L.size:
            taut = np.zeros(model.L.size, dtype=bool)     # (on the elastic law, springs change nothing)
        if model.evaluation == "numba":
            return self._compiled_step(model, s, t, h, payout_rate, kin, taut, reuse)
        am, af, beta, gamma = self.alpha_m, self.alpha_f, self.beta, self.gamma
        beta_p = h * h * beta * (1.0 - af) / (1.0 - am)       # d q_{n+1} / d acc_{n+1}
        gamma_p = h * gamma * (1.0 - af) / (1.0 - am)         # d v_{n+1} / d acc_{n+1}
        # a_{n+1} = ((1 - af) acc_{n+1} + af acc_n - am a_n) / (1 - am),
        # q_{n+1} = q_n + h v_n + h^2 ((1/2 - beta) a_n + beta a_{n+1}),  v_{n+1} = v_n + h ((1 - gamma) a_n + gamma a_{n+1}):
        # affine in the unknown acc_{n+1}, q = q0 + beta' acc and v = v0 + gamma' acc
        a_known = (af * s.acc - am * s.a) / (1.0 - am)
        q0 = s.q + h * s.v + h * h * ((0.5 - beta) * s.a + beta * a_known)
        v0 = s.v + h * ((1.0 - gamma) * s.a + gamma * a_known)
        fixed = model.prescribed_nodes()
        nodes = kin.nodes
        acc_start = s.acc.copy()                              # predictor: constant acceleration
        acc_start[nodes] = (kin.v - s.v[nodes]) / h

        def start():                                          # (kernels._start_iterate)
            acc = acc_start.copy()
            q, v = q0 + beta_p * acc, v0 + gamma_p * acc
            q[nodes], v[nodes] = kin.q, kin.v
            return q, v, acc
        q, v, acc = start()
        tol = self.newton_tol * max(model.length, 1.0)
        tension_only = model.props.slack_width > 0.0
        work = self.counters
        iterations_before = work.newton_iterations
        converged = gave_up = False
        if reuse:                                             # simplified Newton on the kept factors
            kept, last_size = self.kept, 0.0
            iterate_taut = np.ones(model.L.size, dtype=bool)
            for k in range(1, kernels.REUSE_MAX_ITERATIONS + 1):
                springs = taut if k == 1 and taut.any() else None
                ev = model.evaluate(q, v, acc, t + h, want_jacobian=False, payout_rate=payout_rate, springs=springs)
                work.newton_iterations += 1
                work.function_evaluations += 1
                kink = k > 1 and kernels._taut_set_changed(tension_only, ev.tension, iterate_taut)
                dq = model.newton_back_solve(kept.ab, kept.ipiv, ev.f, fixed)
                size = float(np.abs(dq).max())
                accept, give_up, theta = kernels._reuse_test(k, size, last_size, tol, kink)
                if accept or give_up:
                    converged, gave_up = accept, give_up
                    break
                q += dq
                v += (gamma_p / beta_p) * dq
                acc += dq / beta_p
                last_size = size
            if not converged:                                 # again from the predictor, on a fresh matrix
                gave_up = True
                q, v, acc = start()
        factors, theta = None, (theta if converged else 0.0)
        last_size = last_theta = 0.0
        lagged = False                                        # the friction's lagged Jacobian (kernels.LAG_*)
        iterate_taut = np.zeros(model.L.size, dtype=bool)     # the elements taut at the last iterate
        for it in range(1, 0 if converged else self.max_iterations + 1):
            springs = taut if it == 1 and taut.any() else None
            ev = model.evaluate(q, v, acc, t + h, want_jacobian=True, payout_rate=payout_rate, springs=springs,
                                lagged_friction=lagged)
            work.newton_iterations += 1
            work.function_evaluations += 1
            work.jacobian_evaluations += 1
            work.lu_factorizations += 1
            f = ev.f                                          # (newton_solve ignores the fixed rows)
            if not np.isfinite(f.sum()):
                raise StepFailure(CAUSES[kernels.STEP_NONFINITE_RESIDUAL], _worst_node(f, fixed))
            H = ev.H_X + (gamma_p / beta_p) * ev.H_V + ev.H_A / beta_p
            D = -ev.nodal_dq - (gamma_p / beta_p) * ev.nodal_dv - ev.nodal_da / beta_p
            try:
                if self.reuse:
                    factors = model.newton_factors(H, D, fixed) + (np.zeros(0, dtype=np.int64),) * 2
                    dq = model.newton_back_solve(factors[0], factors[1], f, fixed)
                else:
                    dq = model.newton_solve(H, D, f, fixed)
            except np.linalg.LinAlgError:
                raise StepFailure(CAUSES[kernels.STEP_SINGULAR], _worst_node(f, fixed)) from None
            q += dq
            v += (gamma_p / beta_p) * dq
            acc += dq / beta_p
            size = float(np.abs(dq).max())
            exact = springs is None or kernels._no_spring_compressed(springs, ev.tension)
            kink = kernels._taut_set_changed(tension_only, ev.tension, iterate_taut)
            small, theta, lag = kernels._newton_test(it, size, last_size, last_theta, tol, kink)
            if exact and small:
                converged = True
                break
            lagged = lagged or lag
            last_size, last_theta = size, theta
        if not converged:
            raise StepFailure(unconverged(self.max_iterations, np.max(np.abs(dq))), _worst_node(f, fixed))
        self.last_iterations = work.newton_iterations - iterations_before
        a_new = ((1.0 - af) / (1.0 - am)) * acc + a_known
        a_new[nodes] = acc[nodes]
        check_step(model, s.q, q, v)
        if self.reuse:
            self._keep(model, h, reuse, gave_up, factors, theta, 0 if factors is None else it)
        return DynamicState(q, v, acc, a_new)

    def _compiled_step(self, model, s: DynamicState, t: float, h: float, payout_rate: float,
                       kin: EndKinematics, taut: np.ndarray, reuse: bool) -> DynamicState:
        """The step in one call of kernels._alpha_step (reuse: starting on the kept matrix); its status
        code becomes the StepFailure the numpy path raises, and the evaluation of the new state is kept
        as last_evaluation. The factor arrays it factors into are new ones after a factorization was
        kept (the kept ones are only read), the same ones otherwise."""
        band = model.plain_band()
        nb = 9 * model.n_nodes
        shape = (nb, 2 * band[0] + band[1] + 1)
        factors = self._factors
        if factors is None or factors[0].shape != shape:
            factors = self._factors = (np.empty(shape), np.empty(nb, dtype=np.int64), np.empty(nb, dtype=np.int64),
                                       np.empty(nb, dtype=np.int64))
        kept = self.kept if reuse else None
        old = factors if kept is None else (kept.ab, kept.ipiv, kept.lower, kept.top)
        n = model.n_nodes
        q, v, acc, a_new, f, p_nodes = np.empty((6, n, 3))
        tension, strain = np.empty((2, n - 1))
        ends = np.empty((2, 3))
        nodal = np.empty((3, n, 3, 3))
        Q = model.torque(t + h)
        counts, info = self._counts, self._info
        counts.fill(0)
        status, node = kernels._alpha_step(
            s.q, s.v, s.acc, s.a, h, self.alpha_m, self.alpha_f, self.beta, self.gamma,
            self.newton_tol * max(model.length, 1.0), self.max_iterations, kin.nodes, kin.q, kin.v,
            model.b, model.plain_records, band, model.point_nodes,
            model._point_forces, Q, payout_rate, taut, q, v, acc, a_new, f, tension, strain, p_nodes, ends, nodal, counts, info,
            reuse, *old, *factors)
        work = self.counters
        iterations = int(counts[0])
        work.newton_iterations += iterations
        work.jacobian_evaluations += int(counts[3])
        work.lu_factorizations += int(counts[1])
        work.function_evaluations += int(counts[2])
        if status != kernels.STEP_OK:
            if status == kernels.STEP_NO_CONVERGENCE:
                raise StepFailure(unconverged(self.max_iterations, info[0]), int(node))
            if status == kernels.STEP_MOVED:
                raise StepFailure(moved_too_far(info[0], model.L.max()), int(node))
            raise StepFailure(CAUSES[status], int(node))
        self.last_iterations = iterations
        self.last_evaluation = Evaluation(f, tension, strain, p_nodes, Q, (ends[0], ends[1]), nodal[0], nodal[1],
                                          nodal[2])
        if self.reuse:
            factored = counts[1] > 0
            self._keep(model, h, reuse, counts[4] > 0, factors if factored else None, info[1] if reuse else 0.0,
                       int(counts[3]))
            if factored:
                self._factors = None
        return DynamicState(q, v, acc, a_new)
