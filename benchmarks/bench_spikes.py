"""The spike check's threshold (issue 23 §4): scores of clean and corrupted curves.

Run as ``PYTHONPATH=. python benchmarks/bench_spikes.py [--seeds N]`` from the
repository root. For every shared AFM file (``/work/shared/data/afm`` or
``$BRUSHMAP_AFM_DIR``) prints the largest :func:`brushmap.data.afm_curves.spike_scores`
of any sample of its clean curves (force and height, every segment; the microrheology
map's ``vDeflection``, ``measuredHeight`` and ``height``), and of its ``flip-data``
corruptions (``tests/fuzz_afm.py``, seeds 0..N-1, default 2), then the false-positive
count (clean files with a score above ``SPIKE_SCORE_LIMIT``) and the detection count
(corrupted files above it). ``SPIKE_SCORE_LIMIT`` and docs/reliability.md quote it.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brushmap.data import afm_curves as ac  # noqa: E402
from brushmap.data.jpk_archive import read_archive, segment_styles  # noqa: E402
from brushmap.data.measured import MeasuredFileError, load_curves  # noqa: E402
from tests.fuzz_afm import corrupt  # noqa: E402

AFM_DIR = Path(os.environ.get("BRUSHMAP_AFM_DIR", "/work/shared/data/afm"))


def worst_score(path: Path) -> float:
    """Largest spike score of any sample of any read channel of ``path``."""
    worst = 0.0
    if segment_styles(path) - {"extend", "retract", "pause"}:
        for c in read_archive(path):
            for sg in c.segments:
                for name in ("vDeflection", "measuredHeight", "height"):
                    if name in sg.channels:
                        x = np.asarray(sg.channels[name], dtype=float)
                        worst = max(worst, float(ac.spike_scores(x).max()))
        return worst
    for c in load_curves(path):
        for x in (c.force, c.height):
            worst = max(worst, float(ac.spike_scores(x, c.segment).max()))
    return worst


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args()
    lim = ac.SPIKE_SCORE_LIMIT
    fp = det = n_bad = refused = 0
    clean_max, bad_min = 0.0, np.inf
    print("| file | clean | " + " | ".join(f"flip-data {s}" for s in range(args.seeds)) + " |")
    print("|---|---|" + "---|" * args.seeds)
    for path in sorted(AFM_DIR.glob("*.jpk-*")):
        clean = worst_score(path)
        clean_max = max(clean_max, clean)
        fp += clean > lim
        cells = []
        for seed in range(args.seeds):
            d = Path(tempfile.mkdtemp(prefix="brushmap-spikes-"))
            try:
                bad = d / f"broken{path.suffix}"
                corrupt(path, bad, "flip-data", seed)
                try:
                    s = worst_score(bad)
                except MeasuredFileError:
                    refused += 1
                    cells.append("refused")
                    continue
            finally:
                shutil.rmtree(d, ignore_errors=True)
            n_bad += 1
            det += s > lim
            bad_min = min(bad_min, s)
            cells.append(f"{s:.0f}")
        print(f"| {path.name} | {clean:.1f} | " + " | ".join(cells) + " |", flush=True)
    print(
        f"limit {lim:g}: clean max {clean_max:.1f}, false positives {fp}; corrupted min "
        f"{bad_min:.0f}, detected {det} of {n_bad} read ({refused} refused by the reader)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
