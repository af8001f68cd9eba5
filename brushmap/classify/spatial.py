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
Every step is exact or Metropolis within Gibbs, vectorised over the grid; one sweep is

1. z | g, x: P(z_i = 1) = Φ(g_i) Λ_i / (Φ(g_i) Λ_i + 1 − Φ(g_i));
2. u | z, g: N(g_i, 1) truncated to the side of 0 that z_i says (inversion);
3. θ | u with g integrated out (the *centred* step) — random-walk Metropolis on
   (logit π, log ℓ, log s); exact because L is diagonalised by the 2-D orthonormal
   DCT-II (Neumann boundaries; Strang 1999, *SIAM Review* 41:135), so u ~ N(μ1,
   s² C_ℓ + I) has a diagonal covariance in that basis;
4. a joint move of s and the scale of u (parameter expansion, Liu & Wu 1999, *JASA*
   94:1264): u → a u with a = √((1 + s'²)/(1 + s²)) keeps every class and is accepted
   with the Jacobian aⁿ;
5. g | u, θ: a Gaussian, diagonal in the same basis, drawn exactly; then three
   elliptical slice steps (Murray, Adams & MacKay 2010, *AISTATS*) on g | θ, x with z
   and u summed out, log p(x | g) = Σ log(Φ(−g_i) + Φ(g_i) Λ_i), the prior N(μ1, s² C_ℓ)
   as the ellipse's Gaussian;
6. θ | w, x with z and u summed out (the *non-centred* step): the whitened field
   w = (s² C_ℓ)^−½ (g − μ1) is held, g = μ1 + s C_ℓ^½ w moves with θ; random-walk
   Metropolis on log ℓ and log s (six rounds) and logit π (one). A component whose prior
   sd s √c_k is below 1e-150 (large ℓ) is invisible in g; its w is drawn from N(0, 1);
7. θ | η, v with z and u summed out (the *surrogate-data* step; Murray & Adams 2010,
   *NIPS* 23, "Slice sampling covariance hyperparameters of latent Gaussian models"):
   surrogate data v = g + √S ξ (ξ white, S = :data:`SURR_VAR`) are drawn, the field is
   held as η = R^−½ (g − m) about its Gaussian posterior N(m, R) given v (P = s² c_ℓ,
   R = PS/(P + S), m = (Pv + Sμ1)/(P + S), all diagonal after the DCT), and random-walk
   Metropolis on log ℓ and log s (three rounds) and logit π (one) targets
   p(x | g(θ, η, v)) N(v; μ1, P + S) p(θ). Components whose prior variance P is large
   against S keep their value (≈ v: centred), those with small P keep their whitened
   coordinate (non-centred): the split moves with θ, unlike the frozen partially
   non-centred weights tried before (below). Exact for any S > 0 (the test runs it on a
   flat likelihood and recovers the prior).

Why (issue 21, measured on maps drawn from the prior): steps 1–5 without the slice steps
(the sampler before) mix slowly in s and ℓ — over 100 prior maps the 95 % coverage of s
was 0.73, and R-hat(s) > 1.1 on 64 % of them. Two things were slow. With θ held fixed at
s = 3, the map's fraction had a bulk ESS of ≈ 5 per 1200 sweeps: the low-frequency
components of the field, which the evidence pins, move by ≈ 1 (the nugget) per sweep
under step 5 and need hundreds of sweeps to cross their posterior; three slice steps
raised that to ≈ 50. And the centred step sees θ through u, which pins s and ℓ; the non-
centred step sees them through the weak evidence, where s and ℓ move freely
(Papaspiliopoulos, Roberts & Sköld 2007, *Stat. Sci.* 22:59 on the two parametrisations;
each is fast where the other is slow). Tried and dropped: a partially non-centred step
(per-component weights 1/(1 + s² c_k τ) frozen after burn-in) mixed worse than the fully
whitened one; steps of mixed sizes did not help; without the centred step π mixed slowly
(ESS 11).

Step 7 (issue 21, second session; measured on the cervical 64 × 64 map of
``benchmarks/bench_spatial.py --study sampler``, seed 4001, 4 chains × 600 sweeps, one run
each, bulk ESS of the map's fraction / ℓ and R-hat of ℓ): without it 16 / 6, 1.76; with
S = 1: 8 / 6, 2.01; S = 4: 23 / 7, 1.63; S = 16: 58 / 12, 1.25 (+20 % CPU a sweep). There
the posterior of s sits at 12 (the maps are thresholded smooth fields without a nugget),
the classes follow the field, and ℓ is pinned by the field in either parametrisation;
the surrogate data with S = 16 hold only the components whose prior variance exceeds
16 and let ℓ move the rest. Also tried and dropped (same map and run length): a move
along s·ℓ = const in the non-centred step (ESS of ℓ 14, of s 17 from 159) and a uniform
prior on the field's share s²/(1 + s²) of the utility variance (Riebler et al. 2016's
BYM2 mixing parameter; ESS of ℓ 6, s still at 12: the likelihood, not the prior, puts it
there). Third session (same map, 4 chains × 1000 sweeps, seed 7, one run each;
``benchmarks/bench_spatial.py --study variants``): S = 64 or 256, 6 slice steps, 2
non-centred rounds with 5 slice steps or 6 surrogate rounds, and an adapted slice bracket
mixed ℓ and the fraction no better (bulk ESS of ℓ 5–17 against 16 at the defaults). The
chains wander between configurations of the field over hundreds of sweeps and ℓ follows
them (R-hat of ℓ does not fall when more of the start is dropped): a move of θ cannot fix
that, a move of the field's region boundaries would be needed.

Convergence (Decision): at least 4 chains (default 4), half from a weak and half from a
strong field. After the first ``sweeps`` (burn-in included; step sizes adapt during
burn-in only) the rank-normalised split R-hat and bulk ESS (Vehtari et al. 2021, as
ArviZ computes them: :func:`rhat_ess`) of every learned hyperparameter — the map's
fraction, π, ℓ and s — are checked against R-hat ≤ 1.01 and ESS ≥ 400; while one misses,
the chains run on (all draws after burn-in kept; the kernel is fixed by then), by at
least as many draws again, or by the ESS shortfall × 1.2, up to ``max_sweeps`` (default
4 × ``sweeps``). A run that ends at the cap unconverged names its quantities
(:attr:`SpatialResult.unconverged`, :meth:`SpatialResult.warning`; the CLI warns). The
diagnostics are written as attributes ``rhat_max``, ``ess_bulk_min`` and per quantity.

The map-level index is the Rao–Blackwellised average of P(z_i = 1 | g_i, x_i) over the
draws after burn-in; the map's prevalence is the posterior of the fraction of its cells
in the cancerous class (mean and 95 % interval over the draws of z); the coupling is the
prior correlation of the utilities u of two neighbouring cells, ρ₁ = s² c_ℓ(1) / (s² + 1)
(c_ℓ(1): the kernel's correlation at one pixel in the map's centre; 0 without spatial
structure, → 1 for large coherent regions).

Reproducibility: every random step draws from the chain's own generator (spawned from
``seed``); the run length depends only on the draws, so a seed gives the same result bit
for bit in one process or several (``workers``).

Cost (measured in the third issue-21 session, ``benchmarks/bench_spatial.py --study cost``):
per sweep ≈ 20 DCTs, ≈ 45 evaluations of log p(x | g) — one Φ per cell each; about 25 of
them are the slice steps' shrinkage — and O(n) work. At 64 × 64 the evaluations take 48 %
of the CPU time and the DCTs 18 %, at 128 × 128 55 % and 15 %; at 16 × 16 the per-call
overhead dominates (18 % and 28 %). Tried and not kept: running the chains as one batched
(chains, y, x) array with the same draws bit for bit — 10 % slower at 16 × 16 (1.72 against
1.56 ms per chain and sweep), because what remains is each chain's scalar θ arithmetic; a
numba loop over a port of Cephes' ``ndtr`` (equal to SciPy's bit for bit) — slower than
the NumPy expression (601 against 463 µs per evaluation at 128 × 128); skipping the cells
where Φ is exactly 0 or 1 — at s ≈ 12 on the cervical 64² map only 24 % of the cells are
there (39 % at 64², 10 % at 128² with a per-cell bound where Λ + Φ (1 − Λ) rounds to Λ).
Measured figures in ``docs/spatial.md``
(``benchmarks/bench_spatial.py --study sampler``, ``--study cost``, ``--study variants``,
``benchmarks/bench_spatial_sbc.py``).

