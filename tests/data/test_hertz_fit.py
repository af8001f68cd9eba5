"""The Hertz/Sneddon fit of an approach, the creep features and the modulation moduli.

Independent sources: synthetic curves with a known modulus, contact and noise (the law
solved by a fixed point, not by the fit); nanite's fit of the same model on the shared
files; the Wald–Wolfowitz runs distribution by enumeration; closed forms (J = 1/E of an
elastic sample, F*/δ* of a lumped lever).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from brushmap.data.afm import afm_curves as ac
from brushmap.data.afm.creep import creep_features
from brushmap.data.afm.hertz_fit import (
    fit_approach,
    indentation_limit_m,
    lag1_autocorrelation,
    runs_test_z,
    tip_law,
)
from brushmap.data.afm.modulation_moduli import (
    contact_stiffness_N_per_m,
    drag_from_scene,
    youngs_moduli_Pa,
)
from brushmap.data.afm.readers import read_measured_map
from brushmap.forward.contact import tangent_stiffness_N_per_m
from brushmap.scene import Cantilever, CellDefaults, Contact, load_scene

AFM_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
SPOT = AFM_DIR / "fmt-jpk-fd_spot3-0192.jpk-force"
MAP = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
CREEP = AFM_DIR / "fmt-jpk-cc_pr14-polymergel-2021.06.30.jpk-force"
MICRO = AFM_DIR / "microrheology_map4x4_2021-11-05.jpk-force-map"
SR = AFM_DIR / "sr_oocyte_cell1-0001.jpk-force"

SHAPES = [
    Contact("sphere", radius_m=5e-6),
    Contact("cone", half_angle_deg=35.0),
    Contact("pyramid", half_angle_deg=17.5),
]


def _need(*paths: Path) -> None:
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        pytest.skip(f"shared AFM file(s) not found: {', '.join(missing)}")


def _scene(contact: Contact):
    return dataclasses.replace(load_scene("cervical"), contact=contact)


def _synthetic(law, youngs_Pa=2000.0, h_c=8.6e-6, k=0.02, n=4000):
    """Approach of a Hertz/Sneddon sample: F = c E δⁿ with δ = (h_c − h) − F/k (fixed point)."""
    h = np.linspace(10e-6, 8e-6, n)
    f = np.zeros_like(h)
    for _ in range(100):
        f = law.prefactor * youngs_Pa * np.clip(h_c - h - f / k, 0, None) ** law.exponent
    return h, f, k


# -- synthetic curves ------------------------------------------------------------------


@pytest.mark.parametrize("contact", SHAPES, ids=lambda c: c.shape)
def test_known_modulus_and_contact_recovered_with_honest_errors(contact) -> None:
    law = tip_law(contact)
    h, f, k = _synthetic(law)
    rng = np.random.default_rng(7)
    fits = [fit_approach(h, f + rng.normal(0, 20e-12, h.size), k, law, 1200) for _ in range(40)]
    e = np.array([x.youngs_modulus_Pa for x in fits])
    hc = np.array([x.contact_height_m for x in fits])
    se_e = np.array([x.youngs_modulus_se_Pa for x in fits])
    se_hc = np.array([x.contact_height_se_m for x in fits])
    # unbiased within 4 standard errors of the mean of 40 fits
    assert abs(e.mean() - 2000.0) < 4 * e.std() / math.sqrt(40) + 1e-9
    assert abs(hc.mean() - 8.6e-6) < 4 * hc.std() / math.sqrt(40) + 1e-15
    # the reported standard errors match the scatter (within 30 %)
    assert se_e.mean() == pytest.approx(e.std(), rel=0.3)
    assert se_hc.mean() == pytest.approx(hc.std(), rel=0.3)
    # white noise: no systematic flag on (almost) every curve
    assert sum(x.systematic for x in fits) <= 2
    assert all(x.r2 > 0.8 for x in fits)


def test_noise_free_fit_is_exact() -> None:
    law = tip_law(SHAPES[0])
    h, f, k = _synthetic(law)
    fit = fit_approach(h, f, k, law, 1200)
    assert fit.youngs_modulus_Pa == pytest.approx(2000.0, rel=1e-6)
    assert abs(fit.contact_height_m - 8.6e-6) < 1e-12
    assert fit.fit_range_end_m == pytest.approx(np.max((8.6e-6 - h) - f / k), rel=1e-9)
    assert fit.fit_range_start_m < 0


def test_wrong_law_gives_systematic_residuals() -> None:
    # a cone's curve (F ~ δ²) fitted with a sphere (δ^1.5): S-shaped residual, flagged
    cone, sphere = tip_law(SHAPES[1]), tip_law(SHAPES[0])
    h, f, k = _synthetic(cone, youngs_Pa=200.0)
    noisy = f + np.random.default_rng(3).normal(0, 2e-12, h.size)
    assert not fit_approach(h, noisy, k, cone, 1200).systematic
    wrong = fit_approach(h, noisy, k, sphere, 1200)
    assert wrong.systematic and wrong.runs_z < -4


def test_column_has_no_fit() -> None:
    assert tip_law(Contact()) is None and tip_law(None) is None
    from brushmap.forward.contact import contact_law

    with pytest.raises(ValueError, match="column"):
        fit_approach(np.ones(10), np.ones(10), 1.0, contact_law(Contact(), 1e-12, 1e-5))


def test_runs_z_against_enumeration() -> None:
    # the exact mean and variance of the number of runs over all arrangements of 6 + 5 signs
    signs = [1.0] * 6 + [-1.0] * 5
    runs = []
    for pos in itertools.combinations(range(11), 6):
        s = np.full(11, -1.0)
        s[list(pos)] = 1.0
        runs.append(1 + np.count_nonzero(s[1:] != s[:-1]))
    mu, sd = np.mean(runs), np.std(runs)
    seq = np.array([1, 1, 1, 1, 1, 1, -1, -1, -1, -1, -1], float)  # 2 runs
    assert runs_test_z(seq, n_blocks=11) == pytest.approx((2 - mu) / sd, rel=1e-12)
    assert sorted(signs) == sorted(seq)


def test_lag1_autocorrelation_of_ar1() -> None:
    rng = np.random.default_rng(1)
    x = np.zeros(50_000)
    e = rng.normal(size=x.size)
    for i in range(1, x.size):
        x[i] = 0.6 * x[i - 1] + e[i]
    assert lag1_autocorrelation(x) == pytest.approx(0.6, abs=0.01)


def test_indentation_limit_of_the_default_cell() -> None:
    assert indentation_limit_m(CellDefaults()) == pytest.approx(0.2 * (2.4e-6 + 8e-6))


# -- nanite on the shared files ----------------------------------------------------------


def _nanite_E(path: Path, model_key: str, params: dict) -> list[float]:
    import warnings

    import nanite

    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for idnt in nanite.load_group(path):
            idnt.apply_preprocessing(list(ac.NANITE_PREPROCESSING))
            p = idnt.get_initial_fit_parameters(model_key=model_key)
            for name, value in params.items():
                p[name].set(value)
            idnt.fit_model(model_key=model_key, params_initial=p)
            assert idnt.fit_properties["success"]
            out.append(float(idnt.fit_properties["params_fitted"]["E"].value))
    return out


@pytest.mark.parametrize(
    ("contact", "key", "params", "tol_spot", "tol_map"),
    [
        (Contact("sphere", radius_m=10e-6), "hertz_para", {}, 0.05, 0.25),
        (Contact("cone", half_angle_deg=35.0), "hertz_cone", {"alpha": 35.0}, 0.06, 0.25),
    ],
    ids=["sphere", "cone"],
)
def test_youngs_modulus_agrees_with_nanite(contact, key, params, tol_spot, tol_map) -> None:
    # measured (benchmarks/bench_hertz_fit.py, docs/measured_products.md): spot3 within
    # 4-5 %, the 2x2 map's cells (the long weak foot) 0-22 % below nanite's
    _need(SPOT, MAP)
    sc = _scene(contact)
    for path, tol in ((SPOT, tol_spot), (MAP, tol_map)):
        ds = read_measured_map([path], scene=sc)
        order = np.argsort(ds["curve_index"].values.ravel())  # pixels -> file order
        ours = ds["youngs_modulus_Pa"].values.ravel()[order]
        lib = np.array(_nanite_E(path, key, params))
        assert ours.size == lib.size
        np.testing.assert_allclose(ours, lib, rtol=tol)


def test_shared_curves_flagged_as_measured() -> None:
    # the map's cells: +-0.15-0.3 nN S-shaped residuals on 2 nN -> flagged; the oocyte
    # relaxation curve indents 19.7 um > 0.2 (l_b + l_v) = 2.08 um -> flagged (MODEL.md 11)
    _need(MAP, SR)
    sc = _scene(Contact("sphere", radius_m=10e-6))
    ds = read_measured_map([MAP], scene=sc)
    assert (ds["hertz_qc_flag"].values == "systematic_residuals").all()
    assert (ds["qc_flag"].values == "ok").all()
    assert (ds["hertz_residual_systematic_N"].values > 5e-11).all()
    sr = read_measured_map([SR], scene=sc)
    assert "indentation_exceeds_model" in str(sr["qc_flag"].values[0, 0]).split(";")
    plain = read_measured_map([MAP])  # no tip: no modulus, said why
    assert (
        "youngs_modulus_Pa" not in plain
        and "youngs_modulus_Pa" in plain.attrs["undefined_channels"]
    )


# -- creep -------------------------------------------------------------------------------


def test_creep_of_an_elastic_sample_has_compliance_one_over_E() -> None:
    # a hold on an elastic Hertz sample: no creep, J = c δⁿ/F = 1/E exactly
    law = tip_law(SHAPES[0])
    E, k, h_c, f0 = 1500.0, 0.05, 20e-6, 5e-9
    delta = (f0 / (law.prefactor * E)) ** (1 / law.exponent)
    t = np.linspace(3.0, 6.0, 600)
    h = np.full_like(t, h_c - delta - f0 / k)
    rng = np.random.default_rng(2)
    cf = creep_features(t, h + rng.normal(0, 1e-11, t.size), np.full_like(t, f0), k, h_c, 1.0, law)
    assert cf.values["creep_compliance_initial_per_Pa"] == pytest.approx(1 / E, rel=1e-3)
    assert cf.values["creep_compliance_final_per_Pa"] == pytest.approx(1 / E, rel=1e-3)
    assert abs(cf.values["creep_indentation_change_m"]) < 1e-11
    assert abs(cf.values["creep_power_law_exponent"]) < 0.01


def test_creep_rate_of_a_kelvin_voigt_hold() -> None:
    t = np.linspace(0.0, 3.0, 3000)
    d = 1.5e-6 + 0.2e-6 * (1 - np.exp(-t / 0.7))
    h_c, k, f0 = 30e-6, 0.06, 10e-9
    cf = creep_features(t, h_c - d - f0 / k, np.full_like(t, f0), k, h_c, -1.0, None)
    assert cf.ok and cf.values["creep_rate_per_s"] == pytest.approx(1 / 0.7, rel=1e-4)
    n_end = 60  # END_FRACTION of 3000 samples at each end
    change = d[-n_end:].mean() - d[:n_end].mean()
    assert cf.values["creep_indentation_change_m"] == pytest.approx(change, rel=1e-9)
    assert np.isnan(cf.values["creep_compliance_initial_per_Pa"])  # no tip


def test_shared_creep_curve() -> None:
    _need(CREEP)
    ds = read_measured_map([CREEP], scene=_scene(Contact("sphere", radius_m=10e-6)))
    px = {v: float(ds[v].values[0, 0]) for v in ds.data_vars if v.startswith("creep_")}
    # measured: 1.55 -> 1.72 um over the 3 s hold at 10.2 nN, tau 0.68 s
    assert 1.4e-6 < px["creep_indentation_initial_m"] < 1.7e-6
    assert 1.0e-7 < px["creep_indentation_change_m"] < 3e-7
    assert 0.5 < px["creep_rate_per_s"] < 3.0
    assert px["creep_force_N"] == pytest.approx(10.2e-9, rel=0.05)
    # J at the hold's start is close to 1/E of the approach's Hertz fit (a gel: little creep)
    e = float(ds["youngs_modulus_Pa"].values[0, 0])
    assert px["creep_compliance_initial_per_Pa"] * e == pytest.approx(1.0, abs=0.15)
    assert "creep_*" not in ds.attrs["undefined_channels"]


# -- modulation moduli -------------------------------------------------------------------


def test_moduli_invert_the_lumped_lever() -> None:
    # forward: a lever of stiffness k with drag b on the base velocity, a Hertz contact
    # linearised at δ₀ with E*(ω) = E₀ (iω t₀)^β: k d* = K δ* + iωb z*, δ* = z* − d*,
    # z* = −h*. Solve for X = d*/h*, then recover E* and F*/δ*.
    law = tip_law(SHAPES[0])
    k, b, d0 = 0.01, 3e-6, 0.9e-6
    f = np.array([1.0, 3.0, 10.0, 30.0, 100.0, 300.0])
    w = 2 * np.pi * f
    e_star = 250.0 * (1j * f) ** 0.14
    kcell = tangent_stiffness_N_per_m(law, e_star, d0)
    x = -(kcell + 1j * w * b) / (k + kcell)
    e1, e2, _ = youngs_moduli_Pa(x, np.full(f.size, 1e-3), k, f, b, law, np.full(f.size, d0))
    np.testing.assert_allclose(e1 + 1j * e2, e_star, rtol=1e-10)
    kc, _ = contact_stiffness_N_per_m(x, np.zeros(f.size), k)
    # uncorrected F*/δ* = K + iωb z*/δ*
    np.testing.assert_allclose(kc, kcell + 1j * w * b / (1 + x), rtol=1e-10)


def test_modulus_error_propagation_against_monte_carlo() -> None:
    law = tip_law(SHAPES[0])
    x0, se, k, b, f = -0.3 + 0.1j, 0.01, 0.01, 3e-6, 100.0
    e1, e2, s = youngs_moduli_Pa(x0, se, k, f, b, law, 1e-6)
    rng = np.random.default_rng(0)
    xs = x0 + se * (rng.normal(size=200_000) + 1j * rng.normal(size=200_000))
    m1, m2, _ = youngs_moduli_Pa(xs, se, k, f, b, law, 1e-6)
    assert np.std(m1) == pytest.approx(float(s), rel=0.05)
    assert np.std(m2) == pytest.approx(float(s), rel=0.05)


def test_drag_from_scene() -> None:
    sc = load_scene("cervical")
    assert drag_from_scene(sc)[0] is None  # the paper's beam in air: no drag
    lumped = dataclasses.replace(
        sc, cantilever=Cantilever(model="lumped", spring_constant_N_per_m=0.01, drag_N_s_per_m=2e-6)
    )
    assert drag_from_scene(lumped)[0] == 2e-6
    beam = dataclasses.replace(
        sc, cantilever=Cantilever(damping_N_s_per_m2=8 * 3e-6 / (3 * 200e-6))
    )
    assert drag_from_scene(beam)[0] == pytest.approx(3e-6)


def test_shared_microrheology_map_moduli() -> None:
    # the figure: E' at 1 Hz ~ 203 Pa Hertz-linearised (R = 5 um); E'(f) a weak
    # power law (MODEL.md 12: ~ omega^0.14)
    _need(MICRO)
    ds = read_measured_map([MICRO], scene=_scene(Contact("sphere", radius_m=5e-6)))
    freqs = ds.attrs["modulation_frequencies_Hz"]
    med = {f: float(np.nanmedian(ds[f"storage_modulus_{f:g}Hz_Pa"].values)) for f in freqs}
    assert 150.0 < med[1.0] < 300.0
    slope = np.polyfit(np.log(freqs), np.log([med[f] for f in freqs]), 1)[0]
    assert 0.05 < slope < 0.25
    for f in freqs:
        assert (ds[f"storage_modulus_{f:g}Hz_se_Pa"].values > 0).all()
        assert (ds[f"loss_modulus_{f:g}Hz_Pa"].values > 0).all()
        assert np.isfinite(ds[f"contact_stiffness_{f:g}Hz_real_N_per_m"].values).all()
    assert ds.attrs["drag_N_s_per_m"] == pytest.approx(3.04e-6, rel=0.05)
    # E from the approach's Hertz fit is of the same order as E' at 1 Hz
    e = np.nanmedian(ds["youngs_modulus_Pa"].values)
    assert 0.3 < e / med[1.0] < 1.5
    assert (ds["qc_flag"].values == "ok").all()  # the Hertz fit's quality is flagged apart
    # issue 20 §5: SLS against the power law on every pixel's E'(f), E''(f) — the
    # comparison read writes is compare_spectra on the map's own moduli, and the power
    # law (with its Newtonian term) wins on all 16 pixels (docs/relaxation_contact.md)
    from brushmap.data.afm.spectrum_models import compare_spectra

    def stack(fmt):
        return np.stack([ds[fmt.format(f"{f:g}Hz")].values.ravel() for f in freqs], axis=1)

    se = stack("storage_modulus_{}_se_Pa")
    cmp = compare_spectra(
        np.asarray(freqs), stack("storage_modulus_{}_Pa"), stack("loss_modulus_{}_Pa"), se, se
    )
    for m, fit in cmp.fits.items():
        np.testing.assert_allclose(ds[f"spectrum_bic_{m}"].values.ravel(), fit.bic, rtol=1e-12)
    assert (ds["spectrum_best_model"].values == "power_law").all()
    # the power law's parameters per pixel: an independent weighted fit of the closed form
    # E' = E0 Γ(1−β) cos(πβ/2) ω^β, E'' = E0 Γ(1−β) sin(πβ/2) ω^β + ωμ (t0 = 1 s) on pixel 0
    import math

    from scipy.optimize import least_squares

    w = 2 * np.pi * np.asarray(freqs)
    e1, e2, s0 = (stack(f)[0] for f in ("storage_modulus_{}_Pa", "loss_modulus_{}_Pa",
                                        "storage_modulus_{}_se_Pa"))  # fmt: skip

    def resid(p):
        E0, beta, mu = p
        g = E0 * math.gamma(1 - beta) * w**beta
        return np.r_[(g * np.cos(np.pi * beta / 2) - e1) / s0,
                     (g * np.sin(np.pi * beta / 2) + w * mu - e2) / s0]  # fmt: skip

    x = least_squares(resid, [150.0, 0.15, 0.3], x_scale=[100.0, 0.1, 0.1], xtol=1e-14).x
    got = [ds[f"spectrum_{k}"].values.ravel()[0] for k in
           ("power_law_modulus_Pa", "power_law_exponent", "newtonian_viscosity_Pa_s")]  # fmt: skip
    np.testing.assert_allclose(got, x, rtol=1e-5)
    chi = float(np.sum(resid(x) ** 2)) / (2 * len(freqs) - 3)
    assert ds["spectrum_chi2_per_dof_power_law"].values.ravel()[0] == pytest.approx(chi, rel=1e-5)
    assert (ds["spectrum_power_law_exponent_se"].values > 0).all()


def test_a_fit_without_contact_is_flagged_not_zero() -> None:
    # a flat approach (no contact part): E would be 0; it is NaN and flagged fit_failed
    from brushmap.data.afm.measured import HERTZ_FIELDS, CurveFeatures, _featurise_hertz

    out = CurveFeatures(values=dict.fromkeys(HERTZ_FIELDS, np.nan))
    h = np.linspace(10e-6, 8e-6, 500)
    noise = np.random.default_rng(0).normal(0, 1e-12, h.size)
    _featurise_hertz(h, noise - 1e-9, 0.02, tip_law(SHAPES[0]), 150, out)
    assert out.hertz_qc_flag == "fit_failed"
    assert np.isnan(out.values["youngs_modulus_Pa"])


def test_moduli_edge_cases_are_nan_or_refused() -> None:
    law = tip_law(SHAPES[0])
    e1, e2, se = youngs_moduli_Pa(
        np.array([-0.2 + 0.1j, -1.0]), 0.01, 0.01, 10.0, 0.0, law, np.array([0.0, 1e-6])
    )
    assert np.isnan(e1).all() and np.isnan(e2).all()  # no contact; X = -1
    kc, kse = contact_stiffness_N_per_m(np.array([-1.0 + 0j]), np.array([0.01]), 0.01)
    assert np.isnan(kc).all() and np.isnan(kse).all()
    with pytest.raises(ValueError, match="drag"):
        youngs_moduli_Pa(-0.2, 0.01, 0.01, 10.0, -1e-6, law, 1e-6)
    from brushmap.forward.contact import contact_law

    with pytest.raises(ValueError, match="column"):
        youngs_moduli_Pa(-0.2, 0.01, 0.01, 10.0, 0.0, contact_law(Contact(), 1e-12, 1e-5), 1e-6)


def test_an_indentation_past_the_tip_radius_is_flagged() -> None:
    """A 1 nm sphere pressed ~1 µm deep: Hertz (δ ≪ R) does not hold; the modulus is
    flagged, while the 5 µm sphere of the same curve is not."""
    from brushmap.data.afm.measured_scene import derive_scene
    from brushmap.data.afm.readers import read_measured_map

    path = (
        Path(__file__).resolve().parents[2].parent
        / "shared/data/afm/fmt-jpk-fd_spot3-0192.jpk-force"
    )
    if not path.is_file():
        pytest.skip("shared AFM files absent")
    flags = {}
    for r in (1e-9, 5e-6):
        ds = read_measured_map([path], scene=derive_scene([path], tip_radius_m=r).scene)
        flags[r] = str(ds["hertz_qc_flag"].values.ravel()[0])
        assert float(ds["hertz_fit_range_end_m"].values.ravel()[0]) > 1e-9
    assert "indentation_exceeds_tip_radius" in flags[1e-9]
    assert "indentation_exceeds_tip_radius" not in flags[5e-6]
