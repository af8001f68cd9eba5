"""Scores of a probabilistic classifier: ROC AUC, Brier score, expected calibration error.

All take the truth ``y`` (1 = cancer, 0 = normal) and the predicted probability
``p`` of class 1.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "ECE_BINS",
    "classification_metrics",
    "expected_calibration_error",
    "paired_auc_difference",
]

#: Number of equal-width probability bins of :func:`expected_calibration_error`.
ECE_BINS = 15


def expected_calibration_error(y: ArrayLike, p: ArrayLike, n_bins: int = ECE_BINS) -> float:
    """Expected calibration error (ECE) with equal-width bins.

    The interval [0, 1] is cut into ``n_bins`` equal-width bins
    ``[0, 1/B), [1/B, 2/B), …, [(B−1)/B, 1]``; with ``n_b`` cells in bin ``b``,

    .. math:: \\mathrm{ECE} = \\sum_b \\frac{n_b}{n}\\,
              \\bigl|\\bar p_b - \\bar y_b\\bigr|,

    the cell-weighted mean absolute difference between the mean predicted
    probability and the observed fraction of positives in each bin. Empty bins
    contribute nothing. A perfectly calibrated model has ECE → 0 as n → ∞; with
    finite n its expected value is of order ``sqrt(p(1-p)/n_b)`` per bin.

    Parameters
    ----------
    y : array_like of {0, 1}
        Truth.
    p : array_like of float in [0, 1]
        Predicted probability of class 1.
    n_bins : int
        Number of bins (default 15).

    Returns
    -------
    float
    """
    y = np.asarray(y, dtype=np.float64).ravel()
    p = np.asarray(p, dtype=np.float64).ravel()
    if y.shape != p.shape:
        raise ValueError(f"y has {y.size} values, p has {p.size}")
    if y.size == 0:
        raise ValueError("expected_calibration_error needs at least one cell")
    if n_bins < 1:
        raise ValueError(f"n_bins = {n_bins}: must be ≥ 1")
    b = np.clip((p * n_bins).astype(np.int64), 0, n_bins - 1)
    sum_p = np.bincount(b, weights=p, minlength=n_bins)
    sum_y = np.bincount(b, weights=y, minlength=n_bins)
    # (n_b / n) · |sum_p / n_b − sum_y / n_b| = |sum_p − sum_y| / n
    return float(np.abs(sum_p - sum_y).sum() / y.size)


def classification_metrics(y: ArrayLike, p: ArrayLike) -> dict[str, float]:
    """ROC AUC, Brier score, ECE (15 bins) and log loss of ``p`` against ``y``.

    Returns
    -------
    dict
        ``auc``, ``brier``, ``ece``, ``log_loss``, ``n``, ``prevalence``.
    """
    from sklearn.metrics import brier_score_loss, log_loss, roc_auc_score

    y = np.asarray(y).astype(np.int64).ravel()
    p = np.asarray(p, dtype=np.float64).ravel()
    return {
        "auc": float(roc_auc_score(y, p)),
        "brier": float(brier_score_loss(y, p)),
        "ece": expected_calibration_error(y, p),
        "log_loss": float(log_loss(y, np.clip(p, 1e-12, 1 - 1e-12), labels=[0, 1])),
        "n": int(y.size),
        "prevalence": float(y.mean()),
    }


def _auc_fast(y: np.ndarray, score: np.ndarray) -> float:
    """ROC AUC by the rank-sum (Mann–Whitney) identity, ties counted one half."""
    from scipy.stats import rankdata

    n1 = int(y.sum())
    n0 = y.size - n1
    r = rankdata(score)
    return float((r[y == 1].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def paired_auc_difference(
    y: ArrayLike,
    score_a: ArrayLike,
    score_b: ArrayLike,
    *,
    n_boot: int = 1000,
    seed: int = 0,
) -> dict[str, float]:
    """AUC(a) − AUC(b) on the same cells, with a paired bootstrap 95 % interval.

    Cells are resampled with replacement (the same resample for both scores), so
    the interval reflects the finite test set, not the variation between test sets
    that the two scores share.

    Returns
    -------
    dict
        ``auc_a``, ``auc_b``, ``diff``, ``diff_lo``, ``diff_hi``, ``diff_se``.
    """
    y = np.asarray(y).astype(np.int64).ravel()
    a = np.asarray(score_a, dtype=np.float64).ravel()
    b = np.asarray(score_b, dtype=np.float64).ravel()
    rng = np.random.default_rng(seed)
    diffs = np.empty(n_boot)
    for i in range(n_boot):  # n_boot resamples, each vectorised over cells
        idx = rng.integers(0, y.size, y.size)
        yi = y[idx]
        if yi.min() == yi.max():
            diffs[i] = np.nan
            continue
        diffs[i] = _auc_fast(yi, a[idx]) - _auc_fast(yi, b[idx])
    auc_a, auc_b = _auc_fast(y, a), _auc_fast(y, b)
    lo, hi = np.nanpercentile(diffs, [2.5, 97.5])
    return {
        "auc_a": auc_a,
        "auc_b": auc_b,
        "diff": auc_a - auc_b,
        "diff_lo": float(lo),
        "diff_hi": float(hi),
        "diff_se": float(np.nanstd(diffs, ddof=1)),
    }
