"""Static (steady) equilibrium: f(q, v_steady) = 0 under gravity, current and a steady tow velocity.

Damped Newton on the static residual with the banded augmented Jacobian, started from a catenary or
a pre-stretched straight line; step acceptance by Deuflhard's natural monotonicity test. When Newton
makes no progress (a towed cable that must swing far from its vertical start, an unstretched chain with
no stiffness), the iteration falls back to dynamic relaxation: damped backward-Euler pseudo dynamics
with the consistent mass, whose pseudo step grows while it converges, then Newton again.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from .ends import EndMotions
from .errors import ScenarioError, SolverDivergence
from .hydro import CurrentField
from .model import CableModel
from .outputs import compute_outputs


@dataclass
class StaticSolution:
    """Result of solve_static: node positions (m), node velocities (m/s, the steady tow velocity),
    the output dict (see OUTPUT_UNITS), iterations used and the final residual (N)."""
    positions: np.ndarray
    velocities: np.ndarray
    outputs: dict = field(default_factory=dict)
    iterations: int = 0
    residual: float = 0.0
    tension: np.ndarray | None = None     # element tensions (ne,), N


def _catenary_points(a_pos, b_pos, length, s):
    """Inextensible catenary through a_pos and b_pos (gravity along -z) at arc lengths s from a_pos."""
    d = b_pos - a_pos
    h = float(np.hypot(d[0], d[1]))
    v = float(d[2])
    if h < 1e-9 * length or length**2 <= h**2 + v**2:
        return None
    e_h = np.array([d[0], d[1], 0.0]) / h
    span = np.sqrt(length**2 - v**2)
    a = brentq(lambda a: 2.0 * a * np.sinh(h / (2.0 * a)) - span, h * 1e-3, h * 1e6)
    x0 = h / 2.0 - a * np.arcsinh(v / (2.0 * a * np.sinh(h / (2.0 * a))))
    x = x0 + a * np.arcsinh(s / a + np.sinh(-x0 / a))
    z = a * (np.cosh((x - x0) / a) - np.cosh(-x0 / a))
    return a_pos + x[:, None] * e_h + z[:, None] * np.array([0.0, 0.0, 1.0])


def _grounded_catenary_points(top, bottom, length, s, gradient=(0.0, 0.0)):
    """Inextensible catenary from ``top`` that meets the seabed tangentially and runs straight along it
    to ``bottom`` (an anchor on the seabed), at arc lengths s from the top (m); None if the line is too
    short to reach the seabed that way. gradient: the seabed's (slope_x, slope_y); the grounded part lies
    on the line of that slope through the anchor in the vertical plane of the two ends (the seabed's
    trace there), so that the start has the line's length on a sloping seabed too (a line drawn on a
    horizontal bottom and then lifted onto a slope of s along its normal was shortened by ~s^2/2, slack).

    In that plane (x along the ends' horizontal direction, z up) the catenary z = a cosh(x / a) + const
    leaves the grounded line (slope sigma, c = sqrt(1 + sigma^2)) tangentially, and the touchdown lies
    x_T = a w from the top, where c (cosh w - 1) - sigma (sinh w - w) = rise / a (rise: the top's height
    above the grounded line at the top's x); the suspended arc is a (c sinh w - sigma (cosh w - 1)). On a
    horizontal bottom (sigma = 0) w = arccosh(1 + rise / a), the classic case."""
    d = bottom - top
    span = float(np.hypot(d[0], d[1]))
    if span < 1e-9 * length:
        return None
    e_h = np.array([d[0], d[1], 0.0]) / span
    sigma = float(gradient[0] * e_h[0] + gradient[1] * e_h[1])     # the seabed's slope along e_h
    c = float(np.hypot(1.0, sigma))                                 # grounded length per horizontal metre
    rise = sigma * span - float(d[2])
    if rise <= 0.0 or length >= rise + c * span:
        return None

    def shape(a):             # (touchdown distance a w, suspended arc length) for the parameter a (m)
        if sigma == 0.0:
            w = np.arccosh(1.0 + rise / a)
        else:
            target = rise / a
            F = lambda w: c * (np.cosh(w) - 1.0) - sigma * (np.sinh(w) - w) - target
            hi = 1.0
            while F(hi) < 0.0:
                hi *= 2.0
            w = brentq(F, 0.0, hi, xtol=1e-15)
        drop = (rise + a * sigma * (np.sinh(w) - w)) / c            # a (cosh w - 1)
        return a * w, c * np.sqrt(drop * drop + 2.0 * a * drop) - sigma * drop

    def mismatch(a):          # horizontal extent of suspended + grounded parts minus the span
        x_t, suspended = shape(a)
        return x_t + (length - suspended) / c - span

    lo, hi = 1e-6 * length, 1e6 * length
    if not (mismatch(lo) < 0.0 < mismatch(hi) and shape(lo)[1] < length):
        return None
    a = brentq(mismatch, lo, hi)
    x_t, suspended = shape(a)
    if suspended > length:
        return None
    e_z = np.array([0.0, 0.0, 1.0])
    xi_t = np.arcsinh(sigma)
    touchdown = top + x_t * e_h + (float(d[2]) + sigma * (x_t - span)) * e_z
    u = np.clip(suspended - s, 0.0, None)                       # arc length above the touchdown point
    xi = a * (np.arcsinh(u / a - sigma) + xi_t)                 # horizontal distance back from it
    points = touchdown - xi[:, None] * e_h + (a * (np.cosh(xi / a - xi_t) - c))[:, None] * e_z
    grounded = s > suspended
    points[grounded] = touchdown + ((s[grounded] - suspended) / c)[:, None] * (e_h + sigma * e_z)
    return points


def _prestretched(model: CableModel, s: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Distances (m) of the nodes from the top of a straight line hanging along ``direction``, each
    element stretched by the weight it carries (so that the start has tension and lateral stiffness)."""
    w = np.asarray(model.props.weight)
    below = model.L[::-1].cumsum()[::-1] - 0.5 * model.L          # cable below each element's middle
    load = below[:, None] * w
    if model.body is not None:
        load = load + model.body.weight + model.body.thrust
    tension = np.clip(load @ direction, 0.0, None)
    return np.concatenate([[0.0], np.cumsum(model.L * (1.0 + tension / model.props.EA))])


def initial_guess(model: CableModel, sc) -> np.ndarray:
    """Straight line (free bottom) or catenary (both ends placed) node positions at t_start (m), lifted
    onto the seabed where they would lie below it (_onto_seabed)."""
    q = _unconstrained_guess(model, sc)
    return q if model.seabed is None else _onto_seabed(model, q)


def _onto_seabed(model: CableModel, q: np.ndarray) -> np.ndarray:
    """q (m) with the nodes below the seabed put onto it along its normal, and the elements between two
    such nodes given back their length along the seabed (the projection shortens an element by its
    angle with the plane: a straight start laid down a slope s by s^2/2, slack): from the placed end
    (node 0 if none is) outwards, each of them is moved along its projected direction to its length,
    and the nodes beyond it with it. With both ends placed only the projection is made (the grounded
    catenary lies on the seabed already); a line projected onto a point (a vertical one onto a flat
    seabed) stays piled there."""
    plane = model.seabed
    height = plane.height(q)
    below, on_plane = height < 0.0, height <= 0.0          # (on it after the projection)
    if not below.any():
        return q
    lifted = q - np.minimum(height, 0.0)[:, None] * plane.normal
    if model.top_prescribed and model.bottom_prescribed:
        return lifted
    n = q.shape[0]
    start, order = (n - 1, range(n - 2, -1, -1)) if model.bottom_prescribed else (0, range(1, n))
    out, shift, prev = lifted.copy(), np.zeros(3), start
    for k in order:
        if below[k] and on_plane[prev]:
            d = lifted[k] - lifted[prev]
            size, length = float(np.linalg.norm(d)), float(np.linalg.norm(q[k] - q[prev]))
            if size > 1e-9 * length:
                shift = shift + d * (length / size - 1.0)
        if shift.any():
            out[k] = lifted[k] + shift
        prev = k
    return out


def _unconstrained_guess(model: CableModel, sc) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(model.L)])
    length = s[-1]
    direction = np.array(sc.initial.direction, dtype=float)
    t0 = sc.solver.t_start
    ends = EndMotions(sc)
    top = ends.top.position(t0) if ends.top else None
    bottom = ends.bottom.position(t0) if ends.bottom else None
    if top is not None and bottom is not None:
        # both catenaries drawn for the line lengthened by the strain its own weight gives, so that the
        # start is taut (an unstretched element has no axial stiffness under the tension-only law)
        stretch = 1.0 + float(np.linalg.norm(model.props.weight)) * length / model.props.EA
        cat = _catenary_points(top, bottom, length * stretch, s * stretch)
        if cat is not None and model.seabed is not None and model.seabed.height(cat).min() < 0.0:
            grounded = _grounded_catenary_points(top, bottom, length * stretch, s * stretch,
                                                 (model.seabed.spec.slope_x, model.seabed.spec.slope_y))
            cat = cat if grounded is None else grounded
        if cat is not None:
            return cat
        return top + (s / length)[:, None] * (bottom - top)
    if top is not None:
        return top + _prestretched(model, s, direction)[:, None] * direction
    if bottom is not None:
        return bottom - (length - s)[:, None] * direction
    return s[:, None] * direction


