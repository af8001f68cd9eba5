"""End-to-end inference of a set of cells: fit, derived quantities, InferenceData, summary.

:func:`infer_cells` is the library entry point behind ``brushmap infer``.
Posterior files store float32 (``psi`` sampler coordinates, ``z`` model
parameters, raw parameters and derived quantities on dims ``(chain, draw, cell)``);
``thin`` keeps every k-th draw. The raw brush parameters (C, k_b, l_b) of every
draw come from their exact conditional given λE_b (and, for the population
prior, the class drawn from p(class | z)); see :mod:`brushmap.inference.priors`.
The prior and prior-predictive groups do not depend on the data and are stored
once, without a ``cell`` dimension. The summary is kept separately.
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
from .posterior import QUANTITIES, derived_quantities, summarise
from .priors import (
    MODEL_COORDS,
    RAW,
    SAMPLED,
    Prior,
    class_log_prob,
    psi_from_z,
    raw_from_z,
    z_from_psi,
)
from .sampling import Fit, cell_diagnostics, fit_cells
from .steady_pt import StageTwoError, steady_constants, steady_features

__all__ = ["InferenceResult", "infer_cells", "quantities_from_psi"]


@dataclass
class InferenceResult:
    """``idata`` (ArviZ InferenceData), ``summary`` (DataFrame), ``fit`` and ``skipped`` ids."""

    idata: object
    summary: pd.DataFrame
    fit: Fit
    skipped: np.ndarray


def quantities_from_psi(
    psi: np.ndarray, scene: Scene, prior: Prior, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Raw parameters and derived quantities from sampler coordinates ψ (last axis 4).

    Also returns ``z`` (model parameters) and ``class_index`` (class drawn per draw).
    """
    psi = np.asarray(psi, dtype=np.float64)
    bad = ~np.isfinite(psi).all(axis=-1)
    with np.errstate(all="ignore"):
        z = z_from_psi(np.where(bad[..., None], 0.0, psi))[0]
    raw = raw_from_z(z, prior, rng)
    cls = raw.pop("class_index")
    omega = 2 * np.pi * scene.protocol.dither_frequency_Hz[0]
    der = derived_quantities(raw, scene.cell.area_ratio, scene.cell.cell_length_m, omega)
    out = {**raw, **der}
    for k in out:
        out[k] = np.where(bad, np.nan, out[k])
    out["z"] = np.where(bad[..., None], np.nan, z)
    out["class_index"] = cls
    return out


#: Cells per block of :func:`_quantities_in_blocks` (each block has its own stream).
QUANTITY_BLOCK_CELLS = 512


