"""The Bayes ceiling against closed forms.

1. Linear-Gaussian toy: θ ~ N(μ_c, Σ_c), f(θ) = A θ + b, homoscedastic noise σ →
   p(x|c) = N(x; A μ_c + b, A Σ_c Aᵀ + σ² I) exactly; the Monte Carlo estimator
   :func:`mc_log_likelihood` must reproduce it (and the posterior) within its MC error.
2. The real scene with every σ_log set to 0: each class is one cell, so p(x|c) is a
   single Gaussian at that cell's features (computed here independently, through
   ``scene_features`` and ``feature_noise_sd``), and the posterior is analytic.
3. The ceiling's parameter draws are those of ``sample_parameters`` for the same normals.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.special import expit
from scipy.stats import multivariate_normal, norm

from brushmap.data.synthetic.noise import feature_noise_sd
from brushmap.data.synthetic.params import PARAM_COLUMNS, cell_params_from_table
from brushmap.data.synthetic.population import make_population, sample_parameters
from brushmap.forward.features import scene_features
from brushmap.scene import ParamDistribution, load_scene
from brushmap.studies.ceiling import (
    CeilingSettings,
    FeatureDraws,
    bayes_posterior,
    class_parameters,
    mc_log_likelihood,
    scene_feature_draws,
    varying_parameters,
)


def test_linear_gaussian_closed_form():
    rng = np.random.default_rng(3)
    d_theta, d_x = 3, 2
    A = np.array([[1.0, 0.5, -0.3], [0.2, -1.0, 0.8]])
    b = np.array([10.0, -4.0])
    sigma = 0.4
    mus = [np.array([0.0, 0.0, 0.0]), np.array([0.6, -0.4, 0.3])]
    Ls = [np.diag([1.0, 0.7, 0.5]), np.array([[0.8, 0, 0], [0.3, 0.9, 0], [0.1, -0.2, 0.6]])]
    # held-out cells drawn from the generative model itself (half of each class)
    x = np.vstack(
        [
            (mu + rng.standard_normal((200, d_theta)) @ L.T) @ A.T
            + b
            + sigma * rng.standard_normal((200, d_x))
            for mu, L in zip(mus, Ls, strict=True)
        ]
    )
    M = 200_000
    ll_mc, ll_exact = [], []
    for mu, L in zip(mus, Ls, strict=True):
        theta = mu + rng.standard_normal((M, d_theta)) @ L.T
        draws = FeatureDraws(theta @ A.T + b, np.full((M, d_x), sigma))
        ll, ess = mc_log_likelihood(x, draws, chunk_elements=2**22)
        cov = A @ (L @ L.T) @ A.T + sigma**2 * np.eye(d_x)
        exact = multivariate_normal(A @ mu + b, cov).logpdf(x)
        # relative MC error of p̂ is ≈ 1/sqrt(ESS): within 4 of those for 99 % of cells
        # (the far tail, where the draws are sparse, is biased low, as any MC estimate)
        z = np.abs(ll - exact) * np.sqrt(ess)
        assert np.mean(z < 4) > 0.99, np.sort(z)[-5:]
        assert np.median(np.abs(ll - exact)) < 0.005
        ll_mc.append(ll)
        ll_exact.append(exact)
    post_mc = 1 / (1 + np.exp(ll_mc[0] - ll_mc[1]))
    post_exact = 1 / (1 + np.exp(ll_exact[0] - ll_exact[1]))
    assert np.max(np.abs(post_mc - post_exact)) < 0.02
    # the test can fail: a wrong noise sd is caught
    bad = FeatureDraws(draws.mean, np.full((M, d_x), 2.0 * sigma))
    ll_bad, _ = mc_log_likelihood(x, bad)
    assert np.median(np.abs(ll_bad - ll_exact[1])) > 0.1


def test_heteroscedastic_single_component_is_exact():
    x = np.array([[1.0, 2.0], [0.0, -1.0]])
    mu = np.array([[0.5, 1.0]])
    s = np.array([[0.3, 2.0]])
    ll, ess = mc_log_likelihood(x, FeatureDraws(mu, s))
    exact = norm(mu[0], s[0]).logpdf(x).sum(axis=1)
    np.testing.assert_allclose(ll, exact, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ess, 1.0)


def _fixed_scene(scene):
    pops = tuple(
        replace(p, params={k: ParamDistribution(d.median, 0.0) for k, d in p.params.items()})
        for p in scene.populations
    )
    return replace(scene, populations=pops)


def test_point_mass_classes_give_the_analytic_posterior(scene):
    fixed = _fixed_scene(scene)
    ch = list(scene.features)
    cells = make_population(fixed, 2000, 5)
    post = bayes_posterior(fixed, cells, ch, CeilingSettings(n_draws=64, seed=1, float32=False))
    fast = bayes_posterior(fixed, cells, ch, CeilingSettings(n_draws=64, seed=1))
    # independent route: the one cell of each class, its features, Gaussian noise
    logp = {}
    for p in fixed.populations:
        row = {k: np.array([d.median]) for k, d in p.params.items()}
        f = scene_features(fixed, cell_params_from_table(row, fixed.cell), "steady")
        lp = 0.0
        for c in ch:
            sd = feature_noise_sd(c, f[c], fixed.noise, f)
            lp = lp + norm(f[c][0], sd[0]).logpdf(cells[c].to_numpy())
        logp[p.label] = lp + np.log(p.prior)
    exact = expit(logp["cancer"] - logp["normal"])
    np.testing.assert_allclose(post["p_bayes"], exact, rtol=1e-9, atol=1e-12)
    # the float32 kernel: rounding ~1e-7 of the quadratic form
    lo_exact = logp["cancer"] - logp["normal"]
    np.testing.assert_allclose(fast["log_odds"], lo_exact, rtol=1e-4, atol=1e-3)
    # the point-mass classes are well separated: the ceiling is near perfect
    assert ((exact > 0.5) == (cells["label"] == "cancer")).mean() > 0.99


def test_class_parameters_match_sample_parameters(scene):
    label = "cancer"
    n = 500
    # sample_parameters draws z = rng_par.standard_normal((len(PARAM_COLUMNS), n))
    _, rng_par = np.random.default_rng(11).spawn(2)
    z_all = rng_par.standard_normal((len(PARAM_COLUMNS), n))
    var = varying_parameters(scene, label)
    z = np.column_stack([z_all[list(PARAM_COLUMNS).index(k)] for k in var])
    mine = class_parameters(scene, label, z)
    ref = sample_parameters(scene, n, np.random.default_rng(11), labels=np.array([label] * n))
    assert set(var) >= {"brush_density_per_m2", "short_brush_length_m", "e0_Pa"}
    for k in mine.columns:
        np.testing.assert_allclose(mine[k].to_numpy(), ref[k].to_numpy(), rtol=1e-14)


def test_feature_draws_follow_the_population_distribution(scene):
    # second route: the noiseless features of make_population have the same quantiles
    ch = ["qs_force_N", "hf_amplitude_m", "hf_phase_rad"]
    dr = scene_feature_draws(scene, "normal", ch, 2**14, seed=2)
    pop = make_population(scene, 40000, 9, noisy=False)
    pop = pop[pop["label"] == "normal"]
    for j, c in enumerate(ch):
        qa = np.quantile(dr.mean[:, j], [0.1, 0.5, 0.9])
        qb = np.quantile(pop[c], [0.1, 0.5, 0.9])
        np.testing.assert_allclose(qa, qb, rtol=0.03 if c != "hf_phase_rad" else 0.003)


@pytest.mark.parametrize("qmc", [True, False])
def test_ceiling_auc_is_stable_across_seeds(scene, qmc):
    cells = make_population(scene, 600, 21)
    from sklearn.metrics import roc_auc_score

    y = (cells["label"] == "cancer").to_numpy()
    aucs = [
        roc_auc_score(
            y,
            bayes_posterior(scene, cells, scene.features, CeilingSettings(2**13, qmc, seed=s))[
                "p_bayes"
            ],
        )
        for s in (0, 1)
    ]
    assert abs(aucs[0] - aucs[1]) < 0.02
    assert 0.6 < aucs[0] < 0.8


# ------------------------------------------------- draws the steady route refuses (issue 21)
@pytest.fixture(scope="module")
def sphere_big_dither():
    """The cervical scene under a 5 µm sphere pre-indented by 200 nm, dithered by 50 nm:
    the steady route refuses a few draws of each class (the dither is not small against
    their operating indentation), which ``auto`` would send to the reference route."""
    from pathlib import Path

    from brushmap.studies.design import protocol_variant

    path = Path(__file__).parents[2] / "benchmarks" / "scenes" / "cervical_sphere.toml"
    return protocol_variant(load_scene(path), {"protocol.dither_amplitude_m": 50e-9})


COLUMN = load_scene("cervical")


def _sobol_cells(scene, label, n, seed):
    from brushmap.studies.ceiling import _standard_normals

    z = _standard_normals(n, len(varying_parameters(scene, label)), seed, True)
    table = class_parameters(scene, label, z)
    return cell_params_from_table(table, scene.cell, src="test")


def test_features_without_fallback_leave_out_exactly_the_refused_cells(sphere_big_dither):
    from brushmap.forward.features import plan_routes
    from brushmap.forward.system import RouteError
    from brushmap.studies.ceiling import features_without_fallback

    sc = sphere_big_dither
    cell = _sobol_cells(sc, "cancer", 2**13, 2026 + 7919)
    feats, refused = features_without_fallback(sc, cell)
    plan = plan_routes(sc, cell, "auto")
    # second route: the plan's own split; the refused ones are the reference route's
    np.testing.assert_array_equal(refused, plan.route == "reference")
    assert 0 < refused.sum() < 0.01 * cell.n_cells
    reasons = plan.reason[refused]
    assert all("operating indentation" in r for r in reasons)
    # the steady route itself refuses the whole batch and serves the rest, value for value
    with pytest.raises(RouteError, match="operating indentation"):
        scene_features(sc, cell, "steady")
    served = scene_features(sc, cell.take(np.flatnonzero(~refused)), "steady")
    for k, v in feats.items():
        assert np.isnan(v[refused]).all(), k
        np.testing.assert_array_equal(v[~refused], served[k], err_msg=k)
    # no refusal: the very call of auto
    ok = cell.take(np.flatnonzero(~refused)[:500])
    f2, r2 = features_without_fallback(sc, ok)
    assert not r2.any()
    for k, v in scene_features(sc, ok, "auto").items():
        np.testing.assert_array_equal(f2[k], v, err_msg=k)


def test_the_ceiling_without_fallback_gives_refused_draws_zero_weight(sphere_big_dither):
    """log p̂(x | c) = log (1/M) Σ over the served draws only, M counting every draw:
    checked against scipy's logsumexp of the diagonal Gaussians (a second route)."""
    from scipy.special import logsumexp

    from brushmap.studies.ceiling import features_without_fallback

    sc = sphere_big_dither
    ch = ["qs_force_N", "hf_amplitude_m", "hf_phase_rad"]
    M = 2**12
    settings = CeilingSettings(M, seed=5, float32=False, fallback=False)
    cells = make_population(sc, 40, 3)  # the test cells: all on the steady route
    post = bayes_posterior(sc, cells, ch, settings)
    frac = post.attrs["refused_draw_fraction"]
    x = cells[ch].to_numpy()
    for j, label in enumerate(("normal", "cancer")):
        cell = _sobol_cells(sc, label, M, 5 + 7919 * j)
        f, refused = features_without_fallback(sc, cell)
        assert frac[label] == refused.sum() / M
        mu = np.column_stack([f[c][~refused] for c in ch])
        sd = np.column_stack([feature_noise_sd(c, f[c], sc.noise, f)[~refused] for c in ch])
        d = x[:, None, :] - mu[None]
        d[..., 2] = np.angle(np.exp(1j * d[..., 2]))  # the phase on the circle
        want = logsumexp(norm.logpdf(d, 0.0, sd[None]).sum(axis=-1), axis=1) - np.log(M)
        np.testing.assert_allclose(post[f"loglik_{label}"], want, rtol=1e-12, atol=1e-9)
    assert frac["cancer"] > 0  # the test can fail: some draws are refused
    # with the fallback (the default) nothing is left out: the column's refused draws go
    # to the exact route
    col = make_population(COLUMN, 20, 4)
    default = bayes_posterior(COLUMN, col, ch, CeilingSettings(2**8))
    assert default.attrs["refused_draw_fraction"] == {"normal": 0.0, "cancer": 0.0}


