"""Compiled element loop (numba) for the hot path of ``CableModel.evaluate``, and the whole implicit
step in one compiled call.

The same equations as element.py (eqs. 19, 22-27 as corrected there, the drag of hydro.py) written as
one loop over elements and Gauss points, with the curvature solves of eq. 31 (LAPACK's dgtts2 on the
dgttrf factors of spline.CurvatureSystem), the gather of the element DOFs and the scatter of the
element forces folded in: on the 3-20 element meshes the implicit integrator runs on, the numpy
version spends most of its time in the fixed cost of ~60 array calls, which this loop does not have.
_nodal_forces adds the point loads and the towed body (ends.TowedBody, seabed.SeabedPlane.body_contact);
_alpha_step is integrators.GeneralizedAlpha.step (Newton on model.py's banded augmented system, with
the band LU of _band_factor / _band_solve). element.py, model.py and integrators.py stay the readable
reference and the fallback; tests/test_kernels.py checks that both give the same forces, tensions,
tangents, Jacobians, steps and failures. Inputs come grouped in records (Mesh, Material, Hydro,
Seabed, Body, Band).

Used when numba is importable and the environment variable CABLE_CORE_JIT is not "0". Compiled on
first use and cached on disk, per user, keyed on the content of the code compiled (numba_cache.py).
"""
from __future__ import annotations

import os
from collections import namedtuple

import numpy as np

from . import numba_cache
from .axial import axial_force, axial_tension, element_damping
from .ends import CONSTANT_DRAG_FADE
from .hydro import SPEED_EPS
from .seabed import BODY_CONTACT_LENGTH, CONTACT_BLEND

try:
    import numba
except ImportError:            # the package works without numba, on the numpy path
    numba = None

ENABLED = numba is not None and os.environ.get("CABLE_CORE_JIT", "1") != "0"

# The kernels' grouped arguments (records; numba takes named tuples as typed structs). SI units.
Mesh = namedtuple("Mesh", "C_bands lu_dl lu_d lu_du lu_du2 lu_ipiv L weights phi dphi d2phi dphi_ends bending")
Material = namedtuple("Material", "EA slack_width damping_ratio EI mass_per_length m_n m_t")
Hydro = namedtuple("Hydro", "half_rho_d cd_n cd_t weight buoyancy diameter current current_z current_u")
Seabed = namedtuple("Seabed", "present normal point k c mu_axial mu_lateral v_s body_k body_c")
Body = namedtuple("Body", "present mass weight buoyancy size thrust drag half_rho_cda drag_force")
Band = namedtuple("Band", "kl ku row_end h_pos d_pos c_pos c_val")
Records = namedtuple("Records", "mesh material hydro seabed body")
BODY_DRAG = {"none": 0, "quadratic": 1, "constant": 2}      # TowedBody.model -> Body.drag


def plain(record: tuple) -> tuple:
    """A record (or the Records of records) as plain tuples: numba's dispatcher types those in C, named
    tuples in Python (~15 us per call of the step for all its records); the kernel names them again."""
    return tuple(plain(r) if isinstance(r, tuple) else r for r in record)


# want_jacobian of CableModel.evaluate -> the kernel's integer mode (3: all, the friction's lagged)
JACOBIAN_MODE = {False: 0, "mass": 1, True: 2}
LAGGED_FRICTION = 3
# Newton (both paths) takes the seabed friction's lagged Jacobian for the rest of a step from the
# iteration >= LAG_ITERATION whose correction shrank by less than LAG_CONTRACTION (docs/model.md)
LAG_ITERATION = 3
LAG_CONTRACTION = 0.8
# simplified Newton on a kept Newton matrix (solver.reuse_newton_matrix, docs/model.md): an iterate is
# accepted when the error left in it, estimated from its residual's correction, is below REUSE_FRACTION
# times newton_tol x length; the matrix is given up where two corrections contract by less than
# REUSE_MAX_CONTRACTION, or the contraction would need more than REUSE_MAX_ITERATIONS iterations (one
# is an evaluation without Jacobians and a back-substitution, ~1/5 of a fresh iteration)
REUSE_FRACTION = 1e-5
REUSE_MAX_CONTRACTION = 0.5
REUSE_MAX_ITERATIONS = 5
# a kept matrix whose accepted iterate came at a contraction above this is replaced at the next step (a
# fresh one costs about five reused iterations; at 0.1 the next steps would need three or more)
REUSE_REFRESH_CONTRACTION = 0.1


def _njit(function):
    # error_model "numpy": a division by zero gives inf / NaN, as on the numpy path (where the step's
    # checks turn it into a StepFailure), not a ZeroDivisionError
    return (numba.njit(cache=numba_cache.install() is not None, nogil=True, error_model="numpy")(function)
            if numba is not None else function)


def mesh_record(spline, quad) -> Mesh:
    """The mesh of a CurvatureSystem (three or more nodes) and its ElementQuadrature."""
    return Mesh(spline.C_bands, *spline.lu_factors, quad.L, quad.weights, quad.phi, quad.dphi, quad.d2phi,
                quad.dphi_ends, quad.bending)


def material_record(props) -> Material:
    """The cable's axial law, bending and (added) mass of element.CableProperties."""
    return Material(float(props.EA), float(props.slack_width), float(props.damping_ratio), float(props.EI),
                    float(props.mass_per_length), float(props.ca_n * props.rho_area),
                    float(props.ca_t * props.rho_area))


def hydro_record(props, current) -> Hydro:
    """Drag, weight, buoyancy and the current (hydro.CurrentField) of the cable."""
    return Hydro(float(props.half_rho_d), float(props.cd_n), float(props.cd_t), np.asarray(props.weight, dtype=float),
                 float(props.buoyancy), float(props.diameter), current.uniform, current.z, current.u)


def seabed_record(plane) -> Seabed:
    """The contact law's parameters of a seabed.SeabedPlane (None: no seabed)."""
    if plane is None:
        return Seabed(False, np.array([0.0, 0.0, 1.0]), np.zeros(3), 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0)
    normal, point, k, c, mu_a, mu_l, v_s = plane.parameters()
    return Seabed(True, normal, point, k, c, mu_a, mu_l, v_s, float(plane.body_stiffness),
                  float(plane.damping * BODY_CONTACT_LENGTH))


def body_record(body) -> Body:
    """The towed body (ends.TowedBody; None: no body) as the compiled step reads it."""
    if body is None:
        return Body(False, 0.0, np.zeros(3), 0.0, 1.0, np.zeros(3), 0, 0.0, 0.0)
    return Body(True, float(body.mass), body.weight.astype(float), float(body.buoyancy), float(body.size),
                body.thrust.astype(float), BODY_DRAG[body.model], float(body.half_rho_cda),
                float(body.drag_force))


@_njit
def _wet_fraction(z, diameter):
    """hydro.wet_fraction at one height z (m) of a cross-section of the given diameter (m): the submerged
    fraction and its derivative d/dz (1/m)."""
    wet = min(max(0.5 - z / diameter, 0.0), 1.0)
    return wet, (-1.0 / diameter if 0.0 < wet < 1.0 else 0.0)


