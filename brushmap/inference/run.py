"""End-to-end inference of a set of cells: fit, derived quantities, InferenceData, summary.

:func:`infer_cells` is the library entry point behind ``brushmap infer``.
Posterior files store float32 (``psi`` sampler coordinates, ``z`` model
parameters, raw parameters and derived quantities on dims ``(chain, draw, cell)``);
``thin`` keeps every k-th draw. The raw brush parameters (C, k_b, l_b) of every
draw come from their exact conditional given λE_b (and, for the population
prior, the class drawn from p(class | z)); see :mod:`brushmap.inference.priors`.
The prior and prior-predictive groups do not depend on the data and are stored
once, without a ``cell`` dimension. The summary is kept separately.

The per-cell work after sampling (quantities of every draw, summary columns,
thinning, posterior predictive) runs where the cell was sampled
(:mod:`brushmap.inference.postprocess`); this module assembles the results.

Decisions: every variable of the file carries ``units`` from the field registry
(:func:`brushmap.fields.lookup`; sampler coordinates and statistics are "1",
:data:`UNREGISTERED_UNITS`), never from the name's suffix. By default the file
keeps at most :data:`DRAWS_OUT_MAX` draws per cell and ≈ :data:`FILE_BUDGET_BYTES`
in all (:func:`file_thin`; ``thin``/``draws_out`` override it). Before sampling,
every cell's channels are checked against the scene's prior predictive
(:mod:`brushmap.inference.domain`): ``in_domain`` and ``domain_tail_prob`` go into
the summary and onto the file's ``cell`` coordinate; out-of-domain cells are
sampled and flagged, and an input with no cell in domain is refused.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
import xarray as xr

from .. import __version__
from ..fields import lookup
from ..scene import Scene, scene_to_toml
from .domain import (
    DOMAIN_ALPHA,
    DomainCheck,
    OutOfDomainError,
    check_domain,
    prior_predictive_reference,
    range_text,
)
from .model import likelihood_features
from .posterior import QUANTITIES, diagnostic_columns
from .postprocess import PostSpec, posterior_chunk, predict, quantities_from_psi
from .priors import MODEL_COORDS, RAW, SAMPLED, Prior, psi_from_z
from .sampling import Fit, SamplerSettings, fit_cells
from .steady_pt import StageTwoError, steady_constants

__all__ = ["InferenceResult", "infer_cells", "quantities_from_psi"]


class NothingToInferError(ValueError):
    """No cell has a finite value of any likelihood channel."""


@dataclass
class InferenceResult:
    """``idata`` (ArviZ InferenceData), ``summary`` (DataFrame), ``fit``, ``skipped`` ids
    and the ``domain`` check (:mod:`brushmap.inference.domain`)."""

    idata: object
    summary: pd.DataFrame
    fit: Fit
    skipped: np.ndarray
    domain: DomainCheck | None = None


def _post_in_process(fit: Fit, scene: Scene, prior: Prior, spec: PostSpec) -> None:
    """Post-process draws sampled in this process (nutpie, Laplace) as a chunk would:
    two threads over halves of the cells (NumPy's loops release the GIL). Sets
    ``fit.post`` and thins ``fit.psi``, ``fit.diverging`` and ``fit.stats``."""
    from concurrent.futures import ThreadPoolExecutor

    from .sampling import _assemble

    ok = np.nonzero(~fit.skipped)[0]
    halves = [h for h in np.array_split(ok, 2) if len(h)]
    sl = slice(None, None, spec.thin)

    def one(idx: np.ndarray) -> dict:
        r = posterior_chunk(fit.psi[idx], idx, scene, prior, spec)
        r["index"] = idx
        return r

    with ThreadPoolExecutor(max_workers=2) as ex:
        parts = list(ex.map(one, halves))
    n = len(fit.skipped)
    A = _assemble(n, parts)
    if "psi" not in A:
        A["psi"] = fit.psi[:, :, sl].astype(np.float32)
    fit.psi = A.pop("psi")
    fit.post = A
    fit.post_spec = spec
    fit.diverging = np.ascontiguousarray(fit.diverging[:, :, sl])
    fit.stats = {k: np.ascontiguousarray(v[:, :, sl]) for k, v in fit.stats.items()}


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
            f"cell {cell_coord[i]}: observed stress qs_force_N/S = {sig[i]:.3g} Pa reaches "
            f"the critical stress of scene {scene.name!r} (0.1 % quantile {floor:.3g} Pa); the "
            "inference model covers stage 1 of the brush law only"
        )


#: Default posterior file: at most this many draws per cell (all chains together) ...
DRAWS_OUT_MAX = 1000
#: ... and about at most this many bytes in all (thinned further for large maps)
FILE_BUDGET_BYTES = 100e6


def bytes_per_draw(method: str, n_channels: int) -> int:
    """Bytes one draw of one cell takes in a posterior file: float32 quantities, ψ, z
    and posterior predictive channels, plus the sample statistics (NUTS methods: four
    float32 and the divergence flag; Laplace: the flag)."""
    floats = len(QUANTITIES) + 2 * len(SAMPLED) + n_channels
    stats = 4 * 4 + 1 if method in ("nuts", "nutpie") else 1
    return 4 * floats + stats


def file_thin(
    settings: SamplerSettings,
    n_cells: int,
    n_channels: int,
    thin: int | None = None,
    draws_out: int | None = None,
) -> int:
    """The thinning of the posterior file.

    Decision (default): keep at most :data:`DRAWS_OUT_MAX` draws per cell (all
    chains together; plenty for histograms and predictive checks, while the summary
    uses every draw) and at most ≈ :data:`FILE_BUDGET_BYTES` in all, but at least one
    draw per chain — a file a laptop keeps: a 64×64 map at 4 × 1000 draws is thinned
    by 20 (200 draws per cell, ≈ 97 MB; ``--thin 4`` gave 480 MB). ``thin`` keeps
    every k-th draw; ``draws_out`` thins to at most that many draws per cell.
    """
    total = settings.chains * settings.draws
    if thin is not None and draws_out is not None:
        raise ValueError("--thin and --draws-out: give one of them")
    if thin is not None:
        if int(thin) != thin or thin < 1:
            raise ValueError(f"--thin = {thin!r}: must be an integer ≥ 1")
        return int(thin)
    if draws_out is not None:
        if int(draws_out) != draws_out or draws_out < settings.chains:
            raise ValueError(
                f"--draws-out = {draws_out!r}: must be an integer ≥ the number of chains "
                f"({settings.chains}: one draw per chain)"
            )
        target = int(draws_out)
    else:
        per_cell = bytes_per_draw(settings.method, n_channels) * max(int(n_cells), 1)
        target = min(DRAWS_OUT_MAX, max(settings.chains, int(FILE_BUDGET_BYTES // per_cell)))
    return max(1, min(settings.draws, -(-total // target)))


def posterior_nbytes(idata) -> int:
    """Bytes of the arrays of an InferenceData (≈ its uncompressed NetCDF file)."""
    return int(sum(idata[g].nbytes for g in idata.groups()))


def infer_cells(
    scene: Scene,
    prior: Prior,
    features: pd.DataFrame,
    cell_coord: np.ndarray,
    settings: SamplerSettings | None = None,
    *,
    carried: pd.DataFrame | None = None,
    map_shape: tuple[int, int] | None = None,
    hdi_prob: float = 0.94,
    thin: int | None = None,
    draws_out: int | None = None,
    n_prior: int = 2000,
    runner=None,
    progress: Callable[[float], None] | None = None,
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
    settings
        :class:`brushmap.inference.sampling.SamplerSettings` (method, draws, warm-up,
        chains, seed, target acceptance, retries; default: batched NUTS 4 × 1000 + 200,
        one retry). The summary's ``attempts`` counts the runs of each cell.
    carried
        Columns copied to the front of the summary (one row per cell).
    map_shape
        (ny, nx) for a map input (adds ``y``, ``x`` coordinates on ``cell``).
    hdi_prob
        Probability of the reported HDIs.
    thin, draws_out
        Keep every ``thin``-th draw in the posterior file, or thin so that at most
        ``draws_out`` draws per cell (all chains) are kept; neither: the default of
        :func:`file_thin`. The summary always uses every draw.
    n_prior
        Prior draws for the prior groups and the contraction.
    runner, progress, run_dir, manifest
        Where chunks run and how far they are
        (:func:`brushmap.inference.sampling.fit_cells`).
    """
    settings = SamplerSettings() if settings is None else settings
    thin = file_thin(settings, len(features), len(features.columns), thin, draws_out)
    seed = settings.seed
    channels = [c for c in likelihood_features(scene) if c in features.columns]
    coord = np.asarray(cell_coord)
    if not channels or not np.isfinite(features[channels].to_numpy(np.float64)).any():
        raise NothingToInferError(
            "no cell has a value of any likelihood channel "
            f"({', '.join(likelihood_features(scene))}); nothing to infer"
        )
    reference = prior_predictive_reference(scene, prior, channels, seed=seed)
    dom = check_domain(features[channels], reference)
    _refuse_out_of_domain(dom, features, coord, reference, scene)
    _stage_check(features[dom.in_domain], coord[dom.in_domain], scene)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    qp = quantities_from_psi(psi_from_z(prior.sample_z(n_prior, rng)), scene, prior, rng)
    spec = PostSpec.make(thin, hdi_prob, qp, list(features.columns), seed)
    fit = fit_cells(
        scene,
        prior,
        features,
        channels,
        settings,
        runner=runner,
        progress=progress,
        run_dir=run_dir,
        manifest=manifest,
        post=spec,
    )
    n = len(features)
    if fit.post is None:
        _post_in_process(fit, scene, prior, spec)
    if fit.method in ("nuts", "nutpie"):
        rh, ess = fit.r_hat, fit.ess_bulk
    else:  # independent draws: no Markov chain to diagnose
        rh, ess = np.full(n, np.nan), np.full(n, np.nan)
    cols = {k[5:]: v for k, v in fit.post.items() if k.startswith("sum__")}
    classes = {k: cols.pop(k) for k in list(cols) if k.startswith("p_class_")}
    cols.update(diagnostic_columns(fit.n_divergent, rh, ess))
    summ = pd.DataFrame(cols)
    summ.insert(summ.columns.get_loc("divergences") + 1, "attempts", fit.attempts)
    if fit.method not in ("nuts", "nutpie"):
        summ["diagnostics_ok"] = False
    for k, v in classes.items():
        summ[k] = v
    summ.insert(0, "channels", ["+".join(s) for s in fit.channels])
    summ.insert(1, "skipped", fit.skipped)
    summ.insert(2, "in_domain", dom.in_domain)
    summ.insert(3, "domain_tail_prob", dom.tail_prob)
    num = [c for c in summ.columns[4:] if summ[c].dtype.kind == "f"]
    summ.loc[fit.skipped, num] = np.nan
    summ.loc[fit.skipped, "diagnostics_ok"] = False
    if carried is not None:
        # a carried column of the same name (e.g. classify's in_domain) gives way to ours
        keep = [c for c in carried.columns if c not in summ.columns]
        summ = pd.concat([carried[keep].reset_index(drop=True), summ], axis=1)
    summ.attrs["compile_s"] = fit.compile_time_s
    summ.attrs["wall_time_s"] = fit.wall_time_s
    idata = _inference_data(scene, prior, fit, qp, features, cell_coord, map_shape, rng, dom)
    idata.posterior.attrs["hdi_prob"] = hdi_prob
    return InferenceResult(idata, summ, fit, np.asarray(cell_coord)[fit.skipped], dom)


def _refuse_out_of_domain(dom, features, coord, reference, scene) -> None:
    """Refuse (OutOfDomainError) when cells have channels but none is in domain."""
    has = np.isfinite(dom.tail_prob)
    if not has.any() or dom.in_domain.any():
        return
    i = int(np.nanargmin(dom.tail_prob))
    c = str(dom.worst[i])
    if c == "joint":
        what = "its channels together lie outside the prior predictive (Mahalanobis tail)"
    else:
        what = (
            f"{c} = {features[c].iloc[i]:.3g} {lookup(c).unit if lookup(c) else ''} against "
            f"the prior-predictive {1 - DOMAIN_ALPHA:.1%} range {range_text(reference, c)}"
        )
    raise OutOfDomainError(
        f"all {int(has.sum())} cells lie outside the domain of scene {scene.name!r} "
        f"(prior-predictive tail probability < {DOMAIN_ALPHA:g}; e.g. cell {coord[i]}: "
        f"{what}); the scene does not describe these data, nothing was sampled"
    )


def _inference_data(scene, prior, fit, qp, features, cell_coord, map_shape, rng, dom):
    import arviz as az

    n = len(features)
    coords = {"cell": np.asarray(cell_coord)}
    P = fit.post

    def cdc(v, dtype=np.float32):  # (cell, chain, draw, …) → (chain, draw, cell, …), C order
        return np.ascontiguousarray(np.moveaxis(v, 0, 2), dtype=dtype)

    post = {k: (("chain", "draw", "cell"), cdc(P[f"q__{k}"])) for k in QUANTITIES}
    post["psi"] = (("chain", "draw", "cell", "sampled"), cdc(fit.psi))
    post["z"] = (("chain", "draw", "cell", "model_coord"), cdc(P["z"]))
    nd = fit.psi.shape[2]
    base = {"chain": np.arange(fit.psi.shape[1]), "draw": np.arange(nd), **coords}
    extra = {}
    if map_shape is not None:
        yy, xx = np.unravel_index(np.arange(n), map_shape)
        extra = {"y": ("cell", yy), "x": ("cell", xx)}
    extra["in_domain"] = ("cell", dom.in_domain.astype(np.int8))
    extra["domain_tail_prob"] = ("cell", dom.tail_prob)
    attrs = {
        "scene": scene_to_toml(scene),
        "prior": prior.kind,
        "method": fit.method,
        "brushmap_version": __version__,
        "sampler_coordinates": ",".join(SAMPLED),
        "model_coordinates": ",".join(MODEL_COORDS),
        "thin": int(fit.post_spec.thin),
        "identifiability": (
            "C, k_b and l_b enter the features only through lambda*E_b = lambda*C*k_b*l_b "
            "(l_b cancels at fixed lambda*E_b); given it they are drawn from their exact "
            "prior conditional. The features inform mostly the glassy series modulus g and "
            "e1i*alphai (see *_contraction in the summary)"
        ),
    }
    ds_post = xr.Dataset(
        post,
        coords={**base, "sampled": list(SAMPLED), "model_coord": list(MODEL_COORDS), **extra},
        attrs=attrs,
    )
    ss = {
        "diverging": (
            ("chain", "draw", "cell"),
            np.ascontiguousarray(np.moveaxis(fit.diverging, 0, -1)),
        )
    }
    for k, v in fit.stats.items():
        ss[k] = (
            ("chain", "draw", "cell"),
            np.ascontiguousarray(np.moveaxis(v, 0, -1), dtype=np.float32),
        )
    ds_ss = xr.Dataset(ss, coords={**base, **extra})
    ds_obs = xr.Dataset(
        {c: (("cell",), features[c].to_numpy(dtype=np.float64)) for c in features.columns},
        coords={**coords, **extra},
    )
    # posterior predictive (features + noise) of the thinned draws, made where they were sampled
    chans = list(features.columns)
    ds_pp = xr.Dataset(
        {c: (("chain", "draw", "cell"), cdc(P[f"pp__{c}"])) for c in chans},
        coords={**base, **extra},
    )
    qp = {k: v for k, v in qp.items() if k in QUANTITIES}
    pri = {k: (("chain", "draw"), v[None].astype(np.float32, order="C")) for k, v in qp.items()}
    pcoords = {"chain": [0], "draw": np.arange(qp["e0_Pa"].size)}
    ds_prior = xr.Dataset(pri, coords=pcoords, attrs={"prior": prior.kind})
    ppr = predict(qp, scene, chans, rng)
    ds_ppr = xr.Dataset(
        {c: (("chain", "draw"), ppr[c][None].astype(np.float32, order="C")) for c in chans},
        coords=pcoords,
    )
    groups = {
        "posterior": ds_post,
        "sample_stats": ds_ss,
        "observed_data": ds_obs,
        "posterior_predictive": ds_pp,
        "prior": ds_prior,
        "prior_predictive": ds_ppr,
    }
    for ds in groups.values():
        set_units(ds)
    return az.InferenceData(**groups)


#: Variables of a posterior file that are not in the field registry, with their units:
#: log-scale sampler/model coordinates and the sampler's statistics (dimensionless).
UNREGISTERED_UNITS = {
    "psi": "1",
    "z": "1",
    "diverging": "1",
    "n_steps": "1",
    "step_size": "1",
    "depth": "1",
    "energy": "1",
}


def variable_units(name: str) -> str:
    """Units of a posterior-file variable: the field registry's
    (:func:`brushmap.fields.lookup`), else :data:`UNREGISTERED_UNITS`.

    Raises KeyError for a name in neither (a variable must not go out without units).
    """
    f = lookup(name)
    if f is not None:
        return f.unit
    return UNREGISTERED_UNITS[name]


def set_units(ds: xr.Dataset) -> None:
    """Set the ``units`` attribute of every data variable and non-index coordinate."""
    for name in [*ds.data_vars, *(c for c in ds.coords if c not in ds.dims)]:
        ds[name].attrs["units"] = variable_units(str(name))
