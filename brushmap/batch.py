"""Batch execution: chunks of cells on Dask, resumable run folders, run logs.

Every batch command (``features``, ``infer``, ``classify``, ``simulate-map``)
splits its cells into chunks and hands them to :func:`map_chunks`:

* ``scheduler="sync"`` runs the chunks in this process, one after the other;
* ``scheduler="local"`` (default) starts an embedded
  ``dask.distributed.LocalCluster`` with one single-threaded worker process per
  core; a run with a single chunk skips the cluster (same result, no start-up);
* ``scheduler="tcp://host:port"`` uses an existing Dask scheduler.

Results are identical, bit for bit, whatever the scheduler and chunking,
because every chunk function is a pure function of its cells (random streams
are derived from the seed and the cell index, never from the chunk) and the
chunks are reassembled in order.

Resumable: with a run folder, each finished chunk is written there atomically
(Parquet for tables, NetCDF for datasets, ``.npz`` without pickles for arrays)
under a manifest that fingerprints the command, its inputs and settings.
Starting the same command again skips the chunks already there; a different
command or input in the same folder is refused. The folder is removed after
the final output has been written (unless kept).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import platform
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .data.io import atomic_path

__all__ = ["BatchError", "file_checksum", "map_chunks", "run_dir_for", "write_run_log"]


class BatchError(ValueError):
    """A batch setting or run folder is unusable (message names it)."""


def file_checksum(path: str | Path) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def run_dir_for(out: str | Path) -> Path:
    """Default run folder of an output: ``.<name>.run`` beside it."""
    out = Path(out)
    return out.parent / f".{out.name}.run"


# --------------------------------------------------------------------------- chunk files
def _save(result: Any, stem: Path) -> None:
    import xarray as xr

    if isinstance(result, pd.DataFrame):
        path = stem.with_suffix(".parquet")
        with atomic_path(path) as tmp:
            result.to_parquet(tmp, index=True)
    elif isinstance(result, xr.Dataset):
        path = stem.with_suffix(".nc")
        with atomic_path(path) as tmp:
            result.to_netcdf(tmp, engine="h5netcdf")
    elif isinstance(result, dict):
        path = stem.with_suffix(".npz")
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, **{k: np.asarray(v) for k, v in result.items()})
    else:
        raise TypeError(f"chunk result of type {type(result).__name__} cannot be stored")


def _load(stem: Path) -> Any | None:
    import xarray as xr

    for suf in (".parquet", ".nc", ".npz"):
        p = stem.with_suffix(suf)
        if p.exists():
            if suf == ".parquet":
                return pd.read_parquet(p)
            if suf == ".nc":
                with xr.open_dataset(p, engine="h5netcdf") as ds:
                    return ds.load()
            with np.load(p, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
    return None


def _prepare_run_dir(run_dir: Path, manifest: dict) -> None:
    man_path = run_dir / "manifest.json"
    text = json.dumps(manifest, sort_keys=True, default=str)
    if run_dir.exists():
        if not man_path.exists():
            raise BatchError(
                f"{run_dir}: exists but is not a brushmap run folder "
                "(no manifest.json); remove it or choose another --run-dir"
            )
        old = man_path.read_text()
        if old != text:
            raise BatchError(
                f"{run_dir}: holds an unfinished run of a different command or "
                "input; remove it to start afresh"
            )
        return
    run_dir.mkdir(parents=True)
    with atomic_path(man_path) as tmp:
        tmp.write_text(text)


# --------------------------------------------------------------------------- schedulers
def _client(scheduler: str, n_workers: int | None):
    from dask.distributed import Client, LocalCluster

    if scheduler == "local":
        n = n_workers or os.cpu_count() or 1
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        return Client(cluster), cluster
    if scheduler.startswith(("tcp://", "tls://", "inproc://")):
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as e:
            raise BatchError(f"--scheduler {scheduler}: cannot connect ({e})") from None
    raise BatchError(f"--scheduler {scheduler!r}: expected local, sync or tcp://host:port")


def map_chunks(
    fn: Callable[[Any], Any],
    chunks: Sequence[Any],
    *,
    scheduler: str = "local",
    run_dir: Path | None = None,
    manifest: dict | None = None,
    progress: Callable | None = None,
    desc: str = "chunks",
    n_workers: int | None = None,
) -> list[Any]:
    """Apply ``fn`` to every chunk and return the results in chunk order.

    Parameters
    ----------
    fn
        A module-level (picklable) pure function of one chunk.
    chunks
        The chunk arguments (small: cell index ranges plus what ``fn`` needs).
    scheduler
        ``sync``, ``local`` or a scheduler address.
    run_dir, manifest
        Resumable run folder and the fingerprint of the run (required together).
    progress
        ``progress(iterable, total=, desc=)`` wrapper (a tqdm bar) or None.
    """
    n = len(chunks)
    results: list[Any] = [None] * n
    todo = list(range(n))
    if run_dir is not None:
        _prepare_run_dir(run_dir, manifest or {})
        todo = []
        for i in range(n):
            r = _load(run_dir / f"chunk-{i:06d}")
            if r is None:
                todo.append(i)
            else:
                results[i] = r

    def done(i: int, r: Any) -> None:
        results[i] = r
        if run_dir is not None:
            _save(r, run_dir / f"chunk-{i:06d}")

    bar = progress if progress is not None else (lambda it, **kw: it)
    if scheduler == "sync" or (scheduler == "local" and len(todo) <= 1) or not todo:
        for i in bar(todo, total=len(todo), desc=desc):
            done(i, fn(chunks[i]))
        return results
    from dask.distributed import as_completed

    client, cluster = _client(scheduler, n_workers)
    try:
        futs = {
            client.submit(fn, chunks[i], key=f"brushmap-{desc}-{i}-{os.getpid()}", pure=False): i
            for i in todo
        }
        for fut in bar(as_completed(futs), total=len(futs), desc=desc):
            done(futs[fut], fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return results


def finish_run_dir(run_dir: Path | None, keep: bool = False) -> None:
    """Remove a finished run folder (after the final output is in place)."""
    if run_dir is not None and run_dir.exists() and not keep:
        shutil.rmtree(run_dir, ignore_errors=True)


def write_run_log(
    out: str | Path,
    *,
    command: Sequence[str],
    inputs: Sequence[str | Path],
    scene_toml: str | None = None,
    seeds: dict | None = None,
    extra: dict | None = None,
    started: float | None = None,
) -> Path:
    """Write ``<out>.log.json`` beside an output: command, scene hash, seeds, versions,
    inputs' checksums, wall time."""
    import importlib.metadata as md

    from . import __version__

    vers = {}
    for pkg in (
        "numpy",
        "scipy",
        "pandas",
        "xarray",
        "scikit-learn",
        "pymc",
        "arviz",
        "nutpie",
        "dask",
        "afmformats",
    ):
        try:
            vers[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    log = {
        "command": list(command),
        "brushmap_version": __version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "versions": vers,
        "scene_sha256": hashlib.sha256(scene_toml.encode()).hexdigest() if scene_toml else None,
        "seeds": seeds or {},
        "inputs": {str(p): file_checksum(p) for p in inputs if Path(p).is_file()},
        "wall_time_s": None if started is None else round(time.time() - started, 3),
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        **(extra or {}),
    }
    path = Path(str(out) + ".log.json")
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(log, indent=2, sort_keys=True, default=str))
    return path
