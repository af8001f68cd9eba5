"""The stage-1 check of ``infer`` under a curved tip: the mean contact pressure (MODEL.md §10)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from brushmap.forward.contact import contact_area_m2, contact_law, elastic_force_N
from brushmap.inference.run import _stage_check, critical_stress_floor_Pa, observed_stress_Pa
from brushmap.inference.steady_pt import StageTwoError, steady_constants

from .test_segmented_likelihood import segmented_scene


@pytest.mark.parametrize("shape", ["sphere", "cone"])
def test_setpoint_pressure_is_the_elastic_contact_s(shape):
    """Hertz/Sneddon (independent closed forms): p = F/A at the setpoint's own depth."""
    kw = dict(radius_m=5e-6) if shape == "sphere" else dict(half_angle_deg=35.0)
    scene = segmented_scene(setpoint_N=2e-9).with_contact(shape=shape, **kw)
    law = contact_law(scene.contact)
    E = np.array([300.0, 1e3, 5e3])
    d_star = float(scene.measured.qs_indentation_m)
    F_star = elastic_force_N(law, E, d_star)
    p_star, p_sp = observed_stress_Pa(pd.DataFrame({"qs_force_N": F_star}), scene)
    np.testing.assert_allclose(p_star, F_star / contact_area_m2(law, d_star), rtol=1e-12)
    d_sp = (2e-9 / (law.prefactor * E)) ** (1.0 / law.exponent)  # F_sp = c E δⁿ
    np.testing.assert_allclose(p_sp, 2e-9 / contact_area_m2(law, d_sp), rtol=1e-10)


def test_column_stress_is_force_over_area():
    scene = segmented_scene(setpoint_N=2e-9)
    S = steady_constants(scene).contact_area_m2
    p_star, p_sp = observed_stress_Pa(pd.DataFrame({"qs_force_N": [1e-10, 2e-10]}), scene)
    np.testing.assert_allclose(p_star, [1e-10 / S, 2e-10 / S])
    np.testing.assert_allclose(p_sp, 2e-9 / S)


def test_a_pressure_over_the_critical_stress_is_refused_naming_the_tip():
    scene = segmented_scene(setpoint_N=5e-10).with_contact(shape="sphere", radius_m=5e-6)
    law = contact_law(scene.contact)
    floor = critical_stress_floor_Pa(scene)
    A = contact_area_m2(law, float(scene.measured.qs_indentation_m))
    ok = pd.DataFrame({"qs_force_N": [0.1 * floor * A]})
    _stage_check(ok, np.array([0]), scene)  # passes
    bad = pd.DataFrame({"qs_force_N": [0.1 * floor * A, 2.0 * floor * A]})
    with pytest.raises(StageTwoError, match=r"cell 1: mean contact pressure .*\(sphere tip\)"):
        _stage_check(bad, np.array([0, 1]), scene)
