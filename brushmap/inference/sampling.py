"""Posterior sampling per cell: nutpie NUTS compiled once, re-run per cell; ADVI batched.

Decision (sampler)
------------------
``nuts`` (default): one model per (scene, channel set) is compiled once with
``nutpie.compile_pymc_model`` and re-run per cell with
``compiled.with_data(obs_<feature>=value)`` — never compiled per cell; each
cell gets its own step-size and mass-matrix adaptation, so a hard cell cannot
spoil the diagnostics of the others (a batched model shares one step size).
Cells are grouped by the set of channels they have; a cell with none is
skipped (reported, not sampled).

``advi``: mean-field ADVI (``pymc.fit``) on one model vectorised over a
``cell`` dimension, with a 0/1 mask per cell and channel — a fast
approximation for the error-versus-time report, not a replacement for NUTS.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..scene import Scene
from .model import build_model
from .priors import Prior

__all__ = ["Fit", "channel_sets", "fit_cells"]

METHODS = ("nuts", "advi")


@dataclass
class Fit:
    """Sampler output for n cells.

    ``latent`` (n, chains, draws, 6) sampler coordinates w (NaN for skipped
    cells); ``diverging`` (n, chains, draws); ``stats`` other sample stats of the
    same shape; ``skipped`` cells without channels; ``channels`` per cell (tuple).
    """

    latent: np.ndarray
    diverging: np.ndarray
    stats: dict[str, np.ndarray]
    skipped: np.ndarray
    channels: list[tuple[str, ...]]
    method: str
    wall_time_s: float
    compile_time_s: float
    sample_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))


def channel_sets(obs: pd.DataFrame, channels: Sequence[str]) -> list[tuple[str, ...]]:
    """The channels each row of ``obs`` has (finite values), in ``channels`` order."""
    fin = np.isfinite(obs[list(channels)].to_numpy(dtype=np.float64))
    return [tuple(c for c, ok in zip(channels, row, strict=True) if ok) for row in fin]


def _nuts(
    scene: Scene,
    prior: Prior,
    obs: pd.DataFrame,
    sets: list[tuple[str, ...]],
    *,
    draws: int,
    tune: int,
    chains: int,
    seed: int,
    cores: int,
    target_accept: float,
    tick: Callable[[], None] | None,
) -> Fit:
    import nutpie

    n = len(obs)
    lat = np.full((n, chains, draws, 6), np.nan)
    div = np.zeros((n, chains, draws), dtype=bool)
    stat_names = ("n_steps", "step_size", "depth", "energy")
    stats = {k: np.full((n, chains, draws), np.nan) for k in stat_names}
    skipped = np.array([len(s) == 0 for s in sets])
    t_compile = 0.0
    t_cell = np.zeros(n)
    t0 = time.perf_counter()
    for cs in sorted({s for s in sets if s}):
        idx = [i for i, s in enumerate(sets) if s == cs]
        tc = time.perf_counter()
        spec = build_model(scene, cs, prior)
        compiled = nutpie.compile_pymc_model(spec.model)
        t_compile += time.perf_counter() - tc
        for i in idx:
            ts = time.perf_counter()
            data = {spec.data_names[c]: float(obs[c].iloc[i]) for c in cs}
            tr = nutpie.sample(
                compiled.with_data(**data),
                draws=draws,
                tune=tune,
                chains=chains,
                cores=cores,
                seed=int(seed) * 1_000_003 + i,
                progress_bar=False,
                target_accept=target_accept,
                save_warmup=False,
            )
            lat[i] = tr.posterior["w"].values
            ss = tr.sample_stats
            div[i] = ss["diverging"].values
            for k in stat_names:
                if k in ss:
                    stats[k][i] = ss[k].values
            t_cell[i] = time.perf_counter() - ts
            if tick:
                tick()
    for _i in np.nonzero(skipped)[0]:
        if tick:
            tick()
    return Fit(
        lat,
        div,
        stats,
        skipped,
        sets,
        "nuts",
        time.perf_counter() - t0,
        t_compile,
        t_cell,
    )


def _advi(
    scene: Scene,
    prior: Prior,
    obs: pd.DataFrame,
    sets: list[tuple[str, ...]],
    channels: Sequence[str],
    *,
    draws: int,
    chains: int,
    seed: int,
    n_iter: int,
) -> Fit:
    import pymc as pm

    t0 = time.perf_counter()
    n = len(obs)
    used = [c for c in channels if any(c in s for s in sets)]
    observed = {c: obs[c].to_numpy(dtype=np.float64) for c in used}
    spec = build_model(scene, used, prior, n_cells=n, observed=observed)
    with spec.model:
        approx = pm.fit(
            n=n_iter,
            method="advi",
            random_seed=seed,
            progressbar=False,
            obj_optimizer=pm.adam(learning_rate=0.02),
        )
        tr = approx.sample(draws * chains, random_seed=seed)
    w = tr.posterior["w"].values  # (1, draws*chains, n, 6)
    lat = np.moveaxis(w[0].reshape(chains, draws, n, 6), 2, 0).copy()
    skipped = np.array([len(s) == 0 for s in sets])
    lat[skipped] = np.nan
    div = np.zeros((n, chains, draws), dtype=bool)
    wall = time.perf_counter() - t0
    return Fit(lat, div, {}, skipped, sets, "advi", wall, 0.0, np.full(n, wall / max(n, 1)))


def fit_cells(
    scene: Scene,
    prior: Prior,
    obs: pd.DataFrame,
    channels: Sequence[str],
    *,
    method: str = "nuts",
    draws: int = 500,
    tune: int = 500,
    chains: int = 4,
    seed: int = 0,
    cores: int = 2,
    target_accept: float = 0.9,
    advi_iterations: int = 20_000,
    tick: Callable[[], None] | None = None,
) -> Fit:
    """Sample the posterior of every row of ``obs`` (columns = channels; NaN = missing).

    Parameters
    ----------
    scene, prior
        Model definition (:func:`brushmap.inference.model.build_model`).
    obs
        Observed features, one row per cell.
    channels
        Likelihood channels to use where a cell has them.
    method
        ``nuts`` (nutpie, per cell) or ``advi`` (batched mean-field ADVI).
    draws, tune, chains, seed, cores, target_accept
        Sampler settings; ``cores`` threads run the chains of one cell.
    tick
        Called once per finished cell (progress bars).
    """
    if method not in METHODS:
        raise ValueError(f"method = {method!r}; expected one of {', '.join(METHODS)}")
    for name, v, lo in (("draws", draws, 10), ("tune", tune, 0), ("chains", chains, 1)):
        if int(v) != v or v < lo:
            raise ValueError(f"--{name} = {v!r}: must be an integer ≥ {lo}")
    if method == "nuts" and chains < 2:
        raise ValueError("--chains must be ≥ 2 for R-hat")
    sets = channel_sets(obs, channels)
    if method == "nuts":
        return _nuts(
            scene,
            prior,
            obs,
            sets,
            draws=draws,
            tune=tune,
            chains=chains,
            seed=seed,
            cores=cores,
            target_accept=target_accept,
            tick=tick,
        )
    return _advi(
        scene,
        prior,
        obs,
        sets,
        channels,
        draws=draws,
        chains=chains,
        seed=seed,
        n_iter=advi_iterations,
    )
