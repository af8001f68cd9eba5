"""The library function behind ``brushmap infer``: a feature table or map in, a posterior
file, a summary table, a run log (and optionally an HTML report) out.

The CLI (:mod:`brushmap.cli.infer`) parses its options into these arguments and prints
the messages; the demo (:mod:`brushmap.studies.demo`) calls the same function, so the
two cannot drift apart (issue 16 §3).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..batch import Runner, file_checksum, finish_run_dir, run_dir_for, write_run_log
from ..data.output.io import write_netcdf, write_table
from ..inference.domain import OutOfDomainError
from ..inference.inputs import read_input
from ..inference.model import likelihood_features, model_features
from ..inference.posterior import INFORMED_CONTRACTION
from ..inference.ppc import PPC_PROB
from ..inference.priors import make_prior
from ..inference.run import (
    InferenceResult,
    NothingToInferError,
    NotInformedError,
    infer_cells,
    posterior_nbytes,
)
from ..inference.sampling import SamplerSettings
from ..scene import Scene, scene_to_toml

__all__ = ["InferOutputs", "infer_data", "infer_file", "select_channels"]


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr)


@dataclass(frozen=True)
class InferOutputs:
    """Where :func:`infer_file` writes (``report``: an HTML folder, or ``None``)."""

    posterior: Path
    summary: Path
    report: Path | None = None
    run_dir: Path | None = None
    keep_run: bool = False
    compress: bool = False


def select_channels(scene: Scene, channels: Sequence[str] | None) -> tuple[list[str], list[str]]:
    """``(allowed, likelihood)``: every feature the model computes for ``scene``'s protocol
    (read and checked by posterior prediction) and the likelihood channels (the scene's, or
    ``channels``). A channel the model does not compute raises ``ValueError``."""
    allowed = list(model_features(scene))
    if not channels:
        return allowed, list(likelihood_features(scene))
    bad = [c for c in channels if c not in allowed]
    if bad:
        raise ValueError(
            f"channels: {bad[0]!r} is not a likelihood channel of scene "
            f"{scene.name!r}; allowed: {', '.join(allowed)}"
        )
    return allowed, list(channels)


def infer_file(
    input_path: str | Path,
    scene: Scene,
    prior_name: str,
    settings: SamplerSettings,
    outputs: InferOutputs,
    *,
    channels: Sequence[str] | None = None,
    runner: Runner | None = None,
    progress: Callable[[int], Callable[[float], None]] | None = None,
    thin: int | None = None,
    draws_out: int | None = None,
    hdi_prob: float = 0.94,
    command: Sequence[str] | None = None,
    notify: Callable[[str], None] = _stderr,
) -> InferenceResult:
    """Posteriors of every cell of ``input_path`` under ``scene`` (see ``brushmap infer
    --help``); writes ``outputs`` atomically and returns the result.

    ``runner`` defaults to in-process (sync). ``progress(n_cells)`` returns the
    callback that receives finished cells; ``notify`` receives the one-line messages
    (size of the posterior file, cells outside the prior predictive, failed
    diagnostics, the posterior predictive check). A table or map outside the prior
    predictive of every cell raises :class:`OutOfDomainError`, one without any usable
    channel :class:`NothingToInferError`, one where no cell is informed beyond the prior
    :class:`~brushmap.inference.run.NotInformedError`, all naming the input.
    """
    started = time.time()
    run_dir = outputs.run_dir or run_dir_for(outputs.posterior)
    nuts = settings.sampler.markov  # a run folder serves the chunked chain samplers
    manifest = {
        "command": "infer",
        "input": str(Path(input_path).resolve()),
        "checksum": file_checksum(input_path),
        "scene": scene_to_toml(scene),
        "prior": prior_name,
        "method": settings.method,
    }
    res, inp, feats, lik = infer_data(
        input_path,
        scene,
        prior_name,
        settings,
        channels=channels,
        runner=runner if runner is not None else Runner("sync"),
        progress=progress,
        hdi_prob=hdi_prob,
        thin=thin,
        draws_out=draws_out,
        run_dir=run_dir if nuts else None,
        manifest=manifest,
    )
    t_post = time.time()
    post = res.idata.posterior
    n_draws = post.sizes["chain"] * post.sizes["draw"]
    mb = posterior_nbytes(res.idata) / 1e6
    how = " before compression" if outputs.compress else ""
    notify(
        f"brushmap infer: writing {n_draws} draws × {post.sizes['cell']} cells ≈ {mb:.3g} MB"
        f"{how} to {outputs.posterior} (thin {post.attrs['thin']}; --thin/--draws-out "
        "change it)"
    )
    write_netcdf(res.idata, outputs.posterior, compress=outputs.compress)
    write_table(res.summary, outputs.summary)
    timings = {
        "sampling_incl_laplace_and_compile_s": round(float(res.fit.wall_time_s), 2),
        "compile_s": round(float(res.fit.compile_time_s), 2),
        "post_processing_in_main_s": round(t_post - started - float(res.fit.wall_time_s), 2),
        "writing_s": round(time.time() - t_post, 2),
    }
    write_run_log(
        outputs.posterior,
        command=list(command) if command is not None else ["infer", str(input_path)],
        inputs=[input_path],
        scene_toml=scene_to_toml(scene),
        seeds={"seed": settings.seed},
        extra={
            "method": settings.method,
            "prior": prior_name,
            "timings": timings,
            # the frequency of storage_modulus_Pa / loss_modulus_Pa (the summary's columns)
            "storage_modulus_frequency_Hz": res.summary.attrs.get("storage_modulus_frequency_Hz"),
        },
        started=started,
    )
    finish_run_dir(run_dir, outputs.keep_run)
    for msg in _messages(res, scene, feats.columns, lik, nuts):
        notify(msg)
    if outputs.report is not None:
        from ..inference.report import write_report

        write_report(res, scene, outputs.report, map_shape=inp.shape, hdi_prob=hdi_prob)
    return res


def _refuse_uninformed(res, input_path, lik) -> None:
    """Refuse (:class:`NotInformedError`, nothing written) when no sampled cell is
    informed (:func:`brushmap.inference.run.informed_columns`, issue 21 §5). Cells that
    fail the diagnostics are flagged and counted, not refused (the last line)."""
    s = res.summary
    done = ~s["skipped"].to_numpy(bool)
    if not done.any() or (s["informed"].to_numpy(bool) & done).any():
        return
    cmax = s["contraction_max"].to_numpy(float)[done]
    best = float(np.nanmax(cmax)) if np.isfinite(cmax).any() else float("nan")
    raise NotInformedError(
        f"{input_path}: no cell is informed by its channels ({', '.join(lik)}): the largest "
        f"contraction of a, g, alpha_i over the {int(done.sum())} cells is {best:.2f} "
        f"(< {INFORMED_CONTRACTION:g}); the posteriors would be the prior's draws, nothing "
        "was written (add channels, or a scene whose protocol measures more)"
    )


def _informed_line(res: InferenceResult, nuts: bool) -> str:
    """The command's last line: how many cells are informed, uninformed, undiagnosed."""
    s = res.summary
    done = ~s["skipped"].to_numpy(bool)
    informed = s["informed"].to_numpy(bool) & done
    bad = ~s["diagnostics_ok"].to_numpy(bool) & done if nuts else np.zeros(len(s), dtype=bool)
    diag = (
        f", {int(bad.sum())} fail the diagnostics after the retry (diagnostics_ok)"
        if nuts
        else " (no Markov chain: no diagnostics)"
    )
    return (
        f"brushmap infer: {int(done.sum())} cells: {int((informed & ~bad).sum())} informed, "
        f"{int((done & ~informed).sum())} identify nothing beyond the prior (contraction of a, "
        f"g, alpha_i < {INFORMED_CONTRACTION:g}: informed = False){diag}"
    )


