"""Synthetic populations of normal and cancerous cells (MODEL.md §7).

Each class of the scene's ``[population.*]`` tables gives, per parameter, a
log-normal distribution (median and σ of the log; ``{mean, sd}`` entries are
moment-matched). Parameters a class does not list take the scene's ``[cell]``
defaults. Labels are drawn with the class priors.

Noise model (Decision)
----------------------
Each feature gets independent Gaussian noise whose standard deviation adds a
relative part and an absolute floor in quadrature,
sd² = (relative·|x|)² + floor². The relative part applies to magnitudes
(forces, amplitudes, rates); phases and frequencies get their absolute floor
only (a 2 % "relative" error of an angle or of the 100 Hz peak interval has no
physical meaning). Floors: 1e-14 N (force), 1.5e-12 m (amplitudes), 1e-3 rad
(phase), 0.125 Hz (one frequency bin), ``rate_per_s`` for rates.

Reproducibility: one ``numpy.random.SeedSequence(seed)`` is split into
independent streams for labels, parameters and noise; the same seed gives the
same table on any machine.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..forward.features import scene_features
from ..scene import Noise, Scene, SceneError
from .params import PARAM_COLUMNS, cell_params_from_table, derived_columns

__all__ = ["feature_noise_sd", "add_feature_noise", "sample_parameters", "make_population"]


def _floor_and_relative(name: str, noise: Noise) -> tuple[float, float]:
    if name.endswith("_N"):
        return noise.force_N, noise.relative
    if name.endswith("_m"):
        return noise.amplitude_m, noise.relative
    if name.endswith("_rad"):
        return noise.phase_rad, 0.0
    if name.endswith("_Hz"):
        return noise.frequency_Hz, 0.0
    if name.endswith("_per_s"):
        return noise.rate_per_s, noise.relative
    raise KeyError(f"no noise model for feature {name!r}")


def feature_noise_sd(name: str, values: np.ndarray, noise: Noise) -> np.ndarray:
    """Standard deviation of the measurement noise of feature ``name`` at ``values``."""
    floor, rel = _floor_and_relative(name, noise)
    return np.sqrt((rel * np.abs(values)) ** 2 + floor**2)


def add_feature_noise(
    features: dict[str, np.ndarray], noise: Noise, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Noisy copy of a feature dict (features in sorted order for a stable stream)."""
    out = {}
    for k in sorted(features):
        v = np.asarray(features[k], dtype=np.float64)
        out[k] = v + feature_noise_sd(k, v, noise) * rng.standard_normal(v.shape)
    return {k: out[k] for k in features}


def sample_parameters(
    scene: Scene, n: int, rng: np.random.Generator, labels: np.ndarray | None = None
) -> pd.DataFrame:
    """Draw ``n`` cells from the scene's populations.

    Returns a DataFrame with ``cell_id``, ``label`` and every parameter column.
    ``labels`` (array of class labels) fixes the classes instead of drawing them.
    """
    pops = scene.populations
    if not pops:
        raise SceneError(f"{scene.source}: scene {scene.name!r} has no [population.*] tables")
    names = [p.label for p in pops]
    rng_lab, rng_par = rng.spawn(2)
    if labels is None:
        priors = np.array([p.prior for p in pops])
        idx = rng_lab.choice(len(pops), size=n, p=priors)
    else:
        idx = np.array([names.index(str(lab)) for lab in labels])
    cols: dict[str, np.ndarray] = {}
    z = rng_par.standard_normal((len(PARAM_COLUMNS), n))
    for j, name in enumerate(PARAM_COLUMNS):
        med = np.empty(n)
        sig = np.zeros(n)
        for k, p in enumerate(pops):
            sel = idx == k
            if name in p.params:
                med[sel] = p.params[name].median
                sig[sel] = p.params[name].sigma_log
            else:
                dv = getattr(scene.cell, name)
                med[sel] = np.nan if dv is None else dv
        cols[name] = med * np.exp(sig * z[j])
    # a generic two-stage law is only written when some class gives one
    for name in ("brush_stiffness_stage2_N_per_m", "critical_brush_strain"):
        if np.all(np.isnan(cols[name]) | np.isinf(cols[name])):
            del cols[name]
    df = pd.DataFrame(
        {"cell_id": np.arange(n), "label": np.array(names, dtype=object)[idx], **cols}
    )
    return df


def make_population(
    scene: Scene, n: int, seed: int, *, noisy: bool = True, route: str = "steady"
) -> pd.DataFrame:
    """A synthetic population: truth, derived moduli and (noisy) features per cell.

    Columns: ``cell_id``, ``label``, the parameters, ``brush_modulus_Pa``,
    ``effective_brush_modulus_Pa``, then the scene's features (with measurement
    noise unless ``noisy=False``).
    """
    if n < 1:
        raise ValueError(f"n = {n}: a population needs at least one cell")
    ss = np.random.SeedSequence(seed)
    rng_pop, rng_noise = (np.random.default_rng(s) for s in ss.spawn(2))
    df = sample_parameters(scene, n, rng_pop)
    cell = cell_params_from_table(df.drop(columns=["label"]), scene.cell, src="population")
    for k, v in derived_columns(cell).items():
        df[k] = v
    feats = scene_features(scene, cell, route)
    if noisy:
        feats = add_feature_noise(feats, scene.noise, rng_noise)
    for k, v in feats.items():
        df[k] = v
    return df
