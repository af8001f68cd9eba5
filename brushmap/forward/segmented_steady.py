"""Steady route of a measured (``segmented``) protocol, written once over an array namespace.

The features of :func:`brushmap.forward.segmented.segmented_features` (route ``steady``)
that a likelihood needs — ``qs_force_N`` and the HF pair of every modulation segment —
as elementwise expressions in the cell operators p₁, q₀, q₁ of Eq. 8 (stage 1) and the
strain length L, for ``numpy`` arrays or ``pytensor.tensor`` tensors (``forward`` never
imports PyTensor; the caller passes the module, :mod:`brushmap.inference.steady_pt`).
Complex numbers are :class:`~brushmap.forward.steady.PairComplex` pairs outside NumPy.

Equations (MODEL.md §4, §6, §9; massless beam of Eq. 15a for the approach)
-------------------------------------------------------------------------
approach from the contact point (σ = 0, piezo travel H = vt, h = S/(k_c L))
    (p₁ + q₁h)σ̇ + (1 + q₀h)σ = q₀vt/L + q₁v/L, so σ(t) = A₀(1 − e^{−βt}) + A₁t with
    β = (1 + q₀h)/(p₁ + q₁h), A₁ = q₀v/(L(1 + q₀h)),
    A₀ = (v/L)(q₁ − q₀p₁)/(1 + q₀h)² (≥ 0: glassy above relaxed). The indentation (piezo
    travel past the contact minus the deflection, cantilever compliance included) is
    δ(t) = vt − Sσ(t)/k_c = s∞t − rA₀(1 − e^{−βt}), r = S/k_c, s∞ = v/(1 + q₀h).
``qs_force_N`` = Sσ(t*) with δ(t*) = δ* (the scene's ``[measured] qs_indentation_m``)
    δ is increasing and convex (δ″ = rβ²A₀e^{−βt} ≥ 0) between its tangent at 0,
    s₀t with s₀ = vp₁/(p₁ + q₁h), and its asymptote s∞t − rA₀; both lie below δ, so
    t₀ = min(δ*/s₀, (δ* + rA₀)/s∞) ≥ t* and Newton's method on δ(t) − δ* from t₀ descends
    monotonically to t*. The start is tightened by a third lower bound,
    1 − e^{−x} ≤ 2x/(2 + x) (x ≥ 0; the [1/1] Padé form), which turns δ ≥ δ_lb into the
    quadratic s∞βt² + (2s₀ − δ*β)t − 2δ* = 0 (solved without cancellation): t₀ =
    min(t_Padé, (δ* + rA₀)/s∞) — the tangent root δ*/s₀ is never smaller than t_Padé.
    Without the Padé bound a sharp kink (g/a ≫ 1, rA₀ ≫ δ*) needed > 12 steps; with it,
    :data:`NEWTON_STEPS` = 5 fixed steps (no data-dependent loop: a PyTensor graph of
    fixed size whose gradient is that of the iterate) reach the root to rounding:
    measured against mpmath at 60 digits (``tests/inference/test_segmented_likelihood.py``)
    ≤ 10⁻¹¹ relative after 3 steps for βt* from 5·10⁻⁶ to 4·10³, rA₀/δ* from 10⁻¹² to
    10¹⁰ and g/a from 1 + 10⁻⁶ to 10⁶. ``expm1`` keeps 1 − e^{−βt} exact at small βt.
    The NumPy route finds the same root by bracketed Newton on the piecewise plan
    (:func:`brushmap.forward.segmented.segmented_features`); the two agree to ≤ 10⁻¹⁰
    except where βt* ≲ 10⁻⁶ (a relaxation time ≫ the approach), where that route's
    A₀ + (σ_a − A₀)e^{−βτ} loses digits to cancellation (5.8·10⁻⁹ measured at
    βt* = 10⁻⁸; mpmath agrees with this module there).
modulation j (frequency f_j, measured excitation A_j, the scene's beam damping)
    the steady tip response U_j = A_j(H_A/(1 + H_P Z) − 1), Z = S E*(iω)/L
    (:func:`brushmap.forward.steady.harmonic_response` with segment j's amplitude and
    frequency); ``hf_amplitude_<f>Hz_m`` = |U_j|, ``hf_phase_<f>Hz_rad`` = arg U_j,
    against the fixed end's height (MODEL.md §6), wrapped to (−π, π].

Lever and contact shape (MODEL.md §10)
--------------------------------------
The lever's (H_A, H_P) come from :func:`brushmap.forward.lever.lever_coefficients`: the
DQM beam or the lumped lever (k and a drag on the base velocity). The equations above
are the column's. For a sphere, cone or pyramid (F = c E δⁿ, :mod:`.contact`):

approach (Lee–Radok, lever in series)
    F + p₁Ḟ = A₀δⁿ + p₁A_g d(δⁿ)/dt with δ = vt − F/k, A₀ = c E(∞), A_g = c E(0⁺) of the
    cell's Young's modulus (:func:`young_moduli`: the series modulus, Decision there).
    With Y = F − A_g δⁿ the law is Ẏ = −(Y + (A_g − A₀)δⁿ)/p₁, integrated exactly over a
    step with δⁿ linear in time: Y₊ = Y e^{−x} − (A_g − A₀)(s₀φ_a + s₁φ_b), x = h/p₁,
    φ_b = 1 − (1 − e^{−x})/x, φ_a = (1 − e^{−x})/x − e^{−x} (L-stable at any rate). The
    nodes are uniform in δ (to δ*: ``qs_force_N``) or in F (to the trigger); each node's
    time step h solves δ₊ + F₊/k = v(t + h) by Newton from the glassy bound; two passes of
    M and 2M nodes are combined by Richardson extrapolation (:data:`LEE_RADOK_NODES`).
constant-force pause (creep)
    F = A₀s + p₁A_g ṡ at constant F: s = δⁿ = F/A₀ + (s_a − F/A₀)e^{−τq₀/q₁}.
modulations
    Z = (dF/dδ at δ₀)/E · E*(iω) = n c δ₀ⁿ⁻¹ E_series*(iω) (Alcaraz et al. 2003), δ₀ the
    crept indentation, in place of S E*/L in the response above.

What this module does not decide (the caller's job)
---------------------------------------------------
* The trigger: the measured approach stops at the setpoint F_sp, so a cell whose force
  at δ* exceeds F_sp gives no ``qs_force_N`` (NaN, flagged, in the NumPy route). Here the
  closed form is evaluated whatever the trigger (the force the approach *would* read at
  δ*); :func:`reaches_indentation` says where the approach reaches δ* first (F(t*) <
  F_sp; the NumPy route also needs one approach sample between t* and the trigger,
  a difference of one sample interval in force).
* Validity: stage 1 throughout and the start/stop ring-downs below the noise
  (:func:`brushmap.forward.segmented.segmented_steady_valid`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..scene import Scene, sweep_feature_names
from .cantilever import beam_properties
from .lever import lever_coefficients, lever_spring_constant_N_per_m
from .steady import _cabs, _cangle, harmonic_response, wrap_phase

__all__ = [
    "NEWTON_STEPS",
    "SegmentedSetup",
    "approach_force_at_indentation",
    "hold_relaxation",
    "modulation_response",
    "reaches_indentation",
    "segmented_setup",
    "segmented_setup_fields",
    "segmented_steady_features",
]

#: Newton steps of the indentation crossing (module docstring; measured, not guessed).
NEWTON_STEPS = 5


@dataclass(frozen=True)
class SegmentedSetup:
    """Per-scene constants of the segmented steady route (plain floats and tuples:
    hashable and picklable, a compiled likelihood is keyed on them).

    ``amplitudes_m`` are the scene's excitation amplitudes A_j of the modulation
    segments (the derived scene of a measured map holds the median over its pixels),
    ``setpoint_N`` the approach's trigger (NaN for an approach of fixed duration).
    """

    contact_area_m2: float
    spring_constant_N_per_m: float
    velocity_m_per_s: float
    qs_indentation_m: float
    setpoint_N: float
    frequencies_Hz: tuple[float, ...]
    amplitudes_m: tuple[float, ...]
    H_A_re: tuple[float, ...]
    H_A_im: tuple[float, ...]
    H_P_re: tuple[float, ...]
    H_P_im: tuple[float, ...]
    static_compliance_m_per_N: float
    kind: str = "segmented"
    #: duration of a constant-height hold right after the approach (NaN: none)
    hold_s: float = float("nan")
    #: duration of an approach without a trigger setpoint (NaN: triggered or not given)
    approach_s: float = float("nan")
    contact_shape: str = "column"
    contact_prefactor: float = float("nan")
    contact_exponent: float = 1.0
    contact_area_coeff: float = float("nan")
    contact_area_exponent: float = 0.0
    modulus_length_m: float = float("nan")
    creep_s: float = 0.0

    @property
    def is_column(self) -> bool:
        return self.contact_shape == "column"

    def feature_names(self) -> dict[str, tuple[str, int]]:
        """Map feature name → (kind, modulation index) of the features this route gives."""
        out: dict[str, tuple[str, int]] = {"qs_force_N": ("qs", 0)}
        if math.isfinite(self.hold_s) and (
            math.isfinite(self.setpoint_N) or math.isfinite(self.approach_s)
        ):
            for nm in ("relax_force_initial_N", "relax_force_final_N", "relax_rate_per_s"):
                out[nm] = ("relax", 0)
        for j, f in enumerate(self.frequencies_Hz):
            na, nph = sweep_feature_names(f)
            out[na] = ("amp", j)
            out[nph] = ("phase", j)
        return out


def segmented_setup_fields(scene: Scene) -> dict:
    """Field values of :class:`SegmentedSetup` for a segmented ``scene``.

    Raises
    ------
    ValueError
        For a scene that is not segmented, or whose approach does not start the protocol.
    """
    p = scene.protocol
    if p.kind != "segmented":
        raise ValueError(f"scene {scene.name!r}: protocol kind {p.kind!r} is not 'segmented'")
    segs = p.segments
    if not segs or segs[0].type != "approach":
        raise ValueError(f"scene {scene.name!r}: a segmented protocol must start with an approach")
    app = segs[0]
    bp = beam_properties(scene.cantilever)
    k = lever_spring_constant_N_per_m(scene.cantilever)
    mods = p.modulations
    freqs = np.array([m.frequency_Hz for m in mods], dtype=np.float64)
    if mods:
        co = lever_coefficients(scene.cantilever, 2 * np.pi * freqs, scene.solver.dqm_points)
        H_A, H_P, Hs = co.H_A, co.H_P_m_per_N, co.static_compliance_m_per_N
    else:
        H_A = H_P = np.zeros(0, dtype=complex)
        Hs = 1.0 / k
    target = scene.measured.qs_indentation_m
    hold = (
        float(segs[1].duration_s)
        if len(segs) > 1
        and segs[1].type == "pause"
        and segs[1].mode == "constant-height"
        and segs[1].duration_s is not None
        else float("nan")
    )
    contact = _contact_fields(scene)
    return dict(
        **contact,
        contact_area_m2=float(bp.contact_area_m2),
        spring_constant_N_per_m=float(k),
        velocity_m_per_s=float(app.velocity_m_per_s),
        qs_indentation_m=float("nan") if target is None else float(target),
        setpoint_N=float("nan") if app.setpoint_N is None else float(app.setpoint_N),
        frequencies_Hz=tuple(float(f) for f in freqs),
        amplitudes_m=tuple(float(m.amplitude_m) for m in mods),
        H_A_re=tuple(float(v) for v in np.real(H_A)),
        H_A_im=tuple(float(v) for v in np.imag(H_A)),
        H_P_re=tuple(float(v) for v in np.real(H_P)),
        H_P_im=tuple(float(v) for v in np.imag(H_P)),
        static_compliance_m_per_N=float(Hs),
        kind="segmented",
        hold_s=hold,
        approach_s=float("nan")
        if app.setpoint_N is not None or app.duration_s is None
        else float(app.duration_s),
    )


def creep_before_modulations(segments) -> tuple[float, object]:
    """The constant-force creep [s] between the approach and the first modulation, and the
    first segment there that is not a constant-force pause (None if every one is): what
    a route that linearises about the crept indentation δ₀ serves."""
    creep = 0.0
    for sg in segments[1:]:
        if sg.type == "modulation":
            break
        if not (sg.type == "pause" and sg.mode == "constant-force"):
            return creep, sg
        creep += float(sg.record_s)
    return creep, None


def _contact_fields(scene: Scene) -> dict:
    """The ``[contact]`` of a segmented scene for the Lee–Radok part (module docstring):
    the law's constants, l_v (the modulus's length, Decision (Young's modulus)) and the
    constant-force creep before the first modulation.

    Raises
    ------
    ValueError
        A non-column contact on a protocol this route does not serve for it: an approach
        without a trigger setpoint, or a constant-height pause before the first modulation.
    """
    ct = scene.contact
    if ct.shape == "column":
        return {}
    from .contact import contact_law

    law = contact_law(ct)
    segs = scene.protocol.segments
    if segs[0].setpoint_N is None:
        raise ValueError(
            f"scene {scene.name!r}: a {ct.shape} contact on the segmented steady route needs "
            "an approach that ends at a trigger setpoint (setpoint_N)"
        )
    creep, sg = creep_before_modulations(segs)
    if sg is not None:
        raise ValueError(
            f"scene {scene.name!r}: a {ct.shape} contact on the segmented steady route "
            f"serves constant-force pauses before the modulations, not a {sg.mode} "
            f"{sg.type} (the constant-height relaxation of a growing contact is not "
            "implemented on this route)"
        )
    return dict(
        contact_shape=ct.shape,
        contact_prefactor=float(law.prefactor),
        contact_exponent=float(law.exponent),
        contact_area_coeff=float(law.area_coeff),
        contact_area_exponent=float(law.area_exponent),
        modulus_length_m=float(scene.cell.cell_length_m),
        creep_s=creep,
    )


def segmented_setup(scene: Scene) -> SegmentedSetup:
    """:class:`SegmentedSetup` of a segmented scene (computed once per scene)."""
    return SegmentedSetup(**segmented_setup_fields(scene))


def _approach(p1, q0, q1, L, c: SegmentedSetup):
    """(β, A₀, A₁, s₀, s∞, r) of the approach from contact (module docstring)."""
    S, k, v = c.contact_area_m2, c.spring_constant_N_per_m, c.velocity_m_per_s
    h = S / (k * L)
    one_q0h = 1 + q0 * h
    D = p1 + q1 * h
    beta = one_q0h / D
    A1 = q0 * v / (L * one_q0h)
    A0 = (v / L) * (q1 - q0 * p1) / one_q0h**2
    return beta, A0, A1, v * p1 / D, v / one_q0h, S / k


def approach_force_at_indentation(
    p1, q0, q1, L, c: SegmentedSetup, xp=np, steps=None, stop_gradient=None
):
    """F(t*) = Sσ(t*) where the approach's indentation reaches δ* (stage 1; module
    docstring), by a fixed number of Newton steps from the tangent-line bound.

    Elementwise in any namespace ``xp``; ``steps`` defaults to :data:`NEWTON_STEPS`.
    The trigger is not applied (see :func:`reaches_indentation`).

    ``stop_gradient`` (for an automatic-differentiation namespace, e.g. PyTensor's
    ``disconnected_grad``): the iterates are taken as constants and one more Newton
    step, differentiated, gives the root's derivative — at a converged root
    t = t̂ − g(t̂)/g′(t̂) has dt/dθ = −(∂g/∂θ)/g′, the implicit-function derivative.
    Decision, measured: differentiating through the unrolled steps made PyTensor's
    rewrites of the likelihood's gradient take 125 s (qs_force_N alone) against a few
    seconds with the one differentiated step.
    """
    beta, A0, A1, s0, sinf, r = _approach(p1, q0, q1, L, c)
    d = c.qs_indentation_m
    rA0 = r * A0

    def newton(t, beta, rA0, sinf):
        em1 = xp.expm1(-beta * t)  # e^{−βt} − 1 without cancellation at small βt
        g = sinf * t + rA0 * em1 - d
        dg = sinf - rA0 * beta * (1 + em1)
        return t - g / dg

    n = NEWTON_STEPS if steps is None else int(steps)
    sg = stop_gradient if stop_gradient is not None else (lambda x: x)
    cb, cr, cs, c0 = (sg(x) for x in (beta, rA0, sinf, s0))
    # start: the smaller root of two lower bounds of δ (module docstring), both ≥ t*
    B = 2 * c0 - d * cb
    disc = xp.sqrt(B * B + 8 * cs * cb * d)
    t_pade = xp.where(B >= 0, 4 * d / (B + disc), (disc - B) / (2 * cs * cb))
    t = xp.minimum(t_pade, (d + cr) / cs)
    if stop_gradient is None:
        for _ in range(n):
            t = newton(t, beta, rA0, sinf)
    else:
        for _ in range(max(n - 1, 0)):
            t = newton(t, cb, cr, cs)
        t = newton(sg(t), beta, rA0, sinf)
    sigma = A1 * t - A0 * xp.expm1(-beta * t)
    return c.contact_area_m2 * sigma


def hold_relaxation(p1, q0, q1, L, c: SegmentedSetup, xp=np, steps=None, stop_gradient=None):
    """``relax_*`` of a constant-height hold right after the approach (stage 1).

    The approach stops where σ(t) = A₁t − A₀(e^{−βt} − 1) reaches σ_sp = F_sp/S (the
    trigger, t_sp), or after its duration t_sp = T_a when it has no setpoint; then the
    piezo height H = v t_sp is held and the same series equation with Ḣ = 0,
    (p₁ + q₁h)σ̇ + (1 + q₀h)σ = q₀H/L, relaxes σ exponentially at the same β to
    σ∞ = q₀H/(L(1 + q₀h)) = A₁ t_sp. So

    * ``relax_force_initial_N`` = S σ(t_sp): F_sp for a triggered approach (the same for
      every cell, so the likelihood leaves it out), the force after T_a otherwise,
    * ``relax_force_final_N`` = S A₁ t_sp,
    * ``relax_rate_per_s`` = β = (1 + q₀h)/(p₁ + q₁h),

    the closed forms of the NumPy steady route (:mod:`brushmap.forward.segmented`: F∞ =
    S q₀(H/L − ε_s)/(1 + q₀h) with ε_s = 0 from the contact point).

    The trigger time: σ is increasing and concave (σ″ = −A₀β²e^{−βt} ≤ 0), so Newton's
    method on σ(t) − σ_sp from a point left of the root rises monotonically to it. The
    start is the larger of two lower bounds of t_sp: the root of the upper bound
    A₁t + A₀ and that of A₁t + 2A₀βt/(2 + βt) (1 − e^{−x} ≤ 2x/(2 + x), x ≥ 0, solved as a
    quadratic without cancellation). ``steps`` (default :data:`NEWTON_STEPS` + 3) fixed
    steps; ``stop_gradient`` as in :func:`approach_force_at_indentation`.
    """
    beta, A0, A1, _, _, _ = _approach(p1, q0, q1, L, c)
    S = c.contact_area_m2
    if not math.isfinite(c.setpoint_N):  # an approach of fixed duration: no root to find
        t = c.approach_s + 0.0 * beta
        return {
            "relax_force_initial_N": S * (A1 * t - A0 * xp.expm1(-beta * t)),
            "relax_force_final_N": S * A1 * t,
            "relax_rate_per_s": beta,
        }
    sp = c.setpoint_N / S

    def newton(t, beta, A0, A1):
        em1 = xp.expm1(-beta * t)
        g = A1 * t - A0 * em1 - sp
        dg = A1 + A0 * beta * (1 + em1)
        return t - g / dg

    n = NEWTON_STEPS + 3 if steps is None else int(steps)
    sg = stop_gradient if stop_gradient is not None else (lambda x: x)
    cb, c0, c1 = (sg(x) for x in (beta, A0, A1))
    B = 2 * c1 + 2 * c0 * cb - sp * cb
    disc = xp.sqrt(B * B + 8 * c1 * cb * sp)
    t_pade = xp.where(B >= 0, 4 * sp / (B + disc), (disc - B) / (2 * c1 * cb))
    t = xp.maximum(t_pade, (sp - c0) / c1)
    if stop_gradient is None:
        for _ in range(n):
            t = newton(t, beta, A0, A1)
    else:
        for _ in range(max(n - 1, 0)):
            t = newton(t, cb, c0, c1)
        t = newton(sg(t), beta, A0, A1)
    return {
        "relax_force_initial_N": c.setpoint_N + 0.0 * t,
        "relax_force_final_N": S * A1 * t,
        "relax_rate_per_s": beta + 0.0 * t,
    }


# --------------------------------------------------------------------------- Lee–Radok
#: Nodes of the approach's Lee–Radok integration: two passes of M and 2M uniform nodes,
#: combined by Richardson extrapolation (the step is second order). Measured against
#: scipy's Radau (rtol 1e-12) over 60 cells of the broad prior of the shared map's scene
#: (αᵢ 7e-5–8 /s, g/a ≤ 220): one pass of 12 nodes errs by ≤ 1.5e-4 (force at δ*) and
#: 6.9e-4 (indentation at the trigger); with Richardson M = 6 by ≤ 4.4e-6 and 8.9e-5,
#: M = 4 by ≤ 1.2e-5 and 1.8e-4 (3–4 orders below the 2 % force noise). M = 4: the
#: PyTensor graph of the likelihood is unrolled over the nodes, and its compile time grows
#: with them (qs_force_N alone with M = 3, no Richardson: 15 s, 61 s with the gradient).
LEE_RADOK_NODES = 4
#: Richardson extrapolation of the passes of M and 2M nodes (module docstring).
LEE_RADOK_RICHARDSON = True
#: Grading exponent of the nodes (1: uniform; measured: gradings 1.5–3 toward the contact
#: point are 1.3–4× less accurate: the error sits far from it).
LEE_RADOK_GRADING = 1.0
#: Newton steps per node for its time step (measured: the start — the glassy bound — is
#: so close that one step gives the accuracy of three).
LEE_RADOK_NEWTON = 1


def young_moduli(p1, q0, q1, L, c: SegmentedSetup):
    """(A₀, A_g, p₁): c·E(∞), c·E(0⁺) of the contact law F = c E δⁿ and the rate 1/p₁.

    Decision (Young's modulus of a brush-coated cell under a curved tip): E(t) is the
    series modulus of the brush and the intracellular SLS, the operators of Eq. 8 scaled
    by l_v/L (their strain normalisation over l_v): relaxed a = Ke₀/(K + e₀), glassy
    g = KE₂/(K + E₂), rate αᵢ — the series moduli of
    :func:`brushmap.inference.steady_pt.series_moduli`. The column's layer length L = l_b
    + l_v is a property of the uniform column strain and does not enter a Hertz or
    Sneddon contact; with this reading the brush acts through K alone and the raw
    parameters and the series moduli give the same features (as for the column).
    """
    rho = c.modulus_length_m / L
    cc = c.contact_prefactor
    return cc * q0 * rho, cc * (q1 / p1) * rho, p1


def _lr_weights(h, p1, xp):
    """E = e^{−x}, φ_a, φ_b of the exponential step over x = h/p₁ (module docstring) and
    their derivatives with respect to h."""
    x = h / p1
    em = xp.expm1(-x)
    E = 1 + em
    one_E = -em
    phi_b = (x + em) / x
    phi_a = one_E / x - E
    dE = -E / p1
    dphi_b = (one_E / (x * x) - E / x) / p1
    dphi_a = (E / x - one_E / (x * x) + E) / p1
    return E, phi_a, phi_b, dE, dphi_a, dphi_b


def _lr_step(Y, s0, s1, h, A0, Ag, p1, xp):
    """Y after one exponential step with s = δⁿ linear in time over the step."""
    E, pa, pb, _, _, _ = _lr_weights(h, p1, xp)
    return Y * E - (Ag - A0) * (s0 * pa + s1 * pb)


def _newton(resid, h0, params, steps, stop_gradient):
    """Root of ``resid(h, *params) -> (r, dr/dh)`` by ``steps`` Newton steps from ``h0``.

    With ``stop_gradient`` the iterates use constant parameters and one last step,
    differentiated, gives the implicit-function derivative of the root (as
    :func:`approach_force_at_indentation`)."""
    if stop_gradient is None:
        h = h0
        for _ in range(steps):
            r, dr = resid(h, *params)
            h = h - r / dr
        return h
    sg = stop_gradient
    cp = tuple(sg(x) for x in params)
    h = sg(h0)
    for _ in range(steps - 1):
        r, dr = resid(h, *cp)
        h = h - r / dr
    h = sg(h)
    r, dr = resid(h, *params)
    return h - r / dr


def _nodes(end, i: int, N: int):
    return end * (i / N) ** LEE_RADOK_GRADING


def _richardson(one_pass, *args):
    """Passes of M and 2M nodes combined, (4 x_2M − x_M)/3 (second-order steps)."""
    M = LEE_RADOK_NODES
    if not LEE_RADOK_RICHARDSON:
        return one_pass(*args, M)
    a1, b1 = one_pass(*args, M)
    a2, b2 = one_pass(*args, 2 * M)
    return (4 * a2 - a1) / 3, (4 * b2 - b1) / 3


def lee_radok_to_indentation(
    p1, q0, q1, L, c: SegmentedSetup, delta_m: float, xp=np, stop_gradient=None
):
    """(F, t) where the approach's indentation first reaches ``delta_m`` (Lee–Radok with
    the lever in series, from the contact point; module docstring). Elementwise in any
    namespace ``xp``; the nodes are uniform in δ, the unknown of each node its time step;
    two passes and Richardson extrapolation (:data:`LEE_RADOK_NODES`)."""
    return _richardson(_to_indentation, p1, q0, q1, L, c, delta_m, xp, stop_gradient)


def lee_radok_to_force(p1, q0, q1, L, c: SegmentedSetup, force_N: float, xp=np, stop_gradient=None):
    """(δ, t) where the approach's force first reaches ``force_N`` (the trigger; Lee–Radok
    with the lever in series; module docstring). The nodes are uniform in F; two passes
    and Richardson extrapolation."""
    return _richardson(_to_force, p1, q0, q1, L, c, force_N, xp, stop_gradient)


def _to_indentation(p1, q0, q1, L, c, delta_m, xp, stop_gradient, N):
    A0, Ag, p1 = young_moduli(p1, q0, q1, L, c)
    n, k, v = c.contact_exponent, c.spring_constant_N_per_m, c.velocity_m_per_s
    zero = 0.0 * A0
    Y, t, F0 = zero, zero, zero
    d0 = s0 = 0.0
    for i in range(1, N + 1):
        d1 = _nodes(float(delta_m), i, N)
        s1 = d1**n

        def resid(h, Y, F0, A0, Ag, p1, d0=d0, d1=d1, s0=s0, s1=s1):
            E, pa, pb, dE, dpa, dpb = _lr_weights(h, p1, xp)
            F1 = Y * E - (Ag - A0) * (s0 * pa + s1 * pb) + Ag * s1
            dF = Y * dE - (Ag - A0) * (s0 * dpa + s1 * dpb)
            return h - (d1 - d0 + (F1 - F0) / k) / v, 1 - dF / (k * v)

        # start above the root: the glassy increment is the largest force increment
        h0 = (d1 - d0 + Ag * (s1 - s0) / k) / v
        h = _newton(resid, h0, (Y, F0, A0, Ag, p1), LEE_RADOK_NEWTON, stop_gradient)
        Y = _lr_step(Y, s0, s1, h, A0, Ag, p1, xp)
        F0 = Y + Ag * s1
        t = t + h
        d0, s0 = d1, s1
    return F0, t


def _to_force(p1, q0, q1, L, c, force_N, xp, stop_gradient, N):
    A0, Ag, p1 = young_moduli(p1, q0, q1, L, c)
    n, k, v = c.contact_exponent, c.spring_constant_N_per_m, c.velocity_m_per_s
    zero = 0.0 * A0
    Y, t, d0, s0 = zero, zero, zero, zero
    F0 = 0.0
    for i in range(1, N + 1):
        F1 = _nodes(float(force_N), i, N)
        dFn = F1 - F0

        def resid(h, Y, d0, s0, A0, Ag, p1, F1=F1, dFn=dFn):
            E, pa, pb, dE, dpa, dpb = _lr_weights(h, p1, xp)
            d1 = d0 + v * h - dFn / k
            s1 = d1**n
            ds = n * d1 ** (n - 1) * v
            r = Y * E - (Ag - A0) * (s0 * pa + s1 * pb) + Ag * s1 - F1
            dr = Y * dE - (Ag - A0) * (s0 * dpa + s1 * dpb + pb * ds) + Ag * ds
            return r, dr

        # start below the root: s₁ ≥ s₀ + ΔF/A_g (the glassy increment is the largest)
        h0 = ((s0 + dFn / Ag) ** (1.0 / n) - d0 + dFn / k) / v
        h = _newton(resid, h0, (Y, d0, s0, A0, Ag, p1), LEE_RADOK_NEWTON + 1, stop_gradient)
        d1 = d0 + v * h - dFn / k
        s1 = d1**n
        Y = _lr_step(Y, s0, s1, h, A0, Ag, p1, xp)
        t = t + h
        d0, s0, F0 = d1, s1, F1
    return d0, t


def operating_indentation(p1, q0, q1, L, c: SegmentedSetup, xp=np, stop_gradient=None):
    """δ₀ of the modulations: the approach's indentation at the trigger, crept at
    constant force over the constant-force pauses before the first modulation
    (F = A₀s + p₁A_g ṡ at constant F: s = F/A₀ + (s_a − F/A₀)e^{−τ q₀/q₁}; module
    docstring)."""
    A0, Ag, p1 = young_moduli(p1, q0, q1, L, c)
    F = c.setpoint_N
    d_a, _ = lee_radok_to_force(p1, q0, q1, L, c, F, xp, stop_gradient)
    n = c.contact_exponent
    if c.creep_s <= 0:
        return d_a
    s_inf = F / A0
    s = s_inf + (d_a**n - s_inf) * xp.exp(-c.creep_s * A0 / (p1 * Ag))
    return s ** (1.0 / n)


def reaches_indentation(force_N, c: SegmentedSetup) -> np.ndarray:
    """Where the approach reaches δ* before its trigger: F(δ*) < F_sp (NumPy; all True
    for an approach without a setpoint — its duration is then the scene's business)."""
    F = np.asarray(force_N, dtype=np.float64)
    if not math.isfinite(c.setpoint_N):
        return np.isfinite(F)
    with np.errstate(invalid="ignore"):
        return np.isfinite(F) & (F < c.setpoint_N)


@dataclass(frozen=True)
class _ModulationView:
    """The fields :func:`brushmap.forward.steady.harmonic_response` reads, for one
    modulation segment (its own amplitude and frequency)."""

    contact_area_m2: float
    amplitude_m: float
    frequencies_Hz: tuple[float]
    H_A_re: tuple[float]
    H_A_im: tuple[float]
    H_P_re: tuple[float]
    H_P_im: tuple[float]
    static_compliance_m_per_N: float


def modulation_response(
    p1, q0, q1, L, c: SegmentedSetup, j: int, xp=np, amplitude_m=None, stiffness_factor=None
):
    """Steady complex deflection amplitude U_j of modulation j (module docstring).

    ``amplitude_m`` overrides the scene's A_j (a scalar or an array/tensor of per-cell
    excitations; U is linear in it). ``stiffness_factor`` (a non-column contact) is
    (dF/dδ at δ₀)/E·l_v = n c δ₀ⁿ⁻¹ l_v per cell, which takes the place of S in
    Z = S E*(iω)/L: Z = (dF/dδ at δ₀)/E · E_series*(iω) (Alcaraz et al. 2003; the series
    modulus of :func:`young_moduli`).
    """
    view = _ModulationView(
        c.contact_area_m2 if stiffness_factor is None else stiffness_factor,
        1.0,
        (c.frequencies_Hz[j],),
        (c.H_A_re[j],),
        (c.H_A_im[j],),
        (c.H_P_re[j],),
        (c.H_P_im[j],),
        c.static_compliance_m_per_N,
    )
    U1, _, _ = harmonic_response(p1, q0, q1, L, view, 0, xp)
    A = c.amplitudes_m[j] if amplitude_m is None else amplitude_m
    return U1 * A


def segmented_steady_features(
    p1, q0, q1, L, c: SegmentedSetup, names=None, xp=np, amplitudes=None, stop_gradient=None
) -> dict:
    """Named features of the segmented steady route (stage 1) in any namespace ``xp``.

    Parameters
    ----------
    p1, q0, q1, L
        Operators of Eq. 8 and the strain length (arrays or tensors).
    c
        :func:`segmented_setup` of the scene.
    names
        Features wanted (default: all of :meth:`SegmentedSetup.feature_names`).
    amplitudes
        Optional mapping modulation index j → excitation amplitude (per-cell arrays or
        tensors) replacing the scene's A_j.
    stop_gradient
        Passed to :func:`approach_force_at_indentation` (a differentiable namespace's
        "treat as constant").

    Returns
    -------
    dict
        Feature name → array/tensor; phases wrapped to (−π, π]; ``qs_force_N`` without
        the trigger (:func:`reaches_indentation`).
    """
    table = c.feature_names()
    names = list(table) if names is None else list(names)
    out = {}
    cache: dict[int, object] = {}
    hold = None
    factor = None
    for nm in names:
        if nm not in table:
            raise KeyError(f"feature {nm!r} is not given by the segmented steady route")
        kind, j = table[nm]
        if kind == "relax":
            if hold is None:
                hold = hold_relaxation(p1, q0, q1, L, c, xp, stop_gradient=stop_gradient)
            out[nm] = hold[nm]
            continue
        if kind == "qs":
            if not math.isfinite(c.qs_indentation_m):
                raise KeyError("qs_force_N needs the scene's [measured] qs_indentation_m")
            if c.is_column:
                out[nm] = approach_force_at_indentation(
                    p1, q0, q1, L, c, xp, stop_gradient=stop_gradient
                )
            else:
                out[nm] = lee_radok_to_indentation(
                    p1, q0, q1, L, c, c.qs_indentation_m, xp, stop_gradient
                )[0]
            continue
        if not c.is_column and factor is None:
            d0 = operating_indentation(p1, q0, q1, L, c, xp, stop_gradient)
            n = c.contact_exponent
            factor = n * c.contact_prefactor * d0 ** (n - 1.0) * c.modulus_length_m
        if j not in cache:
            amp = None if amplitudes is None else amplitudes.get(j)
            cache[j] = modulation_response(p1, q0, q1, L, c, j, xp, amp, factor)
        U = cache[j]
        if kind == "amp":
            out[nm] = _cabs(U, xp)
        else:
            out[nm] = wrap_phase(_cangle(U, xp), xp)
    return out
