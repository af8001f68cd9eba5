"""Reference route: DQM + an implicit, A-stable Radau IIA integrator (MODEL.md §5.1).

The paper's route: DQM in space (Eqs. 19–23) and an implicit time integrator
with a controllable step or tolerance; the system is stiff (beam modes at
kHz–MHz, cell relaxation at ~0.1 s⁻¹). Two methods:

adaptive
    ``scipy.integrate.solve_ivp(method="Radau")`` (order 5, error control,
    terminal events at each stage switch). Loops over cells.
fixed
    The same Radau IIA scheme with a fixed step, as the matrix recursion
    x_{k+1} = R(hM)x_k of a Runge–Kutta method on a linear system: vectorised
    over cells through the piecewise-LTI sampler of :mod:`brushmap.forward.system`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from ..scene import Cantilever
from .cantilever import beam_properties, dqm_beam_stable
from .cell import CellLaw, CellParams, StageOperators, tip_stage_operators
from .contact import ContactLaw, contact_area_m2
from .contact_steady import glassy_force_N
from .system import (
    N_GEN,
    Drive,
    RouteError,
    Signals,
    initial_states,
    pack_signals,
    solve_piecewise,
    state_space,
)

FloatArray = NDArray[np.float64]

__all__ = [
    "REF_STEPS_PER_RAD_RING",
    "REF_STEPS_PER_RAD_SLOW",
    "fixed_steps_per_sample",
    "radau_increment",
    "reference",
    "reference_steps_estimate",
]


#: Radau IIA (3 stages, order 5): R(z) = P(z)/Q(z), the (2, 3) Padé approximant of eᶻ,
#: P = 1 + 2z/5 + z²/20, Q = 1 − 3z/5 + 3z²/20 − z³/60. The increment R − 1 = z·G(z),
#: G = (1 − z/10 + z²/60)/Q, is evaluated in partial fractions G = Σ bᵢ/(rᵢ − z) over the
#: roots rᵢ of Q (one real, one complex pair), as Radau codes factor their stage systems.
_RADAU_Q = np.poly1d([-1.0 / 60.0, 3.0 / 20.0, -3.0 / 5.0, 1.0])
_RADAU_ROOTS = np.roots(_RADAU_Q.coeffs)
_RADAU_RES = -np.poly1d([1.0 / 60.0, -0.1, 1.0])(_RADAU_ROOTS) / _RADAU_Q.deriv()(_RADAU_ROOTS)
_RADAU_C = int(np.argmax(np.abs(_RADAU_ROOTS.imag)))  # one root of the complex pair
_RADAU_R = int(np.argmin(np.abs(_RADAU_ROOTS.imag)))  # the real root


def _stitched_output(ts, ys, gen, t_eval, sysm) -> np.ndarray:
    """The outputs at ``t_eval`` of a run integrated in pieces between stage switches:
    the pieces' states joined (a sample on a piece boundary kept once) with the drive's
    generalised coordinates ``gen(t)``, through the system's output matrix."""
    tt = np.concatenate(ts)
    yy = np.concatenate(ys, axis=1)
    _, keep = np.unique(tt, return_index=True)
    full = np.vstack([yy[:, keep], np.stack([gen(t) for t in t_eval], axis=1)])
    return sysm.out @ full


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