@_njit
def _contact_load(r, v, t, normal, point, k, c, mu_axial, mu_lateral, v_s, force, dF_dr, dF_dv, dF_dt, work,
                  derivatives, lagged):
    """seabed.contact_load at one point (the scalar twin, same law and arguments): fills the force per
    length (3,) and, if derivatives, its r, v and t derivatives (3, 3; left as they are otherwise at a
    touching point; lagged: friction's at a fixed sliding speed); returns whether the point touches the
    seabed. work: scratch (4, 3, 3), so that a touching point allocates nothing."""
    delta = 0.0
    vn = 0.0
    tn = 0.0
    for i in range(3):
        delta += (point[i] - r[i]) * normal[i]
        vn += v[i] * normal[i]
        tn += t[i] * normal[i]
    spring, stiffness = axial_tension(delta, k, CONTACT_BLEND)         # k delta, C1 at the surface
    tau = c / k
    factor = 1.0 - tau * vn                                             # Hunt-Crossley damping
    f_n = spring * factor
    if not (delta > 0.0 and factor > 0.0):
        force[:] = 0.0
        dF_dr[:, :] = 0.0
        dF_dv[:, :] = 0.0
        dF_dt[:, :] = 0.0
        return False
    e, va, vl = work[0, 0], work[0, 1], work[0, 2]
    direction, vp = work[1, 0], work[1, 1]
    A, AB = work[2], work[3]
    for i in range(3):
        e[i] = t[i] - tn * normal[i]
    elen = max(np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]), 1e-12)
    for i in range(3):
        vp[i] = v[i] - vn * normal[i]
    va_mag = 0.0
    for i in range(3):
        e[i] /= elen
        va_mag += vp[i] * e[i]
    for i in range(3):
        va[i] = va_mag * e[i]
        vl[i] = vp[i] - va[i]
    sa = np.sqrt(va[0] * va[0] + va[1] * va[1] + va[2] * va[2] + v_s * v_s)
    sl = np.sqrt(vl[0] * vl[0] + vl[1] * vl[1] + vl[2] * vl[2] + v_s * v_s)
    for i in range(3):
        direction[i] = mu_axial * va[i] / sa + mu_lateral * vl[i] / sl
        force[i] = f_n * (normal[i] - direction[i])
    if not derivatives:
        return True
    turning = 0.0 if lagged else 1.0           # g's Jacobian (I - turning g g^T) / s
    for i in range(3):
        for m in range(3):
            dF_dr[i, m] = -(normal[i] - direction[i]) * stiffness * factor * normal[m]
            s_a = 0.0
            s_l = 0.0
            for l in range(3):             # G_a P_a and G_l P_l
                d_il = 1.0 if i == l else 0.0
                p_a = e[l] * e[m]
                p_l = (1.0 if l == m else 0.0) - normal[l] * normal[m] - p_a
                s_a += (d_il - turning * va[i] * va[l] / (sa * sa)) / sa * p_a
                s_l += (d_il - turning * vl[i] * vl[l] / (sl * sl)) / sl * p_l
            dF_dv[i, m] = -(normal[i] - direction[i]) * tau * spring * normal[m] - f_n * (mu_axial * s_a
                                                                                         + mu_lateral * s_l)
    # the split turns with t: dF/dt = -f_n (mu_a G_a - mu_l G_l) (e vp^T + (e.vp) I) (Pi - e e^T) / |t_p|
    for i in range(3):
        for m in range(3):
            d_im = 1.0 if i == m else 0.0
            A[i, m] = (mu_axial * (d_im - turning * va[i] * va[m] / (sa * sa)) / sa
                       - mu_lateral * (d_im - turning * vl[i] * vl[m] / (sl * sl)) / sl)
    for i in range(3):
        for m in range(3):
            AB[i, m] = 0.0
            for l in range(3):
                AB[i, m] += A[i, l] * (e[l] * vp[m] + (va_mag if l == m else 0.0))
    for i in range(3):
        for m in range(3):
            s_t = 0.0
            for l in range(3):
                s_t += AB[i, l] * ((1.0 if l == m else 0.0) - normal[l] * normal[m] - e[l] * e[m])
            dF_dt[i, m] = -f_n * s_t / elen
    return True


@_njit
def _current_velocity(z, hydro, u):
    """u <- the current (m/s) at height z (m): uniform, or the profile interpolated (hydro.CurrentField)."""
    if hydro.current_z.size == 0:
        for c in range(3):
            u[c] = hydro.current[c]
    else:
        for c in range(3):
            u[c] = np.interp(z, hydro.current_z, hydro.current_u[:, c])


@_njit
def _tridiagonal_solve(dl, d, du, du2, ipiv, B, transpose):
    """In place B <- S^-1 B (or S^-T B) from LAPACK dgttrf's LU factors of S (LAPACK dgtts2)."""
    n = d.shape[0]
    k = B.shape[1]
    if not transpose:
        for i in range(n - 1):                  # L x = b, with the row interchanges
            ip = ipiv[i] - 1
            for c in range(k):
                temp = B[2 * i + 1 - ip, c] - dl[i] * B[ip, c]
                B[i, c] = B[ip, c]
                B[i + 1, c] = temp
        for c in range(k):                      # U x = b
            B[n - 1, c] /= d[n - 1]
            B[n - 2, c] = (B[n - 2, c] - du[n - 2] * B[n - 1, c]) / d[n - 2]
            for i in range(n - 3, -1, -1):
                B[i, c] = (B[i, c] - du[i] * B[i + 1, c] - du2[i] * B[i + 2, c]) / d[i]
    else:
        for c in range(k):                      # U^T x = b
            B[0, c] /= d[0]
            B[1, c] = (B[1, c] - du[0] * B[0, c]) / d[1]
            for i in range(2, n):
                B[i, c] = (B[i, c] - du[i - 1] * B[i - 1, c] - du2[i - 2] * B[i - 2, c]) / d[i]
        for i in range(n - 2, -1, -1):          # L^T x = b, undoing the interchanges
            ip = ipiv[i] - 1
            for c in range(k):
                temp = B[i, c] - dl[i] * B[i + 1, c]
                B[i, c] = B[ip, c]
                B[ip, c] = temp


