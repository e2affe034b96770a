"""Cubic-spline centreline: shape functions (eq. 16) and the curvature continuity system (eq. 31).

Per element i (nodes a = i-1, b = i, unstretched length L, local coordinate xi = s/L in [0, 1]) the
centreline is the Numerical-Recipes cubic spline in nodal positions r and nodal curvature vectors
M = r'' (Press et al. 1992, eq. 3.3.3):

    r(s) = A r_a + B r_b + C M_a + D M_b,   A = 1 - xi, B = xi,
    C = (A^3 - A) L^2 / 6,   D = (B^3 - B) L^2 / 6.

The nodal curvatures follow from the positions through the continuity of r' at the interior nodes
(eq. 31), S M = C_op r + b, a tridiagonal system solved per component in O(N). End conditions:
  * clamped end: prescribed unit tangent r'_end (the first / last row of eq. 31, with the paper's
    last-row typo corrected: L_N/6 multiplies M_{N-1} and L_N/3 multiplies M_N);
  * pinned / free end: not-a-knot (r''' continuous at the node next to the end), which leaves the
    end curvature free; the zero end moment then holds weakly, through the bending energy in the
    weak form (element.py). A strong M = 0 would force a straight end element on a cable with
    little EI and cost an order of accuracy. With fewer than three elements: M = 0.
The not-a-knot row is combined with its neighbour so that S stays tridiagonal.
"""
from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.linalg import lapack


# Node count up to which C_op is applied as a dense matrix rather than a sparse one.
DENSE_LIMIT = 64


def shape_functions(xi: np.ndarray, L: np.ndarray):
    """Shape functions of eq. 16 and their s-derivatives at local points xi for elements of length L.

    xi: (ng,) points in [0, 1]; L: (ne,) element lengths (m).
    Returns phi, dphi, d2phi, d3phi, each (ne, ng, 4), ordered (r_a, r_b, M_a, M_b).
    """
    L = np.asarray(L, dtype=float)[:, None]
    B = np.broadcast_to(np.asarray(xi, dtype=float)[None, :], (L.shape[0], len(xi)))
    A = 1.0 - B
    one = np.ones_like(A)
    zero = np.zeros_like(A)
    phi = np.stack([A, B, (A**3 - A) * L**2 / 6.0, (B**3 - B) * L**2 / 6.0], axis=-1)
    dphi = np.stack([-one / L, one / L, -(3.0 * A**2 - 1.0) * L / 6.0, (3.0 * B**2 - 1.0) * L / 6.0], axis=-1)
    d2phi = np.stack([zero, zero, A, B], axis=-1)
    d3phi = np.stack([zero, zero, -one / L, one / L], axis=-1)
    return phi, dphi, d2phi, d3phi


class Banded:
    """A square banded operator: ``diagonals[d][k]`` is the entry (k, k + d). Its pattern is the set of
    entries ever assigned (structural, whatever their values), so meshes of one size share it."""

    def __init__(self, n: int, offsets):
        self.n = n
        self.diagonals = {d: np.zeros(n) for d in offsets}
        self.assigned = {d: np.zeros(n, dtype=bool) for d in offsets}

    def __setitem__(self, kd, value):
        k, d = kd
        self.diagonals[d][k] = value
        self.assigned[d][k] = True

    def entries(self, transpose: bool = False):
        """(rows, cols, values) of the pattern (of the transpose if asked)."""
        rows, cols, vals = [], [], []
        for d, diag in self.diagonals.items():
            k = np.flatnonzero(self.assigned[d])
            rows.append(k)
            cols.append(k + d)
            vals.append(diag[k])
        rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        return (cols, rows, vals) if transpose else (rows, cols, vals)

    def to_csr(self, transpose: bool = False) -> sparse.csr_array:
        """The operator (or its transpose) as a sparse matrix, for fast products."""
        rows, cols, vals = self.entries(transpose)
        return sparse.csr_array((vals, (rows, cols)), shape=(self.n, self.n))

    def to_dense(self, transpose: bool = False) -> np.ndarray:
        """The operator (or its transpose) as a dense array."""
        rows, cols, vals = self.entries(transpose)
        dense = np.zeros((self.n, self.n))
        dense[rows, cols] = vals
        return dense


