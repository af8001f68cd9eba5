"""``brushmap demo`` and ``brushmap report``: the main job and a lab's report of a map."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register"]


def cmd_demo(args: argparse.Namespace) -> int:
    from ..studies.demo import run_demo
    from .options import progress_for

    idx = run_demo(
        args.out,
        quick=args.quick,
        seed=args.seed,
        progress=progress_for(args),
        quiet=True,
        full_draws=args.full_draws,
    )
    print(f"report: {idx}", file=sys.stderr)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from ..studies.demo import map_report

    idx = map_report(args.map, args.model, args.out)
    print(f"report: {idx}", file=sys.stderr)
    return 0


def register(sub) -> None:
    from .options import add_common, add_seed

    p = sub.add_parser(
        "demo",
        help="the whole method on a simulated map, as an HTML report",
        description="Simulate a 32x32 map of the cervical scene, train the classifier, classify "
        "the map, infer posteriors, run the feature-importance study and the "
        "error-vs-run-time table, and write DIR/index.html (about 5 minutes; "
        "--quick: about 1 minute).",
    )
    p.add_argument("--out", type=Path, default=Path("demo"), help="output folder (default demo)")
    p.add_argument("--quick", action="store_true", help="small budgets (used by the tests)")
    add_seed(p)
    p.add_argument(
        "--full-draws",
        action="store_true",
        help="keep every posterior draw in work/posterior_*.nc (≈ 400 MB; default: 100 draws "
        "per pixel of the map, the folder stays under 50 MB)",
    )
    add_common(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser(
        "report",
        help="HTML report of a map (simulated or measured)",
        description="Write DIR/index.html of a map: the channels it has; with --model the "
        "mapping index (per cell and map-level), its ROC when the map carries a truth and "
        "a banner for pixels outside the model's domain; for a measured map every curve "
        "with the fits its channels were read from and their residuals, the qc_flag and "
        "in_domain maps and the scene's provenance.",
    )
    p.add_argument("map", help="map (.nc) from simulate-map or read")
    p.add_argument(
        "--model",
        help="model from `brushmap train` (without one the report shows the map, its curves "
        "and flags, unclassified)",
    )
    p.add_argument("--out", type=Path, required=True, help="output folder")
    add_common(p)
    p.set_defaults(func=cmd_report)
