"""The mapping index on tables and maps: read, classify, carry through, draw.

A *table* (CSV/Parquet) has one row per cell; a *map* is an
:class:`xarray.Dataset` with dims ``(y, x)`` and one variable per feature
(MODEL.md §1/§6 names). Classifying adds ``mapping_index`` in [0, 1] — the
calibrated P(cancer | features) — and ``in_domain`` (1 inside the classifier's
training domain, :mod:`brushmap.classify.domain`), and leaves every other column,
variable, coordinate and attribute of the input untouched. Cells with a non-finite
channel, and cells outside the training domain, get a NaN index (``in_domain = 0``).

Map-level options (:class:`PoolOptions`): with ``--spatial`` (or ``--group``) the output's
``mapping_index`` is the map-level posterior (:mod:`brushmap.classify.spatial`,
:mod:`brushmap.classify.groups`), ``mapping_index_cell`` the per-cell index (at the
given prevalence, else the training prior) and ``evidence`` marks the cells that gave
evidence; the learned parameters are attributes of ``mapping_index``. ``--prevalence``
alone shifts the per-cell index to the map's class prior.

Decision: ``--spatial`` and ``--group`` are not combined. A group is one cell (its pixels
share one class and its parameters); the spatial prior relates neighbouring cells on a
regular grid, which a map of a few multi-pixel cells is not. Use ``--group`` for maps of
single cells, ``--spatial`` for maps with one cell per pixel.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..data.output.html import REPORT_DPI
from ..data.output.io import (
    InputError,
    atomic_path,
    read_netcdf,
    read_table,
    write_netcdf,
    write_table,
)
from ..data.output.schema import validate_table
from .domain import DomainCheck, check_compatible
from .model import NEGATIVE_LABEL, POSITIVE_LABEL, ClassifierModel
from .spatial import SpatialSettings

__all__ = [
    "Classified",
    "classify_any",
    "classify_data",
    "CELL_INDEX_NAME",
    "DOMAIN_NAME",
    "EVIDENCE_NAME",
    "INDEX_NAME",
    "PoolOptions",
    "parse_prevalence",
    "plot_pooled",
    "pool_index",
    "ClassifyResult",
    "classify_file",
    "classify_files",
    "classify_map",
    "classify_table",
    "map_channels_table",
    "map_truth",
    "plot_map",
]

INDEX_NAME = "mapping_index"
CELL_INDEX_NAME = "mapping_index_cell"
EVIDENCE_NAME = "evidence"
DOMAIN_NAME = "in_domain"
#: the joint domain rule's conformal p-value per cell (:mod:`brushmap.classify.domain`)
P_VALUE_NAME = "domain_p_value"
MAP_DIMS = ("y", "x")


@dataclass(frozen=True)
class ClassifyResult:
    """What :func:`classify_file` did: cells, classified cells, seconds, outputs."""

    n_cells: int
    n_classified: int
    classify_time_s: float
    out: Path
    png: Path | None
    domain: DomainCheck | None = None
    notes: tuple[str, ...] = ()
    attrs: dict = field(default_factory=dict)
    spatial: object = None


#: Rows per chunk when classifying on a scheduler.
CHUNK_ROWS = 65536


def predict_chunk(task: tuple[ClassifierModel, pd.DataFrame, str]) -> dict[str, np.ndarray]:
    """Mapping index of one chunk of rows (a picklable task for brushmap.batch)."""
    model, table, src = task
    return {INDEX_NAME: model.predict_proba(table, src)[:, 1]}


def _predict(model: ClassifierModel, table: pd.DataFrame, src: str, runner=None) -> np.ndarray:
    if runner is None or len(table) <= CHUNK_ROWS:
        return model.predict_proba(table, src)[:, 1]
    model.check_channels(table.columns, src)
    cols = table[list(model.channels)]
    tasks = [(model, cols.iloc[i : i + CHUNK_ROWS], src) for i in range(0, len(cols), CHUNK_ROWS)]
    return np.concatenate([r[INDEX_NAME] for r in runner(predict_chunk, tasks)])


def cell_index(
    model: ClassifierModel, table: pd.DataFrame, src: str = "<table>", runner=None
) -> tuple[np.ndarray, DomainCheck]:
    """Per-cell mapping index (NaN outside the training domain) and the domain check."""
    check = model.check_domain(table, src)
    idx = _predict(model, table, src, runner)
    idx = np.where(check.in_domain, idx, np.nan)
    return idx, check


def classify_table(model: ClassifierModel, table: pd.DataFrame, src: str = "<table>", runner=None):
    """Copy of ``table`` with ``mapping_index`` and ``in_domain`` columns added (or replaced).

    ``runner(fn, tasks)`` (brushmap.batch.map_chunks) classifies row chunks on a
    scheduler; each row's index depends only on that row, so the result is identical.
    The domain check is in ``out.attrs["domain_check"]``.
    """
    idx, check = cell_index(model, table, src, runner)
    out = table.copy()
    out[INDEX_NAME] = idx
    out[DOMAIN_NAME] = check.in_domain.astype(np.int8)
    if check.p_value is not None:
        out[P_VALUE_NAME] = check.p_value
    out.attrs["domain_check"] = check
    return out


def map_channels_table(ds, channels, src: str = "<map>") -> pd.DataFrame:
    """The (y, x) variables ``channels`` of a map as a table, one row per pixel (C order)."""
    bad = [c for c in channels if c in ds.data_vars and tuple(ds[c].dims) != MAP_DIMS]
    if bad:
        raise InputError(
            f"{src}: variable {bad[0]!r} has dims {tuple(ds[bad[0]].dims)}; a map channel "
            f"must have dims {MAP_DIMS}"
        )
    cols = {c: np.asarray(ds[c].values, dtype=np.float64).ravel() for c in channels}
    return pd.DataFrame(cols)


def classify_map(model: ClassifierModel, ds, src: str = "<map>", runner=None):
    """Copy of map ``ds`` with (y, x) variables ``mapping_index`` and ``in_domain``, and the
    :class:`~brushmap.classify.domain.DomainCheck` of its pixels."""
    missing_dims = [d for d in MAP_DIMS if d not in ds.dims]
    if missing_dims:
        raise InputError(f"{src}: a map needs dims {MAP_DIMS}; it has {tuple(ds.dims)}")
    model.check_channels(ds.data_vars, src)
    table = map_channels_table(ds, model.channels, src)
    shape = (ds.sizes["y"], ds.sizes["x"])
    idx, check = cell_index(model, table, src, runner)
    out = ds.copy()
    joint = model.joint_domain
    out[DOMAIN_NAME] = (
        MAP_DIMS,
        check.in_domain.reshape(shape).astype(np.int8),
        {
            "long_name": "1 inside the classifier's training domain, 0 outside",
            "units": "1",
            "rule": (joint.to_dict() if joint is not None else model.domain.to_dict())["rule"],
        },
    )
    if check.p_value is not None:
        out[P_VALUE_NAME] = (
            MAP_DIMS,
            check.p_value.reshape(shape),
            {
                "long_name": "conformal p-value of the joint domain check (classify)",
                "units": "1",
                "alpha": float(check.alpha),
            },
        )
    out[INDEX_NAME] = (
        MAP_DIMS,
        idx.reshape(shape),
        {
            "long_name": "mapping index: calibrated P(cancer | features)",
            "units": "1",
            "valid_range": np.array([0.0, 1.0]),
            "classifier": model.method,
            "channels": ", ".join(model.channels),
            "trained_on_scene": str(model.meta.get("scene", "")),
            "brushmap_version": str(model.meta.get("versions", {}).get("brushmap", "")),
            "n_out_of_domain": check.n_out,
        },
    )
    return out, check


def map_truth(ds) -> np.ndarray | None:
    """Truth of a map as a (y, x) float array (1 cancer, 0 normal, NaN unknown), or None."""
    if "is_cancer" in ds.data_vars:
        return np.asarray(ds["is_cancer"].values, dtype=np.float64)
    if "label" in ds.data_vars:
        lab = np.asarray(ds["label"].values).astype(str)
        out = np.full(lab.shape, np.nan)
        out[lab == POSITIVE_LABEL] = 1.0
        out[lab == NEGATIVE_LABEL] = 0.0
        return out
    return None


def _extent(ds) -> tuple[list[float] | None, str, str]:
    if "x" in ds.coords and "y" in ds.coords and ds.sizes["x"] > 1 and ds.sizes["y"] > 1:
        x = np.asarray(ds["x"].values, dtype=float)
        y = np.asarray(ds["y"].values, dtype=float)
        dx, dy = (x[-1] - x[0]) / (x.size - 1), (y[-1] - y[0]) / (y.size - 1)
        ux = ds["x"].attrs.get("units", "")
        uy = ds["y"].attrs.get("units", "")
        ext = [x[0] - dx / 2, x[-1] + dx / 2, y[-1] + dy / 2, y[0] - dy / 2]
        # coordinates without units are grid indices
        return ext, f"x [{ux or 'pixel'}]", f"y [{uy or 'pixel'}]"
    return None, "x [pixel]", "y [pixel]"


def plot_map(ds, path: str | Path, title: str = "") -> None:
    """PNG of the mapping index with a colour bar, and of the truth when the map has it."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    truth = map_truth(ds)
    n = 2 if truth is not None else 1
    # drawn for the report's width (REPORT_DPI; at most 10.6 in)
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, 4.4), squeeze=False, constrained_layout=True)
    ext, xl, yl = _extent(ds)
    ax = axes[0, 0]
    cmap_idx = plt.get_cmap("magma").with_extremes(bad="#9e9e9e")
    im = ax.imshow(
        ds[INDEX_NAME].values,
        vmin=0.0,
        vmax=1.0,
        cmap=cmap_idx,
        extent=ext,
        interpolation="nearest",
    )
    fig.colorbar(im, ax=ax, label="mapping index P(cancer | features) [1]")
    n_nan = int(np.isnan(ds[INDEX_NAME].values).sum())
    ax.set_title("mapping index" + (f" (grey: {n_nan} without index)" if n_nan else ""))
    ax.set_xlabel(xl)
    ax.set_ylabel(yl)
    if truth is not None:
        ax = axes[0, 1]
        cmap = ListedColormap(["#3b7dd8", "#d8503b"])
        im = ax.imshow(truth, vmin=0, vmax=1, cmap=cmap, extent=ext, interpolation="nearest")
        cb = fig.colorbar(im, ax=ax, ticks=[0.25, 0.75])
        cb.ax.set_yticklabels([NEGATIVE_LABEL, POSITIVE_LABEL])
        ax.set_title("truth")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
    if title:
        fig.suptitle(title)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=REPORT_DPI)
    plt.close(fig)


