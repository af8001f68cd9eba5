"""`brushmap design`: protocols ranked by the Bayes ceiling (issue 14 §4)."""

from __future__ import annotations

from dataclasses import replace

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
    from brushmap.data.synthetic.population import make_population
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
    # the column keeps auto's exact fallback: nothing is left out, ranked = admissible
    assert (df[["refused_fraction_normal", "refused_fraction_cancer"]] == 0).all().all()
    assert (df["ranked"] == df["admissible"]).all() and (df["n_refused_cells"] == 0).all()


def test_inadmissible_protocols_are_listed_not_ranked(tmp_path, capsys):
    """MODEL.md §11: the review's z0 = 10 µm, v = 2.5 µm/s protocol (strain 2.8) is out."""
    from brushmap.data.synthetic.population import make_population
    from brushmap.forward.cantilever import beam_properties
    from brushmap.studies.design import protocol_indentation_fraction

    scene = load_scene("cervical")
    big = protocol_variant(scene, {"protocol.step_m": 10e-6, "protocol.velocity_m_per_s": 2.5e-6})
    frac = protocol_indentation_fraction(big, 300, 2026)
    # independent route: the series springs at t = T. z = F/k_c + Δd, with the cell's
    # force from the features table (noise-free qs_force_N): Δd(T) = z(T) − F(T)/k_c
    test = make_population(big, 300, 2026, noisy=False)
    k_c = beam_properties(big.cantilever).spring_constant_N_per_m
    dd = 10e-6 + 2.5e-6 * big.protocol.record_s - test["qs_force_N"].to_numpy() / k_c
    total = (test["brush_length_m"] + test["cell_length_m"]).to_numpy()
    assert frac == pytest.approx(np.max(dd / total), rel=1e-9)
    assert 2.5 < frac < 3.5  # the review's strain of 2.8 (2.5–3.1 across cells)
    # default protocol: z = 200 nm into ≈ 10.4 µm
    assert protocol_indentation_fraction(scene, 300, 2026) < 0.03
    out = tmp_path / "d"
    argv = ["design", "--out", str(out), "--n-cells", "200", "--quiet"]
    argv += ["--vary", "step_m=0,10e-6", "velocity_m_per_s=25e-9"]
    assert main(argv) == 0
    import pandas as pd

    df = pd.read_csv(out / "design.csv")
    assert {"max_indentation_fraction", "admissible"} <= set(df.columns)
    bad = df[df["step_m"] == 10e-6].iloc[0]
    assert not bad["admissible"] and np.isnan(bad["auc_ceiling"])
    assert bad["max_indentation_fraction"] > 0.9  # 10 µm step into a 10.4 µm cell
    assert df[df["step_m"] == 0]["admissible"].all()
    md = (out / "design.md").read_text()
    assert "inadmissible" in md and "step_m = 1e-05" in md.split("inadmissible (")[1]


def test_a_sphere_scene_gets_the_curved_grid_and_its_own_indentation():
    """Issue 21 §1: a sphere scene in the design study (MODEL.md §10–11)."""
    from dataclasses import replace

    from brushmap.data.synthetic.population import make_population
    from brushmap.studies.design import (
        DEFAULT_GRID_CURVED,
        _stage2_fraction,
        protocol_indentation_fraction,
    )

    scene = load_scene("cervical")
    sphere = replace(
        scene,
        contact=replace(scene.contact, shape="sphere", radius_m=5e-6),
        protocol=replace(scene.protocol, step_m=200e-9),
    )
    grid = design_grid(sphere)
    steps = {g.get("protocol.step_m", 200e-9) for g in grid}
    assert steps == set(DEFAULT_GRID_CURVED["factorial"]["protocol.step_m"]) and 0.0 not in steps
    assert len(grid) == len(design_grid(scene)) and grid[0] == {}
    # the protocol's largest indentation is the largest over the population's own column
    frac = protocol_indentation_fraction(sphere, 100, 2026)
    pop = make_population(sphere, 100, 2026, noisy=False)
    assert frac == pytest.approx(pop["indentation_fraction"].max(), rel=1e-12)
    assert 0.02 < frac < 0.2  # 200 nm + 200 nm of ramp into ≈ 10.4 µm, less the lever's share
    deep = protocol_variant(sphere, {"protocol.step_m": 10e-6, "protocol.velocity_m_per_s": 2.5e-6})
    assert protocol_indentation_fraction(deep, 100, 2026) > 0.2
    # the stage follows the mean contact pressure F/A(δ) ≈ 0.42 E √(δ/R), far below the
    # short brush's σ_c even 10 µm deep; a short brush nearly as long as the long one
    # (ε_c = 1 − l_short/l_long = 0.2, σ_c ≈ 80 Pa) engages under the deep protocol
    params = pop.drop(columns=["label", *sphere.features, "indentation_fraction", "admissible"])
    cancer = params[pop["label"] == "cancer"].copy()
    assert _stage2_fraction(sphere, params) == 0.0 and _stage2_fraction(deep, cancer) == 0.0
    cancer["short_brush_length_m"] = 0.8 * cancer["brush_length_m"]
    assert _stage2_fraction(sphere, cancer) < 0.5 < _stage2_fraction(deep, cancer)


