"""Distributed loads: weight and buoyancy (eq. 8), Morison drag (eq. 10, corrected), added mass (eq. 9).

Corrections of the paper (see docs/model.md):
  * eq. 10 applies quadratic drag component by component in the local (t, n, b) frame, which depends on
    how n and b are chosen. We use the rotation-invariant form on the relative velocity vector
    v = u_current - r_dot split into its tangential part v_t = (v.t) t and normal part v_n = v - v_t:
        h = 1/2 rho_w d (C_dn |v_n| v_n + C_dt |v_t| v_t)      (N per m of unstretched cable),
    with the diameter d as reference for both coefficients (as the paper).
  * eq. 9's added mass acts on the normal acceleration: m_a = C_an rho_w pi d^2/4 (I - t t^T), plus an
    optional tangential part C_at rho_w pi d^2/4 t t^T (default C_at = 0).
"""
from __future__ import annotations

import numpy as np

# Regularisation of |w| near zero (m/s): keeps the drag Jacobian finite at zero relative velocity.
SPEED_EPS = 1e-6
EYE3 = np.eye(3)


def quadratic(w: np.ndarray, want_jacobian: bool = True):
    """|w| w and (unless not wanted: None) its Jacobian |w| I + w w^T / |w| for vectors w (..., 3),
    smoothed at |w| -> 0."""
    speed = np.sqrt(np.einsum("...c,...c->...", w, w) + SPEED_EPS**2)
    value = speed[..., None] * w
    if not want_jacobian:
        return value, None
    jac = speed[..., None, None] * EYE3 + w[..., :, None] * w[..., None, :] / speed[..., None, None]
    return value, jac


def morison_drag(v_rel: np.ndarray, t: np.ndarray, half_rho_d: float, cd_n: float, cd_t: float,
                 want_jacobian: bool = False):
    """Drag per unit length h(v_rel, t) (N/m) on a cable with unit tangent t (..., 3).

    half_rho_d = 0.5 * rho_w * d (kg/m^2). With want_jacobian, also returns dh/dv_rel and dh/dt
    (both (..., 3, 3)).
    """
    vt_mag = np.einsum("...c,...c->...", v_rel, t)
    v_t = vt_mag[..., None] * t
    v_n = v_rel - v_t
    qn, Jn = quadratic(v_n, want_jacobian)
    qt, Jt = quadratic(v_t, want_jacobian)
    h = half_rho_d * (cd_n * qn + cd_t * qt)
    if not want_jacobian:
        return h
    ttT = t[..., :, None] * t[..., None, :]
    P_n = EYE3 - ttT
    dh_dv = half_rho_d * (cd_n * Jn @ P_n + cd_t * Jt @ ttT)
    # d v_t / d t = t v^T + (v.t) I ;  d v_n / d t = - d v_t / d t
    dvt_dt = t[..., :, None] * v_rel[..., None, :] + vt_mag[..., None, None] * EYE3
    dh_dt = half_rho_d * (cd_t * Jt - cd_n * Jn) @ dvt_dt
    return h, dh_dv, dh_dt


class CurrentField:
    """Water velocity u(z) (m/s): uniform, or a depth profile linearly interpolated in z (held beyond)."""

    def __init__(self, uniform, profile=()):
        self.uniform = np.asarray(uniform, dtype=float)
        prof = np.asarray(profile, dtype=float).reshape(-1, 4) if len(profile) else np.zeros((0, 4))
        self.z = prof[:, 0]
        self.u = prof[:, 1:]

    @property
    def is_uniform(self) -> bool:
        return self.z.size == 0

    def velocity(self, z: np.ndarray) -> np.ndarray:
        """Current velocity at heights z (any shape) -> (..., 3)."""
        if self.is_uniform:
            return np.broadcast_to(self.uniform, np.shape(z) + (3,))
        z = np.asarray(z, dtype=float)
        return np.stack([np.interp(z, self.z, self.u[:, c]) for c in range(3)], axis=-1)


def added_mass_blocks(t: np.ndarray, m_n: float, m_t: float) -> np.ndarray:
    """Added-mass 3x3 blocks m_n (I - t t^T) + m_t t t^T (kg/m) for unit tangents t (..., 3)."""
    ttT = t[..., :, None] * t[..., None, :]
    return m_n * (EYE3 - ttT) + m_t * ttT


def wet_fraction(z, diameter: float):
    """Submerged fraction of the cross-section at height z (m, surface z = 0): 1 below -d/2, 0 above
    +d/2, linear in between (the free surface, docs/model.md), and its derivative d/dz (1/m)."""
    wet = np.clip(0.5 - np.asarray(z) / diameter, 0.0, 1.0)
    band = (wet > 0.0) & (wet < 1.0)
    return wet, np.where(band, -1.0 / diameter, 0.0)
