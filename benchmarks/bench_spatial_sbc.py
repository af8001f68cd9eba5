"""Simulation-based calibration of the map-level sampler over the prior's whole range (issue 21).

Run as ``python benchmarks/bench_spatial_sbc.py [--maps 100] [--size 16] [--workers 2]
[--out DIR] [--old] [--from-csv ROWS]``. Every map is drawn from the spatial model's own prior
(:mod:`brushmap.classify.spatial`): π ~ U(0, 1), log ℓ ~ U(log 1, log size), log s ~
U(log 0.05, log 20), a diffusion-kernel field, probit classes with a unit nugget, and
calibrated Gaussian evidence log Λ ~ N(±d²/2, d²) (d = 1; Λ is then the exact
likelihood ratio). For every hyperparameter (the map's fraction, π, ℓ, s) it records
whether the 95 % interval covers the truth and the rank of the truth among 99 thinned
posterior draws (Talts et al. 2018, arXiv:1804.06788): under a correct sampler the ranks
are uniform on 0…99 and the coverage is 0.95 up to its binomial noise (± 0.043 at 100
maps). ``--old`` also runs the previous sampler (``git show <rev>:brushmap/classify/
spatial.py``, 2 chains × 1000 sweeps) on the same maps.

Writes ``spatial_sbc.csv`` (one row per map, sampler and quantity) and
``spatial_sbc.png`` (rank histograms) to ``--out`` and prints the coverage table.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

QUANTITIES = ("fraction", "pi", "range_px", "sd")
N_RANK = 99
OLD_REV = "ef9baa2"


def prior_map(size: int, seed: int, d: float = 1.0):
    """(truth dict, log Λ grid) of one map from the spatial prior."""
    from scipy.fft import idctn
    from scipy.special import ndtri

    from brushmap.classify.spatial import SD_BOUNDS, _laplacian_eigenvalues, heat_spectrum

    rng = np.random.default_rng([seed, 0x5BC])
    pi = rng.uniform(0.0, 1.0)
    ell = float(np.exp(rng.uniform(0.0, np.log(size))))
    s = float(np.exp(rng.uniform(*np.log(SD_BOUNDS))))
    shape = (size, size)
    c = s * s * heat_spectrum(_laplacian_eigenvalues(*shape), ell)
    g = ndtri(pi) * np.sqrt(1 + s * s) + idctn(
        np.sqrt(c) * rng.standard_normal(shape), norm="ortho"
    )
    z = g + rng.standard_normal(shape) > 0
    lr = np.where(z, d * d / 2, -d * d / 2) + d * rng.standard_normal(shape)
    return {"fraction": float(z.mean()), "pi": pi, "range_px": ell, "sd": s}, lr


def _load_old():
    src = subprocess.run(
        ["git", "show", f"{OLD_REV}:brushmap/classify/spatial.py"],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).resolve().parents[1],
    ).stdout
    path = Path(tempfile.mkdtemp()) / "spatial_old.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("spatial_old", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["spatial_old"] = mod
    spec.loader.exec_module(mod)
    return mod


def one_map(task: tuple) -> list[dict]:
    """Rows of one map: per sampler and quantity, coverage, rank and diagnostics."""
    size, seed, samplers = task
    truth, lr = prior_map(size, seed)
    rows = []
    for name in samplers:
        if name == "new":
            from brushmap.classify.spatial import SpatialSettings, spatial_posterior

            st = SpatialSettings(seed=seed)
        else:
            mod = _load_old()
            spatial_posterior, st = mod.spatial_posterior, mod.SpatialSettings(seed=seed)
        t0 = time.perf_counter()
        res = spatial_posterior(lr, settings=st)
        dt = time.perf_counter() - t0
        summ = {"fraction": res.prevalence, "pi": res.prior_prevalence, "range_px": res.range_px}
        summ["sd"] = res.sd
        for q in QUANTITIES:
            x = res.draws[q]
            idx = np.linspace(0, x.size - 1, N_RANK).round().astype(int)
            rows.append(
                {
                    "sampler": name,
                    "seed": seed,
                    "quantity": q,
                    "truth": truth[q],
                    "mean": summ[q]["mean"],
                    "lo": summ[q]["lo"],
                    "hi": summ[q]["hi"],
                    "covered": int(summ[q]["lo"] <= truth[q] <= summ[q]["hi"]),
                    "rank": int(np.sum(x[idx] < truth[q])),
                    "rhat": float(res.rhat.get(q, np.nan)),
                    "ess_bulk": float(getattr(res, "ess", {}).get(q, np.nan)),
                    "sweeps": int(res.sweeps),
                    "seconds": dt,
                }
            )
    return rows


def plot(df: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    samplers = list(dict.fromkeys(df["sampler"]))
    fig, axes = plt.subplots(
        len(samplers), 4, figsize=(13, 2.8 * len(samplers)), squeeze=False, sharey=True
    )
    bins = np.linspace(-0.5, N_RANK + 0.5, 11)
    for i, smp in enumerate(samplers):
        for j, q in enumerate(QUANTITIES):
            d = df[(df["sampler"] == smp) & (df["quantity"] == q)]
            ax = axes[i, j]
            ax.hist(d["rank"], bins=bins, color="#3b7dd8", edgecolor="white")
            m = len(d) / 10
            lo, hi = m - 2 * np.sqrt(m * 0.9), m + 2 * np.sqrt(m * 0.9)
            ax.axhspan(max(lo, 0.0), hi, color="0.85", zorder=0)
            ax.axhline(m, color="0.4", lw=0.8)
            ax.set_title(f"{smp}: {q} (cover {d['covered'].mean():.2f})", fontsize=9)
            ax.set_xlabel("rank of the truth among 99 draws [1]")
            if j == 0:
                ax.set_ylabel("maps per bin of 10 ranks [1]")
    fig.suptitle(
        f"SBC rank histograms, {df['seed'].nunique()} maps from the prior "
        "(grey: ±2 sd of a uniform count)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", type=int, default=100)
    ap.add_argument(
        "--first-seed",
        type=int,
        default=1000,
        help="seed of the first map (maps are seeds first … first + maps − 1; two runs over "
        "disjoint seed ranges can be joined with --from-csv)",
    )
    ap.add_argument("--size", type=int, default=16)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--old", action="store_true", help="also run the previous sampler")
    ap.add_argument("--out", default=None)
    ap.add_argument(
        "--from-csv",
        help="summarise and plot the rows of earlier (or partial) runs instead "
        "(comma-separated CSV files)",
    )
    args = ap.parse_args()
    samplers = ("new", "old") if args.old else ("new",)
    tasks = [(args.size, args.first_seed + k, samplers) for k in range(args.maps)]
    t0 = time.perf_counter()
    out = Path(args.out) if args.out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    if args.from_csv:
        rows = pd.concat([pd.read_csv(f) for f in args.from_csv.split(",")]).to_dict("records")
        done = pd.DataFrame(rows).groupby("seed")["sampler"].nunique()
        keep = set(done[done == done.max()].index)  # maps every sampler finished
        rows = [r for r in rows if r["seed"] in keep]
        tasks = []
    ex = ProcessPoolExecutor(args.workers) if args.workers > 1 and tasks else None
    try:
        parts = ex.map(one_map, tasks) if ex is not None else map(one_map, tasks)
        for k, part in enumerate(parts):
            rows += part
            if out is not None:  # rows so far (a long run can be read while it runs)
                pd.DataFrame(rows).to_csv(out / "spatial_sbc.partial.csv", index=False)
            print(f"map {k + 1}/{len(tasks)}: {time.perf_counter() - t0:.0f} s", flush=True)
    finally:
        if ex is not None:
            ex.shutdown()
    df = pd.DataFrame(rows)
    from scipy.stats import chisquare

    summary = []
    for (smp, q), d in df.groupby(["sampler", "quantity"], sort=False):
        counts = np.histogram(d["rank"], bins=np.linspace(-0.5, N_RANK + 0.5, 11))[0]
        summary.append(
            {
                "sampler": smp,
                "quantity": q,
                "maps": len(d),
                "coverage_95": d["covered"].mean(),
                "rank_chi2_p": chisquare(counts).pvalue,
                "rhat_gt_1.01": (d["rhat"] > 1.01).mean(),
                "rhat_max": d["rhat"].max(),
                "ess_bulk_min": d["ess_bulk"].min(),
                "mean_sweeps": d["sweeps"].mean(),
                "mean_seconds": d["seconds"].mean(),
            }
        )
    summ = pd.DataFrame(summary)
    if out is not None:
        df.to_csv(out / "spatial_sbc.csv", index=False)
        summ.to_csv(out / "spatial_sbc_summary.csv", index=False)
        plot(df, out / "spatial_sbc.png")
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(summ.to_string(index=False))
    n_maps = df["seed"].nunique()
    print(f"{n_maps} maps {args.size}x{args.size}: {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
