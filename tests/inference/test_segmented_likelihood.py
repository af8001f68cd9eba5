"""The likelihood of a measured (segmented) protocol against independent sources.

* the indentation crossing of ``qs_force_N`` (fixed Newton steps,
  :mod:`brushmap.forward.segmented_steady`) against mpmath at 60 digits, on cells far
  outside any prior (βt* from 10⁻⁶ to 10³, g/a up to 10⁶);
* the NumPy and the PyTensor versions of the likelihood's forward map against the
  project's NumPy forward route (:func:`brushmap.forward.segmented.segmented_features`,
  steady: bracketed Newton on the piecewise plan, the complex steady state) to 1e-10 on
  cells of the broad prior;
* the compiled log density against the NumPy log posterior, its gradient against finite
  differences;
* NaN features (an approach that triggers before the indentation: flagged NaN in the
  population table) are missing channels in ``infer``, not data.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from brushmap.data.synthetic.params import cell_params_from_table
from brushmap.forward.segmented import segmented_features
from brushmap.forward.segmented_steady import (
    NEWTON_STEPS,
    approach_force_at_indentation,
    reaches_indentation,
)
from brushmap.inference.model import likelihood_features
from brushmap.inference.priors import make_prior
from brushmap.inference.steady_pt import (
    SegmentedConstants,
    series_features,
    series_moduli,
    steady_constants,
    steady_features,
)
from brushmap.scene import loads_scene

#: A measured protocol like the shared microrheology map's derived scene (approach to
#: a trigger, constant-force pause, modulations with measured excitation, lever drag).
SCENE_TOML = """
name = "segmented-test"
base = "cervical"

[cantilever]
spring_constant_N_per_m = 0.0097
damping_N_s_per_m2 = 0.04
contact_area_m2 = 3e-12

[noise]
amplitude_m = 1e-10

[measured]
qs_indentation_m = 1.9e-7

[protocol]
kind = "segmented"

[[protocol.segment]]
type = "approach"
velocity_m_per_s = 4e-6
setpoint_N = SETPOINT
sample_rate_Hz = 2000.0

[[protocol.segment]]
type = "pause"
mode = "constant-force"
duration_s = 0.5
sample_rate_Hz = 2048.0

[[protocol.segment]]
type = "modulation"
frequency_Hz = 100.0
amplitude_m = 1.02e-8
periods = 20
sample_rate_Hz = 20000.0

[[protocol.segment]]
type = "modulation"
frequency_Hz = 1.0
amplitude_m = 1.05e-8
periods = 5
sample_rate_Hz = 200.0

