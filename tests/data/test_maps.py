"""Simulated maps (brushmap.data.synthetic.maps).

Independent references: the Gaussian correlation function the field is defined to
have, the bivariate-normal orthant probability for how often two neighbouring
pixels of a thresholded field disagree (scipy), the population medians of MODEL.md
§7, and the forward model evaluated on the map's own ground truth.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from scipy.stats import multivariate_normal, norm

from brushmap.data.output.io import read_netcdf, write_netcdf
from brushmap.data.output.schema import feature_names, validate_map
from brushmap.data.synthetic.maps import cancer_mask, parse_shape, simulate_map, smooth_random_field
from brushmap.data.synthetic.params import cell_params_from_table
from brushmap.forward.features import scene_features
from brushmap.scene import load_scene

SHAPE = (64, 64)


@pytest.fixture(scope="module")
def scene():
    return load_scene("cervical")


@pytest.fixture(scope="module")
def ds(scene) -> xr.Dataset:
    return simulate_map(scene, SHAPE, seed=7)


def _corr(fields: list[np.ndarray], lag: int) -> float:
    a = np.concatenate([f[:, :-lag].ravel() for f in fields])
    b = np.concatenate([f[:, lag:].ravel() for f in fields])
    return float(np.mean(a * b))  # unit variance, zero mean by construction


@pytest.mark.parametrize("ell", [2.0, 4.0])
def test_field_has_unit_variance_and_gaussian_correlation(ell: float) -> None:
    rng = np.random.default_rng(0)
    fields = [smooth_random_field((96, 96), ell, rng) for _ in range(30)]
    allv = np.concatenate([f.ravel() for f in fields])
    assert allv.var() == pytest.approx(1.0, abs=0.05)
    for lag in (1, int(ell), int(2 * ell)):
        assert _corr(fields, lag) == pytest.approx(math.exp(-(lag**2) / (2 * ell**2)), abs=0.04)


def test_zero_correlation_is_white_noise() -> None:
    rng = np.random.default_rng(1)
    f = [smooth_random_field((64, 64), 0.0, rng) for _ in range(10)]
    assert abs(_corr(f, 1)) < 0.03


@pytest.mark.parametrize(("fraction", "ell"), [(0.3, 3.0), (0.5, 1.5)])
def test_neighbour_disagreement_matches_thresholded_gaussian(fraction: float, ell: float) -> None:
    rng = np.random.default_rng(2)
    masks = [cancer_mask((128, 128), fraction, ell, rng) for _ in range(12)]
    dis = np.mean([np.mean(m[:, 1:] != m[:, :-1]) for m in masks])
    rho = math.exp(-1 / (2 * ell**2))
    t = norm.ppf(1 - fraction)
    both = multivariate_normal([0, 0], [[1, rho], [rho, 1]]).cdf([-t, -t])
    expected = 2 * (fraction - both)
    assert dis == pytest.approx(expected, rel=0.15)
    assert dis < 0.5 * 2 * fraction * (1 - fraction)  # far from independent pixels


@pytest.mark.parametrize("fraction", [0.0, 0.3, 1.0])
def test_cancer_count_is_exact(fraction: float) -> None:
    m = cancer_mask((33, 47), fraction, 5.0, np.random.default_rng(3))
    assert m.sum() == round(fraction * 33 * 47)


def test_map_layout_truth_and_attributes(ds: xr.Dataset, scene) -> None:
    assert ds.sizes == {"y": 64, "x": 64}
    assert (ds["y"].values == np.arange(64)).all() and (ds["x"].values == np.arange(64)).all()
    assert ds.attrs["kind"] == "simulated"
    assert ds.attrs["seed"] == 7
    assert ds.attrs["brushmap_version"]
    assert ds.attrs["channels"].split(",") == list(scene.features)
    assert feature_names(ds.data_vars) == list(scene.features)
    for name in scene.features:
        assert ds[name].dims == ("y", "x") and ds[name].attrs["units"]
    assert ds["qs_force_N"].attrs["units"] == "N" and ds["hf_phase_rad"].attrs["units"] == "rad"
    assert ds["is_cancer"].dtype == np.int8
    assert ((ds["label"] == "cancer") == (ds["is_cancer"] == 1)).all()
    assert int(ds["is_cancer"].sum()) == round(0.3 * 64 * 64)
    # truth: every parameter with the true_ prefix, none of them a feature
    for p in ("brush_density_per_m2", "area_ratio", "cell_length_m", "e0_Pa", "brush_modulus_Pa"):
        assert "true_" + p in ds and p not in ds
    validate_map(ds, "map")


def test_truth_follows_the_class_populations(ds: xr.Dataset) -> None:
    cancer = ds["is_cancer"].values == 1
    short = ds["true_short_brush_density_per_m2"].values
    assert (short[cancer] > 0).all() and (short[~cancer] == 0).all()
    for sel, med in ((cancer, 180e12), (~cancer, 300e12)):
        v = np.log(ds["true_brush_density_per_m2"].values[sel])
        assert abs(v.mean() - math.log(med)) < 4 * 0.25 / math.sqrt(v.size)


def test_noise_free_features_are_the_forward_model_of_the_truth(scene) -> None:
    ds = simulate_map(scene, (12, 20), seed=3, noisy=False)
    table = {
        n[5:]: ds[n].values.ravel()
        for n in ds.data_vars
        if n.startswith("true_") and "modulus" not in n
    }
    cell = cell_params_from_table(table, scene.cell)
    feats = scene_features(scene, cell)
    for k, v in feats.items():
        np.testing.assert_array_equal(ds[k].values.ravel(), v)
    # the regions are coherent in the features too: cancer pixels have lower HF amplitude
    hf = ds["hf_amplitude_m"].values
    c = ds["is_cancer"].values == 1
    assert np.median(hf[c]) < np.median(hf[~c])


def test_netcdf_round_trip_is_identical(tmp_path: Path, scene) -> None:
    ds = simulate_map(scene, (9, 13), seed=4, pixel_size_m=2e-6)
    path = tmp_path / "map.nc"
    write_netcdf(ds, path)
    back = read_netcdf(path)
    xr.testing.assert_identical(back, ds)
    assert back["is_cancer"].dtype == np.int8
    assert back["label"].values[0, 0] in ("normal", "cancer")
    assert back.attrs["scene"] == ds.attrs["scene"]
    assert float(back["x_m"][0, 3]) == pytest.approx(6e-6)
    validate_map(back, str(path))


def test_stored_scene_and_seed_reproduce_the_map(tmp_path: Path, ds: xr.Dataset) -> None:
    path = tmp_path / "stored.toml"
    path.write_text(ds.attrs["scene"])
    again = simulate_map(load_scene(path), SHAPE, seed=int(ds.attrs["seed"]))
    for name in ds.data_vars:
        np.testing.assert_array_equal(again[name].values, ds[name].values)


def test_seed_changes_the_map(scene, ds: xr.Dataset) -> None:
    other = simulate_map(scene, SHAPE, seed=8)
    assert (other["is_cancer"].values != ds["is_cancer"].values).any()


def test_scene_map_settings_are_used(tmp_path: Path) -> None:
    text = load_scene("cervical")
    from brushmap.scene import scene_to_toml

    toml = scene_to_toml(text).replace("cancer_fraction = 0.3", "cancer_fraction = 0.5")
    toml = toml.replace("correlation_px = 6.0", "correlation_px = 0.0")
    path = tmp_path / "half.toml"
    path.write_text(toml)
    ds = simulate_map(load_scene(path), (64, 64), seed=1)
    m = ds["is_cancer"].values.astype(bool)
    assert m.sum() == 2048
    # independent pixels: neighbours disagree with probability 2 f (1 - f) = 0.5
    assert np.mean(m[:, 1:] != m[:, :-1]) == pytest.approx(0.5, abs=0.03)


@pytest.mark.parametrize(
    ("text", "shape"), [("64x64", (64, 64)), ("3X5", (3, 5)), (" 1 x 2 ", (1, 2))]
)
def test_parse_shape(text: str, shape: tuple[int, int]) -> None:
    assert parse_shape(text) == shape


@pytest.mark.parametrize("text", ["64", "64x", "x64", "0x4", "-1x4", "4x4x4", "ax4", "1.5x2"])
def test_parse_shape_rejects_naming_the_parameter(text: str) -> None:
    """The library names its parameter (the CLI names --shape:
    test_simulate_map_bad_shape_names_the_flag)."""
    with pytest.raises(ValueError, match=r"^shape ") as err:
        parse_shape(text)
    assert "--" not in str(err.value)


def test_scene_without_cancer_class_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no \\[population"):
        simulate_map(load_scene("force-clamp"), (4, 4), seed=0)
    path = tmp_path / "ab.toml"
    path.write_text("[population.a]\nprior = 0.5\n[population.b]\nprior = 0.5\n")
    with pytest.raises(ValueError, match="population.cancer"):
        simulate_map(load_scene(path), (4, 4), seed=0)
