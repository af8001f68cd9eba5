"""Issue 23 §3: the same command and seed give the same bytes, whatever the state of the
caches: the compiled-density cache cold, warm or off (``BRUSHMAP_CACHE_DIR``), and a
"fresh install" (empty numba and PyTensor caches, another hash seed), on a measured
microrheology map and on a relaxation map.

Each run is its own process (a first run is a process state, not a function call). The
maps are cut to 2 pixels and the chains are short; the compile dominates (≈ 1 min cold
on 2 loaded cores), so the tests are slow.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

AFM = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
MR = AFM / "microrheology_map4x4_2021-11-05.jpk-force-map"
SR = [AFM / f"sr_oocyte_cell1-000{i}.jpk-force" for i in (1, 2)]
ROOT = Path(__file__).resolve().parents[2]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not MR.is_file(), reason=f"{MR} not present"),
]


def _run(*args: str, env: dict | None = None, cwd: Path) -> subprocess.CompletedProcess:
    e = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    r = subprocess.run(
        [sys.executable, "-m", "brushmap", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=e,
        timeout=1200,
    )
    assert r.returncode == 0, r.stderr
    return r


def _map(d: Path, files: list[Path], scene_args: list[str], pixels: int = 2) -> Path:
    """Scene and map of ``files`` (first ``pixels`` pixels kept)."""
    from brushmap.data.output.io import read_netcdf, write_netcdf

    toml, full, cut = d / "s.toml", d / "full.nc", d / "m.nc"
    _run("scene", *map(str, files), "--out", str(toml), *scene_args, "--quiet", cwd=d)
    _run("read", *map(str, files), "--scene", str(toml), "--out", str(full), "--quiet", cwd=d)
    ds = read_netcdf(full)
    flat = ds.stack(p=("y", "x")).isel(p=slice(0, pixels)).unstack("p")
    write_netcdf(flat.transpose("y", "x", ...), cut)
    return cut


def _infer(d: Path, tag: str, env: dict) -> bytes:
    out, summ = d / f"post_{tag}.nc", d / f"sum_{tag}.csv"
    _run(
        "infer", str(d / "m.nc"), "--scene", str(d / "s.toml"), "--out", str(out),
        "--summary", str(summ), "--draws", "60", "--tune", "60", "--chains", "2",
        "--scheduler", "sync", "--quiet", env=env, cwd=d,
    )  # fmt: skip
    return summ.read_bytes()


def _states(d: Path) -> dict[str, dict]:
    fresh = {  # a fresh install: nothing compiled anywhere yet
        "BRUSHMAP_CACHE_DIR": str(d / "fresh-bm"),
        "NUMBA_CACHE_DIR": str(d / "fresh-numba"),
        "PYTENSOR_FLAGS": f"compiledir={d / 'fresh-pt'}",
        "PYTHONHASHSEED": "1",
    }
    return {
        "fresh": fresh,
        "cold": {"BRUSHMAP_CACHE_DIR": str(d / "bm"), "PYTHONHASHSEED": "2"},
        "warm": {"BRUSHMAP_CACHE_DIR": str(d / "bm"), "PYTHONHASHSEED": "3"},
        "off": {"BRUSHMAP_CACHE_DIR": "off", "PYTHONHASHSEED": "0"},
        "fresh-again": {**fresh, "PYTHONHASHSEED": "4"},
    }


@pytest.mark.parametrize(
    ("files", "scene_args"),
    [([MR], ["--tip-radius-m", "5e-6"]), (SR, ["--tip-radius-m", "5e-6"])],
    ids=["microrheology", "relaxation"],
)
def test_cold_warm_off_and_fresh_install_give_the_same_bytes(tmp_path, files, scene_args):
    if not all(f.is_file() for f in files):
        pytest.skip("shared AFM files not present")
    _map(tmp_path, files, scene_args)
    got = {tag: _infer(tmp_path, tag, env) for tag, env in _states(tmp_path).items()}
    assert (tmp_path / "bm").is_dir() and list((tmp_path / "bm").glob("density-*.pkl"))
    ref = got["warm"]
    differ = [tag for tag, b in got.items() if b != ref]
    assert differ == [], f"summaries differ from the warm run: {differ}"
