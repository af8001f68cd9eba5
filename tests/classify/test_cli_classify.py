"""The train / classify / importance / ceiling commands end to end, and their errors."""

from __future__ import annotations

import json
import time

import numpy as np
import pandas as pd
import pytest

from brushmap.classify.mapping import classify_map
from brushmap.classify.model import load_model
from brushmap.cli import main
from brushmap.data.output.io import read_netcdf, write_netcdf, write_table
from brushmap.data.synthetic.population import make_population

from .conftest import population_map


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    d = tmp_path_factory.mktemp("model")
    path = d / "m.skops"
    rc = main(
        [
            "train",
            "--scene",
            "cervical",
            "--seed",
            "3",
            "--n",
            "2000",
            "--out",
            str(path),
            "--candidates",
            "logistic-quadratic",
            "--folds",
            "3",
            "--quiet",
        ]
    )
    assert rc == 0
    return path


def test_train_saves_model_and_metrics(model_path, capsys):
    m = load_model(model_path)
    assert m.meta["scene"] == "cervical" and m.meta["seed"] == 3
    assert "[population.cancer]" in m.meta["scene_toml"]
    assert m.meta["versions"]["scikit-learn"]
    rep = json.loads(model_path.with_name("m.metrics.json").read_text())
    assert set(rep["metrics"]) >= {"auc", "brier", "ece"}
    assert rep["metrics"]["auc"] == m.meta["metrics"]["auc"]


def test_classify_population_csv_carries_columns(model_path, tmp_path, scene):
    pop = make_population(scene, 300, 8)
    inp, out = tmp_path / "pop.csv", tmp_path / "out.csv"
    write_table(pop, inp)
    assert (
        main(["classify", str(inp), "--model", str(model_path), "--out", str(out), "--quiet"]) == 0
    )
    res = pd.read_csv(out)
    before = pd.read_csv(inp)
    assert list(res.columns) == list(before.columns) + [
        "mapping_index",
        "in_domain",
        "domain_p_value",  # the joint rule (issue 21 §3)
    ]
    pd.testing.assert_frame_equal(res[before.columns], before)
    m = load_model(model_path)
    inside = res["in_domain"].to_numpy() == 1
    np.testing.assert_array_equal(inside, m.check_domain(before).in_domain)
    assert inside.mean() >= 0.98  # a 2000-cell training set: its domain is a little narrower
    p = m.predict_proba(before)[:, 1]
    np.testing.assert_allclose(res["mapping_index"][inside], p[inside], rtol=1e-12)
    assert res["mapping_index"][~inside].isna().all()
    assert res["mapping_index"][inside].between(0, 1).all()


def test_classify_map_nc_and_png(model_path, tmp_path, scene):
    ds = population_map(scene, 24, 32, seed=4)
    inp, out, png = tmp_path / "map.nc", tmp_path / "out.nc", tmp_path / "map.png"
    write_netcdf(ds, inp)
    rc = main(
        [
            "classify",
            str(inp),
            "--model",
            str(model_path),
            "--out",
            str(out),
            "--png",
            str(png),
            "--quiet",
        ]
    )
    assert rc == 0
    res = read_netcdf(out)
    orig = read_netcdf(inp)
    assert res["mapping_index"].dims == ("y", "x")
    assert res.attrs == orig.attrs
    for v in orig.data_vars:
        assert res[v].equals(orig[v]), v
    # second route: the same cells as a table
    m = load_model(model_path)
    flat = pd.DataFrame({c: orig[c].values.ravel() for c in m.channels})
    inside = res["in_domain"].values.ravel() == 1
    np.testing.assert_allclose(
        res["mapping_index"].values.ravel()[inside], m.predict_proba(flat)[inside, 1]
    )
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a map may also be written as a table, one row per pixel
    csv = tmp_path / "out.csv"
    assert (
        main(["classify", str(inp), "--model", str(model_path), "--out", str(csv), "--quiet"]) == 0
    )
    t = pd.read_csv(csv)
    assert len(t) == 24 * 32 and {"x", "y", "mapping_index"} <= set(t.columns)


def test_channel_subset_model_for_a_map_that_lacks_channels(tmp_path, scene, capsys):
    ds = population_map(scene, 8, 8, seed=5).drop_vars(["lf_amplitude_m", "peak_interval_Hz"])
    inp = tmp_path / "map.nc"
    write_netcdf(ds, inp)
    full = tmp_path / "full.skops"
    assert (
        main(
            [
                "train",
                "--scene",
                "cervical",
                "--n",
                "1000",
                "--out",
                str(full),
                "--candidates",
                "logistic-linear",
                "--folds",
                "2",
                "--quiet",
            ]
        )
        == 0
    )
    capsys.readouterr()
    rc = main(["classify", str(inp), "--model", str(full), "--out", str(tmp_path / "o.nc")])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "lf_amplitude_m" in err and "peak_interval_Hz" in err and "map.nc" in err
    sub = tmp_path / "sub.skops"
    assert (
        main(
            [
                "train",
                "--scene",
                "cervical",
                "--n",
                "1000",
                "--out",
                str(sub),
                "--channels",
                "qs_force_N,hf_amplitude_m,hf_phase_rad",
                "--candidates",
                "logistic-linear",
                "--folds",
                "2",
                "--quiet",
            ]
        )
        == 0
    )
    assert (
        main(
            ["classify", str(inp), "--model", str(sub), "--out", str(tmp_path / "o.nc"), "--quiet"]
        )
        == 0
    )


