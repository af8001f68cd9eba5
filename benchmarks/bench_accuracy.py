"""Error against run time of every solver route (``brushmap bench accuracy`` calls this).

Run as ``python benchmarks/bench_accuracy.py [OUT_DIR] [--quick]``; :func:`run`
returns the table (columns study, method, setting, metric, value, wall_time_s)
and writes ``accuracy.csv``, ``accuracy.md`` and ``accuracy.png`` into ``out_dir``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd


def run(out_dir: Path | str = "bench-out", quick: bool = False, with_: tuple[str, ...] = ()):
    """Run the registered accuracy studies and write the report into ``out_dir``."""
    from brushmap.studies.accuracy import run_report, write_report

    out = Path(out_dir)
    df = run_report(quick=quick, with_=with_, out_dir=out)
    write_report(df, out)
    return df


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    df: pd.DataFrame = run(args[0] if args else "bench-out", quick="--quick" in sys.argv)
    from brushmap.studies.accuracy import markdown

    print(markdown(df))
