"""``brushmap infer`` on the shared microrheology map under one contact law (issue 20 §5).

    python benchmarks/bench_measured_physics.py [--out DIR]

``brushmap scene … --tip-radius-m 5e-6`` (a sphere, R = 5 µm; the lumped lever with the
map's drag; every channel), ``read --scene``, then ``infer --prior broad`` with every
channel the prior predictive admits (``qs_force_N`` included: one sphere law serves the
approach at δ* and the modulations at the pause's indentation). Reports the wall time,
R-hat, ESS, divergences, the fraction of (pixel, channel) pairs inside their 90 %
interval and the PIT of ``qs_force_N``, and the refusal of the run with all 13 channels
(which names the channels outside the prior predictive). Rows go to
``DIR/bench_measured_physics.csv`` and stdout; one run on the shared 2-core machine.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
MR = ROOT.parent / "shared" / "data" / "afm" / "microrheology_map4x4_2021-11-05.jpk-force-map"


def _cli(args: list[str]) -> tuple[int, str, float]:
    from brushmap.cli import main

    err = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stderr(err):
        rc = main(args)
    return rc, err.getvalue(), time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    a = ap.parse_args()
    rows: list[tuple[str, object]] = []
    with tempfile.TemporaryDirectory() as td:
        d = Path(td)
        toml, nc = d / "mr.toml", d / "mr.nc"
        _cli(["scene", str(MR), "--out", str(toml), "--tip-radius-m", "5e-6", "--quiet"])
        _cli(["read", str(MR), "--scene", str(toml), "--out", str(nc), "--quiet"])
        from brushmap.scene import load_scene

        scene = load_scene(toml)
        base = ["infer", str(nc), "--scene", str(toml), "--quiet", "--prior", "broad"]
        rc, err, _ = _cli([*base, "--out", str(d / "a.nc")])
        rows.append(("all 13 channels: exit code", rc))
        rows.append(("all 13 channels: message", err.strip().splitlines()[-1] if err else ""))
        chans = [c for c in scene.features if "300Hz" not in c]
        out, summ = d / "post.nc", d / "post.csv"
        rc, err, wall = _cli(
            [*base, "--channels", ",".join(chans), "--out", str(out), "--summary", str(summ)]
        )
        assert rc == 0, err
        rows += figures(pd.read_csv(summ), chans, wall)
    df = pd.DataFrame(rows, columns=["figure", "value"])
    a.out.mkdir(parents=True, exist_ok=True)
    df.to_csv(a.out / "bench_measured_physics.csv", index=False)
    print(df.to_string(index=False))


def figures(s: pd.DataFrame, chans: list[str], wall: float) -> list[tuple[str, object]]:
    """The figures of one infer run's summary table ``s`` (its likelihood ``chans``)."""
    rows: list[tuple[str, object]] = []
    pits = {c[4:-4]: s[c] for c in s.columns if c.startswith("ppc_") and c.endswith("_pit")}
    inside = {c: (v >= 0.05) & (v <= 0.95) for c, v in pits.items()}
    fitted = [c for c in pits if c in chans]
    rows += [
        ("channels in the likelihood", len(chans)),
        ("wall time incl. compile [s]", round(wall, 1)),
        ("pixels", len(s)),
        ("R-hat max", round(float(s["r_hat_max"].max()), 4)),
        ("bulk ESS min", round(float(s["ess_bulk_min"].min()), 0)),
        ("divergences (all pixels)", int(s["divergences"].sum())),
        ("in domain", int(s["in_domain"].sum())),
        ("PPC inside 90 %, all (pixel, channel) pairs",
         round(float(np.mean([v.mean() for v in inside.values()])), 3)),
        ("PPC inside 90 %, fitted pairs",
         round(float(np.mean([inside[c].mean() for c in fitted])), 3)),
        ("PIT of qs_force_N, median over pixels", round(float(pits["qs_force_N"].median()), 3)),
        ("PIT of qs_force_N, min / max",
         f"{pits['qs_force_N'].min():.3f} / {pits['qs_force_N'].max():.3f}"),
    ]  # fmt: skip
    for c, v in inside.items():
        rows.append((f"PPC {c}: inside 90 %", round(float(v.mean()), 3)))
    return rows


if __name__ == "__main__":
    main()
