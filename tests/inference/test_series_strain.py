"""Inference under ``[cell] series_strain = "consistent"`` (MODEL.md §3, Eq. 5 → 6).

Under "consistent" the brush compliance is 1/(λ C k_b l_v): the likelihood's K is
λ C k_b l_v, l_b leaves the single-stage features, and λE_b = K l_b/l_v. The prior of
log K, the exact conditional draw of (C, k_b, l_b) given K, the derived quantities and
the posterior's calibration are checked against that law.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from brushmap.inference.priors import make_prior, raw_from_z, z_from_raw
from brushmap.scene import load_scene


def consistent(scene):
    return dataclasses.replace(
        scene, cell=dataclasses.replace(scene.cell, series_strain="consistent")
    )


@pytest.mark.parametrize("kind", ["broad", "population"])
def test_prior_of_K_and_the_conditional_draws(kind):
    """log K = log λ + log l_v + log C + log k_b under the prior; the raw draws given K
    reproduce K exactly, and l_b is its prior (independent of K)."""
    base = load_scene("cervical")
    sc = consistent(base)
    prior = make_prior(sc, kind)
    printed = make_prior(base, kind)
    c = sc.cell
    for k in range(prior.n_components):
        mu = prior.brush_means[k]
        assert prior.means[k, 0] == pytest.approx(
            math.log(c.area_ratio) + math.log(c.cell_length_m) + mu[0] + mu[1], rel=1e-12
        )
        sd = prior.brush_sds[k]
        assert prior.sds[k, 0] == pytest.approx(math.hypot(sd[0], sd[1]), rel=1e-12)
        assert printed.means[k, 0] == pytest.approx(math.log(c.area_ratio) + mu.sum(), rel=1e-12)
    rng = np.random.default_rng(0)
    z = prior.sample_z(100_000, rng)
    raw = raw_from_z(z, prior, rng)
    cls = raw.pop("class_index")
    np.testing.assert_allclose(z_from_raw(raw, prior), z, atol=1e-10)
    K = c.area_ratio * raw["brush_density_per_m2"] * raw["brush_stiffness_N_per_m"]
    np.testing.assert_allclose(np.log(K * c.cell_length_m), z[:, 0], atol=1e-10)
    llb = np.log(raw["brush_length_m"])
    for k in range(prior.n_components):
        m = cls == k
        assert abs(np.corrcoef(llb[m], z[m, 0])[0, 1]) < 0.02  # l_b: not informed by K
        assert abs(llb[m].std() - prior.brush_sds[k, 2]) < 0.01
        assert abs(llb[m].mean() - prior.brush_means[k, 2]) < 0.01
    # the printed law couples l_b to K
    zp = printed.sample_z(100_000, rng)
    rp = raw_from_z(zp, printed, rng)
    assert np.corrcoef(np.log(rp["brush_length_m"]), zp[:, 0])[0, 1] > 0.3


def test_derived_quantities_follow_the_law():
    from brushmap.forward.cell import operators, storage_loss_modulus_Pa
    from brushmap.inference.posterior import scene_derived_quantities

    sc = consistent(load_scene("cervical"))
    raw = {
        "brush_density_per_m2": np.array([300e12]),
        "brush_stiffness_N_per_m": np.array([0.01]),
        "brush_length_m": np.array([2.4e-6]),
        "e0_Pa": np.array([230.0]),
        "e1_Pa": np.array([210.0]),
        "alpha_per_s": np.array([0.125]),
    }
    d = scene_derived_quantities(raw, sc)
    lamEb = 1e-4 * 300e12 * 0.01 * 2.4e-6
    K = 1e-4 * 300e12 * 0.01 * 8e-6
    assert d["effective_brush_modulus_Pa"][0] == pytest.approx(lamEb, rel=1e-12)
    assert d["series_brush_modulus_Pa"][0] == pytest.approx(K, rel=1e-12)
    assert d["glassy_series_modulus_Pa"][0] == pytest.approx(K * 440 / (K + 440), rel=1e-12)
    p1, q0, q1 = operators(K, 230.0, 210.0, 0.125, 2.4e-6, 8e-6)
    Es, _ = storage_loss_modulus_Pa(2 * np.pi * 100, p1, q0, q1)
    assert d["storage_modulus_Pa"][0] == pytest.approx(float(np.ravel(Es)[0]), rel=1e-12)


@pytest.mark.slow
def test_posterior_coverage_under_the_consistent_law():
    """100 synthetic cells of a consistent scene (broad prior, features from the forward
    route under the same law): the 90 % HDIs of the informed quantities — the glassy
    series modulus g and K = λ C k_b l_v — and of every other quantity hold the truth in
    0.80–0.97 of the cells (binomial sd 0.03 at 0.9)."""
    from brushmap.inference.calibration import calibrate
    from brushmap.inference.sampling import SamplerSettings

    sc = consistent(load_scene("cervical"))
    summary, cov, _ = calibrate(sc, "broad", 100, seed=4, settings=SamplerSettings.make(draws=500))
    assert summary["glassy_series_modulus_Pa_contraction"].median() > 0.9  # informed
    assert summary["brush_length_m_contraction"].abs().median() < 0.1  # its prior
    for q in ("glassy_series_modulus_Pa", "series_brush_modulus_Pa", "brush_length_m"):
        assert 0.80 <= cov[q] <= 0.97, (q, cov[q])
    bad = {q: c for q, c in cov.items() if not 0.80 <= c <= 0.97}
    assert not bad, bad
