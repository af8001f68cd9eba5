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

import contextlib
import functools
import hashlib
import json
import logging
import os
import platform
import shutil
import signal
import sys
import threading
import time
import uuid
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .data.output.io import atomic_path

__all__ = [
    "BatchError",
    "Runner",
    "check_scheduler",
    "deferred_interrupts",
    "file_checksum",
    "finish_run_dir",
    "map_chunks",
    "run_dir_for",
    "write_run_log",
]

log = logging.getLogger(__name__)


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
        arrays = {str(k): np.asarray(v) for k, v in result.items()}
        bad = [k for k, v in arrays.items() if v.dtype.hasobject]
        if bad:  # would need pickles to store, and pickles are never loaded
            raise TypeError(f"chunk result {bad[0]!r} has object dtype and cannot be stored")
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)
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


def _manifest_text(manifest: dict) -> str:
    return json.dumps(manifest, sort_keys=True, default=str)


def _check_run_dir(run_dir: Path, manifest: dict) -> bool:
    """Check an existing run folder against the manifest; True if it exists and matches.

    Raises :class:`BatchError` (naming the folder) if it is not a run folder or
    belongs to a different run.
    """
    if not run_dir.exists():
        return False
    man_path = run_dir / "manifest.json"
    if not run_dir.is_dir() or not man_path.is_file():
        raise BatchError(
            f"{run_dir}: exists but is not a brushmap run folder "
            "(no manifest.json); remove it or choose another run_dir"
        )
    text = _manifest_text(manifest)
    old = man_path.read_text(errors="replace")
    if old != text:
        try:
            old_d = json.loads(old)
            new_d = json.loads(text)
            keys = sorted(k for k in set(old_d) | set(new_d) if old_d.get(k) != new_d.get(k))
            what = f" (differs in {', '.join(k.lstrip('_') for k in keys)})" if keys else ""
        except (ValueError, AttributeError):
            what = " (its manifest.json is unreadable)"
        raise BatchError(
            f"{run_dir}: holds an unfinished run of a different command or input{what}; "
            "remove it to start afresh"
        )
    return True


def _create_run_dir(run_dir: Path, manifest: dict) -> None:
    run_dir.mkdir(parents=True)
    with atomic_path(run_dir / "manifest.json") as tmp:
        tmp.write_text(_manifest_text(manifest))


def _chunk_stem(run_dir: Path, i: int) -> Path:
    return run_dir / f"chunk-{i:06d}"


def _load_finished(run_dir: Path, n: int, results: list[Any]) -> list[int]:
    """Fill ``results`` from the run folder's chunk files; return the chunks still to do.

    Temporary files of a killed run (``*.part``) are removed; a chunk file that
    cannot be read is removed and its chunk recomputed.
    """
    for tmp in run_dir.glob(".*.part"):
        with contextlib.suppress(OSError):
            tmp.unlink()
    todo = []
    for i in range(n):
        stem = _chunk_stem(run_dir, i)
        try:
            r = _load(stem)
        except Exception:  # corrupt chunk file: recompute it
            log.warning("%s: unreadable chunk file, recomputing chunk %d", run_dir, i)
            for suf in (".parquet", ".nc", ".npz"):
                with contextlib.suppress(OSError):
                    stem.with_suffix(suf).unlink()
            r = None
        if r is None:
            todo.append(i)
        else:
            results[i] = r
    return todo


# --------------------------------------------------------------------------- schedulers
_REMOTE = ("tcp://", "tls://", "inproc://")


def check_scheduler(scheduler: str) -> str:
    """Validate a ``--scheduler`` value (``local``, ``sync`` or an address); return it."""
    if scheduler in ("local", "sync"):
        return scheduler
    if scheduler.startswith(_REMOTE):
        rest = scheduler.split("://", 1)[1]
        if scheduler.startswith("inproc://") or (
            rest.rpartition(":")[0] and rest.rpartition(":")[2].isdigit()
        ):
            return scheduler
        raise BatchError(f"scheduler {scheduler}: expected an address tcp://host:port")
    raise BatchError(f"scheduler {scheduler!r}: expected local, sync or tcp://host:port")


def _connect_timeout() -> str:
    return os.environ.get("BRUSHMAP_CONNECT_TIMEOUT", "5s")


