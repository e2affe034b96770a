"""Shared helpers of the tests: constants, scenario construction, state set-up, output comparison and
linearisation about a static state."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.linalg as sl

import cable_core
from cable_core.integrators import accelerations
from cable_core.model import CableModel

ROOT = Path(__file__).resolve().parents[1]
RELEASE = ROOT / "scenarios" / "paper_release_1p543.toml"    # the paper's release case: 60 m, 1200 N body
G = 9.80665                                                  # m/s^2, the scenarios' gravity
RHO_W = 1025.0                                               # kg/m^3, the scenarios' sea water
RELEASE_WET_WEIGHT = (1.0 - RHO_W * np.pi * 0.010**2) * G    # N/m, RELEASE's cable (1 kg/m, 20 mm) in it


def scenario(cable: dict, top: dict, bottom: dict, **tables) -> cable_core.Scenario:
    """A scenario from plain dicts (the TOML structure)."""
    return cable_core.load_scenario({"cable": cable, "top": top, "bottom": bottom, **tables})


def lowering_case(slope: float = 0.0) -> cable_core.Scenario:
    """test_seabed's line lowered onto the bottom: 30 m (10 elements) hanging at rest 5 m above a 40 m
    deep seabed sloping `slope` across the line's plane, lowered 14 m at 0.5 m/s while its top moves
    11 m sideways, then held; 0.05 s steps."""
    return scenario(cable={"length": 30.0, "diameter": 0.03, "mass_per_length": 3.0, "EA": 5e7, "EI": 10.0,
                           "elements": 10},
                    top={"type": "prescribed", "position": [0.0, 0.0, -5.0],
                         "velocity_schedule": [[0.0, 0.0, 0.0, 0.0], [2.0, 0.4, 0.0, -0.5], [30.0, 0.4, 0.0, -0.5],
                                               [30.5, 0.0, 0.0, 0.0]]},
                    bottom={"type": "free"},
                    seabed={"depth": 40.0, "slope_y": slope, "friction_axial": 0.5, "friction_lateral": 0.9},
                    solver={"dt": 0.05})


def release_case(elements: int = 6, **overrides) -> cable_core.Scenario:
    """RELEASE with ``elements`` elements (cheap runs) and ``overrides`` (dotted keys, as for --set)."""
    return cable_core.load_scenario(RELEASE, overrides={"cable.elements": elements, **overrides})


def restart_at_rest(sim, q) -> None:
    """Put the nodes of Simulation ``sim`` at ``q`` (m, (n, 3)) at rest, with the accelerations of that
    state (the implicit integrator starts from them)."""
    sim.state.q[:] = q
    sim.state.v[:] = 0.0
    sim.state.acc[:] = accelerations(sim.model, sim.state.q, sim.state.v, sim.time,
                                     sim.ends.kinematics(sim.time, sim.model.n_nodes, acceleration=True))
    sim.state.a[:] = sim.state.acc


def outputs_gap(a: dict, b: dict) -> tuple[float, str]:
    """The largest difference of two outputs dicts (name -> value), in units of max(|b's value|, 1)
    (N, m, ...: round-off in a state at rest would blow up a purely relative measure), and its name;
    NaN on both sides counts as equal, NaN on one side as inf."""
    worst = (0.0, "")
    for key, value in b.items():
        if not (np.isnan(value) and np.isnan(a[key])):
            gap = abs(a[key] - value) / max(abs(value), 1.0)
            worst = max(worst, (gap if np.isfinite(gap) else np.inf, key))
    return worst


def wet_weight_per_length(sc) -> float:
    """(m - rho_w A) g in N/m, computed from the scenario's inputs."""
    c, env = sc.cable, sc.environment
    return (c.mass_per_length - env.water_density * np.pi * c.diameter**2 / 4.0) * env.gravity


def linear_modes(sc, component: int, n_modes: int):
    """Angular frequencies (rad/s) of the small oscillations of the free nodes in one world component
    about the static equilibrium, from finite-difference stiffness and mass matrices of the model's
    force function (independent of its analytic Jacobian)."""
    st = cable_core.solve_static(sc)
    model = CableModel(sc)
    q0 = st.positions
    zero = np.zeros_like(q0)
    free = [k for k in range(model.n_nodes) if k not in model.prescribed_nodes()]

    def force(dx, da):
        q = q0.copy()
        acc = zero.copy()
        q[free, component] += dx
        acc[free, component] += da
        return model.evaluate(q, zero, acc, 0.0).f[free, component]

    n = len(free)
    K = np.zeros((n, n))
    M = np.zeros((n, n))
    eps = 1e-6 * float(model.L.sum())
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps
        K[:, i] = -(force(e, 0 * e) - force(-e, 0 * e)) / (2 * eps)
        M[:, i] = -(force(0 * e, e) - force(0 * e, -e)) / (2 * eps)
    w2 = np.sort(sl.eigvals(K, M).real)
    return np.sqrt(w2[:n_modes])
