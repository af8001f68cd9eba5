"""Forward model of measured AFM protocols: the ``segmented`` scene kind (MODEL.md §4, §9).

A ``segmented`` protocol is the measurement as the instrument ran it (issue 13 §1): an
**approach** from the contact point at velocity v until the force reaches the trigger
setpoint (or for a duration), **pauses** at constant height (stress relaxation) or at
constant force (feedback on: creep), and **modulation** segments in which the piezo height
oscillates as A sin 2πf(t − tⱼ) about its height at the segment start for whole periods,
each segment sampled at its own rate.

Conventions (MODEL.md §4)
-------------------------
The piezo moves the cantilever's fixed end toward the sample: its travel past the contact
point is the height H(t) (in the beam model the base displacement is w₀ = −H, positive w
pointing away from the cell). The cell deformation is Δd = H − u with u = w(l) − w(0) the
bending deflection the optical lever reads, the strain ε = Δd/(l_b + l_v), the force
F = Sσ. The indentation of a measured curve, height travel past the contact minus F/k, is
the same Δd. Signals are returned in these conventions (``curve_features`` module).

Routes
------
``exact`` — the time-domain route, vectorised over cells:

* **Approach and pauses** in closed form with the massless beam of Eq. 15a (u = F/k_c):
  with h = S/(k_c L), the cell law (Eq. 7) becomes
  (p₁ + q₁h)σ̇ + (1 + q₀h)σ = q₀(H/L − ε_s) + q₁Ḣ/L, so at prescribed height
  H = H_a + vτ, σ(τ) = A₀ + A₁τ + (σ_a − A₀)e^{−βτ} with β = (1 + q₀h)/(p₁ + q₁h)
  (Eq. 18); at constant force σ = σ_sp the strain creeps,
  ε(τ) = ε∞ + (ε_a − ε∞)e^{−q₀τ/q₁}, ε∞ = σ_sp/q₀ + ε_s, and the piezo height follows,
  H = L(ε + hσ_sp). The trigger time, the indentation crossing and stage switches are
  roots of "line + exponential" and are located per cell by bracketed Newton to machine
  precision. A two-stage brush may switch stage in the approach and the pauses before the
  first modulation (each piece is again closed form; a switch carries σ and the strain
  over continuously; the sign of σ̇ is the same on both sides, so there is no chattering).
* **Modulations** by linear superposition on top of that slow response: a sine of whole
  periods that stops is the same sine minus one started at its end (sin 2πf(t − tⱼ) =
  sin 2πf(t − tⱼ − Tⱼ)), so each modulation contributes the dithering response from rest
  started at tⱼ minus the one started at tⱼ + Tⱼ. A response whose start lies at the start
  of the segment being sampled is :func:`~brushmap.forward.exact.exact_lti` (the DQM beam
  with inertia, exact at the sample times); one that started earlier by a whole number of
  that segment's sample intervals is exact_lti over the longer record; an older one is the
  steady closed form (DQM steady state of :func:`~brushmap.forward.steady.steady_state`
  plus its slow cell-mode transient c e^{s_p τ}, force c/H_s), valid once its ring-down has
  died out: **bound** — the beam's modes decay at least at r = ω₁/2Q (Q ≥ ½; the slow root
  ω₁(1/2Q − √(1/4Q² − 1)) below), the start-up ring of a response has amplitude below
  a₀ = 2A(1 + ω/ω₁) (measured: 0.07 A at 300 Hz, Q = 20), so after the age
  G = ln(a₀/(10⁻⁹A))/(0.8 r) (≈ 29 ms for Q = 20) it is below 10⁻⁹ A (≈ 10⁻¹⁷ m, far below
  the 1.5 pm floor); G is raised where the slow transient's quasi-static-beam error
  |c|(s_p/ω₁)² e^{s_p τ} is larger. A response younger than G that is not on the grid
  raises :class:`~brushmap.forward.system.RouteError` (the fix: longer segments).
  The superposition needs a linear cell: the brush must keep one stage from the first
  modulation on (checked on every sample of the total stress; otherwise a RouteError
  naming the cell), and no constant-force pause may follow a modulation (the feedback
  would act on the modulation's ring-down; a RouteError).

  *Where the massless beam is used and why.* The beam's lowest mode is ω₁ = 2π·5.9 kHz
  (k_c = 9.73 mN/m keeps the geometry's frequencies). It follows a load that changes at
  the cell rates (β ≈ 0.1 s⁻¹, q₀/q₁ ≈ 0.07 s⁻¹) and the approach (v/Δd ~ 10 s⁻¹)
  quasi-statically: the lag is 1/(Qω₁) ≈ 1.3 µs, a relative force error ≈ Ḟ/(FQω₁) < 10⁻⁷.
  What the closed form leaves out: (i) the drag of the moving base γv, a uniform load that
  bends the beam by γvl⁴/(8EI) = 10 pm at 5 µm/s (present before the contact too, so a
  measured curve's baseline correction removes it; it vanishes when the approach stops,
  with a ring-down of 2Q/ω₁ ≈ 1 ms); (ii) the ring excited by the kink of Ḟ at the trigger,
  amplitude ≈ Δu̇/ω₁ ≲ 0.2 pm. Both are below the 1.5 pm amplitude floor and die out within
  a few ms, before the modulations of a measured protocol (0.5 s pause). The brute-force
  test (``tests/forward/test_segmented.py``) integrates the full DQM + cell system with
  base drag and measures the difference.

*Lever and contact shape (MODEL.md §10).* The exact route serves the paper's column on
the DQM beam: it refuses a lumped lever (its drag is not in the beam's time stepping)
and a sphere, cone or pyramid (its closed forms are the column's; not shown equal to
the reference for a growing contact), each with a route error naming it. The steady
route serves both: the lumped lever through :func:`brushmap.forward.lever.lever_coefficients`
(no start/stop ring: its validity bound keeps the slow leak only), the curved tips
through :mod:`.segmented_steady` (Lee–Radok along the approach and the constant-force
pause, modulations linearised at the crept indentation), stage 1 only — a cell whose
mean contact pressure F/A(δ) reaches σ_c is refused.

The exact route's **features** are the featurisation of :mod:`.curve_features` applied to
its signals (``force_at_indentation``, ``relaxation_features``, ``modulation_features``),
so they are what the data reader computes on the simulated curve.

``steady`` — features only, no time series: ``qs_force_N`` from the closed-form force at
the exact indentation crossing, ``relax_*`` from the hold's closed form (F(0⁺) = the force
at the hold's start, F∞ = S q₀(H/L − ε_s)/(1 + q₀h), β of Eq. 18 — equal to Eqs. 17–18
for a single-stage cell), each modulation from the steady tip response
(:func:`~brushmap.forward.steady.beam_coefficients`, ``steady_state``) with the segment's
amplitude and frequency (no ramp during a modulation). Its error against exact + lock-in
is measured (``benchmarks/bench_segmented.py``) and :func:`segmented_steady_valid` says
per cell where it is within the noise floor.

Decisions
---------
* Approach samples are the grid points k/f_s strictly before the end of the approach
  (the trigger or the duration); later segments have ``Segment.n_samples`` samples at
  their own rate from their start. A cell's qs indentation counts as reached only if a
  sample reaches it (both routes: the reader can see nothing else).
* A cell whose approach ends before the indentation ``[measured] qs_indentation_m`` gets
  ``qs_force_N = NaN``, flagged in :class:`FlaggedFeatures` with the reason (never silent).
* The indentation rises monotonically during the approach (dΔd/dt = v·p₁/(p₁ + q₁h) > 0 at
  the contact and rising), so its first crossing lies in the samples around the closed-form
  crossing: the exact route's features evaluate only those samples of the approach
  (identical to the featurisation of the whole curve; tested), not the whole approach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ..scene import Scene, Segment, sweep_feature_names
from .cantilever import BeamProperties, beam_properties
from .cell import CellLaw, CellParams, StageOperators
from .curve_features import (
    DEFAULT_DRIFT_ORDER,
    force_at_indentation,
    lockin_weights,
    modulation_features,
    relaxation_features,
    wrap_phase,
)
from .exact import exact_lti
from .lever import is_lumped, lever_coefficients, lever_spring_constant_N_per_m
from .steady import steady_state
from .system import Drive, RouteError

FloatArray = NDArray[np.float64]

__all__ = [
    "STEADY_TOLERANCE_SD",
    "FlaggedFeatures",
    "SegmentSignals",
    "SegmentedSignals",
    "ringdown_age_s",
    "segmented_features",
    "segmented_signals",
    "segmented_steady_valid",
]

#: Bound on stage switches within one segment (the law never chatters; see the docstring).
MAX_SWITCHES_PER_SEGMENT = 8
#: Ring-down tolerance relative to the modulation amplitude (module docstring, bound G).
RINGDOWN_TOL = 1e-9
#: Steady is valid where its error bound is within this many noise sd (segmented_steady_valid).
STEADY_TOLERANCE_SD = 0.5
#: Largest number of samples the approach signals may hold (cells × samples; 3 arrays of
#: 160 MB at the bound).
MAX_APPROACH_SAMPLES = 20_000_000

_EPS = np.finfo(float).eps


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class SegmentSignals:
    """Signals of one segment, like a measured curve's segment.

    ``t_s`` (n,) is the time since the segment's start, ``start_s`` (n_cells,) the start
    since the contact point (the approach's length differs per cell). ``height_m`` is the
    piezo travel toward the sample past the contact, ``deflection_m`` the bending
    deflection u = w(l) − w(0), ``force_N`` the interaction force Sσ, each
    ``(n_cells, n)``. Only the first ``n_valid[i]`` samples of cell i are samples (the
    approach ends at a different time per cell); the rest are NaN padding.
    """

    index: int
    type: str
    mode: str | None
    frequency_Hz: float | None
    sample_rate_Hz: float
    t_s: FloatArray
    start_s: FloatArray
    height_m: FloatArray
    deflection_m: FloatArray
    force_N: FloatArray
    n_valid: NDArray[np.int64]

    @property
    def indentation_m(self) -> FloatArray:
        """Cell deformation Δd = height − deflection (MODEL.md §4, §9)."""
        return self.height_m - self.deflection_m

    @property
    def fixed_end_height_m(self) -> FloatArray:
        """The fixed end's height as an instrument records it, positive away from the
        sample (−``height_m``, the dithering w₀ of MODEL.md §4): the excitation the
        modulation phase is taken against (MODEL.md §6)."""
        return -self.height_m


@dataclass(frozen=True)
class SegmentedSignals:
    """All segments of a segmented run, plus per-cell facts of the run.

    ``approach_end_s`` is the trigger time (or the approach duration), ``stage`` the
    brush stage (1 or 2) from the first modulation on, ``n_switches`` the stage switches
    before it.
    """

    segments: tuple[SegmentSignals, ...]
    approach_end_s: FloatArray
    stage: NDArray[np.int8]
    n_switches: NDArray[np.int64]
    route: str


class FlaggedFeatures(dict):
    """A features dict (name → array per cell) that also carries per-cell flags.

    ``flags[name]`` is a boolean array, True where ``name`` is NaN for a stated reason;
    ``notes[name]`` says why and how many (MODEL.md §9: never a silent NaN).
    """

    def __init__(self, data: dict, flags: dict | None = None, notes: dict | None = None):
        super().__init__(data)
        self.flags: dict[str, NDArray[np.bool_]] = dict(flags or {})
        self.notes: dict[str, str] = dict(notes or {})


# --------------------------------------------------------------------------- the massless law
@dataclass(frozen=True)
class _Law:
    """Constants of the massless-beam cell law of both stages (module docstring)."""

    p1: FloatArray  # (2, n)
    q0: FloatArray
    q1: FloatArray
    es: FloatArray
    sigma_c: FloatArray  # (n,)
    L: FloatArray
    h: FloatArray
    S: float
    k: float
    two_stage: NDArray[np.bool_]

    def take(self, name: str, stage: NDArray) -> FloatArray:
        return getattr(self, name)[stage, np.arange(stage.shape[0])]


def _law(
    cell: CellParams, bp: BeamProperties, k: float | None = None, law: CellLaw | None = None
) -> _Law:
    """Both stages' constants under the scene's cell law ``law`` (``[cell] series_strain``
    and the tensile critical strain: :meth:`CellLaw.of`; None is the printed default)."""
    ops = cell.stage_operators(law)
    S = bp.contact_area_m2
    k = bp.spring_constant_N_per_m if k is None else k
    L = ops.total_length_m
    return _Law(
        ops.p1_s,
        ops.q0_Pa,
        ops.q1_Pa_s,
        ops.strain_shift,
        ops.critical_stress_Pa,
        L,
        S / (k * L),
        S,
        k,
        np.isfinite(ops.critical_stress_Pa),
    )


def _lever_k(scene: Scene) -> float | None:
    """The lumped lever's own k (None for the beam: its 3EI/l³, bit-identical as before)."""
    if is_lumped(scene.cantilever):
        return lever_spring_constant_N_per_m(scene.cantilever)
    return None


def _refuse_lumped_exact(scene: Scene) -> None:
    """The exact route steps the DQM beam with inertia (exact_lti): it does not model the
    lumped lever's drag, so it refuses it (the steady route serves it)."""
    if is_lumped(scene.cantilever):
        raise RouteError(
            'exact segmented route: the lever is lumped ([cantilever] model = "lumped"); the '
            "exact route steps the DQM beam and does not model the lumped lever's drag — use "
            "the steady route (route = 'steady' or 'auto')"
        )


@dataclass
class _Piece:
    """σ(τ) = sA0 + sA1 τ + sC e^{−sB τ}, H(τ) = hA0 + hA1 τ + hC e^{−hB τ}, τ = t − t0.

    ``t0 = +inf`` where the cell has no such piece.
    """

    t0: FloatArray
    stage: NDArray[np.int64]
    sA0: FloatArray
    sA1: FloatArray
    sC: FloatArray
    sB: FloatArray
    hA0: FloatArray
    hA1: FloatArray
    hC: FloatArray
    hB: FloatArray

    def sigma(self, tau: FloatArray) -> FloatArray:
        return _lin_exp(self.sA0, self.sA1, self.sC, self.sB, tau)

    def height(self, tau: FloatArray) -> FloatArray:
        return _lin_exp(self.hA0, self.hA1, self.hC, self.hB, tau)


def _lin_exp(a0, a1, c, b, tau):
    """a0 + a1 τ + c e^{−bτ}, broadcasting (n,) coefficients against (n, m) τ."""
    if np.ndim(tau) == 2:
        a0, a1, c, b = (x[:, None] for x in (a0, a1, c, b))
    return a0 + a1 * tau + c * np.exp(-b * tau)


def _height_piece(
    law: _Law, t0: FloatArray, stage: NDArray, sigma_a: FloatArray, H_a: FloatArray, v: float
) -> _Piece:
    """Prescribed height H_a + vτ: σ(τ) = A₀ + A₁τ + (σ_a − A₀)e^{−βτ} (module docstring)."""
    p1, q0, q1, es = (law.take(n, stage) for n in ("p1", "q0", "q1", "es"))
    L, h = law.L, law.h
    D = p1 + q1 * h
    beta = (1 + q0 * h) / D
    c0 = (q0 * (H_a / L - es) + q1 * v / L) / D
    c1 = q0 * v / (L * D)
    A1 = c1 / beta
    A0 = (c0 - A1) / beta
    z = np.zeros_like(beta)
    return _Piece(t0, stage.copy(), A0, A1, sigma_a - A0, beta, H_a.copy(), z + v, z, z)


def _force_piece(
    law: _Law, t0: FloatArray, stage: NDArray, eps_a: FloatArray, sigma_hold: float
) -> _Piece:
    """Constant stress σ_sp: the strain creeps to ε∞ = σ_sp/q₀ + ε_s at rate q₀/q₁."""
    q0, q1, es = (law.take(n, stage) for n in ("q0", "q1", "es"))
    lam = q0 / q1
    e_inf = sigma_hold / q0 + es
    L, h = law.L, law.h
    z = np.zeros_like(lam)
    return _Piece(
        t0,
        stage.copy(),
        z + sigma_hold,
        z,
        z,
        z,
        L * (e_inf + h * sigma_hold),
        z,
        L * (eps_a - e_inf),
        lam,
    )


def _first_rise(a0, a1, c, beta, tau_end) -> FloatArray:
    """First τ ∈ (0, τ_end] where g(τ) = a0 + a1τ + c e^{−βτ} rises through 0 (inf: none).

    g′ = a1 − βc e^{−βτ} is monotone, so g has at most one stationary point τ* and is
    monotone on (0, τ*] and [τ*, τ_end]; the first interval with g(lo) ≤ 0 < g(hi) holds
    the root, found by bracketed Newton to machine precision (started at the end of the
    bracket from which it converges monotonically: g'' has the sign of c).
    """
    a0, a1, c, beta, tau_end = np.broadcast_arrays(
        *(np.asarray(x, dtype=np.float64) for x in (a0, a1, c, beta, tau_end))
    )
    out = np.full(a0.shape, np.inf)
    ok = np.isfinite(tau_end) & (tau_end > 0)
    if not ok.any():
        return out

    def g(x):
        return a0 + a1 * x + c * np.exp(-beta * x)

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratio = beta * c / a1
        tstar = np.where((ratio > 1) & (beta > 0), np.log(ratio) / beta, 0.0)
    tstar = np.where(ok, np.clip(tstar, 0.0, np.where(ok, tau_end, 0.0)), 0.0)
    te = np.where(ok, tau_end, 0.0)
    g0, gs, ge = g(np.zeros_like(a0)), g(tstar), g(te)
    first = ok & (tstar > 0) & (g0 <= 0) & (gs > 0)
    second = ok & ~first & (gs <= 0) & (ge > 0)
    found = first | second
    if not found.any():
        return out
    lo = np.where(first, 0.0, tstar)[found]
    hi = np.where(first, tstar, te)[found]
    A0, A1, C, B = a0[found], a1[found], c[found], beta[found]
    # Newton from the end where it converges monotonically (g convex: from above)
    x = np.where(C > 0, hi, lo)
    root = np.empty_like(x)
    act = np.arange(x.size)
    for _ in range(200):
        e = C * np.exp(-B * x)
        gx = A0 + A1 * x + e
        dg = A1 - B * e
        pos = gx > 0
        hi = np.where(pos, x, hi)
        lo = np.where(pos, lo, x)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = gx / dg
        xn = x - step
        # converged: the step is below 4 ulp of x, or g is at its own rounding level
        noise = 8 * _EPS * (np.abs(A0) + np.abs(A1 * x) + np.abs(e))
        conv = np.isfinite(step) & ((np.abs(step) <= 4 * _EPS * np.abs(x)) | (np.abs(gx) <= noise))
        bad = ~np.isfinite(xn) | (xn < lo) | (xn > hi)
        mid = 0.5 * (lo + hi)
        xn = np.where(bad, mid, xn)
        tight = hi - lo <= 4 * _EPS * hi
        xn = np.where(conv, x - np.where(np.isfinite(step), step, 0.0), np.where(tight, mid, xn))
        done = conv | tight
        root[act[done]] = xn[done]
        keep = ~done
        if not keep.any():
            break
        act, x, lo, hi = act[keep], xn[keep], lo[keep], hi[keep]
        A0, A1, C, B = A0[keep], A1[keep], C[keep], B[keep]
    else:
        root[act] = x
    out[found] = root
    return out


def _switch_coeffs(law: _Law, p: _Piece) -> tuple[FloatArray, FloatArray, FloatArray]:
    """g of the stage switch (rising through 0 when the stage is left)."""
    sc = np.where(law.two_stage, law.sigma_c, 0.0)
    sgn = np.where(p.stage == 0, 1.0, -1.0)
    return sgn * (p.sA0 - sc), sgn * p.sA1, sgn * p.sC


@dataclass
class _Plan:
    """The slow (massless) response: per segment, its pieces and per-cell timing."""

    pieces: list[list[_Piece]]  # per segment
    start: list[FloatArray]  # per segment, (n,) start since the contact
    end: list[FloatArray]
    n_app: NDArray[np.int64]  # approach samples per cell
    stage_at_first_mod: NDArray[np.int64]
    switches_before_mod: NDArray[np.int64]
    switches_after_mod: NDArray[np.int64]
    first_after_mod_switch: tuple[int, int, float] | None  # (cell, segment, time)
    law: _Law


def _eval_pieces(pieces: list[_Piece], t_abs: FloatArray, what: str) -> FloatArray:
    """σ or H at absolute times ``t_abs`` (n, m) from a segment's pieces (last one wins)."""
    out = np.full(t_abs.shape, np.nan)
    for p in pieces:
        tau = t_abs - p.t0[:, None]
        with np.errstate(invalid="ignore", over="ignore"):
            val = p.sigma(tau) if what == "sigma" else p.height(tau)
        out = np.where(tau >= 0, val, out)
    return out


def _state_at(pieces: list[_Piece], t: FloatArray) -> tuple[FloatArray, FloatArray]:
    tt = t[:, None]
    return _eval_pieces(pieces, tt, "sigma")[:, 0], _eval_pieces(pieces, tt, "height")[:, 0]


def _height_segment(
    law: _Law,
    t0: FloatArray,
    stage: NDArray,
    sigma_a: FloatArray,
    H_a: FloatArray,
    v: float,
    duration: float | None,
    sigma_trig: float | None,
    seg_index: int,
) -> tuple[list[_Piece], FloatArray, NDArray, NDArray]:
    """Pieces of a prescribed-height segment with stage switches and an optional trigger.

    Returns the pieces, the end time per cell, the final stage and the switch count.
    """
    n = t0.shape[0]
    ta, sa, Ha, st = t0.copy(), sigma_a.copy(), H_a.copy(), stage.copy()
    active = np.ones(n, dtype=bool)
    end = np.full(n, np.nan)
    nsw = np.zeros(n, dtype=np.int64)
    pieces: list[_Piece] = []
    for _ in range(MAX_SWITCHES_PER_SEGMENT + 1):
        p = _height_piece(law, np.where(active, ta, np.inf), st, sa, Ha, v)
        pieces.append(p)
        if sigma_trig is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                bound = (sigma_trig - p.sA0 + np.abs(p.sC)) / p.sA1
            tau_end = np.maximum(bound, 0.0) * (1 + 1e-6) + 1e-300 + 1e-12 * np.maximum(ta, 1.0)
            if not np.all(np.isfinite(tau_end[active])):
                i = int(np.argmax(active & ~np.isfinite(tau_end)))
                raise RouteError(
                    f"segmented route: cell {i} never reaches the trigger setpoint in "
                    f"segment {seg_index} (approach)"
                )
            tau_tr = _first_rise(p.sA0 - sigma_trig, p.sA1, p.sC, p.sB, tau_end)
        else:
            tau_end = t0 + duration - ta
            tau_tr = np.full(n, np.inf)
        a0, a1, c = _switch_coeffs(law, p)
        lim = np.minimum(tau_end, tau_tr)
        tau_sw = np.where(
            law.two_stage & active, _first_rise(a0, a1, c, p.sB, np.where(active, lim, 0.0)), np.inf
        )
        switching = active & (tau_sw < lim)
        finishing = active & ~switching
        if sigma_trig is not None and not np.all(np.isfinite(tau_tr[finishing])):
            i = int(np.argmax(finishing & ~np.isfinite(tau_tr)))
            raise RouteError(
                f"segmented route: the trigger of cell {i} could not be located in segment "
                f"{seg_index} (approach)"
            )
        if sigma_trig is not None:
            end = np.where(finishing, ta + tau_tr, end)
        else:
            end = np.where(finishing, t0 + duration, end)
        if not switching.any():
            return pieces, end, st, nsw
        tsw = np.where(switching, tau_sw, 0.0)
        if np.any(switching & (tsw <= 16 * _EPS * np.maximum(ta, 1e-300))):
            i = int(np.argmax(switching & (tsw <= 16 * _EPS * np.maximum(ta, 1e-300))))
            raise RouteError(
                f"segmented route: cell {i}'s brush chatters on its critical stress at "
                f"t = {ta[i]:.6g} s in segment {seg_index}"
            )
        ta = np.where(switching, ta + tsw, ta)
        Ha = np.where(switching, Ha + v * tsw, Ha)
        sa = np.where(switching, law.sigma_c, sa)
        st = np.where(switching, 1 - st, st)
        nsw += switching
        active = switching
    i = int(np.argmax(active))
    raise RouteError(
        f"segmented route: cell {i} switches brush stage more than {MAX_SWITCHES_PER_SEGMENT} "
        f"times in segment {seg_index}"
    )


def _jump_to(
    law: _Law, stage: NDArray, sigma_a: FloatArray, sigma_b: float
) -> tuple[FloatArray, NDArray]:
    """Strain jump of the glassy law p₁Δσ = q₁Δε from σ_a to σ_b (split at σ_c)."""
    r = law.p1 / law.q1  # (2, n)
    idx = np.arange(stage.shape[0])
    two = law.two_stage
    sc = np.where(two, law.sigma_c, np.inf)
    sb = np.full_like(sigma_a, sigma_b)
    # the path σ_a → σ_b below σ_c (stage 1) and above it (stage 2)
    d1 = np.minimum(sb, sc) - np.minimum(sigma_a, sc)
    with np.errstate(invalid="ignore"):
        d2 = np.where(two, np.maximum(sb, sc) - np.maximum(sigma_a, sc), 0.0)
    d1 = np.where(two, d1, sb - sigma_a)
    deps = r[0, idx] * d1 + r[1, idx] * d2
    new_stage = np.where(two & (sb > sc), 1, 0)
    return deps, new_stage.astype(np.int64)


def _plan(scene: Scene, cell: CellParams, law: _Law) -> _Plan:
    """The slow response of every segment (closed form per piece; module docstring)."""
    segs = scene.protocol.segments
    n = cell.n_cells
    app = segs[0]
    S = law.S
    trig = app.setpoint_N is not None
    st0 = np.zeros(n, dtype=np.int64)
    pieces0, end0, st, nsw_before = _height_segment(
        law,
        np.zeros(n),
        st0,
        np.zeros(n),
        np.zeros(n),
        float(app.velocity_m_per_s),
        None if trig else float(app.duration_s),
        app.setpoint_N / S if trig else None,
        0,
    )
    fs = app.sample_rate_Hz
    x = end0 * fs
    n_app = np.ceil(x - 1e-9 * np.maximum(1.0, x)).astype(np.int64)
    n_app = np.maximum(n_app, 1)
    pieces = [pieces0]
    starts, ends = [np.zeros(n)], [end0]
    sigma_a, H_a = _state_at(pieces0, end0)
    t = end0.copy()
    seen_mod = False
    stage_first_mod = st.copy()
    nsw_after = np.zeros(n, dtype=np.int64)
    first_bad: tuple[int, int, float] | None = None
    for k, seg in enumerate(segs[1:], start=1):
        T = seg.record_s
        if seg.type == "pause" and seg.mode == "constant-force":
            if seen_mod:
                raise RouteError(
                    f"segmented route: segment {k} is a constant-force pause after a modulation; "
                    "the feedback would act on the modulation's ring-down and slow transient, "
                    "which the superposition of the exact route cannot represent"
                )
            sig_hold = app.setpoint_N / S
            eps_a = H_a / law.L - law.h * sigma_a
            deps, st_new = _jump_to(law, st, sigma_a, sig_hold)
            nsw_before += st_new != st
            st = st_new
            segp = [_force_piece(law, t.copy(), st, eps_a + deps, sig_hold)]
            seg_end = t + T
        else:
            if seg.type == "modulation" and not seen_mod:
                seen_mod = True
                stage_first_mod = st.copy()
            segp, seg_end, st_new, nsw = _height_segment(
                law, t.copy(), st, sigma_a, H_a, 0.0, T, None, k
            )
            if seen_mod:
                nsw_after += nsw
                if first_bad is None and nsw.any():
                    i = int(np.argmax(nsw > 0))
                    first_bad = (i, k, float(segp[1].t0[i]))
            else:
                nsw_before += nsw
            st = st_new
        pieces.append(segp)
        starts.append(t.copy())
        ends.append(seg_end)
        sigma_a, H_a = _state_at(segp, seg_end)
        t = seg_end
    return _Plan(
        pieces,
        starts,
        ends,
        n_app,
        stage_first_mod,
        nsw_before,
        nsw_after,
        first_bad,
        law,
    )


# --------------------------------------------------------------------------- sampling
def _slow_samples(plan: _Plan, k: int, t_rel: FloatArray) -> tuple[FloatArray, ...]:
    """Slow σ-force, deflection and height of segment k at t_rel (n,) or (n_cells, m)."""
    t_rel = np.asarray(t_rel, dtype=np.float64)
    start = plan.start[k]
    t_abs = start[:, None] + (t_rel if t_rel.ndim == 2 else t_rel[None, :])
    sig = _eval_pieces(plan.pieces[k], t_abs, "sigma")
    H = _eval_pieces(plan.pieces[k], t_abs, "height")
    F = plan.law.S * sig
    return F, F / plan.law.k, H


def _approach_samples(plan: _Plan, fs: float) -> tuple[FloatArray, ...]:
    n_max = int(plan.n_app.max())
    ncell = plan.n_app.shape[0]
    if n_max * ncell > MAX_APPROACH_SAMPLES:
        raise ValueError(
            f"the approach lasts up to {n_max / fs:.6g} s = {n_max:,} samples per cell "
            f"({ncell} cells): more than {MAX_APPROACH_SAMPLES:,} samples; ask for features "
            "(which need no approach signal) or fewer cells"
        )
    t = np.arange(n_max) / fs
    F, u, H = (np.empty((ncell, n_max)) for _ in range(3))
    block = max(1, 2_000_000 // max(ncell, 1))  # bounded temporaries: blocks of time
    for j in range(0, n_max, block):
        sl = slice(j, min(n_max, j + block))
        F[:, sl], u[:, sl], H[:, sl] = _slow_samples(plan, 0, t[sl])
    pad = np.arange(n_max)[None, :] >= plan.n_app[:, None]
    for a in (F, u, H):
        a[pad] = np.nan
    return t, F, u, H


def _qs_window(plan: _Plan, fs: float, target: float, width: int = 4) -> tuple[FloatArray, ...]:
    """Approach samples around the closed-form indentation crossing (module docstring)."""
    t_ind = _indentation_time(plan, target)
    n_app = plan.n_app
    i_star = np.where(np.isfinite(t_ind), np.ceil(t_ind * fs), n_app - 1)
    lo = np.clip(i_star - width, 0, np.maximum(n_app - 2 * width, 0)).astype(np.int64)
    idx = lo[:, None] + np.arange(2 * width)[None, :]
    valid = idx < n_app[:, None]
    F, u, H = _slow_samples(plan, 0, idx / fs)
    ind = np.where(valid, H - u, np.nan)
    return ind, np.where(valid, F, np.nan), t_ind


def _indentation_time(plan: _Plan, target: float) -> FloatArray:
    """Closed-form time of Δd = target in the approach (inf where not reached by its end)."""
    law = plan.law
    r = law.S / law.k
    out = np.full(plan.n_app.shape, np.inf)
    pcs = plan.pieces[0]
    for j, p in enumerate(pcs):
        nxt = pcs[j + 1].t0 if j + 1 < len(pcs) else np.full_like(p.t0, np.inf)
        t_end = np.minimum(nxt, plan.end[0])
        span = np.where(np.isfinite(p.t0), t_end - p.t0, 0.0)
        tau = _first_rise(
            p.hA0 - r * p.sA0 - target, p.hA1 - r * p.sA1, -r * p.sC, p.sB, np.maximum(span, 0.0)
        )
        hit = np.isinf(out) & np.isfinite(tau)
        out = np.where(hit, p.t0 + tau, out)
    return out


# --------------------------------------------------------------------------- modulations
def ringdown_age_s(bp: BeamProperties, frequency_Hz: float) -> float:
    """Age G after which a dithering response's start-up ring is below 10⁻⁹ A (docstring)."""
    w1, Q = bp.omega1_rad_per_s, bp.quality_factor
    if not np.isfinite(Q):
        return math.inf
    r = w1 / (2 * Q) if Q >= 0.5 else w1 * (1 / (2 * Q) - math.sqrt(1 / (4 * Q * Q) - 1))
    a0 = 2.0 * (1 + 2 * math.pi * frequency_Hz / w1)
    return math.log(a0 / RINGDOWN_TOL) / (0.8 * r)


def _stage_cell(cell: CellParams, stage: NDArray) -> CellParams:
    """Single-stage cells with the operators of ``stage`` (the modulation's linear law)."""
    kb = np.where(stage == 1, cell.brush_stiffness_stage2_N_per_m, cell.brush_stiffness_N_per_m)
    return replace(
        cell,
        brush_stiffness_N_per_m=kb.astype(np.float64),
        brush_stiffness_stage2_N_per_m=kb.astype(np.float64),
        critical_brush_strain=np.full(cell.n_cells, np.inf),
    )


@dataclass(frozen=True)
class _Steady:
    U: NDArray[np.complex128]  # deflection per w₀ = A sin (complex amplitude)
    Fc: NDArray[np.complex128]  # force
    c: FloatArray  # slow transient of u
    sp: FloatArray  # its pole
    Hs: float


def _steady_responses(scene: Scene, cell: CellParams, stage: NDArray) -> list[_Steady | None]:
    """Steady tip response of each modulation (None for other segments)."""
    segs = scene.protocol.segments
    mods = [s for s in segs if s.type == "modulation"]
    if not mods:
        return [None] * len(segs)
    bp = beam_properties(scene.cantilever)
    omegas = np.array([2 * np.pi * m.frequency_Hz for m in mods])
    coeffs = lever_coefficients(scene.cantilever, omegas, scene.solver.dqm_points)
    ops: StageOperators = cell.stage_operators(CellLaw.of(scene.cell))
    idx = np.arange(cell.n_cells)
    S = bp.contact_area_m2
    L = ops.total_length_m
    out: list[_Steady | None] = []
    j = 0
    for s in segs:
        if s.type != "modulation":
            out.append(None)
            continue
        A = float(s.amplitude_m)
        ss = steady_state(ops, stage, coeffs, j, S, A)
        w = omegas[j]
        p1, q0, q1 = ops.p1_s[stage, idx], ops.q0_Pa[stage, idx], ops.q1_Pa_s[stage, idx]
        Z = S * (q0 + 1j * w * q1) / ((1 + 1j * w * p1) * L)
        Fc = -Z * (A + ss["U"])
        out.append(
            _Steady(
                ss["U"], Fc, ss["transient_m"], ss["pole_per_s"], coeffs.static_compliance_m_per_N
            )
        )
        j += 1
    return out


def _modulation_parts(
    scene: Scene,
    cell: CellParams,
    plan: _Plan,
    steady: list[_Steady | None],
    wanted: set[int],
) -> dict[int, tuple[FloatArray, FloatArray]]:
    """Deflection and force of all modulation responses in each segment k ∈ ``wanted``.

    Superposition (module docstring): modulation j contributes −R(t − tⱼ) + R(t − tⱼ − Tⱼ),
    R the response to w₀ = +A sin 2πfτ from rest (our base moves as w₀ = −H).
    """
    _refuse_lumped_exact(scene)
    segs = scene.protocol.segments
    bp = beam_properties(scene.cantilever)
    cell_lin = _stage_cell(cell, plan.stage_at_first_mod)
    dqm = scene.solver.dqm_points
    offsets = np.concatenate([[0.0], np.cumsum([s.record_s for s in segs[1:]])])
    # offsets[k-1] is segment k's start relative to the end of the approach
    start_of = {k: offsets[k - 1] for k in range(1, len(segs))}
    out: dict[int, tuple[FloatArray, FloatArray]] = {}
    nc = cell.n_cells
    for k in sorted(wanted):
        sk = segs[k]
        nk = sk.n_samples
        fsk = sk.sample_rate_Hz
        tk = np.arange(nk) / fsk
        u = np.zeros((nc, nk))
        F = np.zeros((nc, nk))
        for j in range(1, k + 1):
            sj = segs[j]
            if sj.type != "modulation":
                continue
            ss = steady[j]
            A, f = float(sj.amplitude_m), float(sj.frequency_Hz)
            G = ringdown_age_s(bp, f)
            # the slow transient's quasi-static-beam error |c|(s_p/ω₁)² e^{s_p τ}
            err = np.abs(ss.c) * (ss.sp / bp.omega1_rad_per_s) ** 2
            with np.errstate(divide="ignore"):
                g_slow = np.where(err > RINGDOWN_TOL * A, np.log(err / (RINGDOWN_TOL * A)), 0.0)
            G = max(G, float(np.max(g_slow / np.abs(ss.sp))))
            starts = [(start_of[j], -1.0)]
            if k > j:
                starts.append((start_of[j] + sj.record_s, +1.0))
            for t_r, sign in starts:
                age = start_of[k] - t_r
                ru, rF = _response(cell_lin, scene, A, f, age, fsk, nk, tk, ss, G, dqm, j, k)
                u += sign * ru
                F += sign * rF
        out[k] = (u, F)
    return out


def _response(cell_lin, scene, A, f, age, fs, n, t, ss, G, dqm, j, k):
    """R(age + t) for w₀ = A sin 2πfτ from rest: exact_lti or the steady closed form."""
    m = age * fs
    if age <= 1e-12 * max(1.0, 1.0 / fs) or (age < G and abs(m - round(m)) <= 1e-9 * max(1.0, m)):
        mi = int(round(m)) if age > 0 else 0
        dr = Drive(0.0, 0.0, A, f, (mi + n) / fs, fs)
        sig = exact_lti(
            cell_lin, scene.cantilever, dr, dqm_points=dqm, quasistatic=False,
            law=CellLaw.of(scene.cell),
        )  # fmt: skip
        return sig.u_dynamic_m[:, mi : mi + n], sig.force_dynamic_N[:, mi : mi + n]
    if age < G:
        tau_r = beam_properties(scene.cantilever).ringdown_s
        raise RouteError(
            f"segmented route: the response to modulation segment {j} ({f:g} Hz) started "
            f"{age:.6g} s before segment {k}: younger than its ring-down bound G = {G:.4g} s "
            f"(2Q/ω₁ = {tau_r:.3g} s) and not on segment {k}'s sample grid ({m:.6g} "
            "samples), so no route represents it exactly; lengthen the segments before it"
        )
    tau = age + t
    w = 2 * np.pi * f
    ph = np.exp(1j * w * tau)[None, :]
    slow = np.exp(ss.sp[:, None] * tau[None, :])
    u = np.imag(ss.U[:, None] * ph) + ss.c[:, None] * slow
    F = np.imag(ss.Fc[:, None] * ph) + (ss.c / ss.Hs)[:, None] * slow
    return u, F


def _check_modulation_stage(
    scene: Scene, plan: _Plan, k: int, F_total: FloatArray, t_rel: FloatArray
) -> None:
    """The brush keeps one stage from the first modulation on (superposition is linear)."""
    law = plan.law
    if not law.two_stage.any():
        return
    sig = F_total / law.S
    st = plan.stage_at_first_mod
    with np.errstate(invalid="ignore"):
        bad = np.where(st[:, None] == 0, sig > law.sigma_c[:, None], sig <= law.sigma_c[:, None])
    bad &= law.two_stage[:, None]
    if bad.any():
        i, jt = np.unravel_index(np.argmax(bad), bad.shape)
        raise RouteError(
            f"segmented route: cell {i}'s stress {sig[i, jt]:.4g} Pa crosses its critical "
            f"stress {law.sigma_c[i]:.4g} Pa at t = {t_rel[jt]:.6g} s into segment {k} "
            f"({int(bad.any(axis=1).sum())} such cells): the brush changes stage during the "
            "modulations, and the superposition of the exact route needs one stage there"
        )


def _steady_stage_bad(plan: _Plan, steady: list, segs) -> tuple[NDArray[np.bool_], str]:
    """Cells whose slow stress ± the modulation's stress amplitude leaves their stage."""
    law = plan.law
    bad = np.zeros(law.L.shape[0], dtype=bool)
    msg = ""
    if not law.two_stage.any():
        return bad, msg
    st = plan.stage_at_first_mod
    for k, s in enumerate(segs):
        if s.type != "modulation":
            continue
        F, _, _ = _slow_samples(plan, k, np.array([0.0, s.record_s]))
        sig = F / law.S
        amp = np.abs(steady[k].Fc) / law.S
        lo, hi = sig.min(axis=1) - amp, sig.max(axis=1) + amp
        b = law.two_stage & np.where(st == 0, hi > law.sigma_c, lo <= law.sigma_c)
        if b.any() and not bad.any():
            i = int(np.argmax(b))
            msg = (
                f"cell {i}'s stress ({lo[i]:.4g} … {hi[i]:.4g} Pa in segment {k}) reaches its "
                f"critical stress {law.sigma_c[i]:.4g} Pa during the modulations"
            )
        bad |= b
    return bad, msg


def _steady_stage_check(plan: _Plan, steady: list, segs) -> None:
    """Steady route: refuse cells whose brush would change stage during the modulations."""
    bad, msg = _steady_stage_bad(plan, steady, segs)
    if bad.any():
        raise RouteError(
            f"steady route: {msg} ({int(bad.sum())} such cells): the brush changes stage "
            "there — no route represents that"
        )


def _check_plan(plan: _Plan) -> None:
    if plan.first_after_mod_switch is not None:
        i, k, t = plan.first_after_mod_switch
        raise RouteError(
            f"segmented route: cell {i}'s brush changes stage at t = {t:.6g} s in segment {k}, "
            f"after the first modulation ({int((plan.switches_after_mod > 0).sum())} such "
            "cells); the superposition of the exact route needs one stage there"
        )


def stage_change_after_modulation(scene: Scene, cell: CellParams) -> NDArray[np.bool_]:
    """Cells whose brush changes stage at or after the first modulation segment.

    Neither route serves them: the steady route needs one stage throughout and the exact
    route's superposition one stage from the first modulation on. The ``auto`` route
    gives them NaN features, flagged (:class:`FlaggedFeatures`), instead of refusing the
    whole batch.
    """
    _check_scene(scene)
    _refuse_power_law(scene, "the SLS segmented routes (stage_change_after_modulation)")
    if scene.contact.shape != "column":
        return _contact_pressure_bad(scene, cell)[0]
    bp = beam_properties(scene.cantilever)
    plan = _plan(scene, cell, _law(cell, bp, _lever_k(scene), CellLaw.of(scene.cell)))
    return np.asarray(plan.switches_after_mod > 0, dtype=bool)


def _refuse_power_law(scene: Scene, what: str) -> None:
    """The SLS segmented routes of this module refuse a power-law cell (MODEL.md §12; its
    steady route is :mod:`brushmap.forward.power_law_segmented`, which imports this
    module, so the message is written here)."""
    if scene.cell.intracellular == "power_law":
        raise RouteError(
            f"{what} cannot serve [cell] intracellular = 'power_law' (MODEL.md §12: no ODE "
            "form); the power law is served by the steady route of a measured (segmented) "
            "protocol: use route='steady'"
        )


def _check_scene(scene: Scene) -> None:
    p = scene.protocol
    if p.kind != "segmented":
        raise ValueError(f"protocol kind {p.kind!r} is not 'segmented'")
    names = [m.frequency_Hz for m in p.modulations]
    if len(set(names)) != len(names):
        raise ValueError(
            "two modulation segments share a frequency; their features "
            "(hf_amplitude_<f>Hz_m) would collide"
        )


# --------------------------------------------------------------------------- contact shapes
def _refuse_shape(scene: Scene, route: str) -> None:
    """The exact route serves the column only (MODEL.md §10: not shown equal to the
    reference for a growing contact)."""
    if scene.contact.shape != "column":
        raise RouteError(
            f"{route} segmented route: contact shape {scene.contact.shape!r} is not served "
            "(the exact route's closed forms are the column's; the steady route serves "
            "every shape: route = 'steady' or 'auto')"
        )


def _contact_pressure_bad(scene: Scene, cell: CellParams) -> tuple[NDArray[np.bool_], str]:
    """Cells whose brush reaches stage 2 under a growing contact: the mean contact pressure
    F/A(δ) (MODEL.md §10) reaches σ_c at the trigger (its largest value on the approach:
    p̄ ∝ δ^{n−1−a} rises with δ) or at the top of a modulation about δ₀ (the pause's creep
    at constant force only lowers it)."""
    from .contact import contact_law, mean_pressure_Pa
    from .segmented_steady import lee_radok_to_force, operating_indentation, segmented_setup

    ops = cell.stage_operators(CellLaw.of(scene.cell))
    sc_ = np.asarray(
        ops.critical_stress_Pa[0] if ops.critical_stress_Pa.ndim > 1 else ops.critical_stress_Pa
    )
    two = np.isfinite(sc_)
    if not two.any():
        return np.zeros(cell.n_cells, dtype=bool), ""
    c = segmented_setup(scene)
    law = contact_law(scene.contact)
    p1, q0, q1, L = ops.p1_s[0], ops.q0_Pa[0], ops.q1_Pa_s[0], ops.total_length_m
    d_tr, _ = lee_radok_to_force(p1, q0, q1, L, c, c.setpoint_N)
    p_tr = mean_pressure_Pa(law, c.setpoint_N, d_tr)
    p_mod = np.zeros_like(p_tr)
    if scene.protocol.modulations:
        from .segmented_steady import modulation_response

        d0 = operating_indentation(p1, q0, q1, L, c)
        n = c.contact_exponent
        fac = n * c.contact_prefactor * d0 ** (n - 1.0) * c.modulus_length_m
        for j in range(len(scene.protocol.modulations)):
            U = modulation_response(p1, q0, q1, L, c, j, np, None, fac)
            dF = np.abs(c.spring_constant_N_per_m * U)  # lever force amplitude (k d)
            p_mod = np.maximum(p_mod, mean_pressure_Pa(law, c.setpoint_N + dF, d0))
    p = np.maximum(p_tr, p_mod)
    with np.errstate(invalid="ignore"):
        bad = two & (p >= sc_)
    msg = ""
    if bad.any():
        i = int(np.argmax(bad))
        msg = (
            f"cell {i}'s mean contact pressure {p[i]:.4g} Pa reaches its critical stress "
            f"{sc_[i]:.4g} Pa (stage 2 under a growing {scene.contact.shape} contact)"
        )
    return bad, msg


def _contact_features(scene: Scene, cell: CellParams) -> FlaggedFeatures:
    """Features of a non-column contact on the steady route (Lee–Radok along the approach
    and the pause, modulations linearised at δ₀; :mod:`.segmented_steady`), stage 1."""
    from .segmented_steady import reaches_indentation, segmented_setup, segmented_steady_features

    wanted = scene.features
    c = segmented_setup(scene)
    table = c.feature_names()
    other = [k for k in wanted if k not in table]
    if other:
        raise ValueError(
            f"segmented features: {other} are not served for a {scene.contact.shape} contact "
            "(the steady route of a growing contact gives qs_force_N and the modulations)"
        )
    bad, msg = _contact_pressure_bad(scene, cell)
    if bad.any():
        raise RouteError(
            f"steady route: {msg} ({int(bad.sum())} such cells): the route serves stage 1"
        )
    ops = cell.stage_operators(CellLaw.of(scene.cell))
    p1, q0, q1, L = ops.p1_s[0], ops.q0_Pa[0], ops.q1_Pa_s[0], ops.total_length_m
    f = segmented_steady_features(p1, q0, q1, L, c, names=list(wanted))
    flags, notes = {}, {}
    if "qs_force_N" in f:
        reached = reaches_indentation(f["qs_force_N"], c)
        f["qs_force_N"] = np.where(reached, f["qs_force_N"], np.nan)
        if (~reached).any():
            flags["qs_force_N"] = ~reached
            notes["qs_force_N"] = (
                f"{int((~reached).sum())} of {cell.n_cells} cells trigger before the indentation "
                f"qs_indentation_m = {c.qs_indentation_m:.4g} m; qs_force_N = NaN"
            )
    return FlaggedFeatures({k: np.asarray(f[k], dtype=np.float64) for k in wanted}, flags, notes)


# --------------------------------------------------------------------------- public
def segmented_signals(scene: Scene, cell: CellParams, route: str = "exact") -> SegmentedSignals:
    """Time series of every segment of a segmented protocol (exact route).

    Parameters
    ----------
    scene
        A scene with ``protocol.kind = "segmented"``.
    cell
        Cells (vectorised).
    route
        ``"exact"`` (the only route with time series).

    Returns
    -------
    SegmentedSignals

    Raises
    ------
    RouteError
        Stage changes during the modulations, a constant-force pause after a
        modulation, or a response younger than its ring-down bound off the grid.
    ValueError
        The approach would hold more than :data:`MAX_APPROACH_SAMPLES` samples.
    """
    if route != "exact":
        raise ValueError(f"route {route!r} gives no segmented time series; use 'exact'")
    _refuse_power_law(scene, "exact segmented route (time series)")
    _check_scene(scene)
    _refuse_shape(scene, "exact")
    _refuse_lumped_exact(scene)
    segs = scene.protocol.segments
    bp = beam_properties(scene.cantilever)
    law = _law(cell, bp, _lever_k(scene), CellLaw.of(scene.cell))
    plan = _plan(scene, cell, law)
    _check_plan(plan)
    first_mod = next((k for k, s in enumerate(segs) if s.type == "modulation"), None)
    steady = _steady_responses(scene, cell, plan.stage_at_first_mod)
    wanted = set(range(first_mod, len(segs))) if first_mod is not None else set()
    mods = _modulation_parts(scene, cell, plan, steady, wanted)
    out = []
    nc = cell.n_cells
    t, F, u, H = _approach_samples(plan, segs[0].sample_rate_Hz)
    out.append(
        SegmentSignals(
            0,
            "approach",
            None,
            None,
            segs[0].sample_rate_Hz,
            t,
            plan.start[0],
            H,
            u,
            F,
            plan.n_app.copy(),
        )
    )
    for k, s in enumerate(segs[1:], start=1):
        tk = np.arange(s.n_samples) / s.sample_rate_Hz
        F, u, H = _slow_samples(plan, k, tk)
        if k in mods:
            du, dF = mods[k]
            u, F = u + du, F + dF
            _check_modulation_stage(scene, plan, k, F, tk)
        if s.type == "modulation":
            H = H + s.amplitude_m * np.sin(2 * np.pi * s.frequency_Hz * tk)[None, :]
        out.append(
            SegmentSignals(
                k,
                s.type,
                s.mode,
                s.frequency_Hz,
                s.sample_rate_Hz,
                tk,
                plan.start[k],
                H,
                u,
                F,
                np.full(nc, s.n_samples, dtype=np.int64),
            )
        )
    return SegmentedSignals(
        tuple(out),
        plan.end[0].copy(),
        (plan.stage_at_first_mod + 1).astype(np.int8),
        plan.switches_before_mod.copy(),
        "exact",
    )


def segmented_features(
    scene: Scene,
    cell: CellParams,
    route: str = "exact",
    *,
    drift_order: int = DEFAULT_DRIFT_ORDER,
) -> FlaggedFeatures:
    """The scene's features of a segmented protocol, on the exact or the steady route.

    ``exact``: the :mod:`.curve_features` featurisation of the exact route's signals (what
    the data reader computes on the simulated curve). ``steady``: closed forms and the
    steady tip response, no time series (module docstring). Only the scene's features
    are computed and returned; ``qs_force_N`` is NaN where the indentation is not reached,
    flagged with the reason in the result's ``flags`` / ``notes``.
    """
    if route not in ("exact", "steady"):
        raise ValueError(f"route {route!r}: the segmented protocol has routes exact and steady")
    _check_scene(scene)
    # a power-law cell: its steady route is brushmap.forward.power_law_segmented (the
    # dispatch of brushmap.forward.features), not these SLS closed forms
    _refuse_power_law(scene, f"route {route!r} of the SLS segmented routes")
    if scene.contact.shape != "column":
        if route == "exact":
            _refuse_shape(scene, "exact")
        return _contact_features(scene, cell)
    p = scene.protocol
    segs = p.segments
    wanted = scene.features
    bp = beam_properties(scene.cantilever)
    law = _law(cell, bp, _lever_k(scene), CellLaw.of(scene.cell))
    plan = _plan(scene, cell, law)
    target = scene.measured.qs_indentation_m
    feats: dict[str, FloatArray] = {}
    flags: dict[str, NDArray[np.bool_]] = {}
    notes: dict[str, str] = {}
    fs0 = segs[0].sample_rate_Hz
    if "qs_force_N" in wanted:
        if route == "exact":
            ind, Fw, _ = _qs_window(plan, fs0, target)
            qs, reached = force_at_indentation(ind, Fw, target)
        else:
            t_ind = _indentation_time(plan, target)
            reached = t_ind <= (plan.n_app - 1) / fs0
            tt = np.where(reached, t_ind, 0.0)[:, None]
            qs = np.where(reached, law.S * _eval_pieces(plan.pieces[0], tt, "sigma")[:, 0], np.nan)
        feats["qs_force_N"] = qs
        if (~reached).any():
            flags["qs_force_N"] = ~reached
            ind_end = _state_at(plan.pieces[0], plan.end[0])
            d_end = ind_end[1] - law.S * ind_end[0] / law.k
            notes["qs_force_N"] = (
                f"{int((~reached).sum())} of {cell.n_cells} cells do not reach the indentation "
                f"qs_indentation_m = {target:.4g} m before the end of the approach (largest "
                f"indentation there: {np.nanmax(d_end[~reached]):.4g} m); qs_force_N = NaN"
            )
    relax = [
        k
        for k in ("relax_force_initial_N", "relax_force_final_N", "relax_rate_per_s")
        if k in wanted
    ]
    if relax:
        seg1 = segs[1]
        if route == "exact":
            t1 = np.arange(seg1.n_samples) / seg1.sample_rate_Hz
            F1, _, _ = _slow_samples(plan, 1, t1)
            fit = relaxation_features(t1, F1)
            vals = {
                "relax_force_initial_N": fit.force_initial_N,
                "relax_force_final_N": fit.force_final_N,
                "relax_rate_per_s": fit.rate_per_s,
            }
            if (~fit.converged).any():
                for kk in relax:
                    flags[kk] = ~fit.converged
                    notes[kk] = (
                        f"{int((~fit.converged).sum())} cells: the exponential fit of the hold "
                        "did not converge; NaN"
                    )
        else:
            first = plan.pieces[1][0]
            fin = first.sA0.copy()
            for pc in plan.pieces[1][1:]:
                fin = np.where(np.isfinite(pc.t0), pc.sA0, fin)
            vals = {
                "relax_force_initial_N": law.S * (first.sA0 + first.sC),
                "relax_force_final_N": law.S * fin,
                "relax_rate_per_s": first.sB.copy(),
            }
        for kk in relax:
            feats[kk] = vals[kk]
    mod_idx = [k for k, s in enumerate(segs) if s.type == "modulation"]
    if any(k.startswith("hf_") for k in wanted) and mod_idx:
        _check_plan(plan)
        steady = _steady_responses(scene, cell, plan.stage_at_first_mod)
        names = {k: _names(segs[k]) for k in mod_idx}
        need = [k for k in mod_idx if names[k][0] in wanted or names[k][1] in wanted]
        if route == "steady":
            _steady_stage_check(plan, steady, segs)
            for k in need:
                ss = steady[k]
                feats[names[k][0]] = np.abs(ss.U)
                # against the excitation w₀ = −H (MODEL.md §6; JPK's height is +w₀)
                feats[names[k][1]] = wrap_phase(np.angle(ss.U))
        else:
            parts = _modulation_parts(scene, cell, plan, steady, set(need))
            for k in need:
                s = segs[k]
                tk = np.arange(s.n_samples) / s.sample_rate_Hz
                F, u, H = _slow_samples(plan, k, tk)
                du, dF = parts[k]
                _check_modulation_stage(scene, plan, k, F + dF, tk)
                H = H + s.amplitude_m * np.sin(2 * np.pi * s.frequency_Hz * tk)[None, :]
                # the excitation is the fixed end's height w₀ = −H (MODEL.md §6)
                fit = modulation_features(tk, -H, u + du, s.frequency_Hz, drift_order)
                feats[names[k][0]] = fit.amplitude_m
                feats[names[k][1]] = fit.phase_rad
    missing = [k for k in wanted if k not in feats]
    if missing:
        raise ValueError(f"segmented features: cannot compute {missing} for this protocol")
    return FlaggedFeatures({k: feats[k] for k in wanted}, flags, notes)


def _names(seg: Segment) -> tuple[str, str]:
    return sweep_feature_names(seg.frequency_Hz)


def segmented_steady_valid(
    scene: Scene,
    cell: CellParams,
    *,
    tolerance_sd: float | None = None,
    drift_order: int = DEFAULT_DRIFT_ORDER,
) -> tuple[NDArray[np.bool_], NDArray[np.object_]]:
    """Where the steady route of a segmented scene is within the noise floor (per cell).

    The steady route is exact for ``qs_force_N`` (up to the exact route's linear
    interpolation between approach samples, < 10⁻⁷ relative) and for the relaxation
    features of a hold that keeps one brush stage. For a modulation k it leaves out what
    the lock-in of the exact signals sees besides the steady sinusoid, so its error is
    bounded per cell by

        e_k = e_ring,k + |C_k|·|w_k·e^{−βτ}|,

    e_ring,k the largest |X_exact − X_steady| (complex amplitudes) of the modulation
    responses alone, computed by the exact route for three reference cells (the smallest,
    median and largest tip impedance |Z(ω)| at the highest frequency: the start/stop rings
    are the beam's and barely depend on the cell), and the second term the exact leak of
    the cell's slow exponentials into the lock-in (C_k their coefficient in the
    deflection: the hold's relaxation plus the slow cell-mode transients c e^{s_p τ} of
    the modulations, w_k the lock-in weights of :func:`.curve_features.lockin_weights`).
    Steady is valid for cell i when e_k ≤ κ·sd_A and e_k/|U| ≤ κ·sd_φ for every k, with
    sd_A = √(σ_A² + (r·|U|)²), sd_φ = √((σ_A/|U|)² + σ_φ0²) the noise model of MODEL.md
    §7 (the scene's ``[noise]``) and κ = ``tolerance_sd`` (default
    :data:`STEADY_TOLERANCE_SD` = 0.5: the steady error adds at most ¼ of the noise
    variance).

    Returns
    -------
    mask : bool (n_cells,)
        True where the steady route may stand in for the exact route.
    reasons : object array of str (n_cells,)
        ``"; "``-joined reasons where it may not (``""`` where it may). Cells whose brush
        changes stage during the modulations are invalid on every route (the exact route
        raises a RouteError for them).
    """
    _check_scene(scene)
    _refuse_power_law(scene, "the SLS segmented steady validity (segmented_steady_valid)")
    if scene.contact.shape != "column":
        bad, _ = _contact_pressure_bad(scene, cell)
        reasons = np.where(
            bad, "the mean contact pressure reaches the critical stress (stage 2)", ""
        ).astype(object)
        return ~bad, reasons
    kappa = STEADY_TOLERANCE_SD if tolerance_sd is None else float(tolerance_sd)
    segs = scene.protocol.segments
    wanted = scene.features
    n = cell.n_cells
    bp = beam_properties(scene.cantilever)
    law = _law(cell, bp, _lever_k(scene), CellLaw.of(scene.cell))
    plan = _plan(scene, cell, law)
    why: list[list[str]] = [[] for _ in range(n)]

    def add(mask: NDArray[np.bool_], text: str) -> None:
        for i in np.nonzero(mask)[0]:
            why[i].append(text)

    add(
        plan.switches_after_mod > 0,
        "the brush changes stage during the modulations (no route represents that)",
    )
    if any(k.startswith("relax_") for k in wanted) and len(plan.pieces[1]) > 1:
        switched = np.zeros(n, dtype=bool)
        for pc in plan.pieces[1][1:]:
            switched |= np.isfinite(pc.t0)
        add(switched, "the brush changes stage in the hold (not one exponential)")
    mods = [k for k, sg in enumerate(segs) if sg.type == "modulation"]
    hf = [k for k in mods if any(nm in wanted for nm in _names(segs[k]))]
    if hf:
        steady = _steady_responses(scene, cell, plan.stage_at_first_mod)
        bad, _ = _steady_stage_bad(plan, steady, segs)
        add(bad, "the stress reaches the critical stress during the modulations")
        ok = ~bad & (plan.switches_after_mod == 0)
        e_ring = _reference_ring_errors(scene, cell, plan, steady, hf, ok, drift_order)
        noise = scene.noise
        for k in hf:
            sk = segs[k]
            ss = steady[k]
            A = np.abs(ss.U)
            if e_ring is None:
                add(np.ones(n, dtype=bool), "the exact route cannot serve this protocol")
                break
            est = e_ring[k] + _slow_leak(scene, plan, steady, k, drift_order)
            sd_a = np.sqrt(noise.amplitude_m**2 + (noise.relative * A) ** 2)
            with np.errstate(divide="ignore", invalid="ignore"):
                sd_p = np.sqrt((noise.amplitude_m / A) ** 2 + noise.phase_rad**2)
                worse = (est > kappa * sd_a) | (est / A > kappa * sd_p) | ~np.isfinite(est)
            add(
                worse & ok,
                f"modulation {sk.frequency_Hz:g} Hz: steady error bound exceeds "
                f"{kappa:g} noise sd (start/stop ring-down {e_ring[k]:.3g} m or slow drift)",
            )
    reasons = np.array(["; ".join(w) for w in why], dtype=object)
    return reasons == "", reasons


def _reference_ring_errors(scene, cell, plan, steady, hf, ok, drift_order):
    """max over reference cells of |X_exact − X_steady| of the modulation responses alone."""
    segs = scene.protocol.segments
    if is_lumped(scene.cantilever):
        # a massless lever has no start/stop ring: the steady response is reached at once
        # (what remains is the slow cell transient, bounded by _slow_leak)
        return {k: 0.0 for k in hf}
    idx = np.nonzero(ok)[0]
    if idx.size == 0:
        return {k: np.inf for k in hf}
    kmax = max(hf, key=lambda k: segs[k].frequency_Hz)
    bp = beam_properties(scene.cantilever)
    S = bp.contact_area_m2
    ss = steady[kmax]
    Z = np.abs(ss.Fc / (ss.U + segs[kmax].amplitude_m))[idx]  # |Z| = |F/Δd|
    order = np.argsort(Z)
    refs = np.unique(idx[[order[0], order[len(order) // 2], order[-1]]])
    sub = cell.take(refs)
    law = _law(sub, bp, _lever_k(scene), CellLaw.of(scene.cell))
    plan_r = _plan(scene, sub, law)
    steady_r = _steady_responses(scene, sub, plan_r.stage_at_first_mod)
    try:
        parts = _modulation_parts(scene, sub, plan_r, steady_r, set(hf))
    except RouteError:
        return None
    out = {}
    for k in hf:
        sk = segs[k]
        tk = np.arange(sk.n_samples) / sk.sample_rate_Hz
        h = sk.amplitude_m * np.sin(2 * np.pi * sk.frequency_Hz * tk)
        fit = modulation_features(tk, -h[None, :], parts[k][0], sk.frequency_Hz, drift_order)
        X = fit.amplitude_m * np.exp(1j * fit.phase_rad)
        out[k] = float(np.max(np.abs(X - steady_r[k].U)))
    del S
    return out


def _slow_leak(scene, plan, steady, k, drift_order) -> FloatArray:
    """|lock-in leak| of the slow exponentials of segment k's deflection, per cell."""
    segs = scene.protocol.segments
    sk = segs[k]
    tk = np.arange(sk.n_samples) / sk.sample_rate_Hz
    w = lockin_weights(tk, sk.frequency_Hz, drift_order)
    law = plan.law
    p = plan.pieces[k][0]
    # the hold's relaxation in the deflection: (S/k)·C e^{−βτ}
    C_hold = (law.S / law.k) * p.sC * np.exp(-p.sB * (plan.start[k] - p.t0))
    offsets = np.concatenate([[0.0], np.cumsum([sg.record_s for sg in segs[1:]])])
    C_mod = np.zeros_like(C_hold)
    sp = None
    for j in range(1, k + 1):
        sj = segs[j]
        if sj.type != "modulation":
            continue
        ss = steady[j]
        sp = ss.sp
        a_start = offsets[k - 1] - offsets[j - 1]
        C_mod -= ss.c * np.exp(ss.sp * a_start)
        if k > j:
            C_mod += ss.c * np.exp(ss.sp * (a_start - sj.record_s))
    return np.abs(C_hold) * _leak_gain(w, tk, p.sB) + np.abs(C_mod) * _leak_gain(w, tk, -sp)


def _leak_gain(w: NDArray[np.complex128], t: FloatArray, rate: FloatArray) -> FloatArray:
    """|w·e^{−rate·t}| per cell, by a log-log table over rate (monotone-smooth in rate)."""
    T = t[-1] + (t[1] - t[0])
    grid = np.logspace(-5, math.log10(max(10.0, 50.0 * t.size)), 160) / T
    g = np.abs(np.exp(-grid[:, None] * t[None, :]) @ w)
    r = np.clip(np.asarray(rate, dtype=np.float64), grid[0], grid[-1])
    lg = np.log(np.maximum(g, 1e-300))
    return np.exp(np.interp(np.log(r), np.log(grid), lg))
