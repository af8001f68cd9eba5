"""The training domain: synthetic cells stay in it, the issue-13 force map does not."""

from __future__ import annotations

import dataclasses
from dataclasses import replace

import numpy as np
import pytest

from brushmap.classify.domain import DOMAIN_MARGIN, DOMAIN_QUANTILES
from brushmap.classify.mapping import classify_table
from brushmap.classify.model import load_model
from brushmap.cli import main
from brushmap.data.output.io import read_netcdf, write_netcdf
from brushmap.data.synthetic.maps import simulate_map
from brushmap.scene import load_scene, scene_to_toml
from tests.conftest import AFM_DIR

FORCE_MAP = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"


def test_fresh_synthetic_cells_stay_in_domain(trained, held_out):
    # another seed than the training population (conftest: TRAIN_SEED 1, TEST_SEED 777)
    check = trained.check_domain(held_out)
    assert check.n == 20000 and check.n_missing == 0
    # issue 21 §3: the joint rule (conformal p < 0.001) flags at most 0.5 % of fresh cells
    assert check.n_out <= 100, (check.channels, check.joint_channels)
    # the box alone: its bound sits ≈ 3.9 sd out for near-Gaussian channels
    A = trained.channel_matrix(held_out)
    T = trained.pipeline.named_steps["channels"].transform(held_out[list(trained.channels)])
    box = trained.domain.check(T, A)
    assert box.n_out <= 60, box.channels


def test_channel_shuffled_cells_leave_the_joint_domain(trained, held_out):
    """Issue 21 §3: shuffle each channel across cells (marginals kept): ≥ 25 % flagged,
    where the per-channel box flags about as many as among fresh cells."""
    rng = np.random.default_rng(5)
    shuffled = held_out.copy()
    for c in trained.channels:
        shuffled[c] = rng.permutation(shuffled[c].to_numpy())
    check = trained.check_domain(shuffled)
    assert check.n_out >= 0.25 * check.n
    A = trained.channel_matrix(shuffled)
    T = trained.pipeline.named_steps["channels"].transform(shuffled[list(trained.channels)])
    assert trained.domain.check(T, A).n_out <= 0.01 * check.n  # the box cannot see it
    assert "combination unlike either class" in check.summary()
    # fresh cells' p-values are (super-)uniform: P(p < a) ≤ a within sampling error
    p = trained.check_domain(held_out).p_value
    for a in (0.01, 0.05, 0.2):
        assert np.mean(p < a) <= a + 3 * np.sqrt(a / p.size) + 2 / 4000


def test_joint_score_is_the_per_class_mahalanobis_distance(trained, scene):
    """The stored rule against numpy's own covariance of each class (independent route)."""
    from brushmap.classify.model import truth_from_table
    from brushmap.data.synthetic.population import make_population

    train = make_population(scene, 4000, 1)
    y = truth_from_table(train)
    tr = trained.pipeline.named_steps["channels"]
    T = tr.transform(train[list(trained.channels)])
    J = trained.joint_domain
    x = np.vstack([T[:50] + 0.3, T[50:100]])  # far beyond the training cells, and among them
    want = []
    for c in (0, 1):
        mu = T[y == c].mean(axis=0)
        C = np.cov(T[y == c].T)
        D = x - mu
        want.append(np.einsum("ni,ni->n", D, np.linalg.solve(C, D.T).T))
    s, nearest = J.scores(x)
    np.testing.assert_allclose(s, np.min(want, axis=0), rtol=1e-6)
    np.testing.assert_array_equal(nearest, np.argmin(want, axis=0))
    # the p-value counts the calibration scores at or above s
    cal = np.asarray(J.calibration)
    from scipy.stats import chi2

    want = [
        (1 + np.sum(cal >= v)) / (cal.size + 1)
        if v <= cal[-1]
        else chi2.sf(v, len(J.channels)) / chi2.sf(cal[-1], len(J.channels)) / (cal.size + 1)
        for v in s
    ]
    np.testing.assert_allclose(J.p_values(s), want, rtol=1e-9)
    inside = J.p_values(s[s <= cal[-1]])
    assert inside.size == 0 or inside.min() >= 1 / (cal.size + 1)


