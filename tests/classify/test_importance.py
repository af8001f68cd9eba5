"""Channel ablation and permutation importance on cells whose information content is known."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm

from brushmap.classify.importance import (
    ImportanceSettings,
    ablation_and_permutation,
    channel_groups,
    corrected_interval,
    importance_population,
    plot_importance,
    summarise_findings,
)


def test_groups():
    ch = [
        "qs_force_N",
        "hf_amplitude_m",
        "hf_phase_rad",
        "lf_amplitude_m",
        "peak_interval_Hz",
        "hf_amplitude_40Hz_m",
        "hf_phase_40Hz_rad",
    ]
    g = channel_groups(ch)
    assert list(g) == [
        "qs_force",
        "hf_amplitude",
        "hf_phase",
        "lf_amplitude",
        "peak_interval",
        "sweep",
    ]
    assert g["sweep"] == ("hf_amplitude_40Hz_m", "hf_phase_40Hz_rad")


def test_corrected_interval_by_hand():
    v = np.array([0.70, 0.72, 0.68, 0.71])
    m, sd, lo, hi = corrected_interval(v, n_train=300, n_test=100)
    assert m == pytest.approx(0.7025)
    s = np.sqrt(v.var(ddof=1) * (1 / 4 + 100 / 300))
    assert sd == pytest.approx(s)
    assert hi - m == pytest.approx(3.182446305 * s, rel=1e-6)  # t_{0.975, 3}


def _toy(n, seed):
    """Two informative channels of known AUC and two pure-noise channels."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 2, n)
    return pd.DataFrame(
        {
            "label": np.where(y == 1, "cancer", "normal"),
            # log-normal force whose log shifts by 1 sd between classes: AUC Φ(1/√2) = 0.760
            "qs_force_N": 1e-12 * np.exp(0.3 * (rng.standard_normal(n) + y)),
            # phase shifted by 0.5 sd: AUC Φ(0.5/√2) = 0.638
            "hf_phase_rad": -2.9 + 0.05 * (rng.standard_normal(n) + 0.5 * y),
            "lf_amplitude_m": 1.5e-12 * rng.standard_normal(n),
            "peak_interval_Hz": 100 + 0.125 * rng.standard_normal(n),
        }
    )


def test_ablation_finds_the_known_information(tmp_path):
    table = _toy(4000, 0)
    ch = ["qs_force_N", "hf_phase_rad", "lf_amplitude_m", "peak_interval_Hz"]
    floors = [1e-14, 1e-3, 1.5e-12, 0.125]
    settings = ImportanceSettings(folds=4, repeats=2, permutation_repeats=3, seed=1)
    abl, perm = ablation_and_permutation(table, ch, floors, settings)
    assert len(abl) == 2**4 - 1
    a = abl.set_index("subset")["auc_mean"]
    lo = abl.set_index("subset")["auc_lo"]
    hi = abl.set_index("subset")["auc_hi"]
    assert a["qs_force"] == pytest.approx(norm.cdf(1 / np.sqrt(2)), abs=0.02)
    assert a["hf_phase"] == pytest.approx(norm.cdf(0.5 / np.sqrt(2)), abs=0.02)
    # both together: the independent shifts add, AUC Φ(√(1 + 0.25)/√2)
    assert a["qs_force+hf_phase"] == pytest.approx(norm.cdf(np.sqrt(1.25 / 2)), abs=0.02)
    for g in ("lf_amplitude", "peak_interval", "lf_amplitude+peak_interval"):
        assert lo[g] < 0.5 < hi[g], g
    p = perm.set_index("group")
    assert p.loc["qs_force", "importance_lo"] > 0.05
    assert p.loc["lf_amplitude", "importance_lo"] < 0 < p.loc["lf_amplitude", "importance_hi"]
    text = summarise_findings(abl, perm)
    assert "| lf_amplitude |" in text and "no (CI includes chance)" in text
    plot_importance(abl, perm, tmp_path / "imp.png")
    assert (tmp_path / "imp.png").stat().st_size > 10_000


def test_importance_population_adds_the_sweep_on_the_same_cells(scene):
    table, ch, floors = importance_population(scene, 200, 3)
    assert ch[:5] == scene.features
    assert "hf_amplitude_100Hz_m" in ch and ch.count("qs_force_N") == 1
    # the 100 Hz sweep amplitude repeats the force-clamp measurement with its own noise
    r = table["hf_amplitude_100Hz_m"] / table["hf_amplitude_m"]
    assert abs(np.median(r) - 1) < 0.01 and r.std() > 0.01
    assert len(floors) == len(ch)
