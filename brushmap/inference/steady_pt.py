"""The steady-state feature route written once for NumPy and PyTensor (differentiable).

This is route 3 of MODEL.md §5 restricted to **stage 1** of the brush law, the
form the inference model needs: every operation is a NumPy/PyTensor ufunc, so
the same code gives NumPy values (posterior predictive, checks) and a PyTensor
graph whose gradient NUTS uses. Complex arithmetic is written with real and
imaginary parts (PyTensor's complex gradients are not relied on).

Equations (per cell; K = λE_b, L = l_b + l_v, E₂ = e₀ + e₁, r = L/l_v)
----------------------------------------------------------------------
operators (Eq. 8, e₀/e₁/α form of :mod:`brushmap.forward.cell`)
    p₁ = (K + E₂)/(α(K + e₀)), q₀ = r K e₀/(K + e₀), q₁ = r K E₂/(α(K + e₀)).
quasi-static force (Eqs. 14–18, ramp z = z₀ + vt; :mod:`brushmap.forward.quasistatic`)
    h = S/(k_c L), D = p₁ + q₁h, β = (1 + q₀h)/D, c₁ = q₀v/(LD),
    c₀ = (q₀z₀/L + q₁v/L)/D, A₁ = c₁/β, A₀ = (c₀ − A₁)/β,
    σ(0⁺) = z₀ q₁/((p₁ + q₁h)L), F(T) = S[A₀ + A₁T + (σ(0⁺) − A₀)e^{−βT}].
harmonic response (Eq. 12; :func:`brushmap.forward.dynamic.steady_state`)
    Z = S(q₀ + iωq₁)/((1 + iωp₁)L), U = A(H_A/(1 + H_P Z) − 1),
    slow pole s_p = −(L + H_s S q₀)/(L p₁ + H_s S q₁), transient amplitude
    c = L(1 + p₁s_p)/(L p₁ + H_s S q₁) · Aω/(s_p² + ω²).
features (closed-form DFT of :func:`brushmap.forward.features._steady_spectral`)
    X_exp(k) = c(1 − rⁿ)/(1 − r e^{−2πik/n}), r = e^{s_p/f_s};
    X_kf = −(n/2) i U + X_exp(k_f); ``hf_amplitude_m`` = 2|X_kf|/n,
    ``hf_phase_rad`` = wrap(arg X_kf + π/2), ``lf_amplitude_m`` =
    max(|X_exp(0)|/n, 2|X_exp(1)|/n); ``peak_interval_Hz`` = k_f/T − (0 or 1/T).

Assumption (stage 1 only)
-------------------------
The cells stay in stage 1 of the brush law for the whole record, i.e. the
quasi-static stress σ(T) stays below the critical stress λE_b1ε_c. For the
built-in ``cervical`` scene σ(T) ≤ 17 Pa over 5000 population cells while
σ_c ≥ 75 Pa, so stage 2 is never reached and the short brush of a cancerous
(double-brush) cell does not enter the features. :func:`check_stage_one`
asserts this at run time for given cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..forward.cantilever import beam_properties
from ..forward.dynamic import beam_coefficients
from ..scene import Scene, sweep_feature_names

__all__ = [
    "LIKELIHOOD_FEATURES",
    "SteadyConstants",
    "StageTwoError",
    "check_stage_one",
    "operators",
    "quasistatic_force",
    "series_features",
    "series_moduli",
    "steady_constants",
    "steady_features",
]


class StageTwoError(ValueError):
    """A cell would reach stage 2 of the brush law, outside the inference model."""


@dataclass(frozen=True)
class SteadyConstants:
    """Per-scene constants of the steady route (beam coefficients at each frequency)."""

    contact_area_m2: float
    spring_constant_N_per_m: float
    cell_length_m: float
    area_ratio: float
    step_m: float
    velocity_m_per_s: float
    amplitude_m: float
    record_s: float
    sample_rate_Hz: float
    frequencies_Hz: tuple[float, ...]
    H_A_re: tuple[float, ...]
    H_A_im: tuple[float, ...]
    H_P_re: tuple[float, ...]
    H_P_im: tuple[float, ...]
    static_compliance_m_per_N: float
    kind: str

    @property
    def n_samples(self) -> int:
        return int(round(self.record_s * self.sample_rate_Hz))

    def feature_names(self) -> dict[str, tuple[str, int]]:
        """Map feature name → (kind, frequency index) of the features this route gives."""
        out: dict[str, tuple[str, int]] = {"qs_force_N": ("qs", 0)}
        if self.kind == "force-clamp":
            out.update(
                hf_amplitude_m=("amp", 0),
                hf_phase_rad=("phase", 0),
                lf_amplitude_m=("lf", 0),
                peak_interval_Hz=("interval", 0),
            )
        else:
            for j, f in enumerate(self.frequencies_Hz):
                na, nph = sweep_feature_names(f)
                out[na] = ("amp", j)
                out[nph] = ("phase", j)
        return out


def steady_constants(scene: Scene) -> SteadyConstants:
    """Beam coefficients and protocol constants of ``scene`` (computed once per scene).

    Raises
    ------
    ValueError
        For a relaxation scene (no dithering; not covered by the inference model).
    """
    p = scene.protocol
    if p.kind not in ("force-clamp", "sweep"):
        raise ValueError(
            f"scene {scene.name!r}: inference supports force-clamp and sweep protocols, "
            f"not {p.kind!r}"
        )
    bp = beam_properties(scene.cantilever)
    freqs = np.asarray(p.dither_frequency_Hz, dtype=np.float64)
    co = beam_coefficients(scene.cantilever, 2 * np.pi * freqs, scene.solver.dqm_points)
    return SteadyConstants(
        contact_area_m2=float(bp.contact_area_m2),
        spring_constant_N_per_m=float(bp.spring_constant_N_per_m),
        cell_length_m=float(scene.cell.cell_length_m),
        area_ratio=float(scene.cell.area_ratio),
        step_m=float(p.step_m),
        velocity_m_per_s=float(p.velocity_m_per_s),
        amplitude_m=float(p.dither_amplitude_m),
        record_s=float(p.record_s),
        sample_rate_Hz=float(p.sample_rate_Hz),
        frequencies_Hz=tuple(float(f) for f in freqs),
        H_A_re=tuple(float(v) for v in co.H_A.real),
        H_A_im=tuple(float(v) for v in co.H_A.imag),
        H_P_re=tuple(float(v) for v in co.H_P_m_per_N.real),
        H_P_im=tuple(float(v) for v in co.H_P_m_per_N.imag),
        static_compliance_m_per_N=float(co.static_compliance_m_per_N),
        kind=p.kind,
    )


#: Features the likelihood may use. ``peak_interval_Hz`` is left out: on the steady
#: route it is k_f/T or k_f/T − 1/T (a discrete switch, not differentiable) and over
#: the cervical population it is 100 Hz for every cell, so it carries no information.
LIKELIHOOD_FEATURES_FORCE_CLAMP = ("qs_force_N", "hf_amplitude_m", "hf_phase_rad", "lf_amplitude_m")
LIKELIHOOD_FEATURES = LIKELIHOOD_FEATURES_FORCE_CLAMP


# --------------------------------------------------------------------------- complex helpers
def _cmul(a, b):
    return a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]


def _cdiv(a, b, xp):
    d = b[0] * b[0] + b[1] * b[1]
    return (a[0] * b[0] + a[1] * b[1]) / d, (a[1] * b[0] - a[0] * b[1]) / d


def _cabs(a, xp):
    return xp.sqrt(a[0] * a[0] + a[1] * a[1])


def wrap_phase(phi, xp=np):
    """Wrap to (−π, π] (same convention as :func:`brushmap.forward.features.wrap_phase`)."""
    return np.pi - xp.mod(np.pi - phi, 2 * np.pi)


# --------------------------------------------------------------------------- route
def operators(K, lb, e0, e1, alpha, lv: float):
    """p₁, q₀, q₁ of Eq. 8 for finite K = λE_b (stage 1)."""
    E2 = e0 + e1
    r = (lb + lv) / lv
    frac = K / (K + e0)
    ratio = (K + E2) / (K + e0)
    return ratio / alpha, r * frac * e0, r * frac * E2 / alpha


def quasistatic_force(p1, q0, q1, L, c: SteadyConstants, xp=np):
    """F(T) and σ(T) of the ramp z₀ + vt from rest (closed form of Eqs. 15–18, stage 1)."""
    S = c.contact_area_m2
    h = S / (c.spring_constant_N_per_m * L)
    D = p1 + q1 * h
    beta = (1 + q0 * h) / D
    c1 = q0 * c.velocity_m_per_s / (L * D)
    c0 = (q0 * (c.step_m / L) + q1 * c.velocity_m_per_s / L) / D
    A1 = c1 / beta
    A0 = (c0 - A1) / beta
    s0 = c.step_m / ((p1 + q1 * h) * L / q1)
    T = c.record_s
    sigma = A0 + A1 * T + (s0 - A0) * xp.exp(-beta * T)
    return S * sigma, sigma


def _spectral(p1, q0, q1, L, c: SteadyConstants, j: int, xp):
    """(X_kf re/im, a0, a1) at frequency j (closed-form DFT bins)."""
    S = c.contact_area_m2
    A = c.amplitude_m
    f = c.frequencies_Hz[j]
    w = 2 * np.pi * f
    n = c.n_samples
    fs = c.sample_rate_Hz
    # Z = S (q0 + i w q1) / ((1 + i w p1) L)
    Z = _cdiv((S * q0, S * w * q1), (L + 0.0 * p1, L * w * p1), xp)
    HP = (c.H_P_re[j], c.H_P_im[j])
    HA = (c.H_A_re[j], c.H_A_im[j])
    den = _cmul(HP, Z)
    den = (1.0 + den[0], den[1])
    ratio = _cdiv((HA[0] + 0.0 * Z[0], HA[1] + 0.0 * Z[1]), den, xp)
    U = (A * (ratio[0] - 1.0), A * ratio[1])
    Hs = c.static_compliance_m_per_N
    dd = L * p1 + Hs * S * q1
    sp = -(L + Hs * S * q0) / dd
    res = L * (1 + p1 * sp) / dd
    camp = res * A * w / (sp**2 + w**2)
    r = xp.exp(sp / fs)
    rn = xp.exp(sp * n / fs)
    num = camp * (1 - rn)
    kf = int(round(f * c.record_s))

    def x_exp(k: int):
        th = -2 * np.pi * k / n
        return _cdiv((num, 0.0 * num), (1 - r * np.cos(th), -r * np.sin(th)), xp)

    xk = x_exp(kf)
    # -(n/2) i U = (n/2) (U_im, -U_re)
    X = (0.5 * n * U[1] + xk[0], -0.5 * n * U[0] + xk[1])
    a0 = xp.abs(num / (1 - r)) / n
    a1 = 2 * _cabs(x_exp(1), xp) / n
    return X, a0, a1, kf


def steady_features(K, lb, e0, e1, alpha, c: SteadyConstants, names=None, xp=np) -> dict:
    """Features of the steady route, stage 1, for NumPy arrays (``xp=np``) or PyTensor tensors.

    Parameters
    ----------
    K, lb, e0, e1, alpha
        λE_b [Pa], l_b [m], e₀, e₁ [Pa], α [1/s] (broadcasting arrays or tensors).
    c
        :func:`steady_constants` of the scene.
    names
        Features wanted (default: all of :meth:`SteadyConstants.feature_names`).
    xp
        ``numpy`` or ``pytensor.tensor``.

    Returns
    -------
    dict
        Feature name → array/tensor. ``hf_phase*`` is wrapped to (−π, π].
    """
    table = c.feature_names()
    names = list(table) if names is None else list(names)
    for nm in names:
        if nm not in table:
            raise KeyError(f"feature {nm!r} is not given by the steady route of this scene")
    lv = c.cell_length_m
    p1, q0, q1 = operators(K, lb, e0, e1, alpha, lv)
    L = lb + lv
    return _assemble(p1, q0, q1, L, c, table, names, xp)


def _assemble(p1, q0, q1, L, c, table, names, xp) -> dict:
    """Named steady-route features from the cell operators (shared by both entry points)."""
    out = {}
    cache: dict[int, tuple] = {}
    for nm in names:
        kind, j = table[nm]
        if kind == "qs":
            out[nm] = quasistatic_force(p1, q0, q1, L, c, xp)[0]
            continue
        if j not in cache:
            cache[j] = _spectral(p1, q0, q1, L, c, j, xp)
        X, a0, a1, kf = cache[j]
        if kind == "amp":
            out[nm] = 2 * _cabs(X, xp) / c.n_samples
        elif kind == "phase":
            out[nm] = wrap_phase(xp.arctan2(X[1], X[0]) + np.pi / 2, xp)
        elif kind == "lf":
            out[nm] = xp.maximum(a0, a1)
        else:  # interval
            df = 1.0 / c.record_s
            out[nm] = kf * df - xp.where(a0 > a1, 0.0, df)
    return out


def series_moduli(K, e0, e1, alpha, xp=np):
    """(a, g, αᵢ): the three combinations of (K, e₀, e₁, α) that the features see.

    a = K e₀/(K + e₀) (relaxed), g = K E₂/(K + E₂) (glassy; E₂ = e₀ + e₁) are the
    brush and the SLS in series over the length l_v, and αᵢ = α(K + e₀)/(K + E₂)
    is the cell's relaxation rate (Eq. 10 with r = 1: e₀ᵢ/r = a, (e₀ᵢ + e₁ᵢ)/r = g).
    The strain length cancels: at r = L/l_v the operators of Eq. 8 scale q₀, q₁ by r
    and every feature divides them by L, so the features are those of a cell with
    l_b = 0 (brush length only through K).
    """
    E2 = e0 + e1
    return K * e0 / (K + e0), K * E2 / (K + E2), alpha * (K + e0) / (K + E2)


def series_features(a, g, ai, c: SteadyConstants, names=None, xp=np) -> dict:
    """Features of the steady route (stage 1) written in the series moduli (a, g, αᵢ).

    The forward map of the likelihood: p₁ = 1/αᵢ, q₀ = a, q₁ = g/αᵢ and L = l_v
    (see :func:`series_moduli`); equal to :func:`steady_features` for any l_b.
    ``peak_interval_Hz`` is not offered (not differentiable; see
    :data:`LIKELIHOOD_FEATURES`).
    """
    table = c.feature_names()
    names = [n for n in table if n != "peak_interval_Hz"] if names is None else list(names)
    p1 = 1.0 / ai
    q0 = a
    q1 = g / ai
    L = c.cell_length_m
    if "peak_interval_Hz" in names:
        raise KeyError("peak_interval_Hz is not a likelihood feature")
    return _assemble(p1, q0, q1, L, c, table, names, xp)


def check_stage_one(K, lb, e0, e1, alpha, critical_strain, c: SteadyConstants) -> np.ndarray:
    """Boolean mask of cells whose quasi-static stress would reach stage 2 (σ(T) ≥ Kε_c).

    Within stage 1, σ(t) is a line plus one exponential (convex or concave), so
    its maximum over [0, T] is at an end: σ(0⁺) or σ(T).
    """
    p1, q0, q1 = operators(K, lb, e0, e1, alpha, c.cell_length_m)
    L = lb + c.cell_length_m
    _, sigma = quasistatic_force(p1, q0, q1, L, c, np)
    h = c.contact_area_m2 / (c.spring_constant_N_per_m * L)
    s0 = c.step_m * q1 / ((p1 + q1 * h) * L)
    peak = np.maximum(sigma, s0)
    with np.errstate(invalid="ignore"):
        return np.asarray(peak >= K * np.asarray(critical_strain, dtype=np.float64))
