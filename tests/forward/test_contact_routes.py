"""Curved tips (sphere, cone, pyramid) on the paper's routes (MODEL.md §10; issue 20 §1).

Independent sources: the elastic closed form (Hertz with the lever in series, brentq),
the Lee–Radok convolution of an SLS under a constant-rate ramp (scipy quad), scipy's
Radau integrator, the column's own closed forms (n = 1), and the reference route (the
nonlinear contact in full) for the linearised modulation and a stage switch.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from brushmap.forward.cell import CellLaw, CellParams, tip_stage_operators
from brushmap.forward.contact import ContactLaw, contact_law
from brushmap.forward.contact_steady import (
    contact_steady_features,
    contact_steady_setup,
    glassy_indentation_m,
)
from brushmap.forward.features import (
    drives,
    plan_routes,
    scene_features,
    scene_features_routed,
    spectral_features,
)
from brushmap.forward.reference import reference
from brushmap.forward.steady import steady_setup
from brushmap.forward.system import RouteError
from brushmap.scene import load_scene

CERVICAL = load_scene("cervical")
#: the test scene: the cervical force-clamp protocol under a 5 µm sphere, pre-indented
#: by a 200 nm step (the paper's ramp from the contact point is refused, see below)
SPHERE = CERVICAL.with_contact(shape="sphere", radius_m=5e-6).with_protocol(step_m=200e-9)


def cells(n: int = 3, **kw) -> CellParams:
    base = dict(
        brush_density_per_m2=np.array([300e12, 180e12, 250e12])[:n],
        brush_stiffness_N_per_m=0.01,
        brush_length_m=np.array([2.4e-6, 2.6e-6, 2.0e-6])[:n],
        area_ratio=1e-4,
        cell_length_m=8e-6,
        e0_Pa=np.array([230.0, 120.0, 400.0])[:n],
        e1_Pa=np.array([210.0, 300.0, 90.0])[:n],
        alpha_per_s=np.array([0.125, 0.3, 0.05])[:n],
    )
    base.update(kw)
    return CellParams.from_arrays(**base)


def stage1(scene, cell):
    # the operators a curved tip acts with: the series modulus (tip_stage_operators)
    ops = tip_stage_operators(cell, CellLaw.of(scene.cell), curved=scene.contact.shape != "column")
    p1, q0, q1, _ = ops.select(np.zeros(cell.n_cells, dtype=np.int64))
    return p1, q0, q1, ops


def test_n1_reproduces_the_column_route():
    """The curved-tip route with n = 1 and c = S/L is the column's steady route."""
    cell = cells()
    col = scene_features(CERVICAL, cell, "steady")
    c = steady_setup(CERVICAL)
    p1, q0, q1, ops = stage1(CERVICAL, cell)
    cs = contact_steady_setup(ContactLaw("column", 1.0, 1.0, c.contact_area_m2, 0.0), steps=64)
    got = contact_steady_features(
        p1, q0, q1, c, cs, prefactor=c.contact_area_m2 / ops.total_length_m
    )
    np.testing.assert_allclose(got["qs_force_N"], col["qs_force_N"], rtol=1e-5)
    np.testing.assert_allclose(got["hf_amplitude_m"], col["hf_amplitude_m"], rtol=1e-6)
    np.testing.assert_allclose(got["hf_phase_rad"], col["hf_phase_rad"], atol=1e-8)
    # the column's slow transient takes the beam quasi-static at s_p and the Laplace
    # transform of the sine; this route the steady U (beam dynamics at ω): O((ω/ω₁)²)
    np.testing.assert_allclose(got["lf_amplitude_m"], col["lf_amplitude_m"], rtol=2e-3)
    np.testing.assert_array_equal(got["peak_interval_Hz"], col["peak_interval_Hz"])


@pytest.mark.parametrize("shape", ["sphere", "cone", "pyramid"])
def test_elastic_ramp_is_the_elastic_law_with_the_lever_in_series(shape):
    """e₁ = 0 (elastic SLS, elastic brush in series): k(z − δ) = c E δⁿ at t = T (brentq)."""
    kw = {"radius_m": 5e-6} if shape == "sphere" else {"half_angle_deg": 35.0}
    scene = CERVICAL.with_contact(shape=shape, **kw)
    cell = cells(e1_Pa=0.0)
    p1, q0, q1, _ = stage1(scene, cell)
    c = steady_setup(scene)
    law = contact_law(scene.contact)
    got = contact_steady_features(p1, q0, q1, c, contact_steady_setup(law, steps=32))
    k, z = c.spring_constant_N_per_m, c.velocity_m_per_s * c.record_s
    for i in range(cell.n_cells):
        d = brentq(
            lambda d, i=i: k * (z - d) - law.prefactor * q0[i] * d**law.exponent, 0, z, xtol=1e-22
        )
        assert got["qs_force_N"][i] == pytest.approx(k * (z - d), rel=1e-7)