def _kind(path: Path) -> str:
    suf = path.suffix.lower()
    if suf in (".csv", ".parquet"):
        return "table"
    if suf in (".nc", ".netcdf", ".nc4"):
        return "map"
    raise InputError(f"{path}: expected a .csv/.parquet table or a .nc map")


@dataclass(frozen=True)
class PoolOptions:
    """Map-level index options of :func:`classify_file` (``--spatial``, ``--prevalence``,
    ``--group``).

    Parameters
    ----------
    spatial : bool
        Pool neighbouring cells through the latent class field
        (:mod:`brushmap.classify.spatial`).
    prevalence : None, "auto" or float
        Class prior of the map: a number in (0, 1) shifts the per-cell index to it (and
        fixes the spatial prior's prevalence); ``auto`` estimates it by EM
        (:mod:`brushmap.classify.prevalence`; the spatial model learns its own).
    group : str or None
        Column (table) or (y, x) variable (map) whose equal values are one cell
        (:mod:`brushmap.classify.groups`).
    spatial_settings : SpatialSettings
        Sweeps, chains, seed of the spatial sampler.
    group_method : str
        Pooling rule of a group (:data:`brushmap.classify.groups.GROUP_METHODS`).
    """

    spatial: bool = False
    prevalence: str | float | None = None
    group: str | None = None
    spatial_settings: SpatialSettings = field(default_factory=SpatialSettings)
    group_method: str = "mean-features"

    @property
    def active(self) -> bool:
        return self.spatial or self.group is not None or self.prevalence is not None


