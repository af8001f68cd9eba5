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

Sampler (Decision, issue 21 fourth session)
-------------------------------------------
The field and θ are drawn *jointly* by the no-U-turn sampler (NUTS; Hoffman & Gelman 2014,
*JMLR* 15:1593; nutpie's implementation, with its diagonal mass-matrix adaptation) on the
non-centred coordinates (w, θ): the whitened field w = (s² C_ℓ)^−½ (g − μ1) ~ N(0, I), so
g = μ1 + s IDCT(√c_ℓ ⊙ w) (the 2-D orthonormal DCT-II diagonalises L with Neumann
boundaries; Strang 1999, *SIAM Review* 41:135), with z and u summed out:
log p(x | g) = Σ log(Φ(−g_i) + Φ(g_i) Λ_i). log ℓ and log s enter through a scaled logit
of their bounds, π through its logit (each with its Jacobian: the priors above). The
gradient is analytic (one DCT and one inverse DCT per evaluation;
:class:`_FieldDensity`, tested against finite differences).

Why (measured): the Gibbs sampler this replaces (Albert–Chib classes and utilities, a
centred, a parameter-expansion, a non-centred and a surrogate-data move of θ, elliptical
slice steps of the field; ``git show be75c5e:brushmap/classify/spatial.py``) moved the
field's region boundaries only by local, random steps, and ℓ and the map's fraction follow
the boundaries: on the cervical 64 × 64 map of ``benchmarks/bench_spatial.py --study
sampler`` it ended at the 4000-sweep cap with R-hat 1.146 and bulk ESS 23 for ℓ,
and no variant of its constants did better (three sessions, ``docs/spatial.md``). NUTS
moves the whole field along the gradient of the evidence together with θ: on the same map
at its defaults it converged (run on to 2151 iterations per chain; R-hat ≤ 1.009 and bulk
ESS ≥ 411 on every hyperparameter, 31 leapfrog steps a draw) in 159 s, against the Gibbs
sampler's 185 s to its cap, unconverged (one run of both; ``docs/spatial.md``, fourth
session).

Convergence (Decision): at least 4 chains (default 4), half starting from a weak field
(s = 1) and half from a strong one (s = 3). ``sweeps`` counts NUTS iterations per chain,
the first ``burn`` of them warm-up (step size and mass matrix adapt there). After the first
run the rank-normalised split R-hat and bulk ESS (Vehtari et al. 2021, as ArviZ computes
them: :func:`rhat_ess`) of every learned hyperparameter — the map's fraction, π, ℓ and s —
are checked against R-hat ≤ 1.01 and ESS ≥ 400; while one misses, every chain runs on
from its last point — a new segment with a warm-up of its own (half the first: it starts
from a posterior draw, but nutpie adapts afresh) whose draws are appended — by at least as
many draws again, or by the ESS shortfall × 1.2, until ``burn`` + the draws kept reach
``max_sweeps`` (default 4 × ``sweeps``); the result's ``sweeps`` is that run length and its
``burn`` the warm-up iterations of all segments. (Rerunning each chain longer from its
start repeats its draws bit for bit — nutpie's draws for a seed and warm-up do not depend
on the number of draws — but costs the first run again: at 128 × 128 the reruns took
1000 + 2474 + 4000 iterations per chain where segments of the same lengths take
1000 + 1674 + 1726.)
A run that ends at the cap unconverged names its quantities
(:attr:`SpatialResult.unconverged`, :meth:`SpatialResult.warning`; the CLI warns); the
warning also counts divergent transitions, if any. The diagnostics are written as
attributes ``rhat_max``, ``ess_bulk_min``, per quantity, and ``spatial_divergences``.

