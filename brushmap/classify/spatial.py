"""The map-level mapping index: a latent class field with a spatial prior learned from the map.

From one cell's features nothing more can be learned (the per-cell index sits at its
Bayes ceiling), but a map's cancerous cells come in regions. This module pools the
evidence of neighbouring cells through a latent field over the map's grid.

Model (Decision)
----------------
* Latent utility field on the (ny, nx) grid, g ~ N(μ·1, s² C_ℓ), with the *diffusion
  (heat) kernel* of the grid graph C_ℓ ∝ exp(−(ℓ²/2) L) (Kondor & Lafferty 2002, ICML;
  L = the 5-point graph Laplacian with reflecting, i.e. Neumann, boundaries), scaled so
  that the mean marginal variance is s². At low frequency L's eigenvalues are ω², so the
  spectrum exp(−ℓ² ω²/2) is that of the squared-exponential covariance exp(−r²/(2ℓ²)):
  ℓ is a correlation length in pixels, comparable with a scene's ``[map] correlation_px``.
  (A Matérn-type precision (κ² + L)² was tried first: its rougher fields made the
  posterior under-confident, ECE ≈ 0.06–0.10 on the cervical maps.)
* Class of each cell z_i = 1[g_i + ε_i > 0], ε_i ~ N(0, 1): a probit link with a
  nugget (Albert & Chib 1993, *JASA* 88:669), so a cell may differ from its region.
  μ = Φ⁻¹(π) √(1 + s²), so that π is the prior probability of the cancerous class.
* Evidence: each cell's calibrated likelihood ratio from the per-cell model,
  log Λ_i = logit p_i − logit π_t (π_t: the training cells' class balance; the
  per-cell prior is divided out). Missing cells, cells with a NaN channel and cells
  outside the training domain give no evidence (Λ = 1, ``evidence = 0``) and still
  receive a posterior through the field.
* Hyperparameters θ = (π, ℓ, s) are learned from the map itself (a full posterior):
  π ~ U(0, 1), log ℓ ~ U(log 1, log max(ny, nx)), log s ~ U(log 0.05, log 20);
  with ``prevalence`` given, π is fixed (the prior is shifted, not learned).

Sampler
-------
Gibbs over (z, u, θ, g), every step exact or Metropolis within Gibbs, vectorised over
the grid:

1. z | g, x: P(z_i = 1) = Φ(g_i) Λ_i / (Φ(g_i) Λ_i + 1 − Φ(g_i));
2. u | z, g: N(g_i, 1) truncated to the side of 0 that z_i says (inversion);
3. θ | u with g integrated out — random-walk Metropolis on (logit π, log ℓ, log s),
   step sizes adapted during burn-in; exact because L is diagonalised by the 2-D
   orthonormal DCT-II (Neumann boundaries; Strang 1999, *SIAM Review* 41:135), so
   u ~ N(μ1, s² C_ℓ + I) has a diagonal covariance in that basis;
4. a joint move of s and the scale of u (parameter expansion, Liu & Wu 1999, *JASA*
   94:1264): u → a u with a = √((1 + s'²)/(1 + s²)) keeps every class and is accepted
   with the Jacobian aⁿ;
5. g | u, θ: a Gaussian, diagonal in the same basis, drawn exactly.

Collapsing g out of the θ update (step 3) is what makes ℓ mix (updating it given g, or
given the whitened g, moved ℓ by a few per cent per 1000 sweeps), and the expansion move
(step 4) what makes s mix: without it the chains reached the s ≈ 4 of coherent maps only
after ≈ 2000 sweeps, and the map-level index was under-confident (ECE up to 0.06).
The map-level index is the Rao–Blackwellised average of P(z_i = 1 | g_i, x_i) over
the draws after burn-in; the map's prevalence is the posterior of the fraction of
its cells in the cancerous class (mean and 95 % interval over the draws of z); the
coupling is the prior correlation of the utilities u of two neighbouring cells,
ρ₁ = s² c_ℓ(1) / (s² + 1) (c_ℓ(1): the kernel's correlation at one pixel in the map's
centre; 0 without spatial structure, → 1 for large coherent regions).

Cost: per sweep two DCTs and O(n) work; 128 × 128 cells, 2 chains × 1000 sweeps ≈ 7 s
on one core (``benchmarks/bench_spatial.py``; ``workers=2`` runs the chains in two
processes).

Groups
------
Pooling the pixels of one cell is :mod:`brushmap.classify.groups`; a map with both is
refused by :func:`brushmap.classify.mapping.classify_file` (see there).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.fft import dctn, idctn
from scipy.special import expit, logit, ndtr, ndtri

__all__ = ["SpatialResult", "SpatialSettings", "heat_spectrum", "spatial_posterior"]

#: Prior bounds of the hyperparameters (see the module docstring).
#: ℓ ≥ 1 px: below one pixel the kernel is nearly white, and a white field's sd is not
#: identified (any s gives independent cells); the sampler froze in such states (large s,
#: classes fixed by the field) and lost up to 0.03 of AUC on maps without structure.
RANGE_MIN_PX = 1.0
SD_BOUNDS = (0.05, 20.0)
#: Start of the chain: a moderate field (measured: from s = 1 the chain needs ≈ 2000
#: sweeps to reach the s ≈ 4 of coherent maps; from s = 2 fewer, and flat maps leave it).
INIT_RANGE_PX, INIT_SD = 3.0, (1.0, 3.0)
#: Metropolis rounds over θ per sweep (cheap: O(n) each, no transform).
MH_ROUNDS = 3


@dataclass(frozen=True)
class SpatialSettings:
    """Sampler settings of :func:`spatial_posterior`.

    Parameters
    ----------
    sweeps : int
        Gibbs sweeps in all (≥ 50).
    burn : int
        Sweeps discarded (step-size adaptation happens there); < ``sweeps``.
    seed : int
        Seed of the sampler.
    chains : int
        Independent chains; they start from a weak and a strong field, and their split
        R-hat is reported.
    workers : int
        Processes running the chains (1: in turn, in this process).
    prevalence : float or None
        Fixed prior probability π of the cancerous class; None learns it.
    """

    sweeps: int = 1000
    burn: int = 400
    seed: int = 0
    chains: int = 2
    workers: int = 1
    prevalence: float | None = None

    def __post_init__(self) -> None:
        if self.sweeps < 50 or not 0 <= self.burn < self.sweeps:
            raise ValueError(
                f"sweeps = {self.sweeps}, burn = {self.burn}: need sweeps ≥ 50, 0 ≤ burn < sweeps"
            )
        if self.chains < 1:
            raise ValueError(f"chains = {self.chains}: need at least one chain")
        if self.prevalence is not None and not 0.0 < self.prevalence < 1.0:
            raise ValueError(f"--prevalence {self.prevalence!r}: expected a number in (0, 1)")


@dataclass(frozen=True)
class SpatialResult:
    """Posterior of the latent class field and of its parameters.

    ``posterior`` is P(cancer | all the map's evidence) per grid cell. The summaries are
    dicts with ``mean``, ``lo``, ``hi`` (95 % interval).
    """

    posterior: np.ndarray
    prevalence: dict
    prior_prevalence: dict
    range_px: dict
    sd: dict
    coupling: dict
    acceptance: dict
    seconds: float
    sweeps: int
    burn: int
    draws: dict = field(repr=False, default_factory=dict)
    rhat: dict = field(default_factory=dict)
    chains: int = 1

    def attrs(self) -> dict:
        """Flat NetCDF-friendly attributes of the learned parameters."""
        out = {"spatial_model": "probit latent field, diffusion-kernel prior (brushmap)"}
        for name, d in (
            ("prevalence", self.prevalence),
            ("prior_prevalence", self.prior_prevalence),
            ("spatial_range_px", self.range_px),
            ("spatial_sd", self.sd),
            ("spatial_coupling", self.coupling),
        ):
            out[name] = float(d["mean"])
            out[f"{name}_lo"] = float(d["lo"])
            out[f"{name}_hi"] = float(d["hi"])
        out["spatial_sweeps"] = int(self.sweeps)
        out["spatial_burn"] = int(self.burn)
        out["spatial_chains"] = int(self.chains)
        out["spatial_rhat_fraction"] = float(self.rhat.get("fraction", float("nan")))
        return out


def _laplacian_eigenvalues(ny: int, nx: int) -> np.ndarray:
    ky = 2.0 - 2.0 * np.cos(np.pi * np.arange(ny) / ny)
    kx = 2.0 - 2.0 * np.cos(np.pi * np.arange(nx) / nx)
    return ky[:, None] + kx[None, :]


def heat_spectrum(lam: np.ndarray, range_px: float) -> np.ndarray:
    """Eigenvalues of exp(−(ℓ²/2) L), scaled to a mean of 1 (mean marginal variance 1)."""
    c = np.exp(-(range_px**2) * 0.5 * (lam - lam.min()))
    return c / c.mean()


def _summary(x: np.ndarray) -> dict:
    x = np.asarray(x, dtype=np.float64)
    lo, hi = np.percentile(x, [2.5, 97.5])
    return {"mean": float(x.mean()), "lo": float(lo), "hi": float(hi)}


def _split_rhat(x: np.ndarray) -> float:
    """Split R-hat (Gelman et al. 2013, BDA3 §11.4) of chains × draws."""
    x = np.asarray(x, dtype=np.float64)
    m, n = x.shape
    h = n // 2
    if h < 2:
        return float("nan")
    parts = np.concatenate([x[:, :h], x[:, h : 2 * h]])
    w = parts.var(axis=1, ddof=1).mean()
    b = h * parts.mean(axis=1).var(ddof=1)
    if w == 0:
        return 1.0 if b == 0 else float("inf")
    return float(np.sqrt(((h - 1) / h * w + b / h) / w))


def _trunc_normal(mean: np.ndarray, positive: np.ndarray, v: np.ndarray) -> np.ndarray:
    """N(mean, 1) truncated to (0, ∞) where ``positive``, else (−∞, 0], by inversion of ``v``."""
    p0 = ndtr(-mean)
    q = np.where(positive, p0 + v * (1.0 - p0), v * p0)
    # far in a tail the inversion saturates: there the draw is the boundary (0) side
    q = np.clip(q, 1e-300, 1.0 - 1e-16)
    u = mean + ndtri(q)
    return np.where(positive, np.maximum(u, 0.0), np.minimum(u, 0.0))


def _centre_correlation(lam: np.ndarray, c: np.ndarray) -> float:
    """Correlation of the kernel between the centre cell and its right (or lower) neighbour."""
    ny, nx = lam.shape
    delta = np.zeros((ny, nx))
    iy, ix = ny // 2, max(nx // 2 - (1 if nx > 1 else 0), 0)
    delta[iy, ix] = 1.0
    col = idctn(c * dctn(delta, norm="ortho"), norm="ortho")
    if nx > 1:
        return float(col[iy, ix + 1] / col[iy, ix])
    if ny > 1:
        return float(col[min(iy + 1, ny - 1), ix] / col[iy, ix]) if iy + 1 < ny else 0.0
    return 0.0


def _chain(
    L: np.ndarray,
    lam: np.ndarray,
    settings: SpatialSettings,
    seed: np.random.SeedSequence,
    pi0: float,
    sd0: float,
    exist: np.ndarray,
) -> dict:
    """One Gibbs chain (module docstring); returns its sums and draws after burn-in."""
    ny, nx = L.shape
    n = ny * nx
    rng = np.random.default_rng(seed)
    e0 = np.zeros((ny, nx))
    e0[0, 0] = math.sqrt(n)  # orthonormal DCT of the constant field 1
    fixed_pi = settings.prevalence
    lo = np.array([-9.0, math.log(RANGE_MIN_PX), math.log(SD_BOUNDS[0])])
    hi = np.array([9.0, math.log(max(ny, nx, 2)), math.log(SD_BOUNDS[1])])
    th = np.array([logit(pi0), math.log(INIT_RANGE_PX), math.log(sd0)])
    free = [0, 1, 2] if fixed_pi is None else [1, 2]
    if fixed_pi is not None:
        th[0] = logit(fixed_pi)
    cache: dict[float, np.ndarray] = {}

    def spectrum(log_ell: float) -> np.ndarray:
        c = cache.get(log_ell)
        if c is None:
            if len(cache) > 8:
                cache.clear()
            c = cache[log_ell] = heat_spectrum(lam, math.exp(log_ell))
        return c

    def parts(t: np.ndarray) -> tuple[float, np.ndarray]:
        s2 = math.exp(2 * t[2])
        mu = float(ndtri(expit(t[0]))) * math.sqrt(1.0 + s2)
        return mu, s2 * spectrum(float(t[1]))

    def log_post(t: np.ndarray, uh: np.ndarray, uh2: np.ndarray) -> float:
        if np.any(t < lo) or np.any(t > hi):
            return -math.inf
        mu, C = parts(t)
        V = C + 1.0
        r0 = uh[0, 0] - mu * e0[0, 0]
        q = np.sum(uh2 / V) - uh2[0, 0] / V[0, 0] + r0 * r0 / V[0, 0]
        p = expit(t[0])
        # flat prior on π (Jacobian of the logit), log-uniform on ℓ and s
        return -0.5 * float(np.sum(np.log(V))) - 0.5 * float(q) + math.log(p * (1 - p))

    mu, C = parts(th)
    g = np.full((ny, nx), mu)
    step = np.array([0.15, 0.15, 0.15, 0.05])
    n_acc = np.zeros(4)
    n_try = 0
    keep = settings.sweeps - settings.burn
    post_sum = np.zeros((ny, nx))
    draws = {k: np.empty(keep) for k in ("fraction", "pi", "range_px", "sd")}
    acc_total = np.zeros(4)
    pz = ndtr(g)
    for t in range(settings.sweeps):
        w = pz * L
        z = rng.random((ny, nx)) * (w + 1.0 - pz) < w
        u = _trunc_normal(g, z, rng.random((ny, nx)))
        uh = dctn(u, norm="ortho")
        uh2 = uh * uh
        cur = log_post(th, uh, uh2)
        for _ in range(MH_ROUNDS):
            for k in free:
                prop = th.copy()
                prop[k] += step[k] * rng.standard_normal()
                new = log_post(prop, uh, uh2)
                if math.log(rng.random()) < new - cur:
                    th, cur = prop, new
                    n_acc[k] += 1
                    if t >= settings.burn:
                        acc_total[k] += 1
            n_try += 1
        # joint move of s and the utilities (parameter expansion, Liu & Wu 1999): u → a u,
        # a = √((1 + s'²)/(1 + s²)), keeps every sign (so z) and moves along the ridge of s
        # and the scale of u, which the collapsed update alone crosses in thousands of sweeps
        prop = th.copy()
        prop[2] += step[3] * rng.standard_normal()
        a = math.sqrt((1.0 + math.exp(2 * prop[2])) / (1.0 + math.exp(2 * th[2])))
        new = log_post(prop, a * uh, a * a * uh2) + n * math.log(a)
        if math.log(rng.random()) < new - cur:
            th, uh, uh2 = prop, a * uh, a * a * uh2
            cur = new - n * math.log(a)
            n_acc[3] += MH_ROUNDS
        mu, C = parts(th)
        shrink = C / (C + 1.0)
        rh = uh - mu * e0
        gh = mu * e0 + shrink * rh + np.sqrt(shrink) * rng.standard_normal((ny, nx))
        g = idctn(gh, norm="ortho")
        pz = ndtr(g)
        if t < settings.burn and n_try >= 25 * MH_ROUNDS:
            step *= np.exp(n_acc / n_try - 0.35)
            n_acc[:] = 0
            n_try = 0
        if t >= settings.burn:
            j = t - settings.burn
            w = pz * L
            post_sum += w / (w + 1.0 - pz)
            draws["fraction"][j] = z[exist].mean()
            draws["pi"][j] = expit(th[0])
            draws["range_px"][j] = math.exp(th[1])
            draws["sd"][j] = math.exp(th[2])
    return {"post_sum": post_sum, "draws": draws, "acc_total": acc_total}


def _chain_star(a: tuple) -> dict:
    return _chain(*a)


def spatial_posterior(
    log_lr: np.ndarray,
    evidence: np.ndarray | None = None,
    settings: SpatialSettings | None = None,
    *,
    cells: np.ndarray | None = None,
) -> SpatialResult:
    """Posterior of the latent class field of a map (module docstring).

    Parameters
    ----------
    log_lr : ndarray (ny, nx)
        Per-cell log likelihood ratio log Λ; non-finite values carry no evidence.
    evidence : ndarray of bool (ny, nx), optional
        Cells whose log Λ counts (default: the finite ones).
    settings : SpatialSettings
        Sweeps, burn-in, seed, fixed prevalence.
    cells : ndarray of bool (ny, nx), optional
        Grid positions that hold a cell (default: all); the map's prevalence is the
        fraction of cancerous cells among them (a table's grid may have holes).

    Raises
    ------
    ValueError
        Not a 2-D grid, or no cell with evidence.
    """
    settings = settings or SpatialSettings()
    t0 = time.perf_counter()
    lr = np.asarray(log_lr, dtype=np.float64)
    if lr.ndim != 2 or lr.size == 0:
        raise ValueError(f"spatial model: expected a non-empty (y, x) grid, got shape {lr.shape}")
    ev = np.isfinite(lr) if evidence is None else (np.asarray(evidence, bool) & np.isfinite(lr))
    if not ev.any():
        raise ValueError(
            "spatial model: no cell has evidence (every one is missing or outside the "
            "classifier's training domain); there is nothing to pool"
        )
    ny, nx = lr.shape
    exist = np.ones((ny, nx), bool) if cells is None else np.asarray(cells, bool)
    L = np.where(ev, np.exp(np.clip(lr, -50.0, 50.0)), 1.0)
    lam = _laplacian_eigenvalues(ny, nx)
    # start: prevalence from the evidence alone; chains start from a weak and a strong field
    lam_e = L[ev]
    pi0 = 0.5
    for _ in range(200):
        pi0 = float(np.mean(pi0 * lam_e / (pi0 * lam_e + 1 - pi0)))
    if settings.prevalence is not None:
        pi0 = settings.prevalence
    pi0 = float(np.clip(pi0, 0.02, 0.98))
    seeds = np.random.SeedSequence([int(settings.seed), 0x5A7]).spawn(settings.chains)
    inits = [INIT_SD[c % len(INIT_SD)] for c in range(settings.chains)]
    args = [(L, lam, settings, seeds[c], pi0, inits[c], exist) for c in range(settings.chains)]
    workers = min(settings.chains, settings.workers or 1)
    if workers <= 1:
        chains = [_chain(*a) for a in args]
    else:
        # one process per chain (threads do not help: a sweep is many small NumPy calls,
        # and two threads on 128 × 128 took 9.3 s against 2 × 3.4 s in turn)
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx) as ex:
            chains = list(ex.map(_chain_star, args))
    keep = settings.sweeps - settings.burn
    draws = {k: np.concatenate([c["draws"][k] for c in chains]) for k in chains[0]["draws"]}
    post_sum = sum(c["post_sum"] for c in chains)
    acc_total = sum(c["acc_total"] for c in chains)[:3]
    rhat = {
        k: _split_rhat(np.stack([c["draws"][k] for c in chains]))
        for k in ("fraction", "pi", "range_px", "sd")
    }
    keep_all = keep * settings.chains
    # coupling on a thinned set of draws (two DCTs each)
    idx = np.unique(np.linspace(0, keep_all - 1, min(keep_all, 60)).astype(int))
    rho = np.array(
        [
            draws["sd"][i] ** 2
            * _centre_correlation(lam, heat_spectrum(lam, draws["range_px"][i]))
            / (draws["sd"][i] ** 2 + 1.0)
            for i in idx
        ]
    )
    return SpatialResult(
        posterior=post_sum / keep_all,
        prevalence=_summary(draws["fraction"]),
        prior_prevalence=_summary(draws["pi"]),
        range_px=_summary(draws["range_px"]),
        sd=_summary(draws["sd"]),
        coupling=_summary(rho),
        acceptance={
            name: float(acc_total[k] / (keep_all * MH_ROUNDS))
            for k, name in enumerate(("prior_prevalence", "range_px", "sd"))
        },
        seconds=time.perf_counter() - t0,
        sweeps=settings.sweeps,
        burn=settings.burn,
        draws={**draws, "coupling": rho},
        rhat=rhat,
        chains=settings.chains,
    )
