"""The free surface (issue 15): above z = 0 the cable is in air (no buoyancy, drag or added mass), and
environment.medium = "air" has no fluid at all."""
import numpy as np
import pytest
from scipy.special import jn_zeros

import cable_core
from support import G, linear_modes, scenario

RHO, D, M_LINE, W_BODY = 1025.0, 0.03, 2.0, 500.0


def hanging_from_above(height, elements=16, **environment):
    """40 m of line (2 kg/m, d = 30 mm) from a fixed point ``height`` m above the water, a 500 N (in
    water) body at its end, at rest."""
    return scenario(cable={"length": 40.0, "diameter": D, "mass_per_length": M_LINE, "EA": 1e6, "EI": 1.0,
                           "elements": elements},
                    top={"type": "fixed", "position": [0.0, 0.0, height]}, bottom={"type": "body"},
                    body={"mass": 100.0, "wet_weight": W_BODY, "drag_model": "none"},
                    environment=environment)


def test_a_line_hanging_into_the_sea_from_above_the_water():
    """From 10 m above the water: the top tension is the weight in air of the 10 m above the surface
    plus the weight in water of the 30 m below plus the body's, to 0.1 % (the waterline is smoothed
    over one diameter, the line stretches by 1e-3). The tension's gradient changes at the waterline:
    raising the top 10 m further moves 10 m of line from the water into the air, and the top tension
    grows by 10 m x rho A g = 71 N (1 %). Treating the whole line as submerged (the old model) gives
    neither."""
    dry, wet = M_LINE * G, (M_LINE - RHO * np.pi * D**2 / 4.0) * G
    low, high = (cable_core.solve_static(hanging_from_above(h)).outputs["tension_top"] for h in (10.0, 20.0))
    assert low == pytest.approx(10.0 * dry + 30.0 * wet + W_BODY, rel=1e-3)
    assert high - low == pytest.approx(10.0 * (dry - wet), rel=1e-2)
    assert abs(low - (40.0 * wet + W_BODY)) > 0.5 * 10.0 * (dry - wet)


def test_a_body_above_the_water_weighs_its_weight_in_air():
    """The same line pulled up so that the body hangs 2 m above the water: the top tension is the
    whole line's and the body's weight in air (100 kg), to 0.1 %."""
    sc = hanging_from_above(42.0)
    st = cable_core.solve_static(sc)
    assert st.outputs["body_z"] > 1.0
    assert st.outputs["tension_top"] == pytest.approx(40.0 * M_LINE * G + 100.0 * G, rel=1e-3)


@pytest.mark.parametrize("elements, tols", [(10, (1e-4, 1e-3, 1e-2))])
def test_hanging_chain_modes_in_air(elements, tols):
    """medium = "air": a hanging chain swings at omega_n = (j0_n / 2) sqrt(g / L), no buoyancy, no
    added mass (the in-water version of this test uses g_eff = wet weight / mass and the added mass is
    off there): the same tolerances as in water (tests/test_dynamics.py)."""
    sc = scenario(cable={"length": 10.0, "diameter": 0.02, "mass_per_length": 2.0, "EA": 1e7, "EI": 0.0,
                         "elements": elements, "cd_normal": 1.2, "ca_normal": 1.0},
                  top={"type": "fixed", "position": [0, 0, 0]}, bottom={"type": "free"},
                  environment={"medium": "air"})
    exact = jn_zeros(0, 3) / 2.0 * np.sqrt(G / 10.0)
    err = linear_modes(sc, component=0, n_modes=3) / exact - 1.0
    assert np.all(np.abs(err) < np.array(tols)), err


def test_air_refuses_a_wet_weight_that_is_not_the_weight():
    with pytest.raises(cable_core.ScenarioError, match="body.wet_weight"):
        scenario(cable={"length": 10.0, "diameter": 0.02, "mass_per_length": 2.0, "EA": 1e7},
                 top={"type": "fixed", "position": [0, 0, 0]}, bottom={"type": "body"},
                 body={"mass": 10.0, "wet_weight": 50.0}, environment={"medium": "air"})
