"""Issue 22 §1: library errors name parameters, not flags; the CLI translates them.

Both sides of each message: the library's text names the Python parameter (``chains``,
``draws_out``, ``tip_radius_m``), and the one line the CLI prints names the flag
(``--chains``, ``--draws-out``, ``--tip-radius-m``) through one mapping
(:func:`brushmap.cli.options.command_flags` and :func:`~brushmap.cli.options.translate_message`).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import brushmap
from brushmap.batch import BatchError, Runner
from brushmap.cli import build_parser, main
from brushmap.cli.options import command_flags, translate_message
from brushmap.data.afm.measured_scene import tip_spec
from brushmap.inference.run import file_thin
from brushmap.inference.sampling import SamplerSettings
from brushmap.scene import SceneError
from brushmap.studies.design import DesignError, DesignSettings

PKG = Path(brushmap.__file__).parent
FLAG = re.compile(r"(?<![\w-])--[a-z]")


def _flags(*argv: str) -> dict[str, str]:
    ap = build_parser()
    return command_flags(ap, ap.parse_args(list(argv)))


INFER = ("infer", "x.csv", "--scene", "cervical", "--out", "o.nc", "--summary", "s.csv")
SCENE = ("scene", "f.jpk-force", "--out", "s.toml")


def _raised(fn, exc=ValueError) -> str:
    with pytest.raises(exc) as err:
        fn()
    msg = str(err.value)
    assert not FLAG.search(msg), f"the library names a flag: {msg}"
    return msg


@pytest.mark.parametrize(
    ("call", "library", "cli"),
    [
        (
            lambda: SamplerSettings.make(chains=1),
            "chains = 1: must be ≥ 2 for R-hat",
            "--chains = 1: must be ≥ 2 for R-hat",
        ),
        (
            lambda: SamplerSettings.make(target_accept=1.5),
            "target_accept = 1.5: must be in (0, 1)",
            "--target-accept = 1.5: must be in (0, 1)",
        ),
        (
            lambda: SamplerSettings.make(retries=-1),
            "retries = -1: must be an integer ≥ 0",
            "--retries = -1: must be an integer ≥ 0",
        ),
        (
            lambda: SamplerSettings.make(draws=5),
            "draws = 5: must be an integer ≥ 10",
            "--draws = 5: must be an integer ≥ 10",
        ),
        (
            lambda: file_thin(SamplerSettings(), 10, 3, thin=2, draws_out=100),
            "thin and draws_out: give one of them",
            "--thin and --draws-out: give one of them",
        ),
        (
            lambda: file_thin(SamplerSettings(), 10, 3, draws_out=2),
            "draws_out = 2: must be an integer ≥ the number of chains",
            "--draws-out = 2: must be an integer ≥ the number of chains",
        ),
        (
            lambda: Runner("sync", n_workers=0),
            "n_workers = 0: must be an integer ≥ 1",
            "--cores = 0: must be an integer ≥ 1",
        ),
        (
            lambda: Runner("cluster"),
            "scheduler 'cluster': expected local, sync or tcp://host:port",
            "--scheduler 'cluster': expected local, sync or tcp://host:port",
        ),
    ],
)
def test_infer_messages_both_sides(call, library, cli):
    exc = BatchError if "scheduler" in library or "n_workers" in library else ValueError
    msg = _raised(call, exc)
    assert msg.startswith(library), msg
    assert translate_message(msg, _flags(*INFER)).startswith(cli)


@pytest.mark.parametrize(
    ("kw", "library", "cli"),
    [
        (
            {"shape": "sphere"},
            "tip_shape 'sphere': needs tip_radius_m",
            "--tip-shape 'sphere': needs --tip-radius-m",
        ),
        (
            {"shape": "cone"},
            "tip_shape 'cone': needs tip_half_angle_deg",
            "--tip-shape 'cone': needs --tip-half-angle-deg",
        ),
        (
            {"shape": "column", "radius_m": 1e-6},
            "tip_radius_m is for tip_shape='sphere', not column",
            "--tip-radius-m is for --tip-shape sphere, not column",
        ),
        (
            {"shape": "sphere", "radius_m": 1.0},
            "tip_radius_m = 1.0: expected",
            "--tip-radius-m = 1.0: expected",
        ),
    ],
)
def test_scene_messages_both_sides(kw, library, cli):
    args = {"shape": None, "radius_m": None, "half_angle_deg": None, "poisson_ratio": None}
    msg = _raised(lambda: tip_spec(*{**args, **kw}.values(), None), SceneError)
    assert msg.startswith(library), msg
    assert translate_message(msg, _flags(*SCENE)).startswith(cli)


def test_design_message_both_sides():
    msg = _raised(lambda: DesignSettings(n_cells=10), DesignError)
    assert msg.startswith("n_cells 10: need at least 50")
    said = translate_message(msg, _flags("design", "--out", "d"))
    assert said.startswith("--n-cells 10: need at least 50")


def test_translation_leaves_words_and_scene_keys_alone():
    flags = {
        **_flags(*SCENE),  # --out, --base, --name, --lever, --qs-indentation-m, ...
        **_flags("classify", "m.nc", "--model", "m.skops", "--out", "o.nc"),  # --model
    }
    for text in (
        "the base scene's lever has no beam geometry",  # plain words, not subjects
        "read with [measured] qs_indentation_m set",  # a scene key after ]
        "f.jpk-force: out of range",  # a word at a clause start but not a subject
        "'tip_radius_m' is a column name",  # quoted
        "/tmp/out/name.toml: no such file",  # paths
        "x.nc: lacks qs_force_N (model channels: qs_force_N)",  # a word after the name
        "name cervical: a plain word is not a value",
    ):
        assert translate_message(text, flags) == text
    assert translate_message("give scene=S.toml or qs_indentation_m=1e-7", _flags(*SCENE)) == (
        "give scene=S.toml or --qs-indentation-m 1e-7"  # scene has no --scene: left alone
    )
    spatial = _flags("classify", "m.nc", "--model", "m.skops", "--out", "o.nc")
    assert translate_message("x.csv: spatial=True needs x, y", spatial) == (
        "x.csv: --spatial needs x, y"
    )
    assert translate_message("x.csv: group and spatial: use one of them", spatial) == (
        "x.csv: --group and --spatial: use one of them"
    )


def test_cli_prints_the_flag(tmp_path, capsys):
    """End to end: the library raises naming the parameter, the one line names the flag."""
    argv = [
        "infer", str(tmp_path / "x.csv"), "--scene", "cervical", "--out",
        str(tmp_path / "p.nc"), "--summary", str(tmp_path / "s.csv"), "--chains", "1",
    ]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["brushmap infer: error: --chains = 1: must be ≥ 2 for R-hat (method 'nuts')"]
    assert main(["design", "--out", str(tmp_path / "d"), "--n-cells", "10"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--n-cells 10: need at least 50 held-out cells" in err[0]
    assert main([*SCENE[:1], str(tmp_path / "f.jpk-force"), "--out", str(tmp_path / "s.toml"),
                 "--tip-shape", "sphere"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["brushmap scene: error: --tip-shape 'sphere': needs --tip-radius-m"]
    assert list(tmp_path.iterdir()) == []


def test_no_library_error_names_a_flag():
    """Every string in a ``raise`` outside brushmap/cli names parameters, not flags; a
    hint that names a whole other command (``brushmap train --channels …``) may."""
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        if "cli" in path.relative_to(PKG).parts[:1]:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Raise) or node.exc is None:
                continue
            for c in ast.walk(node.exc):
                if isinstance(c, ast.Constant) and isinstance(c.value, str):
                    text = c.value
                    if FLAG.search(text) and "brushmap " not in text:
                        bad.append(f"{path.relative_to(PKG)}:{node.lineno}: {text.strip()}")
    assert not bad, "\n".join(bad)
