"""Lee–Radok product integration (brushmap.forward.lee_radok_quadrature, MODEL.md §10).

Oracles: the closed form of a power-law half-space under a constant-rate ramp of a
sphere; scipy quadrature of the Lee–Radok integral on a smooth indentation history;
an ODE (scipy solve_ivp) of the Maxwell arms with the cantilever in series; the column
two-stage brush of brushmap.data.afm.relaxation_models (exact stepping) for the brush
stepper with a column contact; Eq. 10 for a single-stage brush.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq
from scipy.special import beta as beta_fn

from brushmap.forward import lee_radok_quadrature as lq
from brushmap.forward.contact import contact_law
from brushmap.scene import Contact

LAW = contact_law(Contact(shape="sphere", radius_m=5e-6, poisson_ratio=0.5))
C, N = LAW.prefactor, LAW.exponent


@pytest.mark.parametrize("shape", ["sphere", "cone"])
def test_power_law_ramp_closed_form(shape):
    """δ = v t: F = c E0 t0^β n vⁿ B(n, 1 − β) tⁿ⁻ᵝ (rigid lever; n = 3/2 sphere, 2 cone)."""
    law = LAW if shape == "sphere" else contact_law(Contact(shape="cone", half_angle_deg=35.0))
    c, n = law.prefactor, law.exponent
    v, E0 = 2e-6, 400.0
    t = np.linspace(0.0, 1.0, 801)
    for b in (0.1, 0.3, 0.6):
        ker = lq.RelaxationKernel.make(1, power_law_modulus_Pa=E0, power_law_exponent=b)
        F = lq.lee_radok_force(t, v * t, ker, c, n).force_N[0]
        exact = c * E0 * n * v**n * beta_fn(n, 1.0 - b) * t ** (n - b)
        # the first interval carries the error (D″ ~ t^-½ there), then it is O(h²)
        assert np.abs(F - exact).max() < 5e-4 * exact.max()
        assert np.abs(F - exact)[100:].max() < 5e-5 * exact.max()
        assert np.allclose(F[50:], exact[50:], rtol=2e-3, atol=0.0)


def _smooth_delta(t):
    return 1e-6 * (1.0 + 0.8 * np.sin(1.3 * t) ** 2 + 0.4 * t)


def _smooth_ddelta(t):
    return 1e-6 * (0.8 * 1.3 * np.sin(2.6 * t) + 0.4)


@pytest.mark.parametrize(
    "kw",
    [
        {"relaxed_Pa": 120.0, "arm_moduli_Pa": [300.0, 60.0], "arm_rates_per_s": [4.0, 0.3]},
        {"power_law_modulus_Pa": 350.0, "power_law_exponent": 0.25},
        {
            "relaxed_Pa": 40.0,
            "arm_moduli_Pa": [90.0],
            "arm_rates_per_s": [2.0],
            "power_law_modulus_Pa": 350.0,
            "power_law_exponent": 0.4,
            "newtonian_viscosity_Pa_s": 1.5,
        },
    ],
)
def test_general_kernel_against_quad(kw):
    """F(t) = c ∫₀ᵗ E(t − τ) dD/dτ dτ (+ c μ dD/dt) by QUADPACK on a smooth δ(t),
    the preload δ(0) relaxed (only increments of D after t = 0 count)."""
    t = np.linspace(0.0, 3.0, 1201)
    ker = lq.RelaxationKernel.make(1, **kw)
    d0 = float(_smooth_delta(0.0))
    res = lq.lee_radok_force(t, _smooth_delta(t) - d0, ker, C, N, np.inf, d0)
    E0 = kw.get("power_law_modulus_Pa", 0.0)
    b = kw.get("power_law_exponent", 0.0)
    mu = kw.get("newtonian_viscosity_Pa_s", 0.0)

    def dD(s):
        return N * _smooth_delta(s) ** (N - 1) * _smooth_ddelta(s)

    for tk in (0.4, 1.7, 3.0):
        prony = quad(
            lambda s, tk=tk: (
                float(ker.modulus_Pa(np.array([tk - s]))[0] - (E0 * (tk - s) ** -b if E0 else 0.0))
                * dD(s)
            ),
            0,
            tk,
            limit=200,
        )[0]
        pl_part = quad(lambda s: dD(s), 0, tk, weight="alg", wvar=(0, -b))[0] * E0 if E0 else 0.0
        exact = C * (prony + pl_part + mu * dD(tk))
        got = res.force_N[0][np.argmin(np.abs(t - tk))]
        assert got == pytest.approx(exact, rel=2e-4)


def test_maxwell_arms_with_cantilever_against_ode():
    """Cantilever in series: solve_ivp of the arm forces x_i with δ = u − F/k from
    F = c (e∞ X + Σ x_i), X = δⁿ (root finding), dx_i/dt = e_i dX/dt − a_i x_i."""
    e_inf, arms, rates = 150.0, np.array([400.0, 80.0]), np.array([6.0, 0.4])
    k, v, t_ramp, d0 = 0.02, 10e-6, 0.5, 0.3e-6

    def u_of(t):
        return v * min(t, t_ramp)

    def force(x, u):
        return brentq(
            lambda f: f - C * (e_inf * (max(d0 + u - f / k, 0.0) ** N - d0**N) + x.sum()),
            -1e-3,
            1e-3,
            xtol=1e-22,
        )

    def rhs(t, x):
        u = u_of(t)
        f = force(x, u)
        dl = d0 + u - f / k
        G = N * dl ** (N - 1)
        du = v if t < t_ramp else 0.0
        Eg = e_inf + arms.sum()
        dX = G * (du + C / k * (rates * x).sum()) / (1.0 + G * C * Eg / k)
        return arms * dX - rates * x

    t = np.r_[np.linspace(0, t_ramp, 401), np.linspace(t_ramp, 5.0, 401)[1:]]
    sol = solve_ivp(
        rhs, (0, 5.0), np.zeros(2), t_eval=t, method="Radau", rtol=1e-10, atol=1e-22, max_step=0.01
    )
    F_ode = np.array([force(sol.y[:, i], u_of(ti)) for i, ti in enumerate(sol.t)])
    ker = lq.RelaxationKernel.make(1, e_inf, arms, rates)
    res = lq.lee_radok_force(t, np.minimum(t, t_ramp) * v, ker, C, N, k, d0)
    assert np.abs(res.force_N[0] - F_ode).max() < 2e-4 * np.abs(F_ode).max()
    assert res.max_residual_N[0] < 1e-15
    assert not res.receding[0]
    # the lever takes its share: the indentation is the travel minus F/k
    ref = d0 + np.minimum(t, t_ramp) * v - res.force_N[0] / k
    assert np.allclose(res.indentation_m[0], ref, rtol=1e-12, atol=0.0)


def test_numba_stepping_equals_the_numpy_weights():
    rng = np.random.default_rng(0)
    t = np.sort(np.r_[0.0, rng.uniform(0, 3, 60)])
    u = np.minimum(t, 1.0) * 5e-6
    ker = lq.RelaxationKernel.make(
        2, 50.0, [[30.0], [10.0]], [[1.0], [3.0]], 400.0, [0.3, 0.5], [2.0, 0.0]
    )
    res = lq.lee_radok_force(t, u, ker, 1e-3, 1.5, np.inf, [0.0, 1e-6])
    W = lq.quadrature_weights(t, ker)
    D = np.maximum(np.array([0.0, 1e-6])[:, None] + u, 0.0) ** 1.5
    ref = 1e-3 * np.einsum("nkj,nj->nk", W, np.diff(D, axis=1))
    assert np.allclose(res.force_N, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_single_stage_brush_is_the_sls_of_eq10():
    from brushmap.data.afm.relaxation_models import stage_relaxation

    t = np.r_[np.linspace(0, 1, 301), np.linspace(1, 10, 301)[1:]]
    u = 8e-6 * np.minimum(t, 1.0)
    K, g_inf, g_1, a, k, d0 = 900.0, 150.0, 250.0, 0.5, 0.05, 0.5e-6
    br = lq.lee_radok_brush_force(
        t, u, C, N, LAW.area_coeff, LAW.area_exponent, k, d0, K, 4 * K, np.inf, g_inf, g_1, a
    )
    e0, e1, ai = stage_relaxation(K, g_inf, g_1, a)
    ker = lq.RelaxationKernel.make(1, e0, [e1], [ai])
    ref = lq.lee_radok_force(t, u, ker, C, N, k, d0)
    # X_v (brush stepper) or X (kernel) piecewise linear: equal to O(h²)
    assert np.abs(br.force_N - ref.force_N).max() < 1e-5 * ref.force_N.max()
    assert not br.stage2.any()


def test_brush_with_a_column_contact_is_the_column_two_stage_brush():
    """n = 1 and a constant area make the pressure the brush force: the stepper must
    reproduce the column model's exact stepping (switch located to first order)."""
    from brushmap.data.afm.relaxation_models import two_stage_force

    t = np.r_[np.linspace(0, 1, 4001), np.linspace(1, 20, 4001)[1:]]
    u = 10e-6 * np.minimum(t, 1.0)
    p = dict(k=0.2, k1=0.02, k2=0.2, fc=60e-9, g_inf=0.008, g_1=0.02, alpha=0.35)
    ref = two_stage_force(t, u, p["k"], p["k1"], p["k2"], p["fc"], p["g_inf"], p["g_1"], p["alpha"])
    got = lq.lee_radok_brush_force(
        t,
        u,
        1.0,
        1.0,
        1.0,
        0.0,
        p["k"],
        0.0,
        p["k1"],
        p["k2"],
        p["fc"],
        p["g_inf"],
        p["g_1"],
        p["alpha"],
    )
    assert got.stage2.any() and not got.stage2.all()
    assert np.abs(got.force_N[0] - ref).max() < 1e-3 * ref.max()


