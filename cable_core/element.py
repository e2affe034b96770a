"""Galerkin element forces of the spline cable element and their Jacobians (eqs. 19, 21-27, corrected).

Strong form (eq. 14 with the paper's typos fixed, see docs/model.md):
    F' + q = 0,      F = -EI r''' + lambda t + Q (r' x r''),
    lambda = T - EI k^2,  k^2 = r'' . r'',  t = r'/|r'|,
where s is the unstretched arc length and Q = GJ tau the (uniform, eq. 12) torque. As in eq. 27
("T_i is the elastic force in the element") the tension is one value per element,
    T_i = T(eps_i),   eps_i = (integral |r'| ds) / L_i - 1,
the strain of the element's arc length, with T(eps) the axial law of axial.py: EA eps when taut, zero
when slack (tension-only, smoothed over a small strain band) unless the cable takes compression. T_i is
the gradient of the strain energy L_i U(eps_i), dU/deps = T.
A pointwise T = EA (|r'| - 1) locks: a cubic in s cannot keep |r'| constant along a curved element,
and with EA/T ~ 1e4 the parametric-speed ripple of the spline (relative size (L k)^2) would dominate
the tension. A linear strain projection was tried and rejected for the same reason: on a curved towed
cable the ripple has a linear part, and the element tensions swung by +-5 kN around 1.5 kN
(docs/model.md).
The inertia enters q as -(m I + m_a) r_tt with r_tt the spline through the nodal accelerations
(consistent mass, eq. 25), m the mass per length and m_a the added-mass matrix of hydro.py.
The -EI r''' part of F, integrated by parts once more, gives the bending term of eq. 22 in its energy
form -integral(EI r'' . phi_j'') ds: equal to integral(EI r''' phi_j') ds where the end moment vanishes
strongly, and the form that makes the zero end moment a natural condition at not-a-knot ends
(spline.py). The lambda t part gives eq. 23, the torque part eq. 24, and q phi_j eq. 26. Integrals use
ng-point Gauss-Legendre quadrature.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .axial import axial_force, element_damping
from .hydro import EYE3, added_mass_blocks, morison_drag, wet_fraction
from .seabed import contact_load
from .spline import evaluate_element, shape_functions


def skew(a: np.ndarray) -> np.ndarray:
    """Cross-product matrices [a]x with [a]x b = a x b, for a (..., 3) -> (..., 3, 3)."""
    z = np.zeros(a.shape[:-1])
    return np.stack([np.stack([z, -a[..., 2], a[..., 1]], -1),
                     np.stack([a[..., 2], z, -a[..., 0]], -1),
                     np.stack([-a[..., 1], a[..., 0], z], -1)], -2)


@dataclass(frozen=True)
class CableProperties:
    """Section and hydrodynamic properties of the cable (SI)."""
    EA: float                 # axial stiffness, N
    slack_width: float        # strain width of the tension-only law's smoothing (axial.py); 0 = elastic in compression
    damping_ratio: float      # axial (Kelvin-Voigt) damping, fraction of an element's critical damping (axial.py)
    EI: float                 # bending stiffness, N m^2
    GJ: float                 # torsional stiffness, N m^2
    mass_per_length: float    # kg/m
    diameter: float           # m
    water_density: float      # kg/m^3
    cd_n: float               # normal drag coefficient (reference area d per unit length)
    cd_t: float               # tangential drag coefficient (reference area d per unit length)
    ca_n: float               # normal added-mass coefficient
    ca_t: float               # tangential added-mass coefficient
    weight: tuple             # wet weight per length as a vector (weight - buoyancy), N/m, eq. 8
    buoyancy: float           # rho_w A g, N/m: what a length loses of its wet weight above the water

    @property
    def area(self) -> float:
        """Cross-section area pi d^2 / 4 (m^2)."""
        return np.pi * self.diameter**2 / 4.0

    @property
    def rho_area(self) -> float:
        """Mass of displaced water per length rho_w pi d^2 / 4 (kg/m)."""
        return self.water_density * self.area

    @property
    def half_rho_d(self) -> float:
        """0.5 rho_w d (kg/m^2), the Morison drag prefactor."""
        return 0.5 * self.water_density * self.diameter


@functools.lru_cache(maxsize=None)
def gauss_legendre(n_gauss: int):
    """Gauss-Legendre points and weights on [-1, 1] (computed once per order: meshes change often
    during payout)."""
    return np.polynomial.legendre.leggauss(n_gauss)


class ElementQuadrature:
    """Shape functions of every element at the Gauss points, for the current element lengths."""

    def __init__(self, L: np.ndarray, n_gauss: int):
        x, w = gauss_legendre(n_gauss)
        self.xi = 0.5 * (x + 1.0)
        self.L = np.asarray(L, dtype=float).copy()
        self.weights = 0.5 * w[None, :] * self.L[:, None]        # ds weights, (ne, ng), m
        self.phi, self.dphi, self.d2phi, self.d3phi = shape_functions(self.xi, self.L)
        self.all_shapes = np.concatenate([self.phi, self.dphi, self.d2phi, self.d3phi], axis=1)  # (ne, 4 ng, 4)
        # quadrature-weighted, transposed shape functions (ne, 4, ng): G_j = sum_g w phi_j(g) q(g)
        self.w_phi_T, self.w_dphi_T, self.w_d2phi_T = (
            (self.weights[:, :, None] * f).transpose(0, 2, 1) for f in (self.phi, self.dphi, self.d2phi))
        ends = shape_functions(np.array([0.0, 1.0]), self.L)
        self.dphi_ends = ends[1]                                   # d/ds at xi = 0, 1: (ne, 2, 4)
        # weighted shape-function products of the Jacobians, (ne, ng, 16): w phi_j phi_m etc.
        def products(a, b):
            return (self.weights[:, :, None, None] * a[:, :, :, None] * b[:, :, None, :]).reshape(
                *self.weights.shape, 16)
        self.w_phi_phi = products(self.phi, self.phi)
        self.w_dphi_dphi = products(self.dphi, self.dphi)
        self.w_dphi_d2phi = products(self.dphi, self.d2phi)
        self.w_phi_dphi = products(self.phi, self.dphi)
        self.bending = products(self.d2phi, self.d2phi).sum(axis=1)     # (ne, 16), constant


def integrate_blocks(products: np.ndarray, K: np.ndarray) -> np.ndarray:
    """sum_g products[e, g, jm] K[e, g, a, b] -> (ne, 4, 4, 3, 3): a Jacobian block by quadrature."""
    ne, ng = K.shape[:2]
    return np.matmul(products.transpose(0, 2, 1), K.reshape(ne, ng, 9)).reshape(ne, 4, 4, 3, 3)


@dataclass
class ElementState:
    """Centreline quantities at the Gauss points (ne, ng, ...)."""
    r: np.ndarray       # position, m
    p: np.ndarray       # r', -
    rpp: np.ndarray     # r'', 1/m
    r3: np.ndarray      # r''', 1/m^2
    stretch: np.ndarray  # |r'| at the Gauss points
    t: np.ndarray       # unit tangent
    strain: np.ndarray  # element strain eps_i (ne,)
    a: np.ndarray       # L_i d(eps_i)/dX: sum_g w phi_j' t (ne, 4, 3); also d(eps rate)/dV times L_i
    b: np.ndarray       # L_i d(eps rate)/dX: sum_g w phi_j' (v' - (t.v') t) / |r'| (ne, 4, 3)
    tension: np.ndarray  # element tension T_i (ne,), N: the axial law of axial.py plus its damping
    stiffness: np.ndarray  # dT/deps at eps_i (ne,), N: EA when taut, ~0 when slack
    rate_stiffness: np.ndarray  # dT/d(eps rate) (ne,), N s


def arc_strain(quad: ElementQuadrature, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The elements' strain (ne,), of the arc length by the Gauss rule, and the stretch |r'| (ne, ng) at
    the Gauss points, from the spline's slope p = r' there (ne, ng, 3)."""
    stretch = np.sqrt(np.einsum("egc,egc->eg", p, p))
    return np.sum(quad.weights * stretch, axis=1) / quad.L - 1.0, stretch


