"""Forward model of measured (segmented) AFM protocols and the curve featurisation.

Independent sources: a brute-force ``scipy.integrate.solve_ivp`` (Radau) of the full DQM
beam + cell ODE driven by the same piezo history (written here, in absolute beam
coordinates, from the public ``dqm_beam``); the quasi-static closed form of
``forward.quasistatic`` (root by ``brentq``); Eqs. 17–18 as printed; ``scipy.optimize``
curve_fit / ``numpy.linalg.lstsq`` for the lock-in and the exponential fit; synthetic
signals with known values.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, curve_fit

from brushmap.forward.cantilever import beam_properties, dqm_beam
from brushmap.forward.curve_features import (
    force_at_indentation,
    lockin_weights,
    modulation_features,
    relaxation_features,
)
from brushmap.forward.features import scene_features, scene_signals
from brushmap.forward.quasistatic import quasistatic_response
from brushmap.forward.segmented import (
    STEADY_TOLERANCE_SD,
    FlaggedFeatures,
    segmented_features,
    segmented_signals,
    segmented_steady_valid,
)
from brushmap.forward.system import RouteError
from brushmap.scene import scene_from_dict
from tests.conftest import NORMAL, cancer_params, make_cells

# --------------------------------------------------------------------------- scenes
HEAD = """
name = "seg"
[solver]
dqm_points = {N}
[cantilever]
spring_constant_N_per_m = 0.00973
quality_factor = {Q}
[measured]
qs_indentation_m = {ind}
[protocol]
kind = "segmented"
[[protocol.segment]]
type = "approach"
velocity_m_per_s = 5e-6
{stop}
sample_rate_Hz = 2000
"""
PAUSE = """[[protocol.segment]]
type = "pause"
mode = "{mode}"
duration_s = {d}
sample_rate_Hz = {fs}
"""
MOD = """[[protocol.segment]]
type = "modulation"
frequency_Hz = {f}
amplitude_m = 1.1e-8
periods = {p}
sample_rate_Hz = {fs}
"""


def seg_scene(*parts: str, Q=20.0, N=9, ind=100e-9, stop="setpoint_N = 1e-11"):
    text = HEAD.format(Q=Q, N=N, ind=ind, stop=stop) + "".join(parts)
    return scene_from_dict(tomllib.loads(text), "seg")


def pause(mode="constant-height", d=0.2, fs=2000):
    return PAUSE.format(mode=mode, d=d, fs=fs)


def mod(f=100.0, p=10, fs=10000):
    return MOD.format(f=f, p=p, fs=fs)


#: tests/test_scene.py::SEGMENTED (the derived scene of the microrheology file, one frequency)
SEGMENTED = """
base = "cervical"
[cantilever]
spring_constant_N_per_m = 0.00973
[measured]
qs_indentation_m = 500e-9
[protocol]
kind = "segmented"
[[protocol.segment]]
type = "approach"
velocity_m_per_s = 5e-6
setpoint_N = 1.3e-8
sample_rate_Hz = 2000
[[protocol.segment]]
type = "pause"
mode = "constant-force"
duration_s = 0.5
sample_rate_Hz = 2048
"""
SIX_FREQ = ((300, 20), (3, 10), (100, 20), (30, 20), (1, 10), (10, 20))


def derived_scene(tmp_path, freqs=((300, 20),)):
    from brushmap.scene import load_scene

    text = SEGMENTED + "".join(MOD.format(f=float(f), p=p, fs=f * 2000 // p) for f, p in freqs)
    path = tmp_path / "derived.toml"
    path.write_text(text)
    return load_scene(path)


# --------------------------------------------------------------------------- brute force
def _jac(f, n):
    f0 = f(0.0, np.zeros(n))
    return np.column_stack([f(0.0, e) - f0 for e in np.eye(n)])


def brute_force(scene, cell, rtol=1e-9, atol_m=1e-16):
    """solve_ivp (Radau) of the DQM beam (absolute coordinates) + the cell law (Eq. 7).

    m ẅᵢ + γẇᵢ + (EI/l⁴)(K wᵢ + g₀ w₀) = (g_P/l) Sσ,  w_tip = a·wᵢ + c w₀ + bSσ,
    σ + p₁σ̇ = q₀ε + q₁ε̇,  ε = (z − w_tip)/L,  base w₀ = −H(t).

    The contact starts in the steady drag state of the approaching beam (ẇᵢ = −v,
    bending y = (l⁴γv/EI)K⁻¹1) with the sample surface z at its tip (Δd = 0). The
    constant-force pause is the instrument's feedback as a constraint: the deflection
    u = w_tip − w₀ is held at F_sp·H_s, which makes the base position algebraic.
    Returns the trigger time, per segment (t, height, deflection − baseline, force), and
    the drag deflection u_drag of the approach (the baseline a measured curve removes).
    """
    segs = scene.protocol.segments
    bp = beam_properties(scene.cantilever)
    beam = dqm_beam(scene.solver.dqm_points)
    EI, m, l = bp.EI_N_m2, bp.mass_per_length_kg_per_m, bp.length_m
    S, gam = bp.contact_area_m2, bp.damping_N_s_per_m2
    b = beam.b_per_EI * l**3 / EI
    ops = cell.stage_operators()
    p1, q0, q1 = ops.p1_s[0, 0], ops.q0_Pa[0, 0], ops.q1_Pa_s[0, 0]
    L = ops.total_length_m[0]
    K, g0, gP, a, c = beam.K, beam.g0, beam.gP, beam.a, beam.c
    n = K.shape[0]
    Kc = EI / l**4
    D = p1 + q1 * b * S / L
    v = segs[0].velocity_m_per_s
    y = (l**4 * gam * v / EI) * np.linalg.solve(K, np.ones(n))
    x = np.concatenate([y, -v * np.ones(n), [0.0]])
    z = float(a @ y)  # Δd = 0 at the contact
    u_drag = z

    def free(t, x, w0, dw0):
        w, dw, sig = x[:n], x[n : 2 * n], x[2 * n]
        wt = a @ w + c * w0 + b * S * sig
        dsig = (-sig + q0 * (z - wt) / L - q1 * (a @ dw + c * dw0) / L) / D
        ddw = (-gam * dw - Kc * (K @ w + g0 * w0) + gP / l * S * sig) / m
        return np.concatenate([dw, ddw, [dsig]])

    def outputs(X, w0):
        wt = a @ X[:n] + c * w0 + b * S * X[2 * n]
        return -w0, wt - w0, S * X[2 * n]

    atol = np.concatenate(
        [np.full(n, atol_m), np.full(n, atol_m * bp.omega1_rad_per_s), [atol_m * 0.01 / S]]
    )
    opts = dict(method="Radau", rtol=rtol, atol=atol, dense_output=True)
    sp = segs[0].setpoint_N

    def ev(t, x):
        return S * x[2 * n] - sp

    ev.terminal, ev.direction = True, 1

    def f(t, x):
        return free(t, x, -v * t, -v)

    sol = solve_ivp(f, (0, 1e3), x, events=ev, jac=_jac(f, x.size), **opts)
    t_trig, x = float(sol.t_events[0][0]), sol.y_events[0][0]
    fs = segs[0].sample_rate_Hz
    ta = np.arange(math.ceil(t_trig * fs)) / fs
    H_, u_, F_ = outputs(sol.sol(ta), -v * ta)
    out = [(ta, H_, u_ - u_drag, F_)]
    H = v * t_trig
    for seg in segs[1:]:
        T, tk = seg.record_s, np.arange(seg.n_samples) / seg.sample_rate_Hz
        if seg.type == "pause" and seg.mode == "constant-height":

            def f(t, x, H=H):
                return free(t, x, -H, 0.0)

            sol = solve_ivp(f, (0, T), x, jac=_jac(f, x.size), **opts)
            out.append((tk, *outputs(sol.sol(tk), np.full(tk.size, -H))))
            x = sol.y[:, -1]
        elif seg.type == "pause":
            Hs = b + float(a @ np.linalg.solve(K, gP)) * l**3 / EI
            u_sp = sp * Hs
            Dc = p1 - q1 * b * S / (L * (c - 1))

            def base(X, u_sp=u_sp):
                return (u_sp - a @ X[:n] - b * S * X[2 * n]) / (c - 1)

            def f(t, x, u_sp=u_sp, Dc=Dc):
                w, dw, sig = x[:n], x[n : 2 * n], x[2 * n]
                w0 = base(x)
                dsig = (-sig + q0 * (z - w0 - u_sp) / L + q1 * (a @ dw) / (L * (c - 1))) / Dc
                ddw = (-gam * dw - Kc * (K @ w + g0 * w0) + gP / l * S * sig) / m
                return np.concatenate([dw, ddw, [dsig]])

            sol = solve_ivp(f, (0, T), x, jac=_jac(f, x.size), **opts)
            X = sol.sol(tk)
            out.append((tk, *outputs(X, base(X))))
            x = sol.y[:, -1]
            H = -float(base(x))
        else:
            A, w = seg.amplitude_m, 2 * np.pi * seg.frequency_Hz

            def f(t, x, H=H, A=A, w=w):
                return free(t, x, -H - A * np.sin(w * t), -A * w * np.cos(w * t))

            sol = solve_ivp(
                f, (0, T), x, jac=_jac(f, x.size), max_step=0.05 / seg.frequency_Hz, **opts
            )
            out.append((tk, *outputs(sol.sol(tk), -H - A * np.sin(w * tk))))
            x = sol.y[:, -1]
    return t_trig, out, u_drag


def _compare_to_brute(scene, cell, *, pause_mode):
    """Signals and lock-in features of one cell vs the brute force, with the stated bounds.

    Bounds (module docstring of brushmap.forward.segmented): the exact route's slow part
    has a massless beam and no drag on the moving base, so
    * approach: force within 10⁻⁶ of its range (the beam follows with a 1/(Qω₁) lag);
      baseline-corrected deflection within u_drag·k_g/k_c + 2(u̇₀/ω₁)e^{−t/τ} + 10⁻⁶ of
      its range (k_g = S q₁/(p₁L) the cell's glassy stiffness changes the drag bending
      slightly; the kink of Ḟ at the contact, u̇₀ = S σ̇(0⁺)/k_c, rings for τ = 2Q/ω₁);
    * pause and modulations, ≥ 10 ms after a segment start (20 ring-down times at Q = 2):
      the drag release at the trigger compresses the cell by u_drag: force within
      2 k_g u_drag (constant height); at constant force the feedback holds the deflection
      while the creeping base's drag (3/8)γlḢ offsets the force: force within
      2·(3/8)γl·max|Ḣ|;
    * lock-in at the modulations: the omitted drag-release step decays within the
      ring-down; where a pause precedes the modulation the features agree within 10⁻⁶.
    """
    t_trig, brute, u_drag = brute_force(scene, cell)
    sig = segmented_signals(scene, cell)
    bp = beam_properties(scene.cantilever)
    ops = cell.stage_operators()
    kg = bp.contact_area_m2 * (ops.q1_Pa_s[0, 0] / ops.p1_s[0, 0]) / ops.total_length_m[0]
    assert sig.approach_end_s[0] == pytest.approx(t_trig, rel=1e-6)
    for s, (t, H, u, F) in zip(sig.segments, brute, strict=True):
        nv = min(int(s.n_valid[0]), t.size)
        Fm, um, Hm = s.force_N[0, :nv], s.deflection_m[0, :nv], s.height_m[0, :nv]
        np.testing.assert_allclose(s.t_s[:nv], t[:nv], rtol=0, atol=1e-12)
        if s.type == "approach":
            scale_F, scale_u = np.ptp(F[:nv]), np.ptp(u[:nv])
            assert np.abs(Fm - F[:nv]).max() <= 1e-6 * scale_F
            k = bp.spring_constant_N_per_m
            p1, q1, L = ops.p1_s[0, 0], ops.q1_Pa_s[0, 0], ops.total_length_m[0]
            h = bp.contact_area_m2 / (k * L)
            du0 = bp.contact_area_m2 * q1 * scene.protocol.segments[0].velocity_m_per_s
            du0 /= L * (p1 + q1 * h) * k
            ring = 2 * du0 / bp.omega1_rad_per_s * np.exp(-t[:nv] / bp.ringdown_s)
            tol = u_drag * kg / k + ring + 1e-6 * scale_u
            assert np.all(np.abs(um - u[:nv]) <= tol)
            np.testing.assert_allclose(Hm, H[:nv], rtol=1e-12)
            continue
        late = t >= 0.01
        if pause_mode == "constant-force" and s.type != "approach":
            Hdot = np.abs(np.gradient(H, t)).max()
            tolF = 2 * 0.375 * bp.damping_N_s_per_m2 * bp.length_m * max(Hdot, 1e-12)
            tolF = max(tolF, 2 * kg * u_drag)
        else:
            tolF = 2 * kg * u_drag
        assert np.abs(Fm - F)[late].max() <= tolF, (s.type, np.abs(Fm - F)[late].max(), tolF)
        if s.type == "modulation":
            a = modulation_features(t, Hm, um, s.frequency_Hz)
            bb = modulation_features(t, H, u, s.frequency_Hz)
            dX = abs(
                a.amplitude_m * np.exp(1j * a.phase_rad)
                - bb.amplitude_m * np.exp(1j * bb.phase_rad)
            )
            if sig.segments[s.index - 1].type == "approach":
                # the drag release −u_drag(1 − e^{−t/τ}) right at the segment start leaks
                # through the lock-in weights: |ΔX| ≤ 2 u_drag Σ|w_k| e^{−t_k/τ}
                w = lockin_weights(t, s.frequency_Hz)
                bound = 2 * u_drag * np.sum(np.abs(w) * np.exp(-t / bp.ringdown_s))
            else:
                bound = 1e-4 * float(bb.amplitude_m)
            assert dX <= bound, (s.index, dX, bound)
    return sig, brute


def test_full_protocol_constant_height_matches_brute_force_dqm():
    """Approach → constant-height pause → modulation, Q = 2 (liquid), N = 9."""
    sc = seg_scene(pause("constant-height", 0.2), mod(100.0, 10, 10000), Q=2.0)
    cell = make_cells(NORMAL)
    sig, brute = _compare_to_brute(sc, cell, pause_mode="constant-height")
    # after a pause the modulation is exact to the integrator's tolerance
    s, (t, H, u, _) = sig.segments[2], brute[2]
    a = modulation_features(t, s.height_m[0], s.deflection_m[0], 100.0)
    bb = modulation_features(t, H, u, 100.0)
    assert a.amplitude_m == pytest.approx(float(bb.amplitude_m), rel=1e-6)
    assert abs(a.phase_rad - bb.phase_rad) <= 1e-6


def test_full_protocol_constant_force_matches_brute_force_dqm():
    """Approach → constant-force pause (feedback holding the deflection) → modulation."""
    sc = seg_scene(pause("constant-force", 0.1), mod(100.0, 5, 10000), Q=2.0)
    _compare_to_brute(sc, make_cells(NORMAL), pause_mode="constant-force")


def test_modulation_stop_and_older_responses_match_brute_force():
    """Approach → modulation → constant-height pause → modulation: the stopped sine
    (minus a sine started at its end) and the closed form of older responses."""
    sc = seg_scene(mod(100.0, 10, 10000), pause("constant-height", 0.05), mod(30.0, 3, 3000), Q=2.0)
    sig, brute = _compare_to_brute(sc, make_cells(NORMAL), pause_mode="constant-height")
    s, (t, H, u, _) = sig.segments[3], brute[3]
    a = modulation_features(t, s.height_m[0], s.deflection_m[0], 30.0)
    bb = modulation_features(t, H, u, 30.0)
    assert a.amplitude_m == pytest.approx(float(bb.amplitude_m), rel=1e-6)
    assert abs(a.phase_rad - bb.phase_rad) <= 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["constant-height", "constant-force"])
def test_full_protocol_matches_brute_force_air_q20(mode):
    sc = seg_scene(pause(mode, 0.2), mod(100.0, 10, 10000), Q=20.0)
    _compare_to_brute(sc, make_cells(NORMAL), pause_mode=mode)


# --------------------------------------------------------------------------- closed forms
def test_trigger_time_is_the_root_of_the_quasistatic_closed_form(tmp_path):
    """t_trig against brentq on forward.quasistatic's ramp closed form (two-stage included)."""
    sc = derived_scene(tmp_path)
    cells = make_cells(NORMAL, cancer_params(), dict(NORMAL, brush_density_per_m2=0.0))
    sig_end = segmented_signals_end(sc, cells)
    bp = beam_properties(sc.cantilever)
    sp = sc.protocol.segments[0].setpoint_N
    for i in range(cells.n_cells):
        c = cells.take([i])

        def g(t, c=c):
            return (
                quasistatic_response(c, bp, np.array([t]), velocity_m_per_s=5e-6).final_force_N[0]
                - sp
            )

        t = brentq(g, 1.0, 5000.0, xtol=1e-13, rtol=4 * np.finfo(float).eps)
        assert sig_end[i] == pytest.approx(t, rel=1e-13)


