"""Helpers shared by the ``brushmap`` command modules (imports nothing of the commands).

:mod:`brushmap.cli` and its command modules (``brushmap.cli.*``) import from here, so no command
module needs to import :mod:`brushmap.cli` back.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from dataclasses import replace
from pathlib import Path

__all__ = [
    "CLIError",
    "add_batch",
    "add_common",
    "add_renamed",
    "add_run_dir",
    "add_scheduler",
    "add_seed",
    "check_physical_options",
    "check_seed_options",
    "check_output",
    "check_output_folder",
    "check_output_paths",
    "command_flags",
    "progress",
    "progress_for",
    "say",
    "scheduler_runner",
    "translate_message",
]


class CLIError(ValueError):
    """A usage error found after parsing (message is shown, exit code 2)."""


def _progress_enabled(args: argparse.Namespace) -> bool:
    return not getattr(args, "quiet", False) and sys.stderr.isatty()


def progress(iterable, *, total: int | None = None, desc: str = "", args=None, enabled=None):
    """tqdm progress bar on stderr, off with ``--quiet`` or when stderr is not a terminal."""
    from tqdm.auto import tqdm

    on = enabled if enabled is not None else (args is None or _progress_enabled(args))
    return tqdm(iterable, total=total, desc=desc, disable=not on, leave=False, file=sys.stderr)


def scheduler_runner(args: argparse.Namespace, desc: str):
    """``runner(fn, tasks)`` running chunk tasks on ``--scheduler`` (see brushmap.batch);
    the results are in task order and identical to a sync run."""
    from ..batch import Runner  # the one way the library reaches Dask

    return Runner(args.scheduler, progress=progress_for(args), desc=desc)


def progress_for(args: argparse.Namespace):
    """``progress(iterable, total=, desc=)`` of the library's callbacks: a bar on stderr
    unless ``--quiet`` (see :func:`progress`)."""
    return lambda it, **kw: progress(it, args=args, **kw)


def add_scheduler(p) -> None:
    """``--scheduler`` of every batch command (see brushmap.batch)."""
    p.add_argument(
        "--scheduler",
        default="local",
        help="local (embedded Dask LocalCluster, default), sync (in-process) or the "
        "address of a Dask scheduler, tcp://host:port",
    )


def add_run_dir(p, what: str = "chunks") -> None:
    """``--run-dir`` and ``--keep-run`` of every resumable command (brushmap.batch)."""
    p.add_argument(
        "--run-dir",
        type=Path,
        default=None,
        help=f"folder for finished {what}; rerunning the same command resumes "
        "(default: .OUT.run beside the output)",
    )
    p.add_argument("--keep-run", action="store_true", help="keep the run folder afterwards")


def add_batch(p: argparse.ArgumentParser, chunk: int | None = None) -> None:
    """Options of a chunked batch command, as one help group: ``--scheduler``,
    ``--chunk-size``, ``--run-dir``, ``--keep-run``."""
    g = p.add_argument_group("batch")
    add_scheduler(g)
    g.add_argument(
        "--chunk-size", type=int, default=chunk, help="cells per chunk (default: chosen per route)"
    )
    add_run_dir(g)


#: The range of every seed option (NumPy's SeedSequence takes any integer ≥ 0).
SEED_MAX = 2**63


def add_seed(p, default: int = 0, help: str | None = None, flag: str = "--seed") -> None:
    """A seed option (``--seed``; ``flag`` for another, e.g. ``--test-seed``), checked by
    :func:`check_seed_options` to be a whole number in [0, 2**63)."""
    p.add_argument(
        flag, type=int, default=default, help=help or f"random seed ≥ 0 (default {default})"
    )


def check_seed_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Every seed option of the chosen command (``seed`` or ``*_seed``) in [0, 2**63):
    one line naming the flag, e.g. ``--seed -1: expected a whole number in [0, 2**63)``."""
    sub = _command_parser(parser, args)
    if sub is None:
        return
    for action in sub._actions:
        if not action.option_strings or action.type is not int:
            continue
        if action.dest != "seed" and not action.dest.endswith("_seed"):
            continue
        v = getattr(args, action.dest, None)
        if v is not None and not 0 <= v < SEED_MAX:
            raise CLIError(
                f"{action.option_strings[-1]} {v}: expected a whole number in [0, 2**63)"
            )