class CurvatureSystem:
    """The system S M = C_op r + b of eq. 31 for given element lengths and end types.

    L: (N,) element lengths (m); top_clamped / bottom_clamped select the end rows. S is tridiagonal
    (not symmetric with not-a-knot ends); C_op reaches two nodes from an end with not-a-knot ends.
    """

    def __init__(self, L: np.ndarray, top_clamped: bool, bottom_clamped: bool):
        L = np.asarray(L, dtype=float)
        n = L.size + 1
        self.L = L
        self.top_clamped = top_clamped
        self.bottom_clamped = bottom_clamped
        S = Banded(n, (-1, 0, 1))
        C = Banded(n, (-2, -1, 0, 1, 2))
        for k in range(1, n - 1):      # interior rows (eq. 31)
            S[k, -1], S[k, 0], S[k, 1] = L[k - 1] / 6.0, (L[k - 1] + L[k]) / 3.0, L[k] / 6.0
            C[k, -1], C[k, 0], C[k, 1] = 1.0 / L[k - 1], -(1.0 / L[k - 1] + 1.0 / L[k]), 1.0 / L[k]
        not_a_knot = n >= 4            # needs three elements; fewer: zero-moment (natural) ends
        if top_clamped:                # L1/3 M0 + L1/6 M1 = (r1 - r0)/L1 - r'_0
            S[0, 0], S[0, 1] = L[0] / 3.0, L[0] / 6.0
            C[0, 0], C[0, 1] = -1.0 / L[0], 1.0 / L[0]
        elif not_a_knot:               # third derivative continuous at node 1; row 1 eliminates M2
            l1, l2 = L[0], L[1]
            S[0, 0], S[0, 1] = (l1**2 - l2**2) / l2, (l1 + l2) * (l2 + 2.0 * l1) / l2
            c = 6.0 * l1 / l2
            C[0, 0], C[0, 1], C[0, 2] = c / l1, -c * (1.0 / l1 + 1.0 / l2), c / l2
        else:                          # M0 = 0
            S[0, 0] = 1.0
        if bottom_clamped:             # L_N/6 M_{N-1} + L_N/3 M_N = r'_N - (r_N - r_{N-1})/L_N (corrected)
            S[n - 1, -1], S[n - 1, 0] = L[-1] / 6.0, L[-1] / 3.0
            C[n - 1, -1], C[n - 1, 0] = 1.0 / L[-1], -1.0 / L[-1]
        elif not_a_knot:               # mirror image of the top row
            l1, l2 = L[-1], L[-2]
            S[n - 1, 0], S[n - 1, -1] = (l1**2 - l2**2) / l2, (l1 + l2) * (l2 + 2.0 * l1) / l2
            c = 6.0 * l1 / l2
            C[n - 1, 0], C[n - 1, -1], C[n - 1, -2] = c / l1, -c * (1.0 / l1 + 1.0 / l2), c / l2
        else:
            S[n - 1, 0] = 1.0
        self.S, self.C = S, C
        if n <= DENSE_LIMIT:           # small meshes: a dense product has far less call overhead
            self._C, self._CT = C.to_dense(), C.to_dense(transpose=True)
        else:
            self._C, self._CT = C.to_csr(), C.to_csr(transpose=True)
        lo, di, up = S.diagonals[-1], S.diagonals[0], S.diagonals[1]
        # LU factors of S, once per mesh (LAPACK dgttrf, partial pivoting: the not-a-knot row of a
        # uniform mesh has a zero diagonal); every solve is then O(N) back-substitution.
        # (scipy's dgttrs wrapper rejects n = 2, a single element: that 2x2 system is solved densely.)
        self._dense = np.diag(di) + np.diag(lo[1:], -1) + np.diag(up[:-1], 1) if n == 2 else None
        self.lu_factors = None      # (dl, d, du, du2, ipiv) of dgttrf, for three or more nodes
        if self._dense is None:
            *self.lu_factors, info = lapack.dgttrf(lo[1:], di, up[:-1])
            if info != 0:
                raise np.linalg.LinAlgError("singular curvature system (eq. 31)")
        # C_bands[2 + o, k] = C_op[k, k + o], the band form the compiled kernel reads
        self.C_bands = np.array([C.diagonals[o] for o in range(-2, 3)])

    def solve_S(self, rhs: np.ndarray, transpose: bool = False) -> np.ndarray:
        """S^-1 rhs (or S^-T rhs) for rhs of shape (N+1, k)."""
        if self._dense is not None:
            return np.linalg.solve(self._dense.T if transpose else self._dense, rhs)
        return lapack.dgttrs(*self.lu_factors, rhs, trans="T" if transpose else "N")[0]

    def apply_C(self, x: np.ndarray) -> np.ndarray:
        """C_op x for nodal vectors x (N+1, 3)."""
        return self._C @ x

    def apply_CT(self, x: np.ndarray) -> np.ndarray:
        """C_op^T x for nodal vectors x (N+1, 3)."""
        return self._CT @ x

    def boundary_rhs(self, top_tangent, bottom_tangent) -> np.ndarray:
        """The b vector of eq. 31: -r'_0 in the first row, +r'_N in the last (clamped ends only)."""
        b = np.zeros((self.L.size + 1, 3))
        if self.top_clamped:
            b[0] = -np.asarray(top_tangent, dtype=float)
        if self.bottom_clamped:
            b[-1] = np.asarray(bottom_tangent, dtype=float)
        return b

    def curvatures(self, r: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Nodal curvature vectors M = S^-1 (C_op r + b) (1/m), eq. 31."""
        return self.solve_S(self.apply_C(r) + b)

    def curvatures_and_rates(self, r: np.ndarray, v: np.ndarray, a: np.ndarray, b: np.ndarray):
        """Nodal curvatures M (1/m) and their first and second time derivatives (1/(m s), 1/(m s^2))
        for nodal positions r, velocities v and accelerations a (N+1, 3): one solve for all three."""
        rhs = self.apply_C(np.concatenate([r, v, a], axis=1))
        rhs[:, 0:3] += b
        M = self.solve_S(rhs)
        return M[:, 0:3], M[:, 3:6], M[:, 6:9]

    def rates(self, v: np.ndarray) -> np.ndarray:
        """Time derivative of the nodal curvatures for nodal velocities v (element lengths and end
        tangents held fixed): S^-1 C_op v."""
        return self.solve_S(self.apply_C(v))

    def generalized_nodal(self, G_r: np.ndarray, G_M: np.ndarray) -> np.ndarray:
        """Map generalized forces on (r, M) to forces on the nodal positions: G_r + C^T S^-1 G_M.

        This is the chain rule through eq. 31 (virtual work with dM = S^-1 C dr).
        """
        return G_r + self.apply_CT(self.solve_S(G_M, transpose=True))


def evaluate_element(X: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Interpolate element DOFs X (ne, 4, 3) with shape-function values phi (ne, ng, 4) -> (ne, ng, 3)."""
    return np.matmul(phi, X)


def gather_element_dofs(r: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Element DOF array (ne, 4, 3) = (r_a, r_b, M_a, M_b) from nodal r, M (N+1, 3)."""
    X = np.empty((r.shape[0] - 1, 4, 3))
    X[:, 0], X[:, 1], X[:, 2], X[:, 3] = r[:-1], r[1:], M[:-1], M[1:]
    return X


def scatter_element_forces(G: np.ndarray):
    """Assemble element generalized forces G (ne, 4, 3) into nodal (G_r, G_M), each (N+1, 3)."""
    ne = G.shape[0]
    G_r = np.zeros((ne + 1, 3))
    G_M = np.zeros((ne + 1, 3))
    G_r[:-1] += G[:, 0]
    G_r[1:] += G[:, 1]
    G_M[:-1] += G[:, 2]
    G_M[1:] += G[:, 3]
    return G_r, G_M
