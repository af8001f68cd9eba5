"""Classify's domain check: false-positive and false-negative rates of each candidate rule.

Run as ``PYTHONPATH=. python benchmarks/bench_domain.py [--n-train N] [--seeds 1 2 3]
[--out FILE.csv]`` (issue 21 §3). For each training seed, a training population of the
``cervical`` scene (all five channels, in the classifier pipeline's transformed space)
calibrates every rule; two test sets of 20 000 cells are scored:

* **fresh** cells of the training scene (another seed): a flag is a false positive;
* **shuffled** cells: the fresh cells with each channel permuted independently across
  cells (marginals kept, correlations broken): a cell *not* flagged is a false negative.

Candidates (every one cut so that about 0.1 % of training cells would be flagged):

``box``
    the per-channel quantile box (:class:`brushmap.classify.domain.TrainingDomain`);
``mahalanobis-chi2``
    one pooled mean and covariance, cut at the χ² 99.9 % quantile (no calibration);
``mahalanobis-pooled-q``
    the same distance cut at the training cells' own 99.9 % quantile (the review's rule);
``mahalanobis-class-conformal``
    the shipped rule: min over classes of the per-class distance, split-conformal p-value
    against 5-fold cross-fitted held-out training scores, out when p < 0.001;
``knn-conformal``
    distance to the k-th (k = 10) nearest training cell (channels standardised), split
    conformal: the reference set is 80 % of the training cells, the other 20 %
    calibrate, out when p < 0.001.

With ``--infer N``: ``infer`` under the broad prior (batched NUTS, its defaults) on N
fresh and N shuffled cells: the share flagged by its prior-predictive check
(``in_domain``) and by the posterior-predictive p-value (``ppc_p_min`` below 0.01 and
0.002; per channel below 0.01).

Prints a table (rates in %) and writes the rows (``seed, candidate, fresh_flagged,
shuffled_flagged, false_negative``) to ``--out``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

ALPHA = 0.001


def _conformal_p(cal: np.ndarray, s: np.ndarray) -> np.ndarray:
    cal = np.sort(cal)
    ge = cal.size - np.searchsorted(cal, s, side="left")
    return (1.0 + ge) / (cal.size + 1.0)


def candidates(T_train, y_train, tests, seed):
    """{candidate: {test name: flagged fraction}} for the training cells ``T_train``."""
    from scipy.stats import chi2
    from sklearn.neighbors import NearestNeighbors

    from brushmap.classify.domain import DOMAIN_MARGIN, DOMAIN_QUANTILES, fit_joint_domain

    out = {}
    # box (as fit_domain builds it, in the transformed space)
    q = np.quantile(T_train, DOMAIN_QUANTILES, axis=0)
    w = q[1] - q[0]
    lo, hi = q[0] - DOMAIN_MARGIN * w, q[1] + DOMAIN_MARGIN * w
    out["box"] = {k: float(np.mean(((T < lo) | (T > hi)).any(axis=1))) for k, T in tests.items()}
    # pooled Mahalanobis
    mu = T_train.mean(axis=0)
    P = np.linalg.inv(np.cov(T_train, rowvar=False))

    def d2(T):
        D = T - mu
        return np.einsum("ni,ij,nj->n", D, P, D)

    cut = chi2.ppf(1 - ALPHA, T_train.shape[1])
    out["mahalanobis-chi2"] = {k: float(np.mean(d2(T) > cut)) for k, T in tests.items()}
    qcut = np.quantile(d2(T_train), 1 - ALPHA)
    out["mahalanobis-pooled-q"] = {k: float(np.mean(d2(T) > qcut)) for k, T in tests.items()}
    # the shipped rule
    J = fit_joint_domain(T_train, y_train, [f"c{i}" for i in range(T_train.shape[1])], seed=0)
    out["mahalanobis-class-conformal"] = {
        k: float(np.mean(J.p_values(J.scores(T)[0]) < J.alpha)) for k, T in tests.items()
    }
    # kNN, split conformal
    rng = np.random.default_rng(seed)
    cal = rng.random(T_train.shape[0]) < 0.2
    sd = T_train[~cal].std(axis=0)
    ref = T_train[~cal] / sd
    k = 10
    nn = NearestNeighbors(n_neighbors=k).fit(ref)
    s_cal = nn.kneighbors(T_train[cal] / sd)[0][:, -1]
    out["knn-conformal"] = {
        name: float(np.mean(_conformal_p(s_cal, nn.kneighbors(T / sd)[0][:, -1]) < ALPHA))
        for name, T in tests.items()
    }
    return out


def run(n_train: int = 10000, seeds=(1, 2, 3), n_test: int = 20000) -> pd.DataFrame:
    from brushmap.classify.model import truth_from_table
    from brushmap.classify.train import noise_floors
    from brushmap.classify.transforms import ChannelTransform
    from brushmap.data.synthetic.population import make_population
    from brushmap.scene import load_scene

    scene = load_scene("cervical")
    ch = list(scene.features)
    fresh = make_population(scene, n_test, 777)
    rng = np.random.default_rng(5)
    shuffled = fresh.copy()
    for c in ch:
        shuffled[c] = rng.permutation(shuffled[c].to_numpy())
    rows = []
    for seed in seeds:
        train = make_population(scene, n_train, int(seed))
        tr = ChannelTransform(ch, noise_floors(ch, scene.noise)).fit(train[ch])
        tests = {"fresh": tr.transform(fresh[ch]), "shuffled": tr.transform(shuffled[ch])}
        t0 = time.perf_counter()
        res = candidates(tr.transform(train[ch]), truth_from_table(train), tests, int(seed))
        dt = time.perf_counter() - t0
        for name, r in res.items():
            rows.append(
                {
                    "n_train": n_train,
                    "seed": int(seed),
                    "candidate": name,
                    "fresh_flagged": r["fresh"],
                    "shuffled_flagged": r["shuffled"],
                    "false_negative": 1.0 - r["shuffled"],
                    "seconds_all_candidates": dt,
                }
            )
    return pd.DataFrame(rows)


def run_infer(n_cells: int = 300, method: str = "nuts", seed: int = 0) -> pd.DataFrame:
    """infer under the broad prior: prior-predictive check (``in_domain``) against the
    posterior-predictive p-value (``ppc_p_min`` < a) on fresh and shuffled cells."""
    from brushmap.data.synthetic.population import make_population
    from brushmap.inference.model import likelihood_features
    from brushmap.inference.priors import make_prior
    from brushmap.inference.run import infer_cells
    from brushmap.inference.sampling import SamplerSettings
    from brushmap.scene import load_scene

    scene = load_scene("cervical")
    prior = make_prior(scene, "broad")
    ch = list(likelihood_features(scene))
    fresh = make_population(scene, n_cells, 31)[ch].reset_index(drop=True)
    rng = np.random.default_rng(6)
    shuffled = fresh.copy()
    for c in ch:
        shuffled[c] = rng.permutation(shuffled[c].to_numpy())
    rows = []
    for name, df in (("fresh", fresh), ("shuffled", shuffled)):
        t0 = time.perf_counter()
        res = infer_cells(
            scene, prior, df, np.arange(len(df)), SamplerSettings.make(method=method, seed=seed)
        )
        dt = time.perf_counter() - t0
        s = res.summary
        row = {
            "cells": name,
            "n": len(df),
            "prior_predictive_flagged": float(np.mean(~s["in_domain"].to_numpy(bool))),
            "seconds": dt,
        }
        for a in (0.01, 0.002):
            row[f"ppc_p_min<{a:g}"] = float(np.mean(s["ppc_p_min"].to_numpy(float) < a))
        for c in ch:
            row[f"ppc_{c}_p<0.01"] = float(np.mean(s[f"ppc_{c}_p"].to_numpy(float) < 0.01))
        rows.append(row)
    return pd.DataFrame(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n-train", type=int, default=10000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument(
        "--infer",
        type=int,
        default=0,
        metavar="N",
        help="also run infer (broad prior, NUTS) on N fresh and N shuffled cells",
    )
    a = ap.parse_args()
    if a.infer:
        d = run_infer(a.infer)
        print(d.T.to_string())
        if a.out is not None:
            d.to_csv(a.out.with_name(a.out.stem + "_infer.csv"), index=False)
    df = run(a.n_train, a.seeds)
    g = df.groupby("candidate", sort=False)[["fresh_flagged", "shuffled_flagged"]]
    summ = pd.concat(
        [
            100 * g.mean().add_suffix("_mean_%"),
            100 * g.min().add_suffix("_min_%"),
            100 * g.max().add_suffix("_max_%"),
        ],
        axis=1,
    )
    print(f"n_train = {a.n_train}, seeds {a.seeds}, 20000 fresh and 20000 shuffled cells")
    print(summ.round(3).to_string())
    if a.out is not None:
        df.to_csv(a.out, index=False)


if __name__ == "__main__":
    main()
