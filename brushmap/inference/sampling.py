"""Posterior sampling per cell: batched NUTS, nutpie per cell, Laplace.

Decision (sampler)
------------------
``nuts`` (default): batched NUTS (:mod:`brushmap.inference.nuts`) on the
model's log density compiled once per (scene, prior, channel set) and
vectorised over cells (:mod:`brushmap.inference.batched`): every chain of every
cell has its own step size, metric and tree, and each leapfrog step evaluates
all active chains in one call. Chains draw from counter-based streams keyed by
(seed, cell index, chain), so a cell's draws do not depend on the chunking, the
batch or the scheduler. Large inputs go in chunks of up to
:data:`BATCH_CELLS` cells to the workers of the injected runner (each compiles
once, or loads the compiled density from the disk cache). Each chunk also
post-processes its own draws (quantities, summary columns, thinned arrays,
posterior predictive: :mod:`brushmap.inference.postprocess`) and returns only
those, so no full draws cross processes and no post-processing waits in the
main process.

Decision (retries): a cell that fails the diagnostics (R-hat > 1.01, bulk
ESS < 100 or a divergence) is sampled again inside its chunk, up to
``--retries`` times (default 1), with fresh streams, twice the draws (thinned
back to ``--draws``), a warm-up of max(2·tune, 400) and target acceptance ≥ 0.9.
With 4096 cells, R-hat's own sampling noise puts a few cells above 1.01 at any
chain length (2 of 4096 at 4 × 1000), so "every cell at R-hat ≤ 1.01" needs
either far longer chains for every cell or a second run of the few that fail;
the second run is what an analyst would do by hand. The retry's draws replace
the first ones whatever its diagnostics (no selection among runs), its R-hat,
ESS and divergences (of the full retry chains) are reported, and the summary's
``attempts`` column says which cells ran twice. A cell that fails again stays
flagged.

``nutpie``: one PyMC model per (scene, prior, channel set) is compiled once
with ``nutpie.compile_pymc_model`` and kept in a module-level cache
(:data:`_COMPILED`, keyed by the scene's TOML hash, the prior and the
channels), then re-run per cell with ``compiled.with_data(...)`` — the cell's
observed values and its whitening ψ = m + Lξ from the vectorised Laplace fit
(:mod:`brushmap.inference.laplace`). Each cell gets its own step-size and
mass-matrix adaptation (a batched model shares one step size); each cell's
chains run on one thread. With a runner of more than one worker and enough cells
(a map), chunks of cells go to its workers; each worker compiles
once and reuses the model (threads do not help: two threads sampling
different cells in one process measured no speed-up).
Cells are grouped by the set of channels they have; a cell with none is
skipped (reported, not sampled).

``laplace``: ψ ~ N(mode, Σ) of the Laplace fit, vectorised over cells — a fast
approximation for the error-versus-time report, not a replacement for NUTS.

Decision (sampler types): each method is a :class:`Sampler` subclass
(:class:`BatchedNUTS`, :class:`NutpieSampler`, :class:`LaplaceSampler`) with one
method, :meth:`Sampler.sample`, and what the rest of the package asks of it as class
attributes (``markov``: its draws are chains with R-hat, ESS and divergences;
``stat_bytes_per_draw``); :data:`SAMPLERS` maps the names of ``--method`` /
``brushmap.infer(method=...)`` to the types. :class:`SamplerSettings` keeps
``method`` as that name (a string), so a run folder's manifest and the posterior's
``method`` attribute are unchanged, and resolves it in one place
(:attr:`SamplerSettings.sampler`). A new sampler is a subclass added to
:data:`SAMPLERS`; nothing else names a method.

Decision (settings, tasks, Dask): the sampler's settings are one frozen
:class:`SamplerSettings` (method, :class:`~brushmap.inference.nuts.NutsSettings`,
chains, seed, retries) from the CLI down to the chunk; a chunk is a typed
:class:`ChunkTask` that carries the :class:`~brushmap.scene.Scene` and the prior as
objects. This module never imports Dask or :mod:`brushmap.batch`: it takes the
runner the CLI builds (:class:`brushmap.batch.Runner`, the same that ``data`` and
``classify`` take), ``runner(fn, tasks, run_dir=, manifest=, report=, parallel=)``.
Progress: the batched NUTS reports the fraction of its iterations done
(:data:`PROGRESS_STEPS` times per chunk) through the ``progress`` argument the runner
gives a chunk; the runner forwards it from wherever the chunk runs (directly on
``sync``, as Dask events on ``local`` and ``tcp://``), and :func:`fit_cells` turns
it into finished cells (fractions) for the caller's bar.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import ClassVar

import numpy as np
import pandas as pd

from ..scene import Scene, scene_to_toml
from .laplace import LaplaceFit, fit_laplace, sample_laplace
from .model import build_model, whitening_data
from .nuts import NutsSettings
from .postprocess import PostSpec
from .priors import Prior, prior_key

__all__ = [
    "SAMPLERS",
    "BatchedNUTS",
    "ChunkTask",
    "Fit",
    "LaplaceSampler",
    "NutpieSampler",
    "Sampler",
    "SamplerSettings",
    "batched_chunk",
    "channel_sets",
    "compiled_model",
    "fit_cells",
    "nuts_chunk",
    "sampler_type",
]

_STATS = ("n_steps", "step_size", "depth", "energy")
#: (scene hash, prior, channels) → (ModelSpec, nutpie compiled model, compile seconds)
_COMPILED: dict[tuple, tuple] = {}
_LOCK = threading.Lock()


@dataclass
class Fit:
    """Sampler output for n cells.

    ``psi`` (n, chains, draws, 4) sampler coordinates ψ (NaN for skipped cells);
    ``diverging`` (n, chains, draws); ``stats`` other sample stats of the same
    shape; ``skipped`` cells without channels; ``channels`` per cell (tuple).
    """

    psi: np.ndarray
    diverging: np.ndarray
    stats: dict[str, np.ndarray]
    skipped: np.ndarray
    channels: list[tuple[str, ...]]
    method: str
    wall_time_s: float
    compile_time_s: float
    sample_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    laplace: LaplaceFit | None = None
    r_hat: np.ndarray | None = None
    ess_bulk: np.ndarray | None = None
    #: per-cell results of :func:`brushmap.inference.postprocess.posterior_chunk`
    #: (``psi``, ``diverging`` and ``stats`` are then thinned by ``post_spec.thin``)
    post: dict[str, np.ndarray] | None = None
    post_spec: object | None = None
    #: divergences per cell over all kept draws (before thinning) and sampling attempts
    n_divergent: np.ndarray | None = None
    attempts: np.ndarray | None = None


def channel_sets(obs: pd.DataFrame, channels: Sequence[str]) -> list[tuple[str, ...]]:
    """The channels each row of ``obs`` has (finite values), in ``channels`` order."""
    fin = np.isfinite(obs[list(channels)].to_numpy(dtype=np.float64))
    return [tuple(c for c, ok in zip(channels, row, strict=True) if ok) for row in fin]


def compiled_model(scene: Scene, prior: Prior, channels: tuple[str, ...]):
    """(spec, compiled, compile seconds) from the cache, compiling on first use."""
    import nutpie

    key = (hashlib.sha256(scene_to_toml(scene).encode()).hexdigest(), prior_key(prior), channels)
    with _LOCK:
        hit = _COMPILED.get(key)
        if hit is None:
            t0 = time.perf_counter()
            spec = build_model(scene, channels, prior)
            compiled = nutpie.compile_pymc_model(spec.model)
            hit = (spec, compiled, time.perf_counter() - t0)
            _COMPILED[key] = hit
            return hit
    return hit[0], hit[1], 0.0


def _sample_one(compiled, data, draws, tune, chains, seed, target_accept):
    import nutpie

    tr = nutpie.sample(
        compiled.with_data(**data),
        draws=draws,
        tune=tune,
        chains=chains,
        cores=1,
        seed=seed,
        progress_bar=False,
        target_accept=target_accept,
        save_warmup=False,
        return_raw_trace=True,
    )
    draw_b, stat_b = tr.get_arrow_trace()
    psi = np.full((chains, draws, 4), np.nan)
    div = np.zeros((chains, draws), dtype=bool)
    st = {k: np.full((chains, draws), np.nan) for k in _STATS}
    for ch, (db, sb) in enumerate(zip(draw_b, stat_b, strict=True)):
        xs = np.stack([_col(db, f"xi_{i}") for i in range(4)], axis=-1)[-draws:]
        psi[ch, : len(xs)] = xs
        d = _col(sb, "diverging")[-draws:]
        div[ch, : len(d)] = d.astype(bool)
        for k in _STATS:
            try:
                v = _col(sb, k)[-draws:]
            except KeyError:
                continue
            st[k][ch, : len(v)] = v
    return psi, div, st


def _col(batch, name: str) -> np.ndarray:
    """Column ``name`` of an arrow RecordBatch/Table as a flat float array."""
    names = batch.schema.names
    if name not in names:
        raise KeyError(name)
    col = batch.column(names.index(name))
    try:
        return np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.float64).reshape(-1)
    except Exception:  # list-typed column (vector per draw)
        return np.asarray(col.to_pylist(), dtype=np.float64).reshape(len(col), -1)[:, 0]


def _sample_cells(compiled, spec, cs, obs_rows, modes, chols, seeds, settings, progress=None):
    m = len(seeds)
    draws, tune, chains = settings.draws, settings.tune, settings.chains
    ta = settings.target_accept
    psi = np.full((m, chains, draws, 4), np.nan)
    div = np.zeros((m, chains, draws), dtype=bool)
    stats = {k: np.full((m, chains, draws), np.nan) for k in _STATS}
    t_cell = np.zeros(m)
    for j in range(m):
        ts = time.perf_counter()
        data = {spec.data_names[c]: float(obs_rows[c][j]) for c in cs}
        data.update(whitening_data(modes[j], chols[j]))
        xi, d, st = _sample_one(compiled, data, draws, tune, chains, int(seeds[j]), ta)
        psi[j] = np.einsum("ij,cdj->cdi", chols[j], xi) + modes[j]  # ψ = m + Lξ
        div[j] = d
        for k in _STATS:
            stats[k][j] = st[k]
        t_cell[j] = time.perf_counter() - ts
        if progress is not None:
            progress((j + 1) / m)
    return psi, div, stats, t_cell


def cell_diagnostics(psi: np.ndarray, z: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(max R-hat, min bulk ESS) per cell over the sampler coordinates ψ and the
    model parameters z = (log K, log e₀, log e₁, log α); psi (m, chains, draws, 4),
    ``z`` the same shape if already computed (else from ψ).

    Decision: these 8 are the diagnosed quantities. Every other reported quantity
    is a deterministic function of them or, for C, k_b, l_b, an exact conditional
    draw given K (independent across draws); ArviZ's per-variable loop over 17
    quantities cost ~5 min on a 64×64 map, the vectorised rank statistics
    (:mod:`brushmap.inference.diagnostics`) on these 8 cost seconds.
    """
    from .diagnostics import rhat_ess
    from .priors import z_from_psi

    m, ch, dr, _ = psi.shape
    rh = np.full(m, np.nan)
    es = np.full(m, np.nan)
    ok = np.isfinite(psi).all(axis=(1, 2, 3))
    if ch < 2 or not ok.any():
        return rh, es
    p = psi[ok]
    z = z_from_psi(p)[0] if z is None else z[ok]
    x = np.concatenate([p, z], axis=-1)  # (k, chains, draws, 8)
    r, e = rhat_ess(np.moveaxis(x, -1, 1).reshape(-1, ch, dr))
    rh[ok] = r.reshape(-1, 8).max(axis=1)
    es[ok] = e.reshape(-1, 8).min(axis=1)
    return rh, es


