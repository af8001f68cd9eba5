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
import sys
import time
from pathlib import Path

import numpy as np

os.environ["BRUSHMAP_CACHE_DIR"] = "off"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the test's batch in tests/

from brushmap.data.synthetic.noise import with_partners  # noqa: E402
from brushmap.inference import batched  # noqa: E402
from brushmap.scene import load_scene  # noqa: E402

MR = (
    Path(__file__).resolve().parents[2]
    / "shared/data/afm/microrheology_map4x4_2021-11-05.jpk-force-map"
)


def _inputs(scene, b):
    """The test's batch (tests/inference/test_feature_op.py): centres about the broad
    prior's mean, a diagonal whitening, observations 1 % off the forward, positions ξ."""
    from tests.inference.test_feature_op import _batch

    return _batch(scene, b, seed=0)


def _grad_error(scene, prior, ch, c, centre, chol, obs, xi, grad):
    from tests.inference.test_feature_op import _numpy_logp, _richardson_grad

    num = _richardson_grad(lambda x: _numpy_logp(scene, prior, ch, c, centre, obs, x), xi)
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
        from brushmap.data.afm.measured_scene import derive_scene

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
