"""The recipe of an AFM file reader (a leaf module; the afmformats pattern).

A reader module declares one :class:`ReaderRecipe` (what files it reads and how) and
:mod:`brushmap.data.afm.readers` registers every recipe in one loop;
:func:`brushmap.data.afm.readers.read_measured_map` looks the recipe of each file up
there. How to add a format: ``docs/howto_afm_format.md``.

Two kinds of recipe (exactly one of ``load_curves`` / ``read_map``):

*curve recipes* (``load_curves(path) -> list[Curve]``)
    read force curves (:class:`brushmap.data.afm.measured.Curve`, SI units, afmformats
    segment numbers); the shared featurisation of :mod:`brushmap.data.afm.measured`
    turns them into the map (contact point, Hertz/Sneddon, relaxation, creep, steric
    brush fit). Files of different curve recipes may be read together.
*map recipes* (``read_map(path, *, qs_indentation_m, scene) -> xarray.Dataset``)
    read a recording that is not a set of force curves (the JPK microrheology archive)
    into a map of their own; such a file is read alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

__all__ = ["ReaderRecipe"]


def any_file(path: Path) -> bool:
    """The ``detect`` of a recipe that takes every file its suffixes admit."""
    return True


@dataclass(frozen=True)
class ReaderRecipe:
    """How one AFM file format is read.

    Attributes
    ----------
    name : str
        Identifier (unique in the registry).
    description : str
        What the files are, for messages ("a <description> is read alone ...").
    suffixes : tuple of str
        Lower-case file suffixes with the dot (``".jpk-force"``); empty: any file (a
        fallback, tried after every recipe with suffixes).
    modalities : tuple of str
        The afmformats modalities its curves can have (``"force-distance"``,
        ``"stress-relaxation"``, ``"creep-compliance"``; a map recipe: what it holds).
    detect : callable
        ``detect(path) -> bool`` on a file whose suffix matched: whether this recipe
        reads it (e.g. a JPK archive with modulation segments). Default: every file.
    load_curves : callable, optional
        ``load_curves(path) -> list[Curve]`` (a curve recipe).
    read_map : callable, optional
        ``read_map(path, *, qs_indentation_m, scene) -> xarray.Dataset`` (a map recipe).
    """

    name: str
    description: str
    suffixes: tuple[str, ...]
    modalities: tuple[str, ...]
    detect: Callable[[Path], bool] = any_file
    load_curves: Callable | None = None
    read_map: Callable | None = None

    def __post_init__(self):
        if (self.load_curves is None) == (self.read_map is None):
            raise ValueError(
                f"reader recipe {self.name!r}: give exactly one of load_curves and read_map"
            )
        bad = [s for s in self.suffixes if not (s.startswith(".") and s == s.lower())]
        if bad:
            raise ValueError(
                f"reader recipe {self.name!r}: suffixes {bad}; expected lower-case "
                "suffixes with the dot, e.g. '.jpk-force'"
            )
        if not self.modalities:
            raise ValueError(f"reader recipe {self.name!r}: no modality")

    def accepts(self, path: Path) -> bool:
        """Whether this recipe reads ``path`` (its suffix matches and ``detect`` says so)."""
        if self.suffixes and path.suffix.lower() not in self.suffixes:
            return False
        return bool(self.detect(path))