def test_bounds_are_the_stated_quantile_rule(trained, scene):
    from brushmap.data.synthetic.population import make_population

    d = trained.domain
    # recompute the rule independently on the training cells (conftest: seed 1, 4000)
    train = make_population(scene, 4000, 1)
    T = trained.pipeline.named_steps["channels"].transform(train[list(trained.channels)])
    q = np.quantile(T, DOMAIN_QUANTILES, axis=0)
    w = q[1] - q[0]
    np.testing.assert_allclose(d.lo, q[0] - DOMAIN_MARGIN * w, rtol=1e-12)
    np.testing.assert_allclose(d.hi, q[1] + DOMAIN_MARGIN * w, rtol=1e-12)
    # raw bounds of a force are the inverse asinh of the transformed ones
    j = trained.channels.index("qs_force_N")
    s = trained.pipeline.named_steps["channels"].scales_[j]
    assert d.raw_hi[j] == pytest.approx(s * np.sinh(d.hi[j]), rel=1e-12)


def test_out_of_domain_rows_are_flagged_and_named(trained, held_out):
    base = held_out.iloc[:400]
    cells = base[trained.check_domain(base).in_domain].iloc[:200].copy()  # all in domain
    cells.loc[cells.index[:5], "qs_force_N"] *= 1000.0  # the setpoint case: nN, not pN
    cells.loc[cells.index[5], "hf_amplitude_m"] = 1e-16  # far below the training range
    cells.loc[cells.index[6], "qs_force_N"] = np.nan
    out = classify_table(trained, cells)
    check = out.attrs["domain_check"]
    assert list(out["in_domain"].iloc[:7]) == [0] * 7
    assert out["mapping_index"].iloc[:7].isna().all()
    assert (out["in_domain"].iloc[7:] == 1).all()
    assert out["mapping_index"].iloc[7:].between(0, 1).all()
    assert check.n_missing == 1 and check.n_out == 6
    p = out["domain_p_value"].to_numpy()
    assert np.isnan(p[6]) and (p[:6] < 1e-3).all() and np.isfinite(p[7:]).all()
    assert check.channels["qs_force_N"]["above"] == 5
    assert check.channels["hf_amplitude_m"]["below"] == 1
    text = check.summary()
    assert "qs_force_N above" in text and "hf_amplitude_m below" in text


def test_domain_survives_saving(trained, tmp_path):
    path = tmp_path / "m.skops"
    trained.save(path)
    assert load_model(path).domain == trained.domain


def _train(path, scene="cervical", channels="qs_force_N"):
    argv = ["train", "--scene", str(scene), "--out", str(path), "--n", "1500", "--seed", "2"]
    argv += ["--channels", channels, "--candidates", "logistic-linear", "--folds", "3"]
    assert main([*argv, "--quiet"]) == 0


