"""The steady route refuses where it is wrong; ``auto`` gives exact's features there
(validity Decision, MODEL.md §5; issue 14 §1)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from brushmap.cli import build_parser, main
from brushmap.cli.options import command_flags, translate_message
from brushmap.forward.cantilever import beam_properties
from brushmap.forward.exact import exact_lti
from brushmap.forward.features import (
    drives,
    plan_routes,
    route_chunks,
    scene_features,
    scene_features_routed,
)
from brushmap.forward.quasistatic import quasistatic_response
from brushmap.forward.system import Drive, RouteError
from brushmap.forward.validity import RINGDOWN_MAX_FRACTION
from brushmap.scene import load_scene
from tests.conftest import NORMAL, cancer_params, make_cells

FC = load_scene("force-clamp")
BP = beam_properties(FC.cantilever)
#: The review's cell (issue 14): a ramp that crosses σ_c = 2.7 Pa at t ≈ 3.4 s.
STAGE_CHANGE = dict(NORMAL, brush_stiffness_stage2_N_per_m=0.03, critical_brush_strain=0.0038)

REVIEW_CASES = [
    pytest.param(FC, STAGE_CHANGE, "changes stage during the record", id="stage-change"),
    pytest.param(
        FC.with_cantilever(quality_factor=1e3), NORMAL, "rings down over 2Q/ω₁", id="Q-1e3"
    ),
    pytest.param(
        FC.with_cantilever(quality_factor=1e6), NORMAL, "rings down over 2Q/ω₁", id="Q-1e6"
    ),
    pytest.param(FC.with_cantilever(damping_N_s_per_m2=0.0), NORMAL, "γ = 0", id="gamma-0"),
]


@pytest.mark.parametrize(("scene", "cell", "reason"), REVIEW_CASES)
def test_review_cases_refused_by_steady_and_exact_under_auto(scene, cell, reason):
    """The three silent failures of the review: a RouteError under steady naming the route,
    the cell and the reason; under auto exactly the exact route's features."""
    cells = make_cells(cell)
    with pytest.raises(RouteError, match="steady route: cell 0: ") as err:
        scene_features(scene, cells, "steady")
    assert reason in str(err.value) and "route='auto'" in str(err.value)
    assert "\n" not in str(err.value) and "--" not in str(err.value)
    # the CLI says it in its flags
    ap = build_parser()
    flags = command_flags(ap, ap.parse_args(["features", "--scene", "s", "--params", "p",
                                             "--out", "o.csv"]))  # fmt: skip
    said = translate_message(str(err.value), flags)
    assert "--route auto (steady where valid" in said and said.endswith("or --route exact")
    auto, plan = scene_features_routed(scene, cells, "auto")
    exact = scene_features(scene, cells, "exact")
    assert plan.split() == {"exact": 1}
    for k in exact:
        assert np.array_equal(auto[k], exact[k]), k


def test_review_cases_were_wrong_by_more_than_the_noise():
    """What the refusals prevent (steady vs exact without the check, default record): the
    stage-change cell's HF amplitude is 16 % off (13 % linearised about the stage at t = T,
    as before the check), Q = 1e6 gives a quarter of the amplitude."""
    from brushmap.forward.features import _steady_route

    f_s, _ = _steady_route(FC, make_cells(STAGE_CHANGE))
    f_e = scene_features(FC, make_cells(STAGE_CHANGE), "exact")
    assert abs(f_s["hf_amplitude_m"][0] / f_e["hf_amplitude_m"][0] - 1) > 0.1
    hq = FC.with_cantilever(quality_factor=1e6)
    f_s, _ = _steady_route(hq, make_cells(NORMAL))
    f_e = scene_features(hq, make_cells(NORMAL), "exact")
    assert abs(f_s["hf_amplitude_m"][0] / f_e["hf_amplitude_m"][0] - 1) > 0.5


def test_auto_splits_per_cell(reference_cells):
    """Valid cells on steady (one call), the refused one on exact; each its route's values."""
    cells = make_cells(NORMAL, STAGE_CHANGE, cancer_params(), dict(NORMAL, e0_Pa=500.0))
    feats, plan = scene_features_routed(FC, cells, "auto")
    assert list(plan.route) == ["steady", "exact", "steady", "steady"]
    assert plan.split() == {"exact": 1, "steady": 3}
    assert "steady refused 1: 1 stage change" in plan.summary()
    ok = np.array([0, 2, 3])
    steady = scene_features(FC, cells.take(ok), "steady")
    exact = scene_features(FC, cells.take(np.array([1])), "exact")
    for k in feats:
        assert np.array_equal(feats[k][ok], steady[k]), k
        assert np.array_equal(feats[k][[1]], exact[k]), k
    # the default route of the built-in scenes is auto
    assert FC.solver.route == "auto" and load_scene("cervical").solver.route == "auto"
    default = scene_features(FC, cells)
    for k in feats:
        assert np.array_equal(default[k], feats[k])