def segmented_signals_end(scene, cells):
    """Approach end times without building the (long) approach signals."""
    from brushmap.forward import segmented as sm

    law = sm._law(cells, beam_properties(scene.cantilever))
    return sm._plan(scene, cells, law).end[0]


def test_cancer_cell_switches_stage_in_the_approach_and_keeps_it(tmp_path):
    sc = derived_scene(tmp_path)
    cells = make_cells(cancer_params())
    f_s = segmented_features(sc, cells, "steady")
    f_e = segmented_features(sc, cells, "exact")
    assert f_s["hf_amplitude_300Hz_m"] == pytest.approx(f_e["hf_amplitude_300Hz_m"], rel=0.02)
    mask, why = segmented_steady_valid(sc, cells)
    assert mask.all(), why


def test_approach_and_hold_signals_equal_the_quasistatic_closed_form():
    sc = seg_scene(pause("constant-height", 0.3, 1000), stop="setpoint_N = 2e-11")
    cells = make_cells(
        NORMAL, dict(NORMAL, brush_stiffness_stage2_N_per_m=0.05, critical_brush_strain=0.005)
    )
    sig = segmented_signals(sc, cells)
    bp = beam_properties(sc.cantilever)
    app = sig.segments[0]
    q = quasistatic_response(cells, bp, app.t_s, velocity_m_per_s=5e-6)
    for i in range(cells.n_cells):
        nv = app.n_valid[i]
        np.testing.assert_allclose(app.force_N[i, 1:nv], q.force_N[i, 1:nv], rtol=1e-11)
        assert np.isnan(app.force_N[i, nv:]).all()
    assert list(sig.n_switches) == [0, 1]
    np.testing.assert_allclose(
        app.deflection_m[:, 1:], app.force_N[:, 1:] / bp.spring_constant_N_per_m, rtol=1e-14
    )


