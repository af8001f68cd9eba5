"""Exact-LTI route: DQM + matrix exponential with forcing generators (MODEL.md §5.2).

Between stage switches the force-clamp system (:mod:`brushmap.forward.system`)
is ẋ = Mx with the forcing generators (A sin, A cos, z, v, 1) in the state, so
one sample is x ← e^{Mh}x, exact at the sample times with no step-size error.
Vectorised over cells; stage switches are located by bracketed Newton on
σ(τ) = e_σᵀ e^{Mτ} x to machine precision, all switching cells of a call together
(:func:`brushmap.forward.system.solve_piecewise`).

**Decision (batched e^{Mτ}).** The one-sample propagators e^{Mh} come from
``scipy.linalg.expm`` (once per cell and stage). The sub-sample propagators
e^{Mτ} of the switch search are needed at a new τ for every switch of every
switching cell, so they come from :func:`expm_increments`, a NumPy Taylor
scaling-and-squaring over a stack of matrices: ``scipy.linalg.expm`` loops over a
stack in Python, ≈ 22 µs per balanced 16 × 16 stage matrix (45 µs unbalanced)
whatever the batch, against ≈ 9 µs per matrix for :func:`expm_increments` in
batches of 64 or more (62 µs alone; measured on this machine, one run). It keeps
the increment E = e^A − I (doubled by E ← E(E + 2I), as the Radau route doubles its
increments), so slow modes keep their relative precision: on the DQM stage
matrices over τ ≤ h it agrees with ``scipy.linalg.expm`` to 1e-11 of the largest
entry (N = 9) and is the closer of the two to a 50-digit ``mpmath.expm``
(6e-14 against 4e-12 at N = 9, 2e-13 against 2e-11 at N = 21, balanced;
tests/forward/test_switching.py).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from ..scene import Cantilever
from .cell import CellLaw, CellParams
from .system import Drive, Signals, solve_piecewise

FloatArray = NDArray[np.float64]

__all__ = ["exact_lti", "expm_batch_propagator", "expm_increments"]


def _expm(A: FloatArray) -> FloatArray:
    return scipy.linalg.expm(A)


def _one_sample(M: FloatArray, h: float) -> FloatArray:
    return _expm(M * h)


#: Taylor degree of :func:`expm_increments` and the 1-norm up to which it needs no scaling:
#: the truncation ‖A‖¹⁶/17! relative to ‖E‖ ≈ ‖A‖ is below 2⁻⁵³ for ‖A‖∞ ≤ θ.
_TAYLOR_DEGREE = 16
_TAYLOR_THETA = (2.0**-53 * math.factorial(_TAYLOR_DEGREE + 1)) ** (1.0 / _TAYLOR_DEGREE)
_PS = 4  # Paterson–Stockmeyer block: the degree-15 factor in powers of A⁴ with cubic blocks
#: a_j = 1/(j + 1)! arranged as the blocks' coefficients (_PS blocks × _PS powers)
_PS_COEF = np.array([1.0 / math.factorial(j + 1) for j in range(_TAYLOR_DEGREE)]).reshape(_PS, _PS)


def expm_increments(A: FloatArray) -> FloatArray:
    """E = e^A − I of every matrix of the stack ``A`` (…, d, d).

    Each matrix's arithmetic is its own (no product mixes matrices), so a result does
    not depend on the rest of the stack; stacks are worked in chunks of
    :data:`_EXPM_CHUNK` (measured: 8.8 µs per 16 × 16 matrix at 64, 15.6 µs at 256).

    Scaling and squaring: A/2ˢ with ‖A/2ˢ‖∞ ≤ θ (each matrix its own s), the Taylor
    polynomial E₀ = Σ_{k=1}^{16} (A/2ˢ)ᵏ/k! (Paterson–Stockmeyer: 7 matrix products),
    then s doublings E ← E(E + 2I) (the squaring of I + E in increment form). The
    matrices are sorted by s so that each doubling works on a contiguous tail.
    """
    A = np.asarray(A, dtype=np.float64)
    shape = A.shape
    d = shape[-1]
    A = A.reshape(-1, d, d)
    n = A.shape[0]
    if n == 0:
        return np.zeros(shape)
    if n > _EXPM_CHUNK:
        parts = [_expm_increments(A[i : i + _EXPM_CHUNK]) for i in range(0, n, _EXPM_CHUNK)]
        return np.concatenate(parts).reshape(shape)
    return _expm_increments(A).reshape(shape)


#: Matrices per chunk of :func:`expm_increments` (the working set stays in cache).
_EXPM_CHUNK = 64


def _expm_increments(A: FloatArray) -> FloatArray:
    n, d, _ = A.shape
    nrm = np.abs(A).sum(axis=-1).max(axis=-1)  # ‖A‖∞ (any submultiplicative norm bounds the series)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.ceil(np.log2(nrm / _TAYLOR_THETA))
    s = np.where(s > 0, s, 0).astype(np.int64)  # NaN norms stay NaN through the products
    order = np.argsort(s, kind="stable")
    s = s[order]
    # W = [B, B², B³], B = A/2ˢ; q(B) = Σ_{j<16} Bʲ/(j+1)! = Q₀ + B⁴(Q₁ + B⁴(Q₂ + B⁴Q₃)),
    # Q_i = Σ_{r<4} a_{4i+r} Bʳ (all four blocks by one product with the coefficients)
    W = np.empty((3, n, d, d))
    np.multiply(A[order], np.ldexp(1.0, -s)[:, None, None], out=W[0])
    np.matmul(W[0], W[0], out=W[1])
    np.matmul(W[1], W[0], out=W[2])
    B4 = W[1] @ W[1]
    Q = np.einsum("ik,knab->inab", _PS_COEF[:, 1:], W)  # (4, n, d, d), a C loop per entry
    Q.reshape(_PS, n, d * d)[:, :, :: d + 1] += _PS_COEF[:, :1, None]
    q = Q[3]
    tmp = np.empty((n, d, d))
    for i in (2, 1, 0):
        np.matmul(B4, q, out=tmp)
        tmp += Q[i]
        q, tmp = tmp, q
    cur = W[0] @ q
    # doublings of the tail whose s exceeds j; rows before j0 are final
    out = np.empty((n, d, d))
    other = np.empty((n, d, d))
    two = 2.0 * np.eye(d)
    j0 = 0
    for j1 in np.searchsorted(s, np.arange(int(s[-1])), side="right").tolist():
        if j1 > j0:
            out[j0:j1] = cur[j0:j1]
            j0 = j1
        np.add(cur[j0:], two, out=tmp[j0:])
        np.matmul(cur[j0:], tmp[j0:], out=other[j0:])
        cur, other = other, cur
    out[j0:] = cur[j0:]
    res = np.empty_like(out)
    res[order] = out
    return res


class _ExpmBatch:
    """Sub-sample propagators e^{Mτ} of the switching cells' stages (batched)."""

    semigroup = True  # e^{M(a+b)} = e^{Mb}e^{Ma}: an iterate may step on from the last

    def __init__(self, M: FloatArray):
        self.M = M  # (n_stages, n_cells, d, d)
        self.eye = np.eye(M.shape[-1])

    def __call__(self, stage: NDArray, cell: NDArray, tau: FloatArray) -> FloatArray:
        E = expm_increments(self.M[stage, cell] * np.asarray(tau)[:, None, None])
        E += self.eye
        return E