#: cells failing the diagnostics are sampled again this many times (``--retries``)
RETRIES = 1
R_HAT_LIMIT = 1.01
ESS_MIN = 100


def flagged(r_hat: np.ndarray, ess: np.ndarray, n_div: np.ndarray) -> np.ndarray:
    """Cells that fail the diagnostics: R-hat > 1.01, bulk ESS < 100 or a divergence."""
    with np.errstate(invalid="ignore"):
        return ~((r_hat <= R_HAT_LIMIT) & (ess >= ESS_MIN)) | (n_div > 0)


def retry_settings(s, attempt: int):
    """Settings of retry ``attempt`` (1, 2, …): 2ᵃ× the draws (thinned back by 2ᵃ),
    2× the warm-up, target acceptance raised to at least 0.9 (smaller steps)."""
    from dataclasses import replace

    return replace(
        s,
        draws=s.draws * 2**attempt,
        tune=max(2 * s.tune, 400),
        target_accept=max(s.target_accept, 0.9),
    )


def retry_seed(seed: int, attempt: int) -> int:
    """Seed of the streams of retry ``attempt`` (independent of the first run's)."""
    return int(seed) + 0x5DEECE66D * int(attempt) & 0x7FFFFFFFFFFFFFFF


@dataclass(frozen=True)
class SamplerSettings:
    """How every cell is sampled: one object from the CLI down to the chunks.

    ``method`` (a key of :data:`SAMPLERS`; :attr:`sampler` is the sampler), ``nuts``
    (draws, warm-up, target acceptance and the tree/adaptation settings of
    :class:`brushmap.inference.nuts.NutsSettings`;
    ``nutpie`` uses its draws, tune and target_accept, ``laplace`` its draws),
    ``chains`` per cell, ``seed`` (names every random stream), ``retries`` (batched
    NUTS: cells failing the diagnostics are sampled again up to this many times,
    :func:`batched_chunk`). Build it with :meth:`make` from the CLI's flat values.
    """

    method: str = "nuts"
    nuts: NutsSettings = field(default_factory=lambda: NutsSettings(draws=1000, tune=200))
    chains: int = 4
    seed: int = 0
    retries: int = RETRIES

    def __post_init__(self) -> None:
        kind = sampler_type(self.method)
        for name, v, lo in (("draws", self.draws, 10), ("chains", self.chains, 1)):
            if int(v) != v or v < lo:
                raise ValueError(f"{name} = {v!r}: must be an integer ≥ {lo}")
        if kind.markov and self.chains < 2:
            raise ValueError(
                f"chains = {self.chains!r}: must be ≥ 2 for R-hat (method {self.method!r})"
            )
        if int(self.retries) != self.retries or self.retries < 0:
            raise ValueError(f"retries = {self.retries!r}: must be an integer ≥ 0")

    @classmethod
    def make(
        cls,
        method: str = "nuts",
        draws: int = 1000,
        tune: int = 200,
        chains: int = 4,
        seed: int = 0,
        target_accept: float = 0.8,
        retries: int = RETRIES,
    ) -> SamplerSettings:
        """Settings from flat values (the CLI's options), validated; messages name these
        parameters (the CLI translates them into its flags)."""
        for name, v, lo in (("draws", draws, 10), ("tune", tune, 0)):
            if int(v) != v or v < lo:
                raise ValueError(f"{name} = {v!r}: must be an integer ≥ {lo}")
        if not 0.0 < target_accept < 1.0:
            raise ValueError(f"target_accept = {target_accept!r}: must be in (0, 1)")
        nuts = NutsSettings(draws=int(draws), tune=int(tune), target_accept=float(target_accept))
        return cls(method, nuts, int(chains), int(seed), int(retries))

    @property
    def sampler(self) -> Sampler:
        """The :class:`Sampler` these settings name (``method``, a key of :data:`SAMPLERS`)."""
        return sampler_type(self.method)(self)

    @property
    def draws(self) -> int:
        return self.nuts.draws

    @property
    def tune(self) -> int:
        return self.nuts.tune

    @property
    def target_accept(self) -> float:
        return self.nuts.target_accept

    def as_dict(self) -> dict:
        """Plain values (a run folder's manifest)."""
        return asdict(self)