def _quantities_in_blocks(psi: np.ndarray, scene: Scene, prior: Prior, seed: int) -> dict:
    """:func:`quantities_from_psi` on blocks of cells in two threads (NumPy's
    elementwise loops and generators release the GIL). Block b draws from the
    stream (seed, 3, b), so the result depends on the input only, not on threads."""
    from concurrent.futures import ThreadPoolExecutor

    n = psi.shape[0]
    starts = list(range(0, n, QUANTITY_BLOCK_CELLS)) or [0]

    def one(b: int) -> dict:
        a = starts[b]
        rng = np.random.default_rng(np.random.SeedSequence([seed, 3, b]))
        return quantities_from_psi(psi[a : a + QUANTITY_BLOCK_CELLS], scene, prior, rng)

    with ThreadPoolExecutor(max_workers=2) as ex:
        parts = list(ex.map(one, range(len(starts))))
    return {k: np.concatenate([p[k] for p in parts], axis=0) for k in parts[0]}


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
    draws: int = 1000,
    tune: int = 200,
    chains: int = 4,
    seed: int = 0,
    cores: int = 2,
    hdi_prob: float = 0.94,
    thin: int = 1,
    n_prior: int = 2000,
    target_accept: float = 0.8,
    tick: Callable[[], None] | None = None,
    scheduler: str = "local",
    run_dir=None,
    manifest: dict | None = None,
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
        Sampler settings (:func:`brushmap.inference.sampling.fit_cells`; ``cores``
        cells are sampled in parallel).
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
        tick=tick,
        scheduler=scheduler,
        run_dir=run_dir,
        manifest=manifest,
    )
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    q = _quantities_in_blocks(fit.psi, scene, prior, seed)  # (n, chains, draws)
    ok = ~fit.skipped
    qp = quantities_from_psi(psi_from_z(prior.sample_z(n_prior, rng)), scene, prior, rng)
    # diagnostics over the sampler coordinates and the model parameters
    # (:func:`brushmap.inference.sampling.cell_diagnostics`)
    n = len(features)
    if fit.r_hat is not None:
        rh, ess = fit.r_hat, fit.ess_bulk
    else:
        rh, ess = np.full(n, np.nan), np.full(n, np.nan)
        rh[ok], ess[ok] = cell_diagnostics(fit.psi[ok])
    summ = summarise(
        {k: q[k] for k in QUANTITIES},
        qp,
        fit.diverging.sum(axis=(1, 2)),
        hdi_prob,
        rh,
        ess,
    )
    if fit.method not in ("nuts", "nutpie"):
        summ["diagnostics_ok"] = False
    if prior.n_components > 1:
        lp = class_log_prob(q["z"], prior)  # (n, chains, draws, k)
        for k, lab in enumerate(prior.labels):
            summ[f"p_class_{lab}"] = np.exp(lp[..., k]).reshape(n, -1).mean(axis=1)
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
        k: (
            ("chain", "draw", "cell"),
            np.moveaxis(q[k][:, :, sl], 0, -1).astype(np.float32, order="C"),
        )
        for k in QUANTITIES
    }
    post["psi"] = (
        ("chain", "draw", "cell", "sampled"),
        np.moveaxis(fit.psi[:, :, sl], 0, 2).astype(np.float32, order="C"),
    )
    post["z"] = (
        ("chain", "draw", "cell", "model_coord"),
        np.moveaxis(q["z"][:, :, sl], 0, 2).astype(np.float32, order="C"),
    )
    nd = post["psi"][1].shape[1]
    base = {"chain": np.arange(fit.psi.shape[1]), "draw": np.arange(nd), **coords}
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
        "sampler_coordinates": ",".join(SAMPLED),
        "model_coordinates": ",".join(MODEL_COORDS),
        "identifiability": (
            "C, k_b and l_b enter the features only through lambda*E_b = lambda*C*k_b*l_b "
            "(l_b cancels at fixed lambda*E_b); given it they are drawn from their exact "
            "prior conditional. The features inform mostly the glassy series modulus g and "
            "e1i*alphai (see *_contraction in the summary)"
        ),
    }
    units = {k: k.rsplit("_", 1)[-1] for k in QUANTITIES}
    ds_post = xr.Dataset(
        post,
        coords={**base, "sampled": list(SAMPLED), "model_coord": list(MODEL_COORDS), **extra},
        attrs=attrs,
    )
    for k in QUANTITIES:
        ds_post[k].attrs["units"] = units[k]
    ss = {
        "diverging": (
            ("chain", "draw", "cell"),
            np.ascontiguousarray(np.moveaxis(fit.diverging[:, :, sl], 0, -1)),
        )
    }
    for k, v in fit.stats.items():
        ss[k] = (
            ("chain", "draw", "cell"),
            np.moveaxis(v[:, :, sl], 0, -1).astype(np.float32, order="C"),
        )
    ds_ss = xr.Dataset(ss, coords={**base, **extra})
    ds_obs = xr.Dataset(
        {c: (("cell",), features[c].to_numpy(dtype=np.float64)) for c in features.columns},
        coords={**coords, **extra},
    )
    # posterior predictive (features + noise) from the thinned draws
    ok = ~fit.skipped
    chans = list(features.columns)
    qthin = {k: v[:, :, sl] for k, v in q.items() if k in QUANTITIES}
    pp = {c: np.full(qthin["e0_Pa"].shape, np.nan) for c in chans}
    if ok.any():
        pred = _predict({k: v[ok] for k, v in qthin.items()}, scene, chans, rng)
        for c in chans:
            pp[c][ok] = pred[c]
    ds_pp = xr.Dataset(
        {
            c: (("chain", "draw", "cell"), np.moveaxis(pp[c], 0, -1).astype(np.float32, order="C"))
            for c in chans
        },
        coords={**base, **extra},
    )
    qp = {k: v for k, v in qp.items() if k in QUANTITIES}
    pri = {k: (("chain", "draw"), v[None].astype(np.float32, order="C")) for k, v in qp.items()}
    pcoords = {"chain": [0], "draw": np.arange(qp["e0_Pa"].size)}
    ds_prior = xr.Dataset(pri, coords=pcoords, attrs={"prior": prior.kind})
    ppr = _predict(qp, scene, chans, rng)
    ds_ppr = xr.Dataset(
        {c: (("chain", "draw"), ppr[c][None].astype(np.float32, order="C")) for c in chans},
        coords=pcoords,
    )
    return az.InferenceData(
        posterior=ds_post,
        sample_stats=ds_ss,
        observed_data=ds_obs,
        posterior_predictive=ds_pp,
        prior=ds_prior,
        prior_predictive=ds_ppr,
    )
