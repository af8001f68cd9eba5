"""Dynamic force-clamp solvers: reference, exact LTI and steady state (MODEL.md §5).

The cantilever (Eq. 13) is discretised by DQM (Eqs. 19–22, see
:mod:`brushmap.forward.cantilever`) and coupled at the tip to the cell law
(Eq. 7) as one extra state per cell (tip-condition Decision, MODEL.md §4):

    m ẅᵢ + γẇᵢ + (EI/l⁴)(K wᵢ + g₀ w₀) − (g_P/l) Sσ = 0,
    (p₁ + q₁bS/L) σ̇ = −(1 + q₀bS/L) σ + q₀(z − a·wᵢ − c w₀)/L − q₀ε_s
                       + q₁(ż − a·ẇᵢ − c ẇ₀)/L,

with w_tip = a·wᵢ + c w₀ + bSσ, w₀ = A sin ωt (dithering, Eq. 14),
z = z₀ + vt (pulling piezo), L = l_b + l_v. Between stage switches this is a
linear time-invariant system driven by a sine and a ramp.

Routes
------
reference
    Radau IIA (implicit, A- and L-stable, order 5; ``scipy.integrate.solve_ivp``)
    with controllable tolerance and terminal events at each stage switch — the
    paper's route (DQM in space, an implicit integrator in time). Loops over cells.
exact
    The forcing generators (A sin, A cos, z, v, 1) are appended to the state, so
    the whole system is ẋ = Mx and one step is x ← e^{Mh}x, exact at the sample
    times. Vectorised over cells: the samples are evaluated as C Φⁱ (Φᵐ)ʲ x₀
    in blocks of m ≈ √n samples (batched matrix products instead of n
    sequential steps). Cells whose stress reaches the critical stress are
    re-run by stepping, with each switch located by bracketed Newton on
    σ(τ) = e_σᵀ e^{Mτ} x to machine precision.
steady
    The harmonic tip response is bilinear in the tip impedance
    Z(ω) = S E*(iω)/L: w_tip = H_A A/(1 + H_P Z), with the beam coefficients
    H_A(ω), H_P(ω) computed once per cantilever and frequency from the same DQM
    system. Features only, no time series (see :mod:`brushmap.forward.features`).

Two routes agree where their domains overlap; the tests check each pair.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
import scipy.linalg
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from ..scene import Cantilever
from .cantilever import BeamProperties, StableBeam, beam_properties, dqm_beam_stable
from .cell import CellParams, StageOperators

FloatArray = NDArray[np.float64]

__all__ = [
    "SOLVER_CALLS",
    "Drive",
    "RouteError",
    "Signals",
    "beam_coefficients",
    "exact_lti",
    "fixed_steps_per_sample",
    "radau_increment",
    "reference",
    "reference_steps_estimate",
    "steady_state",
]

#: Count of solver invocations by route (used to test that a run computes only what it needs).
SOLVER_CALLS: Counter[str] = Counter()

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
class _System:
    M: FloatArray  # (2, n_cells, d, d) scaled, per stage
    scale: FloatArray  # (d,)
    out: FloatArray  # (2, d): rows for u and force (scaled state → SI)
    i_sigma: int
    sigma_c: FloatArray  # (n_cells,) scaled critical stress
    jump_comp: FloatArray  # (2, n_cells): Δz per Δσ (SI), instantaneous law
    sigma_ref: float
    v0_per_A: FloatArray  # (d,) scaled initial state per unit dither amplitude


def _system(
    cell: CellParams, ops: StageOperators, bp: BeamProperties, beam: StableBeam, omega: float
) -> _System:
    """Scaled state matrix of both stages (relative beam coordinates, see :class:`StableBeam`).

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
    M = np.broadcast_to(base, (2, nc, d, d)).copy()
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
    return _System(Mx, scale, out, isg, ops.critical_stress_Pa / sig_ref, jump, sig_ref, v0)


