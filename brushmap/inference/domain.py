"""Domain check: do a cell's observed channels lie inside the model's prior predictive?

A posterior is only as good as the model that produced it. When a cell's features
could not have come from the scene (a force a thousand times larger than any the
scene's cells produce, a measured map read with the wrong scene), the sampler still
returns a posterior — tight, converged and meaningless. This module flags such cells
before sampling.

Decision (rule)
---------------
The reference is the scene's **prior predictive**: :data:`N_REFERENCE` draws of the
model parameters from the prior, their features from the same forward map the
likelihood uses (:func:`brushmap.inference.postprocess.predict`) and the scene's
noise model (:func:`brushmap.data.synthetic.noise.add_feature_noise`). Each channel is
transformed to the scale on which it varies: the log for channels whose reference
draws are all positive (forces, amplitudes), the phase wrapped about the reference's
circular mean otherwise. On that scale, per cell and over the channels it has:

* per channel, the two-sided empirical tail probability
  p_c = min(1, 2·min(#{t ≤ x} + 1, #{t ≥ x} + 1) / (N + 1));
* jointly, the tail probability of the squared Mahalanobis distance in the
  reference's mean and covariance, p_J = (#{d²(t) ≥ d²(x)} + 1) / (N + 1), which
  catches combinations of channels that are each plausible but not together.

``domain_tail_prob`` is the smallest of these, and a cell is ``in_domain`` when it is at
least :data:`DOMAIN_ALPHA` (1e-3). Under the model every p is (super-)uniform, so a
cell that the scene did produce is flagged with probability at most
(k + 1)·1e-3 for k channels (0.5 % for the four of ``cervical``): synthetic cells stay
≥ 99 % in domain (tested), while a channel off by a factor of ten on the log scale of
a scene whose prior predictive spans a factor of three is flagged. With N = 20 000
the smallest resolvable p is 5·10⁻⁵, well below the threshold.

Decision (what follows)
-----------------------
Out-of-domain cells are still sampled (their posterior is the model's answer for
those numbers, useful to see *how* the model fails) but flagged: ``in_domain`` is
False in the summary and on the posterior file's ``cell`` coordinate, ``infer`` prints
how many, and the report says so at the top. When no cell with a channel is in
domain the scene does not describe the data at all, and
:func:`brushmap.inference.run.infer_cells` refuses (:class:`OutOfDomainError`, one
line naming the channel, the value and the prior-predictive range) before any
sampling — never a map of confident posteriors of the wrong model. Cells without any
channel (skipped) are not in domain and have ``domain_tail_prob`` NaN.

Decision (what a refusal says): the message names the worst cell's channel and also the
channels that lie outside the prior predictive in *every* cell that has them (with the
other half of their HF component; :func:`channels_outside`) and, when the remaining
channels would put cells in domain, the ``--channels`` that would. Leaving a channel out
is the user's modelling choice, never made silently. Measured on the shared
microrheology map (derived scene, broad prior): the 300 Hz pair is outside in all 16
pixels — the scene's lever drag (beam damping) makes the measured 300 Hz response imply
a negative storage modulus, which no cell produces — and ``qs_force_N`` (read at δ* on
the approach) is jointly inconsistent with the HF channels (measured at the setpoint
indentation, 2–8× deeper, with the scene's one contact area πRδ*); the 1–100 Hz channels
alone are in domain in every pixel under ``broad`` and in none under ``population``.

Draws without a value (NaN: e.g. a prior draw whose approach triggers before the
indentation of ``qs_force_N``) are left out of a channel's reference, and of the joint
reference of every set of channels they belong to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..scene import Scene
from .postprocess import predict, quantities_from_psi
from .priors import Prior, psi_from_z

__all__ = [
    "DOMAIN_ALPHA",
    "N_REFERENCE",
    "DomainCheck",
    "OutOfDomainError",
    "channels_outside",
    "check_domain",
    "prior_predictive_reference",
    "ChannelScreen",
    "screen_channels",
]

#: a cell is in domain when its smallest tail probability is at least this
DOMAIN_ALPHA = 1e-3
#: prior-predictive draws of the reference
N_REFERENCE = 20_000


class OutOfDomainError(ValueError):
    """No cell's channels lie inside the scene's prior predictive (message says which)."""


@dataclass(frozen=True)
class DomainCheck:
    """Per cell: ``tail_prob`` (NaN without channels), ``in_domain``, and ``worst``
    (the channel with the smallest tail probability, or ``"joint"``, or "")."""

    tail_prob: np.ndarray
    in_domain: np.ndarray
    worst: np.ndarray

    @property
    def n_out(self) -> int:
        """Cells with channels that lie outside the domain."""
        return int((~self.in_domain & np.isfinite(self.tail_prob)).sum())


def prior_predictive_reference(
    scene: Scene, prior: Prior, channels, n: int = N_REFERENCE, seed: int = 0
) -> dict[str, np.ndarray]:
    """``n`` prior-predictive draws of ``channels`` (the scene's noise included), drawn
    from a stream of their own (``SeedSequence([seed, 3])``)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 3]))
    q = quantities_from_psi(psi_from_z(prior.sample_z(n, rng)), scene, prior, rng)
    return predict(q, scene, list(channels), rng)


