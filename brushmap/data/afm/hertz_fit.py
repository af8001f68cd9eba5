"""The Hertz/Sneddon fit of a measured approach: Young's modulus per curve (MODEL.md §10).

The first number every AFM cell-mechanics lab computes (issue 20 §3): the elastic law
of the scene's tip (:func:`brushmap.forward.contact.contact_law`; sphere: Hertz,
cone: Sneddon, four-sided pyramid: Bilodeau),

    F = c · E · δⁿ,   δ = (h_c − h) − F/k,

fitted to the baseline-corrected approach with a free contact height ``h_c``; δ is the
deflection-corrected indentation (tip–sample separation: piezo travel past the contact
minus the lever's deflection F/k), as nanite and JPK's software compute it.

Method
------
For a fixed ``h_c`` the law is linear in E, so E follows in closed form (linear least
squares); ``h_c`` is profiled: a grid over the recorded heights and a bounded scalar
refinement to 1 pm (the profile of :func:`brushmap.data.afm.afm_curves.fit_hertz_contact`,
which places the contact point of the quasi-static channels, here with the tip's exponent n,
the grid evaluated in one array operation, and a refinement tolerance below the noise). The
**fit range** is the approach from the end of the baseline window to its end (the free
part after the window is in the fit: the zeros of the law there are what place the
contact); ``hertz_fit_range_start_m`` (≤ 0, the free travel before contact) and
``hertz_fit_range_end_m`` (the largest indentation) give it in indentation.

Standard errors (decision): the Gauss–Newton covariance of (E, h_c) at the optimum,
s²(JᵀJ)⁻¹ with s² = RSS/(N − 2), as lmfit (and so nanite) report. They assume
independent residuals; on curves flagged ``systematic_residuals`` they understate the
uncertainty (the residual is model error, not noise).

Residual quality (decision, measured in ``docs/measured_products.md``)
---------------------------------------------------------------------
Wald–Wolfowitz runs test on the signs of the residual's **block means**: the contact
part of the fit range (δ > 0) is cut into :data:`RUNS_BLOCKS` consecutive blocks of
equal sample count, and the number of sign runs of their means is compared with its
distribution for independent signs (z-score). An S-shaped residual gives 3–4 runs of 40
(z ≈ −5.8); noise gives z ~ N(0, 1). The curve is flagged ``systematic_residuals``
(in ``hertz_qc_flag``) for z < :data:`RUNS_Z_LIMIT`. Why blocks: the raw samples are
correlated by the instrument's oversampling — on the shared curves the lag-1
autocorrelation of the raw residual is 0.43–0.997 and the raw runs test gives z = −5 to
−31 on *every* curve, including those whose residual is within 1.2× the white noise; a
block of ≳ 3 samples averages that short correlation out. The lag-1 autocorrelation of
the raw residual (``hertz_residual_lag1``) and the rms of the block means
(``hertz_residual_systematic_N``, the size of the systematic part) are kept beside z.

Beyond the small-strain model (MODEL.md §11): :func:`indentation_limit_m` is
``max_indentation_fraction · (l_b + l_v)`` of the scene's ``[cell]`` defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from brushmap.data.afm import afm_curves as ac
from brushmap.forward.contact import ContactLaw, contact_law

__all__ = [
    "RUNS_BLOCKS",
    "RUNS_Z_LIMIT",
    "HertzFit",
    "fit_approach",
    "indentation_limit_m",
    "lag1_autocorrelation",
    "runs_test_z",
    "tip_description",
    "tip_law",
]

#: Blocks of the contact part whose mean residuals enter the runs test.
RUNS_BLOCKS = 40
#: Tolerance of the contact-height refinement (well below any AFM noise).
CONTACT_XATOL_M = 1e-12
#: Grid points of the contact-height profile (as the contact point's fit).
N_GRID = 128
#: A runs-test z below this flags ``systematic_residuals`` (one-sided p ≈ 0.0013).
RUNS_Z_LIMIT = -3.0


@dataclass(frozen=True)
class HertzFit:
    """The tip law's fit to one approach (module docstring).

    Attributes
    ----------
    shape : str
        ``sphere``, ``cone`` or ``pyramid``.
    youngs_modulus_Pa, youngs_modulus_se_Pa : float
        E and its standard error.
    contact_height_m, contact_height_se_m : float
        ``h_c`` (the approach's height coordinates) and its standard error.
    fit_range_start_m, fit_range_end_m : float
        Indentation at the first (≤ 0: before contact) and the largest in the fit [m].
    r2 : float
        Coefficient of determination over the fit range.
    residual_rms_N : float
        Rms residual over the contact part (δ > 0).
    runs_z : float
        Runs-test z of the block-mean residual signs (NaN with < 10 contact samples).
    lag1 : float
        Lag-1 autocorrelation of the raw contact-part residual.
    systematic_N : float
        Rms of the block-mean residuals.
    n_contact : int
        Samples in contact (δ > 0).
    indentation_m, force_N, fitted_N : ndarray
        From the first fitted sample on: indentation, data and law (for plots).
    """

    shape: str
    youngs_modulus_Pa: float
    youngs_modulus_se_Pa: float
    contact_height_m: float
    contact_height_se_m: float
    fit_range_start_m: float
    fit_range_end_m: float
    r2: float
    residual_rms_N: float
    runs_z: float
    lag1: float
    systematic_N: float
    n_contact: int
    indentation_m: np.ndarray
    force_N: np.ndarray
    fitted_N: np.ndarray

    @property
    def systematic(self) -> bool:
        """Whether the residual is systematic (runs z below :data:`RUNS_Z_LIMIT`)."""
        return bool(np.isfinite(self.runs_z) and self.runs_z < RUNS_Z_LIMIT)


def tip_law(contact) -> ContactLaw | None:
    """The elastic law of a scene's ``[contact]``; ``None`` for the column (no tip).

    The column (the paper's contact) has no tip geometry, so no Young's modulus can be
    fitted for it (decision: the products that need a tip are then not defined).
    """
    if contact is None or contact.shape == "column":
        return None
    return contact_law(contact)


def tip_description(contact) -> str:
    """A tip in words: ``sphere R = 5 µm, ν = 0.5``, ``cone θ = 35°, ν = 0.5``."""
    nu = f"ν = {contact.poisson_ratio:g}"
    if contact.shape == "sphere":
        return f"sphere R = {contact.radius_m * 1e6:g} µm, {nu}"
    if contact.shape in ("cone", "pyramid"):
        return f"{contact.shape} half-angle {contact.half_angle_deg:g}°, {nu}"
    return contact.shape


def runs_test_z(residual: np.ndarray, n_blocks: int = RUNS_BLOCKS) -> float:
    """Wald–Wolfowitz runs-test z of the signs of ``n_blocks`` block means of ``residual``.

    With n₊ positive and n₋ negative means (zeros dropped), N = n₊ + n₋, the number of
    runs R has mean μ = 2n₊n₋/N + 1 and variance σ² = 2n₊n₋(2n₊n₋ − N)/(N²(N − 1))
    for independent signs (Wald & Wolfowitz 1940); z = (R − μ)/σ. Fewer runs than
    chance (systematic residual) give z < 0.

    Returns
    -------
    float
        z; NaN with fewer than 10 samples or all block means of one sign.
    """
    r = np.asarray(residual, dtype=float)
    if r.size < 10:
        return float("nan")
    means = np.array([b.mean() for b in np.array_split(r, min(n_blocks, r.size))])
    s = means[means != 0] > 0
    n1 = int(s.sum())
    n2 = s.size - n1
    n = s.size
    if n1 == 0 or n2 == 0:
        return float("nan")
    runs = 1 + int(np.count_nonzero(s[1:] != s[:-1]))
    mu = 2.0 * n1 * n2 / n + 1.0
    var = 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n * n * (n - 1.0))
    return float((runs - mu) / math.sqrt(var)) if var > 0 else float("nan")


def _block_rms(r: np.ndarray, n_blocks: int = RUNS_BLOCKS) -> float:
    if r.size == 0:
        return float("nan")
    means = np.array([b.mean() for b in np.array_split(r, min(n_blocks, r.size))])
    return float(np.sqrt(np.mean(means**2)))


def lag1_autocorrelation(residual: np.ndarray) -> float:
    """Lag-1 autocorrelation Σ(rᵢ − r̄)(rᵢ₊₁ − r̄)/Σ(rᵢ − r̄)² (NaN below 3 samples)."""
    r = np.asarray(residual, dtype=float)
    if r.size < 3:
        return float("nan")
    d = r - r.mean()
    den = float(d @ d)
    return float(d[:-1] @ d[1:] / den) if den > 0 else float("nan")


def indentation_limit_m(cell) -> float:
    """``max_indentation_fraction · (l_b + l_v)`` of a scene's ``[cell]`` (MODEL.md §11)."""
    return float(cell.max_indentation_fraction) * float(cell.brush_length_m + cell.cell_length_m)


def _profile_contact(
    h: np.ndarray, f: np.ndarray, k: float, n: float, n_grid: int = N_GRID
) -> tuple[float, float]:
    """Least-squares (h_c, A) of F = A max(δ, 0)ⁿ, δ = (h_c − h) − F/k.

    For fixed h_c, A ≥ 0 is linear least squares (closed form); h_c is profiled: the
    residual sum of squares on a grid of ``n_grid`` heights over the recorded range
    (one broadcast array operation), then a bounded Brent search between the grid
    neighbours of the best point to :data:`CONTACT_XATOL_M`.
    """
    travel = h + f / k  # δ = h_c − travel

    def sse_amp(h_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = np.clip(np.asarray(h_c, dtype=float)[..., None] - travel, 0.0, None) ** n
        den = np.einsum("...i,...i->...", d, d)
        num = d @ f
        with np.errstate(divide="ignore", invalid="ignore"):
            amp = np.where(den > 0, np.maximum(num / den, 0.0), 0.0)
        # Σ(f − A d)² = f·f − 2A f·d + A² d·d
        return float(f @ f) - 2.0 * amp * num + amp * amp * den, amp

    grid = np.linspace(float(h.min()), float(h.max()), n_grid)
    sse, _ = sse_amp(grid)
    j = int(np.argmin(sse))
    res = minimize_scalar(
        lambda g: float(sse_amp(np.array(g))[0]),
        bounds=(grid[max(j - 1, 0)], grid[min(j + 1, n_grid - 1)]),
        method="bounded",
        options={"xatol": CONTACT_XATOL_M},
    )
    h_c = float(res.x) if res.fun <= sse[j] else float(grid[j])
    return h_c, float(sse_amp(np.array(h_c))[1])


def fit_approach(
    height: np.ndarray,
    force_corr: np.ndarray,
    spring_constant: float,
    law: ContactLaw,
    i_start: int = 0,
) -> HertzFit:
    """Fit the tip law F = c E δⁿ with a free contact height to one approach.

    Parameters
    ----------
    height, force_corr : ndarray
        Approach height [m] (decreasing towards the sample, JPK convention) and
        baseline-corrected force [N], in recording order.
    spring_constant : float
        Lever spring constant [N/m] (the deflection correction δ = (h_c − h) − F/k).
    law : ContactLaw
        The tip's law (:func:`tip_law`); not the column.
    i_start : int
        First sample of the fit range (the end of the baseline window).

    Returns
    -------
    HertzFit

    Raises
    ------
    ValueError
        A column law, arrays of different length, fewer than 3 samples in the fit range,
        or a non-positive spring constant.
    """
    if law.is_column:
        raise ValueError("the column contact has no tip: no Hertz/Sneddon fit (MODEL.md §10)")
    h = np.asarray(height, dtype=float)
    f = np.asarray(force_corr, dtype=float)
    k = float(spring_constant)
    if h.shape != f.shape or h.ndim != 1 or h.size - i_start < 3:
        raise ValueError("fit_approach needs equal 1-D arrays with >= 3 samples in the fit range")
    if not (np.isfinite(k) and k > 0):
        raise ValueError(f"spring constant {k!r} N/m: expected a positive finite value")
    n = law.exponent
    hf, ff = h[i_start:], f[i_start:]
    h_c, amplitude = _profile_contact(hf, ff, k, n)
    delta = (h_c - hf) - ff / k
    dpos = np.clip(delta, 0.0, None)
    youngs = amplitude / law.prefactor
    fitted = law.prefactor * youngs * dpos**n
    resid = ff - fitted
    # Gauss–Newton covariance of (E, h_c): dF/dE = c δⁿ, dF/dh_c = n c E δⁿ⁻¹ (δ > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        d_hc = np.where(dpos > 0, n * law.prefactor * youngs * dpos ** (n - 1.0), 0.0)
    jac = np.column_stack([law.prefactor * dpos**n, d_hc])
    dof = max(hf.size - 2, 1)
    s2 = float(resid @ resid) / dof
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
        se_e, se_hc = (float(math.sqrt(v)) if v >= 0 else float("nan") for v in np.diag(cov))
    except np.linalg.LinAlgError:
        se_e = se_hc = float("nan")
    contact = delta > 0
    rc = resid[contact]
    return HertzFit(
        shape=law.shape,
        youngs_modulus_Pa=float(youngs),
        youngs_modulus_se_Pa=se_e,
        contact_height_m=float(h_c),
        contact_height_se_m=se_hc,
        fit_range_start_m=float(delta[0]),
        fit_range_end_m=float(delta.max()),
        r2=ac.r_squared(ff, fitted),
        residual_rms_N=float(np.sqrt(np.mean(rc**2))) if rc.size else float("nan"),
        runs_z=runs_test_z(rc),
        lag1=lag1_autocorrelation(rc),
        systematic_N=_block_rms(rc),
        n_contact=int(contact.sum()),
        indentation_m=delta,
        force_N=ff,
        fitted_N=fitted,
    )
