"""Seabed contact (issue 15) against independent references: the elastic catenary with a grounded
section on a frictionless seabed, Coulomb friction on a line dragged along the bottom, a line lowered
onto the bottom coming to rest, a line creeping down a sloping seabed, and the shipped seabed scenarios."""
import numpy as np
import pytest
from scipy.optimize import fsolve

import cable_core
from cable_core.seabed import GROUNDED_BAND, contact_load
from support import G, RHO_W, ROOT, lowering_case, scenario, wet_weight_per_length

# a 40 mm wire (6 kg/m, EA 7.5e7 N), 250 m from a fairlead at the surface to an anchor on the seabed at
# 80 m depth, 220 m away: about 99 m of it lie on the bottom
WIRE = {"length": 250.0, "diameter": 0.04, "mass_per_length": 6.0, "EA": 7.5e7, "EI": 30.0}
SPAN, DEPTH = 220.0, 80.0


def mooring(elements, **seabed):
    return scenario(cable={**WIRE, "elements": elements},
                    top={"type": "fixed", "position": [0.0, 0.0, 0.0]},
                    bottom={"type": "fixed", "position": [SPAN, 0.0, -DEPTH]},
                    seabed={"depth": DEPTH, **seabed})


def grounded_catenary(w):
    """Independent reference: the elastic catenary (Irvine, Cable Structures, 1981) from a touchdown
    point with zero slope and horizontal tension H up to the fairlead, suspended length L_s, plus a
    grounded straight part of L - L_s carrying H on a frictionless seabed. Returns H, V (N), L_s,
    L_g and the touchdown's horizontal distance from the fairlead (m)."""
    L, EA = WIRE["length"], WIRE["EA"]

    def equations(u):
        H, Ls = u
        xs = H / w * np.arcsinh(w * Ls / H) + H * Ls / EA
        zs = H / w * (np.sqrt(1.0 + (w * Ls / H) ** 2) - 1.0) + w * Ls**2 / (2.0 * EA)
        return [xs + (L - Ls) * (1.0 + H / EA) - SPAN, zs - DEPTH]

    H, Ls = fsolve(equations, [5000.0, 150.0], xtol=1e-13)
    xs = H / w * np.arcsinh(w * Ls / H) + H * Ls / EA
    return {"H": H, "V": w * Ls, "L_g": L - Ls, "touchdown": xs}