Groups
------
Pooling the pixels of one cell is :mod:`brushmap.classify.groups`; a map with both is
refused by :func:`brushmap.classify.mapping.classify_file` (see there).
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.fft import dctn, idctn, next_fast_len
from scipy.special import expit, logit, ndtr, ndtri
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
#: Metropolis rounds over θ per sweep in the centred step (cheap: O(n) each, no transform).
MH_ROUNDS = 3
#: Non-centred Metropolis rounds over (ℓ, s) per sweep (π: one), and elliptical slice
#: steps of the field per sweep (measured: 1 → 6 rounds raised the bulk ESS of s from
#: ≈ 70 to ≈ 180 per 4 × 1200 draws on a 32 × 32 prior map; 3 slice steps raised the
#: ESS of the map's fraction at a fixed θ from ≈ 5 to ≈ 50).
NC_ROUNDS = 6
ESS_ROUNDS = 3
#: Below this prior sd of a DCT component (s √c) the field does not see its whitened
#: coordinate, which is then drawn from its prior N(0, 1) in the non-centred step.
TINY = 1e-150
#: The hyperparameters whose draws are kept and checked, and their names in the output
#: attributes (``prevalence`` is the fraction of the map's cells, ``prior_prevalence`` π).
_STD = statistics.NormalDist()
DRAWN = ("fraction", "pi", "range_px", "sd")
DISPLAY = {
    "fraction": "prevalence",
    "pi": "prior_prevalence",
    "range_px": "spatial_range_px",
    "sd": "spatial_sd",
}
#: Metropolis rounds over (ℓ, s) per sweep (π: one) of the surrogate-data step, and the
#: surrogate noise variance S (module docstring, step 7; measured among 1, 4 and 16 on
#: the cervical 64 × 64 map: 16 mixed best). ``SURR_ROUNDS = 0`` is the sampler of the
#: first issue-21 session, bit for bit.
SURR_ROUNDS = 3
SURR_VAR = 16.0
PER_SWEEP = np.array([MH_ROUNDS] * 3 + [1, 1, NC_ROUNDS, NC_ROUNDS, 1, SURR_ROUNDS, SURR_ROUNDS])
ACCEPT_NAMES = (
    "prior_prevalence",
    "range_px",
    "sd",
    "expansion",
    "prior_prevalence_nc",
    "range_px_nc",
    "sd_nc",
    "prior_prevalence_sd",
    "range_px_sd",
    "sd_sd",
)


