"""Figures of the steric brush fit (docs/steric_brush.md; issue 24).

    PYTHONPATH=. python benchmarks/bench_steric.py [--n-recovery 1000] [--n-train 2000]
        [--map 32x32] [--maps 2] [--timing 4096] [--out docs/steric_brush.json]

1. Recovery of L, N, E and the count on curves simulated from the cervical populations
   under ``benchmarks/steric_cervical.toml`` (the fraction within 15 % / 35 % / 20 %,
   the confusion of the counts against the truth: normal 1 brush, cancerous 2).
2. Time to simulate and to fit 4096 curves (one 64×64 map), measured in one run.
3. AUC and ECE of the mapping index on held-out simulated maps: a classifier trained on
   the steric scene's populations (brush channels + qs_force_N) beside one trained on the
   force-clamp scene ``cervical``; and the brush count alone as a classifier (its
   calibrated P(cancer | count) from the training cells).
4. The shared real force curves read with the steric scene of the force map (R = 2.5 µm):
   L, N, count, E per curve, and whether they lie inside the steric classifier's domain.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from brushmap.classify.mapping import classify_map, map_truth
from brushmap.classify.metrics import classification_metrics
from brushmap.classify.model import ClassifierModel, TrainSettings
from brushmap.classify.train import train_model
from brushmap.data.afm import brush_fit as bf
from brushmap.data.afm.measured_scene import derive_scene
from brushmap.data.afm.readers import read_measured_map
from brushmap.data.synthetic.maps import parse_shape, simulate_map
from brushmap.data.synthetic.population import make_population, sample_parameters
from brushmap.scene import load_scene

HERE = Path(__file__).resolve().parent
SCENE = HERE / "steric_cervical.toml"
AFM = HERE.parent.parent / "shared" / "data" / "afm"
REAL = ("fmt-jpk-fd_map2x2_extracted.jpk-force-map", "fmt-jpk-fd_spot3-0192.jpk-force")


def recovery(scene, n: int, seed: int) -> dict:
    df = sample_parameters(scene, n, np.random.default_rng(seed))
    fit = bf.simulate_brush_features(scene, df, np.random.default_rng(seed + 1))
    v = fit.values
    cancer = (df["label"] == "cancer").to_numpy()
    E = (df["e0_Pa"] + df["e1_Pa"]).to_numpy()
    out = {"n": n}
    for key, name, true, tol in (
        ("L", "steric_brush_length_m", df["brush_length_m"], 0.15),
        ("N", "steric_brush_density_per_m2", df["brush_density_per_m2"], 0.35),
        ("E", "steric_youngs_modulus_Pa", E, 0.20),
    ):
        ok = np.abs(v[name] / np.asarray(true) - 1) < tol
        out[f"{key}_within_{int(tol * 100)}pct"] = {
            "all": float(ok.mean()),
            "normal": float(ok[~cancer].mean()),
            "cancer": float(ok[cancer].mean()),
        }
    two = cancer & (v["brush_count"] == 2)
    rel = np.abs(v["steric_short_brush_length_m"][two] / df["short_brush_length_m"][two] - 1)
    reln = np.abs(
        v["steric_short_brush_density_per_m2"][two] / df["short_brush_density_per_m2"][two] - 1
    )
    out["short_L_within_15pct_of_count2"] = float((rel < 0.15).mean())
    out["short_N_within_35pct_of_count2"] = float((reln < 0.35).mean())
    cnt = v["brush_count"]
    out["confusion_counts"] = {
        "normal (1 brush)": [int((cnt[~cancer] == c).sum()) for c in (0, 1, 2)],
        "cancer (2 brushes)": [int((cnt[cancer] == c).sum()) for c in (0, 1, 2)],
    }
    flags = {}
    for f in fit.flags:
        for r in f.split(";"):
            flags[r] = flags.get(r, 0) + 1
    out["flags"] = flags
    return out


def timing(scene, n: int) -> dict:
    df = sample_parameters(scene, n, np.random.default_rng(99))
    L = np.stack([df["brush_length_m"], df["short_brush_length_m"]], axis=1)
    N = np.stack([df["brush_density_per_m2"], df["short_brush_density_per_m2"]], axis=1)
    t0, c0 = time.perf_counter(), time.process_time()
    batch = bf.simulate_brush_curves(
        scene, bf.cell_youngs_modulus_Pa(df), L, N, np.random.default_rng(100)
    )
    t1, c1 = time.perf_counter(), time.process_time()
    bf.fit_brush_curves(batch, bf.body_from_scene(scene))
    t2, c2 = time.perf_counter(), time.process_time()
    return {
        "n_curves": n,
        "simulate_s": t1 - t0,
        "fit_s": t2 - t1,
        "simulate_cpu_s": c1 - c0,
        "fit_cpu_s": c2 - c1,
    }


def _map_metrics(model: ClassifierModel, scene, shape, seeds) -> dict:
    ys, ps, ins = [], [], []
    for s in seeds:
        ds = simulate_map(scene, shape, s)
        out, check = classify_map(model, ds, f"map seed {s}")
        y = map_truth(ds).ravel()
        p = out["mapping_index"].values.ravel()
        ok = np.isfinite(p)
        ys.append(y[ok])
        ps.append(p[ok])
        ins.append(check.in_domain.mean())
    y, p = np.concatenate(ys), np.concatenate(ps)
    m = classification_metrics(y, p)
    m["in_domain_fraction"] = float(np.mean(ins))
    return m


def index_figures(n_train: int, shape, n_maps: int, work: Path) -> dict:
    steric = load_scene(str(SCENE))
    clamp = load_scene("cervical")
    settings = TrainSettings(seed=0)
    out = {}
    seeds = list(range(1000, 1000 + n_maps))
    for key, scene in (("steric", steric), ("force-clamp", clamp)):
        t0 = time.perf_counter()
        res = train_model(scene, work / f"{key}.skops", n=n_train, seed=0, settings=settings)
        t1 = time.perf_counter()
        m = _map_metrics(res.model, scene, shape, seeds)
        m["channels"] = list(res.model.channels)
        m["train_s"] = t1 - t0
        out[key] = m
        if key == "steric":
            steric_model = res.model
    # the brush count alone: P(cancer | count) from the training cells (Laplace-smoothed)
    train = make_population(steric, n_train, 0)
    cnt = train["brush_count"].to_numpy()
    yt = (train["label"] == "cancer").to_numpy()
    table = {c: (yt[cnt == c].sum() + 1) / ((cnt == c).sum() + 2) for c in (0.0, 1.0, 2.0)}
    ys, ps = [], []
    for s in seeds:
        ds = simulate_map(steric, shape, s)
        c = ds["brush_count"].values.ravel()
        ok = np.isfinite(c)
        ys.append(map_truth(ds).ravel()[ok])
        ps.append(np.array([table[x] for x in c[ok]]))
    m = classification_metrics(np.concatenate(ys), np.concatenate(ps))
    m["p_cancer_given_count"] = {str(int(k)): float(v) for k, v in table.items()}
    out["brush_count_alone"] = m
    return out, steric_model


def real_curves(model: ClassifierModel | None) -> dict:
    files = [AFM / f for f in REAL if (AFM / f).is_file()]
    out = {}
    for f in files:
        derived = derive_scene([f], tip_radius_m=2.5e-6, brush_model="steric")
        ds = read_measured_map([f], scene=derived.scene)
        rows = []
        dom = None
        if model is not None:
            _, check = classify_map(model, ds, str(f))
            dom = check.in_domain.ravel()
        for i in range(ds.sizes["y"] * ds.sizes["x"]):

            def val(name, i=i, ds=ds):
                return float(ds[name].values.ravel()[i])

            rows.append(
                {
                    "brush_count": val("brush_count"),
                    "L_um": val("steric_brush_length_m") * 1e6,
                    "N_per_um2": val("steric_brush_density_per_m2") * 1e-12,
                    "short_L_um": val("steric_short_brush_length_m") * 1e6,
                    "short_N_per_um2": val("steric_short_brush_density_per_m2") * 1e-12,
                    "E_kPa": val("steric_youngs_modulus_Pa") * 1e-3,
                    "flag": str(ds["steric_flag"].values.ravel()[i]),
                    "in_domain": None if dom is None else int(dom[i]),
                }
            )
        out[f.name] = rows
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-recovery", type=int, default=1000)
    ap.add_argument("--n-train", type=int, default=2000)
    ap.add_argument("--map", default="32x32")
    ap.add_argument("--maps", type=int, default=2)
    ap.add_argument("--timing", type=int, default=4096)
    ap.add_argument("--out", default=str(HERE.parent / "docs" / "steric_brush.json"))
    ap.add_argument("--skip-index", action="store_true")
    args = ap.parse_args()
    scene = load_scene(str(SCENE))
    res = {"scene": str(SCENE.name)}
    res["timing"] = timing(scene, args.timing)
    print(json.dumps(res["timing"]), flush=True)
    res["recovery"] = recovery(scene, args.n_recovery, 7)
    print(json.dumps(res["recovery"]), flush=True)
    model = None
    if not args.skip_index:
        with tempfile.TemporaryDirectory() as work:
            res["index"], model = index_figures(
                args.n_train, parse_shape(args.map), args.maps, Path(work)
            )
        print(json.dumps(res["index"]), flush=True)
    res["real"] = real_curves(model)
    print(json.dumps(res["real"]), flush=True)
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