def _static_residual(model, q, v, t):
    ev = model.evaluate(q, v, np.zeros_like(q), t, want_jacobian=True)
    f = ev.f.copy()
    f[model.prescribed_nodes()] = 0.0
    return ev, f


def _newton(model, q, v, t, fixed, tol_q, max_iterations):
    """Damped Newton with Deuflhard's natural monotonicity test: a step is accepted when the
    simplified Newton correction at the trial point (same Jacobian) is smaller than the step itself.
    Unlike a residual test, this is not fooled by the large residual that a small rotation of a very
    stiff cable creates. Returns (q, iterations, converged)."""
    ev, f = _static_residual(model, q, v, t)
    for it in range(1, max_iterations + 1):
        try:
            dq = model.newton_solve(ev.H_X, -ev.nodal_dq, f, fixed)
        except np.linalg.LinAlgError:            # no stiffness yet, e.g. an unstretched chain
            return q, it, False
        if not np.all(np.isfinite(dq)):
            return q, it, False
        size = np.abs(dq).max()
        if size <= tol_q:
            return q + dq, it, True
        step = 1.0
        for _ in range(6):
            ev_try, f_try = _static_residual(model, q + step * dq, v, t)
            if np.all(np.isfinite(f_try)):
                dq_bar = model.newton_solve(ev.H_X, -ev.nodal_dq, f_try, fixed)
                if np.abs(dq_bar).max() <= (1.0 - 0.25 * step) * size:
                    break
            step *= 0.5
        else:
            return q, it, False                  # no progress: rotations too large for Newton
        q, ev, f = q + step * dq, ev_try, f_try
    return q, max_iterations, False


