"""State-space form of the force-clamp system, shared by the time-domain routes (MODEL.md §5).

The cantilever (Eq. 13) is discretised by DQM (Eqs. 19–22, see
:mod:`brushmap.forward.cantilever`) and coupled at the tip to the cell law
(Eq. 7) as one extra state per cell (tip-condition Decision, MODEL.md §4):

    m ẅᵢ + γẇᵢ + (EI/l⁴)(K wᵢ + g₀ w₀) − (g_P/l) Sσ = 0,
    (p₁ + q₁bS/L) σ̇ = −(1 + q₀bS/L) σ + q₀(z − a·wᵢ − c w₀)/L − q₀ε_s
                       + q₁(ż − a·ẇᵢ − c ẇ₀)/L,

with w_tip = a·wᵢ + c w₀ + bSσ, w₀ = A sin ωt (dithering, Eq. 14),
z = z₀ + vt (pulling piezo), L = l_b + l_v. Between stage switches this is a
linear time-invariant system driven by a sine and a ramp: the forcing
generators (A sin ωt, A cos ωt, z, v, 1) are appended to the state, so the
whole system is ẋ = Mx per stage.

This module holds what the exact-LTI route (:mod:`brushmap.forward.exact`) and
the fixed-step reference (:mod:`brushmap.forward.reference`) share: the scaled
state matrix of every stage (:func:`state_space`), the initial state after a
step (:func:`initial_states`), and the piecewise-LTI sampler
(:func:`solve_piecewise`): samples as C Φⁱ (Φᵐ)ʲ x₀ in blocks of m ≈ √n
(batched matrix products instead of n sequential steps), and the runs whose
stress leaves its initial stage re-run by stepping, each switch located by
bracketed Newton on σ(τ) = e_σᵀ P(τ) x with the route's stage propagator P.

**Decision (switching runs, batched).** All re-run runs of a call step together
(:func:`_rerun_switching`): each pass advances every run by up to 32 samples in its
current stage (one batched product with its rows C Φⁱ and σ-rows e_σᵀΦⁱ, then Φ³²
or, where its stress leaves the stage at sample k + i, Φ^{i−1}); the runs whose
next sample leaves the stage are parked and their switches located together,
once enough are parked (:data:`_BATCH_MIN`, :data:`_BATCH_FRACTION`,
:data:`_MAX_WAIT`). The switch search (:class:`_SwitchLocator`) works on the stage
matrices balanced by powers of 2 (exact similarity), starts at the root of the
cubic Hermite interpolant of σ over the sample, and takes the per-cell search's
bracketed Newton with its stopping criteria (plus: |σ − level| at the rounding
scale of σ); Newton iterates within ‖M̃δ‖₁ ≤ 0.5 of the last one are stepped on by
a Taylor series (exact propagators only), the others evaluated by the route's
batched P(τ). The per-cell loop it replaces is kept as ``solve_piecewise_loop`` in
tests/oracles.py (the reference of tests/forward/test_switching.py and of
benchmarks/bench_forward.py): signals agree to ≤ 6e-13 of their range, the same
switches, on a dithered ramp across ε_c, a tensile ramp, a switch back during a hold
and the stability matrix's chattering cell (at N = 21 the loop's own scipy
e^{Mτ} moves it by 2e-12). Measured in one run (``benchmarks/bench_forward.py``):
0.068 → 0.0038 s per switching cell (18×) on the 131 cells that ``auto`` sends to
exact in the cervical scene pulled at 2.5 µm/s (≈ 3 switches each), 0.147 →
0.0093 s (16×) on 128 stage-change cells (≈ 180 switches each). Guards as
before, each naming the cell and run: more than ``max_switches`` switches, more
than :data:`MAX_SWITCHES_PER_SAMPLE` within one sample (chattering), a non-finite
state. Where Φ^{i−1}x and the σ-rows disagree by rounding on the side of the
critical stress, the one-sample step Φx decides (as in the per-cell loop); a
state found on the wrong side by rounding after a pass is switched at once with σ
on the bound. A cell's signals do not depend on the other cells of the call
beyond rounding (≤ 1e-16 measured, 1e-15 tested).

**Decision (switches at the sampling's resolution).** As in the per-cell loop, a run
is searched for a switch where a sample's end lies outside its stage: two crossings
within one sample are not seen, and of several the search finds one, not necessarily
the first. Against the same route sampled 16–64× finer the signals agree to 3e-12 up to
Q = 1e4 (τ = 2Q/ω₁ = 0.54 s); on a barely damped beam (Q = 1e5, γ = 0) the ringing
carries σ across σ_c several times within a sample and the dithered deflection is 1e-3
off. So a cell that switches stage on a beam with Q > :data:`SWITCHING_MAX_Q` (3e4, the
geometric middle of the last agreeing and the first failing Q measured) is refused
with a :class:`RouteError` naming it, rather than answered wrong.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from ..scene import Cantilever
from .cantilever import BeamProperties, StableBeam, beam_properties, dqm_beam_stable
from .cell import (
    STAGE_1,
    STAGE_2_COMPRESSION,
    STAGE_2_TENSION,
    CellLaw,
    CellParams,
    StageOperators,
)

FloatArray = NDArray[np.float64]


#: Largest quality factor at which stage switches are located from the samples (module
#: docstring, "switches at the sampling's resolution").
SWITCHING_MAX_Q = 3e4

__all__ = [
    "N_GEN",
    "BatchPropagator",
    "Drive",
    "MAX_SWITCHES_PER_SAMPLE",
    "RouteError",
    "Signals",
    "StateSpace",
    "block_outputs",
    "initial_states",
    "pack_signals",
    "solve_piecewise",
    "state_space",
]

N_GEN = 5  # generator states: A sin ωt, A cos ωt, z, v, 1


class RouteError(RuntimeError):
    """A solver route cannot serve a case (message says why and which route can)."""


@dataclass(frozen=True)
class Drive:
    """One run of the protocol: z(t) = z₀ + vt (step at t = 0), w₀ = A sin 2πft."""

    step_m: float
    velocity_m_per_s: float
    amplitude_m: float
    frequency_Hz: float
    record_s: float
    sample_rate_Hz: float

    @property
    def n_samples(self) -> int:
        return int(round(self.record_s * self.sample_rate_Hz))

    @property
    def omega(self) -> float:
        return 2 * math.pi * self.frequency_Hz

    @property
    def t_s(self) -> FloatArray:
        return np.arange(self.n_samples) / self.sample_rate_Hz


@dataclass(frozen=True)
class Signals:
    """Time series of a force-clamp run and its quasi-static twin (A = 0).

    Arrays are ``(n_cells, n_samples)`` at t_k = k/f_s; ``final_*`` are at t = T.
    ``u`` is the bending deflection w(l) − w(0) (what the optical lever reads),
    ``force`` the interaction force Sσ (Eq. 14).
    """

    t_s: FloatArray
    u_dynamic_m: FloatArray
    u_quasistatic_m: FloatArray
    force_dynamic_N: FloatArray
    force_quasistatic_N: FloatArray
    final_force_quasistatic_N: FloatArray
    final_force_dynamic_N: FloatArray
    n_switches: NDArray[np.int64]
    route: str


# --------------------------------------------------------------------------- system
@dataclass(frozen=True)
class StateSpace:
    """Scaled state matrices of every stage and what the samplers need around them."""

    M: FloatArray  # (n_stages, n_cells, d, d) scaled, per stage
    scale: FloatArray  # (d,)
    out: FloatArray  # (2, d): rows for u and force (scaled state → SI)
    i_sigma: int
    sigma_c: FloatArray  # (n_cells,) scaled critical stress (compression)
    sigma_ct: FloatArray  # (n_cells,) scaled tensile critical stress (stage 2 below −σ_ct)
    jump_comp: FloatArray  # (n_stages, n_cells): Δz per Δσ (SI), instantaneous law
    sigma_ref: float
    v0_per_A: FloatArray  # (d,) scaled initial state per unit dither amplitude
    ops: StageOperators

    def bounds(self, ci: int) -> FloatArray:
        """Scaled stress interval (lower, upper) of every stage of cell ``ci``, (n_stages, 2)."""
        n_st = self.M.shape[0]
        stage = np.repeat(np.arange(n_st)[:, None], self.sigma_c.size, axis=1)
        lo, hi = self.ops.bounds(stage)
        return np.stack([lo[:, ci], hi[:, ci]], axis=1) / self.sigma_ref


def state_space(
    cell: CellParams, ops: StageOperators, bp: BeamProperties, beam: StableBeam, omega: float
) -> StateSpace:
    """Scaled state matrix of every stage (relative beam coordinates, see :class:`StableBeam`).

    State: y₁ (n₁ bending coordinates), ẏ₁, σ, then the generators A sin ωt,
    A cos ωt, z, v, 1. Base motion w₀ = A sin ωt enters as the inertial line load
    F_in = −m ẅ₀ − γẇ₀ = m ω² (A sin) − γω (A cos).
    """
    n = beam.n_dof
    d = 2 * n + 1 + N_GEN
    nc = cell.n_cells
    EI, m, l, S = bp.EI_N_m2, bp.mass_per_length_kg_per_m, bp.length_m, bp.contact_area_m2
    gam = bp.damping_N_s_per_m2
    b = beam.b_per_EI * l**3 / EI
    kap = l**4 / EI
    w1 = bp.omega1_rad_per_s
    w_ref = 1e-9
    sig_ref = bp.spring_constant_N_per_m * w_ref / S
    scale = np.concatenate(
        [np.full(n, w_ref), np.full(n, w_ref * w1), [sig_ref], [w_ref, w_ref, w_ref, w_ref, 1.0]]
    )
    iw, iv, isg = slice(0, n), slice(n, 2 * n), 2 * n
    i_s, i_c, i_z, i_e, i_1 = 2 * n + 1 + np.arange(N_GEN)
    # F_in per generator state (sin, cos) and its time derivative
    fin_s, fin_c = m * omega**2, -gam * omega
    dfin_s, dfin_c = -fin_c * omega, fin_s * omega  # d/dt: sin' = ω cos, cos' = −ω sin
    base = np.zeros((d, d))
    base[iw, iv] = np.eye(n)
    base[iv, iv] = -gam / m * np.eye(n)
    base[iv, iw] = -EI / (m * l**4) * beam.K
    base[iv, i_s] = beam.r * fin_s / m
    base[iv, i_c] = beam.r * fin_c / m
    base[iv, isg] = beam.gP * S / (m * l)
    base[i_s, i_c] = omega
    base[i_c, i_s] = -omega
    base[i_z, i_e] = 1.0
    M = np.broadcast_to(base, (ops.n_stages, nc, d, d)).copy()
    L = ops.total_length_m[None, :]
    p1, q0, q1, es = ops.p1_s, ops.q0_Pa, ops.q1_Pa_s, ops.strain_shift
    Ds = p1 + q1 * b * S / L
    # w_tip = w₀ + a·y₁ + ρκ F_in + bSσ,  ẇ_tip = ω A cos + a·ẏ₁ + ρκ Ḟ_in + bSσ̇
    tip_s = 1.0 + beam.rho * kap * fin_s
    tip_c = beam.rho * kap * fin_c
    dtip_s = beam.rho * kap * dfin_s
    dtip_c = omega + beam.rho * kap * dfin_c
    M[..., isg, isg] = -(1 + q0 * b * S / L) / Ds
    M[..., isg, iw] = -(q0 / (L * Ds))[..., None] * beam.a
    M[..., isg, iv] = -(q1 / (L * Ds))[..., None] * beam.a
    M[..., isg, i_s] = -(q0 * tip_s + q1 * dtip_s) / (L * Ds)
    M[..., isg, i_c] = -(q0 * tip_c + q1 * dtip_c) / (L * Ds)
    M[..., isg, i_z] = q0 / (L * Ds)
    M[..., isg, i_e] = q1 / (L * Ds)
    M[..., isg, i_1] = -q0 * es / Ds
    Mx = M * scale[None, None, None, :] / scale[None, None, :, None]
    out = np.zeros((2, d))
    out[0, iw] = beam.a
    out[0, i_s] = tip_s - 1.0
    out[0, i_c] = tip_c
    out[0, isg] = b * S
    out[1, isg] = S
    out = out * scale[None, :]
    jump = Ds * L / q1
    v0 = np.zeros(d)  # initial ẏ₁ per unit A: the beam at rest while the base moves at Aω
    v0[iv] = -omega * beam.one / scale[iv]
    return StateSpace(
        Mx,
        scale,
        out,
        isg,
        ops.critical_stress_Pa / sig_ref,
        ops.tensile_critical_stress_Pa / sig_ref,
        jump,
        sig_ref,
        v0,
        ops,
    )


def initial_states(sysm: StateSpace, drive: Drive, n_cells: int, dynamic: bool):
    """Scaled state just after t = 0 (rest, plus the σ jump of a step z₀), and its stage.

    At rest in absolute coordinates: the bending velocity is −ẇ₀(0) = −Aω on every point.
    """
    d = sysm.scale.size
    x = np.zeros((n_cells, d))
    amp = drive.amplitude_m if dynamic else 0.0
    gen = np.array([0.0, amp, drive.step_m, drive.velocity_m_per_s, 1.0])
    x[:, d - N_GEN :] = gen / sysm.scale[d - N_GEN :]
    x += amp * sysm.v0_per_A
    z0 = drive.step_m
    J1, J2 = sysm.jump_comp[0], sysm.jump_comp[1]
    s1 = z0 / J1
    sc = sysm.sigma_c * sysm.sigma_ref
    st = -sysm.sigma_ct * sysm.sigma_ref
    over = s1 > sc
    under = s1 < st
    with np.errstate(invalid="ignore"):
        s = np.where(over, sc + (z0 - J1 * sc) / J2, np.where(under, st + (z0 - J1 * st) / J2, s1))
    x[:, sysm.i_sigma] = s / sysm.sigma_ref
    stage = np.where(over, STAGE_2_COMPRESSION, np.where(under, STAGE_2_TENSION, STAGE_1))
    return x, stage.astype(np.int64)


def block_outputs(Phi: FloatArray, X0: FloatArray, out: FloatArray, n_out_times: int) -> FloatArray:
    """y_k = out · Φᵏ x₀ for k = 0 … n_out_times−1, all cells and runs at once.

    Phi (c, d, d), X0 (c, d, r) → (c, 2, r, n_out_times). Uses k = j·m + i with
    Φᵏ x₀ = Φⁱ (Φᵐ)ʲ x₀: m + J sequential batched products instead of k.
    """
    c, d, _ = Phi.shape
    r = X0.shape[2]
    m = 1 << max(0, math.ceil(math.log2(max(1.0, math.sqrt(n_out_times)))))
    J = -(-n_out_times // m)
    # rows out·Φⁱ, i < m
    P = np.empty((c, m, 2, d))
    row = np.broadcast_to(out, (c, 2, d)).copy()
    for i in range(m):
        P[:, i] = row
        row = row @ Phi
    Pm = Phi.copy()
    for _ in range(int(math.log2(m))):
        Pm = Pm @ Pm
    Xs = np.empty((c, d, J, r))
    x = X0.copy()
    for j in range(J):
        Xs[:, :, j] = x
        x = Pm @ x
    Y = P.reshape(c, m * 2, d) @ Xs.reshape(c, d, J * r)  # (c, m*2, J*r)
    Y = Y.reshape(c, m, 2, J, r).transpose(0, 2, 4, 3, 1).reshape(c, 2, r, J * m)
    return Y[..., :n_out_times]


# --------------------------------------------------------------------------- propagators
class BatchPropagator(Protocol):
    """Sub-sample propagators of the switching cells' stages, evaluated for many at once.

    ``P(stage, cell, tau)`` → (J, d, d): the propagator over ``tau[j]`` ≤ h of stage
    ``stage[j]`` of switching cell ``cell[j]`` (e^{Mτ} for the exact route, the
    fixed-step integrator's for the reference). ``semigroup`` says whether
    P(a + b) = P(b)P(a) holds, so that a Newton iterate may be propagated from
    the previous one by a short exact step (:meth:`_SwitchLocator.short`).
    """

    semigroup: bool

    def __call__(self, stage: NDArray, cell: NDArray, tau: FloatArray) -> FloatArray: ...


#: ‖Mδ‖₁ up to which a Newton iterate is propagated from the previous one by the
#: truncated Taylor series of e^{Mδ} (exact route only).
_SHORT_STEP_NORM = 0.5
#: More than this many stage switches within one sample is chattering (RouteError).
MAX_SWITCHES_PER_SAMPLE = 16
#: Deferred switch location: the stepping loop parks a run whose stress left its stage
#: and locates the parked runs' switches together once this many are parked (or this
#: fraction of the live runs), or the oldest has waited :data:`_MAX_WAIT` passes, or
#: no run is left to step (measured: 8 … 96 passes and 1/8 … 1/4 within 5 %).
_BATCH_MIN = 8
_BATCH_FRACTION = 1 / 8
_MAX_WAIT = 24


#: θ_K with θ_K^{K+1}/(K+1)! = 1e-4·2⁻⁵³: K Taylor terms of e^A suffice for ‖A‖ ≤ θ_K.
_TAYLOR_BOUNDS = np.array(
    [(1e-4 * 2.0**-53 * math.factorial(kk + 1)) ** (1.0 / (kk + 1)) for kk in range(1, 40)]
)


def _taylor_terms(theta: FloatArray) -> NDArray[np.int64]:
    """Terms K of the Taylor series of e^A for ‖A‖ ≤ θ (remainder below 1e-4·2⁻⁵³)."""
    return np.searchsorted(_TAYLOR_BOUNDS, theta) + 1


class _SwitchLocator:
    """Switch search and sub-sample steps of the switching runs, in balanced coordinates.

    The stage matrices are balanced by a diagonal of powers of 2 taken from the beam
    block (the same for every cell): x̃ = x/D, M̃ = D⁻¹MD, so e^{M̃τ} = D⁻¹e^{Mτ}D
    with ‖M̃h‖₁ ≈ 1.2e3 instead of 6e4 (N = 9): fewer doublings in e^{M̃τ}, and
    Newton iterates close to the last one are stepped on by a short Taylor series.
    σ is not scaled (D_σ = 1).
    """

    def __init__(
        self,
        stage_propagator: Callable[[FloatArray], BatchPropagator],
        M: FloatArray,
        n_beam: int,
        i_sig: int,
        h: float,
    ):
        d = M.shape[-1]
        D = np.ones(d)
        if n_beam:
            _, (sca, _) = scipy.linalg.matrix_balance(
                M[0, 0, :n_beam, :n_beam], permute=False, separate=True
            )
            D[:n_beam] = sca
        self.D = D
        self.M = M / D[:, None] * D[None, :]
        self.norm = np.abs(self.M).sum(axis=-2).max(axis=-1)  # (n_st, n_cells)
        self.prop: BatchPropagator = stage_propagator(self.M)
        self.i_sig, self.h = i_sig, h

    def full(self, stage, cell, tau, x) -> tuple[FloatArray, FloatArray]:
        """P(τ)x (from the start of the step) and |P_σ|·|x| (the rounding scale of σ)."""
        P = self.prop(stage, cell, tau)
        y = np.matmul(P, x[:, :, None])[:, :, 0]
        return y, np.einsum("jk,jk->j", np.abs(P[:, self.i_sig, :]), np.abs(x))

    def short(self, stage, cell, dt, x) -> FloatArray:
        """e^{M̃ dt}x for ‖M̃ dt‖₁ ≤ :data:`_SHORT_STEP_NORM` (Taylor series, each run
        with its own number of terms)."""
        M = self.M[stage, cell]
        K = _taylor_terms(self.norm[stage, cell] * np.abs(dt))
        v = x.copy()
        term = x
        for k in range(1, int(K.max(initial=0)) + 1):
            term = np.matmul(M, term[:, :, None])[:, :, 0] * np.where(K >= k, dt / k, 0.0)[:, None]
            v += term
        return v

    def step(self, stage, cell, dt, t_from, x_from, x0):
        """State at t_from + dt: a short step from x_from where ‖M̃ dt‖₁ is small (exact
        propagators), else P(t_from + dt) x0 from the start. Returns it, the mask of the
        runs that took a full step and their rounding scale of σ."""
        far = ~(self.prop.semigroup & (self.norm[stage, cell] * np.abs(dt) <= _SHORT_STEP_NORM))
        y = np.empty_like(x_from)
        noise = None
        if (~far).any():
            n = ~far
            y[n] = self.short(stage[n], cell[n], dt[n], x_from[n])
        if far.any():
            y[far], noise = self.full(stage[far], cell[far], (t_from + dt)[far], x0[far])
        return y, far, noise

    def locate(self, stage, cell, x, xn, level, r) -> tuple[FloatArray, FloatArray]:
        """τ in (0, r] with σ(τ) = level and the state there, for J runs at once.

        ``x`` is the state at τ = 0 (stress on its side of ``level``) and ``xn`` the
        stage's state at τ = r (across it). Start: the root of the cubic Hermite
        interpolant of σ through σ, σ̇ at both ends (bracketed Newton on the cubic).
        Then bracketed Newton on σ(τ) = [P(τ)x]_σ with σ̇ = [M P(τ)x]_σ, each run until
        converged: |σ(τ) − level| at the rounding level of σ, or a step below 4 ε r, or
        a bracket below 4e-16 r (the per-cell search's criteria).
        """
        eps = np.finfo(float).eps
        i_sig = self.i_sig
        Mrow = self.M[stage, cell, i_sig]
        f0 = x[:, i_sig] - level
        f1 = xn[:, i_sig] - level
        d0 = r * np.einsum("jk,jk->j", Mrow, x)
        d1 = r * np.einsum("jk,jk->j", Mrow, xn)
        ca = 2 * f0 + d0 - 2 * f1 + d1
        cb = -3 * f0 - 2 * d0 + 3 * f1 - d1
        with np.errstate(divide="ignore", invalid="ignore"):
            t = f0 / (f0 - f1)
            tl, th = np.zeros_like(t), np.ones_like(t)
            for _ in range(4):
                p = ((ca * t + cb) * t + d0) * t + f0
                dp = (3 * ca * t + 2 * cb) * t + d0
                same = (p > 0) == (f0 > 0)
                tl = np.where(same, t, tl)
                th = np.where(same, th, t)
                tn = t - p / dp
                t = np.where((tl < tn) & (tn < th), tn, 0.5 * (tl + th))
        t = np.where(np.isfinite(t) & (t > 0) & (t < 1), t, 0.5)
        J = x.shape[0]
        lo, hi, flo = np.zeros(J), r.astype(float, copy=True), f0
        tau = t * r
        xt, noise = self.full(stage, cell, tau, x)
        tau_out = np.empty(J)
        x_out = np.empty_like(x)
        act = np.arange(J)
        for it in range(200):
            ft = xt[:, i_sig] - level[act]
            dft = np.einsum("jk,jk->j", Mrow[act], xt)
            same = (ft > 0) == (flo > 0)
            lo = np.where(same, tau, lo)
            flo = np.where(same, ft, flo)
            hi = np.where(same, hi, tau)
            mid = 0.5 * (lo + hi)
            with np.errstate(divide="ignore", invalid="ignore"):
                tn = np.where(dft != 0, tau - ft / dft, mid)
            tn = np.where((lo < tn) & (tn < hi), tn, mid)
            ra = r[act]
            at_root = np.abs(ft) <= 4 * eps * np.maximum(np.abs(level[act]), noise)
            stepped = ~at_root & (
                (np.abs(tn - tau) <= 4 * eps * ra) | (hi - lo <= 4e-16 * ra) | (it == 199)
            )
            done = at_root | stepped
            if done.any():
                tau_out[act[at_root]] = tau[at_root]
                x_out[act[at_root]] = xt[at_root]
                if stepped.any():
                    ist = act[stepped]
                    tau_out[ist] = tn[stepped]
                    x_out[ist] = self.step(
                        stage[ist], cell[ist], tn[stepped] - tau[stepped], tau[stepped],
                        xt[stepped], x[ist],
                    )[0]  # fmt: skip
                keep = ~done
                act, lo, hi, flo = act[keep], lo[keep], hi[keep], flo[keep]
                tn, tau, xt, noise = tn[keep], tau[keep], xt[keep], noise[keep]
                if not act.size:
                    break
            xt, far, nz = self.step(stage[act], cell[act], tn - tau, tau, xt, x[act])
            if nz is not None:
                noise[far] = nz  # a short step keeps the last full step's rounding scale
            tau = tn
        return tau_out, x_out

    def finish_sample(self, cel, st, xs, xn, k, nsw, rids, bounds_sw, run_name, max_sw, route):
        """Finish one sample of the parked runs (states ``xs`` at sample k, candidates
        ``xn`` out of their stage): locate each switch, continue in the new stage over
        the rest of the sample, repeat while the stress is outside the new stage.
        Returns the states at sample k + 1 and their stages."""
        i_sig, h, D = self.i_sig, self.h, self.D
        xs = xs / D
        xn = xn / D
        st = st.copy()
        n = st.size
        rem = np.full(n, h)
        sub = np.zeros(n, dtype=np.int64)
        act = np.arange(n)
        while act.size:
            sg = xn[act, i_sig]
            bad = ~np.isfinite(sg) | ~np.isfinite(xs[act]).all(axis=1)
            if bad.any():
                j = act[np.argmax(bad)]
                raise RouteError(
                    f"{route} route: {run_name[rids[j]]}: non-finite state at "
                    f"t = {k[j] * h:.6g} s; the case is outside what this route can represent"
                )
            s_a, c_a = st[act], cel[act]
            up = sg > bounds_sw[s_a, c_a, 1]
            level = np.where(up, bounds_sw[s_a, c_a, 1], bounds_sw[s_a, c_a, 0])
            tau, xsw = self.locate(s_a, c_a, xs[act], xn[act], level, rem[act])
            xsw[:, i_sig] = level
            s_new = StageOperators.next_stage(s_a, up).astype(np.int64)
            st[act] = s_new
            nsw[rids[act]] += 1
            rem[act] -= tau
            sub[act] += 1
            over = (nsw[rids[act]] > max_sw) | (sub[act] > MAX_SWITCHES_PER_SAMPLE)
            if over.any():
                j = act[np.argmax(over)]
                t = k[j] * h
                if sub[j] > MAX_SWITCHES_PER_SAMPLE:
                    why = (
                        f"more than {MAX_SWITCHES_PER_SAMPLE} stage switches within the sample "
                        f"at t = {t:.6g} s (chattering)"
                    )
                else:
                    why = f"more than {max_sw} stage switches (by t = {t:.6g} s)"
                raise RouteError(
                    f"{route} route: {run_name[rids[j]]}: {why}; the brush law sits on its "
                    "critical stress"
                )
            xn_a = xsw.copy()
            pos = rem[act] > 0
            if pos.any():
                xn_a[pos] = self.full(s_new[pos], c_a[pos], rem[act][pos], xsw[pos])[0]
            xs[act] = xsw
            xn[act] = xn_a
            sg = xn_a[:, i_sig]
            inb = (bounds_sw[s_new, c_a, 0] <= sg) & (sg <= bounds_sw[s_new, c_a, 1])
            act = act[~inb]
        return xn * D, st


#: Samples per pass of the switching runs' stepping, at most (fewer when the power tables
#: of the switching cells' stages would exceed :data:`_BLOCK_BYTES`). Measured on 131
#: cervical cells (≈ 3 switches each) and 128 stage-change cells (≈ 180): 16 → 32 saves
#: 10–20 %, 64 another 3 % (each pass writes every run's m outputs to its own memory).
SWITCH_BLOCK = 32
_BLOCK_BYTES = 64e6


def _block_tables(
    Phi_sw: FloatArray, out: FloatArray, i_sig: int, m: int, stages: NDArray
) -> tuple[FloatArray, FloatArray]:
    """Powers Φʲ (j = 0 … m) and the rows of a pass of every cell of ``Phi_sw`` in the
    ``stages`` some cell can reach (the others are left unset): u·Φⁱ and F·Φⁱ for
    i < m, then the σ rows of Φⁱ for i = 1 … m, (3m, d) per cell."""
    n_st, nc, d, _ = Phi_sw.shape
    Pw = np.empty((n_st, nc, m + 1, d, d))
    Rw = np.empty((n_st, nc, 3 * m, d))
    for s in stages:
        P = Pw[s]
        P[:, 0] = np.eye(d)
        for j in range(1, m + 1):
            np.matmul(Phi_sw[s], P[:, j - 1], out=P[:, j])
        Rw[s, :, : 2 * m] = (out @ P[:, :m]).transpose(0, 2, 1, 3).reshape(nc, 2 * m, d)
        Rw[s, :, 2 * m :] = P[:, 1:, i_sig, :]
    return Pw, Rw


def _rerun_switching(
    Y: FloatArray,
    run_idx: tuple[NDArray, NDArray],
    sysm: StateSpace,
    loc: _SwitchLocator,
    Phi_sw: FloatArray,
    bounds_sw: FloatArray,
    run_cell: NDArray,
    run_name: list[str],
    X0: FloatArray,
    stage0: NDArray,
    h: float,
    n_times: int,
    max_switches: int,
    route: str,
) -> NDArray[np.int64]:
    """Step every run through ``n_times`` samples together, switching stage where σ leaves
    its stage (all runs of cells that switch; the runs' cells index ``Phi_sw``).

    Each pass advances every live run by up to m samples (:data:`SWITCH_BLOCK`) in its
    current stage: one batched product of the run's rows [u, F, σ]·Φⁱ (i ≤ m) with its
    state gives the outputs and the stresses of the next m samples. A run whose
    stresses stay in its stage's interval moves on by Φᵐ; a run whose stress leaves
    it at sample k + i jumps to sample k + i − 1 (Φ^{i−1}) and, if the one-sample step
    Φx from there leaves the interval too, is parked there. The parked runs'
    switches are located together (:meth:`_SwitchLocator.locate`), the runs finish their
    sample in the new stage (more switches within it located the same way) and
    rejoin. From stage 1 the upper bound leads to stage 2 in compression and the
    lower one to stage 2 in tension; from either stage 2 back to stage 1.
    ``bounds_sw[s, c]`` is the scaled interval (lower, upper) of stage s.

    The outputs go to ``Y[c, :, r, k]`` (cells, 2, runs, ≥ n_times + m) for the runs'
    cells and run indices ``run_idx``, set to NaN first (a sample left unwritten would
    make the route refuse). Returns the switches per run.
    """
    i_sig, out = sysm.i_sigma, sysm.out
    R, d = X0.shape
    n_uc = Phi_sw.shape[1]
    stages = np.nonzero(np.isfinite(Phi_sw[:, :, 0, 0]).any(axis=1))[0]  # reachable
    per_sample = stages.size * n_uc * d * (d + 3) * 8.0  # bytes of the tables per unit m
    m = int(max(1, min(SWITCH_BLOCK, _BLOCK_BYTES // per_sample - 1)))
    Pw, Rw = _block_tables(Phi_sw, out, i_sig, m, stages)
    cg, rg = (np.asarray(a, dtype=np.int64) for a in run_idx)
    Y[cg, :, rg] = np.nan
    # W[c, r, k] = Y[c, :, r, k : k + m]: a run's outputs of a pass, written as one block
    s0, s1, s2, s3 = Y.strides
    W = np.lib.stride_tricks.as_strided(
        Y, Y.shape[:1] + Y.shape[2:3] + (n_times, 2, m), (s0, s2, s3, s1, s3), writeable=True
    )
    nsw = np.zeros(R, dtype=np.int64)
    last = n_times - 1
    ar1 = np.arange(1, m + 1)
    # live runs
    rid = np.arange(R)
    cel = run_cell.astype(np.int64)
    x = X0.astype(float, copy=True)
    st = stage0.astype(np.int64, copy=True)
    k = np.zeros(R, dtype=np.int64)
    Rrun = Rw[st, cel]
    Pm = Pw[st, cel, m]
    lo, hi = bounds_sw[st, cel, 0], bounds_sw[st, cel, 1]
    parked = np.zeros(R, dtype=bool)
    xcand = np.zeros((R, d))  # a parked run's candidate Φx (out of its stage)
    park_it = np.zeros(R, dtype=np.int64)
    it = 0

    def set_stage(j: NDArray, s_new: NDArray) -> None:
        st[j] = s_new
        Rrun[j] = Rw[s_new, cel[j]]
        Pm[j] = Pw[s_new, cel[j], m]
        lo[j], hi[j] = bounds_sw[s_new, cel[j], 0], bounds_sw[s_new, cel[j], 1]

    while rid.size:
        Yb = np.matmul(Rrun, x[:, :, None]).reshape(-1, 3 * m)
        W[cg, rg, k] = Yb[:, : 2 * m].reshape(-1, 2, m)
        sig = Yb[:, 2 * m :]
        inb = ((lo[:, None] <= sig) & (sig <= hi[:, None])) | ((k[:, None] + ar1) > last)
        allin = inb.all(axis=1)
        fin = allin & (k + m > last) & ~parked
        if fin.any():
            keep = ~fin
            rid, cg, rg, cel, x, st, k = (a[keep] for a in (rid, cg, rg, cel, x, st, k))
            Rrun, Pm, lo, hi = Rrun[keep], Pm[keep], lo[keep], hi[keep]
            parked, xcand, park_it = parked[keep], xcand[keep], park_it[keep]
            allin, inb = allin[keep], inb[keep]
            if not rid.size:
                break
        adv = allin & ~parked
        if adv.any():
            np.copyto(x, np.matmul(Pm, x[:, :, None])[:, :, 0], where=adv[:, None])
            k += m * adv
        exits = np.nonzero(~allin & ~parked)[0]
        if exits.size:
            j = np.argmin(inb[exits], axis=1)  # the step j → j + 1 leaves the stage
            xe = np.matmul(Pw[st[exits], cel[exits], j], x[exits][:, :, None])[:, :, 0]
            xn = np.matmul(Pw[st[exits], cel[exits], 1], xe[:, :, None])[:, :, 0]
            x[exits] = xe
            k[exits] += j
            sg = xn[:, i_sig]
            stay = (lo[exits] <= sg) & (sg <= hi[exits])
            # Φʲ x and the rows' stress differ by rounding: a run whose one-sample step
            # stays in its stage moves on by it
            x[exits[stay]] = xn[stay]
            k[exits[stay]] += 1
            pk = exits[~stay]
            parked[pk] = True
            xcand[pk] = xn[~stay]
            park_it[pk] = it
        n_park = int(np.count_nonzero(parked))
        if n_park and (
            n_park >= max(_BATCH_MIN, _BATCH_FRACTION * rid.size)
            or n_park == rid.size
            or it - park_it[parked].min() >= _MAX_WAIT
        ):
            jp = np.nonzero(parked)[0]
            xn, s_new = loc.finish_sample(
                cel[jp],
                st[jp],
                x[jp],
                xcand[jp],
                k[jp],
                nsw,
                rid[jp],
                bounds_sw,
                run_name,
                max_switches,
                route,
            )
            x[jp] = xn
            k[jp] += 1
            set_stage(jp, s_new)
            parked[jp] = False
        # a state just outside its stage by rounding (the rows said inside): switch it at
        # once, σ on the bound (the stress is on the critical stress to rounding)
        s0 = x[:, i_sig]
        off = ~((lo <= s0) & (s0 <= hi)) & ~parked
        if off.any():
            jo = np.nonzero(off)[0]
            if not np.isfinite(x[jo]).all():
                j0 = jo[np.argmax(~np.isfinite(x[jo]).all(axis=1))]
                raise RouteError(
                    f"{route} route: {run_name[rid[j0]]}: non-finite state at "
                    f"t = {k[j0] * h:.6g} s; the case is outside what this route can represent"
                )
            up = s0[jo] > hi[jo]
            x[jo, i_sig] = np.where(up, hi[jo], lo[jo])
            nsw[rid[jo]] += 1
            set_stage(jo, StageOperators.next_stage(st[jo], up).astype(np.int64))
        it += 1
    return nsw


@dataclass(frozen=True)
class _FirstPass:
    """Every run of every cell stepped in its initial stage (the switches come after)."""

    bp: object
    beam: object
    ops: object
    sysm: StateSpace
    h: float
    ns: int
    runs: list[str]
    X0s: list[FloatArray]
    stage_mat: NDArray  # (cells, runs) initial stage
    Phi: dict  # stage -> (cells in it, one-sample propagators)
    Ypad: FloatArray  # (cells, 2, runs, ns + 1 + pad)
    crosses: NDArray  # (cells, runs): the stress leaves its initial stage

    @property
    def Y(self) -> FloatArray:
        return self.Ypad[..., : self.ns + 1]


def _first_pass(
    cell: CellParams,
    cantilever: Cantilever,
    drive: Drive,
    dqm_points: int,
    dynamic: bool,
    quasistatic: bool,
    one_sample: Callable[[FloatArray, float], FloatArray],
    law: CellLaw | None,
    pad: int,
) -> _FirstPass:
    """The part of :func:`solve_piecewise` (and its loop reference) before the switches:
    the system, the initial states, the outputs of every run in its initial stage by
    block products, and which runs' stress leaves that stage. ``pad`` extra samples at
    the end of the output array (the batched switching writes a pass beyond the end)."""
    bp = beam_properties(cantilever)
    beam = dqm_beam_stable(dqm_points)
    ops = cell.stage_operators(law)
    sysm = state_space(cell, ops, bp, beam, drive.omega)
    nc = cell.n_cells
    h = 1.0 / drive.sample_rate_Hz
    ns = drive.n_samples
    runs = [r for r, on in (("dyn", dynamic), ("qs", quasistatic)) if on]
    X0s, stages = [], []
    for r in runs:
        x0, st = initial_states(sysm, drive, nc, r == "dyn")
        X0s.append(x0)
        stages.append(st)
    stage_mat = np.stack(stages, axis=1)  # (nc, r)
    Ypad = np.empty((nc, 2, len(runs), ns + 1 + pad))
    Y = Ypad[..., : ns + 1]
    # one-sample propagators only of the stages that cells start in (usually all in
    # stage 1); the runs share Φ within a group
    Phi: dict[int, tuple[NDArray, FloatArray]] = {}
    for s in range(sysm.M.shape[0]):
        cells_s = np.nonzero((stage_mat == s).any(axis=1))[0]
        if not cells_s.size:
            continue
        Phi[s] = (cells_s, one_sample(sysm.M[s, cells_s], h))
        for rr in range(len(runs)):
            sel = np.nonzero(stage_mat[:, rr] == s)[0]
            if not sel.size:
                continue
            pos = np.searchsorted(cells_s, sel)
            X0 = X0s[rr][sel][:, :, None]
            Y[sel, :, rr : rr + 1] = block_outputs(Phi[s][1][pos], X0, sysm.out, ns + 1)
    # cells whose stress leaves its initial stage: re-run by stepping with located switches
    S = bp.contact_area_m2
    F = Y[:, 1]
    crosses = np.zeros((nc, len(runs)), dtype=bool)
    for rr in range(len(runs)):
        lo, hi = ops.bounds(stage_mat[:, rr])
        with np.errstate(invalid="ignore"):
            out_of_stage = (F[:, rr] > (hi * S)[:, None]) | (F[:, rr] < (lo * S)[:, None])
        crosses[:, rr] = out_of_stage.any(axis=1)
    return _FirstPass(bp, beam, ops, sysm, h, ns, runs, X0s, stage_mat, Phi, Ypad, crosses)


def solve_piecewise(
    cell: CellParams,
    cantilever: Cantilever,
    drive: Drive,
    *,
    dqm_points: int,
    dynamic: bool,
    quasistatic: bool,
    max_switches: int,
    route: str,
    one_sample: Callable[[FloatArray, float], FloatArray],
    stage_propagator: Callable[[FloatArray], BatchPropagator],
    law: CellLaw | None = None,
) -> Signals:
    """Sampled solution of the piecewise-LTI system with a route's propagators.

    Parameters
    ----------
    one_sample
        ``one_sample(M, h)`` → the one-sample propagator Φ of every matrix in the
        batch ``M`` (…, d, d), e.g. e^{Mh} (exact LTI) or R(hM/m)ᵐ (Radau IIA).
    stage_propagator
        ``stage_propagator(M)`` with M (n_stages, n_cells, d, d) the (balanced) stage
        matrices of the cells that switch → a :class:`BatchPropagator`
        ``P(stage, cell, τ)``, the propagators over 0 < τ ≤ h (to locate stage
        switches inside a sample).
    law
        The scene's :class:`~brushmap.forward.cell.CellLaw` (default: printed).
    """
    fp = _first_pass(
        cell, cantilever, drive, dqm_points, dynamic, quasistatic, one_sample, law,
        pad=SWITCH_BLOCK,
    )  # fmt: skip
    bp, beam, ops, sysm, h, ns = fp.bp, fp.beam, fp.ops, fp.sysm, fp.h, fp.ns
    runs, X0s, stage_mat, Phi, Ypad, Y = fp.runs, fp.X0s, fp.stage_mat, fp.Phi, fp.Ypad, fp.Y
    crosses, n_st = fp.crosses, sysm.M.shape[0]
    n_sw = np.zeros(cell.n_cells, dtype=np.int64)
    if crosses.any():
        q_eff = (
            bp.mass_per_length_kg_per_m * bp.omega1_rad_per_s / bp.damping_N_s_per_m2
            if bp.damping_N_s_per_m2 > 0
            else math.inf
        )
        if q_eff > SWITCHING_MAX_Q:
            c0 = int(np.nonzero(crosses.any(axis=1))[0][0])
            raise RouteError(
                f"{route} route: cell {c0} switches brush stage on a cantilever with Q = "
                f"{q_eff:.3g} > {SWITCHING_MAX_Q:g}: its ringing can cross the critical stress "
                "several times within one sample, which sample-end switch detection misses "
                f"({int(crosses.any(axis=1).sum())} such cells); raise the damping or use "
                "route='reference' (adaptive, with switch events)"
            )
        ci_run, rr_run = np.nonzero(crosses)
        uc, run_cell = np.unique(ci_run, return_inverse=True)
        Msw = np.ascontiguousarray(sysm.M[:, uc])
        Phi_sw = _switching_propagators(sysm, ops, uc, Phi, one_sample, h)
        lo_b, hi_b = ops.bounds(np.repeat(np.arange(n_st)[:, None], uc.size, axis=1), uc)
        bounds_sw = np.stack([lo_b, hi_b], axis=-1) / sysm.sigma_ref
        X0 = np.stack([X0s[r][c] for c, r in zip(ci_run, rr_run, strict=True)])
        names = [f"cell {c} ({runs[r]} run)" for c, r in zip(ci_run, rr_run, strict=True)]
        loc = _SwitchLocator(stage_propagator, Msw, 2 * beam.n_dof, sysm.i_sigma, h)
        nsw = _rerun_switching(
            Ypad, (ci_run, rr_run), sysm, loc, Phi_sw, bounds_sw, run_cell, names, X0,
            stage_mat[ci_run, rr_run], h, ns + 1, max_switches, route,
        )  # fmt: skip
        np.add.at(n_sw, ci_run, nsw)
    if not np.isfinite(Y).all():
        raise RouteError(
            f"{route} route: non-finite signal (DQM N = {dqm_points}); "
            "the case is outside what this route can represent"
        )
    return pack_signals(drive, Y, runs, n_sw, route)


def pack_signals(drive: Drive, Y: FloatArray, runs: list[str], n_sw, route: str) -> Signals:
    """:class:`Signals` from sampled outputs ``Y`` (n_cells, 2, runs, n_samples + 1)."""
    nc, ns = Y.shape[0], drive.n_samples
    zero = np.zeros((nc, ns))
    get = {r: Y[:, :, i] for i, r in enumerate(runs)}
    dyn = get.get("dyn")
    qs = get.get("qs")
    return Signals(
        t_s=drive.t_s,
        u_dynamic_m=dyn[:, 0, :ns] if dyn is not None else zero,
        u_quasistatic_m=qs[:, 0, :ns] if qs is not None else zero,
        force_dynamic_N=dyn[:, 1, :ns] if dyn is not None else zero,
        force_quasistatic_N=qs[:, 1, :ns] if qs is not None else zero,
        final_force_quasistatic_N=qs[:, 1, ns] if qs is not None else np.zeros(nc),
        final_force_dynamic_N=dyn[:, 1, ns] if dyn is not None else np.zeros(nc),
        n_switches=np.asarray(n_sw, dtype=np.int64),
        route=route,
    )


def _switching_propagators(
    sysm: StateSpace,
    ops: StageOperators,
    cells: NDArray,
    batch: dict[int, tuple[NDArray, FloatArray]],
    one_sample: Callable[[FloatArray, float], FloatArray],
    h: float,
) -> FloatArray:
    """One-sample propagators (n_stages, len(cells), d, d) of the switching cells' stages:
    from the batch where computed (the stages cells start in), the others that the cells
    can reach (finite critical stress) in one batched call per stage; NaN where
    unreachable (never used: the stage's bounds are infinite)."""
    n_st, d = sysm.M.shape[0], sysm.M.shape[-1]
    Phi = np.full((n_st, cells.size, d, d), np.nan)
    reach = {
        STAGE_1: np.ones(cells.size, dtype=bool),
        STAGE_2_COMPRESSION: np.isfinite(ops.critical_stress_Pa[cells]),
        STAGE_2_TENSION: np.isfinite(ops.tensile_critical_stress_Pa[cells]),
    }
    for s in range(n_st):
        need = reach.get(s, np.ones(cells.size, dtype=bool)).copy()
        if s in batch:
            have_cells, phis = batch[s]
            pos = np.minimum(np.searchsorted(have_cells, cells), have_cells.size - 1)
            have = have_cells[pos] == cells
            Phi[s, have] = phis[pos[have]]
            need &= ~have
        if need.any():
            Phi[s, need] = one_sample(sysm.M[s, cells[need]], h)
    return Phi
