"""Figures of the data issue: population throughput, map simulation, reading a real map.

Run as ``python benchmarks/bench_data.py [--quick] [--out-dir DIR]``; prints a
Markdown table. :func:`run` returns the rows as a DataFrame with columns
``study, method, setting, metric, value, wall_time_s``:

* ``population`` — :func:`brushmap.data.synthetic.population.make_population` on the
  ``cervical`` scene, steady route, noise on: cells per second at 10⁵ cells
  (best of the repeats, after a warm-up that builds the beam coefficients);
* ``simulate-map`` — :func:`brushmap.data.synthetic.maps.simulate_map`, 64×64 cervical map:
  seconds per map;
* ``read`` — read and featurise the real 2×2 JPK force map
  (``benchmarks/bench_read.py``): median seconds (skipped with a note when the
  sample folder ``../shared/data/afm`` is absent).
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import pandas as pd

COLUMNS = ("study", "method", "setting", "metric", "value", "wall_time_s")


def _best(fn, repeats: int) -> tuple[float, float]:
    """(best, total) wall time of ``repeats`` calls of ``fn`` after one warm-up."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), sum(times)


def _bench_read_module():
    path = Path(__file__).with_name("bench_read.py")
    spec = importlib.util.spec_from_file_location("bench_read", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run(out_dir: str | Path | None = None, quick: bool = False) -> pd.DataFrame:
    """Measure the figures.

    Parameters
    ----------
    out_dir : path, optional
        Folder to write ``bench_data.csv`` into (atomically).
    quick : bool
        Fewer repeats (and 10⁴ cells) for a smoke run.

    Returns
    -------
    DataFrame
        One row per figure, columns :data:`COLUMNS`.
    """
    from brushmap.data.synthetic.maps import simulate_map
    from brushmap.data.synthetic.population import make_population
    from brushmap.scene import load_scene

    scene = load_scene("cervical")
    repeats = 1 if quick else 5
    n = 10_000 if quick else 100_000
    rows = []
    best, total = _best(lambda: make_population(scene, n, seed=0), repeats)
    rows.append(
        (
            "population",
            "make_population",
            f"cervical, steady, n={n}",
            "cells_per_s",
            n / best,
            total,
        )
    )
    best, total = _best(lambda: simulate_map(scene, (64, 64), seed=0), repeats)
    rows.append(("simulate-map", "simulate_map", "cervical, steady, 64x64", "time_s", best, total))
    bench_read = _bench_read_module()
    if bench_read.MAP.is_file():
        res = bench_read.run(repeats=3 if quick else 10)
        rows.append(
            (
                "read",
                "read_measured_map",
                f"{res['file']} ({res['n_curves']} curves, {res['n_samples']} samples)",
                "median_time_s",
                res["median_s"],
                sum(res["times_s"]),
            )
        )
    else:
        rows.append(("read", "read_measured_map", f"{bench_read.MAP} absent", "skipped", 0.0, 0.0))
    df = pd.DataFrame(rows, columns=list(COLUMNS))
    if out_dir is not None:
        from brushmap.data.output.io import write_table

        write_table(df, Path(out_dir) / "bench_data.csv")
    return df


def _markdown(df: pd.DataFrame) -> str:
    head = "| " + " | ".join(df.columns) + " |"
    sep = "|" + "---|" * len(df.columns)
    body = [
        "| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in row) + " |"
        for row in df.itertuples(index=False)
    ]
    return "\n".join([head, sep, *body])


def main() -> None:
    """Print the figures as a Markdown table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out-dir")
    args = ap.parse_args()
    print(_markdown(run(args.out_dir, args.quick)))


if __name__ == "__main__":
    main()
