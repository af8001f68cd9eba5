"""Mapping-index classifier: AUC vs training-set size, vs noise level, beside the Bayes ceiling.

Run as ``python benchmarks/bench_classify.py [--quick] [--out DIR]``; :func:`run` returns
rows for the error-vs-time report (``brushmap bench accuracy``) with columns
``study, method, setting, metric, value, wall_time_s``:

* ``study = "classify-size"``: each candidate classifier (calibrated, as ``brushmap
  train`` builds it) trained on n cells of the ``cervical`` scene, scored on one fixed
  held-out set; ``wall_time_s`` is the training time. The ``bayes-ceiling`` rows give
  the ceiling on the same held-out cells (``wall_time_s``: its Monte Carlo time).
* ``study = "classify-noise"``: every noise term (relative part and floors) scaled by
  a factor; classifier (n = 8000) and ceiling on held-out cells of that noise level.
* ``study = "ceiling-draws"``: the ceiling on the same held-out cells with 2^14 … 2^18
  prior draws per class (its convergence; the Monte Carlo bias is downward).
* ``study = "classify-map"``: time to classify a 128×128 map (after loading).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

COLUMNS = ["study", "method", "setting", "metric", "value", "wall_time_s"]


def _floors(channels, noise):
    from brushmap.classify.train import noise_floors

    return noise_floors(channels, noise)


def _scaled_noise(scene, k: float):
    n = scene.noise
    return replace(
        scene,
        noise=replace(
            n,
            relative=n.relative * k,
            force_N=n.force_N * k,
            amplitude_m=n.amplitude_m * k,
            phase_rad=n.phase_rad * k,
            frequency_Hz=n.frequency_Hz * k,
            rate_per_s=n.rate_per_s * k,
        ),
    )


def _score_rows(study, method, setting, y, p, fit_s):
    from brushmap.classify.metrics import classification_metrics

    m = classification_metrics(y, p)
    return [
        (study, method, setting, "auc", m["auc"], fit_s),
        (study, method, setting, "brier", m["brier"], fit_s),
        (study, method, setting, "ece", m["ece"], fit_s),
    ]


def _ceiling_rows(study, setting, scene, test, y, draws, seed):
    from brushmap.classify.metrics import classification_metrics
    from brushmap.studies.ceiling import CeilingSettings, bayes_posterior

    t0 = time.perf_counter()
    post = bayes_posterior(scene, test, scene.features, CeilingSettings(n_draws=draws, seed=seed))
    dt = time.perf_counter() - t0
    m = classification_metrics(y, post["p_bayes"])
    ess = np.minimum(post["ess_normal"], post["ess_cancer"])
    return [
        (study, "bayes-ceiling", setting, "auc", m["auc"], dt),
        (study, "bayes-ceiling", setting, "brier", m["brier"], dt),
        (study, "bayes-ceiling", setting, "ess_median", float(np.median(ess)), dt),
    ], post["p_bayes"].to_numpy()


def run(out_dir: str | Path | None = None, quick: bool = False) -> pd.DataFrame:
    """Run the classifier benchmarks; write ``bench_classify.csv`` to ``out_dir`` if given.

    Parameters
    ----------
    out_dir
        Folder for the CSV (not written when None).
    quick
        Small sizes (one candidate, fewer cells and draws) for a smoke run of ~1 min.

    Returns
    -------
    DataFrame
        Columns :data:`COLUMNS`.
    """
    from brushmap.classify.mapping import classify_map
    from brushmap.classify.model import make_candidate, truth_from_table
    from brushmap.data.synthetic.population import make_population
    from brushmap.scene import load_scene

    scene = load_scene("cervical")
    ch = scene.features
    sizes = [500, 2000] if quick else [250, 500, 1000, 2000, 4000, 8000, 16000]
    methods = (
        ["logistic-quadratic"]
        if quick
        else ["logistic-quadratic", "logistic-linear", "hist-gradient-boosting"]
    )
    n_test = 2000 if quick else 8000
    noise_k = [0.5, 2.0] if quick else [0.25, 0.5, 1.0, 2.0, 4.0]
    rows: list[tuple] = []

    test = make_population(scene, n_test, 424242)
    y = truth_from_table(test)
    exps = [11, 13] if quick else [14, 16, 18]
    for m in exps:
        crow, _ = _ceiling_rows("ceiling-draws", f"draws=2^{m}", scene, test, y, 2**m, 1)
        rows += crow
    # the largest is the ceiling of the size study (same draws, same cells)
    rows += [("classify-size", r[1], f"n_test={n_test}", *r[3:]) for r in crow]
    floors = _floors(ch, scene.noise)
    for n in sizes:
        train = make_population(scene, n, 1000 + n)
        yt = truth_from_table(train)
        for meth in methods:
            est = make_candidate(meth, ch, floors, seed=0)
            t0 = time.perf_counter()
            est.fit(train[list(ch)], yt)
            fit_s = time.perf_counter() - t0
            p = est.predict_proba(test[list(ch)])[:, 1]
            rows += _score_rows("classify-size", meth, f"n_train={n}", y, p, fit_s)
            if meth == "logistic-quadratic" and n == max(sizes):
                model_for_map, train_for_map = est, train

    n_noise = 2000 if quick else 8000
    for k in noise_k:
        sc = _scaled_noise(scene, k)
        te = make_population(sc, n_test, 525252)
        yk = truth_from_table(te)
        tr = make_population(sc, n_noise, 7)
        est = make_candidate("logistic-quadratic", ch, _floors(ch, sc.noise), seed=0)
        t0 = time.perf_counter()
        est.fit(tr[list(ch)], truth_from_table(tr))
        fit_s = time.perf_counter() - t0
        p = est.predict_proba(te[list(ch)])[:, 1]
        setting = f"noise×{k:g}"
        rows += _score_rows("classify-noise", "logistic-quadratic", setting, yk, p, fit_s)
        crow, _ = _ceiling_rows("classify-noise", setting, sc, te, yk, 2 ** exps[-1], 2)
        rows += crow

    # map timing: 128 × 128 cells through the fitted pipeline
    import xarray as xr

    from brushmap.classify.domain import fit_domain
    from brushmap.classify.model import ClassifierModel

    dom = fit_domain(model_for_map.named_steps["channels"], train_for_map[list(ch)], ch)
    model = ClassifierModel(
        model_for_map, tuple(ch), "logistic-quadratic", {"domain": dom.to_dict()}
    )
    side = 128
    cells = make_population(scene, side * side, 99)
    ds = xr.Dataset({c: (("y", "x"), cells[c].to_numpy().reshape(side, side)) for c in ch})
    classify_map(model, ds.isel(y=slice(0, 2)))  # warm-up
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        classify_map(model, ds)
        times.append(time.perf_counter() - t0)
    rows.append(
        ("classify-map", "logistic-quadratic", "128x128", "seconds", min(times), min(times))
    )

    df = pd.DataFrame(rows, columns=COLUMNS)
    if out_dir is not None:
        from brushmap.data.output.io import write_table

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_table(df, out / "bench_classify.csv")
    return df


def _markdown(df: pd.DataFrame) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in df.itertuples(index=False):
        lines.append(
            f"| {r.study} | {r.method} | {r.setting} | {r.metric} | {r.value:.4f} | "
            f"{r.wall_time_s:.3f} |"
        )
    return "\n".join(lines)


def main() -> None:
    """Print the rows of :func:`run` as a Markdown table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None, help="folder for bench_classify.csv")
    a = ap.parse_args()
    print(_markdown(run(a.out, quick=a.quick)))


if __name__ == "__main__":
    main()