def test_elastic_catenary_on_a_frictionless_seabed():
    """Horizontal and vertical fairlead tension, touchdown point and grounded length against the closed
    form at 10, 20 and 40 elements (25, 12.5, 6.25 m). Measured: H -0.26, -0.10, -0.04 %; touchdown
    +14.8, +5.9, +1.2 m; grounded -27.6, -5.0, -1.9 m. The cubic spline cannot follow the curvature jump
    at touchdown within an element, so the touchdown is resolved to about half an element: tolerances
    0.6 L_e for the touchdown and 1.2 L_e for the grounded length, plus the bias of the 'on the seabed'
    band (GROUNDED_BAND diameters: the catenary is that close to the seabed sqrt(2 H b / w) = 0.9 m
    before touching); tensions 0.3 / 0.15 / 0.05 %. The touchdown error must at least halve per mesh
    halving. The penetration w / k = 0.4 mm changes nothing at these tolerances. The seabed carries the
    grounded part's weight, w L_g of the closed form (the fairlead carries w L_s, the anchor nothing
    vertically), to half an element's weight w L_e. The whole of that error is the anchor's vertical
    force (checked: the two agree to 0.02 w L_e, measured 0.006; the fairlead's V is within 0.3 %): the
    anchor sits on the seabed's surface while the grounded cable rests w / k = 0.45 mm into it, so it
    holds up the cable next to it. Were the penetration linear along the anchor's element (a straight
    element), the seabed would carry half that element's weight and the anchor the other half: 0.5 w L_e
    is that share, a bound from the mechanism, not from the figures. The cubic sags below the straight
    line, so the anchor carries less (measured 0.41, 0.19, 0.17 w L_e at 10, 20, 40 elements; 0.39 and
    0.18 at 5 and 80: about 0.18 w L_e once the touchdown is more than two elements from the anchor, an
    error of first order in L_e); the error must shrink with the mesh."""
    sc = mooring(10)
    w = wet_weight_per_length(sc)
    ref = grounded_catenary(w)
    bias = np.sqrt(2.0 * ref["H"] * GROUNDED_BAND * WIRE["diameter"] / w)
    errors, support_errors = [], []
    for n, tol in ((10, 3e-3), (20, 1.5e-3), (40, 5e-4)):
        st = cable_core.solve_static(mooring(n))
        o, q = st.outputs, st.positions
        element = WIRE["length"] / n
        assert abs(o["force_top_x"]) == pytest.approx(ref["H"], rel=tol)
        assert -o["force_top_z"] == pytest.approx(ref["V"], rel=tol)
        assert abs(o["touchdown_x"] - ref["touchdown"]) <= 0.6 * element + bias
        assert abs(o["grounded_length"] - ref["L_g"]) <= 1.2 * element + bias
        assert abs(o["body_altitude"]) < 1e-3 and o["touchdown_y"] == pytest.approx(0.0, abs=1e-9)
        errors.append(abs(o["touchdown_x"] - ref["touchdown"]))
        support_errors.append(abs(o["seabed_force_total"] - w * ref["L_g"]))
        assert support_errors[-1] <= 0.5 * w * element
        model = cable_core.model.CableModel(mooring(n))
        anchor = model.evaluate(q, st.velocities, np.zeros_like(q), 0.0).end_forces[1]    # the cable's pull on it
        assert abs(o["seabed_force_total"] - w * ref["L_g"] - anchor[2]) <= 0.02 * w * element
    assert errors[1] <= 0.5 * errors[0] and errors[2] <= 0.5 * errors[1], errors
    assert support_errors[2] < support_errors[1] < support_errors[0], support_errors


def catenary_with_friction(w, mu, span):
    """Independent reference: MoorPy's elastic catenary on a seabed with friction (Hall, MoorPy
    ``catenary``, the case with a grounded section, the anchor still under tension): the suspended part is
    Irvine's elastic catenary from a horizontal touchdown with horizontal tension H; on the grounded part
    L_B, fully mobilised friction makes the tension fall linearly, T(s) = H - mu w (L_B - s) from the
    anchor (s = 0), so that the anchor carries H - mu w L_B and the grounded part stretches by
    (H L_B - mu w L_B^2 / 2) / EA. Returns H, V, the anchor tension (N) and L_B (m)."""
    L, EA = WIRE["length"], WIRE["EA"]

    def equations(u):
        H, Ls = u
        Lb = L - Ls
        xs = H / w * np.arcsinh(w * Ls / H) + H * Ls / EA
        zs = H / w * (np.sqrt(1.0 + (w * Ls / H) ** 2) - 1.0) + w * Ls**2 / (2.0 * EA)
        return [xs + Lb + (H * Lb - mu * w * Lb**2 / 2.0) / EA - span, zs - DEPTH]

    H, Ls = fsolve(equations, [5000.0, 150.0], xtol=1e-13)
    assert H > mu * w * (L - Ls)                     # the branch with the anchor under tension
    return {"H": H, "V": w * Ls, "anchor": H - mu * w * (L - Ls), "L_g": L - Ls}


