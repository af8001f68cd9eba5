"""Seeded corruptions of every shared AFM file through ``brushmap read`` (issue 23 §4).

Run as ``PYTHONPATH=. python benchmarks/bench_fuzz_readers.py [--seeds N] [--out FILE.csv]``
from the repository root. Each shared file in ``/work/shared/data/afm`` (or
``$BRUSHMAP_AFM_DIR``) gets every corruption of ``tests/fuzz_afm.py`` for seeds 0..N-1
(default 2); every case runs ``brushmap read`` in this process with a 120 s limit and is
counted by its outcome: ``refused`` (exit 2, one line naming the file, nothing written),
``flagged`` (a valid map, some qc_flag not ok; column ``spikes``: of those, the maps
whose flags include ``spikes``), ``ok`` (a valid map, every curve ok) or
``FAILED`` (a traceback, library noise on the terminal, a hang, a half-written or invalid
file). Prints the table of counts per corruption (docs/reliability.md quotes it).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.fuzz_afm import MODES, corrupt, run_read  # noqa: E402

AFM_DIR = Path(os.environ.get("BRUSHMAP_AFM_DIR", "/work/shared/data/afm"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--out", help="per-case CSV")
    args = ap.parse_args()
    files = sorted(AFM_DIR.glob("*.jpk-*"))
    rows = []
    t0 = time.monotonic()
    for path in files:
        for mode in MODES:
            for seed in range(args.seeds):
                d = Path(tempfile.mkdtemp(prefix="brushmap-fuzz-"))
                try:
                    bad = d / f"broken{path.suffix}"
                    what = corrupt(path, bad, mode, seed)
                    r = run_read(bad, d / "map.nc", timeout_s=120)
                finally:
                    shutil.rmtree(d, ignore_errors=True)
                kind = "FAILED" if r["outcome"].startswith("FAILED") else r["outcome"]
                spikes = "spikes" in r.get("reasons", [])
                rows.append(
                    (path.name, mode, seed, what, kind, r["outcome"], r.get("seconds"), spikes)
                )
                if kind == "FAILED":
                    print(f"FAILED {path.name} {mode} seed {seed}: {r['outcome']}", flush=True)
    wall = time.monotonic() - t0
    counts = Counter((m, k) for _, m, _, _, k, _, _, _ in rows)
    for m in MODES:  # flagged maps whose flags include "spikes"
        counts[(m, "spikes")] = sum(1 for r in rows if r[1] == m and r[4] == "flagged" and r[7])
    kinds = ("refused", "flagged", "spikes", "ok", "FAILED")
    print(
        f"{len(rows)} cases ({len(files)} files x {len(MODES)} corruptions x {args.seeds} "
        f"seeds) in {wall:.0f} s"
    )
    print("| corruption | " + " | ".join(kinds) + " |")
    print("|---|" + "---|" * len(kinds))
    for m in MODES:
        print(f"| {m} | " + " | ".join(str(counts[(m, k)]) for k in kinds) + " |")
    tot = Counter(r[4] for r in rows)
    tot["spikes"] = sum(counts[(m, "spikes")] for m in MODES)
    print("| all | " + " | ".join(str(tot[k]) for k in kinds) + " |")
    if args.out:
        import pandas as pd

        pd.DataFrame(
            rows,
            columns=["file", "corruption", "seed", "what", "kind", "outcome", "seconds", "spikes"],
        ).to_csv(args.out, index=False)
    return 1 if tot["FAILED"] else 0


if __name__ == "__main__":
    sys.exit(main())