def test_recentre_phases_measures_phases_on_the_circle():
    from brushmap.studies.ceiling import recentre_phases

    ch = ["qs_force_N", "hf_phase_rad", "hf_phase_40Hz_rad"]
    x = np.array([[1e-9, -np.pi + 0.002, -2.9], [2e-9, np.pi - 0.010, -2.5]])
    mu = np.array([[1e-9, -np.pi + 0.0026, -2.7], [np.nan, np.nan, np.nan]])
    dr = FeatureDraws(mu, np.ones_like(mu))
    x2, (dr2,) = recentre_phases(ch, x, [dr])
    # the straddling channel: on the circle the two cells are 12 mrad apart, not 2π − 12
    assert abs(x2[0, 1] - x2[1, 1]) == pytest.approx(0.012, abs=1e-12)
    assert abs(x2[0, 1] - dr2.mean[0, 1]) == pytest.approx(0.0006, abs=1e-12)
    assert np.isnan(dr2.mean[1]).all()
    # a channel within π of itself and every other channel: untouched, bit for bit
    np.testing.assert_array_equal(x2[:, [0, 2]], x[:, [0, 2]])
    np.testing.assert_array_equal(dr2.mean[0, [0, 2]], mu[0, [0, 2]])
    assert x[1, 1] == np.pi - 0.010 and mu[0, 1] == -np.pi + 0.0026  # inputs unchanged


