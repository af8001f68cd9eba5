"""The intracellular power law on the segmented steady route (MODEL.md §12).

Independent sources:

* an SLS kernel (e_∞ + one Maxwell arm) in the power-law route's quadrature against the
  SLS route of :mod:`brushmap.forward.segmented_steady` (closed forms for the column, the
  exponential integrator with Richardson extrapolation for a curved tip, run on a fine
  node count): ``qs_force_N``, δ₀ and every modulation feature;
* β → 0 (an elastic cell) against the Hertz/Sneddon/Bilodeau closed forms with the brush
  and the lever in series;
* grid convergence: the error against a fine grid falls as M⁻² (second order);
* the modulations: the cell modulus recovered from the lever response against
  :func:`brushmap.forward.power_law.series_storage_loss_modulus_Pa` (real arithmetic,
  written separately) and the loss tangent tan(πβ/2) of the power law alone;
* stiff and extreme parameters: finite results or a clear error;
* the refusals of every other route, protocol and command.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

import brushmap.forward.segmented_steady as seg_steady
from brushmap.data.synthetic.params import ParamTableError, cell_params_from_table
from brushmap.forward.cell import CellParams
from brushmap.forward.contact import contact_law
from brushmap.forward.features import plan_routes, scene_features, scene_signals
from brushmap.forward.lee_radok_quadrature import RelaxationKernel
from brushmap.forward.power_law import (
    complex_modulus_Pa,
    series_storage_loss_modulus_Pa,
    sls_complex_modulus_Pa,
)
from brushmap.forward.power_law_segmented import (
    PowerLawGrid,
    kernel_segmented_features,
    power_law_segmented_features,
)
from brushmap.forward.segmented import segmented_features
from brushmap.forward.system import RouteError
from brushmap.scene import SceneError, loads_scene

SCENE = """
name = "power-law-test"
base = "cervical"
channels = ["qs_force_N", "hf_amplitude_1Hz_m", "hf_phase_1Hz_rad",
            "hf_amplitude_30Hz_m", "hf_phase_30Hz_rad", "hf_amplitude_300Hz_m",
            "hf_phase_300Hz_rad"]

[cell]
INTRACELLULAR

[cantilever]
spring_constant_N_per_m = 0.0097
model = "lumped"
drag_N_s_per_m = 3e-6

[contact]
shape = "SHAPE"
GEOMETRY

[noise]
amplitude_m = 1e-10

[measured]
qs_indentation_m = QS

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
frequency_Hz = 30.0
amplitude_m = 1.0e-8
periods = 20
sample_rate_Hz = 6000.0

[[protocol.segment]]
type = "modulation"
frequency_Hz = 1.0
amplitude_m = 1.0e-8
periods = 5
sample_rate_Hz = 200.0

