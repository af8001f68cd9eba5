"""The forward commands of the CLI: outputs, carried columns and bad input (exit 2)."""

from __future__ import annotations

import argparse
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from brushmap.cli import build_parser, main
from brushmap.forward.cantilever import clamped_free_roots


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "brushmap.cli", *args], capture_output=True, text=True
    )


@pytest.fixture
def params(tmp_path):
    p = tmp_path / "params.csv"
    pd.DataFrame(
        {
            "cell_id": ["a", "b", "c"],
            "brush_density_per_m2": [300e12, 180e12, 0.0],
            "brush_length_m": [2.4e-6, 2.6e-6, 2.4e-6],
        }
    ).to_csv(p, index=False)
    return p


def test_every_command_has_help():
    ap = build_parser()
    sub = next(a for a in ap._actions if a.dest == "command")
    for name in sub.choices:
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0


def _command_paths(parser, path=()):
    """Every command path of the parser, nested groups (``bench accuracy``) included."""
    yield path
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _command_paths(sub, (*path, name))


def test_no_help_prints_a_doubled_percent(capsys):
    """argparse %-formats ``help=`` strings but prints a ``description`` as written: a
    "95 %%" in a description reached the user as "95 %%" (issue 21). Every --help output,
    the top level and every nested command, is checked as the user sees it."""
    paths = list(_command_paths(build_parser()))
    assert len(paths) > 20  # the walk reaches the nested commands
    for path in paths:
        with pytest.raises(SystemExit) as e:
            main([*path, "--help"])
        assert e.value.code == 0, path
        out = capsys.readouterr().out
        assert "usage:" in out, path
        assert "%%" not in out, f"brushmap {' '.join(path)} --help prints '%%'"
    # the two that printed it
    for cmd in (("design",), ("importance",)):
        with pytest.raises(SystemExit):
            main([*cmd, "--help"])
        assert "95 % interval" in " ".join(capsys.readouterr().out.split())


def test_features_table(params, tmp_path):
    out = tmp_path / "f.csv"
    assert (
        main(
            [
                "features",
                "--scene",
                "force-clamp",
                "--params",
                str(params),
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    df = pd.read_csv(out)
    assert list(df.columns[:3]) == ["cell_id", "brush_density_per_m2", "brush_length_m"]
    assert list(df.columns[3:]) == [
        "qs_force_N",
        "hf_amplitude_m",
        "hf_phase_rad",
        "lf_amplitude_m",
        "peak_interval_Hz",
        "indentation_fraction",  # MODEL.md §11 (issue 21 §1)
        "admissible",
    ]
    assert list(df.cell_id) == ["a", "b", "c"]
    assert df.qs_force_N.iloc[1] < df.qs_force_N.iloc[0]
    out2 = tmp_path / "f2.parquet"
    assert (
        main(
            [
                "features",
                "--scene",
                "relaxation",
                "--params",
                str(params),
                "--out",
                str(out2),
                "--route",
                "exact",
                "--quiet",
            ]
        )
        == 0
    )
    d2 = pd.read_parquet(out2)
    assert set(d2.columns[3:]) == {
        "relax_force_initial_N",
        "relax_force_final_N",
        "relax_rate_per_s",
        "qs_force_N",
        "indentation_fraction",
        "admissible",
    }


def test_signals_netcdf(params, tmp_path):
    out = tmp_path / "s.nc"
    scene = tmp_path / "short.toml"
    scene.write_text("[protocol]\nrecord_s = 0.1\n")
    assert (
        main(
            [
                "signals",
                "--scene",
                str(scene),
                "--params",
                str(params),
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    ds = xr.open_dataset(out)
    assert ds.u_dynamic_m.dims == ("frequency", "cell", "time")
    assert ds.sizes["time"] == 200 and ds.sizes["cell"] == 3
    assert ds.u_dynamic_m.attrs["units"] == "m" and "scene" in ds.attrs
    assert np.isfinite(ds.force_quasistatic_N.values).all()


def test_cantilever_csv():
    r = run("cantilever", "--modes", "4", "--dqm-points", "21")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0] == "mode,beta_l,frequency_Hz"
    bl = np.array([float(x.split(",")[1]) for x in lines[1:]])
    np.testing.assert_allclose(bl, clamped_free_roots(4), rtol=1e-7)


def test_modulus_table(params, tmp_path):
    out = tmp_path / "m.csv"
    assert (
        main(["modulus", "--params", str(params), "--freq-Hz", "1", "100", "--out", str(out)]) == 0
    )
    df = pd.read_csv(out)
    assert len(df) == 6
    sls = df[(df.cell_id == "c") & (df.frequency_Hz == 1)].iloc[0]
    w = 2 * np.pi
    assert sls.storage_modulus_Pa == pytest.approx(230 + 210 * w**2 / (0.125**2 + w**2))


@pytest.mark.parametrize(
    "content, words",
    [
        ("cell_id,foo\n0,1\n", ["unknown column 'foo'", "brush_density_per_m2"]),
        ("brush_density_per_m2\nnan\n", ["brush_density_per_m2", "row 0"]),
        ("brush_density_per_m2\n1e12\n-5\n", ["brush_density_per_m2", "row 1"]),
        ("e0_Pa\n0\n", ["e0_Pa", "row 0"]),
        ("e0_Pa\nabc\n", ["e0_Pa", "not a number"]),
        ("", ["empty"]),
    ],
)
def test_bad_params_exit_2_without_output(tmp_path, content, words):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    out = tmp_path / "out.csv"
    r = run("features", "--scene", "force-clamp", "--params", str(p), "--out", str(out))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    for w in words:
        assert w in r.stderr
    assert not out.exists()
    assert not list(tmp_path.glob(".out.csv*"))


def test_bad_scene_and_missing_file_exit_2(tmp_path, params):
    r = run(
        "features", "--scene", "nope", "--params", str(params), "--out", str(tmp_path / "o.csv")
    )
    assert r.returncode == 2 and "built-in scenes" in r.stderr
    r = run(
        "features",
        "--scene",
        "force-clamp",
        "--params",
        str(tmp_path / "missing.csv"),
        "--out",
        str(tmp_path / "o.csv"),
    )
    assert r.returncode == 2 and "missing.csv" in r.stderr and "Traceback" not in r.stderr
    bad = tmp_path / "nyq.toml"
    bad.write_text("[protocol]\nsample_rate_Hz = 150.0\n")
    r = run(
        "features", "--scene", str(bad), "--params", str(params), "--out", str(tmp_path / "o.csv")
    )
    assert r.returncode == 2 and "Nyquist" in r.stderr