def _wrap(x):
    return np.angle(np.exp(1j * x))


def _identity(x):
    return np.asarray(x, dtype=np.float64)


def _transforms(reference: dict[str, np.ndarray]):
    """Per channel: a function to the analysis scale (a phase about its circular mean,
    the log of a channel whose draws are all positive, else the value itself)."""
    out = {}
    for c, t in reference.items():
        t = np.asarray(t, dtype=np.float64)
        t = t[np.isfinite(t)]
        if c.endswith("_rad"):
            centre = float(np.angle(np.mean(np.exp(1j * t))))
            out[c] = lambda x, c0=centre: _wrap(np.asarray(x, dtype=np.float64) - c0)
        elif np.all(t > 0):
            out[c] = np.log
        else:
            out[c] = _identity
    return out


def check_domain(
    features: pd.DataFrame, reference: dict[str, np.ndarray], alpha: float = DOMAIN_ALPHA
) -> DomainCheck:
    """Domain check of every row of ``features`` against the prior-predictive
    ``reference`` (channel → draws) over the channels the row has (module docstring).

    Vectorised over rows: one pass per channel and one per set of channels present.
    A non-positive value of a log-scale channel is outside (tail probability 0).
    """
    chans = [c for c in reference if c in features.columns]
    n = len(features)
    tr = _transforms({c: reference[c] for c in chans})
    with np.errstate(invalid="ignore", divide="ignore"):
        ref = {c: tr[c](np.asarray(reference[c], dtype=np.float64)) for c in chans}
    p = np.full(n, np.nan)
    worst = np.full(n, "", dtype=object)
    X = np.full((n, len(chans)), np.nan)
    H = np.zeros((n, len(chans)), dtype=bool)
    for j, c in enumerate(chans):
        x = features[c].to_numpy(dtype=np.float64)
        have = np.isfinite(x)
        H[:, j] = have
        with np.errstate(divide="ignore", invalid="ignore"):
            u = tr[c](np.where(have, x, 1.0))
        u = np.where(have, u, np.nan)
        X[:, j] = u
        s = np.sort(ref[c][np.isfinite(ref[c])])
        N = s.size
        below = np.searchsorted(s, u, side="right") + 1.0
        above = N - np.searchsorted(s, u, side="left") + 1.0
        pc = np.minimum(1.0, 2.0 * np.minimum(below, above) / (N + 1.0))
        pc[have & ~np.isfinite(u)] = 0.0  # log of a value ≤ 0: outside
        pc[~have] = np.nan
        better = have & ~(pc >= p)  # NaN p (first channel) or a smaller one
        p = np.where(better, pc, p)
        worst[better] = c
    sets: dict[tuple[int, ...], list[int]] = {}
    for i, row in enumerate(H):
        sets.setdefault(tuple(np.nonzero(row)[0]), []).append(i)
    R = np.stack([ref[c] for c in chans], axis=1) if chans else np.zeros((0, 0))
    for cols, rows in sets.items():
        if len(cols) < 2:
            continue
        cols_ = list(cols)
        rows_ = np.asarray(rows)
        Rs = R[:, cols_]
        Rs = Rs[np.isfinite(Rs).all(axis=1)]
        N = len(Rs)
        mu = Rs.mean(axis=0)
        L = np.linalg.cholesky(np.cov(Rs, rowvar=False))
        d2_ref = np.sort((np.linalg.solve(L, (Rs - mu).T) ** 2).sum(axis=0))
        Xs = X[np.ix_(rows_, cols_)]
        fin = np.isfinite(Xs).all(axis=1)
        d2 = np.full(len(rows_), np.inf)
        if fin.any():
            d2[fin] = (np.linalg.solve(L, (Xs[fin] - mu).T) ** 2).sum(axis=0)
        pj = (N - np.searchsorted(d2_ref, d2, side="left") + 1.0) / (N + 1.0)
        pj[~fin] = 0.0
        better = pj < p[rows_]
        p[rows_[better]] = pj[better]
        worst[rows_[better]] = "joint"
    with np.errstate(invalid="ignore"):
        ok = p >= alpha
    return DomainCheck(p, ok, worst)