def parse_prevalence(text: str | float | None) -> str | float | None:
    """``None``, ``"auto"`` or a float in (0, 1) (``--prevalence``); else ValueError."""
    if text is None:
        return None
    if isinstance(text, str) and text.strip().lower() == "auto":
        return "auto"
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"prevalence {text!r}: expected auto or a number in (0, 1)") from None
    if not (math.isfinite(v) and 0.0 < v < 1.0):
        raise ValueError(f"prevalence {text!r}: expected auto or a number in (0, 1)")
    return v


def _train_prior(model: ClassifierModel) -> float:
    n, k = model.meta.get("n_train"), model.meta.get("n_cancer")
    if not n or k is None or not 0 < k < n:
        raise ValueError("the model file does not record its training class balance; retrain it")
    return float(k) / float(n)


def _grid_of_table(table: pd.DataFrame, src: str) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Row → (iy, ix) of a table with integer ``x``/``y`` columns, and the grid shape."""
    missing = [c for c in ("x", "y") if c not in table.columns]
    if missing:
        raise InputError(
            f"{src}: spatial=True needs the grid position of every row (integer columns x and y); "
            f"it lacks {', '.join(missing)}"
        )
    xy = {}
    for c in ("y", "x"):
        v = pd.to_numeric(table[c], errors="coerce").to_numpy(dtype=np.float64)
        bad = ~np.isfinite(v) | (v != np.round(v))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(
                f"{src}: column {c!r}, row {i}: {table[c].iloc[i]!r} is not a grid index"
            )
        xy[c] = (v - v.min()).astype(np.int64)
    shape = (int(xy["y"].max()) + 1, int(xy["x"].max()) + 1)
    if shape[0] * shape[1] > 16 * len(table) + 64:
        raise InputError(
            f"{src}: the rows fill only {len(table)} of a {shape[0]}x{shape[1]} grid; "
            "spatial=True needs rows on a (mostly filled) grid of x, y indices"
        )
    flat = xy["y"] * shape[1] + xy["x"]
    dup = pd.Series(flat).duplicated().to_numpy()
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        raise InputError(
            f"{src}: row {i}: a second row at (y={table['y'].iloc[i]}, x={table['x'].iloc[i]})"
        )
    return xy["y"], xy["x"], shape


def _check_pool_input(opts: PoolOptions, columns, src: str, kind: str) -> None:
    """Refuse bad options before any work (exit 2 at the CLI, nothing written)."""
    if opts.spatial and opts.group is not None:
        raise InputError(
            f"{src}: group and spatial: use one of them (group pools the pixels of one cell, "
            "spatial neighbouring cells)"
        )
    if opts.group is not None and opts.group not in columns:
        what = "column" if kind == "table" else "variable"
        raise InputError(f"{src}: group {opts.group!r}: not a {what} of the input")
    if opts.spatial and kind == "table":
        missing = [c for c in ("x", "y") if c not in columns]
        if missing:
            raise InputError(
                f"{src}: spatial=True needs the grid position of every row (integer columns x "
                f"and y); it lacks {', '.join(missing)}"
            )


def pool_index(
    model: ClassifierModel,
    table: pd.DataFrame,
    cell_idx: np.ndarray,
    check: DomainCheck,
    opts: PoolOptions,
    *,
    grid: tuple[np.ndarray, np.ndarray, tuple] | None = None,
    src: str = "<input>",
) -> tuple[dict[str, np.ndarray], dict, object]:
    """The map-level index of every row from the per-cell index (module ``PoolOptions``).

    Returns
    -------
    columns : dict
        ``mapping_index`` (map-level), ``mapping_index_cell`` (per cell, at the given
        prevalence or the training prior), ``evidence`` (0/1).
    attrs : dict
        Learned parameters and prevalence (NetCDF attributes).
    spatial : SpatialResult or None
    """
    from scipy.special import logit

    from .groups import group_index
    from .prevalence import estimate_prevalence, log_likelihood_ratio, shift_prior
    from .spatial import spatial_posterior

    pi_t = _train_prior(model)
    usable = np.isfinite(cell_idx) & check.in_domain
    lr = np.where(usable, log_likelihood_ratio(np.where(usable, cell_idx, 0.5), pi_t), np.nan)
    attrs: dict = {"training_prior": pi_t}
    P = opts.prevalence
    if P == "auto":
        est = estimate_prevalence(lr)
        attrs.update(
            prevalence_cell=est.value, prevalence_cell_lo=est.lo, prevalence_cell_hi=est.hi
        )
        P_cell = est.value
    else:
        P_cell = P
    if P_cell is not None:
        cell_out = np.where(
            usable, shift_prior(np.where(usable, cell_idx, 0.5), pi_t, P_cell), np.nan
        )
        attrs["prior_of_mapping_index_cell"] = float(P_cell)
    else:
        cell_out = np.where(usable, cell_idx, np.nan)
        attrs["prior_of_mapping_index_cell"] = pi_t
    spatial = None
    if opts.spatial:
        iy, ix, shape = grid if grid is not None else _grid_of_table(table, src)
        G = np.full(shape, np.nan)
        G[iy, ix] = lr
        settings = opts.spatial_settings
        if isinstance(P, float):
            from dataclasses import replace as _replace

            settings = _replace(settings, prevalence=P)
        exist = np.zeros(shape, bool)
        exist[iy, ix] = True
        spatial = spatial_posterior(G, np.isfinite(G), settings, cells=exist)
        index = spatial.posterior[iy, ix]
        attrs.update(spatial.attrs())
        attrs["index_kind"] = "map-level posterior (spatial prior)"
    elif opts.group is not None:
        gi = group_index(
            model,
            table,
            opts.group,
            usable=usable,
            cell_log_lr=np.where(usable, lr, 0.0),
            train_prior=pi_t,
            method=opts.group_method,
            src=src,
        )
        prior = P_cell if P_cell is not None else pi_t
        g_idx = np.where(
            np.isfinite(gi.log_lr), 1 / (1 + np.exp(-(gi.log_lr + logit(prior)))), np.nan
        )
        index = g_idx[gi.row_group]
        attrs.update(
            index_kind=f"group posterior ({opts.group_method} of the pixels of each {opts.group})",
            n_groups=int(gi.groups.size),
            n_groups_without_evidence=int((gi.n_pixels == 0).sum()),
        )
    else:
        index = cell_out
        attrs["index_kind"] = "per-cell index at the map's prevalence"
    cols = {
        INDEX_NAME: index,
        CELL_INDEX_NAME: cell_out,
        EVIDENCE_NAME: usable.astype(np.int8),
    }
    return cols, attrs, spatial


def plot_pooled(ds, path: str | Path, title: str = "") -> None:
    """PNG: map-level index, per-cell index and (where the map has it) the truth, side by side."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    truth = map_truth(ds)
    n = 3 if truth is not None else 2
    fig, axes = plt.subplots(1, n, figsize=(3.5 * n, 3.6), squeeze=False, constrained_layout=True)
    ext, xl, yl = _extent(ds)
    cmap = plt.get_cmap("magma").with_extremes(bad="#9e9e9e")
    a = ds[INDEX_NAME].attrs
    top = "map-level index"
    if "rhat_max" in a:  # the spatial sampler's diagnostics (brushmap.classify.spatial)
        top += f"\nR-hat max {a['rhat_max']:.3f}, bulk ESS min {a['ess_bulk_min']:.0f}"
        if a.get("spatial_unconverged"):
            top += f"\nnot converged: {a['spatial_unconverged']}"
    for ax, name, ttl in (
        (axes[0, 0], INDEX_NAME, top),
        (axes[0, 1], CELL_INDEX_NAME, "per-cell index"),
    ):
        im = ax.imshow(
            ds[name].values, vmin=0, vmax=1, cmap=cmap, extent=ext, interpolation="nearest"
        )
        ax.set_title(ttl, fontsize=9)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
    fig.colorbar(im, ax=axes[0, :2].tolist(), label="P(cancer) [1]", shrink=0.9)
    if truth is not None:
        ax = axes[0, 2]
        im = ax.imshow(
            truth,
            vmin=0,
            vmax=1,
            cmap=ListedColormap(["#3b7dd8", "#d8503b"]),
            extent=ext,
            interpolation="nearest",
        )
        cb = fig.colorbar(im, ax=ax, ticks=[0.25, 0.75])
        cb.ax.set_yticklabels([NEGATIVE_LABEL, POSITIVE_LABEL])
        ax.set_title("truth")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
    if title:
        fig.suptitle(title)
    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp, format="png", dpi=REPORT_DPI)
    plt.close(fig)


