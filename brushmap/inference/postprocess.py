"""Per-chunk post-processing of posterior draws: quantities, summary, thinned arrays.

What a worker does with its cells' draws before sending anything back
(:func:`posterior_chunk`): the raw parameters and derived quantities of every
draw (:func:`quantities_from_psi`), the summary columns of every quantity
(mean, sd, HDI, contraction against the prior; class probabilities), then the
``thin``-ned float32 arrays that go into the posterior file, with the
posterior predictive draws of the thinned draws. Only these travel, so the
main process never holds the full draws of a map, and the post-processing runs
on every worker in parallel with the others' sampling.

Random numbers (the exact conditional draws of C, k_b, l_b and the class given
z, and the predictive noise) come from the counter-based stream of each chain
(:class:`brushmap.inference.nuts.ChainStreams`, phases :data:`PHASE_QUANTITIES`
and :data:`PHASE_PREDICTIVE`), keyed by (seed, cell index, chain): a cell's
summary and file entries do not depend on the chunking, the number of
workers or the scheduler.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.synthetic.noise import add_feature_noise, with_partners
from ..forward.segmented_steady import SegmentedSetup, reaches_indentation
from ..scene import Scene
from .nuts import ChainStreams
from .posterior import QUANTITIES, prior_spread, quantity_columns, scene_derived_quantities
from .priors import Prior, class_log_prob, raw_from_z, z_from_psi
from .steady_pt import steady_constants, steady_features

__all__ = [
    "PHASE_PREDICTIVE",
    "PHASE_QUANTITIES",
    "PostSpec",
    "StreamGenerator",
    "posterior_chunk",
    "predict",
    "quantities_from_psi",
]

PHASE_QUANTITIES = 5
PHASE_PREDICTIVE = 6
#: cells per block inside a chunk (bounds the memory of the full draws)
BLOCK_CELLS = 256


class StreamGenerator:
    """The part of :class:`numpy.random.Generator` that the quantity and noise code
    uses (``random``, ``standard_normal``), drawn from per-chain streams.

    Arrays of shape (cells, chains, …) get row i·chains + c of ``streams`` for
    element (i, c, …); every call uses the next counter, so a sequence of calls
    is reproducible for each chain on its own.
    """

    def __init__(self, streams: ChainStreams, phase: int) -> None:
        self.streams = streams
        self.phase = phase
        self.calls = 0
        self.rows = np.arange(len(streams.keys))

    def _take(self, size: tuple[int, ...], normal: bool) -> np.ndarray:
        size = tuple(int(s) for s in size)
        if len(size) < 2 or size[0] * size[1] != len(self.rows):
            raise ValueError(f"StreamGenerator: size {size} does not start with (cells, chains)")
        n = int(np.prod(size[2:], dtype=np.int64))
        draw = self.streams.normal if normal else self.streams.uniform
        out = draw(self.rows, self.phase, self.calls, 0, n)
        self.calls += 1
        return out.reshape(size)

    def random(self, size) -> np.ndarray:
        return self._take(size, normal=False)

    def standard_normal(self, size) -> np.ndarray:
        return self._take(size, normal=True)


def quantities_from_psi(
    psi: np.ndarray, scene: Scene, prior: Prior, rng, z: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Raw parameters and derived quantities from sampler coordinates ψ (last axis 4).

    Also returns ``z`` (model parameters) and ``class_index`` (class drawn per
    draw). ``rng``: a NumPy Generator or a :class:`StreamGenerator`; ``z``: z(ψ) if
    the caller has it. Draws with a non-finite ψ (skipped cells) give NaN.
    """
    psi = np.asarray(psi, dtype=np.float64)
    bad = ~np.isfinite(psi).all(axis=-1)
    if z is None:
        with np.errstate(all="ignore"):
            z = z_from_psi(np.where(bad[..., None], 0.0, psi))[0]
    raw = raw_from_z(z, prior, rng)
    cls = raw.pop("class_index")
    der = scene_derived_quantities(raw, scene)
    out = {**raw, **der}
    if bad.any():
        for k in out:
            out[k] = np.where(bad, np.nan, out[k])
        z = np.where(bad[..., None], np.nan, z)
    out["z"] = z
    out["class_index"] = cls
    return out


def predict(q: dict[str, np.ndarray], scene: Scene, channels, rng) -> dict[str, np.ndarray]:
    """Posterior (or prior) predictive features with the scene's noise, from quantities.

    For a measured (segmented) protocol, ``qs_force_N`` is NaN in a draw whose approach
    stops at the trigger before the indentation δ* (the instrument would read nothing
    there: :func:`brushmap.forward.segmented_steady.reaches_indentation`); the
    likelihood's closed form continues past the trigger, which matters only where the
    observed force is within noise of the setpoint (never for a curve that reached δ*).
    """
    c = steady_constants(scene)
    f = steady_features(
        q["effective_brush_modulus_Pa"],
        q["brush_length_m"],
        q["e0_Pa"],
        q["e1_Pa"],
        q["alpha_per_s"],
        c,
        names=with_partners(channels),
    )
    if isinstance(c, SegmentedSetup) and "qs_force_N" in f:
        F = f["qs_force_N"]
        f["qs_force_N"] = np.where(reaches_indentation(F, c), F, np.nan)
    noisy = add_feature_noise(f, scene.noise, rng)
    return {k: noisy[k] for k in channels}


