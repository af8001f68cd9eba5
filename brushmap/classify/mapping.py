"""The mapping index on tables and maps: read, classify, carry through, draw.

A *table* (CSV/Parquet) has one row per cell; a *map* is an
:class:`xarray.Dataset` with dims ``(y, x)`` and one variable per feature
(MODEL.md §1/§6 names). Classifying adds ``mapping_index`` in [0, 1] — the
calibrated P(cancer | features) — and ``in_domain`` (1 inside the classifier's
training domain, :mod:`brushmap.classify.domain`), and leaves every other column,
variable, coordinate and attribute of the input untouched. Cells with a non-finite
channel, and cells outside the training domain, get a NaN index (``in_domain = 0``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..data.io import InputError, atomic_path, read_netcdf, read_table, write_netcdf, write_table
from ..data.schema import validate_table
from .domain import DomainCheck, check_compatible
from .model import NEGATIVE_LABEL, POSITIVE_LABEL, ClassifierModel

__all__ = [
    "DOMAIN_NAME",
    "INDEX_NAME",
    "ClassifyResult",
    "classify_file",
    "classify_map",
    "classify_table",
    "map_channels_table",
    "map_truth",
    "plot_map",
]

INDEX_NAME = "mapping_index"
DOMAIN_NAME = "in_domain"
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
    out[DOMAIN_NAME] = (
        MAP_DIMS,
        check.in_domain.reshape(shape).astype(np.int8),
        {
            "long_name": "1 inside the classifier's training domain, 0 outside",
            "units": "1",
            "rule": model.domain.to_dict()["rule"],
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
        return ext, f"x [{ux}]" if ux else "x", f"y [{uy}]" if uy else "y"
    return None, "x [pixel]", "y [pixel]"


def plot_map(ds, path: str | Path, title: str = "") -> None:
    """PNG of the mapping index with a colour bar, and of the truth when the map has it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    truth = map_truth(ds)
    n = 2 if truth is not None else 1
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
    fig.colorbar(im, ax=ax, label="mapping index P(cancer | features)")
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
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def _kind(path: Path) -> str:
    suf = path.suffix.lower()
    if suf in (".csv", ".parquet"):
        return "table"
    if suf in (".nc", ".netcdf", ".nc4"):
        return "map"
    raise InputError(f"{path}: expected a .csv/.parquet table or a .nc map")


def classify_file(
    model: ClassifierModel,
    input_path: str | Path,
    out_path: str | Path,
    png_path: str | Path | None = None,
    runner=None,
) -> ClassifyResult:
    """Classify a table or map file and write the result (and the PNG of a map).

    A map may be written as a map (.nc) or flattened to a table (.csv/.parquet,
    one row per pixel with its ``y`` and ``x``); a table can only be written as a
    table. The PNG needs a map input.
    """
    inp, out = Path(input_path), Path(out_path)
    kind_in, kind_out = _kind(inp), _kind(out)
    if kind_in == "table" and kind_out == "map":
        raise InputError(f"{out}: a table input ({inp}) is written as .csv or .parquet, not .nc")
    if png_path is not None and kind_in != "map":
        raise InputError(
            f"{png_path}: --png needs a map input (.nc with dims y, x); {inp} is a table"
        )
    if kind_in == "table":
        table = read_table(inp)
        model.check_channels(table.columns, str(inp))
        notes = check_compatible(model.scene, model.channels, {}, list(table.columns), str(inp))
        validate_table(table[list(model.channels)], str(inp), kind="features")
        t0 = time.perf_counter()
        res = classify_table(model, table, str(inp), runner)
        check = res.attrs.pop("domain_check")
        dt = time.perf_counter() - t0
        write_table(res, out)
        idx = res[INDEX_NAME].to_numpy()
    else:
        ds = read_netcdf(inp)
        model.check_channels(ds.data_vars, str(inp))
        notes = check_compatible(
            model.scene, model.channels, ds.attrs, list(ds.data_vars), str(inp)
        )
        flat = pd.DataFrame(
            {c: np.asarray(ds[c].values, dtype=float).ravel() for c in model.channels}
        )
        validate_table(flat, f"{inp} (pixels in row-major y, x order)", kind="features")
        t0 = time.perf_counter()
        res, check = classify_map(model, ds, str(inp), runner)
        dt = time.perf_counter() - t0
        if kind_out == "map":
            write_netcdf(res, out)
        else:
            write_table(res.to_dataframe().reset_index(), out)
        if png_path is not None:
            plot_map(res, png_path, title=f"{inp.name} — {model.method}")
        idx = res[INDEX_NAME].values.ravel()
    return ClassifyResult(
        n_cells=int(idx.size),
        n_classified=int(np.isfinite(idx).sum()),
        classify_time_s=dt,
        out=out,
        png=None if png_path is None else Path(png_path),
        domain=check,
        notes=tuple(notes),
    )
