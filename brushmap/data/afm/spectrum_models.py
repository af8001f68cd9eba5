"""SLS against power law on a complex-modulus spectrum, per pixel (MODEL.md §12).

:func:`compare_spectra` takes per pixel the storage and loss moduli E′(f), E″(f) with
their standard errors (arrays ``(n_pixels, n_freq)``, e.g. the
``storage_modulus_<f>Hz_Pa`` / ``loss_modulus_<f>Hz_Pa`` products of a microrheology
map) and fits, by weighted least squares, vectorised over pixels:

``sls``
    E*(ω) = e₀ + e₁ iω/(α + iω) (Eq. 3 in the frequency domain): parameters
    ``e0_Pa``, ``e1_Pa``, ``alpha_per_s``.
``power_law``
    E*(ω) = E₀ Γ(1−β) (iωt₀)^β + iωμ (MODEL.md §12,
    :func:`brushmap.forward.power_law.storage_loss_modulus_Pa`): parameters
    ``power_law_modulus_Pa``, ``power_law_exponent`` and, unless
    ``newtonian = False``, ``newtonian_viscosity_Pa_s``.

Decisions
---------
* The standard errors are taken as known (the demodulation's noise floor): the
  likelihood is Gaussian with those sd, the misfit is χ² = Σ((E′ − m′)/se′)² +
  Σ((E″ − m″)/se″)², and BIC = χ² + p ln(2 n_freq) (the constant of the likelihood is
  the same for both models and drops out of every difference). The winner
  (``spectrum_best_model``) is the lower BIC; with equal numbers of parameters (3 and
  3) no margin is needed, and the power law without μ (2 parameters) beats the SLS
  only where it is not worse by more than the penalty of one parameter.
* Parameter errors are the Gauss–Newton ones, sqrt(diag((JᵀJ)⁻¹)) of the weighted
  residuals, mapped to natural units; they are not inflated by χ²/dof (which is
  reported, ``chi2_per_dof``, so a caller can).
* All parameters are positive (β in (0, 1)); the fit runs on their logarithms (β on
  its logit), so a parameter at its edge shows as a large error, not a negative value.
* Starting points: for the SLS a grid of α over the frequency range with e₀, e₁ by
  linear least squares; for the power law β from the log-log slope of E′ and μ from
  the loss left over at the highest frequency. Every pixel's starts are one batched
  Levenberg–Marquardt run (:func:`brushmap.data.afm.relaxation_models.batched_lm`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import gamma

from brushmap.data.afm.relaxation_models import batched_lm
from brushmap.forward.laws import get_law

__all__ = ["SPECTRUM_MODELS", "SpectrumComparison", "SpectrumFit", "compare_spectra"]

#: Models of :func:`compare_spectra` and their parameter names: the cell laws ``sls`` and
#: ``power_law`` of the registry (:mod:`brushmap.forward.laws`), whose ``storage_loss``
#: the fits evaluate.
SPECTRUM_MODELS = {n: get_law(n).parameter_names for n in ("sls", "power_law")}
_SLS, _POWER_LAW = get_law("sls"), get_law("power_law")
_ITER = 60


@dataclass(frozen=True)
class SpectrumFit:
    """One model fitted to every pixel (arrays over pixels)."""

    model: str
    params: dict[str, np.ndarray]
    errors: dict[str, np.ndarray]
    chi2: np.ndarray
    n_parameters: int
    bic: np.ndarray
    converged: np.ndarray
    fitted_storage_Pa: np.ndarray = field(repr=False)
    fitted_loss_Pa: np.ndarray = field(repr=False)

    @property
    def chi2_per_dof(self) -> np.ndarray:
        n = self.fitted_storage_Pa.shape[-1] * 2
        return self.chi2 / max(n - self.n_parameters, 1)


@dataclass(frozen=True)
class SpectrumComparison:
    """The fits of both models and the winner per pixel (``spectrum_best_model``)."""

    fits: dict[str, SpectrumFit]
    best: np.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        """Per-pixel columns with registry names (:mod:`brushmap.fields`)."""
        out: dict[str, np.ndarray] = {"spectrum_best_model": self.best}
        for nm, f in self.fits.items():
            out[f"spectrum_bic_{nm}"] = f.bic
        return out


def _sls_model(w, p):
    return _SLS.storage_loss(w, (p[:, 0:1], p[:, 1:2], p[:, 2:3]))


def _pl_model(w, p):
    mu = p[:, 2:3] if p.shape[1] > 2 else 0.0
    return _POWER_LAW.storage_loss(w, (p[:, 0:1], p[:, 1:2], mu))


def _natural(model: str, th: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Natural parameters of free rows ``th`` (r, p); ``scale`` (r, 3) modulus and rate
    scales per row."""
    out = np.exp(th) * scale[:, : th.shape[1]]
    if model == "power_law":
        out[:, 1] = 1.0 / (1.0 + np.exp(-th[:, 1]))
    return out