def test_sphere_ceiling_sees_cells_whose_phase_wrapped(sphere_big_dither):
    """Under the sphere the HF phase sits 2.6 mrad above −π and the noise wraps 4 % of the
    cells to +π. Their likelihood must be that of the circle: checked against a
    brute-force kernel on the wrapped differences arg e^{i(x − μ)} (a second route)."""
    from scipy.special import logsumexp

    from brushmap.studies.ceiling import features_without_fallback

    sc = sphere_big_dither
    sc = replace(sc, protocol=replace(sc.protocol, dither_amplitude_m=1e-8))  # the default
    cells = make_population(sc, 300, 2)
    ch = ["qs_force_N", "hf_amplitude_m", "hf_phase_rad"]
    wrapped = cells["hf_phase_rad"].to_numpy() > 0
    assert 0 < wrapped.sum() < 0.2 * len(cells)  # the test can fail: some cells wrapped
    M = 2**11
    post = bayes_posterior(sc, cells, ch, CeilingSettings(M, seed=1, float32=False))
    x = cells[ch].to_numpy()
    for j, label in enumerate(("normal", "cancer")):
        f, refused = features_without_fallback(sc, _sobol_cells(sc, label, M, 1 + 7919 * j))
        assert not refused.any()
        mu = np.column_stack([f[c] for c in ch])
        sd = np.column_stack([feature_noise_sd(c, f[c], sc.noise, f) for c in ch])
        d = x[:, None, :] - mu[None]
        d[..., 2] = np.angle(np.exp(1j * d[..., 2]))
        want = logsumexp(norm.logpdf(d, 0.0, sd[None]).sum(axis=-1), axis=1) - np.log(M)
        got = post[f"loglik_{label}"].to_numpy()
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-7)
        assert got[wrapped].min() > -100  # not ≈ −2·10⁷ (2π at 25 mrad)
