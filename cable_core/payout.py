"""Payout and reel-in at the top end (the paper's Section 5).

The winch is at node 0; nodes 1..N are material points. Paying out a length dl makes the first
element dl longer (new, unstretched cable enters at s = 0); reeling in makes it shorter. When the first
element grows past GROW_LIMIT element lengths a node is inserted one nominal element length from
node 1 (its position, velocity and accelerations interpolated on the element's spline), and when it shrinks below MERGE_LIMIT the first two elements are merged (node 1 is
removed). The two limits leave a hysteresis band, so a node is never inserted and removed back and
forth. The lumped nodal masses follow the element lengths, so the cable mass is always
mass_per_length * length, i.e. the initial mass plus the integral of mass_per_length * payout rate.
"""
from __future__ import annotations

import numpy as np

from .integrators import DynamicState
from .spline import shape_functions

GROW_LIMIT = 1.5    # insert a node when L_1 > GROW_LIMIT * nominal element length
MERGE_LIMIT = 0.25  # merge the first two elements when L_1 < MERGE_LIMIT * nominal element length


def _first_element_value(model, nodal: np.ndarray, boundary: np.ndarray, xi: float) -> np.ndarray:
    """Value at local xi of element 1 of the spline through the nodal vectors ``nodal`` (N+1, 3);
    ``boundary`` is the eq.-31 end vector (the clamped tangents for positions, zero for rates)."""
    M = model.spline.curvatures(nodal, boundary)
    phi = shape_functions(np.array([xi]), model.L[:1])[0][0, 0]          # (4,)
    return phi[0] * nodal[0] + phi[1] * nodal[1] + phi[2] * M[0] + phi[3] * M[1]


def change_length(model, state: DynamicState, dl: float, rate: float, nominal: float) -> DynamicState:
    """Lengthen (dl > 0) or shorten the first element by dl (m), paid out at ``rate`` (m/s),
    re-meshing first when the new length would cross a limit. Updates ``model``'s element lengths in
    place and returns the (possibly re-meshed) state.

    Re-meshing uses the current geometry (before dl is added): the new node lies one nominal length
    above node 1 on the element's spline. Nodes 1..N are material points, node 0 is the winch, where
    the material leaves with the top velocity plus the payout rate along the tangent: the inserted
    node's velocity is interpolated from that material velocity, not from the winch's.
    """
    L = model.L.copy()
    fields = (state.q, state.v, state.acc, state.a)
    if L[0] + dl > GROW_LIMIT * nominal:
        xi = 1.0 - nominal / L[0]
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