def channels_outside(
    features: pd.DataFrame, reference: dict[str, np.ndarray], alpha: float = DOMAIN_ALPHA
) -> tuple[list[str], int]:
    """Channels whose value lies outside the prior predictive (per-channel tail
    probability < ``alpha``) in every cell that has it, with the other half of their HF
    component (amplitude and phase), and the number of cells in domain
    (:func:`check_domain`) on the remaining channels (0 when none remain).

    What :func:`brushmap.inference.run.infer_cells` names when it refuses an input: a
    channel no cell of the scene's model can produce (e.g. a modulation frequency at
    which the scene's cantilever and drag model do not describe the instrument), as
    opposed to cells that are each unusual.
    """
    from ..data.synthetic.noise import amplitude_partner, phase_partner

    chans = [c for c in reference if c in features.columns]
    out = []
    for c in chans:
        d = check_domain(features[[c]], {c: reference[c]}, alpha)
        has = np.isfinite(d.tail_prob)
        if has.any() and not d.in_domain[has].any():
            out.append(c)
    # an HF component is measured as one complex amplitude: its amplitude and phase go
    # together (the phase's noise depends on the amplitude, MODEL.md §7)
    for c in list(out):
        for partner in (amplitude_partner(c), phase_partner(c)):
            if partner in chans and partner not in out:
                out.append(partner)
    out = [c for c in chans if c in out]
    keep = [c for c in chans if c not in out]
    if not out or not keep:
        return out, 0
    d = check_domain(features[keep], {c: reference[c] for c in keep}, alpha)
    return out, int(d.in_domain.sum())


def range_text(reference: dict[str, np.ndarray], channel: str, alpha: float = DOMAIN_ALPHA) -> str:
    """The central 1 − alpha range of a channel's reference draws, as text."""
    lo, hi = np.nanquantile(reference[channel], [alpha / 2, 1 - alpha / 2])
    return f"[{lo:.3g}, {hi:.3g}]"


@dataclass(frozen=True)
class ChannelScreen:
    """What :func:`screen_channels` found: the channels ``kept`` and ``left_out``, the
    cells with channels (``n_cells``) and those in domain on the kept ones
    (``n_in_domain``), and a one-line ``reason`` naming the worst left-out channel's
    value in its first cell against its prior-predictive range ("" when none is out)."""

    kept: tuple[str, ...]
    left_out: tuple[str, ...]
    n_cells: int
    n_in_domain: int
    reason: str


def screen_channels(
    scene: Scene, features: pd.DataFrame, prior: Prior, seed: int = 0
) -> ChannelScreen:
    """The scene's channels that its ``prior``'s predictive cannot produce in any cell.

    Decision (what ``brushmap scene`` does with a measured map, issue 20 §2): a channel
    that lies outside the prior predictive in *every* pixel that has it
    (:func:`channels_outside`, with its HF partner) cannot be described by the scene's
    model under that prior; when the remaining channels put cells in domain, the derived
    scene leaves it out of ``channels`` and says why (its TOML comment and
    ``[measured] left_out_note``, which the reports show). When every channel is out, or
    none, nothing is left out (``infer`` then refuses, or runs, as before). The user
    may put a channel back; ``infer`` then refuses with the same reason.
    """
    from ..fields import lookup

    chans = [c for c in scene.features if c in features.columns]
    if not chans:
        return ChannelScreen((), (), 0, 0, "")
    reference = prior_predictive_reference(scene, prior, chans, seed=seed)
    out, rest_in = channels_outside(features[chans], reference)
    n_cells = int(np.isfinite(features[chans].to_numpy(dtype=np.float64)).any(axis=1).sum())
    keep = tuple(c for c in chans if c not in out)
    if not out or not keep or rest_in == 0:
        return ChannelScreen(tuple(chans), (), n_cells, rest_in, "")
    c = out[0]
    x = features[c].to_numpy(dtype=np.float64)
    i = int(np.flatnonzero(np.isfinite(x))[0])
    unit = lookup(c).unit if lookup(c) else ""
    reason = (
        f"{', '.join(out)} lie outside the {prior.kind} prior predictive in every one of the "
        f"{int(np.isfinite(x).sum())} pixels that have them (pixel {i}: {c} = {x[i]:.3g} "
        f"{unit} against the {1 - DOMAIN_ALPHA:.1%} range {range_text(reference, c)}); "
        f"without them {rest_in} of {n_cells} pixels are in domain"
    )
    return ChannelScreen(keep, tuple(out), n_cells, rest_in, reason)
