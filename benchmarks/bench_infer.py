"""Error against run time of the per-cell posterior (``brushmap.inference``).

Run as ``python benchmarks/bench_infer.py [--quick]``; :func:`run` returns the rows
(columns ``study, method, setting, metric, value, wall_time_s``) for the
error-vs-time report. Cells are drawn from the ``cervical`` populations and the
model uses the population-mixture prior (so coverage is a fair calibration
check). Methods, all on one core: batched NUTS (the default of ``brushmap
infer``: the density compiled once and vectorised over cells) at several draw
counts, nutpie NUTS (compiled once, re-run per cell), and the vectorised
Laplace approximation; plus simulation-based calibration of batched NUTS
(min χ² p-value of the rank histograms over the 13 quantities). The 4096-cell
map time is projected from the measured time per cell on one core, halved for
2 worker processes, plus the one-off compile time (each worker compiles once,
in parallel); the measured map run is ``benchmarks/bench_infer_map.py``. The
compiled-density cache is a fresh folder, so ``compile_seconds`` is a real
compile; NUTS rows use the default single retry of cells that fail the
diagnostics unless marked "no retry".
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
    per_cell = (wall - compile_s) / n
    rows = []
    for q in ("effective_brush_modulus_Pa", "storage_modulus_Pa", "loss_modulus_Pa", "e0_Pa"):
        t = summary[f"true_{q}" if f"true_{q}" in summary else q].to_numpy(float)[ok]
        m = summary[f"{q}_mean"].to_numpy(float)[ok]
        rows.append(
            (f"median_abs_log_error_posterior_mean_{q}", float(np.median(np.abs(np.log(m / t)))))
        )
    rows += [
        ("hdi90_coverage_min_over_quantities", min(cov[q] for q in QUANTITIES)),
        ("hdi90_coverage_mean_over_quantities", float(np.mean([cov[q] for q in QUANTITIES]))),
        ("fraction_cells_rhat_le_1.01", float((summary["r_hat_max"][ok] <= 1.01).mean())),
        ("fraction_cells_with_divergences", float((summary["divergences"][ok] > 0).mean())),
        ("fraction_cells_sampled_twice", float((summary["attempts"][ok] > 1).mean())),
        ("seconds_per_cell", per_cell),
        ("compile_seconds", compile_s),
        # NUTS: 2 worker processes; Laplace is one vectorised process (no halving)
        (
            "projected_4096_cells_2_cores_seconds",
            compile_s + N_MAP * per_cell / (2 if method.startswith("nuts") else 1),
        ),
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
    import os
    import tempfile
    import warnings

    warnings.filterwarnings("ignore")
    # compile times from scratch: an empty compiled-density cache for this run
    os.environ["BRUSHMAP_CACHE_DIR"] = tempfile.mkdtemp(prefix="brushmap-bench-cache-")
    from brushmap.inference.calibration import calibrate
    from brushmap.inference.sampling import SamplerSettings as S
    from brushmap.scene import load_scene

    scene = load_scene("cervical")
    n = 40 if quick else 200
    rows = []
    # the first NUTS setting pays the one-off compile (reported as compile_seconds)
    # (draws, tune, retries): the default retries cells that fail the diagnostics once
    nuts = (
        [(500, 300, 1)]
        if quick
        else [(200, 200, 1), (500, 300, 1), (1000, 200, 0), (1000, 200, 1), (1000, 300, 1)]
    )
    for draws, tune, retries in nuts:
        t0 = time.perf_counter()
        st = S.make(draws=draws, tune=tune, chains=4, retries=retries)
        s, cov, wall = calibrate(scene, "population", n, seed=7, settings=st)
        comp = float(s.attrs.get("compile_s", 0.0))
        label = f"4x{draws}+{tune}" + ("" if retries else ", no retry")
        rows += _rows("nuts-batched", label, s, cov, time.perf_counter() - t0, n, comp)
    for draws, tune in [(500, 300)] if not quick else []:
        t0 = time.perf_counter()
        st = S.make(method="nutpie", draws=draws, tune=tune, chains=4)
        s, cov, wall = calibrate(scene, "population", n, seed=7, settings=st)
        comp = float(s.attrs.get("compile_s", 0.0))
        rows += _rows("nuts-nutpie", f"4x{draws}+{tune}", s, cov, time.perf_counter() - t0, n, comp)
    from brushmap.inference.calibration import rank_uniformity_pvalues, sbc_ranks

    n_sbc = 100 if quick else 400
    ranks, wall = sbc_ranks(scene, "population", n_sbc, seed=11)
    p = rank_uniformity_pvalues(ranks)
    rows.append(
        {
            "study": "infer",
            "method": "nuts-batched",
            "setting": f"SBC {n_sbc} cells, 4x1000+200, 99 ranks, 10 bins",
            "metric": "sbc_min_chi2_pvalue_over_quantities",
            "value": min(p.values()),
            "wall_time_s": wall,
        }
    )
    t0 = time.perf_counter()
    st = S.make(method="laplace", draws=500)
    s, cov, wall = calibrate(scene, "population", n, seed=7, settings=st)
    rows += _rows(
        "laplace-vectorised", "4x500 Gaussian draws", s, cov, time.perf_counter() - t0, n, 0.0
    )
    df = pd.DataFrame(rows)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "bench_infer.csv", index=False)
    return df


if __name__ == "__main__":
    df = run(Path("bench_out"), quick="--quick" in sys.argv)
    pd.set_option("display.width", 200)
    print(df.to_string(index=False))
