"""Wall time of ``brushmap infer`` on a 64×64 simulated map (4096 cells), 2 cores.

Run as ``python benchmarks/bench_infer_map.py [--out DIR] [--shape 64x64]``. Two runs
of the same command, one after the other:

* ``cold``: an empty compiled-density cache (``BRUSHMAP_CACHE_DIR`` in a fresh
  folder), so each worker compiles the density (what a first run on a new
  machine, or after an upgrade, pays);
* ``warm``: the cache the cold run wrote (every later run of the same scene).

Each row gives the wall time, the run log's timing breakdown and the
diagnostics of the summary (max R-hat, cells above 1.01, cells with a
divergence, cells sampled twice). Rows go to ``DIR/bench_infer_map.csv``
(default ``docs/``). The machine is shared: compare the rows of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd


def _run(cmd: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> pd.DataFrame:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs"))
    ap.add_argument("--shape", default="64x64")
    ap.add_argument(
        "--thin", type=int, default=None, help="--thin of infer (default: infer's own, ≈ 100 MB)"
    )
    a = ap.parse_args(argv)
    exe = [sys.executable, "-m", "brushmap"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        env = {**os.environ, "BRUSHMAP_CACHE_DIR": str(t / "cache")}
        m = t / "m.nc"
        _run([*exe, "simulate-map", "--scene", "cervical", "--shape", a.shape, "--seed", "1",
              "--out", str(m), "--quiet"], env)  # fmt: skip
        for label in ("cold", "warm"):
            out, summ = t / f"p_{label}.nc", t / f"s_{label}.csv"
            cmd = [*exe, "infer", str(m), "--scene", "cervical", "--out", str(out)]
            cmd += ["--summary", str(summ), "--quiet"]
            cmd += [] if a.thin is None else ["--thin", str(a.thin)]
            wall = _run(cmd, env)
            log = json.loads(Path(f"{out}.log.json").read_text())
            s = pd.read_csv(summ)
            rows.append(
                {
                    "run": label,
                    "cells": len(s),
                    "wall_time_s": round(wall, 1),
                    **{k: v for k, v in log.get("timings", {}).items()},
                    "max_r_hat": float(s["r_hat_max"].max()),
                    "cells_r_hat_above_1.01": int((s["r_hat_max"] > 1.01).sum()),
                    "cells_with_divergence": int((s["divergences"] > 0).sum()),
                    "cells_sampled_twice": int((s["attempts"] > 1).sum()),
                    "min_ess_bulk": float(s["ess_bulk_min"].min()),
                    "file_MB": round(out.stat().st_size / 1e6, 1),
                }
            )
            print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    Path(a.out).mkdir(parents=True, exist_ok=True)
    df.to_csv(Path(a.out) / "bench_infer_map.csv", index=False)
    return df


if __name__ == "__main__":
    print(main().to_string(index=False))