def add_common(p: argparse.ArgumentParser) -> None:
    """``--quiet`` of every command."""
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def check_output(path: str | Path, suffixes: tuple[str, ...], flag: str | None = "--out") -> None:
    """Fail before any work when an output path cannot be written (``flag`` names the option).

    Checks the suffix, that the folder exists and is a folder (not a file: ``FILE/x.nc``),
    that the path is not a folder or a special file, and that a file can be created in
    the folder (a read-only or special file system such as ``/proc``): every message
    names the path the user gave, never an internal ``.part`` file (issue 23).
    """
    p = Path(path)
    where = f"{flag} {path}" if flag else str(path)
    if p.suffix.lower() not in suffixes:
        raise CLIError(f"{where}: the output must end in {' or '.join(suffixes)}")
    parent = p.parent
    if parent.exists() and not parent.is_dir():
        raise CLIError(f"{where}: {parent} is a file, not a folder")
    if not parent.is_dir():
        raise CLIError(f"{where}: output folder {parent} does not exist")
    if p.is_dir():
        raise CLIError(f"{where}: is a folder, not a file")
    if p.exists() and not p.is_file():
        raise CLIError(f"{where}: exists and is not a regular file")
    _probe_writable(parent, where)


def check_output_folder(path: str | Path, flag: str | None = "--out") -> None:
    """Fail before any work when an output folder cannot be made or written.

    The folder may not exist yet (it is created, with its parents); the nearest existing
    ancestor must be a folder in which a file can be created.
    """
    p = Path(path)
    where = f"{flag} {path}" if flag else str(path)
    if p.exists() and not p.is_dir():
        raise CLIError(f"{where}: is a file, not a folder")
    anc = p
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise CLIError(f"{where}: {anc} is a file, not a folder")
    _probe_writable(anc, where)


def _probe_writable(folder: Path, where: str) -> None:
    """Create and remove a file in ``folder`` (the only test a special file system passes
    or fails honestly: ``os.access`` says yes to root in ``/proc``)."""
    import os
    import tempfile

    try:
        fd, tmp = tempfile.mkstemp(prefix=".brushmap-probe-", dir=folder)
    except OSError as e:
        raise CLIError(f"{where}: cannot write in {folder} ({e.strerror or e})") from None
    os.close(fd)
    os.unlink(tmp)


#: Options that name outputs (checked before any work by :func:`check_output_paths`).
OUTPUT_DESTS = ("out", "summary", "report", "png", "metrics", "cells")


def _is_folder_option(action: argparse.Action) -> bool:
    text = f"{action.help or ''} {action.metavar or ''}".lower()
    return action.metavar == "DIR" or "folder" in text or "directory" in text


