"""End-to-end inference of a set of cells: fit, derived quantities, InferenceData, summary.

:func:`infer_cells` is the library entry point behind ``brushmap infer``.
Posterior files store float32 (``w`` sampler coordinates, raw parameters and
derived quantities on dims ``(chain, draw, cell)``); ``thin`` keeps every k-th
draw. The prior and prior-predictive groups do not depend on the data and are
stored once, without a ``cell`` dimension. The summary is kept separately.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
import xarray as xr

from .. import __version__
from ..data.population import add_feature_noise
from ..scene import Scene, scene_to_toml
from .model import likelihood_features
from .posterior import DERIVED, QUANTITIES, derived_quantities, summarise
from .priors import LATENT, RAW, Prior, latent_from_y, raw_from_latent, y_from_latent
from .sampling import Fit, fit_cells
from .steady_pt import StageTwoError, steady_constants, steady_features

__all__ = ["InferenceResult", "infer_cells", "quantities_from_latent"]


@dataclass
class InferenceResult:
    """``idata`` (ArviZ InferenceData), ``summary`` (DataFrame), ``fit`` and ``skipped`` ids."""

    idata: object
    summary: pd.DataFrame
    fit: Fit
    skipped: np.ndarray


def quantities_from_latent(w: np.ndarray, scene: Scene, prior: Prior) -> dict[str, np.ndarray]:
    """Raw parameters and derived quantities from sampler coordinates (last axis 6)."""
    y, _ = y_from_latent(np.asarray(w, dtype=np.float64))
    raw = raw_from_latent(y, prior.log_area_ratio)
    omega = 2 * np.pi * scene.protocol.dither_frequency_Hz[0]
    der = derived_quantities(raw, scene.cell.area_ratio, scene.cell.cell_length_m, omega)
    return {**raw, **der}


def _predict(q: dict[str, np.ndarray], scene: Scene, channels, rng) -> dict[str, np.ndarray]:
    c = steady_constants(scene)
    f = steady_features(
        q["effective_brush_modulus_Pa"],
        q["brush_length_m"],
        q["e0_Pa"],
        q["e1_Pa"],
        q["alpha_per_s"],
        c,
        names=list(channels),
    )
    return add_feature_noise(f, scene.noise, rng)


def critical_stress_floor_Pa(scene: Scene, n: int = 4000, seed: int = 0) -> float:
    """0.1 % quantile of the critical stress σ_c over the scene's cells (∞: single stage).

    Drawn from the scene's populations (or its ``[cell]`` default) with the data
    code (:func:`brushmap.data.population.sample_parameters`).
    """
    from ..data.params import cell_params_from_table
    from ..data.population import sample_parameters
    from ..forward.cell import CellParams

    if scene.populations:
        df = sample_parameters(scene, n, np.random.default_rng(seed))
        cell = cell_params_from_table(df.drop(columns=["label"]), scene.cell, src="scene")
    else:
        cd = scene.cell
        kb2 = cd.brush_stiffness_stage2_N_per_m or cd.brush_stiffness_N_per_m
        cell = CellParams.from_arrays(
            **{k: getattr(cd, k) for k in RAW},
            brush_stiffness_stage2_N_per_m=kb2,
            critical_brush_strain=cd.critical_brush_strain,
            area_ratio=cd.area_ratio,
            cell_length_m=cd.cell_length_m,
        )
    sc = cell.stage_operators().critical_stress_Pa
    return float(np.quantile(sc, 1e-3)) if np.isfinite(sc).any() else float("inf")


def _stage_check(features: pd.DataFrame, cell_coord: np.ndarray, scene: Scene) -> None:
    """Stage-1 assumption at run time: every observed quasi-static stress F/S must lie
    below the 0.1 % quantile of the scene's critical stress (else StageTwoError)."""
    if "qs_force_N" not in features:
        return
    floor = critical_stress_floor_Pa(scene)
    if not np.isfinite(floor):
        return
    S = steady_constants(scene).contact_area_m2
    sig = features["qs_force_N"].to_numpy(dtype=np.float64) / S
    with np.errstate(invalid="ignore"):
        over = sig >= floor
    if over.any():
        i = int(np.argmax(over))
        raise StageTwoError(
            f"cell {cell_coord[i]!r}: observed stress qs_force_N/S = {sig[i]:.3g} Pa reaches "
            f"the critical stress of scene {scene.name!r} (0.1 % quantile {floor:.3g} Pa); the "
            "inference model covers stage 1 of the brush law only"
        )