def expm_batch_propagator(M: FloatArray) -> _ExpmBatch:
    """P(stage, cell, τ) = e^{M[stage, cell] τ} for the stacks of stage matrices ``M``
    (n_stages, n_cells, d, d), evaluated for index and τ arrays together
    (:func:`expm_increments`)."""
    return _ExpmBatch(M)


def exact_lti(
    cell: CellParams,
    cantilever: Cantilever,
    drive: Drive,
    *,
    dqm_points: int = 9,
    dynamic: bool = True,
    quasistatic: bool = True,
    max_switches: int = 1_000_000,
    law: CellLaw | None = None,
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
    law
        The scene's :class:`~brushmap.forward.cell.CellLaw` (series strain, tensile
        ε_c; default: printed Eq. 6, symmetric law).

    Returns
    -------
    Signals
        Exact at the sample times (up to rounding); stage switches located to
        machine precision.
    """
    if cell.has_power_law:
        from .system import RouteError

        raise RouteError(
            "route 'exact' cannot serve [cell] intracellular = 'power_law' (MODEL.md §12: "
            "no ODE form); use route='steady' on a measured (segmented) protocol"
        )
    return solve_piecewise(
        cell,
        cantilever,
        drive,
        dqm_points=dqm_points,
        dynamic=dynamic,
        quasistatic=quasistatic,
        max_switches=max_switches,
        route="exact",
        one_sample=_one_sample,
        stage_propagator=expm_batch_propagator,
        law=law,
    )
