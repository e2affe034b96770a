"""Static equilibrium against analytic and independently integrated solutions, and its convergence."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

import cable_core
from cable_core import static
from cable_core.hydro import CurrentField
from cable_core.model import CableModel
from support import scenario, wet_weight_per_length

# --------------------------------------------------------------------------- elastic catenary
SPAN, DROP, LENGTH = 80.0, -30.0, 100.0


def catenary_case(elements, EA=1e6):
    return scenario(cable={"length": LENGTH, "diameter": 0.05, "mass_per_length": 10.0, "EA": EA,
                           "EI": 0.0, "elements": elements},
                    top={"type": "fixed", "position": [0, 0, 0]},
                    bottom={"type": "fixed", "position": [SPAN, 0, DROP]})


def irvine_catenary(w, EA):
    """Elastic catenary (Irvine 1981) from the top end A to B: returns (H, V_A, x(s), z(s)), with V_A
    the vertical component of the cable force at A along increasing s (z up)."""
    def xz(H, VA, s):
        x = H * s / EA + H / w * (np.arcsinh((VA + w * s) / H) - np.arcsinh(VA / H))
        z = (VA * s + w * s * s / 2) / EA + H / w * (np.sqrt(1 + ((VA + w * s) / H) ** 2)
                                                    - np.sqrt(1 + (VA / H) ** 2))
        return x, z
    H, VA = fsolve(lambda p: np.array(xz(p[0], p[1], LENGTH)) - [SPAN, DROP], [100.0, -100.0], xtol=1e-13)
    return H, VA, (lambda s: xz(H, VA, s))


@pytest.fixture(scope="module")
def catenary_reference():
    sc = catenary_case(8)
    w = wet_weight_per_length(sc)
    H, VA, curve = irvine_catenary(w, sc.cable.EA)
    return {"w": w, "TA": np.hypot(H, VA), "TB": np.hypot(H, VA + w * LENGTH), "curve": curve}


def _node_errors(n, ref):
    st = cable_core.solve_static(catenary_case(n))
    x, z = ref["curve"](np.linspace(0.0, LENGTH, n + 1))
    return st, np.hypot(st.positions[:, 0] - x, st.positions[:, 2] - z)


def test_elastic_catenary_end_tensions_and_shape(catenary_reference):
    """8 elements (12.5 m): end tensions within 0.02 % of the analytic elastic catenary (measured
    7e-5, 8e-5). Node positions at their unstretched arc lengths: within 0.05 % of the length at
    8 elements and 0.01 % at 16 (measured 2.6 cm and 3.4 mm)."""
    ref = catenary_reference
    st, err8 = _node_errors(8, ref)
    assert st.outputs["tension_top"] == pytest.approx(ref["TA"], rel=2e-4)
    assert st.outputs["tension_bottom"] == pytest.approx(ref["TB"], rel=2e-4)
    assert err8.max() < 5e-4 * LENGTH
    _, err16 = _node_errors(16, ref)
    assert err16.max() < 1e-4 * LENGTH
    # sag: the lowest point of the discrete centreline vs the analytic catenary's, within 0.1 % L
    z_min = ref["curve"](np.linspace(0.0, LENGTH, 20001))[1].min()
    model = CableModel(catenary_case(8))
    assert model.centreline(st.positions)[:, 2].min() == pytest.approx(z_min, abs=1e-3 * LENGTH)


def test_catenary_converges_fast_at_coarse_meshes(catenary_reference):
    """Errors vs element count: the top tension at 4, 8, 16 elements falls at least third order
    (measured 6.1, 5.7; by 32 elements it is at 4e-7, the level of the discretised end reaction),
    the node positions at 8, 16, 32 elements close to third order (measured 2.9, 3.2), and the
    tension is within 0.5 % already with 4 elements (measured 0.47 %)."""
    ref = catenary_reference
    t_err = [abs(_node_errors(n, ref)[0].outputs["tension_top"] / ref["TA"] - 1) for n in (4, 8, 16)]
    x_err = [_node_errors(n, ref)[1].max() for n in (8, 16, 32)]
    t_order = np.log2(np.array(t_err[:-1]) / np.array(t_err[1:]))
    x_order = np.log2(np.array(x_err[:-1]) / np.array(x_err[1:]))
    assert t_order.min() > 3.0, t_order
    assert x_order.min() > 2.5, x_order
    coarse = cable_core.solve_static(catenary_case(4)).outputs["tension_top"]
    assert coarse == pytest.approx(ref["TA"], rel=5e-3)


# --------------------------------------------------------------------------- cantilever
@pytest.mark.parametrize("elements", [1, 3])
def test_cantilever_tip_deflection(elements):
    """Clamped horizontal cable, no gravity, small tip load P: tip deflection P L^3 / (3 EI). The exact
    deflection is a cubic, which the clamped/free spline reproduces with any element count; 1e-6
    covers the geometric nonlinearity (delta/L)^2 ~ 1e-8 (measured 2e-8). EA L^2 / EI = 4e7: the
    element-mean strain (eq. 27's T_i) does not lock, a pointwise or linear strain did (0.7 %)."""
    L, EI, P = 2.0, 100.0, 0.01
    sc = scenario(cable={"length": L, "diameter": 0.02, "density": 1025.0, "EA": 1e9, "EI": EI,
                         "elements": elements, "point_loads": [[0, 0.0, 0.0, -P]]},
                  top={"type": "fixed", "position": [0, 0, 0], "bending": "clamped", "tangent": [1, 0, 0]},
                  bottom={"type": "free"},
                  environment={"gravity": 0.0},
                  initial={"direction": [1, 0, 0]})
    st = cable_core.solve_static(sc)
    assert -st.positions[-1, 2] == pytest.approx(P * L**3 / (3 * EI), rel=1e-6)


# --------------------------------------------------------------------------- towed cable
RHO, D, CDN, CDT, EA_TOW = 1025.0, 0.020, 1.5, 0.03, 2e7
BODY_W, CDA, L_TOW = 1200.0, 0.21, 120.0


def towed_case(U, elements, EI=20.0, body=None, environment=None, with_current=False):
    return scenario(cable={"length": L_TOW, "diameter": D, "mass_per_length": 1.0, "EA": EA_TOW, "EI": EI,
                           "cd_normal": CDN, "cd_tangential": CDT, "elements": elements},
                    top={"type": "prescribed", "position": [0, 0, 0]},
                    bottom={"type": "body"},
                    body=body or {"mass": 200.0, "wet_weight": BODY_W, "cda": CDA},
                    environment={"water_density": RHO, **(environment or {})},
                    initial={"ship_velocity": [U, 0, 0], "with_current": with_current})


def steady_tow_ode(U, w, current=lambda z: 0.0, body_drag=lambda v: 0.5 * RHO * CDA * abs(v) * v):
    """Independent reference: the 2-D steady cable equations dF/ds = -q, dr/ds = t (1 + T/EA)
    integrated along the unstretched arc length from the body (s = L) to the ship (s = 0), with the
    same Morison drag on the relative flow (current(z) - U, 0) and no bending; the body's drag is
    body_drag(relative flow speed). The body depth is found by shooting (the current depends on
    depth). Returns (depth, layback, T_top)."""
    def integrate(depth):
        def rhs(s, y):
            F = y[2:]
            T = np.hypot(*F)
            t = F / T
            vrel = np.array([current(y[1] - depth) - U, 0.0])
            vt = (vrel @ t) * t
            vn = vrel - vt
            h = 0.5 * RHO * D * (CDN * np.hypot(*vn) * vn + CDT * np.hypot(*vt) * vt)
            return np.concatenate([t * (1 + T / EA_TOW), -(h + np.array([0.0, -w]))])
        # the body's weight and drag, carried by the cable
        F_L = np.array([body_drag(current(-depth) - U), -BODY_W])
        return solve_ivp(rhs, (L_TOW, 0.0), np.concatenate([[0.0, 0.0], F_L]), rtol=1e-11, atol=1e-10).y[:, -1]
    depth = 60.0
    for _ in range(60):                          # fixed point: the body sits `depth` below the ship
        new = integrate(depth)[1]
        if abs(new - depth) < 1e-10:
            break
        depth = new
    x0, z0, Fx0, Fz0 = integrate(depth)
    return z0, abs(x0), np.hypot(Fx0, Fz0)


@pytest.mark.parametrize("U", [1.543, 3.086])
def test_steady_tow_matches_integrated_cable_equations(U):
    """Static solve with a steady tow vs the independent ODE integration, 12 elements (10 m): depth,
    layback and top tension within 0.05 % (measured at most 0.011 %). EI = 0.02 (bending length
    sqrt(EI/T) ~ 4 mm, so the ODE without bending is the same physics)."""
    sc = towed_case(U, 12, EI=0.02)
    depth, layback, tension = steady_tow_ode(U, wet_weight_per_length(sc))
    o = cable_core.solve_static(sc).outputs
    assert o["body_depth"] == pytest.approx(depth, rel=5e-4)
    assert o["layback"] == pytest.approx(layback, rel=5e-4)
    assert o["tension_top"] == pytest.approx(tension, rel=5e-4)


def test_sheared_current_and_constant_body_drag():
    """A depth-dependent current (1 m/s at the surface, 0 below 80 m, table-interpolated) against a
    slow tow, and a body with a constant 300 N drag force instead of a quadratic one: the static
    solution against the same independent ODE with u(z) and the constant body drag, 0.2 %."""
    profile = [[-200.0, 0, 0, 0], [-80.0, 0, 0, 0], [0.0, -1.0, 0, 0]]
    sc = towed_case(0.5, 12, EI=0.02, environment={"current_profile": profile}, with_current=True,
                    body={"mass": 200.0, "wet_weight": BODY_W, "drag_model": "constant", "drag_force": 300.0})
    u = lambda z: float(np.interp(z, [-80.0, 0.0], [0.0, -1.0]))
    depth, layback, tension = steady_tow_ode(0.5, wet_weight_per_length(sc), current=u,
                                             body_drag=lambda v: 300.0 * np.sign(v))
    o = cable_core.solve_static(sc).outputs
    assert o["body_depth"] == pytest.approx(depth, rel=2e-3)
    assert o["layback"] == pytest.approx(layback, rel=2e-3)
    assert o["tension_top"] == pytest.approx(tension, rel=2e-3)


def test_towed_convergence_with_element_count():
    """Top-tension error vs the ODE reference at 1.543 m/s falls at least 3x per halving of the
    elements (6, 12, 24, 48; measured 1.9e-4, 9.2e-6, 1.6e-7, 5e-10) and the body depth is within
    0.03 % with 6 elements (20 m long; measured 0.009 %)."""
    U = 1.543
    sc0 = towed_case(U, 6, EI=0.02)
    depth, _, tension = steady_tow_ode(U, wet_weight_per_length(sc0))
    outs = [cable_core.solve_static(towed_case(U, n, EI=0.02)).outputs for n in (6, 12, 24, 48)]
    err = [abs(o["tension_top"] / tension - 1) for o in outs]
    assert all(b < a / 3 for a, b in zip(err, err[1:])), err
    assert outs[0]["body_depth"] == pytest.approx(depth, rel=3e-4)


# --------------------------------------------------------------------------- torsion
def _twisted(bottom):
    return scenario(cable={"length": 50.0, "diameter": 0.02, "mass_per_length": 1.0, "EA": 1e6, "GJ": 40.0,
                           "EI": 50.0, "elements": 8},
                    top={"type": "fixed", "position": [0, 0, 0], "twist": "fixed"},
                    bottom={"type": "fixed", "position": bottom, "twist": "fixed", "rotation": 0.8})


def test_uniform_twist_torque_straight():
    """Both ends fixed in rotation, the bottom rotated by Phi: the torque is GJ Phi / L (eq. 30)."""
    st = cable_core.solve_static(_twisted([0, 0, -50.5]))
    assert st.outputs["twist_torque"] == pytest.approx(40.0 * 0.8 / 50.0, rel=1e-12)


def test_twisted_catenary_keeps_uniform_twist_and_leaves_its_plane():
    """A sagging cable with the same end rotations: still Q = GJ Phi / L (twist measured against a
    parallel-transported frame, writhe neglected, see docs/model.md), and the torque's force
    Q r' x r'' (eq. 14) pushes the catenary out of its plane, to the side given by the sign of Q."""
    st = cable_core.solve_static(_twisted([30.0, 0.0, -20.0]))
    assert st.outputs["twist_torque"] == pytest.approx(40.0 * 0.8 / 50.0, rel=1e-12)
    y = st.positions[:, 1]
    assert np.abs(y).max() > 1e-3
    flipped = cable_core.solve_static(cable_core.load_scenario(_twisted([30.0, 0.0, -20.0]).to_dict(),
                                                               overrides=["bottom.rotation=-0.8"]))
    np.testing.assert_allclose(flipped.positions[:, 1], -y, atol=1e-9)


def test_free_swivel_carries_no_torque():
    sc = scenario(cable={"length": 50.0, "diameter": 0.02, "mass_per_length": 1.0, "EA": 1e6, "GJ": 40.0},
                  top={"type": "fixed", "position": [0, 0, 0], "twist": "fixed", "rotation": 1.0},
                  bottom={"type": "fixed", "position": [30, 0, -20]})
    assert cable_core.solve_static(sc).outputs["twist_torque"] == 0.0


def test_static_solver_recovers_from_a_slack_start():
    """A line much longer than its chord (straight-line start impossible, catenary start used) and a
    vertical chain starting unstretched with EI = 0 (singular Newton matrix at the start: the
    dynamic-relaxation fallback must take over) both reach equilibrium."""
    slack = scenario(cable={"length": 60.0, "diameter": 0.02, "mass_per_length": 1.0, "EA": 1e6},
                     top={"type": "fixed", "position": [0, 0, 0]},
                     bottom={"type": "fixed", "position": [20, 0, -5]})
    st = cable_core.solve_static(slack)
    assert st.residual < 1e-3 and st.positions[:, 2].min() < -15
    chain = scenario(cable={"length": 10.0, "diameter": 0.02, "mass_per_length": 2.0, "EA": 1e7, "EI": 0.0},
                     top={"type": "fixed", "position": [0, 0, 0]}, bottom={"type": "free"})
    st = cable_core.solve_static(chain)
    w = wet_weight_per_length(chain)
    assert st.outputs["tension_top"] == pytest.approx(w * 10.0, rel=1e-6)


# --------------------------------------------------------------------------- start on a sloping seabed
def _sloped_mooring(slope, elements=20):
    """250 m of 40 mm wire (tests/test_seabed.py's) from a fairlead at the surface to an anchor on a seabed
    at 50 m depth under the fairlead sloping by `slope` along x (negative: deeper towards the anchor, the
    line laid down the slope), 220 m away; about 100 m lie on the bottom."""
    span, depth = 220.0, 50.0
    return scenario(cable={"length": 250.0, "diameter": 0.04, "mass_per_length": 6.0, "EA": 7.5e7, "EI": 30.0,
                           "elements": elements},
                    top={"type": "fixed", "position": [0.0, 0.0, 0.0]},
                    bottom={"type": "fixed", "position": [span, 0.0, -depth + slope * span]},
                    seabed={"depth": depth, "slope_x": slope})


@pytest.mark.parametrize("slope", [-0.2, -0.1, 0.1, 0.2])
def test_a_start_on_a_sloping_seabed_keeps_its_length(slope):
    """The start of a grounded mooring on a 10-20 % slope: the grounded part is drawn on the seabed (the
    catenary meets it tangentially), each grounded element keeps its length (the line's pre-stretch,
    1e-12), and the start is taut but for the element at the touchdown (measured 1 of 20 slack on every
    slope: the spline's arc there is shorter than the catenary's). The old start, the line drawn on a
    horizontal bottom at the anchor's height and lifted onto the slope along its normal, was slack in
    12-16 of 20 elements (shortened by up to 10 %), and statics took 26-40 iterations (Newton, then dynamic
    relaxation) against 13-20 from the new start. Both reach the same equilibrium: the static Newton stops
    within STATIC_TOL_FACTOR * newton_tol * L of it, so two solutions lie within twice that (measured 1e-13 m)."""
    sc = _sloped_mooring(slope)
    model = CableModel(sc).with_current(CurrentField((0.0, 0.0, 0.0)))
    s = np.concatenate([[0.0], np.cumsum(model.L)])
    stretch = 1.0 + float(np.linalg.norm(model.props.weight)) * s[-1] / model.props.EA   # static.py's pre-stretch
    new = static.initial_guess(model, sc)
    heights = model.seabed.height(new)
    on_bed = np.abs(heights) < 1e-9 * s[-1]
    assert heights.min() > -1e-9 * s[-1] and on_bed.sum() >= 8
    grounded = on_bed[:-1] & on_bed[1:]
    chords = np.linalg.norm(np.diff(new, axis=0), axis=1)
    np.testing.assert_allclose(chords[grounded], stretch * model.L[grounded], rtol=1e-12)
    # the old start, for comparison
    top, bottom = np.array(sc.top.position), np.array(sc.bottom.position)
    old = static._grounded_catenary_points(top, bottom, s[-1] * stretch, s * stretch)     # (a horizontal bottom)
    if old is None:                 # (the line too long to stay above the anchor's height: the plain catenary)
        old = static._catenary_points(top, bottom, s[-1] * stretch, s * stretch)
    old = old - np.minimum(model.seabed.height(old), 0.0)[:, None] * model.seabed.normal
    zero = np.zeros_like(new)
    slack = [int((model.evaluate(q, zero, zero, 0.0).tension <= 0.0).sum()) for q in (new, old)]
    assert slack[0] <= 2 and slack[1] >= 10, slack
    (q_new, it_new, _), (q_old, it_old, _) = (static.equilibrium(model, q, zero, 0.0, sc.solver.newton_tol)
                                              for q in (new, old))
    assert it_new < it_old, (it_new, it_old)
    bound = 2.0 * static.STATIC_TOL_FACTOR * sc.solver.newton_tol * s[-1]
    assert np.abs(q_new - q_old).max() <= bound


@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (1.0, 0.0, -0.3)], ids=["along the seabed", "into it"])
def test_a_straight_start_lifted_onto_a_slope_keeps_its_element_lengths(direction):
    """A 30 m line from a tow point on a seabed rising 15 % along x, its straight start laid along x or
    into the seabed: the nodes below it are put onto it along its normal, and every element between two
    nodes on the seabed keeps its length (1e-12; the projection alone shortened each by 1 - cos of its
    angle with the plane: 1.1 % along x, up to 9.5 % into it); the element that enters the seabed is left
    as projected. Towed at 0.5 m/s (friction makes the statics unique), both starts reach the same
    equilibrium (twice the static tolerance; measured 2e-14 m), the new one in 64 iterations against 82
    along x, 143 against 153 into the seabed (there 1 of 10 elements slack at the start against 7; along
    x nothing stretches the line, which starts at zero strain, slack by the tension-only law's count)."""
    sc = scenario(cable={"length": 30.0, "diameter": 0.03, "mass_per_length": 3.0, "EA": 5e7, "EI": 10.0,
                         "elements": 10},
                  top={"type": "prescribed", "position": [0.0, 0.0, -40.0 if direction[2] == 0.0 else -35.0]},
                  bottom={"type": "free"},
                  initial={"method": "static", "direction": list(direction), "ship_velocity": [0.5, 0.0, 0.0]},
                  seabed={"depth": 40.0, "slope_x": 0.15, "friction_axial": 0.5, "friction_lateral": 0.9})
    model = CableModel(sc).with_current(CurrentField((0.0, 0.0, 0.0)))
    straight = static._unconstrained_guess(model, sc)
    new = static.initial_guess(model, sc)
    old = straight - np.minimum(model.seabed.height(straight), 0.0)[:, None] * model.seabed.normal
    heights = model.seabed.height(new)
    assert heights.min() > -1e-12 * model.length
    on_bed = model.seabed.height(straight) <= 0.0
    both = on_bed[:-1] & on_bed[1:]
    assert both.sum() >= 6
    for q, kept in ((new, True), (old, False)):
        chords, lengths = (np.linalg.norm(np.diff(p, axis=0), axis=1)[both] for p in (q, straight))
        assert (np.abs(chords / lengths - 1.0).max() <= 1e-12) == kept
    v = np.tile([0.5, 0.0, 0.0], (model.n_nodes, 1))
    q_new, q_old = (static.equilibrium(model, q, v, 0.0, sc.solver.newton_tol)[0] for q in (new, old))
    assert np.abs(q_new - q_old).max() <= 2.0 * static.STATIC_TOL_FACTOR * sc.solver.newton_tol * model.length
