"""AFM readers behind a registry of recipes (brushmap.data.afm.readers; issue 22 §3)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from brushmap.data.afm import measured, microrheology, readers
from brushmap.data.afm.errors import MeasuredFileError
from brushmap.data.afm.measured import Curve
from brushmap.data.afm.readers import (
    read_measured_map,
    reader_for,
    register_reader,
    unregister_reader,
)
from brushmap.data.afm.recipe import ReaderRecipe
from tests.conftest import AFM_DIR

ROOT = Path(__file__).resolve().parents[2]
MR = AFM_DIR / "microrheology_map4x4_2021-11-05.jpk-force-map"
SPOT = AFM_DIR / "fmt-jpk-fd_spot3-0192.jpk-force"

#: Hertz law F = A δ^1.5 of the synthetic curve [N/m^1.5] (a 5 um sphere on ~1 kPa),
#: its contact height [m] and spring constant [N/m].
A, H_C, K = 4.0, 9e-6, 0.05


def _hertz_curve(n: int = 2001) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time, height and force of an approach onto a Hertz solid behind the cantilever:
    F = A (h_c - h - F/k)^1.5 (solved by a fixed point, a contraction here), plus 2 pN
    of white noise."""
    h = np.linspace(10e-6, 8e-6, n)
    d = np.clip(H_C - h, 0.0, None)
    f = np.zeros_like(h)
    for _ in range(200):
        f = A * np.clip(d - f / K, 0.0, None) ** 1.5
    f = f + np.random.default_rng(1).normal(0.0, 2e-12, n)
    return np.linspace(0.0, 2.0, n), h, f


def _write_fdtxt(path: Path) -> Path:
    t, h, f = _hertz_curve()
    np.savetxt(path, np.column_stack([t, h, f]), header=f"spring_constant_N_per_m = {K}")
    return path


def _load_fdtxt(path: Path) -> list[Curve]:
    """A plain-text force-distance curve: header ``# spring_constant_N_per_m = k``, then
    columns time [s], height [m], force [N]."""
    k = float(path.read_text().splitlines()[0].split("=")[1])
    t, h, f = np.loadtxt(path, comments="#", unpack=True)
    return [
        Curve(
            path=path,
            index=0,
            modality="force-distance",
            spring_constant=k,
            position=(np.nan, np.nan),
            grid_index=None,
            time=t,
            height=h,
            force=f,
            segment=np.zeros(t.size, dtype=int),
        )
    ]


FDTXT = ReaderRecipe(
    name="fdtxt",
    description="plain-text force curve",
    suffixes=(".fdtxt",),
    modalities=("force-distance",),
    load_curves=_load_fdtxt,
)


@pytest.fixture
def fdtxt():
    register_reader(FDTXT)
    yield FDTXT
    unregister_reader("fdtxt")


def test_builtin_recipes_in_the_order_they_are_tried():
    assert [r.name for r in readers.readers()] == ["jpk-microrheology", "afmformats"]
    assert readers.readers()[-1] is measured.RECIPE  # the fallback: no suffixes
    assert microrheology.RECIPE.suffixes == (".jpk-force", ".jpk-force-map", ".jpk-qi-data")


def test_a_registered_recipe_makes_a_new_suffix_readable(tmp_path, fdtxt):
    path = _write_fdtxt(tmp_path / "cell1.fdtxt")
    assert reader_for(path) is fdtxt
    ds = read_measured_map([path], qs_indentation_m=0.5e-6)
    # the shared featurisation of the curve: Hertz at 0.5 um, A δ^1.5 (closed form); the
    # contact point is fitted on 2 pN of noise
    assert float(ds["qs_force_N"].values[0, 0]) == pytest.approx(A * 0.5e-6**1.5, rel=1e-2)
    assert ds["qc_flag"].values[0, 0] == "ok"
    assert ds.attrs["kind"] == "measured" and ds.attrs["source_files"] == str(path)