def infer_cells(
    scene: Scene,
    prior: Prior,
    features: pd.DataFrame,
    cell_coord: np.ndarray,
    *,
    carried: pd.DataFrame | None = None,
    map_shape: tuple[int, int] | None = None,
    method: str = "nuts",
    draws: int = 500,
    tune: int = 500,
    chains: int = 4,
    seed: int = 0,
    cores: int = 2,
    hdi_prob: float = 0.94,
    thin: int = 1,
    n_prior: int = 2000,
    target_accept: float = 0.9,
    advi_iterations: int = 20_000,
    tick: Callable[[], None] | None = None,
) -> InferenceResult:
    """Infer every cell (row of ``features``) and build the posterior and the summary.

    Parameters
    ----------
    scene, prior
        Model (see :mod:`brushmap.inference.model`).
    features
        Observed features (columns: likelihood channels; NaN = missing).
    cell_coord
        Coordinate of the ``cell`` dimension (``cell_id`` or pixel index).
    carried
        Columns copied to the front of the summary (one row per cell).
    map_shape
        (ny, nx) for a map input (adds ``y``, ``x`` coordinates on ``cell``).
    method, draws, tune, chains, seed, cores, target_accept
        Sampler settings (:func:`brushmap.inference.sampling.fit_cells`).
    hdi_prob
        Probability of the reported HDIs.
    thin
        Keep every ``thin``-th draw in the posterior file (summary uses all).
    n_prior
        Prior draws for the prior groups and the contraction.
    """
    if int(thin) != thin or thin < 1:
        raise ValueError(f"--thin = {thin!r}: must be an integer ≥ 1")
    channels = [c for c in likelihood_features(scene) if c in features.columns]
    _stage_check(features, np.asarray(cell_coord), scene)
    fit = fit_cells(
        scene,
        prior,
        features,
        channels,
        method=method,
        draws=draws,
        tune=tune,
        chains=chains,
        seed=seed,
        cores=cores,
        target_accept=target_accept,
        advi_iterations=advi_iterations,
        tick=tick,
    )
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    q = quantities_from_latent(fit.latent, scene, prior)  # (n, chains, draws)
    ok = ~fit.skipped
    y_prior = prior.sample_latent(n_prior, rng)
    qp = quantities_from_latent(latent_from_y(y_prior), scene, prior)
    # diagnostics over raw parameters and derived quantities
    import arviz as az

    n = len(features)
    rh = np.full(n, np.nan)
    ess = np.full(n, np.nan)
    if ok.any():
        ds = xr.Dataset({k: (("cell", "chain", "draw"), q[k][ok]) for k in QUANTITIES}).transpose(
            "chain", "draw", "cell"
        )
        if chains >= 2:
            rh[ok] = az.rhat(ds).to_array().max("variable").values
        ess[ok] = az.ess(ds, method="bulk").to_array().min("variable").values
    summ = summarise(
        {k: q[k] for k in QUANTITIES},
        qp,
        fit.diverging.sum(axis=(1, 2)),
        hdi_prob,
        rh,
        ess,
    )
    if fit.method != "nuts":
        summ["diagnostics_ok"] = False
    summ.insert(0, "channels", ["+".join(s) for s in fit.channels])
    summ.insert(1, "skipped", fit.skipped)
    num = [c for c in summ.columns[2:] if summ[c].dtype.kind == "f"]
    summ.loc[fit.skipped, num] = np.nan
    summ.loc[fit.skipped, "diagnostics_ok"] = False
    if carried is not None:
        summ = pd.concat([carried.reset_index(drop=True), summ], axis=1)
    summ.attrs["compile_s"] = fit.compile_time_s
    summ.attrs["wall_time_s"] = fit.wall_time_s
    idata = _inference_data(scene, prior, fit, q, qp, features, cell_coord, map_shape, thin, rng)
    idata.posterior.attrs["hdi_prob"] = hdi_prob
    return InferenceResult(idata, summ, fit, np.asarray(cell_coord)[fit.skipped])