def eq17_18(cell, bp, z0):
    """F(∞) and β of Eqs. 17–18 as printed (cell's e₀ᵢ, e₁ᵢ, αᵢ of Eq. 10), step z₀."""
    ops = cell.stage_operators()
    e0i = ops.q0_Pa[0]
    e1i = ops.q1_Pa_s[0] / ops.p1_s[0] - e0i
    ai = 1 / ops.p1_s[0]
    EI, l, S, L = bp.EI_N_m2, bp.length_m, bp.contact_area_m2, ops.total_length_m
    a1 = S / ((S * l**3 * (e0i + e1i) + 3 * EI * L) * (S * l**3 * e0i + 3 * EI * L)) / 2
    a3 = e0i * z0 * (S * l**3 * (e0i + e1i) + 3 * EI * L)
    beta = (3 * EI * L + S * l**3 * e0i) / (3 * EI * L + S * l**3 * (e0i + e1i)) * ai
    return 6 * EI * a1 * a3, beta


@pytest.mark.parametrize("route", ["steady", "exact"])
def test_constant_height_relaxation_features_are_eqs_17_18(route):
    sc = seg_scene(pause("constant-height", 5.0, 200), stop="setpoint_N = 2e-11")
    cells = make_cells(
        NORMAL, dict(NORMAL, brush_density_per_m2=0.0), dict(NORMAL, alpha_per_s=2.0)
    )
    f = segmented_features(sc, cells, route)
    bp = beam_properties(sc.cantilever)
    z0 = 5e-6 * segmented_signals_end(sc, cells)  # the hold's height
    Finf, beta = eq17_18(cells, bp, z0)
    tol = 1e-10 if route == "steady" else 1e-7
    np.testing.assert_allclose(f["relax_force_initial_N"], 2e-11, rtol=tol)
    np.testing.assert_allclose(f["relax_force_final_N"], Finf, rtol=tol)
    np.testing.assert_allclose(f["relax_rate_per_s"], beta, rtol=tol)


