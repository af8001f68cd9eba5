"""Relaxation models on a loading history (brushmap.data.afm.relaxation_models, issue 13 §5).

Forward responses are checked against independent routes: ``solve_ivp`` of the same
network written with dashpot displacements (not arm forces) and the series force
balance solved by root finding, closed forms for a ramp-hold with a rigid indenter,
and the cell operators of :mod:`brushmap.forward.cell` (Eqs. 8, 10). The fits and the
criterion are checked on synthetic histories of each model; the real curves must give
finite scores.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from brushmap.data.afm import relaxation_models as rm
from brushmap.forward.cell import operators, relaxation_parameters

AFM_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
SR_FILES = [AFM_DIR / "fmt-jpk-sr_cell1-0008.jpk-force"] + [
    AFM_DIR / f"sr_oocyte_cell1-000{i}.jpk-force" for i in range(1, 6)
]

# A history like the shared curves: 1 s approach at 2048 Hz, then a 20 s hold at 256 Hz.
T = np.r_[np.arange(0, 1, 1 / 2048), np.arange(1, 21, 1 / 256)]
V = 10e-6  # m/s
U = V * np.minimum(T, 1.0)
K_CANT = 0.2  # N/m: soft enough that the cantilever compliance matters (~5 %)
TRUE = {
    "sls": [0.006, 0.009, 0.3],
    "two_relaxation_times": [0.005, 0.008, 1.0, 0.004, 0.08],
    "two_stage_brush": [0.02, 0.2, 60e-9, 0.008, 0.02, 0.35],
}
NOISE_N = 0.3e-9


def _drive(t: float) -> float:
    return V * min(t, 1.0)


def _history(force: np.ndarray | None = None, k: float = K_CANT, **kw) -> rm.LoadingHistory:
    f = np.zeros_like(T) if force is None else force
    return rm.loading_history(T, U, f, k, **kw)


@pytest.fixture(scope="module")
def synthetic() -> dict[str, rm.LoadingHistory]:
    """Noisy synthetic histories of each model (white noise, 0.3 nN)."""
    rng = np.random.default_rng(3)
    out = {}
    for name, p in TRUE.items():
        f = rm.simulate(name, _history(), p)
        out[name] = _history(f + rng.normal(0.0, NOISE_N, T.size))
    return out


@pytest.fixture(scope="module")
def comparisons(synthetic) -> dict[str, rm.Comparison]:
    return {name: rm.compare_models(h) for name, h in synthetic.items()}


# -- forward responses against independent solutions -----------------------------------


def _maxwell_ivp(k: float, k_inf: float, ks, alphas) -> np.ndarray:
    """Generalised Maxwell solid behind a cantilever, states = dashpot displacements."""
    ks, alphas = np.asarray(ks), np.asarray(alphas)

    def node(u: float, y: np.ndarray) -> float:  # force balance -> indentation
        if np.isinf(k):
            return u
        return (k * u + ks @ y) / (k + k_inf + ks.sum())

    sol = solve_ivp(
        lambda t, y: alphas * (node(_drive(t), y) - y),
        (0.0, T[-1]),
        np.zeros(ks.size),
        t_eval=T,
        method="LSODA",
        rtol=1e-11,
        atol=1e-18,
        max_step=0.01,
    )
    d = np.array([node(_drive(t), y) for t, y in zip(T, sol.y.T, strict=True)])
    return k_inf * d + (ks[:, None] * (d[None, :] - sol.y)).sum(axis=0)


def _brush_ivp(k: float, k1: float, k2: float, f_c: float, g_inf: float, g1: float, alpha):
    """Cantilever + symmetric two-stage brush + SLS; the force from the series balance
    ``u = F/k + delta_b(F) + (F + g1 y)/g0`` by root finding, state = dashpot y."""
    g0 = g_inf + g1

    def delta_b(f: float) -> float:
        a = abs(f)
        return f / k1 if a <= f_c else np.sign(f) * (f_c / k1 + (a - f_c) / k2)

    def force(u: float, y: float) -> float:
        def g(f):
            return (0.0 if np.isinf(k) else f / k) + delta_b(f) + (f + g1 * y) / g0 - u

        return brentq(g, -1e-3, 1e-3, xtol=1e-22, rtol=1e-15)

    def rhs(t, y):
        f = force(_drive(t), y[0])
        return [alpha * ((f + g1 * y[0]) / g0 - y[0])]

    sol = solve_ivp(
        rhs, (0.0, T[-1]), [0.0], t_eval=T, method="LSODA", rtol=1e-11, atol=1e-18, max_step=2e-3
    )
    return np.array([force(_drive(t), y[0]) for t, y in zip(T, sol.y.T, strict=True)])


@pytest.mark.parametrize("k", [K_CANT, np.inf])
@pytest.mark.parametrize(
    ("k_inf", "ks", "alphas"), [(0.01, [0.02], [0.5]), (0.01, [0.03, 0.01], [5.0, 0.2])]
)
def test_maxwell_force_matches_ode_with_cantilever(k, k_inf, ks, alphas) -> None:
    ref = _maxwell_ivp(k, k_inf, ks, alphas)
    got = rm.maxwell_force(T, U, k, k_inf, np.array(ks), np.array(alphas))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * np.max(np.abs(ref)))


def test_maxwell_force_rigid_ramp_hold_closed_form() -> None:
    # F = k_inf d + sum k_i v / a_i (exp(-a_i (t - min(t, t_r))) - exp(-a_i t))
    k_inf, arms = 0.01, [(0.03, 5.0), (0.01, 0.2)]
    tm = np.minimum(T, 1.0)
    ref = k_inf * V * tm
    for k_i, a_i in arms:
        ref = ref + k_i * V / a_i * (np.exp(-a_i * (T - tm)) - np.exp(-a_i * T))
    got = rm.maxwell_force(T, U, np.inf, k_inf, np.array([0.03, 0.01]), np.array([5.0, 0.2]))
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * ref.max())


def test_sls_hold_relaxes_at_eq18_rate() -> None:
    # Behind the cantilever the hold relaxes with beta = alpha (k + k_inf) / (k + k_0).
    k_inf, k_1, alpha = TRUE["sls"]
    f = rm.simulate("sls", _history(), TRUE["sls"])
    hold = T > 1.5
    beta = alpha * (K_CANT + k_inf) / (K_CANT + k_inf + k_1)
    f_inf = K_CANT * k_inf / (K_CANT + k_inf) * V
    slope = np.polyfit(T[hold], np.log(f[hold] - f_inf), 1)[0]
    assert -slope == pytest.approx(beta, rel=1e-6)


@pytest.mark.parametrize(
    "params",
    [
        (K_CANT, 0.02, 0.2, 80e-9, 0.01, 0.03, 1.0),  # stage 2 in the ramp, back in the hold
        (np.inf, 0.02, 0.2, 80e-9, 0.01, 0.03, 1.0),  # rigid cantilever
        (K_CANT, 0.02, 0.05, 25e-9, 0.01, 0.03, 3.0),  # stage 2 from 0.2 s to the end
    ],
)
def test_two_stage_force_matches_root_finding_ode(params) -> None:
    ref = _brush_ivp(*params)
    got = rm.two_stage_force(T, U, *params)
    in2 = np.abs(ref) > params[3]
    assert in2.any() and (~in2).any()  # both stages occur
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-8 * np.max(np.abs(ref)))


def test_single_stage_brush_is_the_sls_of_eq10() -> None:
    # F_c = inf (or K_2 = K_1): a spring K in series with an SLS is the SLS of Eq. 10.
    kb, g_inf, g1, alpha = 0.02, 0.01, 0.03, 1.0
    e0, e1, a = rm.stage_relaxation(kb, g_inf, g1, alpha)
    brush = rm.two_stage_force(T, U, K_CANT, kb, 0.2, np.inf, g_inf, g1, alpha)
    sls = rm.maxwell_force(T, U, K_CANT, e0, np.array([e1]), np.array([a]))
    np.testing.assert_allclose(brush, sls, rtol=1e-10, atol=1e-18)
    # Eq. 8 -> Eq. 10 of the cell model, moduli in place of stiffnesses (l_b -> 0).
    p1, q0, q1 = operators(kb, g_inf, g1, alpha, 0.0, 1.0)
    np.testing.assert_allclose(relaxation_parameters(p1, q0, q1), (e0, e1, a), rtol=1e-12)


def test_relaxation_functions_of_the_entries() -> None:
    t = np.linspace(0, 10, 5)
    p = TRUE["two_relaxation_times"]
    np.testing.assert_allclose(
        rm.MODELS["two_relaxation_times"].relaxation(t, np.array(p)),
        p[0] + p[1] * np.exp(-p[2] * t) + p[3] * np.exp(-p[4] * t),
    )
    for m in rm.MODELS.values():
        assert len(m.parameters) == m.n_parameters and m.info
        p = np.array(TRUE[m.name])
        np.testing.assert_allclose(
            m.to_natural(m.to_free(p, (1.0, 1.0, 1e-7)), (1.0, 1.0, 1e-7)), p
        )


# -- fits and criterion on synthetic histories ------------------------------------------


def test_fits_recover_known_parameters(synthetic, comparisons) -> None:
    for name in ("sls", "two_relaxation_times"):
        fit = comparisons[name].fits[name]
        np.testing.assert_allclose(list(fit.params.values()), TRUE[name], rtol=0.01)
        # the grid averages blocks of n_b samples: sd^2 = mean(NOISE^2 / n_b)
        n_b = np.bincount(synthetic[name].block)
        assert fit.sigma_N == pytest.approx(NOISE_N * np.sqrt(np.mean(1 / n_b)), rel=0.05)
    # The brush's natural parameters have a near-flat direction; what the data fix are
    # F_c and the stage-wise relaxation functions (Eq. 10), recovered to 1 %.
    fit = comparisons["two_stage_brush"].fits["two_stage_brush"]
    p, q = TRUE["two_stage_brush"], list(fit.params.values())
    assert fit.engaged and q[2] == pytest.approx(p[2], rel=0.01)
    for stage in (0, 1):
        np.testing.assert_allclose(
            rm.stage_relaxation(q[stage], *q[3:]), rm.stage_relaxation(p[stage], *p[3:]), rtol=0.01
        )


def test_criterion_prefers_the_true_model(comparisons) -> None:
    for name, cmp in comparisons.items():
        assert cmp.best == name, {n: f.bic for n, f in cmp.fits.items()}
        assert cmp.tau == pytest.approx(1.0, abs=0.3)  # white noise: no thinning


def test_brush_on_sls_data_is_an_sls(comparisons) -> None:
    fits = comparisons["sls"].fits
    brush = fits["two_stage_brush"]
    assert not brush.engaged and brush.n_parameters == 3
    assert brush.bic == fits["sls"].bic
    assert np.isinf(brush.params["critical_force_N"])


def test_bic_and_psis_loo_agree_where_psis_is_reliable(synthetic, comparisons) -> None:
    # On white-noise curves of the linear models PSIS-LOO is reliable (all k < 0.7) and
    # ranks the models as the BIC does; p_loo is the parameter count (+ sigma).
    h, fits = synthetic["two_relaxation_times"], comparisons["two_relaxation_times"].fits
    loo = {n: rm.psis_loo(fits[n], h, n_draws=200) for n in ("sls", "two_relaxation_times")}
    assert all(r.pareto_k_max < 0.7 and r.proposal_k < 0.7 for r in loo.values()), loo
    assert loo["two_relaxation_times"].elpd_loo > loo["sls"].elpd_loo + 100
    assert loo["two_relaxation_times"].p_loo == pytest.approx(6, abs=1.5)
    # SLS data: the SLS is reliable; the two-time fit is degenerate there (k_1 -> 0), and
    # PSIS says so (k > 0.7) - the regime in which the module relies on the BIC.
    h, fits = synthetic["sls"], comparisons["sls"].fits
    sls = rm.psis_loo(fits["sls"], h, n_draws=200)
    assert sls.pareto_k_max < 0.7 and sls.proposal_k < 0.7
    assert sls.p_loo == pytest.approx(4, abs=1.5)
    with pytest.raises(ValueError, match="collapsed"):
        rm.psis_loo(fits["two_stage_brush"], h)


def test_thinning_scales_the_score() -> None:
    rng = np.random.default_rng(5)
    h = _history(rm.simulate("sls", _history(), TRUE["sls"]) + rng.normal(0, NOISE_N, T.size))
    f1 = rm.fit_model("sls", h, tau=1.0)
    f10 = rm.fit_model("sls", h, tau=10.0)
    assert f10.loglik == pytest.approx(f1.loglik / 10, rel=1e-12)
    assert f10.n_effective == pytest.approx(h.observed.size / 10)
    # an AR(1) series of coefficient 0.9 has tau = 19
    e = rng.normal(size=20000)
    x = np.zeros_like(e)
    for i in range(1, e.size):
        x[i] = 0.9 * x[i - 1] + e[i]
    assert rm.autocorrelation_time(x) == pytest.approx(19.0, rel=0.15)


def test_likelihood_grid_and_scoring_mask() -> None:
    h = _history()
    # 21 s over at most 2048 points -> ~10 ms blocks: 20 approach samples, 3 hold samples
    counts = np.bincount(h.block)
    assert counts[0] == 21 or counts[0] == 20
    assert counts[-2] == 3
    hold = _history(scored=T >= 1.0)
    assert hold.observed.size < h.observed.size
    assert np.all(hold.block_mean(T)[hold.scored] >= 1.0)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"time_s": T[::-1]}, "increase"),
        ({"force_N": np.full(T.size, np.nan)}, "non-finite"),
        ({"spring_constant_N_per_m": 0.0}, "spring_constant"),
        ({"spring_constant_N_per_m": np.nan}, "spring_constant"),
        ({"time_s": T[:5], "travel_m": U[:5], "force_N": U[:5]}, "at least 10"),
    ],
)
def test_bad_history_is_refused(kw, match) -> None:
    args = {"time_s": T, "travel_m": U, "force_N": np.zeros_like(T), "spring_constant_N_per_m": 1}
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        rm.loading_history(**args)


def test_unknown_model_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown relaxation model"):
        rm.compare_models(_history(), ("sls", "maxwell"))


# -- real curves ------------------------------------------------------------------------


def _real_history(path: Path) -> rm.LoadingHistory:
    from brushmap.data.afm import afm_curves as ac
    from brushmap.data.afm.measured import load_curves

    c = load_curves(path)[0]
    base = ac.baseline_from_pause(c.force[c.segment == 0])
    appr, hold = np.flatnonzero(c.segment == 1), np.flatnonzero(c.segment == 2)
    ic = ac.contact_point_index(
        c.height[appr], c.force[appr] - base(c.height[appr]), c.spring_constant, 0
    )
    sel = np.r_[appr[ic:], hold]
    return rm.loading_history(
        c.time[sel],
        c.height[appr[ic]] - c.height[sel],
        c.force[sel] - base(c.height[sel]),
        c.spring_constant,
    )


def _check_real(path: Path) -> rm.Comparison:
    if not path.is_file():
        pytest.skip(f"{path.name} not found in {AFM_DIR}")
    cmp = rm.compare_models(_real_history(path))
    assert cmp.best in rm.MODELS
    for fit in cmp.fits.values():
        assert np.isfinite([fit.bic, fit.loglik, fit.sigma_N]).all() and fit.converged
        assert 0.95 < fit.r2 < 1.0
    # the residuals are smooth: the score thins by tens of grid points
    assert 20 < cmp.tau < 300
    return cmp


def test_real_curve_gives_finite_scores() -> None:
    cmp = _check_real(SR_FILES[0])
    # on the whole history the brush's stage 2 engages (module docstring, README)
    assert cmp.fits["two_stage_brush"].engaged


@pytest.mark.slow
@pytest.mark.parametrize("path", SR_FILES[1:], ids=lambda p: p.name)
def test_all_real_curves_give_finite_scores(path: Path) -> None:
    _check_real(path)


def test_best_model_parsimony_rule() -> None:
    def fits(**bic):
        n = {"sls": 3, "two_relaxation_times": 5, "two_stage_brush": 6}
        common = dict(sigma_N=1.0, tau=1.0, n_effective=10.0, loglik=0.0, r2=1.0)
        common |= dict(engaged=True, fitted=None, converged=True, theta=None, jac=None)
        return {
            m: rm.ModelFit(model=m, params={}, n_parameters=n[m], bic=b, **common)
            for m, b in bic.items()
        }

    assert rm.best_model(fits(sls=0.0, two_relaxation_times=-1.9, two_stage_brush=-1.0)) == "sls"
    assert (
        rm.best_model(fits(sls=0.0, two_relaxation_times=-5.0, two_stage_brush=-6.0))
        == "two_relaxation_times"
    )
    assert (
        rm.best_model(fits(sls=0.0, two_relaxation_times=-5.0, two_stage_brush=-7.5))
        == "two_stage_brush"
    )
    # beats the SLS by 3.5 but the two-time model (not itself accepted) only by 1.6
    assert rm.best_model(fits(sls=0.0, two_relaxation_times=-1.9, two_stage_brush=-3.5)) == "sls"


def test_curve_without_spring_constant_is_flagged_not_scored() -> None:
    import dataclasses

    from brushmap.data.afm.measured import featurise_curve, load_curves

    if not SR_FILES[0].is_file():
        pytest.skip(f"{SR_FILES[0].name} not found in {AFM_DIR}")
    curve = dataclasses.replace(load_curves(SR_FILES[0])[0], spring_constant=float("nan"))
    out = featurise_curve(curve)
    assert "relax_models_failed" in out.qc_flag.split(";")
    assert out.values["relax_best_model"] == ""
    assert np.isnan([out.values[f"relax_bic_{m}"] for m in rm.MODELS]).all()


# -- contact (Lee-Radok/Ting) models --------------------------------------------------

# a shorter history for the contact fits: 0.5 s approach at 1024 Hz, 8 s hold at 128 Hz
T_C = np.r_[np.arange(0, 0.5, 1 / 1024), np.arange(0.5, 8.5, 1 / 128)]
U_C = 8e-6 * np.minimum(T_C, 0.5) / 0.5
K_C = 0.2


def _sphere():
    from brushmap.forward.contact import contact_law
    from brushmap.scene import Contact

    return contact_law(Contact(shape="sphere", radius_m=5e-6, poisson_ratio=0.5))


def _contact_history(force=None) -> rm.LoadingHistory:
    f = np.zeros_like(T_C) if force is None else force
    return rm.loading_history(T_C, U_C, f, K_C, contact=_sphere())


TRUE_CONTACT = {
    "ting_two_times": [150.0, 400.0, 6.0, 120.0, 0.4, 0.6e-6],
    "ting_power_law": [600.0, 0.2, 5.0, 0.6e-6],  # mu: 2.5 % of the peak force
}


@pytest.fixture(scope="module")
def contact_comparisons():
    rng = np.random.default_rng(11)
    out = {}
    for name, p in TRUE_CONTACT.items():
        f = rm.simulate(name, _contact_history(), p)
        h = _contact_history(f + rng.normal(0.0, 0.01 * f.max(), f.size))
        out[name] = rm.compare_models(h, ("ting_sls", "ting_power_law", "ting_two_times"))
    return out


def test_contact_models_pick_and_recover_the_truth(contact_comparisons):
    for name, cmp in contact_comparisons.items():
        assert cmp.best == name, (name, {m: f.bic for m, f in cmp.fits.items()})
        fit = cmp.fits[name]
        assert fit.converged and not fit.receding
        got = np.array([fit.params[n] for n in rm.ALL_MODELS[name].parameter_names])
        true = np.array(TRUE_CONTACT[name])
        # moduli, rates and the exponent within 10 %; the weakly determined Newtonian
        # term (2.5 % of the force) within 25 %, the preload offset within 30 %
        loose = [2] if name == "ting_power_law" else []
        tight = [i for i in range(true.size - 1) if i not in loose]
        assert np.allclose(got[tight], true[tight], rtol=0.1), (name, got, true)
        assert np.allclose(got[loose], true[loose], rtol=0.25), (name, got, true)
        assert got[-1] == pytest.approx(true[-1], rel=0.3)


def test_psis_loo_of_a_contact_fit(contact_comparisons):
    fit = contact_comparisons["ting_two_times"].fits["ting_sls"]
    h = _contact_history(None)
    # the history the comparison was fitted to is rebuilt from its noisy force
    rng = np.random.default_rng(11)
    f = rm.simulate("ting_two_times", h, TRUE_CONTACT["ting_two_times"])
    h = _contact_history(f + rng.normal(0.0, 0.01 * f.max(), f.size))
    res = rm.psis_loo(fit, h, n_draws=200)
    assert np.isfinite([res.elpd_loo, res.p_loo]).all()
    assert 0 < res.p_loo < 20


def test_contact_response_is_the_quadrature_with_the_lever():
    """The entry's response is Lee-Radok with the history's lever and tip: the indentation
    it implies, u + delta_p - F/k, reproduces F through the rigid-lever quadrature."""
    from brushmap.forward.lee_radok_quadrature import RelaxationKernel, lee_radok_force

    p = TRUE_CONTACT["ting_two_times"]
    h = _contact_history()
    f = rm.simulate("ting_two_times", h, p)
    law = _sphere()
    delta = p[-1] + U_C - f / K_C
    ker = RelaxationKernel.make(1, p[0], [[p[1], p[3]]], [[p[2], p[4]]])
    rigid = lee_radok_force(T_C, delta - p[-1], ker, law.prefactor, law.exponent, np.inf, p[-1])
    # on the quadrature grid the two are the same model; elsewhere linear interpolation
    idx = h.contact_grid
    assert np.abs(rigid.force_N[0][idx] - f[idx]).max() < 2e-3 * f.max()


def test_contact_models_need_a_tip_and_column_defaults_are_unchanged():
    h = _history()
    assert rm._default_models(h) == rm.COLUMN_MODELS
    with pytest.raises(ValueError, match="need the tip"):
        rm.compare_models(h, ("ting_sls",))
    assert rm._default_models(_contact_history()) == tuple(rm.ALL_MODELS)
    assert set(rm.CONTACT_MODELS) | set(rm.COLUMN_MODELS) == set(rm.ALL_MODELS)


def test_best_model_names_a_brush_only_beyond_the_margin() -> None:
    n = {m: rm.ALL_MODELS[m].n_parameters for m in rm.ALL_MODELS}
    common = dict(sigma_N=1.0, tau=1.0, n_effective=10.0, loglik=0.0, r2=1.0)
    common |= dict(engaged=True, fitted=None, converged=True, theta=None, jac=None)

    def fits(**bic):
        return {
            m: rm.ModelFit(model=m, params={}, n_parameters=n[m], bic=b, **common)
            for m, b in bic.items()
        }

    # the contact brush has the most parameters; it must beat every brush-free model by 2
    f = fits(ting_sls=0.0, ting_power_law=-1.0, ting_two_times=-10.0, ting_two_stage_brush=-11.0)
    assert rm.best_model(f) == "ting_two_times"
    f = fits(ting_sls=0.0, ting_power_law=-1.0, ting_two_times=-10.0, ting_two_stage_brush=-12.5)
    assert rm.best_model(f) == "ting_two_stage_brush"
    # a column brush that "wins" among the column models is not named when a contact
    # model without a brush is within the margin of it
    f = fits(sls=0.0, two_relaxation_times=-5.0, two_stage_brush=-60.0, ting_two_times=-59.0)
    assert rm.best_model(f) == "ting_two_times"
    f = fits(sls=0.0, two_relaxation_times=-5.0, two_stage_brush=-60.0, ting_two_times=-40.0)
    assert rm.best_model(f) == "two_stage_brush"


@pytest.mark.slow
def test_shared_curves_with_a_growing_contact() -> None:
    """docs/relaxation_contact.md: on all six shared curves the two-time Lee-Radok model
    wins; the column brush loses to it and the contact brush is not supported."""
    import dataclasses

    if not all(p.is_file() for p in SR_FILES):
        pytest.skip(f"shared relaxation curves not found in {AFM_DIR}")
    from brushmap.forward.contact import contact_law
    from brushmap.scene import Contact

    law = contact_law(Contact(shape="sphere", radius_m=25e-6, poisson_ratio=0.5))
    hists = [dataclasses.replace(_real_history(p), contact=law) for p in SR_FILES]
    for cmp in rm.compare_curves(hists):
        assert cmp.best == "ting_two_times"
        b = {m: f.bic for m, f in cmp.fits.items()}
        assert b["ting_two_times"] < b["two_stage_brush"] - rm.BIC_MARGIN
        assert b["ting_two_times"] < b["ting_two_stage_brush"] - rm.BIC_MARGIN
        assert all(np.isfinite(list(b.values())))


def test_creep_comparison_recovers_the_force_forms_truth():
    """A history made by the force form (travel in, force out), scored the creep way
    (force in, travel out): the SLS parameters come back and the travel is fitted to
    the noise."""
    p = [150.0, 400.0, 3.0, 0.6e-6]
    h0 = _contact_history()
    f = rm.simulate("ting_sls", h0, p)
    rng = np.random.default_rng(5)
    h = rm.loading_history(T_C, U_C + rng.normal(0.0, 2e-9, T_C.size), f, K_C, contact=_sphere())
    fits = rm.compare_creep(h, ("ting_sls", "ting_two_times"))
    fit = fits["ting_sls"]
    assert fit.converged
    got = np.array([fit.params[n] for n in rm.TING_SLS.parameter_names])
    assert np.allclose(got[:3], p[:3], rtol=0.1) and got[3] == pytest.approx(p[3], rel=0.3)
    assert fit.sigma_N < 2e-9  # the travel's residual sd [m]: block means of 2 nm noise
    assert rm.best_model(fits) == "ting_sls"
    with pytest.raises(ValueError, match="no creep form"):
        rm.compare_creep(h, ("ting_two_stage_brush",))
