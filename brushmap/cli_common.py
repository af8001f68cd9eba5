"""Helpers shared by the ``brushmap`` command modules (imports nothing of the commands).

:mod:`brushmap.cli` and the ``cli_*`` command modules import from here, so no command
module needs to import :mod:`brushmap.cli` back.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = [
    "CLIError",
    "add_common",
    "add_scheduler",
    "check_output",
    "progress",
    "scheduler_runner",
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
    from .batch import Runner  # the one way the library reaches Dask

    return Runner(
        args.scheduler, progress=lambda it, **kw: progress(it, args=args, **kw), desc=desc
    )


def add_scheduler(p) -> None:
    """``--scheduler`` of every batch command (see brushmap.batch)."""
    p.add_argument(
        "--scheduler",
        default="local",
        help="local (embedded Dask LocalCluster, default), sync (in-process) or the "
        "address of a Dask scheduler, tcp://host:port",
    )


def add_common(p: argparse.ArgumentParser) -> None:
    """``--quiet`` of every command."""
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def check_output(path: str | Path, suffixes: tuple[str, ...], flag: str | None = None) -> None:
    """Fail before any work when an output path cannot be written (``flag`` names the option)."""
    p = Path(path)
    where = f"{flag} {p}" if flag else str(p)
    if p.suffix.lower() not in suffixes:
        raise CLIError(f"{where}: output must end in {' or '.join(suffixes)}")
    if not p.parent.is_dir():
        raise CLIError(f"{where}: output folder {p.parent} does not exist")
    if p.is_dir():
        raise CLIError(f"{where}: is a folder, not a file")