@dataclass(frozen=True, eq=False)
class ChunkTask:
    """One chunk of cells with the same channel set, as a worker receives it.

    ``index`` (m,) rows of the input; ``obs`` channel → (m,) observed values;
    ``mode`` (m, 4), ``chol`` (m, 4, 4) the Laplace whitening; ``seeds`` (m,) the
    per-cell nutpie seeds; ``post`` what the chunk post-processes (batched NUTS).
    The scene and prior travel as objects (pickled once per task), not as TOML.
    """

    scene: Scene
    prior: Prior
    channels: tuple[str, ...]
    index: np.ndarray
    obs: dict[str, np.ndarray]
    mode: np.ndarray
    chol: np.ndarray
    seeds: np.ndarray
    settings: SamplerSettings
    post: PostSpec | None = None


#: a batched chunk reports its progress this many times over its iterations (first run)
PROGRESS_STEPS = 50


def _iteration_progress(n_iter: int, progress: Callable[[float], None] | None):
    """``tick(it)`` for :func:`brushmap.inference.nuts.sample_nuts` that reports the
    fraction (it + 1) / n_iter to ``progress`` every n_iter / :data:`PROGRESS_STEPS`
    iterations (and at the last one)."""
    if progress is None:
        return None
    every = max(1, -(-n_iter // PROGRESS_STEPS))

    def tick(it: int) -> None:
        if (it + 1) % every == 0 or it + 1 >= n_iter:
            progress(min(1.0, (it + 1) / n_iter))

    return tick


def batched_chunk(task: ChunkTask, progress: Callable[[float], None] | None = None) -> dict:
    """Batched NUTS for one chunk of cells (module level, picklable; see
    :func:`brushmap.inference.batched.sample_cells`).

    Cells that fail the diagnostics (:func:`flagged`) are sampled again, up to
    ``settings.retries`` times, with :func:`retry_settings` and fresh streams; a
    retry's draws replace the first ones (thinned to the same length; its R-hat,
    ESS and divergences are those of the full retry chains) and ``attempts``
    counts the runs. With ``task.post`` the chunk also does the post-processing
    (:func:`brushmap.inference.postprocess.posterior_chunk`) and returns thinned
    draws only. ``progress(fraction)`` follows the iterations of the first run.
    """
    from .batched import sample_cells
    from .priors import z_from_psi

    scene, prior, cs, st = task.scene, task.prior, task.channels, task.settings
    settings = st.nuts
    index = np.asarray(task.index)
    t0 = time.perf_counter()

    def run(sel, seed, nuts, tk=None):
        return sample_cells(
            scene,
            prior,
            cs,
            {c: np.asarray(v)[sel] for c, v in task.obs.items()},
            task.mode[sel],
            task.chol[sel],
            index[sel],
            seed=seed,
            settings=nuts,
            chains=st.chains,
            tick=tk,
        )

    tick = _iteration_progress(settings.tune + settings.draws, progress)
    out = run(slice(None), int(st.seed), settings, tick)
    m = len(index)
    z = z_from_psi(out["psi"])[0]  # once: for the diagnostics and the quantities
    rh, es = cell_diagnostics(out["psi"], z)
    n_div = out["diverging"].sum(axis=(1, 2))
    attempts = np.ones(m, dtype=np.int64)
    for attempt in range(1, int(st.retries) + 1):
        bad = np.nonzero(flagged(rh, es, n_div))[0]
        if bad.size == 0:
            break
        k = 2**attempt
        sub = run(bad, retry_seed(st.seed, attempt), retry_settings(settings, attempt))
        z_sub = z_from_psi(sub["psi"])[0]
        rh[bad], es[bad] = cell_diagnostics(sub["psi"], z_sub)
        z[bad] = z_sub[:, :, ::k]
        n_div[bad] = sub["diverging"].sum(axis=(1, 2))
        attempts[bad] += 1
        for key in ("psi", "diverging", *(f"stat_{s}" for s in _STATS)):
            out[key][bad] = sub[key][:, :, ::k]
        out["n_gradients"] = out["n_gradients"] + sub["n_gradients"]
    per_cell = (time.perf_counter() - t0 - float(out["compile_s"])) / max(m, 1)
    res = {
        "index": index,
        "t_cell": np.full(m, per_cell),
        "r_hat": rh,
        "ess": es,
        "n_divergent": n_div,
        "attempts": attempts,
        **out,
    }
    res.pop("tune_divergences", None)
    if task.post is None:
        return res
    from .postprocess import posterior_chunk

    spec = task.post
    post = posterior_chunk(res.pop("psi"), index, scene, prior, spec, z=z)
    sl = slice(None, None, spec.thin)
    res["diverging"] = np.ascontiguousarray(res["diverging"][:, :, sl])
    for s_ in _STATS:
        res[f"stat_{s_}"] = np.ascontiguousarray(res[f"stat_{s_}"][:, :, sl])
    res.update(post)
    return res


def nuts_chunk(task: ChunkTask, progress: Callable[[float], None] | None = None) -> dict:
    """Sample one chunk of cells with nutpie in a worker process (module level, picklable).

    The compiled model is cached per worker (:func:`compiled_model`), so a worker
    compiles once per (scene, prior, channel set) and reuses it for every chunk.
    ``progress(fraction)`` after every cell.
    """
    spec, compiled, tc = compiled_model(task.scene, task.prior, task.channels)
    psi, div, st, t_cell = _sample_cells(
        compiled,
        spec,
        task.channels,
        task.obs,
        task.mode,
        task.chol,
        task.seeds,
        task.settings,
        progress,
    )
    return {
        "index": task.index,
        "psi": psi,
        "diverging": div,
        "t_cell": t_cell,
        "compile_s": np.float64(tc),
        **{f"stat_{k}": v for k, v in st.items()},
    }


#: Cells per worker task when nutpie sampling runs on worker processes.
CHUNK_CELLS = 64
#: Fewer cells than this per core are sampled in this process (a worker compiles
#: the model again, ~40–60 s, which only pays off for many cells).
MIN_CELLS_PER_WORKER = 128
#: Batched NUTS: at most this many cells per chunk (4 chains: 4096 rows per call).
#: Measured per core: 40 µs per cell and iteration at 1024 cells, 42–46 at 2048
#: (cache), while a chunk's retries (a few cells, overhead-bound) cost ~5 s each.
BATCH_CELLS = 1024
#: Batched NUTS: with fewer cells than this per core, sample in this process (a
#: worker compiles the density again, ~12 s, and a cell costs ~0.03–0.06 s).
MIN_BATCH_CELLS_PER_WORKER = 256


def _assemble(n: int, results: list[dict]) -> dict[str, np.ndarray]:
    """Per-cell arrays of all chunks' results (rows ``r["index"]``) in input order;
    rows no chunk gave stay NaN (floats), False or 0."""
    out: dict[str, np.ndarray] = {}
    for r in results:
        rows = np.asarray(r["index"])
        for k, v in r.items():
            if k in ("index", "compile_s", "n_gradients"):
                continue
            v = np.asarray(v)
            if k not in out:
                fill = np.nan if v.dtype.kind == "f" else 0
                out[k] = np.full((n, *v.shape[1:]), fill, dtype=v.dtype)
            out[k][rows] = v
    return out


class _ChunkProgress:
    """Turns ``report(chunk, fraction)`` of chunks of known sizes into cell increments
    ``progress(cells)`` (fractions of cells; a late or repeated report adds nothing)."""

    def __init__(self, sizes: Sequence[int], progress: Callable[[float], None] | None) -> None:
        self.sizes = np.asarray(sizes, dtype=np.float64)
        self.done = np.zeros(len(sizes))
        self.progress = progress
        self.lock = threading.Lock()

    def __call__(self, i: int, fraction: float) -> None:
        if self.progress is None:
            return
        with self.lock:
            f = min(max(float(fraction), 0.0), 1.0)
            step = (f - self.done[i]) * self.sizes[i]
            if step <= 0:
                return
            self.done[i] = f
        self.progress(float(step))

    def one(self, i: int) -> Callable[[float], None]:
        return lambda fraction: self(i, fraction)


class Sampler:
    """One posterior sampler behind one small interface (the PyMC step-method pattern).

    A sampler is a type, chosen once by its registry name (:data:`SAMPLERS`, the
    strings of ``brushmap infer --method`` and :func:`brushmap.infer`): nothing else
    in :mod:`brushmap.inference` checks the method's name. It holds its
    :class:`SamplerSettings` and answers three questions:

    ``name``
        Its registry name (stored in the posterior's ``method`` attribute).
    ``markov``
        Whether its draws are Markov chains, so that R-hat, bulk ESS and divergences
        are its diagnostics (it then needs ≥ 2 chains); independent draws (Laplace) have
        no chain to diagnose: their R-hat and ESS are NaN and ``diagnostics_ok`` False.
    ``stat_bytes_per_draw``
        Bytes of sample statistics one draw of one cell takes in a posterior file.

    and does one thing, :meth:`sample`: every row of ``obs`` → a :class:`Fit`.
    """

    name: ClassVar[str]
    markov: ClassVar[bool]
    stat_bytes_per_draw: ClassVar[int]

    def __init__(self, settings: SamplerSettings) -> None:
        self.settings = settings

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.settings!r})"

    def sample(
        self,
        scene: Scene,
        prior: Prior,
        obs: pd.DataFrame,
        sets: list[tuple[str, ...]],
        *,
        runner=None,
        progress: Callable[[float], None] | None = None,
        run_dir=None,
        manifest: dict | None = None,
        post: PostSpec | None = None,
    ) -> Fit:
        """Draws of every row of ``obs``, the likelihood channels of row i being
        ``sets[i]`` (none: skipped). The keywords are those of :func:`fit_cells`."""
        raise NotImplementedError


