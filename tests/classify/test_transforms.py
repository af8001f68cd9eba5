"""Channel transforms: asinh ≈ log of magnitudes, phases centred across the ±π cut."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from sklearn.utils.estimator_checks import parametrize_with_checks

from brushmap.classify.transforms import ChannelTransform, channel_kind


def test_kinds():
    assert channel_kind("qs_force_N") == "magnitude"
    assert channel_kind("hf_amplitude_40Hz_m") == "magnitude"
    assert channel_kind("hf_phase_rad") == "phase"
    assert channel_kind("peak_interval_Hz") == "linear"


def test_magnitudes_become_logs_above_the_floor_and_stay_linear_below():
    x = np.array([1e-9, 1e-10, 1e-13, -1e-13])
    t = ChannelTransform(("a_m",), (1e-12,)).fit(x[:, None]).transform(x[:, None])[:, 0]
    # asinh(x / 2s) = log(x / s) + O((s/x)²) for x ≫ s
    assert t[0] - t[1] == pytest.approx(np.log(10.0), rel=1e-4)  # (s/x)² ~ 1e-4 at x = 1e-10
    assert t[0] == pytest.approx(np.log(1e-9 / 1e-12), rel=1e-6)
    # x ≪ s: linear and odd
    assert t[2] == pytest.approx(1e-13 / 2e-12, rel=1e-2)
    assert t[3] == -t[2]


def test_phase_cluster_across_pi_is_not_cut():
    rng = np.random.default_rng(0)
    phi = np.pi + 0.05 * rng.standard_normal(1000)
    wrapped = np.angle(np.exp(1j * phi))  # values near +π and near −π
    assert wrapped.min() < -3 and wrapped.max() > 3
    t = ChannelTransform(("p_rad",)).fit(wrapped[:, None]).transform(wrapped[:, None])[:, 0]
    assert np.abs(t).max() < 0.3
    assert np.std(t) == pytest.approx(0.05, rel=0.1)


def test_dataframe_input_selects_and_names_missing():
    df = pd.DataFrame({"b_Hz": [1.0, 2.0], "a_m": [1e-9, 2e-9], "other": ["x", "y"]})
    tr = ChannelTransform(("a_m", "b_Hz"), (1e-12, 0.1)).fit(df)
    out = tr.transform(df)
    assert out.shape == (2, 2)
    assert out[1, 1] == 2.0
    with pytest.raises(ValueError, match="b_Hz"):
        tr.transform(df.drop(columns=["b_Hz"]))


# scikit-learn's own estimator checks (fit/transform contracts, n_features_in_, feature
# names, NaN and sparse input refused, clone/set_params, idempotent fit, pickling)
@parametrize_with_checks([ChannelTransform(), ChannelTransform(floors=None)])
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_named_channels_follow_the_conventions():
    from sklearn.base import clone

    rng = np.random.default_rng(1)
    df = pd.DataFrame(
        {
            "qs_force_N": np.exp(rng.normal(-27, 0.3, 50)),
            "hf_phase_rad": rng.normal(2.0, 0.1, 50),
            "extra": rng.normal(size=50),
        }
    )
    tr = ChannelTransform(("qs_force_N", "hf_phase_rad"), (1e-14, 1e-3)).fit(df)
    assert tr.n_features_in_ == 2
    assert list(tr.feature_names_in_) == ["qs_force_N", "hf_phase_rad"]
    assert list(tr.get_feature_names_out()) == ["asinh(qs_force_N)", "dphase(hf_phase_rad)"]
    out = tr.transform(df)
    # an array in channel order gives the same numbers
    with pytest.warns(UserWarning, match="feature names"):  # scikit-learn's convention
        arr = tr.transform(df[["qs_force_N", "hf_phase_rad"]].to_numpy())
    np.testing.assert_array_equal(arr, out)
    np.testing.assert_allclose(tr.inverse_transform(out), df[["qs_force_N", "hf_phase_rad"]])
    # clone keeps the parameters and drops the fitted state
    c = clone(tr)
    assert c.get_params() == tr.get_params() and not hasattr(c, "scales_")
    with pytest.raises(ValueError, match="NaN"):
        tr.transform(df.assign(qs_force_N=np.nan))
    with pytest.raises(ValueError, match="3 columns"):
        ChannelTransform(("a_m", "b_m", "c_m")).fit(np.ones((4, 2)))
