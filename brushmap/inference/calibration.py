"""Calibration of the posterior on synthetic cells with known truth.

Truth is drawn from the distribution the model uses as its prior, so that
HDI coverage is a fair check (a calibrated posterior covers the truth with
the HDI probability, averaged over the prior):

* ``population`` prior: cells from :func:`brushmap.data.synthetic.population.make_population`
  (the data code: its own draws, the project's NumPy steady route, its noise);
  the cancerous cells' double brush is included in the truth — in stage 1 the
  short brush does not change the features, so the long-brush parameters are
  the truth of ``brush_*``.
* ``broad`` prior: parameters from the broad prior, features from
  :func:`brushmap.forward.features.scene_features` plus
  :func:`brushmap.data.synthetic.noise.add_feature_noise`.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pandas as pd

from ..data.synthetic.noise import add_feature_noise
from ..data.synthetic.params import cell_params_from_table
from ..data.synthetic.population import make_population
from ..forward.features import scene_features
from ..scene import Scene
from .model import likelihood_features
from .posterior import QUANTITIES, quantity_names, scene_derived_quantities
from .priors import make_prior
from .run import infer_cells
from .sampling import SamplerSettings

__all__ = ["calibrate", "coverage", "rank_uniformity_pvalues", "sbc_ranks", "synthetic_cells"]


def synthetic_cells(scene: Scene, prior_kind: str, n: int, seed: int) -> pd.DataFrame:
    """Truth (raw + derived) and noisy features for ``n`` cells drawn from the model's prior."""
    if prior_kind == "population":
        df = make_population(scene, n, seed)
    else:
        ss = np.random.SeedSequence(seed)
        r1, r2 = (np.random.default_rng(s) for s in ss.spawn(2))
        raw = make_prior(scene, "broad").sample_raw(n, r1)
        raw.pop("class_index")
        df = pd.DataFrame({"cell_id": np.arange(n), **raw})
        cell = cell_params_from_table(df, scene.cell, src="calibration")
        feats = add_feature_noise(scene_features(scene, cell, "steady"), scene.noise, r2)
        for k, v in feats.items():
            df[k] = v
    truth = {k: df[k].to_numpy(dtype=np.float64) for k in QUANTITIES[:6]}
    der = scene_derived_quantities(truth, scene)
    for k, v in der.items():
        df[f"true_{k}"] = v
    return df


def _truth(table: pd.DataFrame, q: str) -> np.ndarray:
    """True values of quantity ``q`` (column ``true_<q>`` where carried, else ``q``)."""
    return (table[f"true_{q}"] if f"true_{q}" in table else table[q]).to_numpy(dtype=np.float64)


def coverage(summary: pd.DataFrame, truth: pd.DataFrame, quantities=QUANTITIES) -> dict[str, float]:
    """Fraction of (sampled) cells whose HDI holds the truth, per quantity."""
    ok = ~summary["skipped"].to_numpy(dtype=bool)
    out = {}
    for q in quantities:
        t = _truth(truth, q)[ok]
        lo = summary[f"{q}_hdi_low"].to_numpy(dtype=np.float64)[ok]
        hi = summary[f"{q}_hdi_high"].to_numpy(dtype=np.float64)[ok]
        out[q] = float(np.mean((t >= lo) & (t <= hi)))
    return out


def calibrate(
    scene: Scene,
    prior_kind: str = "population",
    n: int = 100,
    seed: int = 0,
    settings: SamplerSettings | None = None,
    *,
    hdi_prob: float = 0.9,
    runner=None,
) -> tuple[pd.DataFrame, dict[str, float], float]:
    """Infer ``n`` synthetic cells; returns (summary, coverage per quantity, wall time).

    ``settings`` (:class:`~brushmap.inference.sampling.SamplerSettings`, default
    batched NUTS 4 × 1000 + 200) run with ``seed`` as their seed; ``runner`` as in
    :func:`~brushmap.inference.run.infer_cells` (None: this process).
    """
    _, res, wall = _infer_synthetic(
        scene, prior_kind, n, seed, settings, carry=True, hdi_prob=hdi_prob, runner=runner
    )
    return res.summary, coverage(res.summary, res.summary, quantity_names(scene)), wall


def _infer_synthetic(
    scene: Scene, prior_kind: str, n: int, seed: int, settings, *, carry=False, **kw
):
    """(truth table, :func:`infer_cells` result, wall seconds) for ``n`` cells drawn
    from the model's prior (the truth columns are carried into the summary if ``carry``)."""
    df = synthetic_cells(scene, prior_kind, n, seed)
    ch = list(likelihood_features(scene))
    t0 = time.perf_counter()
    res = infer_cells(
        scene,
        make_prior(scene, prior_kind),
        df[ch],
        df["cell_id"].to_numpy(),
        replace(settings or SamplerSettings(), seed=seed),
        carried=df if carry else None,
        **kw,
    )
    return df, res, time.perf_counter() - t0


def sbc_ranks(
    scene: Scene,
    prior_kind: str = "population",
    n: int = 300,
    seed: int = 0,
    settings: SamplerSettings | None = None,
    *,
    n_ranks: int = 99,
    runner=None,
) -> tuple[pd.DataFrame, float]:
    """Simulation-based calibration (Talts et al. 2018, arXiv:1804.06788).

    For ``n`` cells drawn from the model's prior, the rank of each true
    quantity among ``n_ranks`` posterior draws (evenly spaced over the pooled
    chains, which thins away most autocorrelation) is uniform on 0 … n_ranks
    when the sampler is correct. Returns (ranks: one column per quantity, one
    row per cell; wall seconds). ``settings`` as in :func:`calibrate`.
    """
    # every draw kept: the ranks are taken among evenly spaced draws of the full chains
    df, res, wall = _infer_synthetic(scene, prior_kind, n, seed, settings, runner=runner, thin=1)
    post = res.idata.posterior
    out = {}
    for q in quantity_names(scene):
        t = _truth(df, q)
        d = post[q].transpose("cell", "chain", "draw").to_numpy().reshape(n, -1)
        pick = np.linspace(0, d.shape[1] - 1, n_ranks).round().astype(int)
        out[q] = (d[:, pick].astype(np.float64) < t[:, None]).sum(axis=1)
    return pd.DataFrame(out), wall


def rank_uniformity_pvalues(ranks: pd.DataFrame, n_ranks: int = 99, bins: int = 10) -> dict:
    """χ² test p-value of uniform ranks (0 … n_ranks in ``bins`` equal bins) per quantity."""
    from scipy.stats import chisquare

    edges = np.linspace(0, n_ranks + 1, bins + 1)
    out = {}
    for q in ranks.columns:
        h, _ = np.histogram(ranks[q].to_numpy(), bins=edges)
        out[q] = float(chisquare(h).pvalue)
    return out