def test_route_chunks_group_cells_of_one_route():
    cells = make_cells(*([NORMAL, STAGE_CHANGE] * 3))
    plan = plan_routes(FC, cells, "auto", names=np.array(list("abcdef")))
    chunks = route_chunks(plan, 2)
    assert [(r, list(i)) for r, i in chunks] == [
        ("steady", [0, 2]),
        ("steady", [4]),
        ("exact", [1, 3]),
        ("exact", [5]),
    ]
    with pytest.raises(RouteError, match="steady route: cell 'b': its brush changes stage"):
        plan_routes(FC, cells, "steady", names=np.array(list("abcdef")))


@pytest.mark.parametrize("kb2", [0.03, 0.01 / 3])
def test_refused_exactly_where_exact_switches(kb2):
    """Around the critical strain where the dithered stress first touches σ_c, the steady
    route refuses exactly the cells in which the exact route switches stage."""
    eps = np.array([0.0038, 0.0075, 0.0086, 0.00875, 0.0089, 0.0095, 0.02])
    cells = make_cells(
        *[dict(NORMAL, brush_stiffness_stage2_N_per_m=kb2, critical_brush_strain=e) for e in eps]
    )
    plan = plan_routes(FC, cells, "auto")
    sig = exact_lti(cells, FC.cantilever, drives(FC.protocol)[0])
    assert list(plan.route == "exact") == list(sig.n_switches > 0)
    assert (plan.route == "exact").sum() == 4  # the test spans the boundary


def test_ringdown_threshold_is_below_the_noise_crossing():
    """Just inside the ring-down bound the steady route's worst channel is below 1 noise sd
    (MODEL.md §7); just outside it is refused."""
    from brushmap.forward.features import _steady_route
    from brushmap.studies.accuracy import _standardised

    w1 = BP.omega1_rad_per_s
    q_in = 0.95 * RINGDOWN_MAX_FRACTION * FC.protocol.record_s * w1 / 2
    cells = make_cells(NORMAL, cancer_params(), dict(NORMAL, brush_density_per_m2=0.0))
    sc = FC.with_cantilever(quality_factor=q_in)
    fs, val = _steady_route(sc, cells)
    assert val.ok.all()
    z = _standardised(fs, scene_features(sc, cells, "exact"), load_scene("cervical").noise)
    for k in ("qs_force_N", "hf_amplitude_m", "hf_phase_rad", "lf_amplitude_m"):
        assert z[k].max() < 1.0, (k, z[k])
    out = FC.with_cantilever(quality_factor=1.1 * q_in / 0.95)
    assert not _steady_route(out, cells)[1].ok.any()


def test_stress_range_is_exact():
    """stress_min/max of the closed form bound a dense sampling of σ(t) and are attained
    (each segment's ends and stationary point), also across stage switches."""
    cells = make_cells(
        dict(NORMAL, alpha_per_s=20.0),
        dict(NORMAL, alpha_per_s=20.0, brush_stiffness_stage2_N_per_m=0.02,
             critical_brush_strain=0.0011),
        STAGE_CHANGE,
    )  # fmt: skip
    t = np.linspace(0.0, 8.0, 400_001)
    q = quasistatic_response(cells, BP, t, step_m=30e-9, velocity_m_per_s=25e-9)
    s = q.force_N / BP.contact_area_m2
    assert np.all(q.stress_min_Pa <= s.min(axis=1) + 1e-15)
    assert np.all(q.stress_max_Pa >= s.max(axis=1) - 1e-15)
    np.testing.assert_allclose(q.stress_min_Pa, s.min(axis=1), rtol=1e-9)
    np.testing.assert_allclose(q.stress_max_Pa, s.max(axis=1), rtol=1e-9)
    # the first cell has an interior minimum (step relaxes, ramp takes over)
    assert s[0].argmin() not in (0, t.size - 1)