def test_elastic_catenary_on_a_seabed_with_friction():
    """The mooring above with axial and lateral friction 0.5, in statics while towed at 0.2 m/s along -x
    (the anchor end too) in a current of that velocity: every point moves with the tow, so there is no
    drag, and the seabed's friction is fully mobilised towards the anchor with mu_eff = mu 0.2 /
    sqrt(0.2^2 + v_s^2), the smoothed law at that sliding speed. That is MoorPy's static catenary with
    friction, computed independently above. At 20, 40 and 80 elements: H and V to 0.15 % (measured
    0.09 / 0.04 / 0.01 % and 0.05 / 0.02 / 0.005 %); the anchor tension to mu_eff w * 0.6 L_e (the
    touchdown is resolved to about half an element, as without friction; measured 52, 22 and 12 N of
    168, 84 and 42 N), its error falling by at least 0.7 per mesh halving (0.42, 0.55); the tension
    along the grounded elements falls with slope mu_eff w to 2 % (measured 0.8 / 0.17 / 0.04 %). Without friction the anchor would
    carry H, 2.2 kN more: the test fails if friction is switched off."""
    U = 0.2
    errors = []
    for n in (20, 40, 80):
        resting = -DEPTH - wet_weight_per_length(mooring(n)) / (3e6 * WIRE["diameter"])
        sc = scenario(cable={**WIRE, "elements": n}, top={"type": "fixed", "position": [0.0, 0.0, 0.0]},
                      bottom={"type": "fixed", "position": [SPAN, 0.0, resting]},
                      environment={"current": [-U, 0.0, 0.0]},
                      initial={"ship_velocity": [-U, 0.0, 0.0], "with_current": True},
                      seabed={"depth": DEPTH, "friction_axial": 0.5, "friction_lateral": 0.5})
        w = wet_weight_per_length(sc)
        mu = 0.5 * U / np.hypot(U, sc.seabed.friction_velocity)
        ref = catenary_with_friction(w, mu, SPAN)
        st = cable_core.solve_static(sc)
        o = st.outputs
        assert abs(o["force_top_x"]) == pytest.approx(ref["H"], rel=1.5e-3)
        assert -o["force_top_z"] == pytest.approx(ref["V"], rel=1.5e-3)
        errors.append(abs(o["tension_bottom"] - ref["anchor"]))
        assert errors[-1] <= mu * w * 0.6 * WIRE["length"] / n
        q, L0 = st.positions, np.full(n, WIRE["length"] / n)
        tension = (np.linalg.norm(np.diff(q, axis=0), axis=1) / L0 - 1.0) * WIRE["EA"]   # straight there
        low = q[:, 2] + DEPTH < GROUNDED_BAND * WIRE["diameter"]
        grounded = low[:-1] & low[1:]
        assert grounded.sum() >= n // 4
        slope = np.polyfit((np.cumsum(L0) - L0 / 2)[grounded], tension[grounded], 1)[0]
        assert -slope == pytest.approx(mu * w, rel=2e-2)
    assert errors[1] <= 0.7 * errors[0] and errors[2] <= 0.7 * errors[1], errors


def dragged_line(velocity, mu_axial=0.5, mu_lateral=0.9):
    """A 40 m line lying straight along +x on a 50 m deep seabed, both ends dragged at ``velocity`` (m/s,
    world; ramped up over 5 s) at the line's resting penetration w / k, 0.1 % farther apart than its
    length so that it stays straight; no hydrodynamic drag, so that the seabed is the only resistance."""
    w = (3.0 - RHO_W * np.pi * 0.03**2 / 4.0) * G
    z = -50.0 - w / (3e6 * 0.03)                               # the default stiffness, 3e6 Pa/m * d
    ends = {"type": "prescribed", "velocity_schedule": [[0.0, 0.0, 0.0, 0.0], [5.0, *velocity]]}
    return scenario(cable={"length": 40.0, "diameter": 0.03, "mass_per_length": 3.0, "EA": 5e7, "EI": 10.0,
                           "elements": 8, "cd_normal": 0.0, "cd_tangential": 0.0},
                    top={**ends, "position": [0.0, 0.0, z]},
                    bottom={**ends, "position": [40.04, 0.0, z]},
                    seabed={"depth": 50.0, "friction_axial": mu_axial, "friction_lateral": mu_lateral},
                    solver={"dt": 0.05})


@pytest.mark.parametrize("velocity, mu, component", [((-0.2, 0.0, 0.0), 0.5, 0), ((0.0, 0.2, 0.0), 0.9, 1)],
                         ids=["axial", "lateral"])
