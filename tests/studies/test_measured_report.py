"""The measured map report with a tip: Young's modulus map, E'(f), E''(f), Hertz fits (issue 20 §3).

Rendered in headless Chromium (tests/browser.py): every image decodes, the moduli section
is there with its figures and tables, and the numbers on the page are the map's.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from brushmap.cli import main
from brushmap.data.output.io import read_netcdf
from brushmap.scene import Contact, load_scene, scene_to_toml
from tests.browser import render

AFM_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"


def _sphere_scene(tmp_path: Path) -> Path:
    sc = dataclasses.replace(load_scene("cervical"), contact=Contact("sphere", radius_m=5e-6))
    path = tmp_path / "sphere.toml"
    path.write_text(scene_to_toml(sc))
    return path


def _read_and_report(tmp_path: Path, name: str, files: list[Path]) -> tuple[dict, Path]:
    if not all(f.is_file() for f in files):
        pytest.skip(f"shared AFM files not found in {AFM_DIR}")
    scene = _sphere_scene(tmp_path)
    m, out = tmp_path / f"{name}.nc", tmp_path / name
    argv = ["read", *map(str, files), "--scene", str(scene), "--out", str(m), "--quiet"]
    assert main(argv) == 0
    assert main(["report", str(m), "--out", str(out)]) == 0
    return render(out / "index.html"), m


@pytest.mark.slow
def test_microrheology_report_shows_moduli_with_errors(tmp_path: Path) -> None:
    r, m = _read_and_report(
        tmp_path, "mr", [AFM_DIR / "microrheology_map4x4_2021-11-05.jpk-force-map"]
    )
    assert r["ok"] == "true"
    assert r["sections"] == ["channels", "curves", "moduli", "flags", "provenance"]
    dom = r["dom"]
    pngs = ("youngs_modulus.png", "storage_modulus_frequency.png", "loss_modulus_frequency.png")
    for png in pngs:
        assert png in dom
    # the medians on the page are the map's
    ds = read_netcdf(m)
    e1 = float(np.nanmedian(ds["storage_modulus_1Hz_Pa"].values))
    assert f"{e1:.4g}" in dom
    assert "Young's modulus per curve" in dom and "systematic_residuals" in dom
    assert "drag b = 3.04e-06 N s/m" in dom


def test_creep_report_shows_hertz_fit_and_hold(tmp_path: Path) -> None:
    r, m = _read_and_report(
        tmp_path, "cc", [AFM_DIR / "fmt-jpk-cc_pr14-polymergel-2021.06.30.jpk-force"]
    )
    assert r["ok"] == "true" and r["images"] >= 3
    assert r["sections"] == ["channels", "curves", "moduli", "flags", "provenance"]
    ds = read_netcdf(m)
    e = float(ds["youngs_modulus_Pa"].values[0, 0])
    assert f"{e:.4g}" in r["dom"]  # the table of E per curve
    assert "storage_modulus_frequency.png" not in r["dom"]  # no modulation, no E'(f)
