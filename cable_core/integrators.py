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

from dataclasses import dataclass

import numpy as np

from . import kernels
from .ends import EndKinematics
from .model import Evaluation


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


class RK4:
    """Classical explicit Runge-Kutta, the paper's integrator. Its step takes the end kinematics, with
    accelerations, at t, t + h/2 and t + h (``stages``, in steps)."""

    name = "rk4"
    stages = (0.0, 0.5, 1.0)
    end_accelerations = True

    def __init__(self):
        self.counters = WorkCounters()
        self.last_evaluation = None      # (only the compiled implicit step hands its last one on)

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

    On the compiled path (model.evaluation == "numba") the whole step is one call of
    kernels._alpha_step (the same predictor, Newton loop, stopping test and checks, with a band LU of
    its own); otherwise it runs here on numpy and LAPACK, the reference. Its step takes the end
    kinematics at t + h (``stages``, in steps), without accelerations.
    """

    name = "implicit"
    stages = (1.0,)
    end_accelerations = False

    def __init__(self, rho_inf: float, newton_tol: float, max_iterations: int):
        self.alpha_m = (2.0 * rho_inf - 1.0) / (rho_inf + 1.0)
        self.alpha_f = rho_inf / (rho_inf + 1.0)
        self.gamma = 0.5 + self.alpha_f - self.alpha_m
        self.beta = 0.25 * (self.gamma + 0.5) ** 2
        self.newton_tol = newton_tol
        self.max_iterations = max_iterations
        self.last_iterations = 0
        self.counters = WorkCounters()
        self.last_evaluation = None      # the compiled step's evaluation of the state it returned
        self._counts = np.zeros(3, dtype=np.int64)     # the compiled step's counts of one call
        self._info = np.zeros(1)

    def step(self, model, s: DynamicState, t: float, h: float, payout_rate: float, ends: tuple,
             taut: np.ndarray | None = None) -> DynamicState:
        """The state at t + h (s) from s at t, the first element growing at payout_rate (m/s); ends: (the
        EndKinematics at t + h,); taut (ne,) bool: the elements taut at the start (the first iteration's
        springs; None: none)."""
        self.last_evaluation = None
        kin, = ends
        if taut is None or model.props.slack_width <= 0.0 or taut.size != model.L.size:
            taut = np.zeros(model.L.size, dtype=bool)     # (on the elastic law, springs change nothing)
        if model.evaluation == "numba":
            return self._compiled_step(model, s, t, h, payout_rate, kin, taut)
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
        acc = s.acc.copy()                                    # predictor: constant acceleration
        acc[nodes] = (kin.v - s.v[nodes]) / h
        q = q0 + beta_p * acc
        v = v0 + gamma_p * acc
        q[nodes], v[nodes] = kin.q, kin.v
        tol = self.newton_tol * max(model.length, 1.0)
        last_size = last_theta = 0.0
        lagged = False                                        # the friction's lagged Jacobian (kernels.LAG_*)
        iterate_taut = np.zeros(model.L.size, dtype=bool)     # the elements taut at the last iterate
        tension_only = model.props.slack_width > 0.0
        work = self.counters
        for it in range(1, self.max_iterations + 1):
            springs = taut if it == 1 and taut.any() else None
            ev = model.evaluate(q, v, acc, t + h, want_jacobian=True, payout_rate=payout_rate, springs=springs,
                                lagged_friction=lagged)
            work.newton_iterations += 1
            work.function_evaluations += 1
            work.jacobian_evaluations += 1
            work.lu_factorizations += 1
            f = ev.f                                          # (newton_solve ignores the fixed rows)
            if not np.isfinite(f.sum()):
                raise StepFailure(CAUSES[kernels.STEP_NONFINITE_RESIDUAL], int(np.argmax(~np.isfinite(f).all(1))))
            H = ev.H_X + (gamma_p / beta_p) * ev.H_V + ev.H_A / beta_p
            D = -ev.nodal_dq - (gamma_p / beta_p) * ev.nodal_dv - ev.nodal_da / beta_p
            try:
                dq = model.newton_solve(H, D, f, fixed)
            except np.linalg.LinAlgError:
                raise StepFailure(CAUSES[kernels.STEP_SINGULAR], int(np.argmax(np.abs(f).max(1)))) from None
            q += dq
            v += (gamma_p / beta_p) * dq
            acc += dq / beta_p
            size = float(np.abs(dq).max())
            exact = springs is None or kernels._no_spring_compressed(springs, ev.tension)
            kink = kernels._taut_set_changed(tension_only, ev.tension, iterate_taut)
            small, theta, lag = kernels._newton_test(it, size, last_size, last_theta, tol, kink)
            if exact and small:
                break
            lagged = lagged or lag
            last_size, last_theta = size, theta
        else:
            raise StepFailure(unconverged(self.max_iterations, np.max(np.abs(dq))), int(np.argmax(np.abs(f).max(1))))
        self.last_iterations = it
        a_new = ((1.0 - af) / (1.0 - am)) * acc + a_known
        a_new[nodes] = acc[nodes]
        check_step(model, s.q, q, v)
        return DynamicState(q, v, acc, a_new)

    def _compiled_step(self, model, s: DynamicState, t: float, h: float, payout_rate: float,
                       kin: EndKinematics, taut: np.ndarray) -> DynamicState:
        """The step in one call of kernels._alpha_step; its status code becomes the StepFailure the
        numpy path raises, and the evaluation of the new state is kept as last_evaluation."""
        n = model.n_nodes
        q, v, acc, a_new, f, p_nodes = np.empty((6, n, 3))
        tension = np.empty(n - 1)
        ends = np.empty((2, 3))
        nodal = np.empty((3, n, 3, 3))
        Q = model.torque(t + h)
        counts, info = self._counts, self._info
        counts.fill(0)
        status, node = kernels._alpha_step(
            s.q, s.v, s.acc, s.a, h, self.alpha_m, self.alpha_f, self.beta, self.gamma,
            self.newton_tol * max(model.length, 1.0), self.max_iterations, kin.nodes, kin.q, kin.v,
            model.b, model.plain_records, model.plain_band(), model.point_nodes,
            model._point_forces, Q, payout_rate, taut, q, v, acc, a_new, f, tension, p_nodes, ends, nodal, counts, info)
        work = self.counters
        iterations = int(counts[0])
        work.newton_iterations += iterations
        work.jacobian_evaluations += iterations
        work.lu_factorizations += int(counts[1])
        work.function_evaluations += int(counts[2])
        if status != kernels.STEP_OK:
            if status == kernels.STEP_NO_CONVERGENCE:
                raise StepFailure(unconverged(self.max_iterations, info[0]), int(node))
            if status == kernels.STEP_MOVED:
                raise StepFailure(moved_too_far(info[0], model.L.max()), int(node))
            raise StepFailure(CAUSES[status], int(node))
        self.last_iterations = iterations
        self.last_evaluation = Evaluation(f, tension, p_nodes, Q, (ends[0], ends[1]), nodal[0], nodal[1], nodal[2])
        return DynamicState(q, v, acc, a_new)
