"""Processing of single measured AFM force curves into quasi-static features.

Pure numerical functions on NumPy arrays; :mod:`brushmap.data.measured` applies them
to curves read with ``afmformats``. The one exception is :func:`curve_ratings`, which
reads a file through nanite to rate its curves. All quantities are SI (N, m, s).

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

Ours or nanite's (compared; decision: ours for the contact point and the Hertz fit)
----------------------------------------------------------------------------------
nanite 4.2 (default preprocessing ``compute_tip_position``, ``correct_force_offset``,
``correct_tip_offset`` by deviation from baseline, ``correct_split_approach_retract``;
model ``hertz_para``, R = 10 um, nu = 0.5) against :func:`baseline_from_approach`
(first 30 %) + :func:`fit_hertz_contact` on the shared files; contact heights in the
same tip-position coordinates ``h + F/k``, ``E`` from ours as
``3 A (1 - nu^2) / (4 sqrt(R))``, forces from the data at each method's indentation
(``tests/data/test_afm_curves.py``; timings ``python benchmarks/bench_contact.py``):

* ``fmt-jpk-fd_spot3-0192``: contact heights 0.1 nm apart, E 15.3 kPa both, force at
  50 / 100 nm of indentation 996 / 2789 pN (ours) vs 1002 / 2795 pN - the same job.
* 2x2 map (cells with the long weak foot): contact heights 4-33 nm apart (ours higher
  in 3 of 4),
  E 1.7-5.5 kPa (ours) vs 2.1-7.3 kPa, force at 50 nm 210-358 pN vs 308-467 pN: on
  these curves the contact point itself is uncertain by tens of nm.
* QI curves (``.jpk-qi-data``, 300-sample approaches with a tilted baseline and the
  contact in the last ~30 nm): nanite puts the contact 405-544 nm out into the
  baseline and returns E = 12-24 Pa with ``success = True``, silently wrong; ours
  puts it at the steep rise (E 1.4-3.6 kPa). nanite's ``fit_line_polynomial`` and
  ``fit_constant_line`` contact points with slope correction do no better (379-463 nm
  out). (Our contact *test* flags these four curves ``no_contact``: their end force is
  4.3-4.8 sigma against the 5 sigma rule.)
* The bad-quality curve: both Hertz fits are meaningless (E ~ 0.01 Pa); ours flags it
  ``no_contact``, nanite has no contact test (it always fits) but rates it 0.57 of 10.
* Stress-relaxation curves: ``nanite.load_group`` skips them (force-distance only);
  read through afmformats with nanite's ``Indentation`` class and fitted on the
  approach segment, nanite puts the contact 0.5-0.6 um into the approach, while the force
  rises from the first approach sample (:func:`contact_at_start`); ours puts it at
  the start.
* Time per curve (baseline or preprocessing + fit, median of 5, one run on the shared
  machine): ours 1.5-48 ms, nanite 38-92 ms (2-34x, median 6x); nanite's rating adds
  1.4-46 ms per curve after a one-off 0.4 s training of its regressor.

nanite does not do the job at least as well (it fails silently on the QI curves, has
no no-contact decision, no relaxation-curve support, and is several times slower), so the
contact point and Hertz fit stay ours; where both apply they agree (test tolerances:
2 nm and 2 % on spot3, 50 nm on the map). nanite's **curve rating** is used
(:func:`curve_ratings`; map and spot3 2.7-3.8, the bad curve 0.57, the QI curves 0 -
its zef18 training set holds tissue-section curves, not QI or relaxation data).

Relaxation in the hold (paper Eqs. 17-18)
-----------------------------------------
At constant height the paper's closed form (Eq. 17 with Eq. 15b) gives the interaction
force ``F_s(t) = 6 E I a1 [a2 exp(-beta t) + a3]``, i.e.

    F(t) = F_inf + (F_0 - F_inf) exp(-beta t),

with ``beta`` of Eq. 18. :func:`fit_exponential_decay` fits this three-parameter form to
the hold segment (time measured from the first hold sample, so ``F_0 = F(0+)``) by
variable projection: for each rate the two amplitudes follow from linear least squares,
and the rate is found by a bounded one-dimensional search in ``log(beta)``.

Model comparison
----------------
The SLS, two-stage-brush and two-relaxation-time models fitted to the whole loading
history (cantilever included) and their comparison are in
:mod:`brushmap.data.relaxation_models`. (A free SLS fitted to the hold alone is the
same three-parameter family as Eq. 17, so it says nothing beyond it.)

Contact at the start of the approach
------------------------------------
:func:`contact_at_start` tells a curve whose force already rises at the start of the
approach (no baseline before contact). Rule: a straight line fitted to the first
``window`` share (10 %) of the approach, force against height travel, rises across
the window by more than ``n_sigma`` (5) times the sd of its residual **and** its slope
is at least ``min_slope_ratio`` (0.2) of the mean slope of the whole approach (a
baseline tilt, e.g. virtual deflection, is significant but far flatter than the
contact). Measured on the shared files: the six stress-relaxation curves rise by
50-64 sigma across the window with 0.74-0.83 of the mean slope (all True; their
retract detaches near 141 um, below the 146.4 um the approach starts from, and
the approach starts 100-125 nN above the detached level); the force-distance curves
(2x2 map, spot3, the bad curve, QI, and the creep curve) rise by at most 1.7 sigma
(all False).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar

__all__ = [
    "Baseline",
    "DecayFit",
    "baseline_from_approach",
    "baseline_from_pause",
    "contact_at_start",
    "curve_ratings",
    "contact_point_index",
    "HertzContact",
    "exponential_decay",
    "fit_exponential_decay",
    "fit_hertz_contact",
    "force_at_indentation",
    "in_contact",
    "indentation",
    "has_spikes",
    "r_squared",
    "spike_scores",
]

#: Minimum number of samples for a baseline, a contact region or a hold fit.
MIN_POINTS = 10
#: A sample whose :func:`spike_scores` exceeds this is an isolated spike (``qc_flag``
#: ``spikes``). Measured (``benchmarks/bench_spikes.py``): the largest score of any
#: sample of the 12 shared files' clean curves is 9.4 (force of sr_oocyte_cell1-0003;
#: heights ≤ 2.1); the weakest deflection-byte-flip case of ``tests/fuzz_afm.py`` (seeds
#: 0-1) scores 256. 50 lies 5x above the one and 5x below the other.
SPIKE_SCORE_LIMIT = 50.0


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


def spike_scores(x: np.ndarray, segment: np.ndarray | None = None) -> np.ndarray:
    """Isolated-spike score of every sample of a recorded channel, by segment.

    Sample i (inside its segment) is a spike candidate when it lies on the same side of
    both neighbours; its score is ``min(|x_i - x_(i-1)|, |x_i - x_(i+1)|) / s`` with
    ``s`` the segment's robust noise of the second differences, ``1.4826 MAD(Δ²x)``,
    floored at the smallest non-zero step ``|Δx|`` (one digitiser step: a quantised
    smooth channel has MAD 0). A single corrupted sample of amplitude A scores ≈ A/s on
    both sides; a step (snap-in, adhesion rupture), a kink (the contact point) or a
    smooth turn (a modulation's crest) is large on at most one side, or small against
    the second differences of its own segment. Segment ends score 0; a non-finite
    sample scores ``inf``.

    Parameters
    ----------
    x : ndarray
        One channel of a curve (force [N], height [m], ...).
    segment : ndarray of int, optional
        Segment number of every sample (afmformats convention); None: one segment.

    Returns
    -------
    ndarray
        Scores (dimensionless), the shape of ``x``.
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    seg = np.zeros(n, dtype=np.int64) if segment is None else np.asarray(segment)
    score = np.zeros(n)
    bad = ~np.isfinite(x)
    score[bad] = np.inf
    if n < 3:
        return score
    xf = np.where(bad, 0.0, x)
    a = xf[1:-1] - xf[:-2]
    b = xf[1:-1] - xf[2:]
    inner = (seg[1:-1] == seg[:-2]) & (seg[1:-1] == seg[2:])
    inner &= ~(bad[1:-1] | bad[:-2] | bad[2:])
    same_side = (a * b) > 0
    m = np.minimum(np.abs(a), np.abs(b))
    d2 = -(a + b)  # x[i+1] - 2 x[i] + x[i-1]
    step = np.abs(np.diff(xf))
    for s_id in np.unique(seg):
        sel = inner & (seg[1:-1] == s_id)
        if not sel.any():
            continue
        d = d2[sel]
        mad = 1.4826 * float(np.median(np.abs(d - np.median(d))))
        st = step[(seg[1:] == s_id) & (seg[:-1] == s_id) & ~bad[1:] & ~bad[:-1]]
        nz = st[st > 0]
        floor = float(nz.min()) if nz.size else 0.0
        scale = max(mad, floor)
        hit = sel & same_side
        if scale > 0:
            score[1:-1][hit] = m[hit] / scale
    return score


def has_spikes(x: np.ndarray, segment: np.ndarray | None = None) -> bool:
    """True if a sample of ``x`` scores above :data:`SPIKE_SCORE_LIMIT` (see
    :func:`spike_scores`) or is not finite."""
    return bool(np.any(spike_scores(x, segment) > SPIKE_SCORE_LIMIT))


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


def contact_at_start(
    height: np.ndarray,
    force: np.ndarray,
    window: float = 0.1,
    n_sigma: float = 5.0,
    min_slope_ratio: float = 0.2,
) -> bool:
    """Whether the approach is in contact from its first samples (no baseline).

    Rule (module docstring): a line fitted to the first ``window`` share of the
    approach (force against height travel ``h[0] - h``, at least 10 samples) rises
    across the window by more than ``n_sigma`` times its residual sd, and its slope
    is at least ``min_slope_ratio`` times the mean slope ``(F[-1] - F[0]) / travel``
    of the whole approach.

    Parameters
    ----------
    height, force : ndarray
        Approach segment in recording order [m], [N] (any baseline offset; the rule
        uses differences only).
    window : float
        Share of the approach (from its start) that would be baseline.
    n_sigma : float
        Significance of the rise in units of the window's residual sd.
    min_slope_ratio : float
        Smallest ratio of the window slope to the mean approach slope.

    Returns
    -------
    bool

    Raises
    ------
    ValueError
        If the approach holds fewer than 20 samples, its arrays differ in length or
        are not finite, or the height does not decrease over the approach.
    """
    h = np.asarray(height, dtype=float)
    f = np.asarray(force, dtype=float)
    if h.shape != f.shape or h.ndim != 1 or h.size < 2 * MIN_POINTS:
        raise ValueError(
            f"contact_at_start needs two equal 1-D arrays of >= {2 * MIN_POINTS} samples"
        )
    if not (np.isfinite(h).all() and np.isfinite(f).all()):
        raise ValueError("contact_at_start: non-finite height or force")
    travel = h[0] - h
    if not travel[-1] > 0:
        raise ValueError("contact_at_start: the height does not decrease over the approach")
    n = max(MIN_POINTS, int(round(window * h.size)))
    tw, fw = travel[:n], f[:n]
    if np.ptp(tw) == 0:
        return False
    slope, offset = np.polyfit(tw, fw, 1)
    sigma = float(np.std(fw - (offset + slope * tw)))
    rise = float(slope * np.ptp(tw))
    mean_slope = float((f[-1] - f[0]) / travel[-1])
    significant = rise > n_sigma * sigma if sigma > 0 else rise > 0
    return bool(significant and mean_slope > 0 and slope >= min_slope_ratio * mean_slope)


@dataclass(frozen=True)
class HertzContact:
    """Result of the Hertz contact fit :func:`fit_hertz_contact`.

    Attributes
    ----------
    height_m : float
        Fitted contact height ``h_c`` [m] (tip-position coordinates: ``h + F/k``).
    amplitude : float
        ``A`` of ``F = A delta^exponent`` [N / m^exponent]; for a paraboloid
        ``A = (4/3) E / (1 - nu^2) sqrt(R)``.
    index : int
        First approach index at or past ``h_c``.
    """

    height_m: float
    amplitude: float
    index: int


def fit_hertz_contact(
    height: np.ndarray,
    force_corr: np.ndarray,
    spring_constant: float,
    i_start: int = 0,
    exponent: float = 1.5,
    n_grid: int = 128,
    xatol: float | None = None,
) -> HertzContact:
    """Hertz fit with a free contact height to the approach.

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
    xatol : float, optional
        Absolute tolerance [m] of the refinement. ``None`` keeps scipy's default
        (1e-5 m), which is wider than the grid step, so the refinement stops at its first
        trial point and ``h_c`` is off the least-squares optimum by up to about a grid
        step (measured: 4.8 nm on a 2 um approach with 128 points). The contact point of
        the quasi-static channels keeps it (their stored values); the Hertz fit of
        :mod:`brushmap.data.hertz_fit` profiles h_c with a 1 pm tolerance.

    Returns
    -------
    HertzContact
    """
    h, f = height[i_start:], force_corr[i_start:]
    k = spring_constant if np.isfinite(spring_constant) and spring_constant > 0 else np.inf
    deflection = f / k

    def solve(h_c: float) -> tuple[float, float]:
        d = np.clip(h_c - h - deflection, 0.0, None) ** exponent
        den = float(d @ d)
        amp = max(float(d @ f) / den, 0.0) if den > 0 else 0.0
        r = f - amp * d
        return float(r @ r), amp

    grid = np.linspace(float(h.min()), float(h.max()), n_grid)
    j = int(np.argmin([solve(g)[0] for g in grid]))
    res = minimize_scalar(
        lambda g: solve(g)[0],
        bounds=(grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]),
        method="bounded",
        **({} if xatol is None else {"options": {"xatol": xatol}}),
    )
    h_c = float(res.x) if res.fun <= solve(grid[j])[0] else float(grid[j])
    past = np.flatnonzero(h <= h_c)
    index = i_start + (int(past[0]) if past.size else h.size - 1)
    return HertzContact(h_c, solve(h_c)[1], index)