@_njit
def _cable_forces(q, v, acc, b, mesh, material, hydro, seabed, torque, payout_rate, mode, springs,
                  f, tension, strain, p_nodes, H_X, H_V, H_A):
    """Fill the generalized nodal forces f (N+1, 3), tension (ne,), nodal slopes p_nodes (N+1, 3) and,
    by mode (0 none, 1 mass only, 2 all, 3 all with the friction's lagged), the element Jacobians
    H_X, H_V, H_A (ne, 4, 4, 3, 3; any content on entry). mesh, material, hydro, seabed: the records of
    this module (Mesh, ...); torque Q in N m, payout_rate in m/s; springs (ne,) bool: elements that push
    back elastically when compressed (element.element_state's springs)."""
    C_bands, L, weights, bending = mesh.C_bands, mesh.L, mesh.weights, mesh.bending
    phi, dphi, d2phi, dphi_ends = mesh.phi, mesh.dphi, mesh.d2phi, mesh.dphi_ends
    EA, slack_width, damping_ratio = material.EA, material.slack_width, material.damping_ratio
    EI, mass_per_length, m_n, m_t = material.EI, material.mass_per_length, material.m_n, material.m_t
    half_rho_d, cd_n, cd_t = hydro.half_rho_d, hydro.cd_n, hydro.cd_t
    weight, buoyancy, diameter = hydro.weight, hydro.buoyancy, hydro.diameter
    n = q.shape[0]
    ne, ng = phi.shape[0], phi.shape[1]
    # nodal curvatures and their rates, S M = C_op r + b (eq. 31), for r = q, v, acc at once
    R = np.zeros((n, 9))
    for k in range(n):
        for o in range(-2, 3):
            col = k + o
            if 0 <= col < n and C_bands[2 + o, k] != 0.0:
                c_ko = C_bands[2 + o, k]
                for c in range(3):
                    R[k, c] += c_ko * q[col, c]
                    R[k, 3 + c] += c_ko * v[col, c]
                    R[k, 6 + c] += c_ko * acc[col, c]
        for c in range(3):
            R[k, c] += b[k, c]
    _tridiagonal_solve(mesh.lu_dl, mesh.lu_d, mesh.lu_du, mesh.lu_du2, mesh.lu_ipiv, R, False)
    M, Mv, Ma = R[:, 0:3], R[:, 3:6], R[:, 6:9]
    G_r = np.zeros((n, 3))
    G_M = np.zeros((n, 3))
    # scratch: element DOFs (4, 3), 3x3 blocks and 3-vectors of one Gauss point
    dofs = np.empty((5, 4, 3))
    X, Vd, Ad, a, bt = dofs[0], dofs[1], dofs[2], dofs[3], dofs[4]
    blocks = np.empty((12, 3, 3))
    mass, dh_dv, dq_dp, K_pp, K_pq = blocks[0], blocks[1], blocks[2], blocks[3], blocks[4]
    Jn, Jt, B, dh_dt = blocks[5], blocks[6], blocks[7], blocks[8]
    dc_dr, dc_dv, dc_dt = blocks[9], blocks[10], blocks[11]
    contact = np.zeros(3)
    contact_work = np.empty((4, 3, 3))
    touching = False
    vectors = np.empty((12, 3))
    slopes = np.empty((ng, 4))         # r' and |r'| at the Gauss points of one element (both loops)
    r, p, rpp, vel, ac, t = vectors[0], vectors[1], vectors[2], vectors[3], vectors[4], vectors[5]
    u, vrel, v_n, v_t, F, load = vectors[6], vectors[7], vectors[8], vectors[9], vectors[10], vectors[11]
    for e in range(ne):
        if mode >= 1:                  # this element's Jacobians, zeroed here while they are in cache
            H_A[e] = 0.0
        if mode >= 2:
            H_X[e] = 0.0
            H_V[e] = 0.0
        for c in range(3):
            X[0, c], X[1, c], X[2, c], X[3, c] = q[e, c], q[e + 1, c], M[e, c], M[e + 1, c]
            Vd[0, c], Vd[1, c], Vd[2, c], Vd[3, c] = v[e, c], v[e + 1, c], Mv[e, c], Mv[e + 1, c]
            Ad[0, c], Ad[1, c], Ad[2, c], Ad[3, c] = acc[e, c], acc[e + 1, c], Ma[e, c], Ma[e + 1, c]
        # element strain from the arc length and a = L d(eps_i)/dX, then T_i (eq. 27 with the axial law
        # and damping of axial.py; the strain rate is a . V / L)
        # (bt = L d(eps rate)/dX, for the damping's Jacobian: v' turned normal to t, over |r'|)
        arc = 0.0
        a[:, :] = 0.0
        bt[:, :] = 0.0
        for g in range(ng):
            for c in range(3):
                p[c] = 0.0
                vel[c] = 0.0
                for j in range(4):
                    p[c] += dphi[e, g, j] * X[j, c]
                    vel[c] += dphi[e, g, j] * Vd[j, c]
            stretch = np.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
            for c in range(3):
                slopes[g, c] = p[c]
            slopes[g, 3] = stretch
            arc += weights[e, g] * stretch
            tv = (p[0] * vel[0] + p[1] * vel[1] + p[2] * vel[2]) / stretch
            for j in range(4):
                for c in range(3):
                    a[j, c] += weights[e, g] * dphi[e, g, j] * p[c] / stretch
            if mode >= 2:
                for j in range(4):
                    for c in range(3):
                        bt[j, c] += weights[e, g] * dphi[e, g, j] * (vel[c] - tv * p[c] / stretch) / stretch
        strain_rate = 0.0
        for j in range(4):
            for c in range(3):
                strain_rate += a[j, c] * Vd[j, c]
        if e == 0:                     # the first element grows by payout: no strain rate of its own
            strain_rate -= arc / L[0] * payout_rate
        damping = element_damping(L[e], EA, mass_per_length, damping_ratio)
        strain[e] = arc / L[e] - 1.0
        T, dT_deps, dT_drate = axial_force(strain[e], strain_rate / L[e], EA, slack_width, damping)
        if springs[e] and T <= 0.0:    # compressed (or at rest) on the tension-only law: the elastic law
            T, dT_deps, dT_drate = axial_force(strain[e], strain_rate / L[e], EA, 0.0, damping)
        tension[e] = T
        for g in range(ng):
            w = weights[e, g]
            for c in range(3):
                r[c] = 0.0
                p[c] = slopes[g, c]
                rpp[c] = 0.0
                vel[c] = 0.0
                ac[c] = 0.0
                for j in range(4):
                    r[c] += phi[e, g, j] * X[j, c]
                    rpp[c] += d2phi[e, g, j] * X[j, c]
                    vel[c] += phi[e, g, j] * Vd[j, c]
                    ac[c] += phi[e, g, j] * Ad[j, c]
            stretch = slopes[g, 3]
            k2 = rpp[0] * rpp[0] + rpp[1] * rpp[1] + rpp[2] * rpp[2]
            for c in range(3):
                t[c] = p[c] / stretch
            lam = T - EI * k2                                    # eq. 27 corrected
            F[0] = lam * t[0] + torque * (p[1] * rpp[2] - p[2] * rpp[1])
            F[1] = lam * t[1] + torque * (p[2] * rpp[0] - p[0] * rpp[2])
            F[2] = lam * t[2] + torque * (p[0] * rpp[1] - p[1] * rpp[0])
            # Morison drag on the relative velocity (hydro.morison_drag)
            _current_velocity(r[2], hydro, u)
            vt_mag = 0.0
            for c in range(3):
                vrel[c] = u[c] - vel[c]
                vt_mag += vrel[c] * t[c]
            for c in range(3):
                v_t[c] = vt_mag * t[c]
                v_n[c] = vrel[c] - v_t[c]
            speed_n = np.sqrt(v_n[0] ** 2 + v_n[1] ** 2 + v_n[2] ** 2 + SPEED_EPS ** 2)
            speed_t = np.sqrt(v_t[0] ** 2 + v_t[1] ** 2 + v_t[2] ** 2 + SPEED_EPS ** 2)
            # the free surface: wet fraction of the point (hydro.wet_fraction)
            wet, dwet_dz = _wet_fraction(r[2], diameter)
            # consistent mass incl. added mass (eqs. 9, 25) and the distributed load q (eqs. 8-10)
            for i in range(3):
                for k in range(3):
                    tt = t[i] * t[k]
                    mass[i, k] = wet * (m_n * ((1.0 if i == k else 0.0) - tt) + m_t * tt)
                mass[i, i] += mass_per_length
            for i in range(3):
                load[i] = wet * half_rho_d * (cd_n * speed_n * v_n[i] + cd_t * speed_t * v_t[i]) + weight[i]
                for k in range(3):
                    load[i] -= mass[i, k] * ac[k]
            load[2] -= (1.0 - wet) * buoyancy
            if seabed.present:                                   # seabed contact (seabed.py)
                touching = _contact_load(r, vel, t, seabed.normal, seabed.point, seabed.k, seabed.c,
                                         seabed.mu_axial, seabed.mu_lateral, seabed.v_s,
                                         contact, dc_dr, dc_dv, dc_dt, contact_work, mode >= 2,
                                         mode == LAGGED_FRICTION)
                if touching:
                    for i in range(3):
                        load[i] += contact[i]
            # G_j = int(phi_j q - phi_j' F - EI phi_j'' r'') ds  (eq. 22)
            for j in range(4):
                cq, cF, cb = w * phi[e, g, j], w * dphi[e, g, j], w * EI * d2phi[e, g, j]
                node = e + (j & 1)
                for c in range(3):
                    val = cq * load[c] - cF * F[c] - cb * rpp[c]
                    if j < 2:
                        G_r[node, c] += val
                    else:
                        G_M[node, c] += val
            if mode >= 1:
                for j in range(4):
                    for m in range(4):
                        cm = w * phi[e, g, j] * phi[e, g, m]
                        for i in range(3):
                            for k in range(3):
                                H_A[e, j, m, i, k] -= cm * mass[i, k]
            if mode < 2:
                continue
            for i in range(3):
                for k in range(3):
                    d = 1.0 if i == k else 0.0
                    Jn[i, k] = speed_n * d + v_n[i] * v_n[k] / speed_n
                    Jt[i, k] = speed_t * d + v_t[i] * v_t[k] / speed_t
                    B[i, k] = half_rho_d * (cd_t * Jt[i, k] - cd_n * Jn[i, k])
            for i in range(3):
                for k in range(3):
                    d = 1.0 if i == k else 0.0
                    sn = 0.0
                    st = 0.0
                    sb = 0.0
                    for l in range(3):
                        tt = t[l] * t[k]
                        dl = 1.0 if l == k else 0.0
                        sn += Jn[i, l] * (dl - tt)
                        st += Jt[i, l] * tt
                        sb += B[i, l] * (t[l] * vrel[k] + vt_mag * dl)      # d v_t / d t
                    dh_dv[i, k] = wet * half_rho_d * (cd_n * sn + cd_t * st)
                    dh_dt[i, k] = wet * sb + (dc_dt[i, k] if touching else 0.0)  # drag and friction turn with t
                    K_pp[i, k] = lam / stretch * (d - t[i] * t[k])        # d(lambda t)/dr' at fixed T_i
                    K_pq[i, k] = -2.0 * EI * t[i] * rpp[k]                # d(lambda t)/dr''
            for i in range(3):
                for k in range(3):
                    s = 0.0
                    for l in range(3):
                        s += dh_dt[i, l] * ((1.0 if l == k else 0.0) - t[l] * t[k])
                    dq_dp[i, k] = s / stretch                             # drag turns with t
            if torque != 0.0:                                             # -Q [r'']x and +Q [r']x
                K_pp[0, 1] += torque * rpp[2]
                K_pp[0, 2] -= torque * rpp[1]
                K_pp[1, 0] -= torque * rpp[2]
                K_pp[1, 2] += torque * rpp[0]
                K_pp[2, 0] += torque * rpp[1]
                K_pp[2, 1] -= torque * rpp[0]
                K_pq[0, 1] -= torque * p[2]
                K_pq[0, 2] += torque * p[1]
                K_pq[1, 0] += torque * p[2]
                K_pq[1, 2] -= torque * p[0]
                K_pq[2, 0] -= torque * p[1]
                K_pq[2, 1] += torque * p[0]
            for j in range(4):
                for m in range(4):
                    c_v = w * phi[e, g, j] * phi[e, g, m]
                    c_pp = w * dphi[e, g, j] * dphi[e, g, m]
                    c_pq = w * dphi[e, g, j] * d2phi[e, g, m]
                    c_qp = w * phi[e, g, j] * dphi[e, g, m]
                    h_x, h_v = H_X[e, j, m], H_V[e, j, m]
                    for i in range(3):
                        for k in range(3):
                            h_v[i, k] -= c_v * dh_dv[i, k]
                            h_x[i, k] += c_qp * dq_dp[i, k] - c_pp * K_pp[i, k] - c_pq * K_pq[i, k]
                    if touching:
                        for i in range(3):
                            for k in range(3):
                                h_x[i, k] += c_v * dc_dr[i, k]
                                h_v[i, k] += c_v * dc_dv[i, k]
                    h_x[2, 2] += c_v * buoyancy * dwet_dz                # buoyancy through the waterline
        if mode >= 2:
            k_L = dT_deps / L[e]                                 # ~0 when slack
            c_L = dT_drate / L[e]                                # axial damping
            for j in range(4):
                for m in range(4):
                    for i in range(3):
                        for k in range(3):
                            H_X[e, j, m, i, k] -= k_L * a[j, i] * a[m, k] + c_L * a[j, i] * bt[m, k]
                            H_V[e, j, m, i, k] -= c_L * a[j, i] * a[m, k]
                        H_X[e, j, m, i, i] -= EI * bending[e, 4 * j + m]
        # nodal slopes from the element ends (tangents)
        for c in range(3):
            p0 = 0.0
            p1 = 0.0
            for j in range(4):
                p0 += dphi_ends[e, 0, j] * X[j, c]
                p1 += dphi_ends[e, 1, j] * X[j, c]
            if e == 0:
                p_nodes[0, c] = p0
            p_nodes[e + 1, c] = p1
    # f = G_r + C_op^T S^-T G_M: the chain rule through eq. 31
    _tridiagonal_solve(mesh.lu_dl, mesh.lu_d, mesh.lu_du, mesh.lu_du2, mesh.lu_ipiv, G_M, True)
    for k in range(n):
        for c in range(3):
            f[k, c] = G_r[k, c]
    for k in range(n):
        for o in range(-2, 3):
            col = k + o
            if 0 <= col < n:
                for c in range(3):
                    f[col, c] += C_bands[2 + o, k] * G_M[k, c]


