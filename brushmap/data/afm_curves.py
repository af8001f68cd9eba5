"""Processing of single measured AFM force curves into quasi-static features.

Pure numerical functions on NumPy arrays (no file IO); :mod:`brushmap.data.measured`
applies them to curves read with ``afmformats``. All quantities are SI (N, m, s).

Conventions
-----------
* ``height`` is the tip-side height that the instrument records; it *decreases* while
  the tip approaches the sample (JPK convention). Indentation is counted positive into
  the sample.
* Forces are baseline corrected: the baseline force (a straight line in height, fitted
  far from the surface, or the mean of a constant-height pre-approach segment) is
  subtracted, so the free cantilever reads 0 N.

Contact point
-------------
*Contact test by deviation from baseline, contact height by a Hertz fit.* The baseline
noise ``sigma`` is the standard deviation of the baseline residual. A curve whose
end-of-approach force (mean of the last samples) stays within ``n_sigma * sigma``
(default 5 sigma) of the baseline has no contact (``qc_flag = "no_contact"``).
Otherwise the contact height ``h_c`` is the free parameter of a paraboloidal Hertz fit
``F = A max(delta, 0)^(3/2)``, ``delta = (h_c - h) - F / k``, to the approach after the
baseline window (the usual AFM practice, e.g. nanite). Walking back from a threshold
crossing to the baseline was tried and rejected: the real cell curves show a
long, weak foot (10-60 pN over ~0.6 um) before the steep rise, which moved that
estimate by about a micrometre; the Hertz fit puts the contact at the start of the
steep rise.

Relaxation in the hold (paper Eqs. 17-18)
-----------------------------------------
At constant height the paper's closed form (Eq. 17 with Eq. 15b) gives the interaction
force ``F_s(t) = 6 E I a1 [a2 exp(-beta t) + a3]``, i.e.

    F(t) = F_inf + (F_0 - F_inf) exp(-beta t),

with ``beta`` of Eq. 18. :func:`fit_exponential_decay` fits this three-parameter form to
the hold segment (time measured from the first hold sample, so ``F_0 = F(0+)``) by
variable projection: for each rate the two amplitudes follow from linear least squares,
and the rate is found by a bounded one-dimensional search in ``log(beta)``.

SLS comparison (decision)
-------------------------
At constant height *any* linear viscoelastic solid with one relaxation time, the SLS
included, relaxes mono-exponentially: a free SLS fit to the hold alone is the same
three-parameter family as Eq. 17 and would return the same R^2, which says nothing.
:func:`fit_sls_history` therefore fits the paper's reduced (no brush) model the way a
plain SLS is used on such data: a linear spring-dashpot (SLS) contact with the
cantilever compliance ignored, driven by the *measured* loading history, i.e.

    F(t) = int_0^t G(t - s) d delta(s),   G(t) = k_inf + (k_0 - k_inf) exp(-alpha t),

with ``delta = h_contact - h`` (height travel past the contact point) over the approach
*and* the hold, ``k_0 >= k_inf >= 0``. The same three parameters must explain the
loading ramp and the decay, whereas the Eq. 17 fit describes the hold alone with its
rate ``beta`` free (in the paper ``beta`` differs from the SLS rate ``alpha`` through the
cantilever and brush stiffnesses, Eq. 18). Both R^2 are evaluated on the hold samples
only, so they are comparable; because the SLS hold response is a member of the Eq. 17
family, ``relax_sls_fit_r2 <= relax_fit_r2`` up to the optimiser tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar, nnls
from scipy.signal import lfilter

__all__ = [
    "Baseline",
    "DecayFit",
    "baseline_from_approach",
    "baseline_from_pause",
    "contact_point_index",
    "exponential_decay",
    "fit_exponential_decay",
    "fit_sls_history",
    "force_at_indentation",
    "in_contact",
    "indentation",
    "r_squared",
]

#: Minimum number of samples for a baseline, a contact region or a hold fit.
MIN_POINTS = 10


@dataclass(frozen=True)
class Baseline:
    """Straight-line baseline ``F_base(h) = offset + slope * h`` and its noise.

    Attributes
    ----------
    offset : float
        Force at ``h = 0`` [N].
    slope : float
        Force per height [N/m] (0 for a constant baseline).
    sigma : float
        Standard deviation of the baseline residual [N].
    """

    offset: float
    slope: float
    sigma: float

    def __call__(self, height: np.ndarray) -> np.ndarray:
        """Baseline force at ``height`` [N]."""
        return self.offset + self.slope * np.asarray(height, dtype=float)


@dataclass(frozen=True)
class DecayFit:
    """Result of fitting ``F(t) = F_inf + (F_0 - F_inf) exp(-beta t)`` (Eq. 17).

    Attributes
    ----------
    force_initial : float
        ``F(0+)`` [N].
    force_final : float
        ``F(inf)`` [N].
    rate : float
        ``beta`` [1/s].
    r2 : float
        Coefficient of determination on the fitted samples.
    ok : bool
        False if the rate ran into a search bound or the result is not finite.
    """

    force_initial: float
    force_final: float
    rate: float
    r2: float
    ok: bool


def baseline_from_approach(
    height: np.ndarray, force: np.ndarray, fraction: float = 0.3
) -> Baseline:
    """Fit a straight baseline to the first ``fraction`` of the approach.

    Parameters
    ----------
    height, force : ndarray
        Approach segment, in recording order (far from the surface first) [m], [N].
    fraction : float
        Share of the approach samples (from its start) used for the fit.

    Returns
    -------
    Baseline
        Line in height and the residual standard deviation.
    """
    n = max(int(round(fraction * height.size)), min(MIN_POINTS, height.size))
    h, f = height[:n], force[:n]
    if np.ptp(h) > 0:
        slope, offset = np.polyfit(h, f, 1)
    else:
        slope, offset = 0.0, float(np.mean(f))
    resid = f - (offset + slope * h)
    return Baseline(float(offset), float(slope), float(np.std(resid)))


def baseline_from_pause(force: np.ndarray) -> Baseline:
    """Constant baseline from a constant-height segment before the approach.

    Parameters
    ----------
    force : ndarray
        Force of the pre-approach pause [N].

    Returns
    -------
    Baseline
        Mean force (slope 0) and its standard deviation.
    """
    return Baseline(float(np.mean(force)), 0.0, float(np.std(force)))


def in_contact(force_corr: np.ndarray, sigma: float, n_sigma: float = 5.0) -> bool:
    """Whether the end of the approach is above the baseline noise band.

    Parameters
    ----------
    force_corr : ndarray
        Baseline-corrected approach force [N].
    sigma : float
        Baseline noise [N].
    n_sigma : float
        Width of the noise band in units of ``sigma``.

    Returns
    -------
    bool
        True if the mean of the last samples (1 % of the approach, at least 5)
        exceeds ``n_sigma * sigma``.
    """
    n_end = max(5, force_corr.size // 100)
    return bool(np.mean(force_corr[-n_end:]) > n_sigma * sigma)


def contact_point_index(
    height: np.ndarray,
    force_corr: np.ndarray,
    spring_constant: float,
    i_start: int = 0,
    exponent: float = 1.5,
    n_grid: int = 128,
) -> int:
    """Index of the contact point: free contact height of a Hertz fit to the approach.

    Fits ``F = A * max(delta, 0) ** exponent`` with
    ``delta = (h_c - h) - F / k`` (deflection-corrected indentation; paraboloidal
    Hertz contact for ``exponent = 1.5``) to the baseline-corrected approach from
    ``i_start`` on. ``A >= 0`` follows from linear least squares for each ``h_c``;
    ``h_c`` is found on a grid over the recorded heights and refined by a bounded
    scalar search.

    Parameters
    ----------
    height, force_corr : ndarray
        Approach height [m] and baseline-corrected force [N].
    spring_constant : float
        Cantilever spring constant [N/m]; a non-finite value ignores the deflection.
    i_start : int
        First sample of the fit (the end of the baseline window).
    exponent : float
        Power of the contact law.
    n_grid : int
        Points of the initial grid in ``h_c``.

    Returns
    -------
    int
        First approach index at or past the fitted contact height.
    """
    h, f = height[i_start:], force_corr[i_start:]
    k = spring_constant if np.isfinite(spring_constant) and spring_constant > 0 else np.inf
    deflection = f / k

    def sse(h_c: float) -> float:
        d = np.clip(h_c - h - deflection, 0.0, None) ** exponent
        den = float(d @ d)
        amp = max(float(d @ f) / den, 0.0) if den > 0 else 0.0
        r = f - amp * d
        return float(r @ r)

    grid = np.linspace(float(h.min()), float(h.max()), n_grid)
    j = int(np.argmin([sse(g) for g in grid]))
    res = minimize_scalar(
        sse, bounds=(grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]), method="bounded"
    )
    h_c = float(res.x) if res.fun <= sse(grid[j]) else float(grid[j])
    past = np.flatnonzero(h <= h_c)
    return i_start + (int(past[0]) if past.size else h.size - 1)


def indentation(
    height: np.ndarray, force_corr: np.ndarray, i_contact: int, spring_constant: float
) -> np.ndarray:
    """Indentation of the sample, corrected for the cantilever deflection.

    ``delta = (h_c - h) - (F - F_c) / k``: height travel past the contact point minus
    the extra bending of the cantilever (deflection ``F / k``, the optical-lever reading
    of Eq. 14's force).

    Parameters
    ----------
    height, force_corr : ndarray
        Height [m] and baseline-corrected force [N] of the segment.
    i_contact : int
        Contact-point index (into the approach).
    spring_constant : float
        Cantilever spring constant [N/m].

    Returns
    -------
    ndarray
        Indentation [m], positive into the sample.
    """
    return (height[i_contact] - height) - (force_corr - force_corr[i_contact]) / spring_constant


def force_at_indentation(delta: np.ndarray, force_corr: np.ndarray, target: float) -> float:
    """Force where the indentation first reaches ``target`` (linear interpolation).

    Parameters
    ----------
    delta, force_corr : ndarray
        Indentation [m] and force [N] from the contact point onwards.
    target : float
        Indentation [m].

    Returns
    -------
    float
        Force [N], NaN if ``target`` is never reached.
    """
    above = np.flatnonzero(delta >= target)
    if above.size == 0:
        return float("nan")
    j = int(above[0])
    if j == 0:
        return float(force_corr[0])
    d0, d1 = delta[j - 1], delta[j]
    w = (target - d0) / (d1 - d0) if d1 != d0 else 1.0
    return float(force_corr[j - 1] + w * (force_corr[j] - force_corr[j - 1]))


def r_squared(y: np.ndarray, y_fit: np.ndarray) -> float:
    """Coefficient of determination ``1 - SS_res / SS_tot``."""
    ss_tot = float(np.sum((y - np.mean(y)) ** 2))
    if ss_tot == 0.0:
        return float("nan")
    return 1.0 - float(np.sum((y - y_fit) ** 2)) / ss_tot


def exponential_decay(
    t: np.ndarray, force_initial: float, force_final: float, rate: float
) -> np.ndarray:
    """Closed-form relaxation force at constant height (Eqs. 17-18).

    ``F(t) = F_inf + (F_0 - F_inf) exp(-beta t)``, the force form of
    ``F_s = 6 E I a1 [a2 exp(-beta t) + a3]`` with ``F_0 = 6EI a1 (a2 + a3)`` and
    ``F_inf = 6EI a1 a3``.

    Parameters
    ----------
    t : ndarray
        Time since the start of the hold [s].
    force_initial, force_final : float
        ``F(0+)`` and ``F(inf)`` [N].
    rate : float
        ``beta`` [1/s].

    Returns
    -------
    ndarray
        Force [N].
    """
    return force_final + (force_initial - force_final) * np.exp(-rate * np.asarray(t))


def _decay_amplitudes(t: np.ndarray, force: np.ndarray, rate: float) -> tuple[float, float, float]:
    """Least-squares ``(F_inf, F_0 - F_inf)`` for a fixed rate, and the residual SS."""
    design = np.column_stack([np.ones_like(t), np.exp(-rate * t)])
    coef, *_ = np.linalg.lstsq(design, force, rcond=None)
    sse = float(np.sum((force - design @ coef) ** 2))
    return float(coef[0]), float(coef[1]), sse


def _log_search(sse_of_rate, lo: float, hi: float, n_grid: int = 41) -> tuple[float, bool]:
    """Minimise ``sse_of_rate`` over ``log(rate)`` in ``[lo, hi]``; grid then Brent.

    Returns the rate and whether it lies strictly inside the bounds.
    """
    grid = np.linspace(np.log(lo), np.log(hi), n_grid)
    sse = np.array([sse_of_rate(np.exp(g)) for g in grid])
    k = int(np.nanargmin(sse))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, n_grid - 1)]
    res = minimize_scalar(
        lambda g: sse_of_rate(np.exp(g)), bounds=(a, b), method="bounded", options={"xatol": 1e-6}
    )
    log_rate = float(res.x) if res.fun <= sse[k] else float(grid[k])
    step = grid[1] - grid[0]
    interior = grid[0] + 0.5 * step < log_rate < grid[-1] - 0.5 * step
    return float(np.exp(log_rate)), interior


def fit_exponential_decay(t: np.ndarray, force: np.ndarray) -> DecayFit:
    """Fit the constant-height relaxation closed form (Eqs. 17-18) to a hold segment.

    Variable projection: for each ``beta`` the amplitudes follow from linear least
    squares; ``beta`` is searched in ``log`` between ``0.01 / T`` and ``1 / dt``
    (``T`` hold duration, ``dt`` median sample spacing).

    Parameters
    ----------
    t : ndarray
        Time since the start of the hold [s] (``t[0]`` is ``0+``).
    force : ndarray
        Baseline-corrected force in the hold [N].

    Returns
    -------
    DecayFit
        ``F(0+)``, ``F(inf)``, ``beta``, R^2 and whether the fit is usable.
    """
    t = np.asarray(t, dtype=float)
    force = np.asarray(force, dtype=float)
    duration = float(t[-1] - t[0])
    dt = float(np.median(np.diff(t)))
    rate, interior = _log_search(
        lambda r: _decay_amplitudes(t, force, r)[2], 0.01 / duration, 1.0 / dt
    )
    f_inf, amp, _ = _decay_amplitudes(t, force, rate)
    f_fit = exponential_decay(t, f_inf + amp, f_inf, rate)
    r2 = r_squared(force, f_fit)
    ok = interior and bool(np.isfinite([f_inf, amp, rate, r2]).all())
    return DecayFit(f_inf + amp, f_inf, rate, r2, ok)


def _exp_history(t: np.ndarray, x: np.ndarray, rate: float) -> np.ndarray:
    """``q_n = sum_{j<=n} exp(-rate (t_n - t_j)) (x_j - x_{j-1})`` (hereditary integral).

    Exact for a piecewise-constant increment at the sample times; evaluated with a
    first-order recursive filter over runs of equal sample spacing.
    """
    dx = np.diff(x, prepend=x[0])
    dt = np.diff(t, prepend=t[0])
    breaks = np.flatnonzero(~np.isclose(dt[1:], dt[:-1], rtol=1e-6, atol=0.0)) + 1
    q = np.empty_like(x, dtype=float)
    q_prev = 0.0
    for start, stop in zip(np.r_[0, breaks], np.r_[breaks, x.size], strict=True):
        # The first sample of a run may follow a different spacing: step it alone.
        q[start] = np.exp(-rate * dt[start]) * q_prev + dx[start]
        if stop - start > 1:
            a = np.exp(-rate * dt[start + 1])
            q[start + 1 : stop], _ = lfilter(
                [1.0], [1.0, -a], dx[start + 1 : stop], zi=np.array([a * q[start]])
            )
        q_prev = q[stop - 1]
    return q


def fit_sls_history(
    t: np.ndarray, travel: np.ndarray, force: np.ndarray, hold: np.ndarray
) -> float:
    """R^2 on the hold of an SLS contact driven by the measured loading history.

    The reduced (no brush) model of the paper's comparison: an SLS relaxation
    function ``G(t) = k_inf + (k_0 - k_inf) exp(-alpha t)`` (Eq. 3 with a contact
    stiffness in place of the modulus), cantilever compliance ignored, so that
    ``F(t) = k_inf travel(t) + (k_0 - k_inf) int exp(-alpha (t - s)) d travel(s)``.
    ``k_inf, k_0 - k_inf >= 0`` by non-negative least squares for each ``alpha``;
    ``alpha`` by a bounded search in ``log``. See the module docstring for why the
    loading ramp is part of the fit.

    Parameters
    ----------
    t : ndarray
        Time [s] from the contact point over approach and hold.
    travel : ndarray
        Height travel past the contact point, ``h_c - h`` [m], clipped at 0.
    force : ndarray
        Baseline-corrected force [N].
    hold : ndarray of bool
        Which samples belong to the hold; R^2 is computed on them.

    Returns
    -------
    float
        R^2 on the hold samples (NaN if the data cannot constrain the fit).
    """
    t = np.asarray(t, dtype=float) - float(t[0])
    scale = float(np.max(np.abs(force))) or 1.0
    f = force / scale

    def solve(rate: float) -> tuple[np.ndarray, float]:
        design = np.column_stack([travel, _exp_history(t, travel, rate)])
        norm = np.max(np.abs(design), axis=0)
        norm[norm == 0] = 1.0
        coef, _ = nnls(design / norm, f)
        return (design / norm) @ coef, float(np.sum((f - (design / norm) @ coef) ** 2))

    dt = float(np.median(np.diff(t)))
    rate, _ = _log_search(lambda r: solve(r)[1], 0.01 / float(t[-1]), 1.0 / dt)
    f_fit, _ = solve(rate)
    return r_squared(force[hold], scale * f_fit[hold])