def _sphere():
    from pathlib import Path

    path = Path(__file__).parents[2] / "benchmarks" / "scenes" / "cervical_sphere.toml"
    return load_scene(path)


def test_sphere_held_out_cells_are_the_population_cell_for_cell():
    """Under a curved tip the held-out cells are built without the reference route, from
    make_population's own streams: where the steady route serves every cell, the table
    is make_population's, value for value (a second route)."""
    from brushmap.data.synthetic.population import make_population
    from brushmap.studies.design import held_out_cells

    sphere = _sphere()
    mine, refused = held_out_cells(sphere, 300, 2026)
    ref = make_population(sphere, 300, 2026)
    assert not refused.any() and len(mine) == 300
    for k in mine.columns:
        np.testing.assert_array_equal(mine[k].to_numpy(), ref[k].to_numpy(), err_msg=k)


def test_a_sphere_design_leaves_refused_draws_out_counts_them_and_ranks_by_them():
    """Issue 21 §1: the sphere's 50 nm dither puts a few ceiling draws outside the steady
    route's validity. They are left out (not sent to the reference route), counted —
    the counts checked against the route plan of the same draws and cells — and a
    protocol whose left-out share exceeds max_refused_fraction is not ranked."""
    from brushmap.data.synthetic.params import cell_params_from_table
    from brushmap.data.synthetic.population import sample_parameters
    from brushmap.forward.features import plan_routes
    from brushmap.studies.ceiling import _standard_normals, class_parameters, varying_parameters
    from brushmap.studies.design import ProtocolTask, evaluate_protocol

    sphere = _sphere()
    s = DesignSettings(n_cells=400, n_draws=2**12, repeats=1, n_fisher=40, n_boot=100)
    df = run_design(sphere, vary=parse_vary(["dither_amplitude_m=50e-9"]), settings=s)
    default, big = df.iloc[0], df.iloc[1]
    assert default.is_default and default.ranked
    assert default.refused_fraction_normal == default.refused_fraction_cancer == 0.0
    variant = protocol_variant(sphere, {"protocol.dither_amplitude_m": 50e-9})
    for j, label in enumerate(("normal", "cancer")):
        z = _standard_normals(
            s.n_draws, len(varying_parameters(variant, label)), 2026 + 7919 * j, True
        )
        cell = cell_params_from_table(class_parameters(variant, label, z), variant.cell, src="t")
        plan = plan_routes(variant, cell, "auto")
        assert big[f"refused_fraction_{label}"] == np.mean(plan.route != "steady")
    assert 0 < big.refused_fraction_cancer < 0.01 and big.ranked
    rng = np.random.default_rng(np.random.SeedSequence(2026).spawn(2)[0])
    params = sample_parameters(variant, 400, rng).drop(columns=["label"])
    cells = cell_params_from_table(params, variant.cell, src="t")
    assert big.n_refused_cells == int((plan_routes(variant, cells, "auto").route != "steady").sum())
    assert np.isfinite(big.auc_ceiling) and 0.5 < big.auc_ceiling < 1
    # a stricter limit: the same protocol is scored but not ranked
    strict = replace(s, max_refused_fraction=1e-4)
    row = evaluate_protocol(
        ProtocolTask(sphere, {"protocol.dither_amplitude_m": 50e-9}, strict, ())
    )
    assert row["admissible"] and not row["ranked"]
    assert row["auc_ceiling"] == big.auc_ceiling  # the same sub-population score
    # one repeat: the averaged posterior is the repeat's own
    assert (df["auc_ceiling_repeats"] == df["auc_ceiling"]).all()


def test_design_settings_refuse_a_bad_limit():
    with pytest.raises(DesignError, match="max_refused_fraction"):
        DesignSettings(max_refused_fraction=1.0)


def test_cli_design_md_says_what_a_sphere_protocol_leaves_out(tmp_path):
    out = tmp_path / "d"
    scene = str(
        __import__("pathlib").Path(__file__).parents[2] / "benchmarks/scenes/cervical_sphere.toml"
    )
    argv = ["design", "--scene", scene, "--out", str(out), "--n-cells", "200", "--quiet"]
    argv += ["--scheduler", "sync", "--vary", "dither_amplitude_m=50e-9"]
    assert main(argv) == 0
    import pandas as pd

    df = pd.read_csv(out / "design.csv")
    assert {
        "refused_fraction_normal",
        "refused_fraction_cancer",
        "n_refused_cells",
        "ranked",
    } <= set(df)
    md = (out / "design.md").read_text()
    assert "left out (outside the steady route's validity" in md
    assert "dither_amplitude_m = 5e-08" in md.split("left out (")[1]
