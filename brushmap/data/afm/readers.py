"""AFM readers behind a registry of recipes, and the measured map (the afmformats pattern).

Every reader module declares a :class:`brushmap.data.afm.recipe.ReaderRecipe`
(``RECIPE``: name, suffixes, ``detect``, modalities, and its loader); this module
registers them in one loop and :func:`read_measured_map` looks the recipe of every
file up here. Built in, in the order they are tried:

``jpk-microrheology`` (:mod:`brushmap.data.afm.microrheology`)
    a JPK archive (``.jpk-force``, ``.jpk-force-map``, ``.jpk-qi-data``) holding a
    segment afmformats does not read (modulation, or a style nobody knows): its own map,
    read alone;
``afmformats`` (:mod:`brushmap.data.afm.measured`)
    every other file, read by ``afmformats.load_data`` (JPK force curves and maps, QI
    data, ...). It has no suffixes, so it is the fallback: a file of a format nobody
    reads gets afmformats' refusal as a :class:`MeasuredFileError` naming the file.

A recipe registered with :func:`register_reader` is tried before the fallback, in
registration order (``docs/howto_afm_format.md``). The error type lives in the leaf
module :mod:`brushmap.data.afm.errors`, so the readers import one way:
``readers`` → ``microrheology`` → ``measured`` and ``jpk_archive`` → ``errors``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import xarray as xr

from . import measured, microrheology
from .errors import MeasuredFileError
from .recipe import ReaderRecipe

__all__ = [
    "read_curves",
    "read_measured_map",
    "reader_for",
    "readers",
    "register_reader",
    "unregister_reader",
]

_READERS: dict[str, ReaderRecipe] = {}


def register_reader(recipe: ReaderRecipe) -> ReaderRecipe:
    """Add a reader recipe to the registry and return it.

    Raises
    ------
    ValueError
        If a recipe of that name is registered, or a curve recipe names a modality the
        featurisation of :mod:`brushmap.data.afm.measured` does not know.
    """
    if recipe.name in _READERS:
        raise ValueError(f"reader recipe {recipe.name!r} is already registered")
    if recipe.load_curves is not None:
        unknown = sorted(set(recipe.modalities) - set(measured.MODALITIES))
        if unknown:
            raise ValueError(
                f"reader recipe {recipe.name!r}: modalities {unknown} are not featurised "
                f"(known: {', '.join(measured.MODALITIES)})"
            )
    _READERS[recipe.name] = recipe
    return recipe


def unregister_reader(name: str) -> ReaderRecipe:
    """Remove the recipe ``name`` from the registry and return it.

    Raises
    ------
    ValueError
        If no recipe of that name is registered.
    """
    if name not in _READERS:
        raise ValueError(f"no reader recipe {name!r} (registered: {', '.join(_READERS)})")
    return _READERS.pop(name)


def readers() -> tuple[ReaderRecipe, ...]:
    """The registered recipes in the order they are tried (the fallbacks last)."""
    recipes = list(_READERS.values())
    return tuple([r for r in recipes if r.suffixes] + [r for r in recipes if not r.suffixes])


def reader_for(path: Path | str) -> ReaderRecipe:
    """The recipe that reads ``path``: the first of :func:`readers` that accepts it.

    Raises
    ------
    MeasuredFileError
        If no recipe accepts the file (only when the afmformats fallback is removed).
    """
    path = Path(path)
    for recipe in readers():
        if recipe.accepts(path):
            return recipe
    raise MeasuredFileError(
        f"{path}: no reader for this file (readers: {', '.join(r.name for r in readers())})"
    )


def read_curves(path: Path | str) -> list:
    """The force curves of one file, read by its recipe (for plots of single curves).

    Raises
    ------
    MeasuredFileError
        If the file's recipe is a map recipe (no force curves), or as the recipe does.
    """
    path = Path(path)
    recipe = reader_for(path)
    if recipe.load_curves is None:
        raise MeasuredFileError(f"{path}: a {recipe.description} is not a set of force curves")
    return recipe.load_curves(path)


for _module in (microrheology, measured):  # the built-in recipes, in one loop
    register_reader(_module.RECIPE)


def read_measured_map(
    paths: Sequence[Path] | Path | str,
    *,
    qs_indentation_m: float | None = None,
    scene=None,
    rate_curves: bool = False,
) -> xr.Dataset:
    """Read AFM files and featurise every curve into a measured map.

    Parameters
    ----------
    paths : sequence of Path
        One force map / QI file, or one or more single-curve files (the layout:
        :mod:`brushmap.data.afm.measured`), or one microrheology file. Each file is read
        by its recipe (:func:`reader_for`); files of curve recipes may be mixed.
    qs_indentation_m : float, optional
        Indentation [m] (> 0) at which ``qs_force_N`` is taken; default: the scene's
        ``[measured] qs_indentation_m``. Without either, ``qs_force_N`` is not defined
        (listed in the attribute ``undefined_channels`` with the reason).
    scene : Scene, optional
        The scene of this measurement (``brushmap scene``); checked against the files
        (:func:`brushmap.data.afm.measured.check_scene_matches`).
    rate_curves : bool
        Add ``curve_rating``, nanite's quality rating of each force-distance curve
        (:func:`brushmap.data.afm.afm_curves.curve_ratings`; NaN for other curves). Costs
        ~0.4 s once and ~10-40 ms per curve. Curve recipes only.

    Returns
    -------
    xarray.Dataset
        Dims ``(y, x)``; float64 feature variables (attr ``units``), ``qc_flag``,
        ``spring_constant_N_per_m``, ``source_file``, ``curve_index``,
        ``qs_indentation_m``, ``contact_height_m``; coords ``x``, ``y`` (grid indices
        or curve number), ``x_m``, ``y_m``. Global attrs ``kind = "measured"``,
        ``channels``, ``source_files``, ``brushmap_version``.

    Raises
    ------
    ValueError
        If ``paths`` is empty or ``qs_indentation_m`` is not a positive finite number.
    MeasuredFileError
        If a file cannot be read (the message names the file), or a file of a map
        recipe (microrheology) comes with other files.
    """
    paths = [Path(p) for p in ([paths] if isinstance(paths, str | Path) else paths)]
    if not paths:
        raise ValueError("paths: at least one AFM file is required")
    if qs_indentation_m is not None and not (
        np.isfinite(qs_indentation_m) and qs_indentation_m > 0
    ):
        raise ValueError(
            f"qs_indentation_m must be a positive finite length in m, got {qs_indentation_m!r}"
        )
    recipes = [reader_for(p) for p in paths]
    alone = [(p, r) for p, r in zip(paths, recipes, strict=True) if r.read_map is not None]
    if alone:
        path, recipe = alone[0]
        if len(paths) > 1:
            raise MeasuredFileError(
                f"{path}: a {recipe.description} is read alone, not together with other files"
            )
        return recipe.read_map(path, qs_indentation_m=qs_indentation_m, scene=scene)
    curves = []
    for path, recipe in zip(paths, recipes, strict=True):
        got = recipe.load_curves(path)
        if not got:
            raise MeasuredFileError(f"{path}: holds no force curve")
        odd = sorted({c.modality for c in got} - set(recipe.modalities))
        if odd:
            raise MeasuredFileError(
                f"{path}: reader {recipe.name!r} returned curves of modality {', '.join(odd)} "
                f"(it declares {', '.join(recipe.modalities)})"
            )
        curves += got
    return measured.curves_map(
        curves, paths, qs_indentation_m=qs_indentation_m, scene=scene, rate_curves=rate_curves
    )