# The static Newton stops 1000x tighter than a time step's: the equilibrium is the start of every run,
# and a slack or nearly slack element (the C1 blend of axial.py) makes one Newton step from a good
# guess far less accurate than its size suggests (a hanging chain's bottom-element tension was 2 % off).
STATIC_TOL_FACTOR = 1e-3


# Gravity (m/s^2) that sets the pseudo-time scale of dynamic relaxation (a scale only: it also serves
# scenarios with gravity switched off), and the nodal mass (relative to the mass of one metre of
# cable) added to every pseudo-inertia block so that no Newton row is empty.
RELAX_GRAVITY = 9.81
RELAX_NODAL_MASS = 1e-6


def _relax(model, q, v, t, fixed, tol_q, max_steps):
    """Dynamic relaxation: backward-Euler pseudo dynamics M (q_tt + c q_t) = f(q, v) with the model's
    consistent mass and damping c = 2 sqrt(g / length) (the pendulum frequency of the line, about
    critical), the pseudo step tau growing while the inner Newton converges. Stops when a step moves
    no node by more than STATIC_TOL_FACTOR * tol_q (m): at rest, not merely slow (a tensionless
    stretch on the seabed creeps by less than a looser bound per step, and Newton cannot finish it)."""
    length = float(model.L.sum())
    c = 2.0 * np.sqrt(RELAX_GRAVITY / length)
    tau, vel = 0.1 * np.sqrt(length / RELAX_GRAVITY), np.zeros_like(q)
    regularisation = RELAX_NODAL_MASS * model.props.mass_per_length * np.eye(3)
    for step in range(1, max_steps + 1):
        q_n, q_try, converged = q, q.copy(), False
        k = 1.0 / tau**2 + c / tau               # d(a_eff)/dq
        for _ in range(8):
            a_eff = (q_try - q_n - tau * vel) / tau**2 + c * (q_try - q_n) / tau
            ev = model.evaluate(q_try, v, a_eff, t, want_jacobian=True)
            f = ev.f
            f[fixed] = 0.0
            try:
                dq = model.newton_solve(ev.H_X + k * ev.H_A, k * (regularisation - ev.nodal_da) - ev.nodal_dq,
                                        f, fixed)
            except np.linalg.LinAlgError:
                break
            if not np.all(np.isfinite(dq)):
                break
            q_try = q_try + dq
            if np.abs(dq).max() <= tol_q:
                converged = True
                break
        if not converged:
            tau *= 0.25
            continue
        vel, q = (q_try - q_n) / tau, q_try
        tau *= 1.5
        if np.abs(q - q_n).max() <= STATIC_TOL_FACTOR * tol_q:
            return q, step
    return q, max_steps


