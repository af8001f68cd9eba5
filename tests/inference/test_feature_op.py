"""The curved-tip likelihood as one Op (:mod:`brushmap.inference.feature_op`).

Independent sources:

* the compiled log density against the NumPy log posterior (the forward's own code);
* its gradient against a Richardson-extrapolated central difference of the NumPy log
  posterior (a different step and stencil than the Op's);
* the Op's Jacobian on the column, where PyTensor differentiates the closed forms
  symbolically, against ``pytensor.gradient.jacobian``;
* a phase at the wrap (±π) has the derivative of the unwrapped phase.
"""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.data.synthetic.noise import with_partners
from brushmap.inference import batched
from brushmap.inference.feature_op import RELATIVE_STEP, features_and_jacobian
from brushmap.inference.model import likelihood_features, log_posterior_psi
from brushmap.inference.priors import make_prior, psi_from_z, z_parts_from_psi
from brushmap.inference.steady_pt import (
    _numpy_series_features,
    is_curved_tip,
    series_features,
    steady_constants,
)
from brushmap.scene import load_scene

from .test_segmented_likelihood import segmented_scene

SPHERE = load_scene("cervical").with_contact(shape="sphere", radius_m=5e-6)
TRI = [(i, j) for i in range(4) for j in range(i + 1)]


def _batch(scene, b=24, seed=3):
    """Centres near the broad prior's mean, a diagonal whitening, observations 1 % off
    the forward at the centres, and positions ξ."""
    prior = make_prior(scene, "broad")
    ch = likelihood_features(scene)
    c = steady_constants(scene)
    rng = np.random.default_rng(seed)
    m0, _ = prior.moments()
    centre = psi_from_z(m0)[None, :] + 0.3 * rng.normal(size=(b, 4))
    chol = np.zeros((b, 10))
    for i in range(4):
        chol[:, TRI.index((i, i))] = 0.2
    _, _, (a, g, ai) = z_parts_from_psi(*(centre[:, i] for i in range(4)))
    f = series_features(a, g, ai, c, names=with_partners(ch))
    obs = {k: np.asarray(f[k]) * 1.01 for k in ch}
    xi = rng.normal(size=(b, 4))
    return prior, ch, c, centre, chol, obs, xi


def _numpy_logp(scene, prior, ch, c, centre, obs, xi):
    psi = tuple(centre[:, i] + 0.2 * xi[:, i] for i in range(4))
    return log_posterior_psi(psi, obs, ch, prior, c, scene.noise)


def _richardson_grad(fun, x):
    g = np.zeros_like(x)
    for k in range(x.shape[1]):

        def d(h, k=k):
            e = np.zeros_like(x)
            e[:, k] = h
            return (fun(x + e) - fun(x - e)) / (2 * h)

        g[:, k] = (4 * d(1e-4) - d(2e-4)) / 3
    return g


@pytest.mark.parametrize(
    "scene",
    [SPHERE, segmented_scene().with_contact(shape="sphere", radius_m=5e-6)],
    ids=["force-clamp", "segmented"],
)
def test_compiled_density_of_a_curved_tip_equals_the_numpy_posterior(scene, monkeypatch):
    monkeypatch.setenv("BRUSHMAP_CACHE_DIR", "off")
    prior, ch, c, centre, chol, obs, xi = _batch(scene)
    assert is_curved_tip(c)
    fn, _ = batched.compiled_density(scene, prior, ch)
    lp, grad = fn(xi, centre, chol, *obs.values())
    ref = _numpy_logp(scene, prior, ch, c, centre, obs, xi)
    assert np.all(np.isfinite(lp))
    np.testing.assert_allclose(lp, ref, rtol=1e-12, atol=1e-9)
    num = _richardson_grad(lambda x: _numpy_logp(scene, prior, ch, c, centre, obs, x), xi)
    err = np.max(np.abs(grad - num)) / np.max(np.abs(num))
    assert err < 1e-6, err


def test_jacobian_equals_the_symbolic_one_on_the_column():
    import pytensor
    import pytensor.tensor as pt

    scene = load_scene("cervical")
    c = steady_constants(scene)
    names = with_partners(likelihood_features(scene))
    rng = np.random.default_rng(5)
    a = 10 ** rng.uniform(1.5, 3, 16)
    g = a * 10 ** rng.uniform(0.1, 1.5, 16)
    ai = 10 ** rng.uniform(-2, 1, 16)
    vals, jac = features_and_jacobian(_numpy_series_features, a, g, ai, c, names)
    x = pt.dvector("x")  # one cell at a time: the column graph is closed-form
    f = series_features(x[0], x[1], x[2], c, names=names, xp=pt)
    jf = pytensor.function([x], [pytensor.gradient.grad(f[n], x) for n in names])
    worst = 0.0
    for i in range(len(a)):
        xi = np.array([a[i], g[i], ai[i]])
        for n, row in zip(names, jf(xi), strict=True):
            # d f / d ln x against |f|. The central difference's error is the feature's
            # own rounding noise over h: ε|f|/h ≈ 4e-11 for a clean closed form, but
            # lf_amplitude_m is a small residual of a cancelling DFT sum (relative noise
            # ≈ 1e-12, hence ≈ 3e-7 here); hf_* stay below 1e-8
            scale = max(abs(vals[n][i]), 1e-300) if not n.endswith("_rad") else 1.0
            worst = max(worst, np.max(np.abs((jac[n][i] - row) * xi)) / scale)
    assert worst < 1e-6, worst


def test_phase_at_the_wrap_has_the_unwrapped_derivative():
    c = steady_constants(SPHERE)
    names = with_partners(likelihood_features(SPHERE))
    rng = np.random.default_rng(11)
    a = 10 ** rng.uniform(2, 3, 4000)
    g = a * 10 ** rng.uniform(0.1, 1, 4000)
    ai = 10 ** rng.uniform(-1, 1, 4000)
    phi = series_features(a, g, ai, c, names=names)["hf_phase_rad"]
    i = int(np.argmin(np.pi - np.abs(phi)))  # the cell whose phase is nearest ±π
    assert np.pi - abs(phi[i]) < 1e-2
    _, jac = features_and_jacobian(
        _numpy_series_features, a[i : i + 1], g[i : i + 1], ai[i : i + 1], c, names
    )
    h = 1e-4 * ai[i]
    up = series_features(a[i], g[i], ai[i] + h, c, names=names)["hf_phase_rad"]
    dn = series_features(a[i], g[i], ai[i] - h, c, names=names)["hf_phase_rad"]
    slope = np.angle(np.exp(1j * (up - dn))) / (2 * h)
    assert np.isfinite(jac["hf_phase_rad"]).all()
    np.testing.assert_allclose(jac["hf_phase_rad"][0, 2], slope, rtol=1e-5)
    assert abs(jac["hf_phase_rad"][0, 2]) < 10 / ai[i]  # no 2π/h jump
    assert RELATIVE_STEP < 1e-5
