"""The HTML report writer, re-exported for the studies (:mod:`brushmap.data.output.html`)."""

from __future__ import annotations

from ..data.output.html import Figure, Section, write_report

__all__ = ["Figure", "Section", "write_report"]