def equilibrium(model: CableModel, q0: np.ndarray, v: np.ndarray, t: float, tol: float,
                max_rounds: int = 5):
    """Solve f(q, v) = 0 from q0 (see the module docstring). Returns (q, iterations, residual in N).

    Converged when a full Newton step moves no node by more than STATIC_TOL_FACTOR * tol (at least
    1e-13) of the cable length; tol is the time step's Newton tolerance, solver.newton_tol.
    """
    fixed = model.prescribed_nodes()
    length = max(float(model.L.sum()), 1.0)
    tol_q = tol * length
    q, total = q0.copy(), 0
    for _ in range(max_rounds):
        q, it, converged = _newton(model, q, v, t, fixed, max(STATIC_TOL_FACTOR * tol, 1e-13) * length, 30)
        total += it
        if converged:
            return q, total, float(np.abs(_static_residual(model, q, v, t)[1]).max())
        q, it = _relax(model, q, v, t, fixed, tol_q, 500)
        total += it
    f = _static_residual(model, q, v, t)[1]
    raise SolverDivergence(t, int(np.argmax(np.abs(f).max(axis=1))),
                           f"static equilibrium not found in {total} iterations "
                           f"(residual {np.abs(f).max():.3g} N)")


def solve_static(sc, model: CableModel | None = None) -> StaticSolution:
    """Static equilibrium of scenario ``sc`` at t_start (see module docstring).

    The current is included only if ``initial.with_current``; all nodes move with
    ``initial.ship_velocity`` (a steady tow), so the drag acts on current minus that velocity.
    """
    if sc.top.type == "free" and sc.bottom.type in ("free", "body"):
        raise ScenarioError("top.type", "a static equilibrium needs at least one end fixed or prescribed")
    model = model or CableModel(sc)
    if not sc.initial.with_current:
        model = model.with_current(CurrentField((0.0, 0.0, 0.0)))
    t0 = sc.solver.t_start
    v = np.tile(np.array(sc.initial.ship_velocity, dtype=float), (model.n_nodes, 1))
    q, iterations, residual = equilibrium(model, initial_guess(model, sc), v, t0, sc.solver.newton_tol)
    acc = np.zeros_like(q)
    outputs = compute_outputs(model, q, v, acc, t0, v[0], 0.0, 0.0)
    tension = model.evaluate(q, v, acc, t0).tension
    return StaticSolution(positions=q, velocities=v, outputs=outputs, iterations=iterations,
                          residual=residual, tension=tension)
