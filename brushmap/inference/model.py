"""The PyMC model of one scene and one set of observed channels.

Generative model (per cell)
---------------------------
* parameters: z = (log K, log e₀, log e₁, log α) with the scene's prior
  (a mixture of diagonal Gaussians, one per class, the class marginalised by
  log-sum-exp; :mod:`brushmap.inference.priors`); K is the brush modulus of Eq. 8,
  λE_b under the scene's ``series_strain = "printed"`` and λ C k_b l_v under
  ``"consistent"`` (MODEL.md §3). C, k_b, l_b do not enter: the features see them
  only through K, and their conditional given K is drawn exactly after sampling
  (:func:`~brushmap.inference.priors.raw_from_z`).
  λ, l_v, the cantilever and the protocol are known scene constants.
* sampler coordinates: ξ ∈ ℝ⁴ (``pm.Flat``), ψ = m + Lξ with the per-cell
  whitening ``centre`` m and ``chol`` L passed as data, z = z(ψ)
  (:func:`~brushmap.inference.priors.z_from_psi`; |∂z/∂ψ| = 1 identically, so the
  prior density of z is the density of ψ).
* forward map: the steady-state route, stage 1, in the series moduli (a, g, αᵢ)
  (:func:`brushmap.inference.steady_pt.series_features`; real arithmetic for the
  complex terms). For a measured (``segmented``) scene: ``qs_force_N`` at the
  approach's indentation δ* and the steady response of every modulation segment
  (:mod:`brushmap.forward.segmented_steady`).
* likelihood: the scene's feature-noise model (MODEL.md §7 revised,
  :func:`brushmap.data.synthetic.noise.feature_noise_sd`, the same function the populations
  draw from), obs ~ N(f(θ), sd(f(θ))²): sd(A)² = σ_A² + (r A)² for amplitudes,
  sd(φ)² = (σ_A/A)² + σ_φ0² for a phase (A: the model's amplitude of the same
  component, capped at π/√3), (r f)² + floor² for forces. The phase residual is
  wrapped to (−π, π] first. (The data are moduli of complex amplitudes, Rice
  distributed; for the HF amplitude A ≫ σ_A, where the Rice and the normal agree,
  and the LF amplitude A ≪ σ_A carries no information either way.)
  Only the channels the cell has enter; ``peak_interval_Hz`` never does (see
  :data:`brushmap.inference.steady_pt.LIKELIHOOD_FEATURES`).

A model is built once per (scene, prior, channel set); observed values and the
whitening are ``pm.Data`` containers, so it is compiled once and re-run per cell
(:mod:`brushmap.inference.sampling`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..data.synthetic.noise import feature_noise_sd, noise_floor, with_partners
from ..scene import Noise, Scene
from .priors import Prior, prior_logp_parts, psi_from_z, z_parts_from_psi
from .steady_pt import SteadyConstants, series_features, steady_constants, wrap_phase

__all__ = [
    "ModelSpec",
    "build_model",
    "log_likelihood",
    "log_posterior_psi",
    "likelihood_features",
    "model_features",
    "noise_parameters",
    "whitening_data",
]


def noise_parameters(name: str, noise: Noise) -> float:
    """Absolute noise floor of feature ``name``; raises ``KeyError`` for a channel
    without a noise model (:func:`brushmap.data.synthetic.noise.noise_floor`)."""
    return noise_floor(name, noise)


#: Channels the model computes but that never enter the likelihood by default
#: (``peak_interval_Hz``, see steady_pt). Also left out: ``relax_force_initial_N`` of a
#: hold after a *triggered* approach, which is the trigger setpoint F_sp for every cell
#: (MODEL.md §9) — predicted and checked by the posterior predictive, not fitted.
NOT_LIKELIHOOD = ("peak_interval_Hz",)


def likelihood_features(scene: Scene) -> tuple[str, ...]:
    """Features of ``scene`` that enter the likelihood by default: its channels (all the
    protocol gives when it names none), those the model computes, not
    :data:`NOT_LIKELIHOOD`. A measured scene with a constant-height hold after its
    approach puts ``relax_force_final_N`` and ``relax_rate_per_s`` in (and
    ``relax_force_initial_N`` unless the approach is triggered)
    (issue 21 §5; :func:`brushmap.forward.segmented_steady.hold_relaxation`)."""
    c = steady_constants(scene)
    given = c.feature_names()
    skip = set(NOT_LIKELIHOOD)
    if np.isfinite(getattr(c, "setpoint_N", np.nan)):
        skip.add("relax_force_initial_N")
    return tuple(f for f in scene.features if f in given and f not in skip)


def model_features(scene: Scene) -> tuple[str, ...]:
    """Every feature of the scene's protocol the model computes (not ``peak_interval_Hz``):
    what ``--channels`` may choose from and what the posterior predictive check covers,
    whether or not the scene's ``channels`` put it in the likelihood."""
    from ..scene import protocol_features

    given = steady_constants(scene).feature_names()
    return tuple(
        f for f in protocol_features(scene.protocol) if f in given and f != "peak_interval_Hz"
    )