@dataclass(frozen=True)
class SpatialSettings:
    """Sampler settings of :func:`spatial_posterior`.

    Parameters
    ----------
    sweeps : int
        Sweeps per chain of the first run, burn-in included (≥ 50).
    burn : int
        Sweeps discarded (step-size adaptation happens there); < ``sweeps``.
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

    @property
    def rhat_max(self) -> float:
        """Largest R-hat over the learned hyperparameters."""
        return float(max(self.rhat.values())) if self.rhat else float("nan")

    @property
    def ess_bulk_min(self) -> float:
        """Smallest bulk ESS over the learned hyperparameters."""
        return float(min(self.ess.values())) if self.ess else float("nan")

    def warning(self) -> str | None:
        """One line naming the hyperparameters that did not converge, or None."""
        if not self.unconverged:
            return None
        inv = {v: k for k, v in DISPLAY.items()}
        worst = ", ".join(
            f"{n} (R-hat {self.rhat[inv[n]]:.3f}, ESS {self.ess[inv[n]]:.0f})"
            for n in self.unconverged
        )
        return (
            f"the map-level sampler did not converge in {self.sweeps} sweeps x {self.chains} "
            f"chains: {worst}; their intervals are unreliable (rerun with a larger "
            "max_sweeps)"
        )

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


class _Target:
    """The map's fixed parts (evidence, spectrum, bounds) and the densities of the sweep.

    θ = (logit π, log ℓ, log s) throughout; the prior is flat in these coordinates up to
    the Jacobian of the logit (π ~ U(0, 1)) inside the bounds of the module docstring.
    """

    def __init__(self, L: np.ndarray, lam: np.ndarray, fixed_pi: float | None) -> None:
        ny, nx = L.shape
        self.L, self.lam, self.n = L, lam, ny * nx
        self.e0 = np.zeros((ny, nx))
        self.e0[0, 0] = math.sqrt(self.n)  # orthonormal DCT of the constant field 1
        self.lo = np.array([-9.0, math.log(RANGE_MIN_PX), math.log(SD_BOUNDS[0])])
        self.hi = np.array([9.0, math.log(max(ny, nx, 2)), math.log(SD_BOUNDS[1])])
        self.free = [0, 1, 2] if fixed_pi is None else [1, 2]
        self._cache: dict[float, np.ndarray] = {}
        self._lam0 = lam - lam.min()
        self._lo, self._hi = self.lo.tolist(), self.hi.tolist()
        below = L < 1.0
        self._sign = np.where(below, -1.0, 1.0)
        self._base = np.where(below, L, 1.0)
        self._coef = np.abs(L - 1.0)

    def spectrum(self, log_ell: float) -> np.ndarray:
        """:func:`heat_spectrum` at ℓ = exp(log_ell), cached for the current states."""
        c = self._cache.get(log_ell)
        if c is None:
            if len(self._cache) > 8:
                self._cache.clear()
            c = np.exp(-math.exp(2.0 * log_ell) * 0.5 * self._lam0)
            c = self._cache[log_ell] = c / c.mean()
        return c

    def mean(self, t: np.ndarray) -> float:
        """μ = Φ⁻¹(π) √(1 + s²) (scalar arithmetic: this runs ≈ 30 times a sweep)."""
        return _STD.inv_cdf(1.0 / (1.0 + math.exp(-t[0]))) * math.sqrt(1.0 + math.exp(2 * t[2]))

    def log_prior(self, t: np.ndarray) -> float:
        lo, hi = self._lo, self._hi
        a, b, c = float(t[0]), float(t[1]), float(t[2])
        if not (lo[0] <= a <= hi[0] and lo[1] <= b <= hi[1] and lo[2] <= c <= hi[2]):
            return -math.inf
        # flat prior on π (Jacobian of the logit): log π(1 − π)
        return -a - 2.0 * math.log1p(math.exp(-a)) if a > 0 else a - 2.0 * math.log1p(math.exp(a))

    def centred(self, t: np.ndarray, uh: np.ndarray, uh2: np.ndarray) -> float:
        """log p(θ | u) + const, g integrated out: u ~ N(μ1, s² C_ℓ + I), diagonal after the DCT."""
        lp = self.log_prior(t)
        if lp == -math.inf:
            return lp
        V = math.exp(2 * t[2]) * self.spectrum(float(t[1])) + 1.0
        r0 = uh[0, 0] - self.mean(t) * self.e0[0, 0]
        q = (uh2 / V).sum() - uh2[0, 0] / V[0, 0] + r0 * r0 / V[0, 0]
        return -0.5 * float(np.log(V).sum()) - 0.5 * float(q) + lp

    def loglik(self, g: np.ndarray) -> float:
        """log p(x | g) with z and u summed out: Σ log(Φ(−g_i) + Φ(g_i) Λ_i).

        Written as log(Λ + Φ(−g)(1 − Λ)) where Λ < 1 and log(1 + Φ(g)(Λ − 1)) elsewhere:
        one Φ per cell and a sum of two positive terms (no cancellation).
        """
        return float(np.log(self._base + ndtr(self._sign * g) * self._coef).sum())


def _new_chain(
    target: _Target, seed: np.random.SeedSequence, pi0: float, sd0: float, fixed_pi
) -> dict:
    th = np.array([logit(pi0 if fixed_pi is None else fixed_pi), math.log(INIT_RANGE_PX), 0.0])
    th[2] = math.log(sd0)
    ny, nx = target.L.shape
    return {
        "rng": np.random.default_rng(seed),
        "th": th,
        "g": np.full((ny, nx), target.mean(th)),
        # step sizes: centred π, ℓ, s; expansion; non-centred π, ℓ, s; surrogate π, ℓ, s
        "step": np.array([0.15, 0.15, 0.15, 0.05, 0.05, 0.1, 0.1, 0.05, 0.1, 0.1]),
        "n_acc": np.zeros(10),
        "n_try": 0,
        "acc_total": np.zeros(10),
        "t": 0,
        "post_sum": np.zeros((ny, nx)),
        "draws": {k: [] for k in DRAWN},
    }


def _sweeps(target: _Target, st: dict, burn: int, n_sweeps: int, exist: np.ndarray) -> dict:
    """Advance one chain by ``n_sweeps`` sweeps (module docstring, steps 1–6); in place.

    Step sizes adapt during the first ``burn`` sweeps only; from then on the kernel is
    fixed and every sweep is a draw (its Rao–Blackwellised index is summed).
    """
    rng, th, g, step = st["rng"], st["th"], st["g"], st["step"]
    L, e0, n = target.L, target.e0, target.n
    free = target.free
    ny, nx = L.shape
    out = {k: np.empty(n_sweeps) for k in DRAWN}
    j = 0
    pz = ndtr(g)
    for _ in range(n_sweeps):
        t = st["t"]
        # 1–2. classes and utilities given the field
        w = pz * L
        z = rng.random((ny, nx)) * (w + 1.0 - pz) < w
        u = _trunc_normal(g, z, rng.random((ny, nx)))
        uh = dctn(u, norm="ortho")
        uh2 = uh * uh
        # 3. θ | u, g integrated out (centred)
        cur = target.centred(th, uh, uh2)
        for _ in range(MH_ROUNDS):
            for k in free:
                prop = th.copy()
                prop[k] += step[k] * rng.standard_normal()
                new = target.centred(prop, uh, uh2)
                if math.log(rng.random()) < new - cur:
                    th, cur = prop, new
                    st["n_acc"][k] += 1
                    if t >= burn:
                        st["acc_total"][k] += 1
        # 4. parameter expansion: s and the scale of u together
        prop = th.copy()
        prop[2] += step[3] * rng.standard_normal()
        a = math.sqrt((1.0 + math.exp(2 * prop[2])) / (1.0 + math.exp(2 * th[2])))
        new = target.centred(prop, a * uh, a * a * uh2) + n * math.log(a)
        if math.log(rng.random()) < new - cur:
            th, uh = prop, a * uh
            st["n_acc"][3] += 1
            if t >= burn:
                st["acc_total"][3] += 1
        # 5. g | u, θ: exact, diagonal after the DCT
        mu = target.mean(th)
        C = math.exp(2 * th[2]) * target.spectrum(float(th[1]))
        shrink = C / (C + 1.0)
        gh = mu * e0 + shrink * (uh - mu * e0) + np.sqrt(shrink) * rng.standard_normal((ny, nx))
        g = idctn(gh, norm="ortho")
        # 5b. elliptical slice sampling of g | θ, x with z and u summed out (Murray, Adams &
        # MacKay 2010): moves the field's data-pinned components, which step 5 moves by ≈ 1
        g, gh, ll_g = _slice_steps(target, rng, g, gh, mu, np.sqrt(C))
        # 6. θ | whitened field w (non-centred), z and u summed out: g = μ1 + s C_ℓ^½ w
        sqc = np.sqrt(target.spectrum(float(th[1])))
        s_cur = math.exp(th[2])
        keep_w = sqc * s_cur > TINY
        wh = (gh - mu * e0) / np.where(keep_w, sqc * s_cur, 1.0)
        if not keep_w.all():  # components the field does not see: w is its prior there
            wh[~keep_w] = rng.standard_normal(int((~keep_w).sum()))
        f = idctn(sqc * wh, norm="ortho")
        g = mu + s_cur * f
        cur = ll_g + target.log_prior(th)
        for r in range(NC_ROUNDS):
            for k in free:
                if k == 0 and r > 0:
                    continue
                prop = th.copy()
                prop[k] += step[4 + k] * rng.standard_normal()
                lp = target.log_prior(prop)
                if lp == -math.inf:
                    continue
                f_new = f
                if k == 1:
                    f_new = idctn(np.sqrt(target.spectrum(float(prop[1]))) * wh, norm="ortho")
                g_new = target.mean(prop) + math.exp(prop[2]) * f_new
                ll_new = target.loglik(g_new)
                new = ll_new + lp
                if math.log(rng.random()) < new - cur:
                    th, cur, f, g, ll_g = prop, new, f_new, g_new, ll_new
                    st["n_acc"][4 + k] += 1
                    if t >= burn:
                        st["acc_total"][4 + k] += 1
        # 7. θ | surrogate data (Murray & Adams 2010): v = g + √S ξ, the field held as
        # η = R^−½ (g − m) about its Gaussian posterior given v (diagonal after the DCT)
        if SURR_ROUNDS:
            # the field's DCT as step 6 left it, exactly (no transform: a DCT of g would
            # add rounding that the whitening of components with a tiny prior sd blows up)
            gh = (
                target.mean(th) * e0 + math.exp(th[2]) * np.sqrt(target.spectrum(float(th[1]))) * wh
            )
            g, gh, ll_g, th = _surrogate_step(target, st, rng, th, g, gh, ll_g, t >= burn)
        pz = ndtr(g)
        st["n_try"] += 1
        if t < burn and st["n_try"] >= 25:
            # proposals per sweep: centred MH_ROUNDS, expansion and non-centred π once
            step *= np.exp(st["n_acc"] / (st["n_try"] * PER_SWEEP) - 0.35)
            st["n_acc"][:] = 0
            st["n_try"] = 0
        if t >= burn:
            w = pz * L
            st["post_sum"] += w / (w + 1.0 - pz)
            out["fraction"][j] = z[exist].mean()
            out["pi"][j] = expit(th[0])
            out["range_px"][j] = math.exp(th[1])
            out["sd"][j] = math.exp(th[2])
            j += 1
        st["t"] = t + 1
    for k in DRAWN:
        st["draws"][k].append(out[k][:j])
    st["th"], st["g"] = th, g
    return st


def _slice_steps(target, rng, g, gh, mu, sqC):
    """Step 5b (module docstring): ``ESS_ROUNDS`` elliptical slice steps of g | θ, x with z
    and u summed out (Murray, Adams & MacKay 2010, *AISTATS*), the prior N(μ1, s² C_ℓ)
    (``sqC``: √ of its DCT spectrum) as the ellipse's Gaussian; the bracket is the whole
    ellipse, [φ − 2π, φ] with the first angle φ uniform. Returns (g, its DCT, log p(x | g)).

    (Tried and dropped, issue 21 third session: a bracket of adapted width, 4 × the median
    accepted |angle|, placed at random about the current state (Neal 2003, §4.1) — exact,
    and it halved the likelihood evaluations of a sweep (46 → 24), but the adaptation
    shrank the bracket and with it the moves: on the cervical 64² map the bulk ESS of ℓ
    fell from 16 to 5 per 4 × 600 draws. The rare large accepted angles are what mixes.)
    """
    e0 = target.e0
    shape = g.shape
    ll_g = target.loglik(g)
    for _ in range(ESS_ROUNDS):
        nuh = sqC * rng.standard_normal(shape)
        nu = idctn(nuh, norm="ortho")
        dg, dgh = g - mu, gh - mu * e0
        log_y = ll_g + math.log(rng.random())
        ang = 2 * math.pi * rng.random()
        lo_a, hi_a = ang - 2 * math.pi, ang
        while True:
            ca, sa = math.cos(ang), math.sin(ang)
            g_new = mu + dg * ca + nu * sa
            ll_new = target.loglik(g_new)
            if ll_new > log_y:
                break
            if ang < 0:
                lo_a = ang
            else:
                hi_a = ang
            ang = lo_a + (hi_a - lo_a) * rng.random()
        g, ll_g = g_new, ll_new
        gh = mu * e0 + dgh * ca + nuh * sa
    return g, gh, ll_g


def _surrogate_parts(target: _Target, t: np.ndarray, vh: np.ndarray, S: float):
    """(m, √R, log N(v; μ1, P + S)) of the field's Gaussian posterior given the surrogate
    data v at θ = t, P = s² c_ℓ the prior's spectrum (all diagonal in the DCT basis)."""
    P = math.exp(2 * t[2]) * target.spectrum(float(t[1]))
    mu0 = target.mean(t) * target.e0[0, 0]
    PS = P + S
    m = P * vh / PS
    m[0, 0] += S * mu0 / PS[0, 0]
    r0 = vh[0, 0] - mu0
    q = (vh * vh / PS).sum() - vh[0, 0] ** 2 / PS[0, 0] + r0 * r0 / PS[0, 0]
    return m, np.sqrt(P * S / PS), -0.5 * float(np.log(PS).sum()) - 0.5 * float(q)


