"""The sphere's design ceiling against the number of draws, and the paired gain over the
default protocol, in one run.

Run as ``PYTHONPATH=. python benchmarks/bench_design_draws.py [--draws 13,15,16] [--law
printed|consistent]``. For the top of the sphere's default grid (the scene's own
protocol, f = 200 Hz, z₀ = 1 µm at 200 Hz, T = 2 s, A = 2 nm and 50 nm, f = 40 Hz;
``benchmarks/scenes/cervical_sphere.toml``) on the design's 2000 held-out cells
(:func:`brushmap.studies.design.held_out_cells`: the cells the steady route refuses are
left out) and for every 2^k draws per class it prints:

* the AUC of the posterior averaged over the design's two repeats (seeds 2026, 3026:
  the number ``brushmap design`` writes as ``auc_ceiling``), and each repeat's own AUC;
* the median and 1st-percentile ESS of the first repeat's cells (a cell at ESS ≈ 1 has
  its log p(x | c) set by one draw and biased low, ``brushmap.studies.ceiling``);
* the gain over the default protocol with its paired 95 % bootstrap interval over the
  same held-out cells (common random numbers: the same parameters and noise draws;
  :func:`brushmap.classify.metrics.paired_auc_difference`).

``--before CSV`` instead scores the sphere's whole default grid with the admissibility
limit lifted (``[cell] max_indentation_fraction`` set to 100 in the loaded scene; a TOML
file may not exceed 1): the table *before* admissibility, written to CSV, with the wall
time.

Quoted in docs/design.md ("Under a sphere"). A protocol whose averaged AUC moves with
the draws, or sits away from its repeats' own, is under-sampled.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from brushmap.classify.metrics import classification_metrics, paired_auc_difference
from brushmap.scene import load_scene
from brushmap.studies.ceiling import CeilingSettings, bayes_posterior
from brushmap.studies.design import held_out_cells, protocol_variant, run_design

SCENE = Path(__file__).resolve().parent / "scenes" / "cervical_sphere.toml"
PROTOCOLS = {
    "default (z0 200 nm, v 25 nm/s, f 100 Hz, A 10 nm, T 8 s)": {},
    "f 200 Hz": {"protocol.dither_frequency_Hz": 200.0},
    "z0 1 um, f 200 Hz": {"protocol.step_m": 1e-6, "protocol.dither_frequency_Hz": 200.0},
    "T 2 s": {"protocol.record_s": 2.0},
    "A 50 nm": {"protocol.dither_amplitude_m": 50e-9},
    "A 2 nm": {"protocol.dither_amplitude_m": 2e-9},
    "f 40 Hz": {"protocol.dither_frequency_Hz": 40.0},
}
N_CELLS, SEED, REPEATS = 2000, 2026, 2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", default="13,15,16", help="exponents k of 2^k draws per class")
    ap.add_argument("--law", default="printed", choices=("printed", "consistent"))
    ap.add_argument("--before", metavar="CSV", help="score every protocol (limit lifted)")
    args = ap.parse_args()
    scene = load_scene(SCENE)
    if args.law == "consistent":
        scene = replace(scene, cell=replace(scene.cell, series_strain="consistent"))
    if args.before:
        lifted = replace(scene, cell=replace(scene.cell, max_indentation_fraction=100.0))
        t0 = time.perf_counter()
        df = run_design(lifted)
        df.to_csv(args.before, index=False, float_format="%.17g")
        print(f"{scene.name} ({args.law}), limit lifted: {time.perf_counter() - t0:.0f} s")
        return
    ks = [int(x) for x in args.draws.split(",")]
    print(f"scene {scene.name} ({args.law}), {N_CELLS} held-out cells, {REPEATS} repeats")
    print(
        "protocol | draws | AUC averaged | repeats' own AUCs | ESS median / p01 | "
        "gain over default (paired 95 %) | left out n / c (draws), cells | s"
    )
    default_post: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for name, ov in PROTOCOLS.items():
        sc = protocol_variant(scene, ov)
        test, refused = held_out_cells(sc, N_CELLS, SEED)
        ch = [c for c in sc.features if c != "peak_interval_Hz"]
        y = (test["label"] == "cancer").to_numpy().astype(np.int64)
        ids = test["cell_id"].to_numpy()
        for k in ks:
            t0 = time.perf_counter()
            posts, aucs, ess, left = [], [], None, []
            for r in range(REPEATS):
                cs = CeilingSettings(n_draws=2**k, seed=SEED + 1000 * r, fallback=False)
                post = bayes_posterior(sc, test, ch, cs)
                posts.append(post["p_bayes"].to_numpy())
                aucs.append(classification_metrics(y, posts[-1])["auc"])
                left.append(post.attrs["refused_draw_fraction"])
                if ess is None:
                    ess = np.minimum(post["ess_normal"], post["ess_cancer"]).to_numpy()
            p = np.mean(posts, axis=0)
            auc = classification_metrics(y, p)["auc"]
            if not ov:
                default_post[k] = (ids, p)
            ids0, p0 = default_post[k]
            both = np.isin(ids0, ids)  # cells the steady route serves under both protocols
            d = paired_auc_difference(y, p, p0[both], seed=SEED)
            ln = np.mean([x["normal"] for x in left])
            lc = np.mean([x["cancer"] for x in left])
            print(
                f"{name} | 2^{k} | {auc:.3f} | {aucs[0]:.3f}, {aucs[1]:.3f} | "
                f"{np.median(ess):.0f} / {np.percentile(ess, 1):.1f} | "
                f"{d['diff']:+.3f} ({d['diff_lo']:+.3f} to {d['diff_hi']:+.3f}) | "
                f"{ln:.2%} / {lc:.2%}, {int(refused.sum())} | {time.perf_counter() - t0:.0f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
