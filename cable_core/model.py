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
which has 9 unknowns per node, O(N) to factor. Stored per node in the order (dq, mu, dM): the
half-bandwidth is then 17 in the interior and 21 with a not-a-knot end (where C reaches two nodes),
against 24 in the order (dq, dM, mu); LAPACK's band storage uses the widest for every row.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.linalg import lapack

from . import kernels
from .axial import axial_energy
from .element import CableProperties, ElementQuadrature, element_forces, element_state
from .ends import PRESCRIBED_TYPES, TowedBody, prescribed_nodes
from .hydro import EYE3, CurrentField, added_mass_blocks
from .seabed import GROUNDED_BAND, SeabedPlane, contact_load
from .spline import (CurvatureSystem, evaluate_element, gather_element_dofs, scatter_element_forces,
                     shape_functions)
from .torsion import torque

BLOCK = 9        # unknowns per node in the augmented Newton system, stored in this order:
DQ, MU, DM = 0, 3, 6     # dq, mu, dM (slot of the first component)


@dataclass
class Evaluation:
    """Everything computed from one state (q, v); ``tangents``, the nodal unit tangents (N+1, 3), are
    the slopes' directions, computed when first asked for."""
    f: np.ndarray            # generalized nodal forces incl. inertia (N+1, 3), N
    tension: np.ndarray      # element tensions T_i (ne,), N
    strain: np.ndarray       # element strains eps_i (ne,) the axial law reads (no rate term)
    slopes: np.ndarray       # the centreline's slope dr/ds at the nodes (N+1, 3)
    torque: float            # Q = GJ tau, N m
    end_forces: tuple        # cable-only generalized forces on the end nodes (top, bottom), N
    nodal_dq: np.ndarray     # d f / d q of the forces applied at nodes (body: seabed, waterline) (N+1, 3, 3)
    nodal_dv: np.ndarray     # d f / d v of the forces applied at nodes (body: drag, seabed) (N+1, 3, 3)
    nodal_da: np.ndarray     # d f / d q_tt of the forces applied at nodes (body inertia) (N+1, 3, 3)
    H_X: np.ndarray | None = None   # dG/dX (ne, 4, 4, 3, 3), element Jacobians
    H_V: np.ndarray | None = None   # dG/dV
    H_A: np.ndarray | None = None   # dG/dA (minus the consistent element mass)

    @cached_property
    def tangents(self) -> np.ndarray:
        """Nodal unit tangents (N+1, 3), from top to bottom."""
        return kernels.unit_rows(self.slopes)