@_njit
def _body_force(v_rel, z, body, force, d_dv):
    """ends.TowedBody.force: the body's external force (N) at relative velocity v_rel (m/s) and height
    z (m) into force (3,), its v_rel derivative into d_dv (3, 3); returns d(force_z)/dz (N/m)."""
    wet, dwet_dz = _wet_fraction(z, body.size)
    w2 = v_rel[0] * v_rel[0] + v_rel[1] * v_rel[1] + v_rel[2] * v_rel[2]
    for i in range(3):
        drag = 0.0
        if body.drag == 1:                                         # quadratic: 1/2 rho CdA |v| v
            speed = np.sqrt(w2 + SPEED_EPS ** 2)
            drag = body.half_rho_cda * (speed * v_rel[i])
            for k in range(3):
                d_dv[i, k] = -body.half_rho_cda * ((speed if i == k else 0.0) + v_rel[i] * v_rel[k] / speed)
        elif body.drag == 2:                                       # constant force along v
            speed = np.sqrt(w2 + CONSTANT_DRAG_FADE ** 2)
            drag = body.drag_force * v_rel[i] / speed
            for k in range(3):
                d_dv[i, k] = -body.drag_force * ((1.0 if i == k else 0.0) / speed
                                                 - v_rel[i] * v_rel[k] / speed ** 3)
        else:
            for k in range(3):
                d_dv[i, k] = 0.0
        lift = -(1.0 - wet) * body.buoyancy if i == 2 else 0.0
        force[i] = body.weight[i] + lift + body.thrust[i] + wet * drag
        for k in range(3):
            d_dv[i, k] *= wet
    return body.buoyancy * dwet_dz


