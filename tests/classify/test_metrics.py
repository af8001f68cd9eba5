"""Expected calibration error and the paired AUC difference against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.classify.metrics import (
    classification_metrics,
    expected_calibration_error,
    paired_auc_difference,
)


def test_ece_hand_computed():
    # bin [0, 1/15): p = 0.0, 0.05 with y = 0, 1 → |0.025 − 0.5| · 2/6
    # bin [10/15, 11/15): p = 0.7, 0.7 with y = 1, 1 → |0.7 − 1| · 2/6
    # last bin (closed at 1): p = 1.0, 0.95 with y = 1, 0 → |0.975 − 0.5| · 2/6
    p = np.array([0.0, 0.05, 0.7, 0.7, 1.0, 0.95])
    y = np.array([0, 1, 1, 1, 1, 0])
    expect = (0.475 + 0.3 + 0.475) * 2 / 6
    assert expected_calibration_error(y, p) == pytest.approx(expect, abs=1e-15)


def test_ece_constant_miscalibration():
    # predicting 0.7 for cells that are positive with frequency exactly 0.5 → ECE 0.2
    y = np.tile([0, 1], 500)
    assert expected_calibration_error(y, np.full(y.size, 0.7)) == pytest.approx(0.2)


def test_ece_of_calibrated_probabilities_is_small():
    rng = np.random.default_rng(0)
    p = rng.uniform(size=200_000)
    y = rng.uniform(size=p.size) < p
    assert expected_calibration_error(y, p) < 0.005
    # and a distorted map of the same probabilities is caught
    assert expected_calibration_error(y, p**2) > 0.1


def test_ece_validates():
    with pytest.raises(ValueError, match="values"):
        expected_calibration_error([0, 1], [0.5])


def test_metrics_and_paired_difference():
    rng = np.random.default_rng(1)
    y = rng.integers(0, 2, 4000)
    s = y + rng.normal(size=y.size)
    m = classification_metrics(y, 1 / (1 + np.exp(-s)))
    # AUC of N(1,1) vs N(0,1): Φ(1/√2) = 0.7602
    assert m["auc"] == pytest.approx(0.7602, abs=0.02)
    d = paired_auc_difference(y, s, s, n_boot=50)
    assert d["diff"] == 0.0 and d["diff_lo"] == 0.0 and d["diff_hi"] == 0.0
    d = paired_auc_difference(y, s, rng.normal(size=y.size), n_boot=200)
    assert d["diff_lo"] > 0.2


def test_fast_auc_matches_sklearn_with_ties():
    from sklearn.metrics import roc_auc_score

    from brushmap.classify.metrics import _auc_fast

    rng = np.random.default_rng(2)
    y = rng.integers(0, 2, 3000)
    s = np.round(y + rng.normal(size=y.size), 1)  # many ties
    assert _auc_fast(y, s) == pytest.approx(roc_auc_score(y, s), abs=1e-12)
