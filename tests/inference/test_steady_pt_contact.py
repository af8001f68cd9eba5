"""The likelihood's steady route under a curved tip (MODEL.md §10): PyTensor = NumPy forward."""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.data.synthetic.params import cell_params_from_table
from brushmap.data.synthetic.population import make_population
from brushmap.forward.features import scene_features
from brushmap.inference.steady_pt import (
    series_features,
    series_moduli,
    steady_constants,
    steady_features,
)
from brushmap.scene import load_scene

#: the cervical populations under a 5 µm sphere, pre-indented by 200 nm (steady-valid)
SPHERE = (
    load_scene("cervical").with_contact(shape="sphere", radius_m=5e-6).with_protocol(step_m=200e-9)
)


@pytest.fixture(scope="module")
def population():
    df = make_population(SPHERE, 300, 5, noisy=False)
    cell = cell_params_from_table(df.drop(columns=["label"]), SPHERE.cell, allow_extra=True)
    return cell


def _args(cell):
    return (
        cell.effective_brush_modulus_Pa,
        cell.brush_length_m,
        cell.e0_Pa,
        cell.e1_Pa,
        cell.alpha_per_s,
    )


def test_constants_carry_the_tip():
    c = steady_constants(SPHERE)
    assert c.contact is not None and c.contact.shape == "sphere"
    assert steady_constants(load_scene("cervical")).contact is None


@pytest.mark.slow
def test_pytensor_density_route_equals_the_numpy_forward(population):
    """Slow: compiling the curved tip's forward graph takes ≈ 30 s (measured under load)."""
    import pytensor
    import pytensor.tensor as pt

    cell = population
    ref = scene_features(SPHERE, cell, "steady")  # refuses any cell outside its validity
    c = steady_constants(SPHERE)
    np_got = steady_features(*_args(cell), c)
    vs = [pt.dvector(n) for n in ("K", "lb", "e0", "e1", "a")]
    g = steady_features(*vs, c, xp=pt)
    f = pytensor.function(vs, list(g.values()))
    for k, v in zip(g, f(*_args(cell)), strict=True):
        for got in (np_got[k], v):
            rel = np.max(np.abs(got - ref[k]) / np.abs(ref[k]))
            assert rel <= 1e-10, (k, rel)


def test_series_moduli_give_the_features_under_a_curved_tip(population):
    """The tip acts with the series modulus (tip_stage_operators), so l_b cancels under a
    curved tip as for the column: (a, g, αᵢ) give the features for any l_b."""
    cell = population
    ref = scene_features(SPHERE, cell, "steady")
    c = steady_constants(SPHERE)
    a, g, ai = series_moduli(
        cell.effective_brush_modulus_Pa, cell.e0_Pa, cell.e1_Pa, cell.alpha_per_s
    )
    got = series_features(a, g, ai, c)
    for k, v in got.items():
        np.testing.assert_allclose(v, ref[k], rtol=1e-10, err_msg=k)


@pytest.mark.slow
def test_gradient_is_finite(population):
    """Slow: compiling the gradient of the unrolled Runge–Kutta graph took 475 s under
    load (forward graph: 31 s) — see the report; NUTS needs a smaller graph here."""
    import pytensor
    import pytensor.tensor as pt

    c = steady_constants(SPHERE)
    vs = [pt.dvector(n) for n in ("a", "g", "ai")]
    g = series_features(*vs, c, xp=pt)
    out = sum(pt.sum(v) for v in g.values())
    fg = pytensor.function(vs, pytensor.grad(out, vs))
    a, gg, ai = series_moduli(
        population.effective_brush_modulus_Pa,
        population.e0_Pa,
        population.e1_Pa,
        population.alpha_per_s,
    )
    for grad in fg(a, gg, ai):
        assert np.isfinite(grad).all()
