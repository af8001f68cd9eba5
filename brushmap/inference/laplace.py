"""Laplace approximation per cell, vectorised over cells in NumPy.

The mode of the log posterior in the sampler coordinates ψ
(:mod:`brushmap.inference.priors`) and the inverse of the negative Hessian
there, for every cell at once: coarse-to-fine grid searches on the two informed axes
(log g, then log e₁ᵢαᵢ), then damped Newton (Levenberg–Marquardt) steps with
central finite-difference gradients and Hessians, taken in coordinates
scaled by the current posterior sd (so the 0.5 %-wide axis and the prior-only
axes get the same relative step). All cells' perturbed points go through
one call of the NumPy forward map per iteration.

Uses: (1) the whitening ψ = m + Lξ of the NUTS model, (2) the ``laplace``
method — ψ ~ N(m, Σ) draws, a fast approximation for the error-versus-time
report (not exact: the prior-only directions are not Gaussian in ψ).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..scene import Scene
from .model import log_posterior_psi
from .priors import Prior, psi_from_z
from .steady_pt import steady_constants

__all__ = ["LaplaceFit", "fit_laplace", "sample_laplace"]


@dataclass
class LaplaceFit:
    """``mode`` (n, 4), ``cov`` (n, 4, 4), ``chol`` (n, 4, 4), ``logp`` (n,) at the mode,
    ``converged`` (n,) (gradient in scaled coordinates below tolerance)."""

    mode: np.ndarray
    cov: np.ndarray
    chol: np.ndarray
    logp: np.ndarray
    converged: np.ndarray


def _obs_arrays(obs, channels):
    out, mask = {}, {}
    for ch in channels:
        v = np.asarray(obs[ch], dtype=np.float64)
        m = np.isfinite(v)
        out[ch] = np.where(m, v, 0.0)
        mask[ch] = m.astype(np.float64)
    return out, mask


def _fd(f, x, scale, h):
    """Value, gradient and Hessian of f at x (n, 4) in coordinates x = x0 + scale·t."""
    n, d = x.shape
    E = np.eye(d)
    pts = [x]
    for i in range(d):
        pts += [x + h * scale * E[i], x - h * scale * E[i]]
    pairs = [(i, j) for i in range(d) for j in range(i + 1, d)]
    for i, j in pairs:
        for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            pts.append(x + h * scale * (si * E[i] + sj * E[j]))
    v = f(np.stack(pts))  # (P, n)
    f0 = v[0]
    g = np.empty((n, d))
    H = np.empty((n, d, d))
    for i in range(d):
        fp, fm = v[1 + 2 * i], v[2 + 2 * i]
        g[:, i] = (fp - fm) / (2 * h)
        H[:, i, i] = (fp - 2 * f0 + fm) / h**2
    k = 1 + 2 * d
    for i, j in pairs:
        pp, pm_, mp, mm = v[k : k + 4]
        H[:, i, j] = H[:, j, i] = (pp - pm_ - mp + mm) / (4 * h * h)
        k += 4
    return f0, g, H


def fit_laplace(
    scene: Scene,
    prior: Prior,
    obs,
    channels: Sequence[str],
    *,
    n_iter: int = 40,
    h: float = 1e-3,
    tol: float = 1e-4,
) -> LaplaceFit:
    """Laplace approximation of every cell's posterior in ψ.

    Parameters
    ----------
    obs
        Mapping channel → (n,) observed values (NaN: missing channel).
    channels
        Likelihood channels.
    """
    c = steady_constants(scene)
    channels = tuple(channels)
    o, mask = _obs_arrays(obs, channels)
    n = len(next(iter(o.values()))) if o else len(obs[next(iter(obs))])

    def f(psi):
        with np.errstate(all="ignore"):
            v = log_posterior_psi(psi, o, channels, prior, c, scene.noise, np, mask)
        return np.where(np.isfinite(v), v, -np.inf)

    m0, _ = prior.moments()
    x = np.broadcast_to(psi_from_z(m0), (n, 4)).copy()
    # grid searches on the informed axes: log g (HF amplitude/phase), log e1i*ai (qs force)
    # coarse then fine: cells in the prior's tails (a brush 10² softer than the
    # prior median) must be found too; steps 0.1 then 0.005 in log g
    for axis, half, npts in ((0, 8.0, 161), (0, 0.15, 61), (1, 6.0, 121), (1, 0.15, 31)):
        grid = x[None, :, :].repeat(npts, axis=0)
        grid[:, :, axis] += np.linspace(-half, half, npts)[:, None]
        vals = f(grid)
        best = np.argmax(vals, axis=0)
        x = grid[best, np.arange(n)]
    scale = np.tile(np.array([0.01, 0.2, 1.0, 1.0]), (n, 1))
    lam = np.full(n, 1e-2)
    converged = np.zeros(n, dtype=bool)
    f0 = f(x[None])[0]
    for _ in range(n_iter):
        f0, g, H = _fd(f, x, scale, h)
        A = -H + lam[:, None, None] * np.eye(4)
        try:
            step = np.linalg.solve(A, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = g / np.maximum(np.abs(np.diagonal(A, axis1=1, axis2=2)), 1e-12)
        step = np.clip(step, -2.0, 2.0)
        xn = x + scale * step
        fn = f(xn[None])[0]
        good = np.isfinite(fn) & (fn >= f0 - 1e-12)
        x = np.where(good[:, None], xn, x)
        lam = np.where(good, np.maximum(lam / 10, 1e-8), np.minimum(lam * 10, 1e8))
        # rescale by the current Hessian (sd in each axis), keeps FD steps relative
        dH = -np.diagonal(H, axis1=1, axis2=2) / scale**2
        new = np.where(dH > 0, 1.0 / np.sqrt(np.abs(dH) + 1e-300), scale)
        scale = np.clip(np.where(good[:, None], new, scale), 1e-5, 3.0)
        converged = np.max(np.abs(g), axis=1) < tol
        if converged.all():
            break
    f0, g, H = _fd(f, x, scale, h)
    Hx = -H / (scale[:, :, None] * scale[:, None, :])
    w, V = np.linalg.eigh(Hx)
    w = np.where(np.isfinite(w) & (w > 0), w, 1.0)  # non-PD: unit scale on that axis
    cov = np.einsum("nij,nj,nkj->nik", V, 1.0 / w, V)
    chol = np.linalg.cholesky(cov + 1e-14 * np.eye(4))
    return LaplaceFit(x, cov, chol, f0, converged)


def sample_laplace(fit: LaplaceFit, chains: int, draws: int, rng) -> np.ndarray:
    """ψ draws (n, chains, draws, 4) from N(mode, cov)."""
    n = fit.mode.shape[0]
    e = rng.standard_normal((n, chains, draws, 4))
    return fit.mode[:, None, None, :] + np.einsum("nij,ncdj->ncdi", fit.chol, e)
