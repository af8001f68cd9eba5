"""Quasi-static response in closed form: relaxation (Eqs. 15–18) and ramp.

In quasi-static mode the beam is massless (Eq. 15a): the tip deflects as
w(l) = F/k_c with k_c = 3EI/l³ and the shape is w_s(x) ∝ 3lx² − x³ (Eq. 17).
The cell obeys σ + p₁σ̇ = q₀(ε − ε_s) + q₁ε̇ (Eq. 7, stage shift ε_s from
the two-stage Decision) with ε = (z(t) − w(l))/(l_b + l_v) and F = Sσ (Eq. 14).
Eliminating w(l) = Sσ/k_c gives, with h = S/(k_c (l_b + l_v)),

    (p₁ + q₁h) σ̇ + (1 + q₀h) σ = q₀ (z/L − ε_s) + q₁ ż/L,

a first-order law with rate β = (1 + q₀h)/(p₁ + q₁h). For a step z₀ this is
exactly Eqs. 17–18 (with the cell's e₀ᵢ, e₁ᵢ, αᵢ of Eq. 10 in place of the
printed e₁): F(0⁺) = S E₀ z₀/(L + S E₀/k_c) with E₀ = e₀ᵢ + e₁ᵢ,
F(∞) = S e₀ᵢ z₀/(L + S e₀ᵢ/k_c), β as in Eq. 18. For the ramp z = z₀ + vt the
same law has a linear particular solution.

Two-stage cells are solved piecewise: within a stage σ(t) = σ_p(t) +
(σ(tₐ) − σ_p(tₐ)) e^{−β(t−tₐ)}; the switch σ = σ_c is located by a bracketed
Newton iteration to machine precision, and the next stage starts from the
continuous σ. An instantaneous step in z is split between the stages at σ_c
using the instantaneous (glassy) law.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .cantilever import BeamProperties
from .cell import (
    STAGE_1,
    STAGE_2_COMPRESSION,
    STAGE_2_TENSION,
    STAGE_LABELS,
    CellLaw,
    CellParams,
    StageOperators,
)
from .system import RouteError

FloatArray = NDArray[np.float64]

__all__ = [
    "QuasiStatic",
    "quasistatic_response",
    "ramp_force_N",
    "relaxation_closed_form",
    "stage_coefficients",
    "stage_stress",
    "stationary_time",
    "step_stress",
    "tip_shape",
]


def tip_shape(x_m: ArrayLike, length_m: float) -> FloatArray:
    """Deflection shape of Eq. 17 normalised to 1 at the tip: (3lx² − x³)/(2l³)."""
    x = np.asarray(x_m, dtype=np.float64)
    return (3 * length_m * x**2 - x**3) / (2 * length_m**3)


@dataclass(frozen=True)
class QuasiStatic:
    """Quasi-static signals for a set of cells.

    ``force_N`` has shape ``(n_cells, n_times)``; ``final_force_N`` is F at the
    end time; ``tip_deflection_m = force_N / k_c``; ``stage`` the stage label
    (1, 2 in compression, −2 in tension) at the end time and ``stage_index``
    its index in :class:`~brushmap.forward.cell.StageOperators`;
    ``n_switches`` the number of stage switches (a step into stage 2 at t = 0
    counts as one). Over the record [0⁺, T]: ``initial_stage_index`` (just
    after t = 0), ``switch_time_s`` (the first switch at t > 0, NaN without
    one), and the exact range ``stress_min_Pa`` … ``stress_max_Pa`` of σ(t)
    (each segment's ends and its stationary point).
    """

    t_s: FloatArray
    force_N: FloatArray
    final_force_N: FloatArray
    spring_constant_N_per_m: float
    stage: NDArray[np.int8]
    n_switches: NDArray[np.int64]
    stage_index: NDArray[np.int64]
    initial_stage_index: NDArray[np.int64]
    switch_time_s: FloatArray
    stress_min_Pa: FloatArray
    stress_max_Pa: FloatArray

    @property
    def tip_deflection_m(self) -> FloatArray:
        return self.force_N / self.spring_constant_N_per_m


def stage_coefficients(p1, q0, q1, es, L, h, z0: float, v: float):
    """Rate β and forcing c₀ + c₁t of one stage: (p₁ + q₁h)σ̇ + (1 + q₀h)σ = q₀(z/L − ε_s) + q₁ż/L
    for z = z₀ + vt (any array namespace: plain arithmetic)."""
    D = p1 + q1 * h
    beta = (1 + q0 * h) / D
    c1 = q0 * v / (L * D)
    c0 = (q0 * (z0 / L - es) + q1 * v / L) / D
    return beta, c0, c1


def stage_stress(t, ta, sa, beta, c0, c1, xp=np):
    """σ(t) in one stage from σ(tₐ) = sₐ: a line plus one exponential (broadcasts)."""
    A1 = c1 / beta
    A0 = (c0 - A1) / beta
    dt = t - ta
    return A0 + A1 * t + (sa - A0 - A1 * ta) * xp.exp(-beta * dt)


def step_stress(p1, q1, L, h, z0: float):
    """σ(0⁺) of a step z₀ from rest in one stage (instantaneous law (p₁ + q₁h) dσ = q₁ dz/L)."""
    return z0 / ((p1 + q1 * h) * L / q1)


def ramp_force_N(p1, q0, q1, L, contact_area_m2, spring_constant_N_per_m, z0, v, T, xp=np):
    """F(T) = Sσ(T) of z = z₀ + vt from rest, one stage, no strain shift (Eqs. 15–18 + ramp).

    The closed form that :func:`quasistatic_response` evaluates per stage, for
    operators that stay in one stage (the inference model's stage 1); any
    array namespace ``xp``.
    """
    S = contact_area_m2
    h = S / (spring_constant_N_per_m * L)
    beta, c0, c1 = stage_coefficients(p1, q0, q1, 0.0, L, h, z0, v)
    s0 = step_stress(p1, q1, L, h, z0)
    return S * stage_stress(T, 0.0, s0, beta, c0, c1, xp)


def _coeffs(ops: StageOperators, s: NDArray, h: FloatArray, z0: float, v: float):
    """Per-cell rate β and forcing c₀ + c₁t of stage index ``s``."""
    p1, q0, q1, es = ops.select(s)
    return stage_coefficients(p1, q0, q1, es, ops.total_length_m, h, z0, v)


def _sigma(t, ta, sa, beta, c0, c1):
    """σ(t) in one stage, σ(tₐ) = sₐ (broadcasts over a trailing time axis)."""
    return stage_stress(t, ta, sa, beta, c0, c1)


def stationary_time(ta, sa, beta, c0, c1):
    """Time t* > tₐ where σ̇ = 0 in one stage (σ = A₀ + A₁t + C e^{−β(t−tₐ)}), or NaN."""
    A1 = c1 / beta
    A0 = (c0 - A1) / beta
    C = sa - A0 - A1 * ta
    with np.errstate(divide="ignore", invalid="ignore"):
        u = A1 / (beta * C)  # e^{−β(t*−tₐ)}
        ts = ta - np.log(u) / beta
    return np.where((u > 0) & (u < 1) & np.isfinite(ts), ts, np.nan)


def _jump(ops: StageOperators, h: FloatArray, z0: float) -> tuple[FloatArray, NDArray]:
    """σ just after a step z₀ at t = 0 from rest, split at the critical stress between
    the stages (compression: σ_c, tension: −σ_ct); returns (σ, stage index)."""
    L = ops.total_length_m
    # instantaneous law: (p1 + q1 h) dσ = q1 dz / L
    J1 = (ops.p1_s[0] + ops.q1_Pa_s[0] * h) * L / ops.q1_Pa_s[0]
    J2 = (ops.p1_s[1] + ops.q1_Pa_s[1] * h) * L / ops.q1_Pa_s[1]
    s1 = z0 / J1
    sc = ops.critical_stress_Pa
    st = -ops.tensile_critical_stress_Pa
    over = s1 > sc
    under = s1 < st
    with np.errstate(invalid="ignore"):
        s2 = sc + (z0 - J1 * sc) / J2
        s3 = st + (z0 - J1 * st) / J2
    sigma = np.where(over, s2, np.where(under, s3, s1))
    stage = np.where(over, STAGE_2_COMPRESSION, np.where(under, STAGE_2_TENSION, STAGE_1))
    return sigma, stage.astype(np.int64)


#: Bound on the stage switches of the closed form within one record (a ramp or a step
#: crosses a critical stress a few times at most; more is refused, never truncated).
MAX_CLOSED_FORM_SWITCHES = 64


def quasistatic_response(
    cell: CellParams,
    beam: BeamProperties,
    t_s: ArrayLike,
    *,
    step_m: float = 0.0,
    velocity_m_per_s: float = 0.0,
    end_s: float | None = None,
    ops: StageOperators | None = None,
    law: CellLaw | None = None,
) -> QuasiStatic:
    """Interaction force F(t) = Sσ(t) for z(t) = z₀ + vt applied from rest at t = 0.

    Parameters
    ----------
    cell, beam
        Cells (vectorised) and cantilever.
    t_s
        Output times (≥ 0, increasing). t = 0 gives F(0⁺) for a step.
    step_m, velocity_m_per_s
        z₀ (a step at t = 0) and v (the ramp; Eqs. 14–15 with A = 0).
    end_s
        Time of ``final_force_N`` (default: the last of ``t_s``).
    ops
        The cells' :class:`~brushmap.forward.cell.StageOperators` (default:
        ``cell.stage_operators(law)``).
    law
        The scene's :class:`~brushmap.forward.cell.CellLaw` (default: printed
        Eq. 6, symmetric two-stage law).

    Notes
    -----
    Exact (closed form per stage); stage switches are found on the output grid
    refined with 64 extra points per record, plus each segment's stationary
    point (within one stage σ(t) is a line plus one exponential, with at most
    one extremum, so a crossing and return inside one grid interval is caught
    there), and located by bracketed Newton. More than
    :data:`MAX_CLOSED_FORM_SWITCHES` switches raise a :class:`RouteError`.
    """
    t = np.asarray(t_s, dtype=np.float64)
    T = float(t[-1] if end_s is None else end_s)
    ops = cell.stage_operators(law) if ops is None else ops
    n = cell.n_cells
    h = beam.contact_area_m2 / (beam.spring_constant_N_per_m * ops.total_length_m)
    sa, stage = _jump(ops, h, step_m)
    initial = stage.copy()
    ta = np.zeros(n)
    switches = (stage != STAGE_1).astype(np.int64)
    first_switch = np.full(n, np.nan)
    grid = np.union1d(t, np.linspace(0.0, T, 65))
    grid = grid[grid <= T]
    # segment list per cell: (ta, sa, stage) pieces; at most a few switches
    seg_t: list[FloatArray] = [ta.copy()]
    seg_s: list[FloatArray] = [sa.copy()]
    seg_st: list[NDArray] = [stage.copy()]
    active = np.isfinite(ops.critical_stress_Pa) | np.isfinite(ops.tensile_critical_stress_Pa)
    for it in range(MAX_CLOSED_FORM_SWITCHES + 1):
        if not active.any():
            break
        if it == MAX_CLOSED_FORM_SWITCHES:
            i = int(np.argmax(active))
            raise RouteError(
                f"closed-form route: cell {i} switches stage more than "
                f"{MAX_CLOSED_FORM_SWITCHES} times in the quasi-static record; use route='exact'"
            )
        act = np.nonzero(active)[0]
        beta, c0, c1 = _coeffs(ops, stage, h, step_m, velocity_m_per_s)
        sig = _sigma(
            grid[None, :],
            ta[act, None],
            sa[act, None],
            beta[act, None],
            c0[act, None],
            c1[act, None],
        )
        lower, upper = ops.bounds(stage[act], act)
        crossed = (sig > upper[:, None]) | (sig < lower[:, None])
        crossed &= grid[None, :] > ta[act, None]
        has_grid = crossed.any(axis=1)
        k = np.argmax(crossed, axis=1)
        lo = np.maximum(grid[np.maximum(k - 1, 0)], ta[act])
        hi = grid[k]
        # the stationary point: a crossing and return between two grid points
        ts = stationary_time(ta[act], sa[act], beta[act], c0[act], c1[act])
        s_star = _sigma(ts, ta[act], sa[act], beta[act], c0[act], c1[act])
        star = np.isfinite(ts) & (ts <= T) & ((s_star > upper) | (s_star < lower))
        use_star = star & (~has_grid | (lo >= ts))
        if use_star.any():
            below = np.searchsorted(grid, ts[use_star], side="left") - 1
            lo[use_star] = np.maximum(grid[np.maximum(below, 0)], ta[act][use_star])
            hi[use_star] = ts[use_star]
        # a crossing back after the stationary point: σ leaves the level monotonically up
        # to t* and returns monotonically after it, so [t*, hi] brackets the one root
        back = has_grid & ~use_star & np.isfinite(ts) & (ts > lo) & (ts < hi)
        lo[back] = ts[back]
        has = has_grid | use_star
        active[act[~has]] = False
        if not has.any():
            break
        rows = act[has]
        lo, hi = lo[has], hi[has]
        s_hi = _sigma(hi, ta[rows], sa[rows], beta[rows], c0[rows], c1[rows])
        upward = s_hi > upper[has]
        level = np.where(upward, upper[has], lower[has])
        b_, c0_, c1_ = beta[rows], c0[rows], c1[rows]
        ta_r, sa_r, sc_r = ta[rows], sa[rows], level
        x = 0.5 * (lo + hi)

        def f(tt, ta_r=ta_r, sa_r=sa_r, b_=b_, c0_=c0_, c1_=c1_, sc_r=sc_r):
            return _sigma(tt, ta_r, sa_r, b_, c0_, c1_) - sc_r

        flo = f(lo)
        for _it in range(100):
            fx = f(x)
            A1 = c1_ / b_
            A0 = (c0_ - A1) / b_
            dfx = A1 - b_ * (sa_r - A0 - A1 * ta_r) * np.exp(-b_ * (x - ta_r))
            same = np.sign(fx) == np.sign(flo)
            lo = np.where(same, x, lo)
            flo = np.where(same, fx, flo)
            hi = np.where(same, hi, x)
            with np.errstate(divide="ignore", invalid="ignore"):
                xn = x - fx / dfx
            bad = ~np.isfinite(xn) | (xn <= lo) | (xn >= hi)
            xn = np.where(bad, 0.5 * (lo + hi), xn)
            if np.all(np.abs(xn - x) <= 4e-16 * np.maximum(np.abs(x), 1e-300)):
                x = xn
                break
            x = xn
        ta[rows] = x
        sa[rows] = sc_r
        stage[rows] = ops.next_stage(stage[rows], upward)
        first_switch[rows] = np.where(np.isnan(first_switch[rows]), x, first_switch[rows])
        switches[rows] += 1
        seg_t.append(ta.copy())
        seg_s.append(sa.copy())
        seg_st.append(stage.copy())

    # evaluate: for each output time the last segment starting at or before it
    def evaluate(tt: FloatArray) -> FloatArray:
        out = np.empty((n, tt.size))
        for j in range(len(seg_t)):
            st = seg_st[j]
            beta, c0, c1 = _coeffs(ops, st, h, step_m, velocity_m_per_s)
            val = _sigma(
                tt[None, :],
                seg_t[j][:, None],
                seg_s[j][:, None],
                beta[:, None],
                c0[:, None],
                c1[:, None],
            )
            use = tt[None, :] >= seg_t[j][:, None]
            if j == 0:
                out[:] = val
            else:
                changed = seg_t[j] != seg_t[j - 1]
                use &= changed[:, None]
                out = np.where(use, val, out)
        return out

    S = beam.contact_area_m2
    sig_t = evaluate(t)
    sig_T = sig_t[:, -1] if t.size and t[-1] == T else evaluate(np.array([T]))[:, 0]
    force = S * sig_t
    final = S * sig_T
    smin, smax = _stress_range(ops, h, step_m, velocity_m_per_s, seg_t, seg_s, seg_st, T, sig_T)
    return QuasiStatic(
        t,
        force,
        final,
        beam.spring_constant_N_per_m,
        STAGE_LABELS[stage],
        switches,
        stage,
        initial,
        first_switch,
        smin,
        smax,
    )


def _stress_range(ops, h, z0, v, seg_t, seg_s, seg_st, T, sig_T) -> tuple[FloatArray, FloatArray]:
    """Exact min and max of σ(t) over [0⁺, T] from the segments (ends and stationary points);
    ``sig_T`` is σ(T), the end of every cell's last segment."""
    n = seg_t[0].shape[0]
    smin = np.full(n, np.inf)
    smax = np.full(n, -np.inf)
    for j in range(len(seg_t)):
        if j > 0:
            live = seg_t[j] != seg_t[j - 1]
        else:
            live = np.ones(n, dtype=bool)
        # the segment ends at the next switch of this cell, or at T
        end = np.full(n, T)
        for k in range(j + 1, len(seg_t)):
            nxt = (seg_t[k] != seg_t[k - 1]) & (end == T)
            end = np.where(nxt & (seg_t[k] > seg_t[j]), seg_t[k], end)
        beta, c0, c1 = _coeffs(ops, seg_st[j], h, z0, v)
        ta, sa = seg_t[j], seg_s[j]
        ts = stationary_time(ta, sa, beta, c0, c1)
        ts = np.where(np.isfinite(ts) & (ts < end), ts, end)
        s_end = sig_T if len(seg_t) == 1 else _sigma(end, ta, sa, beta, c0, c1)
        vals = [sa, s_end, _sigma(ts, ta, sa, beta, c0, c1)]
        lo = np.minimum.reduce(vals)
        hi = np.maximum.reduce(vals)
        smin = np.where(live, np.minimum(smin, lo), smin)
        smax = np.where(live, np.maximum(smax, hi), smax)
    return smin, smax


