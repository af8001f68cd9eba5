"""The PyMC model's log density against the NumPy one, and the vectorised Laplace fit."""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.data.synthetic.population import make_population
from brushmap.inference.laplace import fit_laplace
from brushmap.inference.model import build_model, log_posterior_psi, whitening_data
from brushmap.inference.priors import make_prior, psi_from_z, z_from_raw
from brushmap.inference.steady_pt import steady_constants
from brushmap.scene import load_scene

CH = ("qs_force_N", "hf_amplitude_m", "hf_phase_rad", "lf_amplitude_m")


@pytest.fixture(scope="module")
def cells():
    scene = load_scene("cervical")
    return scene, make_population(scene, 400, 4)


def test_pymc_logp_equals_numpy(cells):
    scene, df = cells
    prior = make_prior(scene, "population")
    spec = build_model(scene, CH, prior)
    m = spec.model
    f = m.compile_logp(sum=True, jacobian=False)
    rng = np.random.default_rng(0)
    c = steady_constants(scene)
    for i in range(3):
        centre = rng.normal([5.0, 2.0, 0.0, 1.0], 0.3)
        L = np.tril(rng.normal(0, 0.1, (4, 4))) + np.diag([0.01, 0.2, 0.5, 0.5])
        xi = rng.normal(size=4)
        data = whitening_data(centre, L)
        data.update({spec.data_names[ch]: float(df[ch].iloc[i]) for ch in CH})
        for k, v in data.items():
            m.set_data(k, np.float64(v))
        got = f({f"xi_{j}": xi[j] for j in range(4)})
        obs = {ch: float(df[ch].iloc[i]) for ch in CH}
        ref = log_posterior_psi(centre + L @ xi, obs, CH, prior, c, scene.noise)
        np.testing.assert_allclose(got, ref, rtol=1e-10)


def test_laplace_mode_and_coverage(cells):
    scene, df = cells
    prior = make_prior(scene, "population")
    fit = fit_laplace(scene, prior, {c: df[c].to_numpy() for c in CH}, CH)
    assert fit.converged.mean() > 0.99
    raw = {k: df[k].to_numpy() for k in df.columns}
    truth = psi_from_z(z_from_raw(raw, prior.log_area_ratio))
    sd = np.sqrt(np.diagonal(fit.cov, axis1=1, axis2=2))
    cover = (np.abs(truth - fit.mode) / sd < 1.645).mean(axis=0)
    # informed axes: Gaussian enough that the 90 % interval covers ~90 %
    assert np.all((cover[:2] > 0.84) & (cover[:2] < 0.96)), cover
    # ψ₀ (the glassy series modulus) is set by the HF channels: with the revised noise
    # model (MODEL.md §7: 2 % gain on A, sd(φ) ≈ 0.025 rad) to about 3 %;
    # the prior-only axes keep prior-like widths
    assert np.median(sd[:, 0]) < 0.05 and np.median(sd[:, 3]) > 0.3
    # a missing channel is dropped, not an error
    obs = {c: df[c].to_numpy().copy() for c in CH}
    obs["hf_phase_rad"][:5] = np.nan
    fit2 = fit_laplace(scene, prior, obs, CH)
    assert np.all(np.isfinite(fit2.mode)) and np.all(sd[:5, 0] < np.sqrt(fit2.cov[:5, 0, 0]))
