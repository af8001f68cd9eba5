"""The training domain: synthetic cells stay in it, the issue-13 force map does not."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from brushmap.classify.domain import DOMAIN_MARGIN, DOMAIN_QUANTILES
from brushmap.classify.mapping import classify_table
from brushmap.classify.model import load_model
from brushmap.cli import main
from brushmap.data.io import read_netcdf, write_netcdf
from brushmap.data.maps import simulate_map
from brushmap.scene import load_scene, scene_to_toml
from tests.conftest import AFM_DIR

FORCE_MAP = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"


def test_fresh_synthetic_cells_stay_in_domain(trained, held_out):
    # another seed than the training population (conftest: TRAIN_SEED 1, TEST_SEED 777)
    check = trained.check_domain(held_out)
    assert check.n == 20000 and check.n_missing == 0
    assert check.in_domain.mean() >= 0.99
    # the bound sits ≈ 3.9 sd out for near-Gaussian channels: far fewer than 1 % leave
    assert check.n_out <= 60, check.channels


def test_bounds_are_the_stated_quantile_rule(trained, scene):
    from brushmap.data.population import make_population

    d = trained.domain
    # recompute the rule independently on the training cells (conftest: seed 1, 4000)
    train = make_population(scene, 4000, 1)
    T = trained.pipeline.named_steps["channels"].transform(train[list(trained.channels)])
    q = np.quantile(T, DOMAIN_QUANTILES, axis=0)
    w = q[1] - q[0]
    np.testing.assert_allclose(d.lo, q[0] - DOMAIN_MARGIN * w, rtol=1e-12)
    np.testing.assert_allclose(d.hi, q[1] + DOMAIN_MARGIN * w, rtol=1e-12)
    # raw bounds of a force are the inverse asinh of the transformed ones
    j = trained.channels.index("qs_force_N")
    s = trained.pipeline.named_steps["channels"].scales_[j]
    assert d.raw_hi[j] == pytest.approx(s * np.sinh(d.hi[j]), rel=1e-12)


def test_out_of_domain_rows_are_flagged_and_named(trained, held_out):
    base = held_out.iloc[:400]
    cells = base[trained.check_domain(base).in_domain].iloc[:200].copy()  # all in domain
    cells.loc[cells.index[:5], "qs_force_N"] *= 1000.0  # the setpoint case: nN, not pN
    cells.loc[cells.index[5], "hf_amplitude_m"] = 1e-16  # far below the training range
    cells.loc[cells.index[6], "qs_force_N"] = np.nan
    out = classify_table(trained, cells)
    check = out.attrs["domain_check"]
    assert list(out["in_domain"].iloc[:7]) == [0] * 7
    assert out["mapping_index"].iloc[:7].isna().all()
    assert (out["in_domain"].iloc[7:] == 1).all()
    assert out["mapping_index"].iloc[7:].between(0, 1).all()
    assert check.n_missing == 1 and check.n_out == 6
    assert check.channels["qs_force_N"]["above"] == 5
    assert check.channels["hf_amplitude_m"]["below"] == 1
    text = check.summary()
    assert "qs_force_N above" in text and "hf_amplitude_m below" in text


def test_domain_survives_saving(trained, tmp_path):
    path = tmp_path / "m.skops"
    trained.save(path)
    assert load_model(path).domain == trained.domain


def _train(path, scene="cervical", channels="qs_force_N"):
    argv = ["train", "--scene", str(scene), "--out", str(path), "--n", "1500", "--seed", "2"]
    argv += ["--channels", channels, "--candidates", "logistic-linear", "--folds", "3"]
    assert main([*argv, "--quiet"]) == 0


def test_the_issue_13_case_ends_in_a_one_line_refusal(tmp_path, capsys):
    """read → train (cervical, qs_force_N) → classify / report: never a confident index."""
    if not FORCE_MAP.exists():
        pytest.skip(f"measured AFM files not found at {AFM_DIR}")
    m, qs = tmp_path / "m.nc", tmp_path / "qs.skops"
    assert main(["read", str(FORCE_MAP), "--out", str(m), "--quiet"]) == 0
    _train(qs)
    capsys.readouterr()
    idx, rep = tmp_path / "idx.nc", tmp_path / "rep"
    rc = main(["classify", str(m), "--model", str(qs), "--out", str(idx)])
    err = capsys.readouterr().err.strip()
    if rc == 0:  # a reader that defines qs_force_N elsewhere: then every pixel is flagged
        ds = read_netcdf(idx)
        assert (ds["in_domain"].values == 0).all()
        assert np.isnan(ds["mapping_index"].values).all()
        return
    assert rc == 2 and err.count("\n") == 0, err
    assert "m.nc" in err and "qs_force_N" in err
    assert not idx.exists()
    rc = main(["report", str(m), "--model", str(qs), "--out", str(rep)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0, err
    assert not rep.exists()


def test_a_declared_indentation_passes_and_every_pixel_is_flagged(tmp_path, capsys):
    """The same force map read at a declared 150 nm: the forces are nN, training pN."""
    if not FORCE_MAP.exists():
        pytest.skip(f"measured AFM files not found at {AFM_DIR}")
    base = load_scene("cervical")
    sc = replace(
        base, name="cervical-150nm", measured=replace(base.measured, qs_indentation_m=1.5e-7)
    )
    toml = tmp_path / "sc.toml"
    toml.write_text(scene_to_toml(sc))
    m, qs = tmp_path / "m.nc", tmp_path / "qs.skops"
    assert main(["read", str(FORCE_MAP), "--scene", str(toml), "--out", str(m), "--quiet"]) == 0
    _train(qs, toml)
    capsys.readouterr()
    idx = tmp_path / "idx.nc"
    assert main(["classify", str(m), "--model", str(qs), "--out", str(idx), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "all 4 cells lie outside the classifier's training domain" in err
    assert "qs_force_N above the training range in 4" in err
    ds = read_netcdf(idx)
    assert (ds["in_domain"].values == 0).all()
    assert np.isnan(ds["mapping_index"].values).all()
    # the forces really are two orders of magnitude (and more) above the training range
    hi = load_model(qs).domain.raw_hi[0]
    assert np.nanmin(ds["qs_force_N"].values) > 50 * hi
    rep = tmp_path / "rep"
    assert main(["report", str(m), "--model", str(qs), "--out", str(rep), "--quiet"]) == 0
    page = (rep / "index.html").read_text()
    top = page.index("id='warnings'")
    assert top < page.index("<section")
    assert "all 4 pixels lie outside" in page[top:]
    # a model whose scene reads measured curves at another indentation is refused
    sc2 = replace(sc, measured=replace(sc.measured, qs_indentation_m=3e-7))
    toml2 = tmp_path / "sc2.toml"
    toml2.write_text(scene_to_toml(sc2))
    qs2 = tmp_path / "qs2.skops"
    _train(qs2, toml2)
    capsys.readouterr()
    out2 = tmp_path / "idx2.nc"
    assert main(["classify", str(m), "--model", str(qs2), "--out", str(out2)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "read at an indentation of 1.5e-07 m" in err and "3e-07" in err
    assert not out2.exists()


def test_a_map_of_another_protocol_is_refused(tmp_path, capsys):
    sc = load_scene("cervical").with_protocol(dither_frequency_Hz=(50.0,))
    ds = simulate_map(sc, (4, 4), 3)
    inp = tmp_path / "map50.nc"
    write_netcdf(ds, inp)
    model = tmp_path / "m.skops"
    _train(model, channels="qs_force_N,hf_amplitude_m,hf_phase_rad")
    capsys.readouterr()
    out = tmp_path / "o.nc"
    assert main(["classify", str(inp), "--model", str(model), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "map50.nc" in err
    assert "protocol.dither_frequency_Hz = [50.0] (model: [100.0])" in err
    assert not out.exists()
