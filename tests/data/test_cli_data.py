"""The data commands: ``brushmap population``, ``simulate-map``, ``read``."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from brushmap.cli import main
from brushmap.data.output.io import read_netcdf, read_table
from brushmap.data.output.schema import validate_map, validate_table

AFM_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
MAP = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
SR = AFM_DIR / "fmt-jpk-sr_cell1-0008.jpk-force"
BAD = AFM_DIR / "fmt-jpk-fd_single_bad_2017-01-16_1.jpk-force"


def _need(*paths: Path) -> None:
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        pytest.skip(f"real AFM sample file(s) not found in {AFM_DIR}: {', '.join(missing)}")


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_population_same_seed_byte_identical_file(tmp_path: Path, suffix: str) -> None:
    a, b, c = (tmp_path / f"{n}{suffix}" for n in "abc")
    base = ["population", "--scene", "cervical", "--n", "300", "--quiet", "--out"]
    assert main([*base, str(a), "--seed", "4"]) == 0
    assert main([*base, str(b), "--seed", "4"]) == 0
    assert main([*base, str(c), "--seed", "5"]) == 0
    assert _digest(a) == _digest(b)
    assert _digest(a) != _digest(c)
    df = read_table(a)
    assert len(df) == 300 and set(df["label"]) <= {"normal", "cancer"}
    validate_table(df, str(a), kind="population")


def test_population_csv_holds_the_exact_values(tmp_path: Path) -> None:
    from brushmap.data.synthetic.population import make_population
    from brushmap.scene import load_scene

    out = tmp_path / "p.csv"
    assert main(["population", "--n", "50", "--seed", "9", "--out", str(out)]) == 0
    expect = make_population(load_scene("cervical"), 50, seed=9)
    pd.testing.assert_frame_equal(read_table(out), expect, check_exact=True)


def test_population_in_a_fresh_process_gives_the_same_file(tmp_path: Path) -> None:
    """Same seed, same file, across interpreter runs (no hidden global state)."""
    out = tmp_path / "fresh.csv"
    code = (
        "import sys; from brushmap.cli import main; "
        f"sys.exit(main(['population', '--n', '200', '--seed', '1', '--out', {str(out)!r}]))"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    here = tmp_path / "here.csv"
    assert main(["population", "--n", "200", "--seed", "1", "--out", str(here)]) == 0
    assert _digest(out) == _digest(here)


def test_population_noise_free_and_user_errors(tmp_path: Path, capsys) -> None:
    out = tmp_path / "clean.parquet"
    assert main(["population", "--n", "20", "--noise-free", "--out", str(out)]) == 0
    assert (read_table(out)["peak_interval_Hz"] == 100.0).all()  # exact without noise
    assert "--n 0" in _error(capsys, ["population", "--n", "0", "--out", str(out)])
    assert "--out" in _error(capsys, ["population", "--n", "5", "--out", str(tmp_path / "p.txt")])
    assert "--seed -1" in _error(
        capsys, ["population", "--n", "5", "--seed", "-1", "--out", str(out)]
    )
    err = _error(capsys, ["population", "--n", "5", "--scene", "nope", "--out", str(out)])
    assert "unknown scene 'nope'" in err
    err = _error(capsys, ["population", "--n", "5", "--scene", "force-clamp", "--out", str(out)])
    assert "population" in err


def test_simulate_map_writes_a_valid_map(tmp_path: Path, capsys) -> None:
    out = tmp_path / "map.nc"
    argv = ["simulate-map", "--shape", "16x24", "--seed", "2", "--out", str(out), "--quiet"]
    assert main([*argv, "--pixel-size-m", "1.5e-6"]) == 0
    ds = read_netcdf(out)
    assert ds.sizes == {"y": 16, "x": 24}
    assert ds.attrs["seed"] == 2 and ds.attrs["kind"] == "simulated"
    assert float(ds["y_m"][2, 0]) == pytest.approx(3e-6)
    validate_map(ds, str(out))
    assert int(ds["is_cancer"].sum()) == round(0.3 * 16 * 24)


@pytest.mark.parametrize("shape", ["64", "64by64", "0x8", "8x8x8"])
def test_simulate_map_bad_shape_names_the_flag(tmp_path: Path, capsys, shape: str) -> None:
    err = _error(capsys, ["simulate-map", "--shape", shape, "--out", str(tmp_path / "m.nc")])
    assert "--shape" in err


def test_simulate_map_bad_outputs(tmp_path: Path, capsys) -> None:
    err = _error(capsys, ["simulate-map", "--shape", "4x4", "--out", str(tmp_path / "m.csv")])
    assert "--out" in err and ".nc" in err
    err = _error(capsys, ["simulate-map", "--shape", "4x4", "--out", str(tmp_path / "no/m.nc")])
    assert "does not exist" in err
    err = _error(
        capsys,
        ["simulate-map", "--shape", "4x4", "--pixel-size-m", "0", "--out", str(tmp_path / "m.nc")],
    )
    assert "--pixel-size-m 0" in err and "(0, 0.01]" in err


def test_read_force_map(tmp_path: Path) -> None:
    _need(MAP)
    out = tmp_path / "measured.nc"
    assert main(["read", str(MAP), "--out", str(out), "--qs-indentation-m", "1e-7"]) == 0
    ds = read_netcdf(out)
    assert ds.sizes == {"y": 2, "x": 2}
    f = ds["qs_force_N"].values
    assert np.isfinite(f).all()
    # plausible for the recorded spring constant: a deflection of 10 nm to 1 µm
    k = ds["spring_constant_N_per_m"].values
    assert ((f > k * 10e-9) & (f < k * 1e-6)).all()
    assert ds.attrs["channels"] == "qs_force_N"
    validate_map(ds, str(out))


def test_read_with_indentation_and_scene(tmp_path: Path) -> None:
    _need(MAP)
    end, at = tmp_path / "end.nc", tmp_path / "at.nc"
    assert main(["read", str(MAP), "--out", str(end)]) == 0
    argv = ["read", str(MAP), "--out", str(at), "--qs-indentation-m", "1e-7", "--scene", "cervical"]
    assert main(argv) == 0
    a, e = read_netcdf(at), read_netcdf(end)
    assert np.allclose(a["qs_indentation_m"].values, 100e-9)
    assert "qs_force_N" not in e  # no indentation: not defined (never the trigger setpoint)
    assert (a["qs_force_N"].values < e["approach_end_force_N"].values).all()
    assert 'name = "cervical"' in a.attrs["scene"]


def test_read_relaxation_and_bad_curve_together(tmp_path: Path) -> None:
    _need(SR, BAD)
    out = tmp_path / "two.nc"
    assert main(["read", str(SR), str(BAD), "--out", str(out)]) == 0
    ds = read_netcdf(out)
    assert ds.sizes == {"y": 1, "x": 2}
    assert np.isfinite(ds["relax_rate_per_s"].values[0, 0])
    assert ds["qc_flag"].values[0, 0] == "contact_at_start;indentation_exceeds_model"
    bad_flag = ds["qc_flag"].values[0, 1]
    assert bad_flag != "ok" and np.isnan(ds["relax_rate_per_s"].values[0, 1])


def test_read_errors_name_the_file_or_flag(tmp_path: Path, capsys) -> None:
    out = str(tmp_path / "m.nc")
    missing = tmp_path / "none.jpk-force"
    assert str(missing) in _error(capsys, ["read", str(missing), "--out", out])
    junk = tmp_path / "junk.jpk-force"
    junk.write_bytes(b"not an AFM file")
    assert str(junk) in _error(capsys, ["read", str(junk), "--out", out])
    _need(MAP)
    err = _error(capsys, ["read", str(MAP), "--out", out, "--qs-indentation-m=-5e-9"])
    assert "--qs-indentation-m -5e-09" in err
    assert "--out" in _error(capsys, ["read", str(MAP), "--out", str(tmp_path / "m.csv")])
    assert not Path(out).exists()


def test_read_refuses_broken_measured_files_in_one_line(tmp_path: Path, capsys) -> None:
    """Issue 13 'bad input': a truncated archive, a segment of an unknown type, a segment
    without a channel, a zero spring constant, a scene that contradicts the file → exit 2,
    one line naming the file (and the curve and key where there is one), nothing written."""
    import zipfile

    src = AFM_DIR / "microrheology_map4x4_2021-11-05.jpk-force-map"
    _need(src)
    raw = src.read_bytes()
    cases = {}
    trunc = tmp_path / "trunc.jpk-force-map"
    trunc.write_bytes(raw[: len(raw) // 2])
    cases[trunc] = ()

    def rewrite(name: str, edit) -> Path:
        out = tmp_path / name
        with zipfile.ZipFile(src) as zin, zipfile.ZipFile(out, "w") as zout:
            for item in zin.infolist():
                data = edit(item.filename, zin.read(item.filename))
                if data is not None:
                    zout.writestr(item, data)
        return out

    def style(fn, data):  # segment styles live in the shared header
        if fn == "shared-data/header.properties":
            return data.replace(b"settings.style=modulation", b"settings.style=wobble")
        return data

    def no_channel(fn, data):
        return None if fn == "index/2/segments/4/channels/vDeflection.dat" else data

    def zero_k(fn, data):
        if fn.endswith("header.properties"):
            lines = data.decode("latin-1").split("\n")
            lines = [
                (ln.split("=")[0] + "=0.0")
                if ln.split("=")[0].endswith("conversion.force.scaling.multiplier")
                else ln
                for ln in lines
            ]
            return "\n".join(lines).encode("latin-1")
        return data

    cases[rewrite("style.jpk-force-map", style)] = ("curve", "segment", "style")
    cases[rewrite("channel.jpk-force-map", no_channel)] = ("curve 2", "segment 4", "vDeflection")
    cases[rewrite("k0.jpk-force-map", zero_k)] = ("spring",)
    for path, words in cases.items():
        out = tmp_path / f"{path.stem}.nc"
        err = _error(capsys, ["read", str(path), "--out", str(out)])
        assert str(path) in err, err
        for w in words:
            assert w in err, (w, err)
        assert not out.exists()
    scene = tmp_path / "wrong.toml"
    scene.write_text('base = "cervical"\n[cantilever]\nspring_constant_N_per_m = 0.05\n')
    out = tmp_path / "w.nc"
    err = _error(capsys, ["read", str(src), "--scene", str(scene), "--out", str(out)])
    assert "spring_constant_N_per_m" in err and str(src) in err and not out.exists()


def test_scene_keep_all_channels_skips_the_screen(tmp_path, capsys):
    """``--keep-all-channels``: the microrheology scene keeps all 13 channels and no
    left_out_note (the screen itself: tests/inference/test_measured_map.py, slow)."""
    from brushmap.scene import load_scene

    mr = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
    mr = mr / "microrheology_map4x4_2021-11-05.jpk-force-map"
    if not mr.is_file():
        pytest.skip(f"{mr} not present")
    out = tmp_path / "k.toml"
    argv = ["scene", str(mr), "--out", str(out), "--tip-radius-m", "5e-6", "--quiet"]
    assert main([*argv, "--keep-all-channels"]) == 0
    sc = load_scene(out)
    assert len(sc.features) == 13 and sc.measured.left_out_note is None
    assert "left_out" not in capsys.readouterr().err
