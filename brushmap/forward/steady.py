"""Steady-state route (MODEL.md §5.3), written once over an array namespace.

Features only, no time series, vectorised over cells. The functions that carry
the physics take the array module ``xp`` — ``numpy`` for batches of cells, or
``pytensor.tensor`` for the differentiable likelihood of
:mod:`brushmap.inference.steady_pt` (``forward`` never imports PyTensor; the
caller passes the module). Complex numbers are native ``complex128`` arrays
under NumPy and (re, im) pairs of real tensors otherwise (:class:`PairComplex`;
PyTensor's complex gradients are not relied on); the route is written once as
complex expressions over either.

Equations (per cell; L = l_b + l_v; operators p₁, q₀, q₁ of Eq. 8)
--------------------------------------------------------------------
harmonic response (Eq. 12)
    The tip response at ω is bilinear in the tip impedance Z = S E*(iω)/L,
    E* = (q₀ + iωq₁)/(1 + iωp₁): the bending deflection relative to the base is
    Δu = Im(U e^{iωt}), U = A(H_A/(1 + H_P Z) − 1), with the beam coefficients
    H_A(ω), H_P(ω) of :func:`beam_coefficients` (once per cantilever and ω).
slow transient
    Starting the dithering from rest also excites the cell's slow mode: with the
    beam quasi-static at that rate (H_P(s) = H_P(0) = H_s, error O(s²/ω₁²)) the
    pole s_p = −(L + H_s S q₀)/(L p₁ + H_s S q₁) carries c e^{s_p t},
    c = L(1 + p₁s_p)/(L p₁ + H_s S q₁) · Aω/(s_p² + ω²).
features (closed-form DFT, MODEL.md §6)
    The sinusoid fills bin k_f = fT only; the exponential gives
    X_k = c(1 − rⁿ)/(1 − r e^{−2πik/n}), r = e^{s_p/f_s}, whose magnitude falls
    monotonically with k, so bins 0, 1 and k_f suffice:
    X_kf = (n/2) U e^{−iπ/2} + X_exp(k_f); ``hf_amplitude_m`` = 2|X_kf|/n,
    ``hf_phase_rad`` = wrap(arg X_kf + π/2), ``lf_amplitude_m`` =
    max(|X_exp(0)|/n, 2|X_exp(1)|/n), ``peak_interval_Hz`` = k_f/T − (0 or 1/T).
quasi-static channel
    ``qs_force_N`` from the closed form of :mod:`brushmap.forward.quasistatic`.

What the route leaves out is the beam's own start-up ring-down (τ = 2Q/ω₁) and
the beam inertia in the slow transient; where that matters, and where a brush
changes stage during the record, the route refuses (validity Decision of
MODEL.md §5; :mod:`brushmap.forward.validity`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..scene import Cantilever, Scene, sweep_feature_names
from .cantilever import beam_properties, dqm_beam_stable
from .cell import StageOperators

FloatArray = NDArray[np.float64]

__all__ = [
    "BeamCoefficients",
    "PairComplex",
    "SteadySetup",
    "beam_coefficients",
    "complex_unit",
    "harmonic_response",
    "steady_features",
    "steady_setup",
    "steady_state",
    "wrap_phase",
]


# --------------------------------------------------------------------------- beam part
@dataclass(frozen=True)
class BeamCoefficients:
    """H_A(ω), H_P(ω) of w_tip = H_A w₀ + H_P P (complex amplitudes), per frequency."""

    omega: FloatArray
    H_A: NDArray[np.complex128]
    H_P_m_per_N: NDArray[np.complex128]
    static_compliance_m_per_N: float


def beam_coefficients(
    cantilever: Cantilever, omega: FloatArray, dqm_points: int = 9
) -> BeamCoefficients:
    """Beam part of the steady-state route, computed once per scene and frequency."""
    bp = beam_properties(cantilever)
    beam = dqm_beam_stable(dqm_points)
    EI, m, l, gam = bp.EI_N_m2, bp.mass_per_length_kg_per_m, bp.length_m, bp.damping_N_s_per_m2
    b = beam.b_per_EI * l**3 / EI
    om = np.atleast_1d(np.asarray(omega, dtype=np.float64))
    n = beam.n_dof
    Zb = (-(m * om**2)[:, None, None] + 1j * (om * gam)[:, None, None]) * np.eye(
        n
    ) + EI / l**4 * beam.K
    rhs = np.stack([beam.r, beam.gP / l], axis=1).astype(complex)
    sol = np.linalg.solve(Zb, np.broadcast_to(rhs, (om.size, n, 2)))
    H = beam.a @ sol  # (n_om, 2)
    f_in = m * om**2 - 1j * gam * om  # F_in per unit w₀ (relative coordinates)
    H_A = 1.0 + (H[:, 0] + beam.rho * l**4 / EI) * f_in
    H_P = H[:, 1] + b
    static = float((beam.a @ np.linalg.solve(beam.K, beam.gP)) * l**3 / EI + b)
    return BeamCoefficients(om, H_A, H_P, static)


@dataclass(frozen=True)
class SteadySetup:
    """Per-scene constants of the steady route: protocol and beam coefficients per frequency.

    Plain floats and tuples (hashable, picklable: a compiled likelihood is keyed on them).
    """

    contact_area_m2: float
    spring_constant_N_per_m: float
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


def setup_fields(scene: Scene) -> dict:
    """Field values of :class:`SteadySetup` for a dynamic ``scene`` (also used by subclasses)."""
    p = scene.protocol
    bp = beam_properties(scene.cantilever)
    freqs = np.asarray(p.dither_frequency_Hz, dtype=np.float64)
    co = beam_coefficients(scene.cantilever, 2 * np.pi * freqs, scene.solver.dqm_points)
    return dict(
        contact_area_m2=float(bp.contact_area_m2),
        spring_constant_N_per_m=float(bp.spring_constant_N_per_m),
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


def steady_setup(scene: Scene) -> SteadySetup:
    """:class:`SteadySetup` of a dynamic (force-clamp or sweep) scene."""
    return SteadySetup(**setup_fields(scene))


# --------------------------------------------------------------------------- complex numbers
class PairComplex:
    """A complex number as a pair (re, im) of real arrays or tensors.

    Supports ``+ − * /`` with real operands (arrays, tensors, Python numbers),
    Python complex numbers and other pairs, so the route's complex expressions
    read the same as under NumPy. Division is the textbook formula
    (a + ib)/(c + id) = ((ac + bd) + i(bc − ad))/(c² + d²).
    """

    __slots__ = ("re", "im")
    __array_priority__ = 1000  # NumPy scalars defer to our reflected operators

    def __init__(self, re, im):
        self.re, self.im = re, im

    @staticmethod
    def _parts(x):
        if isinstance(x, PairComplex):
            return x.re, x.im, True
        if isinstance(x, complex):
            return x.real, x.imag, True
        return x, 0.0, False

    def __add__(self, o):
        a, b, _ = self._parts(o)
        return PairComplex(self.re + a, self.im + b)

    __radd__ = __add__

    def __sub__(self, o):
        a, b, _ = self._parts(o)
        return PairComplex(self.re - a, self.im - b)

    def __rsub__(self, o):
        a, b, _ = self._parts(o)
        return PairComplex(a - self.re, b - self.im)

    def __neg__(self):
        return PairComplex(-self.re, -self.im)

    def __mul__(self, o):
        a, b, cplx = self._parts(o)
        if not cplx:
            return PairComplex(self.re * a, self.im * a)
        return PairComplex(self.re * a - self.im * b, self.re * b + self.im * a)

    __rmul__ = __mul__

    def __truediv__(self, o):
        a, b, cplx = self._parts(o)
        if not cplx:
            return PairComplex(self.re / a, self.im / a)
        d = a * a + b * b
        return PairComplex((self.re * a + self.im * b) / d, (self.im * a - self.re * b) / d)

    def __rtruediv__(self, o):
        a, b, _ = self._parts(o)
        d = self.re * self.re + self.im * self.im
        return PairComplex((a * self.re + b * self.im) / d, (b * self.re - a * self.im) / d)


def complex_unit(xp):
    """The imaginary unit of namespace ``xp``: ``1j`` for NumPy, a :class:`PairComplex` else."""
    return 1j if xp is np else PairComplex(0.0, 1.0)


def _expi(theta: float, xp):
    """e^{iθ} of a Python float θ (a constant of the route).

    Outside NumPy, e^{i0} is the real 1: a PairComplex division by the real
    1 − r (r = e^{s_p/f_s} ≈ 1 − 1e-4) is rewritten by PyTensor's canonicaliser
    into an expanded (1 − r)⁴ that cancels to 0 (measured: ``lf_amplitude_m`` = inf).
    """
    if xp is np:
        return np.exp(1j * theta)
    if theta == 0.0:
        return 1.0
    return PairComplex(float(np.cos(theta)), float(np.sin(theta)))


def _rdiv(a, z, xp):
    """Real ``a`` over complex ``z`` (a tensor's ``/`` does not defer to :class:`PairComplex`)."""
    return a / z if xp is np or not isinstance(z, PairComplex) else z.__rtruediv__(a)


def _cabs(z, xp):
    if xp is np:
        return np.abs(z)
    if isinstance(z, PairComplex):
        return xp.sqrt(z.re * z.re + z.im * z.im)
    return xp.abs(z)


def _cangle(z, xp):
    if xp is np:
        return np.angle(z)
    return xp.arctan2(z.im, z.re)


def wrap_phase(phi, xp=np):
    """Wrap to (−π, π]."""
    if xp is np:
        phi = np.asarray(phi)
    return np.pi - xp.mod(np.pi - phi, 2 * np.pi)


# --------------------------------------------------------------------------- the route
def harmonic_response(p1, q0, q1, L, c: SteadySetup, j: int, xp=np):
    """Steady harmonic response U and slow transient (pole s_p, amplitude c) at frequency j.

    ``p1, q0, q1, L`` are the operators of Eq. 8 of the stage the cell is in and
    its total length (arrays or tensors); see the module docstring for the equations.
    Returns ``(U, pole_per_s, transient_m)``; U is complex (a :class:`PairComplex`
    outside NumPy).
    """
    i = complex_unit(xp)
    S = c.contact_area_m2
    A = c.amplitude_m
    w = 2 * np.pi * c.frequencies_Hz[j]
    H_A = complex(c.H_A_re[j], c.H_A_im[j])
    H_P = complex(c.H_P_re[j], c.H_P_im[j])
    Z = S * (q0 + i * w * q1) / ((1 + i * w * p1) * L)
    U = A * (H_A / (1 + H_P * Z) - 1.0)
    Hs = c.static_compliance_m_per_N
    den = L * p1 + Hs * S * q1
    sp = -(L + Hs * S * q0) / den
    res = L * (1 + p1 * sp) / den
    amp = res * A * w / (sp**2 + w**2)
    return U, sp, amp


def _spectral(p1, q0, q1, L, c: SteadySetup, j: int, xp):
    """(X_kf, a0, a1, k_f, U): the closed-form DFT bins of frequency j (module docstring)."""
    U, sp, amp = harmonic_response(p1, q0, q1, L, c, j, xp)
    n = c.n_samples
    fs = c.sample_rate_Hz
    kf = int(round(c.frequencies_Hz[j] * c.record_s))
    r = xp.exp(sp / fs)
    rn = xp.exp(sp * n / fs)

    def X_exp(k: int):
        return _rdiv(amp * (1 - rn), 1 - r * _expi(-2 * np.pi * k / n, xp), xp)

    # Im(U e^{iωt}) = |U| sin(ωt + arg U) → DFT bin k_f = (n/2)|U| e^{i(arg U − π/2)}
    Xk = 0.5 * n * U * _expi(-0.5 * np.pi, xp) + X_exp(kf)
    a0 = _cabs(X_exp(0), xp) / n
    a1 = 2 * _cabs(X_exp(1), xp) / n
    return Xk, a0, a1, kf, U


def steady_features(
    p1, q0, q1, L, c: SteadySetup, qs_force=None, names=None, xp=np, extras=None
) -> dict:
    """Named steady-route features from the cell operators (NumPy or PyTensor).

    Parameters
    ----------
    p1, q0, q1, L
        Operators of Eq. 8 (of the stage each cell is in) and l_b + l_v.
    c
        :func:`steady_setup` of the scene.
    qs_force
        ``qs_force_N`` per cell, or a callable returning it (evaluated only when
        asked for; :func:`brushmap.forward.quasistatic.ramp_force_N`).
    names
        Features wanted (default: all of :meth:`SteadySetup.feature_names`).
    extras
        A dict that receives ``extras["U"][j]``, the harmonic response U of each
        frequency computed (for the validity check, without a second pass).

    Returns
    -------
    dict
        Feature name → array/tensor; phases wrapped to (−π, π].
    """
    table = c.feature_names()
    names = list(table) if names is None else list(names)
    out = {}
    cache: dict[int, tuple] = {}
    for nm in names:
        if nm not in table:
            raise KeyError(f"feature {nm!r} is not given by the steady route of this scene")
        kind, j = table[nm]
        if kind == "qs":
            out[nm] = qs_force() if callable(qs_force) else qs_force
            continue
        if j not in cache:
            cache[j] = _spectral(p1, q0, q1, L, c, j, xp)
            if extras is not None:
                extras.setdefault("U", {})[j] = cache[j][4]
        X, a0, a1, kf, _ = cache[j]
        if kind == "amp":
            out[nm] = 2 * _cabs(X, xp) / c.n_samples
        elif kind == "phase":
            out[nm] = wrap_phase(_cangle(X, xp) + np.pi / 2, xp)
        elif kind == "lf":
            out[nm] = xp.where(a0 > a1, a0, a1)
        else:  # interval
            df = 1.0 / c.record_s
            out[nm] = kf * df - xp.where(a0 > a1, 0.0, df)
    return out


def steady_state(
    ops: StageOperators,
    stage: NDArray,
    coeffs: BeamCoefficients,
    j: int,
    contact_area_m2: float,
    amplitude_m: float,
) -> dict[str, NDArray]:
    """Steady harmonic response and slow transient of the dithering, per cell (NumPy).

    The operators of each cell's ``stage`` (0 or 1) in :func:`harmonic_response`
    with the beam coefficients ``coeffs`` at index ``j``. Returns ``U`` (complex
    amplitude, m), ``pole_per_s`` and ``transient_m``.
    """
    idx = np.arange(stage.shape[0])
    p1, q0, q1 = ops.p1_s[stage, idx], ops.q0_Pa[stage, idx], ops.q1_Pa_s[stage, idx]
    w = float(coeffs.omega[j])
    c = SteadySetup(
        contact_area_m2=contact_area_m2,
        spring_constant_N_per_m=float("nan"),
        step_m=0.0,
        velocity_m_per_s=0.0,
        amplitude_m=amplitude_m,
        record_s=float("nan"),
        sample_rate_Hz=float("nan"),
        frequencies_Hz=(w / (2 * np.pi),),
        H_A_re=(float(coeffs.H_A[j].real),),
        H_A_im=(float(coeffs.H_A[j].imag),),
        H_P_re=(float(coeffs.H_P_m_per_N[j].real),),
        H_P_im=(float(coeffs.H_P_m_per_N[j].imag),),
        static_compliance_m_per_N=coeffs.static_compliance_m_per_N,
        kind="force-clamp",
    )
    U, sp, amp = harmonic_response(p1, q0, q1, ops.total_length_m, c, 0, np)
    return {"U": U, "pole_per_s": sp, "transient_m": amp}