def test_friction_of_a_line_dragged_along_the_bottom(velocity, mu, component):
    """Dragged at 0.2 m/s (4 x the smoothing speed v_s) along its axis or across it, the seabed holds
    the line back with mu * (wet weight on the bottom) * 0.2 / sqrt(0.2^2 + v_s^2), which the two ends
    carry: their forces sum to it within 2 %. Without friction the sum is nearly nothing: the test fails
    if friction is switched off."""
    def end_force_sum(sc):
        sim = cable_core.Simulation(sc)
        sim.step(40.0)
        top, bottom = sim.model.evaluate(sim.state.q, sim.state.v, sim.state.acc, sim.time).end_forces
        return abs(top[component] + bottom[component]), sim.outputs()["grounded_length"]

    sc = dragged_line(velocity)
    speed, smoothing = 0.2, sc.seabed.friction_velocity
    expected = mu * wet_weight_per_length(sc) * 40.0 * speed / np.hypot(speed, smoothing)
    pull, grounded = end_force_sum(sc)
    assert pull == pytest.approx(expected, rel=2e-2)
    assert grounded == pytest.approx(40.0, rel=1e-2)
    assert end_force_sum(dragged_line(velocity, 0.0, 0.0))[0] < 0.02 * expected


def test_lagged_friction_jacobian_is_the_derivative_at_a_fixed_sliding_speed():
    """Newton's fallback matrix (contact_load's lagged) against central differences of the force with the
    smoothing denominators s = sqrt(|u|^2 + v_s^2) frozen at the point's sliding speeds, on a 20 % slope,
    in v and t (the normal force's own derivatives stay exact). Sliding at 1.6 v_s along the cable and
    2.9 v_s across it, where the two matrices differ by O(1): the exact one (-g g^T / s kept) is off by
    0.84 of the largest entry, the lagged one by 3e-10 in v and 2e-8 in t (central differences;
    tolerance 1e-6)."""
    normal = np.array([0.0, -0.2, 1.0]) / np.hypot(1.0, 0.2)
    point, k, c, mu_a, mu_l, v_s = np.array([0.0, 0.0, -10.0]), 9e4, 9e3, 0.5, 0.9, 0.05
    r = point - 0.004 * normal
    v = np.array([0.15, -0.08, 0.02])
    t = np.array([0.8, 0.5, 0.33]) / np.linalg.norm([0.8, 0.5, 0.33])
    plane = np.eye(3) - np.outer(normal, normal)

    def split(v, t):                       # axial and lateral sliding velocities
        e = plane @ t / np.linalg.norm(plane @ t)
        w_a = (e @ plane @ v) * e
        return w_a, plane @ v - w_a

    s_a, s_l = (np.sqrt(w @ w + v_s**2) for w in split(v, t))

    def frozen(v, t):
        f_n = contact_load(r, v, t, normal, point, k, c, mu_a, mu_l, v_s)[0] @ normal   # f_n, as n . F_f = 0
        w_a, w_l = split(v, t)
        return f_n * (normal - mu_a * w_a / s_a - mu_l * w_l / s_l)

    _, _, dF_dv, dF_dt = contact_load(r, v, t, normal, point, k, c, mu_a, mu_l, v_s, lagged=True)
    exact_dv = contact_load(r, v, t, normal, point, k, c, mu_a, mu_l, v_s)[2]
    eps, eye = 1e-7, np.eye(3)
    fd_v = np.stack([(frozen(v + eps * d, t) - frozen(v - eps * d, t)) / (2 * eps) for d in eye], 1)
    fd_t = np.stack([(frozen(v, t + eps * d) - frozen(v, t - eps * d)) / (2 * eps) for d in eye], 1)
    scale = np.abs(fd_v).max()
    assert np.abs(dF_dv - fd_v).max() <= 1e-6 * scale
    assert np.abs(dF_dt - fd_t).max() <= 1e-6 * np.abs(fd_t).max()
    assert np.abs(exact_dv - fd_v).max() > 0.1 * scale        # (the two matrices do differ here)


# round-off-level perturbations of the slope: the landing is chaotic (slack elements piling up, snaps,
# friction), so one run passing said little: on the tension-tested snap halving, slope 1e-9 on the numpy
# path gained 450 J over the hold while 0 and 0.1 passed on both paths; with snaps resolved, 0.15 + 2e-9
# (compiled) gained 7.2 J from unresolved bounces off the seabed (Simulation._lifted_off)
LANDINGS = [(0.0, True), (1e-9, True), (-1e-9, True), (0.1, True), (0.1 + 1e-9, True), (0.1 - 1e-9, True),
            (0.1 + 3e-9, True), (0.15 + 2e-9, True), (1e-9, False), (0.1 + 1e-9, False)]


