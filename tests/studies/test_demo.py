"""The main job end to end: ``brushmap demo --quick`` and ``brushmap report``, in a browser."""

from __future__ import annotations

import pandas as pd
import pytest

from brushmap.cli import main
from tests.browser import render
from tests.conftest import AFM_DIR

DEMO_SECTIONS = ["map", "mapping-index", "posterior", "importance", "accuracy", "timing"]


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--quick", "--out", str(out), "--quiet"]) == 0
    return out


def test_demo_report_renders_with_every_section_and_image(demo_dir):
    idx = demo_dir / "index.html"
    assert idx.is_file()
    r = render(idx)
    assert r["sections"] == DEMO_SECTIONS
    assert r["ok"] == "true", "an image of the demo report did not load"
    assert r["images"] >= 6


def test_demo_outputs_are_consistent(demo_dir):
    import xarray as xr

    with xr.open_dataset(demo_dir / "work" / "classified.nc", engine="h5netcdf") as ds:
        mi = ds["mapping_index"].values
        truth = ds["is_cancer"].values
    assert ((mi >= 0) & (mi <= 1)).all()
    # the index ranks cancerous pixels above normal ones (the classes overlap: AUC ≈ 0.7)
    assert mi[truth == 1].mean() > mi[truth == 0].mean()
    summ = pd.read_csv(demo_dir / "work" / "posterior_sample.csv")
    assert {"effective_brush_modulus_Pa_mean", "r_hat_max", "divergences"} <= set(summ.columns)
    acc = pd.read_csv(demo_dir / "work" / "accuracy" / "accuracy.csv")
    steady = acc[(acc.method == "steady") & (acc.metric == "hf_amplitude_m")]
    assert (steady.value < 1e-2).all()


def test_report_of_the_real_jpk_map(tmp_path):
    f = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
    if not f.exists():
        pytest.skip(f"measured AFM files not found at {AFM_DIR}")
    m = tmp_path / "jpk.nc"
    assert main(["read", str(f), "--out", str(m), "--quiet"]) == 0
    model = tmp_path / "qs.skops"
    assert (
        main(
            [
                "train",
                "--scene",
                "cervical",
                "--seed",
                "1",
                "--out",
                str(model),
                "--n",
                "1500",
                "--channels",
                "qs_force_N",
                "--candidates",
                "logistic-linear",
                "--folds",
                "3",
                "--quiet",
            ]
        )
        == 0
    )
    out = tmp_path / "report"
    assert main(["report", str(m), "--model", str(model), "--out", str(out)]) == 0
    r = render(out / "index.html")
    assert r["ok"] == "true"
    assert r["sections"] == ["channels", "mapping-index", "quality"]
    assert "qs_force_N" in r["dom"] and "hf_amplitude_m" not in r["dom"]
    # a model needing channels the measured map lacks is an error naming them
    full = tmp_path / "full.skops"
    assert (
        main(
            [
                "train",
                "--scene",
                "cervical",
                "--seed",
                "1",
                "--out",
                str(full),
                "--n",
                "1500",
                "--candidates",
                "logistic-linear",
                "--folds",
                "3",
                "--quiet",
            ]
        )
        == 0
    )
    assert main(["report", str(m), "--model", str(full), "--out", str(tmp_path / "r2")]) == 2