class _RadauBatch:
    """The fixed-step Radau IIA propagator R(hM)^q R(rM) (τ = qh + r) of every switching
    cell's stages, evaluated for many (stage, cell, τ) at once (a
    :class:`~brushmap.forward.system.BatchPropagator`; one matrix at a time:
    ``RadauPropagator`` in tests/oracles.py).

    The doubled increments R(hM)^{2^i} − I of a stage are computed on its first use,
    for all the cells that need them in one batched call.
    """

    semigroup = False  # R(aM)R(bM) ≠ R((a + b)M): every τ from the start of the step

    def __init__(self, M: FloatArray, h: float, n_levels: int):
        self.M, self.h, self.n_levels = M, h, n_levels
        n_st, nc, d, _ = M.shape
        self.E = np.empty((n_st, nc, n_levels + 1, d, d))
        self.have = np.zeros((n_st, nc), dtype=bool)
        self.eye = np.eye(d)

    def _levels(self, stage: NDArray, cell: NDArray) -> None:
        miss = ~self.have[stage, cell]
        if not miss.any():
            return
        s, c = np.unique(np.stack([stage[miss], cell[miss]]), axis=1)
        E = radau_increment(self.M[s, c] * self.h)
        self.E[s, c, 0] = E
        for i in range(self.n_levels):
            E = 2.0 * E + E @ E
            self.E[s, c, i + 1] = E
        self.have[s, c] = True

    def __call__(self, stage: NDArray, cell: NDArray, tau: FloatArray) -> FloatArray:
        self._levels(stage, cell)
        tau = np.asarray(tau, dtype=float)
        q = np.floor(tau / self.h * (1 + 1e-14)).astype(np.int64)
        r = tau - q * self.h
        P = np.broadcast_to(self.eye, (tau.size,) + self.eye.shape).copy()
        for i in range(self.n_levels + 1):
            sel = np.nonzero((q >> i) & 1)[0]
            if sel.size:
                P[sel] = P[sel] + self.E[stage[sel], cell[sel], i] @ P[sel]
        part = np.nonzero(r > 1e-14 * self.h)[0]
        if part.size:
            Z = self.M[stage[part], cell[part]] * r[part, None, None]
            P[part] = P[part] + radau_increment(Z) @ P[part]
        return P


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
    decades = math.log(max(a0 / atol_m, 1.0))
    # γ = 0: τ = ∞, the ring lasts the whole record (unless it starts below atol)
    t_ring = min(bp.ringdown_s * decades, drive.record_s) if decades > 0 else 0.0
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


