"""The one noise model for amplitude and phase (MODEL.md §7 revised)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from brushmap.data.synthetic.noise import (
    PHASE_SD_MAX_RAD,
    add_feature_noise,
    amplitude_partner,
    feature_noise_sd,
    noise_floor,
    phase_partner,
    with_partners,
)
from brushmap.data.synthetic.population import make_population
from brushmap.forward.features import wrap_phase
from brushmap.scene import Noise, load_scene


def test_partners():
    assert amplitude_partner("hf_phase_rad") == "hf_amplitude_m"
    assert amplitude_partner("hf_phase_100Hz_rad") == "hf_amplitude_100Hz_m"
    assert amplitude_partner("hf_phase_0p5Hz_rad") == "hf_amplitude_0p5Hz_m"
    assert amplitude_partner("qs_force_N") is None
    assert phase_partner("hf_amplitude_40Hz_m") == "hf_phase_40Hz_rad"
    assert phase_partner("lf_amplitude_m") is None
    assert with_partners(["hf_phase_rad", "qs_force_N"]) == [
        "hf_phase_rad",
        "qs_force_N",
        "hf_amplitude_m",
    ]


def test_sd_formulas_match_model_md():
    """sd(A) = √(σ_A² + (rA)²), sd(φ) = √((σ_A/A)² + σ_φ0²): ≈ 0.025 rad at 60 pm."""
    nz = Noise()
    a = np.array([60e-12, 1e-9])
    sd_a = feature_noise_sd("hf_amplitude_m", a, nz)
    np.testing.assert_allclose(sd_a, np.sqrt(1.5e-12**2 + (0.02 * a) ** 2), rtol=1e-15)
    sd_p = feature_noise_sd("hf_phase_rad", None, nz, {"hf_amplitude_m": a})
    np.testing.assert_allclose(sd_p, np.sqrt((1.5e-12 / a) ** 2 + 1e-6), rtol=1e-15)
    assert 0.024 < sd_p[0] < 0.026
    # no amplitude: no information, capped at the sd of a uniform phase
    cap = feature_noise_sd("hf_phase_rad", None, nz, {"hf_amplitude_m": np.array([0.0, 1e-16])})
    np.testing.assert_allclose(cap, PHASE_SD_MAX_RAD)
    assert math.isclose(PHASE_SD_MAX_RAD, np.std(np.linspace(-np.pi, np.pi, 200001)), rel_tol=1e-4)
    # forces: relative + floor; frequencies: floor only
    np.testing.assert_allclose(
        feature_noise_sd("qs_force_N", np.array([1e-12]), nz), math.hypot(2e-14, 1e-14)
    )
    np.testing.assert_allclose(feature_noise_sd("peak_interval_Hz", np.array([100.0]), nz), 0.125)
    assert noise_floor("hf_phase_rad", nz) == 1e-3


def test_phase_without_amplitude_is_an_error():
    with pytest.raises(KeyError, match="hf_amplitude_m"):
        feature_noise_sd("hf_phase_rad", np.zeros(1), Noise())
    with pytest.raises(KeyError, match="hf_amplitude_m"):
        add_feature_noise({"hf_phase_rad": np.zeros(3)}, Noise(), np.random.default_rng(0))


def test_draws_have_the_stated_sd_and_are_reproducible():
    """Monte Carlo of the complex measurement against the closed-form sds."""
    n = 200_000
    a = np.full(n, 60e-12)
    phi = np.full(n, 3.1)  # near the branch cut: wrapping must be right
    feats = {"hf_amplitude_m": a, "hf_phase_rad": phi, "qs_force_N": np.full(n, 2e-12)}
    y = add_feature_noise(feats, Noise(), np.random.default_rng(1))
    y2 = add_feature_noise(feats, Noise(), np.random.default_rng(1))
    for k in feats:
        np.testing.assert_array_equal(y[k], y2[k])
    assert list(y) == list(feats)
    sd_a = feature_noise_sd("hf_amplitude_m", a[:1], Noise())[0]
    sd_p = feature_noise_sd("hf_phase_rad", None, Noise(), {"hf_amplitude_m": a[:1]})[0]
    assert np.std(y["hf_amplitude_m"] - a) / sd_a == pytest.approx(1.0, abs=0.01)
    res = wrap_phase(y["hf_phase_rad"] - phi)
    assert np.std(res) / sd_p == pytest.approx(1.0, abs=0.01)
    assert np.all((y["hf_phase_rad"] > -np.pi) & (y["hf_phase_rad"] <= np.pi))
    # radial and tangential errors are independent
    assert abs(np.corrcoef(y["hf_amplitude_m"] - a, res)[0, 1]) < 0.01
    sd_f = feature_noise_sd("qs_force_N", np.array([2e-12]), Noise())[0]
    assert np.std(y["qs_force_N"] - 2e-12) / sd_f == pytest.approx(1.0, abs=0.01)


def test_population_phase_residuals_standardised_by_the_revised_sd():
    """Issue 14 §2: over ≥ 2000 population cells, phase residual / revised sd has sd ≈ 1."""
    scene = load_scene("cervical")
    noisy = make_population(scene, 4000, seed=3)
    clean = make_population(scene, 4000, seed=3, noisy=False)
    a = clean["hf_amplitude_m"].to_numpy()
    sd = feature_noise_sd("hf_phase_rad", None, scene.noise, {"hf_amplitude_m": a})
    r = wrap_phase(noisy["hf_phase_rad"].to_numpy() - clean["hf_phase_rad"].to_numpy()) / sd
    assert np.std(r) == pytest.approx(1.0, abs=0.04)
    # and it is not the old 1e-3 rad floor: the revised sd is ~25x larger here
    assert np.median(sd) > 10 * scene.noise.phase_rad