def test_the_issue_13_case_ends_in_a_one_line_refusal(tmp_path, capsys):
    """read → train (cervical, qs_force_N) → classify / report: never a confident index."""
    if not FORCE_MAP.exists():
        pytest.skip(f"measured AFM files not found at {AFM_DIR}")
    m, qs = tmp_path / "m.nc", tmp_path / "qs.skops"
    assert main(["read", str(FORCE_MAP), "--out", str(m), "--quiet"]) == 0
    _train(qs)
    capsys.readouterr()
    idx, rep = tmp_path / "idx.nc", tmp_path / "rep"
    rc = main(["classify", str(m), "--model", str(qs), "--out", str(idx)])
    err = capsys.readouterr().err.strip()
    if rc == 0:  # a reader that defines qs_force_N elsewhere: then every pixel is flagged
        ds = read_netcdf(idx)
        assert (ds["in_domain"].values == 0).all()
        assert np.isnan(ds["mapping_index"].values).all()
        return
    assert rc == 2 and err.count("\n") == 0, err
    assert "m.nc" in err and "qs_force_N" in err
    assert not idx.exists()
    rc = main(["report", str(m), "--model", str(qs), "--out", str(rep)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0, err
    assert not rep.exists()


def test_a_declared_indentation_passes_and_every_pixel_is_flagged(tmp_path, capsys):
    """The same force map read at a declared 150 nm: the forces are nN, training pN."""
    if not FORCE_MAP.exists():
        pytest.skip(f"measured AFM files not found at {AFM_DIR}")
    base = load_scene("cervical")
    sc = replace(
        base, name="cervical-150nm", measured=replace(base.measured, qs_indentation_m=1.5e-7)
    )
    toml = tmp_path / "sc.toml"
    toml.write_text(scene_to_toml(sc))
    m, qs = tmp_path / "m.nc", tmp_path / "qs.skops"
    assert main(["read", str(FORCE_MAP), "--scene", str(toml), "--out", str(m), "--quiet"]) == 0
    _train(qs, toml)
    capsys.readouterr()
    idx = tmp_path / "idx.nc"
    assert main(["classify", str(m), "--model", str(qs), "--out", str(idx), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "all 4 cells lie outside the classifier's training domain" in err
    assert "qs_force_N above the training range in 4" in err
    ds = read_netcdf(idx)
    assert (ds["in_domain"].values == 0).all()
    assert np.isnan(ds["mapping_index"].values).all()
    # the forces really are two orders of magnitude (and more) above the training range
    hi = load_model(qs).domain.raw_hi[0]
    assert np.nanmin(ds["qs_force_N"].values) > 50 * hi
    rep = tmp_path / "rep"
    assert main(["report", str(m), "--model", str(qs), "--out", str(rep), "--quiet"]) == 0
    page = (rep / "index.html").read_text()
    top = page.index("id='warnings'")
    assert top < page.index("<section")
    assert "all 4 pixels lie outside" in page[top:]
    # a model whose scene reads measured curves at another indentation is refused
    sc2 = replace(sc, measured=replace(sc.measured, qs_indentation_m=3e-7))
    toml2 = tmp_path / "sc2.toml"
    toml2.write_text(scene_to_toml(sc2))
    qs2 = tmp_path / "qs2.skops"
    _train(qs2, toml2)
    capsys.readouterr()
    out2 = tmp_path / "idx2.nc"
    assert main(["classify", str(m), "--model", str(qs2), "--out", str(out2)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "read at an indentation of 1.5e-07 m" in err and "3e-07" in err
    assert not out2.exists()


def test_a_map_of_another_protocol_is_refused(tmp_path, capsys):
    sc = load_scene("cervical").with_protocol(dither_frequency_Hz=(50.0,))
    ds = simulate_map(sc, (4, 4), 3)
    inp = tmp_path / "map50.nc"
    write_netcdf(ds, inp)
    model = tmp_path / "m.skops"
    _train(model, channels="qs_force_N,hf_amplitude_m,hf_phase_rad")
    capsys.readouterr()
    out = tmp_path / "o.nc"
    assert main(["classify", str(inp), "--model", str(model), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "map50.nc" in err
    assert "protocol.dither_frequency_Hz = [50.0] (model: [100.0])" in err
    assert not out.exists()


_MEASURED = [
    "fmt-jpk-fd_map2x2_extracted.jpk-force-map",
    "fmt-jpk-fd_spot3-0192.jpk-force",
    "fmt-jpk-cc_pr14-polymergel-2021.06.30.jpk-force",
    pytest.param("microrheology_map4x4_2021-11-05.jpk-force-map", marks=pytest.mark.slow),
    pytest.param("fmt-jpk-sr_cell1-0008.jpk-force", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("name", _MEASURED)
def test_the_measured_loop_closes(tmp_path, capsys, name):
    """Issue 20 §5: scene → read → train on that scene → classify gives an index with
    ``in_domain`` (or a one-line refusal naming the channel), never a traceback."""
    f = AFM_DIR / name
    if not f.exists():
        pytest.skip(f"measured AFM files not found at {AFM_DIR}")
    s, m, model, idx = (tmp_path / n for n in ("s.toml", "m.nc", "m.skops", "idx.nc"))
    assert main(["scene", str(f), "--out", str(s), "--tip-radius-m", "5e-6"]) == 0
    assert main(["read", str(f), "--scene", str(s), "--out", str(m), "--quiet"]) == 0
    argv = ["train", "--scene", str(s), "--out", str(model), "--n", "400", "--seed", "3"]
    assert main([*argv, "--candidates", "logistic-linear", "--folds", "3", "--quiet"]) == 0
    capsys.readouterr()
    rc = main(["classify", str(m), "--model", str(model), "--out", str(idx)])
    err = capsys.readouterr().err.strip()
    if rc == 2:
        assert err.count("\n") == 0 and "outside" in err, err
        return
    assert rc == 0, err
    ds = read_netcdf(idx)
    inside = ds["in_domain"].values
    assert set(np.unique(inside)) <= {0, 1}
    np.testing.assert_array_equal(np.isfinite(ds["mapping_index"].values), inside == 1)
    p = ds["domain_p_value"].values
    np.testing.assert_array_equal(p >= ds["domain_p_value"].attrs["alpha"], inside == 1)
    if (inside == 0).any():  # the warning names the channel and the training population
        assert "population of scene" in err and "_" in err.split("(", 2)[2], err


def test_segment_differences_are_named_not_a_type_error():
    """classify/domain.py compared segments with math.isclose (issue 20 §5's TypeError)."""
    from brushmap.classify.domain import _differences
    from brushmap.scene import Segment

    a = (Segment("approach", 2000.0, velocity_m_per_s=5e-6, setpoint_N=2e-9),)
    b = (Segment("approach", 2000.0, velocity_m_per_s=5e-6 * (1 + 1e-9), setpoint_N=2e-9),)
    c = (Segment("approach", 2000.0, velocity_m_per_s=6e-6, setpoint_N=2e-9),)

    @dataclasses.dataclass(frozen=True)
    class P:
        segments: tuple

    assert _differences(P(a), P(b), "protocol") == []
    d = _differences(P(c), P(a), "protocol")
    assert d == ["protocol.segments[0].velocity_m_per_s = 6e-06 (model: 5e-06)"]
    extra = (*a, Segment("pause", 2000.0, duration_s=1.0, mode="constant-height"))
    assert "2 segment(s): approach, pause" in _differences(P(extra), P(a), "protocol")[0]


def test_the_joint_rule_is_not_vacuous_for_a_small_training_set():
    """With n < 1/α − 1 calibration cells the count alone cannot reach α; beyond the
    largest score the χ² tail continues it (domain.JointDomain.p_values)."""
    from scipy.stats import chi2

    from brushmap.classify.domain import fit_joint_domain

    rng = np.random.default_rng(2)
    T = rng.standard_normal((300, 3))
    y = np.repeat([0, 1], 150)
    J = fit_joint_domain(T, y, ["a", "b", "c"])
    cal = np.asarray(J.calibration)
    s = np.array([cal[-1], cal[-1] + 10.0, 200.0])
    p = J.p_values(s)
    assert p[0] == pytest.approx(2 / 301)  # the count at the largest score, one step above
    np.testing.assert_allclose(p[1:], chi2.sf(s[1:], 3) / chi2.sf(cal[-1], 3) / 301, rtol=1e-9)
    assert p[2] < J.alpha < 1 / 301 and p[1] < p[0]
