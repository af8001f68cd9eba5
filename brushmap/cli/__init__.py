"""The ``brushmap`` command line, a package over the library and :mod:`brushmap.api`.

:mod:`~brushmap.cli.app` holds the parser and :func:`main` (the console script
``brushmap = "brushmap.cli:main"``); one module per command group registers its
commands (:mod:`~brushmap.cli.forward`, :mod:`~brushmap.cli.data`,
:mod:`~brushmap.cli.classify`, :mod:`~brushmap.cli.infer`, :mod:`~brushmap.cli.bench`,
:mod:`~brushmap.cli.demo`, :mod:`~brushmap.cli.design`); the options they share, the
output checks and the parameter → flag translation of library messages live in
:mod:`~brushmap.cli.options`. Nothing in the library imports this package.
"""

from .app import build_parser, main

__all__ = ["build_parser", "main"]