@contextlib.contextmanager
def _workers_ignore_sigint() -> Iterator[None]:
    """Start the LocalCluster's worker processes with SIGINT ignored (issue 23).

    Ctrl-C in a terminal goes to the whole process group: every worker printed its own
    KeyboardInterrupt traceback before the CLI's one line. A process started with SIGINT
    ignored keeps it ignored (Python installs its KeyboardInterrupt handler only over the
    default disposition), so only this process sees the interrupt; it closes the cluster
    (workers end with it) and keeps the finished chunks for the rerun.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    try:
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except (ValueError, OSError):  # pragma: no cover - no signals here
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _client(scheduler: str, n_workers: int | None):
    from dask.distributed import Client, LocalCluster

    if scheduler == "local":
        n = n_workers or os.cpu_count() or 1
        with warnings.catch_warnings(), _workers_ignore_sigint():
            # its HTTP server (health checks) falls back from a busy port 8787 with a warning
            warnings.filterwarnings("ignore", message="Port .* is already in use")
            cluster = LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                # task errors come back through their futures; worker logs (shutdown races,
                # duplicated task tracebacks) would break the one-line error of the CLI
                silence_logs=logging.CRITICAL,
            )
        try:
            return Client(cluster), cluster
        except BaseException:
            cluster.close()
            raise
    try:
        return Client(scheduler, timeout=_connect_timeout()), None
    except Exception as e:  # OSError (refused, timed out, unknown host), ValueError (address)
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise BatchError(f"scheduler {scheduler}: cannot connect ({msg})") from None


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into KeyboardInterrupt while a batch runs (main thread only), so a
    job manager's ``kill`` closes the cluster and keeps the finished chunks."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):  # not allowed here (embedded interpreter)
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def _blas_threads() -> Iterator[None]:
    """In-process chunks run with single-threaded BLAS, like the Dask workers (which
    start with ``OPENBLAS_NUM_THREADS=1``): the same arithmetic on every scheduler, and
    no thread oversubscription on the small per-cell matrices (``expm`` of the exact
    route ran 19× slower with OpenBLAS threads on a loaded 2-core machine).
    ``BRUSHMAP_BLAS_THREADS`` overrides the limit."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        yield
        return
    n = os.environ.get("BRUSHMAP_BLAS_THREADS", "1")
    try:
        limit = max(1, int(n))
    except ValueError:
        raise BatchError(f"BRUSHMAP_BLAS_THREADS={n!r}: expected a whole number ≥ 1") from None
    with threadpool_limits(limits=limit, user_api="blas"):
        yield


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Hold SIGINT/SIGTERM until the block ends (main thread only), then act on them.

    For short writes: an interrupt inside a writer (``zipfile``, pyarrow) can surface
    as an unrelated ValueError (e.g. "Can't close the ZIP file while there is an
    open writing handle") instead of KeyboardInterrupt; deferred, the write
    completes or fails on its own and the interrupt follows as itself.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []

    def hold(signum, frame):
        pending.append(signum)

    sigs = (signal.SIGINT, signal.SIGTERM)
    try:
        old = {s: signal.signal(s, hold) for s in sigs}
    except (ValueError, OSError):  # pragma: no cover - no signals here
        yield
        return
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for s in dict.fromkeys(pending):
            h = old[s]
            if callable(h):
                h(s, None)
            elif h == signal.SIG_DFL:
                signal.raise_signal(s)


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
    report: Callable[[int, float], None] | None = None,
) -> list[Any]:
    """Apply ``fn`` to every chunk and return the results in chunk order.

    Parameters
    ----------
    fn
        A module-level (picklable) pure function of one chunk. Its result is a
        DataFrame, an xarray Dataset or a dict of arrays (what a run folder stores).
    chunks
        The chunk arguments (small: cell index ranges plus what ``fn`` needs).
    scheduler
        ``sync``, ``local`` or a scheduler address (``tcp://host:port``).
    run_dir, manifest
        Resumable run folder and the fingerprint of the run. The stored manifest
        also records ``fn`` and the number of chunks, so a rerun with another
        chunking or task is refused rather than mixed.
    progress
        ``progress(iterable, total=, desc=)`` wrapper (a tqdm bar) or None.
    n_workers
        Workers of the embedded LocalCluster (default: one per core, at most one
        per chunk to do).
    report
        Progress inside the chunks: ``fn`` is then called as ``fn(chunk, progress)``
        and every ``progress(fraction)`` it makes (0 … 1 of that chunk's work) arrives
        here as ``report(chunk_index, fraction)``, on every scheduler: directly in
        this process (``sync``), as Dask events on a topic of this run from the
        workers (``local``, ``tcp://``; handled on the client's thread). A finished
        chunk (computed or loaded from the run folder) reports 1.0.

    Raises
    ------
    BatchError
        Bad ``scheduler``, unreachable scheduler, a run folder that is not one or
        that belongs to another run. Nothing is written in these cases.
    """
    check_scheduler(scheduler)
    n = len(chunks)
    results: list[Any] = [None] * n
    todo = list(range(n))
    full_manifest = None
    resuming = False
    if run_dir is not None:
        run_dir = Path(run_dir)
        full_manifest = {
            **(manifest or {}),
            "_task": f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', fn)}",
            "_n_chunks": n,
        }
        resuming = _check_run_dir(run_dir, full_manifest)
        if resuming:
            todo = _load_finished(run_dir, n, results)
            if report is not None:
                for i in sorted(set(range(n)) - set(todo)):
                    report(i, 1.0)
        if not todo:
            return results

    use_cluster = scheduler != "sync" and not (scheduler == "local" and len(todo) <= 1)
    client = cluster = None
    created = False
    with _sigterm_as_interrupt():
        try:
            if use_cluster:
                nw = n_workers or min(os.cpu_count() or 1, len(todo))
                client, cluster = _client(scheduler, nw)
            if run_dir is not None and not resuming:
                _create_run_dir(run_dir, full_manifest)
                created = True

            def done(i: int, r: Any) -> None:
                results[i] = r
                if run_dir is not None:
                    with deferred_interrupts():
                        _save(r, _chunk_stem(run_dir, i))
                if report is not None:
                    report(i, 1.0)

            bar = progress if progress is not None else (lambda it, **kw: it)
            if client is None:
                with _blas_threads():
                    for i in bar(todo, total=len(todo), desc=desc):
                        if report is None:
                            done(i, fn(chunks[i]))
                        else:
                            done(i, fn(chunks[i], functools.partial(report, i)))
            else:
                _run_on_client(client, fn, chunks, todo, done, bar, desc, scheduler, report)
        except BaseException:
            # a failure or interrupt before any chunk finished leaves nothing behind;
            # after some chunks the folder keeps them for the rerun
            if created and saved_count(run_dir) == 0:
                shutil.rmtree(run_dir, ignore_errors=True)
            if client is not None:
                # shutting down mid-run makes distributed and tornado log tracebacks of
                # their own (cancelled gathers, closed comms): keep the error to one line
                with _quiet_loggers("tornado", "tornado.application", "distributed", "asyncio"):
                    _close(client, cluster)
                client = cluster = None
            raise
        finally:
            _close(client, cluster)
    return results


