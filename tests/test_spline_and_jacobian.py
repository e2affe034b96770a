"""The spline element's kinematics (eqs. 16, 31) against scipy's CubicSpline, and the analytic Newton
matrix against finite differences of the force function."""
import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from cable_core.model import CableModel
from cable_core.spline import CurvatureSystem, gather_element_dofs, shape_functions
from support import scenario


def _spline_points(r, L, clamped, t0, tN, xi):
    sys_ = CurvatureSystem(L, clamped, clamped)
    M = sys_.curvatures(r, sys_.boundary_rhs(t0, tN))
    X = gather_element_dofs(r, M)
    phi = shape_functions(xi, L)
    return [np.einsum("egj,ejc->egc", f, X) for f in (phi[0], phi[1], phi[3])] + [M]


@pytest.mark.parametrize("clamped", [False, True])
def test_spline_matches_scipy_cubic_spline(clamped):
    """Eq. 31 with not-a-knot (free / pinned) or clamped ends is the classical interpolating cubic
    spline: compare positions and slopes at interior points with scipy's independent implementation
    (to round-off), on a non-uniform mesh."""
    rng = np.random.default_rng(0)
    L = rng.uniform(0.5, 2.0, 7)
    s = np.concatenate([[0.0], np.cumsum(L)])
    r = np.stack([np.sin(s), np.cos(0.7 * s), 0.1 * s**2], axis=1)
    t0, tN = np.array([0.3, -0.2, 0.9]), np.array([-0.5, 0.1, 0.4])
    bc = ((1, t0), (1, tN)) if clamped else "not-a-knot"
    ref = CubicSpline(s, r, bc_type=bc)
    xi = np.array([0.1, 0.37, 0.8])
    pos, slope, _, _ = _spline_points(r, L, clamped, t0, tN, xi)
    s_eval = s[:-1, None] + xi[None, :] * L[:, None]
    np.testing.assert_allclose(pos, ref(s_eval), atol=1e-12)
    np.testing.assert_allclose(slope, ref(s_eval, 1), atol=1e-11)


def test_curvature_continuity_and_end_conditions():
    """The slope is continuous at every interior node; clamped ends have the prescribed tangent
    (eq. 31's first and last rows, including the corrected last row); free ends are not-a-knot (the
    third derivative is continuous at the second and the last-but-one node, the end curvature is
    left free); a single element has zero-curvature free ends."""
    rng = np.random.default_rng(1)
    L = rng.uniform(0.5, 2.0, 5)
    r = rng.normal(size=(6, 3))
    t0, tN = np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])
    for clamped in (False, True):
        _, slope, third, M = _spline_points(r, L, clamped, t0, tN, np.array([0.0, 1.0]))
        np.testing.assert_allclose(slope[1:, 0], slope[:-1, 1], atol=1e-12)
        if clamped:
            np.testing.assert_allclose(slope[0, 0], t0, atol=1e-12)
            np.testing.assert_allclose(slope[-1, 1], tN, atol=1e-12)
        else:
            np.testing.assert_allclose(third[0, 0], third[1, 0], atol=1e-11)
            np.testing.assert_allclose(third[-1, 0], third[-2, 0], atol=1e-11)
            assert np.abs(M[[0, -1]]).min() > 1e-3
    single = CurvatureSystem(np.array([2.0]), False, False)
    np.testing.assert_allclose(single.curvatures(r[:2], single.boundary_rhs(t0, tN)), 0.0, atol=1e-14)


def _jacobian_case(GJ=0.0, ca=0.0, seabed=None):
    extra = {"seabed": seabed} if seabed else {}
    return scenario(
        cable={"length": 30.0, "diameter": 0.02, "mass_per_length": 1.0, "EA": 1e5, "EI": 20.0, "GJ": GJ,
               "elements": 6, "cd_normal": 1.5, "cd_tangential": 0.03, "ca_normal": ca},
        top={"type": "prescribed", "position": [0, 0, 0], "bending": "clamped", "tangent": [0.3, 0, -1],
             "twist": "fixed"},
        bottom={"type": "body", "twist": "fixed", "rotation": 0.5},
        body={"mass": 50.0, "wet_weight": 300.0, "cda": 0.2},
        environment={"current": [0.7, 0.2, 0.0]}, **extra)


# a sloping seabed that the lower half of the random state lies in (up to ~10 m: stiffness lowered so
# that the penetration forces stay of the size of the others), anisotropic friction
SEABED = {"depth": 20.0, "slope_x": 0.1, "stiffness": 100.0, "friction_axial": 0.5, "friction_lateral": 0.8}


@pytest.mark.parametrize("GJ, ca, seabed, tol", [(0.0, 0.0, None, 1e-6), (0.0, 1.0, None, 2e-3),
                                                 (5.0, 1.0, None, 5e-3), (0.0, 0.0, SEABED, 1e-5)])
def test_newton_matrix_matches_finite_differences(GJ, ca, seabed, tol):
    """(D - dF) dq = rhs solved by the banded augmented system equals the dense finite-difference
    Jacobian of the force function. Exact up to FD noise (1e-6) without torque and added mass, and
    with seabed contact and friction (measured 3e-6: the normal spring, Hunt-Crossley damping, the
    friction in r, v and through the turning tangent are all exact); the lagged pieces (torque dQ/dq,
    the added mass turning with the tangent) are bounded by the looser tolerances, which stay far below
    what would slow Newton down."""
    m = CableModel(_jacobian_case(GJ, ca, seabed))
    rng = np.random.default_rng(2)
    n = m.n_nodes
    s = np.concatenate([[0.0], np.cumsum(m.L)])
    q = np.stack([0.3 * s + rng.normal(0, 0.3, n), rng.normal(0, 0.3, n), -s], 1)
    v = rng.normal(0, 0.5, (n, 3))
    a0 = rng.normal(0, 0.2, (n, 3))
    ev = m.evaluate(q, v, a0, 0.0, want_jacobian=True)

    def f(dq=0.0, dv=0.0, da=0.0):
        return m.evaluate(q + dq, v + dv, a0 + da, 0.0).f.ravel()

    eps = 1e-6
    JX, JV, JA = (np.zeros((3 * n, 3 * n)) for _ in range(3))
    for i in range(3 * n):
        e = np.zeros(3 * n)
        e[i] = eps
        e = e.reshape(n, 3)
        JX[:, i] = (f(dq=e) - f(dq=-e)) / (2 * eps)
        JV[:, i] = (f(dv=e) - f(dv=-e)) / (2 * eps)
        JA[:, i] = (f(da=e) - f(da=-e)) / (2 * eps)
    cv, ca_ = 0.7, 0.4
    D = np.tile(3.0 * np.eye(3), (n, 1, 1))
    rhs = rng.normal(size=(n, 3))
    dq = m.newton_solve(ev.H_X + cv * ev.H_V + ca_ * ev.H_A,
                        D - ev.nodal_dq - cv * ev.nodal_dv - ca_ * ev.nodal_da, rhs, [0])
    A = 3.0 * np.eye(3 * n) - JX - cv * JV - ca_ * JA
    residual = (A @ dq.ravel()).reshape(n, 3) - rhs
    residual[0] = dq[0]
    assert np.abs(residual).max() <= tol * np.abs(rhs).max()
