"""Convergence diagnostics vectorised over cells: rank-normalised split R-hat and bulk ESS.

The definitions are those of Vehtari, Gelman, Simpson, Carpenter & Bürkner
(2021), "Rank-normalization, folding, and localization: an improved R-hat",
Bayesian Analysis 16(2) — the ones ArviZ implements (``az.rhat``,
``az.ess(method="bulk")``), to which the tests compare these to 1e-10:

* split every chain in halves (dropping the middle draw of an odd length);
* rank-normalise all draws of a variable together, z = Φ⁻¹((r − 3/8)/(S + 1/4))
  with average ranks for ties;
* R̂ = √((B/W + n − 1)/n) on the split, rank-normalised chains (bulk) and on
  the folded draws |x − median| (tail); the reported R-hat is the larger;
* bulk ESS from the rank-normalised split chains with Geyer's initial
  monotone sequence of autocorrelation pairs (FFT autocovariances).

ArviZ loops over variables in Python; a 64×64 map has 4096 cells × 17
quantities, so these run on a leading batch axis instead.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.special import ndtri

__all__ = ["ess_bulk", "rhat_ess", "rhat_rank"]


def _split(x: np.ndarray) -> np.ndarray:
    """(..., m, n) → (..., 2m, n // 2): first and last halves of every chain."""
    h = x.shape[-1] // 2
    return np.concatenate([x[..., :h], x[..., x.shape[-1] - h :]], axis=-2)


@numba.njit(cache=True, nogil=True)
def _z_rows(flat: np.ndarray, orders: np.ndarray, table2: np.ndarray) -> np.ndarray:
    """z of every row from the sort order; ``table2[first + last]`` is z at the
    average rank (first + last)/2 + 1 of a run of equal values (0-based positions)."""
    n, S = flat.shape
    z = np.empty((n, S))
    for r in range(n):
        order = orders[r]
        k = 0
        while k < S:
            v = flat[r, order[k]]
            e = k
            while e + 1 < S and flat[r, order[e + 1]] == v:
                e += 1
            zz = table2[k + e]
            for t in range(k, e + 1):
                z[r, order[t]] = zz
            k = e + 1
    return z


def _table2(S: int) -> np.ndarray:
    """Φ⁻¹((r − 3/8)/(S + 1/4)) at the 2S − 1 possible average ranks r (half-integers)."""
    return ndtri((1.0 + 0.5 * np.arange(2 * S - 1) - 0.375) / (S + 0.25))


@numba.njit(cache=True, nogil=True)
def _folded_rows(flat: np.ndarray, orders: np.ndarray):
    """|x − median| of every row and its sort order, from the sort order of x.

    Below the median the folded values grow as x falls, above it as x rises, so
    the folded order is a merge of the two runs (O(S), no second sort). The
    median is NumPy's (mean of the two middle values for even S).
    """
    n, S = flat.shape
    fold = np.empty((n, S))
    ford = np.empty((n, S), dtype=orders.dtype)
    for r in range(n):
        o = orders[r]
        med = 0.5 * (flat[r, o[(S - 1) // 2]] + flat[r, o[S // 2]])
        split = 0
        while split < S and flat[r, o[split]] < med:
            split += 1
        i = split - 1
        j = split
        for t in range(S):
            if j >= S or (i >= 0 and med - flat[r, o[i]] <= flat[r, o[j]] - med):
                ford[r, t] = o[i]
                i -= 1
            else:
                ford[r, t] = o[j]
                j += 1
        for k in range(S):
            fold[r, k] = abs(flat[r, k] - med)
    return fold, ford


def _rhat(z: np.ndarray) -> np.ndarray:
    n = z.shape[-1]
    between = n * np.var(z.mean(axis=-1), axis=-1, ddof=1)
    within = np.mean(np.var(z, axis=-1, ddof=1), axis=-1)
    return np.sqrt((between / within + n - 1) / n)


def _autocov(z: np.ndarray) -> np.ndarray:
    from scipy import fft

    n = z.shape[-1]
    m = fft.next_fast_len(2 * n, real=True)
    c = z - z.mean(axis=-1, keepdims=True)
    f = fft.rfft(c, n=m, axis=-1)
    return fft.irfft(f.real**2 + f.imag**2, n=m, axis=-1)[..., :n] / n


def _ess(z: np.ndarray) -> np.ndarray:
    """ESS of z (..., m, n) with Geyer's initial monotone sequence (vectorised)."""
    m, n = z.shape[-2:]
    acov = _autocov(z)
    mean_var = acov[..., 0].mean(axis=-1) * n / (n - 1.0)
    var_plus = mean_var * (n - 1.0) / n
    if m > 1:
        var_plus = var_plus + np.var(z.mean(axis=-1), axis=-1, ddof=1)
    rho = 1.0 - (mean_var[..., None] - acov.mean(axis=-2)) / var_plus[..., None]
    rho[..., 0] = 1.0
    # pairs P_k = rho[2k] + rho[2k+1]; the loop of the reference computes pairs
    # k = 1, 2, … while the previous pair is positive and 2k − 1 < n − 3
    k_max = max(0, (n - 3) // 2)  # the largest k with 2k − 1 < n − 3
    npair = k_max + 1
    even = rho[..., 0 : 2 * npair : 2]
    odd = rho[..., 1 : 2 * npair : 2]
    P = even + odd
    # k_end: first k ≥ 1 with P_k ≤ 0 (else the last computed pair); P_0 ≤ 0 ⇒ 0
    nonpos = P <= 0
    nonpos[..., 0] = False
    has = nonpos.any(axis=-1)
    k_end = np.where(has, np.argmax(nonpos, axis=-1), k_max)
    k_end = np.where(P[..., 0] <= 0, 0, k_end)
    # sum of the running minimum of pairs 0 … k_end − 1 (initial monotone sequence)
    run_min = np.minimum.accumulate(P, axis=-1)
    idx = np.arange(npair)
    total = np.where(idx < k_end[..., None], run_min, 0.0).sum(axis=-1)
    e_end = np.take_along_axis(even, k_end[..., None], axis=-1)[..., 0]
    p_end = np.take_along_axis(P, k_end[..., None], axis=-1)[..., 0]
    extra = np.where((e_end > 0) | (p_end >= 0), e_end, 0.0)
    tau = -1.0 + 2.0 * total + extra
    size = m * n
    tau = np.maximum(tau, 1.0 / np.log10(size))
    return np.where(np.isnan(rho).any(axis=-1), np.nan, size / tau)


def _batched(x: np.ndarray):
    x = np.asarray(x, dtype=np.float64)
    return x.shape[:-2], rhat_ess(x.reshape(-1, *x.shape[-2:]))


def rhat_rank(x: np.ndarray) -> np.ndarray:
    """Rank-normalised split R-hat (max of bulk and tail) of x (..., chains, draws)."""
    lead, (r, _) = _batched(x)
    return r.reshape(lead)


def ess_bulk(x: np.ndarray) -> np.ndarray:
    """Bulk effective sample size of x (..., chains, draws)."""
    lead, (_, e) = _batched(x)
    return e.reshape(lead)


def rhat_ess(x: np.ndarray, block: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """(R-hat, bulk ESS) of x (batch, chains, draws), sharing the bulk ranks and
    working in blocks of ``block`` batch rows (cache-sized arrays).

    Rank normalisation: z = Φ⁻¹((r − 3/8)/(S + 1/4)) with average ranks r for ties
    (as ``scipy.stats.rankdata(method="average")``), one sort per row and Φ⁻¹ from a
    table at the 2S − 1 possible (half-)integer ranks; the tail's ranks come from
    the same sort (:func:`_folded_rows`).
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    rh = np.empty(n)
    es = np.empty(n)
    for a in range(0, n, block):
        xs = _split(x[a : a + block])
        flat = np.ascontiguousarray(xs.reshape(len(xs), -1))
        order = np.argsort(flat, axis=-1)
        table2 = _table2(flat.shape[-1])
        z = _z_rows(flat, order, table2).reshape(xs.shape)
        fold, ford = _folded_rows(flat, order)  # the tail's ranks without a second sort
        zt = _z_rows(fold, ford, table2).reshape(xs.shape)
        rh[a : a + block] = np.maximum(_rhat(z), _rhat(zt))
        es[a : a + block] = _ess(z)
    return rh, es