def _initial_states(sysm: _System, drive: Drive, n_cells: int, dynamic: bool):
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
    J1, J2 = sysm.jump_comp
    s1 = z0 / J1
    sc = sysm.sigma_c * sysm.sigma_ref
    over = s1 > sc
    with np.errstate(invalid="ignore"):
        s = np.where(over, sc + (z0 - J1 * sc) / J2, s1)
    x[:, sysm.i_sigma] = s / sysm.sigma_ref
    return x, over.astype(np.int64)


def _expm(A: FloatArray) -> FloatArray:
    return scipy.linalg.expm(A)


# --------------------------------------------------------------------------- exact LTI
def _block_outputs(
    Phi: FloatArray, X0: FloatArray, out: FloatArray, n_out_times: int
) -> FloatArray:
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
class _ExpmPropagator:
    """Exact propagator x(t₀ + τ) = e^{Mτ} x(t₀) of one stage (exact-LTI route)."""

    def __init__(self, M: FloatArray):
        self.M = M

    def __call__(self, tau: float) -> FloatArray:
        return _expm(self.M * tau)


#: Radau IIA (3 stages, order 5): R(z) = P(z)/Q(z), the (2, 3) Padé approximant of eᶻ,
#: P = 1 + 2z/5 + z²/20, Q = 1 − 3z/5 + 3z²/20 − z³/60. The increment R − 1 = z·G(z),
#: G = (1 − z/10 + z²/60)/Q, is evaluated in partial fractions G = Σ bᵢ/(rᵢ − z) over the
#: roots rᵢ of Q (one real, one complex pair), as Radau codes factor their stage systems.
_RADAU_Q = np.poly1d([-1.0 / 60.0, 3.0 / 20.0, -3.0 / 5.0, 1.0])
_RADAU_ROOTS = np.roots(_RADAU_Q.coeffs)
_RADAU_RES = -np.poly1d([1.0 / 60.0, -0.1, 1.0])(_RADAU_ROOTS) / _RADAU_Q.deriv()(_RADAU_ROOTS)
_RADAU_C = int(np.argmax(np.abs(_RADAU_ROOTS.imag)))  # one root of the complex pair
_RADAU_R = int(np.argmin(np.abs(_RADAU_ROOTS.imag)))  # the real root


def radau_increment(Z: FloatArray) -> FloatArray:
    """E = R(Z) − I of one Radau IIA step for the linear system ẋ = Mx, Z = hM (batched).

    A Runge–Kutta method applied to a linear ODE is the matrix recursion
    x_{k+1} = R(hM) x_k with R its stability function. Keeping the increment
    E = Z·G(Z) instead of R preserves the relative precision of slow modes when
    hM is small (R = I + E with ‖E‖ ≪ 1).
    """
    d = Z.shape[-1]
    eye = np.eye(d)
    rc, bc = _RADAU_ROOTS[_RADAU_C], _RADAU_RES[_RADAU_C]
    rr, br = _RADAU_ROOTS[_RADAU_R].real, _RADAU_RES[_RADAU_R].real
    Gc = np.linalg.solve(rc * eye - Z.astype(complex), np.broadcast_to(eye, Z.shape))
    Gr = np.linalg.solve(rr * eye - Z, np.broadcast_to(eye, Z.shape))
    G = 2.0 * (bc * Gc).real + br * Gr
    return Z @ G


class _RadauPropagator:
    """Fixed-step Radau IIA propagator of one stage: R(hM)^q R(rM) for τ = qh + r.

    ``h`` is the step; ``E[i]`` holds R(hM)^{2^i} − I (by E ← 2E + E², exact
    doubling of the increment), so that any whole number of steps costs
    log₂ of it in matrix products and a partial last step lands on τ exactly
    (the event-located step of a fixed-step integrator).
    """

    def __init__(self, M: FloatArray, h: float, n_levels: int):
        self.M, self.h = M, h
        E = radau_increment(M * h)
        self.E = [E]
        for _ in range(n_levels):
            E = 2.0 * E + E @ E
            self.E.append(E)

    def power(self, q: int) -> FloatArray:
        d = self.M.shape[-1]
        out = np.eye(d)
        i = 0
        while q:
            if q & 1:
                out = out + self.E[i] @ out
            q >>= 1
            i += 1
        return out

    def __call__(self, tau: float) -> FloatArray:
        q = int(math.floor(tau / self.h * (1 + 1e-14)))
        r = tau - q * self.h
        P = self.power(q)
        if r > 1e-14 * self.h:
            P = P + radau_increment(self.M * r) @ P
        return P


