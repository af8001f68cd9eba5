"""Inputs of ``brushmap infer``: any feature table or map the project writes.

* A table (.csv/.parquet; a population or feature table): one row per cell;
  the cell coordinate is ``cell_id`` when present, else the row number.
* A NetCDF map with dims ``(y, x)`` (simulated or measured): one cell per
  pixel in row-major order, with ``y``/``x`` carried as coordinates; a NetCDF
  dataset with one other dimension is read as a table.

Feature columns are the scene's likelihood features present in the input;
every other column (truth, labels, ids, quality flags) is carried through to
the summary untouched (the input's columns, features included, lead the
summary). NaN is a missing channel (the cell uses the channels it
has; a cell with none is skipped and reported). ±∞ or an out-of-range value
is an :class:`~brushmap.data.output.io.InputError` naming the cell.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..data.output.io import InputError, read_netcdf, read_table

__all__ = ["CellInput", "cell_input", "read_input", "validate_features"]

#: Allowed ranges of observed feature values (by unit suffix).
_RANGES = {"_N": (-1e-3, 1e-3), "_m": (0.0, 1e-3), "_rad": (-2 * np.pi, 2 * np.pi)}


@dataclass
class CellInput:
    """Cells read from a file: ``features`` (NaN = missing), ``carried`` columns,
    ``cell`` coordinate values, optional ``shape`` (ny, nx) of a map."""

    features: pd.DataFrame
    carried: pd.DataFrame
    cell: np.ndarray
    shape: tuple[int, int] | None
    source: str


def _py(v):
    """Plain Python scalar for messages (no ``np.int64(3)``)."""
    return v.item() if isinstance(v, np.generic) else v


def validate_features(df: pd.DataFrame, channels: list[str], ids: np.ndarray, src: str) -> None:
    """Raise InputError for ±∞ or out-of-range features; the message names the cell."""
    for ch in channels:
        v = pd.to_numeric(df[ch], errors="coerce").to_numpy(dtype=np.float64)
        bad_type = df[ch].notna().to_numpy() & np.isnan(v)
        lo, hi = next((r for suf, r in _RANGES.items() if ch.endswith(suf)), (-np.inf, np.inf))
        with np.errstate(invalid="ignore"):
            bad = bad_type | np.isinf(v) | (v < lo) | (v > hi)
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(
                f"{src}: cell {_py(ids[i])!r}, feature {ch!r}: value "
                f"{_py(df[ch].iloc[i])!r} is not a finite number in [{lo:g}, {hi:g}]"
                + (f" ({int(bad.sum())} bad cells in all)" if bad.sum() > 1 else "")
            )


def read_input(path: str | Path, channels: list[str]) -> CellInput:
    """Read ``path`` and split the likelihood ``channels`` from the carried columns."""
    path = Path(path)
    suf = path.suffix.lower()
    if suf == ".nc":
        data = read_netcdf(path)
    elif suf in (".csv", ".parquet"):
        data = read_table(path)
    else:
        raise InputError(f"{path}: expected a .csv, .parquet or .nc input")
    return cell_input(data, channels, str(path))


def cell_input(data, channels: list[str], src: str = "<data>") -> CellInput:
    """Cells of an in-memory table (DataFrame) or map / table (xarray Dataset), as
    :func:`read_input` reads them from a file (the Python API's ``infer``)."""
    import xarray as xr

    shape = None
    if isinstance(data, xr.Dataset):
        ds = data
        if {"y", "x"} <= set(ds.dims):
            ny, nx = ds.sizes["y"], ds.sizes["x"]
            shape = (int(ny), int(nx))
            keep = [v for v in ds.data_vars if set(ds[v].dims) <= {"y", "x"}]
            df = ds[keep].to_dataframe().reset_index()
            df = df.drop(columns=[c for c in df.columns if c not in keep + ["y", "x"]])
            ids = np.arange(len(df))
        else:
            df = ds.to_dataframe().reset_index()
            ids = df["cell_id"].to_numpy() if "cell_id" in df else np.arange(len(df))
    elif isinstance(data, pd.DataFrame):
        df = data.reset_index(drop=True)
        ids = df["cell_id"].to_numpy() if "cell_id" in df else np.arange(len(df))
    else:
        raise InputError(
            f"{src}: expected a pandas DataFrame or an xarray Dataset, got {type(data).__name__}"
        )
    if len(df) == 0:
        raise InputError(f"{src}: the input has no cells")
    have = [c for c in channels if c in df.columns]
    if not have:
        raise InputError(
            f"{src}: no feature column the model can use; expected any of {', '.join(channels)}"
        )
    validate_features(df, have, ids, src)
    feats = pd.DataFrame(
        {c: pd.to_numeric(df[c], errors="coerce").astype(np.float64) for c in have}
    )
    for c in channels:
        if c not in feats:
            feats[c] = np.nan
    carried = df.copy()
    return CellInput(feats[channels], carried, np.asarray(ids), shape, src)
