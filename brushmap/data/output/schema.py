"""Validation of parameter tables, feature tables, populations and maps.

The fields themselves — unit, dtype, valid range and kind of every column and map
variable — are the registry :mod:`brushmap.fields` (re-exported here:
:data:`FIELDS`, :class:`Field`, :func:`lookup`, …).

Validation (:func:`validate_table`, :func:`validate_map`) raises
:class:`SchemaError` whose message names the file, the column (variable) and the
first bad row (pixel), with the number of bad rows. Rows count from 0 (the first
data row of a CSV file is row 0).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

from ...fields import (  # noqa: F401  (re-exported: the registry's names)
    CANCER_LABEL,
    FIELDS,
    KINDS,
    TRUTH_PREFIX,
    Field,
    feature_names,
    lookup,
    parameter_names,
)

__all__ = [
    "FIELDS",
    "KINDS",
    "Field",
    "SchemaError",
    "feature_names",
    "lookup",
    "parameter_names",
    "validate_map",
    "validate_table",
]


class SchemaError(ValueError):
    """A table or map breaks the schema; the message names the file, column and row."""


TABLE_KINDS = ("params", "features", "population")
MAP_KINDS = ("simulated", "measured")


# --------------------------------------------------------------------------- checks
def _count(n: int, noun: str = "rows") -> str:
    return f" ({n} bad {noun} in all)" if n > 1 else ""


def _numeric(
    values: pd.Series | np.ndarray, src: str, where: Callable[[int], str], f: Field, noun: str
) -> np.ndarray:
    """Values as float64; a non-number raises naming the first offending row."""
    s = pd.Series(np.asarray(values).ravel()) if not isinstance(values, pd.Series) else values
    is_bool = np.array([isinstance(v, (bool, np.bool_)) for v in s], dtype=bool)
    if is_bool.any() and not str(f.dtype).startswith(("int", "bool")):
        # True/False is not a measurement: a float column holding one is a bad file
        i = int(np.argmax(is_bool))
        raise SchemaError(
            f"{src}: {where(i)}: {s.iloc[i]!r} is not a number; "
            f"expected {f.range_text()}{_count(int(is_bool.sum()), noun)}"
        )
    if pd.api.types.is_bool_dtype(s):
        s = s.astype(np.int64)
    if pd.api.types.is_numeric_dtype(s):
        return s.to_numpy(dtype=np.float64)
    coerced = pd.to_numeric(s, errors="coerce")
    bad = coerced.isna().to_numpy() & s.notna().to_numpy()
    bad |= np.array([isinstance(v, str) and v.strip() == "" for v in s], dtype=bool)
    if bad.any():
        i = int(np.argmax(bad))
        raise SchemaError(
            f"{src}: {where(i)}: {s.iloc[i]!r} is not a number; "
            f"expected {f.range_text()}{_count(int(bad.sum()), noun)}"
        )
    return coerced.to_numpy(dtype=np.float64)


def check_values(
    f: Field,
    values: pd.Series | np.ndarray,
    src: str,
    where: Callable[[int], str] | None = None,
    *,
    error: type[SchemaError] = SchemaError,
    noun: str = "rows",
) -> np.ndarray | None:
    """Check one column against its field; return the float values (None for strings).

    Parameters
    ----------
    f : Field
        Schema entry.
    values : Series or ndarray
        The column (any shape; checked flattened, row-major).
    src : str
        File name for the message.
    where : callable, optional
        ``where(i)`` names the location of flat index ``i`` (default
        ``column '<name>', row i``; maps name the pixel).
    error : type
        Exception class to raise (a :class:`SchemaError` subclass).
    noun : str
        What is counted in the message ("rows", "pixels").

    Raises
    ------
    SchemaError
        Naming the file, column, first bad row and the number of bad rows.
    """
    loc = where or (lambda i: f"column {f.name!r}, row {i}")
    if f.dtype == "str":
        arr = np.asarray(values, dtype=object).ravel()
        bad = np.array(
            [not isinstance(v, str) or (v == "" and not f.empty_ok) for v in arr], dtype=bool
        )
        if bad.any():
            i = int(np.argmax(bad))
            raise error(
                f"{src}: {loc(i)}: {arr[i]!r} is not valid; "
                f"expected {f.range_text()}{_count(int(bad.sum()), noun)}"
            )
        return None
    try:
        v = _numeric(values, src, loc, f, noun)
    except SchemaError as e:
        raise error(str(e)) from None
    bad = f.bad_mask(v)
    if bad.any():
        i = int(np.argmax(bad))
        raise error(
            f"{src}: {loc(i)}: value {float(v[i])!r} is out of range; "
            f"expected {f.range_text()}{_count(int(bad.sum()), noun)}"
        )
    return v


def validate_table(
    df: pd.DataFrame, src: str, kind: str = "features", *, allow_extra: bool = False
) -> None:
    """Check a table against the schema.

    Parameters
    ----------
    df : DataFrame
        One row per cell.
    src : str
        File (or other name) for the messages.
    kind : {"params", "features", "population"}
        ``params``: parameter table (missing parameters take the scene defaults, so
        none is required). ``features``: at least one feature column.
        ``population``: ``cell_id``, ``label``, the derived moduli and at least one
        feature.
    allow_extra : bool
        Ignore columns the schema does not know instead of raising.

    Raises
    ------
    SchemaError
        Unknown or missing column, non-number, value out of range, NaN where not
        allowed, duplicated ``cell_id``; the message names file, column and row.
    """
    if kind not in TABLE_KINDS:
        raise ValueError(f"kind = {kind!r}; expected one of {', '.join(TABLE_KINDS)}")
    if len(df) == 0:
        raise SchemaError(f"{src}: the table has no rows")
    cols = [str(c) for c in df.columns]
    dup = [c for c in cols if cols.count(c) > 1]
    if dup:
        raise SchemaError(f"{src}: column {dup[0]!r} appears more than once")
    known = {c: lookup(c) for c in cols}
    unknown = [c for c, f in known.items() if f is None]
    if unknown and not allow_extra:
        raise SchemaError(
            f"{src}: unknown column {unknown[0]!r}; known columns: {', '.join(FIELDS)} "
            "(and hf_amplitude_<f>Hz_m / hf_phase_<f>Hz_rad for sweeps)"
        )
    feats = [c for c, f in known.items() if f is not None and f.kind == "feature"]
    required: tuple[str, ...] = ()
    if kind == "population":
        required = ("cell_id", "label", "brush_modulus_Pa", "effective_brush_modulus_Pa")
    missing = [c for c in required if c not in cols]
    if missing:
        raise SchemaError(f"{src}: missing column {missing[0]!r} (a {kind} table needs it)")
    if kind in ("features", "population") and not feats:
        raise SchemaError(
            f"{src}: no feature column; a {kind} table needs at least one of "
            f"{', '.join(n for n, f in FIELDS.items() if f.kind == 'feature')}"
        )
    for c in cols:
        f = known[c]
        if f is None:
            continue
        v = check_values(f, df[c], src)
        if c == "cell_id" and v is not None:
            rows = np.flatnonzero(pd.Series(v).duplicated().to_numpy())
            if rows.size:
                raise SchemaError(
                    f"{src}: column 'cell_id', row {int(rows[0])}: duplicated id "
                    f"{int(v[rows[0]])}{_count(rows.size)}"
                )


def validate_map(ds, src: str) -> None:
    """Check a map (``xarray.Dataset``) against the schema.

    Checks: dims ``(y, x)`` for every data variable, integer ``y``/``x`` index
    coordinates, ``kind`` attribute (``simulated`` needs ``scene``, ``seed`` and
    ``brushmap_version``), ``channels`` naming feature variables that exist, every
    variable and coordinate known to the schema with the schema's ``units`` and
    dtype, and every value in range. Pixels are named by their ``y``/``x``
    coordinate values.

    Parameters
    ----------
    ds : xarray.Dataset
        Simulated or measured map.
    src : str
        File (or other name) for the messages.

    Raises
    ------
    SchemaError
        Naming the file, the variable and the first bad pixel (and how many are bad).
    """
    import xarray as xr

    if not isinstance(ds, xr.Dataset):
        raise SchemaError(f"{src}: a map must be an xarray.Dataset, got {type(ds).__name__}")
    kind = ds.attrs.get("kind")
    if kind not in MAP_KINDS:
        raise SchemaError(
            f"{src}: global attribute 'kind' = {kind!r}; expected one of {', '.join(MAP_KINDS)}"
        )
    if kind == "simulated":
        for a in ("scene", "seed", "brushmap_version"):
            if a not in ds.attrs:
                raise SchemaError(f"{src}: a simulated map needs the global attribute {a!r}")
    for d in ("y", "x"):
        if d not in ds.dims:
            raise SchemaError(f"{src}: a map needs the dimension {d!r}; it has {tuple(ds.dims)}")
        if d not in ds.coords or not np.issubdtype(ds[d].dtype, np.integer):
            raise SchemaError(f"{src}: coordinate {d!r} must hold integer pixel indices")
    extra_dims = sorted(set(ds.dims) - {"y", "x"})
    if extra_dims:
        raise SchemaError(f"{src}: unexpected dimension {extra_dims[0]!r}; a map has (y, x)")
    channels = [c for c in str(ds.attrs.get("channels", "")).split(",") if c]
    for c in channels:
        f = lookup(c)
        if f is None or f.kind != "feature":
            raise SchemaError(f"{src}: global attribute 'channels' lists {c!r}, not a feature")
        if c not in ds.data_vars:
            raise SchemaError(f"{src}: channel {c!r} is listed in 'channels' but missing")
    ys, xs = ds["y"].values, ds["x"].values
    names = [*ds.data_vars, *(c for c in ds.coords if c not in ("y", "x"))]
    for name in names:
        var = ds[name]
        f = lookup(str(name))
        if f is None:
            raise SchemaError(
                f"{src}: unknown variable {name!r}; the schema knows {', '.join(FIELDS)}, "
                "true_<parameter> and sweep channels"
            )
        if var.dims != ("y", "x"):
            raise SchemaError(f"{src}: variable {name!r} has dims {var.dims}; expected ('y', 'x')")
        if f.dtype == "float" and not np.issubdtype(var.dtype, np.floating):
            raise SchemaError(f"{src}: variable {name!r} has dtype {var.dtype}; expected float")
        if f.dtype == "int" and not np.issubdtype(var.dtype, np.integer):
            raise SchemaError(f"{src}: variable {name!r} has dtype {var.dtype}; expected integer")
        if f.dtype == "str" and var.dtype.kind not in "OUS":
            raise SchemaError(f"{src}: variable {name!r} has dtype {var.dtype}; expected string")
        if f.dtype == "float" and var.attrs.get("units") != f.unit:
            raise SchemaError(
                f"{src}: variable {name!r} has units {var.attrs.get('units')!r}; "
                f"expected {f.unit!r}"
            )
        shape = var.shape

        def pixel(i: int, name=name, shape=shape) -> str:
            iy, ix = np.unravel_index(i, shape)
            return f"variable {name!r}, pixel (y={ys[iy]}, x={xs[ix]})"

        check_values(f, var.values, src, pixel, noun="pixels")
