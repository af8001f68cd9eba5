"""The ``brushmap`` command line: the parser and :func:`main`. Nothing imports this package.

Every command has ``--help``. Bad input (files, columns, scene keys, ranges)
ends with one line on stderr naming the input and exit code 2, without a
traceback; set ``BRUSHMAP_DEBUG=1`` to see the traceback. A library error names the
Python parameter (``chains = 1: …``); the line the user sees names the flag
(``--chains = 1: …``, :func:`brushmap.cli.options.translate_message`). Outputs are
written atomically. Heavy libraries (PyMC, scikit-learn, Dask) are imported inside the
commands that need them, so ``brushmap --help`` and the forward commands start fast.

One module per command group (:data:`COMMAND_MODULES`), each with
``register(subparsers)``; the options they share are declared once in
:mod:`brushmap.cli.options`. A command module that fails to import is an error (the
import error propagates), never a silently missing command.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence

from .. import __version__
from .options import (
    check_output_paths,
    check_physical_options,
    check_seed_options,
    command_flags,
    translate_message,
)

__all__ = ["COMMAND_MODULES", "build_parser", "main"]

#: Modules of :mod:`brushmap.cli` that add subcommands, in the order of ``--help``.
COMMAND_MODULES = ("forward", "data", "classify", "infer", "bench", "demo", "design")


def build_parser() -> argparse.ArgumentParser:
    """The ``brushmap`` parser with every command of :data:`COMMAND_MODULES`."""
    ap = argparse.ArgumentParser(
        prog="brushmap",
        description="Tell cancerous from normal cells by the mechanics of their surface brush, "
        "from multi-channel AFM dynamic force-clamp signals.",
    )
    ap.add_argument("--version", action="version", version=f"brushmap {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:  # a command module that fails to import is an error
        mod = importlib.import_module(f".{name}", __package__)
        mod.register(sub)
    return ap


def _user_errors() -> tuple[type[BaseException], ...]:
    from ..forward.system import RouteError

    # OSError: every file-system refusal (NotADirectoryError, FileExistsError, a read-only
    # or special file system) is one line naming the path, like a missing file (issue 23)
    return (ValueError, RouteError, OSError)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``brushmap`` console script."""
    import warnings

    # sampling runs through numba, so PyTensor's C-BLAS link is never on the hot path
    warnings.filterwarnings(
        "ignore", message="PyTensor could not link to a BLAS", category=UserWarning
    )
    ap = build_parser()
    args = ap.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    # library messages name parameters (chains, draws_out); the user sees the flags
    args.cli_flags = command_flags(ap, args)
    try:
        check_physical_options(ap, args)  # every physical option against brushmap.fields
        check_seed_options(ap, args)  # every --seed / --*-seed in [0, 2**63)
        check_output_paths(ap, args)  # outputs writable before any work (issue 23)
        return int(func(args) or 0)
    except _user_errors() as e:
        if os.environ.get("BRUSHMAP_DEBUG"):
            raise
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        msg = translate_message(msg, args.cli_flags)
        print(f"brushmap {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # commands with a run folder keep their finished chunks: say how to go on
        resumable = hasattr(args, "run_dir")
        tail = "; rerun the same command to resume" if resumable else ""
        print(f"brushmap {args.command}: interrupted{tail}", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