@_njit
def _nodal_forces(q, v, acc, b, mesh, material, hydro, seabed, body, point_nodes, point_loads, torque,
                  payout_rate, mode, springs, f, tension, strain, p_nodes, H_X, H_V, H_A, end_forces, nodal_dq, nodal_dv,
                  nodal_da):
    """CableModel.evaluate compiled: the cable's forces (_cable_forces; end_forces (2, 3) gets its
    forces on the end nodes), then the point loads (rows point_nodes, loads (k, 3), N) and the body at
    the bottom node (drag, weight, inertia, seabed contact) with their nodal Jacobians
    nodal_dq, nodal_dv, nodal_da (N+1, 3, 3), which start at zero."""
    _cable_forces(q, v, acc, b, mesh, material, hydro, seabed, torque, payout_rate, mode, springs,
                  f, tension, strain, p_nodes, H_X, H_V, H_A)
    n = q.shape[0]
    for c in range(3):
        end_forces[0, c] = f[0, c]
        end_forces[1, c] = f[n - 1, c]
    for k in range(point_nodes.size):
        for c in range(3):
            f[point_nodes[k], c] += point_loads[k, c]
    if not body.present:
        return
    u = np.empty(3)
    _current_velocity(q[n - 1, 2], hydro, u)
    for c in range(3):
        u[c] -= v[n - 1, c]
    fb = np.empty(3)
    dfb_dv = np.empty((3, 3))
    dfb_dz = _body_force(u, q[n - 1, 2], body, fb, dfb_dv)
    for i in range(3):
        f[n - 1, i] += fb[i] - body.mass * acc[n - 1, i]
        for k in range(3):
            nodal_dv[n - 1, i, k] += dfb_dv[i, k]
        nodal_da[n - 1, i, i] -= body.mass
    nodal_dq[n - 1, 2, 2] += dfb_dz
    if seabed.present:                 # the body as a point on the seabed (SeabedPlane.body_contact, no axis)
        blocks = np.empty((7, 3, 3))     # dF/dr, dF/dv, dF/dt and the contact law's scratch
        dc_dr, dc_dv = blocks[0], blocks[1]
        _contact_load(q[n - 1], v[n - 1], np.zeros(3), seabed.normal, seabed.point, seabed.body_k,
                      seabed.body_c, seabed.mu_axial, seabed.mu_lateral, seabed.v_s, fb, dc_dr, dc_dv, blocks[2],
                      blocks[3:], True, mode == LAGGED_FRICTION)
        for i in range(3):
            f[n - 1, i] += fb[i]
            for k in range(3):
                nodal_dq[n - 1, i, k] += dc_dr[i, k]
                nodal_dv[n - 1, i, k] += dc_dv[i, k]


@_njit
def _band_factor(ab, kl, ku, ipiv, row_end, lower, top):
    """LU factorization with partial pivoting of a band matrix in place (LAPACK dgbtf2, unblocked, as
    dgbtrf runs it for these bands), skipping the zeros of the sparse band: row_end[i] is the last
    column of row i's structural nonzeros, and each row's last column is tracked through the row
    interchanges and the fill (so only zeros are skipped: the factors are dgbtf2's). Storage is
    dgbtrf's, transposed: entry (i, j) at ab[j, kl + ku + i - j], kl rows of fill-in workspace,
    zero on entry. Fills, for _band_solve, lower[j]: the rows of L's column j below the diagonal up to
    its last nonzero, and top[j]: the first row of U's column j that may be nonzero (the entries
    outside are exact zeros). Returns 0, or 1 + the first column with a zero pivot."""
    n = ab.shape[0]
    kv = ku + kl
    last = row_end.copy()
    rows = np.empty(kl + 1, dtype=np.int64)
    multipliers = np.empty(kl + 1)
    for j in range(n):
        km = min(kl, n - 1 - j)
        p = 0                                     # the pivot: the first largest in column j
        best = abs(ab[j, kv])
        for i in range(1, km + 1):
            if abs(ab[j, kv + i]) > best:
                best = abs(ab[j, kv + i])
                p = i
        ipiv[j] = j + p
        if ab[j, kv + p] == 0.0:
            return j + 1
        if p != 0:                                # interchange rows j and j + p
            for c in range(j, max(last[j], last[j + p]) + 1):
                row = kv + j - c
                ab[c, row], ab[c, row + p] = ab[c, row + p], ab[c, row]
            last[j], last[j + p] = last[j + p], last[j]
        while km > 0 and ab[j, kv + km] == 0.0:   # the column's last nonzero below the diagonal
            km -= 1
        lower[j] = km
        if km > 0:
            inv = 1.0 / ab[j, kv]
            nonzero = 0                           # the multipliers l_i != 0 (about half of them)
            for i in range(1, km + 1):
                ab[j, kv + i] *= inv
                if ab[j, kv + i] != 0.0:
                    rows[nonzero] = i
                    multipliers[nonzero] = ab[j, kv + i]
                    nonzero += 1
                    last[j + i] = max(last[j + i], last[j])   # the fill of the update below
            for c in range(j + 1, last[j] + 1):   # rank-one update of the trailing band
                u = ab[c, kv + j - c]
                if u != 0.0:
                    row = kv + j - c
                    for k in range(nonzero):
                        ab[c, row + rows[k]] -= multipliers[k] * u
    r = 0                                         # U's column c: the first row r with last[r] >= c
    for c in range(n):
        while last[r] < c:
            r += 1
        top[c] = r
    return 0


@_njit
def _band_solve(ab, kl, ku, ipiv, lower, top, x):
    """x <- A^-1 x from _band_factor's factors (LAPACK dgbtrs, no transpose), over the columns' extents
    lower and top of _band_factor (the same operations as over the whole band: the rest are zeros)."""
    n = ab.shape[0]
    kv = kl + ku
    for j in range(n - 1):                        # L y = P x
        p = ipiv[j]
        if p != j:
            x[p], x[j] = x[j], x[p]
        xj = x[j]
        if xj != 0.0:
            for i in range(1, lower[j] + 1):
                x[j + i] -= ab[j, kv + i] * xj
    for j in range(n - 1, -1, -1):                # U x = y
        x[j] /= ab[j, kv]
        xj = x[j]
        if xj != 0.0:
            for i in range(1, j - top[j] + 1):
                x[j - i] -= ab[j, kv - i] * xj


@_njit
def _assemble(H_X, H_V, H_A, nodal_dq, nodal_dv, nodal_da, c_v, beta_p, band, ab):
    """The augmented Newton matrix of model.py in _band_factor's storage, for the element Jacobian
    H = H_X + c_v H_V + H_A / beta' (ne, 4, 4, 3, 3) and the nodal blocks D = -nodal_dq - c_v nodal_dv
    - nodal_da / beta' (N+1, 3, 3), c_v = gamma'/beta' (integrators.py: the same operations, so the
    same numbers): -H, D and the constant eq.-31 couplings summed at the positions of
    model.BandedPattern, in its order (so the entries equal its bincount's)."""
    flat = ab.reshape(ab.size)
    flat[:] = 0.0
    h_x, h_v, h_a = H_X.reshape(H_X.size), H_V.reshape(H_V.size), H_A.reshape(H_A.size)
    for i in range(h_x.size):
        if band.h_pos[i] >= 0:
            flat[band.h_pos[i]] += -(h_x[i] + c_v * h_v[i] + h_a[i] / beta_p)
    d_q, d_v, d_a = nodal_dq.reshape(nodal_dq.size), nodal_dv.reshape(nodal_dv.size), nodal_da.reshape(nodal_da.size)
    for i in range(d_q.size):
        if band.d_pos[i] >= 0:
            flat[band.d_pos[i]] += -d_q[i] - c_v * d_v[i] - d_a[i] / beta_p
    for i in range(band.c_pos.size):
        flat[band.c_pos[i]] += band.c_val[i]


