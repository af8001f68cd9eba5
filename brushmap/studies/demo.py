"""The main job end to end (``brushmap demo``) and the report of a map (``brushmap report``).

The demo runs the same steps a user would — ``simulate-map``, ``train``,
``classify``, ``infer``, ``importance``, ``bench accuracy`` — in-process, into
one folder (``train``, ``classify`` and ``importance`` through the library functions
those commands call), and assembles their outputs into ``index.html``:

1. a 32×32 map of the ``cervical`` scene with a coherent cancerous region;
2. a classifier trained on a synthetic population of the same scene;
3. the mapping index over the map and its ROC curve against the truth, and the
   map-level index (``classify --spatial``) beside it with both calibrations;
4. posterior inference on the whole map (posterior maps of λE_b) and per-cell
   reports for a sample of cells;
5. the feature-importance study on a small budget;
6. the error-vs-run-time table of the solver routes.

``--quick`` shrinks every budget (the tests run it); the figures of the full
run are in the README.
"""

from __future__ import annotations

import re
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ..data.output.html import REPORT_DPI, colorbar, markdown_html, pixel_axes, si_scale  # noqa: E402
from ..data.output.io import read_netcdf, read_table  # noqa: E402
from ..scene import load_scene  # noqa: E402
from .report import Figure, Section, write_report  # noqa: E402

__all__ = ["DemoSettings", "run_demo", "map_report"]


class DemoSettings:
    """Budgets of the demo (full or quick).

    Decision (size): the map's posterior file keeps :attr:`map_draws_out` draws per
    pixel (the summary and the posterior maps use every draw), so the demo folder
    stays ≤ 50 MB (a 32×32 Laplace posterior with every draw is ≈ 400 MB);
    ``full_draws`` keeps every draw of both posterior files.
    """

    def __init__(self, quick: bool = False, seed: int = 0, full_draws: bool = False) -> None:
        self.quick = quick
        self.seed = seed
        self.full_draws = full_draws
        self.map_draws_out = 100
        self.shape = "16x16" if quick else "32x32"
        self.n_train = 2000 if quick else 10000
        self.train_settings = (
            {"candidates": ("logistic-quadratic",), "cv_folds": 3} if quick else {}
        )
        self.importance_n = 1500 if quick else 4000
        self.importance_settings = {"folds": 3} if quick else {}
        self.importance_sweep = None if quick else "sweep"
        self.infer_sample = 2 if quick else 8
        self.draws = 150 if quick else 500
        self.tune = 150 if quick else 500
        self.chains = 2 if quick else 4
        self.fast_method = "laplace"

    def keep_draws(self, draws_out: int | None) -> dict:
        """``thin``/``draws_out`` of :func:`brushmap.studies.infer_file.infer_file` for the
        draws kept in a posterior file."""
        if self.full_draws:
            return {"thin": 1, "draws_out": None}
        return {"thin": None, "draws_out": draws_out}


def _plot_feature_maps(ds, names: Sequence[str], path: Path, title: str) -> None:
    """One map per channel, three to a row at the report's width; each colorbar says
    the channel's unit (SI-prefixed or with its power of ten: no offset text)."""
    n = len(names)
    cols = min(n, 3)
    rows = -(-n // cols)
    ny, nx = ds[names[0]].shape[-2:] if n else (1, 1)
    row_in = min(3.0, 0.9 + 2.3 * ny / max(nx, 1))  # a strip of a map gets a low row
    fig, axes = plt.subplots(rows, cols, figsize=(3.5 * cols, row_in * rows + 0.4), squeeze=False)
    for ax, name in zip(axes.flat, names, strict=False):
        v = ds[name].values.astype(float)
        scale, unit = si_scale(v, str(ds[name].attrs.get("units", "")))
        im = ax.imshow(v * scale, origin="lower", cmap="viridis")
        ax.set_title(name, fontsize=8)
        pixel_axes(ax)
        colorbar(fig, im, ax, f"[{unit}]", shrink=0.85)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=REPORT_DPI)
    plt.close(fig)


