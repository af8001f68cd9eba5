"""Parameter tables: column names, validation and conversion to :class:`CellParams`.

A parameter table has one row per cell and MODEL.md §1 column names. Missing
columns take the scene's defaults (``[cell]``); ``cell_id`` and, for
populations, ``label`` and derived columns are carried through; any other
column is an error listing the known names.

Two-stage brushes can be given in either of two forms (not both):

* generic: ``brush_stiffness_stage2_N_per_m`` (k_b2) and
  ``critical_brush_strain`` (ε_c);
* double brush (Sokolov, paper §4.2): ``short_brush_density_per_m2`` and
  ``short_brush_length_m`` beside the long brush's ``brush_density_per_m2`` /
  ``brush_length_m``; k_b is shared.

No brush: ``brush_density_per_m2 = 0`` or ``brush_length_m = 0`` is the SLS
alone (Decision, MODEL.md §3).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from ...forward.cell import POWER_LAW_FIELDS, CellParams, double_brush
from ...scene import CellDefaults
from ..output.schema import FIELDS, SchemaError, check_values, parameter_names

__all__ = [
    "CARRIED_COLUMNS",
    "PARAM_COLUMNS",
    "ParamTableError",
    "cell_params_from_table",
    "derived_columns",
]

#: Parameter columns and their allowed ranges (lo, hi, lo_open), from :mod:`.schema`.
PARAM_COLUMNS: dict[str, tuple[float, float, bool]] = {
    name: (FIELDS[name].lo, FIELDS[name].hi, FIELDS[name].lo_open) for name in parameter_names()
}

#: Columns a parameter table may carry that are not parameters (kept untouched).
CARRIED_COLUMNS = ("cell_id", "label", "brush_modulus_Pa", "effective_brush_modulus_Pa", "x", "y")


class ParamTableError(SchemaError):
    """A parameter table is invalid; the message names the file, column and row."""


def cell_params_from_table(
    table: pd.DataFrame | Mapping[str, np.ndarray],
    defaults: CellDefaults | None = None,
    *,
    src: str = "<table>",
    allow_extra: bool = False,
) -> CellParams:
    """Validate a parameter table and build :class:`CellParams` (double brush converted).

    Parameters
    ----------
    table
        DataFrame (or mapping of columns) with MODEL.md §1 names.
    defaults
        Values for missing columns (the scene's ``[cell]``).
    src
        Name of the input for error messages (the file).
    allow_extra
        Ignore unknown columns instead of raising (for feature/population tables
        that carry features beside the parameters).
    """
    defaults = defaults or CellDefaults()
    df = pd.DataFrame(table) if not isinstance(table, pd.DataFrame) else table
    if len(df) == 0:
        raise ParamTableError(f"{src}: the table has no rows")
    unknown = [
        c
        for c in df.columns
        if c not in PARAM_COLUMNS and c not in CARRIED_COLUMNS and c not in POWER_LAW_FIELDS
    ]
    if unknown and not allow_extra:
        raise ParamTableError(
            f"{src}: unknown column {unknown[0]!r}; known parameter columns: "
            f"{', '.join(PARAM_COLUMNS)} (and carried: {', '.join(CARRIED_COLUMNS)})"
        )
    pl_given = [c for c in POWER_LAW_FIELDS if c in df.columns]
    if pl_given and not defaults.power_law:
        raise ParamTableError(
            f"{src}: column {pl_given[0]!r} is a parameter of the intracellular power law; "
            "the scene's [cell] intracellular is 'sls' (set it to 'power_law')"
        )
    n = len(df)
    cols: dict[str, np.ndarray] = {}
    for name in PARAM_COLUMNS:
        if name in df.columns:
            cols[name] = check_values(FIELDS[name], df[name], src, error=ParamTableError)
        else:
            dv = getattr(defaults, name)
            cols[name] = np.full(n, np.nan if dv is None else dv, dtype=np.float64)
    generic = any(
        c in df.columns for c in ("brush_stiffness_stage2_N_per_m", "critical_brush_strain")
    )
    double = any(c in df.columns for c in ("short_brush_density_per_m2", "short_brush_length_m"))
    if generic and double:
        raise ParamTableError(
            f"{src}: give a two-stage brush either as brush_stiffness_stage2_N_per_m + "
            "critical_brush_strain or as short_brush_density_per_m2 + short_brush_length_m, "
            "not both"
        )
    kb2 = cols["brush_stiffness_stage2_N_per_m"]
    kb2 = np.where(np.isnan(kb2), cols["brush_stiffness_N_per_m"], kb2)
    eps_c = cols["critical_brush_strain"]
    use_double = (cols["short_brush_density_per_m2"] > 0) & ~generic
    orphan = use_double & ~((cols["brush_density_per_m2"] > 0) & (cols["brush_length_m"] > 0))
    if orphan.any():
        i = int(np.argmax(orphan))
        raise ParamTableError(
            f"{src}: column 'short_brush_density_per_m2', row {i}: a short brush needs a long "
            "brush (brush_density_per_m2 > 0 and brush_length_m > 0) to form a double brush"
        )
    if use_double.any():
        ls, ll = cols["short_brush_length_m"], cols["brush_length_m"]
        bad = use_double & ((ls <= 0) | (ls >= ll))
        if bad.any():
            i = int(np.argmax(bad))
            raise ParamTableError(
                f"{src}: column 'short_brush_length_m', row {i}: {ls[i]!r} must lie in "
                f"(0, brush_length_m = {ll[i]!r}) for a double brush"
            )
        db = double_brush(
            cols["brush_density_per_m2"],
            ll,
            cols["short_brush_density_per_m2"],
            ls,
            cols["brush_stiffness_N_per_m"],
        )
        kb2 = np.where(use_double, db["brush_stiffness_stage2_N_per_m"], kb2)
        eps_c = np.where(use_double, db["critical_brush_strain"], eps_c)
    return CellParams.from_arrays(
        brush_density_per_m2=cols["brush_density_per_m2"],
        brush_stiffness_N_per_m=cols["brush_stiffness_N_per_m"],
        brush_length_m=cols["brush_length_m"],
        brush_stiffness_stage2_N_per_m=kb2,
        critical_brush_strain=eps_c,
        area_ratio=cols["area_ratio"],
        cell_length_m=cols["cell_length_m"],
        e0_Pa=cols["e0_Pa"],
        e1_Pa=cols["e1_Pa"],
        alpha_per_s=cols["alpha_per_s"],
        **_power_law_columns(df, defaults, src),
    )


def _power_law_columns(df: pd.DataFrame, defaults: CellDefaults, src: str) -> dict:
    """Per-cell E₀, β, μ of a power-law scene (MODEL.md §12): the table's columns where it
    has them (checked: E₀ > 0, β in [0, 1), μ ≥ 0), else the scene's ``[cell]`` values;
    nothing for an SLS scene (its CellParams and tables carry no power-law columns)."""
    if not defaults.power_law:
        return {}
    n = len(df)
    out = {}
    for name in POWER_LAW_FIELDS:
        if name in df.columns:
            v = check_values(FIELDS[name], df[name], src, error=ParamTableError)
        else:
            v = np.full(n, float(getattr(defaults, name)), dtype=np.float64)
        if not np.isfinite(v).all():
            i = int(np.argmax(~np.isfinite(v)))
            raise ParamTableError(f"{src}: column {name!r}, row {i}: must be finite, got {v[i]!r}")
        out[name] = v
    for name, bad, rng in (
        ("power_law_modulus_Pa", out["power_law_modulus_Pa"] <= 0, "(0, 1e12]"),
        ("power_law_exponent", out["power_law_exponent"] >= 1, "[0, 1)"),
    ):
        if bad.any():
            i = int(np.argmax(bad))
            raise ParamTableError(
                f"{src}: column {name!r}, row {i}: {float(out[name][i])!r} is out of range; "
                f"expected {rng}"
            )
    return out


def derived_columns(cell: CellParams) -> dict[str, np.ndarray]:
    """``brush_modulus_Pa`` (E_b1, Eq. 1) and ``effective_brush_modulus_Pa`` (λE_b1, Eq. 4).

    A cell without brush has E_b = 0 and λE_b = ∞ (the SLS limit).
    """
    return {
        "brush_modulus_Pa": cell.brush_modulus_Pa,
        "effective_brush_modulus_Pa": cell.effective_brush_modulus_Pa,
    }