[[protocol.segment]]
type = "modulation"
frequency_Hz = 300.0
amplitude_m = 1.0e-8
periods = 20
sample_rate_Hz = 30000.0
"""

SHAPES = ["column", "sphere", "cone", "pyramid"]


def scene(shape="sphere", power_law=True, extra=""):
    geo = {"sphere": "radius_m = 5e-6", "column": ""}.get(shape, "half_angle_deg = 35.0")
    # the column (S = π(300 nm)²) carries far less force per indentation than a tip
    qs, sp = ("2e-7", "5e-10") if shape != "column" else ("5e-7", "3e-11")
    cell = 'intracellular = "power_law"' if power_law else ""
    text = (
        SCENE.replace("SHAPE", shape)
        .replace("GEOMETRY", geo)
        .replace("INTRACELLULAR", cell + "\n" + extra)
        .replace("QS", qs)
        .replace("SETPOINT", sp)
    )
    return loads_scene(text, "<test>")


#: Cells far apart: soft and stiff brush (λE_b from 30 Pa to 3 kPa), no brush, slow and
#: fast relaxation.
DENSITY = np.array([300e12, 30e12, 3000e12, 0.0, 300e12])
E0 = np.array([230.0, 100.0, 1000.0, 300.0, 50.0])
E1 = np.array([210.0, 500.0, 100.0, 300.0, 2000.0])
ALPHA = np.array([0.125, 5.0, 50.0, 1.0, 20.0])


def cells(**kw):
    base = dict(
        brush_density_per_m2=DENSITY,
        brush_stiffness_N_per_m=0.01,
        brush_length_m=2.4e-6,
        area_ratio=1e-4,
        cell_length_m=8e-6,
        e0_Pa=E0,
        e1_Pa=E1,
        alpha_per_s=ALPHA,
    )
    return CellParams.from_arrays(**(base | kw))


def _rel(a, b):
    return np.abs(np.asarray(a) / np.asarray(b) - 1.0)


# --------------------------------------------------------------------------- SLS kernel
#: Measured agreement of the two routes at 256 nodes each (docs/power_law.md).
TOL_SLS = 3e-6


@pytest.mark.parametrize("shape", SHAPES)
def test_sls_kernel_equals_the_sls_route(shape, monkeypatch):
    """The quadrature with e₀ + e₁e^{−αt} reproduces the SLS route (independent
    algorithms: product integration vs closed forms / exponential integrator)."""
    # the SLS route's curved-tip integrator converged (its default M = 4 errs ≤ 1e-5)
    monkeypatch.setattr(seg_steady, "LEE_RADOK_NODES", 256)
    sc = scene(shape, power_law=False)
    cell = cells()
    ref = segmented_features(sc, cell, "steady")
    n = cell.n_cells
    ker = RelaxationKernel.make(
        n, relaxed_Pa=E0, arm_moduli_Pa=E1[:, None], arm_rates_per_s=ALPHA[:, None]
    )

    def mod(w):
        return sls_complex_modulus_Pa(w[None, :], E0[:, None], E1[:, None], ALPHA[:, None])

    ex = {}
    got = kernel_segmented_features(sc, cell, ker, mod, grid=PowerLawGrid(256, 128), extras=ex)
    assert set(got) == set(ref)
    for k in ref:
        # the same cells trigger before δ* (NaN, flagged) on both routes
        np.testing.assert_array_equal(np.isnan(got[k]), np.isnan(ref[k]), err_msg=k)
        assert np.isfinite(got[k]).sum() >= 3, k
        if "phase" in k:
            np.testing.assert_allclose(got[k], ref[k], rtol=0, atol=TOL_SLS, err_msg=k)
        else:
            np.testing.assert_allclose(got[k], ref[k], rtol=TOL_SLS, err_msg=k)
    if shape != "column":
        # δ₀: the SLS route's creep closed form after its approach to the trigger
        ops = cell.stage_operators()
        c = seg_steady.segmented_setup(sc)
        d0 = seg_steady.operating_indentation(
            ops.p1_s[0], ops.q0_Pa[0], ops.q1_Pa_s[0], ops.total_length_m, c
        )
        # measured 5e-6 for α = 20 /s (both routes' errors in the fast arm's creep)
        np.testing.assert_allclose(ex["operating_indentation_m"], d0, rtol=1e-5)


@pytest.mark.parametrize("shape", ["sphere", "cone"])
def test_sls_kernel_fast_relaxation_against_radau(shape):
    """A fast SLS arm (α = 200 and 1000 /s, relaxed within the approach): the quadrature
    against scipy's Radau solution of F + p₁Ḟ = c(E∞ δⁿ + p₁E(0⁺) d(δⁿ)/dt), δ = vt − F/k
    with the series moduli of :func:`young_moduli` (the brush in series). The SLS route's
    exponential integrator converges at first order there (measured: 2e-5 at 256 nodes
    for α = 1e3 /s), so it is not the oracle for these cells."""
    from scipy.integrate import solve_ivp

    sc = scene(shape, power_law=False)
    alpha = np.array([200.0, 1e3])
    cell = cells().take([0, 4])
    cell = CellParams.from_arrays(**(cell.as_dict() | {"alpha_per_s": alpha}))
    e0, e1 = cell.e0_Pa, cell.e1_Pa
    ker = RelaxationKernel.make(
        2, relaxed_Pa=e0, arm_moduli_Pa=e1[:, None], arm_rates_per_s=alpha[:, None]
    )

    def mod(w):
        return sls_complex_modulus_Pa(w[None, :], e0[:, None], e1[:, None], alpha[:, None])

    got = kernel_segmented_features(
        sc, cell, ker, mod, grid=PowerLawGrid(1024, 16), names=["qs_force_N"]
    )["qs_force_N"]
    c = seg_steady.segmented_setup(sc)
    ops = cell.stage_operators()
    A0, Ag, p1 = seg_steady.young_moduli(
        ops.p1_s[0], ops.q0_Pa[0], ops.q1_Pa_s[0], ops.total_length_m, c
    )
    n, k, v, d = c.contact_exponent, c.spring_constant_N_per_m, c.velocity_m_per_s, 2e-7
    for i in range(2):

        def f(t, y, i=i):
            dl = max(v * t - y[0] / k, 0.0)
            g = p1[i] * Ag[i] * n * dl ** (n - 1)
            return [(A0[i] * dl**n - y[0] + g * v) / (p1[i] + g / k)]

        def hit(t, y):
            return v * t - y[0] / k - d

        hit.terminal = True
        sol = solve_ivp(f, (0, 10.0), [0.0], method="Radau", rtol=1e-12, atol=1e-24, events=hit)
        np.testing.assert_allclose(got[i], sol.y_events[0][0][0], rtol=4e-6)


# --------------------------------------------------------------------------- β → 0
@pytest.mark.parametrize("shape", SHAPES)
def test_elastic_limit_is_the_closed_form_with_brush_and_lever(shape):
    """β = 0: F = c E_s δⁿ with E_s = K E₀/(K + E₀) (brush in series), the lever only
    delays it; δ₀ = (F_sp/(c E_s))^(1/n) (no creep); Z = n c δ₀ⁿ⁻¹ E_s."""
    sc = scene(shape)
    cell = cells(power_law_exponent=0.0, power_law_modulus_Pa=E0, newtonian_viscosity_Pa_s=0.0)
    ex = {}
    f = power_law_segmented_features(sc, cell, extras=ex)
    has = cell.has_brush
    K = np.where(has, cell.effective_brush_modulus_Pa, np.inf)
    lb = np.where(has, cell.brush_length_m, 0.0)
    lv = cell.cell_length_m
    with np.errstate(invalid="ignore"):
        Es = np.where(has, K * E0 / (K + E0), E0)
    if shape == "column":
        S = np.pi * (300e-9) ** 2
        L = lb + lv
        c, n = S / L, 1.0
        Es = Es * L / lv  # Eq. 8's strain over L: E_cell = r K E₀/(K + E₀)
    else:
        law = contact_law(sc.contact)
        c, n = law.prefactor, law.exponent
    d_qs = sc.measured.qs_indentation_m
    np.testing.assert_allclose(f["qs_force_N"], c * Es * d_qs**n, rtol=1e-11)
    F_sp = sc.protocol.segments[0].setpoint_N
    d0 = (F_sp / (c * Es)) ** (1 / n)
    np.testing.assert_allclose(ex["trigger_indentation_m"], d0, rtol=1e-11)
    np.testing.assert_allclose(ex["operating_indentation_m"], d0, rtol=1e-11)
    Z = ex["impedance_N_per_m"]
    np.testing.assert_allclose(Z.real, (n * c * d0 ** (n - 1) * Es)[:, None] + 0 * Z.real)
    np.testing.assert_allclose(Z.imag, 0.0, atol=1e-12 * np.abs(Z).max())


# --------------------------------------------------------------------------- convergence
def _errors(shape, Ms, ref_M=1024):
    """Largest error of every feature for M approach and M pause nodes."""
    sc = scene(shape)
    cell = cells(power_law_exponent=0.25, power_law_modulus_Pa=E0, newtonian_viscosity_Pa_s=0.5)
    ref = power_law_segmented_features(sc, cell, grid=PowerLawGrid(ref_M, ref_M // 2))
    out = []
    for M in Ms:
        f = power_law_segmented_features(sc, cell, grid=PowerLawGrid(M, M))
        out.append(
            max(
                float(np.nanmax(_rel(f[k], ref[k])))
                if "phase" not in k
                else float(np.nanmax(np.abs(f[k] - ref[k])))
                for k in ref
            )
        )
    return np.array(out)


@pytest.mark.parametrize("shape", ["column", "sphere"])
def test_grid_convergence_order_is_two_minus_beta(shape):
    """β = 0.25: the error against a fine grid falls as M^−(2−β) = M^−1.75 (measured
    1.6–1.8); the default grid (64 approach, 64 pause nodes) errs ≲ 1e-4, far below the
    2 % noise."""
    Ms = np.array([16, 32, 64, 128])
    err = _errors(shape, Ms)
    order = np.log2(err[:-1] / err[1:])
    assert (order > 1.5).all(), (err, order)
    assert err[2] < 1.5e-4, err


# --------------------------------------------------------------------------- modulations
@pytest.mark.parametrize("shape", SHAPES)
def test_modulations_against_the_series_modulus_closed_form(shape):
    """The cell modulus recovered from the lever's response U = A(H_A/(1 + H_P Z) − 1)
    equals the power law in series with the brush (Eq. 8), E′/E″ in real arithmetic."""
    sc = scene(shape)
    beta = np.array([0.05, 0.2, 0.35, 0.5, 0.8])
    mu = np.array([0.0, 0.1, 1.0, 0.0, 0.01])
    cell = cells(power_law_exponent=beta, power_law_modulus_Pa=E0, newtonian_viscosity_Pa_s=mu)
    ex = {}
    f = power_law_segmented_features(sc, cell, extras=ex)
    c = seg_steady.segmented_setup(sc)
    has = cell.has_brush
    K = np.where(has, cell.effective_brush_modulus_Pa, np.inf)
    lb = np.where(has, cell.brush_length_m, 0.0)
    lv = cell.cell_length_m
    d0 = ex["operating_indentation_m"]
    for j, fr in enumerate(c.frequencies_Hz):
        tag = f"{fr:g}".replace(".", "p")
        U = f[f"hf_amplitude_{tag}Hz_m"] * np.exp(1j * f[f"hf_phase_{tag}Hz_rad"])
        A = c.amplitudes_m[j]
        H_A = complex(c.H_A_re[j], c.H_A_im[j])
        H_P = complex(c.H_P_re[j], c.H_P_im[j])
        Z = (H_A / (U / A + 1.0) - 1.0) / H_P
        w = 2 * np.pi * fr
        if shape == "column":
            S = np.pi * (300e-9) ** 2
            E = Z * (lb + lv) / S  # E_cell* of Eq. 8 (strain over l_b + l_v)
            Kc, lbc = np.where(has, K, 1.0), lb
        else:
            law = contact_law(sc.contact)
            E = Z / (law.exponent * law.prefactor * d0 ** (law.exponent - 1))
            Kc, lbc = np.where(has, K, 1.0), 0.0 * lb
        Ep, Epp = series_storage_loss_modulus_Pa(w, E0, beta, mu, Kc, lbc, lv)
        # no brush: the power law alone (times r = 1)
        a, b = complex_modulus_Pa(w, E0, beta, mu).real, complex_modulus_Pa(w, E0, beta, mu).imag
        Ep, Epp = np.where(has, Ep, a), np.where(has, Epp, b)
        np.testing.assert_allclose(E.real, Ep, rtol=1e-8, err_msg=f"{shape} {fr} Hz E'")
        np.testing.assert_allclose(E.imag, Epp, rtol=1e-8, err_msg=f"{shape} {fr} Hz E''")
        # the power law alone (no brush, μ = 0): loss tangent tan(πβ/2) at every frequency
        i = 3
        np.testing.assert_allclose(E.imag[i] / E.real[i], np.tan(np.pi * beta[i] / 2), rtol=1e-8)


# --------------------------------------------------------------------------- extremes
@pytest.mark.parametrize(
    "kw",
    [
        dict(brush_density_per_m2=0.0),  # K = ∞: no brush
        dict(power_law_exponent=1e-9),  # β near 0
        dict(power_law_exponent=0.99),  # β near 1 (nearly a liquid)
        dict(newtonian_viscosity_Pa_s=1e3),  # μ large
        dict(power_law_modulus_Pa=1e9),  # huge E₀ (a stiff solid)
        dict(power_law_modulus_Pa=1e-2),  # very soft
    ],
    ids=["no-brush", "beta-0", "beta-1", "mu-large", "E0-huge", "E0-tiny"],
)
@pytest.mark.parametrize("shape", ["column", "sphere"])
def test_extremes_are_finite_or_flagged(shape, kw):
    sc = scene(shape)
    base = dict(power_law_exponent=0.2, power_law_modulus_Pa=300.0, newtonian_viscosity_Pa_s=0.0)
    cell = cells(**(base | kw))
    f = power_law_segmented_features(sc, cell)
    for k, v in f.items():
        if k == "qs_force_N":
            # NaN only where flagged (the approach triggers before δ*)
            nan = ~np.isfinite(v)
            assert not nan.any() or f.flags["qs_force_N"][nan].all(), (k, v)
        else:
            assert np.isfinite(v).all(), (k, v)


def test_power_law_ramp_against_the_closed_form_and_its_order():
    """Rigid lever, no brush, sphere: the Lee–Radok force of the ramp δ = vt is
    c∫E(t−τ) d(δⁿ) = c E₀ vⁿ n B(n, 1−β) t^(n−β) (t₀ = 1 s); the quadrature's error falls
    as M^−(2−β) (measured: β = 0.6 errs 4.5e-4, 6.4e-5, 9.2e-6 at 64, 256, 1024 nodes)."""
    from scipy.special import beta as B

    sc = scene("sphere").with_cantilever(spring_constant_N_per_m=1e12)  # a rigid lever
    sc = sc.with_protocol(
        segments=(replace(sc.protocol.segments[0], setpoint_N=1e-6), *sc.protocol.segments[1:])
    )
    b = np.array([0.0, 0.1, 0.3, 0.6])
    cell = CellParams.from_arrays(
        **(
            cells(brush_density_per_m2=0.0).take([0, 1, 2, 3]).as_dict()
            | dict(power_law_exponent=b, power_law_modulus_Pa=300.0, newtonian_viscosity_Pa_s=0.0)
        )
    )
    law = contact_law(sc.contact)
    v, n, d = 4e-6, law.exponent, sc.measured.qs_indentation_m
    exact = law.prefactor * 300.0 * v**n * n * B(n, 1 - b) * (d / v) ** (n - b)
    err = []
    for M in (256, 1024):
        grid = PowerLawGrid(M, 16)
        f = power_law_segmented_features(sc, cell, grid=grid, names=["qs_force_N"])
        err.append(np.abs(f["qs_force_N"] / exact - 1))
    assert err[1][0] < 1e-14  # β = 0: exact (the weights integrate E exactly)
    np.testing.assert_array_less(err[1], 1.5e-5)
    order = np.log(err[0][1:] / err[1][1:]) / np.log(4.0)
    np.testing.assert_allclose(order, 2 - b[1:], atol=0.15)


# --------------------------------------------------------------------------- refusals
def test_other_routes_refuse_the_power_law():
    sc = scene("sphere")
    cell = cells(power_law_exponent=0.2, power_law_modulus_Pa=300.0, newtonian_viscosity_Pa_s=0.0)
    for route in ("exact", "reference"):
        with pytest.raises(RouteError, match=rf"route '{route}' cannot serve \[cell\] "):
            scene_features(sc, cell, route)
        with pytest.raises(RouteError, match="power_law"):
            plan_routes(sc, cell, route)
    for route in ("exact", "steady"):  # the SLS closed forms (features.py dispatches)
        with pytest.raises(RouteError, match=f"route '{route}' of the SLS segmented routes"):
            segmented_features(sc, cell, route)
    with pytest.raises(RouteError, match="time series"):
        scene_signals(sc, cell, "exact")
    # auto takes the power-law steady route, and says so
    plan = plan_routes(sc, cell, "auto")
    assert plan.split() == {"steady": cell.n_cells}
    a = scene_features(sc, cell, "auto")
    s = scene_features(sc, cell, "steady")
    for k in a:
        np.testing.assert_array_equal(a[k], s[k])
    # the paper's protocols (force-clamp, relaxation) on every route
    for base in ("cervical", "relaxation"):
        pl = loads_scene(f'base = "{base}"\n[cell]\nintracellular = "power_law"\n', "<t>")
        for route in ("auto", "steady", "exact", "reference"):
            with pytest.raises(RouteError, match="intracellular = 'power_law'"):
                scene_features(pl, cell, route)
    # the low-level ODE routes refuse cells that carry a power law
    from brushmap.forward.exact import exact_lti
    from brushmap.forward.reference import reference
    from brushmap.forward.system import Drive

    fc = loads_scene('base = "cervical"\n', "<t>")
    dr = Drive(0.0, 25e-9, 10e-9, 100.0, 0.01, 2000.0)
    with pytest.raises(RouteError, match="route 'exact' cannot serve"):
        exact_lti(cell, fc.cantilever, dr)
    with pytest.raises(RouteError, match="route 'reference' cannot serve"):
        reference(cell, fc.cantilever, dr)


def test_unserved_protocols_and_features_refuse():
    hold = SCENE.replace('mode = "constant-force"', 'mode = "constant-height"')
    text = (
        hold.replace("SHAPE", "sphere")
        .replace("GEOMETRY", "radius_m = 5e-6")
        .replace("INTRACELLULAR", 'intracellular = "power_law"')
        .replace("QS", "2e-7")
        .replace("SETPOINT", "5e-10")
    )
    sc = loads_scene(text, "<t>")
    cell = cells(power_law_exponent=0.2, power_law_modulus_Pa=300.0, newtonian_viscosity_Pa_s=0.0)
    with pytest.raises(RouteError, match="constant-height pause"):
        scene_features(sc, cell, "steady")


def test_two_stage_cell_reaching_stage_2_is_refused():
    sc = scene("sphere")
    cell = cells(
        power_law_exponent=0.2,
        power_law_modulus_Pa=300.0,
        newtonian_viscosity_Pa_s=0.0,
        brush_stiffness_stage2_N_per_m=0.05,
        critical_brush_strain=np.array([1e-4, 0.5, 0.5, 0.5, 0.5]),
    )
    with pytest.raises(RouteError, match="cell 0's stress .* reaches its critical stress"):
        power_law_segmented_features(sc, cell)
    # a critical strain far above what the protocol reaches: served, stage 1
    ok = cells(
        power_law_exponent=0.2,
        power_law_modulus_Pa=300.0,
        newtonian_viscosity_Pa_s=0.0,
        brush_stiffness_stage2_N_per_m=0.05,
        critical_brush_strain=0.9,
    )
    f = power_law_segmented_features(sc, ok)
    g = power_law_segmented_features(sc, cells(**{k: getattr(ok, k) for k in _PL}))
    for k in f:
        np.testing.assert_array_equal(f[k], g[k])


_PL = ("power_law_exponent", "power_law_modulus_Pa", "newtonian_viscosity_Pa_s")


def test_commands_refuse_the_power_law():
    from brushmap.classify.train import train_scene_model
    from brushmap.data.synthetic.population import make_population
    from brushmap.studies.infer_file import infer_data

    sc = scene("sphere")
    with pytest.raises(RouteError, match="train cannot serve .*SLS"):
        train_scene_model(sc, n=10)
    with pytest.raises(RouteError, match="populations cannot serve"):
        make_population(sc, 10, 0)
    with pytest.raises(RouteError, match="infer cannot serve .*likelihood"):
        infer_data(pd.DataFrame({"qs_force_N": [1e-10]}), sc, "broad", None)


# --------------------------------------------------------------------------- scene, tables
def test_scene_defaults_and_ranges():
    sc = scene("sphere")
    assert sc.cell.power_law_modulus_Pa == 300.0
    assert sc.cell.power_law_exponent == 0.15
    assert sc.cell.newtonian_viscosity_Pa_s == 0.0
    sls = scene("sphere", power_law=False)
    assert sls.cell.power_law_modulus_Pa is None
    from brushmap.scene import scene_to_toml

    assert "power_law" not in scene_to_toml(sls)
    assert "power_law_exponent = 0.15" in scene_to_toml(sc)
    for bad, msg in (
        ("power_law_exponent = 1.0", r"exponent\] = 1.0 is out of range; expected \[0, 1\)"),
        ("power_law_exponent = -0.1", r"power_law_exponent\] = -0.1 is out of range"),
        ("power_law_modulus_Pa = 0.0", r"power_law_modulus_Pa\] = 0.0 is out of range"),
        ("newtonian_viscosity_Pa_s = -1.0", r"newtonian_viscosity_Pa_s\] = -1.0 is out of range"),
    ):
        with pytest.raises(SceneError, match=msg):
            scene("sphere", extra=bad)
    with pytest.raises(SceneError, match="is a parameter of the power law"):
        scene("sphere", power_law=False, extra="power_law_exponent = 0.2")


def test_tables_carry_per_cell_power_law_columns():
    sc = scene("sphere")
    df = pd.DataFrame({"power_law_exponent": [0.1, 0.3], "power_law_modulus_Pa": [200.0, 400.0]})
    cell = cell_params_from_table(df, sc.cell)
    np.testing.assert_array_equal(cell.power_law_exponent, [0.1, 0.3])
    np.testing.assert_array_equal(cell.newtonian_viscosity_Pa_s, [0.0, 0.0])
    f = scene_features(sc, cell, "auto")
    one = scene_features(sc, cell.take([1]), "auto")
    for k in f:
        assert f[k][1] == one[k][0]
    assert f["qs_force_N"][1] > f["qs_force_N"][0]
    with pytest.raises(ParamTableError, match="'power_law_exponent', row 1: 1.0 is out of range"):
        cell_params_from_table(pd.DataFrame({"power_law_exponent": [0.2, 1.0]}), sc.cell)
    sls = scene("sphere", power_law=False)
    with pytest.raises(ParamTableError, match="intracellular is 'sls'"):
        cell_params_from_table(df, sls.cell)
    # an SLS table's cells carry no power-law arrays
    c2 = cell_params_from_table(pd.DataFrame({"e0_Pa": [100.0]}), sls.cell)
    assert c2.power_law_modulus_Pa is None and "power_law_exponent" not in c2.as_dict()


def test_cli_refusal_is_one_line(tmp_path):
    import subprocess
    import sys

    toml = tmp_path / "pl.toml"
    toml.write_text('base = "cervical"\n[cell]\nintracellular = "power_law"\n')
    params = tmp_path / "p.csv"
    params.write_text("cell_id\n0\n")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "brushmap",
            "features",
            "--scene",
            str(toml),
            "--params",
            str(params),
            "--out",
            str(tmp_path / "f.csv"),
            "--route",
            "exact",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "intracellular = 'power_law'" in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_cli_modulus_of_a_power_law_scene(tmp_path):
    """``brushmap modulus`` gives the power law in series with the brush (not the SLS of
    the scene's unused e0/e1/alpha), against the real-arithmetic closed form."""
    import subprocess
    import sys

    toml = tmp_path / "pl.toml"
    toml.write_text('base = "cervical"\n[cell]\nintracellular = "power_law"\n')
    params = tmp_path / "p.csv"
    params.write_text("cell_id,power_law_exponent\n0,0.1\n1,0.4\n")
    out = tmp_path / "m.csv"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "brushmap",
            "modulus",
            "--scene",
            str(toml),
            "--params",
            str(params),
            "--freq-Hz",
            "1",
            "100",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    df = pd.read_csv(out)
    assert "e0i_Pa" not in df.columns
    sc = loads_scene(toml.read_text(), "<t>")
    cell = cell_params_from_table(pd.read_csv(params), sc.cell)
    K = cell.effective_brush_modulus_Pa
    for f in (1.0, 100.0):
        d = df[df["frequency_Hz"] == f]
        Ep, Epp = series_storage_loss_modulus_Pa(
            2 * np.pi * f,
            300.0,
            cell.power_law_exponent,
            0.0,
            K,
            cell.brush_length_m,
            cell.cell_length_m,
        )
        np.testing.assert_allclose(d["storage_modulus_Pa"], Ep, rtol=1e-9)
        np.testing.assert_allclose(d["loss_modulus_Pa"], Epp, rtol=1e-9)


@pytest.mark.parametrize("shape", ["column", "sphere"])
def test_series_strain_consistent_is_printed_with_scaled_brush(shape):
    """``[cell] series_strain = "consistent"`` reaches the power-law route: K = λC k_b l_v
    equals the printed K = λC k_b l_b with k_b scaled by l_v/l_b (MODEL.md §3)."""
    pl = dict(power_law_exponent=0.2, power_law_modulus_Pa=300.0, newtonian_viscosity_Pa_s=0.0)
    cons = scene(shape, extra='series_strain = "consistent"')
    prin = scene(shape)
    a = power_law_segmented_features(cons, cells(**pl))
    b = power_law_segmented_features(prin, cells(**pl, brush_stiffness_N_per_m=0.01 * 8 / 2.4))
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=1e-15, err_msg=k)
    c = power_law_segmented_features(prin, cells(**pl))
    assert not np.allclose(a["hf_amplitude_1Hz_m"], c["hf_amplitude_1Hz_m"], rtol=1e-6, atol=0)


