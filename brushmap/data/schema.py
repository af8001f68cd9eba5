"""One schema for parameter tables, feature tables, populations and maps.

Every column of a table and every variable of a map has one entry in
:data:`FIELDS`: its unit, dtype, valid range and *kind*:

``parameter``
    a cell parameter (MODEL.md §1); never NaN.
``derived``
    computed from the parameters (``brush_modulus_Pa``, ``effective_brush_modulus_Pa``).
``feature``
    a measured or simulated channel (MODEL.md §6); NaN means "not available"
    (a channel the instrument did not record, or a curve that failed QC).
``truth``
    ground truth kept beside the features: ``label``, ``is_cancer`` and, in maps,
    ``true_<name>`` for every parameter and derived quantity. The prefix keeps a
    classifier from mistaking the truth for a feature.
``diagnostic``
    quality numbers of a measurement that are not channels (fit R²).
``meta``
    identifiers, positions, QC flags, instrument settings.

Sweep channels (``hf_amplitude_<f>Hz_m``, ``hf_phase_<f>Hz_rad``, see
:func:`brushmap.scene.sweep_feature_names`) and ``true_<name>`` are recognised by
pattern (:func:`lookup`).

Validation (:func:`validate_table`, :func:`validate_map`) raises
:class:`SchemaError` whose message names the file, the column (variable) and the
first bad row (pixel), with the number of bad rows. Rows count from 0 (the first
data row of a CSV file is row 0).

Ranges are wide, "sensible" bounds that catch unit mistakes and corrupt values
(a force of 1 N or an amplitude of 1 mm from an AFM cantilever is not a
measurement), not physiological limits. :mod:`brushmap.data.params` reads its
parameter ranges from here.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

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

KINDS = ("parameter", "derived", "feature", "truth", "diagnostic", "meta")
TABLE_KINDS = ("params", "features", "population")
MAP_KINDS = ("simulated", "measured")
_INF = math.inf


class SchemaError(ValueError):
    """A table or map breaks the schema; the message names the file, column and row."""


@dataclass(frozen=True)
class Field:
    """One column / map variable: unit, dtype, valid range, kind.

    Parameters
    ----------
    name : str
        MODEL.md §1 name (unit in the name).
    kind : str
        One of :data:`KINDS`.
    unit : str
        Unit string stored in a map variable's ``units`` attribute (udunits
        spelling: ``"1"`` for dimensionless numbers, ``""`` for strings).
    dtype : str
        ``"float"``, ``"int"`` or ``"str"``.
    lo, hi : float
        Valid range ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``).
    lo_open : bool
        Exclude ``lo``.
    nan_ok : bool
        NaN allowed (missing value).
    posinf_ok : bool
        ``+inf`` allowed (e.g. ``critical_brush_strain`` of a single-stage brush).
    empty_ok : bool
        Empty string allowed (string fields; e.g. the file of a grid cell without curve).
    description : str
        What it is.
    """

    name: str
    kind: str
    unit: str
    dtype: str = "float"
    lo: float = -_INF
    hi: float = _INF
    lo_open: bool = False
    nan_ok: bool = False
    posinf_ok: bool = False
    empty_ok: bool = False
    description: str = ""

    def range_text(self) -> str:
        """The valid values in words, e.g. ``a finite number in (0, 1e+06]``."""
        if self.dtype == "str":
            return "a string" if self.empty_ok else "a non-empty string"
        what = "an integer" if self.dtype == "int" else "a finite number"
        if self.posinf_ok:
            what = "a number (or inf)"
        lo = "-inf" if self.lo == -_INF else f"{self.lo:g}"
        hi = "inf" if self.hi == _INF else f"{self.hi:g}"
        extra = " or NaN" if self.nan_ok else ""
        return f"{what} in {'(' if self.lo_open else '['}{lo}, {hi}]{extra}"

    def bad_mask(self, values: np.ndarray) -> np.ndarray:
        """Boolean mask of values that break this field's range (numeric fields)."""
        v = np.asarray(values, dtype=np.float64)
        nan = np.isnan(v)
        bad = ~np.isfinite(v) & ~nan
        if self.posinf_ok:
            bad &= v != _INF
        bad |= nan & (not self.nan_ok)
        with np.errstate(invalid="ignore"):
            bad |= (v < self.lo) | (v > self.hi) | ((v == self.lo) & self.lo_open)
            if self.dtype == "int":
                bad |= np.isfinite(v) & (v != np.round(v))
        return bad


