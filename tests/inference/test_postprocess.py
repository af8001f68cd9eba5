"""Post-processing in the chunks, retries of flagged cells, per-chain streams."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from brushmap.inference.nuts import ChainStreams
from brushmap.inference.posterior import QUANTITIES
from brushmap.inference.postprocess import PostSpec, StreamGenerator, posterior_chunk
from brushmap.inference.priors import make_prior, psi_from_z
from brushmap.scene import load_scene


@pytest.fixture(scope="module")
def cervical():
    scene = load_scene("cervical")
    return scene, make_prior(scene, "population")


def test_stream_generator_is_per_chain(cervical):
    """A cell's numbers do not depend on which other cells share the call."""
    cells = np.arange(6)
    g_all = StreamGenerator(ChainStreams.from_seed(7, cells, 3), phase=5)
    g_one = StreamGenerator(ChainStreams.from_seed(7, cells[[4]], 3), phase=5)
    a1, a2 = g_all.random((6, 3, 50)), g_all.standard_normal((6, 3, 50, 2))
    b1, b2 = g_one.random((1, 3, 50)), g_one.standard_normal((1, 3, 50, 2))
    np.testing.assert_array_equal(a1[4], b1[0])
    np.testing.assert_array_equal(a2[4], b2[0])
    big = StreamGenerator(ChainStreams.from_seed(1, np.arange(500), 4), 6).standard_normal(
        (500, 4, 100)
    )
    assert abs(big.mean()) < 0.01 and abs(big.std() - 1) < 0.01
    with pytest.raises(ValueError, match="cells, chains"):
        g_all.random((5, 3, 2))


def test_posterior_chunk_matches_direct_computation(cervical):
    """Summary of a chunk vs an independent computation (NumPy moments, ArviZ HDI)
    of the same draws; the file arrays are every thin-th draw."""
    import arviz as az

    from brushmap.inference.postprocess import quantities_from_psi

    scene, prior = cervical
    rng = np.random.default_rng(0)
    z = prior.sample_z(3 * 2 * 60, rng).reshape(3, 2, 60, 4) * 0.3 + prior.means[0] * 0.7
    psi = psi_from_z(z)
    prior_q = quantities_from_psi(psi_from_z(prior.sample_z(2000, rng)), scene, prior, rng)
    spec = PostSpec.make(3, 0.9, prior_q, ("qs_force_N", "hf_phase_rad"), seed=11)
    idx = np.array([10, 11, 12])
    out = posterior_chunk(psi, idx, scene, prior, spec)
    gen = StreamGenerator(ChainStreams.from_seed(11, idx, 2), phase=5)
    q = quantities_from_psi(psi, scene, prior, gen)
    for name in QUANTITIES:
        v = q[name].reshape(3, -1)
        np.testing.assert_allclose(out[f"sum__{name}_mean"], v.mean(axis=1), rtol=1e-12)
        np.testing.assert_allclose(out[f"sum__{name}_sd"], v.std(axis=1, ddof=1), rtol=1e-12)
        ref = np.array([az.hdi(v[i], hdi_prob=0.9) for i in range(3)])
        np.testing.assert_allclose(out[f"sum__{name}_hdi_low"], ref[:, 0], rtol=1e-12)
        np.testing.assert_allclose(out[f"sum__{name}_hdi_high"], ref[:, 1], rtol=1e-12)
        np.testing.assert_array_equal(out[f"q__{name}"], q[name][:, :, ::3].astype(np.float32))
    assert out["psi"].shape == (3, 2, 20, 4) and out["pp__qs_force_N"].shape == (3, 2, 20)
    lv = np.log(prior_q["e0_Pa"]).var()
    np.testing.assert_allclose(
        out["sum__e0_Pa_contraction"], 1 - np.log(q["e0_Pa"]).reshape(3, -1).var(axis=1) / lv
    )
    assert np.isfinite(out["pp__hf_phase_rad"]).all()


