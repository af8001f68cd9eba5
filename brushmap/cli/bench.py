"""``brushmap bench``: error-vs-run-time report, forward throughput, stability matrix."""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

__all__ = ["register"]

ROOT = Path(__file__).resolve().parents[2]


def _bench_module(name: str):
    path = ROOT / "benchmarks" / f"bench_{name}.py"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: benchmark module not found (run from a source checkout)")
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def cmd_accuracy(args: argparse.Namespace) -> int:
    from ..studies.accuracy import markdown

    with_ = tuple(s for s in (args.with_ or "").split(",") if s)
    df = _bench_module("accuracy").run(Path(args.out), quick=args.quick, with_=with_)
    if not args.quiet:
        print(markdown(df))
    return 0


def cmd_forward(args: argparse.Namespace) -> int:
    mod = _bench_module("forward")
    df = mod.run(quick=args.quick)
    text = mod.markdown(df)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        df.to_csv(out / "forward.csv", index=False)
        (out / "forward.md").write_text(text + "\n")
    print(text)
    return 0


def cmd_stability(args: argparse.Namespace) -> int:
    from ..studies.stability import CASES, matrix_table, run_case

    res = {}
    for c in CASES:
        res[c.name] = run_case(c)
        if not args.quiet:
            print(f"{c.name} done", file=sys.stderr)
    text = matrix_table(res)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0 if all(r.ok for rr in res.values() for r in rr.values()) else 1


def register(sub) -> None:
    p = sub.add_parser(
        "bench",
        help="error-vs-run-time report, forward throughput, stability matrix",
        description="Benchmarks that issues ask for (see docs/accuracy.md, docs/stability.md).",
    )
    bs = p.add_subparsers(dest="bench_command", metavar="BENCH", required=True)
    a = bs.add_parser(
        "accuracy",
        help="error vs run time of every route (CSV, Markdown, PNG)",
        description="Write OUT/accuracy.csv, accuracy.md and accuracy.png.",
    )
    a.add_argument("--out", required=True, help="output directory")
    a.add_argument("--quick", action="store_true", help="~1 min version")
    a.add_argument(
        "--with",
        dest="with_",
        default="",
        help="comma-separated extra benchmark modules (e.g. infer,classify)",
    )
    a.add_argument("--quiet", action="store_true")
    a.set_defaults(func=cmd_accuracy)
    f = bs.add_parser("forward", help="forward throughput (cells/s) and speed-ups")
    f.add_argument("--out", help="output directory for forward.csv / forward.md")
    f.add_argument("--quick", action="store_true")
    f.set_defaults(func=cmd_forward)
    s = bs.add_parser("stability", help="run the stability matrix and print its table")
    s.add_argument("--out", help="write the Markdown table here")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_stability)