class _ChainSampler(Sampler):
    """A Markov-chain sampler whose cells go in chunks (:class:`ChunkTask`) to
    ``chunk`` — in this process or on the runner's workers (a map, a run folder)."""

    markov = True
    stat_bytes_per_draw = 4 * len(_STATS) + 1  # four float32 statistics and the divergence
    #: fewer cells than this per core are sampled in this process
    min_cells_per_worker: ClassVar[int]
    #: whether a chunk post-processes its own draws (``post`` of :func:`fit_cells`)
    post_in_chunk: ClassVar[bool]

    @staticmethod
    def chunk(task: ChunkTask, progress: Callable[[float], None] | None = None) -> dict:
        raise NotImplementedError

    def n_chunks(self, n_cells: int, parallel: bool, workers: int) -> int:
        """Chunks of one channel set's ``n_cells`` cells on a runner."""
        raise NotImplementedError

    def sample_here(self, task: ChunkTask, progress) -> tuple[list[dict], float]:
        """(chunk results, compile seconds) of ``task`` sampled in this process."""
        raise NotImplementedError

    def sample(
        self,
        scene: Scene,
        prior: Prior,
        obs: pd.DataFrame,
        sets: list[tuple[str, ...]],
        *,
        runner=None,
        progress: Callable[[float], None] | None = None,
        run_dir=None,
        manifest: dict | None = None,
        post: PostSpec | None = None,
    ) -> Fit:
        settings = self.settings
        t_start = time.perf_counter()
        lap = _laplace_by_set(scene, prior, obs, sets)
        n = len(obs)
        skipped = np.array([len(s) == 0 for s in sets])
        t_compile = 0.0
        t0 = time.perf_counter()
        seeds = int(settings.seed) * 1_000_003 + np.arange(n)
        chains = settings.chains
        workers = int(getattr(runner, "workers", 1)) if runner is not None else 1
        remote = bool(getattr(runner, "remote", False)) if runner is not None else False
        chunk_post = post if self.post_in_chunk else None
        results: list[dict] = []
        for cs in sorted({s for s in sets if s}):
            idx = np.array([i for i, s in enumerate(sets) if s == cs])
            lf = lap[cs]
            rows = {c: obs[c].to_numpy(np.float64) for c in cs}
            parallel = runner is not None and (
                remote or (workers > 1 and len(idx) >= self.min_cells_per_worker * workers)
            )

            def task_of(part, cs=cs, rows=rows, lf=lf) -> ChunkTask:
                return ChunkTask(
                    scene,
                    prior,
                    cs,
                    part,
                    {c: rows[c][part] for c in cs},
                    lf.mode[part],
                    lf.chol[part],
                    seeds[part],
                    settings,
                    chunk_post,
                )

            if not parallel and run_dir is None:
                got, tc = self.sample_here(task_of(idx), progress)
                t_compile += tc
                results.extend(got)
                continue
            if runner is None:
                raise ValueError("run_dir needs a runner (brushmap.batch.Runner)")
            n_chunks = self.n_chunks(len(idx), parallel, workers)
            parts = np.array_split(idx, n_chunks)
            tasks = [task_of(part) for part in parts]
            sub = None if run_dir is None else run_dir / ("set-" + "+".join(cs))
            man = None
            if manifest is not None:
                man = {
                    **manifest,
                    "channels": list(cs),
                    "n_cells": int(len(idx)),
                    "settings": settings.as_dict(),
                    "chunks": int(n_chunks),
                    "post": None if chunk_post is None else chunk_post.as_dict(),
                }
            got = runner(
                self.chunk,
                tasks,
                run_dir=sub,
                manifest=man,
                report=_ChunkProgress([len(p) for p in parts], progress),
                parallel=parallel,
            )
            t_compile += max(float(r["compile_s"]) for r in got)
            results.extend(got)
        if progress and skipped.any():
            progress(float(skipped.sum()))
        A = _assemble(n, results)
        if "psi" not in A:  # every cell skipped
            A["psi"] = np.full((n, chains, settings.draws, 4), np.nan)
            A["diverging"] = np.zeros((n, chains, settings.draws), dtype=bool)
        if "r_hat" not in A:  # nutpie chunks return draws only
            A["r_hat"], A["ess"] = np.full(n, np.nan), np.full(n, np.nan)
            ok = ~skipped
            A["r_hat"][ok], A["ess"][ok] = cell_diagnostics(A["psi"][ok])
        if "n_divergent" not in A:
            A["n_divergent"] = A["diverging"].sum(axis=(1, 2))
            A["attempts"] = np.where(skipped, 0, 1)
        stats = {k: A.get(f"stat_{k}", np.full(A["diverging"].shape, np.nan)) for k in _STATS}
        wall = time.perf_counter() - t0
        fit = Fit(
            A["psi"], A["diverging"], stats, skipped, sets, self.name, wall, t_compile,
            A.get("t_cell", np.zeros(n)),
        )  # fmt: skip
        fit.r_hat, fit.ess_bulk = A["r_hat"], A["ess"]
        fit.n_divergent, fit.attempts = A["n_divergent"], A["attempts"]
        if chunk_post is not None:
            fit.post = {
                k: v for k, v in A.items() if k.startswith(("sum__", "q__", "pp__")) or k == "z"
            }
            fit.post_spec = chunk_post
        fit.wall_time_s = time.perf_counter() - t_start
        return fit


