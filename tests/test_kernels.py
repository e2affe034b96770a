"""The compiled kernel (cable_core/kernels.py) against the numpy reference (element.py), and the package
without numba.

The kernel implements the same equations with another summation order, so the two agree to round-off:
measured 1e-14 relative; the tolerance 1e-11 leaves room for other compilers and BLAS builds while any
wrong term (a sign, a missing factor, a transposed block) shows up at 1e-3 or more.
"""
import os
import subprocess
import sys

import numpy as np
import pytest

import cable_core
from cable_core import kernels
from cable_core.model import CableModel
from support import scenario

pytestmark = pytest.mark.skipif(kernels.numba is None, reason="numba not installed")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIELDS = ("f", "tension", "tangents", "end_forces", "H_X", "H_V", "H_A")

CASES = {
    # towed body, sheared current, clamped top, free-swivel twist
    "body_shear_clamped": dict(
        cable={"length": 40.0, "diameter": 0.02, "mass_per_length": 1.2, "EA": 2e6, "EI": 20.0,
               "elements": 7, "cd_normal": 1.5, "cd_tangential": 0.03, "ca_normal": 1.0, "ca_tangential": 0.1},
        top={"type": "prescribed", "position": [0, 0, 0], "bending": "clamped", "tangent": [0.3, 0, -1]},
        bottom={"type": "body"},
        body={"mass": 50.0, "wet_weight": 300.0, "cda": 0.2},
        environment={"current_profile": [[-40.0, 0.2, 0.0, 0.0], [-10.0, 1.0, 0.3, 0.0], [0.0, 1.2, 0.3, 0.0]]}),
    # torque from prescribed end rotations, not-a-knot ends, uniform current
    "torque_pinned": dict(
        cable={"length": 30.0, "diameter": 0.03, "mass_per_length": 2.0, "EA": 1e6, "EI": 50.0, "GJ": 30.0,
               "elements": 5, "cd_normal": 1.2, "cd_tangential": 0.02},
        top={"type": "fixed", "position": [0, 0, 0], "twist": "fixed"},
        bottom={"type": "fixed", "position": [20.0, 0.0, -20.0], "twist": "fixed", "rotation": 1.5},
        environment={"current": [0.5, -0.2, 0.0]}),
    # a towed body on a sloping seabed with anisotropic friction (contact at the quadrature points)
    "seabed_friction": dict(
        cable={"length": 40.0, "diameter": 0.02, "mass_per_length": 1.2, "EA": 2e6, "EI": 20.0, "elements": 7},
        top={"type": "prescribed", "position": [0, 0, 0]}, bottom={"type": "body"},
        body={"mass": 50.0, "wet_weight": 300.0, "cda": 0.2},
        seabed={"depth": 20.0, "slope_x": 0.1, "friction_axial": 0.5, "friction_lateral": 0.8}),
    # a tow point 3 m above the water: elements cross the waterline (wet fraction through the surface)
    "waterline": dict(
        cable={"length": 30.0, "diameter": 0.5, "mass_per_length": 3.0, "EA": 1e6, "EI": 20.0, "elements": 6,
               "ca_normal": 1.0},
        top={"type": "prescribed", "position": [0, 0, 3.0]}, bottom={"type": "body"},
        body={"mass": 50.0, "wet_weight": 300.0, "cda": 0.2}),
    # the smallest mesh the kernel takes (2 elements, natural ends)
    "two_elements": dict(
        cable={"length": 10.0, "diameter": 0.01, "mass_per_length": 0.3, "EA": 1e5, "EI": 1.0, "elements": 2},
        top={"type": "fixed", "position": [0, 0, 0]},
        bottom={"type": "free"}),
}


def _state(model, seed):
    """A random, cable-like state: nodes along a wavy line with random velocities and accelerations."""
    rng = np.random.default_rng(seed)
    n = model.n_nodes
    s = np.concatenate([[0.0], np.cumsum(model.L)])
    q = np.stack([0.6 * s, rng.normal(0, 0.05, n) * s, -0.8 * s], 1) + rng.normal(0, 0.2, (n, 3))
    return q, rng.normal(0, 0.7, (n, 3)), rng.normal(0, 0.3, (n, 3))


def _close(a, b):
    if isinstance(a, tuple):
        return all(_close(x, y) for x, y in zip(a, b))
    scale = max(np.max(np.abs(a)), 1e-300)
    return np.max(np.abs(a - b)) <= 1e-11 * scale


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("want_jacobian", [False, "mass", True])
def test_kernel_equals_numpy_evaluation(case, want_jacobian):
    """Forces, tensions, tangents, end forces and every Jacobian block, for random states, with non-uniform
    element lengths (as after payout)."""
    sc = scenario(**CASES[case])
    compiled, reference = CableModel(sc, compiled=True), CableModel(sc, compiled=False)
    L = compiled.L * np.linspace(0.7, 1.3, compiled.L.size)
    for m in (compiled, reference):
        m.set_lengths(L)
    for seed in range(3):
        q, v, acc = _state(compiled, seed)
        a = compiled.evaluate(q, v, acc, 2.0, want_jacobian=want_jacobian)
        b = reference.evaluate(q, v, acc, 2.0, want_jacobian=want_jacobian)
        for name in FIELDS:
            x, y = getattr(a, name), getattr(b, name)
            assert (x is None) == (y is None), name
            if x is not None:
                assert _close(x, y), (name, seed)


def test_compiled_and_numpy_simulations_agree():
    """A 30 s run of the mooring scenario (impulsive start, 24 implicit steps per period) gives the same
    tension history on both paths: round-off only, amplified by Newton's stop at 1e-6 L at most to
    ~1e-7 of the tension."""
    path = os.path.join(ROOT, "scenarios", "mooring_oscillating_fairlead.toml")
    sc = cable_core.load_scenario(path, overrides={"cable.elements": 4, "solver.dt": 0.5,
                                                   "solver.duration": 30.0, "solver.output_interval": 0.5})
    runs = [cable_core.Simulation(sc, compiled=flag).run() for flag in (True, False)]
    a, b = (r.outputs["tension_top"] for r in runs)
    assert a.size == b.size == 61
    np.testing.assert_allclose(a, b, rtol=1e-7)


def _python(code, **env):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, **env}, timeout=120)


def test_without_numba_the_package_runs_on_numpy():
    """With numba unimportable, cable_core imports, reports the numpy path and simulates."""
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'numba' or name.startswith('numba.'):\n"
        "            raise ImportError('numba blocked for this test')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import cable_core\n"
        "from cable_core import kernels\n"
        "assert kernels.numba is None and not kernels.ENABLED\n"
        "sc = cable_core.load_scenario('scenarios/mooring_oscillating_fairlead.toml', overrides={\n"
        "    'cable.elements': 3, 'solver.dt': 0.5, 'solver.duration': 2.0})\n"
        "sim = cable_core.Simulation(sc)\n"
        "assert not sim.model.compiled\n"
        "print(sim.run().outputs['tension_top'][-1])\n")
    run = _python(code)
    assert run.returncode == 0, run.stderr
    assert float(run.stdout) > 1000.0


def test_environment_switch_turns_the_kernel_off():
    run = _python("from cable_core import kernels; print(kernels.ENABLED)", CABLE_CORE_JIT="0")
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "False"