def test_constant_force_pause_creeps_like_the_integrated_cell_law():
    """Height during a constant-force hold vs solve_ivp of σ_sp = q₀ε + q₁ε̇ (massless beam)."""
    sc = seg_scene(pause("constant-force", 20.0, 50))
    cells = make_cells(NORMAL, dict(NORMAL, alpha_per_s=3.0))
    sig = segmented_signals(sc, cells)
    bp = beam_properties(sc.cantilever)
    ops = cells.stage_operators()
    hold = sig.segments[1]
    np.testing.assert_allclose(hold.force_N, 1e-11, rtol=1e-12)
    app = sig.segments[0]
    for i in range(cells.n_cells):
        q0, q1, L = ops.q0_Pa[0, i], ops.q1_Pa_s[0, i], ops.total_length_m[i]
        sig_sp = 1e-11 / bp.contact_area_m2
        H0 = 5e-6 * sig.approach_end_s[i]
        eps0 = (H0 - 1e-11 / bp.spring_constant_N_per_m) / L
        sol = solve_ivp(
            lambda t, e, s=sig_sp, q0=q0, q1=q1: (s - q0 * e) / q1,
            (0, 20.0),
            [eps0],
            t_eval=hold.t_s,
            rtol=1e-12,
            atol=1e-18,
        )
        H = L * sol.y[0] + 1e-11 / bp.spring_constant_N_per_m
        np.testing.assert_allclose(hold.height_m[i], H, rtol=1e-9)
        assert app.n_valid[i] > 0


