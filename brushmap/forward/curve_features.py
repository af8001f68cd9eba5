"""Featurisation of force curves: one code for simulated and measured curves (MODEL.md §6, §9).

Pure functions of arrays (no scene, no file format): the forward model's exact route of
the ``segmented`` protocol calls them on its simulated signals, and the data readers call
them on measured curves, so a simulated curve and a measured one are featurised by the
same code (issue 13 §1).

Signal conventions (the reader converts a file's channels to them)
------------------------------------------------------------------
``height_m``
    the height of the cantilever's fixed end, positive *away* from the sample, as JPK's
    ``height (measured)`` records it and as MODEL.md §4 writes the dithering
    w(0, t) = A sin 2πft (positive w points away from the cell): the phase of a
    modulation is taken against it (MODEL.md §6). (The forward model's segmented route
    works with the travel *toward* the sample, H = −w₀, and passes −H.)
``deflection_m``
    bending deflection of the cantilever, positive when the sample pushes the tip away
    (``force = k · deflection``).
``indentation_m``
    travel toward the sample past the contact − deflection (the cell deformation Δd of
    MODEL.md §4).

Functions
---------
:func:`force_at_indentation`
    ``qs_force_N``: the force at the first crossing of a target indentation, linearly
    interpolated between the two samples around it (MODEL.md §9: never the trigger).
:func:`modulation_features`
    A lock-in by linear least squares: sin/cos at the modulation frequency plus a
    polynomial drift, fitted to the height and to the deflection over whole periods;
    amplitude, phase against the excitation and their standard errors
    (``hf_amplitude_<f>Hz_m``, ``hf_phase_<f>Hz_rad``).
:func:`relaxation_features`
    ``relax_force_initial_N``, ``relax_force_final_N``, ``relax_rate_per_s``: a
    least-squares single exponential F∞ + (F₀ − F∞)e^{−βt} through the force of a
    constant-height hold (Eqs. 17–18).

Decisions
---------
* **Phase convention** (MODEL.md §6): a component a·sin(2πft + φ). The modulation phase is
  that of the deflection minus that of the height (the excitation is taken from the
  recorded height, not from the set amplitude), wrapped to (−π, π]; it does not depend
  on the time origin.
* **Drift**: the slow force relaxation under the modulation is removed by a polynomial
  of degree ``drift_order`` in time (Legendre basis on the record, for conditioning),
  fitted jointly with the sine. The default, :data:`DEFAULT_DRIFT_ORDER` = 5, is chosen
  from the measured leakage of the slow relaxation into the lock-in: on the 6-frequency
  microrheology protocol (cervical cells, 1 Hz × 10 periods after a 13 nN hold, 57 nm of
  drift) the leak is 12 noise sd at degree 1, 0.28 at degree 3 and 0.006 at degree 5,
  while the variance of the sine coefficients grows by ≤ 4 % at ≥ 10 periods
  (``benchmarks/bench_segmented.py``). The degree is capped at 2·(whole periods) − 1
  (one period: a line; two: a cubic), beyond which the sine is no longer separable from
  the drift (variance × 27 000 at one period and degree 5); ``ModulationFit.drift_order``
  is the degree used.
* **Whole periods**: the fit uses the first ⌊f·T⌋ whole periods of the record
  (T = n·Δt, Δt the median sample interval), all of it when the record is whole periods
  (as every segment of a ``segmented`` scene is): over whole periods the sine is
  orthogonal to the constant and nearly so to the drift.
* **Standard errors** are those of ordinary least squares (residual variance over
  n − p degrees of freedom, delta method for amplitude and phase); the phase error adds
  the height's and the deflection's in quadrature (their residuals are treated as
  independent).
* A curve that never reaches the target indentation gets ``NaN`` *and* ``reached =
  False``; the caller reports it (never a silent NaN). A curve that starts at or beyond
  the target (no crossing observed) counts as not reached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_triangular

FloatArray = NDArray[np.float64]

__all__ = [
    "DEFAULT_DRIFT_ORDER",
    "SIDE_BINS",
    "Demodulation",
    "demodulate",
    "ModulationFit",
    "RelaxationFit",
    "force_at_indentation",
    "lockin_weights",
    "modulation_features",
    "relaxation_features",
    "wrap_phase",
]

#: Degree of the drift polynomial of :func:`modulation_features` (see the module docstring).
DEFAULT_DRIFT_ORDER = 5


def wrap_phase(phi: ArrayLike) -> FloatArray:
    """Wrap to (−π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(phi, dtype=np.float64), 2 * np.pi)


