"""The solver routes agree where their domains overlap (MODEL.md §5)."""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.forward.cantilever import beam_properties
from brushmap.forward.exact import exact_lti
from brushmap.forward.features import drives, scene_features, spectral_features
from brushmap.forward.quasistatic import quasistatic_response, relaxation_closed_form
from brushmap.forward.reference import reference
from brushmap.forward.steady import beam_coefficients, steady_state
from brushmap.forward.system import Drive
from brushmap.scene import load_scene
from tests.conftest import NORMAL, make_cells

FC = load_scene("force-clamp")
BP = beam_properties(FC.cantilever)


def eq18_printed(cell, step_m):
    """Eqs. 17–18 as printed, with the cell's e₀ᵢ, e₁ᵢ, αᵢ (Eq. 10).

    F_s = 6EI a₁[a₂e^{−βt} + a₃].
    """
    ops = cell.stage_operators()
    e0i = ops.q0_Pa[0]
    e1i = ops.q1_Pa_s[0] / ops.p1_s[0] - e0i
    ai = 1 / ops.p1_s[0]
    EI, l, S, L = BP.EI_N_m2, BP.length_m, BP.contact_area_m2, ops.total_length_m
    a1 = S / ((S * l**3 * (e0i + e1i) + 3 * EI * L) * (S * l**3 * e0i + 3 * EI * L)) / 2
    a2 = 3 * EI * e1i * step_m * L
    a3 = e0i * step_m * (S * l**3 * (e0i + e1i) + 3 * EI * L)
    beta = (3 * EI * L + S * l**3 * e0i) / (3 * EI * L + S * l**3 * (e0i + e1i)) * ai
    return 6 * EI * a1 * (a2 + a3), 6 * EI * a1 * a3, beta


def test_relaxation_closed_form_is_eq17_18(reference_cells):
    got = relaxation_closed_form(reference_cells, BP, 200e-9)
    F0, Finf, beta = eq18_printed(reference_cells, 200e-9)
    np.testing.assert_allclose(got["relax_force_initial_N"], F0, rtol=1e-12)
    np.testing.assert_allclose(got["relax_force_final_N"], Finf, rtol=1e-12)
    np.testing.assert_allclose(got["relax_rate_per_s"], beta, rtol=1e-12)


def test_relaxation_closed_form_equals_exact_lti_step(reference_cells):
    """Step z₀ = 200 nm, A = 0: closed form (Eqs. 17–18) vs exact LTI, after the ~1 ms ring-down."""
    dr = Drive(200e-9, 0.0, 0.0, 0.0, 30.0, 100.0)
    e = exact_lti(reference_cells, FC.cantilever, dr, dynamic=False)
    q = quasistatic_response(reference_cells, BP, dr.t_s, step_m=200e-9, end_s=30.0)
    np.testing.assert_allclose(e.force_quasistatic_N[:, 2:], q.force_N[:, 2:], rtol=1e-6)
    np.testing.assert_allclose(e.u_quasistatic_m[:, 2:], q.tip_deflection_m[:, 2:], rtol=1e-6)
    np.testing.assert_allclose(e.final_force_quasistatic_N, q.final_force_N, rtol=1e-6)


def test_ramp_closed_form_equals_exact_lti(reference_cells):
    dr = drives(FC.protocol)[0]
    e = exact_lti(reference_cells, FC.cantilever, dr, dynamic=False)
    q = quasistatic_response(reference_cells, BP, dr.t_s, velocity_m_per_s=25e-9, end_s=8.0)
    scale = np.abs(q.force_N).max(axis=1, keepdims=True)
    assert np.abs(e.force_quasistatic_N - q.force_N).max() / scale.min() < 1e-7
    np.testing.assert_allclose(e.final_force_quasistatic_N, q.final_force_N, rtol=1e-7)


def test_two_stage_ramp_piecewise_closed_form_equals_exact_lti():
    """A ramp that crosses the critical stress mid-record: one switch in both routes."""
    cells = make_cells(
        dict(NORMAL, brush_stiffness_stage2_N_per_m=0.05, critical_brush_strain=0.005),
        dict(NORMAL, brush_stiffness_stage2_N_per_m=0.002, critical_brush_strain=0.003),
    )
    dr = Drive(0.0, 25e-9, 0.0, 100.0, 8.0, 2000.0)
    e = exact_lti(cells, FC.cantilever, dr, dynamic=False)
    q = quasistatic_response(cells, BP, dr.t_s, velocity_m_per_s=25e-9, end_s=8.0)
    assert list(e.n_switches) == [1, 1] and list(q.n_switches) == [1, 1]
    assert list(q.stage) == [2, 2]
    scale = np.abs(q.force_N).max(axis=1, keepdims=True)
    assert (np.abs(e.force_quasistatic_N - q.force_N)[:, 20:] / scale).max() < 1e-7
    # the stiffer second stage bends the force curve up, the softer one down
    single = quasistatic_response(make_cells(NORMAL), BP, dr.t_s, velocity_m_per_s=25e-9)
    assert q.final_force_N[0] > single.final_force_N[0] > q.final_force_N[1]


