"""The main job end to end: ``brushmap demo --quick`` and ``brushmap report``, in a browser."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from brushmap.cli import main
from tests.browser import render
from tests.conftest import AFM_DIR
from tests.report_figures import audited_savefig, raw_markdown

DEMO_SECTIONS = [
    "map",
    "mapping-index",
    "map-level",
    "posterior",
    "importance",
    "accuracy",
    "timing",
]


#: what the audit of every figure the demo saved found (tests/report_figures.py)
_DEMO_FIGURES: dict[str, list[str]] = {"problems": [], "saved": []}


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    with audited_savefig(_DEMO_FIGURES["problems"], _DEMO_FIGURES["saved"]):
        assert main(["demo", "--quick", "--out", str(out), "--quiet"]) == 0
    return out


def test_demo_figures_and_page_are_readable(demo_dir):
    """Issue 22 §5: every axis with its unit, no offset text, nothing clipped, text large
    enough at the report's width; no raw Markdown on the page."""
    assert len(_DEMO_FIGURES["saved"]) >= 8
    assert not _DEMO_FIGURES["problems"], "\n".join(_DEMO_FIGURES["problems"])
    raw = raw_markdown((demo_dir / "index.html").read_text(encoding="utf-8"))
    assert not raw, "\n".join(raw)


def test_demo_report_renders_with_every_section_and_image(demo_dir):
    idx = demo_dir / "index.html"
    assert idx.is_file()
    r = render(idx)
    assert r["sections"] == DEMO_SECTIONS
    assert r["ok"] == "true", "an image of the demo report did not load"
    assert r["images"] >= 8


def test_demo_outputs_are_consistent(demo_dir):
    import xarray as xr

    with xr.open_dataset(demo_dir / "work" / "classified.nc", engine="h5netcdf") as ds:
        mi = ds["mapping_index"].values
        truth = ds["is_cancer"].values
        inside = ds["in_domain"].values == 1
    # a NaN index exactly where a pixel is outside the training domain (rare on the scene)
    np.testing.assert_array_equal(np.isfinite(mi), inside)
    assert inside.mean() >= 0.97
    mi, truth = mi[inside], truth[inside]
    assert ((mi >= 0) & (mi <= 1)).all()
    # the index ranks cancerous pixels above normal ones (the classes overlap: AUC ≈ 0.7)
    assert mi[truth == 1].mean() > mi[truth == 0].mean()
    summ = pd.read_csv(demo_dir / "work" / "posterior_sample.csv")
    assert {"effective_brush_modulus_Pa_mean", "r_hat_max", "divergences"} <= set(summ.columns)
    acc = pd.read_csv(demo_dir / "work" / "accuracy" / "accuracy.csv")
    steady = acc[(acc.method == "steady") & (acc.metric == "hf_amplitude_m")]
    assert (steady.value < 1e-2).all()


def _train(path, scene, channels=None):
    argv = ["train", "--scene", str(scene), "--seed", "1", "--out", str(path), "--n", "1500"]
    argv += ["--candidates", "logistic-linear", "--folds", "3", "--quiet"]
    if channels:
        argv += ["--channels", channels]
    assert main(argv) == 0


def test_report_of_the_real_jpk_map(tmp_path, capsys):
    from dataclasses import replace

    from brushmap.scene import load_scene, scene_to_toml

    f = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
    if not f.exists():
        pytest.skip(f"measured AFM files not found at {AFM_DIR}")
    # read at the trigger setpoint (no scene): the report refuses in one line, writes nothing
    m0 = tmp_path / "setpoint.nc"
    assert main(["read", str(f), "--out", str(m0), "--quiet"]) == 0
    model0 = tmp_path / "qs0.skops"
    _train(model0, "cervical", "qs_force_N")
    capsys.readouterr()
    assert main(["report", str(m0), "--model", str(model0), "--out", str(tmp_path / "r0")]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0
    assert not (tmp_path / "r0").exists()
    # a scene that says at which indentation the measured curves are read (issue 13 §4)
    base = load_scene("cervical")
    sc = replace(base, measured=replace(base.measured, qs_indentation_m=1.5e-7))
    toml = tmp_path / "scene.toml"
    toml.write_text(scene_to_toml(sc))
    m = tmp_path / "jpk.nc"
    assert main(["read", str(f), "--scene", str(toml), "--out", str(m), "--quiet"]) == 0
    model = tmp_path / "qs.skops"
    _train(model, toml, "qs_force_N")
    out = tmp_path / "report"
    assert main(["report", str(m), "--model", str(model), "--out", str(out)]) == 0
    # nN forces against pN in training: every pixel is flagged, and the page says so on top
    page = (out / "index.html").read_text()
    assert page.index("id='warnings'") < page.index("<section")
    assert "all 4 pixels lie outside the classifier" in page
    r = render(out / "index.html")
    assert r["ok"] == "true"
    assert r["sections"] == ["channels", "mapping-index", "curves", "flags", "provenance"]
    assert "qs_force_N" in r["dom"] and "hf_amplitude_m" not in r["dom"]
    assert "all 4 pixels lie outside" in r["dom"]
    # a model needing channels the measured map lacks is an error naming them
    full = tmp_path / "full.skops"
    _train(full, toml)
    assert main(["report", str(m), "--model", str(full), "--out", str(tmp_path / "r2")]) == 2


def test_report_of_measured_maps_shows_curves_fits_flags_and_provenance(tmp_path):
    """Issue 13 §6: per pixel the curve with its fit and residual, flag maps, the scene."""
    files = {
        "fd": [AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"],
        "mr": [AFM_DIR / "microrheology_map4x4_2021-11-05.jpk-force-map"],
        "sr": sorted(AFM_DIR.glob("sr_oocyte_cell1-000*.jpk-force")),
    }
    if not all(p.is_file() for ps in files.values() for p in ps):
        pytest.skip(f"shared AFM files not found in {AFM_DIR}")
    for key, paths in files.items():
        scene, m, out = tmp_path / f"{key}.toml", tmp_path / f"{key}.nc", tmp_path / key
        argv = ["scene", str(paths[0]), "--out", str(scene), "--tip-radius-m", "5e-6", "--quiet"]
        assert main(argv) == 0
        assert (
            main(["read", *map(str, paths), "--scene", str(scene), "--out", str(m), "--quiet"]) == 0
        )
        assert main(["report", str(m), "--out", str(out)]) == 0
        r = render(out / "index.html")
        assert r["ok"] == "true", key
        # a scene with a tip adds the moduli section (Young's modulus, E'(f), E''(f))
        sections = [s for s in r["sections"] if s != "moduli"]
        assert sections == ["channels", "curves", "flags", "provenance"], key
        n_curves = {"fd": 4, "mr": 16 + 4, "sr": len(paths)}[key]
        assert r["images"] >= n_curves + 2, (key, r["images"])
        # the provenance is the scene file with its comments, escaped
        assert "# file: " in r["dom"] and "&lt;" not in scene.read_text()
