"""Twist: linear twist elements (eq. 17) and the assembled twist constraint (eqs. 20, 28, 30).

With no distributed torsional moment the torque Q = GJ tau is uniform along the cable (eq. 12), and in
element i the total twist rate is tau = gamma_i + (alpha_i - alpha_{i-1}) / L_i with gamma_i the element
mean of the geometric torsion gamma = r'.(r'' x r''') / (r''.r'') (eq. 3). The assembled system (30) is a
weighted Laplacian in the nodal twist angles alpha with the end torques on its right-hand side; its
solution under the end conditions is, exactly,
  * both ends fixed in rotation (alpha_0, alpha_N prescribed):
        Q = GJ (alpha_N - alpha_0 + sum_i gamma_i L_i) / sum_i L_i,
  * one end a free swivel (zero torque): Q = 0,
and alpha follows by the recursion alpha_i = alpha_{i-1} + L_i (Q / GJ - gamma_i).
"""
from __future__ import annotations

import numpy as np

# Curvature (1/m) below which the geometric torsion of a nearly straight piece is taken as zero.
CURVATURE_EPS = 1e-9


def mean_geometric_torsion(p: np.ndarray, rpp: np.ndarray, r3: np.ndarray, gauss_w: np.ndarray,
                           L: np.ndarray) -> np.ndarray:
    """Element mean of gamma = r'.(r'' x r''') / k^2 (1/m), shapes (ne, ng, 3) -> (ne,)."""
    num = np.einsum("egc,egc->eg", p, np.cross(rpp, r3))
    k2 = np.einsum("egc,egc->eg", rpp, rpp)
    gamma = num / (k2 + CURVATURE_EPS**2)
    return np.sum(gamma * gauss_w, axis=1) / L


def torque(GJ: float, L: np.ndarray, gamma: np.ndarray, alpha_top: float | None,
           alpha_bottom: float | None) -> float:
    """Uniform torque Q = GJ tau (N m); alpha_* is the prescribed end rotation (rad) or None (swivel)."""
    if GJ == 0.0 or alpha_top is None or alpha_bottom is None:
        return 0.0
    return GJ * (alpha_bottom - alpha_top + float(np.dot(gamma, L))) / float(np.sum(L))


def twist_angles(GJ: float, L: np.ndarray, gamma: np.ndarray, Q: float, alpha_top: float) -> np.ndarray:
    """Nodal twist angles alpha (rad), node 0 first, solving eq. 30 by its exact recursion."""
    rate = (Q / GJ if GJ > 0.0 else 0.0) - gamma
    return alpha_top + np.concatenate([[0.0], np.cumsum(L * rate)])