# --------------------------------------------------------------------------- featurisation
def test_lockin_recovers_a_sine_on_a_polynomial_drift_with_noise():
    rng = np.random.default_rng(7)
    f, fs, n = 30.0, 3000.0, 2000
    t = 1.234 + np.arange(n) / fs
    A_h, a, phi = 11e-9, 15e-12, 0.7
    h = 2e-6 + A_h * np.sin(2 * np.pi * f * t + 0.2) + 1e-9 * (t - t[0])
    drift = 3e-9 - 4e-9 * (t - t[0]) + 2e-9 * (t - t[0]) ** 3
    sd = 1.5e-12
    U = a * np.sin(2 * np.pi * f * t + 0.2 + phi) + drift + sd * rng.standard_normal((400, n))
    fit = modulation_features(t, h, U, f, drift_order=3)
    # unbiased, and the standard errors are the Monte Carlo spread
    assert np.mean(fit.amplitude_m) == pytest.approx(a, rel=3e-3)
    assert np.mean(fit.phase_rad) == pytest.approx(phi, abs=3e-3)
    assert np.std(fit.amplitude_m) == pytest.approx(np.mean(fit.amplitude_se_m), rel=0.15)
    assert np.std(fit.phase_rad) == pytest.approx(np.mean(fit.phase_se_rad), rel=0.15)
    np.testing.assert_allclose(fit.excitation_amplitude_m, A_h, rtol=1e-9)
    # the same least squares as scipy's curve_fit of sine + cubic (one row)
    tt = t - t[0]

    def model(t, s, c, *p):
        return s * np.sin(2 * np.pi * f * t) + c * np.cos(2 * np.pi * f * t) + np.polyval(p, t)

    p, cov = curve_fit(model, tt, U[0], p0=[1e-11, 1e-11, 0, 0, 0, 0])
    amp = math.hypot(p[0], p[1])
    assert fit.amplitude_m[0] == pytest.approx(amp, rel=1e-6)
    g = np.array([p[0], p[1]]) / amp
    assert fit.amplitude_se_m[0] == pytest.approx(math.sqrt(g @ cov[:2, :2] @ g), rel=1e-3)
    # the phase: the deflection's against the height's (both from t[0])
    ph_u = math.atan2(p[1], p[0])
    ph_h = 2 * np.pi * f * 0 + 0.2 + 2 * np.pi * f * t[0]
    want = np.angle(np.exp(1j * (ph_u - ph_h)))
    assert float(np.angle(np.exp(1j * (fit.phase_rad[0] - want)))) == pytest.approx(0, abs=1e-6)


def test_lockin_phase_convention_and_wrapping():
    f, fs = 10.0, 1000.0
    t = np.arange(2000) / fs
    for phi in (-3.0, -0.5, 0.0, 1.0, 3.1, 4.0, -4.0):
        h = 1e-8 * np.sin(2 * np.pi * f * t + 2.5)
        u = 1e-11 * np.sin(2 * np.pi * f * t + 2.5 + phi)
        fit = modulation_features(t + 17.3, h, u, f)  # any time origin
        want = math.atan2(math.sin(phi), math.cos(phi))  # (−π, π]
        assert float(fit.phase_rad) == pytest.approx(want, abs=1e-9)
        assert -math.pi < float(fit.phase_rad) <= math.pi
    # weights are the linear map of the fit
    w = lockin_weights(t, f)
    X = w @ u
    assert abs(X) == pytest.approx(float(modulation_features(t, h, u, f).amplitude_m), rel=1e-10)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((np.arange(10) / 1000.0, 20.0), "shorter than one period"),
        ((np.arange(100) / 100.0, 50.0), "Nyquist"),
        ((np.arange(100)[::-1] / 100.0, 5.0), "increasing"),
    ],
)
def test_lockin_rejects_what_it_cannot_fit(args, match):
    t, f = args
    with pytest.raises(ValueError, match=match):
        modulation_features(t, np.sin(t), np.cos(t), f)
    with pytest.raises(ValueError, match="finite"):
        modulation_features(np.arange(100) / 100.0, np.full(100, np.nan), np.ones(100), 5.0)


