"""Payout and reel-in at the top end (the paper's Section 5).

The winch is at node 0; nodes 1..N are material points. Paying out a length dl makes the first
element dl longer (new, unstretched cable enters at s = 0); reeling in makes it shorter. When the first
element grows past GROW_LIMIT element lengths a node is inserted about one nominal element length from
node 1, where the two pieces' strains are equal (its position, velocity and accelerations interpolated
on the element's spline), and when it shrinks below MERGE_LIMIT the first two elements are merged
(node 1 is removed). The two limits leave a hysteresis band, so a node is never inserted and removed back and
forth. The lumped nodal masses follow the element lengths, so the cable mass is always
mass_per_length * length, i.e. the initial mass plus the integral of mass_per_length * payout rate.
"""
from __future__ import annotations

import numpy as np

from .element import ElementQuadrature, element_state
from .integrators import DynamicState
from .spline import CurvatureSystem, gather_element_dofs, shape_functions

GROW_LIMIT = 1.5    # insert a node when L_1 > GROW_LIMIT * nominal element length
MERGE_LIMIT = 0.25  # merge the first two elements when L_1 < MERGE_LIMIT * nominal element length
SPLIT_ITERATIONS = 8   # at most this many evaluations of the pieces' strains when inserting a node
SPLIT_TOLERANCE = 1e-12  # ... stopping when they differ by less (2e-5 N at EA = 2e7 N; the rounding
                         # floor is ~1e-14): 3 evaluations on a taut tow, 5-7 on the fast payout's slack top


def _first_element_value(model, nodal: np.ndarray, boundary: np.ndarray, xi: float) -> np.ndarray:
    """Value at local xi of element 1 of the spline through the nodal vectors ``nodal`` (N+1, 3);
    ``boundary`` is the eq.-31 end vector (the clamped tangents for positions, zero for rates)."""
    M = model.spline.curvatures(nodal, boundary)
    phi = shape_functions(np.array([xi]), model.L[:1])[0][0, 0]          # (4,)
    return phi[0] * nodal[0] + phi[1] * nodal[1] + phi[2] * M[0] + phi[3] * M[1]


def _leading_strains(model, q: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Strains (-) of the first two elements of the mesh of lengths L (m) through nodes q (N+1, 3), as
    the model measures them (arc length by its Gauss quadrature over L_i, minus 1)."""
    spline = CurvatureSystem(L, model.top_clamped, model.bottom_clamped)
    M = spline.curvatures(q, spline.boundary_rhs(model.top_tangent, model.bottom_tangent))
    return element_state(ElementQuadrature(L[:2], model.n_gauss), gather_element_dofs(q[:3], M[:3]),
                         model.props).strain


def _split_point(model, q: np.ndarray, nominal: float) -> float:
    """Local coordinate xi on element 1 (length L_1 > nominal, m) of the node to insert so that the two
    pieces, of lengths L_1 - nominal and nominal, have equal strains (so each keeps the element's
    tension). The geometric guess 1 - nominal / L_1 is off where |r'| varies along the spline: by
    4e-5 in strain (800 N) on the paper's towed cable (EA = 2e7 N), which the next step snapped back as
    a top-tension blip of 50-100 N, and by 0.02 on the fast payout's slack top (docs/performance.md, "The tension blip at a node insertion").
    Continuing the elements' strain gradient into the pieces instead left a larger blip (0.8-2 N
    against 0.3-0.6 N on the paper's release)."""
    L = model.L
    L_new = np.concatenate([[L[0] - nominal, nominal], L[1:]])
    per_xi = L[0] * (1.0 / L_new[0] + 1.0 / L_new[1])      # -d(eps_2 - eps_1)/d xi, to O(strain)
    xi = 1.0 - nominal / L[0]
    for _ in range(SPLIT_ITERATIONS):
        eps = _leading_strains(model, np.insert(q, 1, _first_element_value(model, q, model.b, xi), axis=0), L_new)
        if abs(eps[1] - eps[0]) <= SPLIT_TOLERANCE:
            break
        xi += (eps[1] - eps[0]) / per_xi
    return xi


def change_length(model, state: DynamicState, dl: float, rate: float, nominal: float) -> DynamicState:
    """Lengthen (dl > 0) or shorten the first element by dl (m), paid out at ``rate`` (m/s),
    re-meshing first when the new length would cross a limit. Updates ``model``'s element lengths in
    place and returns the (possibly re-meshed) state.

    Re-meshing uses the current geometry (before dl is added): the new node lies on the element's
    spline, splitting it into L_1 - nominal and nominal of equal strain (_split_point). Nodes 1..N are material points, node 0 is the winch, where
    the material leaves with the top velocity plus the payout rate along the tangent: the inserted
    node's velocity is interpolated from that material velocity, not from the winch's.
    """
    L = model.L.copy()
    fields = (state.q, state.v, state.acc, state.a)
    if L[0] + dl > GROW_LIMIT * nominal:
        xi = _split_point(model, state.q, nominal)
        tangent = model.evaluate(state.q, state.v, state.acc, 0.0).tangents[0]
        material_v = state.v.copy()
        material_v[0] += rate * tangent
        zero = np.zeros_like(model.b)
        sources = (state.q, material_v, state.acc, state.a)
        rows = [_first_element_value(model, x, model.b if x is state.q else zero, xi) for x in sources]
        state = DynamicState(*(np.insert(x, 1, row, axis=0) for x, row in zip(fields, rows)))
        L = np.concatenate([[L[0] - nominal, nominal], L[1:]])
    elif L[0] + dl < MERGE_LIMIT * nominal and L.size > 1:
        state = DynamicState(*(np.delete(x, 1, axis=0) for x in fields))
        L = np.concatenate([[L[0] + L[1]], L[2:]])
    L[0] += dl
    model.set_lengths(L)
    return state
