"""Assembly of the global equations of motion (eqs. 29, 32) and of the banded Newton matrix.

Unknowns are the nodal positions q (N+1, 3); the nodal curvatures M follow from q through eq. 31
(spline.CurvatureSystem). The generalized nodal forces are, by virtue of virtual work through eq. 31,
    f = G_r + C^T S^-1 G_M   (+ body, point loads),
with (G_r, G_M) the assembled element forces of eq. 19. They include the inertia of the cable (the
consistent mass of eq. 25, cable plus added mass, acting on the spline of the nodal accelerations) and
of the body, so the equations of motion (eq. 32) read f(q, q_t, q_tt) = 0 at the free nodes.

The exact Jacobian of f in q is dense (S^-1 couples every node), but it factors as P^T H P with
P = [I; S^-1 C] and H block-tridiagonal. Newton systems (D - P^T H P) dq = rhs are therefore solved
as the equivalent banded augmented system in (dq, dM, mu) per node:
    D dq - H_rr dq - H_rM dM - C^T mu = rhs
           - H_Mr dq - H_MM dM + S  mu = 0
           - C    dq + S    dM         = 0
which has 9 unknowns per node and half-bandwidth 17, O(N) to factor.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_banded

from .element import CableProperties, ElementQuadrature, element_forces, element_state
from .ends import EndMotion, TowedBody
from .hydro import CurrentField, added_mass_blocks
from .spline import (CurvatureSystem, evaluate_element, gather_element_dofs, scatter_element_forces,
                     shape_functions)
from .torsion import torque

BLOCK = 9        # unknowns per node in the augmented Newton system: dq, dM, mu
HALF_BAND = 2 * BLOCK - 1


@dataclass
class Evaluation:
    """Everything computed from one state (q, v)."""
    f: np.ndarray            # generalized nodal forces incl. inertia (N+1, 3), N
    M: np.ndarray            # nodal curvatures (N+1, 3), 1/m
    tension: np.ndarray      # element tensions T_i (ne,), N
    tangents: np.ndarray     # nodal unit tangents (N+1, 3)
    torque: float            # Q = GJ tau, N m
    end_forces: tuple        # cable-only generalized forces on the end nodes (top, bottom), N
    nodal_dv: np.ndarray     # d f / d v of the forces applied at nodes (body drag) (N+1, 3, 3)
    nodal_da: np.ndarray     # d f / d q_tt of the forces applied at nodes (body inertia) (N+1, 3, 3)
    H_X: np.ndarray | None = None   # dG/dX (ne, 4, 4, 3, 3), element Jacobians
    H_V: np.ndarray | None = None   # dG/dV
    H_A: np.ndarray | None = None   # dG/dA (minus the consistent element mass)


class CableModel:
    """The discretised cable of one scenario: properties, element lengths, ends, loads."""

    def __init__(self, sc):
        c, env = sc.cable, sc.environment
        self.scenario = sc
        A = np.pi * c.diameter**2 / 4.0
        wet = (c.mass_per_length - env.water_density * A) * env.gravity
        self.props = CableProperties(
            EA=c.EA, EI=c.EI, GJ=c.GJ, mass_per_length=c.mass_per_length, diameter=c.diameter,
            water_density=env.water_density, cd_n=c.cd_normal, cd_t=c.cd_tangential,
            ca_n=c.ca_normal, ca_t=c.ca_tangential, weight=(0.0, 0.0, -wet))
        self.n_gauss = sc.solver.gauss_points
        self.current = CurrentField(env.current, env.current_profile)
        self.top_clamped = sc.top.bending == "clamped"
        self.bottom_clamped = sc.bottom.bending == "clamped"
        self.top_tangent = np.array(sc.top.tangent, dtype=float)
        self.bottom_tangent = np.array(sc.bottom.tangent, dtype=float)
        t0 = sc.solver.t_start
        self.top_motion = EndMotion(sc.top, t0) if sc.top.type in ("fixed", "prescribed") else None
        self.bottom_motion = EndMotion(sc.bottom, t0) if sc.bottom.type in ("fixed", "prescribed") else None
        self.body = TowedBody(sc.body, env.water_density) if sc.bottom.type == "body" else None
        self.point_loads = [(int(row[0]), np.array(row[1:4], dtype=float)) for row in c.point_loads]
        self.set_lengths(np.full(c.elements, c.length / c.elements))

    # ----------------------------------------------------------------- geometry
    def set_lengths(self, L: np.ndarray) -> None:
        """Set the unstretched element lengths (m), top element first, and rebuild what depends on them."""
        self.L = np.asarray(L, dtype=float).copy()
        self.quad = ElementQuadrature(self.L, self.n_gauss)
        self.spline = CurvatureSystem(self.L, self.top_clamped, self.bottom_clamped)
        self.b = self.spline.boundary_rhs(self.top_tangent, self.bottom_tangent)
        self._band_index = None

    @property
    def n_nodes(self) -> int:
        return self.L.size + 1

    def prescribed_nodes(self) -> list[int]:
        """Indices of nodes whose motion is prescribed (fixed or moving ends)."""
        nodes = []
        if self.top_motion is not None:
            nodes.append(0)
        if self.bottom_motion is not None:
            nodes.append(self.n_nodes - 1)
        return nodes

    def curvatures(self, q: np.ndarray) -> np.ndarray:
        return self.spline.curvatures(q, self.b)

    def twist_ends(self, t: float):
        """Prescribed end rotations (rad) or None for a free swivel, at time t."""
        def angle(end):
            return end.rotation + end.rotation_rate * (t - self.scenario.solver.t_start) \
                if end.twist == "fixed" else None
        return angle(self.scenario.top), angle(self.scenario.bottom)

    # ----------------------------------------------------------------- forces
    def evaluate(self, q: np.ndarray, v: np.ndarray, acc: np.ndarray, t: float,
                 want_jacobian: bool | str = False) -> Evaluation:
        """Generalized nodal forces (N) at positions q (m), velocities v (m/s), accelerations acc
        (m/s^2), time t (s), and optionally the Jacobian pieces."""
        p = self.props
        M = self.curvatures(q)
        X = gather_element_dofs(q, M)
        V = gather_element_dofs(v, self.spline.rates(v))
        Acc = gather_element_dofs(acc, self.spline.rates(acc))
        st = element_state(self.quad, X, p.EA)
        Q = torque(p.GJ, self.L, *self.twist_ends(t))
        u = self.current.velocity(st.r[..., 2])
        out = element_forces(self.quad, st, V, Acc, p, u, Q, want_jacobian)
        G = out[0]
        f = self.spline.generalized_nodal(*scatter_element_forces(G))
        # nodal tangents and end tensions from the spline at the element ends
        p_ends = np.einsum("ekj,ejc->ekc", self.quad.dphi_ends, X)          # (ne, 2, 3)
        p_nodes = np.concatenate([p_ends[:1, 0], p_ends[:, 1]], axis=0)
        tangents = p_nodes / np.linalg.norm(p_nodes, axis=1)[:, None]
        end_forces = (f[0].copy(), f[-1].copy())
        nodal_dv = np.zeros((self.n_nodes, 3, 3))
        nodal_da = np.zeros((self.n_nodes, 3, 3))
        for k_bottom, load in self.point_loads:
            f[self.n_nodes - 1 - k_bottom] += load
        if self.body is not None:
            u_body = self.current.velocity(np.array(q[-1, 2]))
            fb, dfb_dv = self.body.force(u_body - v[-1])
            f[-1] += fb - self.body.mass * acc[-1]
            nodal_dv[-1] += dfb_dv
            nodal_da[-1] -= self.body.mass * np.eye(3)
        ev = Evaluation(f=f, M=M, tension=st.tension, tangents=tangents, torque=Q,
                        end_forces=end_forces, nodal_dv=nodal_dv, nodal_da=nodal_da)
        if want_jacobian:
            ev.H_X, ev.H_V, ev.H_A = out[2], out[3], out[4]
        return ev

    def centreline(self, q: np.ndarray, points_per_element: int = 8) -> np.ndarray:
        """Points (m) along the spline centreline of eq. 16, node 0 first: points_per_element per
        element plus the last node, shape (ne * points_per_element + 1, 3)."""
        X = gather_element_dofs(q, self.curvatures(q))
        xi = np.arange(points_per_element) / points_per_element
        phi = shape_functions(xi, self.L)[0]
        return np.concatenate([evaluate_element(X, phi).reshape(-1, 3), q[-1:]], axis=0)

    def cable_mass(self) -> float:
        """Structural mass of the cable (kg): mass_per_length times the unstretched length."""
        return float(self.props.mass_per_length * self.L.sum())

    def kinetic_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """1/2 int v(s).(m + m_a) v(s) ds + 1/2 m_body |v_N|^2 (J), with v(s) the velocity spline."""
        X = gather_element_dofs(q, self.curvatures(q))
        V = gather_element_dofs(v, self.spline.rates(v))
        st = element_state(self.quad, X, self.props.EA)
        vs = evaluate_element(V, self.quad.phi)
        p = self.props
        m = added_mass_blocks(st.t, p.ca_n * p.rho_area, p.ca_t * p.rho_area) + p.mass_per_length * np.eye(3)
        ke = 0.5 * np.sum(self.quad.weights * np.einsum("ega,egab,egb->eg", vs, m, vs))
        if self.body is not None:
            ke += 0.5 * self.body.mass * float(v[-1] @ v[-1])
        return float(ke)

    # ----------------------------------------------------------------- energy (verification)
    def potential_energy(self, q: np.ndarray) -> float:
        """Strain energy 1/2 int(EA eps^2 + EI k^2) ds plus the potential of the distributed wet weight
        and of the body's wet weight (J). Used to check conservation in the tests."""
        p = self.props
        X = gather_element_dofs(q, self.curvatures(q))
        st = element_state(self.quad, X, p.EA)
        k2 = np.einsum("egc,egc->eg", st.rpp, st.rpp)
        strain = (0.5 * p.EA * np.sum(self.L * st.strain**2)
                  + 0.5 * p.EI * np.sum(self.quad.weights * k2))
        gravity = -np.sum(self.quad.weights * (st.r @ np.asarray(p.weight)))
        if self.body is not None:
            gravity -= float(self.body.weight @ q[-1])
        return float(strain + gravity)

    # ----------------------------------------------------------------- Newton matrix
    def newton_solve(self, H: np.ndarray, D: np.ndarray, rhs: np.ndarray, fixed: list[int]) -> np.ndarray:
        """Solve (D - P^T H P) dq = rhs for dq (N+1, 3), with dq = 0 at the fixed nodes.

        H: element Jacobian (ne, 4, 4, 3, 3) in (r_a, r_b, M_a, M_b) groups; D: nodal blocks (N+1, 3, 3).
        """
        n = self.n_nodes
        diag = np.zeros((n, BLOCK, BLOCK))
        up = np.zeros((n - 1, BLOCK, BLOCK))      # block (k, k+1)
        low = np.zeros((n - 1, BLOCK, BLOCK))     # block (k+1, k)
        node_of = (0, 1, 0, 1)
        slot = (slice(0, 3), slice(0, 3), slice(3, 6), slice(3, 6))
        for j in range(4):
            for m in range(4):
                target = {(0, 0): diag[:-1], (1, 1): diag[1:], (0, 1): up, (1, 0): low}[(node_of[j], node_of[m])]
                target[:, slot[j], slot[m]] -= H[:, j, m]
        diag[:, 0:3, 0:3] += D
        I3 = np.eye(3)
        s_lo, s_di, s_up = self.spline.S
        c_lo, c_di, c_up = self.spline.C

        def put(rows, cols, d, u, lo):
            diag[:, rows, cols] += d[:, None, None] * I3
            up[:, rows, cols] += u[:, None, None] * I3
            low[:, rows, cols] += lo[:, None, None] * I3

        r_, m_, mu_ = slice(0, 3), slice(3, 6), slice(6, 9)
        put(r_, mu_, -c_di, -c_lo[1:], -c_up[:-1])       # - C^T mu
        put(m_, mu_, s_di, s_up[:-1], s_lo[1:])          # + S mu
        put(mu_, m_, s_di, s_up[:-1], s_lo[1:])          # + S dM
        put(mu_, r_, -c_di, -c_up[:-1], -c_lo[1:])       # - C dq
        b = np.zeros((n, BLOCK))
        b[:, 0:3] = rhs
        for k in fixed:
            diag[k, r_, :] = 0.0
            diag[k, r_, r_] = I3
            if k < n - 1:
                up[k, r_, :] = 0.0
            if k > 0:
                low[k - 1, r_, :] = 0.0
            b[k, 0:3] = 0.0
        ab = np.zeros((2 * HALF_BAND + 1, n * BLOCK))
        rows, cols = self._band_indices()
        ab[HALF_BAND + rows - cols, cols] = np.concatenate([diag.ravel(), up.ravel(), low.ravel()])
        x = solve_banded((HALF_BAND, HALF_BAND), ab, b.ravel(), check_finite=False)
        return x.reshape(n, BLOCK)[:, 0:3]

    def _band_indices(self):
        """Global (row, col) of every entry of the diag, up and low block arrays, in ravel order."""
        if self._band_index is None:
            n = self.n_nodes
            a = np.arange(BLOCK)
            k = np.arange(n)[:, None, None]
            kk = np.arange(n - 1)[:, None, None]
            ai, bi = a[None, :, None], a[None, None, :]
            rows = [np.broadcast_to(BLOCK * k + ai, (n, BLOCK, BLOCK)),
                    np.broadcast_to(BLOCK * kk + ai, (n - 1, BLOCK, BLOCK)),
                    np.broadcast_to(BLOCK * (kk + 1) + ai, (n - 1, BLOCK, BLOCK))]
            cols = [np.broadcast_to(BLOCK * k + bi, (n, BLOCK, BLOCK)),
                    np.broadcast_to(BLOCK * (kk + 1) + bi, (n - 1, BLOCK, BLOCK)),
                    np.broadcast_to(BLOCK * kk + bi, (n - 1, BLOCK, BLOCK))]
            self._band_index = (np.concatenate([x.ravel() for x in rows]),
                                np.concatenate([x.ravel() for x in cols]))
        return self._band_index
