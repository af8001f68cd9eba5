"""``brushmap infer``: Bayesian inference of the brush parameters per cell.

NUTS batched over cells on the PyTensor model (default), nutpie per cell, or
the vectorised Laplace approximation (:mod:`brushmap.inference.sampling`).
Registered by :mod:`brushmap.cli` (``register(subparsers)``). PyTensor, PyMC,
nutpie and ArviZ are imported inside the command.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

__all__ = ["register"]


def cmd_infer(args: argparse.Namespace) -> int:
    import numpy as np
    import pandas as pd

    from .cli import progress
    from .data.io import write_netcdf, write_table
    from .inference.domain import OutOfDomainError
    from .inference.inputs import read_input
    from .inference.model import likelihood_features, model_features
    from .inference.priors import make_prior
    from .inference.run import NothingToInferError, infer_cells, posterior_nbytes
    from .inference.sampling import SamplerSettings
    from .scene import load_scene

    scene = load_scene(args.scene)
    prior = make_prior(scene, args.prior)
    allowed = list(model_features(scene))
    channels = list(likelihood_features(scene))
    if args.channels:
        want = [c.strip() for c in args.channels.split(",") if c.strip()]
        bad = [c for c in want if c not in allowed]
        if bad:
            raise ValueError(
                f"--channels: {bad[0]!r} is not a likelihood channel of scene "
                f"{scene.name!r}; allowed: {', '.join(allowed)}"
            )
        channels = want
    # every channel of the protocol is read and checked by posterior prediction; only
    # `channels` (the scene's, or --channels) enter the likelihood
    inp = read_input(args.input, allowed)
    feats = inp.features[[c for c in allowed if inp.features[c].notna().any()]]
    lik = [c for c in channels if c in feats.columns]
    settings = SamplerSettings.make(
        method=args.method,
        draws=args.draws,
        tune=args.tune,
        chains=args.chains,
        seed=args.seed,
        target_accept=args.target_accept,
        retries=args.retries,
    )
    bar = progress(None, total=len(feats), desc="infer", args=args)
    done = [0.0]

    def advance(cells: float) -> None:
        """Cells finished (fractions while a batch iterates); the bar shows whole cells."""
        done[0] += cells
        bar.update(int(done[0] + 1e-9) - bar.n)

    from .batch import Runner, file_checksum, finish_run_dir, run_dir_for, write_run_log
    from .cli import check_output
    from .scene import scene_to_toml

    started = time.time()
    check_output(args.out, (".nc",))
    check_output(args.summary, (".csv", ".parquet"))
    run_dir = args.run_dir or run_dir_for(args.out)
    manifest = {
        "command": "infer",
        "input": str(Path(args.input).resolve()),
        "checksum": file_checksum(args.input),
        "scene": scene_to_toml(scene),
        "prior": args.prior,
        "method": args.method,
    }
    try:
        res = infer_cells(
            scene,
            prior,
            feats,
            inp.cell,
            settings,
            carried=inp.carried,
            map_shape=inp.shape,
            hdi_prob=args.hdi_prob,
            thin=args.thin,
            draws_out=args.draws_out,
            runner=Runner(args.scheduler, n_workers=args.cores, desc="infer"),
            progress=advance,
            run_dir=run_dir if args.method in ("nuts", "nutpie") else None,
            manifest=manifest,
            channels=lik,
        )
    except (OutOfDomainError, NothingToInferError) as e:
        raise type(e)(f"{args.input}: {e}") from None
    bar.close()
    t_post = time.time()
    post = res.idata.posterior
    n_draws = post.sizes["chain"] * post.sizes["draw"]
    mb = posterior_nbytes(res.idata) / 1e6
    how = " before compression" if args.compress else ""
    print(
        f"brushmap infer: writing {n_draws} draws × {post.sizes['cell']} cells ≈ {mb:.3g} MB"
        f"{how} to {args.out} (thin {post.attrs['thin']}; --thin/--draws-out change it)",
        file=sys.stderr,
    )
    write_netcdf(res.idata, args.out, compress=args.compress)
    write_table(res.summary, args.summary)
    timings = {
        "sampling_incl_laplace_and_compile_s": round(float(res.fit.wall_time_s), 2),
        "compile_s": round(float(res.fit.compile_time_s), 2),
        "post_processing_in_main_s": round(t_post - started - float(res.fit.wall_time_s), 2),
        "writing_s": round(time.time() - t_post, 2),
    }
    write_run_log(
        args.out,
        command=sys.argv,
        inputs=[args.input],
        scene_toml=scene_to_toml(scene),
        seeds={"seed": args.seed},
        extra={"method": args.method, "prior": args.prior, "timings": timings},
        started=started,
    )
    finish_run_dir(run_dir, args.keep_run)
    if res.skipped.size:
        ids = ", ".join(str(v) for v in res.skipped[:10])
        more = " …" if res.skipped.size > 10 else ""
        print(
            f"brushmap infer: {res.skipped.size} cell(s) without any usable channel were "
            f"skipped: {ids}{more}",
            file=sys.stderr,
        )
    dom = res.domain
    if dom is not None and dom.n_out:
        n_ch = int(np.isfinite(dom.tail_prob).sum())
        worst = pd.Series(dom.worst[~dom.in_domain & np.isfinite(dom.tail_prob)])
        print(
            f"brushmap infer: {dom.n_out} of {n_ch} cells lie outside the prior predictive of "
            f"scene {scene.name!r} (tail probability < 1e-3; mostly {worst.mode().iloc[0]}); "
            "they are sampled and flagged in_domain = False: do not trust their posteriors",
            file=sys.stderr,
        )
    flagged = int((~res.summary["diagnostics_ok"] & ~res.summary["skipped"]).sum())
    if flagged and args.method in ("nuts", "nutpie"):
        print(
            f"brushmap infer: {flagged} cell(s) fail the diagnostics (R-hat > 1.01, bulk "
            "ESS < 100 or divergences); they are flagged in diagnostics_ok",
            file=sys.stderr,
        )
    from .inference.ppc import PPC_PROB

    summ = res.summary
    if "ppc_coverage" in summ:
        done = ~summ["skipped"].to_numpy(bool)
        cov = float(np.nanmean(summ["ppc_coverage"].to_numpy(float)[done])) if done.any() else 0
        left = [c for c in feats.columns if c not in lik]
        extra = f"; not in the likelihood, predicted only: {', '.join(left)}" if left else ""
        print(
            f"brushmap infer: posterior predictive check — {cov:.1%} of the observed channels "
            f"lie inside their {PPC_PROB:.0%} predictive interval (ppc_* columns){extra}",
            file=sys.stderr,
        )
    if args.report:
        from .inference.report import write_report

        write_report(res, scene, args.report, map_shape=inp.shape, hdi_prob=args.hdi_prob)
    return 0


def register(sub) -> None:
    """Add the ``infer`` subcommand to ``sub`` (argparse subparsers)."""
    from .cli import add_common

    p = sub.add_parser(
        "infer",
        help="posterior of the brush parameters per cell (NUTS on the PyTensor model)",
        description="Estimate the brush parameters of every cell (row of a feature table or "
        "pixel of a map) with PyMC: steady-state forward model in PyTensor, the scene's "
        "priors and feature-noise model, NUTS (the log density compiled once and "
        "vectorised over cells; each cell's chains adapt on their own). "
        "Writes an ArviZ InferenceData (float32, dim 'cell') and a per-cell summary.",
    )
    p.add_argument("input", help="feature table (.csv/.parquet) or map (.nc)")
    p.add_argument("--scene", required=True, help="built-in scene name or a TOML file")
    p.add_argument("--out", required=True, help="posterior InferenceData (.nc)")
    p.add_argument("--summary", required=True, help="per-cell summary table (.csv/.parquet)")
    p.add_argument(
        "--draws",
        type=int,
        default=1000,
        help="draws per chain (default 1000: with 4 chains every cell of a 64x64 map "
        "reaches R-hat <= 1.01; 500 leaves ~1 %% of cells just above)",
    )
    p.add_argument("--tune", type=int, default=200, help="tuning steps per chain (default 200)")
    p.add_argument("--chains", type=int, default=4, help="chains per cell (default 4)")
    from .cli import add_scheduler

    add_scheduler(p)
    p.add_argument(
        "--run-dir",
        type=Path,
        default=None,
        help="folder for finished chunks of cells; rerunning resumes (default: "
        ".OUT.run beside the output)",
    )
    p.add_argument("--keep-run", action="store_true", help="keep the run folder afterwards")
    p.add_argument(
        "--cores",
        type=int,
        default=2,
        help="worker processes of the local scheduler for large inputs (default 2)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--hdi-prob", type=float, default=0.94, help="HDI probability (default 0.94)")
    keep = p.add_mutually_exclusive_group()
    keep.add_argument(
        "--thin",
        type=int,
        default=None,
        help="keep every k-th draw in --out (default: thin so that at most 1000 draws per "
        "cell and about 100 MB in all are kept; the summary always uses every draw)",
    )
    keep.add_argument(
        "--draws-out",
        type=int,
        default=None,
        metavar="N",
        help="keep at most N draws per cell (all chains) in --out, e.g. 100 for a small "
        "file; --thin 1 keeps every draw",
    )
    p.add_argument(
        "--prior",
        choices=("broad", "population"),
        default="broad",
        help="broad (default: log-normal brush parameters at sigma_log 1 about the scene's "
        "[cell], the intracellular moduli and rate a decade at one sigma about the scene's) "
        "or the scene's population mixture",
    )
    p.add_argument(
        "--method",
        choices=("nuts", "nutpie", "laplace"),
        default="nuts",
        help="nuts (default: batched NUTS, every cell its own adaptation and tree, one "
        "vectorised density call per leapfrog step), nutpie (nutpie per cell, a "
        "cross-check) or laplace (fast Gaussian approximation, vectorised)",
    )
    p.add_argument("--target-accept", type=float, default=0.8, help="NUTS target acceptance")
    p.add_argument(
        "--retries",
        type=int,
        default=1,
        help="sample cells that fail the diagnostics (R-hat > 1.01, bulk ESS < 100, a "
        "divergence) again up to this many times, with twice the draws (thinned back), "
        "a longer warm-up and target acceptance ≥ 0.9 (default 1; 0 = off)",
    )
    p.add_argument(
        "--channels",
        help="comma-separated subset of likelihood channels (the others are still predicted "
        "and checked against the data: ppc_* columns)",
    )
    p.add_argument(
        "--compress",
        action="store_true",
        help="zlib-compress POSTERIOR.nc (~20 %% smaller for float32 draws, ~9x slower to write)",
    )
    p.add_argument("--report", metavar="DIR", help="write per-cell PNGs and index.html here")
    add_common(p)
    p.set_defaults(func=cmd_infer)
