"""Batched NUTS against closed forms, and its streams' independence of the batch.

Independent references: Gaussian targets (mean, variance and a quantile are
known exactly), the log-Gamma density (mean ψ(k), variance ψ′(k)), Stan's
published warm-up window schedule, and the sampler's own promise that a
chain's draws do not depend on the other chains of its batch.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import digamma, polygamma

from brushmap.inference.nuts import ChainStreams, NutsSettings, adaptation_windows, sample_nuts


def _gauss(mu, sd):
    def f(x, rows):
        z = (x - mu[rows]) / sd[rows]
        return -0.5 * np.sum(z * z, axis=1), -z / sd[rows]

    return f


def test_stan_window_schedule():
    # Stan's documented schedule for 1000 warm-up iterations: 75 / 25, 50, 100, 200, 500 / 50
    assert adaptation_windows(1000) == [(75, 100), (100, 150), (150, 250), (250, 450), (450, 950)]
    assert adaptation_windows(300) == [(75, 100), (100, 150), (150, 250)]
    assert adaptation_windows(100) == [(15, 90)]
    assert adaptation_windows(19) == []


def test_gaussian_moments_per_chain_scales():
    rng = np.random.default_rng(1)
    B, d = 600, 4
    sd = np.exp(rng.uniform(-2, 2, (B, d)))  # every chain its own scales (×50 apart)
    mu = rng.normal(size=(B, d))
    tr = sample_nuts(
        _gauss(mu, sd),
        mu + sd * rng.uniform(-2, 2, (B, d)),
        NutsSettings(draws=400, tune=300),
        ChainStreams.from_seed(1, np.arange(B), 1),
    )
    z = (tr.position - mu[:, None]) / sd[:, None]
    n = z.size
    assert abs(z.mean()) < 4 / np.sqrt(n)  # draws nearly independent (ESS/draw ≈ 1)
    assert abs(z.var() - 1) < 0.02
    assert abs((z < 1).mean() - 0.841344746) < 0.005
    # adapted metric ≈ the target's variances, step sizes tuned per chain
    assert np.median(tr.inv_mass / sd**2) == pytest.approx(1.0, abs=0.15)
    assert tr.diverging.sum() == 0
    assert 0.7 < tr.accept.mean() < 0.97


def test_log_gamma_non_gaussian():
    # x = log y, y ~ Gamma(k): density exp(k x − eˣ), E x = ψ(k), Var x = ψ′(k)
    rng = np.random.default_rng(2)
    B = 400
    k = np.exp(rng.uniform(np.log(1.0), np.log(20.0), (B, 1)))

    def f(x, rows):
        kk = k[rows]
        return (kk * x - np.exp(x)).sum(axis=1), kk - np.exp(x)

    tr = sample_nuts(
        f,
        np.log(k) + rng.uniform(-1, 1, (B, 1)),
        NutsSettings(),
        ChainStreams.from_seed(2, np.arange(B), 1),
    )
    x = tr.position[..., 0]
    err = (x.mean(axis=1) - digamma(k[:, 0])) / np.sqrt(polygamma(1, k[:, 0]))
    assert abs(err.mean()) < 0.02
    assert err.std() < 0.12  # per-chain error ~ 1/√ESS with ESS ≳ 100 of 500 draws
    assert np.mean(x.var(axis=1) / polygamma(1, k[:, 0])) == pytest.approx(1.0, abs=0.03)


def test_chain_draws_do_not_depend_on_the_batch():
    rng = np.random.default_rng(3)
    B, d = 12, 3
    sd = np.exp(rng.uniform(-1, 1, (B, d)))
    mu = rng.normal(size=(B, d))
    x0 = mu.copy()
    s = NutsSettings(draws=30, tune=40)
    full = sample_nuts(_gauss(mu, sd), x0, s, ChainStreams.from_seed(7, np.arange(B), 1))
    sub = [2, 5, 11]
    part = sample_nuts(
        _gauss(mu[sub], sd[sub]), x0[sub], s, ChainStreams.from_seed(7, np.array(sub), 1)
    )
    np.testing.assert_array_equal(part.position, full.position[sub])
    np.testing.assert_array_equal(part.n_steps, full.n_steps[sub])


def test_streams_are_uniform_and_normal():
    R = ChainStreams.from_seed(0, np.arange(500), 4)
    rows = np.arange(2000)
    u = R.uniform(rows, 2, 5, 0, 50)
    z = R.normal(rows, 2, 5, 0, 50)
    assert abs(u.mean() - 0.5) < 0.003 and abs(u.var() * 12 - 1) < 0.01
    assert abs(z.mean()) < 0.005 and abs(z.var() - 1) < 0.01
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 0.06
    assert not np.array_equal(R.uniform(rows, 2, 6, 0, 1), R.uniform(rows, 2, 5, 0, 1))


def test_stream_kernels_equal_the_numpy_expression():
    """The numba kernels give the documented SplitMix64 expression bit for bit
    (uniforms) and Box–Muller of those uniforms (normals, to rounding of log/cos)."""
    from brushmap.inference.nuts import _GOLDEN, _mix

    R = ChainStreams.from_seed(9, np.array([0, 7, 4095]), 3)
    rows = np.array([8, 0, 3, 3])
    word = (5 << 40) | (11 << 12) | 2
    with np.errstate(over="ignore"):
        ctr = _mix(np.uint64(word) + np.arange(40, dtype=np.uint64) * _GOLDEN)
        v = _mix(R.keys[rows][:, None] ^ ctr[None, :])
    ref = ((v >> np.uint64(11)).astype(np.float64) + 0.5) * 2.0**-53
    np.testing.assert_array_equal(R.uniform(rows, 5, 11, 2, 40), ref)
    z = np.sqrt(-2 * np.log(ref[:, :20])) * np.cos(2 * np.pi * ref[:, 20:])
    np.testing.assert_allclose(R.normal(rows, 5, 11, 2, 20), z, rtol=1e-13, atol=1e-15)


def test_divergences_are_reported_not_hidden():
    # a density that is −∞ beyond |x| > 3: leapfrog steps that leave it diverge
    def f(x, rows):
        lp = -0.5 * np.sum(x * x, axis=1)
        lp = np.where(np.abs(x).max(axis=1) > 3, np.nan, lp)
        return lp, -x

    B = 50
    tr = sample_nuts(
        f,
        np.zeros((B, 2)),
        NutsSettings(draws=200, tune=100),
        ChainStreams.from_seed(4, np.arange(B), 1),
    )
    assert np.isfinite(tr.position).all()
    assert (np.abs(tr.position) <= 3).all()
    assert tr.tune_divergences.sum() + tr.diverging.sum() > 0


def test_bad_start_is_a_clear_error():
    def f(x, rows):
        return np.full(len(x), -np.inf), np.zeros_like(x)

    with pytest.raises(ValueError, match="chain 0 starts"):
        sample_nuts(
            f,
            np.zeros((2, 2)),
            NutsSettings(draws=5, tune=0),
            ChainStreams.from_seed(0, np.arange(2), 1),
        )


def test_map_chunks_do_not_change_the_draws(tmp_path, monkeypatch):
    """Batched NUTS through fit_cells: one in-process batch, three chunks in a run
    folder, and two worker processes (LocalCluster) give the same draws bit for bit."""
    import brushmap.inference.sampling as S
    from brushmap.inference.calibration import synthetic_cells
    from brushmap.inference.model import likelihood_features
    from brushmap.inference.priors import make_prior
    from brushmap.scene import load_scene

    scene = load_scene("cervical")
    prior = make_prior(scene, "population")
    ch = list(likelihood_features(scene))
    df = synthetic_cells(scene, "population", 6, seed=1)[ch]
    df.loc[4, "hf_phase_rad"] = np.nan  # a second channel set
    from brushmap.batch import Runner

    st = S.SamplerSettings.make(draws=40, tune=40, chains=2, seed=3, retries=0)
    one = S.fit_cells(scene, prior, df, ch, st)
    monkeypatch.setattr(S, "BATCH_CELLS", 2)
    sync = Runner("sync", n_workers=1)
    chunked = S.fit_cells(scene, prior, df, ch, st, run_dir=tmp_path / "run", runner=sync)
    np.testing.assert_array_equal(one.psi, chunked.psi)
    np.testing.assert_array_equal(one.r_hat, chunked.r_hat)
    monkeypatch.setattr(S, "MIN_BATCH_CELLS_PER_WORKER", 1)
    par = S.fit_cells(scene, prior, df, ch, st, runner=Runner("local", n_workers=2))
    np.testing.assert_array_equal(one.psi, par.psi)


@pytest.mark.parametrize("scheduler", ["sync", "local"])
def test_progress_follows_the_iterations_on_every_scheduler(tmp_path, monkeypatch, scheduler):
    """``fit_cells`` reports finished cells in fractions as the batched NUTS iterates,
    in chunks run by the runner on ``sync`` (in process, run folder) and ``local``
    (two worker processes, Dask events): the increments are positive, arrive many
    times per chunk, and add up to the number of cells; the draws equal the
    in-process run's."""
    import brushmap.inference.sampling as S
    from brushmap.batch import Runner
    from brushmap.inference.calibration import synthetic_cells
    from brushmap.inference.model import likelihood_features
    from brushmap.inference.priors import make_prior
    from brushmap.scene import load_scene

    scene = load_scene("cervical")
    prior = make_prior(scene, "population")
    ch = list(likelihood_features(scene))
    df = synthetic_cells(scene, "population", 4, seed=1)[ch]
    st = S.SamplerSettings.make(draws=40, tune=40, chains=2, seed=3, retries=0)
    ref = S.fit_cells(scene, prior, df, ch, st)
    monkeypatch.setattr(S, "BATCH_CELLS", 2)
    monkeypatch.setattr(S, "MIN_BATCH_CELLS_PER_WORKER", 1)
    steps: list[float] = []
    runner = Runner(scheduler, n_workers=2 if scheduler == "local" else 1)
    fit = S.fit_cells(
        scene, prior, df, ch, st, runner=runner, run_dir=tmp_path / "run", progress=steps.append
    )
    np.testing.assert_array_equal(ref.psi, fit.psi)
    assert min(steps) > 0
    assert abs(sum(steps) - len(df)) < 1e-9
    # 2 chunks × PROGRESS_STEPS reports of 80 iterations each (every 2nd iteration)
    assert len(steps) >= 2 * 20, len(steps)