def _surrogate_step(target, st, rng, th, g, gh, ll_g, after_burn):
    """Step 7 (module docstring): Metropolis on θ given the whitened field η and the
    surrogate data v (Murray & Adams 2010, NIPS, "Slice sampling covariance
    hyperparameters of latent Gaussian models"), z and u summed out. ``g`` and its DCT
    ``gh`` in, the new (g, gh, log p(x | g), θ) out."""
    step, free = st["step"], target.free
    S = SURR_VAR
    ny, nx = g.shape
    vh = gh + math.sqrt(S) * rng.standard_normal((ny, nx))
    m, sr, lv = _surrogate_parts(target, th, vh, S)
    keep = sr > TINY
    eta = (gh - m) / np.where(keep, sr, 1.0)
    if not keep.all():  # components the field does not see: η is its prior there
        eta[~keep] = rng.standard_normal(int((~keep).sum()))
    cur = ll_g + lv + target.log_prior(th)
    for r in range(SURR_ROUNDS):
        for k in free:
            if k == 0 and r > 0:
                continue
            prop = th.copy()
            prop[k] += step[7 + k] * rng.standard_normal()
            lp = target.log_prior(prop)
            if lp == -math.inf:
                continue
            m2, sr2, lv2 = _surrogate_parts(target, prop, vh, S)
            gh_new = m2 + sr2 * eta
            g_new = idctn(gh_new, norm="ortho")
            ll_new = target.loglik(g_new)
            new = ll_new + lv2 + lp
            if math.log(rng.random()) < new - cur:
                th, cur, g, gh, ll_g = prop, new, g_new, gh_new, ll_new
                st["n_acc"][7 + k] += 1
                if after_burn:
                    st["acc_total"][7 + k] += 1
    return g, gh, ll_g, th