def element_state(quad: ElementQuadrature, X: np.ndarray, props: "CableProperties",
                  V: np.ndarray | None = None, payout_rate: float = 0.0,
                  springs: np.ndarray | None = None) -> ElementState:
    """Evaluate the spline of element DOFs X (ne, 4, 3) at the Gauss points; V: element velocity DOFs
    (the strain rate of the axial damping; None = at rest); payout_rate (m/s): the first element's
    unstretched length grows at this rate, which is no strain rate; springs (ne,) bool: elements that
    push back elastically (T = EA x, x the viscoelastic strain) where the tension-only law leaves them
    slack (the first Newton iteration of a step, integrators.GeneralizedAlpha)."""
    Y = evaluate_element(X, quad.all_shapes)                  # one matmul for all four derivatives
    ng = quad.xi.size
    r, p, rpp, r3 = Y[:, :ng], Y[:, ng:2 * ng], Y[:, 2 * ng:3 * ng], Y[:, 3 * ng:]
    strain, stretch = arc_strain(quad, p)
    t = p / stretch[..., None]
    a = np.einsum("eg,egj,egc->ejc", quad.weights, quad.dphi, t)
    if V is None:
        strain_rate, b = 0.0, np.zeros_like(a)
    else:
        vp = evaluate_element(V, quad.dphi)                                 # v' at the Gauss points
        strain_rate = np.einsum("ejc,ejc->e", a, V) / quad.L
        strain_rate[0] -= (1.0 + strain[0]) * payout_rate / quad.L[0]       # d/dt (arc / L_1) - ...
        turn = (vp - np.einsum("egc,egc->eg", t, vp)[..., None] * t) / stretch[..., None]
        b = np.einsum("eg,egj,egc->ejc", quad.weights, quad.dphi, turn)
    damping = element_damping(quad.L, props.EA, props.mass_per_length, props.damping_ratio)
    tension, stiffness, rate_stiffness = axial_force(strain, strain_rate, props.EA, props.slack_width,
                                                     damping)                   # eq. 27 with the axial law
    if springs is not None:
        spring = springs & (tension <= 0.0)
        elastic = axial_force(strain, strain_rate, props.EA, 0.0, damping)
        tension, stiffness, rate_stiffness = (np.where(spring, e, t) for e, t in
                                              zip(elastic, (tension, stiffness, rate_stiffness)))
    return ElementState(r, p, rpp, r3, stretch, t, strain, a, b, tension, stiffness, rate_stiffness)