def _locate(prop, M: FloatArray, x: FloatArray, i_sig: int, level: float, tau_hi: float) -> float:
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


def _step_with_switches(
    Ms: FloatArray,
    props: list,
    Phis: FloatArray,
    x0: FloatArray,
    stage0: int,
    sigma_c: float,
    i_sig: int,
    h: float,
    n_times: int,
    out: FloatArray,
    max_switches: int,
    route: str,
) -> tuple[FloatArray, int]:
    """Step one run through ``n_times`` samples, switching stage at σ = σ_c.

    ``Phis[s]`` is the one-sample propagator of stage s and ``props[s](τ)`` its
    propagator over τ ≤ h (exact or the fixed-step integrator's).
    """
    y = np.empty((2, n_times))
    x = x0.copy()
    st = stage0
    n_sw = 0
    for k in range(n_times):
        y[:, k] = out @ x
        if k == n_times - 1:
            break
        xn = Phis[st] @ x
        remaining = h
        sub = 0
        while (xn[i_sig] > sigma_c) != (st == 1):
            tau = _locate(props[st], Ms[st], x, i_sig, sigma_c, remaining)
            x = props[st](tau) @ x
            x[i_sig] = sigma_c
            st = 1 - st
            n_sw += 1
            remaining -= tau
            sub += 1
            if n_sw > max_switches or sub > 16:
                raise RouteError(
                    f"{route} route: more than {max_switches} stage switches (or chattering "
                    f"at t = {k * h:.6g} s); the brush law sits on its critical stress"
                )
            xn = props[st](remaining) @ x if remaining > 0 else x.copy()
        x = xn
    return y, n_sw