def _fixed_step(drive: Drive, cantilever: Cantilever, rtol: float, steps_per_sample: int | None):
    """The fixed-step scheme's one-sample propagator R(hM/m)ᵐ, its step h/m and log₂ m."""
    m = steps_per_sample or fixed_steps_per_sample(drive, cantilever, rtol)
    if m < 1 or m & (m - 1):
        raise ValueError(f"steps_per_sample = {m}: must be a power of 2 (1, 2, 4, …)")
    levels = int(round(math.log2(m)))

    def one_sample(M: FloatArray, h: float) -> FloatArray:
        # R(hM/m)^m by exact doubling of the increment E ← 2E + E²
        E = radau_increment(M * (h / m))
        for _ in range(levels):
            E = 2.0 * E + E @ E
        return np.eye(E.shape[-1]) + E

    return one_sample, 1.0 / (m * drive.sample_rate_Hz), levels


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
    law: CellLaw | None = None,
    contact: ContactLaw | None = None,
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
    law
        The scene's :class:`~brushmap.forward.cell.CellLaw` (default: printed Eq. 6,
        symmetric two-stage law).
    contact
        The tip's :class:`~brushmap.forward.contact.ContactLaw` (default and ``column``:
        the paper's linear contact, unchanged). A curved tip (sphere, cone, pyramid) is
        solved in full on the adaptive method (:func:`_reference_contact`, the oracle
        of the contact routes, MODEL.md §10); the fixed-step method, a matrix
        recursion of a linear system, refuses it.
    """
    if cell.has_power_law:
        raise RouteError(
            "route 'reference' cannot serve [cell] intracellular = 'power_law' (MODEL.md §12: "
            "the reference route integrates the ODE form, which the power law does not "
            "have); use route='steady' on a measured (segmented) protocol"
        )
    if contact is not None and not contact.is_column:
        if method != "adaptive":
            raise RouteError(
                f"reference route (method {method!r}): the {contact.shape} contact is "
                "nonlinear; only the adaptive method serves it"
            )
        return _reference_contact(
            cell, cantilever, drive, contact, dqm_points=dqm_points, rtol=rtol,
            atol_m=atol_m, max_steps=max_steps, dynamic=dynamic, quasistatic=quasistatic,
            max_switches=max_switches, law=law,
        )  # fmt: skip
    if method == "fixed":
        one_sample, h_step, levels = _fixed_step(drive, cantilever, rtol, steps_per_sample)
        return solve_piecewise(
            cell,
            cantilever,
            drive,
            dqm_points=dqm_points,
            dynamic=dynamic,
            quasistatic=quasistatic,
            max_switches=max_switches,
            route="reference-fixed",
            one_sample=one_sample,
            stage_propagator=lambda Ms: _RadauBatch(Ms, h_step, levels),
            law=law,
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
        law=law,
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
    law: CellLaw | None = None,
) -> Signals:
    est = 0
    for r in (("dyn",) if dynamic else ()) + (("qs",) if quasistatic else ()):
        dr = drive if r == "dyn" else replace(drive, amplitude_m=0.0)
        est = max(est, reference_steps_estimate(dr, cantilever, dqm_points, rtol, atol_m))
    if est > max_steps:
        raise RouteError(
            f"reference route: this record needs about {est:,} implicit steps at rtol = {rtol:g} "
            f"(bound max_steps = {max_steps:,}); use route='exact', which is exact at the "
            f"samples for any record length, or raise solver.max_steps"
        )
    bp = beam_properties(cantilever)
    beam = dqm_beam_stable(dqm_points)
    ops = cell.stage_operators(law)
    sysm = state_space(cell, ops, bp, beam, drive.omega)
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
        X0, st0 = initial_states(sysm, drive, nc, r == "dyn")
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
            bounds = sysm.bounds(ci)  # scaled (lower, upper) of each stage
            ys: list[FloatArray] = []
            ts: list[FloatArray] = []
            while True:
                A = np.ascontiguousarray(Ms[st][:nx, :nx])
                G = np.ascontiguousarray(Ms[st][:nx, nx:])

                def rhs(t, y, A=A, G=G):
                    return A @ y + G @ gen(t)

                # terminal events where σ leaves the stage: upward through its upper
                # bound, downward through its lower one (only finite bounds)
                events, levels = [], []
                for level, direction in ((bounds[st, 1], 1), (bounds[st, 0], -1)):
                    if not np.isfinite(level):
                        continue

                    def event(t, y, level=float(level)):
                        return y[sysm.i_sigma] - level

                    event.terminal = True
                    event.direction = direction
                    events.append(event)
                    levels.append((float(level), direction > 0))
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
                    events=events or None,
                )
                if sol.status == -1:
                    raise RouteError(f"reference route failed for cell {ci}: {sol.message}")
                if sol.t.size:
                    ts.append(sol.t)
                    ys.append(sol.y)
                hit = [i for i in range(len(events)) if sol.status == 1 and sol.t_events[i].size]
                if hit:
                    i = hit[0]
                    level, upward = levels[i]
                    t0 = float(sol.t_events[i][0])
                    x = sol.y_events[i][0].copy()
                    x[sysm.i_sigma] = level
                    st = int(StageOperators.next_stage(np.array(st), np.array(upward)))
                    n_sw[ci] += 1
                    if n_sw[ci] > max_switches:
                        raise RouteError(
                            f"reference route: more than {max_switches} stage switches; "
                            "use route='exact' (switches located by Newton on e^{Mτ}x)"
                        )
                    continue
                break
            Y[ci, :, rr] = _stitched_output(ts, ys, gen, t_eval, sysm)
    if not np.isfinite(Y).all():
        raise RouteError("reference route: non-finite signal; use route='exact'")
    return pack_signals(drive, Y, runs, n_sw, "reference")


def _reference_contact(
    cell: CellParams,
    cantilever: Cantilever,
    drive: Drive,
    contact: ContactLaw,
    *,
    dqm_points: int,
    rtol: float,
    atol_m: float,
    max_steps: int,
    dynamic: bool,
    quasistatic: bool,
    max_switches: int,
    law: CellLaw | None = None,
) -> Signals:
    """The reference route of a curved tip: the DQM beam and the nonlinear contact in full.

    The beam rows are those of :func:`~brushmap.forward.system.state_space`, whose cell
    state is carried as σ = F/S (S the cantilever's ``contact_area_m2``: the beam load
    and the force output stay the column's rows). The cell row is Lee–Radok's operator
    law with the tip's law and the brush stage (MODEL.md §10;
    :mod:`brushmap.forward.lee_radok`):

        Ḟ (p₁ + c q₁ κ b) = c q₀ δ₊ⁿ + c q₁ κ (ż − ẇ′) − F − A(δ) q₀ ε_s,

    δ = z − w_tip, w_tip = w′ + bF (w′ the tip's motion without the tip load's direct
    feed-through b), κ = n δ₊ⁿ⁻¹. The stage is decided by the mean contact pressure:
    terminal events F = σ_c A(δ) (and −σ_ct A(δ) in tension), F continuous across.
    A step z₀ at t = 0 starts from the glassy law with the beam at rest
    (F = c (q₁/p₁)(z₀ − bF)ⁿ).

    **Decisions.** The operator law is integrated as it stands also where δ decreases
    (the dithering's small modulation about a growing contact; MODEL.md §10: Lee–Radok
    linearised there, as the steady route's impedance is). Where the tip leaves the
    cell (δ falls to 0 after contact), Ting's solution with separation would be needed:
    the route refuses with a :class:`RouteError` naming the cell and the time. A step
    into stage 2 is refused likewise (the column's split of the jump at σ_c is not
    carried over).
    """
    est = 0
    for r in (("dyn",) if dynamic else ()) + (("qs",) if quasistatic else ()):
        dr = drive if r == "dyn" else replace(drive, amplitude_m=0.0)
        est = max(est, reference_steps_estimate(dr, cantilever, dqm_points, rtol, atol_m))
    if est > max_steps:
        raise RouteError(
            f"reference route: this record needs about {est:,} implicit steps at rtol = {rtol:g} "
            f"(bound max_steps = {max_steps:,}); shorten the record or raise solver.max_steps "
            f"(the exact route does not serve the {contact.shape} contact)"
        )
    bp = beam_properties(cantilever)
    beam = dqm_beam_stable(dqm_points)
    ops = tip_stage_operators(cell, law, curved=True)  # the tip's modulus (Decision)
    sysm = state_space(cell, ops, bp, beam, drive.omega)
    nc, ns, d = cell.n_cells, drive.n_samples, sysm.scale.size
    nx = d - N_GEN
    n1 = beam.n_dof
    isg = sysm.i_sigma
    EI, m, l, S = bp.EI_N_m2, bp.mass_per_length_kg_per_m, bp.length_m, bp.contact_area_m2
    gam = bp.damping_N_s_per_m2
    b = beam.b_per_EI * l**3 / EI
    kap = l**4 / EI
    om = drive.omega
    fin_s, fin_c = m * om**2, -gam * om
    tip_s = 1.0 + beam.rho * kap * fin_s
    tip_c = beam.rho * kap * fin_c
    dtip_s = beam.rho * kap * (-fin_c * om)
    dtip_c = om + beam.rho * kap * (fin_s * om)
    sc = sysm.scale
    cc, n = float(contact.prefactor), float(contact.exponent)
    t_eval = np.arange(ns + 1) / drive.sample_rate_Hz
    T = t_eval[-1]
    runs = [r for r, on in (("dyn", dynamic), ("qs", quasistatic)) if on]
    Y = np.empty((nc, 2, len(runs), ns + 1))
    n_sw = np.zeros(nc, dtype=np.int64)
    gscale = sc[nx:]
    atol = atol_m / 1e-9
    first_step = min(0.1 / _beam_omega_max(cantilever, dqm_points), 0.5 / drive.sample_rate_Hz)
    for rr, r in enumerate(runs):
        amp = drive.amplitude_m if r == "dyn" else 0.0
        g_amp = np.array([amp, amp, 1.0, 1.0, 1.0]) / gscale
        g_off = np.array([0.0, 0.0, drive.step_m, drive.velocity_m_per_s, 1.0]) / gscale
        g_lin = np.array([0.0, 0.0, drive.velocity_m_per_s, 0.0, 0.0]) / gscale
        g_on = np.array([1.0, 1.0, 0.0, 0.0, 0.0])

        def gen(t: float, g_amp=g_amp, g_off=g_off, g_lin=g_lin, g_on=g_on) -> FloatArray:
            trig = np.array([math.sin(om * t), math.cos(om * t), 0.0, 0.0, 0.0])
            return g_amp * trig * g_on + g_off + g_lin * t

        for ci in range(nc):
            st = 0
            p1s, q0s, q1s, ess = (
                ops.p1_s[:, ci], ops.q0_Pa[:, ci], ops.q1_Pa_s[:, ci], ops.strain_shift[:, ci]
            )  # fmt: skip
            lo_b, hi_b = ops.bounds(np.arange(ops.n_stages), np.full(ops.n_stages, ci))
            # initial state: beam at rest (absolute), glassy jump of the step with compliance b
            x = np.zeros(nx)
            x[n1 : 2 * n1] = -om * beam.one * amp / sc[n1 : 2 * n1]
            F0 = float(glassy_force_N(p1s[0], q1s[0], cc, n, b, drive.step_m))
            d0 = drive.step_m - b * F0
            if drive.step_m and F0 / float(contact_area_m2(contact, d0)) > hi_b[0]:
                raise RouteError(
                    f"reference route: cell {ci}: the step of {drive.step_m:g} m takes the "
                    f"{contact.shape} contact's mean pressure past the critical stress at "
                    "once (a step into stage 2 is not served under a curved tip)"
                )
            x[isg] = F0 / S / sc[isg]

            co = (p1s, q0s, q1s, ess)
            t0 = 0.0
            ys: list[FloatArray] = []
            ts: list[FloatArray] = []
            while True:
                cell_rhs = _ContactRow(
                    sysm.M[0, ci, :nx], gen, sc, gscale, nx, n1, isg, S, b, cc, n, contact,
                    (tip_s, tip_c, dtip_s, dtip_c), beam.a, co, st,
                )  # fmt: skip
                events, kinds = [], []
                for level, direction in ((hi_b[st], 1), (lo_b[st], -1)):
                    if np.isfinite(level):
                        events.append(cell_rhs.stage_event(float(level), direction))
                        kinds.append(direction > 0)
                events.append(cell_rhs.lift_event())
                kinds.append(None)
                te = t_eval[t_eval >= t0]
                sol = solve_ivp(
                    cell_rhs, (t0, T), x, method="Radau", t_eval=te, rtol=rtol, atol=atol,
                    jac=cell_rhs.jac, first_step=first_step, events=events,
                )  # fmt: skip
                if sol.status == -1:
                    raise RouteError(f"reference route failed for cell {ci}: {sol.message}")
                t_s = np.asarray(sol.t, dtype=float)  # a list when no t_eval point was reached
                if t_s.size:
                    ts.append(t_s)
                    ys.append(np.asarray(sol.y, dtype=float).reshape(nx, t_s.size))
                hit = [i for i in range(len(events)) if sol.status == 1 and sol.t_events[i].size]
                if hit:
                    i = hit[0]
                    te_ = float(sol.t_events[i][0])
                    if kinds[i] is None:
                        raise RouteError(
                            f"reference route: cell {ci} ({r} run): the tip leaves the cell at "
                            f"t = {te_:.4g} s (δ = 0) under the {contact.shape} contact; "
                            "Lee–Radok holds while the contact stays (Ting's solution with "
                            "separation is not modelled): indent further before dithering"
                        )
                    t0 = te_
                    x = sol.y_events[i][0].copy()
                    st = int(StageOperators.next_stage(np.array(st), np.array(kinds[i])))
                    n_sw[ci] += 1
                    if n_sw[ci] > max_switches:
                        raise RouteError(
                            f"reference route: cell {ci}: more than {max_switches} stage "
                            "switches under the curved contact"
                        )
                    continue
                break
            Y[ci, :, rr] = _stitched_output(ts, ys, gen, t_eval, sysm)
    if not np.isfinite(Y).all():
        raise RouteError("reference route: non-finite signal under the curved contact")
    return pack_signals(drive, Y, runs, n_sw, "reference")


class _ContactRow:
    """Right-hand side, Jacobian and events of one cell's run in one stage
    (:func:`_reference_contact`)."""

    def __init__(self, Mb, gen, sc, gscale, nx, n1, isg, S, b, cc, n, contact, tips, a, co, st):
        self.My = np.ascontiguousarray(Mb[:, :nx])
        self.Mg = np.ascontiguousarray(Mb[:, nx:])
        self.gen, self.sc, self.gscale = gen, sc[:nx], gscale
        self.nx, self.n1, self.isg, self.S, self.b = nx, n1, isg, S, b
        self.cc, self.n, self.tips, self.a = cc, n, tips, a
        self.ac, self.ae = float(contact.area_coeff), float(contact.area_exponent)
        p1s, q0s, q1s, ess = co
        self.p1, self.q0, self.q1, self.es = p1s[st], q0s[st], q1s[st], ess[st]

    def area(self, dp: float) -> float:
        return self.ac if self.ae == 0.0 else self.ac * dp**self.ae

    def parts(self, t, y):
        """(F, δ, ẇ′, ż) of the scaled state ``y`` at ``t``."""
        X = y * self.sc
        G = self.gen(t) * self.gscale
        tip_s, tip_c, dtip_s, dtip_c = self.tips
        n1 = self.n1
        F = X[self.isg] * self.S
        w_tip = tip_s * G[0] + tip_c * G[1] + self.a @ X[:n1] + self.b * F
        dw = dtip_s * G[0] + dtip_c * G[1] + self.a @ X[n1 : 2 * n1]
        return F, G[2] - w_tip, dw, G[3]

    def _row(self, t, y):
        F, delta, dw, v = self.parts(t, y)
        dp = max(delta, 0.0)
        n, c = self.n, self.cc
        kap = n * dp ** (n - 1.0)
        num = c * self.q0 * dp**n + c * self.q1 * kap * (v - dw) - F
        num -= self.area(dp) * self.q0 * self.es
        D = self.p1 + c * self.q1 * kap * self.b
        return num / D, (F, dp, dw, v, kap, D)

    def __call__(self, t, y):
        Fdot, _ = self._row(t, y)
        out = self.My @ y + self.Mg @ self.gen(t)
        out[self.isg] = Fdot / self.S / self.sc[self.isg]
        return out

    def jac(self, t, y):
        """The beam rows' constant part and the contact row's gradient (analytic)."""
        Fdot, (F, dp, dw, v, kap, D) = self._row(t, y)
        n, c, b = self.n, self.cc, self.b
        dkap = n * (n - 1.0) * dp ** (n - 2.0) if dp > 0 and n != 1.0 else 0.0
        dA = self.ae * self.ac * dp ** (self.ae - 1.0) if dp > 0 and self.ae else 0.0
        dnum = c * self.q0 * kap + c * self.q1 * dkap * (v - dw) - dA * self.q0 * self.es
        dFd = (dnum - Fdot * c * self.q1 * dkap * b) / D  # ∂Ḟ/∂δ
        n1, isg = self.n1, self.isg
        row = np.zeros(self.nx)
        row[:n1] = -dFd * self.a
        row[n1 : 2 * n1] = -c * self.q1 * kap * self.a / D
        row[isg] = -1.0 / D - dFd * b
        row[isg] *= self.S
        J = self.My.copy()
        J[isg] = row * self.sc / (self.S * self.sc[isg])
        return J

    def stage_event(self, level: float, direction: int):
        """F − level·A(δ): the mean contact pressure reaching a stage bound."""

        def ev(t, y):
            F, delta, _, _ = self.parts(t, y)
            return F - level * self.area(max(delta, 0.0))

        ev.terminal = True
        ev.direction = direction
        return ev

    def lift_event(self):
        """δ falling to 0: the tip leaves the cell."""

        def ev(t, y):
            return self.parts(t, y)[1]

        ev.terminal = True
        ev.direction = -1
        return ev