def _inference_data(scene, prior, fit, q, qp, features, cell_coord, map_shape, thin, rng):
    import arviz as az

    n = len(features)
    sl = slice(None, None, thin)
    coords = {"cell": np.asarray(cell_coord)}
    post = {
        k: (("chain", "draw", "cell"), np.moveaxis(q[k][:, :, sl], 0, -1).astype(np.float32))
        for k in QUANTITIES
    }
    post["w"] = (
        ("chain", "draw", "cell", "latent"),
        np.moveaxis(fit.latent[:, :, sl], 0, 2).astype(np.float32),
    )
    nd = post["w"][1].shape[1]
    base = {"chain": np.arange(fit.latent.shape[1]), "draw": np.arange(nd), **coords}
    extra = {}
    if map_shape is not None:
        ny, nx = map_shape
        yy, xx = np.unravel_index(np.arange(n), map_shape)
        extra = {"y": ("cell", yy), "x": ("cell", xx)}
    attrs = {
        "scene": scene_to_toml(scene),
        "prior": prior.kind,
        "method": fit.method,
        "brushmap_version": __version__,
        "sampler_coordinates": ",".join(LATENT),
        "identifiability": (
            "C and k_b enter only through C*k_b; at fixed lambda*E_b the brush length "
            "cancels from every feature (see *_contraction in the summary)"
        ),
    }
    units = {k: k.rsplit("_", 1)[-1] for k in QUANTITIES}
    ds_post = xr.Dataset(post, coords={**base, "latent": list(LATENT), **extra}, attrs=attrs)
    for k in QUANTITIES:
        ds_post[k].attrs["units"] = units[k]
    ss = {"diverging": (("chain", "draw", "cell"), np.moveaxis(fit.diverging[:, :, sl], 0, -1))}
    for k, v in fit.stats.items():
        ss[k] = (("chain", "draw", "cell"), np.moveaxis(v[:, :, sl], 0, -1).astype(np.float32))
    ds_ss = xr.Dataset(ss, coords={**base, **extra})
    ds_obs = xr.Dataset(
        {c: (("cell",), features[c].to_numpy(dtype=np.float64)) for c in features.columns},
        coords={**coords, **extra},
    )
    # posterior predictive (features + noise) from the thinned draws
    ok = ~fit.skipped
    chans = list(features.columns)
    qthin = {k: v[:, :, sl] for k, v in q.items()}
    pp = {c: np.full(qthin["e0_Pa"].shape, np.nan) for c in chans}
    if ok.any():
        pred = _predict({k: v[ok] for k, v in qthin.items()}, scene, chans, rng)
        for c in chans:
            pp[c][ok] = pred[c]
    ds_pp = xr.Dataset(
        {
            c: (("chain", "draw", "cell"), np.moveaxis(pp[c], 0, -1).astype(np.float32))
            for c in chans
        },
        coords={**base, **extra},
    )
    pri = {k: (("chain", "draw"), v[None].astype(np.float32)) for k, v in qp.items()}
    pcoords = {"chain": [0], "draw": np.arange(qp["e0_Pa"].size)}
    ds_prior = xr.Dataset(pri, coords=pcoords, attrs={"prior": prior.kind})
    ppr = _predict(qp, scene, chans, rng)
    ds_ppr = xr.Dataset(
        {c: (("chain", "draw"), ppr[c][None].astype(np.float32)) for c in chans}, coords=pcoords
    )
    return az.InferenceData(
        posterior=ds_post,
        sample_stats=ds_ss,
        observed_data=ds_obs,
        posterior_predictive=ds_pp,
        prior=ds_prior,
        prior_predictive=ds_ppr,
    )


_ = (RAW, DERIVED)
