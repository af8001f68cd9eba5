"""The map-level mapping index (issue 15): accuracy, calibration, prevalence, groups, speed.

Run as ``python benchmarks/bench_spatial.py [--quick] [--out DIR]``; writes
``spatial.csv`` (columns ``study, method, setting, metric, value, wall_time_s``) and
prints it. Studies:

* ``coherent``: held-out 64×64 maps of the cervical scene (``simulate_map``, seeds
  1001…), map-level index against the per-cell one: ROC AUC, ECE (15 bins) per map and
  pooled over the maps, the learned coupling, range and prevalence.
* ``flat``: the same with ``[map] correlation_px = 0.3`` (no spatial structure).
* ``prevalence``: maps with 10 %, 30 %, 60 % cancerous cells: the spatial posterior of
  the fraction and the per-cell EM estimate (``--prevalence auto``), error against the
  truth; for models trained on 10 000 and 40 000 cells (the EM's sensitivity to the
  per-cell calibration).
* ``groups``: 200 cells × 16 pixels (features redrawn per pixel with the scene's noise):
  single-pixel AUC/ECE against the pooled ones of every pooling rule.
* ``coverage``: maps simulated from the spatial prior itself with known range and sd:
  how often the 95 % intervals cover them.
* ``speed``: a 128×128 map, spatial posterior alone and ``classify_file`` end to end.
* ``sampler`` (issue 21; alone with ``--study sampler``): the sampler before issue 21
  (``old``: ``git show ef9baa2:brushmap/classify/spatial.py``, 2 chains × 1000 sweeps,
  collapsed and expansion moves only), the last Gibbs sampler (``gibbs``: ``git show
  be75c5e:…``, issue 21 sessions 1–3) and the current NUTS sampler (``new``), the last two
  at their defaults (4 chains, 1000 sweeps first, adaptive up to 4000), on the same
  cervical 64×64 and 128×128 maps (``--sizes``, ``--samplers`` choose), in one run:
  rank-normalised split R-hat and bulk ESS of every hyperparameter (the same
  :func:`~brushmap.classify.spatial.rhat_ess` on every sampler's draws), sweeps and wall
  time; and the warning ``classify --spatial`` prints.
* ``cost`` (alone with ``--study cost``): CPU time of one evaluation of the NUTS density and
  its gradient at 16², 64² and 128² (:func:`cost_rows`).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

COLUMNS = ["study", "method", "setting", "metric", "value", "wall_time_s"]


def _model(n: int, seed: int = 1):
    from brushmap.classify.model import TrainSettings, train_classifier, truth_from_table
    from brushmap.classify.train import noise_floors
    from brushmap.data.synthetic.population import make_population
    from brushmap.scene import load_scene, scene_to_toml

    sc = load_scene("cervical")
    t = make_population(sc, n, seed)
    ch = sc.features
    return train_classifier(
        t,
        truth_from_table(t),
        ch,
        noise_floors(ch, sc.noise),
        TrainSettings(candidates=("logistic-quadratic",)),
        meta={"scene": sc.name, "scene_toml": scene_to_toml(sc), "seed": seed},
    )


def _classify_map(model, ds, tmp: Path, name: str, **kw):
    from brushmap.classify.mapping import PoolOptions, classify_file
    from brushmap.data.output.io import read_netcdf, write_netcdf

    inp, out = tmp / f"{name}.nc", tmp / f"{name}-out.nc"
    write_netcdf(ds, inp)
    t0 = time.perf_counter()
    res = classify_file(model, inp, out, options=PoolOptions(**kw))
    return read_netcdf(out), res, time.perf_counter() - t0


def _map_rows(study, setting, ds, res, dt):
    from brushmap.classify.metrics import classification_metrics

    y = ds["is_cancer"].values.ravel()
    rows = []
    for method, var in (("map-level", "mapping_index"), ("per-cell", "mapping_index_cell")):
        p = ds[var].values.ravel()
        ok = np.isfinite(p)
        m = classification_metrics(y[ok], p[ok])
        rows += [(study, method, setting, k, m[k], dt) for k in ("auc", "ece", "brier")]
    a = res.attrs
    for k in ("spatial_coupling", "spatial_range_px", "spatial_sd", "prevalence"):
        rows.append((study, "map-level", setting, k, a[k], dt))
    rows.append((study, "map-level", setting, "rhat_fraction", res.spatial.rhat["fraction"], dt))
    rows.append((study, "truth", setting, "fraction", float(y.mean()), 0.0))
    return rows, y, ds["mapping_index"].values.ravel()


#: The sampler before issue 21 and the last Gibbs sampler (issue 21, sessions 1–3).
OLD_REV, GIBBS_REV = "ef9baa2", "be75c5e"


def _git_spatial(rev: str):
    """``brushmap/classify/spatial.py`` as it was at ``rev``, loaded from git."""
    import importlib.util
    import subprocess
    import sys

    code = subprocess.run(
        ["git", "show", f"{rev}:brushmap/classify/spatial.py"],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).resolve().parents[1],
    ).stdout
    name = f"spatial_{rev}"
    path = Path(tempfile.mkdtemp()) / f"{name}.py"
    path.write_text(code)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def sampler_rows(
    model,
    sizes=(64, 128),
    seed: int = 4001,
    samplers=("old", "gibbs", "new"),
    max_sweeps: int | None = None,
) -> list[tuple]:
    """Old, Gibbs and new sampler on the same maps (module docstring, study ``sampler``)."""
    from brushmap.classify.mapping import _train_prior, classify_map
    from brushmap.classify.prevalence import log_likelihood_ratio
    from brushmap.classify.spatial import DISPLAY, SpatialSettings, rhat_ess, spatial_posterior
    from brushmap.data.synthetic.maps import simulate_map
    from brushmap.scene import load_scene

    sc = load_scene("cervical")
    old, gibbs = _git_spatial(OLD_REV), _git_spatial(GIBBS_REV)
    rows = []
    for n in sizes:
        ds, _ = classify_map(model, simulate_map(sc, (n, n), seed))
        p = ds["mapping_index"].values
        G = np.where(
            np.isfinite(p),
            log_likelihood_ratio(np.nan_to_num(p, nan=0.5), _train_prior(model)),
            np.nan,
        )
        runs = (
            ("old", old.spatial_posterior, old.SpatialSettings()),
            ("gibbs", gibbs.spatial_posterior, gibbs.SpatialSettings(max_sweeps=max_sweeps)),
            ("new", spatial_posterior, SpatialSettings(max_sweeps=max_sweeps)),
        )
        for name, fn, st in (r for r in runs if r[0] in samplers):
            t0 = time.perf_counter()
            res = fn(G, np.isfinite(G), st)
            dt = time.perf_counter() - t0
            setting = f"{n}x{n} {st.chains} chains"
            rows.append(("sampler", name, setting, "sweeps", res.sweeps, dt))
            for q, label in DISPLAY.items():
                r, e = rhat_ess(res.draws[q].reshape(st.chains, -1))
                rows.append(("sampler", name, setting, f"rhat {label}", r, dt))
                rows.append(("sampler", name, setting, f"ess_bulk {label}", e, dt))
            rows.append(("sampler", name, setting, "spatial_sd", res.sd["mean"], dt))
            rows.append(("sampler", name, setting, "spatial_range_px", res.range_px["mean"], dt))
            rows.append(("sampler", name, setting, "prevalence", res.prevalence["mean"], dt))
            for r in rows[-(len(DISPLAY) * 2 + 4) :]:  # as it goes (a long run)
                print(*r, sep="\t", flush=True)
            if hasattr(res, "warning"):  # what `classify --spatial` tells the user
                print(f"{name} {setting}: warning: {res.warning()}", flush=True)
    return rows


def _cervical_log_lr(model, n: int, seed: int = 4001) -> np.ndarray:
    """log Λ of the cervical scene's simulated n × n map (the maps of study ``sampler``)."""
    from brushmap.classify.mapping import _train_prior, classify_map
    from brushmap.classify.prevalence import log_likelihood_ratio
    from brushmap.data.synthetic.maps import simulate_map
    from brushmap.scene import load_scene

    ds, _ = classify_map(model, simulate_map(load_scene("cervical"), (n, n), seed))
    p = ds["mapping_index"].values
    return np.where(
        np.isfinite(p),
        log_likelihood_ratio(np.nan_to_num(p, nan=0.5), _train_prior(model)),
        np.nan,
    )