def check_output_paths(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The writability part of :func:`check_output` / :func:`check_output_folder` for every
    output option of the chosen command, before the command does any work.

    An option whose help calls it a folder (``--out DIR`` of report, demo, design) must be a
    folder or creatable; any other output must not sit in a file (``FILE/x.nc``) or in a
    folder where no file can be created. Suffixes stay the command's check.
    """
    sub = _command_parser(parser, args)
    if sub is None:
        return
    for action in sub._actions:
        if action.dest not in OUTPUT_DESTS or not action.option_strings:
            continue
        value = getattr(args, action.dest, None)
        if value is None or str(value) == "-":
            continue
        flag = action.option_strings[-1]
        if _is_folder_option(action):
            check_output_folder(value, flag)
            continue
        p = Path(value)
        where = f"{flag} {value}"
        if p.is_dir():
            continue  # some outputs may be a folder of files (classify --png); the command says
        if p.exists() and not p.is_file():
            raise CLIError(f"{where}: exists and is not a regular file")
        if p.parent.exists() and not p.parent.is_dir():
            raise CLIError(f"{where}: {p.parent} is a file, not a folder")
        if p.parent.is_dir():
            _probe_writable(p.parent, where)


#: Old option spellings (``--qs-indentation-nm``) -> (new flag, factor to SI); see
#: :func:`add_renamed`. The old flags stay only as this clear error (issue 23).
_RENAMED_DEST = "renamed_option__"


def add_renamed(p, old: str, new: str, to_si: float) -> None:
    """Keep ``old`` only as an error pointing to ``new`` (the SI spelling, like the columns).

    ``brushmap read --qs-indentation-nm 100`` exits 2 with one line:
    ``--qs-indentation-nm is now --qs-indentation-m (SI units, like the column names):
    --qs-indentation-m 1e-07``. Hidden from ``--help``.
    """
    p.add_argument(
        old,
        dest=_RENAMED_DEST + old.lstrip("-").replace("-", "_"),
        help=argparse.SUPPRESS,
        default=None,
    )
    p._brushmap_renamed = {**_renamed_map(p), old: (new, to_si)}


def _renamed_map(p) -> dict:
    return getattr(p, "_brushmap_renamed", {})


def _option_field(action: argparse.Action):
    """The field registry entry a numeric option is checked against, or None.

    An option is checked when its destination is a registered name (``--tip-radius-m``
    -> ``tip_radius_m``, ``--qs-indentation-m`` -> ``qs_indentation_m``, ``--freq-Hz`` ->
    ``frequency_Hz``, ...): every command's physical options get the registry's range
    without a list per command, and a new option is covered by being named like its
    column.
    """
    from ..fields import lookup

    if action.type not in (float, int) or not action.option_strings:
        return None
    name = {"freq_Hz": "frequency_Hz"}.get(action.dest, action.dest)
    f = lookup(name)
    if f is None or f.dtype == "str" or f.kind in ("truth",):
        return None
    return f


def check_physical_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Check every physical option of the chosen command against the field registry.

    Raises :class:`CLIError` (one line, exit 2) naming the option, the value, the range
    and the unit, e.g. ``--tip-radius-m 5: expected a finite number in [1e-09, 0.0001]
    (m; tip_radius_m in brushmap.fields)``; an old spelling of a renamed option
    (:func:`add_renamed`) gets the new one with the value converted.
    """
    sub = _command_parser(parser, args)
    if sub is None:
        return
    for old, (new, to_si) in _renamed_map(sub).items():
        v = getattr(args, _RENAMED_DEST + old.lstrip("-").replace("-", "_"), None)
        if v is not None:
            try:
                hint = f"{new} {float(v) * to_si:g}"
            except ValueError:
                hint = new
            raise CLIError(f"{old} is now {new} (SI units, like the column names): {hint}")
    for action in sub._actions:
        f = _option_field(action)
        if f is None:
            continue
        value = getattr(args, action.dest, None)
        if value is None:
            continue
        values = value if isinstance(value, list) else [value]
        for v in values:
            x = float(v)
            if f.bad_mask([x])[0] or math.isnan(x):
                rng = replace(f, nan_ok=False).range_text()
                raise CLIError(
                    f"{action.option_strings[-1]} {v:g}: expected {rng} "
                    f"({f.unit or 'dimensionless'}; {f.name} in brushmap.fields)"
                )


def _command_parser(parser: argparse.ArgumentParser, args: argparse.Namespace):
    """The sub-parser of ``args.command`` (None for a parser without sub-commands)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(getattr(args, "command", None))
    return None


# --------------------------------------------------------------------------- parameter → flag
#: Library parameters whose flag is not the parameter's name with dashes. Every other
#: option of a command translates its own ``dest`` (``draws_out`` → ``--draws-out``);
#: an entry is used only by a command that has the flag.
PARAMETER_FLAGS: dict[str, str] = {
    "n_workers": "--cores",  # brushmap.batch.Runner(n_workers=) is infer --cores
    "png_dir": "--png",  # classify_files(png_dir=)
    "png_path": "--png",  # classify_file(png_path=)
    "out_dir": "--out",
    "with_": "--with",  # bench accuracy --with
    "prior_name": "--prior",
}


def command_flags(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict[str, str]:
    """Parameter name → flag of the chosen command: every option's ``dest`` → its long
    flag, plus the :data:`PARAMETER_FLAGS` whose flag the command has."""
    sub = _command_parser(parser, args)
    if sub is None:
        return {}
    out: dict[str, str] = {}
    for action in sub._actions:
        if not action.option_strings or action.dest in ("help", argparse.SUPPRESS):
            continue
        if action.dest.startswith(_RENAMED_DEST):
            continue
        out[action.dest] = action.option_strings[-1]
    flags = set(out.values())
    out.update({k: v for k, v in PARAMETER_FLAGS.items() if v in flags and k not in out})
    return out


_CLAUSE_START = re.compile(r"(^|[:;]\s*|\s(and|or)\s)$")
#: what follows a plain name that is the subject: `` = ``, ``:``, `` and ``/`` or ``,
#: ``, `` ,`` or one value and ``:``, the value quoted or not a plain word (a number, a
#: path, an address: ``scheduler tcp://h:1:``), so that ``model channels:`` stays
_AFTER_BARE = re.compile(
    r"\s*=\s|:(\s|$)|\s+(and|or)\s|,\s"
    r"|\s+('[^']*'|\"[^\"]*\"|\S*[^A-Za-z\s:]\S*?):(\s|$)"
)


def translate_message(msg: str, flags: dict[str, str]) -> str:
    """A library message with the parameters it names replaced by the command's flags.

    Decision (library messages name parameters, the CLI translates): a library message
    names a parameter by its Python name, in one of three forms, and only these are
    translated (so that ordinary words and scene keys stay as they are):

    - ``name=value`` anywhere (a hint: ``use route='exact'``) → ``--route exact``
      (``spatial=True`` → ``--spatial``);
    - a name with an underscore anywhere (``draws_out``, ``tip_radius_m``) → its flag,
      except a scene key after ``]`` (``[measured] qs_indentation_m`` stays);
    - a plain name at the start of a clause (the message's start, or after ``:``, ``;``,
      ``and`` or ``or``) followed by `` = ``, ``:``, `` and ``/`` or ``, ``, ``,`` or by
      one value (quoted, or not a plain word) and ``:`` — the subject of a message:
      ``chains = 1: must be ≥ 2`` → ``--chains = 1: must be ≥ 2``, ``scheduler 'x':
      expected …`` → ``--scheduler 'x': expected …``.

    ``flags`` is :func:`command_flags` of the command that ran.
    """
    if not flags or not msg:
        return msg
    names = sorted(flags, key=len, reverse=True)
    alt = "|".join(re.escape(n) for n in names)
    kwarg = re.compile(rf"(?<![\w\-./\[\]])({alt})=('[^']*'|\"[^\"]*\"|[^\s,;:)]+)")

    def sub_kwarg(m: re.Match) -> str:
        value = m.group(2)
        if value[:1] in "'\"" and value[-1:] == value[:1]:
            value = value[1:-1]
        if value == "True":  # a switch: spatial=True → --spatial
            return flags[m.group(1)]
        return f"{flags[m.group(1)]} {value}"

    msg = kwarg.sub(sub_kwarg, msg)
    word = re.compile(rf"(?<![\w\-./\[\]'\"])({alt})(?![\w\-/'\"]|\.\w)")

    def sub_word(m: re.Match) -> str:
        name, start = m.group(1), m.start()
        before = msg[:start]
        if "_" in name:
            return m.group(0) if before.endswith("] ") else flags[name]
        if _CLAUSE_START.search(before) and _AFTER_BARE.match(msg, m.end()):
            return flags[name]
        return m.group(0)

    return word.sub(sub_word, msg)


def say(args: argparse.Namespace, msg: str) -> str:
    """``msg`` (a library note or warning) in the flags of the command that runs."""
    return translate_message(msg, getattr(args, "cli_flags", {}))
