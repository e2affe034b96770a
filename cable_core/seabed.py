"""Seabed contact (docs/model.md, "Seabed contact"): a penalty law on the cable's quadrature points and
on the body, after MoorDyn v2's seabed model, with Coulomb friction smoothed at small sliding speeds.

At a point r with velocity v and cable tangent t, with the seabed plane through p0 = (0, 0, -depth) and
upward unit normal n, the penetration is delta = (p0 - r) . n. Where delta > 0, per unit length:

    normal     f_n = k delta (1 - tau v.n),  tau = c / k     (N/m: stiffness k, damping c; Hunt-Crossley:
                                                           continuous at first contact, never pulls;
                                                           k delta blended in over CONTACT_BLEND, C1)
    friction   F_f = -f_n (mu_a g(v_a) + mu_l g(v_l)),  g(u) = u / sqrt(|u|^2 + v_s^2),

with v_a the sliding velocity along the cable (the tangent projected on the seabed) and v_l the rest of
the in-plane velocity. g is the smoothed direction of sliding: |g| -> 1 above v_s (Coulomb), linear
below it, so that friction is a smooth function Newton can differentiate. The contact force is
f_n n + F_f. Its derivatives in r, v and t are exact (the axial / lateral split turns with t), or, with
``lagged``, those of the friction at a fixed sliding speed: g's Jacobian (I - g g^T) / s taken as I / s,
s = sqrt(|u|^2 + v_s^2). Exact Newton cycles where friction outweighs inertia and an iterate slides
faster than v_s (g's slope ~ v_s^2 / |u|^3 there): the lagged matrix makes each iteration minimise a
quadratic bound of the friction's potential f_n mu s, which converges from anywhere (docs/model.md).

``contact_load`` works on arrays (..., 3), the numpy reference; kernels.py holds its scalar twin
``_contact_load`` (the same arguments, plus the arrays it writes its results into) for the compiled loop.
"""
from __future__ import annotations

import numpy as np

from .axial import axial_tension
from .hydro import EYE3

BODY_CONTACT_LENGTH = 1.0   # m: the body's default contact stiffness is the cable's per metre times this
# Penetration (m) over which the normal spring k delta is blended in (the C1 cubic of axial.py, exact
# beyond it): a kink at the surface made statics with many touching points fail (80 elements)
CONTACT_BLEND = 1e-4
# Height (m) above the seabed, in cable diameters, within which a point counts as lying on it in the
# outputs (grounded_length, touchdown): the spline between grounded nodes rings by a few mm
GROUNDED_BAND = 0.1
NO_AXIS = np.zeros(3)       # the body's "tangent" in the contact law: no axial sliding direction


class SeabedPlane:
    """The seabed of a scenario ([seabed] table) as the data the contact law needs (SI)."""

    def __init__(self, spec):
        self.spec = spec                                                        # scenario.Seabed
        self.normal = np.array(spec.normal())                                   # upward unit normal
        self.point = np.array([0.0, 0.0, -spec.depth])                          # a point of the plane
        self.stiffness, self.damping = spec.stiffness, spec.damping             # N/m^2, N s/m^2
        self.mu_axial, self.mu_lateral = spec.friction_axial, spec.friction_lateral
        self.slip_velocity = spec.friction_velocity                             # m/s
        self.body_stiffness = spec.body_stiffness                               # N/m

    def height(self, points: np.ndarray) -> np.ndarray:
        """Height (m) of points (..., 3) above the plane, along its normal: scenario.Seabed.height, with
        the normal computed once (in __init__) rather than at every call."""
        p = np.asarray(points, dtype=float)
        return (p[..., 2] + self.spec.depth_at(p[..., 0], p[..., 1])) * self.normal[2]

    def parameters(self) -> tuple:
        """(normal, point, k, c, mu_axial, mu_lateral, v_s): the contact law's arguments."""
        return (self.normal, self.point, float(self.stiffness), float(self.damping), float(self.mu_axial),
                float(self.mu_lateral), float(self.slip_velocity))

    def body_contact(self, r: np.ndarray, v: np.ndarray, lagged: bool = False):
        """The seabed's force (N) on the body, a point at r (m) moving at v (m/s), and its r and v
        derivatives (3, 3; lagged: as contact_load). The body has no axis: a zero "tangent" makes all
        sliding lateral (isotropic friction, friction_lateral), exactly (the normal as tangent left
        round-off in it)."""
        force, dF_dr, dF_dv, _ = contact_load(r, v, NO_AXIS, self.normal, self.point, self.body_stiffness,
                                              self.damping * BODY_CONTACT_LENGTH, self.mu_axial,
                                              self.mu_lateral, self.slip_velocity, lagged)
        return force, dF_dr, dF_dv


