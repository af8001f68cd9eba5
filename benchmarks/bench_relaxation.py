"""Relaxation-model comparison on the shared stress-relaxation curves (issue 13 §5).

Run as ``python benchmarks/bench_relaxation.py [--hold] [--loo] [--png FILE]``. For
every shared curve (``fmt-jpk-sr_cell1-0008`` and ``sr_oocyte_cell1-0001 ... 0005``)
it builds the loading history as :func:`brushmap.data.afm.measured.featurise_curve`
does, fits the three models of :mod:`brushmap.data.afm.relaxation_models`, and prints
per model its parameters, the BIC of the thinned curve (and its difference to the
winner), R^2, the residual rms over the approach and over the hold, the winner and
the time per curve. ``--hold`` adds the same comparison with the likelihood on the
hold only (the models still driven by the whole history); ``--loo`` adds the PSIS-LOO
check (ELPD, p_loo, Pareto k); ``--png`` draws data, fits and residuals.
:func:`run` returns the rows as a DataFrame.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

AFM_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "afm"
FILES = ["fmt-jpk-sr_cell1-0008.jpk-force"] + [
    f"sr_oocyte_cell1-000{i}.jpk-force" for i in range(1, 6)
]


def _history(path: Path, scored: str):
    """The curve's loading history, built with measured.py's own steps."""
    from brushmap.data.afm import afm_curves as ac
    from brushmap.data.afm.measured import (
        _SEGMENTS,
        BASELINE_FRACTION,
        load_curves,
        relaxation_history,
    )

    curve = load_curves(path)[0]
    i_prep, i_appr, i_hold = _SEGMENTS[curve.modality]
    appr = curve.segment == i_appr
    h, f = curve.height[appr], curve.force[appr]
    prep = curve.segment == i_prep
    if prep.sum() >= ac.MIN_POINTS:
        base, i_fit = ac.baseline_from_pause(curve.force[prep]), 0
    else:
        base = ac.baseline_from_approach(h, f, BASELINE_FRACTION)
        i_fit = int(round(BASELINE_FRACTION * h.size))
    ic = ac.contact_point_index(h, f - base(h), curve.spring_constant, i_fit)
    at_start = ac.contact_at_start(h, f)
    n_appr = int(appr.sum()) - ic
    return relaxation_history(curve, i_hold, base, ic, scored), n_appr, at_start


def run(scorings=("all",), loo: bool = False, png: Path | None = None) -> pd.DataFrame:
    """Compare the models on every shared curve; one row per curve, scoring and model."""
    from brushmap.data.afm import relaxation_models as rm

    rows = []
    plots = {}
    for name in FILES:
        path = AFM_DIR / name
        if not path.is_file():
            print(f"skipped {name}: not found in {AFM_DIR}")
            continue
        for scored in scorings:
            hist, n_appr, at_start = _history(path, scored)
            t0 = time.perf_counter()
            cmp = rm.compare_models(hist)
            seconds = time.perf_counter() - t0
            bic_best = cmp.fits[cmp.best].bic
            full = hist.block_mean(hist.force_N)
            in_appr = hist.block_mean(np.arange(hist.time_s.size)) < n_appr
            for model, fit in cmp.fits.items():
                f_all = hist.block_mean(_simulate(fit, hist))
                r = full - f_all
                row = {
                    "curve": name.removesuffix(".jpk-force"),
                    "scored": scored,
                    "contact_at_start": at_start,
                    "model": model,
                    "winner": cmp.best,
                    "bic": fit.bic,
                    "delta_bic": fit.bic - bic_best,
                    "n_parameters": fit.n_parameters,
                    "engaged": fit.engaged,
                    "r2": fit.r2,
                    "rms_approach_nN": 1e9 * float(np.sqrt(np.mean(r[in_appr] ** 2))),
                    "rms_hold_nN": 1e9 * float(np.sqrt(np.mean(r[~in_appr] ** 2))),
                    "tau_grid_points": fit.tau,
                    "n_effective": fit.n_effective,
                    "seconds_per_curve": seconds,
                    "params": ", ".join(f"{k}={v:.4g}" for k, v in fit.params.items()),
                }
                if loo and fit.engaged:
                    res = rm.psis_loo(fit, hist)
                    row.update(
                        elpd_loo=res.elpd_loo,
                        p_loo=res.p_loo,
                        pareto_k_max=res.pareto_k_max,
                        share_k_above_0p7=res.share_k_above_0p7,
                        proposal_k=res.proposal_k,
                    )
                rows.append(row)
                if scored == "all":
                    plots.setdefault(name, (hist, {}))[1][model] = f_all
    df = pd.DataFrame(rows)
    if png is not None and plots:
        _figure(plots, png)
    return df


def _simulate(fit, hist) -> np.ndarray:
    """Model force at every sample (a collapsed brush is the SLS it reduces to)."""
    from brushmap.data.afm import relaxation_models as rm

    if fit.model == "two_stage_brush" and not fit.engaged:
        p = fit.params
        return rm.simulate("sls", hist, [p["g_inf_N_per_m"], p["g_1_N_per_m"], p["alpha_per_s"]])
    return rm.simulate(fit.model, hist, fit.params)


def _figure(plots: dict, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    name = next((n for n in plots if "0001" in n), next(iter(plots)))
    hist, fits = plots[name]
    t = hist.block_mean(hist.time_s)
    y = hist.block_mean(hist.force_N)
    fig, (ax0, ax1, ax2) = plt.subplots(3, 1, figsize=(7.5, 9), sharex=True)
    ax0.plot(t, 1e9 * y, "k", lw=2.5, alpha=0.35, label="measured")
    colors = {"sls": "C0", "two_relaxation_times": "C1", "two_stage_brush": "C2"}
    for model, f in fits.items():
        ax0.plot(t, 1e9 * f, color=colors[model], lw=1, label=model)
        ax1.plot(t, 1e9 * (y - f), color=colors[model], lw=1, label=model)
    for h2, fits2 in plots.values():
        t2, y2 = h2.block_mean(h2.time_s), h2.block_mean(h2.force_N)
        for model, f in fits2.items():
            ax2.plot(t2, 1e9 * (y2 - f), color=colors[model], lw=0.6, alpha=0.6)
    ax0.set_ylabel("force (nN)")
    ax0.set_title(f"{name.removesuffix('.jpk-force')}: approach (0-1 s) and 30 s hold")
    ax0.legend(fontsize=8)
    ax1.set_ylabel("residual (nN)")
    ax1.axhline(0, color="k", lw=0.5)
    ax2.set_ylabel("residual, all six (nN)")
    ax2.axhline(0, color="k", lw=0.5)
    for ax in (ax0, ax1, ax2):
        ax.set_xscale("symlog", linthresh=1.0)
        ax.axvspan(0, float(t[np.argmax(y)]), color="0.9", zorder=-1)
    ax2.set_xlabel("time from contact (s; linear to 1 s, log beyond)")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    tmp = png.with_name(png.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(png)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hold", action="store_true", help="also score the hold only")
    ap.add_argument("--loo", action="store_true", help="add the PSIS-LOO check")
    ap.add_argument("--png", type=Path, default=None, help="write data/fits/residuals PNG")
    args = ap.parse_args()
    scorings = ("all", "hold") if args.hold else ("all",)
    df = run(scorings, args.loo, args.png)
    if df.empty:
        return
    pd.set_option("display.width", 250)
    pd.set_option("display.max_colwidth", 200)
    for (curve, scored), g in df.groupby(["curve", "scored"], sort=False):
        print(
            f"\n{curve}  scored={scored}  winner={g['winner'].iloc[0]}  "
            f"contact_at_start={g['contact_at_start'].iloc[0]}  "
            f"tau={g['tau_grid_points'].iloc[0]:.0f}  n_eff={g['n_effective'].iloc[0]:.0f}  "
            f"{g['seconds_per_curve'].iloc[0]:.2f} s/curve"
        )
        cols = ["model", "bic", "delta_bic", "n_parameters", "engaged", "r2"]
        cols += ["rms_approach_nN", "rms_hold_nN"]
        cols += [c for c in ("elpd_loo", "p_loo", "pareto_k_max", "proposal_k") if c in g]
        print(g[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
        for _, r in g.iterrows():
            print(f"  {r['model']}: {r['params']}")
    print("\nseconds per curve (all models):")
    print(df.groupby("scored")["seconds_per_curve"].describe()[["min", "50%", "max"]])


if __name__ == "__main__":
    main()