def _roc(ds, path: Path) -> float:
    from sklearn.metrics import roc_auc_score, roc_curve

    y = ds["is_cancer"].values.ravel().astype(int)
    p = ds["mapping_index"].values.ravel()
    ok = np.isfinite(p)
    fpr, tpr, _ = roc_curve(y[ok], p[ok])
    auc = float(roc_auc_score(y[ok], p[ok]))
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.plot(fpr, tpr, label=f"mapping index, AUC = {auc:.3f}")
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set_xlabel("false-positive rate [1]")
    ax.set_ylabel("true-positive rate [1]")
    ax.set_title("ROC against the map's truth")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=REPORT_DPI)
    plt.close(fig)
    return auc


def _copy_pngs(src: Path, dst: Path, prefix: str, limit: int | None = None) -> list[str]:
    out = []
    for p in sorted(src.glob("*.png"))[:limit]:
        name = f"{prefix}{p.name}"
        shutil.copy(p, dst / name)
        out.append(name)
    return out


def run_demo(
    out_dir: str | Path,
    *,
    quick: bool = False,
    seed: int = 0,
    progress: Callable | None = None,
    quiet: bool = True,
    full_draws: bool = False,
) -> Path:
    """Run the demo into ``out_dir`` and return the path of ``index.html``
    (``full_draws``: keep every posterior draw, see :class:`DemoSettings`)."""
    s = DemoSettings(quick, seed, full_draws)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = out / "work"
    work.mkdir(exist_ok=True)
    times: dict[str, float] = {}
    steps = ["map", "train", "classify", "infer", "importance", "accuracy"]
    bar = progress(steps, total=len(steps), desc="demo") if progress else steps
    sections: list[Section] = []
    spatial_res = None
    for step in bar:
        t0 = time.time()
        if step == "map":
            from ..data.output.io import write_netcdf
            from ..data.output.schema import validate_map
            from ..data.synthetic.maps import parse_shape, simulate_map

            ds_map = simulate_map(load_scene("cervical"), parse_shape(s.shape), seed)
            validate_map(ds_map, str(work / "map.nc"))
            write_netcdf(ds_map, work / "map.nc")
        elif step == "train":
            from ..classify.model import TrainSettings
            from ..classify.train import train_model

            train_model(
                load_scene("cervical"),
                work / "model.skops",
                n=s.n_train,
                seed=seed + 1,
                settings=TrainSettings(seed=seed + 1, **s.train_settings),
            )
        elif step == "classify":
            from ..classify.mapping import PoolOptions, classify_file
            from ..classify.model import load_model

            mdl = load_model(work / "model.skops")
            classify_file(mdl, work / "map.nc", work / "classified.nc", out / "mapping_index.png")
            spatial_res = classify_file(
                mdl,
                work / "map.nc",
                work / "classified_spatial.nc",
                out / "map_level.png",
                options=PoolOptions(spatial=True, prevalence="auto"),
            )
        elif step == "infer":
            _infer_step(work, out, s, quiet)
        elif step == "importance":
            from ..classify.importance import ImportanceSettings, importance_study

            importance_study(
                load_scene("cervical"),
                work / "importance",
                ImportanceSettings(
                    n_cells=s.importance_n,
                    repeats=1,
                    permutation_repeats=2,
                    seed=seed,
                    **s.importance_settings,
                ),
                sweep=s.importance_sweep,
            )
        elif step == "accuracy":
            if quick:
                _mini_accuracy(work / "map.nc", work / "accuracy")
            else:
                from .accuracy import run_report
                from .accuracy import write_report as write_accuracy

                write_accuracy(run_report(quick=True), work / "accuracy")
        times[step] = time.time() - t0
    ds = read_netcdf(work / "classified.nc")
    auc = _roc(ds, out / "roc.png")
    feats = [v for v in ("qs_force_N", "hf_amplitude_m", "hf_phase_rad") if v in ds]
    _plot_feature_maps(ds, feats, out / "features.png", "measured channels (with noise)")
    truth = ds["is_cancer"].values
    frac = float(truth.mean())
    sections.append(
        Section(
            "map",
            "The map and its truth",
            (
                f"A {s.shape} map of the <code>cervical</code> scene: {frac:.0%} of the cells are "
                "cancerous, in spatially coherent regions (a thresholded smooth random field). "
                "Each pixel carries the features of one simulated cell with measurement noise.",
            ),
            (Figure("features.png", "features per pixel"),),
        )
    )
    metrics = _read_json(work / "model.metrics.json")
    para = (
        f"Classifier trained on {s.n_train} synthetic cells "
        f"(method: {metrics.get('method', '?')}; cross-validated ROC AUC "
        f"{_fmt(metrics, 'auc')}, Brier {_fmt(metrics, 'brier')}, expected "
        f"calibration error {_fmt(metrics, 'ece')}). On this map the mapping index "
        f"separates the classes with ROC AUC = {auc:.3f}."
    )
    sections.append(
        Section(
            "mapping-index",
            "Mapping index",
            (para,),
            (
                Figure("mapping_index.png", "mapping index (left) and truth"),
                Figure("roc.png", "ROC curve against the truth"),
            ),
        )
    )
    sections.append(
        _map_level_section(
            spatial_res,
            read_netcdf(work / "classified_spatial.nc"),
            out,
            "map_level.png",
            cell_ds=ds,
        )
    )
    sections.append(_posterior_section(work, out))
    sections.append(_importance_section(work, out))
    sections.append(_accuracy_section(work, out))
    tt = pd.DataFrame({"step": list(times), "wall_time_s": [round(v, 2) for v in times.values()]})
    sections.append(
        Section(
            "timing",
            "Run time of this report",
            ("Wall time of each step on this machine.",),
            tables=(("steps", tt),),
        )
    )
    return write_report(
        out,
        "brushmap demo: cervical epithelial cells",
        sections,
        meta=f"seed {seed}; {'quick' if quick else 'full'} budget; "
        f"total {sum(times.values()):.0f} s",
    )