def relaxation_closed_form(
    cell: CellParams,
    beam: BeamProperties,
    step_m: float,
    *,
    ops: StageOperators | None = None,
    law: CellLaw | None = None,
) -> dict[str, FloatArray]:
    """Relaxation features of a single-stage step response (Eqs. 17–18).

    Returns ``relax_force_initial_N`` (F(0⁺)), ``relax_force_final_N`` (F(∞)) and
    ``relax_rate_per_s`` (β of Eq. 18), evaluated for the stage the cell is in
    just after the step (for a two-stage cell whose step ends in stage 2 the
    rate and F(∞) are those of stage 2, i.e. of the first relaxation segment).
    """
    ops = cell.stage_operators(law) if ops is None else ops
    h = beam.contact_area_m2 / (beam.spring_constant_N_per_m * ops.total_length_m)
    s0, stage = _jump(ops, h, step_m)
    beta, c0, _ = _coeffs(ops, stage, h, step_m, 0.0)
    final = c0 / beta
    # a cell that starts in stage 2 and relaxes back across its critical stress ends in stage 1
    b1, c01, _ = _coeffs(ops, np.zeros_like(stage), h, step_m, 0.0)
    with np.errstate(invalid="ignore"):
        back = ((stage == STAGE_2_COMPRESSION) & (final <= ops.critical_stress_Pa)) | (
            (stage == STAGE_2_TENSION) & (final >= -ops.tensile_critical_stress_Pa)
        )
    final = np.where(back, c01 / b1, final)
    S = beam.contact_area_m2
    return {
        "relax_force_initial_N": S * s0,
        "relax_force_final_N": S * final,
        "relax_rate_per_s": beta,
    }
