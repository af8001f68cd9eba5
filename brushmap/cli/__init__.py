"""The ``brushmap`` command line (a package: one module per command group)."""

from .forward import build_parser, main

__all__ = ["build_parser", "main"]