def test_closed_form_catches_a_dip_between_grid_points():
    """A step into stage 2 that relaxes below σ_c and returns within 14 ms, inside the first
    of the 64 grid intervals: the stationary point finds both switches, as exact does."""
    cell = make_cells(
        dict(
            NORMAL,
            alpha_per_s=200.0,
            brush_stiffness_stage2_N_per_m=0.02,
            critical_brush_strain=0.00096,
        )
    )
    dr = Drive(30e-9, 25e-9, 0.0, 100.0, 8.0, 2000.0)
    q = quasistatic_response(cell, BP, dr.t_s, step_m=30e-9, velocity_m_per_s=25e-9, end_s=8.0)
    e = exact_lti(cell, FC.cantilever, dr, dynamic=False)
    assert int(q.initial_stage_index[0]) == 1 and int(e.n_switches[0]) == 2
    assert int(q.n_switches[0]) == 1 + 2  # the step into stage 2, then down and back up
    assert 0 < q.switch_time_s[0] < 8.0 / 64
    late = dr.t_s > 0.05
    np.testing.assert_allclose(q.force_N[0, late], e.force_quasistatic_N[0, late], rtol=1e-5)


# --------------------------------------------------------------------------- CLI
@pytest.fixture
def table(tmp_path):
    p = tmp_path / "cells.csv"
    pd.DataFrame(
        {
            "cell_id": ["ok", "switching"],
            "brush_stiffness_stage2_N_per_m": [0.01, 0.03],
            "critical_brush_strain": [np.inf, 0.0038],
        }
    ).to_csv(p, index=False)
    return p


def test_cli_steady_refuses_with_one_line_and_exit_2(table, tmp_path, capsys):
    out = tmp_path / "f.csv"
    args = ["features", "--scene", "force-clamp", "--params", str(table), "--out", str(out)]
    assert main([*args, "--route", "steady", "--quiet", "--scheduler", "sync"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "steady route: cell 'switching'" in err[0]
    assert "changes stage during the record" in err[0]
    assert not out.exists()


def test_cli_auto_reports_the_split_and_gives_exact_for_refused(table, tmp_path, capsys):
    out = tmp_path / "f.csv"
    args = ["features", "--scene", "force-clamp", "--params", str(table), "--out", str(out)]
    assert main([*args, "--quiet", "--scheduler", "sync"]) == 0  # default route: auto
    err = capsys.readouterr().err
    assert "route auto: 1 exact, 1 steady (cells)" in err or "1 steady, 1 exact" in err
    got = pd.read_csv(out)
    cells = make_cells(NORMAL, STAGE_CHANGE)
    exact = scene_features(FC, cells.take(np.array([1])), "exact")
    steady = scene_features(FC, cells.take(np.array([0])), "steady")
    for k in exact:
        np.testing.assert_allclose(got[k].iloc[1], exact[k][0], rtol=1e-15)
        np.testing.assert_allclose(got[k].iloc[0], steady[k][0], rtol=1e-15)


def test_population_uses_auto_and_records_the_split():
    from brushmap.data.synthetic.population import make_population

    scene = load_scene("cervical")
    df = make_population(scene, 50, 3, noisy=False)
    assert df.attrs["route_split"] == {"steady": 50}
    hq = dataclasses.replace(scene, cantilever=dataclasses.replace(scene.cantilever,
                                                                   quality_factor=1e4))  # fmt: skip
    d2 = make_population(hq, 3, 3, noisy=False)
    assert d2.attrs["route_split"] == {"exact": 3}
    with pytest.raises(RouteError, match="rings down"):
        make_population(hq, 3, 3, noisy=False, route="steady")


@pytest.mark.parametrize(
    ("cantilever", "reason"),
    [("quality_factor = 1000.0", "rings down over 2Q/ω₁ = 0.0537 s"),
     ("damping_N_s_per_m2 = 0.0", "no dissipation, γ = 0")],
)  # fmt: skip
def test_cli_steady_refuses_a_high_q_cantilever(tmp_path, capsys, cantilever, reason):
    scene = tmp_path / "hq.toml"
    scene.write_text(f"[cantilever]\n{cantilever}\n")
    params = tmp_path / "p.csv"
    pd.DataFrame({"cell_id": ["a", "b"], "e0_Pa": [230.0, 300.0]}).to_csv(params, index=False)
    out = tmp_path / "f.csv"
    args = ["features", "--scene", str(scene), "--params", str(params), "--out", str(out)]
    assert main([*args, "--route", "steady", "--quiet", "--scheduler", "sync"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "steady route: cell 'a'" in err[0] and reason in err[0]
    assert "2 of 2 cells refused" in err[0] and not out.exists()
