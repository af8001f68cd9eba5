"""`brushmap design`: protocols ranked by the Bayes ceiling (issue 14 §4)."""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.cli import main
from brushmap.scene import load_scene
from brushmap.studies.design import (
    DEFAULT_GRID,
    DesignError,
    DesignSettings,
    design_grid,
    parse_vary,
    protocol_variant,
    run_design,
)


def test_default_grid_has_at_least_30_protocols_with_the_scene_first():
    scene = load_scene("cervical")
    grid = design_grid(scene)
    assert len(grid) >= 30 and grid[0] == {}
    keys = {k for g in grid for k in g}
    for k in (
        "step_m",
        "velocity_m_per_s",
        "dither_frequency_Hz",
        "dither_amplitude_m",
        "record_s",
    ):
        assert f"protocol.{k}" in keys
    assert len({tuple(sorted(g.items())) for g in grid}) == len(grid)
    assert set(DEFAULT_GRID) == {"factorial", "one_at_a_time"}
    # every protocol is valid; the band follows the dither frequency
    v = protocol_variant(scene, {"protocol.dither_frequency_Hz": 200.0})
    assert v.protocol.band_Hz == 400.0 and v.protocol.dither_frequency_Hz == (200.0,)


@pytest.mark.parametrize(
    ("items", "match"),
    [
        (["nope=1,2"], "unknown key"),
        (["step_m="], "empty value list"),
        (["step_m=1,,2"], "empty value list"),
        (["step_m=a,b"], "must be numbers"),
        (["step_m=1", "protocol.step_m=2"], "given twice"),
        (["step_m"], "KEY=v1"),
    ],
)
def test_bad_vary_is_refused(items, match):
    with pytest.raises(DesignError, match=match):
        parse_vary(items)


def test_cli_refusals_exit_2_and_write_nothing(tmp_path, capsys):
    out = tmp_path / "d"
    big = [
        "step_m=" + ",".join(str(i * 1e-9) for i in range(101)),
        "velocity_m_per_s=" + ",".join(str(i * 1e-9) for i in range(1, 101)),
    ]
    for argv in (
        ["design", "--out", str(out), "--vary", "wrong_key=1,2"],
        ["design", "--out", str(out), "--vary", "step_m=x"],
        ["design", "--out", str(out), "--vary", *big],
        ["design", "--out", str(out), "--vary", "record_s=1.2345"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in err[0], err
    assert not out.exists()


def test_a_small_design_ranks_protocols_and_its_default_row_matches_the_ceiling(tmp_path):
    """Common random numbers: the default row is the ceiling of the scene itself."""
    from brushmap.classify.metrics import classification_metrics
    from brushmap.data.population import make_population
    from brushmap.studies.ceiling import CeilingSettings, bayes_posterior

    scene = load_scene("cervical")
    s = DesignSettings(n_cells=400, n_draws=2**12, repeats=1, n_fisher=40, n_boot=200)
    df = run_design(scene, vary=parse_vary(["dither_amplitude_m=2e-9,50e-9"]), settings=s)
    assert list(df["is_default"]) == [True, False, False]
    assert (df["auc_ceiling_lo"] <= df["auc_ceiling"]).all()
    assert (df["auc_ceiling"] <= df["auc_ceiling_hi"]).all()
    # the same held-out cells and draws give the same number as the ceiling machinery
    test = make_population(scene, s.n_cells, s.seed)
    chans = df.loc[0, "channels"].split(",")
    p = bayes_posterior(scene, test, chans, CeilingSettings(n_draws=s.n_draws, seed=s.seed))
    y = (test["label"] == "cancer").to_numpy()
    assert df.loc[0, "auc_ceiling"] == pytest.approx(
        classification_metrics(y, p["p_bayes"])["auc"], abs=1e-12
    )
    # a larger dither is measured better: its ceiling is not below the smallest one's
    small, large = df.set_index("dither_amplitude_m").loc[[2e-9, 50e-9], "auc_ceiling"]
    assert large >= small - 0.02
    assert np.isfinite(df["contraction_lambda_Eb"]).all()
    assert ((df["contraction_lambda_Eb"] > 0) & (df["contraction_lambda_Eb"] < 1)).all()