def _free(model: str, p: np.ndarray, scale: np.ndarray) -> np.ndarray:
    out = np.log(p / scale[:, : p.shape[1]])
    if model == "power_law":
        out[:, 1] = np.log(p[:, 1] / (1.0 - p[:, 1]))
    return out


def _starts(model: str, w, Ep, Epp, newtonian: bool):
    """Starting points (n_pix, n_starts, p)."""
    n = Ep.shape[0]
    if model == "sls":
        alphas = np.geomspace(w.min() / 3.0, w.max() * 3.0, 7)
        out = []
        for a in alphas:
            # e0 + e1 g1 = E', e1 g2 = E'' (g the SLS shape functions): least squares
            g1 = w * w / (a * a + w * w)
            g2 = a * w / (a * a + w * w)
            # solve per pixel the 2x2 normal equations of [1, g1; 0, g2] [e0, e1]
            A11, A12, A22 = w.size, g1.sum(), (g1 * g1 + g2 * g2).sum()
            b1 = Ep.sum(axis=1)
            b2 = (Ep * g1 + Epp * g2).sum(axis=1)
            det = A11 * A22 - A12 * A12
            e0 = (A22 * b1 - A12 * b2) / det
            e1 = (A11 * b2 - A12 * b1) / det
            scale = np.abs(Ep).max(axis=1)
            out.append(
                np.column_stack(
                    [np.maximum(e0, 1e-3 * scale), np.maximum(e1, 1e-3 * scale), np.full(n, a)]
                )
            )
        return np.stack(out, axis=1)
    lw = np.log(w)
    lE = np.log(np.maximum(np.abs(Ep), 1e-300))
    slope = ((lw - lw.mean()) * (lE - lE.mean(axis=1, keepdims=True))).sum(axis=1) / (
        (lw - lw.mean()) ** 2
    ).sum()
    out = []
    for b in (np.clip(slope, 0.02, 0.9), np.full(n, 0.1), np.full(n, 0.4)):
        amp = np.exp(np.mean(lE - b[:, None] * lw, axis=1))  # A cos(pi b / 2)
        E0 = amp / (gamma(1.0 - b) * np.cos(0.5 * np.pi * b))
        rows = [E0, b]
        if newtonian:
            excess = Epp[:, -1] - np.tan(0.5 * np.pi * b) * Ep[:, -1]
            rows.append(np.maximum(excess / w[-1], 1e-3 * amp / w[-1]))
        out.append(np.column_stack(rows))
    return np.stack(out, axis=1)


def _fit(model, w, Ep, Epp, sEp, sEpp, newtonian: bool) -> SpectrumFit:
    n_pix, n_f = Ep.shape
    starts = _starts(model, w, Ep, Epp, newtonian)  # (n_pix, s, p)
    n_s, p = starts.shape[1], starts.shape[2]
    rows = np.repeat(np.arange(n_pix), n_s)
    mod_scale = np.abs(Ep).max(axis=1)[rows]
    scale = np.column_stack(
        [mod_scale, mod_scale if model == "sls" else np.ones_like(mod_scale), mod_scale]
    )
    if model == "sls":
        scale[:, 2] = w.max()
    else:
        scale[:, 2] = mod_scale / w.max()
    th0 = _free(model, starts.reshape(-1, p), scale)
    shape = _sls_model if model == "sls" else _pl_model

    def fun(th, which):
        P = _natural(model, th, scale[which])
        m1, m2 = shape(w[None, :], P)
        r = rows[which]
        res = np.concatenate([(Ep[r] - m1) / sEp[r], (Epp[r] - m2) / sEpp[r]], axis=1)
        return np.where(np.isfinite(res), res, 1e6)

    th, res, J, ok = batched_lm(fun, np.clip(th0, -20, 20), _ITER)
    chi2_all = np.sum(res**2, axis=1)
    # rows are pixel-major (n_s starts per pixel): each pixel keeps its best start
    best = np.arange(n_pix) * n_s + chi2_all.reshape(n_pix, n_s).argmin(axis=1)
    th_b = th[best]
    P = _natural(model, th_b, scale[best])
    Jb = J[best]
    names = SPECTRUM_MODELS[model][:p]
    cov = np.linalg.pinv(np.einsum("rni,rnj->rij", Jb, Jb))  # batched over pixels
    errs = np.sqrt(np.maximum(np.einsum("rii->ri", cov), 0.0))
    # d natural / d theta: p for log parameters, beta (1 - beta) for the logit
    deriv = P.copy()
    if model == "power_law":
        deriv[:, 1] = P[:, 1] * (1.0 - P[:, 1])
    errs = errs * deriv
    m1, m2 = shape(w[None, :], P)
    chi2 = chi2_all[best]
    return SpectrumFit(
        model=model,
        params={nm: P[:, j] for j, nm in enumerate(names)},
        errors={nm: errs[:, j] for j, nm in enumerate(names)},
        chi2=chi2,
        n_parameters=p,
        bic=chi2 + p * np.log(2 * n_f),
        converged=ok[best] & np.isfinite(chi2),
        fitted_storage_Pa=m1,
        fitted_loss_Pa=m2,
    )