def element_forces(quad: ElementQuadrature, st: ElementState, V: np.ndarray, Acc: np.ndarray,
                   props: CableProperties, current_velocity: np.ndarray, torque: float, want_jacobian: bool,
                   seabed=None):
    """Generalized element forces G (ne, 4, 3) of eq. 19 (N) and the Jacobians (dG/dX, dG/dV, dG/dA),
    each None unless asked for.

    V, Acc: element velocity / acceleration DOFs (ne, 4, 3) (nodal values and curvature rates);
    current_velocity: water velocity at the Gauss points (ne, ng, 3); torque: Q = GJ tau (N m);
    seabed: the contact parameters of seabed.SeabedPlane.parameters() and contact_load's lagged, or None.
    want_jacobian: False, True (all Jacobians) or "mass" (only dG/dA, for the explicit integrator).
    Jacobians are (ne, 4, 4, 3, 3): [element, weight group j, DOF group m, component, component].
    """
    EI = props.EI
    k2 = np.einsum("egc,egc->eg", st.rpp, st.rpp)
    lam = st.tension[:, None] - EI * k2                                   # eq. 27 corrected
    F = lam[..., None] * st.t                                             # eq. 14 / 19 (no bending)
    if torque != 0.0:
        F = F + torque * np.cross(st.p, st.rpp)
    va = evaluate_element(np.concatenate([V, Acc], axis=2), quad.phi)
    v, acc = va[..., :3], va[..., 3:]
    v_rel = current_velocity - v
    drag = morison_drag(v_rel, st.t, props.half_rho_d, props.cd_n, props.cd_t, want_jacobian is True)
    if want_jacobian is True:
        drag, dh_dv, dh_dt = drag
    # the free surface: above the water no buoyancy, drag or added mass (wet fraction of each point)
    wet, dwet_dz = wet_fraction(st.r[..., 2], props.diameter)
    drag = wet[..., None] * drag
    mass = wet[..., None, None] * added_mass_blocks(st.t, props.ca_n * props.rho_area, props.ca_t * props.rho_area)
    mass = mass + props.mass_per_length * EYE3                            # (ne, ng, 3, 3), kg/m
    q = drag + np.asarray(props.weight) - np.einsum("egab,egb->ega", mass, acc)   # eqs. 8-10, 25
    q[..., 2] -= (1.0 - wet) * props.buoyancy
    if seabed is not None:
        contact, dc_dr, dc_dv, dc_dt = contact_load(st.r, v, st.t, *seabed)         # seabed.py
        q = q + contact
    G = (np.matmul(quad.w_phi_T, q) - np.matmul(quad.w_dphi_T, F)
         - EI * np.matmul(quad.w_d2phi_T, st.rpp))                                    # eq. 22
    if not want_jacobian:
        return G, None, None, None
    H_A = -integrate_blocks(quad.w_phi_phi, mass)
    if want_jacobian == "mass":
        return G, None, None, H_A
    eye = EYE3
    ttT = st.t[..., :, None] * st.t[..., None, :]
    inv_l = (1.0 / st.stretch)[..., None, None]
    K_pp = (lam[..., None, None] * inv_l) * (eye - ttT)                   # d(lambda t)/dr' at fixed T_i
    K_pq = -2.0 * EI * st.t[..., :, None] * st.rpp[..., None, :]          # d(lambda t)/dr''
    if torque != 0.0:
        K_pp = K_pp - torque * skew(st.rpp)
        K_pq = K_pq + torque * skew(st.p)
    dh_dv, dh_dt = wet[..., None, None] * dh_dv, wet[..., None, None] * dh_dt
    if seabed is not None:
        dh_dt = dh_dt + dc_dt                                             # and so does friction
    dq_dp = dh_dt @ ((eye - ttT) * inv_l)                                 # drag turns with t
    a = st.a
    aa = a[:, :, None, :, None] * a[:, None, :, None, :]
    k_L = (st.stiffness / quad.L)[:, None, None, None, None]              # dT/deps / L_i: ~0 when slack
    c_L = (st.rate_stiffness / quad.L)[:, None, None, None, None]         # dT/d(eps rate) / L_i
    H_X = (-k_L * aa - c_L * a[:, :, None, :, None] * st.b[:, None, :, None, :]   # damping turns with t
           - integrate_blocks(quad.w_dphi_dphi, K_pp)
           - integrate_blocks(quad.w_dphi_d2phi, K_pq)
           + integrate_blocks(quad.w_phi_dphi, dq_dp))
    H_X -= EI * quad.bending.reshape(-1, 4, 4)[:, :, :, None, None] * eye
    H_V = (-integrate_blocks(quad.w_phi_phi, dh_dv)
           - c_L * aa)                                                    # axial damping
    # buoyancy fades out through the waterline (the wet fraction's effect on drag and added mass lagged)
    H_X[..., 2, 2] += np.einsum("egq,eg->eq", quad.w_phi_phi, props.buoyancy * dwet_dz).reshape(-1, 4, 4)
    if seabed is not None:
        H_X = H_X + integrate_blocks(quad.w_phi_phi, dc_dr)
        H_V = H_V + integrate_blocks(quad.w_phi_phi, dc_dv)
    return G, H_X, H_V, H_A