@pytest.mark.parametrize("slope, compiled", LANDINGS,
                         ids=[f"slope {s!r} {'compiled' if c else 'numpy'}" for s, c in LANDINGS])
def test_a_line_lowered_onto_the_bottom_comes_to_rest(slope, compiled):
    """A 30 m line hanging at rest 5 m above a 40 m deep seabed (flat, or sloping across the line's
    plane, the slopes perturbed by 1e-9) is lowered 14 m at 0.5 m/s while its top
    moves 11 m sideways (it is laid on the bottom) and is then held. Over the next 60 s its kinetic
    energy falls below 2 % of its largest value (the hanging part's slow swing is damped by drag, and
    the smoothed friction lets the grounded part creep with it at mm/s: there is no true sticking;
    test_a_line_on_a_transverse_slope_creeps_down_it measures that creep), and the mechanical energy over the
    hold never exceeds its value at the hold's start by more than 0.05 J (five times the contact springs'
    energy w^2 L / (2k) = 0.01 J; between two samples it may rise, as the swing trades energy with the
    springs, but no energy is gained overall; on the slope the grounded part creeps down it, which only
    dissipates). On the slope, exact Newton used to cycle where the free end lands (friction outweighing
    its inertia; SolverDivergence at 13.5 s); the lagged friction Jacobian lets it run through. Newton's
    stop on the contraction estimate once accepted a step 3.5 kN off equilibrium there (alternating
    corrections), after which single steps gained up to 17 J: the energy check fails on that. The snap
    halving's test on the tension (Simulation._snapped; the axial damper makes a slack, closing element
    pull) let snaps of the piled slack part go unresolved: their overshoot's elastic energy (up to 158 J
    in one step, converged: the same at a Newton tolerance of 1e-10, lost in 16 substeps) came back as
    motion, +450 J over the hold at slope 1e-9 on the numpy path: the energy check fails on that. So it
    does on unresolved bounces: points leaving the seabed within a step from several mm of penetration
    (+11.4 J in one 50 ms step, -1.75 J in 16 substeps; +7.2 J over the hold at slope 0.15 + 2e-9)."""
    sim = cable_core.Simulation(lowering_case(slope), compiled=compiled)
    sim.step(31.0)
    energies, kinetic = [], []
    for _ in range(60):
        sim.step(1.0)
        kinetic.append(sim.model.kinetic_energy(sim.state.q, sim.state.v))
        energies.append(kinetic[-1] + sim.model.potential_energy(sim.state.q))
    assert sim.outputs()["grounded_length"] > 2.0       # 30 m from 21 m above the bottom (the rest piled, slack)
    assert kinetic[-1] < 0.02 * max(kinetic)
    assert max(energies) <= energies[0] + 0.05


@pytest.mark.parametrize("direction, mu", [((1.0, 0.0, 0.0), 0.9), ((0.0, 1.0, 0.05), 0.5)],
                         ids=["across the slope (lateral friction)", "down the slope (axial friction)"])
