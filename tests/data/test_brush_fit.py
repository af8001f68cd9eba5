"""The steric brush fit (brushmap.data.afm.brush_fit, MODEL.md §13, issue 24).

Independent sources: the true parameters of curves simulated by the series balance
(:mod:`brushmap.forward.steric`, itself checked against brentq); the Hertz body alone
(no brush: the count must be 0); the standard errors against the scatter of the fits.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from brushmap.cli import main
from brushmap.data.afm import brush_fit as bf
from brushmap.data.output.schema import validate_table
from brushmap.data.synthetic.population import make_population, sample_parameters
from brushmap.scene import load_scene, loads_scene

ROOT = Path(__file__).resolve().parents[2]
SCENE = ROOT / "benchmarks" / "steric_cervical.toml"
AFM_DIR = ROOT.parent / "shared" / "data" / "afm"
MAP = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"


@pytest.fixture(scope="module")
def scene():
    return load_scene(str(SCENE))


def _curves(scene, L, N, E, seed=0):
    rng = np.random.default_rng(seed)
    return bf.simulate_brush_curves(scene, E, L, N, rng)


def test_recovery_across_the_populations(scene):
    df = sample_parameters(scene, 80, np.random.default_rng(11))
    fit = bf.simulate_brush_features(scene, df, np.random.default_rng(12))
    v = fit.values
    cancer = (df["label"] == "cancer").to_numpy()
    E = (df["e0_Pa"] + df["e1_Pa"]).to_numpy()
    rel_L = np.abs(v["steric_brush_length_m"] / df["brush_length_m"] - 1)
    rel_N = np.abs(v["steric_brush_density_per_m2"] / df["brush_density_per_m2"] - 1)
    rel_E = np.abs(v["steric_youngs_modulus_Pa"] / E - 1)
    assert np.mean(rel_L < 0.15) >= 0.9
    assert np.mean(rel_N < 0.35) >= 0.85
    assert np.mean(rel_E < 0.20) >= 0.8
    # the normal cells carry one brush; the cancerous cells' short brush is found in a
    # good share of them (it only acts at the largest forces), never a brush too many
    count = v["brush_count"]
    assert np.mean(count[~cancer] == 1) >= 0.9
    assert np.mean(count[cancer] == 2) >= 0.3
    assert not np.any(count == 0)
    # standard errors: the error of L lies within 3 SE for most curves
    z = np.abs(v["steric_brush_length_m"] - df["brush_length_m"]) / v["steric_brush_length_se_m"]
    assert np.mean(z[~cancer] < 3) >= 0.8
    # the short brush of cells whose count is 2
    two = cancer & (count == 2)
    rel_s = np.abs(v["steric_short_brush_length_m"][two] / df["short_brush_length_m"][two] - 1)
    assert np.median(rel_s) < 0.3
    assert np.all(v["steric_short_brush_length_m"][count == 1] == 0)


def test_no_brush_gives_count_zero(scene):
    E = np.full(12, 800.0)
    batch = _curves(scene, np.zeros((12, 2)), np.zeros((12, 2)), E, seed=3)
    fit = bf.fit_brush_curves(batch, bf.body_from_scene(scene))
    assert np.all(fit.values["brush_count"] == 0)
    np.testing.assert_allclose(fit.values["steric_youngs_modulus_Pa"], 800.0, rtol=0.05)
    assert np.all(fit.values["steric_brush_length_m"] == 0)
    # H0 = 0 in the simulation
    assert np.all(np.abs(fit.values["steric_contact_height_m"]) < 20e-9)


def test_noise_only_and_too_short_curves_are_flagged_not_fitted(scene):
    body = bf.body_from_scene(scene)
    rng = np.random.default_rng(5)
    H = np.linspace(4e-6, 0.0, 100)[None].repeat(2, 0)
    F = rng.standard_normal(H.shape) * 1e-11
    batch = bf.CurveBatch(H, F, np.ones_like(H), np.full(2, 1e-11), np.full(2, 0.02))
    fit = bf.fit_brush_curves(batch, body)
    assert fit.flags == ["no_signal", "no_signal"]
    assert np.all(np.isnan(fit.values["brush_count"]))
    assert np.all(np.isnan(fit.values["steric_brush_length_m"]))
    short = bf.CurveBatch(
        H[:, :6], np.full((2, 6), 1e-9), np.ones((2, 6)), np.full(2, 1e-11), np.full(2, 0.02)
    )
    fit = bf.fit_brush_curves(short, body)
    assert fit.flags == ["too_short", "too_short"]


def test_a_pyramid_is_refused_in_one_line(scene):
    import dataclasses

    from brushmap.scene import Contact

    bad = dataclasses.replace(scene, contact=Contact("pyramid", half_angle_deg=35.0))
    with pytest.raises(ValueError, match='needs \\[contact\\] shape = "sphere"') as e:
        bf.body_from_scene(bad)
    assert "\n" not in str(e.value)


def test_population_and_map_carry_the_brush_channels(scene, tmp_path):
    from brushmap.data.synthetic.maps import simulate_map

    df = make_population(scene, 24, 0)
    for name in bf.BRUSH_CHANNELS:
        assert np.all(np.isfinite(df[name])), name
    validate_table(df, "population", kind="population")
    again = make_population(scene, 24, 0)
    np.testing.assert_array_equal(df["steric_brush_length_m"], again["steric_brush_length_m"])
    ds = simulate_map(scene, (3, 4), 1)
    assert "brush_count" in ds.attrs["channels"].split(",")
    assert ds["steric_brush_length_m"].shape == (3, 4)


def test_noise_free_curve_is_read_back_exactly(scene):
    L = np.array([[2.4e-6, 0.0]])
    N = np.array([[300e12, 0.0]])
    batch = bf.simulate_brush_curves(scene, np.array([440.0]), L, N, None)
    fit = bf.fit_brush_curves(batch, bf.body_from_scene(scene))
    v = fit.values
    # the fit's smoothed brush edge is the only difference from the cut law
    assert v["brush_count"][0] == 1
    assert v["steric_brush_length_m"][0] == pytest.approx(2.4e-6, rel=0.02)
    assert v["steric_brush_density_per_m2"][0] == pytest.approx(300e12, rel=0.05)
    assert v["steric_youngs_modulus_Pa"][0] == pytest.approx(440.0, rel=0.02)


def test_scene_options_and_their_ranges(tmp_path, capsys):
    if not MAP.is_file():
        pytest.skip(f"{MAP} not found")
    out = tmp_path / "s.toml"
    argv = [
        "scene",
        str(MAP),
        "--out",
        str(out),
        "--tip-radius-m",
        "2.5e-6",
        "--brush-model",
        "steric",
        "--temperature-K",
        "298",
    ]
    assert main(argv) == 0
    sc = loads_scene(out.read_text(), str(out))
    assert sc.measured.brush_model == "steric" and sc.measured.temperature_K == 298.0
    assert sc.contact.shape == "sphere" and sc.contact.radius_m == 2.5e-6
    capsys.readouterr()
    for bad, flag in (("--temperature-K", "500"), ("--tip-radius-m", "0.01")):
        args = [*argv]
        args[args.index(bad) + 1] = flag
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and bad in err
    assert main(["scene", str(MAP), "--out", str(out), "--brush-model", "steric"]) == 2
    assert "--tip-radius-m" in capsys.readouterr().err


def test_read_a_force_map_with_the_steric_scene(tmp_path, capsys):
    if not MAP.is_file():
        pytest.skip(f"{MAP} not found")
    scene_path = tmp_path / "s.toml"
    assert (
        main(
            [
                "scene",
                str(MAP),
                "--out",
                str(scene_path),
                "--tip-radius-m",
                "2.5e-6",
                "--brush-model",
                "steric",
                "--quiet",
            ]
        )
        == 0
    )
    out = tmp_path / "m.nc"
    assert main(["read", str(MAP), "--scene", str(scene_path), "--out", str(out), "--quiet"]) == 0
    from brushmap.data.output.io import read_netcdf

    ds = read_netcdf(out)
    for name in (*bf.BRUSH_CHANNELS, *bf.BRUSH_DIAGNOSTICS, "steric_flag"):
        assert name in ds, name
    assert set(bf.BRUSH_CHANNELS) <= set(ds.attrs["channels"].split(","))
    count = ds["brush_count"].values
    assert np.all(np.isin(count, [0, 1, 2]))


def test_report_draws_ln_force_against_separation(tmp_path):
    if not MAP.is_file():
        pytest.skip(f"{MAP} not found")
    from brushmap.data.afm.measured_scene import derive_scene
    from brushmap.data.afm.readers import read_measured_map
    from brushmap.studies.measured_report import measured_sections

    derived = derive_scene([MAP], tip_radius_m=2.5e-6, brush_model="steric")
    ds = read_measured_map([MAP], scene=derived.scene)
    from brushmap.scene import scene_to_toml

    ds.attrs["scene"] = scene_to_toml(derived.scene)
    sections = measured_sections(ds, tmp_path)
    steric = next(s for s in sections if s.title == "Steric brush fit")
    names = [f.path for f in steric.figures]
    assert "steric_maps.png" in names
    assert sum(n.startswith("steric_y") for n in names) == 4
    for n in names:
        assert (tmp_path / n).is_file()
