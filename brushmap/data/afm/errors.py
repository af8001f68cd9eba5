"""The error of every measured-file reader (a leaf module: it imports nothing of brushmap).

Every reader of :mod:`brushmap.data.afm` raises :class:`MeasuredFileError` for a file
it cannot read, a curve without a usable spring constant or a file that contradicts
the scene it is read with; the message names the file, the curve and the key. It
derives from :class:`ValueError`, so the CLI reports it in one line (exit 2).
"""

from __future__ import annotations

__all__ = ["MeasuredFileError"]


class MeasuredFileError(ValueError):
    """A measured AFM file cannot be read or holds no usable force curve."""
