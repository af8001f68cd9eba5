"""Synthetic populations (brushmap.data.synthetic.population) against MODEL.md §7.

Statistics are checked against the numbers of MODEL.md §7 / paper §4.2 written out
here (not read from the scene), with Monte Carlo tolerances from the sampling
distributions: log-moments of log-normals, the sample mean and sd of the
moment-matched e0/e1 (230 ± 150 Pa, 210 ± 130 Pa), class fractions vs the prior
(binomial), noise residuals vs the stated noise model.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from brushmap.data.output.schema import validate_table
from brushmap.data.synthetic.population import make_population, sample_parameters
from brushmap.scene import load_scene

N = 40_000
#: (class, column) -> (median, sigma_log), MODEL.md §7 / paper §4.2
LOGNORMAL = {
    ("normal", "brush_density_per_m2"): (300e12, 0.25),
    ("normal", "brush_length_m"): (2.4e-6, 0.25),
    ("normal", "brush_stiffness_N_per_m"): (0.01, 0.25),
    ("normal", "alpha_per_s"): (0.125, 0.25),
    ("cancer", "brush_density_per_m2"): (180e12, 0.25),
    ("cancer", "brush_length_m"): (2.6e-6, 0.25),
    ("cancer", "short_brush_density_per_m2"): (640e12, 0.25),
    ("cancer", "short_brush_length_m"): (0.45e-6, 0.25),
    ("cancer", "brush_stiffness_N_per_m"): (0.01, 0.25),
    ("cancer", "alpha_per_s"): (0.125, 0.25),
}
#: JJ012 intracellular moduli, mean ± sd (MODEL.md §7)
MEAN_SD = {"e0_Pa": (230.0, 150.0), "e1_Pa": (210.0, 130.0)}


@pytest.fixture(scope="module")
def scene():
    return load_scene("cervical")


@pytest.fixture(scope="module")
def pop(scene) -> pd.DataFrame:
    return make_population(scene, N, seed=11)


@pytest.fixture(scope="module")
def clean(scene) -> pd.DataFrame:
    return make_population(scene, N, seed=11, noisy=False)


def test_columns_named_by_the_issue(pop: pd.DataFrame, scene) -> None:
    required = {
        "cell_id",
        "label",
        "brush_density_per_m2",
        "brush_stiffness_N_per_m",
        "brush_length_m",
        "short_brush_density_per_m2",
        "short_brush_length_m",
        "area_ratio",
        "cell_length_m",
        "e0_Pa",
        "e1_Pa",
        "alpha_per_s",
        "brush_modulus_Pa",
        "effective_brush_modulus_Pa",
        "qs_force_N",
        "hf_amplitude_m",
        "hf_phase_rad",
        "lf_amplitude_m",
        "peak_interval_Hz",
    }
    assert required <= set(pop.columns)
    assert set(scene.features) <= set(pop.columns)
    assert set(pop["label"]) == {"normal", "cancer"}
    assert (pop["cell_id"].to_numpy() == np.arange(N)).all()
    validate_table(pop, "pop", kind="population")


def test_class_fractions_match_priors(pop: pd.DataFrame) -> None:
    k = int((pop["label"] == "cancer").sum())
    p = 0.5
    assert abs(k / N - p) < 4 * math.sqrt(p * (1 - p) / N)


@pytest.mark.parametrize(("label", "column"), list(LOGNORMAL))
def test_log_moments_per_class(pop: pd.DataFrame, label: str, column: str) -> None:
    med, sig = LOGNORMAL[(label, column)]
    v = np.log(pop.loc[pop["label"] == label, column].to_numpy())
    n = v.size
    assert abs(v.mean() - math.log(med)) < 4 * sig / math.sqrt(n)
    # sd of the sample sd of a normal: sig / sqrt(2 (n - 1))
    assert abs(v.std(ddof=1) - sig) < 4 * sig / math.sqrt(2 * (n - 1))


@pytest.mark.parametrize("column", list(MEAN_SD))
@pytest.mark.parametrize("label", ["normal", "cancer"])
def test_intracellular_mean_and_sd(pop: pd.DataFrame, label: str, column: str) -> None:
    mean, sd = MEAN_SD[column]
    v = pop.loc[pop["label"] == label, column].to_numpy()
    n = v.size
    assert abs(v.mean() - mean) < 4 * sd / math.sqrt(n)
    # log-normal with this mean and sd: excess kurtosis from sigma² = log(1 + cv²)
    s2 = math.log1p((sd / mean) ** 2)
    kurt = math.exp(4 * s2) + 2 * math.exp(3 * s2) + 3 * math.exp(2 * s2) - 6
    se_sd = sd * math.sqrt((kurt + 2) / (4 * n))
    assert abs(v.std(ddof=1) - sd) < 5 * se_sd
    assert (v > 0).all()


def test_fixed_parameters_and_single_brush_of_normal_cells(pop: pd.DataFrame) -> None:
    assert (pop["area_ratio"] == 1e-4).all()
    assert (pop["cell_length_m"] == 8e-6).all()
    normal = pop[pop["label"] == "normal"]
    assert (normal["short_brush_density_per_m2"] == 0).all()
    assert "brush_stiffness_stage2_N_per_m" not in pop.columns


def test_derived_moduli_follow_eq1_and_eq4(pop: pd.DataFrame) -> None:
    eb = pop["brush_density_per_m2"] * pop["brush_stiffness_N_per_m"] * pop["brush_length_m"]
    np.testing.assert_allclose(pop["brush_modulus_Pa"], eb, rtol=1e-12)
    np.testing.assert_allclose(
        pop["effective_brush_modulus_Pa"], pop["area_ratio"] * eb, rtol=1e-12
    )
    # normal cells: E_b = 300e12 · 0.01 · 2.4e-6 = 7.2e6 Pa at the medians
    med = np.median(pop.loc[pop["label"] == "normal", "brush_modulus_Pa"])
    assert med == pytest.approx(7.2e6, rel=0.02)


def test_noise_residuals_follow_the_noise_model(pop: pd.DataFrame, clean: pd.DataFrame) -> None:
    # same seed: same cells with and without noise
    pd.testing.assert_series_equal(pop["e0_Pa"], clean["e0_Pa"])
    for col, floor in (("qs_force_N", 1e-14), ("hf_amplitude_m", 1.5e-12)):
        x = clean[col].to_numpy()
        sd = np.sqrt((0.02 * x) ** 2 + floor**2)
        # an amplitude is the modulus of a complex measurement (MODEL.md §7): Rice
        # distributed, mean A + σ_A²/2A + O(σ_A⁴/A³) (A/σ_A > 14 for these cells)
        mean = x + floor**2 / (2 * x) if "amplitude" in col else x
        z = (pop[col].to_numpy() - mean) / sd
        assert abs(z.mean()) < 4 / math.sqrt(N)
        assert abs(z.std() - 1) < 4 / math.sqrt(2 * N)
    # MODEL.md §7 revised: the phase sd grows as σ_A / A of its HF component
    a = clean["hf_amplitude_m"].to_numpy()
    sd_phase = np.sqrt((1.5e-12 / a) ** 2 + 1e-3**2)
    for col, sd in (("hf_phase_rad", sd_phase), ("peak_interval_Hz", 0.125)):
        z = (pop[col].to_numpy() - clean[col].to_numpy()) / sd
        assert abs(z.std() - 1) < 4 / math.sqrt(2 * N)


def test_noisy_amplitudes_are_magnitudes_and_phases_wrapped(pop: pd.DataFrame) -> None:
    assert (pop["lf_amplitude_m"] >= 0).all()
    assert (pop["hf_amplitude_m"] >= 0).all()
    assert ((pop["hf_phase_rad"] > -math.pi) & (pop["hf_phase_rad"] <= math.pi)).all()
    # lf_amplitude_m (~1e-15 m) is buried in the 1.5e-12 m floor: half-normal noise
    assert np.mean(pop["lf_amplitude_m"]) == pytest.approx(1.5e-12 * math.sqrt(2 / math.pi), 0.03)


def test_cancer_cells_have_lower_force_and_hf_amplitude(clean: pd.DataFrame) -> None:
    """MODEL.md §8: fewer brushes give lower force and HF amplitude."""
    g = clean.groupby("label")[["qs_force_N", "hf_amplitude_m"]].median()
    assert (g.loc["cancer"] < g.loc["normal"]).all()


def test_same_seed_same_table_other_seed_other_table(scene) -> None:
    a = make_population(scene, 500, seed=5)
    pd.testing.assert_frame_equal(a, make_population(scene, 500, seed=5))
    b = make_population(scene, 500, seed=6)
    assert not np.allclose(a["qs_force_N"], b["qs_force_N"], rtol=1e-3, atol=0)


def test_user_toml_overrides_priors_distributions_and_noise(tmp_path: Path) -> None:
    toml = """
