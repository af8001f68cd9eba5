"""relax_* of a measured constant-height hold in the likelihood (issue 21 §5), against the
project's NumPy forward route (segmented_features, steady: the hold's closed form on the
piecewise plan) and, for the trigger time, scipy's brentq."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import brentq

from brushmap.data.synthetic.params import cell_params_from_table
from brushmap.forward.segmented import segmented_features
from brushmap.forward.segmented_steady import _approach, hold_relaxation
from brushmap.inference.model import likelihood_features, model_features
from brushmap.inference.priors import make_prior
from brushmap.inference.steady_pt import steady_constants, steady_features
from brushmap.scene import loads_scene

#: like the derived scene of the shared stress-relaxation curves (approach of fixed
#: duration, 30 s hold at constant height), or with a trigger setpoint instead
SCENE_TOML = """
name = "hold-test"
base = "cervical"

[cantilever]
spring_constant_N_per_m = 1.07
contact_area_m2 = 1.5e-10

[measured]
qs_indentation_m = 2e-6

[protocol]
kind = "segmented"

[[protocol.segment]]
type = "approach"
velocity_m_per_s = 2e-5
sample_rate_Hz = 2048.0
APPROACH_END

[[protocol.segment]]
type = "pause"
mode = "constant-height"
duration_s = 30.0
sample_rate_Hz = 256.0
"""

RELAX = ("relax_force_initial_N", "relax_force_final_N", "relax_rate_per_s")


def hold_scene(end: str):
    return loads_scene(SCENE_TOML.replace("APPROACH_END", end), "<test>")


def _cells(scene, n=400, seed=3):
    raw = make_prior(scene, "broad").sample_raw(n, np.random.default_rng(seed))
    raw.pop("class_index")
    return cell_params_from_table(pd.DataFrame(raw), scene.cell, src="test")


def _args(cell):
    return (
        cell.effective_brush_modulus_Pa,
        cell.brush_length_m,
        cell.e0_Pa,
        cell.e1_Pa,
        cell.alpha_per_s,
    )


@pytest.mark.parametrize("end", ["duration_s = 1.0", "setpoint_N = 2e-7"])
def test_hold_channels_equal_the_forward_route_numpy_and_pytensor(end):
    import pytensor
    import pytensor.tensor as pt

    scene = hold_scene(end)
    c = steady_constants(scene)
    assert set(RELAX) <= set(c.feature_names())
    cell = _cells(scene)
    ref = segmented_features(scene, cell, "steady")
    got = steady_features(*_args(cell), c, names=list(RELAX))
    vs = [pt.dvector(n) for n in ("K", "lb", "e0", "e1", "a")]
    graph = steady_features(*vs, c, names=list(RELAX), xp=pt)
    fn = pytensor.function(vs, list(graph.values()))
    ok = np.isfinite(ref["relax_force_final_N"])
    assert ok.mean() > 0.9
    for k, v in zip(graph, fn(*_args(cell)), strict=True):
        for arr in (got[k], v):
            err = np.abs(arr[ok] / ref[k][ok] - 1)
            assert err.max() <= 1e-9, (end, k, err.max())
    if "setpoint" in end:
        np.testing.assert_allclose(got["relax_force_initial_N"], 2e-7, rtol=1e-12)


def test_trigger_time_against_brentq_on_extreme_cells():
    """The Newton root of σ(t) = F_sp/S against brentq, for β t_sp from ≈ 1e-5 to 1e3."""
    scene = hold_scene("setpoint_N = 2e-7")
    c = steady_constants(scene)
    rng = np.random.default_rng(0)
    n = 300
    p1 = 10 ** rng.uniform(-3, 4, n)
    q0 = 10 ** rng.uniform(0, 4, n)
    q1 = q0 * p1 * 10 ** rng.uniform(1e-6, 4, n)  # glassy above relaxed
    L = np.full(n, 10e-6)
    out = hold_relaxation(p1, q0, q1, L, c)
    beta, A0, A1, *_ = _approach(p1, q0, q1, L, c)
    sp = c.setpoint_N / c.contact_area_m2
    for i in range(n):
        t = brentq(lambda t, i=i: A1[i] * t - A0[i] * np.expm1(-beta[i] * t) - sp, 0, 1e9,
                   xtol=1e-300, rtol=1e-15)  # fmt: skip
        F = c.contact_area_m2 * A1[i] * t
        assert out["relax_force_final_N"][i] == pytest.approx(F, rel=1e-10), i


def test_hold_channels_enter_the_likelihood():
    timed = hold_scene("duration_s = 1.0")
    assert set(RELAX) <= set(likelihood_features(timed))
    trig = hold_scene("setpoint_N = 2e-7")
    lik = likelihood_features(trig)
    # the trigger's F(0+) is the setpoint for every cell: predicted, not fitted
    assert "relax_force_final_N" in lik and "relax_rate_per_s" in lik
    assert "relax_force_initial_N" not in lik and "relax_force_initial_N" in model_features(trig)