def log_likelihood(feats, obs, channels, noise: Noise, xp=np, mask=None):
    """Σ over channels of log N(obs | f, sd(f)²) (``mask[ch]`` 0/1 drops a channel).

    ``feats`` must hold the amplitude of every phase channel (its sd depends on it).
    """
    total = 0.0
    for ch in channels:
        f = feats[ch]
        sd = feature_noise_sd(ch, f, noise, feats, xp=xp)
        resid = obs[ch] - f
        if ch.endswith("_rad"):
            resid = wrap_phase(resid, xp)
        lp = -0.5 * (resid / sd) ** 2 - xp.log(sd) - 0.5 * np.log(2 * np.pi)
        total = total + (lp if mask is None else lp * mask[ch])
    return total


def log_posterior_psi(
    psi, obs, channels, prior: Prior, c: SteadyConstants, noise, xp=np, mask=None
):
    """Unnormalised log posterior density of ψ (last axis 4, or a tuple of its four
    components; |∂z/∂ψ| = 1)."""
    parts = tuple(psi) if isinstance(psi, (tuple, list)) else tuple(psi[..., i] for i in range(4))
    zs, _, (a, g, ai) = z_parts_from_psi(*parts, xp=xp)
    lp = prior_logp_parts(zs, prior, xp)
    if channels:
        feats = series_features(a, g, ai, c, names=with_partners(channels), xp=xp)
        lp = lp + log_likelihood(feats, obs, channels, noise, xp, mask)
    return lp


@dataclass
class ModelSpec:
    """A built model and what it needs: ``model``, ``channels``, data names, constants."""

    model: object
    channels: tuple[str, ...]
    data_names: dict[str, str]
    constants: SteadyConstants
    prior: Prior


def build_model(scene: Scene, channels: Sequence[str], prior: Prior):
    """Build the per-cell PyMC model for ``channels`` (compiled once, re-run per cell).

    Data containers (all scalar): ``obs_<feature>``, ``centre_<i>`` and the lower
    triangle ``chol_<ij>`` of the whitening ψ = centre + chol·ξ
    (:func:`whitening_data`). Free variables: ``xi_0`` … ``xi_3``.
    ``channels`` may be empty (a prior-only model).
    """
    import pymc as pm
    import pytensor.tensor as pt

    allowed = model_features(scene)
    for ch in channels:
        if ch not in allowed:
            raise ValueError(
                f"channel {ch!r} cannot enter the likelihood of scene {scene.name!r}; "
                f"allowed: {', '.join(allowed)}"
            )
    c = steady_constants(scene)
    m0, _ = prior.moments()
    c0 = psi_from_z(m0)
    with pm.Model() as model:
        # scalars only: the whole log density is elementwise and fuses into one kernel
        centre = [pm.Data(f"centre_{i}", np.float64(c0[i])) for i in range(4)]
        chol = {
            (i, j): pm.Data(f"chol_{i}{j}", np.float64(0.5 if i == j else 0.0))
            for i in range(4)
            for j in range(i + 1)
        }
        xi = [pm.Flat(f"xi_{i}", initval=np.float64(0.0)) for i in range(4)]
        psi = tuple(centre[i] + sum(chol[i, j] * xi[j] for j in range(i + 1)) for i in range(4))
        obs, names = {}, {}
        for ch in channels:
            names[ch] = f"obs_{ch}"
            obs[ch] = pm.Data(names[ch], np.float64(0.0))
        lp = log_posterior_psi(psi, obs, tuple(channels), prior, c, scene.noise, xp=pt)
        pm.Potential("logp", lp)
    return ModelSpec(model, tuple(channels), names, c, prior)


def whitening_data(centre: np.ndarray, chol: np.ndarray) -> dict[str, float]:
    """``with_data`` keyword arguments of one cell's whitening (centre (4,), chol (4, 4))."""
    out = {f"centre_{i}": float(centre[i]) for i in range(4)}
    out.update({f"chol_{i}{j}": float(chol[i, j]) for i in range(4) for j in range(i + 1)})
    return out
