"""Channel transforms: asinh ≈ log of magnitudes, phases centred across the ±π cut."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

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
