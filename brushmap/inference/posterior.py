"""Derived quantities, HDIs, diagnostics, contraction and the per-cell summary table.

Derived quantities (computed in NumPy from the raw draws with
:mod:`brushmap.forward.cell`, not from the sampler's graph)
------------------------------------------------------------
``brush_modulus_Pa``            E_b = C k_b l_b (Eq. 1)
``effective_brush_modulus_Pa``  λE_b (Eqs. 1, 4)
``series_brush_modulus_Pa``     K, the brush modulus in Eq. 8: λE_b under the scene's
                                ``series_strain = "printed"``, λ C k_b l_v under
                                ``"consistent"`` (MODEL.md §3) — what the features see
``relaxed_series_modulus_Pa``   a = K e₀/(K + e₀): brush and SLS in series, relaxed
``glassy_series_modulus_Pa``    g = K E₂/(K + E₂), E₂ = e₀ + e₁: the same, glassy
``e0i_Pa``, ``e1i_Pa``, ``alphai_per_s``
                                cell relaxation function E*(t) = e₀ᵢ + e₁ᵢe^{−αᵢt} (Eq. 10;
                                strain over l_b + l_v: e₀ᵢ = a(l_b + l_v)/l_v)
``storage_modulus_Pa``, ``loss_modulus_Pa``
                                E′, E″ at the scene's first frequency (Eq. 12b): the
                                dithering frequency, or the first modulation segment of a
                                measured protocol
``storage_modulus_<f>Hz_Pa``, ``loss_modulus_<f>Hz_Pa``
                                E′, E″ at every frequency of a multi-frequency scene (a
                                sweep's dithering frequencies, a measured protocol's
                                modulation segments; :func:`quantity_names`)

What the features inform (identifiability): every single-stage feature is a function
of (a, g, αᵢ) and the scene constants (:func:`brushmap.inference.steady_pt.series_moduli`),
so a, g, αᵢ are the quantities the data can pin down; λE_b, e₀ᵢ, e₁ᵢ, E′, E″ are
informed through them up to the prior of what they add (the split of g into K and the
SLS, l_b in the strain length), and C, k_b, l_b are their exact prior conditionals given
K. The contraction column says per quantity and cell how much the data did.

Contraction (per cell and quantity) is 1 − Var_post/Var_prior of the log of
the quantity (of the value itself for a quantity with prior draws ≤ 0): about 0 for
a quantity the data do not inform (posterior = prior), near 1 for a quantity
they pin down. A quantity counts as *informed* in a cell when its contraction
is at least :data:`INFORMED_CONTRACTION`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..fields import frequency_tag
from ..forward.cell import (
    operators,
    relaxation_parameters,
    series_brush_modulus,
    storage_loss_modulus_Pa,
)
from ..scene import Scene
from .priors import RAW

__all__ = [
    "DERIVED",
    "INFORMED_CONTRACTION",
    "QUANTITIES",
    "derived_quantities",
    "frequency_quantity_names",
    "quantity_names",
    "scene_derived_quantities",
    "scene_frequencies",
    "diagnostic_columns",
    "hdi",
    "prior_spread",
    "quantity_columns",
    "summarise",
]

DERIVED = (
    "effective_brush_modulus_Pa",
    "brush_modulus_Pa",
    "series_brush_modulus_Pa",
    "relaxed_series_modulus_Pa",
    "glassy_series_modulus_Pa",
    "e0i_Pa",
    "e1i_Pa",
    "alphai_per_s",
    "storage_modulus_Pa",
    "loss_modulus_Pa",
)
#: The quantities of every scene (a multi-frequency scene adds its per-frequency E′, E″:
#: :func:`quantity_names`).
QUANTITIES = RAW + DERIVED
INFORMED_CONTRACTION = 0.5


def scene_frequencies(scene: Scene) -> tuple[float, ...]:
    """The scene's frequencies: its dithering frequencies, or the modulation segments of
    a measured (segmented) protocol in segment order (the protocol's default dithering
    frequency when it has none)."""
    p = scene.protocol
    if p.kind == "segmented" and p.modulations:
        return tuple(float(m.frequency_Hz) for m in p.modulations)
    return tuple(float(f) for f in p.dither_frequency_Hz)


def frequency_quantity_names(frequencies_Hz) -> tuple[str, ...]:
    """``storage_modulus_<f>Hz_Pa``, ``loss_modulus_<f>Hz_Pa`` for each frequency, ascending."""
    out: list[str] = []
    for f in sorted(set(float(x) for x in frequencies_Hz)):
        tag = frequency_tag(f)
        out += [f"storage_modulus_{tag}_Pa", f"loss_modulus_{tag}_Pa"]
    return tuple(out)


def quantity_names(scene: Scene) -> tuple[str, ...]:
    """Reported quantities of ``scene``: :data:`QUANTITIES`, plus E′ and E″ at every
    frequency of a sweep or a measured (segmented) protocol."""
    if scene.protocol.kind in ("sweep", "segmented"):
        return QUANTITIES + frequency_quantity_names(scene_frequencies(scene))
    return QUANTITIES


def derived_quantities(
    raw: dict[str, np.ndarray],
    area_ratio: float,
    cell_length_m: float,
    omega_rad_per_s: float,
    *,
    series_strain: str = "printed",
    frequencies_Hz=(),
) -> dict[str, np.ndarray]:
    """Derived quantities of the module docstring from raw parameter arrays (any shape).

    ``omega_rad_per_s`` is the first frequency (``storage_modulus_Pa``, ``loss_modulus_Pa``);
    ``frequencies_Hz`` adds the per-frequency family; ``series_strain`` the scene's law
    (:func:`brushmap.forward.cell.series_brush_modulus`).
    """
    lb = raw["brush_length_m"]
    Eb = raw["brush_density_per_m2"] * raw["brush_stiffness_N_per_m"] * lb
    lamEb = area_ratio * Eb
    K = series_brush_modulus(lamEb, lb, cell_length_m, series_strain)
    e0, e1, alpha = raw["e0_Pa"], raw["e1_Pa"], raw["alpha_per_s"]
    p1, q0, q1 = operators(K, e0, e1, alpha, lb, cell_length_m)
    e0i, e1i, ai = relaxation_parameters(p1, q0, q1)
    E2 = e0 + e1
    Es, El = storage_loss_modulus_Pa(omega_rad_per_s, p1, q0, q1)
    out = {
        "effective_brush_modulus_Pa": lamEb,
        "brush_modulus_Pa": Eb,
        "series_brush_modulus_Pa": K,
        "relaxed_series_modulus_Pa": K * e0 / (K + e0),
        "glassy_series_modulus_Pa": K * E2 / (K + E2),
        "e0i_Pa": e0i,
        "e1i_Pa": e1i,
        "alphai_per_s": ai,
        "storage_modulus_Pa": Es,
        "loss_modulus_Pa": El,
    }
    names = frequency_quantity_names(frequencies_Hz)
    for i, f in enumerate(sorted(set(float(x) for x in frequencies_Hz))):
        Es_f, El_f = storage_loss_modulus_Pa(2 * np.pi * f, p1, q0, q1)
        out[names[2 * i]] = Es_f
        out[names[2 * i + 1]] = El_f
    return out


def scene_derived_quantities(raw: dict[str, np.ndarray], scene: Scene) -> dict[str, np.ndarray]:
    """:func:`derived_quantities` with the scene's constants, law and frequencies
    (every name of :func:`quantity_names` beyond the raw parameters)."""
    freqs = scene_frequencies(scene)
    multi = scene.protocol.kind in ("sweep", "segmented")
    return derived_quantities(
        raw,
        scene.cell.area_ratio,
        scene.cell.cell_length_m,
        2 * np.pi * freqs[0],
        series_strain=scene.cell.series_strain,
        frequencies_Hz=freqs if multi else (),
    )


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
