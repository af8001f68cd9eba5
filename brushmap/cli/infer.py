"""``brushmap infer``: Bayesian inference of the brush parameters per cell.

NUTS batched over cells on the PyTensor model (default), nutpie per cell, or
the vectorised Laplace approximation (:mod:`brushmap.inference.sampling`).
Registered by :mod:`brushmap.cli` (``register(subparsers)``). PyTensor, PyMC,
nutpie and ArviZ are imported inside the command.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register"]


def cmd_infer(args: argparse.Namespace) -> int:
    from ..batch import Runner
    from ..inference.sampling import SamplerSettings
    from ..scene import load_scene
    from ..studies.infer_file import InferOutputs, infer_file
    from .options import check_output, progress

    scene = load_scene(args.scene)
    want = [c.strip() for c in args.channels.split(",") if c.strip()] if args.channels else None
    settings = SamplerSettings.make(
        method=args.method,
        draws=args.draws,
        tune=args.tune,
        chains=args.chains,
        seed=args.seed,
        target_accept=args.target_accept,
        retries=args.retries,
    )
    check_output(args.out, (".nc",))
    check_output(args.summary, (".csv", ".parquet"))
    bars = []

    def bar_for(n_cells: int):
        bar = progress(None, total=n_cells, desc="infer", args=args)
        bars.append(bar)
        done = [0.0]

        def advance(cells: float) -> None:
            """Cells finished (fractions while a batch iterates); the bar shows whole cells."""
            done[0] += cells
            bar.update(int(done[0] + 1e-9) - bar.n)

        return advance

    def notify(msg: str) -> None:
        for bar in bars:
            bar.close()
        print(msg, file=sys.stderr)

    outputs = InferOutputs(
        posterior=Path(args.out),
        summary=Path(args.summary),
        report=Path(args.report) if args.report else None,
        run_dir=args.run_dir,
        keep_run=args.keep_run,
        compress=args.compress,
    )
    infer_file(
        args.input,
        scene,
        args.prior,
        settings,
        outputs,
        channels=want,
        runner=Runner(args.scheduler, n_workers=args.cores, desc="infer"),
        progress=bar_for,
        thin=args.thin,
        draws_out=args.draws_out,
        hdi_prob=args.hdi_prob,
        command=sys.argv,
        notify=notify,
    )
    return 0


def register(sub) -> None:
    """Add the ``infer`` subcommand to ``sub`` (argparse subparsers)."""
    from .options import add_common, add_run_dir, add_scheduler, add_seed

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
    add_scheduler(p)
    add_run_dir(p, "chunks of cells")
    p.add_argument(
        "--cores",
        type=int,
        default=2,
        help="worker processes of the local scheduler for large inputs (default 2)",
    )
    add_seed(p, help="random seed (default 0)")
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