def compare_spectra(
    frequency_Hz: ArrayLike,
    storage_Pa: ArrayLike,
    loss_Pa: ArrayLike,
    storage_se_Pa: ArrayLike,
    loss_se_Pa: ArrayLike,
    *,
    newtonian: bool = True,
) -> SpectrumComparison:
    """Fit the SLS and the power law to every pixel's spectrum and pick the lower BIC.

    Parameters
    ----------
    frequency_Hz : array (n_freq,)
        Modulation frequencies f [Hz] (ω = 2πf), at least 4.
    storage_Pa, loss_Pa : array (n_pixels, n_freq) or (n_freq,)
        E′ and E″ [Pa].
    storage_se_Pa, loss_se_Pa : array like ``storage_Pa``
        Their standard errors [Pa] (> 0).
    newtonian : bool
        Include the Newtonian term μ in the power law (3 parameters) or not (2).

    Returns
    -------
    SpectrumComparison
        ``fits["sls"]``, ``fits["power_law"]`` (parameters, errors, χ², BIC per pixel)
        and ``best`` (``"sls"`` or ``"power_law"`` per pixel; ``""`` where a fit is not
        finite).

    Raises
    ------
    ValueError
        Shapes that do not match, fewer than 4 frequencies, non-finite values or
        standard errors that are not > 0 (naming the argument).
    """
    f = np.asarray(frequency_Hz, dtype=float).ravel()
    arrs = {
        "storage_Pa": storage_Pa,
        "loss_Pa": loss_Pa,
        "storage_se_Pa": storage_se_Pa,
        "loss_se_Pa": loss_se_Pa,
    }
    arrs = {k: np.atleast_2d(np.asarray(v, dtype=float)) for k, v in arrs.items()}
    if f.size < 4 or not (np.isfinite(f).all() and (f > 0).all()):
        raise ValueError(f"frequency_Hz: at least 4 finite frequencies > 0, got {f.size}")
    for k, v in arrs.items():
        if v.shape[-1] != f.size or v.shape != arrs["storage_Pa"].shape:
            raise ValueError(f"{k}: shape {v.shape}; expected (n_pixels, {f.size}) like storage_Pa")
        if not np.isfinite(v).all():
            raise ValueError(f"{k}: holds non-finite values")
    for k in ("storage_se_Pa", "loss_se_Pa"):
        if not (arrs[k] > 0).all():
            raise ValueError(f"{k}: standard errors must be > 0")
    order = np.argsort(f)
    w = 2.0 * np.pi * f[order]
    Ep, Epp, sEp, sEpp = (arrs[k][:, order] for k in arrs)
    fits = {
        "sls": _fit("sls", w, Ep, Epp, sEp, sEpp, newtonian),
        "power_law": _fit("power_law", w, Ep, Epp, sEp, sEpp, newtonian),
    }
    inv = np.argsort(order)
    fits = {
        nm: SpectrumFit(
            **{
                **fit.__dict__,
                "fitted_storage_Pa": fit.fitted_storage_Pa[:, inv],
                "fitted_loss_Pa": fit.fitted_loss_Pa[:, inv],
            }
        )
        for nm, fit in fits.items()
    }
    b_sls, b_pl = fits["sls"].bic, fits["power_law"].bic
    best = np.where(b_pl < b_sls, "power_law", "sls").astype(object)
    best[~(np.isfinite(b_sls) & np.isfinite(b_pl))] = ""
    return SpectrumComparison(fits, best)