[[protocol.segment]]
type = "modulation"
frequency_Hz = 10.0
amplitude_m = 1.03e-8
periods = 20
sample_rate_Hz = 2000.0
"""


def segmented_scene(setpoint_N: float = 5e-10):
    return loads_scene(SCENE_TOML.replace("SETPOINT", repr(setpoint_N)), "<test>")


@pytest.fixture(scope="module")
def scene():
    return segmented_scene()


@pytest.fixture(scope="module")
def broad_cells(scene):
    """2000 cells of the broad prior (the range the sampler explores)."""
    raw = make_prior(scene, "broad").sample_raw(2000, np.random.default_rng(7))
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


def _rel(name, got, ref):
    if name.endswith("_rad"):
        return np.abs(np.angle(np.exp(1j * (got - ref))))
    return np.abs(got - ref) / np.abs(ref)


def test_likelihood_features_of_a_segmented_scene(scene):
    c = steady_constants(scene)
    assert isinstance(c, SegmentedConstants)
    assert c.amplitudes_m == (1.02e-8, 1.05e-8, 1.03e-8)
    assert likelihood_features(scene) == scene.features  # qs + every modulation's pair


def test_newton_crossing_matches_mpmath(scene):
    """qs_force_N of fixed Newton steps from the Padé/asymptote start vs a 60-digit root,
    on series moduli far outside any prior; NEWTON_STEPS has two steps to spare."""
    mp = pytest.importorskip("mpmath")
    c = steady_constants(scene)
    rng = np.random.default_rng(2)
    n = 150
    a = 10 ** rng.uniform(0, 6, n)
    g = a * (1 + 10 ** rng.uniform(-6, 6, n))
    ai = 10 ** rng.uniform(-4, 4, n)
    L = 8e-6
    p1, q0, q1 = 1 / ai, a, g / ai
    mp.mp.dps = 60
    S, k, v, d = c.contact_area_m2, c.spring_constant_N_per_m, c.velocity_m_per_s, 1.9e-7
    exact, bt = np.empty(n), np.empty(n)
    for i in range(n):
        P1, Q0, Q1, LL = mp.mpf(1) / mp.mpf(ai[i]), mp.mpf(a[i]), mp.mpf(g[i]) / mp.mpf(ai[i]), L
        h = S / (k * LL)
        beta = (1 + Q0 * h) / (P1 + Q1 * h)
        A1 = Q0 * v / (LL * (1 + Q0 * h))
        A0 = (v / LL) * (Q1 - Q0 * P1) / (1 + Q0 * h) ** 2

        def sig(t, A0=A0, A1=A1, beta=beta):
            return A0 * (-mp.expm1(-beta * t)) + A1 * t

        def f(t, sig=sig):
            return v * t - S / k * sig(t) - d

        hi = (d + S / k * A0) / (v / (1 + Q0 * h))
        t = mp.findroot(f, (mp.mpf(0), hi), solver="anderson")
        exact[i], bt[i] = float(S * sig(t)), float(beta * t)
    assert bt.min() < 1e-4 and bt.max() > 1e2  # both limits of the exponential covered
    for steps, tol in ((NEWTON_STEPS - 2, 1e-10), (NEWTON_STEPS, 1e-10)):
        F = approach_force_at_indentation(p1, q0, q1, L, c, steps=steps)
        assert np.max(np.abs(F / exact - 1)) < tol, steps


def test_numpy_and_pytensor_equal_the_forward_route(scene, broad_cells):
    """NumPy and PyTensor versions of the likelihood's map vs the project's forward route
    (segmented_features, steady) to 1e-10, raw and series-moduli forms; the trigger:
    where the forward route gives NaN, the approach does not reach δ* before it."""
    import pytensor
    import pytensor.tensor as pt

    cell = broad_cells
    ref = segmented_features(scene, cell, "steady")
    c = steady_constants(scene)
    got = steady_features(*_args(cell), c)
    vs = [pt.dvector(n) for n in ("K", "lb", "e0", "e1", "a")]
    graph = steady_features(*vs, c, xp=pt)
    fn = pytensor.function(vs, list(graph.values()))
    sm = series_moduli(cell.effective_brush_modulus_Pa, cell.e0_Pa, cell.e1_Pa, cell.alpha_per_s)
    ser = series_features(*sm, c)
    ok = np.isfinite(ref["qs_force_N"])
    assert 0.5 < ok.mean() < 1.0  # the prior reaches past the trigger too
    np.testing.assert_array_equal(reaches_indentation(got["qs_force_N"], c), ok)
    # the forward route evaluates σ = A₀ + (0 − A₀)e^{−βt}: rounding eps·A₀/σ(t*), which
    # reaches 1e-10 where βt* ≲ 1e-6 (a relaxation time ≫ the approach); there the
    # reference is mpmath (this module uses expm1)
    from brushmap.forward import cell as _cell
    from brushmap.forward.segmented_steady import _approach

    lv = scene.cell.cell_length_m
    p1, q0, q1 = _cell.operators(*_args(cell)[:1], cell.e0_Pa, cell.e1_Pa, cell.alpha_per_s,
                                 cell.brush_length_m, lv)  # fmt: skip
    L = cell.brush_length_m + lv
    _, A0, _, _, _, _ = _approach(p1, q0, q1, L, c)
    sharp = ok & (np.finfo(float).eps * A0 * c.contact_area_m2 / ref["qs_force_N"] < 1e-12)
    assert sharp.mean() > 0.9
    for k, v in zip(graph, fn(*_args(cell)), strict=True):
        m = sharp if k == "qs_force_N" else ok
        for arr in (got[k], v, ser[k]):
            err = _rel(k, arr[m], ref[k][m])
            assert err.max() <= 1e-10, (k, err.max())
    blunt = np.nonzero(ok & ~sharp)[0][:20]
    if blunt.size:
        mp = pytest.importorskip("mpmath")
        mp.mp.dps = 50
        S, kc, v, d = c.contact_area_m2, c.spring_constant_N_per_m, c.velocity_m_per_s, 1.9e-7
        for i in blunt:
            P1, Q0, Q1, LL = (mp.mpf(float(x[i])) for x in (p1, q0, q1, L))
            h = S / (kc * LL)
            beta = (1 + Q0 * h) / (P1 + Q1 * h)
            A1 = Q0 * v / (LL * (1 + Q0 * h))
            a0 = (v / LL) * (Q1 - Q0 * P1) / (1 + Q0 * h) ** 2

            def sig(t, a0=a0, A1=A1, beta=beta):
                return a0 * (-mp.expm1(-beta * t)) + A1 * t

            t = mp.findroot(lambda t, sig=sig: v * t - S / kc * sig(t) - d, mp.mpf(d) / v)
            exact = float(S * sig(t))
            assert abs(got["qs_force_N"][i] / exact - 1) < 1e-12


def test_compiled_density_equals_numpy_and_its_gradient(scene):
    """The batched NUTS density (compiled, numba) vs the NumPy log posterior, and its
    gradient vs central differences, for observed values of a real-looking cell."""
    from brushmap.inference.batched import compiled_density
    from brushmap.inference.model import log_posterior_psi
    from brushmap.inference.priors import psi_from_z, z_from_psi

    prior = make_prior(scene, "broad")
    ch = tuple(likelihood_features(scene))
    c = steady_constants(scene)
    rng = np.random.default_rng(3)
    z = prior.sample_z(64, rng) * 0.3 + 0.7 * prior.means[0]
    psi = psi_from_z(z)
    _, _, (a, g, ai) = z_from_psi(psi[:1])
    truth = series_features(a, g, ai, c, names=ch)
    obs = {
        k: np.repeat(v, 64) * (1.01 if not k.endswith("_rad") else 1.0) for k, v in truth.items()
    }
    fn, _ = compiled_density(scene, prior, ch)
    centre = np.zeros((64, 4))
    chol = np.zeros((64, 10))
    tri = [(r, q) for r in range(4) for q in range(r + 1)]
    for j, (r, q) in enumerate(tri):
        if r == q:
            chol[:, j] = 1.0
    lp, grad = fn(psi.copy(), centre, chol, *[obs[k] for k in ch])
    ref = log_posterior_psi(psi, obs, ch, prior, c, scene.noise)
    np.testing.assert_allclose(lp, ref, rtol=1e-10, atol=1e-8)
    h = 1e-6
    for i in range(4):
        e = np.zeros(4)
        e[i] = h
        fd = (
            log_posterior_psi(psi + e, obs, ch, prior, c, scene.noise)
            - log_posterior_psi(psi - e, obs, ch, prior, c, scene.noise)
        ) / (2 * h)
        np.testing.assert_allclose(grad[:, i], fd, rtol=2e-4, atol=1e-3 * np.abs(fd).max())


def test_nan_features_are_missing_channels_not_data(tmp_path):
    """A population of a segmented scene whose trigger stops some approaches before δ*
    has NaN qs_force_N there (flagged in its notes); infer samples those cells on their
    other channels, and the PPC marks qs_force_N as not checked for them."""
    from brushmap.data.synthetic.population import make_population
    from brushmap.inference.run import infer_cells
    from brushmap.inference.sampling import SamplerSettings

    sc = segmented_scene(setpoint_N=1.5e-11)  # about the median force at δ*
    df = make_population(sc, 40, 5)
    nan = df["qs_force_N"].isna().to_numpy()
    assert 0 < nan.sum() < 40
    assert any("qs_indentation_m" in n for n in df.attrs.get("notes", []))
    ch = list(likelihood_features(sc))
    res = infer_cells(
        sc,
        make_prior(sc, "broad"),
        df[ch],
        df["cell_id"].to_numpy(),
        SamplerSettings.make(method="laplace", draws=50, chains=2),
    )
    s = res.summary
    assert not s["skipped"].any()
    with_qs = s["channels"].str.contains("qs_force_N").to_numpy()
    np.testing.assert_array_equal(with_qs, ~nan)
    assert np.isnan(s.loc[nan, "ppc_qs_force_N_pit"]).all()
    assert np.isfinite(s.loc[~nan, "ppc_qs_force_N_pit"]).all()
    assert (s.loc[nan, "ppc_channels"] == len(ch) - 1).all()
    assert np.isfinite(s["glassy_series_modulus_Pa_mean"]).all()


def test_stage_check_sees_the_setpoint_stress():
    """A measured protocol holds its setpoint stress F_sp/S (here 167 Pa): refused when the
    prior's cells reach stage 2 below it ([cell] ε_c with a low critical stress), not
    when the broad prior's brush has one stage."""
    import dataclasses

    from brushmap.inference.run import _stage_check, critical_stress_floor_Pa
    from brushmap.inference.steady_pt import StageTwoError

    sc = segmented_scene()
    feats = pd.DataFrame({"qs_force_N": [1e-11]})
    assert critical_stress_floor_Pa(sc, prior=make_prior(sc, "broad")) == np.inf
    _stage_check(feats, np.array([0]), sc, make_prior(sc, "broad"))
    two = dataclasses.replace(
        sc,
        cell=dataclasses.replace(
            sc.cell, critical_brush_strain=0.05, brush_stiffness_stage2_N_per_m=0.05
        ),
    )
    floor = critical_stress_floor_Pa(two, prior=make_prior(two, "broad"))
    assert 0 < floor < 167  # σ_c = λ C k_b l_b ε_c of the broad prior's cells, 0.1 % quantile
    with pytest.raises(StageTwoError, match="setpoint stress"):
        _stage_check(feats, np.array([0]), two, make_prior(two, "broad"))


def test_broad_prior_of_a_measured_scene_is_a_decade_wide():
    """The broad prior of a segmented scene: the base scene's centres for e₀, e₁, α with
    σ_log ≥ ln 10 (its populations are the base's placeholder); synthetic scenes keep
    their own spread (priors module docstring)."""
    import math

    from brushmap.inference.priors import BROAD_SLS_SIGMA_LOG
    from brushmap.scene import load_scene

    cerv = make_prior(load_scene("cervical"), "broad")
    seg = make_prior(segmented_scene(), "broad")
    np.testing.assert_allclose(seg.means, cerv.means, rtol=1e-12)
    np.testing.assert_allclose(seg.sds[:, 0], cerv.sds[:, 0], rtol=1e-12)  # brush block
    np.testing.assert_allclose(seg.sds[:, 1:], BROAD_SLS_SIGMA_LOG, rtol=1e-12)
    assert BROAD_SLS_SIGMA_LOG == pytest.approx(math.log(10))
    assert cerv.sds[0, 3] == pytest.approx(0.25)  # cervical's α spread, unchanged
