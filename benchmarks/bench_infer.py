"""Error against run time of the per-cell posterior (``brushmap.inference``).

Run as ``python benchmarks/bench_infer.py [--quick]``; :func:`run` returns the rows
(columns ``study, method, setting, metric, value, wall_time_s``) for the
error-vs-time report. Cells are drawn from the ``cervical`` populations and the
model uses the population-mixture prior (so coverage is a fair calibration
check). Methods: NUTS (nutpie, compiled once per channel set and re-run per cell)
at several draw counts, and batched mean-field ADVI. The 4096-cell map time is
projected from the measured time per cell on this machine (2 cores), plus the
one-off compile time.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

N_MAP = 4096


def _rows(method, setting, summary, cov, wall, n, compile_s):
    from brushmap.inference.posterior import QUANTITIES

    ok = ~summary["skipped"].to_numpy(bool)
    t = summary["effective_brush_modulus_Pa"].to_numpy(float)[ok]
    m = summary["effective_brush_modulus_Pa_mean"].to_numpy(float)[ok]
    per_cell = (wall - compile_s) / n
    rows = [
        (
            "posterior_mean_abs_log_error_effective_brush_modulus",
            float(np.median(np.abs(np.log(m / t)))),
        ),
        ("hdi90_coverage_min_over_quantities", min(cov[q] for q in QUANTITIES)),
        ("hdi90_coverage_mean_over_quantities", float(np.mean([cov[q] for q in QUANTITIES]))),
        ("fraction_cells_rhat_le_1.01", float((summary["r_hat_max"][ok] <= 1.01).mean())),
        ("fraction_cells_with_divergences", float((summary["divergences"][ok] > 0).mean())),
        ("seconds_per_cell", per_cell),
        ("compile_seconds", compile_s),
        ("projected_4096_cells_seconds", compile_s + N_MAP * per_cell),
    ]
    return [
        {
            "study": "infer",
            "method": method,
            "setting": setting,
            "metric": k,
            "value": v,
            "wall_time_s": wall,
        }
        for k, v in rows
    ]


def run(out_dir: str | Path, quick: bool = False) -> pd.DataFrame:
    """Measure error, coverage and time; write ``bench_infer.csv`` into ``out_dir``."""
    import warnings

    warnings.filterwarnings("ignore")
    from brushmap.inference.calibration import calibrate
    from brushmap.scene import load_scene

    scene = load_scene("cervical")
    n = 10 if quick else 100
    rows = []
    nuts = [(200, 200)] if quick else [(100, 200), (250, 300), (500, 500)]
    for draws, tune in nuts:
        t0 = time.perf_counter()
        s, cov, wall = calibrate(scene, "population", n, seed=7, draws=draws, tune=tune, chains=4)
        comp = float(s.attrs.get("compile_s", 0.0))
        rows += _rows("nuts-nutpie", f"4x{draws}+{tune}", s, cov, time.perf_counter() - t0, n, comp)
    for it in [5000] if quick else [5000, 20000]:
        t0 = time.perf_counter()
        s, cov, wall = calibrate(
            scene,
            "population",
            n,
            seed=7,
            method="advi",
            draws=250,
            chains=4,
            advi_iterations=it,
        )
        rows += _rows(
            "advi-meanfield-batched", f"{it} iterations", s, cov, time.perf_counter() - t0, n, 0.0
        )
    df = pd.DataFrame(rows)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "bench_infer.csv", index=False)
    return df


if __name__ == "__main__":
    df = run(Path("bench_out"), quick="--quick" in sys.argv)
    print(df.to_markdown(index=False) if hasattr(df, "to_markdown") else df.to_string())
