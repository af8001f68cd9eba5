"""Issue 22 §3: the CLI is a package, one module per command group, shared options
declared once, and a command module that fails to import is an error."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from brushmap.cli import app as cli_main
from brushmap.cli import build_parser, main

COMMANDS = {
    "forward": {"features", "signals", "cantilever", "modulus"},
    "data": {"population", "simulate-map", "read", "scene"},
    "classify": {"train", "classify", "importance", "ceiling"},
    "infer": {"infer"},
    "bench": {"bench"},
    "demo": {"demo", "report"},
    "design": {"design"},
}


def _subparsers(ap: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    return next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction)).choices


def test_every_command_module_registers_its_commands():
    import importlib

    assert set(cli_main.COMMAND_MODULES) == set(COMMANDS)
    for name, commands in COMMANDS.items():
        mod = importlib.import_module(f"brushmap.cli.{name}")
        ap = argparse.ArgumentParser()
        mod.register(ap.add_subparsers())
        assert set(_subparsers(ap)) == commands, name
    assert set(_subparsers(build_parser())) == set().union(*COMMANDS.values())


def test_a_command_module_that_fails_to_import_is_an_error(monkeypatch):
    monkeypatch.setattr(cli_main, "COMMAND_MODULES", (*cli_main.COMMAND_MODULES, "no_such"))
    with pytest.raises(ModuleNotFoundError, match="brushmap.cli.no_such"):
        build_parser()


def test_shared_options_are_declared_once():
    """Every --scheduler, --run-dir, --keep-run, --quiet and seed option of every command
    is the same declaration (same type, default, help) from brushmap.cli.options."""
    seen: dict[str, set] = {}
    for cmd, p in _subparsers(build_parser()).items():
        for a in p._actions:
            flag = a.option_strings[-1] if a.option_strings else None
            if flag in ("--scheduler", "--keep-run", "--quiet", "--chunk-size"):
                seen.setdefault(flag, set()).add((a.type, a.default, a.help))
            if flag == "--run-dir":
                seen.setdefault(flag, set()).add((a.type, a.default, a.help.split(";")[1]))
            if a.dest == "seed" or a.dest.endswith("_seed"):
                assert a.type is int, (cmd, flag)
    for flag, decls in seen.items():
        assert len(decls) == 1, (flag, decls)


def test_seed_is_checked_in_every_command(tmp_path, capsys):
    for argv in (
        ["population", "--n", "3", "--seed", "-1", "--out", str(tmp_path / "p.csv")],
        ["design", "--out", str(tmp_path / "d"), "--seed", "-1"],
        ["train", "--scene", "cervical", "--out", str(tmp_path / "m.skops"), "--seed", "-1"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--seed -1: expected a whole number in [0, 2**63)" in err[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("module", ["brushmap", "brushmap.cli"])
def test_python_dash_m(module):
    r = subprocess.run(
        [sys.executable, "-m", module, "--version"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0 and r.stdout.startswith("brushmap "), r.stderr