def cost_rows(model, sizes=(16, 64, 128), repeats: int = 200) -> list[tuple]:
    """What one NUTS leapfrog step costs (``--study cost``): CPU time of one evaluation of
    the density and its gradient (:class:`brushmap.classify.spatial._FieldDensity`) on the
    cervical maps (16²: a map from the spatial prior, the size of the SBC maps)."""
    from brushmap.classify import spatial as sp

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_spatial_sbc import prior_map

    rows = []
    for n in sizes:
        lr = prior_map(n, 1001)[1] if n <= 32 else _cervical_log_lr(model, n)
        dens = sp._FieldDensity(np.where(np.isfinite(lr), np.exp(np.clip(lr, -50, 50)), 1.0), None)
        x = dens.start(0.3, 3.0, np.random.default_rng(0))
        t0 = time.process_time()
        for _ in range(repeats):
            dens.logp(x)
        ms = (time.process_time() - t0) / repeats * 1e3
        rows.append(("cost", "new", f"{n}x{n}", "ms per density and gradient", ms, ms))
        print(*rows[-1], sep="\t", flush=True)
    return rows


def run(out_dir: str | Path | None = None, quick: bool = False) -> pd.DataFrame:
    from brushmap.classify.groups import GROUP_METHODS
    from brushmap.classify.mapping import PoolOptions, classify_file
    from brushmap.classify.metrics import classification_metrics, expected_calibration_error
    from brushmap.classify.model import truth_from_table
    from brushmap.classify.spatial import SpatialSettings, spatial_posterior
    from brushmap.data.output.io import write_table
    from brushmap.data.synthetic.maps import simulate_map
    from brushmap.data.synthetic.population import add_feature_noise, make_population
    from brushmap.scene import load_scene

    sc = load_scene("cervical")
    rows: list[tuple] = []
    n_maps = 2 if quick else 8
    t0 = time.perf_counter()
    model = _model(40000)
    rows.append(("setup", "train", "n=40000", "seconds", time.perf_counter() - t0, 0.0))
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for study, scene in (("coherent", sc), ("flat", replace(sc, map_correlation_px=0.3))):
            ys, ps = [], []
            for k in range(n_maps):
                seed = 1001 + k if study == "coherent" else 2001 + k
                ds, res, dt = _classify_map(
                    model, simulate_map(scene, (64, 64), seed), tmp, f"{study}{k}", spatial=True
                )
                r, y, p = _map_rows(study, f"seed={seed}", ds, res, dt)
                rows += r
                ys.append(y)
                ps.append(p)
            rows.append(
                (
                    study,
                    "map-level",
                    f"pooled over {n_maps} maps",
                    "ece",
                    expected_calibration_error(np.concatenate(ys), np.concatenate(ps)),
                    0.0,
                )
            )
        for n_train in (10000, 40000):
            m = model if n_train == 40000 else _model(n_train)
            for frac in (0.1, 0.3, 0.6):
                for k in range(1 if quick else 3):
                    seed = 3001 + 10 * k + int(frac * 10)
                    s2 = replace(sc, map_cancer_fraction=frac)
                    ds, res, dt = _classify_map(
                        m,
                        simulate_map(s2, (64, 64), seed),
                        tmp,
                        "prev",
                        spatial=True,
                        prevalence="auto",
                    )
                    a = res.attrs
                    st = f"fraction={frac} n_train={n_train} seed={seed}"
                    rows.append(("prevalence", "spatial", st, "error", a["prevalence"] - frac, dt))
                    rows.append(("prevalence", "em", st, "error", a["prevalence_cell"] - frac, 0.0))
                    rows.append(
                        (
                            "prevalence",
                            "em",
                            st,
                            "interval_width",
                            a["prevalence_cell_hi"] - a["prevalence_cell_lo"],
                            0.0,
                        )
                    )
        # groups: 200 cells x 16 pixels
        cells = make_population(sc, 200, 17, noisy=False)
        rng = np.random.default_rng(18)
        parts = []
        for _ in range(16):
            f = add_feature_noise({c: cells[c].to_numpy() for c in sc.features}, sc.noise, rng)
            parts.append(pd.DataFrame({**f, "group_id": cells["cell_id"], "label": cells["label"]}))
        table = pd.concat(parts, ignore_index=True)
        write_table(table, tmp / "pixels.csv")
        for method in GROUP_METHODS:
            o = tmp / f"g-{method}.csv"
            t1 = time.perf_counter()
            classify_file(
                model,
                tmp / "pixels.csv",
                o,
                options=PoolOptions(group="group_id", group_method=method),
            )
            dt = time.perf_counter() - t1
            r = pd.read_csv(o)
            if method == GROUP_METHODS[0]:
                ok = np.isfinite(r["mapping_index_cell"])
                m = classification_metrics(truth_from_table(r)[ok], r["mapping_index_cell"][ok])
                rows += [
                    ("groups", "single pixel", "3200 pixels", k, m[k], 0.0) for k in ("auc", "ece")
                ]
            g = r.groupby("group_id").first()
            ok = np.isfinite(g["mapping_index"])
            m = classification_metrics(truth_from_table(g)[ok], g["mapping_index"][ok])
            rows += [("groups", method, "200 cells x 16", k, m[k], dt) for k in ("auc", "ece")]
        # coverage on maps from the model's own prior
        from scipy.fft import idctn
        from scipy.special import ndtri

        from brushmap.classify.spatial import _laplacian_eigenvalues, heat_spectrum

        R = 6 if quick else 30
        hits = {"range_px": 0, "sd": 0, "fraction": 0}
        rng = np.random.default_rng(7)
        t1 = time.perf_counter()
        for r_ in range(R):
            ell, s = rng.uniform(2.0, 6.0), rng.uniform(1.0, 3.0)
            shape = (40, 40)
            c = s * s * heat_spectrum(_laplacian_eigenvalues(*shape), ell)
            g = ndtri(0.35) * np.sqrt(1 + s * s) + idctn(
                np.sqrt(c) * rng.standard_normal(shape), norm="ortho"
            )
            z = g + rng.standard_normal(shape) > 0
            lr = np.where(z, 0.405, -0.405) + 0.9 * rng.standard_normal(shape)
            res = spatial_posterior(lr, settings=SpatialSettings(sweeps=800, burn=300, seed=r_))
            hits["range_px"] += res.range_px["lo"] <= ell <= res.range_px["hi"]
            hits["sd"] += res.sd["lo"] <= s <= res.sd["hi"]
            hits["fraction"] += res.prevalence["lo"] <= z.mean() <= res.prevalence["hi"]
        dt = (time.perf_counter() - t1) / R
        for k, h in hits.items():
            rows.append(("coverage", "95 % interval", f"{R} maps 40x40", k, h / R, dt))
        # speed: 128 x 128
        ds = simulate_map(sc, (128, 128), 4001)
        _, res, dt = _classify_map(model, ds, tmp, "big", spatial=True)
        rows.append(("speed", "classify --spatial", "128x128", "seconds", dt, dt))
        rows.append(
            (
                "speed",
                "spatial posterior",
                "128x128",
                "seconds",
                res.spatial.seconds,
                res.spatial.seconds,
            )
        )
    df = pd.DataFrame(rows, columns=COLUMNS)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        df.to_csv(out / "spatial.csv", index=False)
    return df


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--study", choices=("all", "sampler", "cost"), default="all")
    ap.add_argument(
        "--sizes", default="64,128", help="map sizes of --study sampler (comma-separated)"
    )
    ap.add_argument(
        "--samplers",
        default="old,gibbs,new",
        help="samplers of --study sampler: old (before issue 21), gibbs (the last Gibbs "
        "sampler, issue 21 sessions 1-3), new (NUTS)",
    )
    ap.add_argument(
        "--max-sweeps",
        type=int,
        default=None,
        help="cap of the run length of the gibbs and new samplers in --study sampler "
        "(default: theirs, 4 x 1000)",
    )
    args = ap.parse_args()
    if args.study == "cost":
        t0 = time.perf_counter()
        rows = cost_rows(_model(10000))
        df = pd.DataFrame(rows, columns=COLUMNS)
        print(f"({time.perf_counter() - t0:.0f} s)")
        if args.out:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            df.to_csv(Path(args.out) / f"spatial_{args.study}.csv", index=False)
    elif args.study == "sampler":
        t0 = time.perf_counter()
        sizes = tuple(int(v) for v in args.sizes.split(","))
        rows = sampler_rows(
            _model(10000),
            sizes,
            samplers=tuple(args.samplers.split(",")),
            max_sweeps=args.max_sweeps,
        )
        df = pd.DataFrame(rows, columns=COLUMNS)
        print(f"(model trained and the samplers run in {time.perf_counter() - t0:.0f} s)")
        if args.out:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            df.to_csv(Path(args.out) / "spatial_sampler.csv", index=False)
    else:
        df = run(args.out, args.quick)
    with pd.option_context("display.max_rows", None, "display.width", 160):
        print(df.to_string(index=False))


if __name__ == "__main__":
    main()