def _sweeps_star(a: tuple) -> dict:
    return _sweeps(*a)


def _diagnose(chains: list[dict], fixed_pi) -> dict[str, tuple[float, float]]:
    """(R-hat, bulk ESS) of every learned hyperparameter over the chains' draws so far."""
    out = {}
    for k in DRAWN:
        if k == "pi" and fixed_pi is not None:
            continue
        x = np.stack([np.concatenate(c["draws"][k]) for c in chains])
        out[k] = rhat_ess(x)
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
    target = _Target(L, lam, fixed)
    seeds = np.random.SeedSequence([int(settings.seed), 0x5A7]).spawn(settings.chains)
    chains = [
        _new_chain(target, seeds[c], pi0, INIT_SD[c % len(INIT_SD)], fixed)
        for c in range(settings.chains)
    ]
    workers = min(settings.chains, settings.workers or 1)
    pool = None
    if workers > 1:
        # one process per chain (threads do not help: a sweep is many small NumPy calls,
        # and two threads on 128 × 128 took 9.3 s against 2 × 3.4 s in turn)
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        pool = ProcessPoolExecutor(workers, mp_context=ctx)

    def advance(n_sweeps: int) -> list[dict]:
        args = [(target, c, settings.burn, n_sweeps, exist) for c in chains]
        if pool is None:
            return [_sweeps(*a) for a in args]
        return list(pool.map(_sweeps_star, args))

    cap = settings.cap
    done = settings.sweeps
    keep = settings.sweeps - settings.burn
    try:
        chains = advance(settings.sweeps)
        diag = _diagnose(chains, fixed)
        while done < cap and not _converged(diag, settings):
            ess = [e for _, e in diag.values() if math.isfinite(e)]
            ess_min = max(min(ess, default=1.0), 1.0)
            want = max(2 * keep, math.ceil(1.2 * keep * settings.ess_target / ess_min))
            more = min(want - keep, cap - done)
            chains = advance(more)
            done += more
            keep += more
            diag = _diagnose(chains, fixed)
    finally:
        if pool is not None:
            pool.shutdown()
    draws = {k: np.concatenate([np.concatenate(c["draws"][k]) for c in chains]) for k in DRAWN}
    post_sum = sum(c["post_sum"] for c in chains)
    acc_total = sum(c["acc_total"] for c in chains)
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
            name: float(acc_total[k] / (keep_all * PER_SWEEP[k]))
            for k, name in enumerate(ACCEPT_NAMES)
        },
        seconds=time.perf_counter() - t0,
        sweeps=done,
        burn=settings.burn,
        draws={**draws, "coupling": rho},
        rhat=rhat,
        ess=ess,
        chains=settings.chains,
        unconverged=bad,
    )


def _converged(diag: dict[str, tuple[float, float]], settings: SpatialSettings) -> bool:
    return all(r <= settings.rhat_target and e >= settings.ess_target for r, e in diag.values())
