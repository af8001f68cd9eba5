"""The candidate registry of the classifier (brushmap.classify.model; issue 22 §3)."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import LogisticRegression

from brushmap.classify import model as cm


def test_builtins_are_the_candidates_in_order():
    assert cm.candidates() == cm.CANDIDATES


def test_registered_candidate_is_trained_and_scored_like_a_builtin():
    """A registered factory that builds the same estimator as ``logistic-linear`` gives
    the same out-of-fold scores (the same folds, the same calibration)."""
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    def twin(seed):
        return Pipeline(
            [
                ("scale", StandardScaler()),
                ("logistic", LogisticRegression(C=1.0, solver="newton-cholesky", max_iter=200)),
            ]
        )

    rng = np.random.default_rng(3)
    y = np.repeat([0, 1], 60)
    import pandas as pd

    X = pd.DataFrame({"qs_force_N": np.exp(rng.normal(-21.0 + 0.4 * y, 0.3))})
    cm.register_candidate("twin", twin)
    try:
        settings = cm.TrainSettings(candidates=("logistic-linear", "twin"), cv_folds=3)
        model = cm.train_classifier(X, y, ["qs_force_N"], [1e-12], settings)
        assert (
            model.meta["cv"]["twin"]["log_loss"] == model.meta["cv"]["logistic-linear"]["log_loss"]
        )
    finally:
        cm.unregister_candidate("twin")
    assert "twin" not in cm.candidates()


def test_registry_refuses_and_names():
    with pytest.raises(ValueError, match="already registered"):
        cm.register_candidate("logistic-linear", lambda seed: None)
    with pytest.raises(ValueError, match="factory must be callable"):
        cm.register_candidate("x", 3)
    with pytest.raises(ValueError, match="not a registered added candidate"):
        cm.unregister_candidate("logistic-linear")
    with pytest.raises(ValueError, match=r"candidates = \('nope',\); choose from logistic"):
        cm.TrainSettings(candidates=("nope",))
