"""Derived quantities, HDIs, diagnostics, contraction and the per-cell summary table.

Derived quantities (computed in NumPy from the raw draws with
:mod:`brushmap.forward.cell`, not from the sampler's graph)
------------------------------------------------------------
``brush_modulus_Pa``            E_b = C k_b l_b (Eq. 1)
``effective_brush_modulus_Pa``  λE_b (Eqs. 1, 4)
``e0i_Pa``, ``e1i_Pa``, ``alphai_per_s``
                                cell relaxation function E*(t) = e₀ᵢ + e₁ᵢe^{−αᵢt} (Eq. 10)
``storage_modulus_Pa``, ``loss_modulus_Pa``
                                E′, E″ at the (first) dithering frequency (Eq. 12b)

Contraction (per cell and quantity) is 1 − Var_post/Var_prior of the log of
the quantity (of the value itself for a quantity with prior draws ≤ 0): about 0 for
a quantity the data do not inform (posterior = prior), near 1 for a quantity
they pin down. A quantity counts as *informed* in a cell when its contraction
is at least :data:`INFORMED_CONTRACTION`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..forward.cell import operators, relaxation_parameters, storage_loss_modulus_Pa
from .priors import RAW

__all__ = [
    "DERIVED",
    "INFORMED_CONTRACTION",
    "QUANTITIES",
    "derived_quantities",
    "diagnostic_columns",
    "hdi",
    "prior_spread",
    "quantity_columns",
    "summarise",
]

DERIVED = (
    "effective_brush_modulus_Pa",
    "brush_modulus_Pa",
    "e0i_Pa",
    "e1i_Pa",
    "alphai_per_s",
    "storage_modulus_Pa",
    "loss_modulus_Pa",
)
QUANTITIES = RAW + DERIVED
INFORMED_CONTRACTION = 0.5


def derived_quantities(
    raw: dict[str, np.ndarray], area_ratio: float, cell_length_m: float, omega_rad_per_s: float
) -> dict[str, np.ndarray]:
    """Derived quantities of the module docstring from raw parameter arrays (any shape)."""
    Eb = raw["brush_density_per_m2"] * raw["brush_stiffness_N_per_m"] * raw["brush_length_m"]
    K = area_ratio * Eb
    p1, q0, q1 = operators(
        K, raw["e0_Pa"], raw["e1_Pa"], raw["alpha_per_s"], raw["brush_length_m"], cell_length_m
    )
    e0i, e1i, ai = relaxation_parameters(p1, q0, q1)
    Es, El = storage_loss_modulus_Pa(omega_rad_per_s, p1, q0, q1)
    return {
        "effective_brush_modulus_Pa": K,
        "brush_modulus_Pa": Eb,
        "e0i_Pa": e0i,
        "e1i_Pa": e1i,
        "alphai_per_s": ai,
        "storage_modulus_Pa": Es,
        "loss_modulus_Pa": El,
    }


def hdi(samples: np.ndarray, prob: float = 0.94) -> tuple[np.ndarray, np.ndarray]:
    """Highest-density interval along the last axis (narrowest window holding ``prob``).

    Same definition as ``arviz.hdi`` for unimodal samples; vectorised over leading axes.
    """
    if not 0 < prob < 1:
        raise ValueError(f"hdi_prob = {prob!r}: must lie in (0, 1)")
    x = np.sort(np.asarray(samples, dtype=np.float64), axis=-1)
    n = x.shape[-1]
    k = int(np.floor(prob * n))
    if k < 1 or k >= n:
        return x[..., 0], x[..., -1]
    widths = x[..., k:] - x[..., : n - k]
    j = np.argmin(widths, axis=-1)[..., None]
    return np.take_along_axis(x, j, -1)[..., 0], np.take_along_axis(x, j + k, -1)[..., 0]


def prior_spread(prior_draws: dict[str, np.ndarray]) -> dict[str, tuple[bool, float]]:
    """Per quantity: (on the log scale?, prior variance) — the reference of the
    contraction. The log is used when every prior draw is positive."""
    out = {}
    for k, v in prior_draws.items():
        v = np.asarray(v, dtype=np.float64).ravel()
        use_log = bool(np.all(v > 0))
        out[k] = (use_log, float(np.var(np.log(v) if use_log else v)))
    return out


def quantity_columns(
    draws: dict[str, np.ndarray], spread: dict[str, tuple[bool, float]], hdi_prob: float
) -> dict[str, np.ndarray]:
    """Q_mean, Q_sd, Q_hdi_low, Q_hdi_high and (if Q is in ``spread``) Q_contraction
    per cell; ``draws[Q]`` has the cell on axis 0 and the draws on the others."""
    cols: dict[str, np.ndarray] = {}
    for q, v in draws.items():
        flat = v.reshape(v.shape[0], -1).astype(np.float64)
        lo, hi = hdi(flat, hdi_prob)
        cols[f"{q}_mean"] = flat.mean(axis=1)
        cols[f"{q}_sd"] = flat.std(axis=1, ddof=1)
        cols[f"{q}_hdi_low"] = lo
        cols[f"{q}_hdi_high"] = hi
        if q in spread:
            use_log, pv = spread[q]
            with np.errstate(invalid="ignore", divide="ignore"):
                x = np.log(flat) if use_log else flat
            cols[f"{q}_contraction"] = 1.0 - np.var(x, axis=1) / pv
    return cols


def diagnostic_columns(
    diverging: np.ndarray,
    r_hat_max: np.ndarray,
    ess_bulk_min: np.ndarray,
    r_hat_limit: float = 1.01,
) -> dict[str, np.ndarray]:
    """r_hat_max, ess_bulk_min, divergences and the ``diagnostics_ok`` flag per cell."""
    return {
        "r_hat_max": r_hat_max,
        "ess_bulk_min": ess_bulk_min,
        "divergences": diverging.astype(np.int64),
        "diagnostics_ok": (r_hat_max <= r_hat_limit) & (ess_bulk_min >= 100) & (diverging == 0),
    }


def summarise(
    draws: dict[str, np.ndarray],
    prior_draws: dict[str, np.ndarray],
    diverging: np.ndarray,
    hdi_prob: float,
    r_hat_max: np.ndarray,
    ess_bulk_min: np.ndarray,
    *,
    r_hat_limit: float = 1.01,
) -> pd.DataFrame:
    """One row per cell: Q_mean, Q_sd, Q_hdi_low, Q_hdi_high, Q_contraction; diagnostics.

    ``draws[Q]`` has shape (cells, chains, draws); ``prior_draws[Q]`` (samples,).
    ``diverging`` (cells,) counts divergent transitions. ``diagnostics_ok`` is
    False (the cell is flagged, not dropped) when R-hat > ``r_hat_limit``,
    bulk ESS < 100 or any divergence.
    """
    spread = prior_spread({q: prior_draws[q] for q in draws if q in prior_draws})
    cols = quantity_columns(draws, spread, hdi_prob)
    cols.update(diagnostic_columns(diverging, r_hat_max, ess_bulk_min, r_hat_limit))
    return pd.DataFrame(cols)