def _messages(
    res: InferenceResult, scene: Scene, read: Sequence[str], lik: Sequence[str], nuts: bool
) -> list[str]:
    """What a user must know about a finished run (skipped, out of domain, diagnostics,
    the posterior predictive check)."""
    out = []
    if res.skipped.size:
        ids = ", ".join(str(v) for v in res.skipped[:10])
        more = " …" if res.skipped.size > 10 else ""
        out.append(
            f"brushmap infer: {res.skipped.size} cell(s) without any usable channel were "
            f"skipped: {ids}{more}"
        )
    dom = res.domain
    if dom is not None and dom.n_out:
        n_ch = int(np.isfinite(dom.tail_prob).sum())
        worst = pd.Series(dom.worst[~dom.in_domain & np.isfinite(dom.tail_prob)])
        out.append(
            f"brushmap infer: {dom.n_out} of {n_ch} cells lie outside the prior predictive of "
            f"scene {scene.name!r} (tail probability < 1e-3; mostly {worst.mode().iloc[0]}); "
            "they are sampled and flagged in_domain = False: do not trust their posteriors"
        )
    summ = res.summary
    flagged = int((~summ["diagnostics_ok"] & ~summ["skipped"]).sum())
    if flagged and nuts:
        out.append(
            f"brushmap infer: {flagged} cell(s) fail the diagnostics (R-hat > 1.01, bulk "
            "ESS < 100 or divergences); they are flagged in diagnostics_ok"
        )
    if "ppc_coverage" in summ:
        done = ~summ["skipped"].to_numpy(bool)
        cov = float(np.nanmean(summ["ppc_coverage"].to_numpy(float)[done])) if done.any() else 0
        left = [c for c in read if c not in lik]
        extra = f"; not in the likelihood, predicted only: {', '.join(left)}" if left else ""
        out.append(
            f"brushmap infer: posterior predictive check — {cov:.1%} of the observed channels "
            f"lie inside their {PPC_PROB:.0%} predictive interval (ppc_* columns){extra}"
        )
    out.append(_informed_line(res, nuts))
    return out