name = "custom"
[protocol]
kind = "force-clamp"
[noise]
relative = 0.0
force_N = 0.0
amplitude_m = 0.0
phase_rad = 0.0
frequency_Hz = 0.0
[population.normal]
prior = 0.8
brush_density_per_m2 = { median = 500e12, sigma_log = 0.1 }
[population.cancer]
prior = 0.2
brush_density_per_m2 = { median = 100e12, sigma_log = 0.1 }
brush_stiffness_stage2_N_per_m = 0.03
critical_brush_strain = 0.5
"""
    path = tmp_path / "custom.toml"
    path.write_text(toml)
    scene = load_scene(path)
    n = 20_000
    df = make_population(scene, n, seed=1)
    k = int((df["label"] == "cancer").sum())
    assert abs(k / n - 0.2) < 4 * math.sqrt(0.2 * 0.8 / n)
    c = df.loc[df["label"] == "cancer", "brush_density_per_m2"]
    assert abs(np.log(c).mean() - math.log(100e12)) < 4 * 0.1 / math.sqrt(c.size)
    # generic two-stage law for one class: the other is single-stage (k_b2 = k_b)
    normal = df[df["label"] == "normal"]
    np.testing.assert_array_equal(
        normal["brush_stiffness_stage2_N_per_m"], normal["brush_stiffness_N_per_m"]
    )
    assert np.isinf(normal["critical_brush_strain"]).all()
    assert (df.loc[df["label"] == "cancer", "brush_stiffness_stage2_N_per_m"] == 0.03).all()
    # zero noise: identical to the noise-free features
    clean = make_population(scene, n, seed=1, noisy=False)
    np.testing.assert_allclose(df["qs_force_N"], clean["qs_force_N"], rtol=0, atol=0)


def test_sample_parameters_with_fixed_labels(scene) -> None:
    labels = np.array(["cancer", "normal"] * 500)
    df = sample_parameters(scene, labels.size, np.random.default_rng(0), labels=labels)
    assert (df["label"].to_numpy() == labels).all()
    assert (df.loc[df["label"] == "cancer", "short_brush_density_per_m2"] > 0).all()
    with pytest.raises(ValueError, match="'tumour' is not a class"):
        sample_parameters(scene, 2, np.random.default_rng(0), labels=np.array(["tumour"] * 2))


@pytest.mark.parametrize("bad", [0, -3, 2.5])
def test_bad_n_is_rejected(scene, bad) -> None:
    with pytest.raises(ValueError, match="n = "):
        make_population(scene, bad, seed=0)


def test_scene_without_populations_is_an_error() -> None:
    with pytest.raises(ValueError, match="no \\[population"):
        make_population(load_scene("force-clamp"), 10, seed=0)