def test_exact_lti_equals_reference_integrator(reference_cells):
    """Radau IIA at tight tolerance vs the exact route, on a short record (8 periods)."""
    dr = Drive(0.0, 25e-9, 10e-9, 100.0, 0.04, 2000.0)
    cells = reference_cells.take(np.array([0]))
    e = exact_lti(cells, FC.cantilever, dr)
    r = reference(cells, FC.cantilever, dr, rtol=1e-8, atol_m=1e-18)
    for name in ("u_dynamic_m", "u_quasistatic_m", "force_dynamic_N", "force_quasistatic_N"):
        x, y = getattr(e, name), getattr(r, name)
        assert np.abs(x - y).max() / np.abs(x).max() < 1e-5, name


def test_steady_state_matches_exact_lti_fft(reference_cells):
    """Default force-clamp scene: steady HF amplitude within 1 %, phase within 0.02 rad.

    The difference is the beam's start-up ring-down (τ = 2Q/ω₁ ≈ 1 ms), which the
    steady route leaves out; the cell's slow transient is in both.
    """
    fs = scene_features(FC, reference_cells, "steady")
    fe = scene_features(FC, reference_cells, "exact")
    np.testing.assert_allclose(fs["hf_amplitude_m"], fe["hf_amplitude_m"], rtol=1e-2)
    np.testing.assert_allclose(fs["hf_phase_rad"], fe["hf_phase_rad"], atol=0.02)
    np.testing.assert_allclose(fs["qs_force_N"], fe["qs_force_N"], rtol=1e-6)
    # measured here: 0.03 % and 1e-4 rad — much tighter than the bound
    np.testing.assert_allclose(fs["hf_amplitude_m"], fe["hf_amplitude_m"], rtol=1e-3)


def test_steady_slow_transient_equals_exact_residual(reference_cells):
    """Δu − steady sinusoid, after the ring-down, is the slow transient c e^{s_p t} of the
    steady route (an independent check of its pole and residue)."""
    dr = drives(FC.protocol)[0]
    sig = exact_lti(reference_cells, FC.cantilever, dr)
    du = sig.u_dynamic_m - sig.u_quasistatic_m
    co = beam_coefficients(FC.cantilever, np.array([dr.omega]), 9)
    ss = steady_state(
        reference_cells.stage_operators(),
        np.zeros(3, dtype=int),
        co,
        0,
        BP.contact_area_m2,
        dr.amplitude_m,
    )
    t = sig.t_s
    resid = du - np.imag(ss["U"][:, None] * np.exp(1j * dr.omega * t))
    pred = ss["transient_m"][:, None] * np.exp(ss["pole_per_s"][:, None] * t)
    late = t > 0.05
    np.testing.assert_allclose(
        resid[:, late], pred[:, late], rtol=1e-3, atol=1e-4 * np.abs(pred).max()
    )


def test_steady_features_equal_fft_of_their_own_signal(reference_cells):
    """The steady route's closed-form DFT equals the FFT of the signal it describes."""
    dr = drives(FC.protocol)[0]
    co = beam_coefficients(FC.cantilever, np.array([dr.omega]), 9)
    ss = steady_state(
        reference_cells.stage_operators(),
        np.zeros(3, dtype=int),
        co,
        0,
        BP.contact_area_m2,
        dr.amplitude_m,
    )
    t = dr.t_s
    du = np.imag(ss["U"][:, None] * np.exp(1j * dr.omega * t)) + ss["transient_m"][
        :, None
    ] * np.exp(ss["pole_per_s"][:, None] * t)
    ref = spectral_features(du, dr.sample_rate_Hz, dr.frequency_Hz, FC.protocol.band_Hz)
    got = scene_features(FC, reference_cells, "steady")
    for k in ("hf_amplitude_m", "lf_amplitude_m", "peak_interval_Hz"):
        np.testing.assert_allclose(got[k], ref[k], rtol=1e-9)
    np.testing.assert_allclose(got["hf_phase_rad"], ref["hf_phase_rad"], atol=1e-9)


@pytest.mark.parametrize("route", ["steady", "exact"])
def test_dqm_converged_by_n9(reference_cells, route):
    """Paper Fig. 3c: the DQM result converges by N = 9 (features within 1e-5 of N = 21)."""
    f9 = scene_features(FC, reference_cells, route)
    f21 = scene_features(FC.with_solver(dqm_points=21), reference_cells, route)
    for k in ("qs_force_N", "hf_amplitude_m"):
        np.testing.assert_allclose(f9[k], f21[k], rtol=1e-5, err_msg=k)
    np.testing.assert_allclose(f9["hf_phase_rad"], f21["hf_phase_rad"], atol=1e-5)
    if route == "steady":
        np.testing.assert_allclose(f9["lf_amplitude_m"], f21["lf_amplitude_m"], rtol=1e-5)
