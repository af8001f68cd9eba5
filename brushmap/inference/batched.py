"""The model's log density compiled once and vectorised over cells, sampled by batched NUTS.

The density is the same expression as the per-cell PyMC model's potential
(:func:`brushmap.inference.model.log_posterior_psi`, written once for NumPy and
PyTensor) with every input a vector over the batch: ψ (b, 4) and one observed
value per channel and row. PyTensor compiles it and its gradient once per
(scene, prior, channel set) and process (numba backend, no C compiler needed);
each call evaluates every active chain of every cell at once. The per-cell
whitening ψ = m + Lξ of the Laplace fit (:mod:`brushmap.inference.laplace`) is
part of the compiled graph (it fuses into the same loop), so NUTS
(:mod:`brushmap.inference.nuts`) samples ξ with unit scales.

Cost (measured with ``brushmap bench infer``): ≈ 1 µs per chain and gradient for
the density on 16 k rows, plus about as much for the sampler's own array work.

Decision (disk cache)
---------------------
Compiling costs 10–30 s, nearly all of it PyTensor's graph rewrites (the numba
kernels are cached by numba itself). The rewritten function is pickled to
``$BRUSHMAP_CACHE_DIR`` (default ``$XDG_CACHE_HOME/brushmap``, else
``~/.cache/brushmap``) under a key of the scene, the prior, the channels, the
versions of Python, NumPy, PyTensor, numba and brushmap, and the source of the
modules that write the density; a later process (a Dask worker, the next
``brushmap infer``) loads it in ~2 s. A file that fails to load is recompiled
and rewritten; ``BRUSHMAP_CACHE_DIR=off`` disables the cache. Files are written
atomically and only read from the user's own cache directory (pickle).

Decision (no fast-math: the same bits whatever the caches hold)
---------------------------------------------------------------
The density is compiled and loaded with PyTensor's ``numba__fastmath`` off
(:func:`ieee_numba`). With it on (PyTensor's default: LLVM's ``reassoc``,
``contract``, ``arcp``, ``afn`` flags), the result depended on the history of
PyTensor's numba cache (``<base_compiledir>/numba``), not only on the graph: the
generated function of the whole graph is never cached ("uses dynamic globals") and
is compiled in every process, while the kernels of its nodes are compiled in the
first process that meets them and loaded from the cache as object code in every later
one; under fast-math the two gave other roundings (likely: LLVM optimises a fresh
kernel together with its caller and may re-associate across them, a cached one is
only linked). So the first process that compiles a new graph (a new scene, new model
source, a fresh install) computed other bits than every later process, and a Dask
worker that unpickles the density (its kernels now cached) other bits than the main
process that had just compiled it (issue 23: the first infer run of a new scene
differed from the later runs, 1e-14…1e-8 relative in the summary after 100 draws,
4.5 % reported after 1000; the worker-vs-main checks of ``tests/inference`` failed at
1e-13 in one process after the rest of the suite). Measured on the cervical density,
64 rows, cold PyTensor cache vs warm: 124 of 320 values of (logp, gradient) differed
with fast-math (up to 2.1e-15 relative), 0 without; see ``docs/reliability.md``.
Without fast-math, LLVM keeps IEEE semantics, so fresh or cached, the kernels give
the same bits. The disk cache key changes with this module's source, so densities
pickled with fast-math are not reused.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..scene import Scene, scene_to_toml
from .model import log_posterior_psi, noise_parameters
from .nuts import ChainStreams, NutsSettings, sample_nuts
from .priors import Prior, prior_key
from .steady_pt import steady_constants

__all__ = ["cache_dir", "compiled_density", "ieee_numba", "sample_cells"]

#: (scene hash, prior key, channels) → (function, compile seconds)
_DENSITY: dict[tuple, tuple] = {}
_LOCK = threading.Lock()
#: ξ of every chain starts uniformly in (−INIT_RADIUS, INIT_RADIUS)⁴ (posterior sd units)
INIT_RADIUS = 1.0


def cache_dir() -> Path | None:
    """Directory of the compiled-density cache (None when ``BRUSHMAP_CACHE_DIR=off``)."""
    env = os.environ.get("BRUSHMAP_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "brushmap"


def _source_versions() -> str:
    """Versions and model source that the compiled density depends on."""
    import numba
    import pytensor

    from .. import __version__
    from . import feature_op, model, priors, steady_pt

    h = hashlib.sha256()
    for v in (sys.version, np.__version__, pytensor.__version__, numba.__version__, __version__):
        h.update(v.encode())
    for mod in (
        model,
        priors,
        steady_pt,
        feature_op,
        *steady_pt.GRAPH_MODULES,
        sys.modules[__name__],
    ):
        h.update(Path(mod.__file__).read_bytes())
    return h.hexdigest()


def _cache_file(key: tuple) -> Path | None:
    d = cache_dir()
    if d is None:
        return None
    h = hashlib.sha256(repr((key, _source_versions())).encode()).hexdigest()[:24]
    return d / f"density-{h}.pkl"


def ieee_numba():
    """Context in which PyTensor compiles numba kernels without fast-math flags.

    Unpickling a compiled function compiles its kernels again, so loading needs it
    too. See the module's "no fast-math" decision: with fast-math, the roundings of
    a compiled function depended on which of its kernels PyTensor's numba cache
    already held."""
    import pytensor

    return pytensor.config.change_flags(numba__fastmath=False)


def _load_cached(path: Path | None):
    if path is None or not path.is_file():
        return None
    try:
        with open(path, "rb") as fh, ieee_numba():
            fn = pickle.load(fh)
        fn.trust_input = True
        return fn
    except Exception as err:  # stale or truncated: recompile and overwrite
        warnings.warn(
            f"compiled-density cache {path} unreadable ({err!r}); recompiling", stacklevel=3
        )
        return None


def _store_cached(path: Path | None, fn) -> None:
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        from ..data.io import atomic_path

        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            pickle.dump(fn, fh, protocol=pickle.HIGHEST_PROTOCOL)
    except OSError as err:  # a read-only home must not stop a run
        warnings.warn(f"could not write the compiled-density cache {path}: {err}", stacklevel=3)


def compiled_density(scene: Scene, prior: Prior, channels: tuple[str, ...]):
    """(f, compile seconds) of the whitened log density.

    ``f(xi, centre, chol, *obs) -> [logp (b,), ∂logp/∂ξ (b, 4)]`` with ξ, m (b, 4),
    the lower triangle of L row-major (b, 10) and one observed vector (b,) per
    channel: ψ = m + Lξ inside the graph, so the whitening fuses into the
    same loop as the density.

    Compiled on first use in this process and cached in memory (compile seconds 0
    on a hit) and on disk (:func:`cache_dir`; the seconds to load on a disk hit).
    """
    # sampling runs through numba; PyTensor's C-BLAS linkage is irrelevant here
    warnings.filterwarnings(
        "ignore", message="PyTensor could not link to a BLAS", category=UserWarning
    )
    # the curved-tip features are one Python Op by design (inference.feature_op)
    warnings.filterwarnings(
        "ignore",
        message="Numba will use object mode to run CurvedTipFeatures",
        category=UserWarning,
    )
    import pytensor
    import pytensor.tensor as pt

    key = (hashlib.sha256(scene_to_toml(scene).encode()).hexdigest(), prior_key(prior), channels)
    with _LOCK:
        hit = _DENSITY.get(key)
        if hit is not None:
            return hit[0], 0.0
        t0 = time.perf_counter()
        path = _cache_file(key)
        fn = _load_cached(path)
        if fn is not None:
            dt = time.perf_counter() - t0
            _DENSITY[key] = (fn, dt)
            return fn, dt
        c = steady_constants(scene)
        for ch in channels:
            noise_parameters(ch, scene.noise)  # fails early on an unknown channel
        xi = pt.dmatrix("xi")
        centre = pt.dmatrix("centre")
        chol = pt.dmatrix("chol")  # rows: the lower triangle of L, row-major
        obs = {ch: pt.dvector(f"obs_{ch}") for ch in channels}
        tri = [(i, j) for i in range(4) for j in range(i + 1)]
        psi = tuple(
            centre[:, i] + sum(chol[:, tri.index((i, j))] * xi[:, j] for j in range(i + 1))
            for i in range(4)
        )
        lp = log_posterior_psi(psi, obs, channels, prior, c, scene.noise, xp=pt)
        grad = pytensor.grad(lp.sum(), xi)
        with ieee_numba():
            fn = pytensor.function(
                [xi, centre, chol, *obs.values()],
                [lp, grad],
                mode="NUMBA",
                on_unused_input="ignore",
            )
        fn.trust_input = True
        _store_cached(path, fn)
        dt = time.perf_counter() - t0
        _DENSITY[key] = (fn, dt)
    return fn, dt


def sample_cells(
    scene: Scene,
    prior: Prior,
    channels: tuple[str, ...],
    obs: dict[str, np.ndarray],
    mode: np.ndarray,
    chol: np.ndarray,
    cell_index: np.ndarray,
    *,
    seed: int,
    settings: NutsSettings,
    chains: int,
    tick: Callable[[int], None] | None = None,
) -> dict:
    """NUTS for m cells with the same channel set, all chains batched.

    Parameters
    ----------
    obs
        Channel → (m,) observed values (all finite).
    mode, chol
        Laplace whitening per cell, (m, 4) and (m, 4, 4).
    cell_index
        Global index of each cell in the input: with ``seed`` it names the
        cell's random streams, so a cell's draws do not depend on the batch.
    tick
        Called with the iteration index (0 … tune + draws − 1).

    Returns
    -------
    dict
        ``psi`` (m, chains, draws, 4), ``diverging`` (m, chains, draws),
        ``stat_<name>`` for n_steps, step_size, depth, energy, ``tune_divergences``
        (m, chains), ``compile_s``, ``n_gradients``.
    """
    fn, tc = compiled_density(scene, prior, channels)
    m = len(mode)
    rows = np.arange(m * chains)
    tri = [(i, j) for i in range(4) for j in range(i + 1)]
    per_row = [
        np.ascontiguousarray(np.repeat(mode, chains, axis=0), dtype=np.float64),
        np.ascontiguousarray(
            np.repeat(np.stack([chol[:, i, j] for i, j in tri], axis=1), chains, axis=0),
            dtype=np.float64,
        ),
        *[np.repeat(np.asarray(obs[ch], dtype=np.float64), chains) for ch in channels],
    ]
    n_rows = len(rows)

    def f(xi: np.ndarray, r: np.ndarray):
        if len(r) == n_rows:
            args = per_row
        else:
            args = [a[r] for a in per_row]
        return fn(np.ascontiguousarray(xi), *args)

    streams = ChainStreams.from_seed(seed, np.asarray(cell_index), chains)
    x0 = INIT_RADIUS * (2.0 * streams.uniform(rows, 0, 0, 0, 4) - 1.0)
    lp0, _ = f(x0, rows)
    x0[~np.isfinite(lp0)] = 0.0  # the Laplace mode itself
    tr = sample_nuts(f, x0, settings, streams, tick=tick)
    shape = (m, chains, settings.draws)
    xi = tr.position.reshape(*shape, 4)
    psi = mode[:, None, None, :] + np.einsum("mij,mcdj->mcdi", chol, xi)  # ψ = m + Lξ
    return {
        "psi": psi,
        "diverging": tr.diverging.reshape(shape),
        # float32: what the posterior file stores, and half the transfer from a worker
        "stat_n_steps": tr.n_steps.reshape(shape).astype(np.float32),
        "stat_step_size": tr.step_size.reshape(shape).astype(np.float32),
        "stat_depth": tr.depth.reshape(shape).astype(np.float32),
        "stat_energy": tr.energy.reshape(shape).astype(np.float32),
        "tune_divergences": tr.tune_divergences.reshape(m, chains),
        "compile_s": np.float64(tc),
        "n_gradients": np.int64(tr.n_gradients),
    }