def _infer(scene, prior, df, cores=1, scheduler="local", **kw):
    """infer_cells with flat sampler values (draws 40, tune 40, 2 chains, seed 3) and
    the runner of ``cores`` on ``scheduler`` (cores 1 without a run folder: in process)."""
    from brushmap.batch import Runner
    from brushmap.inference.run import infer_cells
    from brushmap.inference.sampling import SamplerSettings

    flat = {"draws": 40, "tune": 40, "chains": 2, "seed": 3}
    for k in ("draws", "tune", "chains", "seed", "retries"):
        if k in kw:
            flat[k] = kw.pop(k)
    runner = Runner(scheduler, n_workers=cores) if cores > 1 or "run_dir" in kw else None
    st = SamplerSettings.make(**flat)
    return infer_cells(scene, prior, df, np.arange(len(df)), st, runner=runner, **kw)


def test_chunks_and_workers_give_the_same_summary_and_file(cervical, tmp_path, monkeypatch):
    """Post-processing where the draws were sampled: one batch, three chunks in a
    run folder and two worker processes give the same summary and arrays."""
    import brushmap.inference.sampling as S
    from brushmap.inference.calibration import synthetic_cells
    from brushmap.inference.model import likelihood_features

    scene, prior = cervical
    ch = list(likelihood_features(scene))
    df = synthetic_cells(scene, "population", 6, seed=1)[ch]
    df.loc[4, "hf_phase_rad"] = np.nan  # a second channel set
    df.loc[5, :] = np.nan  # a skipped cell
    one = _infer(scene, prior, df, cores=1, thin=2)
    monkeypatch.setattr(S, "BATCH_CELLS", 2)
    chunked = _infer(scene, prior, df, cores=1, thin=2, run_dir=tmp_path / "r", scheduler="sync")
    monkeypatch.setattr(S, "MIN_BATCH_CELLS_PER_WORKER", 1)
    par = _infer(scene, prior, df, cores=2, thin=2)
    for other in (chunked, par):
        pd.testing.assert_frame_equal(one.summary, other.summary)
        for g in ("posterior", "posterior_predictive", "sample_stats"):
            a, b = one.idata[g], other.idata[g]
            for v in a.data_vars:
                np.testing.assert_array_equal(a[v].values, b[v].values)
    s = one.summary
    assert bool(s.loc[5, "skipped"]) and s.loc[5, "attempts"] == 0
    assert np.isnan(one.idata.posterior["e0_Pa"].values[:, :, 5]).all()
    assert one.idata.posterior.sizes["draw"] == 20


def test_flagged_cells_are_sampled_again(cervical):
    """With retries, exactly the cells that fail the diagnostics are re-run (fresh
    streams, twice the draws); the others keep their draws bit for bit."""
    from brushmap.inference.calibration import synthetic_cells
    from brushmap.inference.model import likelihood_features
    from brushmap.inference.sampling import flagged

    scene, prior = cervical
    ch = list(likelihood_features(scene))
    df = synthetic_cells(scene, "population", 8, seed=2)[ch]
    kw = {"cores": 1, "draws": 300, "tune": 100}
    r0 = _infer(scene, prior, df, retries=0, **kw)
    r1 = _infer(scene, prior, df, retries=1, **kw)
    s0, s1 = r0.summary, r1.summary
    bad = flagged(
        s0["r_hat_max"].to_numpy(), s0["ess_bulk_min"].to_numpy(), s0["divergences"].to_numpy()
    )
    assert 0 < bad.sum() < len(df)  # 2 × 300 draws: some cells fail, some pass
    np.testing.assert_array_equal(s1["attempts"].to_numpy(), np.where(bad, 2, 1))
    assert (s0["attempts"] == 1).all()
    p0 = r0.idata.posterior["psi"].values
    p1 = r1.idata.posterior["psi"].values
    np.testing.assert_array_equal(p0[:, :, ~bad], p1[:, :, ~bad])
    assert not np.array_equal(p0[:, :, bad], p1[:, :, bad])
    assert p1.shape == p0.shape
    # a retried cell's diagnostics are those of its longer chains: better on average
    assert s1.loc[bad, "ess_bulk_min"].mean() > s0.loc[bad, "ess_bulk_min"].mean()
