"""Model coordinates z, sampler coordinates ψ, their Jacobian, the raw-parameter
conditionals and the priors against the scene file."""

from __future__ import annotations

import math

import numpy as np

from brushmap.inference.priors import (
    class_log_prob,
    make_prior,
    psi_from_z,
    raw_from_z,
    z_from_psi,
    z_from_raw,
)
from brushmap.inference.steady_pt import series_moduli
from brushmap.scene import load_scene


def test_coordinates_round_trip_and_unit_jacobian():
    scene = load_scene("cervical")
    for kind in ("broad", "population"):
        prior = make_prior(scene, kind)
        rng = np.random.default_rng(0)
        z = prior.sample_z(500, rng)
        psi = psi_from_z(z)
        z2, logdet, (a, g, ai) = z_from_psi(psi)
        np.testing.assert_allclose(z2, z, atol=1e-10)
        K, e0, e1, al = np.exp(z).T
        for got, ref in zip((a, g, ai), series_moduli(K, e0, e1, al), strict=True):
            np.testing.assert_allclose(got, ref, rtol=1e-10)
        h = 1e-6
        for i in range(5):
            J = np.array(
                [
                    (z_from_psi(psi[i] + h * e)[0] - z_from_psi(psi[i] - h * e)[0]) / (2 * h)
                    for e in np.eye(4)
                ]
            )
            assert abs(math.log(abs(np.linalg.det(J))) - logdet[i]) < 1e-5
        np.testing.assert_allclose(logdet, 0.0, atol=1e-12)  # volume preserving


def test_raw_conditional_is_exact_given_K():
    """Raw draws reproduce log K exactly, and prior → z → raw reproduces the prior."""
    scene = load_scene("cervical")
    rng = np.random.default_rng(2)
    for kind in ("broad", "population"):
        prior = make_prior(scene, kind)
        z = prior.sample_z(200_000, rng)
        raw = raw_from_z(z, prior, rng)
        raw.pop("class_index")
        np.testing.assert_allclose(z_from_raw(raw, prior.log_area_ratio), z, atol=1e-10)
        # marginal of the raw draws = the prior of the raw parameters
        lc = np.log(raw["brush_density_per_m2"])
        lk = np.log(raw["brush_stiffness_N_per_m"])
        if kind == "broad":
            assert abs(lc.std() - 1.0) < 0.01 and abs(np.corrcoef(lc, lk)[0, 1]) < 0.01
        else:
            assert abs(lk.std() - 0.25) < 0.005
            mc = 0.5 * (math.log(300e12) + math.log(180e12))
            assert abs(lc.mean() - mc) < 0.01


def test_class_posterior():
    scene = load_scene("cervical")
    prior = make_prior(scene, "population")
    z = prior.means.copy()
    lp = class_log_prob(z, prior)
    np.testing.assert_allclose(np.exp(lp).sum(axis=-1), 1.0)
    # at the normal class mean the normal class is more probable, and vice versa
    assert lp[0, 0] > lp[0, 1] and lp[1, 1] > lp[1, 0]


def test_priors_match_scene_values():
    scene = load_scene("cervical")
    rng = np.random.default_rng(1)
    broad = make_prior(scene, "broad").sample_raw(200_000, rng)
    # e0 = 230 ± 150 Pa (moment-matched log-normal, cervical.toml)
    assert abs(broad["e0_Pa"].mean() - 230) < 3 and abs(broad["e0_Pa"].std() - 150) < 5
    assert abs(np.median(broad["brush_length_m"]) / 2.4e-6 - 1) < 0.01
    assert abs(np.log(broad["brush_density_per_m2"]).std() - 1.0) < 0.01
    pop = make_prior(scene, "population").sample_raw(200_000, rng)
    ld = np.log(pop["brush_density_per_m2"])
    assert abs(ld.mean() - 0.5 * (math.log(300e12) + math.log(180e12))) < 0.01
    assert abs(np.log(pop["brush_stiffness_N_per_m"]).std() - 0.25) < 0.005
