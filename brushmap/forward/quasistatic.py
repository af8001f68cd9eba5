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
from .cell import CellParams, StageOperators

FloatArray = NDArray[np.float64]

__all__ = [
    "QuasiStatic",
    "quasistatic_response",
    "ramp_force_N",
    "relaxation_closed_form",
    "stage_coefficients",
    "stage_stress",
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
    end time; ``tip_deflection_m = force_N / k_c``; ``stage`` the stage (1, 2)
    at the end time; ``n_switches`` the number of stage switches.
    """

    t_s: FloatArray
    force_N: FloatArray
    final_force_N: FloatArray
    spring_constant_N_per_m: float
    stage: NDArray[np.int8]
    n_switches: NDArray[np.int64]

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
    """Per-cell rate β and forcing c₀ + c₁t of stage ``s`` (0 or 1)."""
    idx = np.arange(s.shape[0])
    p1, q0, q1 = ops.p1_s[s, idx], ops.q0_Pa[s, idx], ops.q1_Pa_s[s, idx]
    L, es = ops.total_length_m, ops.strain_shift[s, idx]
    return stage_coefficients(p1, q0, q1, es, L, h, z0, v)


def _sigma(t, ta, sa, beta, c0, c1):
    """σ(t) in one stage, σ(tₐ) = sₐ (broadcasts over a trailing time axis)."""
    return stage_stress(t, ta, sa, beta, c0, c1)


def _jump(ops: StageOperators, h: FloatArray, z0: float) -> tuple[FloatArray, NDArray]:
    """σ just after a step z₀ at t = 0 from rest, split at σ_c between the stages."""
    L = ops.total_length_m
    # instantaneous law: (p1 + q1 h) dσ = q1 dz / L
    J1 = (ops.p1_s[0] + ops.q1_Pa_s[0] * h) * L / ops.q1_Pa_s[0]
    J2 = (ops.p1_s[1] + ops.q1_Pa_s[1] * h) * L / ops.q1_Pa_s[1]
    s1 = z0 / J1
    sc = ops.critical_stress_Pa
    over = s1 > sc
    with np.errstate(invalid="ignore"):
        s2 = sc + (z0 - J1 * sc) / J2
    sigma = np.where(over, s2, s1)
    return sigma, over.astype(np.int64)


def quasistatic_response(
    cell: CellParams,
    beam: BeamProperties,
    t_s: ArrayLike,
    *,
    step_m: float = 0.0,
    velocity_m_per_s: float = 0.0,
    end_s: float | None = None,
    ops: StageOperators | None = None,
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

    Notes
    -----
    Exact (closed form per stage); stage switches are found on the output grid
    refined with 64 extra points per record and located by bracketed Newton.
    Within one stage σ(t) is a line plus one exponential, so it crosses σ_c at
    most twice; two crossings inside one grid interval are not resolved.
    """
    t = np.asarray(t_s, dtype=np.float64)
    T = float(t[-1] if end_s is None else end_s)
    ops = cell.stage_operators() if ops is None else ops
    n = cell.n_cells
    h = beam.contact_area_m2 / (beam.spring_constant_N_per_m * ops.total_length_m)
    sa, stage = _jump(ops, h, step_m)
    ta = np.zeros(n)
    switches = np.zeros(n, dtype=np.int64) + stage
    sc = ops.critical_stress_Pa
    grid = np.union1d(t, np.linspace(0.0, T, 65))
    grid = grid[grid <= T]
    # segment list per cell: (ta, sa, stage) pieces; at most a few switches
    seg_t: list[FloatArray] = [ta.copy()]
    seg_s: list[FloatArray] = [sa.copy()]
    seg_st: list[NDArray] = [stage.copy()]
    active = np.isfinite(sc)
    for _ in range(8):
        if not active.any():
            break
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
        # sign of the stage condition: stage 2 (index 1) while σ > σ_c
        want_up = stage[act] == 0
        sca = sc[act, None]
        crossed = np.where(want_up[:, None], sig > sca, sig < sca)
        crossed &= grid[None, :] > ta[act, None]
        has = crossed.any(axis=1)
        active[act[~has]] = False
        if not has.any():
            break
        k = np.argmax(crossed, axis=1)[has]
        rows = act[has]
        hi = grid[k]
        lo = np.maximum(grid[np.maximum(k - 1, 0)], ta[rows])
        b_, c0_, c1_ = beta[rows], c0[rows], c1[rows]
        ta_r, sa_r, sc_r = ta[rows], sa[rows], sc[rows]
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
        stage[rows] = 1 - stage[rows]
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
    force = S * evaluate(t)
    final = S * evaluate(np.array([T]))[:, 0]
    return QuasiStatic(
        t, force, final, beam.spring_constant_N_per_m, (stage + 1).astype(np.int8), switches
    )


def relaxation_closed_form(
    cell: CellParams, beam: BeamProperties, step_m: float, *, ops: StageOperators | None = None
) -> dict[str, FloatArray]:
    """Relaxation features of a single-stage step response (Eqs. 17–18).

    Returns ``relax_force_initial_N`` (F(0⁺)), ``relax_force_final_N`` (F(∞)) and
    ``relax_rate_per_s`` (β of Eq. 18), evaluated for the stage the cell is in
    just after the step (for a two-stage cell whose step ends in stage 2 the
    rate and F(∞) are those of stage 2, i.e. of the first relaxation segment).
    """
    ops = cell.stage_operators() if ops is None else ops
    h = beam.contact_area_m2 / (beam.spring_constant_N_per_m * ops.total_length_m)
    s0, stage = _jump(ops, h, step_m)
    beta, c0, _ = _coeffs(ops, stage, h, step_m, 0.0)
    final = c0 / beta
    # a cell that starts in stage 2 and relaxes below σ_c ends in stage 1
    b1, c01, _ = _coeffs(ops, np.zeros_like(stage), h, step_m, 0.0)
    back = (stage == 1) & (final <= ops.critical_stress_Pa)
    final = np.where(back, c01 / b1, final)
    S = beam.contact_area_m2
    return {
        "relax_force_initial_N": S * s0,
        "relax_force_final_N": S * final,
        "relax_rate_per_s": beta,
    }
