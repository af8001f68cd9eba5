"""The PyTensor steady route against the project's NumPy route (features.scene_features)."""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.data.synthetic.params import cell_params_from_table
from brushmap.data.synthetic.population import make_population
from brushmap.forward.cantilever import beam_properties
from brushmap.forward.features import scene_features
from brushmap.forward.quasistatic import quasistatic_response
from brushmap.inference.steady_pt import (
    check_stage_one,
    series_features,
    series_moduli,
    steady_constants,
    steady_features,
)
from brushmap.scene import load_scene


@pytest.fixture(scope="module")
def population():
    scene = load_scene("cervical")
    df = make_population(scene, 2000, 11, noisy=False)
    cell = cell_params_from_table(df.drop(columns=["label"]), scene.cell, allow_extra=True)
    return scene, cell


def _args(cell):
    return (
        cell.effective_brush_modulus_Pa,
        cell.brush_length_m,
        cell.e0_Pa,
        cell.e1_Pa,
        cell.alpha_per_s,
    )


def test_population_never_reaches_stage_two(population):
    scene, cell = population
    p = scene.protocol
    qs = quasistatic_response(
        cell,
        beam_properties(scene.cantilever),
        np.array([p.record_s]),
        step_m=p.step_m,
        velocity_m_per_s=p.velocity_m_per_s,
    )
    assert np.all(qs.stage == 1) and np.all(qs.n_switches == 0)
    sigma = qs.final_force_N / beam_properties(scene.cantilever).contact_area_m2
    assert sigma.max() < 0.5 * np.nanmin(cell.stage_operators().critical_stress_Pa)
    c = steady_constants(scene)
    assert not check_stage_one(*_args(cell), cell.critical_brush_strain, c).any()
    # the check does fire: a critical strain far below the cell strain
    assert check_stage_one(*_args(cell), np.full(cell.n_cells, 1e-6), c).all()


def test_numpy_version_equals_project_route(population):
    scene, cell = population
    ref = scene_features(scene, cell, "steady")
    got = steady_features(*_args(cell), steady_constants(scene))
    for k, v in ref.items():
        np.testing.assert_allclose(got[k], v, rtol=1e-10, atol=0, err_msg=k)


def test_pytensor_graph_equals_project_route(population):
    import pytensor
    import pytensor.tensor as pt

    scene, cell = population
    ref = scene_features(scene, cell, "steady")
    vs = [pt.dvector(n) for n in ("K", "lb", "e0", "e1", "a")]
    g = steady_features(*vs, steady_constants(scene), xp=pt)
    f = pytensor.function(vs, list(g.values()))
    for k, v in zip(g, f(*_args(cell)), strict=True):
        rel = np.max(np.abs(v - ref[k]) / np.abs(ref[k]))
        assert rel <= 1e-10, (k, rel)


def _series(cell):
    return series_moduli(cell.effective_brush_modulus_Pa, cell.e0_Pa, cell.e1_Pa, cell.alpha_per_s)


def test_series_route_equals_project_route(population):
    """The likelihood's forward map in (a, g, αᵢ) — l_b gone — against the NumPy route."""
    import pytensor
    import pytensor.tensor as pt

    scene, cell = population
    ref = scene_features(scene, cell, "steady")
    c = steady_constants(scene)
    got = series_features(*_series(cell), c)
    vs = [pt.dvector(n) for n in ("a", "g", "ai")]
    g = series_features(*vs, c, xp=pt)
    f = pytensor.function(vs, list(g.values()))
    assert "peak_interval_Hz" not in g
    for k, v in zip(g, f(*_series(cell)), strict=True):
        for arr in (got[k], v):
            rel = np.max(np.abs(arr - ref[k]) / np.abs(ref[k]))
            assert rel <= 1e-10, (k, rel)


def test_gradient_matches_finite_difference():
    import pytensor
    import pytensor.tensor as pt

    scene = load_scene("cervical")
    c = steady_constants(scene)
    x = pt.dvector("x")
    feats = steady_features(*[pt.exp(x[i]) for i in range(5)], c, xp=pt)
    out = pt.log(feats["hf_amplitude_m"]) + feats["hf_phase_rad"] + pt.log(feats["qs_force_N"])
    fg = pytensor.function([x], [out, pytensor.grad(out, x)])
    x0 = np.log([700.0, 2.4e-6, 230.0, 210.0, 0.125])
    _, g = fg(x0)
    h = 1e-6
    fd = np.array([(fg(x0 + h * e)[0] - fg(x0 - h * e)[0]) / (2 * h) for e in np.eye(5)])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-8)
    # the brush length cancels at fixed K = λE_b (identifiability finding)
    assert abs(g[1]) < 1e-8 * np.abs(g).max()


def test_consistent_series_strain_graph_equals_project_route(population):
    """``[cell] series_strain = "consistent"`` reaches the PyTensor route (NumPy and graph
    equal the project's route to 1e-10), and its features differ from the printed ones."""
    import dataclasses

    import pytensor
    import pytensor.tensor as pt

    scene, cell = population
    cons = dataclasses.replace(
        scene, cell=dataclasses.replace(scene.cell, series_strain="consistent")
    )
    ref = scene_features(cons, cell, "steady")
    c = steady_constants(cons)
    assert c.series_strain == "consistent"
    got = steady_features(*_args(cell), c)
    vs = [pt.dvector(n) for n in ("K", "lb", "e0", "e1", "a")]
    g = steady_features(*vs, c, xp=pt)
    f = pytensor.function(vs, list(g.values()))
    for k, v in zip(g, f(*_args(cell)), strict=True):
        for arr in (got[k], v):
            rel = np.max(np.abs(arr - ref[k]) / np.abs(ref[k]))
            assert rel <= 1e-10, (k, rel)
    printed = scene_features(scene, cell, "steady")
    assert np.max(np.abs(ref["qs_force_N"] / printed["qs_force_N"] - 1)) > 0.01


def test_check_stage_one_sees_tension():
    """A pulling ramp leaves stage 1 through −σ_ct (symmetric law; a scene's tensile ε_c
    of ∞ keeps it in stage 1), as the closed form's own stage history says."""
    import dataclasses
    import math

    base = load_scene("cervical")
    pull = base.with_protocol(velocity_m_per_s=-25e-9)
    K, lb, e0, e1, a = (np.array([v]) for v in (720.0, 2.4e-6, 230.0, 210.0, 0.125))
    eps, wide = np.array([0.003]), np.array([0.02])  # σ_c = 2.2 and 14 Pa; |σ| ≤ 6 Pa
    for sc in (pull, base):
        assert check_stage_one(K, lb, e0, e1, a, eps, steady_constants(sc)).all()
        assert not check_stage_one(K, lb, e0, e1, a, wide, steady_constants(sc)).any()
    asym = dataclasses.replace(
        pull, cell=dataclasses.replace(pull.cell, critical_brush_strain_tensile=math.inf)
    )
    assert not check_stage_one(K, lb, e0, e1, a, eps, steady_constants(asym)).any()