def test_force_at_indentation_first_crossing_and_flags():
    d = np.linspace(0, 1e-6, 101)
    F = 3.0 * d**2 / 1e-6  # smooth, known
    got, ok = force_at_indentation(d, F, 0.505e-6)
    # linear interpolation between 0.50 and 0.51 µm
    F0, F1 = 3 * 0.50e-6**2 / 1e-6, 3 * 0.51e-6**2 / 1e-6
    assert ok and float(got) == pytest.approx(F0 + 0.5 * (F1 - F0), rel=1e-12)
    # first crossing of a non-monotone curve; not reached; starts beyond; NaN padding
    dd = np.array(
        [
            [0.0, 2.0, 1.0, 3.0, np.nan],
            [0.0, 0.5, 0.9, 0.8, 0.7],
            [2.0, 3.0, 4.0, 5.0, 6.0],
            [0.0, 1.0, 2.0, np.nan, np.nan],
        ]
    )
    FF = np.arange(20.0).reshape(4, 5)
    got, ok = force_at_indentation(dd, FF, 1.5)
    assert list(ok) == [True, False, False, True]
    assert got[0] == pytest.approx(0.75) and got[3] == pytest.approx(16.5)
    assert np.isnan(got[1]) and np.isnan(got[2])


def test_relaxation_fit_is_scipys_least_squares():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 2.0, 400)
    F = 2e-9 + 1e-9 * np.exp(-1.3 * t) + 2e-12 * rng.standard_normal(t.size)
    fit = relaxation_features(t, F)

    def model(t, Finf, F0, beta):
        return Finf + (F0 - Finf) * np.exp(-beta * t)

    p, cov = curve_fit(model, t, F, p0=[2e-9, 3e-9, 1.0])
    assert float(fit.force_final_N) == pytest.approx(p[0], rel=1e-7)
    assert float(fit.force_initial_N) == pytest.approx(p[1], rel=1e-7)
    assert float(fit.rate_per_s) == pytest.approx(p[2], rel=1e-6)
    assert float(fit.rate_se_per_s) == pytest.approx(math.sqrt(cov[2, 2]), rel=1e-3)
    # exact exponentials, also with β·T ≪ 1 and β·T ≫ 1
    for beta in (1e-4, 0.3, 300.0):
        f = relaxation_features(t, 1e-9 + 2e-9 * np.exp(-beta * t))
        assert float(f.rate_per_s) == pytest.approx(beta, rel=1e-6)
        assert float(f.force_initial_N) == pytest.approx(3e-9, rel=1e-9)


# --------------------------------------------------------------------------- the round trip
def test_exact_features_are_the_reader_featurisation_of_the_signals(tmp_path):
    """features --route exact == the curve featurisation applied to the simulated curves."""
    sc = seg_scene(
        pause("constant-height", 0.5, 1000),
        mod(100.0, 10, 10000),
        mod(10.0, 4, 1000),
        stop="setpoint_N = 3e-11",
        ind=300e-9,
    )
    cells = make_cells(NORMAL, cancer_params(), dict(NORMAL, e0_Pa=900.0))
    f = scene_features(sc, cells, "exact")
    assert isinstance(f, FlaggedFeatures)
    sig = scene_signals(sc, cells, "exact")
    app, hold = sig.segments[0], sig.segments[1]
    qs, ok = force_at_indentation(app.indentation_m, app.force_N, 300e-9)
    assert ok.all()
    np.testing.assert_allclose(f["qs_force_N"], qs, rtol=1e-12)
    rf = relaxation_features(hold.t_s, hold.force_N)
    np.testing.assert_allclose(f["relax_force_initial_N"], rf.force_initial_N, rtol=1e-12)
    np.testing.assert_allclose(f["relax_rate_per_s"], rf.rate_per_s, rtol=1e-12)
    for s in sig.segments[2:]:
        m = modulation_features(s.t_s, s.fixed_end_height_m, s.deflection_m, s.frequency_Hz)
        tag = f"{s.frequency_Hz:g}Hz"
        np.testing.assert_allclose(f[f"hf_amplitude_{tag}_m"], m.amplitude_m, rtol=1e-12)
        np.testing.assert_allclose(f[f"hf_phase_{tag}_rad"], m.phase_rad, atol=1e-12)
        np.testing.assert_allclose(m.excitation_amplitude_m, 1.1e-8, rtol=1e-9)


def test_unreached_indentation_is_nan_and_flagged():
    sc = seg_scene(pause("constant-force", 0.1), mod(), ind=5e-6)
    cells = make_cells(NORMAL, dict(NORMAL, e0_Pa=20.0, e1_Pa=10.0))
    for route in ("steady", "exact"):
        f = segmented_features(sc, cells, route)
        assert np.isnan(f["qs_force_N"][0])
        assert f.flags["qs_force_N"][0]
        assert "do not reach" in f.notes["qs_force_N"]
        assert np.isnan(f["qs_force_N"]).sum() == f.flags["qs_force_N"].sum() == 1