def test_user_errors_exit_2_with_one_line(model_path, tmp_path, capsys, scene):
    bad_model = tmp_path / "bad.skops"
    bad_model.write_bytes(b"\x80\x04not a zip")
    pop = tmp_path / "p.csv"
    write_table(make_population(scene, 20, 1), pop)
    cases = [
        (
            ["classify", str(pop), "--model", str(bad_model), "--out", str(tmp_path / "o.csv")],
            "bad.skops",
        ),
        (
            [
                "classify",
                str(tmp_path / "nope.csv"),
                "--model",
                str(model_path),
                "--out",
                str(tmp_path / "o.csv"),
            ],
            "nope.csv",
        ),
        (
            ["classify", str(pop), "--model", str(model_path), "--out", str(tmp_path / "o.nc")],
            "o.nc",
        ),
        (
            [
                "classify",
                str(pop),
                "--model",
                str(model_path),
                "--out",
                str(tmp_path / "o.csv"),
                "--png",
                str(tmp_path / "m.png"),
            ],
            "needs a map",
        ),
        (
            [
                "train",
                "--scene",
                "cervical",
                "--out",
                str(tmp_path / "m.skops"),
                "--channels",
                "qs_force_N,bogus_m",
            ],
            "bogus_m",
        ),
        (["train", "--scene", "sweep", "--out", str(tmp_path / "m.skops")], "population"),
    ]
    for argv, needle in cases:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert needle in err and err.count("\n") == 0, (argv, err)


def test_classify_128_map_under_2_s(model_path, scene):
    ds = population_map(scene, 128, 128, seed=6)
    m = load_model(model_path)
    classify_map(m, ds.isel(y=slice(0, 2)))  # warm-up (imports)
    t0 = time.perf_counter()
    out, check = classify_map(m, ds)
    dt = time.perf_counter() - t0
    assert np.isfinite(out["mapping_index"].values).mean() >= 0.98
    assert check.n == 128 * 128
    assert dt < 2.0, dt


def test_train_from_population_file(tmp_path, scene):
    pop = make_population(scene, 1200, 12)
    path = tmp_path / "pop.csv"
    write_table(pop, path)
    out = tmp_path / "m.skops"
    rc = main(
        [
            "train",
            "--scene",
            "cervical",
            "--population",
            str(path),
            "--out",
            str(out),
            "--channels",
            "qs_force_N hf_phase_rad",
            "--candidates",
            "logistic-linear",
            "--folds",
            "2",
            "--quiet",
        ]
    )
    assert rc == 0
    m = load_model(out)
    assert m.channels == ("qs_force_N", "hf_phase_rad")
    assert m.meta["n_train"] == 1200 and "pop.csv" in m.meta["training_data"]


def test_importance_and_ceiling_commands(model_path, tmp_path, capsys):
    d = tmp_path / "imp"
    rc = main(
        [
            "importance",
            "--scene",
            "cervical",
            "--out",
            str(d),
            "--n",
            "900",
            "--folds",
            "2",
            "--repeats",
            "1",
            "--permutation-repeats",
            "1",
            "--sweep",
            "none",
            "--quiet",
        ]
    )
    assert rc == 0
    abl = pd.read_csv(d / "ablation.csv")
    assert len(abl) == 31 and {"auc_mean", "auc_lo", "auc_hi"} <= set(abl.columns)
    assert (d / "importance.png").stat().st_size > 10_000
    assert "| peak_interval |" in (d / "findings.md").read_text()
    out = tmp_path / "ceiling.csv"
    rc = main(
        [
            "ceiling",
            "--model",
            str(model_path),
            "--n-test",
            "300",
            "--draws",
            "2048",
            "--repeats",
            "2",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert rc == 0
    s = pd.read_csv(out).set_index("quantity")["value"]
    assert 0.5 < float(s["auc_ceiling"]) < 0.85
    assert float(s["auc_ceiling_mc_sd"]) >= 0
    capsys.readouterr()
    assert main(["ceiling", "--model", str(model_path), "--test-seed", "3", "--quiet"]) == 2
    assert "training seed" in capsys.readouterr().err
