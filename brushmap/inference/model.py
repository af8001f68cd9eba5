"""The PyMC model of one scene and one set of observed channels.

Generative model (per cell)
---------------------------
* prior: y ~ Σ_k w_k N(μ_k, Σ_k) in the prior coordinates of
  :mod:`brushmap.inference.priors` (log λE_b, log l_b, log C − log k_b,
  log e₀, log e₁, log α); λ, l_v, the cantilever and the protocol are known
  scene constants. NUTS moves in the sampler coordinates w of
  :func:`~brushmap.inference.priors.y_from_latent` (series moduli, cell rate,
  and the prior-only directions), with the prior density and the Jacobian as a
  ``pm.Potential`` on a ``pm.Flat`` vector ``w``.
* forward map: f(θ) = the steady-state route, stage 1, in PyTensor
  (:func:`brushmap.inference.steady_pt.steady_features`).
* likelihood: the scene's feature-noise model (MODEL.md §7,
  :func:`brushmap.data.population.feature_noise_sd`),
  obs ~ N(f(θ), sd(f(θ))²) with sd² = (rel·|f|)² + floor², the relative part on
  magnitudes only; the phase residual is wrapped to (−π, π] first.
  Only the channels the cell has enter; ``peak_interval_Hz`` never does (see
  :data:`brushmap.inference.steady_pt.LIKELIHOOD_FEATURES`).

A model is built once per (scene, channel set) and its observed values are
``pm.Data`` containers, so it is compiled once and re-run per cell with new
data (:mod:`brushmap.inference.sampling`). With ``n_cells`` it is instead
vectorised over a ``cell`` dimension, with a 0/1 mask per cell and channel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..data.population import feature_noise_sd
from ..scene import Noise, Scene
from .priors import LATENT, Prior, latent_from_y, prior_logp_y, y_from_latent
from .steady_pt import SteadyConstants, steady_constants, steady_features, wrap_phase

__all__ = ["ModelSpec", "build_model", "likelihood_features", "noise_parameters"]


def noise_parameters(name: str, noise: Noise) -> tuple[float, float]:
    """(relative, floor) of feature ``name``, read off :func:`feature_noise_sd`."""
    floor = float(feature_noise_sd(name, np.array([0.0]), noise)[0])
    one = float(feature_noise_sd(name, np.array([1.0]), noise)[0])
    rel = float(np.sqrt(max(one**2 - floor**2, 0.0)))
    return rel, floor


def likelihood_features(scene: Scene) -> tuple[str, ...]:
    """Features of ``scene`` that may enter the likelihood (not ``peak_interval_Hz``)."""
    c = steady_constants(scene)
    given = c.feature_names()
    return tuple(f for f in scene.features if f in given and f != "peak_interval_Hz")


@dataclass
class ModelSpec:
    """A built model and what it needs: ``model``, ``channels``, data names, constants."""

    model: object
    channels: tuple[str, ...]
    data_names: dict[str, str]
    constants: SteadyConstants
    prior: Prior
    n_cells: int | None


def _logp_terms(pt, feats, obs, channels, noise: Noise, mask=None):
    terms = []
    for ch in channels:
        f = feats[ch]
        rel, floor = noise_parameters(ch, noise)
        sd = pt.sqrt((rel * f) ** 2 + floor**2)
        resid = obs[ch] - f
        if ch.endswith("_rad"):
            resid = wrap_phase(resid, pt)
        lp = -0.5 * (resid / sd) ** 2 - pt.log(sd) - 0.5 * np.log(2 * np.pi)
        terms.append(lp if mask is None else lp * mask[ch])
    return terms


def build_model(
    scene: Scene,
    channels: Sequence[str],
    prior: Prior,
    *,
    n_cells: int | None = None,
    observed: dict[str, np.ndarray] | None = None,
):
    """Build the PyMC model for ``channels`` (one cell, or ``n_cells`` batched).

    Parameters
    ----------
    scene
        Gives the constants (cantilever, protocol, λ, l_v) and the noise model.
    channels
        Observed features entering the likelihood (subset of
        :func:`likelihood_features`; may be empty for a prior-only model).
    prior
        :class:`~brushmap.inference.priors.Prior` in sampler coordinates.
    n_cells
        ``None``: scalar data containers ``obs_<feature>`` (per-cell re-run).
        An integer: containers of shape (n_cells,) plus ``mask_<feature>``
        (1 where the cell has the channel), latent of dims ("cell", "latent").
    observed
        Initial container values (default: a typical value per channel).

    Returns
    -------
    ModelSpec
    """
    import pymc as pm
    import pytensor.tensor as pt

    allowed = likelihood_features(scene)
    for ch in channels:
        if ch not in allowed:
            raise ValueError(
                f"channel {ch!r} cannot enter the likelihood of scene {scene.name!r}; "
                f"allowed: {', '.join(allowed)}"
            )
    c = steady_constants(scene)
    coords = {"latent": list(LATENT)}
    batched = n_cells is not None
    if batched:
        coords["cell"] = np.arange(n_cells)
    observed = observed or {}
    with pm.Model(coords=coords) as model:
        dims = ("cell", "latent") if batched else ("latent",)
        w0 = latent_from_y(prior.means[np.argmax(prior.weights)])
        init = np.broadcast_to(w0, (n_cells, 6)) if batched else w0
        w = pm.Flat("w", dims=dims, initval=init)
        y, logdet = y_from_latent(w, pt)
        pm.Potential("prior", pt.sum(prior_logp_y(y, prior, pt) + logdet))
        K = pt.exp(y[..., 0])
        lb = pt.exp(y[..., 1])
        e0 = pt.exp(y[..., 3])
        e1 = pt.exp(y[..., 4])
        alpha = pt.exp(y[..., 5])
        feats = steady_features(K, lb, e0, e1, alpha, c, names=list(channels), xp=pt)
        obs, mask, names = {}, {}, {}
        for ch in channels:
            nm = f"obs_{ch}"
            names[ch] = nm
            if batched:
                v = np.asarray(observed.get(ch, np.zeros(n_cells)), dtype=np.float64)
                m = np.isfinite(v).astype(np.float64)
                obs[ch] = pm.Data(nm, np.where(m > 0, v, 0.0), dims="cell")
                mask[ch] = pm.Data(f"mask_{ch}", m, dims="cell")
            else:
                obs[ch] = pm.Data(nm, np.float64(observed.get(ch, 0.0)))
        terms = _logp_terms(pt, feats, obs, channels, scene.noise, mask if batched else None)
        if terms:
            pm.Potential("loglike", sum(pt.sum(t) for t in terms))
    return ModelSpec(model, tuple(channels), names, c, prior, n_cells)