def _p(name: str, unit: str, lo: float, hi: float, lo_open: bool = False, **kw: Any) -> Field:
    return Field(name, "parameter", unit, "float", lo, hi, lo_open, **kw)


def _f(name: str, unit: str, lo: float, hi: float, description: str) -> Field:
    return Field(name, "feature", unit, "float", lo, hi, nan_ok=True, description=description)


_FIELD_LIST: tuple[Field, ...] = (
    # parameters (MODEL.md §1, §3); order is the order of PARAM_COLUMNS in params.py
    _p("brush_density_per_m2", "1/m2", 0.0, 1e20, description="brush density C (long brush)"),
    _p("brush_stiffness_N_per_m", "N/m", 0.0, 1e6, True, description="segmental stiffness k_b"),
    _p("brush_length_m", "m", 0.0, 1e-4, description="brush length l_b (long brush)"),
    _p(
        "brush_stiffness_stage2_N_per_m",
        "N/m",
        0.0,
        1e6,
        True,
        description="stage-2 tangent stiffness k_b2 (generic two-stage brush)",
    ),
    _p(
        "critical_brush_strain",
        "1",
        0.0,
        _INF,
        True,
        posinf_ok=True,
        description="critical brush strain eps_c (inf: single stage)",
    ),
    _p("short_brush_density_per_m2", "1/m2", 0.0, 1e20, description="short brush density"),
    _p("short_brush_length_m", "m", 0.0, 1e-4, description="short brush length"),
    _p("area_ratio", "1", 0.0, 1e6, True, description="area ratio lambda (Eq. 4)"),
    _p("cell_length_m", "m", 0.0, 1e-2, True, description="intracellular length l_v"),
    _p("e0_Pa", "Pa", 0.0, 1e12, True, description="SLS relaxed modulus e0 (Eq. 3)"),
    _p("e1_Pa", "Pa", 0.0, 1e12, description="SLS relaxing modulus e1 (Eq. 3)"),
    _p("alpha_per_s", "1/s", 0.0, 1e12, True, description="SLS relaxation rate alpha (Eq. 3)"),
    # derived
    Field(
        "brush_modulus_Pa",
        "derived",
        "Pa",
        lo=0.0,
        description="brush modulus E_b = C k_b l_b, stage 1 (Eq. 1); 0 without brush",
    ),
    Field(
        "effective_brush_modulus_Pa",
        "derived",
        "Pa",
        lo=0.0,
        posinf_ok=True,
        description="lambda E_b, stage 1 (Eq. 4); inf without brush (SLS limit)",
    ),
    # features (MODEL.md §6)
    _f("qs_force_N", "N", -1e-3, 1e-3, "quasi-static interaction force at t = T"),
    _f("relax_force_initial_N", "N", -1e-3, 1e-3, "relaxation force F(0+) (Eq. 17)"),
    _f("relax_force_final_N", "N", -1e-3, 1e-3, "relaxation force F(inf) (Eq. 17)"),
    _f("relax_rate_per_s", "1/s", 0.0, 1e9, "relaxation rate beta (Eq. 18)"),
    _f("hf_amplitude_m", "m", 0.0, 1e-3, "HF spectral peak amplitude of the difference signal"),
    _f("hf_phase_rad", "rad", -math.pi, math.pi, "phase of the HF peak, a sin(2 pi f t + phi)"),
    _f("lf_amplitude_m", "m", 0.0, 1e-3, "LF spectral peak amplitude of the difference signal"),
    _f("peak_interval_Hz", "Hz", -1e6, 1e6, "HF peak frequency minus LF peak frequency"),
    # truth
    Field("label", "truth", "", "str", description="class label of the cell"),
    Field("is_cancer", "truth", "1", "int", 0, 1, description="1 for a cancerous cell, else 0"),
    # diagnostics of measured curves
    Field("relax_fit_r2", "diagnostic", "1", hi=1.0, nan_ok=True, description="R2 of Eq. 17 fit"),
    Field("relax_sls_fit_r2", "diagnostic", "1", hi=1.0, nan_ok=True, description="R2, SLS fit"),
    # outputs of classify (brushmap.classify)
    Field(
        "mapping_index",
        "diagnostic",
        "1",
        lo=0.0,
        hi=1.0,
        nan_ok=True,
        description="P(cancer | data): map-level with --spatial/--group, else per cell",
    ),
    Field(
        "mapping_index_cell",
        "diagnostic",
        "1",
        lo=0.0,
        hi=1.0,
        nan_ok=True,
        description="per-cell mapping index P(cancer | own features), at the stated prevalence",
    ),
    Field(
        "in_domain",
        "diagnostic",
        "1",
        "int",
        0,
        1,
        description="1 if the cell's channels lie in the classifier's training domain, else 0",
    ),
    Field(
        "evidence",
        "diagnostic",
        "1",
        "int",
        0,
        1,
        description="1 if the cell contributed evidence to the map-level index, else 0",
    ),
    # meta
    Field("cell_id", "meta", "1", "int", 0, 2**63 - 1, description="cell identifier"),
    Field("x", "meta", "1", "int", -(2**31), 2**31, description="pixel / grid index along x"),
    Field("y", "meta", "1", "int", -(2**31), 2**31, description="pixel / grid index along y"),
    Field("x_m", "meta", "m", lo=-1.0, hi=1.0, nan_ok=True, description="stage position x"),
    Field("y_m", "meta", "m", lo=-1.0, hi=1.0, nan_ok=True, description="stage position y"),
    Field("qc_flag", "meta", "", "str", description="'ok' or ';'-joined QC reasons"),
    Field("source_file", "meta", "", "str", empty_ok=True, description="AFM file of the curve"),
    Field("curve_index", "meta", "1", "int", -1, 2**31, description="curve number in its file"),
    Field(
        "spring_constant_N_per_m",
        "meta",
        "N/m",
        lo=0.0,
        hi=1e3,
        lo_open=True,
        nan_ok=True,
        description="recorded cantilever spring constant",
    ),
    Field(
        "qs_indentation_m",
        "meta",
        "m",
        lo=-1e-2,
        hi=1e-2,
        nan_ok=True,
        description="indentation at which qs_force_N was taken",
    ),
    Field(
        "contact_height_m",
        "meta",
        "m",
        lo=-1.0,
        hi=1.0,
        nan_ok=True,
        description="piezo height at the contact point",
    ),
)

