"""The map-level index: the spatial model, the prevalence EM, groups, and bad input."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from scipy.fft import dctn, idctn
from scipy.linalg import expm
from scipy.optimize import minimize_scalar
from scipy.special import expit, logit, ndtri
from scipy.stats import multivariate_normal

from brushmap.classify.mapping import INDEX_NAME, PoolOptions, classify_file
from brushmap.classify.metrics import classification_metrics, expected_calibration_error
from brushmap.classify.model import TrainSettings, train_classifier, truth_from_table
from brushmap.classify.prevalence import estimate_prevalence, shift_prior
from brushmap.classify.spatial import (
    DISPLAY,
    SD_BOUNDS,
    SpatialSettings,
    _laplacian_eigenvalues,
    heat_spectrum,
    rhat_ess,
    spatial_posterior,
)
from brushmap.classify.train import noise_floors
from brushmap.cli import main
from brushmap.data.output.io import read_netcdf, write_netcdf, write_table
from brushmap.data.synthetic.maps import simulate_map
from brushmap.data.synthetic.population import add_feature_noise, make_population
from brushmap.scene import load_scene

SCENE = load_scene("cervical")


def neumann_laplacian(ny: int, nx: int) -> np.ndarray:
    """Dense 5-point graph Laplacian of the (ny, nx) grid (reflecting boundaries)."""
    n = ny * nx
    A = np.zeros((n, n))
    for y in range(ny):
        for x in range(nx):
            i = y * nx + x
            for dy, dx in ((0, 1), (1, 0)):
                if y + dy < ny and x + dx < nx:
                    j = (y + dy) * nx + x + dx
                    A[i, j] = A[j, i] = 1
    return np.diag(A.sum(1)) - A


def test_dct_diagonalises_the_diffusion_kernel():
    """Second route: the dense matrix exponential of the grid Laplacian."""
    ny, nx, ell = 5, 4, 1.7
    Lap = neumann_laplacian(ny, nx)
    K = expm(-(ell**2) / 2 * Lap)
    K /= np.trace(K) / K.shape[0]
    c = heat_spectrum(_laplacian_eigenvalues(ny, nx), ell)
    # apply the kernel to every unit vector through the DCT
    cols = []
    for i in range(ny * nx):
        e = np.zeros(ny * nx)
        e[i] = 1.0
        cols.append(idctn(c * dctn(e.reshape(ny, nx), norm="ortho"), norm="ortho").ravel())
    np.testing.assert_allclose(np.array(cols).T, K, atol=1e-12)
    # eigenvalues of the Laplacian itself
    np.testing.assert_allclose(
        np.sort(_laplacian_eigenvalues(ny, nx).ravel()), np.linalg.eigvalsh(Lap), atol=1e-12
    )


def test_collapsed_likelihood_is_the_dense_gaussian():
    """u ~ N(μ1, s² C + I): the DCT form of the sampler's θ update against scipy."""
    ny, nx, ell, s, pi = 4, 5, 2.3, 1.4, 0.3
    rng = np.random.default_rng(0)
    u = rng.normal(size=(ny, nx))
    Lap = neumann_laplacian(ny, nx)
    K = expm(-(ell**2) / 2 * Lap)
    K /= np.trace(K) / K.shape[0]
    mu = ndtri(pi) * np.sqrt(1 + s * s)
    dense = multivariate_normal(np.full(ny * nx, mu), s * s * K + np.eye(ny * nx)).logpdf(u.ravel())
    c = s * s * heat_spectrum(_laplacian_eigenvalues(ny, nx), ell)
    uh = dctn(u, norm="ortho")
    uh[0, 0] -= mu * np.sqrt(ny * nx)
    V = c + 1
    diag = -0.5 * np.sum(np.log(V)) - 0.5 * np.sum(uh**2 / V) - 0.5 * ny * nx * np.log(2 * np.pi)
    assert diag == pytest.approx(dense, rel=1e-12)


