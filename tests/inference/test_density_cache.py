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


_BITS_SCRIPT = """
import hashlib, sys
import numpy as np
from brushmap.inference import batched
from brushmap.inference.calibration import synthetic_cells
from brushmap.inference.model import likelihood_features
from brushmap.inference.priors import make_prior
from brushmap.scene import load_scene

scene = load_scene("cervical")
prior = make_prior(scene, "population")
ch = tuple(likelihood_features(scene))
fn, _ = batched.compiled_density(scene, prior, ch)
rng = np.random.default_rng(0)
b = 64
xi = rng.standard_normal((b, 4))
centre = rng.standard_normal((b, 4)) * 0.1 + np.array([0, 0, 5, -2.0])
chol = np.tile(np.array([1, 0, 1, 0, 0, 1, 0, 0, 0, 1.0]) * 0.1, (b, 1))
df = synthetic_cells(scene, "population", b, seed=1)
obs = [np.ascontiguousarray(df[c].to_numpy(np.float64)) for c in ch]
lp, g = fn(xi, centre, chol, *obs)
sys.stdout.write(hashlib.sha256(lp.tobytes() + g.tobytes()).hexdigest())
"""


@pytest.mark.slow
def test_density_bits_do_not_depend_on_pytensors_numba_cache(tmp_path):
    """Issue 23 §3, the first-run difference: with a new PyTensor numba cache (a fresh
    install, or new model source), the first process compiles every kernel, the later
    ones load them. The density's (logp, gradient) must be the same bits in the first
    process (cold), in a process that loads the pickled density (a Dask worker) and in
    one that compiles it again (``BRUSHMAP_CACHE_DIR=off``). With numba's fast-math on
    (PyTensor's default) the cold process gave other bits than the two later ones: 124
    of these 320 values differed (see batched.py, "no fast-math")."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    base = {
        **os.environ,
        "PYTHONPATH": str(root),
        "PYTENSOR_FLAGS": f"base_compiledir={tmp_path / 'pytensor'}",
    }

    def bits(cache: str) -> str:
        r = subprocess.run(
            [sys.executable, "-c", _BITS_SCRIPT],
            capture_output=True,
            text=True,
            env={**base, "BRUSHMAP_CACHE_DIR": cache},
            timeout=1800,
        )
        assert r.returncode == 0, r.stderr
        return r.stdout.strip()

    cold = bits(str(tmp_path / "bm"))  # every kernel compiled here, the density pickled
    loaded = bits(str(tmp_path / "bm"))  # the pickle loaded, kernels from the cache
    again = bits("off")  # compiled again, kernels from the cache
    assert cold == loaded == again
