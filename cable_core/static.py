"""Static (steady) equilibrium: f(q, v_steady) = 0 under gravity, current and a steady tow velocity.

Newton's method on the static residual with the banded augmented Jacobian and a backtracking line
search, started from a straight line or a catenary. When a Newton step does not reduce the residual
(slack or buckled starts, where the tangent stiffness is indefinite), the iteration falls back to
mass-damped dynamic relaxation: (M / dtau^2 - K) dq = f, a pseudo-time implicit step whose pseudo
step dtau grows while the residual falls and shrinks when it does not, turning back into Newton near
the solution.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from .errors import ScenarioError, SolverDivergence
from .hydro import CurrentField
from .model import CableModel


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


def initial_guess(model: CableModel, sc) -> np.ndarray:
    """Straight line (free bottom) or catenary (both ends placed) node positions at t_start (m)."""
    s = np.concatenate([[0.0], np.cumsum(model.L)])
    length = s[-1]
    direction = np.array(sc.initial.direction, dtype=float)
    t0 = sc.solver.t_start
    top = model.top_motion.position(t0) if model.top_motion else None
    bottom = model.bottom_motion.position(t0) if model.bottom_motion else None
    if top is not None and bottom is not None:
        cat = _catenary_points(top, bottom, length, s)
        if cat is not None:
            return cat
        return top + (s / length)[:, None] * (bottom - top)
    if top is not None:
        return top + s[:, None] * direction
    if bottom is not None:
        return bottom - (length - s)[:, None] * direction
    return s[:, None] * direction


def _static_residual(model, q, v, t):
    ev = model.evaluate(q, v, np.zeros_like(q), t, want_jacobian=True)
    f = ev.f.copy()
    f[model.prescribed_nodes()] = 0.0
    return ev, f


def equilibrium(model: CableModel, q0: np.ndarray, v: np.ndarray, t: float, tol: float,
                max_iterations: int = 200):
    """Newton / dynamic-relaxation solve of f(q, v) = 0 from q0. Returns (q, iterations, residual)."""
    fixed = model.prescribed_nodes()
    q = q0.copy()
    ev, f = _static_residual(model, q, v, t)
    force_scale = max(float(np.abs(ev.f).max()), float(np.abs(model.props.weight).max()
                      * model.L.sum()), 1.0)
    mass_scale = model.props.mass_per_length * float(model.L.max())
    dtau = None              # pseudo time step of dynamic relaxation; None = pure Newton
    tol_q = tol * max(float(model.L.sum()), 1.0)
    if np.abs(f).max(initial=0.0) <= 1e-12 * force_scale:      # nothing free, or already balanced
        return q, 0, float(np.abs(f).max(initial=0.0))
    for it in range(1, max_iterations + 1):
        merit = float(np.sum(f * f))
        if dtau is None:
            H, D = ev.H_X, np.zeros_like(ev.nodal_da)
        else:   # pseudo-time step: the consistent mass / dtau^2, plus a nodal mass for the body
            H = ev.H_X + ev.H_A / dtau**2
            D = (mass_scale * np.eye(3) - ev.nodal_da) / dtau**2
        try:
            dq = model.newton_solve(H, D, f, fixed)
        except np.linalg.LinAlgError:        # no stiffness yet (e.g. an unstretched chain with EI = 0)
            dq = np.zeros_like(f)
        if not np.all(np.isfinite(dq)):
            dq = np.zeros_like(dq)
        accepted = False
        step = 1.0
        for _ in range(8 if dtau is None else 1):
            q_try = q + step * dq
            ev_try, f_try = _static_residual(model, q_try, v, t)
            if np.all(np.isfinite(f_try)) and np.sum(f_try * f_try) < (1.0 - 1e-4 * step) * merit:
                accepted = True
                break
            step *= 0.5
        if accepted:
            q, ev, f = q_try, ev_try, f_try
            if dtau is not None:
                dtau *= 2.0
                if dtau > 1e6:
                    dtau = None
            if np.max(np.abs(step * dq)) <= tol_q and np.abs(f).max() <= 1e-6 * force_scale:
                return q, it, float(np.abs(f).max())
        else:
            # Newton stalled: switch to (or continue with a smaller step of) dynamic relaxation
            dtau = 1.0 if dtau is None else dtau / 4.0
            if dtau < 1e-9:
                break
    raise SolverDivergence(t, int(np.argmax(np.abs(f).max(axis=1))) if f.size else 0,
                           f"static equilibrium not found in {max_iterations} iterations "
                           f"(residual {np.abs(f).max():.3g} N)")


def solve_static(sc, model: CableModel | None = None) -> StaticSolution:
    """Static equilibrium of scenario ``sc`` at t_start (see module docstring).

    The current is included only if ``initial.with_current``; all nodes move with
    ``initial.ship_velocity`` (a steady tow), so the drag acts on current minus that velocity.
    """
    from .simulation import compute_outputs   # outputs are shared with the dynamic simulation
    if sc.top.type == "free" and sc.bottom.type in ("free", "body"):
        raise ScenarioError("top.type", "a static equilibrium needs at least one end fixed or prescribed")
    model = model or CableModel(sc)
    saved_current = model.current
    if not sc.initial.with_current:
        model.current = CurrentField((0.0, 0.0, 0.0))
    try:
        t0 = sc.solver.t_start
        v = np.tile(np.array(sc.initial.ship_velocity, dtype=float), (model.n_nodes, 1))
        q, iterations, residual = equilibrium(model, initial_guess(model, sc), v, t0, sc.solver.newton_tol)
        acc = np.zeros_like(q)
        outputs = compute_outputs(model, q, v, acc, t0, v[0], 0.0)
        tension = model.evaluate(q, v, acc, t0).tension
    finally:
        model.current = saved_current
    return StaticSolution(positions=q, velocities=v, outputs=outputs, iterations=iterations,
                          residual=residual, tension=tension)
