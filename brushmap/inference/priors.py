"""Priors of the inference model, in the sampler's coordinates.

Raw parameters (MODEL.md §1, §3): brush density C, segmental stiffness k_b,
brush length l_b (Eq. 1) and the intracellular SLS e₀, e₁, α (Eq. 3). Every
prior is log-normal, so in x = (log C, log k_b, log l_b, log e₀, log e₁, log α)
it is Gaussian (or a mixture of Gaussians).

Sampler coordinates (decision)
------------------------------
The features depend on (C, k_b, l_b) only through K = λE_b = λ C k_b l_b
(Eqs. 1, 4) and through l_b in the strain length L = l_b + l_v (Eq. 5); C and
k_b enter only through their product. NUTS therefore samples the linear map

    y = (log K, log l_b, log C − log k_b, log e₀, log e₁, log α),
    log K = log λ + log C + log k_b + log l_b,

whose first two axes are the informed directions and whose third is the
prior-only direction; the Gaussian prior in x becomes a Gaussian in y with the
transformed covariance (exact: the map is linear with unit Jacobian up to a
constant). The raw parameters are recovered after sampling.

Prior choices (decision)
------------------------
``broad`` (default)
    C, k_b, l_b independent log-normal around the scene's ``[cell]`` values with
    σ_log = 1 (a factor e ≈ 2.7 at one σ; the cervical classes differ by less).
    e₀, e₁, α: the scene's priors — the log-space moment-matched mixture of the
    scene's populations (for ``cervical`` both classes have the same JJ012
    priors, so this is exactly them), or the ``[cell]`` values with σ_log = 0.5
    when the scene has no populations.
``population``
    The scene's population mixture itself: one Gaussian component per class
    with its prior weight. A cancerous class's short brush (C_short, l_short)
    is not a parameter of the model: in the stage-1 forward model
    (:mod:`brushmap.inference.steady_pt`) it cannot affect the features, so its
    posterior equals its prior; its ``brush_*`` entries (the long brush) are
    used. A class parameter with σ_log below 0.01 is given σ_log = 0.01 so that
    the covariance stays positive definite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..scene import Scene

__all__ = [
    "LATENT",
    "RAW",
    "PRIOR_COORDS",
    "Prior",
    "broad_prior",
    "latent_from_raw",
    "latent_from_y",
    "prior_logp_y",
    "y_from_latent",
    "make_prior",
    "population_prior",
    "raw_from_latent",
]

#: Raw parameters, in the order of x.
RAW = (
    "brush_density_per_m2",
    "brush_stiffness_N_per_m",
    "brush_length_m",
    "e0_Pa",
    "e1_Pa",
    "alpha_per_s",
)
#: Prior coordinates y (Gaussian), in order.
PRIOR_COORDS = (
    "log_effective_brush_modulus",
    "log_brush_length",
    "log_density_over_stiffness",
    "log_e0",
    "log_e1",
    "log_alpha",
)
#: Sampler coordinates w (what NUTS moves in), in order; see :func:`y_from_latent`.
LATENT = (
    "log_relaxed_modulus",
    "log_glassy_minus_relaxed",
    "log_cell_rate",
    "log_brush_over_glassy",
    "log_brush_length",
    "log_density_over_stiffness",
)
PRIOR_KINDS = ("broad", "population")
MIN_SIGMA_LOG = 0.01


def _T() -> np.ndarray:
    T = np.eye(6)
    T[0, :3] = 1.0
    T[1, :3] = (0.0, 0.0, 1.0)
    T[2, :3] = (1.0, -1.0, 0.0)
    return T


@dataclass(frozen=True)
class Prior:
    """Gaussian mixture in sampler coordinates y (see the module docstring).

    ``weights`` (k,), ``means`` (k, 6), ``cov`` (k, 6, 6); ``log_area_ratio`` = log λ.
    """

    kind: str
    weights: np.ndarray
    means: np.ndarray
    cov: np.ndarray
    log_area_ratio: float
    labels: tuple[str, ...]

    @property
    def n_components(self) -> int:
        return int(self.weights.size)

    def sample_latent(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` latent vectors y (n, 6)."""
        comp = rng.choice(self.n_components, size=n, p=self.weights)
        out = np.empty((n, 6))
        for k in range(self.n_components):
            sel = comp == k
            out[sel] = rng.multivariate_normal(self.means[k], self.cov[k], size=int(sel.sum()))
        return out

    def sample_raw(self, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Draw ``n`` cells' raw parameters from the prior."""
        return raw_from_latent(self.sample_latent(n, rng), self.log_area_ratio)


def _from_log_normals(
    mu_x: np.ndarray, sd_x: np.ndarray, log_area_ratio: float
) -> tuple[np.ndarray, np.ndarray]:
    T = _T()
    mean = T @ mu_x
    mean[0] += log_area_ratio
    cov = T @ np.diag(np.maximum(sd_x, MIN_SIGMA_LOG) ** 2) @ T.T
    return mean, cov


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
    mu = np.empty(3)
    sd = np.empty(3)
    for i, n in enumerate(names):
        m = np.array([_class_log_normal(scene, p, n)[0] for p in scene.populations])
        s = np.array([_class_log_normal(scene, p, n)[1] for p in scene.populations])
        mu[i] = float(w @ m)
        sd[i] = math.sqrt(float(w @ (s**2 + (m - mu[i]) ** 2)))
    return mu, sd


def broad_prior(scene: Scene, sigma_log: float = 1.0) -> Prior:
    """Default prior: broad log-normals on C, k_b, l_b; the scene's priors on e₀, e₁, α."""
    if not (sigma_log > 0 and math.isfinite(sigma_log)):
        raise ValueError(f"sigma_log = {sigma_log!r}: must be a positive finite number")
    c = scene.cell
    mu_b = np.log([c.brush_density_per_m2, c.brush_stiffness_N_per_m, c.brush_length_m])
    mu_n, sd_n = _nuisance(scene)
    mean, cov = _from_log_normals(
        np.concatenate([mu_b, mu_n]),
        np.concatenate([np.full(3, sigma_log), sd_n]),
        math.log(c.area_ratio),
    )
    return Prior("broad", np.ones(1), mean[None], cov[None], math.log(c.area_ratio), ("all",))


def population_prior(scene: Scene) -> Prior:
    """The scene's population mixture as the prior (one Gaussian per class)."""
    if not scene.populations:
        raise ValueError(f"scene {scene.name!r} has no [population.*] tables; use the broad prior")
    means, covs = [], []
    la = math.log(scene.cell.area_ratio)
    for p in scene.populations:
        if "area_ratio" in p.params or "cell_length_m" in p.params:
            raise ValueError(
                f"scene {scene.name!r}, class {p.label!r}: area_ratio and cell_length_m are "
                "known constants of the inference model; they must not vary by class"
            )
        mu = np.empty(6)
        sd = np.empty(6)
        for i, n in enumerate(RAW):
            mu[i], sd[i] = _class_log_normal(scene, p, n)
        m, cv = _from_log_normals(mu, sd, la)
        means.append(m)
        covs.append(cv)
    w = np.array([p.prior for p in scene.populations], dtype=np.float64)
    return Prior(
        "population",
        w / w.sum(),
        np.array(means),
        np.array(covs),
        la,
        tuple(p.label for p in scene.populations),
    )


def make_prior(scene: Scene, kind: str = "broad") -> Prior:
    """``broad`` or ``population`` prior of ``scene``."""
    if kind == "broad":
        return broad_prior(scene)
    if kind == "population":
        return population_prior(scene)
    raise ValueError(f"prior = {kind!r}; expected one of {', '.join(PRIOR_KINDS)}")


def raw_from_latent(y: np.ndarray, log_area_ratio: float) -> dict[str, np.ndarray]:
    """Raw parameters from sampler coordinates (last axis of ``y`` has length 6)."""
    y = np.asarray(y, dtype=np.float64)
    lb = y[..., 1]
    s = y[..., 0] - log_area_ratio - lb  # log C + log k_b
    d = y[..., 2]
    return {
        "brush_density_per_m2": np.exp(0.5 * (s + d)),
        "brush_stiffness_N_per_m": np.exp(0.5 * (s - d)),
        "brush_length_m": np.exp(lb),
        "e0_Pa": np.exp(y[..., 3]),
        "e1_Pa": np.exp(y[..., 4]),
        "alpha_per_s": np.exp(y[..., 5]),
    }


def y_from_latent(w, xp=np):
    """Prior coordinates y and log|det ∂y/∂w| from sampler coordinates w (last axis 6).

    The features see the brush in series with the SLS over the length l_v
    (l_b cancels at fixed K: the strain length L and the factor r = L/l_v of
    Eq. 8 divide out of Z = S E*(iω)/L and of the quasi-static law). The
    sampler therefore moves in the relaxed and glassy series moduli
    a = K e₀/(K + e₀), g = K E₂/(K + E₂) (E₂ = e₀ + e₁; a = e₀ᵢ/r, g = (e₀ᵢ + e₁ᵢ)/r
    of Eq. 10) and the cell rate αᵢ = α(K + e₀)/(K + E₂), with
    w = (log a, log(g − a), log αᵢ, u = log(K/E₂), log l_b, log C − log k_b).
    Inverse: K = g(1 + eᵘ), 1/e₀ = 1/a − 1/K, 1/E₂ = 1/g − 1/K, e₁ = E₂ − e₀,
    α = αᵢ(K + E₂)/(K + e₀). The map is one-to-one onto K > g > a > 0, and
    log|det J| = log(g − a) − 2 log g − log a + log σ(u) + log e₀ + 2 log E₂ − log e₁
    (σ the logistic function; a chain of triangular Jacobians).
    """
    a = xp.exp(w[..., 0])
    gma = xp.exp(w[..., 1])
    g = a + gma
    u = w[..., 3]
    logK = xp.log(g) + xp.log1p(xp.exp(u))
    K = xp.exp(logK)
    e0 = 1.0 / (1.0 / a - 1.0 / K)
    E2 = 1.0 / (1.0 / g - 1.0 / K)
    e1 = E2 - e0
    log_alpha = w[..., 2] + xp.log(K + E2) - xp.log(K + e0)
    parts = [logK, w[..., 4], w[..., 5], xp.log(e0), xp.log(e1), log_alpha]
    y = xp.stack(parts, axis=-1)
    log_sig = -xp.log1p(xp.exp(-u))
    logdet = (
        w[..., 1] - 2 * xp.log(g) - w[..., 0] + log_sig + xp.log(e0) + 2 * xp.log(E2) - xp.log(e1)
    )
    return y, logdet


def latent_from_y(y: np.ndarray) -> np.ndarray:
    """Inverse of :func:`y_from_latent` (NumPy)."""
    y = np.asarray(y, dtype=np.float64)
    K, e0, e1, alpha = (np.exp(y[..., i]) for i in (0, 3, 4, 5))
    E2 = e0 + e1
    a = K * e0 / (K + e0)
    gma = K**2 * e1 / ((K + E2) * (K + e0))
    ai = alpha * (K + e0) / (K + E2)
    return np.stack(
        [np.log(a), np.log(gma), np.log(ai), np.log(K / E2), y[..., 1], y[..., 2]], axis=-1
    )


def prior_logp_y(y, prior: Prior, xp=np):
    """log density of the Gaussian mixture prior at y (up to a constant)."""
    terms = []
    for k in range(prior.n_components):
        P = np.linalg.inv(prior.cov[k])
        _, logdet = np.linalg.slogdet(prior.cov[k])
        d = y - prior.means[k]
        quad = xp.sum(xp.dot(d, P) * d, axis=-1)
        terms.append(np.log(prior.weights[k]) - 0.5 * logdet - 0.5 * quad)
    if len(terms) == 1:
        return terms[0]
    st = xp.stack(terms, axis=0)
    m = xp.max(st, axis=0)
    return m + xp.log(xp.sum(xp.exp(st - m), axis=0))


def latent_from_raw(raw: dict[str, np.ndarray], log_area_ratio: float) -> np.ndarray:
    """Inverse of :func:`raw_from_latent`."""
    x = np.stack([np.log(np.asarray(raw[n], dtype=np.float64)) for n in RAW], axis=-1)
    y = x @ _T().T
    y[..., 0] += log_area_ratio
    return y