@contextlib.contextmanager
def _quiet_loggers(*names: str) -> Iterator[None]:
    loggers = [logging.getLogger(n) for n in names]
    old = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, lvl in zip(loggers, old, strict=True):
            lg.setLevel(lvl)


def saved_count(run_dir: Path | None) -> int:
    """Number of finished chunk files in a run folder."""
    if run_dir is None or not Path(run_dir).is_dir():
        return 0
    return sum(1 for p in Path(run_dir).glob("chunk-*") if p.suffix in (".parquet", ".nc", ".npz"))


class _EventProgress:
    """``progress(fraction)`` of chunk ``i`` on a Dask worker: a Dask event on ``topic``
    (picklable; events are msgpack lists ``[i, fraction]``)."""

    def __init__(self, topic: str, i: int) -> None:
        self.topic, self.i = topic, int(i)

    def __call__(self, fraction: float) -> None:
        from dask.distributed import get_worker

        try:
            worker = get_worker()
        except ValueError:  # not on a worker (cannot happen for submitted tasks)
            return
        worker.log_event(self.topic, [self.i, float(fraction)])


def _call_with_progress(fn: Callable, chunk: Any, topic: str, i: int) -> Any:
    """Run ``fn(chunk, progress)`` on a worker with events as progress."""
    return fn(chunk, _EventProgress(topic, i))


def _run_on_client(client, fn, chunks, todo, done, bar, desc, scheduler, report=None) -> None:
    from dask.distributed import as_completed

    tag = uuid.uuid4().hex[:12]
    name = "".join(c if c.isalnum() else "-" for c in desc).strip("-") or "chunk"
    topic = f"brushmap-progress-{tag}"
    if report is not None:
        client.subscribe_topic(topic, lambda event: report(int(event[1][0]), float(event[1][1])))

    def submit(i: int):
        key = f"brushmap-{name}-{tag}-{i}"
        if report is None:
            return client.submit(fn, chunks[i], key=key, pure=False)
        return client.submit(_call_with_progress, fn, chunks[i], topic, i, key=key, pure=False)

    futs = {submit(i): i for i in todo}
    # with_results: results are gathered on the client's loop thread, so the main
    # thread only waits on a queue and Ctrl-C interrupts it cleanly
    pairs = as_completed(futs, with_results=True, raise_errors=True)
    try:
        for fut, r in bar(pairs, total=len(futs), desc=desc):
            done(futs[fut], r)
    except ImportError as e:
        raise BatchError(
            f"scheduler {scheduler}: the workers cannot import the task "
            f"({e}); install brushmap in the workers' environment"
        ) from None
    finally:
        if report is not None:
            with contextlib.suppress(Exception):
                client.unsubscribe_topic(topic)


