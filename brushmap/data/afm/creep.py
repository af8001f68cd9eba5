"""Creep of a constant-force hold: indentation, creep time and compliance (issue 20 §3).

A creep-compliance recording holds the force constant by feedback (``pause`` at constant
force) after the approach; the tip sinks into the cell. From the hold this module reads
(all model-free except the compliance, which needs the tip law):

* ``creep_indentation_initial_m`` / ``creep_indentation_final_m``: the deflection-
  corrected indentation δ = (h_c − h) − F/k at the hold's first and last sample (mean of
  :data:`END_FRACTION` of the hold at each end), h_c the approach's contact height;
* ``creep_indentation_change_m``: their difference (the creep);
* ``creep_force_N``: the mean baseline-corrected force over the hold (F₀);
* ``creep_rate_per_s``: the rate of δ(t) = δ_∞ + (δ₀ − δ_∞) e^{−t/τ} fitted to the hold
  (1/τ; the Kelvin–Voigt/SLS creep form, the same three-parameter fit as the
  relaxation hold's Eq. 17, :func:`brushmap.data.afm.afm_curves.fit_exponential_decay`);
* ``creep_compliance_initial_per_Pa`` / ``creep_compliance_final_per_Pa``: the creep
  compliance J(t) at the hold's start and end by the tip law (MODEL.md §10),
  J(t) = c δ(t)ⁿ / F₀ — for a sphere J = (4/3)√R δ^{3/2}/((1 − ν²) F₀), for a cone
  (2/π) tan θ δ²/((1 − ν²) F₀). This is the elastic law with E → 1/J, exact for a
  step load under Lee–Radok (a growing contact at constant force: δⁿ(t) = F₀ J(t)/c);
  the real load ramps over the approach, so J at the hold's start carries the approach's
  creep (decision: stated, not corrected);
* ``creep_power_law_exponent``: β of J(t) ∝ t^β over the hold, t counted from the
  contact point's time (least squares of ln J against ln t; MODEL.md §12's power law
  gives J(t) = (t/t₀)^β/(E₀Γ(1 − β)Γ(1 + β))).

Decision: the compliance and the exponent are given only with a tip (not the column);
the indentations, creep amount and rate are model-free and always given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from brushmap.data.afm import afm_curves as ac
from brushmap.forward.contact import ContactLaw

__all__ = ["CREEP_FIELDS", "END_FRACTION", "CreepFeatures", "creep_features"]

#: Share of the hold averaged at each end for the initial / final indentation.
END_FRACTION = 0.02
#: The map variables of a creep hold and their units.
CREEP_FIELDS = {
    "creep_indentation_initial_m": "m",
    "creep_indentation_final_m": "m",
    "creep_indentation_change_m": "m",
    "creep_force_N": "N",
    "creep_rate_per_s": "1/s",
    "creep_compliance_initial_per_Pa": "1/Pa",
    "creep_compliance_final_per_Pa": "1/Pa",
    "creep_power_law_exponent": "1",
}


@dataclass(frozen=True)
class CreepFeatures:
    """The creep features of one hold (module docstring); NaN where not defined."""

    values: dict[str, float]
    time_s: np.ndarray
    indentation_m: np.ndarray
    #: (δ₀, δ_∞, 1/τ) of the exponential fit, or None if it failed
    exponential: tuple[float, float, float] | None
    ok: bool


def creep_features(
    time_s: np.ndarray,
    height_m: np.ndarray,
    force_corr_N: np.ndarray,
    spring_constant_N_per_m: float,
    contact_height_m: float,
    contact_time_s: float,
    law: ContactLaw | None = None,
) -> CreepFeatures:
    """Creep features of a constant-force hold.

    Parameters
    ----------
    time_s, height_m, force_corr_N : ndarray
        The hold segment: time [s] (any origin), height [m] (JPK: decreasing towards the
        sample) and baseline-corrected force [N].
    spring_constant_N_per_m : float
        Lever spring constant (deflection correction).
    contact_height_m : float
        Contact height of the approach (same coordinates as ``height_m``).
    contact_time_s : float
        Time of the contact point (same clock as ``time_s``), the origin of the power law.
    law : ContactLaw, optional
        The tip's law; ``None`` (no tip): no compliance, no exponent.

    Returns
    -------
    CreepFeatures
        ``ok`` is False when the exponential fit failed (rate at a search bound) or the
        force is not positive.

    Raises
    ------
    ValueError
        Arrays of different length or fewer than :data:`brushmap.data.afm.afm_curves.MIN_POINTS`
        samples.
    """
    t = np.asarray(time_s, dtype=float)
    h = np.asarray(height_m, dtype=float)
    f = np.asarray(force_corr_N, dtype=float)
    if not (t.shape == h.shape == f.shape) or t.size < ac.MIN_POINTS:
        raise ValueError(f"creep_features needs equal arrays of >= {ac.MIN_POINTS} samples")
    k = float(spring_constant_N_per_m)
    delta = (contact_height_m - h) - f / k
    n_end = max(int(round(END_FRACTION * t.size)), 1)
    d0, d1 = float(np.mean(delta[:n_end])), float(np.mean(delta[-n_end:]))
    f0 = float(np.mean(f))
    vals = dict.fromkeys(CREEP_FIELDS, float("nan"))
    vals.update(
        creep_indentation_initial_m=d0,
        creep_indentation_final_m=d1,
        creep_indentation_change_m=d1 - d0,
        creep_force_N=f0,
    )
    tt = t - t[0]
    fit = ac.fit_exponential_decay(tt, delta)
    expo = (fit.force_initial, fit.force_final, fit.rate) if fit.ok else None
    if fit.ok:
        vals["creep_rate_per_s"] = fit.rate
    ok = fit.ok and f0 > 0
    if law is not None and not law.is_column and f0 > 0 and d0 > 0:
        c, n = law.prefactor, law.exponent
        vals["creep_compliance_initial_per_Pa"] = c * d0**n / f0
        vals["creep_compliance_final_per_Pa"] = c * d1**n / f0
        since = t - contact_time_s
        good = (since > 0) & (delta > 0)
        if good.sum() >= ac.MIN_POINTS:
            j = c * delta[good] ** n / f0
            vals["creep_power_law_exponent"] = float(
                np.polyfit(np.log(since[good]), np.log(j), 1)[0]
            )
    return CreepFeatures(vals, tt, delta, expo, ok)
