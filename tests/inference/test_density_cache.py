"""The compiled density's disk cache: a later process loads what an earlier one compiled."""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.inference import batched
from brushmap.inference.model import log_posterior_psi
from brushmap.inference.priors import make_prior
from brushmap.inference.steady_pt import steady_constants
from brushmap.scene import load_scene

CH = ("qs_force_N", "hf_phase_rad")


def _args(b=16):
    rng = np.random.default_rng(3)
    xi = rng.normal(size=(b, 4))
    centre = np.tile([np.log(30.0), np.log(400.0), 0.5, 1.0], (b, 1))
    chol = np.zeros((b, 10))
    chol[:, [0, 2, 5, 9]] = 0.2
    obs = [np.full(b, 5e-10), np.full(b, -0.3)]
    return xi, centre, chol, obs


def test_disk_cache_round_trip(tmp_path, monkeypatch):
    scene = load_scene("cervical")
    prior = make_prior(scene, "broad")
    monkeypatch.setenv("BRUSHMAP_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(batched, "_DENSITY", {})
    fn, _ = batched.compiled_density(scene, prior, CH)
    files = list(tmp_path.glob("density-*.pkl"))
    assert len(files) == 1
    monkeypatch.setattr(batched, "_DENSITY", {})  # as a new process would start
    fn2, _ = batched.compiled_density(scene, prior, CH)
    assert fn2 is not fn
    xi, centre, chol, obs = _args()
    lp, g = fn(xi, centre, chol, *obs)
    lp2, g2 = fn2(xi, centre, chol, *obs)
    np.testing.assert_array_equal(lp, lp2)
    np.testing.assert_array_equal(g, g2)
    # the loaded function is still the model's density (NumPy route, independent code)
    tri = [(i, j) for i in range(4) for j in range(i + 1)]
    L = np.zeros((len(xi), 4, 4))
    for k, (i, j) in enumerate(tri):
        L[:, i, j] = chol[:, k]
    psi = centre + np.einsum("bij,bj->bi", L, xi)
    ref = log_posterior_psi(
        psi, dict(zip(CH, obs, strict=True)), CH, prior, steady_constants(scene), scene.noise
    )
    np.testing.assert_allclose(lp2, ref, rtol=1e-10)


def test_corrupt_cache_file_is_recompiled(tmp_path, monkeypatch):
    scene = load_scene("cervical")
    prior = make_prior(scene, "broad")
    monkeypatch.setenv("BRUSHMAP_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(batched, "_DENSITY", {})
    batched.compiled_density(scene, prior, CH)
    (path,) = tmp_path.glob("density-*.pkl")
    path.write_bytes(b"not a pickle")
    monkeypatch.setattr(batched, "_DENSITY", {})
    with pytest.warns(UserWarning, match="unreadable"):
        fn, _ = batched.compiled_density(scene, prior, CH)
    xi, centre, chol, obs = _args()
    assert np.isfinite(fn(xi, centre, chol, *obs)[0]).all()
    assert path.stat().st_size > 1000  # rewritten


def test_cache_can_be_switched_off(monkeypatch):
    monkeypatch.setenv("BRUSHMAP_CACHE_DIR", "off")
    assert batched.cache_dir() is None