@dataclass
class Classified:
    """What :func:`classify_data` gives: the classified copy of the input (``data``: a
    DataFrame or an xarray Dataset), its domain check, the map-level attributes and
    sampler (with ``options``), the compatibility notes and the classify time [s]."""

    data: Any
    domain: DomainCheck
    attrs: dict
    spatial: Any
    notes: tuple[str, ...]
    seconds: float


def classify_data(
    model: ClassifierModel,
    data,
    src: str = "<data>",
    runner=None,
    options: PoolOptions | None = None,
) -> Classified:
    """Classify an in-memory table (DataFrame) or map (Dataset with dims y, x).

    The library function behind :func:`classify_file` and :func:`brushmap.classify`:
    every check (channels, scene compatibility, feature ranges, pooling input) runs
    before the classifier; with ``options`` (:class:`PoolOptions`) ``mapping_index`` is
    the map-level index and ``mapping_index_cell`` the per-cell one.
    """
    import xarray as xr

    opts = options or PoolOptions()
    attrs: dict = {}
    spatial = None
    if isinstance(data, pd.DataFrame):
        table = data
        model.check_channels(table.columns, src)
        notes = check_compatible(model.scene, model.channels, {}, list(table.columns), src)
        validate_table(table[list(model.channels)], src, kind="features")
        _check_pool_input(opts, list(table.columns), src, "table")
        grid = _grid_of_table(table, src) if opts.spatial else None
        t0 = time.perf_counter()
        res = classify_table(model, table, src, runner)
        check = res.attrs.pop("domain_check")
        if opts.active:
            cols, attrs, spatial = pool_index(
                model, table, res[INDEX_NAME].to_numpy(), check, opts, grid=grid, src=src
            )
            for k, v in cols.items():
                res[k] = v
        return Classified(res, check, attrs, spatial, tuple(notes), time.perf_counter() - t0)
    if not isinstance(data, xr.Dataset):
        raise InputError(
            f"{src}: expected a pandas DataFrame or an xarray Dataset, got {type(data).__name__}"
        )
    ds = data
    model.check_channels(ds.data_vars, src)
    notes = check_compatible(model.scene, model.channels, ds.attrs, list(ds.data_vars), src)
    flat = pd.DataFrame({c: np.asarray(ds[c].values, dtype=float).ravel() for c in model.channels})
    validate_table(flat, f"{src} (pixels in row-major y, x order)", kind="features")
    _check_pool_input(opts, list(ds.data_vars), src, "map")
    t0 = time.perf_counter()
    res, check = classify_map(model, ds, src, runner)
    if opts.active:
        ny, nx = ds.sizes["y"], ds.sizes["x"]
        iy, ix = np.divmod(np.arange(ny * nx), nx)
        tab = flat
        if opts.group is not None:
            if tuple(ds[opts.group].dims) != MAP_DIMS:
                raise InputError(f"{src}: group {opts.group!r}: must have dims {MAP_DIMS}")
            tab = flat.assign(**{opts.group: np.asarray(ds[opts.group].values).ravel()})
        cols, attrs, spatial = pool_index(
            model,
            tab,
            res[INDEX_NAME].values.ravel(),
            check,
            opts,
            grid=(iy, ix, (ny, nx)),
            src=src,
        )
        meta = dict(res[INDEX_NAME].attrs)
        meta.update(attrs)
        meta["long_name"] = "mapping index: " + attrs["index_kind"]
        res[INDEX_NAME] = (MAP_DIMS, cols[INDEX_NAME].reshape(ny, nx), meta)
        res[CELL_INDEX_NAME] = (
            MAP_DIMS,
            cols[CELL_INDEX_NAME].reshape(ny, nx),
            {
                "long_name": "per-cell mapping index P(cancer | own features)",
                "units": "1",
                "prior": attrs["prior_of_mapping_index_cell"],
            },
        )
        res[EVIDENCE_NAME] = (
            MAP_DIMS,
            cols[EVIDENCE_NAME].reshape(ny, nx),
            {"long_name": "1 if the cell gave evidence to the map-level index", "units": "1"},
        )
    return Classified(res, check, attrs, spatial, tuple(notes), time.perf_counter() - t0)