def test_prevalence_em_is_the_maximum_likelihood():
    rng = np.random.default_rng(3)
    z = rng.random(5000) < 0.2
    lr = np.where(z, rng.normal(0.3, 0.8, z.size), rng.normal(-0.3, 0.8, z.size))
    est = estimate_prevalence(lr)
    lam = np.exp(lr)
    ref = minimize_scalar(
        lambda p: -np.sum(np.log(p * lam + 1 - p)), bounds=(1e-6, 1 - 1e-6), method="bounded"
    )
    assert est.value == pytest.approx(ref.x, abs=1e-5)
    assert est.lo < est.value < est.hi
    # the profile interval's ends lie 1.92 below the maximum
    ll = lambda p: np.sum(np.log(p * lam + 1 - p))  # noqa: E731
    assert ll(est.value) - ll(est.lo) == pytest.approx(1.9207, abs=1e-3)
    # shifting the prior: odds multiply
    p = np.array([0.2, 0.5, 0.9])
    q = shift_prior(p, 0.5, 0.3)
    np.testing.assert_allclose(logit(q) - logit(p), logit(0.3), rtol=1e-12)


@pytest.fixture(scope="module")
def model():
    """The per-cell model the map-level index sits on (20 000 training cells: the prevalence
    EM needs a well-calibrated likelihood ratio, see brushmap.classify.prevalence)."""
    table = make_population(SCENE, 20000, 1)
    ch = SCENE.features
    return train_classifier(
        table,
        truth_from_table(table),
        ch,
        noise_floors(ch, SCENE.noise),
        TrainSettings(candidates=("logistic-quadratic",), cv_folds=3),
        meta={"scene": SCENE.name, "seed": 1},
    )


def _classify(model, ds, tmp_path, name, **kw):
    inp, out = tmp_path / f"{name}.nc", tmp_path / f"{name}-out.nc"
    write_netcdf(ds, inp)
    settings = SpatialSettings(seed=5)
    res = classify_file(model, inp, out, options=PoolOptions(spatial_settings=settings, **kw))
    return read_netcdf(out), res


def _scores(ds, name):
    y = ds["is_cancer"].values.ravel()
    p = ds[name].values.ravel()
    ok = np.isfinite(p)
    return classification_metrics(y[ok], p[ok])


@pytest.mark.slow
def test_coherent_maps_get_a_sharp_calibrated_index(model, tmp_path):
    """Held-out 64×64 maps of the cervical scene's coherent regions (other seeds)."""
    ys, ps = [], []
    for seed in (101, 102):
        ds, res = _classify(
            model, simulate_map(SCENE, (64, 64), seed), tmp_path, f"c{seed}", spatial=True
        )
        m, mc = _scores(ds, INDEX_NAME), _scores(ds, "mapping_index_cell")
        assert m["auc"] >= 0.85 and m["auc"] > mc["auc"] + 0.2, (m, mc)
        assert res.attrs["spatial_coupling"] > 0.6
        assert np.isfinite(ds[INDEX_NAME].values).all()  # also the pixels without evidence
        ys.append(ds["is_cancer"].values.ravel())
        ps.append(ds[INDEX_NAME].values.ravel())
    assert expected_calibration_error(np.concatenate(ys), np.concatenate(ps)) <= 0.05


@pytest.mark.slow
def test_a_map_without_structure_gets_no_invented_regions(model, tmp_path):
    flat = replace(SCENE, map_correlation_px=0.3)
    ds, res = _classify(model, simulate_map(flat, (64, 64), 201), tmp_path, "flat", spatial=True)
    m, mc = _scores(ds, INDEX_NAME), _scores(ds, "mapping_index_cell")
    assert abs(m["auc"] - mc["auc"]) <= 0.01, (m, mc)
    assert m["ece"] <= 0.05
    assert res.attrs["spatial_coupling"] < 0.35  # against > 0.8 on coherent maps


@pytest.mark.slow
@pytest.mark.parametrize("fraction", [0.1, 0.3, 0.6])
def test_auto_prevalence_recovers_the_fraction(model, tmp_path, fraction):
    sc = replace(SCENE, map_cancer_fraction=fraction)
    ds, res = _classify(
        model,
        simulate_map(sc, (64, 64), 301),
        tmp_path,
        f"p{fraction}",
        spatial=True,
        prevalence="auto",
    )
    a = res.attrs
    assert abs(a["prevalence"] - fraction) <= 0.05, a
    assert abs(a["prevalence_cell"] - fraction) <= 0.05, a
    assert a["prevalence_cell_lo"] < a["prevalence_cell"] < a["prevalence_cell_hi"]


