"""The classifier's training domain, and whether an input lies in it (MODEL.md §9).

A classifier only knows the channel distribution it was trained on. Applied to cells
outside it, it extrapolates and returns confident nonsense (issue 13: forces of
≈ 2 nN against ≈ 1.7 pN in training gave indices of 1e-21 without a word). So the
model file stores its training domain, and :mod:`brushmap.classify.mapping` writes
``in_domain`` and a NaN ``mapping_index`` wherever a cell falls outside.

Joint rule (Decision, issue 21 §3)
----------------------------------
Forces, amplitudes and phases correlate at 0.90–0.97; a cell whose channels are each
in range but whose combination no cell of either class shows (each channel shuffled
independently across cells, say) is as far outside the training data as a cell with a
force a thousand times too large. So the decision is joint. In the transformed space,
each class c has a mean μ_c and covariance Σ_c (ridge 1e-9 of the diagonal); a cell's
score is s = min_c (x − μ_c)ᵀ Σ_c⁻¹ (x − μ_c) (min: it need resemble one class only),
and its split-conformal p-value is

.. math:: p = \\frac{1 + \\#\\{i : s_i \\ge s\\}}{n + 1}

against the scores s_i of the n training cells, each scored *held out*: under the
class fits of the four fifths of the cells that did not contain it (5-fold
cross-fitting, so every training cell calibrates). A cell is in the domain when every
channel is finite and p ≥ 0.001 (:data:`JOINT_ALPHA`). For exchangeable fresh cells
P(p < α) ≤ α: measured on the cervical scene, 0.10–0.24 % of fresh cells are flagged
and 40–48 % of channel-shuffled cells (``docs/domain.md``,
``benchmarks/bench_domain.py``, against a χ² cut, a k-nearest-neighbour distance and
the box). α = 0.001 rather than 0.002 keeps the false-positive rate below the 0.5 %
target with a 4000-cell training set too (0.002: up to 0.40 %).

The box (below) no longer decides; it names the channel that sent a cell out. A cell
inside the box that the joint rule flags is named by the channel with the largest
conditional z-score under its nearest class, (Σ_c⁻¹(x − μ_c))_j / √(Σ_c⁻¹)_jj: the
channel least like what the others predict. A model file without the joint rule
(written by an older brushmap) is checked by the box alone.

Box (per channel)
-----------------
Per channel, in the *transformed* space the pipeline uses
(:class:`~brushmap.classify.transforms.ChannelTransform`: asinh ≈ log of forces and
amplitudes, centred phases), the training cells give the 0.5 % and 99.5 % quantiles
q₋, q₊ and their width w = q₊ − q₋. A channel is in range when finite and inside

.. math:: [\\,q_- - k\\,w,\\; q_+ + k\\,w\\,], \\qquad k = 0.25.

Why this rule: it names the channel (and the direction) that sent a cell out, which a
user needs in order to act; on forces and amplitudes it is a margin in log space, so
it reads as "a factor of ≈ e^{0.25 w} beyond the training range"; and it is robust
(quantiles, not the extreme training cells). For near-Gaussian channels the bound
sits ≈ 3.9 sd from the centre, so a fresh cell of the training scene falls outside
one channel with probability ≈ 1e-4. Alone, the box does not catch a joint outlier
whose channels are each in range (issue 21: it flagged 0.15 % of channel-shuffled
cells, the rate of fresh ones) — hence the joint rule above.

A constant training channel (w = 0) gets a margin of 1e-6 (1 + |q|): it must match.

Refusals (Decision)
-------------------
Some inputs contradict the model as a whole, and :func:`check_compatible` refuses
them (exit 2 at the CLI) instead of flagging pixels:

* a channel the model needs is missing (:class:`~brushmap.classify.model.MissingChannelsError`);
* the map carries a scene (its ``scene`` attribute: TOML or a built-in name) whose
  protocol or cantilever differs from the model's scene (a key differs by more than
  1e-6 relative): the features measure something else;
* a measured map whose ``qs_force_N`` was read at the end of the approach — the
  trigger setpoint, the same for every curve by construction (MODEL.md §9) — when
  the model uses ``qs_force_N``;
* a measured map whose ``qs_force_N`` was read at an indentation, against a model
  whose scene does not declare the indentation at which measured curves are read
  (``[measured] qs_indentation_m``: a scene for simulated force-clamp cells, such as
  ``cervical``, defines ``qs_force_N`` as the force at t = T of its own protocol),
  or declares another one (more than 1 % apart).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, is_dataclass

import numpy as np

__all__ = [
    "DOMAIN_MARGIN",
    "DOMAIN_QUANTILES",
    "DomainCheck",
    "DomainError",
    "TrainingDomain",
    "check_compatible",
    "JOINT_ALPHA",
    "JointDomain",
    "fit_domain",
    "fit_joint_domain",
]

#: Quantiles of the training cells that span the domain (per channel, transformed space).
DOMAIN_QUANTILES = (0.005, 0.995)
#: Margin beyond the quantiles, in units of their width.
DOMAIN_MARGIN = 0.25


class DomainError(ValueError):
    """The input contradicts the model (protocol, quasi-static reading); names file and key."""


@dataclass(frozen=True)
class TrainingDomain:
    """Per-channel bounds of the training domain (see the module docstring).

    ``lo``/``hi`` are bounds in the transformed space; ``raw_lo``/``raw_hi`` the same
    bounds in the channel's own unit (for messages).
    """

    channels: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    raw_lo: tuple[float, ...]
    raw_hi: tuple[float, ...]
    quantiles: tuple[float, float] = DOMAIN_QUANTILES
    margin: float = DOMAIN_MARGIN

    def to_dict(self) -> dict:
        """JSON-able form (stored in the model file's metadata)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d = {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
        d["rule"] = (
            f"every channel finite and, in the pipeline's transformed space, within "
            f"[q{self.quantiles[0]:g} - {self.margin:g} w, q{self.quantiles[1]:g} + "
            f"{self.margin:g} w] of the training cells (w = the quantiles' width)"
        )
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> TrainingDomain:
        return cls(
            channels=tuple(d["channels"]),
            lo=tuple(float(v) for v in d["lo"]),
            hi=tuple(float(v) for v in d["hi"]),
            raw_lo=tuple(float(v) for v in d["raw_lo"]),
            raw_hi=tuple(float(v) for v in d["raw_hi"]),
            quantiles=(float(d["quantiles"][0]), float(d["quantiles"][1])),
            margin=float(d["margin"]),
        )

    def check(
        self,
        transformed: np.ndarray,
        raw: np.ndarray,
        joint: JointDomain | None = None,
        population: str = "",
    ) -> DomainCheck:
        """Which rows of ``transformed`` (n × channels) are in the domain, and why not.

        ``raw`` is the same rows untransformed (finite-ness and messages). With ``joint``
        (:class:`JointDomain`) the joint rule decides and the box only names the channel
        (module docstring); without it (a model file of an older brushmap) the box decides.
        ``population`` names the training population in messages.
        """
        T = np.asarray(transformed, dtype=np.float64)
        R = np.asarray(raw, dtype=np.float64)
        finite = np.all(np.isfinite(R), axis=1)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        with np.errstate(invalid="ignore"):
            below = finite[:, None] & (T < lo)
            above = finite[:, None] & (T > hi)
        in_box = finite & ~(below | above).any(axis=1)
        per = {}
        for j, c in enumerate(self.channels):
            nb, na = int(below[:, j].sum()), int(above[:, j].sum())
            if nb or na:
                col = R[:, j]
                per[c] = {
                    "below": nb,
                    "above": na,
                    "min": float(np.min(col[below[:, j]])) if nb else None,
                    "max": float(np.max(col[above[:, j]])) if na else None,
                    "raw_lo": self.raw_lo[j],
                    "raw_hi": self.raw_hi[j],
                }
        if joint is None:
            return DomainCheck(in_domain=in_box, finite=finite, channels=per, population=population)
        p = np.full(T.shape[0], np.nan)
        joint_named: dict[str, int] = {}
        if finite.any():
            s, nearest = joint.scores(T[finite])
            p[finite] = joint.p_values(s)
            inside = finite.copy()
            inside[finite] = p[finite] >= joint.alpha
            # cells the box keeps but the joint rule does not: name the channel that breaks
            # the correlations (largest conditional z under the nearest class)
            only = ~inside[finite] & in_box[finite]
            if only.any():
                z = joint.conditional_z(T[finite][only], nearest[only])
                worst = np.argmax(np.abs(z), axis=1)
                for j in np.unique(worst):
                    joint_named[self.channels[j]] = int((worst == j).sum())
        else:
            inside = finite.copy()
        return DomainCheck(
            in_domain=inside,
            finite=finite,
            channels=per,
            p_value=p,
            alpha=joint.alpha,
            joint_channels=joint_named,
            population=population,
        )


@dataclass(frozen=True)
class DomainCheck:
    """Result of :meth:`TrainingDomain.check`: per-row flags and per-channel counts.

    ``p_value`` is the joint rule's conformal p-value per row (None without a joint
    rule); ``joint_channels`` counts, per channel, the rows inside the box that the joint
    rule sends out, by the channel with the largest conditional z.
    """

    in_domain: np.ndarray
    finite: np.ndarray
    channels: dict
    p_value: np.ndarray | None = None
    alpha: float | None = None
    joint_channels: dict = field(default_factory=dict)
    population: str = ""

    @property
    def n(self) -> int:
        return int(self.in_domain.size)

    @property
    def n_missing(self) -> int:
        """Rows with a non-finite channel (no index, not counted as out of domain)."""
        return int((~self.finite).sum())

    @property
    def n_out(self) -> int:
        """Rows with finite channels outside the domain."""
        return int((self.finite & ~self.in_domain).sum())

    def summary(self, noun: str = "cells") -> str:
        """One line: how many are out of the domain and which channel sent them out."""
        if not self.n_out:
            return ""
        parts = []
        for c, d in self.channels.items():
            if d["above"]:
                parts.append(
                    f"{c} above the training range in {d['above']} "
                    f"(up to {d['max']:.4g} against ≤ {d['raw_hi']:.4g})"
                )
            if d["below"]:
                parts.append(
                    f"{c} below it in {d['below']} "
                    f"(down to {d['min']:.4g} against ≥ {d['raw_lo']:.4g})"
                )
        if self.joint_channels:
            named = ", ".join(
                f"{c} in {k}" for c, k in sorted(self.joint_channels.items(), key=lambda t: -t[1])
            )
            parts.append(
                f"{sum(self.joint_channels.values())} with every channel in range but a "
                f"combination unlike either class (conformal p < {self.alpha:g}; the channel "
                f"that breaks the correlations: {named})"
            )
        who = f"all {self.n}" if self.n_out == self.n else f"{self.n_out} of {self.n}"
        pop = f" ({self.population})" if self.population else ""
        return (
            f"{who} {noun} lie outside the classifier's training domain{pop} "
            f"({'; '.join(parts)}): mapping_index is NaN there (in_domain = 0)"
        )


def fit_domain(transform, X, channels: Sequence[str]) -> TrainingDomain:
    """The training domain of ``channels`` from the fitted ``transform`` and training ``X``."""
    raw = X[list(channels)].to_numpy(dtype=np.float64) if hasattr(X, "columns") else np.asarray(X)
    T = transform.transform(X)
    q = np.quantile(T, DOMAIN_QUANTILES, axis=0)
    w = q[1] - q[0]
    pad = np.maximum(DOMAIN_MARGIN * w, 1e-6 * (1.0 + np.abs(q).max(axis=0)))
    lo, hi = q[0] - pad, q[1] + pad
    raw_lo = transform.inverse_transform(lo[None, :])[0]
    raw_hi = transform.inverse_transform(hi[None, :])[0]
    # raw bounds for messages; a phase bound may wrap, so keep the training extremes there
    for j, k in enumerate(transform.kinds_):
        if k == "phase":
            raw_lo[j], raw_hi[j] = float(np.min(raw[:, j])), float(np.max(raw[:, j]))
    return TrainingDomain(
        channels=tuple(channels),
        lo=tuple(float(v) for v in lo),
        hi=tuple(float(v) for v in hi),
        raw_lo=tuple(float(v) for v in raw_lo),
        raw_hi=tuple(float(v) for v in raw_hi),
    )


# --------------------------------------------------------------------------- joint check
#: Conformal p-value below which a cell is outside the joint domain (issue 21 §3).
JOINT_ALPHA = 0.001
#: Folds of the cross-fitted calibration scores (every training cell scored held out).
JOINT_FOLDS = 5
#: Ridge on the per-class covariance, relative to its diagonal (a constant channel).
_RIDGE = 1e-9


def _class_fit(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and precision (inverse covariance, ridge-regularised) of the rows of ``T``."""
    mu = T.mean(axis=0)
    C = np.atleast_2d(np.cov(T, rowvar=False))
    C = C + np.diag(_RIDGE * np.diag(C) + 1e-12)
    return mu, np.linalg.inv(C)


def _mahalanobis2(T: np.ndarray, mu: np.ndarray, P: np.ndarray) -> np.ndarray:
    D = T - mu
    return np.einsum("ni,ij,nj->n", D, P, D)


def fit_joint_domain(
    transformed: np.ndarray,
    y: np.ndarray,
    channels: Sequence[str],
    seed: int = 0,
    folds: int = JOINT_FOLDS,
    alpha: float = JOINT_ALPHA,
) -> JointDomain:
    """The joint domain of the training cells (the module docstring's *Joint rule*).

    Parameters
    ----------
    transformed
        Training cells (n × channels) in the pipeline's transformed space.
    y
        Their classes (0 normal, 1 cancer).
    channels, seed, folds, alpha
        Channel names; seed of the fold split; folds of the cross-fitted calibration;
        the p-value cut.

    Returns
    -------
    JointDomain
        Per-class means and precisions fitted on all cells, and the sorted calibration
        scores: each cell's score under the class fits of the folds that did not see it.
    """
    T = np.asarray(transformed, dtype=np.float64)
    y = np.asarray(y).astype(np.int64)
    classes = np.unique(y)
    rng = np.random.default_rng(seed)
    fold = rng.permutation(np.arange(T.shape[0]) % folds)
    cal = np.empty(T.shape[0])
    for k in range(folds):
        test = fold == k
        fits = [_class_fit(T[(~test) & (y == c)]) for c in classes]
        cal[test] = np.min([_mahalanobis2(T[test], mu, P) for mu, P in fits], axis=0)
    fits = [_class_fit(T[y == c]) for c in classes]
    return JointDomain(
        channels=tuple(channels),
        means=tuple(tuple(float(v) for v in mu) for mu, _ in fits),
        precisions=tuple(tuple(tuple(float(v) for v in row) for row in P) for _, P in fits),
        calibration=tuple(float(v) for v in np.sort(cal)),
        alpha=float(alpha),
    )


@dataclass(frozen=True)
class JointDomain:
    """Per-class Mahalanobis distance with split-conformal p-values (module docstring).

    ``means[c]`` and ``precisions[c]`` are class c's mean and inverse covariance in the
    transformed space; ``calibration`` the sorted held-out scores of the training cells.
    """

    channels: tuple[str, ...]
    means: tuple[tuple[float, ...], ...]
    precisions: tuple[tuple[tuple[float, ...], ...], ...]
    calibration: tuple[float, ...]
    alpha: float = JOINT_ALPHA

    def to_dict(self) -> dict:
        return {
            "channels": list(self.channels),
            "means": [list(m) for m in self.means],
            "precisions": [[list(r) for r in P] for P in self.precisions],
            "calibration": [float(f"{v:.7g}") for v in self.calibration],
            "alpha": self.alpha,
            "rule": (
                "conformal p-value of min over classes of the Mahalanobis distance (per-class "
                f"mean and covariance, transformed space) against {len(self.calibration)} "
                f"held-out training cells (5-fold cross-fitted); out when p < {self.alpha:g}"
            ),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> JointDomain:
        return cls(
            channels=tuple(d["channels"]),
            means=tuple(tuple(float(v) for v in m) for m in d["means"]),
            precisions=tuple(tuple(tuple(float(v) for v in r) for r in P) for P in d["precisions"]),
            calibration=tuple(float(v) for v in d["calibration"]),
            alpha=float(d["alpha"]),
        )

    def scores(self, transformed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Min over classes of the squared Mahalanobis distance, and the nearest class."""
        T = np.asarray(transformed, dtype=np.float64)
        d2 = np.stack(
            [
                _mahalanobis2(T, np.asarray(mu), np.asarray(P))
                for mu, P in zip(self.means, self.precisions, strict=True)
            ]
        )
        return d2.min(axis=0), d2.argmin(axis=0)

    def p_values(self, scores: np.ndarray) -> np.ndarray:
        """Conformal p-value (1 + #{calibration ≥ s}) / (n + 1); NaN where s is NaN.

        Beyond the largest calibration score s_max the count is 0 and the p-value would
        stop at 1/(n + 1) — above α for a training set of fewer than 1/α − 1 cells, which
        would make the rule vacuous. Decision: there the p-value continues with the shape
        of the χ² tail of the channel count d, p = sf_d(s)/sf_d(s_max)/(n + 1) (equal at
        s_max, decreasing beyond it), so a cell far outside every training cell is flagged
        whatever n. For n ≥ 1/α it changes no decision (1/(n + 1) < α already).
        """
        from scipy.stats import chi2

        cal = np.asarray(self.calibration)
        s = np.asarray(scores, dtype=np.float64)
        fin = np.isfinite(s)
        ge = cal.size - np.searchsorted(cal, np.where(fin, s, 0.0), side="left")
        p = np.where(fin, (1.0 + ge) / (cal.size + 1.0), np.nan)
        beyond = fin & (s > cal[-1])
        if beyond.any():
            d = len(self.channels)
            tail = np.exp(chi2.logsf(s[beyond], d) - chi2.logsf(cal[-1], d))
            p[beyond] = tail / (cal.size + 1.0)
        return p

    def conditional_z(self, transformed: np.ndarray, nearest: np.ndarray) -> np.ndarray:
        """Per channel, (x_j − E[x_j | the others]) / sd(x_j | the others) under the nearest
        class's Gaussian: (P(x − μ))_j / √P_jj. Names the channel that breaks the
        correlations."""
        T = np.asarray(transformed, dtype=np.float64)
        out = np.empty_like(T)
        for c, (mu, P) in enumerate(zip(self.means, self.precisions, strict=True)):
            sel = nearest == c
            P = np.asarray(P)
            out[sel] = ((T[sel] - np.asarray(mu)) @ P) / np.sqrt(np.diag(P))
        return out


# --------------------------------------------------------------------------- refusals
_REL = 1e-6


def _scene_of(text: str, src: str):
    """The scene in a map's ``scene`` attribute (TOML or a built-in name), or None."""
    from ..scene import BUILTIN_SCENES, load_scene, scene_from_dict

    text = str(text).strip()
    if text in BUILTIN_SCENES:
        return load_scene(text)
    try:
        return scene_from_dict(tomllib.loads(text), f"{src} (scene attribute)")
    except (tomllib.TOMLDecodeError, ValueError, TypeError):
        return None


def _differences(a, b, prefix: str) -> list[str]:
    """Keys of the dataclasses ``a`` and ``b`` that differ, as ``prefix.key = value (model: …)``.

    Numbers compare to 1e-6 relative; tuples element by element; nested dataclasses (a
    measured protocol's segments) key by key, named ``prefix.key[i].subkey`` (issue 20 §5:
    a tuple of segments used to reach :func:`math.isclose` and raise a ``TypeError``).
    """
    out = []
    for f in fields(a):
        out += _value_differences(getattr(a, f.name), getattr(b, f.name), f"{prefix}.{f.name}")
    return out


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _value_differences(va, vb, name: str) -> list[str]:
    if _is_number(va) and _is_number(vb):
        if va == vb or math.isclose(va, vb, rel_tol=_REL, abs_tol=0.0):
            return []
        return [f"{name} = {va!r} (model: {vb!r})"]
    if is_dataclass(va) and is_dataclass(vb) and type(va) is type(vb):
        return _differences(va, vb, name)
    if isinstance(va, tuple) and isinstance(vb, tuple) and len(va) == len(vb):
        if all(_is_number(x) and _is_number(y) for x, y in zip(va, vb, strict=True)):
            if all(math.isclose(x, y, rel_tol=_REL) for x, y in zip(va, vb, strict=True)):
                return []
            return [f"{name} = {list(va)!r} (model: {list(vb)!r})"]
        out = []
        for i, (x, y) in enumerate(zip(va, vb, strict=True)):
            out += _value_differences(x, y, f"{name}[{i}]")
        return out
    if va != vb:
        return [f"{name} = {_short(va)} (model: {_short(vb)})"]
    return []


def _short(v) -> str:
    """A value for a one-line message: segments by their types, long reprs cut."""
    if isinstance(v, tuple) and v and all(hasattr(x, "type") for x in v):
        return f"{len(v)} segment(s): {', '.join(str(x.type) for x in v)}"
    if isinstance(v, tuple) and not v:
        return "none"
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "…"


_INDENT = re.compile(r"indentation\s+([-+0-9.eE]+)\s*m")


def check_compatible(
    model_scene, channels: Sequence[str], attrs: Mapping, variables: Sequence[str], src: str
) -> list[str]:
    """Refuse an input that contradicts the model (module docstring); return notes.

    Parameters
    ----------
    model_scene : Scene or None
        The scene the model was trained on (None: nothing to compare).
    channels
        The model's channels.
    attrs
        Global attributes of the map (a table has none).
    variables
        Names of the map's variables.
    src
        Input file, for the messages.

    Returns
    -------
    list of str
        Notes to print (checks that could not be made).

    Raises
    ------
    DomainError
        Naming the file and the key that contradicts the model.
    """
    notes: list[str] = []
    if model_scene is None:
        return ["the model carries no scene: the map's protocol is not compared"]
    if "scene" in attrs:
        sc = _scene_of(attrs["scene"], src)
        if sc is None:
            notes.append(f"{src}: its 'scene' attribute is not a readable scene; not compared")
        else:
            diff = _differences(sc.protocol, model_scene.protocol, "protocol")
            diff += _differences(sc.cantilever, model_scene.cantilever, "cantilever")
            if diff:
                raise DomainError(
                    f"{src}: its scene contradicts the model's scene {model_scene.name!r}: "
                    f"{'; '.join(diff[:3])} — the features measure something else; train on "
                    "the map's scene"
                )
    ref = attrs.get("qs_force_reference")
    measured_qs = "qs_force_N" in channels and (
        ref is not None or (attrs.get("kind") == "measured" and "qs_indentation_m" in variables)
    )
    if measured_qs:
        ref_s = str(ref or "")
        want = getattr(getattr(model_scene, "measured", None), "qs_indentation_m", None)
        if "end of approach" in ref_s or "setpoint" in ref_s:
            raise DomainError(
                f"{src}: qs_force_N was read at the end of the approach, the instrument's "
                "trigger setpoint (the same for every curve, MODEL.md §9); read the file with "
                "scene=SCENE.toml or qs_indentation_m"
            )
        m = _INDENT.search(ref_s)
        got = float(m.group(1)) if m else None
        if want is None:
            at = f" at an indentation of {got:.3g} m" if got is not None else ""
            raise DomainError(
                f"{src}: qs_force_N of this measured map was read{at}, but the model's scene "
                f"{model_scene.name!r} ({model_scene.protocol.kind} protocol) does not declare "
                "[measured] qs_indentation_m; train on a scene that describes this measurement"
            )
        if got is not None and not math.isclose(got, want, rel_tol=0.01):
            raise DomainError(
                f"{src}: qs_force_N was read at an indentation of {got:.3g} m; the model's "
                f"scene {model_scene.name!r} reads measured curves at {want:.3g} m "
                "([measured] qs_indentation_m)"
            )
    return notes