def infer_data(
    data,
    scene: Scene,
    prior_name: str,
    settings: SamplerSettings,
    *,
    channels: Sequence[str] | None = None,
    runner=None,
    progress: Callable[[int], Callable[[float], None]] | None = None,
    hdi_prob: float = 0.94,
    thin: int | None = None,
    draws_out: int | None = None,
    run_dir=None,
    manifest: dict | None = None,
):
    """Posteriors of every cell of ``data`` — a path (.csv/.parquet/.nc), a DataFrame or a
    map Dataset — under ``scene``; nothing written (except ``run_dir``'s chunks).

    The one place :func:`infer_file` and :func:`brushmap.infer` read their input, choose
    the channels and call :func:`~brushmap.inference.run.infer_cells`. Returns
    ``(result, cell_input, features, likelihood_channels)``.
    """
    from ..forward.power_law_segmented import refuse_power_law
    from ..inference.inputs import cell_input

    refuse_power_law(
        scene,
        "infer",
        "the likelihood and its priors model the SLS cell of Eqs. 2-3",
        route_hint=False,
    )
    prior = make_prior(scene, prior_name)
    allowed, lik_all = select_channels(scene, channels)
    # every channel of the protocol is read and checked by posterior prediction; only the
    # likelihood channels (the scene's, or `channels`) enter the likelihood
    if isinstance(data, str | Path):
        src = str(data)
        inp = read_input(data, allowed)
    else:
        src = "<data>"
        inp = cell_input(data, allowed, src)
    feats = inp.features[[c for c in allowed if inp.features[c].notna().any()]]
    lik = [c for c in lik_all if c in feats.columns]
    advance = progress(len(feats)) if progress is not None else None
    try:
        res = infer_cells(
            scene,
            prior,
            feats,
            inp.cell,
            settings,
            carried=inp.carried,
            map_shape=inp.shape,
            hdi_prob=hdi_prob,
            thin=thin,
            draws_out=draws_out,
            runner=runner,
            progress=advance,
            run_dir=run_dir,
            manifest=manifest,
            channels=lik,
        )
    except (OutOfDomainError, NothingToInferError) as e:
        raise type(e)(f"{src}: {e}") from None
    _refuse_uninformed(res, src, lik)
    return res, inp, feats, lik