class CableModel:
    """The discretised cable of one scenario: properties, element lengths, ends, loads.

    compiled: evaluate with the numba kernel (kernels.py) or with numpy; default kernels.ENABLED
    (numba importable and CABLE_CORE_JIT not "0"). Both give the same results to round-off.
    """

    def __init__(self, sc, compiled: bool | None = None):
        c, env = sc.cable, sc.environment
        self.scenario = sc
        self.compiled = kernels.ENABLED if compiled is None else bool(compiled) and kernels.numba is not None
        A = np.pi * c.diameter**2 / 4.0
        rho = env.water_density if env.medium == "water" else 0.0       # in air: no fluid loads at all
        wet = (c.mass_per_length - rho * A) * env.gravity
        self.props = CableProperties(
            EA=c.EA, slack_width=c.slack_smoothing if c.compression == "none" else 0.0,
            damping_ratio=c.axial_damping_ratio,
            EI=c.EI, GJ=c.GJ, mass_per_length=c.mass_per_length, diameter=c.diameter,
            water_density=rho, cd_n=c.cd_normal, cd_t=c.cd_tangential,
            ca_n=c.ca_normal, ca_t=c.ca_tangential, weight=(0.0, 0.0, -wet), buoyancy=rho * A * env.gravity)
        self.n_gauss = sc.solver.gauss_points
        # torsion.torque is 0 without torsional stiffness or with a free swivel at either end
        self._no_torque = c.GJ == 0.0 or sc.top.twist != "fixed" or sc.bottom.twist != "fixed"
        self._current = CurrentField(env.current, env.current_profile)
        self.top_clamped = sc.top.bending == "clamped"
        self.bottom_clamped = sc.bottom.bending == "clamped"
        self.top_tangent = np.array(sc.top.tangent, dtype=float)
        self.bottom_tangent = np.array(sc.bottom.tangent, dtype=float)
        # the ends whose motion is prescribed (ends.EndMotions: the Simulation owns and moves them)
        self.top_prescribed = sc.top.type in PRESCRIBED_TYPES
        self.bottom_prescribed = sc.bottom.type in PRESCRIBED_TYPES
        self.body = TowedBody(sc.body, rho, env.gravity) if sc.bottom.type == "body" else None
        self.seabed = SeabedPlane(sc.seabed) if sc.seabed is not None else None
        self.point_loads = [(int(row[0]), np.array(row[1:4], dtype=float)) for row in c.point_loads]
        self._point_forces = np.array([load for _, load in self.point_loads], dtype=float).reshape(-1, 3)
        self._band_pattern = None       # BandedPattern of the Newton matrix, kept across equal-size meshes
        self.records = None             # kernels.Records of the compiled path (three or more nodes)
        self.set_lengths(np.full(c.elements, c.length / c.elements))

    # ----------------------------------------------------------------- geometry
    def set_lengths(self, L: np.ndarray) -> None:
        """Set the unstretched element lengths (m), top element first, and rebuild what depends on them."""
        self.L = np.asarray(L, dtype=float).copy()
        self.length = float(self.L.sum())          # m, unstretched
        self._prescribed = prescribed_nodes(self.top_prescribed, self.bottom_prescribed, self.L.size + 1)
        self.quad = ElementQuadrature(self.L, self.n_gauss)
        self.spline = CurvatureSystem(self.L, self.top_clamped, self.bottom_clamped)
        self.b = self.spline.boundary_rhs(self.top_tangent, self.bottom_tangent)
        # the point loads' rows of f (counted from the bottom node in the scenario)
        self.point_nodes = np.array([self.L.size - k for k, _ in self.point_loads], dtype=np.int64)
        if self.compiled and self.spline.lu_factors is not None:
            p = self.props
            self.records = kernels.Records(
                kernels.mesh_record(self.spline, self.quad), kernels.material_record(p),
                kernels.hydro_record(p, self.current), kernels.seabed_record(self.seabed),
                kernels.body_record(self.body))
        else:
            self.records = None

    @property
    def records(self):
        """The kernels.Records of the compiled path (None on numpy); also kept as plain_records, the
        plain tuples the compiled step takes (kernels.plain)."""
        return self._records

    @records.setter
    def records(self, value) -> None:
        self._records = value
        self.plain_records = None if value is None else kernels.plain(value)

    @property
    def current(self) -> CurrentField:
        """The water's velocity field."""
        return self._current

    def with_current(self, field: CurrentField) -> "CableModel":
        """A copy of this model in current `field` (statics without current); this one is unchanged.
        The copy shares the mesh: give neither new lengths while the other is in use."""
        other = copy.copy(self)
        other._current = field
        if self.records is not None:
            other.records = self.records._replace(hydro=kernels.hydro_record(self.props, field))
        return other

    @property
    def evaluation(self) -> str:
        """How evaluate() runs now: "numba" (the kernel; three or more nodes) or "numpy"."""
        return "numba" if self.records is not None else "numpy"

    @property
    def n_nodes(self) -> int:
        return self.L.size + 1

    def prescribed_nodes(self) -> list[int]:
        """Indices of nodes whose motion is prescribed (fixed or moving ends)."""
        return list(self._prescribed)

    def curvatures(self, q: np.ndarray) -> np.ndarray:
        return self.spline.curvatures(q, self.b)

    def twist_ends(self, t: float):
        """Prescribed end rotations (rad) or None for a free swivel, at time t."""
        def angle(end):
            return end.rotation + end.rotation_rate * (t - self.scenario.solver.t_start) \
                if end.twist == "fixed" else None
        return angle(self.scenario.top), angle(self.scenario.bottom)

    def torque(self, t: float) -> float:
        """The torsion moment Q = GJ tau (N m) at time t (s), from the ends' twist angles."""
        if self._no_torque:
            return 0.0
        return torque(self.props.GJ, self.length, *self.twist_ends(t))

    # ----------------------------------------------------------------- forces
    def evaluate(self, q: np.ndarray, v: np.ndarray, acc: np.ndarray, t: float,
                 want_jacobian: bool | str = False, payout_rate: float = 0.0,
                 springs: np.ndarray | None = None, lagged_friction: bool = False) -> Evaluation:
        """Generalized nodal forces (N) at positions q (m), velocities v (m/s), accelerations acc
        (m/s^2), time t (s), and optionally the Jacobian pieces; payout_rate (m/s): how fast the first
        element's unstretched length grows (the axial damper acts on the material strain rate);
        springs: elements that push back when compressed (element.element_state); lagged_friction: the
        seabed friction's Jacobians at a fixed sliding speed (seabed.contact_load's lagged)."""
        p = self.props
        Q = self.torque(t)
        if self.records is not None:          # compiled: cable, point loads and body in one call
            f, tension, strain, slopes, ends, nodal, H_X, H_V, H_A = kernels.nodal_forces(
                self.plain_records, self.b, self.point_nodes, self._point_forces, q, v, acc, Q, payout_rate,
                want_jacobian, springs, lagged_friction)
            return Evaluation(f=f, tension=tension, strain=strain, slopes=slopes, torque=Q, end_forces=(ends[0], ends[1]),
                              nodal_dq=nodal[0], nodal_dv=nodal[1], nodal_da=nodal[2], H_X=H_X, H_V=H_V, H_A=H_A)
        contact = (*self.seabed.parameters(), lagged_friction) if self.seabed is not None else None
        f, tension, strain, slopes, H_X, H_V, H_A = self._cable_forces(self.spline, self.b, self.quad, p, self.current,
                                                                 contact, q, v, acc, Q, payout_rate, want_jacobian,
                                                                 springs)
        end_forces = (f[0].copy(), f[-1].copy())
        nodal_dq = np.zeros((self.n_nodes, 3, 3))
        nodal_dv = np.zeros((self.n_nodes, 3, 3))
        nodal_da = np.zeros((self.n_nodes, 3, 3))
        for node, load in zip(self.point_nodes, self._point_forces):
            f[node] += load
        if self.body is not None:
            u_body = self.current.velocity(q[-1, 2])
            fb, dfb_dv, dfb_dz = self.body.force(u_body - v[-1], q[-1, 2])
            f[-1] += fb - self.body.mass * acc[-1]
            nodal_dv[-1] += dfb_dv
            nodal_dq[-1, 2, 2] += dfb_dz
            nodal_da[-1] -= self.body.mass * EYE3
            if self.seabed is not None:          # the body as a point on the seabed (seabed.py)
                fc, dc_dq, dc_dv = self.seabed.body_contact(q[-1], v[-1], lagged_friction)
                f[-1] += fc
                nodal_dq[-1] += dc_dq
                nodal_dv[-1] += dc_dv
        return Evaluation(f=f, tension=tension, strain=strain, slopes=slopes, torque=Q, end_forces=end_forces,
                          nodal_dq=nodal_dq, nodal_dv=nodal_dv, nodal_da=nodal_da, H_X=H_X, H_V=H_V, H_A=H_A)

    @staticmethod
    def _cable_forces(spline, b, quad, p, current, seabed, q, v, acc, Q, payout_rate, want_jacobian, springs):
        """The cable's part of evaluate on numpy (kernels._cable_forces is its compiled twin):
        element.py's vectorised element forces, assembled at the nodes through eq. 31; returns the
        nodal forces, element tensions and strains, nodal slopes and the element Jacobians."""
        M, Mv, Ma = spline.curvatures_and_rates(q, v, acc, b)
        X, V = gather_element_dofs(q, M), gather_element_dofs(v, Mv)
        st = element_state(quad, X, p, V, payout_rate, springs)
        u = current.velocity(st.r[..., 2])
        G, H_X, H_V, H_A = element_forces(quad, st, V, gather_element_dofs(acc, Ma), p, u, Q, want_jacobian,
                                          seabed)
        # nodal slopes: the spline's at the element ends
        p_ends = np.einsum("ekj,ejc->ekc", quad.dphi_ends, X)          # (ne, 2, 3)
        p_nodes = np.concatenate([p_ends[:1, 0], p_ends[:, 1]], axis=0)
        f = spline.generalized_nodal(*scatter_element_forces(G))
        return f, st.tension, st.strain, p_nodes, H_X, H_V, H_A

    def centreline(self, q: np.ndarray, points_per_element: int = 8) -> np.ndarray:
        """Points (m) along the spline centreline of eq. 16, node 0 first: points_per_element per
        element plus the last node, shape (ne * points_per_element + 1, 3)."""
        X = gather_element_dofs(q, self.curvatures(q))
        xi = np.arange(points_per_element) / points_per_element
        phi = shape_functions(xi, self.L)[0]
        return np.concatenate([evaluate_element(X, phi).reshape(-1, 3), q[-1:]], axis=0)

    def seabed_contact(self, q: np.ndarray, v: np.ndarray) -> dict:
        """Where the cable lies on the seabed, from the quadrature points of state (q, v): touchdown_x,
        touchdown_y (m, the first point from the top within GROUNDED_BAND diameters of the seabed,
        interpolated between quadrature points; NaN if none), grounded_length (m of unstretched cable
        within that band), seabed_force_total (N, magnitude of
        the seabed's total force on cable and body) and body_altitude (m, the bottom end's height above
        the seabed). Only for a model with a seabed."""
        nan = float("nan")
        sb = self.seabed
        X = gather_element_dofs(q, self.curvatures(q))
        r = evaluate_element(X, self.quad.phi)                                      # (ne, ng, 3)
        vel = evaluate_element(gather_element_dofs(v, self.spline.rates(v)), self.quad.phi)
        p = evaluate_element(X, self.quad.dphi)
        t = p / np.linalg.norm(p, axis=-1, keepdims=True)
        if self.records is not None:        # compiled: the contact law without its derivatives
            total = np.empty(3)
            kernels._seabed_force_total(r, vel, t, self.quad.weights, self.plain_records[3], self.body is not None,
                                        q[-1], v[-1], total)
        else:
            total = np.einsum("eg,egc->c", self.quad.weights, contact_load(r, vel, t, *sb.parameters())[0])
            if self.body is not None:
                total = total + sb.body_contact(q[-1], v[-1])[0]
        points = np.concatenate([q[:1], r.reshape(-1, 3)])                         # top, then along s
        heights = sb.height(points) - GROUNDED_BAND * self.props.diameter       # < 0: on the seabed
        touching = np.flatnonzero(heights < 0.0)
        if touching.size:
            k = touching[0]
            w = heights[k - 1] / (heights[k - 1] - heights[k]) if k > 0 else 0.0
            touchdown = points[k - 1] + w * (points[k] - points[k - 1]) if k > 0 else points[k]
        else:
            touchdown = np.full(3, nan)
        return {"touchdown_x": float(touchdown[0]), "touchdown_y": float(touchdown[1]),
                "grounded_length": float(self.quad.weights[heights[1:].reshape(r.shape[:2]) < 0.0].sum()),
                "seabed_force_total": float(np.linalg.norm(total)),
                "body_altitude": float(sb.height(q[-1]))}

    def cable_mass(self) -> float:
        """Structural mass of the cable (kg): mass_per_length times the unstretched length."""
        return float(self.props.mass_per_length * self.L.sum())

    def seabed_penetrations(self, q: np.ndarray) -> np.ndarray | None:
        """The cable's penetration into the seabed (m, > 0 in contact) at the Gauss points (ne, ng) at
        positions q (m); None without a seabed."""
        if self.seabed is None:
            return None
        X = gather_element_dofs(q, self.curvatures(q))
        return (self.seabed.point - evaluate_element(X, self.quad.phi)) @ self.seabed.normal

    def kinetic_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """1/2 int v(s).(m + m_a) v(s) ds + 1/2 m_body |v_N|^2 (J), with v(s) the velocity spline."""
        X = gather_element_dofs(q, self.curvatures(q))
        V = gather_element_dofs(v, self.spline.rates(v))
        st = element_state(self.quad, X, self.props)
        vs = evaluate_element(V, self.quad.phi)
        p = self.props
        m = added_mass_blocks(st.t, p.ca_n * p.rho_area, p.ca_t * p.rho_area) + p.mass_per_length * EYE3
        ke = 0.5 * np.sum(self.quad.weights * np.einsum("ega,egab,egb->eg", vs, m, vs))
        if self.body is not None:
            ke += 0.5 * self.body.mass * float(v[-1] @ v[-1])
        return float(ke)

    # ----------------------------------------------------------------- energy (verification)
    def potential_energy(self, q: np.ndarray) -> float:
        """Strain energy sum(L_i U(eps_i)) + 1/2 int(EI k^2) ds (U of the axial law, axial.py) plus the
        potential of the distributed wet weight and of the body's wet weight (J). Used to check
        conservation in the tests."""
        p = self.props
        X = gather_element_dofs(q, self.curvatures(q))
        st = element_state(self.quad, X, p)
        k2 = np.einsum("egc,egc->eg", st.rpp, st.rpp)
        strain = (np.sum(self.L * axial_energy(st.strain, p.EA, p.slack_width))
                  + 0.5 * p.EI * np.sum(self.quad.weights * k2))
        gravity = -np.sum(self.quad.weights * (st.r @ np.asarray(p.weight)))
        if self.body is not None:
            gravity -= float(self.body.weight @ q[-1])
        return float(strain + gravity)

    # ----------------------------------------------------------------- Newton matrix
    def band_pattern(self, fixed: list[int]) -> "BandedPattern":
        """The BandedPattern of the Newton matrix for this mesh and these fixed nodes (kept while they
        stay; its couplings follow the current element lengths)."""
        key = tuple(fixed)
        pattern = self._band_pattern
        if pattern is None or pattern.fixed != key or pattern.n != self.n_nodes:
            pattern = self._band_pattern = BandedPattern(self.spline, self.n_nodes, key)
        elif pattern.spline is not self.spline:          # new lengths, same pattern (payout)
            pattern.set_spline(self.spline)
        return pattern

    def plain_band(self) -> tuple:
        """kernels.plain of the Newton matrix's Band for this mesh and the prescribed nodes (the
        compiled step's argument; band_pattern's, without its checks while the mesh stays)."""
        pattern = self._band_pattern
        if pattern is None or pattern.spline is not self.spline or pattern.fixed != self._prescribed:
            pattern = self.band_pattern(self.prescribed_nodes())
        return pattern.plain_band

    def newton_solve(self, H: np.ndarray, D: np.ndarray, rhs: np.ndarray, fixed: list[int]) -> np.ndarray:
        """Solve (D - P^T H P) dq = rhs for dq (N+1, 3), with dq = 0 at the fixed nodes.

        H: element Jacobian (ne, 4, 4, 3, 3) in (r_a, r_b, M_a, M_b) groups; D: nodal blocks (N+1, 3, 3).
        On the numba path with the compiled band LU (kernels._newton_matrix_solve: the same matrix, no
        BLAS, so a result does not depend on the host's BLAS kernel), else with LAPACK (newton_factors,
        newton_back_solve: dgbsv's dgbtrf and dgbtrs).
        """
        if self.evaluation != "numba":
            return self.newton_back_solve(*self.newton_factors(H, D, fixed), rhs, fixed)
        pattern = self.band_pattern(fixed)
        x = self._newton_rhs(pattern, rhs)
        if not kernels._newton_matrix_solve(np.ascontiguousarray(H, dtype=float), np.ascontiguousarray(D, dtype=float),
                                            x, pattern.plain_band):
            raise np.linalg.LinAlgError("singular Newton matrix")
        return self._newton_dq(pattern, x)

    def newton_factors(self, H: np.ndarray, D: np.ndarray, fixed: list[int]) -> tuple:
        """LAPACK dgbtrf's factors (ab, ipiv) of newton_solve's matrix (band storage; the numpy path's, which
        a kept Newton matrix holds, solver.reuse_newton_matrix)."""
        pattern = self.band_pattern(fixed)
        ab, ipiv, info = lapack.dgbtrf(pattern.matrix(H, D), pattern.kl, pattern.ku, overwrite_ab=True)
        if info != 0:
            raise np.linalg.LinAlgError("singular Newton matrix")
        return ab, ipiv

    def newton_back_solve(self, ab: np.ndarray, ipiv: np.ndarray, rhs: np.ndarray, fixed: list[int]) -> np.ndarray:
        """newton_solve's dq (N+1, 3) from newton_factors' factors (LAPACK dgbtrs)."""
        pattern = self.band_pattern(fixed)
        x, _ = lapack.dgbtrs(ab, pattern.kl, pattern.ku, self._newton_rhs(pattern, rhs), ipiv, overwrite_b=True)
        return self._newton_dq(pattern, x)

    def _newton_rhs(self, pattern: "BandedPattern", rhs: np.ndarray) -> np.ndarray:
        """The augmented system's right-hand side (flat): rhs (N+1, 3) on the dq rows, 0 on the fixed ones."""
        b = np.zeros((self.n_nodes, BLOCK))
        b[:, DQ:DQ + 3] = rhs
        b[pattern.fixed_nodes, DQ:DQ + 3] = 0.0
        return b.ravel()

    def _newton_dq(self, pattern: "BandedPattern", x: np.ndarray) -> np.ndarray:
        """dq (N+1, 3) of the augmented system's solution x (flat), exactly 0 at the fixed nodes (pivoting
        may leave round-off in the rows dq_k = 0)."""
        dq = x.reshape(self.n_nodes, BLOCK)[:, DQ:DQ + 3]
        dq[pattern.fixed_nodes] = 0.0
        return dq