The map-level index is the Rao–Blackwellised average of P(z_i = 1 | g_i, x_i) over the
draws after warm-up; the map's prevalence is the posterior of the fraction of its cells
in the cancerous class (a z drawn given each draw's g: mean and 95 % interval); the
coupling is the prior correlation of the utilities u of two neighbouring cells,
ρ₁ = s² c_ℓ(1) / (s² + 1) (c_ℓ(1): the kernel's correlation at one pixel in the map's
centre; 0 without spatial structure, → 1 for large coherent regions).

Reproducibility: each chain has its own seed (spawned from ``seed``) for nutpie and for
the fraction's z; the run length depends only on the draws, so a seed gives the same
result bit for bit in one process or several (``workers``; tested).

Cost: per NUTS iteration 2^depth − 1 evaluations of the density and its gradient (31 on
the cervical maps), each one DCT, one inverse DCT, one Φ and one exponential per cell:
0.31 ms at 64 × 64 and 0.84 ms at 128 × 128 (one run each). nutpie calls the Python
density under the GIL, so chains run one after another in a process (``workers`` spreads
them over processes).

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
from scipy.fft import dctn, idctn, next_fast_len
from scipy.special import expit, log_expit, logit, ndtr, ndtri, ndtri_exp
from scipy.stats import rankdata

__all__ = ["SpatialResult", "SpatialSettings", "heat_spectrum", "rhat_ess", "spatial_posterior"]

#: Prior bounds of the hyperparameters (see the module docstring).
#: ℓ ≥ 1 px: below one pixel the kernel is nearly white, and a white field's sd is not
#: identified (any s gives independent cells); the sampler froze in such states (large s,
#: classes fixed by the field) and lost up to 0.03 of AUC on maps without structure.
RANGE_MIN_PX = 1.0
SD_BOUNDS = (0.05, 20.0)
#: Start of the chains: a moderate range and, in turn, a weak and a strong field.
INIT_RANGE_PX, INIT_SD = 3.0, (1.0, 3.0)
_SQRT_2PI = math.sqrt(2.0 * math.pi)
_LOG_SQRT_2PI = math.log(_SQRT_2PI)
#: The hyperparameters whose draws are kept and checked, and their names in the output
#: attributes (``prevalence`` is the fraction of the map's cells, ``prior_prevalence`` π).
DRAWN = ("fraction", "pi", "range_px", "sd")
DISPLAY = {
    "fraction": "prevalence",
    "pi": "prior_prevalence",
    "range_px": "spatial_range_px",
    "sd": "spatial_sd",
}


@dataclass(frozen=True)
class SpatialSettings:
    """Sampler settings of :func:`spatial_posterior`.

    Parameters
    ----------
    sweeps : int
        NUTS iterations ("sweeps") per chain of the first run, warm-up included (≥ 50).
    burn : int
        Warm-up iterations (step size and mass matrix adapt there; not kept); < ``sweeps``.
    seed : int
        Seed of the sampler (every random step draws from it; a seed gives the same
        result bit for bit, whatever ``workers``).
    chains : int
        Independent chains (≥ 1; 4 by default); they start from a weak and a strong
        field in turn.
    workers : int
        Processes running the chains (1: in turn, in this process).
    prevalence : float or None
        Fixed prior probability π of the cancerous class; None learns it.
    max_sweeps : int or None
        Cap of the adaptive run length per chain (default 4 × ``sweeps``): while a
        hyperparameter misses ``rhat_target`` or ``ess_target`` the chains run on.
    rhat_target, ess_target : float
        Convergence targets on every learned hyperparameter: rank-normalised split R-hat
        ≤ 1.01 and bulk ESS ≥ 400 (over all chains) by default.
    target_accept : float
        NUTS's target acceptance (nutpie's default 0.8, with which the figures of
        ``docs/spatial.md`` were measured). Where a run reports divergent transitions,
        0.9 removed them on the maps tried (smaller steps; measured on two 12 × 12 prior
        maps with 12 and 20 divergences at 0.8: none, and both converged sooner).
    """

    sweeps: int = 1000
    burn: int = 400
    seed: int = 0
    chains: int = 4
    workers: int = 1
    prevalence: float | None = None
    max_sweeps: int | None = None
    rhat_target: float = 1.01
    ess_target: float = 400.0
    target_accept: float = 0.8

    def __post_init__(self) -> None:
        if self.sweeps < 50 or not 0 <= self.burn < self.sweeps:
            raise ValueError(
                f"sweeps = {self.sweeps}, burn = {self.burn}: need sweeps ≥ 50, 0 ≤ burn < sweeps"
            )
        if self.chains < 1:
            raise ValueError(f"chains = {self.chains}: need at least one chain")
        if self.max_sweeps is not None and self.max_sweeps < self.sweeps:
            raise ValueError(
                f"max_sweeps = {self.max_sweeps}: the cap must be at least sweeps = {self.sweeps}"
            )
        if not self.rhat_target > 1.0 or not self.ess_target > 0:
            raise ValueError(
                f"rhat_target = {self.rhat_target}, ess_target = {self.ess_target}: "
                "need rhat_target > 1 and ess_target > 0"
            )
        if not 0.5 <= self.target_accept < 1.0:
            raise ValueError(f"target_accept = {self.target_accept}: expected a number in [0.5, 1)")
        if self.prevalence is not None and not 0.0 < self.prevalence < 1.0:
            raise ValueError(f"prevalence {self.prevalence!r}: expected a number in (0, 1)")

    @property
    def cap(self) -> int:
        """Largest number of sweeps per chain."""
        return self.max_sweeps if self.max_sweeps is not None else 4 * self.sweeps


@dataclass(frozen=True)
class SpatialResult:
    """Posterior of the latent class field and of its parameters.

    ``posterior`` is P(cancer | all the map's evidence) per grid cell. The summaries are
    dicts with ``mean``, ``lo``, ``hi`` (95 % interval). ``rhat`` and ``ess`` hold the
    rank-normalised split R-hat and bulk ESS of every learned hyperparameter (keys of
    ``DRAWN``); ``unconverged`` names (as in :meth:`attrs`) those that missed the targets
    when the run length reached its cap; ``sweeps`` is the run length per chain.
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
    ess: dict = field(default_factory=dict)
    unconverged: tuple = ()
    divergences: int = 0

    @property
    def rhat_max(self) -> float:
        """Largest R-hat over the learned hyperparameters."""
        return float(max(self.rhat.values())) if self.rhat else float("nan")

    @property
    def ess_bulk_min(self) -> float:
        """Smallest bulk ESS over the learned hyperparameters."""
        return float(min(self.ess.values())) if self.ess else float("nan")

    def warning(self) -> str | None:
        """One line naming the hyperparameters that did not converge (and counting any
        divergent transitions), or None."""
        parts = []
        if self.unconverged:
            inv = {v: k for k, v in DISPLAY.items()}
            worst = ", ".join(
                f"{n} (R-hat {self.rhat[inv[n]]:.3f}, ESS {self.ess[inv[n]]:.0f})"
                for n in self.unconverged
            )
            parts.append(
                f"the map-level sampler did not converge in {self.sweeps} sweeps x "
                f"{self.chains} chains: {worst}; their intervals are unreliable (rerun with "
                "a larger max_sweeps)"
            )
        if self.divergences:
            parts.append(
                f"{self.divergences} divergent NUTS transitions after warm-up: the map-level "
                "posterior may be biased (rerun with a higher target_accept, e.g. 0.9)"
            )
        return "; ".join(parts) if parts else None

    def attrs(self) -> dict:
        """Flat NetCDF-friendly attributes of the learned parameters and the diagnostics."""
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
        out["rhat_max"] = self.rhat_max
        out["ess_bulk_min"] = self.ess_bulk_min
        for k in self.rhat:
            out[f"rhat_{DISPLAY[k]}"] = float(self.rhat[k])
            out[f"ess_bulk_{DISPLAY[k]}"] = float(self.ess[k])
        out["spatial_divergences"] = int(self.divergences)
        out["spatial_converged"] = int(not self.unconverged)
        if self.unconverged:
            out["spatial_unconverged"] = " ".join(self.unconverged)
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


def _autocov(x: np.ndarray) -> np.ndarray:
    """Biased autocovariance of every row of x (m, n) by FFT (ArviZ's ``_autocov``)."""
    n = x.shape[-1]
    m = next_fast_len(2 * n)
    c = x - x.mean(axis=-1, keepdims=True)
    f = np.fft.rfft(c, n=m, axis=-1)
    return np.fft.irfft(f * np.conjugate(f), n=m, axis=-1)[..., :n] / n


def _split(x: np.ndarray) -> np.ndarray:
    h = x.shape[1] // 2
    return np.vstack((x[:, :h], x[:, x.shape[1] - h :]))


def _z_scale(x: np.ndarray) -> np.ndarray:
    r = rankdata(x, method="average").reshape(x.shape)
    return ndtri((r - 0.375) / (x.size + 0.25))


def _rhat_plain(x: np.ndarray) -> float:
    n = x.shape[1]
    b = n * np.var(x.mean(axis=1), ddof=1)
    w = np.mean(np.var(x, axis=1, ddof=1))
    return float(np.sqrt((b / w + n - 1) / n))


def _ess_plain(x: np.ndarray) -> float:
    """ESS of x (m, n) with Geyer's initial monotone sequence (ArviZ's ``_ess``)."""
    m, n = x.shape
    acov = _autocov(x)
    mean_var = np.mean(acov[:, 0]) * n / (n - 1.0)
    var_plus = mean_var * (n - 1.0) / n
    if m > 1:
        var_plus += np.var(x.mean(axis=1), ddof=1)
    rho_bar = acov.mean(axis=0)
    rho = np.zeros(n)
    even, odd = 1.0, 1.0 - (mean_var - rho_bar[1]) / var_plus
    rho[0], rho[1] = even, odd
    t = 1
    while t < n - 3 and even + odd > 0.0:
        even = 1.0 - (mean_var - rho_bar[t + 1]) / var_plus
        odd = 1.0 - (mean_var - rho_bar[t + 2]) / var_plus
        if even + odd >= 0:
            rho[t + 1], rho[t + 2] = even, odd
        t += 2
    max_t = t - 2
    if even > 0:
        rho[max_t + 1] = even
    t = 1
    while t <= max_t - 2:
        if rho[t + 1] + rho[t + 2] > rho[t - 1] + rho[t]:
            rho[t + 1] = rho[t + 2] = (rho[t - 1] + rho[t]) / 2.0
        t += 2
    tau = -1.0 + 2.0 * np.sum(rho[: max_t + 1]) + np.sum(rho[max_t + 1 : max_t + 2])
    size = m * n
    return float(size / max(tau, 1.0 / np.log10(size)))


def rhat_ess(x: np.ndarray) -> tuple[float, float]:
    """Rank-normalised split R-hat (larger of bulk and tail) and bulk ESS of x (chains, draws).

    The definitions of Vehtari, Gelman, Simpson, Carpenter & Bürkner (2021), *Bayesian
    Analysis* 16:667, as ArviZ implements them (``az.rhat``, ``az.ess(method="bulk")``;
    tested equal). (Classify does not import :mod:`brushmap.inference`, whose batched
    version serves thousands of cells; here there are four quantities, and ArviZ's import
    alone costs ≈ 3 s.) Decision: a quantity constant over every draw of every chain (a
    map whose classes the evidence fixes) has R-hat 1 and ESS = all draws; constant within
    each chain but not across chains, R-hat ∞ and ESS 0.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.shape[1] < 4:
        return float("nan"), float("nan")
    if np.ptp(x) == 0:
        return 1.0, float(x.size)
    xs = _split(x)
    if np.all(np.ptp(xs, axis=1) == 0):
        return float("inf"), 0.0
    z = _z_scale(xs)
    zt = _z_scale(_split(np.abs(x - np.median(x))))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = max(_rhat_plain(z), _rhat_plain(zt))
    return (float("inf") if not np.isfinite(r) else r), _ess_plain(z)


def _dct_matrix(n: int) -> np.ndarray:
    """The n × n orthonormal DCT-II matrix: ``D @ a`` is ``scipy.fft.dct(a, norm="ortho")``."""
    k = np.arange(n)[:, None]
    d = math.sqrt(2.0 / n) * np.cos(math.pi * k * (2 * np.arange(n)[None, :] + 1) / (2 * n))
    d[0] *= math.sqrt(0.5)
    return d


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


class _FieldDensity:
    """log p(w, θ | x) and its gradient in the sampler's unconstrained coordinates.

    Coordinates (module docstring, *Sampler*): the whitened field w (n values, prior
    N(0, I)), then a_ℓ, a_s with log ℓ = lo + (hi − lo) expit(a) (and the same for log s:
    the log-uniform priors inside their bounds, with the Jacobian), then b = logit π (π ~
    U(0, 1), with the Jacobian) unless π is fixed. The field is g = μ1 + s C_ℓ^½ w, with
    C_ℓ^½ w = IDCT(√c_ℓ ⊙ w), μ = Φ⁻¹(π) √(1 + s²); z and u are summed out:
    log p(x | g) = Σ log(Φ(−g_i) + Φ(g_i) Λ_i).
    """

    def __init__(self, L: np.ndarray, fixed_pi: float | None) -> None:
        ny, nx = L.shape
        self.shape, self.n = (ny, nx), ny * nx
        self.L = L
        self.lam0 = _laplacian_eigenvalues(ny, nx)
        self.lam0 = self.lam0 - self.lam0.min()
        self.lo = np.array([math.log(RANGE_MIN_PX), math.log(SD_BOUNDS[0])])
        self.hi = np.array([max(math.log(max(ny, nx, 2)), 1e-9), math.log(SD_BOUNDS[1])])
        self.span = self.hi - self.lo
        self._log_span = float(np.log(self.span).sum())
        self.fixed_pi = fixed_pi
        # small grids: the orthonormal DCT-II as two dense matrices (measured, one run:
        # 2.3 against 12 µs at 16 × 16, 22 against 33 µs at 64 × 64, 915 against 110 µs
        # at 128 × 128 for scipy.fft.dctn)
        self._mats = (_dct_matrix(ny), _dct_matrix(nx)) if max(ny, nx) <= 64 else None
        self.ndim = self.n + (2 if fixed_pi is not None else 3)
        below = L < 1.0
        # log(Λ + Φ(−g)(1 − Λ)) where Λ < 1, log(1 + Φ(g)(Λ − 1)) elsewhere: one Φ per
        # cell and a sum of two positive terms (no cancellation)
        self._sign = np.where(below, -1.0, 1.0)
        self._base = np.where(below, L, 1.0)
        self._coef = np.abs(L - 1.0)

    def dct(self, a: np.ndarray) -> np.ndarray:
        """2-D orthonormal DCT-II (``scipy.fft.dctn(a, norm="ortho")``)."""
        if self._mats is None:
            return dctn(a, norm="ortho")
        dy, dx = self._mats
        return dy @ a @ dx.T

    def idct(self, a: np.ndarray) -> np.ndarray:
        """Its inverse (``scipy.fft.idctn(a, norm="ortho")``)."""
        if self._mats is None:
            return idctn(a, norm="ortho")
        dy, dx = self._mats
        return dy.T @ a @ dx

    def theta(self, x: np.ndarray) -> tuple[float, float, float, float, float]:
        """(ℓ, s, π, Φ⁻¹(π), π(1 − π)) at the point x; Φ⁻¹(π) from log π (no rounding of π to 1)."""
        n = self.n
        q = expit(x[n : n + 2])
        log_ell, log_s = self.lo + self.span * q
        if self.fixed_pi is None:
            b = float(x[n + 2])
            zq = float(ndtri_exp(log_expit(b))) if b < 0 else -float(ndtri_exp(log_expit(-b)))
            pi, pq = float(expit(b)), float(expit(b) * expit(-b))
        else:
            pi = self.fixed_pi
            zq, pq = float(ndtri(pi)), pi * (1.0 - pi)
        return math.exp(log_ell), math.exp(log_s), pi, zq, pq

    def _spectrum(self, ell: float) -> tuple[np.ndarray, np.ndarray]:
        """(√c_ℓ, e^−(ℓ²/2)λ unnormalised) of :func:`heat_spectrum`."""
        e = np.exp(-0.5 * ell * ell * self.lam0)
        return np.sqrt(e / e.mean()), e

    def field(self, x: np.ndarray) -> np.ndarray:
        """g at the point x."""
        ell, s, _, zq, _ = self.theta(x)
        sqc, _ = self._spectrum(ell)
        w = x[: self.n].reshape(self.shape)
        return zq * math.sqrt(1.0 + s * s) + s * self.idct(sqc * w)

    def logp(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """(log density up to a constant, its gradient) at x."""
        n = self.n
        w = x[:n].reshape(self.shape)
        a = x[n : n + 2]
        q = expit(a)
        ell, s, pi, zq, pq = self.theta(x)
        sqc, e = self._spectrum(ell)
        root = math.sqrt(1.0 + s * s)
        cw = sqc * w
        g = zq * root + s * self.idct(cw)
        den = self._base + ndtr(self._sign * g) * self._coef
        ll = float(np.log(den).sum())
        r = self._sign * self._coef * np.exp(-0.5 * g * g) / (_SQRT_2PI * den)  # d ll / d g
        rh = self.dct(r)
        R = float(r.sum())
        grad = np.empty(self.ndim)
        grad[:n] = (s * sqc * rh - w).ravel()
        # d log √c_ℓ / d log ℓ = −(ℓ²/2)(λ − ⟨λ⟩_c): the normalisation to a mean of 1
        ell2 = ell * ell
        dlogsqc = -0.5 * ell2 * (self.lam0 - float((self.lam0 * e).sum() / e.sum()))
        d_log_ell = s * float((rh * dlogsqc * cw).sum())
        d_log_s = s * (float((rh * cw).sum()) + R * zq * s / root)
        dq = q * (1.0 - q)
        grad[n] = d_log_ell * self.span[0] * dq[0] + (1.0 - 2.0 * q[0])
        grad[n + 1] = d_log_s * self.span[1] * dq[1] + (1.0 - 2.0 * q[1])
        # log Jacobian of the bounded coordinates, log(span q (1 − q)), without rounding q
        log_jac = self._log_span + float((log_expit(a) + log_expit(-a)).sum())
        lp = ll - 0.5 * float(np.dot(x[:n], x[:n])) + log_jac
        if self.fixed_pi is None:
            b = float(x[n + 2])
            log_pq = float(log_expit(b) + log_expit(-b))
            # dμ/db = √(1 + s²) π(1 − π) / φ(Φ⁻¹(π)), in logs (both underflow far out)
            dmu_db = root * math.exp(log_pq + 0.5 * zq * zq + _LOG_SQRT_2PI)
            grad[n + 2] = R * dmu_db + (1.0 - 2.0 * pi)
            lp += log_pq
        return lp, grad

    def start(self, pi0: float, sd0: float, rng: np.random.Generator) -> np.ndarray:
        """A chain's first point: about ℓ = 3 px (inside the bounds), s = sd0, π = pi0; w small."""
        x = np.empty(self.ndim)
        x[: self.n] = 0.1 * rng.standard_normal(self.n)
        qq = (np.log([INIT_RANGE_PX, sd0]) - self.lo) / self.span
        x[self.n : self.n + 2] = logit(np.clip(qq, 0.05, 0.95))
        if self.fixed_pi is None:
            x[self.n + 2] = logit(pi0)
        # jittered: nutpie refuses a first point with an exactly zero gradient component
        # (flat evidence at π0 = 0.5 gives one)
        x[self.n :] += 0.05 * rng.standard_normal(self.ndim - self.n)
        return x


def _chain(args: tuple) -> dict:
    """One segment of one chain: NUTS (nutpie) of :class:`_FieldDensity` from ``x0``,
    ``tune`` warm-up iterations and ``draws`` kept.

    The draws of (π, ℓ, s), of the map's fraction (z drawn given g from the segment's own
    generator), the sum over the kept draws of P(z_i = 1 | g_i, x_i) and the last point
    (where the next segment starts). nutpie calls the expansion once per iteration, warm-up
    first (checked: a run whose count differs is an error, not a silent mix of warm-up and
    draws). Segment k of a chain draws from seeds derived from the chain's ``seq`` and k.
    """
    import nutpie
    from nutpie.compiled_pyfunc import from_pyfunc

    dens, seq, x0, tune, draws, exist, segment, target_accept = args
    # seeds of this segment, derived without spawning (``seq`` is reused by every segment)
    nut_seed = int(
        np.random.SeedSequence(seq.entropy, spawn_key=(*seq.spawn_key, 2, segment)).generate_state(
            1, np.uint32
        )[0]
    )
    rng = np.random.default_rng(
        np.random.SeedSequence(seq.entropy, spawn_key=(*seq.spawn_key, 1, segment))
    )
    state = {"calls": 0, "post_sum": np.zeros(dens.shape), "last": x0}
    names = ("pi", "range_px", "sd", "fraction")

    def make_logp():
        def logp(x, **_):
            return dens.logp(x)

        return logp

    def make_expand(seed1, seed2, chain):
        def expand(x, **_):
            state["calls"] += 1
            state["last"] = np.array(x, dtype=np.float64)
            ell, s, pi, _, _ = dens.theta(x)
            frac = 0.0
            if state["calls"] > tune:
                g = dens.field(x)
                wv = ndtr(g) * dens.L
                p = wv / (wv + ndtr(-g))
                state["post_sum"] += p
                frac = float((rng.random(dens.shape) < p)[exist].mean())
            vals = (pi, ell, s, frac)
            return {k: np.asarray(v, dtype=np.float64) for k, v in zip(names, vals, strict=True)}

        return expand

    model = from_pyfunc(
        dens.ndim,
        make_logp,
        make_expand,
        [np.dtype("float64")] * 4,
        [()] * 4,
        list(names),
        make_initial_point_fn=lambda _seed: x0,
    )
    tr = nutpie.sample(
        model,
        draws=draws,
        tune=tune,
        chains=1,
        cores=1,
        seed=nut_seed,
        progress_bar=False,
        save_warmup=False,
        target_accept=target_accept,
    )
    if state["calls"] != tune + draws:
        raise RuntimeError(
            f"spatial model: nutpie expanded {state['calls']} points, expected {tune + draws} "
            "(warm-up + draws); the map-level index would mix warm-up into the posterior"
        )
    post = tr.posterior
    ss = tr.sample_stats
    return {
        "draws": {k: post[k].values[0].astype(np.float64) for k in names},
        "post_sum": state["post_sum"],
        "last": state["last"],
        "divergences": int(ss["diverging"].values.sum()),
        "accept": float(ss["mean_tree_accept"].values.mean()),
        "steps": float(ss["n_steps"].values.mean()),
    }


def _diagnose(runs: list[dict], fixed_pi) -> dict[str, tuple[float, float]]:
    """(R-hat, bulk ESS) of every learned hyperparameter over the chains' draws."""
    out = {}
    for k in DRAWN:
        if k == "pi" and fixed_pi is not None:
            continue
        out[k] = rhat_ess(np.stack([r["draws"][k] for r in runs]))
    return out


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
        Sweeps, burn-in, cap, chains, seed, fixed prevalence, convergence targets.
    cells : ndarray of bool (ny, nx), optional
        Grid positions that hold a cell (default: all); the map's prevalence is the
        fraction of cancerous cells among them (a table's grid may have holes).

    Returns
    -------
    SpatialResult
        With ``rhat``/``ess`` per hyperparameter, ``rhat_max``, ``ess_bulk_min`` and
        ``unconverged`` (the quantities that missed the targets at the cap).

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
    # start: prevalence from the evidence alone; chains start from weak and strong fields
    lam_e = L[ev]
    pi0 = 0.5
    for _ in range(200):
        pi0 = float(np.mean(pi0 * lam_e / (pi0 * lam_e + 1 - pi0)))
    pi0 = float(np.clip(pi0, 0.02, 0.98))
    fixed = settings.prevalence
    dens = _FieldDensity(L, fixed)
    seeds = np.random.SeedSequence([int(settings.seed), 0x5A7]).spawn(settings.chains)
    starts = [
        dens.start(pi0, INIT_SD[c % len(INIT_SD)], np.random.default_rng(seeds[c].spawn(1)[0]))
        for c in range(settings.chains)
    ]
    workers = min(settings.chains, settings.workers or 1)
    pool = None
    if workers > 1:
        # one process per chain (threads do not help: nutpie calls the Python density
        # under the GIL; measured on the cervical 64² map, 4 chains in one call on 2
        # threads took 74 s against 53 s in turn on one)
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        pool = ProcessPoolExecutor(workers, mp_context=ctx)

    def run(x0s: list[np.ndarray], tune: int, draws: int, segment: int) -> list[dict]:
        args = [
            (dens, seeds[c], x0s[c], tune, draws, exist, segment, settings.target_accept)
            for c in range(settings.chains)
        ]
        if pool is None:
            return [_chain(a) for a in args]
        return list(pool.map(_chain, args))

    def join(a: dict, b: dict) -> dict:
        na, nb = a["draws"]["sd"].size, b["draws"]["sd"].size
        return {
            "draws": {k: np.concatenate((a["draws"][k], b["draws"][k])) for k in a["draws"]},
            "post_sum": a["post_sum"] + b["post_sum"],
            "last": b["last"],
            "divergences": a["divergences"] + b["divergences"],
            "accept": (na * a["accept"] + nb * b["accept"]) / (na + nb),
            "steps": (na * a["steps"] + nb * b["steps"]) / (na + nb),
        }

    cap = settings.cap
    keep = settings.sweeps - settings.burn
    tune_more = max(settings.burn // 2, min(settings.burn, 50))
    warmups = settings.burn
    try:
        runs = run(starts, settings.burn, keep, 0)
        diag = _diagnose(runs, fixed)
        segment = 0
        while settings.burn + keep < cap and not _converged(diag, settings):
            # each chain runs on from its last point: a new segment with a warm-up of its
            # own (half the first; it starts from a posterior draw), its draws appended
            ess = [e for _, e in diag.values() if math.isfinite(e)]
            ess_min = max(min(ess, default=1.0), 1.0)
            want = max(2 * keep, math.ceil(1.2 * keep * settings.ess_target / ess_min))
            more = min(want, cap - settings.burn) - keep
            segment += 1
            runs = [
                join(a, b)
                for a, b in zip(
                    runs, run([r["last"] for r in runs], tune_more, more, segment), strict=True
                )
            ]
            keep += more
            warmups += tune_more
            diag = _diagnose(runs, fixed)
    finally:
        if pool is not None:
            pool.shutdown()
    done = settings.burn + keep
    draws = {k: np.concatenate([r["draws"][k] for r in runs]) for k in DRAWN}
    post_sum = sum(r["post_sum"] for r in runs)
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
    rhat = {k: v[0] for k, v in diag.items()}
    ess = {k: v[1] for k, v in diag.items()}
    bad = tuple(
        DISPLAY[k]
        for k, (r, e) in diag.items()
        if not (r <= settings.rhat_target and e >= settings.ess_target)
    )
    return SpatialResult(
        posterior=post_sum / keep_all,
        prevalence=_summary(draws["fraction"]),
        prior_prevalence=_summary(draws["pi"]),
        range_px=_summary(draws["range_px"]),
        sd=_summary(draws["sd"]),
        coupling=_summary(rho),
        acceptance={
            "mean_tree_accept": float(np.mean([r["accept"] for r in runs])),
            "leapfrog_steps": float(np.mean([r["steps"] for r in runs])),
        },
        seconds=time.perf_counter() - t0,
        sweeps=done,
        burn=warmups,
        draws={**draws, "coupling": rho},
        rhat=rhat,
        ess=ess,
        chains=settings.chains,
        unconverged=bad,
        divergences=int(sum(r["divergences"] for r in runs)),
    )


def _converged(diag: dict[str, tuple[float, float]], settings: SpatialSettings) -> bool:
    return all(r <= settings.rhat_target and e >= settings.ess_target for r, e in diag.values())
