"""The steric brush fit of force curves, vectorised over curves (MODEL.md §13, issue 24).

Each approach curve is fitted with a Hertz body in series with 0, 1 or 2 steric brushes
(:mod:`brushmap.forward.steric`) and the lever, and the number of brushes is chosen by
BIC with the margin of the relaxation comparison
(:data:`brushmap.data.afm.relaxation_models.BIC_MARGIN`). The same code reads measured curves
(:func:`featurise_measured_curves`, hooked into ``brushmap read``) and simulated ones
(:func:`simulate_brush_features`, the populations and maps of a scene with
``[measured] brush_model = "steric"``), so the fitted brush parameters are channels like
any other.

Model of a sample (Decision)
----------------------------
The force ``F_i`` is measured at the height ``H_i``. The series balance (S1 of
:mod:`brushmap.forward.steric`) is evaluated with the *measured* force on the lever and
body side, as every AFM analysis computes the tip position (nanite's
``tip position = height + deflection``) and the indentation from the recorded
deflection:

    h_i = H_i − H0 + δ(F_i; E) + F_i/k,       F̂_i = Σ_j A_j exp(−2π h_i/L_j) S_j(h_i),

with the 0-brush (Hertz body alone) model F̂_i = c E (H0 − H_i − F_i/k)₊^{3/2}. The
residual is in force (the deflection noise is the noise of a force curve; the height
sensor's is far smaller), so the likelihood is Gaussian in F and the BIC well defined.
The error in h from the noise of F_i is (2δ/3F + 1/k)·σ_F, ≤ 2 nm on the shared curves
against brush lengths of µm.

Why the brush edge is kept (Decision): the exponential is translation invariant —
shifting H0 by Δ is the same as scaling every A_j by exp(−2πΔ/L_j) — so without the cut
at h = L the body's contact height and the grafting density cannot both be fitted
(exactly degenerate). The cut pins them: the force starts at the brush edge with
F(L−) = A e^{−2π}. The fit uses the cut smoothed over a width of
:attr:`BrushFitSettings.edge_width` · L (a logistic S_j), so that the Jacobian exists;
N is then measured by the force at the brush's edge, and where that force is at the
noise level N is poorly determined — its standard error says so.

Data reduction (Decision)
-------------------------
A curve is reduced to at most :attr:`BrushFitSettings.max_points` bins of consecutive
samples, equally spaced in the monotone coordinate ``s = travel/range + v/v_max``,
``v = asinh(F̃/σ)`` of the running maximum F̃ of the smoothed force, so the contact
region (where ln F changes) gets as many bins as the long free baseline. A bin holds
``w_b`` samples: its mean force has sd σ/√w_b, and the fit weights it by w_b. A simulated
curve is generated directly at such bins, its noise sd σ/√w_b (the mean of w_b samples
of white noise), which is what binning a fully sampled curve gives when the curve is
locally linear within a bin.

Fit (vectorised)
----------------
Levenberg–Marquardt on all curves at once with the analytic Jacobian, parameters
``H0, ln E, ln L_j, ln N_j`` (positivity), bounded to wide physical ranges; the 1-brush
fit starts from a few brush lengths, the 2-brush fit from the 1-brush fit plus a few
short brushes; the best start of each curve wins. Standard errors from the
Gauss–Newton covariance s² (JᵀWJ)⁻¹ (delta method for L, N, E).

Outputs and flags
-----------------
Per curve (names in :mod:`brushmap.fields`): ``steric_brush_length_m``,
``steric_brush_density_per_m2`` (the longer brush), ``steric_short_brush_length_m``,
``steric_short_brush_density_per_m2``, ``brush_count`` (0/1/2), ``steric_youngs_modulus_Pa``
(the body, from the same fit), ``steric_contact_height_m`` (H0), their standard errors
(``*_se_*``), ``steric_bic_<n>_brushes`` and the fitted range of h/L of the longer brush
(``steric_h_over_L_min``/``_max``, over the bins in contact). **Decision (absent
brushes):** a brush the BIC does not select has length and density 0 (the steric law of
a brush of zero length gives no force), not NaN: "absent" is the fit's measured answer,
and the classifiers need finite channels; its standard errors are NaN. A curve that
is not fitted (too short; force never above the noise) has NaN everywhere and ``brush_count``
NaN. ``steric_flag`` is ``ok`` or ``;``-joined reasons: ``too_short``, ``no_signal`` (not
fitted), ``range_exceeded`` (a bin in contact at h < 0.2 L of a fitted brush: compressed
beyond the law's validity), ``range_not_reached`` (no bin in contact within
0.2 L < h < 0.9 L of the longer brush), ``systematic_residuals`` (Wald–Wolfowitz runs
test of the residual signs over the bins in contact, z < −3), ``at_bound`` (a
parameter of the chosen model on its bound: E in [1 Pa, 10 MPa], L in [5 nm, 50 µm],
N in [1, 10⁷] µm⁻²), ``fit_failed``.

Shapes: a pyramid or cone tip is refused (one line): the steric law of §13 is written for
a sphere; no approximation is guessed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ...forward.steric import (
    SphereBody,
    steric_amplitude_N,
    steric_force_curve,
    thermal_force_noise_N,
)
from .relaxation_models import BIC_MARGIN

__all__ = [
    "BRUSH_CHANNELS",
    "BRUSH_DIAGNOSTICS",
    "BrushFitSettings",
    "CurveBatch",
    "body_from_scene",
    "bin_curve",
    "brush_channels",
    "fit_brush_curves",
    "featurise_measured_curves",
    "pack_curves",
    "simulate_brush_curves",
    "simulate_brush_features",
    "steric_noise_floor",
]

#: The channels of the brush fit (kind ``feature`` in :mod:`brushmap.fields`).
BRUSH_CHANNELS = (
    "steric_brush_length_m",
    "steric_brush_density_per_m2",
    "steric_short_brush_length_m",
    "steric_short_brush_density_per_m2",
    "brush_count",
    "steric_youngs_modulus_Pa",
)
#: Diagnostics of the brush fit (float, kind ``diagnostic``).
BRUSH_DIAGNOSTICS = (
    "steric_contact_height_m",
    "steric_brush_length_se_m",
    "steric_brush_density_se_per_m2",
    "steric_short_brush_length_se_m",
    "steric_short_brush_density_se_per_m2",
    "steric_youngs_modulus_se_Pa",
    "steric_contact_height_se_m",
    "steric_bic_0_brushes",
    "steric_bic_1_brushes",
    "steric_bic_2_brushes",
    "steric_h_over_L_min",
    "steric_h_over_L_max",
)

#: Asinh scale of each brush channel in the classifier's transform (a resolution, not a
#: noise model: the brush channels carry the noise of the curve they were fitted from).
_FLOORS = {
    "steric_brush_length_m": 1e-8,
    "steric_brush_density_per_m2": 1e12,
    "steric_short_brush_length_m": 1e-8,
    "steric_short_brush_density_per_m2": 1e12,
    "brush_count": 0.5,
    "steric_youngs_modulus_Pa": 1.0,
}

#: Levenberg–Marquardt steps of each start before the best start is carried on.
START_ITERATIONS = 20

_BOUNDS = {
    "lnE": (math.log(1.0), math.log(1e7)),
    "lnL": (math.log(5e-9), math.log(5e-5)),
    "lnN": (math.log(1e12), math.log(1e19)),
}


def brush_channels(scene) -> tuple[str, ...]:
    """The brush-fit channels a scene adds to its protocol's (``scene.features``): all of
    :data:`BRUSH_CHANNELS` under ``[measured] brush_model = "steric"``, none otherwise."""
    return BRUSH_CHANNELS if scene.measured.brush_model == "steric" else ()


def steric_noise_floor(name: str) -> float | None:
    """The classifier's asinh scale of a brush channel, None for other names."""
    return _FLOORS.get(name)


