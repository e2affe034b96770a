"""Twist: linear twist elements (eq. 17) and the assembled twist constraint (eqs. 20, 28, 30).

With no distributed torsional moment the torque Q = GJ tau is uniform along the cable (eq. 12), so
the assembled Laplacian (30) with the end conditions has the closed-form solution
  * both ends fixed in rotation (prescribed end rotations alpha_0, alpha_N):
        Q = GJ (alpha_N - alpha_0) / sum_i L_i,  alpha linear in s;
  * one end a free swivel: Q = 0.
Correction of the paper (docs/model.md): eq. 30 measures alpha against the Frenet frame and adds the
total geometric torsion int gamma ds. The Frenet frame is undefined on straight pieces and spins
arbitrarily fast where the curvature passes near zero, and with the ends' alpha held fixed that term
feeds the torque back into the out-of-plane bending it causes (Q r' x r'', eq. 14) - a twisted catenary
then has no equilibrium. We measure twist against a parallel-transported frame, i.e. we neglect the
writhe, which is exact for straight and planar cables and first-order correct near them.
"""
from __future__ import annotations


def torque(GJ: float, length: float, alpha_top: float | None, alpha_bottom: float | None) -> float:
    """Uniform torque Q = GJ tau (N m) of a cable of unstretched length `length` (m, the sum of the
    element lengths); alpha_* is a prescribed end rotation (rad) or None (swivel)."""
    if GJ == 0.0 or alpha_top is None or alpha_bottom is None:
        return 0.0
    return GJ * (alpha_bottom - alpha_top) / length
