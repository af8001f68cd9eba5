"""Training, calibration on held-out cells, safe saving and loading."""

from __future__ import annotations

import zipfile

import numpy as np
import pandas as pd
import pytest

from brushmap.classify.metrics import classification_metrics, expected_calibration_error
from brushmap.classify.model import (
    MissingChannelsError,
    ModelError,
    TrainSettings,
    load_model,
    train_classifier,
    truth_from_table,
)


def test_calibration_on_held_out_cells(trained, held_out):
    y = truth_from_table(held_out)
    proba = trained.predict_proba(held_out)
    assert proba.shape == (len(held_out), 2) and list(trained.classes_) == [0, 1]
    np.testing.assert_allclose(proba.sum(axis=1), 1.0, rtol=1e-12)
    p = proba[:, 1]
    assert np.all((p >= 0) & (p <= 1))
    # with 20 000 held-out cells the sampling noise of the ECE is ≈ 0.007
    assert expected_calibration_error(y, p) <= 0.03
    m = classification_metrics(y, p)
    # the Bayes ceiling of this scene is ≈ 0.68 (studies/ceiling.py); chance is 0.5
    assert 0.64 < m["auc"] < 0.70
    # the cross-validated scores stored with the model describe the held-out ones
    cv = trained.meta["metrics"]
    assert cv["auc"] == pytest.approx(m["auc"], abs=0.03)
    assert cv["ece"] <= 0.04
    assert set(trained.meta) >= {"versions", "cv", "settings", "n_train", "channels"}


def test_a_saved_model_predicts_identically(trained, held_out, tmp_path):
    path = tmp_path / "m.skops"
    trained.save(path)
    again = load_model(path)
    cells = held_out.iloc[:3000]
    assert again.channels == trained.channels and again.method == trained.method
    assert again.meta == trained.meta
    np.testing.assert_array_equal(again.predict_proba(cells), trained.predict_proba(cells))
    # no pickle inside: the archive is skops' schema + numpy arrays
    names = zipfile.ZipFile(path).namelist()
    assert "schema.json" in names and not any(n.endswith(".pkl") for n in names)


def test_bad_model_files_are_named(tmp_path):
    p = tmp_path / "not_a_model.skops"
    p.write_text("hello")
    with pytest.raises(ModelError, match="not_a_model.skops"):
        load_model(p)
    with pytest.raises(ModelError, match="no such"):
        load_model(tmp_path / "missing.skops")
    # a valid skops file that is not a brushmap model
    import skops.io as sio

    q = tmp_path / "other.skops"
    sio.dump({"format": "something-else"}, q)
    with pytest.raises(ModelError, match="not a brushmap classifier"):
        load_model(q)


def test_foreign_types_are_refused(tmp_path):
    import skops.io as sio
    from sklearn.neighbors import KNeighborsClassifier

    q = tmp_path / "knn.skops"
    X = np.random.default_rng(0).normal(size=(20, 2))
    sio.dump({"format": "brushmap-classifier", "x": KNeighborsClassifier(3).fit(X, X[:, 0] > 0)}, q)
    untrusted = sio.get_untrusted_types(file=q)
    if not untrusted:  # skops trusts it by default: nothing to refuse
        pytest.skip("skops trusts KNeighborsClassifier by default")
    with pytest.raises(ModelError, match="refusing"):
        load_model(q)


def test_missing_channels_are_named(trained, held_out):
    with pytest.raises(MissingChannelsError, match="hf_phase_rad.*lf_amplitude_m"):
        trained.predict_proba(held_out.drop(columns=["hf_phase_rad", "lf_amplitude_m"]), "x.csv")


def test_non_finite_cells_get_nan(trained, held_out):
    cells = held_out.iloc[:10].copy()
    cells.loc[cells.index[3], "qs_force_N"] = np.nan
    p = trained.predict_proba(cells)
    assert np.isnan(p[3]).all() and np.isfinite(np.delete(p, 3, axis=0)).all()


def test_selection_picks_the_better_candidate(scene):
    # a channel that carries everything nonlinearly: y = 1 when |x| > 1 — a linear
    # logistic model cannot use it, the quadratic one can
    rng = np.random.default_rng(0)
    x = rng.normal(size=3000)
    table = pd.DataFrame({"peak_interval_Hz": x})
    y = (np.abs(x) > 0.9).astype(int)
    m = train_classifier(
        table,
        y,
        ["peak_interval_Hz"],
        [0.1],
        TrainSettings(candidates=("logistic-linear", "logistic-quadratic"), cv_folds=3),
    )
    assert m.method == "logistic-quadratic"
    assert m.meta["cv"]["logistic-quadratic"]["auc"] > 0.95
    assert m.meta["cv"]["logistic-linear"]["auc"] < 0.6


def test_truth_columns():
    assert list(truth_from_table(pd.DataFrame({"label": ["normal", "cancer"]}))) == [0, 1]
    assert list(truth_from_table(pd.DataFrame({"is_cancer": [1, 0]}))) == [1, 0]
    with pytest.raises(ValueError, match="row 1.*'tumour'"):
        truth_from_table(pd.DataFrame({"label": ["normal", "tumour"]}), "pop.csv")
    with pytest.raises(ValueError, match="no truth column"):
        truth_from_table(pd.DataFrame({"a": [1]}))


def test_trusted_types_are_those_of_the_objects(scene, tmp_path):
    """Every type skops does not trust by default in a saved model of any candidate is in the
    allow-list, and the list holds nothing the candidates do not contain."""
    import skops.io as sio

    from brushmap.classify.model import CANDIDATES, _allowed_types
    from brushmap.data.synthetic.population import make_population

    table = make_population(scene, 600, 5)
    seen = set()
    for cand in CANDIDATES:
        m = train_classifier(
            table,
            truth_from_table(table),
            scene.features,
            None,
            TrainSettings(candidates=(cand,), cv_folds=2, calibration_folds=2),
        )
        path = tmp_path / f"{cand}.skops"
        m.save(path)
        untrusted = set(sio.get_untrusted_types(file=path))
        assert untrusted <= _allowed_types(), untrusted - _allowed_types()
        seen |= untrusted
        assert load_model(path).method == cand
    assert "brushmap.classify.transforms.ChannelTransform" in seen