@dataclass(frozen=True)
class BrushFitSettings:
    """Settings of the brush fit (module docstring).

    Attributes
    ----------
    max_points : int
        Bins per curve.
    min_points : int
        Fewest bins in contact for a fit (fewer: ``too_short``).
    n_sigma : float
        A curve whose largest bin force stays below n_sigma·σ is ``no_signal``.
    margin : float
        BIC margin a model with more brushes must win by (relaxation comparison's).
    validity : (float, float)
        Validity range of h/L of the steric law (Butt et al. 1999).
    edge_width : float
        Width of the smoothed brush edge, as a share of L.
    max_iter : int
        Levenberg–Marquardt iterations per start.
    runs_z : float
        Runs-test z below which the residuals count as systematic.
    """

    max_points: int = 160
    min_points: int = 12
    n_sigma: float = 5.0
    margin: float = BIC_MARGIN
    validity: tuple[float, float] = (0.2, 0.9)
    edge_width: float = 0.02
    max_iter: int = 60
    runs_z: float = 3.0


@dataclass(frozen=True)
class CurveBatch:
    """Binned approach curves, padded to one length (weight 0 = padding).

    Attributes
    ----------
    height_m, force_N, weight : ndarray (n, m)
        Bin means of height and baseline-corrected force, samples per bin.
    noise_N : ndarray (n,)
        sd σ of one recorded sample's force.
    spring_constant_N_per_m : ndarray (n,)
    """

    height_m: np.ndarray
    force_N: np.ndarray
    weight: np.ndarray
    noise_N: np.ndarray
    spring_constant_N_per_m: np.ndarray

    @property
    def n_curves(self) -> int:
        return int(self.height_m.shape[0])


def body_from_scene(scene) -> SphereBody:
    """The sphere, temperature and Poisson ratio of a steric scene.

    Raises
    ------
    ValueError
        The contact is not a sphere (one line naming the key).
    """
    c = scene.contact
    if c.shape != "sphere" or c.radius_m is None:
        raise ValueError(
            f'{scene.source}: [measured] brush_model = "steric" needs [contact] shape = '
            f'"sphere" with radius_m (the steric law of MODEL.md §13 is written for a '
            f"sphere), got shape = {c.shape!r}"
        )
    return SphereBody(
        float(c.radius_m), float(scene.measured.temperature_K), float(c.poisson_ratio)
    )


