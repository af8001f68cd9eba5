"""The classifier behind the mapping index: training, model selection, safe saving.

The mapping index of a cell is the calibrated probability that it is cancerous
given its multi-channel features. The model is a scikit-learn
:class:`~sklearn.pipeline.Pipeline`:

``ChannelTransform`` (channel selection; asinh ≈ log of forces and amplitudes,
centred phases; :mod:`brushmap.classify.transforms`) →
``CalibratedClassifierCV`` (probability calibration by cross-validation) around
one of the candidate classifiers below, chosen by cross-validated log loss:

* ``logistic-quadratic``: standardise, all degree-2 monomials, standardise,
  L2 logistic regression. On log features with log-normal cell variability the
  class-conditional densities are close to Gaussian, so the log likelihood
  ratio is close to quadratic — this model can represent it.
* ``logistic-linear``: the same without the quadratic terms.
* ``hist-gradient-boosting``: histogram gradient-boosted trees with early stopping
  (no assumption on the shape of the likelihood ratio).

Selection is by the out-of-fold log loss (a proper scoring rule, so it rewards
both ranking and calibration): every candidate's out-of-fold probabilities come
from :func:`sklearn.model_selection.cross_val_predict` on one stratified K-fold
split, pooled over the folds; the reported ROC AUC, Brier score and expected
calibration error (:func:`~brushmap.classify.metrics.expected_calibration_error`)
are those of the chosen candidate's pooled out-of-fold probabilities (pooled rather
than averaged per fold: the ECE of a fold of 2000 cells is biased upward by its
sampling noise). The chosen candidate is then refitted on all training cells.

The training domain (:mod:`brushmap.classify.domain`: per-channel bounds in the
pipeline's transformed space) is stored with the model; classifying flags cells
outside it (``in_domain = 0``) instead of extrapolating.

Saving uses ``skops`` (no pickle: loading runs no code from the file) and accepts
only the types this module builds; the file also carries the scene (TOML),
channels, seed, versions and cross-validated scores it was trained with.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..data.output.io import atomic_path
from .metrics import classification_metrics

__all__ = [
    "CANDIDATES",
    "POSITIVE_LABEL",
    "ClassifierModel",
    "MissingChannelsError",
    "ModelError",
    "TrainSettings",
    "candidates",
    "load_model",
    "make_candidate",
    "register_candidate",
    "train_classifier",
    "truth_from_table",
    "unregister_candidate",
]

#: Candidate classifiers (see the module docstring).
CANDIDATES = ("logistic-quadratic", "logistic-linear", "hist-gradient-boosting")
#: Label of the positive class (mapping index = P(label == POSITIVE_LABEL)).
POSITIVE_LABEL = "cancer"
NEGATIVE_LABEL = "normal"
MODEL_FORMAT = "brushmap-classifier"
#: Version 2: the training domain (``meta["domain"]``) and ``predict_proba`` of shape (n, 2).
MODEL_FORMAT_VERSION = 2


class ModelError(ValueError):
    """A model file cannot be used; the message names it."""


class MissingChannelsError(ValueError):
    """The input lacks channels the model was trained on; the message names them."""


@dataclass(frozen=True)
class TrainSettings:
    """How :func:`train_classifier` fits and selects.

    Parameters
    ----------
    candidates : tuple of str
        Classifiers to compare (names from :data:`CANDIDATES`).
    cv_folds : int
        Folds of the outer (selection and scoring) stratified cross-validation.
    calibration : {"sigmoid", "isotonic"}
        Calibration map of ``CalibratedClassifierCV``. Sigmoid (Platt) is
        strictly monotone, so it never ties scores and leaves the ranking (AUC)
        of each base model intact; isotonic is step-wise.
    calibration_folds : int
        Folds of the inner cross-validation of the calibration.
    seed : int
        Seed of the fold splits and of the randomised estimators.
    """

    candidates: tuple[str, ...] = ("logistic-quadratic", "hist-gradient-boosting")
    cv_folds: int = 5
    calibration: str = "sigmoid"
    calibration_folds: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        bad = [c for c in self.candidates if c not in _CANDIDATE_FACTORIES]
        if bad or not self.candidates:
            raise ValueError(
                f"candidates = {self.candidates!r}; choose from {', '.join(candidates())}"
            )
        if self.calibration not in ("sigmoid", "isotonic"):
            raise ValueError(f"calibration = {self.calibration!r}; expected sigmoid or isotonic")
        if self.cv_folds < 2 or self.calibration_folds < 2:
            raise ValueError("cv_folds and calibration_folds must be ≥ 2")


def _logistic_quadratic(seed: int):
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import PolynomialFeatures, StandardScaler

    return Pipeline(
        [
            ("scale", StandardScaler()),
            ("quadratic", PolynomialFeatures(degree=2, include_bias=False)),
            ("scale_quadratic", StandardScaler()),
            ("logistic", LogisticRegression(C=1.0, solver="newton-cholesky", max_iter=200)),
        ]
    )


def _logistic_linear(seed: int):
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    return Pipeline(
        [
            ("scale", StandardScaler()),
            ("logistic", LogisticRegression(C=1.0, solver="newton-cholesky", max_iter=200)),
        ]
    )


def _hist_gradient_boosting(seed: int):
    from sklearn.ensemble import HistGradientBoostingClassifier

    return HistGradientBoostingClassifier(
        learning_rate=0.1,
        max_iter=200,
        max_leaf_nodes=15,
        min_samples_leaf=40,
        l2_regularization=1.0,
        early_stopping=True,
        validation_fraction=0.15,
        n_iter_no_change=25,
        random_state=seed,
    )


#: The candidate registry: name → ``factory(seed)`` of the unfitted base classifier (a
#: scikit-learn classifier with ``predict_proba``); the built-ins are :data:`CANDIDATES`.
_CANDIDATE_FACTORIES: dict[str, Callable[[int], Any]] = {
    "logistic-quadratic": _logistic_quadratic,
    "logistic-linear": _logistic_linear,
    "hist-gradient-boosting": _hist_gradient_boosting,
}


def register_candidate(name: str, factory: Callable[[int], Any]) -> None:
    """Add a candidate classifier that :class:`TrainSettings` may name (docs/howto_classifier.md).

    Parameters
    ----------
    name : str
        The candidate's name (``TrainSettings(candidates=...)``, the model's ``method``).
    factory : callable
        ``factory(seed)`` returns the unfitted scikit-learn classifier (``fit``,
        ``predict_proba``); ``seed`` seeds its randomness. It is wrapped in the channel
        transform and the probability calibration as the built-ins are
        (:func:`make_candidate`), and its types join the ones a model file may hold.

    Raises
    ------
    ValueError
        If ``name`` is taken or ``factory`` is not callable.
    """
    if name in _CANDIDATE_FACTORIES:
        raise ValueError(f"classifier candidate {name!r} is already registered")
    if not callable(factory):
        raise ValueError(f"classifier candidate {name!r}: factory must be callable")
    _CANDIDATE_FACTORIES[name] = factory
    _allowed_types.cache_clear()


def unregister_candidate(name: str) -> None:
    """Remove a candidate added by :func:`register_candidate`.

    Raises
    ------
    ValueError
        If ``name`` is a built-in (:data:`CANDIDATES`) or not registered.
    """
    if name in CANDIDATES or name not in _CANDIDATE_FACTORIES:
        raise ValueError(
            f"classifier candidate {name!r}: not a registered added candidate "
            f"(added: {', '.join(c for c in _CANDIDATE_FACTORIES if c not in CANDIDATES)})"
        )
    del _CANDIDATE_FACTORIES[name]
    _allowed_types.cache_clear()


def candidates() -> tuple[str, ...]:
    """Names of every registered candidate: :data:`CANDIDATES`, then those registered."""
    return tuple(_CANDIDATE_FACTORIES)


def _base_estimator(name: str, seed: int):
    factory = _CANDIDATE_FACTORIES.get(name)
    if factory is None:
        raise ValueError(f"unknown classifier {name!r}; choose from {', '.join(candidates())}")
    return factory(seed)


def make_candidate(
    name: str,
    channels: Sequence[str],
    floors: Sequence[float] | None = None,
    *,
    calibration: str = "sigmoid",
    calibration_folds: int = 3,
    seed: int = 0,
):
    """The unfitted Pipeline of candidate ``name`` on ``channels``.

    Parameters
    ----------
    name
        One of :data:`CANDIDATES`.
    channels
        Feature columns, in order.
    floors
        Absolute noise floor per channel (asinh scale of magnitudes).
    calibration, calibration_folds
        Calibration map and its inner folds.
    seed
        Seed of the inner folds and of randomised estimators.
    """
    from sklearn.calibration import CalibratedClassifierCV
    from sklearn.model_selection import StratifiedKFold
    from sklearn.pipeline import Pipeline

    from .transforms import ChannelTransform

    cal = CalibratedClassifierCV(
        _base_estimator(name, seed),
        method=calibration,
        cv=StratifiedKFold(calibration_folds, shuffle=True, random_state=seed),
    )
    return Pipeline(
        [
            (
                "channels",
                ChannelTransform(
                    tuple(channels), None if floors is None else tuple(float(f) for f in floors)
                ),
            ),
            ("classifier", cal),
        ]
    )


def truth_from_table(table: pd.DataFrame, src: str = "<table>") -> np.ndarray:
    """Class of every row as 0/1 (1 = cancer) from ``is_cancer`` or ``label``.

    Raises
    ------
    ValueError
        Neither column, or labels other than ``normal``/``cancer``.
    """
    if "is_cancer" in table.columns:
        v = pd.to_numeric(table["is_cancer"], errors="coerce").to_numpy()
        bad = ~np.isin(v, [0, 1])
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{src}: column 'is_cancer', row {i}: {v[i]!r} is not 0 or 1")
        return v.astype(np.int64)
    if "label" in table.columns:
        lab = table["label"].astype(str).to_numpy()
        bad = ~np.isin(lab, [POSITIVE_LABEL, NEGATIVE_LABEL])
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(
                f"{src}: column 'label', row {i}: {lab[i]!r}; expected "
                f"{NEGATIVE_LABEL!r} or {POSITIVE_LABEL!r}"
            )
        return (lab == POSITIVE_LABEL).astype(np.int64)
    raise ValueError(f"{src}: no truth column; expected 'label' (normal/cancer) or 'is_cancer'")


def _versions() -> dict[str, str]:
    import scipy
    import sklearn
    import skops

    from .._version import __version__

    return {
        "brushmap": __version__,
        "scikit-learn": sklearn.__version__,
        "skops": skops.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "pandas": pd.__version__,
    }


@dataclass(frozen=True)
class ClassifierModel:
    """A fitted mapping-index model and what it was trained with.

    Attributes
    ----------
    pipeline
        Fitted scikit-learn Pipeline (input: a DataFrame with the channel columns).
    channels
        Feature columns the pipeline reads, in order.
    method
        Name of the chosen candidate classifier.
    meta
        JSON-able metadata: ``scene`` (name), ``scene_toml``, ``seed``, ``n_train``,
        ``settings``, ``versions``, ``cv`` (scores of every candidate), ``metrics``
        (the chosen candidate's cross-validated scores), ``train_time_s``.
    """

    pipeline: Any
    channels: tuple[str, ...]
    method: str
    meta: dict[str, Any] = field(default_factory=dict)

    def check_channels(self, available: Iterable[str], src: str = "<input>") -> None:
        """Raise :class:`MissingChannelsError` naming every channel the input lacks."""
        have = set(available)
        missing = [c for c in self.channels if c not in have]
        if missing:
            raise MissingChannelsError(
                f"{src}: lacks channel(s) {', '.join(missing)} that the model was trained on "
                f"(model channels: {', '.join(self.channels)}); train a model on the channels "
                "the input has with `brushmap train --channels …`"
            )

    @property
    def domain(self):
        """The :class:`~brushmap.classify.domain.TrainingDomain` stored with the model."""
        from .domain import TrainingDomain

        return TrainingDomain.from_dict(self.meta["domain"])

    @property
    def joint_domain(self):
        """The :class:`~brushmap.classify.domain.JointDomain` stored with the model, or None
        (a model file written before the joint rule: the box alone decides)."""
        from .domain import JointDomain

        d = self.meta.get("joint_domain")
        return None if d is None else JointDomain.from_dict(d)

    @property
    def scene(self):
        """The scene the model was trained on (from ``meta["scene_toml"]``), or None."""
        text = self.meta.get("scene_toml")
        if not text:
            return None
        import tomllib

        from ..scene import scene_from_dict

        return scene_from_dict(tomllib.loads(text), "model scene")

    def channel_matrix(self, table: pd.DataFrame, src: str = "<input>") -> np.ndarray:
        """The model's channels of ``table`` as a float array (n, channels)."""
        self.check_channels(table.columns, src)
        try:
            A = table[list(self.channels)].apply(pd.to_numeric, errors="coerce")
        except (TypeError, ValueError) as e:
            raise ValueError(f"{src}: channel columns are not numeric ({e})") from None
        return A.to_numpy(dtype=np.float64)

    def check_domain(self, table: pd.DataFrame, src: str = "<input>"):
        """:class:`~brushmap.classify.domain.DomainCheck` of every row of ``table``."""
        A = self.channel_matrix(table, src)
        T = np.full_like(A, np.nan)
        ok = np.all(np.isfinite(A), axis=1)
        if ok.any():
            T[ok] = self.pipeline.named_steps["channels"].transform(
                pd.DataFrame(A[ok], columns=list(self.channels))
            )
        return self.domain.check(T, A, self.joint_domain, str(self.meta.get("training_data", "")))

    @property
    def classes_(self) -> np.ndarray:
        """Class order of :meth:`predict_proba`'s columns: 0 = normal, 1 = cancer."""
        return np.array([0, 1])

    def predict_proba(self, table: pd.DataFrame, src: str = "<input>") -> np.ndarray:
        """P(normal | features), P(cancer | features) per row, shape (n, 2) (scikit-learn order).

        Rows with a non-finite channel get NaN in both columns. The training domain is
        not applied here (see :meth:`check_domain` and
        :func:`brushmap.classify.mapping.cell_index`).
        """
        A = self.channel_matrix(table, src)
        ok = np.all(np.isfinite(A), axis=1)
        out = np.full((len(table), 2), np.nan)
        if ok.any():
            frame = pd.DataFrame(A[ok], columns=list(self.channels))
            out[ok] = self.pipeline.predict_proba(frame)
        return out

    def save(self, path: str | Path) -> None:
        """Write the model to ``path`` with skops (atomically)."""
        import skops.io as sio

        obj = _archive(self.pipeline, self.channels, self.method, self.meta)
        with atomic_path(path) as tmp:
            sio.dump(obj, tmp)


def _archive(pipeline, channels, method: str, meta: dict) -> dict:
    """The object a model file holds (also what :func:`_allowed_types` builds from)."""
    return {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "channels": list(channels),
        "method": method,
        "meta_json": json.dumps(meta, sort_keys=True),
        "pipeline": pipeline,
    }


@functools.cache
def _allowed_types() -> frozenset[str]:
    """Type names a model file may contain beyond skops' defaults, built from the objects.

    Every registered candidate (:func:`candidates`) with either calibration is fitted on a small
    synthetic set (one channel of each kind) and written with skops as
    :meth:`ClassifierModel.save` writes it; the types skops does not trust by default in
    those archives are the allowed ones. So the list follows scikit-learn's internals
    (private module paths, fitted sub-objects) instead of naming them (≈ 0.2 s, once
    per process).
    """
    import skops.io as sio

    rng = np.random.default_rng(0)
    n = 90
    y = np.repeat([0, 1], n // 2)
    X = pd.DataFrame(
        {
            "qs_force_N": np.exp(rng.normal(-27.0 + 0.3 * y, 0.3)),
            "hf_phase_rad": rng.normal(2.0 + 0.1 * y, 0.1),
            "peak_interval_Hz": rng.normal(100.0, 0.1, n),
        }
    )
    chans = tuple(X.columns)
    found: set[str] = set()
    for name in candidates():
        for cal in ("sigmoid", "isotonic"):
            est = make_candidate(name, chans, (1e-14, 1e-3, 0.125), calibration=cal)
            if name == "hist-gradient-boosting":  # the same types after 2 boosting rounds
                est.set_params(classifier__estimator__max_iter=2)
            est.fit(X, y)
            data = sio.dumps(_archive(est, chans, name, {}))
            found |= set(sio.get_untrusted_types(data=data))
    return frozenset(found)


def load_model(path: str | Path) -> ClassifierModel:
    """Load a model written by :meth:`ClassifierModel.save`.

    Only the types this module builds are accepted; anything else in the file
    (or a file that is not a skops archive of a brushmap classifier) raises
    :class:`ModelError` naming the file.
    """
    import skops.io as sio

    path = Path(path)
    if not path.exists():
        raise ModelError(f"{path}: no such model file")
    if path.is_dir():
        raise ModelError(f"{path}: is a folder, not a model file")
    try:
        untrusted = sio.get_untrusted_types(file=path)
    except Exception as e:  # not a zip, no schema, …
        raise ModelError(
            f"{path}: not a brushmap model file (skops cannot read it: {type(e).__name__})"
        ) from None
    foreign = sorted(set(untrusted) - _allowed_types())
    if foreign:
        raise ModelError(
            f"{path}: refusing to load types a brushmap model never contains: "
            f"{', '.join(foreign[:5])}"
        )
    try:
        obj = sio.load(path, trusted=list(untrusted))
    except Exception as e:
        raise ModelError(f"{path}: cannot load model ({type(e).__name__}: {e})") from None
    if not isinstance(obj, dict) or obj.get("format") != MODEL_FORMAT:
        raise ModelError(f"{path}: not a brushmap classifier (no '{MODEL_FORMAT}' header)")
    if obj.get("format_version") != MODEL_FORMAT_VERSION:
        raise ModelError(
            f"{path}: model format version {obj.get('format_version')!r}; "
            f"this brushmap reads version {MODEL_FORMAT_VERSION} (retrain with `brushmap train`)"
        )
    try:
        meta = json.loads(obj["meta_json"])
        if "domain" not in meta:
            raise KeyError("domain")
        return ClassifierModel(
            pipeline=obj["pipeline"],
            channels=tuple(obj["channels"]),
            method=str(obj["method"]),
            meta=meta,
        )
    except (KeyError, TypeError, ValueError) as e:
        raise ModelError(f"{path}: incomplete model file ({type(e).__name__}: {e})") from None


def train_classifier(
    table: pd.DataFrame,
    y: np.ndarray,
    channels: Sequence[str],
    floors: Sequence[float] | None = None,
    settings: TrainSettings | None = None,
    *,
    meta: dict[str, Any] | None = None,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> ClassifierModel:
    """Select a classifier by cross-validation, score it, and refit it on all cells.

    Parameters
    ----------
    table
        Training cells: a DataFrame with the channel columns.
    y
        Truth per row (1 = cancer).
    channels
        Channels to train on.
    floors
        Absolute noise floor per channel (asinh scale), e.g. from the scene's noise.
    settings
        Candidates, folds, calibration, seed.
    meta
        Extra metadata to store (scene, seed, …).
    progress
        Wrapper for the loop over candidates, e.g. a progress bar.

    Returns
    -------
    ClassifierModel
        With ``meta["cv"]`` (out-of-fold scores of every candidate) and
        ``meta["metrics"]`` (those of the chosen one).
    """
    from sklearn.model_selection import StratifiedKFold, cross_val_predict

    settings = settings or TrainSettings()
    channels = tuple(channels)
    y = np.asarray(y).astype(np.int64)
    if len(table) != y.size:
        raise ValueError(f"table has {len(table)} rows, y has {y.size}")
    counts = np.bincount(y, minlength=2)
    need = settings.cv_folds * settings.calibration_folds
    if counts.min() < need:
        raise ValueError(
            f"training set has {counts[0]} normal and {counts[1]} cancer cells; "
            f"need at least {need} of each for {settings.cv_folds}×{settings.calibration_folds} "
            "folds"
        )
    X = table[list(channels)].reset_index(drop=True)
    if not np.all(np.isfinite(X.to_numpy(dtype=np.float64))):
        raise ValueError("training channels contain non-finite values")
    t0 = time.perf_counter()
    folds = StratifiedKFold(settings.cv_folds, shuffle=True, random_state=settings.seed)
    cv = {}
    it = progress(settings.candidates) if progress is not None else settings.candidates
    for cand in it:
        est = make_candidate(
            cand,
            channels,
            floors,
            calibration=settings.calibration,
            calibration_folds=settings.calibration_folds,
            seed=settings.seed,
        )
        t1 = time.perf_counter()
        # pooled out-of-fold probabilities (every cell predicted by the fit that did not see it)
        oof = cross_val_predict(est, X, y, cv=folds, method="predict_proba")[:, 1]
        m = classification_metrics(y, oof)
        m["fit_time_s"] = (time.perf_counter() - t1) / settings.cv_folds
        cv[cand] = m
    best = min(settings.candidates, key=lambda c: cv[c]["log_loss"])
    final = make_candidate(
        best,
        channels,
        floors,
        calibration=settings.calibration,
        calibration_folds=settings.calibration_folds,
        seed=settings.seed,
    ).fit(X, y)
    from .domain import fit_domain, fit_joint_domain

    domain = fit_domain(final.named_steps["channels"], X, channels)
    joint = fit_joint_domain(
        final.named_steps["channels"].transform(X), y, channels, seed=settings.seed
    )
    info = dict(meta or {})
    info.update(
        {
            "channels": list(channels),
            "floors": None if floors is None else [float(f) for f in floors],
            "n_train": int(y.size),
            "n_cancer": int(counts[1]),
            "settings": {
                "candidates": list(settings.candidates),
                "cv_folds": settings.cv_folds,
                "calibration": settings.calibration,
                "calibration_folds": settings.calibration_folds,
                "seed": settings.seed,
            },
            "versions": _versions(),
            "cv": cv,
            "metrics": {**cv[best], "method": best},
            "train_time_s": time.perf_counter() - t0,
            "domain": domain.to_dict(),
            "joint_domain": joint.to_dict(),
        }
    )
    return ClassifierModel(pipeline=final, channels=channels, method=best, meta=info)