def _smoothed_direction(u: np.ndarray, v_s: float, lagged: bool):
    """g(u) = u / sqrt(|u|^2 + v_s^2) and its Jacobian (..., 3, 3), or with lagged that at a fixed s."""
    s = np.sqrt(np.einsum("...c,...c->...", u, u) + v_s * v_s)[..., None]
    g = u / s
    turning = 0.0 if lagged else 1.0
    return g, (EYE3 - turning * g[..., :, None] * g[..., None, :]) / s[..., None]


def contact_load(r, v, t, normal, point, k, c, mu_axial, mu_lateral, v_s, lagged=False):
    """Seabed force per unit length (N/m) at points r (..., 3) moving at v with cable tangent t, and its
    derivatives in r, v and t (..., 3, 3; lagged: friction's at a fixed sliding speed, the module's
    docstring); zero away from the seabed. ``k`` may also be a point stiffness
    (N/m, the body) and then the force is in N."""
    n = normal
    delta = (point - r) @ n
    vn = v @ n
    spring, stiffness = axial_tension(delta, k, CONTACT_BLEND)           # k delta, C1 at the surface
    tau = c / k
    factor = 1.0 - tau * vn                                              # Hunt-Crossley damping
    touching = (delta > 0.0) & (factor > 0.0)
    f_n = np.where(touching, spring * factor, 0.0)
    in_plane = EYE3 - np.outer(n, n)
    t_p = t @ in_plane
    t_len = np.sqrt(np.einsum("...c,...c->...", t_p, t_p))
    e_a = t_p / np.maximum(t_len, 1e-12)[..., None]
    P_a = e_a[..., :, None] * e_a[..., None, :]
    P_l = in_plane - P_a
    v_p = v @ in_plane
    g_a, G_a = _smoothed_direction(np.einsum("...ab,...b->...a", P_a, v_p), v_s, lagged)
    g_l, G_l = _smoothed_direction(np.einsum("...ab,...b->...a", P_l, v_p), v_s, lagged)
    direction = mu_axial * g_a + mu_lateral * g_l                            # friction per unit f_n
    force = f_n[..., None] * (n - direction)
    on = touching[..., None]
    dfn_dr = np.where(on, -(stiffness * factor)[..., None] * n, 0.0)          # d f_n / d r, (..., 3)
    dfn_dv = np.where(on, -(tau * spring)[..., None] * n, 0.0)
    outer = (n - direction)[..., :, None]
    dF_dr = outer * dfn_dr[..., None, :]
    dF_dv = (outer * dfn_dv[..., None, :]
             - f_n[..., None, None] * (mu_axial * G_a @ P_a + mu_lateral * G_l @ P_l))
    # the split into axial and lateral sliding turns with the tangent: w = (e.v_p) e, e = t_p / |t_p|
    ev = np.einsum("...c,...c->...", e_a, v_p)
    dw_de = e_a[..., :, None] * v_p[..., None, :] + ev[..., None, None] * EYE3
    de_dt = (in_plane - P_a) / np.maximum(t_len, 1e-12)[..., None, None]
    dF_dt = -f_n[..., None, None] * ((mu_axial * G_a - mu_lateral * G_l) @ dw_de @ de_dt)
    return force, dF_dr, dF_dv, dF_dt