# --------------------------------------------------------------------------- qs force
def force_at_indentation(
    indentation_m: ArrayLike, force_N: ArrayLike, target_m: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Force at the first crossing of ``target_m`` by the indentation (MODEL.md §9).

    Parameters
    ----------
    indentation_m, force_N
        ``(..., n)`` samples of one approach per row (NaN samples never cross; rows may
        be NaN-padded at the end).
    target_m
        Indentation at which the force is read (``[measured] qs_indentation_m``).

    Returns
    -------
    force_N : ndarray ``(...)``
        Linear interpolation between the last sample below the target and the first at
        or above it: F = F₀ + (F₁ − F₀)(δ* − δ₀)/(δ₁ − δ₀). ``NaN`` where not reached.
    reached : ndarray of bool ``(...)``
        False where no sample reaches the target, or where the first sample is already
        at or beyond it (no crossing observed).
    """
    d = np.asarray(indentation_m, dtype=np.float64)
    f = np.asarray(force_N, dtype=np.float64)
    if d.shape != f.shape or d.ndim < 1 or d.shape[-1] < 2:
        raise ValueError(
            f"indentation {d.shape} and force {f.shape} must have the same shape (..., n ≥ 2)"
        )
    if not math.isfinite(target_m):
        raise ValueError(f"target indentation {target_m!r} must be finite")
    with np.errstate(invalid="ignore"):
        above = d >= target_m
    first = np.argmax(above, axis=-1)
    any_above = above.any(axis=-1)
    reached = any_above & (first > 0)
    i1 = np.where(reached, first, 1)
    i0 = i1 - 1
    take = lambda a, i: np.take_along_axis(a, i[..., None], axis=-1)[..., 0]  # noqa: E731
    d0, d1, f0, f1 = take(d, i0), take(d, i1), take(f, i0), take(f, i1)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = (target_m - d0) / (d1 - d0)
        out = f0 + (f1 - f0) * w
    return np.where(reached, out, np.nan), reached


# --------------------------------------------------------------------------- lock-in
@dataclass(frozen=True)
class ModulationFit:
    """Lock-in result per row (arrays of the input's leading shape).

    ``amplitude_m`` and ``phase_rad`` are the deflection component at f, a·sin(2πft + φ)
    against the excitation's A·sin 2πft (MODEL.md §6); ``excitation_amplitude_m`` is A
    as recorded in the height; ``*_se_*`` are standard errors; ``n_periods`` and
    ``n_used`` the whole periods and samples fitted; ``residual_rms_m`` the deflection's
    residual after sine + drift.
    """

    amplitude_m: FloatArray
    phase_rad: FloatArray
    excitation_amplitude_m: FloatArray
    amplitude_se_m: FloatArray
    phase_se_rad: FloatArray
    excitation_amplitude_se_m: FloatArray
    residual_rms_m: FloatArray
    n_periods: int
    n_used: int
    drift_order: int


def _legendre_columns(x: FloatArray, order: int) -> list[FloatArray]:
    """P₀ … P_order at x ∈ [−1, 1] (Bonnet's recurrence)."""
    cols = [np.ones_like(x)]
    if order >= 1:
        cols.append(x.copy())
    for k in range(1, order):
        cols.append(((2 * k + 1) * x * cols[k] - k * cols[k - 1]) / (k + 1))
    return cols[: order + 1]


def _sine_fit(
    X: FloatArray, Q: FloatArray, Rinv: FloatArray, y: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """OLS of rows y (m, n) on X = QR: amplitude, phase, their se, residual rms."""
    coef = (y @ Q) @ Rinv.T  # (m, p)
    res = y - coef @ X.T
    n, p = X.shape
    rss = np.einsum("ij,ij->i", res, res)
    s2 = rss / max(n - p, 1)
    cov = Rinv[:2] @ Rinv[:2].T  # (XᵀX)⁻¹ of the sin/cos block
    a_s, a_c = coef[:, 0], coef[:, 1]
    amp = np.hypot(a_s, a_c)
    phase = np.arctan2(a_c, a_s)
    with np.errstate(invalid="ignore", divide="ignore"):
        gs, gc = a_s / amp, a_c / amp
        var_a = s2 * (gs * gs * cov[0, 0] + 2 * gs * gc * cov[0, 1] + gc * gc * cov[1, 1])
        hs, hc = -a_c / amp**2, a_s / amp**2
        var_p = s2 * (hs * hs * cov[0, 0] + 2 * hs * hc * cov[0, 1] + hc * hc * cov[1, 1])
    return amp, phase, np.sqrt(var_a), np.sqrt(var_p), np.sqrt(rss / n)


def _lockin_design(t: FloatArray, frequency_Hz: float, drift_order: int):
    """Samples kept (whole periods), design matrix X = QR, R⁻¹, periods and drift degree."""
    if not (frequency_Hz > 0 and math.isfinite(frequency_Hz)):
        raise ValueError(f"frequency_Hz = {frequency_Hz!r} must be positive and finite")
    if int(drift_order) != drift_order or drift_order < 0:
        raise ValueError(f"drift_order = {drift_order!r} must be an integer ≥ 0")
    if t.size < 4 or not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
        raise ValueError("t_s must hold at least 4 finite, strictly increasing times")
    dt = float(np.median(np.diff(t)))
    if frequency_Hz >= 0.5 / dt:
        raise ValueError(
            f"frequency {frequency_Hz:g} Hz is at or above the Nyquist frequency {0.5 / dt:g} Hz"
        )
    span = t.size * dt
    periods = int(math.floor(frequency_Hz * span + 1e-6))
    if periods < 1:
        raise ValueError(
            f"the record ({span:.6g} s) holds less than one period of {frequency_Hz:g} Hz"
        )
    keep = (t - t[0]) < periods / frequency_Hz - 0.5 * dt
    tt = t[keep]
    n = tt.size
    order = min(int(drift_order), 2 * periods - 1)
    p = 3 + order
    if n <= p + 1:
        raise ValueError(f"{n} samples over {periods} period(s) cannot fit {p} parameters")
    w = 2 * np.pi * frequency_Hz * (tt - tt[0])
    x = 2.0 * (tt - tt[0]) / (tt[-1] - tt[0]) - 1.0
    X = np.column_stack([np.sin(w), np.cos(w), *_legendre_columns(x, order)])
    Q, R = np.linalg.qr(X)
    return keep, X, Q, np.linalg.inv(R), periods, order


def _lsq(design: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares coefficients of ``y ~ design @ coef`` (all columns of ``y``) and R.

    Householder QR (the designs are well conditioned: sines over whole periods and
    Legendre polynomials on [-1, 1]); much cheaper than an SVD for many right-hand sides.
    """
    q, r = np.linalg.qr(design)
    return solve_triangular(r, q.T @ y), r


#: Whole-period frequency bins on each side of ``f`` that estimate the noise at ``f``.
SIDE_BINS = 4


@dataclass(frozen=True)
class Demodulation:
    """Amplitude and phase at one frequency (arrays over the leading axes of the input).

    Attributes
    ----------
    frequency_Hz : float
        Demodulation frequency.
    n_periods : int
        Whole periods used.
    n_samples : int
        Samples used.
    excitation_amplitude_m, excitation_se_m : ndarray
        Amplitude of the height at ``f`` and its standard error.
    amplitude_m, amplitude_se_m : ndarray
        Amplitude of the deflection at ``f`` and its standard error.
    phase_rad, phase_se_rad : ndarray
        Deflection phase against the excitation, in ``(-pi, pi]``, and its standard error.
    excitation_phase_rad : ndarray
        Phase of the height against ``sin(2 pi f (t - t[0]))``.
    residual_rms_m : ndarray
        Rms of the deflection residual (the per-sample noise).
    amplitude_se_white_m : ndarray
        Least-squares standard error of the deflection amplitude for white noise.
    """

    frequency_Hz: float
    n_periods: int
    n_samples: int
    excitation_amplitude_m: np.ndarray
    excitation_se_m: np.ndarray
    excitation_phase_rad: np.ndarray
    amplitude_m: np.ndarray
    amplitude_se_m: np.ndarray
    phase_rad: np.ndarray
    phase_se_rad: np.ndarray
    residual_rms_m: np.ndarray
    amplitude_se_white_m: np.ndarray
    #: the least-squares fit of the deflection (sine + drift) on the samples used,
    #: shape (..., n_samples): for plots of the fit and its residual
    fitted_deflection_m: np.ndarray | None = None

    @property
    def ratio(self) -> np.ndarray:
        """Complex ratio ``Z_deflection / Z_height``."""
        return self.amplitude_m / self.excitation_amplitude_m * np.exp(1j * self.phase_rad)


def _lsq(design: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares coefficients of ``y ~ design @ coef`` (all columns of ``y``) and R.

    Householder QR (the designs are well conditioned: sines over whole periods and
    Legendre polynomials on [-1, 1]); much cheaper than an SVD for many right-hand sides.
    """
    q, r = np.linalg.qr(design)
    return solve_triangular(r, q.T @ y), r


def _wrap(phi: np.ndarray) -> np.ndarray:
    """Angles wrapped to ``(-pi, pi]``."""
    out = np.angle(np.exp(1j * np.asarray(phi, dtype=float)))
    return np.where(out <= -np.pi, np.pi, out)


def demodulate(
    time_s: np.ndarray,
    height_m: np.ndarray,
    deflection_m: np.ndarray,
    frequency_Hz: float,
    *,
    drift_order: int = DEFAULT_DRIFT_ORDER,
    side_bins: int = SIDE_BINS,
) -> Demodulation:
    """Amplitude and phase of the deflection at ``f`` against the height (MODEL.md §6).

    Linear least squares of ``s sin + c cos`` at ``f`` plus a Legendre drift polynomial,
    over whole periods (see the module docstring for the decisions).

    Parameters
    ----------
    time_s : ndarray, shape (n,)
        Sample times, increasing, equally spaced.
    height_m, deflection_m : ndarray, shape (..., n)
        Excitation (base height, positive away from the sample) and bending deflection
        (positive for a repulsive force); leading axes are independent records (cells,
        pixels) sharing ``time_s``.
    frequency_Hz : float
        Modulation frequency (> 0).
    drift_order : int
        Degree of the drift polynomial (>= 0).
    side_bins : int
        Frequency bins on each side of ``f`` for the noise estimate (>= 1).

    Returns
    -------
    Demodulation

    Raises
    ------
    ValueError
        Non-finite or badly shaped input, a record shorter than one period or with too
        few samples for the fit, a frequency at or above Nyquist, or an excitation whose
        amplitude at ``f`` is below 10x its standard error (no phase reference).
    """
    t = np.asarray(time_s, dtype=float)
    h = np.asarray(height_m, dtype=float)
    d = np.asarray(deflection_m, dtype=float)
    f = float(frequency_Hz)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"time_s must be 1-D with >= 2 samples, got shape {t.shape}")
    if h.shape != d.shape or h.shape[-1:] != t.shape:
        raise ValueError(
            f"height {h.shape} and deflection {d.shape} must share the shape (..., {t.size})"
        )
    if not (np.isfinite(f) and f > 0):
        raise ValueError(f"frequency_Hz must be a positive finite number, got {frequency_Hz!r}")
    if drift_order < 0 or side_bins < 1:
        raise ValueError(
            f"drift_order >= 0 and side_bins >= 1 required, got {drift_order}, {side_bins}"
        )
    for name, arr in (("time_s", t), ("height_m", h), ("deflection_m", d)):
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} holds non-finite values")
    dt = np.diff(t)
    step = float(np.median(dt))
    if not (step > 0 and np.allclose(dt, step, rtol=1e-6, atol=0)):
        raise ValueError("time_s must be increasing and equally spaced")
    periods = f * t.size * step
    m = int(np.floor(periods + 1e-6))
    if m < 1:
        raise ValueError(f"the record ({t.size * step:g} s) is shorter than one period at {f:g} Hz")
    if 2 * f * step >= 1 - 1e-9:
        raise ValueError(f"{f:g} Hz is at or above the Nyquist frequency {0.5 / step:g} Hz")
    n = t.size if periods - m < 1e-6 else int(np.floor(m / (f * step) + 1e-6))
    t, h, d = t[:n] - t[0], h[..., :n], d[..., :n]
    drift_order = min(int(drift_order), 2 * m - 1)  # beyond it the sine is not separable
    n_par = 2 + drift_order + 1
    if n < n_par + 2:
        raise ValueError(f"{n} samples cannot fit {n_par} parameters")
    tau = 2 * t / (n * step) - 1  # [-1, 1) over the whole periods
    w = 2 * np.pi * f
    design = np.column_stack(
        [np.sin(w * t), np.cos(w * t), np.polynomial.legendre.legvander(tau, drift_order)]
    )
    lead = h.shape[:-1]
    y = np.concatenate([h.reshape(-1, n), d.reshape(-1, n)]).T  # (n, 2B)
    coef, r_fac = _lsq(design, y)
    resid = y - design @ coef
    z = coef[0] + 1j * coef[1]
    s_white = np.sqrt(np.sum(resid**2, axis=0) / (n - n_par))
    # noise next to f: projections of the residual on whole-period side bins
    bins = [
        (m + j) * f / m
        for j in (*range(-side_bins, 0), *range(1, side_bins + 1))
        if m + j > 0 and (m + j) % m != 0 and (m + j) * f / m < 0.5 / step
    ]
    if bins:
        side = np.column_stack([g(2 * np.pi * fb * t) for fb in bins for g in (np.sin, np.cos)])
        side_coef, _ = _lsq(side, resid)
        s_q = np.sqrt(np.mean(side_coef**2, axis=0))
    else:  # one period: every neighbouring bin is a harmonic; white-noise error instead
        s_q = s_white * np.sqrt(2.0 / n)
    r_inv = solve_triangular(r_fac, np.eye(n_par))
    cov = r_inv @ r_inv.T  # (X^T X)^-1
    b = y.shape[1] // 2
    zh, zd = z[:b], z[b:]
    amp_h, amp_d = np.abs(zh), np.abs(zd)
    with np.errstate(divide="ignore", invalid="ignore"):
        # white-noise SE of |z| along z's direction
        u = np.stack([coef[0], coef[1]]) / np.abs(z)
        var_dir = np.einsum("ik,ij,jk->k", u, cov[:2, :2], u)
        se_white = s_white * np.sqrt(var_dir)
        phase_se = np.hypot(s_q[b:] / amp_d, s_q[:b] / amp_h)
    weak = ~(amp_h > 0) | (amp_h < 10 * s_q[:b])
    if weak.any():
        raise ValueError(
            f"the height has no component at {f:g} Hz above 10x its noise in "
            f"{int(weak.sum())} of {b} record(s) (zero excitation: no phase reference)"
        )

    def shaped(a: np.ndarray) -> np.ndarray:
        return np.asarray(a, dtype=float).reshape(lead)

    return Demodulation(
        frequency_Hz=f,
        n_periods=m,
        n_samples=n,
        excitation_amplitude_m=shaped(amp_h),
        excitation_se_m=shaped(s_q[:b]),
        excitation_phase_rad=shaped(np.angle(zh)),
        amplitude_m=shaped(amp_d),
        amplitude_se_m=shaped(s_q[b:]),
        phase_rad=shaped(wrap_phase(np.angle(zd) - np.angle(zh))),
        phase_se_rad=shaped(np.where(amp_d > 0, phase_se, np.inf)),
        residual_rms_m=shaped(s_white[b:]),
        amplitude_se_white_m=shaped(se_white[b:]),
        fitted_deflection_m=(design @ coef[:, b:]).T.reshape(*lead, n),
    )


def lockin_weights(
    t_s: ArrayLike, frequency_Hz: float, drift_order: int = DEFAULT_DRIFT_ORDER
) -> NDArray[np.complex128]:
    """Weights w (n,) with a_s + i·a_c = w·y: the linear map of :func:`modulation_features`.

    The lock-in is linear in the signal, so the leak of any known component (a slow
    exponential, a transient) into the fitted sine is w·component (zero weight outside
    the fitted whole periods). The sine's phase origin is t_s[0].
    """
    t = np.asarray(t_s, dtype=np.float64)
    keep, _, Q, Rinv, _, _ = _lockin_design(t, frequency_Hz, drift_order)
    P = Q @ Rinv.T  # (n_kept, p): coefficients = y @ P
    w = np.zeros(t.size, dtype=np.complex128)
    w[keep] = P[:, 0] + 1j * P[:, 1]
    return w


def modulation_features(
    t_s: ArrayLike,
    height_m: ArrayLike,
    deflection_m: ArrayLike,
    frequency_Hz: float,
    drift_order: int = DEFAULT_DRIFT_ORDER,
) -> ModulationFit:
    """Amplitude and phase of the deflection at the modulation frequency (lock-in).

    :func:`demodulate` (the one lock-in for simulated and measured segments) in the
    :class:`ModulationFit` form: the component is a·sin(2πft + φ) against the
    excitation's A·sin 2πft, φ = φ_deflection − φ_height wrapped to (−π, π].

    Parameters
    ----------
    t_s
        ``(n,)`` sample times shared by all rows (increasing, equally spaced).
    height_m, deflection_m
        ``(..., n)`` the excitation (the fixed end's height, positive *away* from the
        sample as JPK records it) and the bending deflection (positive for a repulsive
        force); broadcast against each other.
    frequency_Hz
        Modulation frequency f (below the Nyquist frequency of the sampling).
    drift_order
        Degree of the drift polynomial (≥ 0; capped at 2·periods − 1).

    Raises
    ------
    ValueError
        From :func:`demodulate`.
    """
    h, u = np.broadcast_arrays(
        np.asarray(height_m, dtype=np.float64), np.asarray(deflection_m, dtype=np.float64)
    )
    d = demodulate(t_s, h, u, frequency_Hz, drift_order=drift_order)
    return ModulationFit(
        amplitude_m=d.amplitude_m,
        phase_rad=d.phase_rad,
        excitation_amplitude_m=d.excitation_amplitude_m,
        amplitude_se_m=d.amplitude_se_m,
        phase_se_rad=d.phase_se_rad,
        excitation_amplitude_se_m=d.excitation_se_m,
        residual_rms_m=d.residual_rms_m,
        n_periods=d.n_periods,
        n_used=d.n_samples,
        drift_order=min(int(drift_order), 2 * d.n_periods - 1),
    )


# --------------------------------------------------------------------------- relaxation
@dataclass(frozen=True)
class RelaxationFit:
    """Single-exponential fit F(t) = F∞ + (F₀ − F∞)e^{−βt} of a hold, per row.

    ``force_initial_N`` is F₀ = F(0⁺) at the first sample's time, ``force_final_N`` F∞,
    ``rate_per_s`` β; ``*_se`` their standard errors; ``residual_rms_N`` the fit's
    residual; ``converged`` False where the Gauss–Newton iteration did not settle
    (the values are then NaN).
    """

    force_initial_N: FloatArray
    force_final_N: FloatArray
    rate_per_s: FloatArray
    force_initial_se_N: FloatArray
    force_final_se_N: FloatArray
    rate_se_per_s: FloatArray
    residual_rms_N: FloatArray
    converged: NDArray[np.bool_]


def _g_and_ds(s: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """g = (1 − e^{−sx})/s and ∂g/∂s (series for small s·x; g → x as s → 0)."""
    sx = s[:, None] * x[None, :]
    small = np.abs(s) < 1e-3
    s_safe = np.where(small, 1.0, s)[:, None]
    g = np.where(small[:, None], x * (1 - sx / 2 + sx**2 / 6), -np.expm1(-sx) / s_safe)
    dg = np.where(
        small[:, None],
        x**2 * (-0.5 + sx / 3 - sx**2 / 8),
        (x * np.exp(-sx) - g) / s_safe,
    )
    return g, dg


def relaxation_features(t_s: ArrayLike, force_N: ArrayLike, max_iter: int = 60) -> RelaxationFit:
    """Least-squares single exponential through the force of a constant-height hold.

    The model F(t) = F₀ − b·g_s(x), x = (t − t₀)/T ∈ [0, 1], g_s(x) = (1 − e^{−sx})/s,
    s = βT, b = (F₀ − F∞)·s, is F∞ + (F₀ − F∞)e^{−βt} written so that it stays well
    conditioned when the hold is short against 1/β (g_s → x). It is fitted by
    Gauss–Newton with Levenberg damping, vectorised over rows, from the start value of
    the three-thirds estimate s₀ = −3 ln((m₂ − m₃)/(m₁ − m₂)) (mᵢ the means of the
    thirds of the record). For a hold that is one exponential (a single-stage cell, or
    Eqs. 17–18) the fit returns it to rounding.

    Parameters
    ----------
    t_s
        ``(n,)`` sample times of the hold, t₀ = t_s[0] is its start.
    force_N
        ``(..., n)`` the force.

    Returns
    -------
    RelaxationFit
    """
    t = np.asarray(t_s, dtype=np.float64)
    F = np.asarray(force_N, dtype=np.float64)
    if t.ndim != 1 or F.shape[-1] != t.size or t.size < 6:
        raise ValueError(f"t_s {t.shape} must be 1-D (≥ 6 samples) like force's last axis")
    if not np.all(np.diff(t) > 0):
        raise ValueError("t_s must be strictly increasing")
    shape = F.shape[:-1]
    y = F.reshape(-1, t.size)
    if not np.all(np.isfinite(y)):
        raise ValueError("the hold's force must be finite")
    T = float(t[-1] - t[0])
    x = (t - t[0]) / T
    n = t.size
    m = y.shape[0]
    thirds = np.array_split(np.arange(n), 3)
    m1, m2, m3 = (y[:, i].mean(axis=1) for i in thirds)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = (m2 - m3) / (m1 - m2)
        s = np.where((r > 0) & (r < 1) & np.isfinite(r), -3.0 * np.log(r), 1.0)
    s = np.clip(s, 1e-6, 200.0)

    def lin(s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        g, _ = _g_and_ds(s, x)
        # y = F0 − b g: linear least squares for (F0, b) at this s
        gm = g.mean(axis=1)
        ym = y.mean(axis=1)
        gc = g - gm[:, None]
        b = -np.einsum("ij,ij->i", gc, y - ym[:, None]) / np.einsum("ij,ij->i", gc, gc)
        F0 = ym + b * gm
        res = y - (F0[:, None] - b[:, None] * g)
        return F0, b, np.einsum("ij,ij->i", res, res)

    F0, b, rss = lin(s)
    lam = np.full(m, 1e-3)
    scale = np.maximum(np.abs(y).max(axis=1), 1e-300)
    converged = np.zeros(m, dtype=bool)
    for _ in range(max_iter):
        g, dg = _g_and_ds(s, x)
        res = y - (F0[:, None] - b[:, None] * g)
        J = np.stack([np.ones_like(g), -g, -b[:, None] * dg], axis=2)  # (m, n, 3)
        JtJ = np.einsum("mni,mnj->mij", J, J)
        Jtr = np.einsum("mni,mn->mi", J, res)
        D = np.einsum("mii->mi", JtJ)
        A = JtJ + lam[:, None, None] * np.einsum("mi,ij->mij", D, np.eye(3))
        try:
            step = np.linalg.solve(A, Jtr[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        s_new = np.clip(s + step[:, 2], 1e-9, 1e4)
        F0_new, b_new, rss_new = lin(s_new)
        better = rss_new <= rss
        done = np.abs(s_new - s) <= 1e-10 * np.maximum(np.abs(s), 1e-6)
        done |= rss <= (1e-15 * scale) ** 2 * n
        s = np.where(better, s_new, s)
        F0 = np.where(better, F0_new, F0)
        b = np.where(better, b_new, b)
        rss = np.where(better, rss_new, rss)
        lam = np.where(better, lam * 0.3, lam * 10.0)
        converged |= done
        if converged.all():
            break
    # standard errors from the Jacobian in (F0, F∞, β)
    g, dg = _g_and_ds(s, x)
    J = np.stack([np.ones_like(g), -g, -b[:, None] * dg], axis=2)
    JtJ = np.einsum("mni,mnj->mij", J, J)
    s2 = rss / max(n - 3, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        # invert with the columns scaled to unit norm (F and b·∂g/∂s differ by ~1e10)
        cn = np.sqrt(np.einsum("mii->mi", JtJ))
        cn = np.where(cn > 0, cn, 1.0)
        Jn = JtJ / (cn[:, :, None] * cn[:, None, :])
        cov = np.linalg.pinv(Jn) / (cn[:, :, None] * cn[:, None, :]) * s2[:, None, None]
        beta = s / T
        Finf = F0 - b / s
        # Finf = F0 − b/s: gradient (1, −1/s, b/s²); β = s/T: (0, 0, 1/T)
        gF = np.stack([np.ones(m), -1 / s, b / s**2], axis=1)
        se_Finf = np.sqrt(np.einsum("mi,mij,mj->m", gF, cov, gF))
    se_F0 = np.sqrt(cov[:, 0, 0])
    se_beta = np.sqrt(cov[:, 2, 2]) / T
    ok = converged & np.isfinite(beta) & np.isfinite(Finf)

    def out(a: FloatArray) -> FloatArray:
        return np.where(ok, a, np.nan).reshape(shape)

    return RelaxationFit(
        force_initial_N=out(F0),
        force_final_N=out(Finf),
        rate_per_s=out(beta),
        force_initial_se_N=out(se_F0),
        force_final_se_N=out(se_Finf),
        rate_se_per_s=out(se_beta),
        residual_rms_N=np.sqrt(rss / n).reshape(shape),
        converged=ok.reshape(shape),
    )