def _fmt(d: dict, key: str) -> str:
    """``d["metrics"][key]`` formatted, or ``?``."""
    v = d.get("metrics", {}).get(key)
    return f"{v:.3f}" if isinstance(v, (int, float)) else "?"


def _read_json(path: Path) -> dict:
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _quiet(msg: str) -> None:
    """The demo's steps print nothing (their results are on the report's page)."""


def _infer_step(work: Path, out: Path, s: DemoSettings, quiet: bool = True) -> None:
    """Posterior maps over the whole map (fast method) and NUTS reports for a sample."""
    ds = read_netcdf(work / "map.nc")
    rng = np.random.default_rng(s.seed)
    ny, nx = ds.sizes["y"], ds.sizes["x"]
    lab = ds["is_cancer"].values
    picks = []
    for cls in (0, 1):
        yy, xx = np.nonzero(lab == cls)
        k = rng.choice(len(yy), size=min(len(yy), -(-s.infer_sample // 2)), replace=False)
        picks += [(int(yy[i]), int(xx[i])) for i in k]
    rows = []
    for y, x in picks:
        row = {"cell_id": f"y{y}x{x}", "y": y, "x": x, "label": str(ds["label"].values[y, x])}
        for v in ("qs_force_N", "hf_amplitude_m", "hf_phase_rad", "lf_amplitude_m"):
            if v in ds:
                row[v] = float(ds[v].values[y, x])
        row["true_effective_brush_modulus_Pa"] = (
            float(ds["true_effective_brush_modulus_Pa"].values[y, x])
            if "true_effective_brush_modulus_Pa" in ds
            else np.nan
        )
        rows.append(row)
    sample = pd.DataFrame(rows)
    sample.to_csv(work / "sample.csv", index=False)
    from ..inference.sampling import SamplerSettings
    from .infer_file import InferOutputs, infer_file

    scene = load_scene("cervical")
    notify = _quiet if quiet else (lambda msg: print(msg, file=sys.stderr))
    nuts = SamplerSettings.make(
        method="nuts", draws=s.draws, tune=s.tune, chains=s.chains, seed=s.seed
    )
    infer_file(
        work / "sample.csv",
        scene,
        "broad",
        nuts,
        InferOutputs(
            work / "posterior_sample.nc",
            work / "posterior_sample.csv",
            report=work / "posterior_sample",
        ),
        notify=notify,
        **s.keep_draws(None),
    )
    infer_file(
        work / "map.nc",
        scene,
        "broad",
        SamplerSettings.make(method=s.fast_method, seed=s.seed),
        InferOutputs(work / "posterior_map.nc", work / "posterior_map.csv"),
        notify=notify,
        **s.keep_draws(s.map_draws_out),
    )
    _posterior_maps(read_table(work / "posterior_map.csv"), (ny, nx), out / "posterior_map.png")


def _posterior_maps(summary: pd.DataFrame, shape: tuple[int, int], path: Path) -> None:
    """Posterior mean and HDI width of λE_b over the map (from the summary table)."""
    q = "effective_brush_modulus_Pa"
    grid = np.full(shape, np.nan)
    width = np.full(shape, np.nan)
    y, x = summary["y"].to_numpy(int), summary["x"].to_numpy(int)
    grid[y, x] = summary[f"{q}_mean"]
    width[y, x] = summary[f"{q}_hdi_high"] - summary[f"{q}_hdi_low"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    for ax, v, t in (
        (axes[0], grid, "posterior mean of λE_b"),
        (axes[1], width, "HDI width of λE_b"),
    ):
        scale, unit = si_scale(v, "Pa")
        im = ax.imshow(v * scale, origin="lower", cmap="magma")
        ax.set_title(t, fontsize=10)
        pixel_axes(ax)
        colorbar(fig, im, ax, f"{t} [{unit}]", shrink=0.85)
    fig.tight_layout()
    fig.savefig(path, dpi=REPORT_DPI)
    plt.close(fig)


def _posterior_section(work: Path, out: Path) -> Section:
    figs: list[Figure] = [
        Figure("posterior_map.png", "posterior of the effective brush modulus over the map")
    ]
    cells = _copy_pngs(work / "posterior_sample", out, "posterior_cell_", limit=8)
    kinds = {
        "pairs": "posterior pairs",
        "ppc": "posterior predictive check",
        "prior_posterior": "prior vs posterior",
    }
    for n in cells:  # posterior_cell_cell_00001_ppc.png: the sample's cell 1
        m = re.match(r"posterior_cell_cell_(\d+)_(\w+)\.png$", n)
        cap = f"sampled cell {int(m.group(1))}: {kinds.get(m.group(2), m.group(2))}" if m else n
        figs.append(Figure(n, cap))
    summ = read_table(work / "posterior_sample.csv")
    keep = [
        c
        for c in (
            "cell_id",
            "label",
            "true_effective_brush_modulus_Pa",
            "effective_brush_modulus_Pa_mean",
            "effective_brush_modulus_Pa_hdi_low",
            "effective_brush_modulus_Pa_hdi_high",
            "r_hat_max",
            "divergences",
        )
        if c in summ.columns
    ]
    text = (
        "Posterior of each cell's brush parameters from its features (PyMC model of the "
        "steady-state route). The data inform the effective brush modulus λE_b together "
        "with the intracellular relaxation; the brush density, segmental stiffness and "
        "length are informed only through their product E_b = C k_b l_b (the length "
        "cancels from every feature at fixed λE_b), so their individual posteriors follow "
        "the prior along that product. The map shows a fast approximation over every "
        "pixel; the per-cell reports are NUTS runs on a sample of pixels."
    )
    return Section(
        "posterior", "Posterior inference", (text,), tuple(figs), (("sampled cells", summ[keep]),)
    )


def _importance_section(work: Path, out: Path) -> Section:
    d = work / "importance"
    figs = [
        Figure(n, "channel ablation and permutation importance")
        for n in _copy_pngs(d, out, "importance_")
    ]
    tables = []
    abl, perm = d / "ablation.csv", d / "permutation.csv"
    if abl.exists():
        a = read_table(abl)
        cols = [c for c in ("subset", "auc_mean", "auc_lo", "auc_hi") if c in a.columns]
        singles = a[a["n_groups"] == 1] if "n_groups" in a.columns else a.head(0)
        best = a.sort_values("auc_mean", ascending=False).head(5)
        tables.append(("AUC of each channel alone", singles[cols]))
        tables.append(("best channel subsets", best[cols]))
    if perm.exists():
        pm = read_table(perm)
        cols = [c for c in pm.columns if c != "channels" and c != "n_splits"]
        tables.append(("permutation importance (AUC drop)", pm[cols]))
    text = []
    f = d / "findings.md"
    if f.exists():
        text.append(markdown_html(f.read_text(encoding="utf-8")))
    return Section(
        "importance",
        "Which channel carries the information",
        tuple(text) or ("Permutation importance and channel ablation.",),
        tuple(figs),
        tuple(tables),
    )


def _mini_accuracy(map_path: Path, out_dir: Path, n_cells: int = 4) -> None:
    """Error against run time of the routes on a few of the map's own cells (quick demo).

    Anchor: exact LTI at N = 21 (the converged reference of ``brushmap bench accuracy``).
    """
    from ..data.synthetic.params import cell_params_from_table
    from ..forward.features import scene_features
    from ..scene import load_scene

    out_dir.mkdir(parents=True, exist_ok=True)
    ds = read_netcdf(map_path)
    scene = load_scene("cervical")
    names = [n[len("true_") :] for n in ds.data_vars if n.startswith("true_")]
    from ..data.synthetic.params import PARAM_COLUMNS

    names = [n for n in names if n in PARAM_COLUMNS]
    flat = {n: ds[f"true_{n}"].values.ravel()[:n_cells] for n in names}
    cells = cell_params_from_table(pd.DataFrame(flat), scene.cell, src=str(map_path))
    anchor = scene_features(scene.with_solver(dqm_points=21), cells, "exact")
    rows = []
    for route, N in (("steady", 9), ("exact", 9), ("exact", 13)):
        t0 = time.perf_counter()
        f = scene_features(scene.with_solver(dqm_points=N), cells, route)
        wall = (time.perf_counter() - t0) / cells.n_cells
        for k in ("qs_force_N", "hf_amplitude_m", "hf_phase_rad"):
            err = np.abs(f[k] - anchor[k])
            if k != "hf_phase_rad":
                err = err / np.abs(anchor[k])
            rows.append(
                {
                    "study": "routes",
                    "method": route,
                    "setting": f"N={N}",
                    "metric": k,
                    "value": float(err.max()),
                    "wall_time_s": wall,
                }
            )
    pd.DataFrame(rows).to_csv(out_dir / "accuracy.csv", index=False)


def _accuracy_section(work: Path, out: Path) -> Section:
    d = work / "accuracy"
    figs = [
        Figure(n, "error against run time per solver route")
        for n in _copy_pngs(d, out, "accuracy_")
    ]
    tables = []
    csv = d / "accuracy.csv"
    if csv.exists():
        df = read_table(csv)
        tables.append(("error vs run time (quick settings)", df.head(40)))
    return Section(
        "accuracy",
        "Error against run time",
        (
            "Error of every feature against a converged reference (exact LTI at N = 21) "
            "and wall time per cell, for each solver route and setting (quick "
            "budget; <code>brushmap bench accuracy</code> for the full report).",
        ),
        tuple(figs),
        tuple(tables),
    )


def _reliability(ds, path: Path, cell_ds=None, train_prior: float | None = None) -> pd.DataFrame:
    """Reliability diagram of the indices against the truth, and their scores.

    ``ds`` (the pooled run, ``--prevalence auto``) gives the map-level index and the
    per-cell index at the map's prevalence; ``cell_ds`` (the per-cell run) the per-cell
    index at the training prior ``train_prior``.
    """
    from ..classify.metrics import ECE_BINS, classification_metrics

    y = ds["is_cancer"].values.ravel().astype(int)
    fig, ax = plt.subplots(figsize=(4.2, 4.2))
    rows = []
    edges = np.linspace(0, 1, ECE_BINS + 1)
    pi_cell = ds["mapping_index_cell"].attrs.get("prior")
    cases = [
        (ds, "mapping_index", "map-level", "learned"),
        (ds, "mapping_index_cell", "per-cell, map's prevalence", pi_cell),
    ]
    if cell_ds is not None and "mapping_index" in cell_ds:
        cases.append((cell_ds, "mapping_index", "per-cell, training prior", train_prior))
    for src, var, label, prior in cases:
        p = src[var].values.ravel()
        ok = np.isfinite(p)
        m = classification_metrics(y[ok], p[ok])
        rows.append(
            {
                "index": label,
                "variable": var,
                "class prior": prior if isinstance(prior, str) else f"{float(prior):.3f}",
                "ROC AUC": m["auc"],
                "ECE (15 bins)": m["ece"],
                "Brier": m["brier"],
                "cells": int(ok.sum()),
            }
        )
        b = np.clip(np.digitize(p[ok], edges) - 1, 0, ECE_BINS - 1)
        cnt = np.bincount(b, minlength=ECE_BINS)
        mp = np.bincount(b, p[ok], ECE_BINS) / np.maximum(cnt, 1)
        fy = np.bincount(b, y[ok], ECE_BINS) / np.maximum(cnt, 1)
        keep = cnt > 0
        ax.plot(mp[keep], fy[keep], "o-", ms=3, label=f"{label} (ECE {m['ece']:.3f})")
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set_xlabel("predicted P(cancer) [1]")
    ax.set_ylabel("observed fraction cancerous [1]")
    ax.set_title("calibration against the truth")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=REPORT_DPI)
    plt.close(fig)
    return pd.DataFrame(rows)


def _map_level_section(res, ds, out: Path, png: str, cell_ds=None) -> Section:
    """Section: the map-level index beside the per-cell one (AUC, calibration, parameters).

    Decision (issue 21 §4): the pooled run estimates the map's prevalence by EM
    (``--prevalence auto``), so ``mapping_index_cell`` is the per-cell index at the map's
    prevalence; beside it the per-cell index at the training prior (``cell_ds``, the plain
    run) is scored too, with the sentence that says why the two differ.
    """
    a = res.attrs
    pi_t = float(a.get("training_prior", float("nan")))
    para = [
        "The map-level index pools the evidence of neighbouring cells: a latent class field "
        "over the grid with a spatial prior whose range, strength and prevalence are learned "
        "from this map (brushmap.classify.spatial); each cell's calibrated likelihood ratio "
        "from the per-cell model is its evidence. Cells without evidence (missing, NaN "
        "channels, outside the training domain) get a posterior from their neighbours.",
        f"Learned: prevalence {a['prevalence']:.3f} (95 % {a['prevalence_lo']:.3f}–"
        f"{a['prevalence_hi']:.3f}); coupling of neighbours {a['spatial_coupling']:.2f} "
        f"({a['spatial_coupling_lo']:.2f}–{a['spatial_coupling_hi']:.2f}); range "
        f"{a['spatial_range_px']:.1f} px ({a['spatial_range_px_lo']:.1f}–"
        f"{a['spatial_range_px_hi']:.1f}); over {res.spatial.chains} chains x "
        f"{res.spatial.sweeps} NUTS sweeps ({res.spatial.divergences} divergent) the "
        "largest R-hat of the hyperparameters is "
        f"{a['rhat_max']:.3f} and the smallest bulk ESS {a['ess_bulk_min']:.0f} "
        "(targets 1.01 and 400)."
        + (f" Warning: {res.spatial.warning()}." if res.spatial.warning() else ""),
    ]
    if "prevalence_cell" in a:
        para.append(
            "Per-cell calibration depends on the class prior: the classifier's probabilities "
            f"are calibrated for its training populations ({pi_t:.0%} cancerous), and "
            f"this map's prevalence, estimated by EM from the per-cell evidence, is "
            f"{a['prevalence_cell']:.3f} (95 % {a['prevalence_cell_lo']:.3f}–"
            f"{a['prevalence_cell_hi']:.3f}) — so the per-cell index at the training prior "
            "is off by the odds ratio of the two priors (too high where the map has fewer "
            "cancerous cells than training, too low where more), while shifted to the "
            "map's prevalence (mapping_index_cell, brushmap classify --prevalence auto) it "
            "is calibrated on this map; cross-validation scores the training prior."
        )
    figs = [Figure(png, "map-level index, per-cell index and truth")]
    tables = []
    if "is_cancer" in ds:
        scores = _reliability(ds, out / "calibration.png", cell_ds, pi_t)
        figs.append(Figure("calibration.png", "calibration of the indices"))
        tables.append(("the indices against the truth", scores))
    return Section("map-level", "Map-level index", tuple(para), tuple(figs), tuple(tables))


def map_report(
    map_path: str | Path,
    model_path: str | Path | None,
    out_dir: str | Path,
) -> Path:
    """Report of one map (simulated or measured), showing only what its channels allow.

    With a model, the map is classified with :func:`brushmap.classify.mapping.classify_file`
    (the library function behind ``brushmap classify``); a map the model refuses (missing
    channels, a contradicting scene or quasi-static reading) raises before anything is
    written, and pixels outside the classifier's training domain are reported in a banner
    at the top of the page. Without a model (``model_path=None``) the report shows the
    map itself. A measured map adds every curve with its fits and residuals, the flag
    and domain maps and the scene's provenance
    (:func:`brushmap.studies.measured_report.measured_sections`).
    """
    from ..classify.mapping import classify_file
    from ..classify.model import load_model
    from ..data.output.schema import feature_names

    out = Path(out_dir)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    res = spatial = None
    banners: tuple[str, ...] = ()
    if model_path is not None:
        model = load_model(model_path)
        try:
            res = classify_file(model, map_path, out / "classified.nc", out / "mapping_index.png")
        except BaseException:
            if created and not any(out.iterdir()):
                out.rmdir()
            raise
        banners = _domain_banners(res)
        if res.n_classified >= 2:
            from ..classify.mapping import PoolOptions

            spatial = classify_file(
                model,
                map_path,
                out / "classified_spatial.nc",
                out / "map_level.png",
                options=PoolOptions(spatial=True, prevalence="auto"),
            )
        ds = read_netcdf(out / "classified.nc")
    else:
        ds = read_netcdf(map_path)
    feats = [v for v in feature_names(list(ds.data_vars))]
    sections = []
    kind = ds.attrs.get("kind", "map")
    chans = ", ".join(feats) or "none"
    if feats:
        _plot_feature_maps(ds, feats, out / "features.png", f"channels of this {kind} map")
    figs = (Figure("features.png", "channels per pixel"),) if feats else ()
    sections.append(
        Section(
            "channels",
            "Channels in this map",
            (
                f"Map kind: <b>{kind}</b>; channels recorded: {chans}. Only "
                "these channels are used below.",
            ),
            figs,
        )
    )
    if res is not None:
        para = [
            "The mapping index is the classifier's calibrated probability that a cell is "
            "cancerous, computed from the channels this map has."
        ]
        figs2 = [Figure("mapping_index.png", "mapping index")]
        if "is_cancer" in ds and np.isfinite(ds["mapping_index"].values).any():
            auc = _roc(ds, out / "roc.png")
            para.append(f"ROC AUC against the map's truth: {auc:.3f}.")
            figs2.append(Figure("roc.png", "ROC curve"))
        sections.append(Section("mapping-index", "Mapping index", tuple(para), tuple(figs2)))
        if spatial is not None:
            sections.append(
                _map_level_section(
                    spatial,
                    read_netcdf(out / "classified_spatial.nc"),
                    out,
                    "map_level.png",
                    cell_ds=ds,
                )
            )
        else:
            banners = (*banners, "Note: no map-level index: fewer than 2 cells have evidence.")
    if kind == "measured":
        from .measured_report import measured_sections

        sections += measured_sections(ds, out)
    elif "qc_flag" in ds:
        flags = (
            pd.Series(ds["qc_flag"].values.ravel())
            .value_counts()
            .rename_axis("qc_flag")
            .reset_index(name="pixels")
        )
        sections.append(
            Section(
                "quality",
                "Curve quality",
                ("Curves that could not be processed have NaN features and a flag saying why.",),
                tables=(("flags", flags),),
            )
        )
    return write_report(
        out,
        f"brushmap report: {Path(map_path).name}",
        sections,
        meta=f"model {Path(model_path).name}" if model_path is not None else "no model",
        banners=banners,
    )


def _domain_banners(res) -> tuple[str, ...]:
    """Warnings for the top of a map report: pixels outside the training domain, notes."""
    out = []
    d = res.domain
    if d is not None and d.n_out:
        out.append("Warning: " + d.summary("pixels") + ".")
    out += [f"Note: {n}" for n in res.notes]
    return tuple(out)
