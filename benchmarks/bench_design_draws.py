"""The sphere's design table against the number of ceiling draws, in one run.

Run as ``PYTHONPATH=. python benchmarks/bench_design_draws.py [--draws 13,15] [--law
printed|consistent]``. Evaluates the ranked top of the sphere's default grid (the
scene's own protocol, f = 200 Hz, z₀ = 1 µm at 200 Hz, T = 32 s, A = 2 nm and 50 nm;
``benchmarks/scenes/cervical_sphere.toml``) with 2000 held-out cells and 2 repeats of
2^k ceiling draws per class for every k given, and prints per protocol the AUC, its
interval, the Monte Carlo sd of the two repeats, the first repeat's own AUC and the
median and 1st-percentile ESS of its cells, and the left-out shares
(``brushmap.studies.design``, Decision: draws and cells the steady route refuses are
left out). The ESS says where the estimate of
log p(x | c) is biased low (Jensen, ≈ −1/(2 ESS); ``brushmap.studies.ceiling``), which
pulls the AUC down; a protocol whose AUC rises with the draws was under-sampled.
Quoted in docs/design.md ("Under a sphere").
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from brushmap.classify.metrics import classification_metrics
from brushmap.scene import load_scene
from brushmap.studies.ceiling import CeilingSettings, bayes_posterior
from brushmap.studies.design import (
    DesignSettings,
    ProtocolTask,
    evaluate_protocol,
    held_out_cells,
    protocol_variant,
)

SCENE = Path(__file__).resolve().parent / "scenes" / "cervical_sphere.toml"
PROTOCOLS = {
    "default (z0 200 nm, v 25 nm/s, f 100 Hz, A 10 nm, T 8 s)": {},
    "f 200 Hz": {"protocol.dither_frequency_Hz": 200.0},
    "z0 1 um, f 200 Hz": {"protocol.step_m": 1e-6, "protocol.dither_frequency_Hz": 200.0},
    "T 32 s": {"protocol.record_s": 32.0},
    "A 2 nm": {"protocol.dither_amplitude_m": 2e-9},
    "A 50 nm": {"protocol.dither_amplitude_m": 50e-9},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", default="13,15", help="exponents k of 2^k draws per class")
    ap.add_argument("--law", default="printed", choices=("printed", "consistent"))
    args = ap.parse_args()
    scene = load_scene(SCENE)
    if args.law == "consistent":
        scene = replace(scene, cell=replace(scene.cell, series_strain="consistent"))
    print(f"scene {scene.name} ({args.law}), 2000 held-out cells, 2 repeats")
    print(
        "protocol | draws | AUC (95 %) | MC sd | AUC of repeat 0 | ESS median / p01 (repeat 0)"
        " | left out n / c | s"
    )
    for name, ov in PROTOCOLS.items():
        for k in (int(x) for x in args.draws.split(",")):
            s = DesignSettings(n_draws=2**k)
            t0 = time.perf_counter()
            row = evaluate_protocol(ProtocolTask(scene, ov, s, ()))
            dt = time.perf_counter() - t0
            # the ESS of the first repeat, on the same held-out cells and draws
            sc = protocol_variant(scene, ov)
            test, _ = held_out_cells(sc, s.n_cells, s.seed)
            ch = row["channels"].split(",")
            post = bayes_posterior(
                sc, test, ch, CeilingSettings(n_draws=s.n_draws, seed=s.seed, fallback=False)
            )
            y = (test["label"] == "cancer").to_numpy()
            auc0 = classification_metrics(y, post["p_bayes"].to_numpy())["auc"]
            ess = np.minimum(post["ess_normal"], post["ess_cancer"]).to_numpy()
            print(
                f"{name} | 2^{k} | {row['auc_ceiling']:.3f} ({row['auc_ceiling_lo']:.3f}–"
                f"{row['auc_ceiling_hi']:.3f}) | {row['auc_ceiling_mc_sd']:.4f} | {auc0:.3f} | "
                f"{np.median(ess):.0f} / {np.percentile(ess, 1):.1f} | "
                f"{row['refused_fraction_normal']:.2%} / {row['refused_fraction_cancer']:.2%} | "
                f"{dt:.0f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
