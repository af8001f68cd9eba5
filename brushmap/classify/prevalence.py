"""The class prior of a map: shifting the per-cell index to it, and estimating it by EM.

The per-cell mapping index p is calibrated for the class balance of its training cells
(π_t, ≈ 0.5), while a map holds its own fraction of cancerous cells. With the per-cell
likelihood ratio Λ = p(x | cancer) / p(x | normal) = odds(p) / odds(π_t), the index at
another prior π is odds(p_π) = Λ · odds(π) (:func:`shift_prior`).

``--prevalence auto`` estimates π from the map by EM on the class prior (Saerens, Latinne
& Decaestecker 2002, *Neural Computation* 14:21): π ← mean_i Λ_i π / (Λ_i π + 1 − π),
whose fixed point maximises ℓ(π) = Σ_i log(π Λ_i + 1 − π). The log likelihood is concave
in π, so after the EM iterations a few Newton steps polish the maximum; the 95 % interval
is the profile-likelihood interval {π : 2 (ℓ(π̂) − ℓ(π)) ≤ 3.84}. Pixels are treated
as independent given their classes (their features are, and the estimating equation is
unbiased whatever the spatial dependence of the classes); the interval is for the map's
own fraction of cancerous cells given the per-cell model.

Measured caveat: the EM is sensitive to the calibration of Λ. A bias of 1 % in
E_normal[Λ] (which should be 1) moves π̂ by ≈ 0.03 on the cervical scene's weak per-cell
evidence (AUC ≈ 0.68): a model trained on 10 000 cells gave E_normal[Λ] = 1.014 and
π̂ − π ≈ +0.03, one trained on 40 000 cells 1.0014 and ≈ +0.01
(``benchmarks/bench_spatial.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq
from scipy.special import expit, logit

__all__ = ["PrevalenceEstimate", "estimate_prevalence", "log_likelihood_ratio", "shift_prior"]

#: χ²₁ 95 % quantile / 2: the drop of the log likelihood at the interval's ends.
_HALF_CHI2_95 = 1.920729410347062


def log_likelihood_ratio(p: np.ndarray, train_prior: float) -> np.ndarray:
    """log Λ = logit p − logit π_t of a calibrated index ``p`` (NaN stays NaN)."""
    p = np.clip(np.asarray(p, dtype=np.float64), 1e-15, 1 - 1e-15)
    return logit(p) - logit(train_prior)


def shift_prior(p: np.ndarray, train_prior: float, prior: float) -> np.ndarray:
    """The index ``p`` (calibrated at class prior ``train_prior``) at class prior ``prior``."""
    if not 0.0 < prior < 1.0:
        raise ValueError(f"prevalence {prior!r}: expected a number in (0, 1)")
    return expit(log_likelihood_ratio(p, train_prior) + logit(prior))


@dataclass(frozen=True)
class PrevalenceEstimate:
    """Maximum-likelihood class prior of a map and its 95 % profile-likelihood interval."""

    value: float
    lo: float
    hi: float
    n: int
    iterations: int


def _loglik(pi: float, lam: np.ndarray) -> float:
    return float(np.sum(np.log(pi * lam + (1.0 - pi))))


def estimate_prevalence(
    log_lr: np.ndarray, *, tol: float = 1e-10, max_iter: int = 10_000
) -> PrevalenceEstimate:
    """EM on the class prior from per-cell log likelihood ratios (non-finite ones ignored).

    Raises
    ------
    ValueError
        No finite likelihood ratio.
    """
    lr = np.asarray(log_lr, dtype=np.float64).ravel()
    lr = lr[np.isfinite(lr)]
    if lr.size == 0:
        raise ValueError("no cell with a finite mapping index: the prevalence cannot be estimated")
    lam = np.exp(np.clip(lr, -700, 700))
    pi, iterations = 0.5, 0
    while iterations < max_iter:  # EM (Saerens et al. 2002); vectorised over cells
        iterations += 1
        new = float(np.mean(pi * lam / (pi * lam + 1.0 - pi)))
        done = abs(new - pi) < tol
        pi = new
        if done:
            break
    eps = 1e-12
    for _ in range(20):  # Newton on the concave log likelihood (polish)
        d = lam - 1.0
        den = pi * lam + 1.0 - pi
        g, h = float(np.sum(d / den)), -float(np.sum((d / den) ** 2))
        if h == 0.0:
            break
        step = -g / h
        pi = float(np.clip(pi + step, eps, 1 - eps))
        if abs(step) < 1e-14:
            break
    top = _loglik(pi, lam)

    def drop(x: float) -> float:
        return top - _loglik(x, lam) - _HALF_CHI2_95

    lo = eps if drop(eps) <= 0 else brentq(drop, eps, pi) if pi > eps else eps
    hi = 1 - eps if drop(1 - eps) <= 0 else brentq(drop, pi, 1 - eps) if pi < 1 - eps else 1 - eps
    return PrevalenceEstimate(float(pi), float(lo), float(hi), int(lr.size), iterations)
