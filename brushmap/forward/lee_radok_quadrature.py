"""Lee–Radok contact force for a general relaxation kernel, by product integration.

While the contact grows, a viscoelastic half-space under an axisymmetric tip carries

    F(t) = c ∫₀ᵗ E(t − τ) d[δ(τ)ⁿ]/dτ dτ                       (MODEL.md §10)

(Lee & Radok, J. Appl. Mech. 27 (1960) 438; c, n of the tip:
:func:`brushmap.forward.contact.contact_law`). Here E(t) is any relaxation kernel
that is a sum of

* a relaxed modulus e_∞,
* Maxwell arms e_i exp(−a_i t) (the SLS of Eq. 3, two relaxation times, the cell of
  Eq. 10),
* a power law E₀ (t/t₀)^(−β) (MODEL.md §12; :mod:`brushmap.forward.power_law`),
* a Newtonian term μ δ_D(t).

The power law has no ODE form, so the force is computed by **product integration**:
D = δⁿ is taken piecewise linear between the grid times t_0 < … < t_M, which makes

    F_k = c Σ_(j=1..k) W_kj (D_j − D_(j−1)),
    W_kj = (Φ(t_k − t_(j−1)) − Φ(t_k − t_j)) / (t_j − t_(j−1)),

with Φ(s) = ∫₀ˢ E the analytic integrated kernel (exact for a piecewise-linear D, for
every kernel above). The cantilever is in series: δ = δ_p + u − F/k (u the height
travel, k the spring constant, δ_p the indentation at the first sample), so D_k
depends on F_k and each step solves the scalar equation

    F_k − c W_kk (max(δ_p + u_k − F_k/k, 0)ⁿ − D_(k−1)) − c H_k = 0,
    H_k = Σ_(j<k) W_kj (D_j − D_(j−1)),

implicitly (safeguarded Newton: the left side increases monotonically with F_k).
Every array has a leading curve axis. The step loop (the history sum and the scalar
root, sequential in time) runs compiled with numba over curves and steps, forming
the weights from the analytic Φ on the fly; :func:`quadrature_weights` gives the same
weights at once with NumPy (for checks and small grids). The history sum costs O(M²)
per curve; callers choose
the grid (:func:`model_grid` concentrates points where the travel changes and spaces
them geometrically in a hold).

Decisions
---------
* The cell is at rest at t_0 under the preload of δ_p (the pre-history constant for a
  long time): F is the force change from t_0, the Lee–Radok integral over t ≥ t_0
  (exact by superposition for a linear kernel).
* Lee–Radok holds while the contact does not recede. A step where D decreases by
  more than ``RECEDE_TOLERANCE`` of its range is reported (``receding``); Ting's
  solution would be needed there and this module does not provide it.
* A contact that opens (δ ≤ 0) carries no force increment from then on (D = 0).

The same stepping with the cell written as a brush spring in series with an SLS arm
(the two-stage brush of Eq. 1 under a growing contact, stage by mean contact pressure,
MODEL.md §10) is :func:`lee_radok_brush_force`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .power_law import REFERENCE_TIME_S

FloatArray = NDArray[np.float64]

__all__ = [
    "RECEDE_TOLERANCE",
    "LeeRadokResult",
    "RelaxationKernel",
    "lee_radok_brush_force",
    "lee_radok_force",
    "lee_radok_indentation",
    "lee_radok_series_path",
    "model_grid",
    "NODE_FORCE",
    "NODE_HOLD",
    "NODE_INDENTATION",
    "SeriesPath",
    "quadrature_weights",
]

#: Decrease of D = δⁿ, relative to its range, beyond which a step counts as receding.
#: Measured heights jitter: on the shared relaxation curves δ steps back by up to
#: 5.8e-4 of its range where the approach stops (a real retract recedes by far more).
RECEDE_TOLERANCE = 1e-3
#: Velocity jump (share of the largest travel velocity) that marks a corner of the
#: drive; :func:`model_grid` keeps those samples.
CORNER_FRACTION = 0.25


@dataclass(frozen=True)
class RelaxationKernel:
    """E(t) = e_∞ + Σ e_i exp(−a_i t) + E₀ (t/t₀)^(−β) + μ δ_D(t), one row per curve.

    Attributes
    ----------
    relaxed_Pa : ndarray (n,)
        e_∞ ≥ 0.
    arm_moduli_Pa, arm_rates_per_s : ndarray (n, m)
        Maxwell arms e_i ≥ 0, a_i > 0 (m may be 0).
    power_law_modulus_Pa, power_law_exponent : ndarray (n,)
        E₀ ≥ 0 and β in [0, 1) (E₀ = 0: no power-law term).
    newtonian_viscosity_Pa_s : ndarray (n,)
        μ ≥ 0.
    """

    relaxed_Pa: FloatArray
    arm_moduli_Pa: FloatArray
    arm_rates_per_s: FloatArray
    power_law_modulus_Pa: FloatArray
    power_law_exponent: FloatArray
    newtonian_viscosity_Pa_s: FloatArray

    @classmethod
    def make(
        cls,
        n_curves: int,
        relaxed_Pa: ArrayLike = 0.0,
        arm_moduli_Pa: ArrayLike | None = None,
        arm_rates_per_s: ArrayLike | None = None,
        power_law_modulus_Pa: ArrayLike = 0.0,
        power_law_exponent: ArrayLike = 0.0,
        newtonian_viscosity_Pa_s: ArrayLike = 0.0,
    ) -> RelaxationKernel:
        """Broadcast the terms to ``n_curves`` rows and validate them.

        Raises
        ------
        ValueError
            A negative modulus or viscosity, a rate ≤ 0, β outside [0, 1), or
            non-finite values (naming the term).
        """
        n = int(n_curves)

        def row(x, name):
            a = np.broadcast_to(np.asarray(x, dtype=float), (n,)).astype(float)
            if not np.isfinite(a).all():
                raise ValueError(f"{name} must be finite")
            return a

        if arm_moduli_Pa is None:
            arms = rates = np.zeros((n, 0))
        else:
            arms = np.asarray(arm_moduli_Pa, dtype=float)
            m = arms.shape[-1] if arms.ndim else 1
            arms = np.broadcast_to(arms.reshape(-1, m), (n, m)).astype(float)
            rates = np.asarray(arm_rates_per_s, dtype=float)
            rates = np.broadcast_to(rates.reshape(-1, m), (n, m)).astype(float)
        k = cls(
            row(relaxed_Pa, "relaxed_Pa"),
            arms,
            rates,
            row(power_law_modulus_Pa, "power_law_modulus_Pa"),
            row(power_law_exponent, "power_law_exponent"),
            row(newtonian_viscosity_Pa_s, "newtonian_viscosity_Pa_s"),
        )
        if (k.relaxed_Pa < 0).any() or (k.arm_moduli_Pa < 0).any():
            raise ValueError("moduli of the kernel must be >= 0")
        if not (np.isfinite(k.arm_rates_per_s).all() and (k.arm_rates_per_s > 0).all()):
            raise ValueError("arm_rates_per_s must be finite and > 0")
        if (k.power_law_modulus_Pa < 0).any():
            raise ValueError("power_law_modulus_Pa must be >= 0")
        b = k.power_law_exponent
        if ((b < 0) | (b >= 1)).any():
            raise ValueError(f"power_law_exponent must lie in [0, 1), got {b!r}")
        if (k.newtonian_viscosity_Pa_s < 0).any():
            raise ValueError("newtonian_viscosity_Pa_s must be >= 0")
        return k

    @property
    def n_curves(self) -> int:
        return int(self.relaxed_Pa.shape[0])

    def modulus_Pa(self, t_s: ArrayLike) -> FloatArray:
        """E(t) at t > 0 (the Newtonian delta excluded); ``t_s`` broadcasts as (n, ...)."""
        t = np.asarray(t_s, dtype=float)
        extra = (1,) * max(t.ndim - 1, 0)
        sh = (-1, *extra) if t.ndim else (-1,)
        out = self.relaxed_Pa.reshape(sh) + 0.0 * t
        for i in range(self.arm_moduli_Pa.shape[1]):
            out = out + self.arm_moduli_Pa[:, i].reshape(sh) * np.exp(
                -self.arm_rates_per_s[:, i].reshape(sh) * t
            )
        E0 = self.power_law_modulus_Pa.reshape(sh)
        if (E0 > 0).any():
            with np.errstate(divide="ignore"):
                out = out + E0 * (t / REFERENCE_TIME_S) ** (-self.power_law_exponent.reshape(sh))
        return out

    def integral_Pa_s(self, s_s: FloatArray) -> FloatArray:
        """Φ(s) = ∫₀ˢ E(x) dx for s ≥ 0 (Φ(0) = 0, Φ(0⁺) = μ), ``s`` of shape (n, ...)."""
        s = np.maximum(np.asarray(s_s, dtype=float), 0.0)
        sh = (-1,) + (1,) * (s.ndim - 1)
        out = self.relaxed_Pa.reshape(sh) * s
        for i in range(self.arm_moduli_Pa.shape[1]):
            a = self.arm_rates_per_s[:, i].reshape(sh)
            out = out + self.arm_moduli_Pa[:, i].reshape(sh) * (-np.expm1(-a * s)) / a
        E0 = self.power_law_modulus_Pa.reshape(sh)
        if (E0 > 0).any():
            b = self.power_law_exponent.reshape(sh)
            out = out + E0 * REFERENCE_TIME_S * (s / REFERENCE_TIME_S) ** (1.0 - b) / (1.0 - b)
        mu = self.newtonian_viscosity_Pa_s.reshape(sh)
        return out + np.where(s > 0, mu, 0.0)


@dataclass(frozen=True)
class LeeRadokResult:
    """Force and indentation on the grid, one row per curve.

    Attributes
    ----------
    force_N : ndarray (n, M)
        Force change from the first grid time [N].
    indentation_m : ndarray (n, M)
        δ = δ_p + u − F/k [m].
    receding : ndarray of bool (n,)
        The contact receded somewhere (Lee–Radok not valid there; Ting needed).
    max_residual_N : ndarray (n,)
        Largest residual of the step equations [N] (the implicit solve's accuracy).
    stage2 : ndarray of bool (n, M) or None
        Brush in stage 2 (:func:`lee_radok_brush_force` only).
    """

    force_N: FloatArray
    indentation_m: FloatArray
    receding: NDArray[np.bool_]
    max_residual_N: FloatArray
    stage2: NDArray[np.bool_] | None = None


@numba.njit(cache=True, nogil=True)
def _root(rhs, cw, base, inv_k, ne, d_prev, guess):  # pragma: no cover - numba
    """F with F − cw (max(base − F inv_k, 0)ⁿ − D_prev) − rhs = 0 (increasing in F).

    Newton inside a bracket that every iterate narrows (bisection where Newton
    leaves it). Returns (F, |residual|).
    """
    if inv_k == 0.0:
        d = max(base, 0.0) ** ne
        return rhs + cw * (d - d_prev), 0.0
    f_hi = base / inv_k  # the contact opens here (D = 0); above it g has slope 1
    g_hi = f_hi + cw * d_prev - rhs
    if g_hi <= 0.0:
        return rhs - cw * d_prev, 0.0
    lo, hi = -np.inf, f_hi
    f = min(guess, f_hi)
    scale = abs(rhs) + abs(cw * d_prev) + abs(f) + 1e-300
    g = 0.0
    for _ in range(60):
        dl = base - f * inv_k
        pos = max(dl, 0.0)
        d = pos**ne
        dd = -ne * pos ** (ne - 1.0) * inv_k if dl > 0.0 else 0.0
        g = f - cw * (d - d_prev) - rhs
        if g < 0.0:
            lo = max(lo, f)
        elif g > 0.0:
            hi = min(hi, f)
        else:
            break
        fn = f - g / (1.0 - cw * dd)
        if not (lo < fn < hi):
            fn = 0.5 * (lo + hi) if np.isfinite(lo) else fn
        if abs(fn - f) <= 1e-13 * scale:
            f = fn
            break
        f = fn
    dl = base - f * inv_k
    g = f - cw * (max(dl, 0.0) ** ne - d_prev) - rhs
    return f, abs(g)


@numba.njit(cache=True, nogil=True)
def _lee_radok_kernel(
    t, u, e_inf, arms, rates, E0, beta, mu, inv_k, dp, c, ne, loglag, F, D, delta, resid
):  # pragma: no cover - numba
    """Product-integration stepping (module docstring), rows per curve.

    The relaxed term and the Maxwell arms are summed recursively (their weights
    factor: W_kj = e^(−a(t_k − t_(k−1))) W_(k−1)j), the power law by the full history
    sum with its weights formed on the fly (O(M²) per curve, no storage).
    """
    n, M = u.shape
    m = arms.shape[1]
    z = np.empty(m)
    slope = np.zeros(M)  # dD/dt of interval j
    use_log = loglag.shape[0] == M
    for r in range(n):
        delta[r, 0] = dp[r] + u[r, 0]
        D[r, 0] = max(delta[r, 0], 0.0) ** ne
        F[r, 0] = 0.0
        res = 0.0
        z[:] = 0.0
        pl = E0[r] > 0.0
        q = 1.0 - beta[r]
        for k in range(1, M):
            h = t[k] - t[k - 1]
            # history: everything up to interval k-1, weights at t_k
            hist = e_inf[r] * (D[r, k - 1] - D[r, 0])
            cw = e_inf[r] + mu[r] / h
            for i in range(m):
                a = rates[r, i]
                decay = np.exp(-a * h)
                z[i] *= decay  # arm force (per unit modulus) carried to t_k
                hist += arms[r, i] * z[i]
                cw += arms[r, i] * (-np.expm1(-a * h)) / (a * h)
            if pl:
                scale = E0[r] * REFERENCE_TIME_S / q
                if use_log:  # exp(q log lag): one transcendental per weight, not two
                    prev = scale * np.exp(q * loglag[k, 0])
                    for j in range(1, k):
                        cur = scale * np.exp(q * loglag[k, j])
                        hist += (prev - cur) * slope[j]
                        prev = cur
                else:
                    prev = scale * ((t[k] - t[0]) / REFERENCE_TIME_S) ** q
                    for j in range(1, k):
                        cur = scale * ((t[k] - t[j]) / REFERENCE_TIME_S) ** q
                        hist += (prev - cur) * slope[j]
                        prev = cur
                cw += prev / h  # Φ_pl(t_k − t_(k−1))/h
            cw *= c
            base = dp[r] + u[r, k]
            guess = F[r, k - 1] if k == 1 else 2.0 * F[r, k - 1] - F[r, k - 2]
            f, g = _root(c * hist, cw, base, inv_k[r], ne, D[r, k - 1], guess)
            res = max(res, g)
            F[r, k] = f
            delta[r, k] = base - f * inv_k[r]
            D[r, k] = max(delta[r, k], 0.0) ** ne
            dD = D[r, k] - D[r, k - 1]
            slope[k] = dD / h
            for i in range(m):
                a = rates[r, i]
                z[i] += (-np.expm1(-a * h)) / (a * h) * dD
        resid[r] = res


#: Largest grid whose log-lag matrix (M², 8 bytes each) the power-law sum precomputes.
_LOG_LAG_MAX = 3000


def _log_lags(t: np.ndarray) -> np.ndarray:
    """log((t_k − t_j)/t₀) for j < k (M, M), or an empty array for a large grid."""
    if t.size > _LOG_LAG_MAX:
        return np.zeros((0, 0))
    lag = t[:, None] - t[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.ascontiguousarray(np.log(np.where(lag > 0, lag, 1.0) / REFERENCE_TIME_S))


@numba.njit(cache=True, nogil=True)
def _creep_kernel(t, F, e_inf, arms, rates, E0, beta, mu, c, ne, dp, D):  # pragma: no cover
    """Invert the product integration: D_k from F_k (the same weights, explicit)."""
    n, M = F.shape
    m = arms.shape[1]
    z = np.empty(m)
    slope = np.zeros(M)
    for r in range(n):
        D[r, 0] = max(dp[r], 0.0) ** ne
        z[:] = 0.0
        q = 1.0 - beta[r]
        for k in range(1, M):
            h = t[k] - t[k - 1]
            hist = e_inf[r] * (D[r, k - 1] - D[r, 0])
            cw = e_inf[r] + mu[r] / h
            for i in range(m):
                a = rates[r, i]
                z[i] *= np.exp(-a * h)
                hist += arms[r, i] * z[i]
                cw += arms[r, i] * (-np.expm1(-a * h)) / (a * h)
            if E0[r] > 0.0:
                scale = E0[r] * REFERENCE_TIME_S / q
                prev = scale * ((t[k] - t[0]) / REFERENCE_TIME_S) ** q
                for j in range(1, k):
                    cur = scale * ((t[k] - t[j]) / REFERENCE_TIME_S) ** q
                    hist += (prev - cur) * slope[j]
                    prev = cur
                cw += prev / h
            D[r, k] = D[r, k - 1] + (F[r, k] / c - hist) / cw
            dD = D[r, k] - D[r, k - 1]
            slope[k] = dD / h
            for i in range(m):
                a = rates[r, i]
                z[i] += (-np.expm1(-a * h)) / (a * h) * dD


def lee_radok_indentation(
    t_s: ArrayLike,
    force_N: ArrayLike,
    kernel: RelaxationKernel,
    prefactor: float,
    exponent: float,
    contact_offset_m: ArrayLike = 0.0,
) -> FloatArray:
    """The creep form: the indentation δ(t) under a given force history (Lee–Radok).

    Solves F_k = c Σ_j W_kj (D_j − D_(j−1)) for D_k step by step (explicit: W_kk > 0),
    δ = D^(1/n); the same product integration as :func:`lee_radok_force`, so the two
    invert each other on the same grid. With the lever in series the piezo height of a
    constant-force hold follows as z = δ − δ_p + F/k.

    Parameters
    ----------
    t_s : ndarray (M,)
        Grid times [s].
    force_N : ndarray (n, M) or (M,)
        Force change from t_0 [N] (a constant-force hold: constant after the approach).
    kernel : RelaxationKernel
        E(t) per curve.
    prefactor, exponent : float
        c and n of the tip.
    contact_offset_m : float or ndarray (n,)
        δ_p, the indentation at t_0.

    Returns
    -------
    ndarray (n, M)
        δ [m]; NaN where D would fall below 0 (the contact would open: no indentation
        carries that force).
    """
    t = np.ascontiguousarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < 2 or not (np.diff(t) > 0).all():
        raise ValueError("t_s must be a strictly increasing 1-D grid of at least 2 times")
    n = kernel.n_curves
    F = np.ascontiguousarray(np.broadcast_to(np.asarray(force_N, dtype=float), (n, t.size)))
    dp = np.ascontiguousarray(np.broadcast_to(np.asarray(contact_offset_m, dtype=float), (n,)))
    if (dp < 0).any() or not np.isfinite(dp).all():
        raise ValueError("contact_offset_m must be finite and >= 0")
    if not (
        kernel.relaxed_Pa
        + kernel.arm_moduli_Pa.sum(axis=1)
        + kernel.power_law_modulus_Pa
        + kernel.newtonian_viscosity_Pa_s
        > 0
    ).all():
        raise ValueError("the kernel must not vanish (no modulus and no viscosity)")
    D = np.empty((n, t.size))
    kr = kernel
    _creep_kernel(
        t,
        F,
        *(
            np.ascontiguousarray(a, dtype=float)
            for a in (
                kr.relaxed_Pa,
                kr.arm_moduli_Pa,
                kr.arm_rates_per_s,
                kr.power_law_modulus_Pa,
                kr.power_law_exponent,
                kr.newtonian_viscosity_Pa_s,
            )
        ),
        float(prefactor),
        float(exponent),
        dp,
        D,
    )
    with np.errstate(invalid="ignore"):
        return np.where(D >= 0.0, np.maximum(D, 0.0) ** (1.0 / float(exponent)), np.nan)


def quadrature_weights(t_s: ArrayLike, kernel: RelaxationKernel) -> FloatArray:
    """W[r, k, j−1] = (Φ(t_k − t_(j−1)) − Φ(t_k − t_j))/(t_j − t_(j−1)), j = 1..M−1.

    Zero for j > k (the future); shape (n, M, M−1). Computed at once, vectorised over
    curves and times (the analytic Φ of :meth:`RelaxationKernel.integral_Pa_s`).
    """
    t = np.asarray(t_s, dtype=float)
    lag = np.maximum(t[:, None] - t[None, :], 0.0)  # (M, M): t_k − t_i
    P = kernel.integral_Pa_s(np.broadcast_to(lag, (kernel.n_curves, *lag.shape)))
    return (P[:, :, :-1] - P[:, :, 1:]) / np.diff(t)[None, None, :]


def lee_radok_force(
    t_s: ArrayLike,
    travel_m: ArrayLike,
    kernel: RelaxationKernel,
    prefactor: float,
    exponent: float,
    spring_constant_N_per_m: ArrayLike = np.inf,
    contact_offset_m: ArrayLike = 0.0,
) -> LeeRadokResult:
    """Lee–Radok force of a general kernel with the cantilever in series (module docstring).

    Parameters
    ----------
    t_s : ndarray (M,)
        Grid times [s], strictly increasing, shared by every curve.
    travel_m : ndarray (n, M) or (M,)
        Height travel u past the first grid time [m] (rigid lever: the indentation
        change).
    kernel : RelaxationKernel
        E(t) per curve (n rows).
    prefactor, exponent : float
        c and n of the tip (F = c E δⁿ; :class:`brushmap.forward.contact.ContactLaw`).
    spring_constant_N_per_m : float or ndarray (n,)
        Cantilever k [N/m]; ``inf`` for a rigid lever (δ = δ_p + u).
    contact_offset_m : float or ndarray (n,)
        δ_p ≥ 0, the indentation at t_0 (the relaxed preload) [m].

    Returns
    -------
    LeeRadokResult

    Raises
    ------
    ValueError
        Shapes that do not match, a grid that does not increase, or a negative
        offset or spring constant.
    """
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < 2 or not (np.diff(t) > 0).all():
        raise ValueError("t_s must be a strictly increasing 1-D grid of at least 2 times")
    n = kernel.n_curves
    u = np.ascontiguousarray(np.broadcast_to(np.asarray(travel_m, dtype=float), (n, t.size)))
    k = np.broadcast_to(np.asarray(spring_constant_N_per_m, dtype=float), (n,))
    dp = np.ascontiguousarray(np.broadcast_to(np.asarray(contact_offset_m, dtype=float), (n,)))
    if (k <= 0).any() or (dp < 0).any() or not np.isfinite(dp).all():
        raise ValueError("spring_constant_N_per_m must be > 0 and contact_offset_m >= 0")
    inv_k = np.ascontiguousarray(np.where(np.isinf(k), 0.0, 1.0 / k))
    F = np.empty((n, t.size))
    D = np.empty((n, t.size))
    delta = np.empty((n, t.size))
    resid = np.empty(n)
    kr = kernel
    _lee_radok_kernel(
        np.ascontiguousarray(t),
        u,
        *(
            np.ascontiguousarray(a, dtype=float)
            for a in (
                kr.relaxed_Pa,
                kr.arm_moduli_Pa,
                kr.arm_rates_per_s,
                kr.power_law_modulus_Pa,
                kr.power_law_exponent,
                kr.newtonian_viscosity_Pa_s,
            )
        ),
        inv_k,
        dp,
        float(prefactor),
        float(exponent),
        _log_lags(t) if (kr.power_law_modulus_Pa > 0).any() else np.zeros((0, 0)),
        F,
        D,
        delta,
        resid,
    )
    rng = np.maximum(D.max(axis=1) - D.min(axis=1), 1e-300)
    receding = (np.diff(D, axis=1) < -RECEDE_TOLERANCE * rng[:, None]).any(axis=1)
    return LeeRadokResult(F, delta, receding, resid)


@numba.njit(cache=True, nogil=True)
def _brush_solve(Kc, o, base, e, w, xprev, xvprev, s_p, s_guess, c, ne, inv_k, g0, g1):
    """Stage-wise step of the contact brush: s with X_b(s) + X_v(s) = δ(s)ⁿ."""  # noqa
    a = g0 + g1 * w
    s_hi = s_p + base / (c * inv_k) if inv_k > 0.0 else np.inf
    lo, hi = -np.inf, s_hi
    sv = min(s_guess, s_hi)
    scale = abs(sv) + abs(s_p) + abs(e * xprev) + 1e-300
    for _ in range(60):
        xv = (sv - e * xprev + g1 * w * xvprev) / a
        dl = base - c * (sv - s_p) * inv_k
        pos = max(dl, 0.0)
        X = pos**ne
        dX = -ne * pos ** (ne - 1.0) * c * inv_k if dl > 0.0 else 0.0
        g = sv / Kc + o + xv - X
        sl = 1.0 / Kc + 1.0 / a - dX
        if g < 0.0:
            lo = max(lo, sv)
        elif g > 0.0:
            hi = min(hi, sv)
        else:
            break
        nv = sv - g / sl
        if not (lo < nv < hi) and np.isfinite(lo) and np.isfinite(hi):
            nv = 0.5 * (lo + hi)
        if abs(nv - sv) <= 1e-13 * scale:
            sv = nv
            break
        sv = nv
    xv = (sv - e * xprev + g1 * w * xvprev) / a
    dl = base - c * (sv - s_p) * inv_k
    g = sv / Kc + o + xv - max(dl, 0.0) ** ne
    sl = 1.0 / Kc + 1.0 / a
    return sv, xv, dl, c * abs(g) / sl


@numba.njit(cache=True, nogil=True)
def _brush_kernel(
    t, u, c, ne, ac, ae, inv_k, dp, K1, K2, pc, g0, g1, al, F, delta, st, resid
):  # pragma: no cover - numba
    n, M = u.shape
    for r in range(n):
        d0 = dp[r] + u[r, 0]
        X0 = max(d0, 0.0) ** ne
        s_p = X0 / (1.0 / K1[r] + 1.0 / g0[r])
        stage2 = c * s_p / (ac * max(d0, 1e-300) ** ae) > pc[r]
        if stage2:
            s_p = X0 / (1.0 / K2[r] + 1.0 / g0[r])
        Kst = K2[r] if stage2 else K1[r]
        off = 0.0
        x = 0.0
        xv = s_p / g0[r]
        s = s_p
        F[r, 0] = 0.0
        delta[r, 0] = d0
        st[r, 0] = stage2
        res = 0.0
        for j in range(1, M):
            h = t[j] - t[j - 1]
            e = np.exp(-al[r] * h)
            w = -np.expm1(-al[r] * h) / (al[r] * h)
            base = dp[r] + u[r, j]
            sn, xvn, dl, g = _brush_solve(
                Kst, off, base, e, w, x, xv, s_p, s, c, ne, inv_k[r], g0[r], g1[r]
            )
            p_old = c * s / (ac * max(delta[r, j - 1], 1e-300) ** ae)
            p_new = c * sn / (ac * max(dl, 1e-300) ** ae)
            switch = (p_new <= pc[r]) if stage2 else (p_new > pc[r])
            if switch:
                theta = (pc[r] - p_old) / (p_new - p_old) if p_new != p_old else 1.0
                theta = min(max(theta, 0.0), 1.0)
                s_sw = s + theta * (sn - s)
                K_new = K1[r] if stage2 else K2[r]
                off = off + s_sw * (1.0 / Kst - 1.0 / K_new)  # X_b continuous at s_sw
                Kst = K_new
                stage2 = not stage2
                sn, xvn, dl, g = _brush_solve(
                    Kst, off, base, e, w, x, xv, s_p, sn, c, ne, inv_k[r], g0[r], g1[r]
                )
            x = e * x + g1[r] * w * (xvn - xv)
            xv = xvn
            s = sn
            F[r, j] = c * (s - s_p)
            delta[r, j] = dl
            st[r, j] = stage2
            res = max(res, g)
        resid[r] = res


def lee_radok_brush_force(
    t_s: ArrayLike,
    travel_m: ArrayLike,
    prefactor: float,
    exponent: float,
    area_coeff: float,
    area_exponent: float,
    spring_constant_N_per_m: ArrayLike,
    contact_offset_m: ArrayLike,
    brush_k1_Pa: ArrayLike,
    brush_k2_Pa: ArrayLike,
    critical_pressure_Pa: ArrayLike,
    g_inf_Pa: ArrayLike,
    g_1_Pa: ArrayLike,
    alpha_per_s: ArrayLike,
) -> LeeRadokResult:
    """Two-stage brush in series with an SLS under a growing contact (MODEL.md §10).

    The cell law of Eq. 8 in Lee–Radok variables (σ → s = F/c, ε → X = δⁿ): X splits
    into the brush's X_b and the intracellular X_v in series, the same s through both.

    * Brush (Eq. 1, two stages): X_b = s/K_i + o, K_1 in stage 1, K_2 in stage 2; the
      offset o is reset at every stage switch so that X_b is continuous (the column's
      continuity shift, which this reduces to when the switch stress is fixed).
    * Stage (MODEL.md §10): stage 2 while the mean contact pressure F/A(δ) exceeds
      ``critical_pressure_Pa``, stage 1 otherwise (compression only: the curves are
      compressive). A switch inside a step is located by linear interpolation of the
      pressure between the step's ends, and the step is re-solved in the new stage
      (first-order in the switch time; the grid is fine where the pressure rises).
    * SLS (Eq. 3): s = g_∞ X_v + x, dx/dt = g_1 dX_v/dt − α x, stepped exactly for a
      piecewise-linear X_v.
    * The cell is at rest at t_0 under the preload of δ_p, in stage 1 there unless the
      preload pressure already exceeds σ_c (then stage 2 with o = 0).

    Parameters
    ----------
    t_s : ndarray (M,)
        Grid times [s].
    travel_m : ndarray (n, M) or (M,)
        Height travel past the first time [m].
    prefactor, exponent, area_coeff, area_exponent : float
        The tip's c, n and A(δ) = area_coeff δ^area_exponent
        (:class:`brushmap.forward.contact.ContactLaw`).
    spring_constant_N_per_m, contact_offset_m : float or ndarray (n,)
        Cantilever k (``inf``: rigid) and δ_p.
    brush_k1_Pa, brush_k2_Pa, critical_pressure_Pa, g_inf_Pa, g_1_Pa, alpha_per_s
        Per curve (n,): brush moduli (stage 1, stage 2), the pressure σ_c where stage 2
        begins, and the intracellular SLS.

    Returns
    -------
    LeeRadokResult
        ``force_N`` is the change from the preload; ``stage2`` the stage per time.
    """
    t = np.ascontiguousarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < 2 or not (np.diff(t) > 0).all():
        raise ValueError("t_s must be a strictly increasing 1-D grid of at least 2 times")
    prm = np.broadcast_arrays(
        *(
            np.atleast_1d(np.asarray(x, dtype=float))
            for x in (
                spring_constant_N_per_m,
                contact_offset_m,
                brush_k1_Pa,
                brush_k2_Pa,
                critical_pressure_Pa,
                g_inf_Pa,
                g_1_Pa,
                alpha_per_s,
            )
        )
    )
    k, dp, K1, K2, pc, g0, g1, al = (np.ascontiguousarray(p, dtype=float) for p in prm)
    checks = {
        "spring_constant_N_per_m": k > 0,
        "contact_offset_m": (dp >= 0) & np.isfinite(dp),
        "brush_k1_Pa": (K1 > 0) & np.isfinite(K1),
        "brush_k2_Pa": K2 > 0,
        "critical_pressure_Pa": pc > 0,
        "g_inf_Pa": (g0 > 0) & np.isfinite(g0),
        "g_1_Pa": (g1 >= 0) & np.isfinite(g1),
        "alpha_per_s": (al > 0) & np.isfinite(al),
    }
    bad = [name for name, ok in checks.items() if not ok.all()]
    if bad:
        raise ValueError(
            f"{', '.join(bad)}: out of range (moduli, pressure, rate and spring constant "
            "> 0, offset and g_1 >= 0)"
        )
    n = k.shape[0]
    u = np.ascontiguousarray(np.broadcast_to(np.asarray(travel_m, dtype=float), (n, t.size)))
    inv_k = np.ascontiguousarray(np.where(np.isinf(k), 0.0, 1.0 / k))
    F = np.empty((n, t.size))
    delta = np.empty((n, t.size))
    st = np.empty((n, t.size), dtype=np.bool_)
    resid = np.empty(n)
    _brush_kernel(
        t,
        u,
        float(prefactor),
        float(exponent),
        float(area_coeff),
        float(area_exponent),
        inv_k,
        dp,
        K1,
        K2,
        pc,
        g0,
        g1,
        al,
        F,
        delta,
        st,
        resid,
    )
    D = np.maximum(delta, 0.0) ** float(exponent)
    rng = np.maximum(D.max(axis=1) - D.min(axis=1), 1e-300)
    receding = (np.diff(D, axis=1) < -RECEDE_TOLERANCE * rng[:, None]).any(axis=1)
    return LeeRadokResult(F, delta, receding, resid, st)


def model_grid(
    t_s: ArrayLike,
    travel_m: ArrayLike,
    n_travel: int = 128,
    growth: float = 0.1,
) -> NDArray[np.int64]:
    """Indices of the samples that form the quadrature grid (first and last kept).

    A sample is kept where the travel's velocity jumps by more than
    :data:`CORNER_FRACTION` of its largest value (the end of a ramp), when the travel
    has changed by more than range/``n_travel``
    since the last kept sample, or when the time since the last kept sample exceeds
    both the last such travel step's spacing and ``growth`` times the time since the
    travel last moved that much (geometric spacing in a hold), but never closer than
    the median sample spacing. The grid
    is shared by curves with the same sample times: pass the travel of every curve
    (n, N) and the criterion uses the largest change among them.
    """
    t = np.asarray(t_s, dtype=float)
    u = np.atleast_2d(np.asarray(travel_m, dtype=float))
    span = float(np.max(u.max(axis=1) - u.min(axis=1))) or 1.0
    tol = span / n_travel
    dt_min = float(np.median(np.diff(t)))
    # corners: where the travel's velocity jumps (the end of a ramp), keep the sample
    v = np.diff(u, axis=1) / np.diff(t)[None, :]
    jump = np.max(np.abs(np.diff(v, axis=1)), axis=0)
    corner = np.zeros(t.size, dtype=bool)
    corner[1:-1] = jump > CORNER_FRACTION * max(float(np.max(np.abs(v))), 1e-300)
    keep = [0]
    last_u = u[:, 0].copy()
    t_event = t[0]
    h_event = dt_min
    for i in range(1, t.size - 1):
        since = t[i] - t[keep[-1]]
        if since < dt_min * (1.0 - 1e-9) and not corner[i]:
            continue
        moved = corner[i] or float(np.max(np.abs(u[:, i] - last_u))) > tol
        if moved:
            h_event = max(since, dt_min)
            t_event = t[i]
        if moved or since > max(growth * (t[i] - t_event), h_event):
            keep.append(i)
            last_u = u[:, i].copy()
    keep.append(t.size - 1)
    return np.asarray(keep, dtype=np.int64)


# --------------------------------------------------------------------------- series path
#: Node kinds of :func:`lee_radok_series_path`: the indentation δ is prescribed (the
#: node's time follows), the force is prescribed (the approach to a trigger), or the
#: force of the previous node is held for a prescribed time (a constant-force pause).
NODE_INDENTATION, NODE_FORCE, NODE_HOLD = 1, 2, 0
#: Iterations of the bracketed scalar solve of one node (Illinois regula falsi).
_NODE_ITERATIONS = 200


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _phi1(s, e_inf, arms, rates, E0, q, mu):  # pragma: no cover - numba
    """Φ(s) = ∫₀ˢ E of one curve's kernel (s > 0; 0 at s ≤ 0), q = 1 − β."""
    if s <= 0.0:
        return 0.0
    out = e_inf * s + mu
    for i in range(arms.shape[0]):
        a = rates[i]
        out += arms[i] * (-np.expm1(-a * s)) / a
    if E0 > 0.0:
        out += E0 * REFERENCE_TIME_S / q * (s / REFERENCE_TIME_S) ** q
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _hist_cw(tn, T, Xv, k, e_inf, arms, rates, E0, q, mu, bdf):  # pragma: no cover - numba
    """(H, w) at the trial time tn of node k: H = Σ_(j<k) W_kj ΔX_v,j (the history) and
    w = Φ(tn − t_(k−1))/(tn − t_(k−1)) (the weight of the new interval).

    The Newtonian term μ Ẋ_v is local: product integration would take the last
    interval's mean slope (first order); with ``bdf`` it is the two-step backward
    difference a₀ΔX_k − a₂ΔX_(k−1) at t_k (second order), a₀ = (2h₁ + h₂)/(h₁(h₁ + h₂)),
    a₂ = h₁/(h₂(h₁ + h₂)) (the callers use it except at the first node of a segment,
    where Ẋ_v jumps)."""
    hist = 0.0
    prev = _phi1(tn - T[0], e_inf, arms, rates, E0, q, 0.0)
    for j in range(1, k):
        cur = _phi1(tn - T[j], e_inf, arms, rates, E0, q, 0.0)
        hist += (prev - cur) / (T[j] - T[j - 1]) * (Xv[j] - Xv[j - 1])
        prev = cur
    h1 = tn - T[k - 1]
    w = prev / h1
    if mu > 0.0:
        if bdf and k >= 2:
            h2 = T[k - 1] - T[k - 2]
            w += mu * (2.0 * h1 + h2) / (h1 * (h1 + h2))
            hist -= mu * h1 / (h2 * (h1 + h2)) * (Xv[k - 1] - Xv[k - 2])
        else:
            w += mu / h1
    return hist, w


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _node_residual(
    kind, x, target, T, Xv, k, v, c, ne, inv_k, invK, e_inf, arms, rates, E0, q, mu, bdf
):  # pragma: no cover - numba
    """Residual G(x) of node k, increasing in x through the root, and its s, X_v, t.

    The unknown x is s = F/c for an indentation node (its time t = (δ_k + F/k)/v follows
    without cancellation however stiff the lever), the time t for a force node."""
    if kind == NODE_INDENTATION:
        s = x
        tn = (target + c * s * inv_k) / v
        hist, w = _hist_cw(tn, T, Xv, k, e_inf, arms, rates, E0, q, mu, bdf)
        xv = target**ne - s * invK
        return s - hist - w * (xv - Xv[k - 1]), s, xv, tn
    # NODE_FORCE: s prescribed, x = t
    tn = x
    hist, w = _hist_cw(tn, T, Xv, k, e_inf, arms, rates, E0, q, mu, bdf)
    s = target
    xv = Xv[k - 1] + (s - hist) / w
    d = max(v * tn - c * s * inv_k, 0.0)
    return d**ne - s * invK - xv, s, xv, tn


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _series_path_kernel(
    kinds, targets, v, c, ne, inv_k, invK, e_inf, arms, rates, E0, beta, mu, T, S, X, ok, resid
):  # pragma: no cover - numba
    """Node-by-node product integration of the brush + kernel + lever series (docstring
    of :func:`lee_radok_series_path`); per curve r its own node times T[r]."""
    n, M = targets.shape
    for r in range(n):
        q = 1.0 - beta[r]
        Tr = T[r]
        Xv = np.zeros(M)
        Tr[0] = 0.0
        S[r, 0] = 0.0
        X[r, 0] = 0.0
        good = True
        res = 0.0
        t_hold0 = 0.0
        for k in range(1, M):
            kd = kinds[k]
            tgt = targets[r, k]
            bdf = k >= 2 and kinds[k - 1] == kd
            if kd == NODE_HOLD:
                if kinds[k - 1] != NODE_HOLD:
                    t_hold0 = Tr[k - 1]
                tn = t_hold0 + tgt
                s = S[r, k - 1]
                hist, w = _hist_cw(tn, Tr, Xv, k, e_inf[r], arms[r], rates[r], E0[r], q, mu[r], bdf)
                Xv[k] = Xv[k - 1] + (s - hist) / w
                Tr[k] = tn
                S[r, k] = s
                X[r, k] = Xv[k] + s * invK[r]
                continue
            if kd == NODE_INDENTATION and inv_k[r] == 0.0:
                tn = tgt / v
                hist, w = _hist_cw(tn, Tr, Xv, k, e_inf[r], arms[r], rates[r], E0[r], q, mu[r], bdf)
                D = tgt**ne
                s = (hist + w * (D - Xv[k - 1])) / (1.0 + w * invK[r])
                Tr[k] = tn
                S[r, k] = s
                Xv[k] = D - s * invK[r]
                X[r, k] = D
                continue
            t0 = Tr[k - 1]
            if kd == NODE_INDENTATION:  # x = s, from the previous node's force
                lo = S[r, k - 1]
                step = S[r, k - 1] - S[r, k - 2] if k >= 2 else 0.0
            else:  # x = t, from just after the previous node
                lo = t0 * (1.0 + 1e-14) + 1e-300
                step = t0 - Tr[k - 2] if k >= 2 else 0.0
            g_lo, _, _, _ = _node_residual(
                kd,
                lo,
                tgt,
                Tr,
                Xv,
                k,
                v,
                c,
                ne,
                inv_k[r],
                invK[r],
                e_inf[r],
                arms[r],
                rates[r],
                E0[r],
                q,
                mu[r],
                bdf,
            )
            found = False
            g_hi = 0.0
            if kd == NODE_INDENTATION and g_lo > 0.0:
                # the force falls at this node (a viscous start-up): search below s_(k−1),
                # down to the force at which the node's time would be t_(k−1)
                hi, g_hi = lo, g_lo
                s_min = (v * t0 - tgt) / (c * inv_k[r])
                h = abs(step) if step != 0.0 else max(abs(g_lo), 1e-300)
                for _ in range(200):
                    lo = max(hi - h, s_min + 1e-9 * (hi - s_min))
                    g_lo, _, _, _ = _node_residual(
                        kd,
                        lo,
                        tgt,
                        Tr,
                        Xv,
                        k,
                        v,
                        c,
                        ne,
                        inv_k[r],
                        invK[r],
                        e_inf[r],
                        arms[r],
                        rates[r],
                        E0[r],
                        q,
                        mu[r],
                        bdf,
                    )
                    if g_lo < 0.0:
                        found = True
                        break
                    hi, g_hi = lo, g_lo
                    h *= 2.0
            # the upper end: the previous step, doubled until the sign changes
            if kd == NODE_INDENTATION:
                h = step if step > 0.0 else max(abs(g_lo), 1e-300)
            else:
                h = step if step > 0.0 else max(lo, 1e-9)
                h = max(h, (c * tgt * inv_k[r]) / v - t0 + 1e-300)
            if not found:
                hi = lo + h
            for _ in range(0 if found else 200):
                g_hi, _, _, _ = _node_residual(
                    kd,
                    hi,
                    tgt,
                    Tr,
                    Xv,
                    k,
                    v,
                    c,
                    ne,
                    inv_k[r],
                    invK[r],
                    e_inf[r],
                    arms[r],
                    rates[r],
                    E0[r],
                    q,
                    mu[r],
                    bdf,
                )
                if g_hi >= 0.0:
                    found = True
                    break
                lo, g_lo = hi, g_hi
                h *= 2.0
                hi = lo + h
            if not found or g_lo > 0.0:
                good = False
                for kk in range(k, M):
                    Tr[kk] = np.nan
                    S[r, kk] = np.nan
                    X[r, kk] = np.nan
                break
            # Illinois regula falsi on the bracket [lo, hi]
            side = 0
            tn = hi
            gn = g_hi
            x_prev = lo
            for _ in range(_NODE_ITERATIONS):
                tn = (lo * g_hi - hi * g_lo) / (g_hi - g_lo)
                if not (lo < tn < hi):
                    tn = 0.5 * (lo + hi)
                if abs(tn - x_prev) <= 1e-15 * abs(tn):  # converged to rounding
                    break
                x_prev = tn
                gn, _, _, _ = _node_residual(
                    kd,
                    tn,
                    tgt,
                    Tr,
                    Xv,
                    k,
                    v,
                    c,
                    ne,
                    inv_k[r],
                    invK[r],
                    e_inf[r],
                    arms[r],
                    rates[r],
                    E0[r],
                    q,
                    mu[r],
                    bdf,
                )
                if gn == 0.0:
                    break
                if gn > 0.0:
                    hi, g_hi = tn, gn
                    if side == 1:
                        g_lo *= 0.5
                    side = 1
                else:
                    lo, g_lo = tn, gn
                    if side == -1:
                        g_hi *= 0.5
                    side = -1
                if hi - lo <= 4e-16 * max(abs(hi), abs(lo)):
                    break
            gn, s, xv, tn = _node_residual(
                kd,
                tn,
                tgt,
                Tr,
                Xv,
                k,
                v,
                c,
                ne,
                inv_k[r],
                invK[r],
                e_inf[r],
                arms[r],
                rates[r],
                E0[r],
                q,
                mu[r],
                bdf,
            )
            Tr[k] = tn
            S[r, k] = s
            Xv[k] = xv
            X[r, k] = xv + s * invK[r]
            res = max(res, abs(gn) / max(abs(X[r, k]), 1e-300))
        ok[r] = good
        resid[r] = res


@dataclass(frozen=True)
class SeriesPath:
    """Node times, force and indentation of :func:`lee_radok_series_path` (n, M).

    ``ok`` is False for a curve whose node could not be bracketed (its later nodes NaN);
    ``max_residual`` the largest residual of a node equation relative to δⁿ there.
    """

    t_s: FloatArray
    force_N: FloatArray
    indentation_m: FloatArray
    ok: NDArray[np.bool_]
    max_residual: FloatArray


def lee_radok_series_path(
    kinds: ArrayLike,
    targets: ArrayLike,
    kernel: RelaxationKernel,
    prefactor: float,
    exponent: float,
    velocity_m_per_s: float,
    spring_constant_N_per_m: ArrayLike = np.inf,
    series_modulus_Pa: ArrayLike = np.inf,
) -> SeriesPath:
    """A loading path from the contact point of a brush spring in series with a general
    relaxation kernel under a tip, the lever in series (MODEL.md §10, §12).

    In Lee–Radok variables (s = F/c, X = δⁿ; c, n of the tip) the cell is the brush
    spring K (stage 1) in series with the kernel E(t) of :class:`RelaxationKernel`:

        X = s/K + X_v,    s(t) = ∫₀ᵗ E(t − τ) dX_v(τ)        (Eq. 8's series, MODEL.md §12)

    and the lever adds δ = vt − F/k (piezo at velocity v from the contact at t = 0, the
    cell at rest there). X_v is taken piecewise linear between the nodes, which makes the
    integral the product integration of :func:`lee_radok_force` (analytic weights from
    Φ = ∫E): s_k = H_k(t_k) + w_k(t_k)(X_v,k − X_v,k−1). Each node prescribes one thing
    and one scalar equation gives the rest, solved by bracketing and Illinois regula
    falsi to rounding (each trial recomputes the O(k) history):

    ``NODE_INDENTATION``
        δ_k given (so X_k), the unknown s: t = (δ_k + cs/k)/v, G(s) = s − H(t) −
        w(t)(X_k − s/K − X_v,k−1), increasing in s (t rises with s; H and w fall with t
        for a non-increasing E). A rigid lever (k = ∞) fixes t = δ_k/v and s follows in
        closed form.
    ``NODE_FORCE``
        F_k given (the approach to a trigger): G(t) = (vt − F_k/k)ⁿ − s/K − X_v(t).
    ``NODE_HOLD``
        the previous node's force held (a constant-force pause, feedback on), the target
        the time since the pause began: X_v,k = X_v,k−1 + (s − H)/w explicitly (the creep
        of :func:`lee_radok_indentation`), X = X_v + s/K.

    K = ∞ (no brush) and an SLS kernel (e_∞ + one arm) reduce this to the approach of
    :mod:`brushmap.forward.segmented_steady` (tested against it). The cost is
    O(M²·iterations) per curve, compiled with numba over curves and nodes.

    Parameters
    ----------
    kinds : int array (M,)
        Node kinds (node 0 is the contact point; its kind and target are ignored).
    targets : ndarray (n, M) or (M,)
        δ [m], F [N] or the hold's elapsed time [s] per node.
    kernel : RelaxationKernel
        E(t) per curve (n rows), in the tip's modulus convention.
    prefactor, exponent : float
        c and n of the tip (F = c E δⁿ).
    velocity_m_per_s : float
        v > 0.
    spring_constant_N_per_m : float or ndarray (n,)
        Lever k (``inf``: rigid).
    series_modulus_Pa : float or ndarray (n,)
        K of the brush (``inf``: no brush).

    Returns
    -------
    SeriesPath

    Raises
    ------
    ValueError
        Node kinds that are not the three above, a velocity or spring constant ≤ 0, a
        series modulus ≤ 0, a vanishing kernel.
    """
    kd = np.ascontiguousarray(np.asarray(kinds, dtype=np.int64))
    if kd.ndim != 1 or kd.size < 2:
        raise ValueError("kinds must be a 1-D array of at least 2 nodes")
    if not np.isin(kd[1:], (NODE_HOLD, NODE_INDENTATION, NODE_FORCE)).all():
        raise ValueError("kinds must be NODE_HOLD, NODE_INDENTATION or NODE_FORCE")
    n = kernel.n_curves
    tg = np.ascontiguousarray(np.broadcast_to(np.asarray(targets, dtype=float), (n, kd.size)))
    if not np.isfinite(tg[:, 1:]).all():
        raise ValueError("targets must be finite")
    v = float(velocity_m_per_s)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"velocity_m_per_s must be finite and > 0, got {v!r}")
    k = np.broadcast_to(np.asarray(spring_constant_N_per_m, dtype=float), (n,))
    K = np.broadcast_to(np.asarray(series_modulus_Pa, dtype=float), (n,))
    if (k <= 0).any() or np.isnan(k).any():
        raise ValueError("spring_constant_N_per_m must be > 0")
    if (K <= 0).any() or np.isnan(K).any():
        raise ValueError("series_modulus_Pa must be > 0 (inf: no brush)")
    kr = kernel
    if not (
        kr.relaxed_Pa
        + kr.arm_moduli_Pa.sum(axis=1)
        + kr.power_law_modulus_Pa
        + kr.newtonian_viscosity_Pa_s
        > 0
    ).all():
        raise ValueError("the kernel must not vanish (no modulus and no viscosity)")
    inv_k = np.ascontiguousarray(np.where(np.isinf(k), 0.0, 1.0 / k))
    invK = np.ascontiguousarray(np.where(np.isinf(K), 0.0, 1.0 / K))
    c = float(prefactor)
    ne = float(exponent)
    tg = tg.copy()
    tg[:, kd == NODE_FORCE] /= c  # the kernel's unknown is s = F/c
    T = np.empty((n, kd.size))
    S = np.empty((n, kd.size))
    X = np.empty((n, kd.size))
    ok = np.empty(n, dtype=np.bool_)
    resid = np.empty(n)
    _series_path_kernel(
        kd,
        tg,
        v,
        c,
        ne,
        inv_k,
        invK,
        *(
            np.ascontiguousarray(a, dtype=float)
            for a in (
                kr.relaxed_Pa,
                kr.arm_moduli_Pa,
                kr.arm_rates_per_s,
                kr.power_law_modulus_Pa,
                kr.power_law_exponent,
                kr.newtonian_viscosity_Pa_s,
            )
        ),
        T,
        S,
        X,
        ok,
        resid,
    )
    with np.errstate(invalid="ignore"):
        delta = np.where(X >= 0, np.maximum(X, 0.0) ** (1.0 / ne), np.nan)
    return SeriesPath(T, c * S, delta, ok, resid)