class BatchedNUTS(_ChainSampler):
    """``nuts`` (default): batched NUTS over cells (:func:`batched_chunk`; module
    docstring, Decision (sampler) and Decision (retries)). Its chunks post-process their
    own draws, up to :data:`BATCH_CELLS` cells each."""

    name = "nuts"
    min_cells_per_worker = MIN_BATCH_CELLS_PER_WORKER
    post_in_chunk = True
    chunk = staticmethod(batched_chunk)

    def n_chunks(self, n_cells: int, parallel: bool, workers: int) -> int:
        n_chunks = -(-n_cells // BATCH_CELLS)
        if parallel:
            n_chunks = max(n_chunks, min(workers, n_cells))
            n_chunks = -(-n_chunks // workers) * workers
        return n_chunks

    def sample_here(self, task: ChunkTask, progress) -> tuple[list[dict], float]:
        track = _ChunkProgress([len(task.index)], progress)
        r = batched_chunk(task, progress=track.one(0))
        return [r], float(r["compile_s"])


class NutpieSampler(_ChainSampler):
    """``nutpie``: nutpie per cell on the PyMC model compiled once (:func:`nuts_chunk`,
    :func:`compiled_model`), a cross-check of the batched NUTS; chunks of
    :data:`CHUNK_CELLS` cells on workers, the caller post-processes."""

    name = "nutpie"
    min_cells_per_worker = MIN_CELLS_PER_WORKER
    post_in_chunk = False
    chunk = staticmethod(nuts_chunk)

    def n_chunks(self, n_cells: int, parallel: bool, workers: int) -> int:
        return max(1, -(-n_cells // CHUNK_CELLS))

    def sample_here(self, task: ChunkTask, progress) -> tuple[list[dict], float]:
        spec, compiled, tc = compiled_model(task.scene, task.prior, task.channels)
        results = []
        for j, i in enumerate(task.index):
            p, d, st, dt = _sample_cells(
                compiled,
                spec,
                task.channels,
                {c: v[[j]] for c, v in task.obs.items()},
                task.mode[[j]],
                task.chol[[j]],
                task.seeds[[j]],
                self.settings,
            )
            results.append(
                {"index": [i], "psi": p, "diverging": d, "t_cell": dt}
                | {f"stat_{k}": v for k, v in st.items()}
            )
            if progress:
                progress(1.0)
        return results, tc


class LaplaceSampler(Sampler):
    """``laplace``: ψ ~ N(mode, Σ) of the vectorised Laplace fit — independent draws, a
    fast approximation for the error-versus-time report, not a replacement for NUTS.
    Always in this process; ``runner``, ``run_dir``, ``manifest`` and ``post`` are not
    used (the caller post-processes)."""

    name = "laplace"
    markov = False
    stat_bytes_per_draw = 1  # the divergence flag (always False)

    def sample(
        self,
        scene: Scene,
        prior: Prior,
        obs: pd.DataFrame,
        sets: list[tuple[str, ...]],
        *,
        runner=None,
        progress: Callable[[float], None] | None = None,
        run_dir=None,
        manifest: dict | None = None,
        post: PostSpec | None = None,
    ) -> Fit:
        settings = self.settings
        t0 = time.perf_counter()
        lap = _laplace_by_set(scene, prior, obs, sets)
        n = len(obs)
        chains, draws = settings.chains, settings.draws
        rng = np.random.default_rng(np.random.SeedSequence([settings.seed, 2]))
        psi = np.full((n, chains, draws, 4), np.nan)
        for cs, lf in lap.items():
            idx = np.array([i for i, s in enumerate(sets) if s == cs])
            sub = LaplaceFit(
                lf.mode[idx], lf.cov[idx], lf.chol[idx], lf.logp[idx], lf.converged[idx]
            )
            psi[idx] = sample_laplace(sub, chains, draws, rng)
        if progress:
            progress(float(n))
        skipped = np.array([len(s) == 0 for s in sets])
        wall = time.perf_counter() - t0
        fit = Fit(
            psi,
            np.zeros((n, chains, draws), dtype=bool),
            {},
            skipped,
            sets,
            self.name,
            wall,
            0.0,
            np.full(n, wall / max(n, 1)),
        )
        fit.n_divergent = np.zeros(n, dtype=np.int64)
        fit.attempts = np.where(skipped, 0, 1)
        return fit


#: name → sampler type: the strings of ``brushmap infer --method`` and ``brushmap.infer``
SAMPLERS: dict[str, type[Sampler]] = {
    c.name: c for c in (BatchedNUTS, NutpieSampler, LaplaceSampler)
}
METHODS = tuple(SAMPLERS)


def sampler_type(method: str) -> type[Sampler]:
    """The sampler registered as ``method`` (ValueError naming the known ones)."""
    try:
        return SAMPLERS[method]
    except (KeyError, TypeError):
        raise ValueError(f"method = {method!r}: expected one of {', '.join(SAMPLERS)}") from None


def _laplace_by_set(scene, prior, obs, sets):
    """One vectorised Laplace fit per channel set (rows of other sets are ignored)."""
    out = {}
    for cs in sorted({s for s in sets if s}):
        out[cs] = fit_laplace(scene, prior, {c: obs[c].to_numpy(np.float64) for c in cs}, cs)
    return out


def fit_cells(
    scene: Scene,
    prior: Prior,
    obs: pd.DataFrame,
    channels: Sequence[str],
    settings: SamplerSettings | None = None,
    *,
    runner=None,
    progress: Callable[[float], None] | None = None,
    run_dir=None,
    manifest: dict | None = None,
    post: PostSpec | None = None,
) -> Fit:
    """Sample the posterior of every row of ``obs`` (columns = channels; NaN = missing)
    with the sampler of ``settings`` (:attr:`SamplerSettings.sampler`).

    Parameters
    ----------
    scene, prior
        Model definition (:func:`brushmap.inference.model.build_model`).
    obs
        Observed features, one row per cell.
    channels
        Likelihood channels to use where a cell has them.
    settings
        :class:`SamplerSettings` (default: batched NUTS, 4 × 1000 + 200, one retry).
    runner
        ``runner(fn, tasks, *, run_dir, manifest, report, parallel) -> results`` with
        attributes ``workers`` and ``remote`` (:class:`brushmap.batch.Runner`, built by
        the CLI): chunks of a large input go to its workers; None samples everything
        in this process.
    progress
        Called with the number of cells (a float: fractions as the iterations of a
        batch advance) finished since the last call; the sum reaches ``len(obs)``.
    run_dir, manifest
        Resumable run folder of the runner and the run's fingerprint (Markov-chain
        samplers).
    post
        A :class:`brushmap.inference.postprocess.PostSpec`: batched NUTS chunks then
        post-process their draws where they ran and return thinned draws
        (``Fit.post``); other samplers ignore it (their caller post-processes).
    """
    settings = SamplerSettings() if settings is None else settings
    sets = channel_sets(obs, channels)
    return settings.sampler.sample(
        scene,
        prior,
        obs,
        sets,
        runner=runner,
        progress=progress,
        run_dir=run_dir,
        manifest=manifest,
        post=post,
    )