def test_lee_radok_sls_ramp_rigid_lever_against_quadrature():
    """F(T) = c ∫₀ᵀ E(T − τ) d[(vτ)ⁿ]/dτ dτ with E(t) = q₀ + (q₁/p₁ − q₀)e^{−t/p₁} (Eq. 10),
    by scipy quad, against the route with a (nearly) rigid lever."""
    scene = CERVICAL.with_contact(shape="sphere", radius_m=5e-6)
    cell = cells()
    p1, q0, q1, _ = stage1(scene, cell)
    c = replace(steady_setup(scene), spring_constant_N_per_m=1e6)
    law = contact_law(scene.contact)
    got = contact_steady_features(
        p1, q0, q1, c, contact_steady_setup(law, steps=64), names=["qs_force_N"]
    )
    v, T, n = c.velocity_m_per_s, c.record_s, law.exponent
    for i in range(cell.n_cells):

        def E(t, i=i):
            return q0[i] + (q1[i] / p1[i] - q0[i]) * math.exp(-t / p1[i])

        val, _ = quad(
            lambda s, i=i: E(T - s) * n * v**n * s ** (n - 1), 0, T, epsabs=0, epsrel=1e-12
        )
        assert got["qs_force_N"][i] == pytest.approx(law.prefactor * val, rel=2e-5)


def test_ramp_from_contact_against_scipy_radau():
    """The quasi-static ODE in δ (lever in series) by scipy's Radau at tight tolerance."""
    scene = CERVICAL.with_contact(shape="sphere", radius_m=5e-6)
    cell = cells()
    p1, q0, q1, _ = stage1(scene, cell)
    c = steady_setup(scene)
    law = contact_law(scene.contact)
    got = contact_steady_features(p1, q0, q1, c, contact_steady_setup(law), names=["qs_force_N"])
    C, cc, n, v = 1 / c.spring_constant_N_per_m, law.prefactor, law.exponent, c.velocity_m_per_s
    for i in range(cell.n_cells):

        def rhs(t, d, i=i):
            dp = max(d[0], 0.0)
            num = (v * t - d[0]) + p1[i] * v - C * cc * q0[i] * dp**n
            return [num / (p1[i] + C * cc * q1[i] * n * dp ** (n - 1))]

        s = solve_ivp(rhs, (0, c.record_s), [0.0], method="Radau", rtol=1e-12, atol=1e-22)
        F = (v * c.record_s - s.y[0, -1]) * c.spring_constant_N_per_m
        # default 12 steps from the contact point (δ^{1/2} start): measured 2e-5
        assert got["qs_force_N"][i] == pytest.approx(F, rel=1e-4)


def test_glassy_step_is_the_instantaneous_law():
    cell = cells()
    p1, q0, q1, _ = stage1(SPHERE, cell)
    law = contact_law(SPHERE.contact)
    C = 1 / steady_setup(SPHERE).spring_constant_N_per_m
    d = glassy_indentation_m(p1, q1, law.prefactor, law.exponent, C, 200e-9)
    np.testing.assert_allclose(d + C * law.prefactor * (q1 / p1) * d**1.5, 200e-9, rtol=1e-14)


def test_paper_force_clamp_from_the_contact_point_is_refused_by_steady():
    """z₀ = 0: the contact stiffness vanishes at δ = 0 and the 10 nm dithering exceeds
    the indentation for the first part of the record; steady refuses every cell and auto
    sends them to the reference route (not exact)."""
    scene = CERVICAL.with_contact(shape="sphere", radius_m=5e-6)
    cell = cells()
    with pytest.raises(RouteError, match="operating indentation"):
        scene_features(scene, cell, "steady")
    plan = plan_routes(scene, cell, "auto")
    assert set(plan.route) == {"reference"}
    assert "near contact" in plan.summary()