def test_groups_pool_the_pixels_of_one_cell(model, tmp_path):
    """200 cells × 16 pixels, the features redrawn per pixel with the scene's noise model."""
    cells = make_population(SCENE, 200, 17, noisy=False)
    rng = np.random.default_rng(18)
    rows = []
    for _ in range(16):
        f = add_feature_noise({c: cells[c].to_numpy() for c in SCENE.features}, SCENE.noise, rng)
        rows.append(pd.DataFrame({**f, "cell_id": cells["cell_id"], "label": cells["label"]}))
    table = pd.concat(rows, ignore_index=True).rename(columns={"cell_id": "group_id"})
    table.insert(0, "cell_id", np.arange(len(table)))
    inp = tmp_path / "pixels.csv"
    write_table(table, inp)
    y_cell = truth_from_table(cells)
    out = {}
    for method in ("mean-features", "tempered", "product"):
        o = tmp_path / f"g-{method}.csv"
        classify_file(model, inp, o, options=PoolOptions(group="group_id", group_method=method))
        r = pd.read_csv(o).groupby("group_id").first()
        out[method] = r
    single = out["mean-features"]["mapping_index_cell"]
    y = truth_from_table(out["mean-features"])
    pix = pd.read_csv(tmp_path / "g-mean-features.csv")
    ok = np.isfinite(pix["mapping_index_cell"].to_numpy())
    auc_pixel = classification_metrics(
        truth_from_table(pix)[ok], pix["mapping_index_cell"].to_numpy()[ok]
    )["auc"]
    # a cell whose every pixel lies outside the training domain has no pooled index
    has = np.isfinite(out["mean-features"]["mapping_index"].to_numpy())
    assert has.mean() >= 0.98
    pooled = classification_metrics(y[has], out["mean-features"]["mapping_index"][has])
    product = classification_metrics(y[has], out["product"]["mapping_index"][has])
    assert len(y) == 200 and y.sum() == y_cell.sum()
    # 16 pixels of one cell carry little more than one (noise ≪ cell-to-cell spread)
    assert pooled["auc"] >= auc_pixel - 0.02
    # pixels treated as independent cells: the same ranking, far too confident
    assert product["ece"] > 2 * pooled["ece"] and product["ece"] > 0.15
    assert pooled["ece"] <= 0.12  # 200 cells: sampling noise of the ECE ≈ 0.05
    assert np.isfinite(single).mean() >= 0.98


def _simulate_prior_map(shape, pi, ell, s, d, rng):
    """A map from the model's own prior: diffusion-kernel field, probit classes, and
    calibrated Gaussian evidence log Λ ~ N(±d²/2, d²)."""
    ny, nx = shape
    c = s * s * heat_spectrum(_laplacian_eigenvalues(ny, nx), ell)
    mu = ndtri(pi) * np.sqrt(1 + s * s)
    g = mu + idctn(np.sqrt(c) * rng.standard_normal(shape), norm="ortho")
    z = g + rng.standard_normal(shape) > 0
    lr = np.where(z, d * d / 2, -d * d / 2) + d * rng.standard_normal(shape)
    return z, lr


@pytest.mark.slow
def test_intervals_of_the_spatial_parameters_cover_known_values():
    """Maps simulated from the prior with known (range, sd): the 95 % intervals cover them."""
    rng = np.random.default_rng(7)
    hits = {"range_px": 0, "sd": 0, "fraction": 0}
    R = 12
    for r in range(R):
        ell, s = rng.uniform(2.0, 6.0), rng.uniform(1.0, 3.0)
        z, lr = _simulate_prior_map((40, 40), 0.35, ell, s, 0.9, rng)
        res = spatial_posterior(lr, settings=SpatialSettings(sweeps=800, burn=300, seed=r))
        hits["range_px"] += res.range_px["lo"] <= ell <= res.range_px["hi"]
        hits["sd"] += res.sd["lo"] <= s <= res.sd["hi"]
        hits["fraction"] += res.prevalence["lo"] <= z.mean() <= res.prevalence["hi"]
    # 95 % intervals over 12 maps: ≥ 9 hits unless the intervals are too narrow (P < 0.02)
    assert all(h >= 9 for h in hits.values()), hits