def classify_any(
    data,
    model,
    spatial: bool = False,
    *,
    prevalence: str | float | None = None,
    group: str | None = None,
    seed: int = 0,
):
    """:func:`brushmap.classify`: ``data`` (DataFrame or map Dataset) with
    ``mapping_index`` and ``in_domain``, the same type as ``data`` (``model``: a
    :class:`ClassifierModel` or a .skops path); the domain check is summarised in
    ``out.attrs["domain_summary"]`` and the map-level results in ``out.attrs``."""
    from .model import load_model

    if isinstance(model, str | Path):
        model = load_model(model)
    opts = PoolOptions(
        spatial=spatial,
        prevalence=parse_prevalence(prevalence),
        group=group,
        spatial_settings=SpatialSettings(seed=seed),
    )
    c = classify_data(model, data, "<data>", None, opts)
    out = c.data
    out.attrs["domain_summary"] = c.domain.summary() if c.domain.n_out else "all in domain"
    for k, v in c.attrs.items():
        if isinstance(v, int | float | str):
            out.attrs[k] = v
    return out


def classify_file(
    model: ClassifierModel,
    input_path: str | Path,
    out_path: str | Path,
    png_path: str | Path | None = None,
    runner=None,
    options: PoolOptions | None = None,
) -> ClassifyResult:
    """Classify a table or map file and write the result (and the PNG of a map).

    A map may be written as a map (.nc) or flattened to a table (.csv/.parquet,
    one row per pixel with its ``y`` and ``x``); a table can only be written as a
    table. The PNG needs a map input. With ``options`` (:class:`PoolOptions`) the
    output's ``mapping_index`` is the map-level index and ``mapping_index_cell`` the
    per-cell one; every check runs before anything is written.
    """
    opts = options or PoolOptions()
    inp, out = Path(input_path), Path(out_path)
    kind_in, kind_out = _kind(inp), _kind(out)
    if kind_in == "table" and kind_out == "map":
        raise InputError(f"{out}: a table input ({inp}) is written as .csv or .parquet, not .nc")
    if png_path is not None and kind_in != "map":
        raise InputError(
            f"png_path {png_path}: needs a map input (.nc with dims y, x); {inp} is a table"
        )
    data = read_table(inp) if kind_in == "table" else read_netcdf(inp)
    c = classify_data(model, data, str(inp), runner, opts)
    res = c.data
    if kind_in == "table":
        write_table(res, out)
        idx = res[INDEX_NAME].to_numpy()
    else:
        if kind_out == "map":
            write_netcdf(res, out)
        else:
            write_table(res.to_dataframe().reset_index(), out)
        if png_path is not None:
            if opts.active:
                plot_pooled(res, png_path, title=f"{inp.name} — {model.method}")
            else:
                plot_map(res, png_path, title=f"{inp.name} — {model.method}")
        idx = res[INDEX_NAME].values.ravel()
    return ClassifyResult(
        n_cells=int(idx.size),
        n_classified=int(np.isfinite(idx).sum()),
        classify_time_s=c.seconds,
        out=out,
        png=None if png_path is None else Path(png_path),
        domain=c.domain,
        notes=c.notes,
        attrs=c.attrs if opts.active else {},
        spatial=c.spatial if opts.active else None,
    )