# --------------------------------------------------------------------------- exact vs steady
@pytest.mark.parametrize("freqs", [((300, 20),), SIX_FREQ], ids=["one", "six"])
def test_steady_within_its_bound_and_the_noise_floor(tmp_path, freqs):
    """Measured: on the derived scene (k = 9.73 mN/m, 13 nN trigger, 0.5 s constant-force
    pause) the steady route's largest error against exact + lock-in, in noise sd, is
    0.32 (amplitude) / 0.15 (phase) at 300 Hz, 0.09 / 0.15 at 3 Hz, 0.02 / 0.02 at 100 Hz,
    0.11 / 0.17 at 30 Hz, 0.002 / 0.009 at 1 Hz, 0.001 / 0.008 at 10 Hz (64 cervical cells,
    benchmarks/bench_segmented.py). The error is the start/stop ring-down of the beam."""
    from brushmap.data.synthetic.params import cell_params_from_table
    from brushmap.data.synthetic.population import sample_parameters

    sc = derived_scene(tmp_path, freqs)
    df = sample_parameters(sc, 6, np.random.default_rng(5))
    cells = cell_params_from_table(df.drop(columns=["label"]), sc.cell)
    fs = segmented_features(sc, cells, "steady")
    fe = segmented_features(sc, cells, "exact")
    mask, why = segmented_steady_valid(sc, cells)
    assert mask.all(), why
    np.testing.assert_allclose(fs["qs_force_N"], fe["qs_force_N"], rtol=1e-6)
    nz = sc.noise
    for f, _ in freqs:
        a, p = f"hf_amplitude_{f}Hz_m", f"hf_phase_{f}Hz_rad"
        A = fe[a]
        sd_a = np.sqrt(nz.amplitude_m**2 + (nz.relative * A) ** 2)
        sd_p = np.sqrt((nz.amplitude_m / A) ** 2 + nz.phase_rad**2)
        dphi = np.angle(np.exp(1j * (fs[p] - fe[p])))
        assert np.all(np.abs(fs[a] - A) <= STEADY_TOLERANCE_SD * sd_a)
        assert np.all(np.abs(dphi) <= STEADY_TOLERANCE_SD * sd_p)


def test_steady_validity_bound_holds_where_steady_is_poor():
    """Near Nyquist, one period, Q = 0.5: steady is flagged, and where it is not flagged
    its error is within the tolerance."""
    cells = make_cells(NORMAL, cancer_params(), dict(NORMAL, e0_Pa=2e4, e1_Pa=2e4))
    flagged = []
    for sc in (
        seg_scene(pause("constant-force", 0.2), mod(480.0, 24, 1000)),
        seg_scene(pause("constant-force", 0.2), mod(100.0, 1, 10000)),
        seg_scene(pause("constant-force", 0.2), mod(100.0, 10, 10000), mod(30.0, 3, 1000), Q=0.5),
        seg_scene(mod(100.0, 10, 10000), mod(10.0, 4, 1000)),
    ):
        mask, why = segmented_steady_valid(sc, cells)
        fs, fe = segmented_features(sc, cells, "steady"), segmented_features(sc, cells, "exact")
        nz = sc.noise
        for m in sc.protocol.modulations:
            tag = f"{m.frequency_Hz:g}Hz"
            a, p = f"hf_amplitude_{tag}_m", f"hf_phase_{tag}_rad"
            A = fe[a]
            sd_a = np.sqrt(nz.amplitude_m**2 + (nz.relative * A) ** 2)
            sd_p = np.sqrt((nz.amplitude_m / A) ** 2 + nz.phase_rad**2)
            dphi = np.angle(np.exp(1j * (fs[p] - fe[p])))
            ok = (np.abs(fs[a] - A) <= STEADY_TOLERANCE_SD * sd_a) & (
                np.abs(dphi) <= STEADY_TOLERANCE_SD * sd_p
            )
            assert np.all(ok[mask]), (tag, why)
        assert all((w == "") == m for w, m in zip(why, mask, strict=True))
        flagged.append(int((~mask).sum()))
    assert flagged[0] == flagged[1] == cells.n_cells  # near Nyquist, one period


# --------------------------------------------------------------------------- extremes
EXTREME_CELLS = {
    "no brush": dict(NORMAL, brush_density_per_m2=0.0),
    "very stiff brush": dict(NORMAL, brush_stiffness_N_per_m=1e4),
    "stiff cell": dict(NORMAL, brush_density_per_m2=0.0, e0_Pa=1e7, e1_Pa=1e7),
    "alpha 1e-4": dict(NORMAL, alpha_per_s=1e-4),
    "alpha 1e4": dict(NORMAL, alpha_per_s=1e4),
}
EXTREME_SCENES = {
    "Q 0.5": lambda: seg_scene(pause("constant-force", 0.2), mod(), Q=0.5),
    "Q 1e5": lambda: seg_scene(pause("constant-force", 0.2), mod(), Q=1e5),
    "near Nyquist": lambda: seg_scene(pause("constant-force", 0.2), mod(480.0, 24, 1000)),
    "1 period": lambda: seg_scene(pause("constant-force", 0.2), mod(100.0, 1, 10000)),
    "hold 1e-3 s": lambda: seg_scene(pause("constant-force", 1e-3, 8000), mod()),
    "hold 100 s": lambda: seg_scene(pause("constant-force", 100.0, 10), mod()),
}


