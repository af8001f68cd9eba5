"""SLS against power law per pixel on E′(f), E″(f) (brushmap.data.afm.spectrum_models).

Synthetic spectra drawn from each model with known noise: the comparison must pick
the true model, recover its parameters within their reported errors, and give the
same numbers as a per-pixel scipy least_squares fit.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from brushmap.data.afm import spectrum_models as sm
from brushmap.forward import power_law as pl

F_HZ = np.array([1.0, 3.0, 10.0, 30.0, 100.0, 300.0])  # the shared map's frequencies
W = 2 * np.pi * F_HZ


def _sls(e0, e1, a):
    E = pl.sls_complex_modulus_Pa(W[None, :], e0[:, None], e1[:, None], a[:, None])
    return E.real, E.imag


def _powerlaw(E0, b, mu):
    return pl.storage_loss_modulus_Pa(W[None, :], E0[:, None], b[:, None], mu[:, None])


@pytest.fixture(scope="module")
def spectra():
    rng = np.random.default_rng(7)
    n = 40
    truth_sls = {
        "e0_Pa": rng.uniform(100, 400, n),
        "e1_Pa": rng.uniform(200, 800, n),
        "alpha_per_s": np.exp(rng.uniform(np.log(20), np.log(600), n)),
    }
    truth_pl = {
        "power_law_modulus_Pa": rng.uniform(150, 600, n),
        "power_law_exponent": rng.uniform(0.08, 0.35, n),
        "newtonian_viscosity_Pa_s": rng.uniform(0.02, 0.3, n),
    }
    out = {}
    for name, (Ep, Epp) in {
        "sls": _sls(*truth_sls.values()),
        "power_law": _powerlaw(*truth_pl.values()),
    }.items():
        se1 = 0.03 * np.abs(Ep) + 2.0
        se2 = 0.03 * np.abs(Epp) + 2.0
        data = (Ep + rng.normal(0, 1, Ep.shape) * se1, Epp + rng.normal(0, 1, Ep.shape) * se2)
        out[name] = (data, (se1, se2), truth_sls if name == "sls" else truth_pl)
    return out


@pytest.mark.parametrize("true", ["sls", "power_law"])
def test_picks_the_true_model_and_recovers_it(spectra, true):
    (Ep, Epp), (s1, s2), truth = spectra[true]
    cmp = sm.compare_spectra(F_HZ, Ep, Epp, s1, s2)
    share = np.mean(cmp.best == true)
    assert share >= 0.9, (true, share)
    fit = cmp.fits[true]
    assert fit.converged.all()
    # chi2 of the true model is that of 12 - 3 degrees of freedom
    assert 5.0 < np.median(fit.chi2) < 14.0
    for name, value in truth.items():
        z = (fit.params[name] - value) / fit.errors[name]
        assert np.mean(np.abs(z) < 3.0) >= 0.9, (name, np.median(np.abs(z)))
    cols = cmp.columns()
    assert set(cols) == {"spectrum_best_model", "spectrum_bic_sls", "spectrum_bic_power_law"}
    from brushmap.fields import FIELDS

    assert all(c in FIELDS for c in cols)


def test_matches_scipy_least_squares_per_pixel(spectra):
    (Ep, Epp), (s1, s2), _ = spectra["power_law"]
    cmp = sm.compare_spectra(F_HZ, Ep[:5], Epp[:5], s1[:5], s2[:5])
    for i in range(5):
        for model in ("sls", "power_law"):
            fit = cmp.fits[model]
            p0 = np.array([fit.params[n][i] for n in sm.SPECTRUM_MODELS[model]])

            def r(p, i=i, model=model):
                m1, m2 = (_sls if model == "sls" else _powerlaw)(*(np.array([v]) for v in p))
                return np.r_[(Ep[i] - m1[0]) / s1[i], (Epp[i] - m2[0]) / s2[i]]

            lo = [0, 0, 0]
            hi = [np.inf, np.inf, np.inf] if model == "sls" else [np.inf, 1, np.inf]
            ref = least_squares(r, p0 * 1.2, bounds=(lo, hi), xtol=1e-14, ftol=1e-14)
            assert fit.chi2[i] == pytest.approx(2 * ref.cost, rel=1e-5, abs=1e-6)


def test_without_newtonian_term_and_bad_input(spectra):
    (Ep, Epp), (s1, s2), _ = spectra["sls"]
    cmp = sm.compare_spectra(F_HZ, Ep[:3], Epp[:3], s1[:3], s2[:3], newtonian=False)
    assert cmp.fits["power_law"].n_parameters == 2
    assert "newtonian_viscosity_Pa_s" not in cmp.fits["power_law"].params
    with pytest.raises(ValueError, match="loss_se_Pa"):
        sm.compare_spectra(F_HZ, Ep, Epp, s1, np.zeros_like(s2))
    with pytest.raises(ValueError, match="at least 4"):
        sm.compare_spectra(F_HZ[:3], Ep[:, :3], Epp[:, :3], s1[:, :3], s2[:, :3])
    with pytest.raises(ValueError, match="storage_Pa|loss_Pa"):
        sm.compare_spectra(F_HZ, Ep, Epp[:, :5], s1, s2)
