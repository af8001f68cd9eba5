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
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable

import numpy as np

from ..scene import Scene, scene_to_toml
from .model import log_posterior_psi, noise_parameters
from .nuts import ChainStreams, NutsSettings, sample_nuts
from .priors import Prior, prior_key
from .steady_pt import steady_constants

__all__ = ["compiled_density", "sample_cells"]

#: (scene hash, prior key, channels) → (function, compile seconds)
_DENSITY: dict[tuple, tuple] = {}
_LOCK = threading.Lock()
#: ξ of every chain starts uniformly in (−INIT_RADIUS, INIT_RADIUS)⁴ (posterior sd units)
INIT_RADIUS = 1.0


def compiled_density(scene: Scene, prior: Prior, channels: tuple[str, ...]):
    """(f, compile seconds) of the whitened log density.

    ``f(xi, centre, chol, *obs) -> [logp (b,), ∂logp/∂ξ (b, 4)]`` with ξ, m (b, 4),
    the lower triangle of L row-major (b, 10) and one observed vector (b,) per
    channel: ψ = m + Lξ inside the graph, so the whitening fuses into the
    same loop as the density.

    Compiled on first use in this process and cached (compile seconds 0 on a hit).
    """
    import warnings

    # sampling runs through numba; PyTensor's C-BLAS linkage is irrelevant here
    warnings.filterwarnings(
        "ignore", message="PyTensor could not link to a BLAS", category=UserWarning
    )
    import pytensor
    import pytensor.tensor as pt

    key = (hashlib.sha256(scene_to_toml(scene).encode()).hexdigest(), prior_key(prior), channels)
    with _LOCK:
        hit = _DENSITY.get(key)
        if hit is not None:
            return hit[0], 0.0
        t0 = time.perf_counter()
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
        fn = pytensor.function(
            [xi, centre, chol, *obs.values()], [lp, grad], mode="NUMBA", on_unused_input="ignore"
        )
        fn.trust_input = True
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