#: Every named column / variable of the schema.
FIELDS: dict[str, Field] = {f.name: f for f in _FIELD_LIST}

#: Truth prefix of parameter / derived variables in maps.
TRUTH_PREFIX = "true_"
_SWEEP = re.compile(r"^hf_(amplitude|phase)_([0-9]+(?:p[0-9]+)?(?:e[-+]?[0-9]+)?)Hz_(m|rad)$")
#: Strings (``label``) that count as the cancerous class.
CANCER_LABEL = "cancer"


def lookup(name: str) -> Field | None:
    """The schema entry of ``name`` (with sweep and ``true_`` patterns), or None."""
    f = FIELDS.get(name)
    if f is not None:
        return f
    m = _SWEEP.match(name)
    if m:
        kind, _, unit = m.groups()
        base = FIELDS["hf_amplitude_m" if kind == "amplitude" else "hf_phase_rad"]
        if (kind == "amplitude") == (unit == "m"):
            return replace(base, name=name)
        return None
    if name.startswith(TRUTH_PREFIX):
        base = FIELDS.get(name[len(TRUTH_PREFIX) :])
        if base is not None and base.kind in ("parameter", "derived"):
            return replace(base, name=name, kind="truth", description="true " + base.description)
    return None


def parameter_names() -> tuple[str, ...]:
    """The parameter columns, in schema order."""
    return tuple(f.name for f in _FIELD_LIST if f.kind == "parameter")


def feature_names(names: Iterable[str]) -> list[str]:
    """The names among ``names`` that are features (channels), in the given order."""
    out = []
    for n in names:
        f = lookup(str(n))
        if f is not None and f.kind == "feature":
            out.append(str(n))
    return out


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
