"""The curved-tip log density as one Op (:mod:`brushmap.inference.feature_op`): compile
time and cost per gradient, beside the column's symbolic density, in one run.

Run as ``PYTHONPATH=. python benchmarks/bench_curved_tip_density.py [--rows B]
[--unrolled]``. Prints, per scene (the cervical column, the cervical scene under a
5 µm sphere, and the shared microrheology map's derived sphere scene with its 11
likelihood channels):

* compile seconds of the batched density and its gradient (cache off);
* seconds per call (density + gradient) on ``B`` rows, best of 5, and per row;
* the gradient's largest relative error against a Richardson-extrapolated central
  difference of the NumPy log posterior (steps 1e-4 and 2e-4 in ξ).

``--unrolled`` also compiles the force-clamp sphere's density with PyTensor's own
gradient of the unrolled graph (the route before the Op; minutes) for the ratio.
Quoted in docs/measured_physics.md ("infer on the microrheology map").
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import numpy as np

os.environ["BRUSHMAP_CACHE_DIR"] = "off"

from brushmap.data.noise import with_partners  # noqa: E402
from brushmap.inference import batched  # noqa: E402
from brushmap.inference.model import likelihood_features, log_posterior_psi  # noqa: E402
from brushmap.inference.priors import make_prior, psi_from_z, z_parts_from_psi  # noqa: E402
from brushmap.inference.steady_pt import series_features, steady_constants  # noqa: E402
from brushmap.scene import load_scene  # noqa: E402

MR = (
    Path(__file__).resolve().parents[2]
    / "shared/data/afm/microrheology_map4x4_2021-11-05.jpk-force-map"
)
TRI = [(i, j) for i in range(4) for j in range(i + 1)]


def _inputs(scene, b, seed=0):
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
    return prior, ch, c, centre, chol, obs, rng.normal(size=(b, 4))


def _grad_error(scene, prior, ch, c, centre, chol, obs, xi, grad):
    def lp(x):
        psi = tuple(centre[:, i] + 0.2 * x[:, i] for i in range(4))
        return log_posterior_psi(psi, obs, ch, prior, c, scene.noise)

    num = np.zeros_like(xi)
    for k in range(4):

        def d(h, k=k):
            e = np.zeros_like(xi)
            e[:, k] = h
            return (lp(xi + e) - lp(xi - e)) / (2 * h)

        num[:, k] = (4 * d(1e-4) - d(2e-4)) / 3
    return float(np.max(np.abs(grad - num)) / np.max(np.abs(num)))


def measure(label, scene, b):
    prior, ch, c, centre, chol, obs, xi = _inputs(scene, b)
    batched._DENSITY.clear()
    t0 = time.perf_counter()
    fn, _ = batched.compiled_density(scene, prior, ch)
    tc = time.perf_counter() - t0
    args = (xi, centre, chol, *obs.values())
    fn(*args)
    best = min(_timed(fn, args) for _ in range(5))
    _, grad = fn(*args)
    err = _grad_error(scene, prior, ch, c, centre, chol, obs, xi, grad)
    print(
        f"{label:34s} channels {len(ch):2d}  compile {tc:7.1f} s  call {best * 1e3:8.2f} ms "
        f"({best / b * 1e6:7.1f} us/row)  grad rel err {err:.1e}"
    )
    return tc, best


def _timed(fn, args):
    t = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=256, help="rows per call (cells x chains)")
    ap.add_argument("--unrolled", action="store_true", help="also the unrolled graph (minutes)")
    a = ap.parse_args()
    col = load_scene("cervical")
    sph = col.with_contact(shape="sphere", radius_m=5e-6)
    measure("cervical column (symbolic)", col, a.rows)
    _, t_sph = measure("cervical sphere (Op)", sph, a.rows)
    if MR.is_file():
        from brushmap.data.measured_scene import derive_scene

        mr = derive_scene([MR], tip_radius_m=5e-6).scene
        # the 11 channels infer keeps: the 300 Hz pair is outside the broad prior
        keep = tuple(ch for ch in mr.features if "300Hz" not in ch)
        mr = dataclasses.replace(mr, channels=keep)
        measure("microrheology sphere (Op)", mr, a.rows)
    if a.unrolled:
        import pytensor
        import pytensor.tensor as pt

        from brushmap.inference.steady_pt import _features

        prior, ch, c, centre, chol, obs, xi = _inputs(sph, a.rows)
        x = [pt.dvector(n) for n in ("a", "g", "ai")]
        f = _features(1.0 / x[2], x[0], x[1] / x[2], c.cell_length_m, c, with_partners(ch), pt)
        cost = sum(f[k].sum() for k in ch)
        t0 = time.perf_counter()
        fn = pytensor.function(x, [cost, *pytensor.grad(cost, x)], mode="NUMBA")
        print(f"cervical sphere (unrolled graph)   compile {time.perf_counter() - t0:7.1f} s")
        del fn


if __name__ == "__main__":
    main()
