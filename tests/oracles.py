"""Test oracles: reference implementations that the package replaced, kept to test it.

Issue 22 §3 / ARCHITECTURE.md: "oracles (reference loops) live here", not in
``brushmap/``. Nothing in the package imports this module; the tests and the benchmarks
do (a benchmark adds the repository root to ``sys.path``).

- :func:`solve_piecewise_loop`: the per-cell loop that the batched switching of
  :func:`brushmap.forward.system.solve_piecewise` replaced (one run at a time, a scalar
  bracketed Newton per stage switch, every iterate one propagator), verbatim, with its
  helpers :func:`locate_switch_loop`, :func:`step_with_switches_loop`,
  :class:`StagePropagatorsLoop`;
- :func:`expm_propagator`: P(τ) = e^{Mτ} of one stage matrix by ``scipy.linalg.expm``,
  the loop's propagator on the exact route (the route itself uses
  :func:`brushmap.forward.exact.expm_increments` on stacks);
- :class:`RadauPropagator`: the fixed-step Radau IIA propagator of one stage matrix,
  the loop's propagator on the fixed-step reference route (the route batches it).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from brushmap.forward.cell import CellLaw, CellParams, StageOperators
from brushmap.forward.reference import radau_increment
from brushmap.forward.system import Drive, RouteError, Signals, _first_pass, pack_signals
from brushmap.scene import Cantilever

FloatArray = NDArray[np.float64]

__all__ = [
    "RadauPropagator",
    "StagePropagatorsLoop",
    "expm_propagator",
    "locate_switch_loop",
    "solve_piecewise_loop",
    "step_with_switches_loop",
]


class _ExpmPropagator:
    """P(τ) = e^{Mτ} of one matrix (``scipy.linalg.expm``)."""

    def __init__(self, M: FloatArray):
        self.M = M

    def __call__(self, tau: float) -> FloatArray:
        return scipy.linalg.expm(self.M * tau)


def expm_propagator(M: FloatArray) -> _ExpmPropagator:
    """P(τ) = e^{Mτ} of one stage matrix ``M`` (``scipy.linalg.expm``)."""
    return _ExpmPropagator(M)


class RadauPropagator:
    """Fixed-step Radau IIA propagator of one stage: R(hM)^q R(rM) for τ = qh + r (one
    matrix; the per-cell loop :func:`solve_piecewise_loop` on the fixed-step reference
    route — the route itself uses ``brushmap.forward.reference._RadauBatch``).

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


def locate_switch_loop(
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


def step_with_switches_loop(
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
            tau = locate_switch_loop(props(st), Ms[st], x, i_sig, level, remaining)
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


def solve_piecewise_loop(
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
    """:func:`brushmap.forward.system.solve_piecewise` as it was before the switching runs
    were batched: each switching run stepped on its own in a Python loop over the samples,
    each switch by a scalar bracketed Newton (every iterate ``stage_propagator(M_s)(τ)``,
    one matrix).

    The reference of tests/forward/test_switching.py and of the before/after figure in
    benchmarks/bench_forward.py; not used by any route (moved here from
    ``brushmap.forward.system``, issue 22 §3: test oracles live under tests/).

    Parameters
    ----------
    one_sample
        ``one_sample(M, h)`` → the one-sample propagator Φ of every matrix in the
        batch ``M`` (…, d, d), e.g. e^{Mh} (exact LTI) or R(hM/m)ᵐ (Radau IIA).
    stage_propagator
        ``stage_propagator(M_s)`` → P with ``P(τ)`` the propagator of one stage
        over 0 < τ ≤ h (to locate a stage switch inside a sample), one matrix.
    law
        The scene's :class:`~brushmap.forward.cell.CellLaw` (default: printed).
    """
    fp = _first_pass(
        cell, cantilever, drive, dqm_points, dynamic, quasistatic, one_sample, law, pad=0
    )
    sysm, h, ns, runs, X0s = fp.sysm, fp.h, fp.ns, fp.runs, fp.X0s
    stage_mat, Phi, Y, crosses = fp.stage_mat, fp.Phi, fp.Y, fp.crosses
    n_sw = np.zeros(cell.n_cells, dtype=np.int64)
    for ci, rr in zip(*np.nonzero(crosses), strict=True):
        Ms = sysm.M[:, ci]
        phis = StagePropagatorsLoop(ci, Ms, Phi, one_sample, h)
        cache_prop: dict[int, Callable[[float], FloatArray]] = {}

        def props(s: int, Ms=Ms, cache_prop=cache_prop) -> Callable[[float], FloatArray]:
            if s not in cache_prop:
                cache_prop[s] = stage_propagator(Ms[s])
            return cache_prop[s]

        y, k = step_with_switches_loop(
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


class StagePropagatorsLoop:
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
