"""Batch speed-up: the same task on ``sync`` against an embedded LocalCluster.

``run()`` times each registered task (:data:`TASKS`) over N cells with
``map_chunks`` on ``sync`` and on a 2-worker LocalCluster (start-up included,
as a user sees it), checks the results are identical and reports the speed-up.
The ``features`` task (exact LTI route, 512 cells) is here now; the ``infer``
task (256 cells) plugs in as another :class:`Task` when ``brushmap infer`` has a
chunk function in :mod:`brushmap.tasks`.

Run ``python benchmarks/bench_batch.py [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

STUDY = "batch-speed-up"


@dataclass(frozen=True)
class Task:
    """A batch task to time: ``make(n) -> (fn, chunks)``, its cell count and chunk size."""

    method: str
    make: Callable[[int, int], tuple[Callable[[Any], Any], list[Any]]]
    n_cells: int
    chunk_size: int
    n_cells_quick: int


def _features_exact(n: int, chunk: int):
    from brushmap.forward.cell import CellParams
    from brushmap.scene import load_scene
    from brushmap.tasks import features_chunk

    rng = np.random.default_rng(0)
    cells = CellParams.from_arrays(
        brush_density_per_m2=rng.uniform(100e12, 400e12, n),
        brush_stiffness_N_per_m=np.full(n, 0.01),
        brush_length_m=rng.uniform(1.5e-6, 3e-6, n),
        brush_stiffness_stage2_N_per_m=np.full(n, 0.01),
        critical_brush_strain=np.full(n, np.inf),
        area_ratio=np.full(n, 1e-4),
        cell_length_m=np.full(n, 8e-6),
        e0_Pa=rng.lognormal(np.log(230), 0.3, n),
        e1_Pa=rng.lognormal(np.log(210), 0.3, n),
        alpha_per_s=np.full(n, 0.125),
    )
    scene = load_scene("force-clamp")
    chunks = [
        (scene, cells.take(np.arange(i, min(n, i + chunk))), "exact") for i in range(0, n, chunk)
    ]
    return features_chunk, chunks


#: Tasks timed by :func:`run`. Add ``Task("infer (nuts)", _infer, 256, 16, 16)`` here.
TASKS: list[Task] = [Task("features (exact)", _features_exact, 512, 32, 64)]


def _concat(parts: list[Any]) -> dict[str, np.ndarray]:
    if isinstance(parts[0], pd.DataFrame):
        return {c: v.to_numpy() for c, v in pd.concat(parts).items()}
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def time_task(task: Task, n: int, workers: int = 2) -> list[dict]:
    """Time one task on sync and on a LocalCluster of ``workers``; rows of the result table."""
    from brushmap.batch import map_chunks

    fn, chunks = task.make(n, task.chunk_size)
    rows, outs = [], {}
    for setting, sched in (("sync", "sync"), (f"local ({workers} workers)", "local")):
        t0 = time.perf_counter()
        parts = map_chunks(fn, chunks, scheduler=sched, n_workers=workers)
        wall = time.perf_counter() - t0
        outs[setting] = _concat(parts)
        rows.append(dict(setting=setting, metric="cells_per_s", value=n / wall, wall_time_s=wall))
    # the same workers already running (start-up excluded), reached by its tcp:// address
    import logging

    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=workers, threads_per_worker=1, dashboard_address=None, silence_logs=logging.ERROR
    ) as cluster:
        t0 = time.perf_counter()
        map_chunks(fn, chunks, scheduler=cluster.scheduler_address)
        warm = time.perf_counter() - t0
    setting = f"running cluster ({workers} workers)"
    rows.append(dict(setting=setting, metric="cells_per_s", value=n / warm, wall_time_s=warm))
    a, b = outs.values()
    identical = all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)
    for r in rows[1:3]:
        speed = rows[0]["wall_time_s"] / r["wall_time_s"]
        rows.append(dict(setting=r["setting"], metric="speed_up", value=speed, wall_time_s=None))
    rows.append(
        dict(
            setting="sync vs local",
            metric="bit_identical",
            value=float(identical),
            wall_time_s=None,
        )
    )
    for r in rows:
        r.update(study=STUDY, method=f"{task.method}, {n} cells")
    return rows


def run(out_dir: str | Path | None = None, quick: bool = False) -> pd.DataFrame:
    """Speed-up of every task in :data:`TASKS`; columns study, method, setting, metric,
    value, wall_time_s. With ``out_dir``, also writes ``bench_batch.csv`` there."""
    rows = []
    for task in TASKS:
        rows += time_task(task, task.n_cells_quick if quick else task.n_cells)
    df = pd.DataFrame(
        rows, columns=["study", "method", "setting", "metric", "value", "wall_time_s"]
    )
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        df.to_csv(out / "bench_batch.csv", index=False)
    return df


def _markdown(df: pd.DataFrame) -> str:
    lines = ["| method | setting | metric | value | wall time (s) |", "|---|---|---|---:|---:|"]
    for r in df.itertuples():
        wall = "" if pd.isna(r.wall_time_s) else f"{r.wall_time_s:.2f}"
        lines.append(f"| {r.method} | {r.setting} | {r.metric} | {r.value:.3g} | {wall} |")
    return "\n".join(lines)


if __name__ == "__main__":  # the guard matters: LocalCluster workers re-import __main__
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer cells")
    ap.add_argument("--out", help="folder for bench_batch.csv")
    a = ap.parse_args()
    print(_markdown(run(a.out, quick=a.quick)))