def test_a_line_on_a_transverse_slope_creeps_down_it(direction, mu):
    """A 40 m line (in air: weight only) laid straight 1 mm above a seabed sloping 5 % in y, across the
    slope (along x) or down it, both ends free. Coulomb friction would hold it (0.05 < mu); the smoothed law
    (friction_velocity v_s) cannot, and the line creeps straight down the slope at the speed where the
    friction mu f_n g(u), g(u) = u / sqrt(u^2 + v_s^2), f_n = w cos(theta), balances the weight's
    component along the plane w sin(theta): u = v_s r / sqrt(1 - r^2), r = tan(theta) / mu, with the
    lateral coefficient (0.9) across the slope and the axial one (0.5) down it: 2.78 and 5.02 mm/s. Every
    point moves alike (no tension, no bending), so the discretisation is exact and what remains is the
    start's transient (the fall onto the seabed; measured 1e-11 of u after 10 s). Tolerance 1e-4 of u on
    every node's velocity vector: swapping the coefficients is off by 80 %, a friction on the weight w
    instead of the normal force w cos(theta) by 1.2e-3."""
    slope = 0.05
    sc = scenario(cable={"length": 40.0, "diameter": 0.03, "mass_per_length": 3.0, "EA": 5e7, "EI": 10.0,
                         "elements": 8},
                  top={"type": "free"}, bottom={"type": "free"}, environment={"medium": "air"},
                  initial={"method": "straight", "direction": list(direction)},     # parallel to the seabed
                  seabed={"depth": 1e-3, "slope_y": slope, "friction_axial": 0.5, "friction_lateral": 0.9},
                  solver={"dt": 0.05})
    sim = cable_core.Simulation(sc)
    sim.step(10.0)
    r = slope / mu
    u = sc.seabed.friction_velocity * r / np.sqrt(1.0 - r * r)
    downhill = -np.array([0.0, 1.0, slope]) / np.hypot(1.0, slope)     # along the plane, down the slope
    assert np.abs(sim.state.v - u * downhill).max() <= 1e-4 * u
    assert sim.outputs()["grounded_length"] == pytest.approx(40.0, rel=1e-9)


@pytest.mark.parametrize("offset", [10.0, 30.0])
def test_statics_of_an_umbilical_with_slack_cable_on_the_bottom(offset):
    """rov_touchdown's 150 m near-neutral umbilical to an ROV landed 10 or 30 m from the ship's vertical
    on the 100 m deep seabed: 40-50 m more cable than the straight path needs, which lies tensionless
    on the bottom, where (without friction in statics) nothing holds it sideways. Newton alone cannot
    solve that; the dynamic relaxation must carry it to rest (it used to stop after a step or two). The
    solution balances as a whole: the end forces and the seabed's support carry the line's wet weight
    w L to 1e-6 of it, with no net horizontal force (1e-6 w L); the hanging part is tensioned by its
    own wet weight, so the top tension is w times the depth of the point where the tension vanishes
    (to the weight of one element, w L_e = 2.3 N: that point is located to an element, and the bend
    below it carries some weight by shear; measured 1.1 N); and 30-55 m of cable lies on the bottom."""
    sc = cable_core.load_scenario(ROOT / "scenarios" / "rov_touchdown.toml",
                                  overrides={"bottom.position": [offset, 0.0, -100.0]})
    st = cable_core.solve_static(sc)
    o, q = st.outputs, st.positions
    w = wet_weight_per_length(sc)
    weight = w * sc.cable.length
    model = cable_core.model.CableModel(sc)
    top, bottom = model.evaluate(q, st.velocities, np.zeros_like(q), 0.0).end_forces
    # (end_forces: the cable's pull on its ends; seabed_force_total: the seabed's support, upwards here)
    assert o["seabed_force_total"] - top[2] - bottom[2] == pytest.approx(weight, rel=1e-6)
    assert abs(top[0] + bottom[0]) <= 1e-6 * weight
    vanishing = int(np.argmax(st.tension <= 0.0))                      # first tensionless element
    height = -0.5 * (q[vanishing, 2] + q[vanishing + 1, 2])
    assert abs(o["tension_top"] - w * height) <= w * sc.cable.length / sc.cable.elements
    assert 30.0 <= o["grounded_length"] <= 55.0


def test_scenarios_with_a_seabed_run_and_touch_it():
    """The shipped seabed scenarios run 30 s, and each ends with cable (or the body) on the bottom."""
    for name in ("mooring_catenary_seabed", "rov_touchdown", "towed_body_grounding"):
        sc = cable_core.load_scenario(ROOT / "scenarios" / f"{name}.toml")
        sim = cable_core.Simulation(sc)
        sim.step(30.0 if name != "towed_body_grounding" else sc.solver.duration)
        o = sim.outputs()
        assert o["grounded_length"] > 0.0 or o["body_altitude"] < 0.05, name
        assert all(np.isfinite(o[k]) for k in ("tension_top", "seabed_force_total", "body_altitude")), name