def contact_point_index(
    height: np.ndarray,
    force_corr: np.ndarray,
    spring_constant: float,
    i_start: int = 0,
    exponent: float = 1.5,
    n_grid: int = 128,
) -> int:
    """Index of the contact point: :func:`fit_hertz_contact` ``.index``."""
    return fit_hertz_contact(height, force_corr, spring_constant, i_start, exponent, n_grid).index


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

    The forward model's :func:`brushmap.forward.curve_features.force_at_indentation`
    (one featurisation for simulated and measured curves, MODEL.md §6) for one curve.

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
    from brushmap.forward.curve_features import force_at_indentation as _fai

    force, reached = _fai(delta, force_corr, target)
    return float(force) if bool(reached) else float("nan")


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


#: nanite preprocessing used before its Hertz fit and rating (nanite's documented default).
NANITE_PREPROCESSING = (
    "compute_tip_position",
    "correct_force_offset",
    "correct_tip_offset",
    "correct_split_approach_retract",
)


@functools.lru_cache(maxsize=4)
def _nanite_rater(regressor: str, training_set: str):
    """nanite rater (trains its regressor on the training set once per process, ~0.4 s)."""
    from nanite.rate import get_rater

    return get_rater(regressor, training_set)


def curve_ratings(
    path: str | Path, regressor: str = "Extra Trees", training_set: str = "zef18"
) -> dict[int, float]:
    """nanite's quality rating of every force-distance curve in ``path``.

    Each curve gets nanite's default preprocessing (:data:`NANITE_PREPROCESSING`), a
    paraboloidal Hertz fit and :meth:`nanite.Indentation.rate_quality`'s regressor
    (0 worst .. 10 best). Curves of other modalities (relaxation, creep) are not rated.

    Parameters
    ----------
    path : str or Path
        AFM file.
    regressor, training_set : str
        nanite rater (default: Extra Trees on nanite's zef18 set).

    Returns
    -------
    dict
        Rating by curve index (afmformats ``enum``); NaN where nanite cannot rate
        (its features are NaN, it returns -1) or the fit raises.
    """
    import warnings

    import nanite

    rater = _nanite_rater(regressor, training_set)
    out: dict[int, float] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # nanite / lmfit warnings on poor curves
        for idnt in nanite.load_group(Path(path)):
            try:
                idnt.apply_preprocessing(list(NANITE_PREPROCESSING))
                idnt.fit_model(model_key="hertz_para")
                rating = float(rater.rate(datasets=[idnt])[0])
            except (ValueError, TypeError, ArithmeticError, IndexError, KeyError):
                rating = float("nan")
            out[int(idnt.enum)] = rating if 0.0 <= rating <= 10.0 else float("nan")
    return out