def test_curve_recipes_mix_in_one_map(tmp_path, fdtxt):
    if not SPOT.is_file():
        pytest.skip(f"shared AFM data not found at {AFM_DIR}")
    path = _write_fdtxt(tmp_path / "cell1.fdtxt")
    ds = read_measured_map([SPOT, path], qs_indentation_m=100e-9)
    assert ds.sizes == {"y": 1, "x": 2}
    assert list(ds["source_file"].values[0]) == [str(SPOT), str(path)]
    # each curve is featurised as when read alone, bit for bit
    for i, p in enumerate([SPOT, path]):
        alone = read_measured_map([p], qs_indentation_m=100e-9)
        assert np.isfinite(alone["qs_force_N"].values[0, 0])
        assert ds["qs_force_N"].values[0, i] == alone["qs_force_N"].values[0, 0]


def _today_message(path: Path) -> str:
    # the message before the registry (afmformats' refusal), kept word for word
    return (
        f"{path}: cannot be read as an AFM file by afmformats "
        f"(ValueError: Unsupported file extension: '{path}'!)"
    )


def test_unknown_format_gets_the_same_one_line_error(tmp_path):
    path = _write_fdtxt(tmp_path / "cell1.fdtxt")  # not registered here
    with pytest.raises(MeasuredFileError) as err:
        read_measured_map([path])
    assert str(err.value) == _today_message(path)
    out = subprocess.run(
        [sys.executable, "-m", "brushmap", "read", str(path), "--out", str(tmp_path / "m.nc")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=False,
    )
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [f"brushmap read: error: {_today_message(path)}"]


def test_after_unregistering_the_suffix_is_unknown_again(tmp_path):
    path = _write_fdtxt(tmp_path / "cell1.fdtxt")
    register_reader(FDTXT)
    unregister_reader("fdtxt")
    with pytest.raises(MeasuredFileError, match="cannot be read as an AFM file by afmformats"):
        read_measured_map([path])


def test_a_map_recipe_file_is_read_alone(tmp_path):
    if not MR.is_file():
        pytest.skip(f"shared AFM data not found at {AFM_DIR}")
    assert reader_for(MR) is microrheology.RECIPE
    with pytest.raises(MeasuredFileError, match="is read alone, not together with other files"):
        read_measured_map([MR, _write_fdtxt(tmp_path / "x.fdtxt")])


def test_registration_refuses_bad_recipes():
    with pytest.raises(ValueError, match="already registered"):
        register_reader(measured.RECIPE)
    with pytest.raises(ValueError, match="exactly one of load_curves and read_map"):
        ReaderRecipe("x", "x", (".x",), ("force-distance",))
    with pytest.raises(ValueError, match="lower-case suffixes with the dot"):
        ReaderRecipe("x", "x", ("X",), ("force-distance",), load_curves=_load_fdtxt)
    odd = ReaderRecipe("x", "x", (".x",), ("indentation-sweep",), load_curves=_load_fdtxt)
    with pytest.raises(ValueError, match="not featurised"):
        register_reader(odd)
    with pytest.raises(ValueError, match="no reader recipe 'nope'"):
        unregister_reader("nope")


def test_a_recipe_that_returns_another_modality_is_refused(tmp_path):
    lying = ReaderRecipe("lying", "x", (".fdtxt",), ("creep-compliance",), load_curves=_load_fdtxt)
    register_reader(lying)
    try:
        with pytest.raises(MeasuredFileError, match="returned curves of modality force-distance"):
            read_measured_map([_write_fdtxt(tmp_path / "c.fdtxt")])
    finally:
        unregister_reader("lying")


def test_read_curves_goes_through_the_recipe(tmp_path, fdtxt):
    """The reports re-read single curves for their plots by the file's recipe."""
    path = _write_fdtxt(tmp_path / "cell1.fdtxt")
    (curve,) = readers.read_curves(path)
    np.testing.assert_array_equal(curve.force, np.loadtxt(path, comments="#")[:, 2])
    if MR.is_file():
        with pytest.raises(MeasuredFileError, match="is not a set of force curves"):
            readers.read_curves(MR)