def _lti_solve(
    cell: CellParams,
    cantilever: Cantilever,
    drive: Drive,
    *,
    dqm_points: int,
    dynamic: bool,
    quasistatic: bool,
    max_switches: int,
    route: str,
    steps_per_sample: int | None = None,
) -> Signals:
    """Sampled solution of the piecewise-LTI system with a one-sample propagator.

    ``steps_per_sample = None`` uses the matrix exponential (exact LTI);
    an integer m = 2ᵏ uses m fixed Radau IIA steps per sample.
    """
    bp = beam_properties(cantilever)
    beam = dqm_beam_stable(dqm_points)
    ops = cell.stage_operators()
    sysm = _system(cell, ops, bp, beam, drive.omega)
    nc = cell.n_cells
    h = 1.0 / drive.sample_rate_Hz
    ns = drive.n_samples
    runs = [r for r, on in (("dyn", dynamic), ("qs", quasistatic)) if on]
    X0s, stages = [], []
    for r in runs:
        x0, st = _initial_states(sysm, drive, nc, r == "dyn")
        X0s.append(x0)
        stages.append(st)
    stage_mat = np.stack(stages, axis=1)  # (nc, r)
    if steps_per_sample is None:
        Phi = _expm(sysm.M * h)  # (2, nc, d, d)
    else:
        levels = int(round(math.log2(steps_per_sample)))
        E = radau_increment(sysm.M * (h / steps_per_sample))
        for _ in range(levels):
            E = 2.0 * E + E @ E
        Phi = np.eye(E.shape[-1]) + E
    Y = np.empty((nc, 2, len(runs), ns + 1))
    # group cells by initial stage (usually all in stage 1); runs share Φ within a group
    for s in (0, 1):
        for rr in range(len(runs)):
            sel = stage_mat[:, rr] == s
            if not sel.any():
                continue
            X0 = X0s[rr][sel][:, :, None]
            Y[sel, :, rr : rr + 1] = _block_outputs(Phi[s, sel], X0, sysm.out, ns + 1)
    # cells whose stress reaches the other stage: re-run by stepping with located switches
    n_sw = np.zeros(nc, dtype=np.int64)
    sc = sysm.sigma_c * sysm.sigma_ref
    Fc = sc * bp.contact_area_m2
    F = Y[:, 1]
    with np.errstate(invalid="ignore"):
        crosses = np.where(
            stage_mat[:, :, None] == 0, F > Fc[:, None, None], F < Fc[:, None, None]
        ).any(axis=2)
    for ci, rr in zip(*np.nonzero(crosses), strict=True):
        Ms = sysm.M[:, ci]
        if steps_per_sample is None:
            props = [_ExpmPropagator(Ms[s]) for s in (0, 1)]
        else:
            props = [_RadauPropagator(Ms[s], h / steps_per_sample, levels) for s in (0, 1)]
        y, k = _step_with_switches(
            Ms,
            props,
            Phi[:, ci],
            X0s[rr][ci],
            int(stage_mat[ci, rr]),
            float(sysm.sigma_c[ci]),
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
    return _pack(drive, Y, runs, n_sw, route)


def exact_lti(
    cell: CellParams,
    cantilever: Cantilever,
    drive: Drive,
    *,
    dqm_points: int = 9,
    dynamic: bool = True,
    quasistatic: bool = True,
    max_switches: int = 1_000_000,
) -> Signals:
    """Exact-LTI route: DQM + matrix exponential with forcing generators (MODEL.md §5.2).

    Parameters
    ----------
    cell
        Cells to simulate (vectorised).
    cantilever, drive
        Instrument and one protocol run.
    dqm_points
        N of Eq. 21.
    dynamic, quasistatic
        Which of the two runs to compute (the other's arrays are NaN-free zeros).
    max_switches
        Bound on the stage switches of one run (a :class:`RouteError` beyond it).

    Returns
    -------
    Signals
        Exact at the sample times (up to rounding); stage switches located to
        machine precision.
    """
    SOLVER_CALLS["exact"] += 1
    return _lti_solve(
        cell,
        cantilever,
        drive,
        dqm_points=dqm_points,
        dynamic=dynamic,
        quasistatic=quasistatic,
        max_switches=max_switches,
        route="exact",
    )


def _pack(drive: Drive, Y: FloatArray, runs: list[str], n_sw, route: str) -> Signals:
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


# --------------------------------------------------------------------------- reference
@lru_cache(maxsize=64)
def _beam_omega_max(cantilever: Cantilever, dqm_points: int) -> float:
    """Highest natural frequency ω_max [rad/s] of the condensed DQM beam (base fixed)."""
    bp = beam_properties(cantilever)
    beam = dqm_beam_stable(dqm_points)
    lam = np.abs(np.linalg.eigvals(beam.K)).max()
    return float(math.sqrt(lam * bp.EI_N_m2 / (bp.mass_per_length_kg_per_m * bp.length_m**4)))


#: Adaptive Radau steps per radian at rtol = 1 (steps/rad ≈ c · rtol^(−1/5)), calibrated
#: on the default cantilever (N = 9, 13; rtol 1e-4 … 1e-8): during the ring-down of the
#: fastest DQM mode (``_RING``) and afterwards, following the forcing (``_SLOW``).
REF_STEPS_PER_RAD_RING = 0.2
REF_STEPS_PER_RAD_SLOW = 1.3


def reference_steps_estimate(
    drive: Drive, cantilever: Cantilever, dqm_points: int, rtol: float, atol_m: float
) -> int:
    """Step count of the adaptive Radau route over one run of ``drive`` (within ≈ 2×).

    Two phases: the DQM beam modes all decay at the same rate γ/2m = ω₁/2Q, so
    after the start from rest (the base moves at Aω, the beam does not) the
    fastest mode ω_max rings until its amplitude a₀ ≈ Aω/ω₁ falls below
    ``atol_m``; the integrator resolves it for t_ring = τ ln(a₀/atol),
    τ = 2m/γ. After that it follows the forcing ω over the rest of the record.
    Steps per radian scale as rtol^(−1/5) (order 5).
    """
    bp = beam_properties(cantilever)
    w_max = _beam_omega_max(cantilever, dqm_points)
    a0 = drive.amplitude_m * drive.omega / bp.omega1_rad_per_s
    t_ring = bp.ringdown_s * math.log(max(a0 / atol_m, 1.0))
    t_ring = min(t_ring, drive.record_s)
    w_slow = max(drive.omega, 2 * math.pi / drive.record_s)
    ring = REF_STEPS_PER_RAD_RING * t_ring * w_max
    slow = REF_STEPS_PER_RAD_SLOW * (drive.record_s - t_ring) * w_slow
    return int(rtol ** (-0.2) * (ring + slow)) + 100


def fixed_steps_per_sample(
    drive: Drive, cantilever: Cantilever, rtol: float, max_levels: int = 30
) -> int:
    """Radau IIA steps per sample (a power of 2) for a relative error ≈ ``rtol``.

    Radau IIA's error constant is e^z − R(z) ≈ z⁶/7200; a mode ω followed over
    ωT radians drifts by ≈ (hω)⁵ ωT / 7200. Two modes matter: the first beam
    mode during its ring-down (ωT → 2Q) and the dithering (ωT → ωT_record).
    """
    bp = beam_properties(cantilever)
    w1, Q = bp.omega1_rad_per_s, min(bp.quality_factor, 1e6)
    hs = 1.0 / drive.sample_rate_Hz
    need = []
    for w, n_rad in ((w1, 2 * Q), (drive.omega, drive.omega * drive.record_s)):
        if w > 0 and n_rad > 0:
            hw = (7200.0 * rtol / n_rad) ** 0.2
            need.append(hs * w / hw)
    m = max([1.0, *need])
    return 1 << min(max_levels, math.ceil(math.log2(m)))


def reference(
    cell: CellParams,
    cantilever: Cantilever,
    drive: Drive,
    *,
    dqm_points: int = 9,
    rtol: float = 1e-8,
    atol_m: float = 1e-16,
    max_steps: int = 2_000_000,
    dynamic: bool = True,
    quasistatic: bool = True,
    max_switches: int = 100_000,
    method: str = "adaptive",
    steps_per_sample: int | None = None,
) -> Signals:
    """Reference route: DQM + an implicit, A-stable Radau IIA integrator (MODEL.md §5.1).

    Parameters
    ----------
    method
        ``"adaptive"`` (default): ``scipy.integrate.solve_ivp(method="Radau")``,
        order 5 with error control by ``rtol`` and ``atol_m`` (deflections;
        stress and velocity tolerances scale with the state scaling) and
        terminal events at each stage switch — the paper's route. Loops over
        cells. A record that would need more than ``max_steps`` steps (by
        :func:`reference_steps_estimate`) is refused with a :class:`RouteError`
        pointing to the exact route.

        ``"fixed"``: the same Radau IIA scheme with a fixed step h = 1/(m f_s),
        m = ``steps_per_sample`` (a power of 2; default from ``rtol`` by
        :func:`fixed_steps_per_sample`). On the linear system between stage
        switches the scheme is the matrix recursion x_{k+1} = R(hM)x_k, so m
        steps cost log₂ m matrix products and the cells are vectorised; a stage
        switch is located by shortening the step onto σ = σ_c. The step size is
        the resolution knob; beam modes with hω ≫ 1 are damped by L-stability
        instead of ringing down (the error that the knob controls).
    """
    if method == "fixed":
        SOLVER_CALLS["reference"] += 1
        m = steps_per_sample or fixed_steps_per_sample(drive, cantilever, rtol)
        if m < 1 or m & (m - 1):
            raise ValueError(f"steps_per_sample = {m}: must be a power of 2 (1, 2, 4, …)")
        return _lti_solve(
            cell,
            cantilever,
            drive,
            dqm_points=dqm_points,
            dynamic=dynamic,
            quasistatic=quasistatic,
            max_switches=max_switches,
            route="reference-fixed",
            steps_per_sample=m,
        )
    if method != "adaptive":
        raise ValueError(f"method = {method!r}; expected 'adaptive' or 'fixed'")
    return _reference_adaptive(
        cell,
        cantilever,
        drive,
        dqm_points=dqm_points,
        rtol=rtol,
        atol_m=atol_m,
        max_steps=max_steps,
        dynamic=dynamic,
        quasistatic=quasistatic,
        max_switches=max_switches,
    )


def _reference_adaptive(
    cell: CellParams,
    cantilever: Cantilever,
    drive: Drive,
    *,
    dqm_points: int,
    rtol: float,
    atol_m: float,
    max_steps: int,
    dynamic: bool,
    quasistatic: bool,
    max_switches: int,
) -> Signals:
    SOLVER_CALLS["reference"] += 1
    est = 0
    for r in (("dyn",) if dynamic else ()) + (("qs",) if quasistatic else ()):
        dr = drive if r == "dyn" else replace(drive, amplitude_m=0.0)
        est = max(est, reference_steps_estimate(dr, cantilever, dqm_points, rtol, atol_m))
    if est > max_steps:
        raise RouteError(
            f"reference route: this record needs about {est:,} implicit steps at rtol = {rtol:g} "
            f"(bound max_steps = {max_steps:,}); use --route exact, which is exact at the "
            f"samples for any record length, or raise solver.max_steps"
        )
    bp = beam_properties(cantilever)
    beam = dqm_beam_stable(dqm_points)
    ops = cell.stage_operators()
    sysm = _system(cell, ops, bp, beam, drive.omega)
    nc = cell.n_cells
    ns = drive.n_samples
    d = sysm.scale.size
    nx = d - N_GEN
    t_eval = np.arange(ns + 1) / drive.sample_rate_Hz
    T = t_eval[-1]
    runs = [r for r, on in (("dyn", dynamic), ("qs", quasistatic)) if on]
    Y = np.empty((nc, 2, len(runs), ns + 1))
    n_sw = np.zeros(nc, dtype=np.int64)
    gscale = sysm.scale[nx:]
    om = drive.omega
    atol = atol_m / 1e-9  # scaled units of deflection are 1 nm
    # start on the scale of the fastest beam mode: scipy's initial-step guess from ‖f‖
    # can land far beyond it, where the Newton iteration of the stage system diverges
    first_step = min(0.1 / _beam_omega_max(cantilever, dqm_points), 0.5 / drive.sample_rate_Hz)
    for rr, r in enumerate(runs):
        X0, st0 = _initial_states(sysm, drive, nc, r == "dyn")
        amp = drive.amplitude_m if r == "dyn" else 0.0
        g_amp = np.array([amp, amp, 1.0, 1.0, 1.0]) / gscale
        g_off = np.array([0.0, 0.0, drive.step_m, drive.velocity_m_per_s, 1.0]) / gscale
        g_lin = np.array([0.0, 0.0, drive.velocity_m_per_s, 0.0, 0.0]) / gscale
        g_on = np.array([1.0, 1.0, 0.0, 0.0, 0.0])

        def gen(t: float, g_amp=g_amp, g_off=g_off, g_lin=g_lin, g_on=g_on) -> FloatArray:
            trig = np.array([math.sin(om * t), math.cos(om * t), 0.0, 0.0, 0.0])
            return g_amp * trig * g_on + g_off + g_lin * t

        for ci in range(nc):
            Ms = sysm.M[:, ci]
            st = int(st0[ci])
            x = X0[ci, :nx].copy()
            t0 = 0.0
            sc = float(sysm.sigma_c[ci])
            ys: list[FloatArray] = []
            ts: list[FloatArray] = []
            while True:
                A = np.ascontiguousarray(Ms[st][:nx, :nx])
                G = np.ascontiguousarray(Ms[st][:nx, nx:])

                def rhs(t, y, A=A, G=G):
                    return A @ y + G @ gen(t)

                def event(t, y, sc=sc):
                    return y[sysm.i_sigma] - sc

                event.terminal = True
                event.direction = 1 if st == 0 else -1
                te = t_eval[t_eval >= t0]
                sol = solve_ivp(
                    rhs,
                    (t0, T),
                    x,
                    method="Radau",
                    t_eval=te,
                    rtol=rtol,
                    atol=atol,
                    jac=A,
                    first_step=first_step,
                    events=event if np.isfinite(sc) else None,
                )
                if sol.status == -1:
                    raise RouteError(f"reference route failed for cell {ci}: {sol.message}")
                if sol.t.size:
                    ts.append(sol.t)
                    ys.append(sol.y)
                if sol.status == 1 and sol.t_events[0].size:
                    t0 = float(sol.t_events[0][0])
                    x = sol.y_events[0][0].copy()
                    x[sysm.i_sigma] = sc
                    st = 1 - st
                    n_sw[ci] += 1
                    if n_sw[ci] > max_switches:
                        raise RouteError(
                            f"reference route: more than {max_switches} stage switches; "
                            "use --route exact (switches located by Newton on e^{Mτ}x)"
                        )
                    continue
                break
            tt = np.concatenate(ts)
            yy = np.concatenate(ys, axis=1)
            _, keep = np.unique(tt, return_index=True)
            yy = yy[:, keep]
            full = np.vstack([yy, np.stack([gen(t) for t in t_eval], axis=1)])
            Y[ci, :, rr] = sysm.out @ full
    if not np.isfinite(Y).all():
        raise RouteError("reference route: non-finite signal; use --route exact")
    return _pack(drive, Y, runs, n_sw, "reference")


# --------------------------------------------------------------------------- steady state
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


def steady_state(
    ops: StageOperators,
    stage: NDArray,
    coeffs: BeamCoefficients,
    j: int,
    contact_area_m2: float,
    amplitude_m: float,
) -> dict[str, NDArray]:
    """Steady harmonic response and slow transient of the dithering, per cell.

    The bending deflection relative to the base is Δu = Im(U e^{iωt}) with
    U = A (H_A/(1 + H_P Z) − 1), Z = S E*(iω)/L (Eq. 12). Starting the
    dithering from rest also excites the cell's slow mode: with the beam
    quasi-static at that rate (H_P(s) = H_P(0), error O(s²/ω₁²)), the pole
    s_p = −(L + H_P S q₀)/(L p₁ + H_P S q₁) carries the transient c e^{s_p t},
    c = Res[1/(1 + H_P Z)]·Aω/(s_p² + ω²).

    Returns ``U`` (complex amplitude, m), ``pole_per_s`` and ``transient_m``.
    """
    SOLVER_CALLS["steady"] += 1
    idx = np.arange(stage.shape[0])
    p1, q0, q1 = ops.p1_s[stage, idx], ops.q0_Pa[stage, idx], ops.q1_Pa_s[stage, idx]
    L = ops.total_length_m
    w = coeffs.omega[j]
    Z = contact_area_m2 * (q0 + 1j * w * q1) / ((1 + 1j * w * p1) * L)
    U = amplitude_m * (coeffs.H_A[j] / (1 + coeffs.H_P_m_per_N[j] * Z) - 1.0)
    Hs = coeffs.static_compliance_m_per_N
    S = contact_area_m2
    den = L * p1 + Hs * S * q1
    sp = -(L + Hs * S * q0) / den
    res = L * (1 + p1 * sp) / den
    c = res * amplitude_m * w / (sp**2 + w**2)
    return {"U": U, "pole_per_s": sp, "transient_m": c}
