"""Issue 23: one line for every mistake, units that cannot be off by 10^6, outputs checked
before any work, messages that say what is true."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from brushmap.cli import build_parser, main
from brushmap.fields import FIELDS

AFM_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "afm"
MAP = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
SPOT = AFM_DIR / "fmt-jpk-fd_spot3-0192.jpk-force"

needs_afm = pytest.mark.skipif(not MAP.is_file(), reason=f"AFM files not found in {AFM_DIR}")

#: Float options that are not physical quantities (probabilities of the sampler).
NOT_PHYSICAL = {"hdi_prob", "target_accept"}


def _one_line(capsys, argv: list[str]) -> str:
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def _commands() -> dict[str, argparse.ArgumentParser]:
    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_float_option_is_a_registered_quantity() -> None:
    """A float option either names a field of the registry (and is range-checked by the
    one generic check) or is a declared non-physical number: no unchecked unit."""
    from brushmap.cli.options import _option_field

    unchecked = []
    for name, p in _commands().items():
        for a in p._actions:
            if a.type is float and a.option_strings and a.dest not in NOT_PHYSICAL:
                if _option_field(a) is None:
                    unchecked.append(f"{name} {a.option_strings[-1]}")
    assert unchecked == []


def test_no_option_spells_a_unit_other_than_si() -> None:
    """Option names carry SI units like the columns (-m, not -nm/-um) in --help."""
    for name, p in _commands().items():
        for a in p._actions:
            if a.help == argparse.SUPPRESS:
                continue  # the old spellings, kept only as an error
            for flag in a.option_strings:
                assert not flag.endswith(("-nm", "-um", "-mm", "-nN", "-pN")), (name, flag)


@pytest.mark.parametrize(
    ("argv", "flag", "value", "field"),
    [
        (
            ["scene", str(MAP), "--out", "S.toml", "--tip-radius-m", "5"],
            "--tip-radius-m",
            "5",
            "tip_radius_m",
        ),
        (
            ["scene", str(MAP), "--out", "S.toml", "--contact-area-m2", "2e-6"],
            "--contact-area-m2",
            "2e-06",
            "contact_area_m2",
        ),
        (
            ["scene", str(MAP), "--out", "S.toml", "--qs-indentation-m", "140"],
            "--qs-indentation-m",
            "140",
            "qs_indentation_m",
        ),
        (
            ["scene", str(MAP), "--out", "S.toml", "--cell-length-m", "5"],
            "--cell-length-m",
            "5",
            "cell_length_m",
        ),
        (
            ["read", str(MAP), "--out", "M.nc", "--qs-indentation-m", "1.4e-16"],
            "--qs-indentation-m",
            "1.4e-16",
            "qs_indentation_m",
        ),
        (
            ["simulate-map", "--shape", "2x2", "--out", "M.nc", "--pixel-size-m", "2"],
            "--pixel-size-m",
            "2",
            "pixel_size_m",
        ),
        (
            ["modulus", "--params", "P.csv", "--freq-Hz", "10", "1e9"],
            "--freq-Hz",
            "1e+09",
            "frequency_Hz",
        ),
    ],
)
def test_physical_option_out_of_range_is_one_line(capsys, tmp_path, argv, flag, value, field):
    """exit 2, one line naming the option, the value and the registry's range."""
    argv = [
        a.replace("S.toml", str(tmp_path / "s.toml")).replace("M.nc", str(tmp_path / "m.nc"))
        for a in argv
    ]
    err = _one_line(capsys, argv)
    f = FIELDS[field]
    assert f"{flag} {value}:" in err and f"{f.lo:g}" in err and f"{f.hi:g}" in err, err
    assert list(tmp_path.iterdir()) == []  # refused before any work


def test_old_unit_spellings_point_to_the_new_option(capsys, tmp_path) -> None:
    out = str(tmp_path / "m.nc")
    err = _one_line(capsys, ["read", str(MAP), "--out", out, "--qs-indentation-nm", "140"])
    assert "--qs-indentation-nm is now --qs-indentation-m" in err and "1.4e-07" in err
    err = _one_line(
        capsys, ["simulate-map", "--shape", "2x2", "--out", out, "--pixel-size-um", "2"]
    )
    assert "--pixel-size-m 2e-06" in err


def test_toml_contact_values_use_the_registry_ranges() -> None:
    from brushmap.scene import SceneError, loads_scene

    base = 'base = "cervical"\n[contact]\nshape = "sphere"\n'
    with pytest.raises(SceneError, match=r"contact\.radius_m.*= 5\.0.*\[1e-09, 0\.0001\]"):
        loads_scene(base + "radius_m = 5\n", "t.toml")
    with pytest.raises(SceneError, match=r"cantilever\.contact_area_m2.*\(0, 1e-08\]"):
        loads_scene('base = "cervical"\n[cantilever]\ncontact_area_m2 = 2.2e-6\n', "t.toml")
    assert loads_scene(base + "radius_m = 5e-6\n", "t.toml").contact.radius_m == 5e-6


# --------------------------------------------------------------------------- output paths
@pytest.mark.parametrize(
    "argv",
    [
        ["simulate-map", "--shape", "2x2", "--out", "{file}/x.nc"],
        ["simulate-map", "--shape", "2x2", "--out", "/proc/x.nc"],
        ["population", "--n", "3", "--out", "{file}/x.csv"],
        ["report", "{file}", "--out", "{file}"],
        ["report", "{file}", "--out", "{file}/sub"],
    ],
)
def test_unwritable_outputs_are_refused_before_any_work(capsys, tmp_path, argv) -> None:
    """A file as a folder, a special file system: one line naming the path given (never
    an internal .part file), exit 2, before any work."""
    f = tmp_path / "a-file"
    f.write_text("x")
    argv = [a.replace("{file}", str(f)) for a in argv]
    err = _one_line(capsys, argv)
    given = argv[argv.index("--out") + 1]
    assert f"--out {given}:" in err and ".part" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


# --------------------------------------------------------------------------- messages
@needs_afm
def test_messages_say_what_is_true(capsys, tmp_path) -> None:
    # scene: the channel list and the indentation are not run together
    out = tmp_path / "s.toml"
    assert main(["scene", str(SPOT), "--out", str(out), "--tip-radius-m", "5e-6"]) == 0
    err = capsys.readouterr().err
    assert "channels: qs_force_N; qs_force_N read at" in err, err
    text = out.read_text()
    assert "(one curve)" in text and "median of 1 curves" not in text
    # read without an indentation: the trigger setpoint's value, never "nan N"
    from brushmap.data.afm.readers import read_measured_map

    why = read_measured_map([SPOT]).attrs["undefined_channels"]
    assert "nan N" not in why and "N here" in why and "every curve" not in why, why
    # the run log has a wall time, never null
    m = tmp_path / "m.nc"
    assert main(["read", str(SPOT), "--out", str(m), "--quiet"]) == 0
    log = json.loads(Path(str(m) + ".log.json").read_text())
    assert isinstance(log["wall_time_s"], float) and log["wall_time_s"] > 0
