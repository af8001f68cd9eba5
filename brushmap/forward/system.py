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
(batched matrix products instead of n sequential steps), and cells whose stress
reaches the critical stress re-run by stepping, each switch located by
bracketed Newton on σ(τ) = e_σᵀ P(τ) x with the route's stage propagator P.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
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

__all__ = [
    "N_GEN",
    "Drive",
    "RouteError",
    "Signals",
    "StateSpace",
    "block_outputs",
    "initial_states",
    "locate_switch",
    "pack_signals",
    "solve_piecewise",
    "state_space",
    "step_with_switches",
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
def locate_switch(
    prop, M: FloatArray, x: FloatArray, i_sig: int, level: float, tau_hi: float
) -> float:
    """First τ in (0, tau_hi] with σ(τ) = level, σ(τ) = [prop(τ) x]_σ (bracketed Newton).

    ``prop(τ)`` is the stage propagator (exact or the integrator's), M the stage
    matrix (σ̇ = [M x]_σ gives the Newton slope).
    """
    lo, hi = 0.0, tau_hi
    flo = x[i_sig] - level
    tau = 0.5 * hi
    for _ in range(200):
        xt = prop(tau) @ x
        ft, dft = xt[i_sig] - level, M[i_sig] @ xt
        if (ft > 0) == (flo > 0):
            lo, flo = tau, ft
        else:
            hi = tau
        tn = tau - ft / dft if dft != 0 else 0.5 * (lo + hi)
        if not (lo < tn < hi):
            tn = 0.5 * (lo + hi)
        if abs(tn - tau) <= 4 * np.finfo(float).eps * tau_hi or hi - lo <= 4e-16 * tau_hi:
            return tn
        tau = tn
    return tau


def step_with_switches(
    Ms: FloatArray,
    props: Callable[[int], Callable[[float], FloatArray]],
    Phis: Callable[[int], FloatArray],
    x0: FloatArray,
    stage0: int,
    bounds: FloatArray,
    i_sig: int,
    h: float,
    n_times: int,
    out: FloatArray,
    max_switches: int,
    route: str,
) -> tuple[FloatArray, int]:
    """Step one run through ``n_times`` samples, switching stage where σ leaves its stage.

    ``Phis(s)`` is the one-sample propagator of stage s and ``props(s)(τ)`` its
    propagator over τ ≤ h (exact or the fixed-step integrator's); ``bounds[s]``
    the scaled stress interval (lower, upper) of stage s. From stage 1 the
    upper bound leads to stage 2 in compression and the lower one to stage 2 in
    tension; from either stage 2 back to stage 1.
    """
    y = np.empty((2, n_times))
    x = x0.copy()
    st = stage0
    n_sw = 0
    for k in range(n_times):
        y[:, k] = out @ x
        if k == n_times - 1:
            break
        xn = Phis(st) @ x
        remaining = h
        sub = 0
        while not (bounds[st, 0] <= xn[i_sig] <= bounds[st, 1]):
            upward = bool(xn[i_sig] > bounds[st, 1])
            level = float(bounds[st, 1] if upward else bounds[st, 0])
            tau = locate_switch(props(st), Ms[st], x, i_sig, level, remaining)
            x = props(st)(tau) @ x
            x[i_sig] = level
            st = int(StageOperators.next_stage(np.array(st), np.array(upward)))
            n_sw += 1
            remaining -= tau
            sub += 1
            if n_sw > max_switches or sub > 16:
                raise RouteError(
                    f"{route} route: more than {max_switches} stage switches (or chattering "
                    f"at t = {k * h:.6g} s); the brush law sits on its critical stress"
                )
            xn = props(st)(remaining) @ x if remaining > 0 else x.copy()
        x = xn
    return y, n_sw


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
    stage_propagator: Callable[[FloatArray], Callable[[float], FloatArray]],
    law: CellLaw | None = None,
) -> Signals:
    """Sampled solution of the piecewise-LTI system with a route's propagators.

    Parameters
    ----------
    one_sample
        ``one_sample(M, h)`` → the one-sample propagator Φ of every matrix in the
        batch ``M`` (…, d, d), e.g. e^{Mh} (exact LTI) or R(hM/m)ᵐ (Radau IIA).
    stage_propagator
        ``stage_propagator(M_s)`` → P with ``P(τ)`` the propagator of one stage
        over 0 < τ ≤ h (to locate a stage switch inside a sample).
    law
        The scene's :class:`~brushmap.forward.cell.CellLaw` (default: printed).
    """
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
    n_st = sysm.M.shape[0]
    Y = np.empty((nc, 2, len(runs), ns + 1))
    # one-sample propagators only of the stages that cells start in (usually all in
    # stage 1); the runs share Φ within a group
    Phi: dict[int, tuple[NDArray, FloatArray]] = {}
    for s in range(n_st):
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
    n_sw = np.zeros(nc, dtype=np.int64)
    S = bp.contact_area_m2
    F = Y[:, 1]
    crosses = np.zeros((nc, len(runs)), dtype=bool)
    for rr in range(len(runs)):
        lo, hi = ops.bounds(stage_mat[:, rr])
        with np.errstate(invalid="ignore"):
            out_of_stage = (F[:, rr] > (hi * S)[:, None]) | (F[:, rr] < (lo * S)[:, None])
        crosses[:, rr] = out_of_stage.any(axis=1)
    for ci, rr in zip(*np.nonzero(crosses), strict=True):
        Ms = sysm.M[:, ci]
        phis = _StagePropagators(ci, Ms, Phi, one_sample, h)
        cache_prop: dict[int, Callable[[float], FloatArray]] = {}

        def props(s: int, Ms=Ms, cache_prop=cache_prop) -> Callable[[float], FloatArray]:
            if s not in cache_prop:
                cache_prop[s] = stage_propagator(Ms[s])
            return cache_prop[s]

        y, k = step_with_switches(
            Ms,
            props,
            phis,
            X0s[rr][ci],
            int(stage_mat[ci, rr]),
            sysm.bounds(ci),
            sysm.i_sigma,
            h,
            ns + 1,
            sysm.out,
            max_switches,
            route,
        )
        Y[ci, :, rr] = y
        n_sw[ci] += k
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


class _StagePropagators:
    """One-sample propagators of one cell's stages: from the batch where computed, else on
    first use (a cell that switches needs the stages it visits only)."""

    def __init__(self, ci: int, Ms: FloatArray, batch: dict, one_sample: Callable, h: float):
        self.ci, self.Ms, self.batch, self.one_sample, self.h = ci, Ms, batch, one_sample, h
        self.cache: dict[int, FloatArray] = {}

    def __call__(self, s: int) -> FloatArray:
        if s not in self.cache:
            cells, phi = self.batch.get(s, (np.empty(0, dtype=np.int64), None))
            j = int(np.searchsorted(cells, self.ci))
            if j < cells.size and cells[j] == self.ci:
                self.cache[s] = phi[j]
            else:
                self.cache[s] = self.one_sample(self.Ms[s][None], self.h)[0]
        return self.cache[s]