def _close(client, cluster) -> None:
    """Close the client and the embedded cluster; a second Ctrl-C does not skip the cluster."""
    for obj in (client, cluster):
        if obj is None:
            continue
        try:
            obj.close()
        except KeyboardInterrupt:
            with contextlib.suppress(Exception):
                obj.close()
            raise
        except Exception:  # pragma: no cover - best effort on shutdown
            log.debug("closing %r failed", obj, exc_info=True)


@dataclass(frozen=True)
class Runner:
    """The one way the library reaches Dask: ``runner(fn, tasks) -> results`` (in task
    order, identical to a sync run) on ``scheduler`` (:func:`map_chunks`).

    The library takes a runner and never imports this module (``data``, ``classify``
    call ``runner(fn, tasks)``; ``inference`` also passes ``run_dir``, ``manifest``,
    ``report`` and ``parallel``); the CLI builds it from ``--scheduler`` (and
    ``--cores``). ``n_workers`` is the LocalCluster's processes (None: one per core,
    at most one per chunk) or the expected workers of a remote scheduler;
    ``progress`` wraps the chunk iterable (a bar), ``desc`` names it.
    """

    scheduler: str = "local"
    n_workers: int | None = None
    progress: Callable | None = None
    desc: str = "chunks"

    def __post_init__(self) -> None:
        check_scheduler(self.scheduler)
        w = self.n_workers
        if w is not None and (isinstance(w, bool) or int(w) != w or w < 1):
            raise BatchError(f"n_workers = {w!r}: must be an integer ≥ 1")

    @property
    def workers(self) -> int:
        """How many chunks run at once (1 on ``sync``)."""
        if self.scheduler == "sync":
            return 1
        return int(self.n_workers or os.cpu_count() or 1)

    @property
    def remote(self) -> bool:
        """The workers are not this machine's (a ``tcp://`` scheduler)."""
        return self.scheduler not in ("local", "sync")

    def __call__(
        self,
        fn: Callable[..., Any],
        tasks: Sequence[Any],
        *,
        run_dir: Path | None = None,
        manifest: dict | None = None,
        report: Callable[[int, float], None] | None = None,
        parallel: bool = True,
    ) -> list[Any]:
        """Run ``fn`` over ``tasks``; ``parallel=False`` runs them in this process (small
        work that a worker start would not pay for), with the same run folder."""
        return map_chunks(
            fn,
            tasks,
            scheduler=self.scheduler if parallel else "sync",
            run_dir=run_dir,
            manifest=manifest,
            progress=self.progress,
            desc=self.desc,
            n_workers=self.n_workers if self.scheduler == "local" else None,
            report=report,
        )


def finish_run_dir(run_dir: Path | None, keep: bool = False) -> None:
    """Remove a finished run folder (after the final output is in place)."""
    if run_dir is not None and run_dir.exists() and not keep:
        shutil.rmtree(run_dir, ignore_errors=True)


def _library_messages(limit: int = 200) -> list[str]:
    """The library messages of this process (the first ``limit``, then a count)."""
    from .data.output.io import LIBRARY_MESSAGES

    out = list(dict.fromkeys(LIBRARY_MESSAGES))
    return out[:limit] + ([f"... and {len(out) - limit} more"] if len(out) > limit else [])


def _process_started() -> float:
    """Start of this process (epoch seconds): psutil's (a dependency of Dask), else now."""
    try:
        import psutil

        return float(psutil.Process().create_time())
    except Exception:  # noqa: BLE001 - no psutil or no /proc: no better clock than now
        return time.time()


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
    inputs' checksums, wall time.

    ``wall_time_s`` is counted from ``started`` when given, else from the start of this
    process (every command is one process: never ``null``, issue 23).
    """
    import importlib.metadata as md

    from ._version import __version__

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
        "wall_time_s": round(time.time() - (_process_started() if started is None else started), 3),
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        # library warnings / LAPACK lines kept off the terminal (brushmap.data.output.io)
        "library_messages": _library_messages(),
        **(extra or {}),
    }
    path = Path(str(out) + ".log.json")
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(log, indent=2, sort_keys=True, default=str))
    return path
