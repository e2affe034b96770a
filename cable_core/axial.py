"""The axial constitutive law T(eps) of the cable: tension-only (a rope, wire or umbilical) or linear
elastic in compression too (a hose or rod); see docs/model.md, "Axial law and slack".

Tension-only, T = EA max(eps, 0), has a kink at eps = 0 that Newton cannot see through. Between
eps = 0 and eps = width it is replaced by the cubic that joins the slack and the taut branches with a
continuous slope, so that the law is exact outside that band:

    T = 0                                      eps <= 0             (slack: no compression)
    T = EA (2 eps^2 / width - eps^3 / width^2)  0 < eps < width      (C1 blend)
    T = EA eps                                 eps >= width         (taut: the elastic law)

In the band T lies below EA eps by at most 4/27 EA width (at eps = width/3) and its slope stays
within [0, 4/3 EA]. ``width = 0`` means the linear elastic law T = EA eps for every strain
(cable.compression = "elastic").

The slope returned for Newton is floored at NEWTON_SLOPE_FLOOR * EA: a slack element has no axial
stiffness, and in statics (no inertia) the matrix would be singular along it. The floor changes the
Newton matrix only, never the forces, so the converged solution is that of the law above.

Written with numpy ufuncs only, so that the same functions serve the numpy reference path on arrays
and, called from kernels.py's compiled functions (numba's register_jitable), the numba kernel on
scalars (numba_cache.py keys the kernel's cache on this file too: an edit recompiles it).
"""
from __future__ import annotations

import numpy as np

try:                      # callable from the numba kernel (kernels.py), plain Python otherwise
    from numba.extending import register_jitable as _jitable
except ImportError:
    def _jitable(function):
        return function

NEWTON_SLOPE_FLOOR = 1e-6     # fraction of EA: the smallest axial slope put into a Newton matrix


@_jitable
def axial_tension(strain, EA, width):
    """Tension T (N) and the slope dT/deps used by Newton (N, floored, see the module docstring) at
    strain ``strain`` (scalar or array) for axial stiffness EA (N) and blend width ``width`` (strain;
    0 = elastic in compression)."""
    if width <= 0.0:
        return EA * strain, EA + 0.0 * strain
    x = np.minimum(np.maximum(strain, 0.0), width)          # position in the blend, [0, width]
    taut = np.maximum(strain - width, 0.0)
    tension = EA * (x * x * (2.0 * width - x) / (width * width) + taut)
    slope = EA * np.maximum(x * (4.0 * width - 3.0 * x) / (width * width), NEWTON_SLOPE_FLOOR)
    return tension, slope


@_jitable
def axial_force(strain, strain_rate, EA, width, damping):
    """Element tension with Kelvin-Voigt axial damping (N): the law above applied to the viscoelastic
    strain eps + tau d(eps)/dt, tau = damping / EA, so that a taut element carries exactly
    EA eps + damping d(eps)/dt, a slack one nothing, and the total is C1 in both eps and its rate and
    never negative when tension-only (a damper clamped at zero would put a second kink in Newton's way).
    ``damping`` (N s): the element's coefficient (element_damping). Returns (T, dT/deps for Newton,
    dT/d(eps rate)), elementwise for arrays (numpy) or scalars (numba)."""
    tau = damping / EA
    tension, slope = axial_tension(strain + tau * strain_rate, EA, width)
    return tension, slope, tau * slope


@_jitable
def element_damping(L, EA, mass_per_length, ratio):
    """Axial damping coefficient (N s) of elements of unstretched length L (m): ``ratio`` times the
    critical damping of one element's axial mode, 2 L sqrt(EA m) (MoorDyn's negative BA)."""
    return ratio * 2.0 * L * np.sqrt(EA * mass_per_length)


def axial_energy(strain, EA, width):
    """Strain energy per unstretched length (J/m), the integral of axial_tension from the slack state
    (d energy / d eps = T). Used by the energy-conservation checks."""
    if width <= 0.0:
        return 0.5 * EA * strain * strain
    x = np.minimum(np.maximum(strain, 0.0), width)
    taut = np.maximum(strain - width, 0.0)
    # blend: EA (2 x^3 / (3 width) - x^4 / (4 width^2)); beyond it EA (eps^2 / 2 - width^2 / 12)
    return EA * (x * x * x * (2.0 / (3.0 * width) - x / (4.0 * width * width)) + taut * (width + 0.5 * taut))
