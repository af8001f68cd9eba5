"""``brushmap infer`` end to end (Laplace for speed; NUTS in test_calibration)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from brushmap.cli import main
from brushmap.data.output.io import write_table
from brushmap.data.synthetic.population import make_population
from brushmap.scene import load_scene

FEATS = ["qs_force_N", "hf_amplitude_m", "hf_phase_rad", "lf_amplitude_m"]


@pytest.fixture(scope="module")
def pop_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp("infer")
    df = make_population(load_scene("cervical"), 5, 2)
    df.loc[1, ["hf_amplitude_m", "hf_phase_rad"]] = np.nan  # missing channels
    df.loc[2, FEATS] = np.nan  # no channel at all
    p = d / "pop.csv"
    write_table(df, p)
    return d, p, df


def test_infer_laplace_end_to_end(pop_csv, capsys):
    d, p, df = pop_csv
    out, summ = d / "post.nc", d / "summary.csv"
    rc = main(
        [
            "infer",
            str(p),
            "--scene",
            "cervical",
            "--out",
            str(out),
            "--summary",
            str(summ),
            "--method",
            "laplace",
            "--draws",
            "100",
            "--chains",
            "2",
            "--quiet",
        ]
    )
    assert rc == 0
    assert "skipped: 2" in capsys.readouterr().err
    s = pd.read_csv(summ)
    assert len(s) == 5
    # non-feature columns carried through untouched
    np.testing.assert_array_equal(s["label"], df["label"])
    np.testing.assert_allclose(s["brush_length_m"], df["brush_length_m"], rtol=1e-15)
    for q in ("effective_brush_modulus_Pa", "e0i_Pa", "storage_modulus_Pa"):
        for suf in ("mean", "sd", "hdi_low", "hdi_high"):
            assert f"{q}_{suf}" in s
    assert {"r_hat_max", "ess_bulk_min", "divergences"} <= set(s.columns)
    assert bool(s["skipped"][2]) and not s["skipped"][[0, 1, 3, 4]].any()
    assert s["channels"][1] == "qs_force_N+lf_amplitude_m"
    import arviz as az

    idata = az.from_netcdf(out)
    # issue 23: storage_modulus_Pa says at which frequency it is (the scene's first)
    f0 = float(load_scene("cervical").protocol.dither_frequency_Hz[0])
    assert idata.posterior["storage_modulus_Pa"].attrs["frequency_Hz"] == f0
    assert f"{f0:g} Hz" in idata.posterior["loss_modulus_Pa"].attrs["long_name"]
    import json

    log = json.loads((d / "post.nc.log.json").read_text())
    assert log["storage_modulus_frequency_Hz"] == f0 and log["wall_time_s"] > 0
    for g in (
        "posterior",
        "sample_stats",
        "observed_data",
        "prior",
        "prior_predictive",
        "posterior_predictive",
    ):
        assert g in idata.groups()
    assert idata.posterior["effective_brush_modulus_Pa"].dtype == np.float32
    np.testing.assert_array_equal(idata.posterior["cell"].values, df["cell_id"].values)
    # summary mean = mean of the stored draws (float32)
    m = idata.posterior["e0_Pa"].mean(("chain", "draw")).values
    np.testing.assert_allclose(m[[0, 1, 3, 4]], s["e0_Pa_mean"][[0, 1, 3, 4]], rtol=1e-4)


@pytest.mark.parametrize(
    "value, msg", [(np.inf, "cell 3, feature 'qs_force_N'"), (-1e-9, "cell 3, feature")]
)
def test_bad_feature_names_the_cell(pop_csv, capsys, value, msg):
    d, _, df = pop_csv
    bad = df.copy()
    col = "qs_force_N" if np.isinf(value) else "hf_amplitude_m"
    bad.loc[3, col] = value
    p = d / "bad.csv"
    write_table(bad, p)
    rc = main(
        [
            "infer",
            str(p),
            "--scene",
            "cervical",
            "--out",
            str(d / "x.nc"),
            "--summary",
            str(d / "x.csv"),
            "--quiet",
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1


def test_map_input_reads_pixels(tmp_path):
    from brushmap.inference.inputs import read_input

    ds = xr.Dataset(
        {
            "qs_force_N": (("y", "x"), np.array([[1e-12, np.nan, 2e-12], [3e-12, 4e-12, 5e-12]])),
            "label": (("y", "x"), np.array([["a", "b", "c"], ["d", "e", "f"]], dtype=object)),
        },
        coords={"y": [0, 1], "x": [0, 1, 2]},
    )
    p = tmp_path / "m.nc"
    ds.to_netcdf(p, engine="h5netcdf")
    inp = read_input(p, FEATS)
    assert inp.shape == (2, 3) and len(inp.features) == 6
    np.testing.assert_array_equal(inp.carried["label"], list("abcdef"))
    assert np.isnan(inp.features["qs_force_N"][1]) and inp.features["hf_amplitude_m"].isna().all()


def test_infer_resumes_from_its_run_folder(tmp_path):
    """A rerun reuses the finished chunks (files untouched) and gives identical output."""
    import subprocess
    import sys

    from brushmap.data.synthetic.population import make_population
    from brushmap.scene import load_scene

    pop = make_population(load_scene("cervical"), 3, seed=4)
    src = tmp_path / "pop.csv"
    pop.to_csv(src, index=False)
    run = tmp_path / "run"

    def infer(tag: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [
                sys.executable,
                "-m",
                "brushmap.cli",
                "infer",
                str(src),
                "--scene",
                "cervical",
                "--out",
                str(tmp_path / f"{tag}.nc"),
                "--summary",
                str(tmp_path / f"{tag}.csv"),
                "--draws",
                "100",
                "--tune",
                "100",
                "--chains",
                "2",
                "--scheduler",
                "sync",
                "--run-dir",
                str(run),
                "--keep-run",
                "--quiet",
            ],
            capture_output=True,
            text=True,
        )

    r1 = infer("a")
    assert r1.returncode == 0, r1.stderr
    chunks = sorted(run.rglob("chunk-*.npz"))
    assert chunks
    stamps = [c.stat().st_mtime_ns for c in chunks]
    r2 = infer("b")
    assert r2.returncode == 0, r2.stderr
    assert [c.stat().st_mtime_ns for c in chunks] == stamps
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert (tmp_path / "a.nc.log.json").is_file()


#: Units by name suffix (MODEL.md §1 naming), longest first: an independent reading of the
#: names, checked against what the posterior file states (taken from the field registry).
_SUFFIX_UNITS = (
    ("_N_per_m", "N/m"),
    ("_per_m2", "1/m2"),
    ("_per_s", "1/s"),
    ("_Pa", "Pa"),
    ("_rad", "rad"),
    ("_N", "N"),
    ("_m", "m"),
)


def test_every_posterior_variable_has_its_units(pop_csv):
    """Every variable and non-index coordinate of every group carries ``units``: the
    physical ones as their name's suffix says (not the suffix itself: ``N_per_m`` is
    N/m), sampler coordinates and statistics dimensionless."""
    import arviz as az

    d, p, _ = pop_csv
    out = d / "units.nc"
    rc = main(
        ["infer", str(p), "--scene", "cervical", "--out", str(out), "--summary",
         str(d / "units.csv"), "--method", "laplace", "--draws", "20", "--chains", "2",
         "--quiet"]
    )  # fmt: skip
    assert rc == 0
    idata = az.from_netcdf(out)
    seen = 0
    for g in idata.groups():
        ds = idata[g]
        for name in [*ds.data_vars, *(c for c in ds.coords if c not in ds.dims)]:
            want = next((u for suf, u in _SUFFIX_UNITS if str(name).endswith(suf)), "1")
            assert ds[name].attrs.get("units") == want, (g, name, ds[name].attrs.get("units"))
            seen += 1
    assert idata.posterior["brush_stiffness_N_per_m"].attrs["units"] == "N/m"
    assert idata.posterior["alpha_per_s"].attrs["units"] == "1/s"
    assert idata.posterior["brush_density_per_m2"].attrs["units"] == "1/m2"
    assert seen > 40


def test_posterior_file_is_thinned_to_its_budget_and_says_its_size(tmp_path, capsys, monkeypatch):
    """Without --thin/--draws-out the file keeps at most the budget (here 2 MB) and
    at most 1000 draws per cell; the size printed before writing matches the file;
    --draws-out N keeps at most N draws per cell; the summary uses every draw."""
    import re

    import brushmap.inference.run as R

    df = make_population(load_scene("cervical"), 50, 3)
    src = tmp_path / "pop.csv"
    write_table(df, src)
    monkeypatch.setattr(R, "FILE_BUDGET_BYTES", 2e6)

    def infer(tag, *extra):
        out = tmp_path / f"{tag}.nc"
        rc = main(
            ["infer", str(src), "--scene", "cervical", "--out", str(out), "--summary",
             str(tmp_path / f"{tag}.csv"), "--method", "laplace", "--draws", "500",
             "--chains", "2", "--quiet", *extra]
        )  # fmt: skip
        assert rc == 0
        err = capsys.readouterr().err
        m = re.search(r"writing (\d+) draws × (\d+) cells ≈ ([0-9.e+]+) MB", err)
        assert m, err
        return out, int(m[1]), int(m[2]), float(m[3])

    out, n_draws, n_cells, mb = infer("auto")
    # 2 MB / (50 cells × 101 bytes) = 396 draws per cell at most → thin 3 → 2 × 167
    assert n_cells == 50 and n_draws == 2 * 167
    assert abs(out.stat().st_size / 1e6 - mb) <= 0.5 + 0.05 * mb
    import arviz as az

    idata = az.from_netcdf(out)
    assert idata.posterior.sizes["draw"] == 167 and idata.posterior.attrs["thin"] == 3
    s = pd.read_csv(tmp_path / "auto.csv")
    full = pd.read_csv(tmp_path / infer("all", "--thin", "1")[0].with_suffix(".csv").name)
    pd.testing.assert_series_equal(s["e0_Pa_mean"], full["e0_Pa_mean"])  # every draw
    _, n_draws, _, _ = infer("few", "--draws-out", "100")
    assert n_draws == 2 * 50  # thin 10
    rc = main(["infer", str(src), "--scene", "cervical", "--out", str(tmp_path / "x.nc"),
               "--summary", str(tmp_path / "x.csv"), "--method", "laplace",
               "--draws-out", "1", "--quiet"])  # fmt: skip
    assert rc == 2 and "--draws-out" in capsys.readouterr().err
