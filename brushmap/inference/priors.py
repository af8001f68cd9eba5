"""Priors of the inference model and the coordinates NUTS samples in.

Raw parameters (MODEL.md §1, §3): brush density C, segmental stiffness k_b,
brush length l_b (Eq. 1) and the intracellular SLS e₀, e₁, α (Eq. 3). Every
prior is log-normal within a class, so x = (log C, log k_b, log l_b) and
(log e₀, log e₁, log α) are Gaussian per class.

What the likelihood sees (decision)
-----------------------------------
At fixed K = λE_b = λ C k_b l_b the brush length cancels from every feature
(:func:`brushmap.inference.steady_pt.series_moduli`), so (C, k_b, l_b) enter
the likelihood only through log K = log λ + log C + log k_b + log l_b. The
model therefore has four parameters, z = (log K, log e₀, log e₁, log α), with
the Gaussian (per class) prior

    log K ~ N(log λ + Σμₓ, Σσₓ²),   log e₀, log e₁, log α as in the scene,

and the raw brush parameters are drawn *after* sampling, for every posterior
draw, from their exact conditional x | log K (a Gaussian: Matheron's rule
x = x′ + Σw(s − wᵀx′)/(wᵀΣw), x′ from the class prior, Σ = diag(σₓ²), s = log K −
log λ and w = (1, 1, 1)). With the population (mixture) prior the class is
marginalised in the model (log-sum-exp) and drawn afterwards from p(class | z); then
x | log K, class. This is the exact posterior of the raw parameters, not an
approximation.

Series strain (MODEL.md §3, Eq. 5 → 6; scene ``[cell] series_strain``)
-----------------------------------------------------------------------
K is the brush modulus that enters Eq. 8
(:func:`brushmap.forward.cell.series_brush_modulus`). ``"printed"`` (default):
K = λE_b = λ C k_b l_b, as above. ``"consistent"``: the brush compliance is
1/(λ C k_b l_v), so K = λ C k_b l_v: log K = log λ + log l_v + log C + log k_b,
w = (1, 1, 0) — the brush length leaves the single-stage features altogether, its
posterior is its prior (drawn independently of K), and λE_b = K l_b/l_v is informed
only through K. The prior of z₀ = log K follows from the same log-normals
(mean log λ [+ log l_v] + wᵀμₓ, variance wᵀΣw); :attr:`Prior.series_strain` says
which, and the reports say which law was used.

Sampler coordinates ψ (decision, from the measured geometry)
------------------------------------------------------------
The features depend on z only through the series moduli (a, g, αᵢ), and of
these mostly through g (the HF amplitude and the HF phase both measure the
glassy modulus; the phase to ~0.5 %) and e₁ᵢαᵢ (the quasi-static force of the
slow ramp, ~20 %), while a/e₁ᵢ and K/E₂ are prior-only (posterior sd ≈ 10²–10³
in a Fisher analysis of the cervical scene). NUTS moves in

    ψ = (log g, log(e₁ᵢαᵢ), log(a/e₁ᵢ), log(K/E₂)),   e₁ᵢ = g − a,

whose axes are the informed and the prior-only directions (sampling z itself
puts a 0.5 % wide, curved ridge across all four axes: deep trees and
divergences). Inverse: a = g σ(ψ₃), e₁ᵢ = g σ(−ψ₃), αᵢ = e^{ψ₂}/e₁ᵢ,
K = g(1 + e^{ψ₄}), E₂ = g/σ(ψ₄), e₀ = 1/(1/a − 1/K), e₁ = E₂ − e₀,
α = αᵢ(K + E₂)/(K + e₀). The map is one-to-one onto K > g > a > 0 (all
moduli positive) and log|det ∂z/∂ψ| = log e₁ᵢ − 2 log g − log a + log σ(ψ₄)
+ log e₀ + 2 log E₂ − log e₁ (:func:`z_from_psi`). Per cell the model is
further whitened, ψ = m + Lξ, with the Laplace mode m and the Cholesky factor
L of its covariance passed in as data (:mod:`brushmap.inference.laplace`), so
NUTS sees unit scales; the constant Jacobian does not change the posterior.

Prior choices (decision)
------------------------
``broad`` (default)
    C, k_b, l_b independent log-normal around the scene's ``[cell]`` values with
    σ_log = 1 (a factor e ≈ 2.7 at one σ; the cervical classes differ by less).
    e₀, e₁, α: the scene's priors — the log-space moment-matched mixture of the
    scene's populations (for ``cervical`` both classes have the same JJ012
    priors, so this is exactly them), or the ``[cell]`` values with σ_log = 0.5
    when the scene has no populations.
    **Measured protocols** (``segmented`` scenes, MODEL.md §9): the same centres, but
    σ_log of e₀, e₁, α at least :data:`BROAD_SLS_SIGMA_LOG` = ln 10 (one decade at one
    σ). Decision, and why by protocol kind: a derived scene's populations come from
    its base scene, not from the file (``brushmap scene`` says so in the TOML), so their
    spread is a placeholder, not knowledge of the measured cell. With the JJ012 spread
    (0.6 for e₀, e₁; 0.25 for α) the derived scene of the shared microrheology map
    could not produce its data — moduli of a few kPa and a relaxation rate above
    10 s⁻¹, 4σ and 24σ from the JJ012 centres: every pixel out of the prior
    predictive. The floor is not applied to the synthetic scenes, whose populations
    *are* the cells: measured on 64 cervical cells (NUTS 4 × 1000 + 200, no retry),
    σ_log ≥ 1 for e₀, e₁, α left 18 cells above R-hat 1.01 and 33 with divergences
    (σ_log ≥ 1.5: 49 and 60; the scene's own: 0 and 0) — their data inform only g and
    e₁ᵢαᵢ, and a wide prior in the two other directions is not Gaussian in the
    sampler coordinates ψ. The microrheology map's ten HF channels inform all three
    intracellular directions (contraction ≥ 0.96), and it samples without divergences.
``population``
    The scene's population mixture itself: one Gaussian component per class
    with its prior weight. A cancerous class's short brush (C_short, l_short)
    is not a parameter of the model: in the stage-1 forward model it cannot
    affect the features, so its posterior equals its prior; its ``brush_*``
    entries (the long brush) are used. A class parameter with σ_log below 0.01
    is given σ_log = 0.01.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..scene import Scene

__all__ = [
    "BROAD_SLS_SIGMA_LOG",
    "BRUSH_WEIGHTS",
    "MODEL_COORDS",
    "PRIOR_KINDS",
    "RAW",
    "SAMPLED",
    "Prior",
    "broad_prior",
    "class_log_prob",
    "make_prior",
    "population_prior",
    "psi_from_z",
    "raw_from_z",
    "prior_logp_parts",
    "prior_logp_z",
    "z_from_psi",
    "z_from_raw",
    "z_parts_from_psi",
]

#: Raw parameters.
RAW = (
    "brush_density_per_m2",
    "brush_stiffness_N_per_m",
    "brush_length_m",
    "e0_Pa",
    "e1_Pa",
    "alpha_per_s",
)
#: Model parameters z (what the likelihood sees), in order. The first is the log of the
#: brush modulus K that enters Eq. 8: λE_b (printed) or λ C k_b l_v (consistent).
MODEL_COORDS = ("log_series_brush_modulus", "log_e0", "log_e1", "log_alpha")
#: Sampler coordinates ψ (before per-cell whitening), in order.
SAMPLED = (
    "log_glassy_modulus",
    "log_relaxation_strength_rate",
    "log_relaxed_over_relaxing",
    "log_brush_over_sls_glassy",
)
PRIOR_KINDS = ("broad", "population")
MIN_SIGMA_LOG = 0.01
#: Smallest σ_log of e₀, e₁, α in the ``broad`` prior of a measured (segmented) scene
#: (one decade; module docstring).
BROAD_SLS_SIGMA_LOG = math.log(10.0)
#: Coefficients w of (log C, log k_b, log l_b) in log K per ``series_strain``.
BRUSH_WEIGHTS = {"printed": (1.0, 1.0, 1.0), "consistent": (1.0, 1.0, 0.0)}


@dataclass(frozen=True)
class Prior:
    """Mixture of diagonal Gaussians in z, one per class, and the brush block per class.

    ``weights`` (k,); ``means``, ``sds`` (k, 4) of z = (log K, log e₀, log e₁, log α);
    ``brush_means``, ``brush_sds`` (k, 3) of x = (log C, log k_b, log l_b);
    ``log_area_ratio`` = log λ; ``series_strain`` the scene's law and
    ``log_cell_length`` = log l_v, so that ``means[:, 0]`` = :attr:`log_offset` +
    w · ``brush_means`` with w = :attr:`brush_weights` (module docstring).
    """

    kind: str
    weights: np.ndarray
    means: np.ndarray
    sds: np.ndarray
    brush_means: np.ndarray
    brush_sds: np.ndarray
    log_area_ratio: float
    labels: tuple[str, ...]
    series_strain: str = "printed"
    log_cell_length: float = math.nan

    @property
    def n_components(self) -> int:
        return int(self.weights.size)

    @property
    def brush_weights(self) -> np.ndarray:
        """w: the coefficients of (log C, log k_b, log l_b) in log K."""
        return np.asarray(BRUSH_WEIGHTS[self.series_strain], dtype=np.float64)

    @property
    def log_offset(self) -> float:
        """log K − wᵀx: log λ (printed) or log λ + log l_v (consistent)."""
        if self.series_strain == "printed":
            return float(self.log_area_ratio)
        return float(self.log_area_ratio + self.log_cell_length)

    def sample_z(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` model-parameter vectors z (n, 4) from the prior."""
        comp = rng.choice(self.n_components, size=n, p=self.weights)
        return self.means[comp] + self.sds[comp] * rng.standard_normal((n, 4))

    def sample_raw(self, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Draw ``n`` cells' raw parameters from the prior."""
        return raw_from_z(self.sample_z(n, rng), self, rng)

    def moments(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean and sd of z under the whole mixture (for scales and starting points)."""
        m = self.weights @ self.means
        v = self.weights @ (self.sds**2 + (self.means - m) ** 2)
        return m, np.sqrt(v)


def _class_log_normal(scene: Scene, pop, name: str) -> tuple[float, float]:
    d = pop.params.get(name)
    if d is None:
        return math.log(getattr(scene.cell, name)), 0.0
    return math.log(d.median), d.sigma_log


def _nuisance(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    names = RAW[3:]
    if not scene.populations:
        return (np.log([getattr(scene.cell, n) for n in names]), np.full(3, 0.5))
    w = np.array([p.prior for p in scene.populations])
    w = w / w.sum()
    mu = np.empty(3)
    sd = np.empty(3)
    for i, n in enumerate(names):
        m = np.array([_class_log_normal(scene, p, n)[0] for p in scene.populations])
        s = np.array([_class_log_normal(scene, p, n)[1] for p in scene.populations])
        mu[i] = float(w @ m)
        sd[i] = math.sqrt(float(w @ (s**2 + (m - mu[i]) ** 2)))
    return mu, sd


def _law(scene: Scene) -> tuple[str, float, float]:
    """(series_strain, log λ, log l_v) of the scene."""
    c = scene.cell
    if c.series_strain not in BRUSH_WEIGHTS:
        raise ValueError(f"series_strain = {c.series_strain!r}; expected one of {BRUSH_WEIGHTS}")
    return c.series_strain, math.log(c.area_ratio), math.log(c.cell_length_m)


def _component(mu_x, sd_x, mu_n, sd_n, law):
    strain, la, llv = law
    w = np.asarray(BRUSH_WEIGHTS[strain], dtype=np.float64)
    offset = la if strain == "printed" else la + llv
    sd_x = np.maximum(np.asarray(sd_x, dtype=np.float64), MIN_SIGMA_LOG)
    sd_n = np.maximum(np.asarray(sd_n, dtype=np.float64), MIN_SIGMA_LOG)
    mean = np.concatenate([[offset + float(w @ np.asarray(mu_x, dtype=np.float64))], mu_n])
    sd = np.concatenate([[math.sqrt(float(np.sum((w * sd_x) ** 2)))], sd_n])
    return mean, sd, np.asarray(mu_x, dtype=np.float64), sd_x


def broad_prior(scene: Scene, sigma_log: float = 1.0, sls_sigma_log: float | None = None) -> Prior:
    """Default prior: broad log-normals on C, k_b, l_b (σ_log ``sigma_log``) and on e₀,
    e₁, α (the scene's priors, σ_log at least ``sls_sigma_log``: by default
    :data:`BROAD_SLS_SIGMA_LOG` for a measured (segmented) scene and no floor otherwise;
    module docstring)."""
    if sls_sigma_log is None:
        sls_sigma_log = BROAD_SLS_SIGMA_LOG if scene.protocol.kind == "segmented" else 0.0
    if not (sigma_log > 0 and math.isfinite(sigma_log)):
        raise ValueError(f"sigma_log = {sigma_log!r}: must be a positive finite number")
    if not (sls_sigma_log >= 0 and math.isfinite(sls_sigma_log)):
        raise ValueError(f"sls_sigma_log = {sls_sigma_log!r}: must be a finite number ≥ 0")
    c = scene.cell
    mu_b = np.log([c.brush_density_per_m2, c.brush_stiffness_N_per_m, c.brush_length_m])
    mu_n, sd_n = _nuisance(scene)
    sd_n = np.maximum(sd_n, sls_sigma_log)
    law = _law(scene)
    m, s, bm, bs = _component(mu_b, np.full(3, sigma_log), mu_n, sd_n, law)
    return Prior(
        "broad", np.ones(1), m[None], s[None], bm[None], bs[None], law[1], ("all",), law[0], law[2]
    )


def population_prior(scene: Scene) -> Prior:
    """The scene's population mixture as the prior (one Gaussian per class)."""
    if not scene.populations:
        raise ValueError(f"scene {scene.name!r} has no [population.*] tables; use the broad prior")
    law = _law(scene)
    parts = []
    for p in scene.populations:
        if "area_ratio" in p.params or "cell_length_m" in p.params:
            raise ValueError(
                f"scene {scene.name!r}, class {p.label!r}: area_ratio and cell_length_m are "
                "known constants of the inference model; they must not vary by class"
            )
        ms = np.array([_class_log_normal(scene, p, n) for n in RAW])
        parts.append(_component(ms[:3, 0], ms[:3, 1], ms[3:, 0], ms[3:, 1], law))
    w = np.array([p.prior for p in scene.populations], dtype=np.float64)
    m, s, bm, bs = (np.array([q[i] for q in parts]) for i in range(4))
    return Prior(
        "population",
        w / w.sum(),
        m,
        s,
        bm,
        bs,
        law[1],
        tuple(p.label for p in scene.populations),
        law[0],
        law[2],
    )


def make_prior(scene: Scene, kind: str = "broad") -> Prior:
    """``broad`` or ``population`` prior of ``scene``."""
    if kind == "broad":
        return broad_prior(scene)
    if kind == "population":
        return population_prior(scene)
    raise ValueError(f"prior = {kind!r}; expected one of {', '.join(PRIOR_KINDS)}")


# --------------------------------------------------------------------------- coordinates
def _softplus(x, xp):
    if xp is np:
        return np.logaddexp(0.0, x)
    return xp.softplus(x)


def z_parts_from_psi(p1, p2, p3, p4, xp=np):
    """Component form of :func:`z_from_psi`: ((log K, log e₀, log e₁, log α), logdet,
    (a, g, αᵢ)) from the four ψ components (elementwise only: one fused graph)."""
    sp_m3 = _softplus(-p3, xp)  # −log σ(ψ₃)
    sp_p3 = _softplus(p3, xp)  # −log σ(−ψ₃)
    sp_p4 = _softplus(p4, xp)
    sp_m4 = _softplus(-p4, xp)  # −log σ(ψ₄)
    log_a = p1 - sp_m3
    log_e1i = p1 - sp_p3
    log_ai = p2 - log_e1i
    logK = p1 + sp_p4
    # e₀ = a/(1 − a/K), a/K = σ(ψ₃)/(1 + e^{ψ₄})
    log_e0 = log_a - xp.log1p(-xp.exp(-sp_m3 - sp_p4))
    log_E2 = p1 + sp_m4
    log_e1 = log_E2 + xp.log1p(-xp.exp(log_e0 - log_E2))
    K = xp.exp(logK)
    log_alpha = log_ai + xp.log(K + xp.exp(log_E2)) - xp.log(K + xp.exp(log_e0))
    logdet = log_e1i - 2 * p1 - log_a - sp_m4 + log_e0 + 2 * log_E2 - log_e1
    return (logK, log_e0, log_e1, log_alpha), logdet, (xp.exp(log_a), xp.exp(p1), xp.exp(log_ai))


def z_from_psi(psi, xp=np):
    """z, log|det ∂z/∂ψ| and the series moduli (a, g, αᵢ) from ψ (last axis 4).

    See the module docstring for the map; all logs are formed without
    cancellation (softplus, log1p). The log-determinant is identically zero
    (the map preserves volume; checked by finite differences in the tests).
    """
    zs, logdet, moduli = z_parts_from_psi(*(psi[..., i] for i in range(4)), xp=xp)
    return xp.stack(zs, axis=-1), logdet, moduli


def psi_from_z(z: np.ndarray) -> np.ndarray:
    """Inverse of :func:`z_from_psi` (NumPy)."""
    z = np.asarray(z, dtype=np.float64)
    K, e0, e1, alpha = (np.exp(z[..., i]) for i in range(4))
    E2 = e0 + e1
    a = K * e0 / (K + e0)
    g = K * E2 / (K + E2)
    e1i = K**2 * e1 / ((K + E2) * (K + e0))  # g − a without cancellation
    ai = alpha * (K + e0) / (K + E2)
    return np.stack([np.log(g), np.log(e1i * ai), np.log(a / e1i), np.log(K / E2)], axis=-1)


def prior_logp_parts(zs, prior: Prior, xp=np):
    """log density of the prior mixture at z given as four components (elementwise)."""
    terms = []
    for k in range(prior.n_components):
        c = (
            math.log(prior.weights[k])
            - float(np.sum(np.log(prior.sds[k])))
            - 2 * math.log(2 * math.pi)
        )
        q = sum(((zs[i] - prior.means[k, i]) / prior.sds[k, i]) ** 2 for i in range(4))
        terms.append(c - 0.5 * q)
    out = terms[0]
    for t in terms[1:]:  # log-sum-exp, pairwise and elementwise
        hi = xp.maximum(out, t)
        out = hi + xp.log1p(xp.exp(-xp.abs(out - t)))
    return out


def prior_logp_z(z, prior: Prior, xp=np):
    """log density of the prior mixture at z (last axis 4), normalised."""
    return prior_logp_parts(tuple(z[..., i] for i in range(4)), prior, xp)


def class_log_prob(z: np.ndarray, prior: Prior) -> np.ndarray:
    """log p(class | z) (last axis: classes) — the class posterior given the model parameters."""
    z = np.asarray(z, dtype=np.float64)
    st = np.stack(
        [
            math.log(prior.weights[k])
            - float(np.sum(np.log(prior.sds[k])))
            - 0.5 * np.sum(((z - prior.means[k]) / prior.sds[k]) ** 2, axis=-1)
            for k in range(prior.n_components)
        ],
        axis=-1,
    )
    m = st.max(axis=-1, keepdims=True)
    return st - (m + np.log(np.sum(np.exp(st - m), axis=-1, keepdims=True)))


def draw_class(z: np.ndarray, prior: Prior, rng: np.random.Generator) -> np.ndarray:
    """One class index per z (shape of z without the last axis) from p(class | z)."""
    if prior.n_components == 1:
        return np.zeros(np.shape(z)[:-1], dtype=np.int64)
    p = np.exp(class_log_prob(z, prior))
    u = rng.random(p.shape[:-1])[..., None]
    return np.minimum((np.cumsum(p, axis=-1) < u).sum(axis=-1), prior.n_components - 1)


def raw_from_z(
    z: np.ndarray, prior: Prior, rng: np.random.Generator, classes: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Raw parameters for every z: class from p(class | z), then (log C, log k_b, log l_b) |
    log K exactly (Matheron's rule with the law's weights w; under ``consistent`` l_b
    is its prior draw); e₀, e₁, α are z's. Adds ``class_index``."""
    z = np.asarray(z, dtype=np.float64)
    k = draw_class(z, prior, rng) if classes is None else np.asarray(classes)
    mu = prior.brush_means[k]  # (..., 3)
    sd = prior.brush_sds[k]
    xp_ = mu + sd * rng.standard_normal(mu.shape)
    w = prior.brush_weights
    s = z[..., 0] - prior.log_offset
    wvar = w * sd**2
    x = xp_ + wvar * ((s - xp_ @ w) / (wvar @ w))[..., None]
    return {
        "brush_density_per_m2": np.exp(x[..., 0]),
        "brush_stiffness_N_per_m": np.exp(x[..., 1]),
        "brush_length_m": np.exp(x[..., 2]),
        "e0_Pa": np.exp(z[..., 1]),
        "e1_Pa": np.exp(z[..., 2]),
        "alpha_per_s": np.exp(z[..., 3]),
        "class_index": k,
    }


def z_from_raw(raw: dict[str, np.ndarray], prior_or_log_area_ratio) -> np.ndarray:
    """z = (log K, log e₀, log e₁, log α) from raw parameters.

    The second argument is the :class:`Prior` (its series-strain law decides K), or a
    plain log λ for the printed law (K = λ C k_b l_b).
    """
    if isinstance(prior_or_log_area_ratio, Prior):
        w, offset = prior_or_log_area_ratio.brush_weights, prior_or_log_area_ratio.log_offset
    else:
        w, offset = np.ones(3), float(prior_or_log_area_ratio)
    logs = [np.log(np.asarray(raw[n], dtype=np.float64)) for n in RAW[:3]]
    logK = offset + sum(wi * li for wi, li in zip(w, logs, strict=True))
    rest = [np.log(np.asarray(raw[n], dtype=np.float64)) for n in RAW[3:]]
    return np.stack([logK, *rest], axis=-1)


def prior_key(prior: Prior) -> str:
    """A short hash of a prior (kind, weights, means, sds): the cache key of compiled models."""
    import hashlib

    h = hashlib.sha256(f"{prior.kind}/{prior.series_strain}".encode())
    for a in (prior.weights, prior.means, prior.sds):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]
