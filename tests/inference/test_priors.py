"""Prior coordinates, their Jacobian, and the priors against the scene file."""

from __future__ import annotations

import math

import numpy as np

from brushmap.inference.priors import (
    latent_from_raw,
    latent_from_y,
    make_prior,
    raw_from_latent,
    y_from_latent,
)
from brushmap.scene import load_scene


def test_coordinates_round_trip_and_jacobian():
    scene = load_scene("cervical")
    prior = make_prior(scene, "broad")
    rng = np.random.default_rng(0)
    y = prior.sample_latent(500, rng)
    w = latent_from_y(y)
    y2, logdet = y_from_latent(w)
    np.testing.assert_allclose(y2, y, atol=1e-10)
    raw = raw_from_latent(y, prior.log_area_ratio)
    np.testing.assert_allclose(latent_from_raw(raw, prior.log_area_ratio), y, atol=1e-10)
    K = raw["brush_density_per_m2"] * raw["brush_stiffness_N_per_m"] * raw["brush_length_m"]
    np.testing.assert_allclose(np.log(1e-4 * K), y[:, 0], rtol=1e-12)
    h = 1e-6
    for i in range(5):
        J = np.array(
            [
                (y_from_latent(w[i] + h * e)[0] - y_from_latent(w[i] - h * e)[0]) / (2 * h)
                for e in np.eye(6)
            ]
        )
        assert abs(math.log(abs(np.linalg.det(J))) - logdet[i]) < 1e-5


def test_priors_match_scene_values():
    scene = load_scene("cervical")
    rng = np.random.default_rng(1)
    broad = make_prior(scene, "broad").sample_raw(200_000, rng)
    # e0 = 230 ± 150 Pa (moment-matched log-normal, cervical.toml)
    assert abs(broad["e0_Pa"].mean() - 230) < 3 and abs(broad["e0_Pa"].std() - 150) < 5
    assert abs(np.median(broad["brush_length_m"]) / 2.4e-6 - 1) < 0.01
    assert abs(np.log(broad["brush_density_per_m2"]).std() - 1.0) < 0.01
    pop = make_prior(scene, "population").sample_raw(200_000, rng)
    # mixture of normal (300/µm², 2.4 µm) and cancer long brush (180/µm², 2.6 µm), 50/50
    ld = np.log(pop["brush_density_per_m2"])
    assert abs(ld.mean() - 0.5 * (math.log(300e12) + math.log(180e12))) < 0.01
    assert abs(np.log(pop["brush_stiffness_N_per_m"]).std() - 0.25) < 0.005