def classify_task(task: tuple) -> dict[str, np.ndarray]:
    """One map of :func:`classify_files` (a picklable task for brushmap.batch)."""
    model, inp, out, png, opts = task
    res = classify_file(model, inp, out, png, None, opts)
    return {
        "n_cells": np.array([res.n_cells]),
        "n_classified": np.array([res.n_classified]),
        "n_out_of_domain": np.array([res.domain.n_out if res.domain is not None else 0]),
        "seconds": np.array([res.classify_time_s]),
    }


def classify_files(
    model: ClassifierModel,
    inputs: list[str | Path],
    out_dir: str | Path,
    *,
    png_dir: str | Path | None = None,
    options: PoolOptions | None = None,
    runner=None,
) -> list[dict[str, np.ndarray]]:
    """Classify many tables or maps, one task per file (the map is the unit of work).

    Each input ``NAME.ext`` is written to ``out_dir/NAME.ext`` (and ``png_dir/NAME.png``);
    ``runner(fn, tasks)`` (brushmap.batch.map_chunks) runs the files on a scheduler.
    Every path is checked before the first file is classified.
    """
    out = Path(out_dir)
    if not out.is_dir():
        raise InputError(f"out_dir {out}: with several inputs, must be an existing folder")
    if png_dir is not None and not Path(png_dir).is_dir():
        raise InputError(f"png_dir {png_dir}: with several inputs, must be an existing folder")
    paths = [Path(p) for p in inputs]
    for p in paths:
        _kind(p)
        if not p.is_file():
            raise InputError(f"{p}: no such input file")
    names = [p.name for p in paths]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"{dup[0]}: two inputs have this name; their outputs would collide")
    clash = [p for p in paths if (out / p.name).resolve() == p.resolve()]
    if clash:
        raise InputError(f"out_dir {out}: would overwrite the input {clash[0]}")
    tasks = [
        (
            model,
            p,
            out / p.name,
            None if png_dir is None or _kind(p) != "map" else Path(png_dir) / (p.stem + ".png"),
            options,
        )
        for p in paths
    ]
    if runner is None:
        return [classify_task(t) for t in tasks]
    return runner(classify_task, tasks)