def test_viscous_start_up_and_random_cells_are_finite_or_flagged():
    """A Newtonian-dominated column cell whose force dips at the third node (the
    two-step backward difference's start-up; the node search goes below the previous
    force), and 150 random sphere cells over E₀ 1–1e5 Pa, β 0–0.95, μ 0–10 Pa s, brushes
    from none to λE_b ≈ 1e5 Pa: every feature finite or NaN flagged."""
    sc = scene("column")
    one = cells(
        brush_density_per_m2=0.0,
        power_law_modulus_Pa=2.46,
        power_law_exponent=0.343,
        newtonian_viscosity_Pa_s=3.54,
    ).take([0])
    f = power_law_segmented_features(sc, one)
    assert all(np.isfinite(v).all() or f.flags.get(k, [False])[0] for k, v in f.items())
    rng = np.random.default_rng(1)
    n = 150
    many = CellParams.from_arrays(
        brush_density_per_m2=np.where(rng.random(n) < 0.2, 0, 10 ** rng.uniform(12, 16, n)),
        brush_stiffness_N_per_m=0.01,
        brush_length_m=2.4e-6,
        area_ratio=1e-4,
        cell_length_m=8e-6,
        e0_Pa=230.0,
        e1_Pa=210.0,
        alpha_per_s=0.125,
        power_law_modulus_Pa=10 ** rng.uniform(0, 5, n),
        power_law_exponent=rng.uniform(0, 0.95, n),
        newtonian_viscosity_Pa_s=np.where(rng.random(n) < 0.5, 0, 10 ** rng.uniform(-3, 1, n)),
    )
    f = power_law_segmented_features(scene("sphere"), many)
    for k, v in f.items():
        flagged = f.flags.get(k, np.zeros(n, dtype=bool))
        assert (np.isfinite(v) | flagged).all(), k
        assert np.isfinite(v[~flagged]).all() and (~flagged).sum() > n // 2, k
