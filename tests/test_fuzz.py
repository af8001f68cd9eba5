"""Fuzzing the input edges of the CLI with hypothesis.

Every bad input (parameter tables, scene TOML, AFM files, NetCDF maps) must end
with exit code 2 and exactly one stderr line naming the input, no traceback,
nothing at the output path and no temporary file left; valid inputs drawn by the
same strategies must succeed (exit 0). Most cases call ``brushmap.cli.main``
in-process for speed; a few run the console script as a subprocess to prove
"no traceback" end to end (in-process, pytest swallows warnings that a real run
would print).
"""

from __future__ import annotations

import contextlib
import io
import math
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from brushmap.cli import main
from tests.fuzz_afm import MODES

AFM_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "afm"

FUZZ = settings(
    deadline=None,
    max_examples=30,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

#: Parameter columns that are independent (no cross-column rules) and their
#: physically sensible ranges (inside the schema's ranges).
SAFE = {
    "brush_density_per_m2": (1e12, 1e15),
    "brush_stiffness_N_per_m": (1e-3, 1.0),
    "brush_length_m": (1e-7, 1e-5),
    "area_ratio": (1e-6, 1e-2),
    "cell_length_m": (1e-6, 5e-5),
    "e0_Pa": (10.0, 1e4),
    "e1_Pa": (10.0, 1e4),
    "alpha_per_s": (1e-3, 10.0),
}
BAD_VALUES = ["nan", "inf", "-inf", "-1.5", "1e300", "abc", "0x1F", "True", "1,5", ""]


# --------------------------------------------------------------------------- helpers
@contextlib.contextmanager
def workdir():
    d = Path(tempfile.mkdtemp(prefix="brushmap-fuzz-"))
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


def run_main(argv: list[str], capsys) -> tuple[int, list[str]]:
    capsys.readouterr()
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse usage errors
        rc = e.code
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return rc, err.strip().splitlines()


def leftovers(d: Path, keep: set[str]) -> list[str]:
    """Files or folders in ``d`` other than the inputs (outputs, .part, run folders)."""
    return sorted(p.name for p in d.iterdir() if p.name not in keep)


def assert_clean_failure(rc, lines, name: str, d: Path, keep: set[str]) -> None:
    assert rc == 2, lines
    assert len(lines) == 1, lines
    assert name in lines[0], f"{name!r} not named in {lines[0]!r}"
    assert leftovers(d, keep) == [], "a failed run left files behind"


def cli_subprocess(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "brushmap.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
    )


def log_uniform(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(math.log10(lo), math.log10(hi)).map(lambda x: float(10.0**x))


@st.composite
def valid_tables(draw) -> pd.DataFrame:
    cols = draw(st.lists(st.sampled_from(sorted(SAFE)), min_size=0, max_size=5, unique=True))
    n = draw(st.integers(1, 6))
    data = {"cell_id": [f"c{i}" for i in range(n)]}
    for c in cols:
        data[c] = draw(st.lists(log_uniform(*SAFE[c]), min_size=n, max_size=n))
    if draw(st.booleans()) and "brush_density_per_m2" in cols:
        data["brush_density_per_m2"][0] = 0.0  # no brush (the SLS alone)
    return pd.DataFrame(data)


@st.composite
def bad_csv_texts(draw) -> str:
    """A valid table with one defect: a bad value, a ragged row or an unknown column."""
    df = draw(valid_tables())
    cols = [c for c in df.columns if c != "cell_id"]
    kind = draw(st.sampled_from(["value", "ragged", "unknown-column", "duplicate-column"]))
    if kind == "value" or not cols:
        if not cols:
            df["e0_Pa"] = 230.0
            cols = ["e0_Pa"]
        col = draw(st.sampled_from(cols))
        row = draw(st.integers(0, len(df) - 1))
        df[col] = df[col].astype(object)
        df.loc[row, col] = draw(st.sampled_from(BAD_VALUES))
        return df.to_csv(index=False)
    text = df.to_csv(index=False)
    if kind == "ragged":
        # one long row among others (every row long is test_uniformly_ragged_csv)
        lines = text.splitlines()
        if len(lines) < 3:
            lines.append(lines[-1])
        i = draw(st.integers(1, len(lines) - 1))
        lines[i] += ",1.0,2.0"
        return "\n".join(lines) + "\n"
    if kind == "duplicate-column":
        header, _, body = text.partition("\n")
        c = draw(st.sampled_from(cols))
        first = header.split(",")
        rows = [r.split(",") for r in body.splitlines()]
        j = first.index(c)
        return "\n".join([",".join([*first, c])] + [",".join([*r, r[j]]) for r in rows]) + "\n"
    name = draw(
        st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=20).filter(
            lambda s: s not in df.columns and s not in _KNOWN
        )
    )
    df[name] = 1.0
    return df.to_csv(index=False)


def _known_columns() -> set[str]:
    from brushmap.data.params import CARRIED_COLUMNS, PARAM_COLUMNS

    return set(PARAM_COLUMNS) | set(CARRIED_COLUMNS)


_KNOWN = _known_columns()

#: Files that are not a parameter table at all.
JUNK_FILES = st.one_of(
    st.just(b""),
    st.just(b"   \n\n"),
    st.just(b"cell_id,e0_Pa\n"),  # header only: no rows
    st.binary(min_size=1, max_size=400),
    st.just("e0_Pa\n\xe9\xe8\n".encode("latin-1")),  # not UTF-8
    st.just("\ufeffe0_Pa\n230\n".encode("utf-16")),
    st.just(b"PAR1\x00\x00junk"),
)


def features_argv(scene: str, params: Path, out: Path, *extra: str) -> list[str]:
    return [
        "features",
        "--scene",
        scene,
        "--params",
        str(params),
        "--out",
        str(out),
        "--scheduler",
        "sync",
        "--quiet",
        *extra,
    ]


# --------------------------------------------------------------------------- parameter tables
@FUZZ
@given(df=valid_tables(), fmt=st.sampled_from(["csv", "parquet"]))
def test_valid_tables_succeed(capsys, df, fmt):
    with workdir() as d:
        params = d / f"params.{fmt}"
        if fmt == "csv":
            df.to_csv(params, index=False)
        else:
            df.to_parquet(params, index=False)
        out = d / "features.csv"
        rc, lines = run_main(features_argv("force-clamp", params, out), capsys)
        assert rc == 0, lines
        got = pd.read_csv(out)
        assert len(got) == len(df)
        assert np.isfinite(got["qs_force_N"]).all()
        rc, lines = run_main(["modulus", "--params", str(params), "--freq-Hz", "100"], capsys)
        assert rc == 0, lines


@FUZZ
@given(text=bad_csv_texts(), command=st.sampled_from(["features", "modulus"]))
def test_bad_tables_exit_2(capsys, text, command):
    with workdir() as d:
        params = d / "params.csv"
        params.write_text(text)
        out = d / "out.csv"
        if command == "features":
            argv = features_argv("force-clamp", params, out)
        else:
            argv = ["modulus", "--params", str(params), "--freq-Hz", "100", "--out", str(out)]
        rc, lines = run_main(argv, capsys)
        assert_clean_failure(rc, lines, str(params), d, {"params.csv"})


@FUZZ
@given(blob=JUNK_FILES, suffix=st.sampled_from([".csv", ".parquet"]))
def test_junk_files_exit_2(capsys, blob, suffix):
    with workdir() as d:
        params = d / f"params{suffix}"
        params.write_bytes(blob)
        try:  # skip blobs that happen to be valid tables
            df = pd.read_csv(io.BytesIO(blob)) if suffix == ".csv" else None
            plausible = df is not None and len(df) > 0 and set(df.columns) <= _KNOWN
        except Exception:
            plausible = False
        assume(not plausible)
        for argv in (
            features_argv("force-clamp", params, d / "out.csv"),
            ["modulus", "--params", str(params), "--freq-Hz", "1", "--out", str(d / "m.csv")],
        ):
            rc, lines = run_main(argv, capsys)
            assert_clean_failure(rc, lines, str(params), d, {params.name})


@pytest.mark.parametrize("what", ["directory", "missing", "wrong-suffix", "no-permission"])
def test_unusable_paths_exit_2(capsys, tmp_path, what):
    params = tmp_path / "params.csv"
    if what == "directory":
        params.mkdir()
    elif what == "wrong-suffix":
        params = tmp_path / "params.txt"
        params.write_text("e0_Pa\n230\n")
    elif what == "no-permission":
        import os

        if os.geteuid() == 0:
            pytest.skip("root reads any file")
        params.write_text("e0_Pa\n230\n")
        params.chmod(0)
    keep = {p.name for p in tmp_path.iterdir()}
    for argv in (
        features_argv("force-clamp", params, tmp_path / "out.csv"),
        ["modulus", "--params", str(params), "--freq-Hz", "1"],
    ):
        rc, lines = run_main(argv, capsys)
        assert_clean_failure(rc, lines, str(params), tmp_path, keep)


def test_uniformly_ragged_csv_exit_2(capsys, tmp_path):
    params = tmp_path / "params.csv"
    params.write_text("cell_id,alpha_per_s\nc0,1.0,1.0,2.0\nc1,1.0,1.0,2.0\n")
    rc, lines = run_main(features_argv("force-clamp", params, tmp_path / "o.csv"), capsys)
    assert_clean_failure(rc, lines, str(params), tmp_path, {"params.csv"})


def test_bad_output_path_leaves_nothing(capsys, tmp_path):
    """A bad --out must fail before any work: no run folder, no temporary file."""
    params = tmp_path / "params.csv"
    params.write_text("e0_Pa\n230\n240\n")
    rc, lines = run_main(features_argv("force-clamp", params, tmp_path / "out.txt"), capsys)
    assert_clean_failure(rc, lines, "out.txt", tmp_path, {"params.csv"})
    out = tmp_path / "no-such-folder" / "out.csv"
    rc, lines = run_main(features_argv("force-clamp", params, out), capsys)
    assert_clean_failure(rc, lines, "no-such-folder", tmp_path, {"params.csv"})


def test_zero_long_brush_with_short_brush_no_warning(tmp_path):
    params = tmp_path / "params.csv"
    pd.DataFrame(
        {
            "brush_density_per_m2": [0.0],
            "brush_length_m": [2.6e-6],
            "short_brush_density_per_m2": [640e12],
            "short_brush_length_m": [0.45e-6],
        }
    ).to_csv(params, index=False)
    r = cli_subprocess(*features_argv("force-clamp", params, tmp_path / "o.csv"), cwd=tmp_path)
    assert r.returncode in (0, 2), r.stderr
    assert len(r.stderr.strip().splitlines()) <= 1, r.stderr


# --------------------------------------------------------------------------- scene TOML
BASE_SCENE = {
    "name": "fuzz",
    "stages": ["forward"],
    "cantilever": {"length_m": 200e-6, "quality_factor": 20.0},
    "protocol": {"kind": "force-clamp", "record_s": 8.0, "sample_rate_Hz": 2000.0},
    "solver": {"dqm_points": 9, "route": "steady"},
    "cell": {"e0_Pa": 230.0},
}


def toml_text(data: dict) -> str:
    import tomli_w

    return tomli_w.dumps(data)


@st.composite
def valid_scenes(draw) -> dict:
    s = {k: (dict(v) if isinstance(v, dict) else v) for k, v in BASE_SCENE.items()}
    s["cantilever"]["length_m"] = draw(st.floats(100e-6, 400e-6))
    s["cantilever"]["quality_factor"] = draw(st.floats(2.0, 200.0))
    s["solver"]["dqm_points"] = draw(st.integers(8, 15))  # `cantilever` shows 4 modes: N ≥ 8
    s["cell"]["e0_Pa"] = draw(st.floats(10.0, 1e4))
    return s


_WRONG_TYPES = st.one_of(
    st.text(max_size=8),
    st.lists(st.integers(), max_size=3),
    st.dictionaries(st.text("abc", min_size=1, max_size=3), st.integers(), max_size=2),
    st.booleans(),
)


@st.composite
def bad_scenes(draw) -> str:
    s = draw(valid_scenes())
    kind = draw(st.sampled_from(["unknown-key", "wrong-type", "out-of-range", "bad-choice"]))
    if kind == "unknown-key":
        sec = draw(st.sampled_from([None, "cantilever", "protocol", "solver", "cell"]))
        key = draw(st.sampled_from(["lenght_m", "__class__", "__init__", "eval", "x"]))
        (s if sec is None else s[sec])[key] = 1.0
    elif kind == "wrong-type":
        sec, key = draw(
            st.sampled_from(
                [
                    ("cantilever", "length_m"),
                    ("cantilever", "quality_factor"),
                    ("solver", "dqm_points"),
                    ("cell", "e0_Pa"),
                    ("protocol", "record_s"),
                ]
            )
        )
        v = draw(_WRONG_TYPES)
        assume(not isinstance(v, bool) or key != "dqm_points")
        s[sec][key] = v
    elif kind == "out-of-range":
        sec, key, v = draw(
            st.sampled_from(
                [
                    ("cantilever", "length_m", -1e-6),
                    ("cantilever", "length_m", 0.0),
                    ("cantilever", "length_m", math.inf),
                    ("cantilever", "quality_factor", -5.0),
                    ("cantilever", "quality_factor", math.nan),
                    ("solver", "dqm_points", 1),
                    ("solver", "dqm_points", 10**6),
                    ("cell", "e0_Pa", -230.0),
                    ("protocol", "sample_rate_Hz", 0.0),
                    ("protocol", "record_s", 1e-9),
                ]
            )
        )
        s[sec][key] = v
    else:
        sec, key = draw(st.sampled_from([("solver", "route"), ("protocol", "kind")]))
        s[sec][key] = draw(st.sampled_from(["bogus", "", "STEADY", "os.system"]))
    return toml_text(s)


def _utf8(b: bytes) -> bool:
    try:
        b.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


#: Scene files that are not TOML or not a scene (UTF-8; see test_non_utf8_scene_exit_2).
SCENE_JUNK = st.one_of(
    st.binary(min_size=1, max_size=300).filter(_utf8),
    st.text(max_size=200).map(str.encode),
    st.just(b"[cantilever\nlength_m = 1"),
    st.just(b"cantilever = 3"),
    st.just(b"[protocol]\nkind = 'force-clamp'\nrecord_s = 8.0\nrecord_s = 9.0\n"),
)


def scene_commands(scene: Path, d: Path) -> list[list[str]]:
    params = d / "params.csv"
    if not params.exists():
        params.write_text("e0_Pa\n230\n")
    return [
        features_argv(str(scene), params, d / "out.csv"),
        ["cantilever", "--scene", str(scene)],
    ]


@FUZZ
@given(data=valid_scenes())
def test_valid_scenes_succeed(capsys, data):
    with workdir() as d:
        scene = d / "scene.toml"
        scene.write_text(toml_text(data))
        for argv in scene_commands(scene, d):
            rc, lines = run_main(argv, capsys)
            assert rc == 0, lines


@FUZZ
@given(text=st.one_of(bad_scenes().map(str.encode), SCENE_JUNK))
def test_bad_scenes_exit_2(capsys, text):
    with workdir() as d:
        scene = d / "scene.toml"
        scene.write_bytes(text)
        from brushmap.scene import load_scene

        try:
            load_scene(scene)
            valid = True
        except Exception:
            valid = False
        assume(not valid)  # skip junk that happens to be a valid scene (e.g. an empty file)
        for argv in scene_commands(scene, d):
            rc, lines = run_main(argv, capsys)
            assert_clean_failure(rc, lines, str(scene), d, {"scene.toml", "params.csv"})


@pytest.mark.parametrize("blob", [b"\x80", b"name = \xff\xfe", "name='é'".encode("latin-1")])
def test_non_utf8_scene_exit_2(capsys, tmp_path, blob):
    scene = tmp_path / "scene.toml"
    scene.write_bytes(blob)
    for argv in scene_commands(scene, tmp_path):
        rc, lines = run_main(argv, capsys)
        assert_clean_failure(rc, lines, str(scene), tmp_path, {"scene.toml", "params.csv"})


def test_scene_toml_cannot_run_code(tmp_path, capsys):
    """TOML is data (tomllib): Python-looking payloads are strings or a SceneError."""
    from brushmap.scene import SceneError, load_scene

    marker = tmp_path / "PWNED"
    payload = f"__import__('os').system('touch {marker}')"
    texts = [
        f'name = "{payload}"\nstages = ["forward"]\n',
        f'name = "x"\ndescription = "{payload}"\n',
        f'name = "x"\n[cantilever]\n__class__ = "{payload}"\n',
        'name = "x"\n[solver]\nroute = "!!python/object/apply:os.system [\'true\']"\n',
        f'name = "x"\n[cell]\ne0_Pa = "{payload}"\n',
        'name = "x"\n[protocol]\nkind = "cos\\u0000\\nsystem\\n(S\'true\'\\ntR."\n',
    ]
    for i, text in enumerate(texts):
        path = tmp_path / f"s{i}.toml"
        path.write_text(text)
        try:
            scene = load_scene(path)
        except SceneError as e:
            assert str(path) in str(e)
        else:  # loaded: the payload is an inert string
            assert isinstance(scene.name, str) and isinstance(scene.description, str)
            assert payload in (scene.name + scene.description)
        rc, lines = run_main(["cantilever", "--scene", str(path)], capsys)
        assert rc in (0, 2)
    assert not marker.exists(), "loading a scene ran code"


# --------------------------------------------------------------------------- AFM files
needs_afm = pytest.mark.skipif(
    not AFM_DIR.is_dir(), reason=f"measured AFM files not found in {AFM_DIR}"
)


def _afm_files() -> list[Path]:
    return sorted(AFM_DIR.glob("*.jpk-*")) if AFM_DIR.is_dir() else []


def _has_read_command() -> bool:
    from brushmap.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return "read" in sub.choices


@needs_afm
@pytest.mark.parametrize("path", _afm_files(), ids=lambda p: p.name)
def test_real_afm_files_read(capsys, tmp_path, path):
    """Every shared file, the curator-rated bad curve included, reads (exit 0)."""
    if not _has_read_command():
        pytest.skip("brushmap read does not exist yet")
    out = tmp_path / "map.nc"
    rc, lines = run_main(["read", str(path), "--out", str(out), "--quiet"], capsys)
    assert rc == 0, lines
    assert out.is_file()


@needs_afm
@FUZZ
@given(
    src=st.sampled_from(_afm_files() or [Path("missing")]),
    how=st.sampled_from(["truncate", "flip", "junk-in-zip", "wrong-suffix", "empty", "random"]),
    frac=st.floats(0.0, 0.95),
    seed=st.integers(0, 2**16),
)
def test_broken_afm_files_exit_2(capsys, src, how, frac, seed):
    import zipfile

    raw = src.read_bytes()
    rng = np.random.default_rng(seed)
    with workdir() as d:
        bad = d / f"broken{''.join(src.suffixes)}"
        if how == "truncate":
            bad.write_bytes(raw[: int(len(raw) * frac)])
        elif how == "flip":  # corrupt bytes inside the archive
            b = bytearray(raw)
            idx = rng.integers(0, len(b), size=max(1, len(b) // 50))
            for i in idx:
                b[i] ^= 0xFF
            bad.write_bytes(bytes(b))
        elif how == "junk-in-zip":
            with zipfile.ZipFile(bad, "w") as z:
                z.writestr("header.properties", rng.bytes(200))
                z.writestr("segments/0/segment-header.properties", b"x=1\n")
        elif how == "wrong-suffix":
            bad = d / "curve.txt"
            bad.write_bytes(raw)
        elif how == "empty":
            bad.write_bytes(b"")
        else:
            bad.write_bytes(rng.bytes(int(1 + 5000 * frac)))
        out = d / "map.nc"
        if _has_read_command():
            rc, lines = run_main(["read", str(bad), "--out", str(out), "--quiet"], capsys)
            if how == "flip" and rc == 0:  # the flips missed everything that is read
                return
            assert_clean_failure(rc, lines, str(bad), d, {bad.name})
        else:
            from brushmap.data.measured import MeasuredFileError, read_measured_map

            with pytest.raises(MeasuredFileError, match=str(bad)):
                read_measured_map([bad])


# --------------------------------------------------------------------------- NetCDF maps
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small model and a valid simulated map (for the commands that read maps)."""
    d = tmp_path_factory.mktemp("fuzz-model")
    model = d / "model.skops"
    argv = ["train", "--scene", "cervical", "--n", "300", "--out", str(model)]
    argv += ["--candidates", "logistic-linear", "--quiet"]
    if main(argv) != 0:
        pytest.skip("brushmap train failed; cannot test classify on maps")
    good = d / "map.nc"
    assert main(["simulate-map", "--shape", "4x5", "--out", str(good), "--quiet"]) == 0
    return {"model": model, "map": good}


@st.composite
def bad_maps(draw, good: Path) -> tuple[str, bytes | None, object]:
    import xarray as xr

    kind = draw(st.sampled_from(["truncate", "random", "no-features", "wrong-dims", "text"]))
    raw = good.read_bytes()
    if kind == "truncate":
        return kind, raw[: draw(st.integers(0, len(raw) - 1))], None
    if kind == "random":
        return kind, draw(st.binary(min_size=0, max_size=2000)), None
    if kind == "text":
        return kind, b"y,x,qs_force_N\n0,0,1e-12\n", None
    with xr.open_dataset(good, engine="h5netcdf") as ds:
        ds = ds.load()
    feats = [v for v in ds.data_vars if v in ("qs_force_N", "hf_amplitude_m", "hf_phase_rad")]
    if kind == "no-features":
        return kind, None, ds.drop_vars([v for v in ds.data_vars if v in feats or "_" in v])
    return kind, None, xr.Dataset({f: (("a", "b", "c"), np.ones((2, 2, 2))) for f in feats})


@FUZZ
@given(data=st.data())
def test_bad_maps_exit_2_for_classify(capsys, trained, data):
    case = data.draw(bad_maps(trained["map"]))
    kind, blob, ds = case
    with workdir() as d:
        bad = d / "map.nc"
        if blob is not None:
            bad.write_bytes(blob)
        else:
            ds.to_netcdf(bad, engine="h5netcdf")
        out = d / "classified.nc"
        argv = ["classify", str(bad), "--model", str(trained["model"]), "--out", str(out)]
        rc, lines = run_main([*argv, "--quiet"], capsys)
        assert_clean_failure(rc, lines, str(bad), d, {"map.nc"})


@pytest.mark.parametrize("value", [np.inf, -1.0, 1e300], ids=["inf", "negative", "huge"])
def test_out_of_range_map_values_exit_2_for_classify(capsys, trained, tmp_path, value):
    import xarray as xr

    with xr.open_dataset(trained["map"], engine="h5netcdf") as ds:
        ds = ds.load()
    vals = ds["hf_amplitude_m"].values.copy()
    vals.flat[0] = value
    bad = tmp_path / "map.nc"
    ds.assign(hf_amplitude_m=(ds["hf_amplitude_m"].dims, vals)).to_netcdf(bad, engine="h5netcdf")
    out = tmp_path / "classified.nc"
    argv = ["classify", str(bad), "--model", str(trained["model"]), "--out", str(out), "--quiet"]
    rc, lines = run_main(argv, capsys)
    assert_clean_failure(rc, lines, str(bad), tmp_path, {"map.nc"})


def test_valid_map_classifies(capsys, trained, tmp_path):
    out = tmp_path / "classified.nc"
    argv = ["classify", str(trained["map"]), "--model", str(trained["model"]), "--out", str(out)]
    rc, lines = run_main([*argv, "--quiet"], capsys)
    assert rc == 0, lines
    assert out.is_file()


def test_model_file_with_pickle_payload_cannot_run_code(capsys, trained, tmp_path):
    """An untrusted model file: a pickle that would run code is refused (exit 2)."""
    import pickle
    import zipfile

    marker = tmp_path / "PWNED"

    class Payload:
        def __reduce__(self):
            return (Path.touch, (marker,))

    evil = tmp_path / "evil.skops"
    with zipfile.ZipFile(evil, "w") as z:
        z.writestr("schema.json", '{"__class__": "Path", "__module__": "pathlib"}')
        z.writestr("model.pkl", pickle.dumps(Payload()))
    plain = tmp_path / "plain.skops"
    plain.write_bytes(pickle.dumps(Payload()))
    for model in (evil, plain):
        out = tmp_path / "c.nc"
        argv = ["classify", str(trained["map"]), "--model", str(model), "--out", str(out)]
        rc, lines = run_main([*argv, "--quiet"], capsys)
        assert rc == 2 and len(lines) == 1 and str(model) in lines[0], lines
        assert not out.exists()
    assert not marker.exists(), "loading a model file ran code"


# --------------------------------------------------------------------------- end to end
@pytest.mark.parametrize(
    "case",
    ["junk-table", "nan-table", "junk-scene", "unknown-key-scene", "junk-afm", "junk-map"],
)
def test_subprocess_no_traceback(tmp_path, case):
    """The console script, not main(): exit 2, one line, no traceback, nothing written."""
    params = tmp_path / "params.csv"
    params.write_text("e0_Pa\n230\n")
    scene = "force-clamp"
    keep = {"params.csv"}
    name = str(params)
    if case == "junk-table":
        params.write_bytes(bytes(range(256)) * 3)
        argv = features_argv(scene, params, tmp_path / "out.csv")
    elif case == "nan-table":
        params.write_text("e0_Pa,brush_length_m\n230,nan\n")
        argv = features_argv(scene, params, tmp_path / "out.csv")
    elif case in ("junk-scene", "unknown-key-scene"):
        s = tmp_path / "scene.toml"
        s.write_bytes(b"\x00\x01[[[" if case == "junk-scene" else b"name='x'\n[cell]\nfoo=1\n")
        keep.add("scene.toml")
        name = str(s)
        argv = features_argv(str(s), params, tmp_path / "out.csv")
    elif case == "junk-afm":
        if not _has_read_command():
            pytest.skip("brushmap read does not exist yet")
        f = tmp_path / "x.jpk-force"
        f.write_bytes(b"PK\x03\x04" + bytes(100))
        keep.add(f.name)
        name = str(f)
        argv = ["read", str(f), "--out", str(tmp_path / "m.nc"), "--quiet"]
    else:
        f = tmp_path / "map.nc"
        f.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(200))
        keep.add(f.name)
        name = str(f)
        argv = ["classify", str(f), "--model", str(tmp_path / "none.skops")]
        argv += ["--out", str(tmp_path / "c.nc"), "--quiet"]
        name = str(tmp_path)  # either input may be named first
    r = cli_subprocess(*argv, cwd=tmp_path)
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and name in lines[0], r.stderr
    assert leftovers(tmp_path, keep) == []


# --------------------------------------------------------------------------- seeded corruptions
#: Corruptions that the reader refuses or reads fast (header and archive damage); flipped
#: channel bytes are read through the whole featurisation (seconds per case): slow.
_FAST_MODES = tuple(m for m in MODES if m != "flip-data")


@needs_afm
@pytest.mark.parametrize("mode", _FAST_MODES)
@pytest.mark.parametrize("path", _afm_files(), ids=lambda p: p.name)
def test_seeded_corruptions_of_every_shared_file(tmp_path, path, mode):
    """Issue 23 §4: truncation, archive byte flips, header byte flips, a missing segment
    entry, a spring constant of the wrong type — on every shared AFM file: exit 2 with one
    line naming the file, or a valid map; never a traceback, library noise on the
    terminal, a hang past 60 s or a half-written file (tests/fuzz_afm.py)."""
    from tests.fuzz_afm import corrupt, run_read

    bad = tmp_path / f"broken{path.suffix}"
    corrupt(path, bad, mode, seed=0)
    res = run_read(bad, tmp_path / "map.nc", timeout_s=60)
    assert res["outcome"] in ("refused", "flagged", "ok"), res
    if mode in ("truncate", "drop-segment", "spring-type"):
        assert res["outcome"] == "refused", res  # never a map from a file missing its parts


@needs_afm
@pytest.mark.slow
@pytest.mark.parametrize("path", _afm_files(), ids=lambda p: p.name)
def test_seeded_channel_byte_flips_of_every_shared_file(tmp_path, path):
    """Flipped bytes inside the deflection data (a valid archive with corrupt numbers):
    one line, or a valid map whose flags say so (``spikes`` in ``qc_flag``: every case
    ran is caught), never a crash and never an unflagged map."""
    from tests.fuzz_afm import corrupt, run_read

    bad = tmp_path / f"broken{path.suffix}"
    corrupt(path, bad, "flip-data", seed=0)
    res = run_read(bad, tmp_path / "map.nc", timeout_s=120)
    assert res["outcome"] in ("refused", "flagged"), res
    if res["outcome"] == "flagged":
        from brushmap.data.io import read_netcdf

        flags = np.asarray(read_netcdf(tmp_path / "map.nc")["qc_flag"].values).ravel()
        assert any("spikes" in str(f) for f in flags), flags


@needs_afm
@pytest.mark.parametrize("command", ["read", "scene"])
def test_csv_and_one_point_curve_in_a_subprocess(tmp_path, command):
    """Issue 23: a CSV given to read/scene, and a one-point approach: one line naming the
    file (and the curve), no afmformats traceback, no LAPACK or RuntimeWarning lines."""
    import re
    import zipfile

    csv = tmp_path / "table.csv"
    csv.write_text("a,b\n1,2\n")
    src = AFM_DIR / "fmt-jpk-fd_spot3-0192.jpk-force"
    one = tmp_path / "one.jpk-force"
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(one, "w") as zo:
        for info in zi.infolist():
            b = zi.read(info.filename)
            if info.filename.startswith("segments/0/"):
                if info.filename.endswith(".dat"):
                    b = b[:2]  # one short integer per channel
                else:
                    b = re.sub(rb"num-points=\d+", b"num-points=1", b)
            zo.writestr(info, b)
    ext = ".toml" if command == "scene" else ".nc"
    extra = [] if command == "scene" else ["--qs-indentation-m", "1e-7"]
    r = cli_subprocess(command, str(csv), "--out", str(tmp_path / f"o{ext}"), cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and str(csv) in r.stderr, r.stderr
    r = cli_subprocess(
        command, str(one), "--out", str(tmp_path / f"p{ext}"), "--quiet", *extra, cwd=tmp_path
    )
    assert "DLASCL" not in r.stdout + r.stderr and "Warning" not in r.stderr, r.stderr
    if command == "scene":
        assert r.returncode == 2, r.stderr
        line = r.stderr.strip()
        assert len(line.splitlines()) == 1 and str(one) in line and "curve 0" in line, line
    else:  # read keeps the curve, flagged
        assert r.returncode == 0 and r.stderr == "", r.stderr