def test_bad_input_exits_2_with_one_line_and_writes_nothing(model, tmp_path, capsys):
    mpath = tmp_path / "m.skops"
    model.save(mpath)
    pop = tmp_path / "pop.csv"
    write_table(make_population(SCENE, 50, 3), pop)
    ds = simulate_map(SCENE, (8, 8), 4)
    mp = tmp_path / "map.nc"
    write_netcdf(ds, mp)
    cases = [
        ([str(pop), "--spatial"], "x and y"),
        ([str(pop), "--group", "no_such_column"], "no_such_column"),
        ([str(mp), "--group", "no_such_variable"], "no_such_variable"),
        ([str(mp), "--prevalence", "1.5"], "(0, 1)"),
        ([str(mp), "--prevalence", "0"], "(0, 1)"),
        ([str(mp), "--prevalence", "abc"], "(0, 1)"),
        ([str(mp), "--spatial", "--group", "label"], "use one of them"),
        ([str(mp), "--spatial", "--sweeps", "10"], "sweeps"),
    ]
    for argv, needle in cases:
        out = tmp_path / ("o.csv" if argv[0] == str(pop) else "o.nc")
        capsys.readouterr()
        rc = main(["classify", *argv, "--model", str(mpath), "--out", str(out), "--quiet"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and err.count("\n") == 0 and needle in err, (argv, err)
        assert not out.exists() and not list(tmp_path.glob("o.*")), argv


def test_spatial_cli_on_a_small_map(model, tmp_path, capsys):
    mpath = tmp_path / "m.skops"
    model.save(mpath)
    mp, out, png = tmp_path / "map.nc", tmp_path / "o.nc", tmp_path / "o.png"
    write_netcdf(simulate_map(SCENE, (16, 16), 9), mp)
    argv = ["classify", str(mp), "--model", str(mpath), "--out", str(out), "--png", str(png)]
    assert (
        main([*argv, "--spatial", "--prevalence", "auto", "--sweeps", "300", "--max-sweeps", "300"])
        == 0
    )
    err = capsys.readouterr().err
    assert "map-level index: prevalence" in err and "prevalence (EM" in err
    ds = read_netcdf(out)
    assert {"mapping_index", "mapping_index_cell", "evidence", "in_domain"} <= set(ds.data_vars)
    a = ds["mapping_index"].attrs
    assert {"prevalence", "spatial_coupling", "spatial_range_px", "prevalence_cell"} <= set(a)
    assert {"rhat_max", "ess_bulk_min", "spatial_converged"} <= set(a)
    assert f"R-hat max {a['rhat_max']:.3f}" in err and a["spatial_chains"] == 4
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert np.isfinite(ds["mapping_index"].values).all()
    # a fixed prevalence shifts the per-cell index exactly
    out2 = tmp_path / "o2.nc"
    assert (
        main(
            [
                "classify",
                str(mp),
                "--model",
                str(mpath),
                "--out",
                str(out2),
                "--prevalence",
                "0.2",
                "--quiet",
            ]
        )
        == 0
    )
    d2 = read_netcdf(out2)
    prior = ds["mapping_index_cell"].attrs["prior"]  # the EM estimate of the auto run
    assert prior == pytest.approx(a["prevalence_cell"])
    ok = d2["in_domain"].values == 1
    want = expit(logit(ds["mapping_index_cell"].values[ok]) + logit(0.2) - logit(prior))
    np.testing.assert_allclose(d2["mapping_index"].values[ok], want, rtol=1e-9)


def test_many_maps_go_through_the_batch_runner(model, tmp_path, capsys):
    """The map is the unit of work: two maps on the sync scheduler, one output each."""
    mpath = tmp_path / "m.skops"
    model.save(mpath)
    ins = []
    for seed in (41, 42):
        p = tmp_path / f"map{seed}.nc"
        write_netcdf(simulate_map(SCENE, (12, 12), seed), p)
        ins.append(str(p))
    out = tmp_path / "out"
    out.mkdir()
    argv = ["classify", *ins, "--model", str(mpath), "--out", str(out), "--spatial"]
    fast = ["--sweeps", "200", "--max-sweeps", "200", "--chains", "2"]
    assert main([*argv, *fast, "--scheduler", "sync", "--quiet"]) == 0
    for seed in (41, 42):
        ds = read_netcdf(out / f"map{seed}.nc")
        alone = tmp_path / f"alone{seed}.nc"
        assert (
            main(
                [
                    "classify",
                    str(tmp_path / f"map{seed}.nc"),
                    "--model",
                    str(mpath),
                    "--out",
                    str(alone),
                    "--spatial",
                    *fast,
                    "--quiet",
                ]
            )
            == 0
        )
        # the same seed gives the same posterior, in a batch or alone
        np.testing.assert_array_equal(
            ds["mapping_index"].values, read_netcdf(alone)["mapping_index"].values
        )
    # --out must be a folder with several inputs
    capsys.readouterr()
    assert main(["classify", *ins, "--model", str(mpath), "--out", str(tmp_path / "x.nc")]) == 2
    assert "folder" in capsys.readouterr().err


def test_a_table_with_x_y_gives_the_map_result(model, tmp_path):
    """Second route: the map flattened to a table (rows shuffled) pools the same evidence."""
    ds = simulate_map(SCENE, (10, 12), 43)
    mp = tmp_path / "map.nc"
    write_netcdf(ds, mp)
    cols = [*SCENE.features, "is_cancer"]
    tab = ds[cols].to_dataframe().reset_index().sample(frac=1.0, random_state=0)
    tp = tmp_path / "map.csv"
    write_table(tab, tp)
    st = SpatialSettings(sweeps=200, burn=80, max_sweeps=200, chains=2)
    opts = PoolOptions(spatial=True, spatial_settings=st)
    classify_file(model, mp, tmp_path / "o.nc", options=opts)
    classify_file(model, tp, tmp_path / "o.csv", options=opts)
    m = read_netcdf(tmp_path / "o.nc")["mapping_index"].values
    t = pd.read_csv(tmp_path / "o.csv")
    np.testing.assert_allclose(t["mapping_index"], m[t["y"], t["x"]], rtol=1e-12)
    # a table with holes: the prevalence counts the rows only
    hole = tab.iloc[: len(tab) // 2]
    write_table(hole, tmp_path / "hole.csv")
    res = classify_file(model, tmp_path / "hole.csv", tmp_path / "oh.csv", options=opts)
    assert 0.0 < res.attrs["prevalence"] < 1.0
    assert len(pd.read_csv(tmp_path / "oh.csv")) == len(hole)


def test_rhat_and_ess_are_arviz_s():
    """Second route: ArviZ's rank-normalised split R-hat and bulk ESS (odd lengths too)."""
    az = pytest.importorskip("arviz")
    rng = np.random.default_rng(0)
    for m, n, rho in ((4, 501, 0.9), (4, 200, 0.0), (2, 1001, 0.99), (3, 64, 0.5)):
        e = rng.standard_normal((m, n))
        x = np.empty_like(e)
        x[:, 0] = e[:, 0]
        for t in range(1, n):
            x[:, t] = rho * x[:, t - 1] + e[:, t]
        x += 0.1 * np.arange(m)[:, None]
        r, s = rhat_ess(x)
        assert r == pytest.approx(float(az.rhat(x, method="rank")), rel=1e-10)
        assert s == pytest.approx(float(az.ess(x, method="bulk")), rel=1e-10)
    # a quantity the evidence fixes: converged; chains stuck at different values: not
    assert rhat_ess(np.full((4, 100), 0.3)) == (1.0, 400.0)
    assert rhat_ess(np.repeat(np.arange(4.0)[:, None], 100, axis=1))[0] == np.inf


def _prior_draw(shape, rng):
    """Hyperparameters from the spatial model's whole prior and a map from them."""
    pi = rng.uniform()
    ell = float(np.exp(rng.uniform(0.0, np.log(max(shape)))))
    s = float(np.exp(rng.uniform(*np.log(SD_BOUNDS))))
    z, lr = _simulate_prior_map(shape, pi, ell, s, 1.0, rng)
    return {"fraction": z.mean(), "pi": pi, "range_px": ell, "sd": s}, lr


def test_a_seed_gives_the_same_result_bit_for_bit_in_one_or_two_processes():
    rng = np.random.default_rng(21)
    _, lr = _prior_draw((8, 6), rng)
    st = SpatialSettings(sweeps=60, burn=20, seed=3, max_sweeps=120, ess_target=1e6)
    a = spatial_posterior(lr, settings=st)
    b = spatial_posterior(lr, settings=st)
    c = spatial_posterior(lr, settings=replace(st, workers=2))
    for r in (b, c):
        np.testing.assert_array_equal(a.posterior, r.posterior)
        for k in a.draws:
            np.testing.assert_array_equal(a.draws[k], r.draws[k])
        assert a.attrs() == r.attrs()
    d = spatial_posterior(lr, settings=replace(st, seed=4))
    assert not np.array_equal(a.draws["sd"], d.draws["sd"])


def test_the_run_length_adapts_up_to_its_cap_and_then_names_the_quantities():
    rng = np.random.default_rng(22)
    _, lr = _prior_draw((10, 10), rng)
    # unreachable ESS target: the chains run to the cap and every quantity is named
    st = SpatialSettings(sweeps=100, burn=40, max_sweeps=260, ess_target=1e6, chains=4)
    res = spatial_posterior(lr, settings=st)
    assert res.sweeps == 260 and res.draws["sd"].size == 4 * (260 - 40)
    assert set(res.unconverged) == set(DISPLAY.values())
    msg = res.warning()
    assert all(n in msg for n in DISPLAY.values()) and "260 sweeps" in msg
    a = res.attrs()
    assert a["spatial_converged"] == 0 and a["spatial_sweeps"] == 260
    assert a["rhat_max"] == max(res.rhat.values())
    assert a["ess_bulk_min"] == min(res.ess.values()) < 1e6
    # the diagnostics are those of the draws returned
    r, e = rhat_ess(res.draws["range_px"].reshape(4, -1))
    assert (r, e) == (res.rhat["range_px"], res.ess["range_px"])
    # a target the first run meets: no extension, no warning
    easy = replace(st, ess_target=1.0, rhat_target=10.0)
    res = spatial_posterior(lr, settings=easy)
    assert res.sweeps == 100 and res.warning() is None and res.attrs()["spatial_converged"] == 1
    # a fixed prevalence is not a learned hyperparameter: not checked
    res = spatial_posterior(lr, settings=replace(easy, prevalence=0.3))
    assert "pi" not in res.rhat and np.all(res.draws["pi"] == pytest.approx(0.3))


@pytest.mark.slow
def test_calibration_over_the_whole_prior():
    """A small simulation-based calibration (the full one: benchmarks/bench_spatial_sbc.py):
    maps from the whole prior; the default sampler converges on nearly every map and its
    95 % intervals cover the truth (the sampler before issue 21 missed s on 27 % of maps)."""
    rng = np.random.default_rng(23)
    R = 12
    hits = dict.fromkeys(DISPLAY, 0)
    converged = 0
    for r in range(R):
        truth, lr = _prior_draw((12, 12), rng)
        res = spatial_posterior(lr, settings=SpatialSettings(seed=r))
        converged += not res.unconverged
        summ = {
            "fraction": res.prevalence,
            "pi": res.prior_prevalence,
            "range_px": res.range_px,
            "sd": res.sd,
        }
        for k in hits:
            hits[k] += summ[k]["lo"] <= truth[k] <= summ[k]["hi"]
    # 95 % intervals over 12 maps: ≥ 9 hits unless they are too narrow (P < 0.02)
    assert all(h >= 9 for h in hits.values()), hits
    # the 100-map SBC (docs/spatial.md) converges on 93 %: ≥ 10 of 12 with P ≈ 0.95
    assert converged >= R - 2, converged


def _dense_kernel(ny, nx, ell):
    K = expm(-(ell**2) / 2 * neumann_laplacian(ny, nx))
    return K / (np.trace(K) / K.shape[0])


@pytest.mark.parametrize("shape", [(5, 4), (1, 7), (70, 3)])
def test_the_nuts_density_is_the_gaussian_field_times_the_evidence(shape):
    """Second route for :class:`_FieldDensity`: at a fixed θ, log p(w, θ | x) changes with w
    as log N(g(w); μ1, s² K) + Σ log(Φ(−g) + Φ(g) Λ) does, K the dense matrix exponential of
    the grid Laplacian (the map w → g has a constant Jacobian); g − μ1 has the prior's
    covariance (its quadratic form in (s² K)⁻¹ is |w|²); the small-grid DCT matrices are
    scipy's DCT; the analytic gradient is the central difference (fixed and learned π)."""
    from scipy.special import ndtr

    from brushmap.classify import spatial as sp

    ny, nx = shape
    rng = np.random.default_rng(5)
    L = np.exp(rng.normal(0.0, 1.5, shape))
    L[0, 0] = 1.0  # a cell without evidence
    for fixed in (None, 0.27):
        dens = sp._FieldDensity(L, fixed)
        a = rng.normal(size=shape)
        np.testing.assert_allclose(dens.dct(a), dctn(a, norm="ortho"), atol=1e-12)
        np.testing.assert_allclose(dens.idct(a), idctn(a, norm="ortho"), atol=1e-12)
        x = rng.normal(size=dens.ndim)
        ell, s, pi, _, _ = dens.theta(x)
        assert 1.0 <= ell <= max(ny, nx, 2) and SD_BOUNDS[0] <= s <= SD_BOUNDS[1]
        mu = ndtri(pi) * np.sqrt(1 + s * s)
        # the map w → g − μ1 is linear: its columns M satisfy M Mᵀ = s² K
        x0 = x.copy()
        cols = []
        for i in range(dens.n):
            x0[: dens.n] = 0.0
            x0[i] = 1.0
            cols.append(dens.field(x0).ravel() - mu)
        M = np.array(cols).T
        K = s * s * _dense_kernel(ny, nx, ell)
        np.testing.assert_allclose(M @ M.T, K, atol=1e-10 * np.abs(K).max())
        lps, refs = [], []
        for _ in range(3):
            x[: dens.n] = rng.normal(size=dens.n)
            g = dens.field(x).ravel()
            np.testing.assert_allclose(g, mu + M @ x[: dens.n], atol=1e-10 * s)
            ll = np.sum(np.log(ndtr(-g) + ndtr(g) * L.ravel()))
            lps.append(dens.logp(x)[0])
            refs.append(ll - 0.5 * x[: dens.n] @ x[: dens.n])
        np.testing.assert_allclose(np.diff(lps), np.diff(refs), rtol=1e-9, atol=1e-9)
        lp, grad = dens.logp(x)
        h = 1e-6
        for i in [0, dens.n - 1, *range(dens.n, dens.ndim)]:
            e = np.zeros(dens.ndim)
            e[i] = h
            fd = (dens.logp(x + e)[0] - dens.logp(x - e)[0]) / (2 * h)
            assert grad[i] == pytest.approx(fd, rel=1e-5, abs=1e-6), (fixed, i)
    # far out in the coordinates the density stays finite (no rounding of π or q to 0, 1)
    x = np.zeros(dens.ndim)
    x[dens.n :] = [700.0, -700.0]
    assert np.all(np.isfinite(np.r_[sp._FieldDensity(L, None).logp(np.r_[x, 800.0])[1]]))
    assert np.isfinite(sp._FieldDensity(L, None).logp(np.r_[x, -800.0])[0])


def test_one_cell_gets_its_closed_form_posterior():
    """On a 1 × 1 grid the field is g ~ N(μ, s²), so P(z = 1 | π) = Φ(μ/√(1 + s²)) = π
    whatever s and ℓ, and with π ~ U(0, 1): P(z = 1 | x) = Λ/(1 + Λ), E[π | x] =
    (2Λ + 1)/(3(Λ + 1)), and s and ℓ keep their (log-uniform) prior (KS on thinned draws)."""
    from scipy import stats

    lam = 4.0
    res = spatial_posterior(
        np.array([[math.log(lam)]]), settings=SpatialSettings(seed=2, ess_target=2000)
    )
    assert not res.unconverged and res.divergences == 0
    n_eff = min(res.ess.values())
    tol = 4.0 / math.sqrt(n_eff)
    assert res.posterior[0, 0] == pytest.approx(lam / (1 + lam), abs=tol * 0.5)
    assert res.prior_prevalence["mean"] == pytest.approx(
        (2 * lam + 1) / (3 * (lam + 1)), abs=tol * 0.3
    )
    assert res.prevalence["mean"] == pytest.approx(lam / (1 + lam), abs=tol * 0.5)
    thin = max(1, int(res.draws["sd"].size / n_eff))
    u = (np.log(res.draws["sd"][::thin]) - math.log(SD_BOUNDS[0])) / math.log(
        SD_BOUNDS[1] / SD_BOUNDS[0]
    )
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    v = np.log(res.draws["range_px"][::thin]) / math.log(2.0)
    assert stats.kstest(v, "uniform").pvalue > 1e-3
    # the closed form can fail: a likelihood ratio of 1/4 gives 0.2, not 0.8
    other = spatial_posterior(np.array([[-math.log(lam)]]), settings=SpatialSettings(seed=2))
    assert other.posterior[0, 0] == pytest.approx(1 / (1 + lam), abs=tol * 0.5)


def test_flat_evidence_gives_the_prior():
    """No evidence anywhere (Λ = 1 but in one cell at 1 + 1e-12): the posterior of every
    hyperparameter is its prior — log ℓ and log s uniform within their bounds, π uniform
    (KS on draws thinned to their ESS) — and the index is π's prior mean, 0.5."""
    from scipy import stats

    lr = np.zeros((6, 5))
    res = spatial_posterior(lr, settings=SpatialSettings(seed=4))
    assert res.divergences == 0
    for k, lo, hi in (
        ("range_px", 0.0, math.log(6)),
        ("sd", *np.log(SD_BOUNDS)),
    ):
        d = res.draws[k]
        thin = max(1, int(d.size / res.ess[k]))
        assert stats.kstest((np.log(d[::thin]) - lo) / (hi - lo), "uniform").pvalue > 1e-3, k
    d = res.draws["pi"]
    assert stats.kstest(d[:: max(1, int(d.size / res.ess["pi"]))], "uniform").pvalue > 1e-3
    np.testing.assert_allclose(res.posterior, 0.5, atol=0.05)


def test_a_segment_runs_on_from_where_the_last_one_ended():
    """The adaptive run length appends segments: each starts at the previous one's last
    point (whose θ is its last draw), draws from seeds of its own, and repeats bit for bit."""
    from brushmap.classify import spatial as sp

    rng = np.random.default_rng(8)
    _, lr = _prior_draw((6, 6), rng)
    dens = sp._FieldDensity(np.exp(lr), None)
    seq = np.random.SeedSequence([3, 1])
    x0 = dens.start(0.4, 1.0, np.random.default_rng(0))
    exist = np.ones(lr.shape, bool)
    a = sp._chain((dens, seq, x0, 60, 40, exist, 0, 0.8))
    ell, s, pi, _, _ = dens.theta(a["last"])
    assert (ell, s, pi) == pytest.approx(
        (a["draws"]["range_px"][-1], a["draws"]["sd"][-1], a["draws"]["pi"][-1]), rel=1e-12
    )
    b = sp._chain((dens, seq, a["last"], 30, 40, exist, 1, 0.8))
    c = sp._chain((dens, seq, a["last"], 30, 40, exist, 1, 0.8))
    for k in a["draws"]:
        np.testing.assert_array_equal(b["draws"][k], c["draws"][k])
    assert not np.array_equal(a["draws"]["sd"], b["draws"]["sd"])
    # a run that needs more draws: its segments' draws, in order
    st = SpatialSettings(sweeps=100, burn=40, max_sweeps=300, ess_target=1e6, chains=2, seed=3)
    res = spatial_posterior(lr, settings=st)
    assert res.sweeps == 300 and res.draws["sd"].size == 2 * 260
    # one further segment (the target is out of reach: straight to the cap) with a warm-up
    # of max(burn / 2, min(burn, 50)) = 40 iterations
    assert res.burn == 40 + 40


def test_decisive_evidence_and_extreme_prevalence_stay_finite():
    """|log Λ| = 45 in every cell and a fixed prevalence of 1e-6: a finite index that follows
    the evidence, no silent NaN."""
    rng = np.random.default_rng(9)
    z = rng.random((12, 12)) < 0.5
    lr = np.where(z, 45.0, -45.0)
    st = SpatialSettings(seed=1, sweeps=300, burn=150, max_sweeps=300)
    res = spatial_posterior(lr, settings=st)
    assert np.all(np.isfinite(res.posterior))
    assert np.all(np.where(z, res.posterior > 0.99, res.posterior < 0.01))
    res = spatial_posterior(lr, settings=replace(st, prevalence=1e-6))
    assert np.all(np.isfinite(res.posterior)) and np.isfinite(res.sd["mean"])


def test_a_target_acceptance_outside_its_range_is_refused(capsys):
    with pytest.raises(ValueError, match="target_accept"):
        SpatialSettings(target_accept=1.0)
    argv = ["classify", "x.nc", "--model", "m.skops", "--out", "o.nc", "--spatial"]
    assert main([*argv, "--target-accept", "0.2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--target-accept" in err[0] and "[0.5, 1)" in err[0]