@pytest.mark.parametrize("scene_name", list(EXTREME_SCENES))
def test_extreme_cases_are_finite_and_consistent(scene_name):
    sc = EXTREME_SCENES[scene_name]()
    cells = make_cells(*EXTREME_CELLS.values())
    fe = segmented_features(sc, cells, "exact")
    fs = segmented_features(sc, cells, "steady")
    for f in (fe, fs):
        for k in f:
            flag = f.flags.get(k, np.zeros(cells.n_cells, dtype=bool))
            assert np.all(np.isfinite(f[k]) | flag), (k, f[k])  # finite, or NaN and flagged
            assert np.all(np.isnan(f[k][flag]))
    # the stiff cell (37 pm at the trigger) does not reach 100 nm: flagged, not silent
    assert list(fe.flags["qs_force_N"]) == list(fs.flags["qs_force_N"]) == [0, 0, 1, 0, 0]
    np.testing.assert_allclose(fs["qs_force_N"], fe["qs_force_N"], rtol=1e-6)
    (m,) = sc.protocol.modulations
    a = f"hf_amplitude_{m.frequency_Hz:g}Hz_m"
    # steady and exact describe the same response: within the ring-down leak (≤ 25 % at
    # one period / near Nyquist, far less elsewhere); the stiff cell pins the tip (U → −A)
    np.testing.assert_allclose(fs[a], fe[a], rtol=0.25)
    # the stiff cell's deflection is most of the excitation (tip pinned)
    assert fe[a][2] > 0.9 * m.amplitude_m


def test_two_stage_cell_changing_stage_during_modulations_is_a_route_error():
    # σ_c of this cell lies between the held stress and its relaxed value at constant height
    cell = make_cells(dict(NORMAL, brush_stiffness_stage2_N_per_m=0.05, critical_brush_strain=1.12))
    sc = seg_scene(pause("constant-height", 0.01), mod(10.0, 20, 1000), stop="setpoint_N = 2.4e-10")
    with pytest.raises(RouteError, match="cell 0.*stage"):
        segmented_features(sc, cell, "exact")
    with pytest.raises(RouteError, match="stage"):
        segmented_features(sc, cell, "steady")
    mask, why = segmented_steady_valid(sc, cell)
    assert not mask[0] and "stage" in why[0]


def test_unsupported_protocols_raise_clear_errors():
    cell = make_cells(NORMAL)
    sc = seg_scene(mod(), pause("constant-force", 0.1))
    with pytest.raises(RouteError, match="constant-force pause after a modulation"):
        segmented_features(sc, cell, "exact")
    # a 1-period 300 Hz segment is younger than the ring-down bound and off the next grid
    sc = seg_scene(pause("constant-force", 0.1), mod(300.0, 1, 9000), mod(100.0, 10, 10000))
    with pytest.raises(RouteError, match="ring-down bound"):
        segmented_features(sc, cell, "exact")
    with pytest.raises(ValueError, match="routes exact and steady"):
        segmented_features(sc, cell, "reference")


def test_young_on_grid_response_is_exact_lti_and_equals_the_closed_form(monkeypatch):
    """A response started one segment earlier on the next segment's grid: exact_lti over the
    longer record; where its ring-down has died out it equals the steady closed form."""
    from brushmap.forward import segmented as sm

    sc = seg_scene(pause("constant-force", 0.1), mod(100.0, 10, 10000), mod(10.0, 4, 1000))
    cells = make_cells(NORMAL, cancer_params())
    closed = segmented_signals(sc, cells).segments[3]
    monkeypatch.setattr(sm, "ringdown_age_s", lambda bp, f: math.inf)  # force exact_lti
    exact = segmented_signals(sc, cells).segments[3]
    assert np.abs(exact.deflection_m - closed.deflection_m).max() <= 1e-9 * 1.1e-8
    assert np.abs(exact.force_N - closed.force_N).max() <= 1e-9 * np.abs(closed.force_N).max()


@pytest.mark.parametrize("route", ["exact", "steady"])
def test_consistent_series_strain_is_served_by_the_segmented_routes(tmp_path, route):
    """``[cell] series_strain = "consistent"`` reaches the segmented routes (it was ignored:
    their operators took the printed law). Independent identity: the consistent brush
    modulus λ C k_b l_v equals the printed λ C k_b' l_b at k_b' = k_b l_v/l_b (both stages);
    the second cell has two stages but stays in stage 1 (σ_c would differ with k_b')."""
    from dataclasses import replace as dc_replace

    base = derived_scene(tmp_path, SIX_FREQ[:2])
    sc = dc_replace(
        base,
        cell=dc_replace(base.cell, series_strain="consistent"),
        solver=dc_replace(base.solver, route=route),
    )
    two = dict(NORMAL, brush_stiffness_stage2_N_per_m=0.05, critical_brush_strain=0.8)
    cells = make_cells(NORMAL, two)
    s = NORMAL["cell_length_m"] / NORMAL["brush_length_m"]
    printed = make_cells(
        dict(NORMAL, brush_stiffness_N_per_m=0.01 * s),
        dict(two, brush_stiffness_N_per_m=0.01 * s, brush_stiffness_stage2_N_per_m=0.05 * s),
    )
    f_cons = segmented_features(sc, cells, route=route)
    f_ref = segmented_features(dc_replace(sc, cell=base.cell), printed, route=route)
    f_print = segmented_features(dc_replace(sc, cell=base.cell), cells, route=route)
    for k in f_cons:
        np.testing.assert_allclose(f_cons[k], f_ref[k], rtol=1e-10, atol=0, err_msg=k)
    # and the law matters (the test can fail): printed with the same cells differs
    for k in ("qs_force_N", "hf_amplitude_300Hz_m", "hf_amplitude_3Hz_m"):
        assert not np.allclose(f_cons[k], f_print[k], rtol=1e-3, atol=0), k
