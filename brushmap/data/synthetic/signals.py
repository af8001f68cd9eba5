"""Time series of a scene's cells as a labelled dataset: the library function behind
``brushmap signals`` (issue 16 §3: the CLI parses and writes, the dataset is built here).

A protocol of drives (force clamp, sweep, relaxation) gives one block of variables over
``(frequency, cell, time)``; a measured (segmented) protocol one block per segment, each
with its own time dimension ``time_<k>`` (segments have their own sample rates and
lengths; samples past a cell's trigger are NaN). Heights are the fixed end's, positive
away from the sample (as an instrument records them); deflection and force as in
MODEL.md §4.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
import xarray as xr

from ..._version import __version__
from ...forward.cell import CellParams
from ...forward.features import drives, scene_signals
from ...scene import Scene, scene_to_toml

__all__ = ["SIGNAL_CHUNK", "signals_dataset"]

#: Cells per call of the forward model (drives; segmented protocols take a quarter).
SIGNAL_CHUNK = 64


def _chunks(n: int, size: int) -> list[np.ndarray]:
    return [np.arange(i, min(i + size, n)) for i in range(0, n, size)]


def _identity(it: Iterable, **_) -> Iterable:
    return it


def signals_dataset(
    scene: Scene,
    cell: CellParams,
    cell_id: np.ndarray,
    route: str,
    *,
    progress: Callable[..., Iterable] = _identity,
) -> xr.Dataset:
    """The time series of every cell of ``cell`` under ``scene`` on ``route``.

    ``progress(iterable, desc=…)`` wraps the chunks (e.g. a progress bar).

    Raises
    ------
    ValueError
        A segmented protocol on another route than ``exact`` (its time series come
        from the exact route only).
    """
    if scene.protocol.kind == "segmented":
        return _segmented(scene, cell, cell_id, route, progress)
    sigs = [
        scene_signals(scene, cell.take(idx), route)
        for idx in progress(_chunks(cell.n_cells, SIGNAL_CHUNK), desc=f"signals ({route})")
    ]
    p = scene.protocol
    freqs = [d.frequency_Hz for d in drives(p)]
    t = sigs[0][0].t_s

    def stack(name: str) -> np.ndarray:
        return np.stack(
            [np.concatenate([getattr(s[j], name) for s in sigs]) for j in range(len(freqs))]
        )

    attrs_u = {"units": "m", "long_name": "bending deflection w(l,t) - w(0,t)"}
    attrs_f = {"units": "N", "long_name": "interaction force S*sigma (Eq. 14)"}
    dims = ("frequency", "cell", "time")
    ds = xr.Dataset(
        {
            "u_dynamic_m": (dims, stack("u_dynamic_m"), attrs_u),
            "u_quasistatic_m": (dims, stack("u_quasistatic_m"), attrs_u),
            "force_dynamic_N": (dims, stack("force_dynamic_N"), attrs_f),
            "force_quasistatic_N": (dims, stack("force_quasistatic_N"), attrs_f),
            "n_switches": (("frequency", "cell"), stack("n_switches")),
        },
        coords={
            "time": ("time", t, {"units": "s"}),
            "cell": ("cell", cell_id),
            "frequency": ("frequency", np.asarray(freqs), {"units": "Hz"}),
        },
        attrs={
            "scene": scene_to_toml(scene),
            "route": sigs[0][0].route,
            "brushmap_version": __version__,
        },
    )
    if p.kind == "relaxation":
        ds = ds.drop_vars(["u_dynamic_m", "force_dynamic_N"]).squeeze("frequency", drop=True)
    return ds


def _segmented(scene, cell, cell_id, route: str, progress) -> xr.Dataset:
    """Signals of a measured (segmented) protocol: one block of variables per segment."""
    if route != "exact":
        raise ValueError(
            f"route {route!r}: a segmented (measured) protocol's time series come from the "
            "exact route (route='exact')"
        )
    chunks = _chunks(cell.n_cells, SIGNAL_CHUNK // 4)
    parts = [
        scene_signals(scene, cell.take(idx), "exact")
        for idx in progress(chunks, desc="signals (exact)")
    ]
    data = {}
    coords = {"cell": ("cell", cell_id)}
    for k, seg in enumerate(parts[0].segments):
        dim = f"time_{k}"
        coords[dim] = (dim, seg.t_s, {"units": "s", "long_name": f"time in segment {k}"})
        for name, attr, units in (
            ("height", "fixed_end_height_m", "m"),
            ("deflection", "deflection_m", "m"),
            ("force", "force_N", "N"),
        ):
            arr = np.concatenate([getattr(p.segments[k], attr) for p in parts])
            data[f"{name}_{k}_{units}"] = (
                ("cell", dim),
                arr,
                {"units": units, "segment_type": seg.type, "frequency_Hz": seg.frequency_Hz or 0},
            )
    data["approach_end_s"] = (
        ("cell",),
        np.concatenate([p.approach_end_s for p in parts]),
        {"units": "s"},
    )
    return xr.Dataset(
        data,
        coords=coords,
        attrs={"scene": scene_to_toml(scene), "route": "exact", "brushmap_version": __version__},
    )