# --------------------------------------------------------------------------- binning
def bin_curve(height_m, force_N, noise_N: float, max_points: int):
    """Bins of consecutive samples of one approach (module docstring, data reduction).

    Returns
    -------
    (height, force, weight) : ndarray
        Bin means and samples per bin, in approach order.
    """
    h = np.asarray(height_m, float)
    f = np.asarray(force_N, float)
    n = h.size
    if n <= max_points:
        return h.copy(), f.copy(), np.ones(n)
    win = max(1, n // (4 * max_points))
    c = np.cumsum(np.r_[0.0, f])
    lo = np.clip(np.arange(n) - win // 2, 0, n)
    hi = np.clip(lo + win, 0, n)
    smooth = (c[hi] - c[lo]) / np.maximum(hi - lo, 1)
    env = np.maximum.accumulate(smooth)
    v = np.arcsinh(np.maximum(env, 0.0) / max(noise_N, 1e-30))
    travel = np.abs(h - h[0])
    s = travel / max(float(travel.max()), 1e-30) + v / max(float(v.max()), 1e-30)
    edges = np.linspace(0.0, float(s[-1]), max_points + 1)
    b = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, max_points - 1)
    w = np.bincount(b, minlength=max_points).astype(float)
    keep = w > 0
    hb = np.bincount(b, weights=h, minlength=max_points)[keep] / w[keep]
    fb = np.bincount(b, weights=f, minlength=max_points)[keep] / w[keep]
    return hb, fb, w[keep]


def pack_curves(binned: Sequence[tuple], noise_N, spring_constant_N_per_m) -> CurveBatch:
    """Pad binned curves ``[(height, force, weight), ...]`` into a :class:`CurveBatch`."""
    n = len(binned)
    m = max((len(b[0]) for b in binned), default=1)
    H = np.zeros((n, m))
    F = np.zeros((n, m))
    W = np.zeros((n, m))
    for i, (hb, fb, wb) in enumerate(binned):
        H[i, : hb.size], F[i, : hb.size], W[i, : hb.size] = hb, fb, wb
        if hb.size:
            H[i, hb.size :] = hb[-1]
    return CurveBatch(
        H,
        F,
        W,
        np.broadcast_to(np.asarray(noise_N, float), (n,)).copy(),
        np.broadcast_to(np.asarray(spring_constant_N_per_m, float), (n,)).copy(),
    )


# --------------------------------------------------------------------------- the models
def _model(theta, n_brush, batch: CurveBatch, body: SphereBody, edge_width: float):
    """F̂ (n, m) and its Jacobian (n, m, p) for ``n_brush`` brushes (module docstring)."""
    H, F, k = batch.height_m, batch.force_N, batch.spring_constant_N_per_m[:, None]
    c = body.prefactor
    H0 = theta[:, 0:1]
    E = np.exp(theta[:, 1:2])
    Fp = np.maximum(F, 0.0)
    if n_brush == 0:
        x = np.maximum(H0 - H - F / k, 0.0)
        xs = np.sqrt(x)
        fhat = c * E * x * xs
        J = np.stack([1.5 * c * E * xs, fhat], axis=-1)
        return fhat, J
    D = (Fp / (c * E)) ** (2.0 / 3.0)
    h = H - H0 + D + F / k
    fhat = np.zeros_like(H)
    dfdh = np.zeros_like(H)
    cols = []
    for j in range(n_brush):
        lnL = theta[:, 2 + 2 * j : 3 + 2 * j]
        lnN = theta[:, 3 + 2 * j : 4 + 2 * j]
        L = np.exp(lnL)
        a = 2.0 * math.pi / L
        lnA = np.log(steric_amplitude_N(body.radius_m, 1.0, L, body.temperature_K)) + 1.5 * lnN
        z = np.clip((L - h) / (edge_width * L), -700.0, 700.0)
        S = 0.5 * (1.0 + np.tanh(0.5 * z))  # logistic, overflow-free
        g = np.exp(np.clip(lnA - a * h, -745.0, 700.0)) * S
        fhat += g
        dg_dh = g * (-a - (1.0 - S) / (edge_width * L))
        dfdh += dg_dh
        cols.append((g * (1.0 + a * h + (1.0 - S) * h / (edge_width * L)), 1.5 * g))
    J = [-dfdh, dfdh * (-(2.0 / 3.0) * D)]
    for dl, dn in cols:
        J += [dl, dn]
    return fhat, np.stack(J, axis=-1)


def _clip_theta(theta, n_brush, hlim):
    out = theta.copy()
    out[:, 0] = np.clip(out[:, 0], hlim[0], hlim[1])
    out[:, 1] = np.clip(out[:, 1], *_BOUNDS["lnE"])
    for j in range(n_brush):
        out[:, 2 + 2 * j] = np.clip(out[:, 2 + 2 * j], *_BOUNDS["lnL"])
        out[:, 3 + 2 * j] = np.clip(out[:, 3 + 2 * j], *_BOUNDS["lnN"])
    return out


def _lm(theta, n_brush, batch, body, settings, hlim):
    """Batched Levenberg–Marquardt; returns (theta, cost, JᵀWJ). Trial steps far off
    (overflowing costs) are rejected like any step that does not lower the cost."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _lm_inner(theta, n_brush, batch, body, settings, hlim)


def _lm_inner(theta, n_brush, batch, body, settings, hlim):
    W = batch.weight / batch.noise_N[:, None] ** 2
    Fd = batch.force_N
    p = theta.shape[1]
    lam = np.full(theta.shape[0], 1e-2)

    def cost_of(t):
        fh, _ = _model(t, n_brush, batch, body, settings.edge_width)
        r = Fd - fh
        return np.einsum("nm,nm->n", W, r * r)

    theta = _clip_theta(theta, n_brush, hlim)
    cost = cost_of(theta)
    eye = np.eye(p)
    for _ in range(settings.max_iter):
        fh, J = _model(theta, n_brush, batch, body, settings.edge_width)
        r = Fd - fh
        JW = J * W[..., None]
        A = np.einsum("nmi,nmj->nij", JW, J)
        g = np.einsum("nmi,nm->ni", JW, r)
        diag = np.einsum("nii->ni", A)
        Ad = A + (lam[:, None, None] * (diag[:, :, None] * eye + 1e-30 * eye))
        try:
            step = np.linalg.solve(Ad, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = np.stack(
                [np.linalg.lstsq(a, b, rcond=None)[0] for a, b in zip(Ad, g, strict=True)]
            )
        step = np.where(np.isfinite(step), step, 0.0)
        # keep steps in ln-parameters and in H0 moderate (trust region)
        step[:, 1:] = np.clip(step[:, 1:], -2.0, 2.0)
        trial = _clip_theta(theta + step, n_brush, hlim)
        new = cost_of(trial)
        better = np.isfinite(new) & (new < cost)
        rel = np.where(better, (cost - new) / np.maximum(cost, 1e-300), 0.0)
        theta = np.where(better[:, None], trial, theta)
        cost = np.where(better, new, cost)
        lam = np.where(better, np.maximum(lam / 3.0, 1e-9), np.minimum(lam * 4.0, 1e9))
        if np.all((rel < 1e-10) & (lam > 1e6) | (better & (rel < 1e-10))):
            break
    _, J = _model(theta, n_brush, batch, body, settings.edge_width)
    A = np.einsum("nmi,nm,nmj->nij", J, W, J)
    return theta, cost, A


@dataclass(frozen=True)
class BrushFit:
    """Result of :func:`fit_brush_curves`: ``values`` (name → array per curve, the names
    of :data:`BRUSH_CHANNELS` and :data:`BRUSH_DIAGNOSTICS`), ``flags`` (per curve), and
    ``params`` (count → fitted θ, for plots)."""

    values: dict
    flags: list
    params: dict


def _starts_one(batch, fit0, body):
    """Starting θ of the 1-brush fit (n, n_starts, 4): brush lengths × onset (docstring)."""
    H, F, W = batch.height_m, batch.force_N, batch.weight
    sig = batch.noise_N[:, None] / np.sqrt(np.maximum(W, 1.0))
    above = (F > 3.0 * sig) & (W > 0)
    any_above = above.any(axis=1)
    i_on = np.where(any_above, np.argmax(above, axis=1), 0)
    H_on = H[np.arange(H.shape[0]), i_on]
    Fmax = np.max(np.where(W > 0, F, -np.inf), axis=1)
    Fmax = np.where(np.isfinite(Fmax) & (Fmax > 0), Fmax, 1e-12)
    lnE0 = fit0[:, 1]
    starts = []
    for L in (0.3e-6, 1.0e-6, 3.0e-6):
        # the brush edge at the onset of the force, or the body where the Hertz fit has it
        for H0 in (H_on - L, fit0[:, 0]):
            # the largest force at h ≈ 0.15 L: A = Fmax exp(2π 0.15)
            A = Fmax * math.exp(2 * math.pi * 0.15)
            lnN = (
                np.log(A) - np.log(steric_amplitude_N(body.radius_m, 1.0, L, body.temperature_K))
            ) / 1.5
            starts.append(np.stack([H0, lnE0, np.full_like(H0, math.log(L)), lnN], axis=1))
    return np.stack(starts, axis=1)


def _best_of(starts, n_brush, batch, body, settings, hlim):
    """Each start for :data:`START_ITERATIONS` steps, then the best one of each curve to
    convergence (``settings.max_iter``)."""
    from dataclasses import replace

    short = replace(settings, max_iter=START_ITERATIONS)
    best_t = best_c = None
    for s in range(starts.shape[1]):
        t, c, _ = _lm(starts[:, s], n_brush, batch, body, short, hlim)
        if best_t is None:
            best_t, best_c = t, c
        else:
            b = c < best_c
            best_t = np.where(b[:, None], t, best_t)
            best_c = np.where(b, c, best_c)
    return _lm(best_t, n_brush, batch, body, settings, hlim)


def _fit0_start(batch, body):
    """Grid search of the Hertz contact height with the closed-form amplitude."""
    H, F, W = batch.height_m, batch.force_N, batch.weight
    k = batch.spring_constant_N_per_m[:, None]
    valid = W > 0
    Hmin = np.min(np.where(valid, H, np.inf), axis=1)
    Hmax = np.max(np.where(valid, H, -np.inf), axis=1)
    best = np.full(H.shape[0], np.inf)
    out = np.zeros((H.shape[0], 2))
    for q in np.linspace(0.0, 1.0, 33):
        H0 = Hmin + q * (Hmax - Hmin)
        x = np.maximum(H0[:, None] - H - F / k, 0.0) ** 1.5
        den = np.einsum("nm,nm->n", W * x, x)
        amp = np.where(den > 0, np.einsum("nm,nm->n", W * x, F) / np.where(den > 0, den, 1), 0)
        amp = np.maximum(amp, 1e-30)
        r = F - amp[:, None] * x
        c = np.einsum("nm,nm->n", W, r * r)
        b = c < best
        best = np.where(b, c, best)
        out[:, 0] = np.where(b, H0, out[:, 0])
        out[:, 1] = np.where(b, np.log(amp / body.prefactor), out[:, 1])
    out[:, 1] = np.clip(out[:, 1], *_BOUNDS["lnE"])
    return out


def _standard_errors(A, reduced_chi2):
    """√diag of s²(JᵀWJ)⁻¹, inverted after scaling to unit diagonal (the columns differ by
    ~10¹²: H0 in m against ln-parameters); a singular matrix gives inf (not identified)."""
    d = np.sqrt(np.maximum(np.einsum("nii->ni", A), 1e-300))
    As = A / (d[:, :, None] * d[:, None, :])
    out = np.full(d.shape, np.inf)
    ok = np.linalg.cond(As) < 1e14
    if ok.any():
        inv = np.linalg.inv(As[ok])
        var = np.einsum("nii->ni", inv) / d[ok] ** 2 * reduced_chi2[ok, None]
        out[ok] = np.sqrt(np.maximum(var, 0.0))
    return out


def _runs_z(sign, mask):
    """Wald–Wolfowitz runs-test z of residual signs over ``mask`` (per row)."""
    s = np.where(mask, sign, 0)
    n_pos = (s > 0).sum(axis=1).astype(float)
    n_neg = (s < 0).sum(axis=1).astype(float)
    n = n_pos + n_neg
    # runs: sign changes between consecutive masked entries
    order = np.argsort(~mask, axis=1, kind="stable")
    ss = np.take_along_axis(s, order, axis=1)
    valid = np.take_along_axis(mask, order, axis=1)
    change = (ss[:, 1:] != ss[:, :-1]) & valid[:, 1:] & valid[:, :-1]
    runs = 1.0 + change.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        mu = 1.0 + 2.0 * n_pos * n_neg / n
        var = (mu - 1.0) * (mu - 2.0) / (n - 1.0)
        z = (runs - mu) / np.sqrt(var)
    return np.where((n > 10) & (var > 0), z, np.nan)


def fit_brush_curves(
    batch: CurveBatch, body: SphereBody, settings: BrushFitSettings | None = None
) -> BrushFit:
    """Fit 0, 1 and 2 brushes to every curve of ``batch`` and choose by BIC (docstring).

    Parameters
    ----------
    batch : CurveBatch
        Binned, baseline-corrected approach curves.
    body : SphereBody
        Tip radius, temperature, Poisson ratio.
    settings : BrushFitSettings, optional

    Returns
    -------
    BrushFit
    """
    st = settings or BrushFitSettings()
    n = batch.n_curves
    W = batch.weight
    sig_b = batch.noise_N[:, None] / np.sqrt(np.maximum(W, 1.0))
    in_contact = (batch.force_N > 3.0 * sig_b) & (W > 0)
    n_bins = (W > 0).sum(axis=1)
    fmax = np.max(np.where(W > 0, batch.force_N, -np.inf), axis=1)
    no_signal = ~(fmax > st.n_sigma * batch.noise_N)
    too_short = in_contact.sum(axis=1) < st.min_points
    fitted = ~(no_signal | too_short)
    valid = W > 0
    Hmin = np.min(np.where(valid, batch.height_m, np.inf), axis=1)
    Hmax = np.max(np.where(valid, batch.height_m, -np.inf), axis=1)
    hlim = (
        Hmin[fitted].min() - 2e-5 if fitted.any() else -1.0,
        Hmax[fitted].max() if fitted.any() else 1.0,
    )
    values = {name: np.full(n, np.nan) for name in (*BRUSH_CHANNELS, *BRUSH_DIAGNOSTICS)}
    flags: list[list[str]] = [[] for _ in range(n)]
    for i in np.flatnonzero(no_signal):
        flags[i].append("no_signal")
    for i in np.flatnonzero(too_short & ~no_signal):
        flags[i].append("too_short")
    params: dict[int, np.ndarray] = {}
    if not fitted.any():
        return BrushFit(values, [";".join(f) or "ok" for f in flags], params)
    idx = np.flatnonzero(fitted)
    sub = CurveBatch(
        batch.height_m[idx],
        batch.force_N[idx],
        batch.weight[idx],
        batch.noise_N[idx],
        batch.spring_constant_N_per_m[idx],
    )
    nb = n_bins[idx].astype(float)
    t0 = _fit0_start(sub, body)
    th0, c0, A0 = _lm(t0, 0, sub, body, st, hlim)
    th1, c1, A1 = _best_of(_starts_one(sub, th0, body), 1, sub, body, st, hlim)
    starts2 = []
    # the 1-brush fit as the long brush plus a short one, or as the short brush under a
    # longer, sparser one (the weak foot of many cell curves)
    for ratio, dens in ((0.1, 3.0), (0.2, 3.0), (0.3, 1.5), (3.0, 1 / 4), (6.0, 1 / 8)):
        s = np.concatenate(
            [th1, th1[:, 2:3] + math.log(ratio), th1[:, 3:4] + math.log(dens)], axis=1
        )
        if ratio > 1:  # the edge of the long brush further out: H0 stays
            s[:, [2, 3, 4, 5]] = s[:, [4, 5, 2, 3]]
        starts2.append(s)
    th2, c2, A2 = _best_of(np.stack(starts2, axis=1), 2, sub, body, st, hlim)
    # long brush first
    swap = th2[:, 4] > th2[:, 2]
    th2s = th2.copy()
    th2s[swap, 2:4], th2s[swap, 4:6] = th2[swap, 4:6], th2[swap, 2:4]
    perm = np.array([0, 1, 4, 5, 2, 3])
    A2s = np.where(swap[:, None, None], A2[:, perm][:, :, perm], A2)
    th2 = th2s
    params = {0: th0, 1: th1, 2: th2}
    sw = np.einsum("nm->n", sub.weight)
    bics = {}
    for nbr, c, p in ((0, c0, 2), (1, c1, 4), (2, c2, 6)):
        # c = Σ w r²/σ²; s² = Σ w r²/n (MLE of the per-sample variance): BIC = n ln(s²) + (p+1) ln n
        s2 = c * sub.noise_N**2 / nb
        bics[nbr] = nb * np.log(np.maximum(s2, 1e-300)) + (p + 1) * np.log(nb)
    del sw
    count = np.zeros(idx.size, dtype=int)
    m = st.margin
    one = bics[1] < bics[0] - m
    count = np.where(one, 1, count)
    two = (bics[2] < bics[0] - m) & (bics[2] < bics[1] - m)
    count = np.where(two, 2, count)
    chosen = {0: (th0, c0, A0, 2), 1: (th1, c1, A1, 4), 2: (th2, c2, A2s, 6)}

    def pick(j):
        return np.stack(
            [chosen[c][0][i, j] if j < chosen[c][3] else np.nan for i, c in enumerate(count)]
        )

    out = {name: np.full(idx.size, np.nan) for name in values}
    H0 = pick(0)
    lnE = pick(1)
    lnL1, lnN1, lnL2, lnN2 = pick(2), pick(3), pick(4), pick(5)
    # standard errors: s² (JᵀWJ)⁻¹ scaled by the reduced χ²
    se = np.full((idx.size, 6), np.nan)
    for cnt in (0, 1, 2):
        sel = count == cnt
        if not sel.any():
            continue
        th, c, A, p = chosen[cnt]
        red = c[sel] / np.maximum(nb[sel] - p, 1.0)
        se[sel, :p] = _standard_errors(A[sel], red)
    out["steric_contact_height_m"] = H0
    out["steric_contact_height_se_m"] = se[:, 0]
    out["steric_youngs_modulus_Pa"] = np.exp(lnE)
    out["steric_youngs_modulus_se_Pa"] = np.exp(lnE) * se[:, 1]
    has1 = count >= 1
    has2 = count == 2
    out["steric_brush_length_m"] = np.where(has1, np.exp(lnL1), 0.0)
    out["steric_brush_density_per_m2"] = np.where(has1, np.exp(lnN1), 0.0)
    out["steric_brush_length_se_m"] = np.where(has1, np.exp(lnL1) * se[:, 2], np.nan)
    out["steric_brush_density_se_per_m2"] = np.where(has1, np.exp(lnN1) * se[:, 3], np.nan)
    out["steric_short_brush_length_m"] = np.where(has2, np.exp(lnL2), 0.0)
    out["steric_short_brush_density_per_m2"] = np.where(has2, np.exp(lnN2), 0.0)
    out["steric_short_brush_length_se_m"] = np.where(has2, np.exp(lnL2) * se[:, 4], np.nan)
    out["steric_short_brush_density_se_per_m2"] = np.where(has2, np.exp(lnN2) * se[:, 5], np.nan)
    out["brush_count"] = count.astype(float)
    for nbr in (0, 1, 2):
        out[f"steric_bic_{nbr}_brushes"] = bics[nbr]
    # h/L over the bins in contact, validity flags, residual runs
    k = sub.spring_constant_N_per_m[:, None]
    E = np.exp(lnE)[:, None]
    D = (np.maximum(sub.force_N, 0.0) / (body.prefactor * E)) ** (2.0 / 3.0)
    h = sub.height_m - H0[:, None] + D + sub.force_N / k
    cont = in_contact[idx]
    L1 = np.exp(lnL1)[:, None]
    r_long = np.where(cont & has1[:, None], h / L1, np.nan)
    with np.errstate(all="ignore"):
        out["steric_h_over_L_min"] = np.where(
            has1, np.nanmin(np.where(cont, r_long, np.inf), axis=1), np.nan
        )
        out["steric_h_over_L_max"] = np.where(
            has1, np.nanmax(np.where(cont, r_long, -np.inf), axis=1), np.nan
        )
        lo_v, hi_v = st.validity
        exceeded = has1 & (out["steric_h_over_L_min"] < lo_v)
        L2 = np.exp(np.where(has2, lnL2, 0.0))[:, None]
        exceeded |= has2 & np.any(cont & (h / L2 < lo_v), axis=1)
        inside = np.any(cont & (r_long > lo_v) & (r_long < hi_v), axis=1)
        not_reached = has1 & ~inside
    fh = np.zeros_like(sub.force_N)
    for cnt in (0, 1, 2):
        sel = count == cnt
        if sel.any():
            part = CurveBatch(
                sub.height_m[sel],
                sub.force_N[sel],
                sub.weight[sel],
                sub.noise_N[sel],
                sub.spring_constant_N_per_m[sel],
            )
            fh[sel] = _model(chosen[cnt][0][sel], cnt, part, body, st.edge_width)[0]
    z = _runs_z(np.sign(sub.force_N - fh), cont)
    systematic = np.isfinite(z) & (z < -st.runs_z)
    finite = np.isfinite(H0) & np.isfinite(lnE)
    at_bound = np.zeros(idx.size, dtype=bool)
    for col, key in ((lnE, "lnE"), (lnL1, "lnL"), (lnN1, "lnN"), (lnL2, "lnL"), (lnN2, "lnN")):
        lo_b, hi_b = _BOUNDS[key]
        at_bound |= np.isfinite(col) & ((col <= lo_b + 1e-9) | (col >= hi_b - 1e-9))
    for j, i in enumerate(idx):
        if exceeded[j]:
            flags[i].append("range_exceeded")
        if not_reached[j]:
            flags[i].append("range_not_reached")
        if systematic[j]:
            flags[i].append("systematic_residuals")
        if not finite[j]:
            flags[i].append("fit_failed")
        if at_bound[j]:
            flags[i].append("at_bound")
    for name, v in out.items():
        values[name][idx] = v
    full = {}
    for cnt, th in params.items():
        a = np.full((n, th.shape[1]), np.nan)
        a[idx] = th
        full[cnt] = a
    return BrushFit(values, [";".join(dict.fromkeys(f)) or "ok" for f in flags], full)


# --------------------------------------------------------------------------- measured curves
def featurise_measured_curves(
    curves, scene, baseline_fraction: float = 0.3, settings: BrushFitSettings | None = None
) -> BrushFit:
    """The brush fit of measured approach curves (``brushmap read`` with a steric scene).

    Baseline: a straight line through the first ``baseline_fraction`` of the approach
    (:func:`brushmap.data.afm.afm_curves.baseline_from_approach`, the curve processing of
    ``read``); σ its residual sd. Curves of any modality are fitted on their approach.
    """
    from . import afm_curves as ac

    body = body_from_scene(scene)
    st = settings or BrushFitSettings()
    binned, sig, ks = [], [], []
    for c in curves:
        i_appr = 1 if c.modality == "stress-relaxation" else 0
        a = c.segment == i_appr
        h, f = c.height[a], c.force[a]
        if h.size < ac.MIN_POINTS:
            binned.append((np.zeros(0), np.zeros(0), np.zeros(0)))
            sig.append(np.nan)
            ks.append(c.spring_constant)
            continue
        base = ac.baseline_from_approach(h, f, baseline_fraction)
        fc = f - base(h)
        binned.append(bin_curve(h, fc, base.sigma, st.max_points))
        sig.append(base.sigma if base.sigma > 0 else np.nan)
        ks.append(c.spring_constant)
    batch = pack_curves(binned, np.nan_to_num(np.asarray(sig), nan=1.0), ks)
    fit = fit_brush_curves(batch, body, st)
    return fit


# --------------------------------------------------------------------------- simulated curves
def _approach_of(scene):
    """(velocity, sample rate, setpoint) of the scene's approach segment."""
    seg = next((s for s in scene.protocol.segments if s.type == "approach"), None)
    if seg is None or seg.setpoint_N is None:
        raise ValueError(
            f"{scene.source}: a steric scene simulates force curves: it needs a segmented "
            "protocol whose [[protocol.segment]] approach has setpoint_N (brushmap scene "
            "FILES --brush-model steric writes one)"
        )
    return float(seg.velocity_m_per_s), float(seg.sample_rate_Hz), float(seg.setpoint_N)


def _spring_constant(scene) -> float:
    from ...forward.cantilever import beam_properties

    k = scene.cantilever.spring_constant_N_per_m
    return (
        float(k)
        if k is not None
        else float(beam_properties(scene.cantilever).spring_constant_N_per_m)
    )


def simulate_brush_curves(
    scene,
    youngs_modulus_Pa,
    lengths_m,
    densities_per_m2,
    rng: np.random.Generator | None,
    settings: BrushFitSettings | None = None,
    baseline_m: float = 2e-6,
) -> CurveBatch:
    """Binned approach curves of synthetic cells under a steric scene (module docstring).

    Each curve starts ``baseline_m`` above the longest brush's edge, approaches at the
    scene's speed, sampled at its rate, and ends at the trigger setpoint. It is generated
    at :attr:`BrushFitSettings.max_points` bins of equal height (each the mean of the
    recorded samples it spans), with the lever's thermal noise √(k_B T k) per recorded
    sample (σ/√w_b per bin) when ``rng`` is given, noise-free otherwise. H0 = 0.
    """
    st = settings or BrushFitSettings()
    body = body_from_scene(scene)
    v, fs, setpoint = _approach_of(scene)
    k = _spring_constant(scene)
    E = np.asarray(youngs_modulus_Pa, float)
    Ls = np.atleast_2d(np.asarray(lengths_m, float))
    Ns = np.atleast_2d(np.asarray(densities_per_m2, float))
    n = E.size
    Lmax = np.max(np.where(Ns > 0, Ls, 0.0), axis=1)
    # the height at the setpoint: h(F_sp) by bisection on the brush law, then (S1)
    from ...forward.steric import brush_force_N

    lo = np.full(n, -1e-4)
    hi = np.maximum(Lmax, 0.0)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        big = brush_force_N(mid, Ls, Ns, body.radius_m, body.temperature_K, cut=True) >= setpoint
        lo, hi = np.where(big, mid, lo), np.where(big, hi, mid)
    h_sp = np.where(Lmax > 0, lo, 0.0)
    d_sp = (setpoint / (body.prefactor * E)) ** (2.0 / 3.0)
    H_end = h_sp - d_sp - setpoint / k
    H_start = Lmax + baseline_m
    m = st.max_points
    dz = v / fs  # height per recorded sample
    edges = np.linspace(0.0, 1.0, m + 1)[None, :] * (H_end - H_start)[:, None] + H_start[:, None]
    Hb = 0.5 * (edges[:, 1:] + edges[:, :-1])
    w = np.abs(np.diff(edges, axis=1)) / dz
    curve = steric_force_curve(Hb, 0.0, E, Ls, Ns, k, body)
    F = curve.force_N
    sigma = float(thermal_force_noise_N(k, body.temperature_K))
    if rng is not None:
        F = F + rng.standard_normal(F.shape) * sigma / np.sqrt(np.maximum(w, 1e-12))
    return CurveBatch(Hb, F, np.maximum(w, 1e-12), np.full(n, sigma), np.full(n, k))


def cell_youngs_modulus_Pa(table) -> np.ndarray:
    """The Hertz body's E of synthetic cells (Decision): the SLS's instantaneous modulus
    E₂ = e₀ + e₁ (an approach of ~1 s is short against the JJ012 relaxation time
    1/α = 8 s)."""
    return np.asarray(table["e0_Pa"], float) + np.asarray(table["e1_Pa"], float)


def simulate_brush_features(
    scene, table, rng: np.random.Generator | None, settings: BrushFitSettings | None = None
) -> BrushFit:
    """Brush channels of synthetic cells (a parameter table with ``brush_length_m``,
    ``brush_density_per_m2``, optional ``short_brush_*``, ``e0_Pa``, ``e1_Pa``): their
    curves simulated (:func:`simulate_brush_curves`) and fitted with the code that reads
    measured curves. ``rng=None``: noise-free curves."""
    n = len(table)
    zero = np.zeros(n)

    def col(name):
        return np.asarray(table[name], float) if name in table else zero

    L = np.stack([col("brush_length_m"), col("short_brush_length_m")], axis=1)
    N = np.stack([col("brush_density_per_m2"), col("short_brush_density_per_m2")], axis=1)
    batch = simulate_brush_curves(scene, cell_youngs_modulus_Pa(table), L, N, rng, settings)
    return fit_brush_curves(batch, body_from_scene(scene), settings)