def test_model_grid_keeps_ends_corners_and_grows_in_the_hold():
    t = np.r_[np.arange(0, 1, 1 / 2048), np.arange(1, 21, 1 / 256)]
    u = 20e-6 * np.minimum(t, 1.0)
    idx = lq.model_grid(t, u)
    assert idx[0] == 0 and idx[-1] == t.size - 1
    assert np.argmin(np.abs(t - 1.0)) in idx  # the end of the ramp
    hold = np.diff(t[idx])[t[idx][1:] > 1.5][:-1]  # the last interval ends the record
    assert (np.diff(hold) >= -1e-12).all() and hold[-1] > 20 * hold[0]
    assert idx.size < 400


def test_bad_input_is_refused():
    ker = lq.RelaxationKernel.make(1, 100.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        lq.lee_radok_force([0.0, 0.0, 1.0], [0, 1e-6, 2e-6], ker, C, N)
    with pytest.raises(ValueError, match="contact_offset_m"):
        lq.lee_radok_force([0.0, 1.0], [0, 1e-6], ker, C, N, 1.0, -1e-6)
    with pytest.raises(ValueError, match="power_law_exponent"):
        lq.RelaxationKernel.make(1, power_law_modulus_Pa=1.0, power_law_exponent=1.0)
    with pytest.raises(ValueError, match="arm_rates_per_s"):
        lq.RelaxationKernel.make(1, 1.0, [1.0], [0.0])
    with pytest.raises(ValueError, match="alpha_per_s"):
        lq.lee_radok_brush_force(
            [0.0, 1.0], [0, 1e-6], C, N, 1.0, 1.0, 1.0, 0.0, 1.0, 2.0, 1.0, 1.0, 1.0, 0.0
        )
    assert math.isfinite(C)


def test_agrees_with_the_ode_route_of_forward_lee_radok():
    """Two independent routes of the same physics: the quadrature (this module) and the
    operator-form ODE (brushmap.forward.lee_radok, TR-BDF2) for brush + SLS cells in
    one stage (Eq. 8 → Eq. 10 kernel), sphere, lever in series, ramp then hold."""
    from brushmap.forward.cell import CellParams, relaxation_parameters
    from brushmap.forward.lee_radok import PathPiece, lee_radok_path

    cells = CellParams.from_arrays(
        brush_density_per_m2=np.array([300e12, 180e12, 0.0]),
        brush_stiffness_N_per_m=0.01,
        brush_length_m=np.array([2.4e-6, 2.6e-6, 2.0e-6]),
        area_ratio=1e-4,
        cell_length_m=8e-6,
        e0_Pa=np.array([230.0, 400.0, 120.0]),
        e1_Pa=np.array([210.0, 50.0, 300.0]),
        alpha_per_s=np.array([0.125, 2.0, 20.0]),
    )
    ops = cells.stage_operators()
    k, v, t_ramp, t_hold = 0.05, 2e-6, 1.0, 4.0
    ts_r = np.linspace(0.0, t_ramp, 201)
    ts_h = np.linspace(0.0, t_hold, 201)
    path = lee_radok_path(
        LAW,
        ops,
        1.0 / k,
        [
            PathPiece("ramp", t_ramp, velocity_m_per_s=v, samples_s=tuple(ts_r)),
            PathPiece("hold_height", t_hold, samples_s=tuple(ts_h)),
        ],
        steps=1024,
    )
    ode = np.concatenate([path.pieces[0].force_N, path.pieces[1].force_N[:, 1:]], axis=1)
    e0i, e1i, ai = relaxation_parameters(ops.p1_s[0], ops.q0_Pa[0], ops.q1_Pa_s[0])
    t = np.r_[np.linspace(0, t_ramp, 4001), t_ramp + np.linspace(0, t_hold, 4001)[1:]]
    ker = lq.RelaxationKernel.make(3, e0i, e1i[:, None], ai[:, None])
    quad_route = lq.lee_radok_force(t, v * np.minimum(t, t_ramp), ker, C, N, k, 0.0)
    t_s = np.r_[ts_r, t_ramp + ts_h[1:]]
    got = np.stack([np.interp(t_s, t, f) for f in quad_route.force_N])
    rel = np.abs(got - ode).max() / np.abs(ode).max()
    print(f"quadrature vs ODE: largest difference {rel:.2e} of the peak force")
    assert np.abs(ode).max() > 1e-9 and rel < 1e-4


def test_creep_form_inverts_the_force_form():
    """lee_radok_indentation(F) returns the δ that lee_radok_force produced F from (with
    the lever in series, δ = δ_p + u − F/k), for every kernel term."""
    t = np.r_[np.linspace(0, 1, 201), np.linspace(1, 6, 101)[1:]]
    u = 6e-6 * np.minimum(t, 1.0)
    ker = lq.RelaxationKernel.make(
        2, [80.0, 0.0], [[200.0], [0.0]], [[1.5], [1.0]], [0.0, 300.0], [0.0, 0.25], [0.5, 0.2]
    )
    res = lq.lee_radok_force(t, u, ker, C, N, 0.05, [0.3e-6, 0.0])
    back = lq.lee_radok_indentation(t, res.force_N, ker, C, N, [0.3e-6, 0.0])
    assert np.allclose(back, res.indentation_m, rtol=1e-9, atol=1e-9 * res.indentation_m.max())
    # a constant force after a step creeps: the indentation grows in the hold
    F = np.where(t > 0, 5e-9, 0.0)
    d = lq.lee_radok_indentation(t, F, ker, C, N, 0.0)
    assert (np.diff(d[:, 1:], axis=1) > 0).all()