@_njit
def _newton_matrix_solve(H, D, x, band_fields):
    """x <- A^-1 x for the augmented Newton matrix A of element Jacobian H (ne, 4, 4, 3, 3) and nodal
    blocks D (N+1, 3, 3), as model.BandedPattern.matrix (the same entries, by _assemble), with this
    kernel's band LU: no BLAS or LAPACK, so the same bits in any host whatever BLAS kernel it picks
    (OpenBLAS chooses by CPU and OPENBLAS_CORETYPE). Returns False if A is singular."""
    band = Band(*band_fields)
    nb = x.size
    ab = np.empty((nb, 2 * band.kl + band.ku + 1))
    no_h, no_d = np.zeros_like(H), np.zeros_like(D)
    _assemble(H, no_h, no_h, -D, no_d, no_d, 0.0, 1.0, band, ab)       # -H and D, exactly
    ipiv = np.empty(nb, dtype=np.int64)
    lower, top = np.empty(nb, dtype=np.int64), np.empty(nb, dtype=np.int64)
    if _band_factor(ab, band.kl, band.ku, ipiv, band.row_end, lower, top) != 0:
        return False
    _band_solve(ab, band.kl, band.ku, ipiv, lower, top, x)
    return True


# status codes of _alpha_step -> the StepFailure it stands for (integrators.py)
STEP_OK, STEP_NONFINITE_RESIDUAL, STEP_SINGULAR, STEP_NO_CONVERGENCE, STEP_NONFINITE_STATE, STEP_MOVED = range(6)


@_njit
def _worst_node(f, fixed):
    """The node a failed step names, the same on both paths: the first row of f (N+1, 3) with a
    non-finite value, else the free row (fixed (N+1,) bool: the prescribed nodes) with the largest
    |component|. A fixed row holds the end's reaction, not a residual (the top's is the tension there),
    and named element 0 for a Newton that failed anywhere."""
    node = 0
    worst = -1.0
    for k in range(f.shape[0]):
        for c in range(3):
            if not np.isfinite(f[k, c]):
                return k
            if not fixed[k] and abs(f[k, c]) > worst:
                worst = abs(f[k, c])
                node = k
    return node


@_njit
def _no_spring_compressed(springs, tension):
    """Whether an iteration solved the true (tension-only) equations: no element of springs ((ne,) bool,
    the first iteration's, element.element_state) carries a compressive tension (N). Both paths."""
    for e in range(springs.size):
        if springs[e] and tension[e] < 0.0:
            return False
    return True


@_njit
def _taut_set_changed(tension_only, tension, taut):
    """Whether the set of taut elements (tension (N) > 0) differs from taut ((ne,) bool, the last
    iteration's; updated in place): the last correction crossed the tension-only law's slack/taut
    kink, so the contraction measured over it says nothing of the next (False on the elastic law,
    tension_only False, which has no kink). Both paths."""
    changed = False
    for e in range(taut.size):
        now = tension[e] > 0.0
        if now != taut[e]:
            changed = True
            taut[e] = now
    return changed and tension_only


@_njit
def _newton_test(it, size, last_size, last_theta, tol, kink):
    """Newton's per-iteration decisions, the same on both paths (this kernel's _alpha_step and
    integrators.GeneralizedAlpha.step), from the iteration number, this correction's and the last one's
    size (m), the last contraction (0 before one is measured) and the tolerance (m). Returns (small,
    theta, lag): small, the error left after this correction is below tol: the correction itself, or its
    estimate theta / (1 - theta) |dq| from the contraction theta of the last two corrections (Hairer &
    Wanner, Solving ODEs II, Sec. IV.8), if the one before contracted too (alternating corrections
    fooled the estimate: steps accepted 3.5 kN off equilibrium; the caller ends the loop only if the
    iteration also solved the true equations), and not if the last correction crossed the slack/taut
    kink (kink, _taut_set_changed: the contraction was measured across a change of the Jacobian; a
    step was accepted 2.2 kN off equilibrium); theta, the contraction to pass as last_theta next (0 at
    the first iteration); lag, switch the rest of the step to the friction's lagged Jacobian (from
    iteration LAG_ITERATION on, a correction that shrank by less than LAG_CONTRACTION)."""
    theta = size / last_size if it > 1 else 1.0
    contracting = theta < 1.0 and last_theta < 1.0
    small = size <= tol or (contracting and not kink and theta / (1.0 - theta) * size <= tol)
    lag = it >= LAG_ITERATION and theta > LAG_CONTRACTION
    return small, (theta if it > 1 else 0.0), lag


@_njit
def _reuse_test(k, size, last_size, tol, kink):
    """The decisions of simplified Newton's iteration k on a kept matrix, the same on both paths, from the
    correction computed from iterate k's residual (size, m; not applied), the last one (last_size, m),
    newton_tol x length (tol, m) and whether an element went slack (kink, _taut_set_changed). Returns
    (accept, give_up): accept iterate k, the error left in it, size / (1 - theta) with theta = size /
    last_size (the geometric tail of contracting corrections), below REUSE_FRACTION tol; give up the
    matrix (the step is redone on a fresh one) if not, where an element went slack (the matrix is the
    all-taut one), the corrections contract by less than REUSE_MAX_CONTRACTION (or not at all, or are
    not finite), or at this contraction the estimate would reach the bound only after iteration
    REUSE_MAX_ITERATIONS (Hairer & Wanner II Sec. IV.8, as RADAU5); and theta (0 at the first
    iteration). The first iteration decides nothing (its residual was the predictor's)."""
    if k == 1:
        return False, False, 0.0
    if kink:
        return False, True, 0.0
    if size == 0.0:
        return True, False, 0.0
    bound = REUSE_FRACTION * tol
    theta = size / last_size if last_size > 0.0 else np.inf
    if theta < 1.0 and size <= bound * (1.0 - theta):
        return True, False, theta
    if not theta <= REUSE_MAX_CONTRACTION:
        return False, True, theta
    needed = np.log(bound * (1.0 - theta) / size) / np.log(theta)     # theta^needed size reaches it
    return False, k + needed > REUSE_MAX_ITERATIONS, theta


@_njit
def _start_iterate(q0, v0, acc_start, beta_p, gamma_p, kin_nodes, kin_q, kin_v, q, v, acc):
    """Newton's first iterate: acc = acc_start, q = q0 + beta' acc, v = v0 + gamma' acc at the free
    nodes, the prescribed ones' kin_q, kin_v at the rest (all (N+1, 3); _alpha_step's predictor)."""
    for k in range(q0.shape[0]):
        for c in range(3):
            acc[k, c] = acc_start[k, c]
            q[k, c] = q0[k, c] + beta_p * acc[k, c]
            v[k, c] = v0[k, c] + gamma_p * acc[k, c]
    for i in range(kin_nodes.size):
        for c in range(3):
            q[kin_nodes[i], c] = kin_q[i, c]
            v[kin_nodes[i], c] = kin_v[i, c]


@_njit
def _newton_rhs(f, fixed, x):
    """The Newton system's right-hand side x (N+1) * 9 from the forces f (N+1, 3): f on the free nodes'
    dq rows, 0 elsewhere."""
    x[:] = 0.0
    for k in range(f.shape[0]):
        if not fixed[k]:
            for c in range(3):
                x[9 * k + c] = f[k, c]


@_njit
def _apply_correction(x, fixed, ratio, beta_p, q, v, acc):
    """A Newton correction from the solution x of the system: q += dq, v += (gamma'/beta') dq (ratio),
    acc += dq / beta' at every node (N+1, 3), dq exactly 0 on the fixed rows (as the numpy path's)."""
    for k in range(q.shape[0]):
        for c in range(3):
            dq = 0.0 if fixed[k] else x[9 * k + c]
            q[k, c] += dq
            v[k, c] += ratio * dq
            acc[k, c] += dq / beta_p