@dataclass(frozen=True)
class PostSpec:
    """What a chunk computes from its draws.

    ``thin`` (keep every k-th draw in the file), ``hdi_prob``, ``spread`` (from
    :func:`prior_spread` of the prior draws, one entry per reported quantity, in
    order: the quantities of :func:`brushmap.inference.posterior.quantity_names`),
    ``predict_channels`` (features of the posterior predictive), ``seed`` (the run's
    seed: names the streams).
    """

    thin: int
    hdi_prob: float
    spread: tuple[tuple[str, bool, float], ...]
    predict_channels: tuple[str, ...]
    seed: int

    @property
    def quantities(self) -> tuple[str, ...]:
        """The reported quantities, in order."""
        return tuple(k for k, _, _ in self.spread)

    @classmethod
    def make(cls, thin, hdi_prob, prior_draws, predict_channels, seed, quantities=None) -> PostSpec:
        """``quantities``: the scene's (:func:`~brushmap.inference.posterior.quantity_names`;
        default :data:`~brushmap.inference.posterior.QUANTITIES`)."""
        quantities = QUANTITIES if quantities is None else quantities
        sp = prior_spread({k: prior_draws[k] for k in quantities})
        return cls(
            int(thin),
            float(hdi_prob),
            tuple((k, u, v) for k, (u, v) in sp.items()),
            tuple(predict_channels),
            int(seed),
        )

    def as_dict(self) -> dict:
        return {
            "thin": self.thin,
            "hdi_prob": self.hdi_prob,
            "spread": [list(s) for s in self.spread],
            "predict_channels": list(self.predict_channels),
            "seed": self.seed,
        }

    @classmethod
    def from_dict(cls, d: dict) -> PostSpec:
        return cls(
            int(d["thin"]),
            float(d["hdi_prob"]),
            tuple((str(k), bool(u), float(v)) for k, u, v in d["spread"]),
            tuple(d["predict_channels"]),
            int(d["seed"]),
        )


def _summary_block(q: dict, spec: PostSpec, prior: Prior) -> dict[str, np.ndarray]:
    spread = {k: (u, v) for k, u, v in spec.spread}
    cols = quantity_columns({k: q[k] for k in spec.quantities}, spread, spec.hdi_prob)
    if prior.n_components > 1:
        lp = class_log_prob(q["z"], prior)
        for k, lab in enumerate(prior.labels):
            cols[f"p_class_{lab}"] = np.exp(lp[..., k]).reshape(len(lp), -1).mean(axis=1)
    return cols


def posterior_chunk(
    psi: np.ndarray,
    cell_index: np.ndarray,
    scene: Scene,
    prior: Prior,
    spec: PostSpec,
    z: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Summary columns and thinned file arrays of m cells' draws ψ (m, chains, draws, 4)
    (``z``: z(ψ) of the same shape, if the caller has it).

    Returns a flat dict (what a run folder stores): ``sum__<column>`` (m,),
    ``q__<quantity>`` (m, chains, kept) float32, ``z`` and ``psi``
    (m, chains, kept, 4) float32 and ``pp__<feature>`` (m, chains, kept)
    float32 (every ``thin``-th draw). Cells whose ψ is not finite (skipped)
    give NaN.
    """
    m, chains = psi.shape[:2]
    sl = slice(None, None, spec.thin)
    out: dict[str, np.ndarray] = {}
    parts: list[dict] = []
    for a in range(0, max(m, 1), BLOCK_CELLS):
        b = min(a + BLOCK_CELLS, m)
        if b <= a:
            break
        idx = np.asarray(cell_index[a:b])
        gen_q = StreamGenerator(ChainStreams.from_seed(spec.seed, idx, chains), PHASE_QUANTITIES)
        q = quantities_from_psi(psi[a:b], scene, prior, gen_q, None if z is None else z[a:b])
        res = {f"sum__{k}": v for k, v in _summary_block(q, spec, prior).items()}
        for k in spec.quantities:
            res[f"q__{k}"] = q[k][:, :, sl].astype(np.float32)
        res["z"] = q["z"][:, :, sl].astype(np.float32)
        res["psi"] = psi[a:b, :, sl].astype(np.float32)
        if spec.predict_channels:
            gen_p = StreamGenerator(
                ChainStreams.from_seed(spec.seed, idx, chains), PHASE_PREDICTIVE
            )
            qt = {k: q[k][:, :, sl] for k in spec.quantities}
            with np.errstate(all="ignore"):  # NaN rows (skipped cells) stay NaN
                pred = predict(qt, scene, spec.predict_channels, gen_p)
            for c in spec.predict_channels:
                res[f"pp__{c}"] = pred[c].astype(np.float32)
        parts.append(res)
    if not parts:
        return out
    for k in parts[0]:
        out[k] = np.concatenate([p[k] for p in parts], axis=0)
    return out
