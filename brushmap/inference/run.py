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

Every observed channel of the input gets a posterior predictive check
(:mod:`brushmap.inference.ppc`: ``ppc_<channel>_pit``/``_low``/``_high`` and
``ppc_coverage`` in the summary), whether it entered the likelihood or not
(``channels``: the likelihood's subset; the others are predicted only), and the posterior
file says which (``likelihood_channels``) and which series-strain law the scene used
(``series_strain``, with the matching ``identifiability`` statement). Reported
quantities are :func:`brushmap.inference.posterior.quantity_names` of the scene: E′ and
E″ at every frequency of a sweep or a measured (segmented) protocol.

Decision (stage check of a measured protocol): the stress a segmented protocol imposes
by itself (its trigger setpoint F_sp/S) is checked as well as the observed forces, against
the critical stresses of the prior's cells (:func:`critical_stress_floor_Pa`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
import xarray as xr

from .._version import __version__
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
from .model import likelihood_features, model_features
from .posterior import (
    INFORMED_CONTRACTION,
    QUANTITIES,
    diagnostic_columns,
    quantity_names,
    scene_frequencies,
)
from .postprocess import PostSpec, posterior_chunk, predict, quantities_from_psi
from .ppc import ppc_columns
from .priors import MODEL_COORDS, RAW, SAMPLED, Prior, psi_from_z
from .sampling import Fit, SamplerSettings, fit_cells, sampler_type
from .steady_pt import StageTwoError, steady_constants

__all__ = ["InferenceResult", "infer_cells", "quantities_from_psi"]


class NothingToInferError(ValueError):
    """No cell has a finite value of any likelihood channel."""


class NotInformedError(ValueError):
    """No cell's channels inform the parameters beyond the prior: the posteriors would be
    the prior's draws."""


#: The quantities the single-stage features can pin down (:mod:`brushmap.inference.posterior`:
#: a, g, αᵢ); a cell is *informed* when one of them contracts by ≥ INFORMED_CONTRACTION.
IDENTIFIABLE = ("relaxed_series_modulus_Pa", "glassy_series_modulus_Pa", "alphai_per_s")


def informed_columns(summary: pd.DataFrame) -> dict[str, np.ndarray]:
    """``contraction_max`` and ``informed`` per cell (issue 21 §5).

    Decision: the channel set informs a cell when at least one of the quantities the
    features can pin down (:data:`IDENTIFIABLE`: the relaxed and glassy series moduli a,
    g and the relaxation rate αᵢ) has a posterior contraction 1 − Var_post/Var_prior of at
    least :data:`~brushmap.inference.posterior.INFORMED_CONTRACTION` (0.5, the report's
    "informed"). Every other quantity is a function of these and the prior (C, k_b, l_b
    are drawn from their prior conditional), so below it the posterior is mostly the
    prior. ``contraction_max`` is the largest of the three (NaN for a skipped cell).
    """
    cols = [f"{q}_contraction" for q in IDENTIFIABLE if f"{q}_contraction" in summary]
    if not cols:
        cols = [c for c in summary.columns if str(c).endswith("_contraction")]
    n = len(summary)
    if not cols:
        return {"contraction_max": np.full(n, np.nan), "informed": np.zeros(n, dtype=bool)}
    C = summary[cols].to_numpy(dtype=np.float64)
    has = np.isfinite(C).any(axis=1)
    cmax = np.full(n, np.nan)
    cmax[has] = np.nanmax(C[has], axis=1)
    with np.errstate(invalid="ignore"):
        return {"contraction_max": cmax, "informed": has & (cmax >= INFORMED_CONTRACTION)}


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


def critical_stress_floor_Pa(
    scene: Scene, n: int = 4000, seed: int = 0, prior: Prior | None = None
) -> float:
    """0.1 % quantile of the critical stress σ_c over the cells the prior describes
    (∞: single stage).

    Decision: the ``population`` prior's cells are the scene's populations (drawn with
    the data code, :func:`brushmap.data.synthetic.population.sample_parameters`, double brushes
    included); the ``broad`` prior's are single-brush cells with the scene's ``[cell]``
    law — one stage unless ``[cell] critical_brush_strain`` is finite, then σ_c of the
    broad prior's draws of C, k_b, l_b. (``prior=None``: the populations, or ``[cell]``
    without them — the rule before the broad prior had its own.)
    """
    from ..data.synthetic.params import cell_params_from_table
    from ..data.synthetic.population import sample_parameters
    from ..forward.cell import CellParams

    cd = scene.cell
    if scene.populations and (prior is None or prior.kind == "population"):
        df = sample_parameters(scene, n, np.random.default_rng(seed))
        cell = cell_params_from_table(df.drop(columns=["label"]), scene.cell, src="scene")
    else:
        if not np.isfinite(cd.critical_brush_strain):
            return float("inf")
        raw = {k: getattr(cd, k) for k in RAW}
        if prior is not None:
            draw = prior.sample_raw(n, np.random.default_rng(seed))
            raw = {k: draw[k] for k in RAW}
        kb = np.asarray(raw["brush_stiffness_N_per_m"], dtype=np.float64)
        ratio = (cd.brush_stiffness_stage2_N_per_m or cd.brush_stiffness_N_per_m) / (
            cd.brush_stiffness_N_per_m
        )
        cell = CellParams.from_arrays(
            **raw,
            brush_stiffness_stage2_N_per_m=kb * ratio,
            critical_brush_strain=cd.critical_brush_strain,
            area_ratio=cd.area_ratio,
            cell_length_m=cd.cell_length_m,
        )
    sc = cell.stage_operators().critical_stress_Pa
    return float(np.quantile(sc, 1e-3)) if np.isfinite(sc).any() else float("inf")


def protocol_stress_Pa(scene: Scene) -> float:
    """The largest stress a measured (segmented) protocol imposes by itself: its trigger
    setpoint F_sp/S (the approach ends there and a constant-force pause holds it; the
    modulations add their few-Pa stress amplitude). 0 for other protocols."""
    p = scene.protocol
    if p.kind != "segmented" or not p.segments or p.segments[0].setpoint_N is None:
        return 0.0
    return float(p.segments[0].setpoint_N) / steady_constants(scene).contact_area_m2


def observed_stress_Pa(features: pd.DataFrame, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Per cell: the stress at ``qs_force_N`` and the stress at the protocol's setpoint.

    The column: F/S and F_sp/S. A sphere, cone or pyramid (MODEL.md §10: the brush
    stage follows the mean contact pressure p = F/A(δ)): p* = F*/A(δ*) at the reading's
    indentation — ``[measured] qs_indentation_m`` of a measured scene, the piezo travel
    minus the lever's deflection z(T) − F/k at the end of a force-clamp ramp — and at the
    setpoint p_sp = p*·(F_sp/F*)^{1 − m/n}, the elastic contact's scaling (A ∝ δᵐ,
    F ∝ δⁿ: a sphere's pressure grows as F^{1/3}, a cone's not at all). NaN where a
    cell has no ``qs_force_N``; the setpoint stress is 0 without a setpoint.
    """
    from ..forward.contact import contact_area_m2, contact_law

    n = len(features)
    F = (
        features["qs_force_N"].to_numpy(dtype=np.float64)
        if "qs_force_N" in features
        else np.full(n, np.nan)
    )
    sig_p = protocol_stress_Pa(scene)
    if scene.contact.shape == "column":
        S = steady_constants(scene).contact_area_m2
        return F / S, np.full(n, sig_p)
    law = contact_law(scene.contact)
    p = scene.protocol
    if p.kind == "segmented":
        delta = float(scene.measured.qs_indentation_m)
    else:
        z_end = p.step_m + p.velocity_m_per_s * p.record_s
        delta = z_end - F / scene.cantilever.spring_constant_N_per_m
    with np.errstate(invalid="ignore", divide="ignore"):
        p_star = F / contact_area_m2(law, np.maximum(delta, 0.0))
        p_star = np.where(np.asarray(delta) > 0, p_star, np.inf)
        if sig_p > 0:
            f_sp = float(p.segments[0].setpoint_N)
            p_sp = p_star * (f_sp / F) ** (1.0 - law.area_exponent / law.exponent)
        else:
            p_sp = np.zeros(n)
    return p_star, p_sp


def _stage_check(
    features: pd.DataFrame, cell_coord: np.ndarray, scene: Scene, prior: Prior | None = None
) -> None:
    """Stage-1 assumption at run time: every observed quasi-static stress (F/S; the mean
    contact pressure under a curved tip, :func:`observed_stress_Pa`), and the setpoint
    stress of a measured protocol, must lie below the 0.1 % quantile of the critical
    stress of the prior's cells (:func:`critical_stress_floor_Pa`; else StageTwoError)."""
    if scene.contact.shape != "column":
        _stage_check_curved(features, cell_coord, scene, prior)
        return
    sig_p = protocol_stress_Pa(scene)
    if "qs_force_N" not in features and sig_p <= 0:
        return
    floor = critical_stress_floor_Pa(scene, prior=prior)
    if not np.isfinite(floor) or len(features) == 0:
        return
    if sig_p >= floor:
        raise StageTwoError(
            f"scene {scene.name!r}: the protocol's setpoint stress F_sp/S = {sig_p:.3g} Pa "
            f"reaches the critical stress of the {prior.kind if prior else 'scene'!s} "
            f"prior's cells (0.1 % quantile {floor:.3g} Pa); the inference model covers "
            "stage 1 of the brush law only"
        )
    if "qs_force_N" not in features:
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


def _stage_check_curved(features, cell_coord, scene: Scene, prior: Prior | None) -> None:
    """:func:`_stage_check` under a sphere, cone or pyramid (mean contact pressure)."""
    if "qs_force_N" not in features or len(features) == 0:
        return
    floor = critical_stress_floor_Pa(scene, prior=prior)
    if not np.isfinite(floor):
        return
    p_star, p_sp = observed_stress_Pa(features, scene)
    for what, sig in (("qs_force_N/A(delta)", p_star), ("the setpoint's", p_sp)):
        with np.errstate(invalid="ignore"):
            over = sig >= floor
        if over.any():
            i = int(np.argmax(over))
            raise StageTwoError(
                f"cell {cell_coord[i]}: mean contact pressure {what} = {sig[i]:.3g} Pa "
                f"({scene.contact.shape} tip) reaches the critical stress of scene "
                f"{scene.name!r} (0.1 % quantile {floor:.3g} Pa); the inference model "
                "covers stage 1 of the brush law only"
            )


#: Default posterior file: at most this many draws per cell (all chains together) ...
DRAWS_OUT_MAX = 1000
#: ... and about at most this many bytes in all (thinned further for large maps)
FILE_BUDGET_BYTES = 100e6


def bytes_per_draw(method: str, n_channels: int, n_quantities: int = len(QUANTITIES)) -> int:
    """Bytes one draw of one cell takes in a posterior file: float32 quantities, ψ, z
    and posterior predictive channels, plus the sample statistics of the sampler
    ``method`` (:attr:`~brushmap.inference.sampling.Sampler.stat_bytes_per_draw`: NUTS
    methods four float32 and the divergence flag; Laplace the flag)."""
    floats = n_quantities + 2 * len(SAMPLED) + n_channels
    return 4 * floats + sampler_type(method).stat_bytes_per_draw


def file_thin(
    settings: SamplerSettings,
    n_cells: int,
    n_channels: int,
    thin: int | None = None,
    draws_out: int | None = None,
    n_quantities: int = len(QUANTITIES),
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
        raise ValueError("thin and draws_out: give one of them")
    if thin is not None:
        if int(thin) != thin or thin < 1:
            raise ValueError(f"thin = {thin!r}: must be an integer ≥ 1")
        return int(thin)
    if draws_out is not None:
        if int(draws_out) != draws_out or draws_out < settings.chains:
            raise ValueError(
                f"draws_out = {draws_out!r}: must be an integer ≥ the number of chains "
                f"({settings.chains}: one draw per chain)"
            )
        target = int(draws_out)
    else:
        per_cell = bytes_per_draw(settings.method, n_channels, n_quantities) * max(int(n_cells), 1)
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
    channels=None,
) -> InferenceResult:
    """Infer every cell (row of ``features``) and build the posterior and the summary.

    Parameters
    ----------
    scene, prior
        Model (see :mod:`brushmap.inference.model`).
    features
        Observed features (columns: the scene's channels; NaN = missing). Every column
        gets a posterior predictive check (:mod:`brushmap.inference.ppc`).
    channels
        The likelihood channels among them (default: every likelihood feature of the
        scene in ``features``); the others are predicted and checked, not fitted.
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
    names = quantity_names(scene)
    thin = file_thin(
        settings, len(features), len(features.columns), thin, draws_out, n_quantities=len(names)
    )
    seed = settings.seed
    allowed = model_features(scene)
    if channels is None:  # the scene's channels (all the protocol gives when it names none)
        channels = [c for c in likelihood_features(scene) if c in features.columns]
    else:
        channels = [c for c in channels if c in features.columns]
        bad = [c for c in channels if c not in allowed]
        if bad:
            raise ValueError(f"channel {bad[0]!r} is not a likelihood channel of {scene.name!r}")
    coord = np.asarray(cell_coord)
    if not channels or not np.isfinite(features[channels].to_numpy(np.float64)).any():
        raise NothingToInferError(
            "no cell has a value of any likelihood channel "
            f"({', '.join(channels or likelihood_features(scene))}); nothing to infer"
        )
    reference = prior_predictive_reference(scene, prior, channels, seed=seed)
    dom = check_domain(features[channels], reference)
    _refuse_out_of_domain(dom, features, coord, reference, scene, prior)
    _stage_check(features[dom.in_domain], coord[dom.in_domain], scene, prior)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    qp = quantities_from_psi(psi_from_z(prior.sample_z(n_prior, rng)), scene, prior, rng)
    spec = PostSpec.make(thin, hdi_prob, qp, list(features.columns), seed, names)
    fit = fit_cells(
        scene,
        prior,
        features[channels],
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
    markov = settings.sampler.markov
    if markov:
        rh, ess = fit.r_hat, fit.ess_bulk
    else:  # independent draws: no Markov chain to diagnose
        rh, ess = np.full(n, np.nan), np.full(n, np.nan)
    cols = {k[5:]: v for k, v in fit.post.items() if k.startswith("sum__")}
    classes = {k: cols.pop(k) for k in list(cols) if k.startswith("p_class_")}
    cols.update(diagnostic_columns(fit.n_divergent, rh, ess))
    summ = pd.DataFrame(cols)
    summ.insert(summ.columns.get_loc("divergences") + 1, "attempts", fit.attempts)
    if not markov:
        summ["diagnostics_ok"] = False
    for k, v in classes.items():
        summ[k] = v
    pp = {c: fit.post[f"pp__{c}"] for c in features.columns if f"pp__{c}" in fit.post}
    for k, v in ppc_columns(pp, features.reset_index(drop=True)).items():
        summ[k] = v
    summ.insert(0, "channels", ["+".join(s) for s in fit.channels])
    summ.insert(1, "skipped", fit.skipped)
    summ.insert(2, "in_domain", dom.in_domain)
    summ.insert(3, "domain_tail_prob", dom.tail_prob)
    num = [c for c in summ.columns[4:] if summ[c].dtype.kind == "f"]
    summ.loc[fit.skipped, num] = np.nan
    summ.loc[fit.skipped, "diagnostics_ok"] = False
    inf = informed_columns(summ)
    summ.insert(4, "informed", inf["informed"])
    summ.insert(5, "contraction_max", inf["contraction_max"])
    if carried is not None:
        # a carried column of the same name (e.g. classify's in_domain) gives way to ours
        keep = [c for c in carried.columns if c not in summ.columns]
        summ = pd.concat([carried[keep].reset_index(drop=True), summ], axis=1)
    summ.attrs["compile_s"] = fit.compile_time_s
    summ.attrs["wall_time_s"] = fit.wall_time_s
    summ.attrs["likelihood_channels"] = list(channels)
    idata = _inference_data(scene, prior, fit, qp, features, cell_coord, map_shape, rng, dom)
    idata.posterior.attrs["hdi_prob"] = hdi_prob
    idata.posterior.attrs["likelihood_channels"] = ",".join(channels)
    # storage_modulus_Pa / loss_modulus_Pa are at the scene's first frequency: say which
    # (issue 23: a modulus without its frequency misleads); per-frequency names carry theirs
    freqs = scene_frequencies(scene)
    if freqs:
        summ.attrs["storage_modulus_frequency_Hz"] = float(freqs[0])
        for name in ("storage_modulus_Pa", "loss_modulus_Pa"):
            if name in idata.posterior:
                idata.posterior[name].attrs["frequency_Hz"] = float(freqs[0])
                idata.posterior[name].attrs["long_name"] = (
                    f"{name.split('_')[0]} modulus at {freqs[0]:g} Hz (the scene's first "
                    "frequency, Eq. 12b)"
                )
    return InferenceResult(idata, summ, fit, np.asarray(cell_coord)[fit.skipped], dom)


def _refuse_out_of_domain(dom, features, coord, reference, scene, prior=None) -> None:
    """Refuse (OutOfDomainError) when cells have channels but none is in domain.

    The message names the worst cell's channel and its range, and the channels that lie
    outside the prior predictive in every cell that has them
    (:func:`brushmap.inference.domain.channels_outside`): when the other channels would
    put cells in domain, it says which ``--channels`` would (a modelling choice the
    user makes, never made silently).
    """
    from .domain import channels_outside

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
    chans = [c for c in reference if c in features.columns]
    out, rest_in = channels_outside(features[chans], reference)
    hint = ""
    if out:
        hint = f"; outside in every cell: {', '.join(out)}"
        keep = [c for c in chans if c not in out]
        if keep and rest_in > 0:
            hint += (
                f" — without them {rest_in} of {int(has.sum())} cells are in domain "
                f"(channels={','.join(keep)})"
            )
    pk = f" under the {prior.kind} prior" if prior is not None else ""
    raise OutOfDomainError(
        f"all {int(has.sum())} cells lie outside the domain of scene {scene.name!r}{pk} "
        f"(prior-predictive tail probability < {DOMAIN_ALPHA:g}; e.g. cell {coord[i]}: "
        f"{what}{hint}); the scene does not describe these data, nothing was sampled"
    )


def _inference_data(scene, prior, fit, qp, features, cell_coord, map_shape, rng, dom):
    import arviz as az

    n = len(features)
    coords = {"cell": np.asarray(cell_coord)}
    P = fit.post

    def cdc(v, dtype=np.float32):  # (cell, chain, draw, …) → (chain, draw, cell, …), C order
        return np.ascontiguousarray(np.moveaxis(v, 0, 2), dtype=dtype)

    names = fit.post_spec.quantities
    post = {k: (("chain", "draw", "cell"), cdc(P[f"q__{k}"])) for k in names}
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
        "series_strain": scene.cell.series_strain,
        "identifiability": identifiability_text(scene.cell.series_strain),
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
    qp = {k: v for k, v in qp.items() if k in names}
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


def identifiability_text(series_strain: str) -> str:
    """What the features inform under the scene's series-strain law (MODEL.md §3)."""
    if series_strain == "consistent":
        return (
            "series_strain = consistent (Eq. 5 carried through): the brush compliance is "
            "1/(lambda*C*k_b*l_v), so the features see the brush only through "
            "K = series_brush_modulus_Pa = lambda*C*k_b*l_v; l_b leaves the single-stage "
            "features (its posterior is its prior) and lambda*E_b = K*l_b/l_v is informed "
            "only through K. C and k_b are drawn from their exact prior conditional given K. "
            "The features inform mostly the glassy series modulus g and e1i*alphai (see "
            "*_contraction in the summary)"
        )
    return (
        "series_strain = printed (Eq. 8 as printed): C, k_b and l_b enter the features only "
        "through K = lambda*E_b = lambda*C*k_b*l_b (l_b cancels at fixed lambda*E_b); given it "
        "they are drawn from their exact prior conditional. The features inform mostly the "
        "glassy series modulus g and e1i*alphai (see *_contraction in the summary)"
    )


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