def test_pre_indented_sphere_is_served_by_steady():
    cell = cells()
    feats, plan = scene_features_routed(SPHERE, cell, "steady")
    assert set(plan.route) == {"steady"}
    assert all(np.isfinite(v).all() for v in feats.values())
    # the sphere's contact is far stiffer than the column's: it holds the tip, so the
    # lever bends more against its dithered base (U → −A for a stiff contact)
    col = scene_features(CERVICAL.with_protocol(step_m=200e-9), cell, "steady")
    assert (feats["hf_amplitude_m"] > 10 * col["hf_amplitude_m"]).all()
    assert (feats["hf_amplitude_m"] < SPHERE.protocol.dither_amplitude_m).all()
    assert (feats["qs_force_N"] > 10 * col["qs_force_N"]).all()


def test_exact_refuses_a_curved_tip_naming_shape_and_route():
    with pytest.raises(RouteError, match=r"exact route: the sphere contact"):
        scene_features(SPHERE, cells(), "exact")
    with pytest.raises(RouteError, match=r"exact route: the cone contact"):
        plan_routes(
            SPHERE.with_contact(shape="cone", radius_m=None, half_angle_deg=35.0), cells(), "exact"
        )


def test_cli_exact_on_a_sphere_scene_exits_2_with_one_line(tmp_path, capsys):
    from brushmap.cli import main
    from brushmap.scene import scene_to_toml

    sc = tmp_path / "sphere.toml"
    sc.write_text(scene_to_toml(SPHERE))
    params = tmp_path / "p.csv"
    params.write_text("e0_Pa\n230\n")
    rc = main(["features", "--scene", str(sc), "--params", str(params), "--out",
               str(tmp_path / "f.csv"), "--route", "exact"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "sphere" in err and "exact" in err


def test_stage_by_mean_contact_pressure_refused_by_steady():
    """A brush whose critical stress the mean contact pressure F/A(δ) crosses during the
    ramp: steady refuses it (stage change), auto sends it to reference."""
    cell = cells(critical_brush_strain=0.02, brush_stiffness_stage2_N_per_m=0.05)
    val = plan_routes(SPHERE, cell, "auto")
    assert (val.route == "reference").all()
    assert all("changes stage" in r or "critical stress" in r for r in val.reason)


def _reference_scene(amplitude_m: float, record_s: float = 0.25):
    # a strongly damped lever (Q = 2: ring-down 0.1 ms) keeps the adaptive route short
    return (
        SPHERE.with_cantilever(quality_factor=2.0)
        .with_protocol(dither_amplitude_m=amplitude_m, record_s=record_s)
        .with_solver(rtol=1e-6, atol_m=1e-13)
    )


def test_linearised_modulation_against_the_reference_route():
    """Small dithering (1 nm about ≈ 150 nm): the steady route's record-averaged linearised
    response against the nonlinear contact in full (reference route, FFT of its record)."""
    scene = _reference_scene(1e-9)
    cell = cells(1)
    st = scene_features(scene, cell, "steady")
    dr = drives(scene.protocol)[0]
    sig = reference(
        cell, scene.cantilever, dr, rtol=1e-6, atol_m=1e-13, contact=contact_law(scene.contact)
    )
    ref = spectral_features(
        sig.u_dynamic_m - sig.u_quasistatic_m,
        dr.sample_rate_Hz,
        dr.frequency_Hz,
        scene.protocol.band_Hz,
    )
    assert st["qs_force_N"][0] == pytest.approx(sig.final_force_quasistatic_N[0], rel=1e-5)
    assert st["hf_amplitude_m"][0] == pytest.approx(ref["hf_amplitude_m"][0], rel=2e-3)
    assert st["hf_phase_rad"][0] == pytest.approx(ref["hf_phase_rad"][0], abs=2e-3)


@pytest.mark.slow
def test_stage_switch_under_a_growing_contact_against_the_reference():
    """The quasi-static run of the reference route (mean-pressure events) and the
    Lee–Radok path solver agree on a brush that enters stage 2 during the ramp."""
    from brushmap.forward.lee_radok import PathPiece, lee_radok_path

    # under the series modulus (tip_stage_operators) the mean pressure rises by about a
    # half over the 2 s ramp at 200 nm/s; σ_c = λE_b1 ε_c = 720 Pa × 0.045 = 32 Pa lies inside
    scene = _reference_scene(0.0, record_s=2.0).with_protocol(velocity_m_per_s=200e-9)
    cell = cells(1, critical_brush_strain=0.045, brush_stiffness_stage2_N_per_m=0.05)
    with pytest.raises(RouteError, match="changes stage"):
        scene_features(scene.with_protocol(dither_amplitude_m=1e-9), cell, "steady")
    dr = drives(scene.protocol)[0]
    law = contact_law(scene.contact)
    sig = reference(cell, scene.cantilever, dr, rtol=1e-8, atol_m=1e-13, contact=law, dynamic=False)
    assert sig.n_switches[0] >= 1
    ops = tip_stage_operators(cell, CellLaw.of(scene.cell), curved=True)
    k = steady_setup(scene).spring_constant_N_per_m
    pieces = [
        PathPiece("step", step_m=200e-9),
        PathPiece("ramp", 2.0, scene.protocol.velocity_m_per_s, samples_s=tuple(dr.t_s[1:])),
    ]
    path = lee_radok_path(law, ops, 1 / k, pieces, steps=2048)
    np.testing.assert_allclose(
        path.pieces[-1].force_N[0, 100:], sig.force_quasistatic_N[0, 101:], rtol=1e-5
    )
    assert path.pieces[-1].n_switches[0] == sig.n_switches[0]


def test_relaxation_under_a_sphere():
    """Step z₀ = 200 nm and hold (the relaxation scene) under a sphere, by the Lee–Radok
    path solver: F(0⁺) is the glassy law with the lever in series, F(T) the curved-tip
    steady route's own quasi-static integrator (a second solver), F(∞) the relaxed law
    (brentq) and the rate the linearised law's at δ∞ (= Eq. 18 for the column)."""
    scene = load_scene("relaxation").with_contact(shape="sphere", radius_m=5e-6)
    cell = cells()
    f = scene_features(scene, cell)
    p1, q0, q1, _ = stage1(scene, cell)
    law = contact_law(scene.contact)
    k = steady_setup(CERVICAL).spring_constant_N_per_m
    C, cc, n, z0 = 1 / k, law.prefactor, law.exponent, 200e-9
    d0 = glassy_indentation_m(p1, q1, cc, n, C, z0)
    np.testing.assert_allclose(f["relax_force_initial_N"], k * (z0 - d0), rtol=1e-9)
    c = replace(steady_setup(CERVICAL), step_m=z0, velocity_m_per_s=0.0, record_s=30.0)
    own = contact_steady_features(
        p1, q0, q1, c, contact_steady_setup(law, steps=64), names=["qs_force_N"]
    )
    np.testing.assert_allclose(f["qs_force_N"], own["qs_force_N"], rtol=1e-5)
    for i in range(cell.n_cells):
        d = brentq(lambda d, i=i: k * (z0 - d) - cc * q0[i] * d**n, 0, z0, xtol=1e-22)
        assert f["relax_force_final_N"][i] == pytest.approx(k * (z0 - d), rel=1e-9)
        K = n * cc * d ** (n - 1)
        beta = (1 + C * q0[i] * K) / (p1[i] + C * q1[i] * K)
        assert f["relax_rate_per_s"][i] == pytest.approx(beta, rel=1e-6)
    # the relaxed force is below the glassy one, and F(T) in between
    assert (f["relax_force_final_N"] < f["qs_force_N"]).all()
    assert (f["qs_force_N"] < f["relax_force_initial_N"]).all()


def test_sweep_under_a_sphere_is_the_force_clamp_at_each_frequency():
    """The sweep repeats the force-clamp run per frequency: each amplitude/phase pair of
    the sweep equals the force-clamp scene's at that frequency."""
    from brushmap.scene import sweep_feature_names

    freqs = (40.0, 100.0, 240.0)
    sweep = SPHERE.with_protocol(kind="sweep", dither_frequency_Hz=freqs, band_Hz=300.0)
    cell = cells()
    fs = scene_features(sweep, cell, "steady")
    for f in freqs:
        fc = scene_features(
            SPHERE.with_protocol(dither_frequency_Hz=(f,), band_Hz=300.0), cell, "steady"
        )
        na, nph = sweep_feature_names(f)
        np.testing.assert_allclose(fs[na], fc["hf_amplitude_m"], rtol=1e-13)
        np.testing.assert_allclose(fs[nph], fc["hf_phase_rad"], atol=1e-13)
    np.testing.assert_allclose(
        fs["qs_force_N"], scene_features(SPHERE, cell, "steady")["qs_force_N"], rtol=1e-13
    )


def test_auto_population_from_the_contact_point_is_nan_with_a_note():
    """The paper's force-clamp protocol under a sphere: steady refuses (near contact), the
    reference refuses (the dithering lifts the tip off the cell): NaN and one note."""
    from brushmap.data.synthetic.population import features_table

    scene = CERVICAL.with_contact(shape="sphere", radius_m=5e-6)
    ft = features_table(scene, cells())
    assert all(np.isnan(v).all() for v in ft.features.values())
    assert len(ft.notes) == 1 and "refused by the reference route too" in ft.notes[0]