class BandedPattern:
    """Where each entry of the augmented Newton matrix goes in LAPACK dgbsv band storage (kl extra
    rows of LU workspace on top), for one node count, end types and set of fixed nodes (rows dq_k = 0):
    built once, then every matrix is a single bincount. The constant eq.-31 couplings take their
    values from the current spline (set_spline after a change of element lengths). The band is the
    pattern's own: half-width 17 in the interior, 21 next to a not-a-knot end (where C reaches two
    nodes)."""

    # the constant couplings: (row slot, column slot, operator, sign, transposed):
    # -C^T mu and S^T mu on the dq and dM rows, S dM - C dq on the mu rows (times I3)
    COUPLINGS = ((DQ, MU, "C", -1.0, True), (DM, MU, "S", 1.0, True), (MU, DM, "S", 1.0, False),
                 (MU, DQ, "C", -1.0, False))

    def __init__(self, spline, n: int, fixed: tuple):
        self.n = n
        self.fixed = fixed
        self.fixed_nodes = np.array(fixed, dtype=int)
        nb = n * BLOCK
        free_row = np.ones(nb, dtype=bool)
        for k in fixed:
            free_row[BLOCK * k + DQ:BLOCK * k + DQ + 3] = False
        c3 = np.arange(3)
        places = []        # (rows, cols) of each group
        # element blocks -H[e, j, m, a, b]
        node_of, slot = np.array([0, 1, 0, 1]), np.array([DQ, DQ, DM, DM])
        e = np.arange(n - 1)[:, None, None, None, None]
        j = np.arange(4)[None, :, None, None, None]
        m = np.arange(4)[None, None, :, None, None]
        a, b = c3[None, None, None, :, None], c3[None, None, None, None, :]
        rows = np.broadcast_to(BLOCK * (e + node_of[j]) + slot[j] + a, (n - 1, 4, 4, 3, 3)).ravel()
        cols = np.broadcast_to(BLOCK * (e + node_of[m]) + slot[m] + b, (n - 1, 4, 4, 3, 3)).ravel()
        self.h_keep = free_row[rows]
        places.append((rows[self.h_keep], cols[self.h_keep]))
        # nodal blocks D[k, a, b] on the dq rows
        k = np.arange(n)[:, None, None]
        rows = np.broadcast_to(BLOCK * k + DQ + c3[None, :, None], (n, 3, 3)).ravel()
        cols = np.broadcast_to(BLOCK * k + DQ + c3[None, None, :], (n, 3, 3)).ravel()
        self.d_keep = free_row[rows]
        places.append((rows[self.d_keep], cols[self.d_keep]))
        self.coupling_keep = []
        for row_slot, col_slot, op, _, transpose in self.COUPLINGS:
            kk, ll, _ = getattr(spline, op).entries(transpose)
            rows = (BLOCK * kk[:, None] + row_slot + c3).ravel()
            cols = (BLOCK * ll[:, None] + col_slot + c3).ravel()
            keep = free_row[rows]
            self.coupling_keep.append(keep)
            places.append((rows[keep], cols[keep]))
        fixed_rows = np.flatnonzero(~free_row)
        places.append((fixed_rows, fixed_rows))
        rows = np.concatenate([r for r, _ in places])
        cols = np.concatenate([c for _, c in places])
        self.kl = int(max(0, (rows - cols).max()))
        self.ku = int(max(0, (cols - rows).max()))
        self.shape = (2 * self.kl + self.ku + 1, nb)
        self.index = (self.kl + self.ku + rows - cols) * nb + cols
        # the same places in the compiled band LU's storage (kernels._band_factor: LAPACK's, transposed),
        # per entry of H and D (-1: a dropped row) and for the constant couplings
        compiled = cols * self.shape[0] + self.kl + self.ku + rows - cols
        n_h, n_d = int(self.h_keep.sum()), int(self.d_keep.sum())
        self.h_pos = np.full(self.h_keep.size, -1, dtype=np.int64)
        self.h_pos[self.h_keep] = compiled[:n_h]
        self.d_pos = np.full(self.d_keep.size, -1, dtype=np.int64)
        self.d_pos[self.d_keep] = compiled[n_h:n_h + n_d]
        self.c_pos = compiled[n_h + n_d:].astype(np.int64)
        self.row_end = np.full(nb, -1, dtype=np.int64)          # each row's last structural column
        np.maximum.at(self.row_end, rows, cols)
        self.ones = np.ones(fixed_rows.size)
        self.set_spline(spline)

    def set_spline(self, spline) -> None:
        """Take the values of the constant couplings from `spline` (same pattern, new lengths)."""
        self.spline = spline
        values = [np.repeat(sign * getattr(spline, op).entries(transpose)[2], 3)[keep]
                  for (_, _, op, sign, transpose), keep in zip(self.COUPLINGS, self.coupling_keep)]
        self.constant = np.concatenate(values + [self.ones])
        self.band = kernels.Band(self.kl, self.ku, self.row_end, self.h_pos, self.d_pos, self.c_pos, self.constant)
        self.plain_band = kernels.plain(self.band)

    def matrix(self, H: np.ndarray, D: np.ndarray) -> np.ndarray:
        """Band storage of the augmented matrix for element Jacobian H and nodal blocks D."""
        values = np.concatenate([-H.ravel()[self.h_keep], D.ravel()[self.d_keep], self.constant])
        return np.bincount(self.index, weights=values, minlength=self.shape[0] * self.shape[1]).reshape(self.shape)