@_njit
def _correction_size(x, fixed):
    """The largest |dq| (m) of the solution x of the Newton system on the free nodes, NaN if any is."""
    size = 0.0
    for k in range(fixed.size):
        if not fixed[k]:
            for c in range(3):
                dq = x[9 * k + c]
                if abs(dq) > size or dq != dq:
                    size = abs(dq)
    return size


@_njit
def _alpha_step(q_n, v_n, acc_n, a_n, h, alpha_m, alpha_f, beta, gamma, tol, max_iterations,
                kin_nodes, kin_q, kin_v, b, records, band_fields, point_nodes, point_loads, torque,
                payout_rate, taut, q, v, acc, a_new, f, tension, strain, p_nodes, end_forces, nodal, counters, info,
                reuse, kept_ab, kept_ipiv, kept_lower, kept_top, ab, ipiv, lower, top):
    """One generalized-alpha step from the state (q_n, v_n, acc_n, a_n) over h (s): the whole of
    integrators.GeneralizedAlpha.step (predictor, Newton on the banded augmented system of model.py,
    its first iteration with the elements taut at the start (taut, (ne,) bool) as springs, its stopping
    test and check_step) in one call. kin_nodes, kin_q, kin_v: the prescribed nodes and
    their positions and velocities at t + h; records, band_fields: plain(Records) and plain(Band).
    Fills q, v, acc, a_new (N+1, 3) and the forces, tensions, strains, nodal slopes, end forces and nodal
    Jacobians (nodal: (3, N+1, 3, 3)) of the new state; counters[0:4] += Newton iterations, LU
    factorizations, force evaluations of the iterations (that of the new state, for the outputs, is
    not counted: the numpy path's Simulation makes it outside the step), Jacobian evaluations, and
    counters[4] += 1 if a kept matrix was given up. Returns (status, node): a STEP_* code and the node
    it concerns; info[0] carries the last Newton correction (m) or the distance moved (m), info[1] the
    contraction of the reused iteration accepted (_reuse_test's theta; left as it was otherwise).
    reuse: first iterate on the kept factors (kept_*, _band_factor's of an earlier step: read only) by
    simplified Newton (_reuse_test), on a fresh matrix if that gives up; the fresh iterations factor
    into ab, ipiv, lower, top (the caller's, _band_factor's shapes)."""
    mesh, material, hydro = Mesh(*records[0]), Material(*records[1]), Hydro(*records[2])
    seabed, body, band = Seabed(*records[3]), Body(*records[4]), Band(*band_fields)
    # the evaluation's modes as int64 values, not literals: numba would compile _nodal_forces once per
    # literal, besides the int64 version evaluate calls (three compilations of the element loop)
    all_jacobians, no_jacobians = np.int64(2), np.int64(0)          # (JACOBIAN_MODE[True], [False])
    lagged = np.int64(LAGGED_FRICTION)
    n = q_n.shape[0]
    ne = n - 1
    nb = n * 9
    beta_p = h * h * beta * (1.0 - alpha_f) / (1.0 - alpha_m)     # d q_{n+1} / d acc_{n+1}
    gamma_p = h * gamma * (1.0 - alpha_f) / (1.0 - alpha_m)       # d v_{n+1} / d acc_{n+1}
    ratio = gamma_p / beta_p
    # predictor (constant acceleration); q = q0 + beta' acc, v = v0 + gamma' acc (Arnold & Bruls 2007)
    a_known = np.empty((n, 3))
    acc_start = np.empty((n, 3))
    for k in range(n):
        for c in range(3):
            a_known[k, c] = (alpha_f * acc_n[k, c] - alpha_m * a_n[k, c]) / (1.0 - alpha_m)
            acc_start[k, c] = acc_n[k, c]
    for i in range(kin_nodes.size):
        for c in range(3):
            acc_start[kin_nodes[i], c] = (kin_v[i, c] - v_n[kin_nodes[i], c]) / h
    q0 = np.empty((n, 3))
    v0 = np.empty((n, 3))
    for k in range(n):
        for c in range(3):
            q0[k, c] = q_n[k, c] + h * v_n[k, c] + h * h * ((0.5 - beta) * a_n[k, c] + beta * a_known[k, c])
            v0[k, c] = v_n[k, c] + h * ((1.0 - gamma) * a_n[k, c] + gamma * a_known[k, c])
    _start_iterate(q0, v0, acc_start, beta_p, gamma_p, kin_nodes, kin_q, kin_v, q, v, acc)
    fixed = np.zeros(n, dtype=np.bool_)
    for i in range(kin_nodes.size):
        fixed[kin_nodes[i]] = True
    shape = (ne, 4, 4, 3, 3)
    H_X, H_V, H_A = np.empty(shape), np.empty(shape), np.empty(shape)
    nodal_dq, nodal_dv, nodal_da = nodal[0], nodal[1], nodal[2]
    no_jacobian = np.zeros((0, 4, 4, 3, 3))
    x = np.empty(nb)
    no_springs = np.zeros(ne, dtype=np.bool_)
    iterate_taut = np.zeros(ne, dtype=np.bool_)        # the elements taut at the last iterate
    tension_only = material.slack_width > 0.0
    size = 0.0
    converged = False
    evaluated = False                   # f, tension, ... are the accepted state's (no-Jacobian) evaluation
    if reuse:                           # simplified Newton on the kept factors
        last_size = 0.0
        iterate_taut[:] = True          # (the caller reuses only where every element is taut)
        for k in range(1, REUSE_MAX_ITERATIONS + 1):
            nodal[:] = 0.0
            springs = taut if k == 1 else no_springs
            _nodal_forces(q, v, acc, b, mesh, material, hydro, seabed, body, point_nodes, point_loads, torque,
                          payout_rate, no_jacobians, springs, f, tension, strain, p_nodes, no_jacobian, no_jacobian,
                          no_jacobian, end_forces, nodal_dq, nodal_dv, nodal_da)
            counters[0] += 1
            counters[2] += 1
            kink = k > 1 and _taut_set_changed(tension_only, tension, iterate_taut)
            _newton_rhs(f, fixed, x)
            _band_solve(kept_ab, band.kl, band.ku, kept_ipiv, kept_lower, kept_top, x)
            size = _correction_size(x, fixed)
            accept, give_up, theta = _reuse_test(k, size, last_size, tol, kink)
            if accept:
                converged = evaluated = True
                info[1] = theta
                break
            if give_up:
                break
            _apply_correction(x, fixed, ratio, beta_p, q, v, acc)
            last_size = size
        if not converged:               # the step again, from the predictor, on a fresh matrix
            counters[4] += 1
            _start_iterate(q0, v0, acc_start, beta_p, gamma_p, kin_nodes, kin_q, kin_v, q, v, acc)
            iterate_taut[:] = False
    last_size = 0.0
    last_theta = 0.0
    mode = all_jacobians                # lagged: the friction's lagged Jacobian (LAG_ITERATION, ...)
    for it in range(1, 0 if converged else max_iterations + 1):
        nodal[:] = 0.0
        springs = taut if it == 1 else no_springs
        _nodal_forces(q, v, acc, b, mesh, material, hydro, seabed, body, point_nodes, point_loads, torque,
                      payout_rate, mode, springs, f, tension, strain, p_nodes, H_X, H_V, H_A, end_forces, nodal_dq,
                      nodal_dv, nodal_da)
        counters[0] += 1
        counters[2] += 1
        counters[3] += 1
        if not np.isfinite(f.sum()):
            return STEP_NONFINITE_RESIDUAL, _worst_node(f, fixed)      # its first non-finite row
        exact = _no_spring_compressed(springs, tension)
        kink = _taut_set_changed(tension_only, tension, iterate_taut)
        # Newton on the equations of motion f(q, q_t, q_tt) = 0 at the free nodes (eq. 32): solve
        # (D - P^T H P) dq = f as model.py's banded augmented system (eq. 31 as constraint rows)
        _assemble(H_X, H_V, H_A, nodal_dq, nodal_dv, nodal_da, ratio, beta_p, band, ab)
        counters[1] += 1
        if _band_factor(ab, band.kl, band.ku, ipiv, band.row_end, lower, top) != 0:
            return STEP_SINGULAR, _worst_node(f, fixed)
        _newton_rhs(f, fixed, x)
        _band_solve(ab, band.kl, band.ku, ipiv, lower, top, x)
        _apply_correction(x, fixed, ratio, beta_p, q, v, acc)
        size = _correction_size(x, fixed)
        small, theta, lag = _newton_test(it, size, last_size, last_theta, tol, kink)
        if exact and small:
            converged = True
            break
        if lag:
            mode = lagged
        last_size = size
        last_theta = theta
    if not converged:
        info[0] = size
        return STEP_NO_CONVERGENCE, _worst_node(f, fixed)
    for k in range(n):
        for c in range(3):
            a_new[k, c] = ((1.0 - alpha_f) / (1.0 - alpha_m)) * acc[k, c] + a_known[k, c]
    for i in range(kin_nodes.size):
        for c in range(3):
            a_new[kin_nodes[i], c] = acc[kin_nodes[i], c]
    # integrators.check_step: a cable state, and no node farther than the longest element
    if not np.isfinite(q.sum() + v.sum()):
        for k in range(n):
            for c in range(3):
                if not (np.isfinite(q[k, c]) and np.isfinite(v[k, c])):
                    return STEP_NONFINITE_STATE, k
    node = 0
    moved2 = -1.0
    for k in range(n):
        d2 = 0.0
        for c in range(3):
            d2 += (q[k, c] - q_n[k, c]) * (q[k, c] - q_n[k, c])
        if d2 > moved2:
            moved2 = d2
            node = k
    longest = mesh.L.max()
    if moved2 > longest * longest:
        info[0] = np.sqrt(moved2)
        return STEP_MOVED, node
    if evaluated:
        return STEP_OK, 0
    # the forces of the new state, for the outputs (no Jacobian)
    nodal[:] = 0.0
    _nodal_forces(q, v, acc, b, mesh, material, hydro, seabed, body, point_nodes, point_loads, torque,
                  payout_rate, no_jacobians, no_springs, f, tension, strain, p_nodes, no_jacobian, no_jacobian, no_jacobian,
                  end_forces, nodal_dq, nodal_dv, nodal_da)
    return STEP_OK, 0


