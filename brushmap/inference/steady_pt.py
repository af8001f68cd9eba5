"""The steady-state feature route for the likelihood: NumPy values and a PyTensor graph.

This is route 3 of MODEL.md §5 restricted to **stage 1** of the brush law, the
form the inference model needs. The physics is not written here: Eq. 8
(:func:`brushmap.forward.cell.operators`), the quasi-static closed form
(:func:`brushmap.forward.quasistatic.ramp_force_N`), the harmonic response and
the closed-form DFT (:func:`brushmap.forward.steady.steady_features`) and
``wrap_phase`` are the forward model's own functions, written once over an array
namespace; this module passes them ``pytensor.tensor`` (or ``numpy``) and the
per-scene constants. Every operation is elementwise, so the graph fuses into one
kernel and its gradient is what NUTS uses; complex arithmetic is carried as
(re, im) pairs of real tensors (:class:`brushmap.forward.steady.PairComplex`).

Entry points
------------
:func:`steady_features`
    From the raw parameters (K = λE_b, l_b, e₀, e₁, α).
:func:`series_features`
    From the series moduli (a, g, αᵢ) of :func:`series_moduli` — the
    likelihood's forward map, in which the brush length has cancelled.

Series strain (MODEL.md §3, Eq. 5 → 6)
--------------------------------------
:func:`steady_constants` carries the scene's ``[cell] series_strain``;
:func:`steady_features` (raw parameters) applies it through
:func:`brushmap.forward.cell.series_brush_modulus`. :func:`series_moduli` and
:func:`series_features` take the modulus that enters Eq. 8: λE_b when printed,
λ C k_b l_v when consistent — a likelihood parametrised by "log λE_b" must
build that modulus's prior accordingly (l_v in place of l_b) under
``consistent``, where l_b leaves the single-stage features altogether.

Measured protocols (``segmented`` scenes)
-----------------------------------------
:func:`steady_constants` of a segmented scene is a :class:`SegmentedConstants`, and the
same entry points give its features — ``qs_force_N`` at the indentation δ* of the
approach (cantilever compliance included; a fixed number of Newton steps) and the HF
pair of every modulation with that segment's excitation and frequency and the scene's
beam damping — from :mod:`brushmap.forward.segmented_steady` (NumPy and PyTensor, the
same code). The excitation amplitudes are scene constants (the derived scene of a
measured map holds the median over its pixels), so the compiled density is keyed by the
scene hash as for any scene. Decision, measured on the shared microrheology map
(``benchmarks/bench_infer_microrheology.py``): the pixels' excitation differs from the
median by at most 0.87 %, an amplitude shift of at most 0.23 noise sd at 1–100 Hz
(0.32 at 300 Hz); folding each pixel's own excitation into its amplitudes (U is linear
in A) moves the posterior means of the series moduli by at most 0.21 posterior sd — so
per-pixel excitation inputs are not needed.

Curved tips (``[contact]`` sphere, cone, pyramid; MODEL.md §10)
---------------------------------------------------------------
:class:`SteadyConstants` carries the tip (``contact``), and the features are those of
:func:`brushmap.forward.contact_steady.contact_steady_features` (force-clamp, sweep) or
of the segmented route's Lee–Radok approach (measured protocols) — the NumPy forward's
own code. The tip acts with the series modulus (Eq. 8 times l_v/L,
:func:`brushmap.forward.cell.tip_stage_operators`), so the brush length cancels as on
the column and the three series moduli (a, g, αᵢ) span the features.
Written over ``pytensor.tensor`` the curved tip's graph unrolls every Runge–Kutta step,
Lee–Radok node and Newton step (measured: forward 31 s, gradient 475 s to compile; the
11-channel microrheology density not compiled after 42 min), so in the likelihood
(``xp`` not NumPy) :func:`series_features` of a curved tip is one Op,
:class:`brushmap.inference.feature_op.CurvedTipFeatures`: the NumPy forward and its
central-difference Jacobian (compile in seconds; accuracy in that module).
:func:`steady_features` of raw parameters keeps the unrolled graph (a cross-check).
:func:`quasistatic_force` and :func:`check_stage_one` are the column's; the curved
tip's stage check is the forward's
(:func:`brushmap.forward.validity.contact_steady_validity`).

Assumption (stage 1 only)
-------------------------
The cells stay in stage 1 of the brush law for the whole record, i.e. the
quasi-static stress σ(t) stays below the critical stress λE_b1ε_c. For the
built-in ``cervical`` scene σ(T) ≤ 17 Pa over 5000 population cells while
σ_c ≥ 75 Pa, so stage 2 is never reached and the short brush of a cancerous
(double-brush) cell does not enter the features. :func:`check_stage_one`
asserts this at run time for given cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..forward import cell as _cell
from ..forward import contact_steady as _contact_steady
from ..forward import quasistatic as _quasistatic
from ..forward import segmented_steady as _segmented
from ..forward import steady as _steady
from ..forward.contact import contact_law
from ..forward.segmented_steady import SegmentedSetup, segmented_setup_fields
from ..forward.steady import SteadySetup, setup_fields
from ..forward.steady import wrap_phase as _wrap_phase
from ..scene import Scene

__all__ = [
    "GRAPH_MODULES",
    "LIKELIHOOD_FEATURES",
    "LIKELIHOOD_FEATURES_FORCE_CLAMP",
    "SegmentedConstants",
    "SteadyConstants",
    "StageTwoError",
    "check_stage_one",
    "operators",
    "quasistatic_force",
    "series_features",
    "series_moduli",
    "steady_constants",
    "steady_features",
    "wrap_phase",
]

#: Modules whose source the likelihood graph is built from (a compiled-density cache
#: keyed on the model's source must include them).
GRAPH_MODULES = (_cell, _quasistatic, _steady, _segmented, _contact_steady)


class StageTwoError(ValueError):
    """A cell would reach stage 2 of the brush law, outside the inference model."""


@dataclass(frozen=True)
class SteadyConstants(SteadySetup):
    """Per-scene constants of the steady route (beam coefficients at each frequency),
    plus the scene's known cell constants l_v and λ and its cell law (``[cell]
    series_strain``, ``critical_brush_strain_tensile``; MODEL.md §3)."""

    cell_length_m: float
    area_ratio: float
    series_strain: str = "printed"
    critical_strain_tensile: float | None = None
    contact: _contact_steady.ContactSteadySetup | None = None


@dataclass(frozen=True)
class SegmentedConstants(SegmentedSetup):
    """Per-scene constants of a measured (``segmented``) protocol's steady route
    (:class:`brushmap.forward.segmented_steady.SegmentedSetup`: the approach, the
    indentation δ* of ``qs_force_N``, each modulation's frequency, *scene* excitation
    amplitude and beam coefficients with the scene's damping), plus the same cell
    constants as :class:`SteadyConstants`."""

    cell_length_m: float = 0.0
    area_ratio: float = 0.0
    series_strain: str = "printed"
    critical_strain_tensile: float | None = None


def steady_constants(scene: Scene) -> SteadyConstants | SegmentedConstants:
    """Beam coefficients and protocol constants of ``scene`` (computed once per scene).

    A ``segmented`` scene (a measured protocol) gets :class:`SegmentedConstants`.

    Raises
    ------
    ValueError
        For a relaxation scene (no dithering; not covered by the inference model).
    """
    p = scene.protocol
    t = scene.cell.critical_brush_strain_tensile
    cell = dict(
        cell_length_m=float(scene.cell.cell_length_m),
        area_ratio=float(scene.cell.area_ratio),
        series_strain=scene.cell.series_strain,
        critical_strain_tensile=None if t is None else float(t),
    )
    if p.kind == "segmented":
        return SegmentedConstants(**segmented_setup_fields(scene), **cell)
    if p.kind not in ("force-clamp", "sweep"):
        raise ValueError(
            f"scene {scene.name!r}: inference supports force-clamp, sweep and segmented "
            f"protocols, not {p.kind!r}"
        )
    contact = None
    if scene.contact.shape != "column":  # a curved tip (MODEL.md §10): forward.contact_steady
        contact = _contact_steady.contact_steady_setup(contact_law(scene.contact))
    return SteadyConstants(**setup_fields(scene), **cell, contact=contact)


#: Features the likelihood may use. ``peak_interval_Hz`` is left out: on the steady
#: route it is k_f/T or k_f/T − 1/T (a discrete switch, not differentiable) and over
#: the cervical population it is 100 Hz for every cell, so it carries no information.
LIKELIHOOD_FEATURES_FORCE_CLAMP = ("qs_force_N", "hf_amplitude_m", "hf_phase_rad", "lf_amplitude_m")
LIKELIHOOD_FEATURES = LIKELIHOOD_FEATURES_FORCE_CLAMP


def wrap_phase(phi, xp=np):
    """Wrap to (−π, π] (:func:`brushmap.forward.steady.wrap_phase`)."""
    return _wrap_phase(phi, xp)


def operators(K, lb, e0, e1, alpha, lv: float, xp=np):
    """p₁, q₀, q₁ of Eq. 8 for finite K = λE_b (:func:`brushmap.forward.cell.operators`)."""
    return _cell.operators(K, e0, e1, alpha, lb, lv, xp=xp)


def quasistatic_force(p1, q0, q1, L, c: SteadyConstants, xp=np):
    """F(T) and σ(T) of the ramp z₀ + vt from rest (closed form of Eqs. 15–18, stage 1)."""
    F = _quasistatic.ramp_force_N(
        p1,
        q0,
        q1,
        L,
        c.contact_area_m2,
        c.spring_constant_N_per_m,
        c.step_m,
        c.velocity_m_per_s,
        c.record_s,
        xp,
    )
    return F, F / c.contact_area_m2


def _features(p1, q0, q1, L, c, names, xp) -> dict:
    if isinstance(c, SegmentedSetup):
        sg = None
        if xp is not np:  # PyTensor: the root's derivative from one Newton step
            from pytensor.gradient import disconnected_grad as sg
        return _segmented.segmented_steady_features(
            p1, q0, q1, L, c, names=names, xp=xp, stop_gradient=sg
        )

    if getattr(c, "contact", None) is not None:  # a curved tip: the same code as forward
        # the tip acts with the series modulus, Eq. 8 times l_v/L (tip_stage_operators)
        rho = c.cell_length_m / L
        return _contact_steady.contact_steady_features(
            p1, q0 * rho, q1 * rho, c, c.contact, names, xp
        )

    def qs():
        return quasistatic_force(p1, q0, q1, L, c, xp)[0]

    return _steady.steady_features(p1, q0, q1, L, c, qs_force=qs, names=names, xp=xp)


def steady_features(K, lb, e0, e1, alpha, c: SteadyConstants, names=None, xp=np) -> dict:
    """Features of the steady route, stage 1, for NumPy arrays (``xp=np``) or PyTensor tensors.

    Parameters
    ----------
    K, lb, e0, e1, alpha
        λE_b [Pa], l_b [m], e₀, e₁ [Pa], α [1/s] (broadcasting arrays or tensors).
        The scene's ``series_strain`` decides the modulus that enters Eq. 8
        (:func:`brushmap.forward.cell.series_brush_modulus`).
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
    lv = c.cell_length_m
    Ks = _cell.series_brush_modulus(K, lb, lv, c.series_strain)
    p1, q0, q1 = operators(Ks, lb, e0, e1, alpha, lv, xp)
    return _features(p1, q0, q1, lb + lv, c, names, xp)


def series_moduli(K, e0, e1, alpha, xp=np):
    """(a, g, αᵢ): the three combinations of (K, e₀, e₁, α) that the features see.

    K is the brush modulus that enters Eq. 8: λE_b for ``series_strain =
    "printed"``, λ C k_b l_v for ``"consistent"``
    (:func:`brushmap.forward.cell.series_brush_modulus`).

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
    if "peak_interval_Hz" in names:
        raise KeyError("peak_interval_Hz is not a likelihood feature")
    if xp is not np and is_curved_tip(c):  # one Op: the NumPy forward and its Jacobian
        from .feature_op import curved_tip_features  # imports PyTensor

        return curved_tip_features(_numpy_series_features, a, g, ai, c, names)
    p1 = 1.0 / ai
    q0 = a
    q1 = g / ai
    return _features(p1, q0, q1, c.cell_length_m, c, names, xp)


def _numpy_series_features(a, g, ai, c, names) -> dict:
    """:func:`series_features` in NumPy: the forward the curved-tip Op evaluates."""
    return series_features(a, g, ai, c, names=names, xp=np)


def is_curved_tip(c) -> bool:
    """Whether the constants ``c`` are those of a sphere, cone or pyramid (not the column)."""
    if isinstance(c, SegmentedSetup):
        return not c.is_column
    return getattr(c, "contact", None) is not None


def check_stage_one(K, lb, e0, e1, alpha, critical_strain, c: SteadyConstants) -> np.ndarray:
    """Boolean mask of cells whose quasi-static stress would leave stage 1 in the record.

    Stage 1 holds while −Kε_ct ≤ σ ≤ Kε_c (K = λE_b1; ε_ct = the scene's tensile
    critical strain, or ε_c: the symmetric law). Within stage 1, σ(t) is a line
    plus one exponential with at most one stationary point, so its range over
    [0, T] is that of σ(0⁺), σ(T) and σ(t*) (:mod:`brushmap.forward.quasistatic`).

    Raises
    ------
    ValueError
        For a segmented (measured) scene: its stages are the forward's business
        (:func:`brushmap.forward.segmented.segmented_steady_valid`).
    """
    if isinstance(c, SegmentedSetup):
        raise ValueError(
            "check_stage_one covers the force-clamp ramp; for a segmented scene use "
            "brushmap.forward.segmented.segmented_steady_valid"
        )
    lv = c.cell_length_m
    Ks = _cell.series_brush_modulus(K, lb, lv, c.series_strain)
    p1, q0, q1 = operators(Ks, lb, e0, e1, alpha, lv)
    L = lb + lv
    h = c.contact_area_m2 / (c.spring_constant_N_per_m * L)
    z0, v, T = c.step_m, c.velocity_m_per_s, c.record_s
    beta, c0, c1 = _quasistatic.stage_coefficients(p1, q0, q1, 0.0, L, h, z0, v)
    s0 = _quasistatic.step_stress(p1, q1, L, h, z0)
    ts = _quasistatic.stationary_time(0.0, s0, beta, c0, c1)
    ts = np.where(np.isfinite(ts) & (ts < T), ts, T)
    vals = [s0] + [_quasistatic.stage_stress(t, 0.0, s0, beta, c0, c1) for t in (T, ts)]
    eps_c = np.asarray(critical_strain, dtype=np.float64)
    eps_t = eps_c if c.critical_strain_tensile is None else c.critical_strain_tensile
    with np.errstate(invalid="ignore"):
        return np.asarray(
            (np.maximum.reduce(vals) >= K * eps_c) | (np.minimum.reduce(vals) <= -K * eps_t)
        )