@_njit
def _seabed_force_total(r, v, t, weights, seabed_fields, body_present, r_body, v_body, total):
    """The seabed's total force (N) on the cable, its Gauss points at r moving at v with tangents t (ne, ng,
    3) and weights (ne, ng) in m, and, if body_present, on the body at r_body moving at v_body: summed into
    total (3,) by _contact_load without derivatives (model.seabed_contact's seabed_force_total, compiled)."""
    seabed = Seabed(*seabed_fields)
    force, d, work = np.empty(3), np.empty((3, 3)), np.empty((4, 3, 3))
    total[:] = 0.0
    for e in range(r.shape[0]):
        for g in range(r.shape[1]):
            if _contact_load(r[e, g], v[e, g], t[e, g], seabed.normal, seabed.point, seabed.k, seabed.c,
                             seabed.mu_axial, seabed.mu_lateral, seabed.v_s, force, d, d, d, work, False, False):
                for c in range(3):
                    total[c] += weights[e, g] * force[c]
    if body_present and _contact_load(r_body, v_body, np.zeros(3), seabed.normal, seabed.point, seabed.body_k,
                                      seabed.body_c, seabed.mu_axial, seabed.mu_lateral, seabed.v_s, force, d, d,
                                      d, work, False, False):
        for c in range(3):
            total[c] += force[c]


@_njit
def _evaluate(q, v, acc, b, records, point_nodes, point_loads, torque, payout_rate, mode, springs, f, tension,
              strain, p_nodes, H_X, H_V, H_A, end_forces, nodal):
    """_nodal_forces on plain(Records), named here (as _alpha_step does): the dispatcher types plain
    tuples in C, named ones in Python."""
    _nodal_forces(q, v, acc, b, Mesh(*records[0]), Material(*records[1]), Hydro(*records[2]), Seabed(*records[3]),
                  Body(*records[4]), point_nodes, point_loads, torque, payout_rate, mode, springs, f, tension,
                  strain, p_nodes, H_X, H_V, H_A, end_forces, nodal[0], nodal[1], nodal[2])


def nodal_forces(records, b, point_nodes, point_loads, q, v, acc, torque, payout_rate, want_jacobian, springs=None,
                 lagged_friction=False):
    """CableModel.evaluate's numbers, compiled (_nodal_forces): the generalized nodal forces f (N),
    element tensions (N) and strains, nodal slopes dr/ds, the cable's forces on the end nodes (2, 3), the nodal
    Jacobians (dq, dv, dq_tt: each (N+1, 3, 3)) and the element Jacobians (None unless asked for; as
    element.element_forces), from nodal positions q (m), velocities v (m/s) and accelerations acc
    (m/s^2), all (N+1, 3). records: plain(the model's Records) (three or more nodes); b the boundary vector
    of eq. 31; point_nodes, point_loads: rows of f and their loads (k, 3) in N; torque Q in N m;
    payout_rate (m/s) and springs ((ne,) bool or None) as element.element_state; lagged_friction as
    seabed.contact_load's lagged."""
    n, ne = q.shape[0], q.shape[0] - 1
    mode = LAGGED_FRICTION if lagged_friction and want_jacobian is True else JACOBIAN_MODE[want_jacobian]
    f = np.empty((n, 3))
    tension = np.empty(ne)
    strain = np.empty(ne)
    p_nodes = np.empty((n, 3))
    end_forces = np.empty((2, 3))
    nodal = np.zeros((3, n, 3, 3))
    shape = (ne, 4, 4, 3, 3)
    H_A = np.empty(shape if mode >= 1 else (0, 4, 4, 3, 3))
    H_X = np.empty(shape if mode >= 2 else (0, 4, 4, 3, 3))
    H_V = np.empty(shape if mode >= 2 else (0, 4, 4, 3, 3))
    contiguous = np.ascontiguousarray          # one compiled signature, whatever views come in
    springs = np.zeros(ne, dtype=np.bool_) if springs is None else np.asarray(springs, dtype=np.bool_)
    _evaluate(contiguous(q), contiguous(v), contiguous(acc), b, records, point_nodes, point_loads,
              float(torque), float(payout_rate), mode, springs, f, tension, strain, p_nodes, H_X, H_V, H_A, end_forces, nodal)
    return (f, tension, strain, p_nodes, end_forces, nodal, H_X if mode >= 2 else None,
            H_V if mode >= 2 else None, H_A if mode >= 1 else None)


def unit_rows(p: np.ndarray) -> np.ndarray:
    """The rows of p (k, 3) scaled to unit length (nodal slopes -> unit tangents)."""
    return p / np.sqrt(np.einsum("kc,kc->k", p, p))[:, None]
