"""Relaxation models fitted to a measured loading history, compared per curve (issue 13 §5).

A stress-relaxation curve (approach, then a hold at constant height) is described by
three models, each fitted to the **same measured loading history** with the
cantilever compliance included, and compared by the BIC of the curve thinned to its
independent samples (decisions below; ELPD-LOO with ArviZ is the check):

``sls``
    standard linear solid, relaxation function ``G(t) = k_inf + k_1 exp(-alpha t)``
    (Eq. 3 in contact-stiffness units, ``k_0 = k_inf + k_1``); 3 parameters.
``two_stage_brush``
    the paper's piecewise-linear brush (Eq. 1; MODEL.md §3, Decisions "two stages",
    continuity shift, symmetric tensile/compressive law) in series with an SLS (Eqs.
    2-3); per stage the cell is an SLS with the stage's operators (Eqs. 7-8, 10); 6
    parameters, but only when its second stage engages (see below).
``two_relaxation_times``
    generalised Maxwell solid with two arms,
    ``G(t) = k_inf + k_1 exp(-alpha_1 t) + k_2 exp(-alpha_2 t)``; 5 parameters.

Each model is a declarative :class:`RelaxationModel` entry (RHEOS style: name, parameters
with units and bounds, relaxation function, forward response, docstring) of the one
registry of laws, :mod:`brushmap.forward.laws` (families ``column`` and ``contact``,
beside the forward model's cell laws); :data:`ALL_MODELS` lists them;
:data:`MODELS` holds the three column models above, the comparison of a curve whose tip
is not known, and the contact models of a real tip follow (section "Contact models").

Contact mechanics (paper's linear contact)
------------------------------------------
As in the paper (Eq. 14, "the contact area is assumed no change with time"), the
force is the contact area times the stress and the strain is the indentation over a
fixed length, so force and indentation obey the constitutive law with moduli scaled
to stiffnesses [N/m]: ``F = G (x) delta`` (Boltzmann operator of Eq. 3). The
indentation is the height travel past the history's first sample minus the extra
cantilever deflection, ``delta = u - F / k`` with ``u = h_0 - h`` and ``k`` the spring
constant: the force enters its own input. Per model this closes into a linear (per
stage) ODE system driven by ``du/dt``:

* Maxwell arms (forces ``x_i``, ``F = k_inf delta + sum x_i``,
  ``dx_i/dt = k_i d delta/dt - alpha_i x_i``) with ``delta = u - F/k`` give
  ``dx/dt = A x + B du/dt``, ``A = -(I - kvec 1^T / (k + k_inf + K)) diag(alpha)``,
  ``B = kvec k / (k + k_inf + K)``, ``K = sum k_i``, and
  ``F = k (k_inf u + sum x_i) / (k + k_inf)`` (for one arm this is Eq. 18's rate,
  ``beta = alpha (k + k_inf) / (k + k_0)``).
* The two-stage brush is a piecewise-linear spring in series with the cantilever:
  in stage ``i`` the chain cantilever + brush is a spring
  ``c_i = 1 / (1/k + 1/K_i)`` with the stage-2 continuity shift
  ``s = sign(F) F_c (1/K_1 - 1/K_2)`` of the brush deformation, in series with the
  intracellular SLS.

The input ``u`` is taken piecewise linear between samples (first-order hold), and
the recursion is solved **exactly** per sample: a modal (eigenvector) decomposition
for the linear models (one first-order recursion per mode, run with
:func:`scipy.signal.lfilter` over runs of equal sample spacing), and a numba loop for
the two-stage brush that locates each stage switch inside its sample interval
(Illinois regula falsi to ~1e-14 of the interval on the closed-form force of the
interval) and restarts the exact step from there.

Decisions
---------
*History and preload.* The history starts at the contact sample and the force is the
baseline-corrected force; the model predicts the force *change* from that sample
with the cell at rest (the Maxwell arms relaxed). For a curve with a baseline this
is the contact at zero force. For a curve already in contact at the start of the
approach (:func:`brushmap.data.afm.afm_curves.contact_at_start`; all six shared
relaxation curves), the baseline is the pre-approach pause, i.e. the cell under an
unknown, relaxed preload: the linear models are exact for the increments
(superposition), and the brush's critical force ``F_c`` is then counted from that
preload (equivalent to the absolute law as long as the curve stays compressive and
starts in stage 1, which the fitted values must be read with).

*Two-stage brush honesty.* The model differs from an SLS only where both stages
occur: if fewer than :data:`MIN_STAGE_SAMPLES` samples of the likelihood grid lie in
either stage at the fitted parameters (``F_c`` at or above the largest force
reached, or so low that stage 1 is never seen), the fit **is** an SLS; it is then
reported with the SLS fit, its score and 3 parameters (``engaged = False``) and can
never win against ``sls``. Its stage-2 brush is the paper's "hard spring":
``K_2 > K_1`` (a stage 2 stiffer than ``e^25`` times the data's stiffness scale is
capped there, i.e. rigid). Its natural parameters have a near-flat direction (one
combination of ``K_1, K_2, g_inf, g_1, alpha``); what the data fix are ``F_c`` and
the stage-wise relaxation functions (Eq. 10, :func:`stage_relaxation`).

*Likelihood grid.* The record is block-averaged to a uniform spacing of at least
``duration / MAX_GRID_POINTS`` (about 64 Hz for the shared 31 s curves: 4 hold
samples and 32 approach samples per block); the model is computed at the full
sample rate and block-averaged the same way. By default every block is scored
(approach and hold); ``loading_history(..., scored=...)`` can restrict the
likelihood (e.g. to the hold) while the model stays driven by the whole history.

*Noise model (samples are autocorrelated, the misfit is systematic).* Parameters are
the least-squares (white Gaussian noise, sd estimated) optimum, so the fitted curve
follows the data. The residuals of the shared curves are smooth: lag-1 correlation
0.996-0.998 on the grid, integrated autocorrelation time ``tau`` = 50-170 grid
points. Counting every grid point as independent evidence would make every extra
parameter "significant" by hundreds of nats, so the score **thins** the likelihood:
each point counts ``1 / tau`` (the expectation over the ``tau`` offsets of keeping
every ``tau``-th point), ``tau = n / ESS`` of the residuals of the best-fitting model
of the curve (:func:`autocorrelation_time`, ArviZ ESS), the same ``tau`` for every
model of a curve; ``n_effective = n / tau``. Rejected, with the measured reason: an
AR(1) residual estimated jointly with the model (generalised least squares) drives
``phi`` to the bound (0.9993) and then fits the curve's increments instead of its
level (R^2 of the SLS on ``fmt-jpk-sr_cell1-0008`` fell from 0.975 to 0.75).

*Criterion: BIC of the thinned curve*,
``BIC = -2 sum_i l_i / tau + (p + 1) log(n / tau)`` (``p`` model parameters that
count, plus ``sigma``). Why BIC suffices here, and what ELPD-LOO gave:
:func:`psis_loo` computes ELPD-LOO with ArviZ's PSIS from a Laplace proposal
corrected by importance weights. On the shared curves it is unreliable: for the SLS
4-5 % of the points (the approach) have Pareto k > 0.7 (up to 9), and for the two
larger models the Laplace proposal itself fails (importance-weight k-hat 0.7-1.7) -
the thinned curve holds only 11-38 independent points for 3-6 parameters, each
approach point is highly influential, and exact leave-one-out would need a refit per
point. BIC needs no draws, and where PSIS is reliable (white-noise synthetic curves
of the linear models, all k < 0.7) BIC and ELPD-LOO rank the models alike (tests);
on the real curves the BIC differences between the winner and the rest (20-60) are
large against the penalty (``log(n_eff)`` ~ 3 per parameter), so the choice does not
hinge on the criterion's fine print (the unreliable ELPD agrees on all six curves
with the likelihood on the hold, and on four of six on the whole history, where the
brush's ELPD estimate is broken, p_loo 99-125). The winner (:func:`best_model`) has
the lowest BIC, except that a model with more parameters must beat every simpler
candidate by more than :data:`BIC_MARGIN` = 2 (a Bayes factor above e; Kass & Raftery
1995).

Contact models (issue 20 §4; MODEL.md §10, §12)
------------------------------------------------
The column's linear contact lets the brush's stage 2 stand in for a contact that grows.
With the tip of the measurement (``loading_history(..., contact=ContactLaw)``, from the
scene's ``[contact]``) four more models describe the same history by Lee-Radok,
``F = c int_0^t E(t - s) d[delta^n]/ds ds``, with the cantilever in series,
``delta = delta_p + u - F/k``:

``ting_sls``, ``ting_two_times``, ``ting_power_law``
    the kernel of the SLS (Eq. 3), of two relaxation times, or the power law
    ``E0 (t/1 s)^-beta`` plus a Newtonian term ``mu`` (MODEL.md §12), in Young's-modulus
    units [Pa], plus the contact offset ``delta_p``; computed by the product-integration
    quadrature of :mod:`brushmap.forward.lee_radok_quadrature` (the power law has no
    ODE form).
``ting_two_stage_brush``
    the two-stage brush (Eq. 1) in series with the SLS in Lee-Radok variables, the stage
    decided by the mean contact pressure ``F/A(delta)`` (MODEL.md §10;
    :func:`brushmap.forward.lee_radok_quadrature.lee_radok_brush_force`); it counts
    only where both stages occur (else it is ``ting_sls``, as the column brush is the
    column SLS).

Decisions: *offset* - the six shared curves are in contact from their first sample,
under an unknown preload, so ``delta_p`` (the indentation at the first sample, the cell
relaxed under it) is fitted and counts as a parameter; it is bounded to (0, travel
range): unbounded, the brush pushed it to 177 um on ``sr_oocyte_cell1-0001``, where
``delta^1.5`` is nearly linear and the sphere mimics the column. *Grid* - the
quadrature runs on :func:`brushmap.forward.lee_radok_quadrature.model_grid` (195 of
the 9728 samples of a shared curve) and is interpolated linearly to the samples
(0.06-0.16 nN rms against the full-rate quadrature, residual sd of the best fit
1.7-2 nN; docs/relaxation_contact.md). *Fit* - starting points by non-negative least
squares on the measured indentation (linear in the moduli for fixed rates, exponent and
offset), then a Levenberg-Marquardt run vectorised over curves with equal sample times
and starting points (:func:`batched_lm`, one batched forward solve per evaluation).
*Winner* - :func:`best_model` names a brush model (:data:`BRUSH_MODELS`) only when it
beats every model without a brush by :data:`BIC_MARGIN`. :func:`compare_models`
fits the contact models only when the history carries a tip; :data:`MODELS` (what a
measured map reports without a tip) stays the three column models. *Creep* -
:func:`compare_creep` scores a constant-force hold the creep way: the height predicted
from the measured force by the creep form of the quadrature, the height's misfit in the
thinned BIC (brush-free contact models only).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numba
import numpy as np
from scipy.optimize import least_squares, nnls
from scipy.signal import lfilter

from brushmap.forward import laws
from brushmap.forward.contact import ContactLaw
from brushmap.forward.laws import Law, Parameter
from brushmap.forward.lee_radok_quadrature import (
    RelaxationKernel,
    lee_radok_brush_force,
    lee_radok_force,
    model_grid,
)

__all__ = [
    "BRUSH_MODELS",
    "COLUMN_MODELS",
    "CONTACT_MODELS",
    "ALL_MODELS",
    "MODELS",
    "CREEP_MODELS",
    "compare_creep",
    "compare_curves",
    "MAX_GRID_POINTS",
    "MIN_STAGE_SAMPLES",
    "Comparison",
    "LoadingHistory",
    "ModelFit",
    "RelaxationModel",
    "autocorrelation_time",
    "batched_lm",
    "BIC_MARGIN",
    "LooResult",
    "best_model",
    "compare_models",
    "fit_model",
    "loading_history",
    "psis_loo",
    "simulate",
]

#: Largest number of points of the uniform likelihood grid (blocks of samples).
MAX_GRID_POINTS = 2048
#: Samples of the likelihood grid each brush stage needs for the two-stage model to count.
MIN_STAGE_SAMPLES = 10
#: Prior sd of the unconstrained coordinates (natural log of value / data scale), psis_loo.
PRIOR_SD = 5.0
#: Proposal draws per model for :func:`psis_loo`.
N_DRAWS = 400
#: BIC margin a model with more parameters must beat every simpler one by.
BIC_MARGIN = 2.0
#: Samples per travel range on the contact models' quadrature grid, and the geometric
#: growth of its spacing in a hold (:func:`brushmap.forward.lee_radok_quadrature.model_grid`).
CONTACT_GRID_TRAVEL_STEPS = 128
CONTACT_GRID_GROWTH = 0.1
#: Levenberg-Marquardt iterations of the contact fits.
CONTACT_MAX_ITER = 40


# --------------------------------------------------------------------------- history
@dataclass(frozen=True)
class LoadingHistory:
    """A measured (or simulated) loading history: approach from contact, then hold.

    Attributes
    ----------
    time_s : ndarray
        Time since the first sample [s] (increasing).
    travel_m : ndarray
        Height travel past the first sample, ``u = h_0 - h`` [m].
    force_N : ndarray
        Baseline-corrected force [N] (NaN-free).
    spring_constant_N_per_m : float
        Cantilever spring constant ``k`` [N/m]; ``inf`` for a rigid cantilever.
    block : ndarray of int
        Likelihood-grid block of every sample (non-decreasing, from 0).
    scored : ndarray of bool
        Which blocks enter the likelihood (all of them unless restricted, e.g. to the
        hold; the model is always driven by the whole history).
    contact : ContactLaw or None
        The tip of the measurement (:func:`brushmap.forward.contact.contact_law` of the
        scene's ``[contact]``); needed by the contact models, None for the column
        models only.
    """

    time_s: np.ndarray
    travel_m: np.ndarray
    force_N: np.ndarray
    spring_constant_N_per_m: float
    block: np.ndarray
    scored: np.ndarray
    contact: ContactLaw | None = None

    @cached_property
    def contact_grid(self) -> np.ndarray:
        """Sample indices of the Lee-Radok quadrature grid (:func:`model_grid`)."""
        return model_grid(
            self.time_s,
            self.travel_m - self.travel_m[0],
            CONTACT_GRID_TRAVEL_STEPS,
            CONTACT_GRID_GROWTH,
        )

    @property
    def n_blocks(self) -> int:
        return int(self.block[-1]) + 1

    def block_mean(self, values: np.ndarray) -> np.ndarray:
        """Mean of ``values`` (last axis = samples) over each likelihood block."""
        counts = np.bincount(self.block, minlength=self.n_blocks).astype(float)
        values = np.asarray(values, dtype=float)
        if values.ndim == 1:
            return np.bincount(self.block, weights=values, minlength=self.n_blocks) / counts
        starts = np.r_[0, np.flatnonzero(np.diff(self.block)) + 1]
        return np.add.reduceat(values, starts, axis=-1) / counts

    def grid(self, values: np.ndarray) -> np.ndarray:
        """Block means of ``values`` on the scored blocks (the likelihood grid)."""
        return self.block_mean(values)[..., self.scored]

    @property
    def observed(self) -> np.ndarray:
        """Block-averaged measured force on the likelihood grid [N] (the data)."""
        return self.grid(self.force_N)


def loading_history(
    time_s: np.ndarray,
    travel_m: np.ndarray,
    force_N: np.ndarray,
    spring_constant_N_per_m: float,
    max_points: int = MAX_GRID_POINTS,
    scored: np.ndarray | None = None,
    contact: ContactLaw | None = None,
) -> LoadingHistory:
    """Build a :class:`LoadingHistory` with its uniform likelihood grid.

    Samples are grouped into consecutive blocks of (about) equal duration
    ``dt_grid = max(median spacing, duration / max_points)``: within each run of equal
    sample spacing ``dt`` a block holds ``round(dt_grid / dt)`` samples (at least 1).

    Parameters
    ----------
    time_s, travel_m, force_N : ndarray
        Samples from the contact point on (approach then hold) [s], [m], [N].
    spring_constant_N_per_m : float
        Cantilever spring constant [N/m] (> 0; ``inf`` for rigid).
    max_points : int
        Upper bound of the grid size.
    scored : ndarray of bool, optional
        Samples whose blocks enter the likelihood (a block is scored when its first
        sample is); default all.
    contact : ContactLaw, optional
        The tip (a sphere, cone or pyramid) for the contact models.

    Returns
    -------
    LoadingHistory

    Raises
    ------
    ValueError
        If the arrays differ in length, hold fewer than 10 samples, are not finite,
        the time does not increase or the spring constant is not positive.
    """
    t = np.asarray(time_s, dtype=float)
    u = np.asarray(travel_m, dtype=float)
    f = np.asarray(force_N, dtype=float)
    if not (t.shape == u.shape == f.shape) or t.ndim != 1:
        raise ValueError("time_s, travel_m and force_N must be 1-D arrays of equal length")
    if t.size < 10:
        raise ValueError(f"a loading history needs at least 10 samples, got {t.size}")
    if not (np.isfinite(t).all() and np.isfinite(u).all() and np.isfinite(f).all()):
        raise ValueError("the loading history holds non-finite samples")
    dt = np.diff(t)
    if not (dt > 0).all():
        raise ValueError("time_s must increase strictly")
    k = float(spring_constant_N_per_m)
    if not k > 0:
        raise ValueError(f"spring_constant_N_per_m must be > 0, got {k!r}")
    dt_grid = max(float(np.median(dt)), float(t[-1] - t[0]) / max_points)
    dt_all = np.r_[dt[0], dt]
    per_block = np.maximum(np.rint(dt_grid / dt_all), 1.0)
    # a new block starts every per_block samples within each run of equal spacing
    run_start = np.r_[True, ~np.isclose(dt_all[1:], dt_all[:-1], rtol=1e-6, atol=0.0)]
    run_id = np.cumsum(run_start) - 1
    pos = np.arange(t.size) - np.flatnonzero(run_start)[run_id]
    new_block = (pos % per_block.astype(np.int64)) == 0
    block = np.cumsum(new_block) - 1
    first = np.flatnonzero(new_block)
    if scored is None:
        keep = np.ones(first.size, dtype=bool)
    else:
        scored = np.asarray(scored, dtype=bool)
        if scored.shape != t.shape:
            raise ValueError("scored must have one entry per sample")
        keep = scored[first]
    if keep.sum() < 10:
        raise ValueError(f"the likelihood grid needs at least 10 points, got {int(keep.sum())}")
    if contact is not None and not isinstance(contact, ContactLaw):
        raise ValueError(f"contact must be a ContactLaw, got {type(contact).__name__}")
    return LoadingHistory(t - t[0], u, f, k, block.astype(np.int64), keep, contact)


# --------------------------------------------------------------------------- exact forward
def _runs(t: np.ndarray) -> list[tuple[int, int, float]]:
    """``(start, stop, dt)`` of the runs of equal spacing of the intervals ``t[j-1] -> t[j]``."""
    dt = np.diff(t)
    breaks = np.flatnonzero(~np.isclose(dt[1:], dt[:-1], rtol=1e-9, atol=0.0)) + 1
    starts, stops = np.r_[0, breaks], np.r_[breaks, dt.size]
    return [(int(a) + 1, int(b) + 1, float(dt[a])) for a, b in zip(starts, stops, strict=True)]


def _first_order_hold_recursion(
    t: np.ndarray, du: np.ndarray, lam: float, gain: float
) -> np.ndarray:
    """Exact response ``z`` of ``dz/dt = lam z + gain du/dt`` (``z(0) = 0``), ``du/dt``
    constant in each sample interval: ``z_j = e^(lam dt) z_(j-1) + gain du_j (e^(lam dt) - 1)
    / (lam dt)``, run with ``lfilter`` over runs of equal spacing."""
    z = np.zeros(t.size)
    prev = 0.0
    for start, stop, dt in _runs(t):
        x = lam * dt
        a = np.exp(x)
        w = np.expm1(x) / x if x != 0.0 else 1.0
        seg, _ = lfilter([gain * w], [1.0, -a], du[start:stop], zi=np.array([a * prev]))
        z[start:stop] = seg
        prev = float(seg[-1])
    return z


def maxwell_force(
    t: np.ndarray,
    u: np.ndarray,
    k: float,
    k_inf: float,
    k_arms: np.ndarray,
    alpha_arms: np.ndarray,
) -> np.ndarray:
    """Force of a generalised Maxwell solid behind a cantilever, exact per sample.

    ``F = G (x) delta`` with ``G = k_inf + sum k_i exp(-alpha_i t)`` and
    ``delta = u - F / k`` (module docstring); at rest at ``t[0]`` with ``u[0]`` as the
    reference (only increments of ``u`` drive).

    Parameters
    ----------
    t, u : ndarray
        Sample times [s] and height travel [m].
    k : float
        Cantilever spring constant [N/m] (``inf``: rigid).
    k_inf : float
        Relaxed stiffness [N/m].
    k_arms, alpha_arms : ndarray
        Arm stiffnesses [N/m] and rates [1/s].

    Returns
    -------
    ndarray
        Force [N] at the samples.
    """
    ka = np.asarray(k_arms, dtype=float)
    al = np.asarray(alpha_arms, dtype=float)
    big_k = float(ka.sum())
    inv = 0.0 if np.isinf(k) else 1.0 / (k + k_inf + big_k)
    w = 1.0 if np.isinf(k) else k * inv
    a_mat = -(np.eye(ka.size) - np.outer(ka, np.ones(ka.size)) * inv) * al[None, :]
    b_vec = ka * w
    lam, vecs = np.linalg.eig(a_mat)
    du = np.diff(u - u[0], prepend=0.0)
    if np.iscomplexobj(lam) and np.abs(lam.imag).max() > 1e-9 * np.abs(lam.real).max():
        raise ArithmeticError("Maxwell system with complex modes (non-physical parameters)")
    lam, vecs = lam.real, vecs.real
    gains = np.linalg.solve(vecs, b_vec)
    x_sum = np.zeros(t.size)
    col = vecs.sum(axis=0)
    for j in range(ka.size):
        if col[j] * gains[j] != 0.0:
            x_sum += col[j] * _first_order_hold_recursion(t, du, float(lam[j]), float(gains[j]))
    ue = u - u[0]
    if np.isinf(k):
        return k_inf * ue + x_sum
    return k * (k_inf * ue + x_sum) / (k + k_inf)


@numba.njit(cache=True, nogil=True)
def _stage_force(x, u, stage, c1, c2, g_inf, shift):  # pragma: no cover - numba
    if stage == 0:
        return c1 * (g_inf * u + x) / (c1 + g_inf)
    return c2 * (g_inf * (u - stage * shift) + x) / (c2 + g_inf)


@numba.njit(cache=True, nogil=True)
def _consistent(x, u, c1, c2, g_inf, shift, f_c):  # pragma: no cover - numba
    f1 = _stage_force(x, u, 0, c1, c2, g_inf, shift)
    if abs(f1) <= f_c:
        return f1, 0
    s = 1 if f1 > 0 else -1
    return _stage_force(x, u, s, c1, c2, g_inf, shift), s


@numba.njit(cache=True, nogil=True)
def _propagate(x, tau, beta, gain, v):  # pragma: no cover - numba
    """Exact arm force after ``tau`` of ``dx/dt = -beta x + gain v``."""
    e = np.exp(-beta * tau)
    return x * e + gain * v / beta * (1.0 - e)


@numba.njit(cache=True, nogil=True)
def _two_stage_kernel(t, u, k, k1, k2, f_c, g_inf, g1, alpha, out):  # pragma: no cover
    """Exact stepping of cantilever + two-stage brush + SLS (module docstring).

    The sign of dF/dt is ``sign(du/dt - alpha x / g_0)`` in both stages, so a switch
    is a real crossing (no sliding); each crossing inside an interval is located by
    Illinois regula falsi on the closed-form force of the current stage.
    """
    inv_k = 0.0 if k == np.inf else 1.0 / k
    c1 = 1.0 / (inv_k + 1.0 / k1)
    c2 = 1.0 / (inv_k + 1.0 / k2)
    g0 = g_inf + g1
    shift = f_c * (1.0 / k1 - 1.0 / k2)
    beta = np.empty(2)
    gain = np.empty(2)
    for i, c in enumerate((c1, c2)):
        beta[i] = alpha * (c + g_inf) / (c + g0)
        gain[i] = g1 * c / (c + g0)
    x = 0.0
    u0 = u[0]
    f, stage = _consistent(x, 0.0, c1, c2, g_inf, shift, f_c)
    out[0] = f
    for j in range(1, t.size):
        dt = t[j] - t[j - 1]
        v = (u[j] - u[j - 1]) / dt
        ua = u[j - 1] - u0
        remaining = dt
        for _ in range(8):  # crossings per interval (a force extremum allows two)
            ib = 0 if stage == 0 else 1
            x_end = _propagate(x, remaining, beta[ib], gain[ib], v)
            u_end = ua + v * remaining
            f_end, s_end = _consistent(x_end, u_end, c1, c2, g_inf, shift, f_c)
            if s_end == stage:
                break
            target = f_c * (stage if stage != 0 else s_end)
            a, b = 0.0, remaining
            fa = _stage_force(x, ua, stage, c1, c2, g_inf, shift) - target
            fb = _stage_force(x_end, u_end, stage, c1, c2, g_inf, shift) - target
            if fa == 0.0 or (fa > 0) == (fb > 0):  # touches the boundary at the start
                tau = 0.0
            else:
                side = 0
                tau = b
                for _ in range(100):
                    tau = (a * fb - b * fa) / (fb - fa)
                    xm = _propagate(x, tau, beta[ib], gain[ib], v)
                    fm = _stage_force(xm, ua + v * tau, stage, c1, c2, g_inf, shift) - target
                    if (fm > 0) == (fb > 0):
                        b, fb = tau, fm
                        if side == -1:
                            fa *= 0.5
                        side = -1
                    else:
                        a, fa = tau, fm
                        if side == 1:
                            fb *= 0.5
                        side = 1
                    if b - a <= 1e-14 * dt or fm == 0.0:
                        break
            x = _propagate(x, tau, beta[ib], gain[ib], v)
            ua = ua + v * tau
            remaining -= tau
            stage = (1 if target > 0 else -1) if stage == 0 else 0
        ib = 0 if stage == 0 else 1
        x = _propagate(x, remaining, beta[ib], gain[ib], v)
        ua = ua + v * remaining
        f, stage = _consistent(x, ua, c1, c2, g_inf, shift, f_c)
        out[j] = f
    return out


def two_stage_force(
    t: np.ndarray,
    u: np.ndarray,
    k: float,
    brush_k1: float,
    brush_k2: float,
    critical_force: float,
    g_inf: float,
    g_1: float,
    alpha: float,
) -> np.ndarray:
    """Force of cantilever + two-stage brush (Eq. 1) + SLS (Eqs. 2-3), exact per sample.

    Parameters
    ----------
    t, u : ndarray
        Sample times [s] and height travel [m] (increments drive; at rest at ``t[0]``).
    k : float
        Cantilever spring constant [N/m] (``inf``: rigid).
    brush_k1, brush_k2 : float
        Brush stiffness in stage 1 and tangent stiffness in stage 2 [N/m].
    critical_force : float
        Brush force ``F_c`` at which stage 2 begins (``|F| > F_c``, symmetric) [N];
        ``inf``: single stage.
    g_inf, g_1, alpha : float
        Intracellular SLS ``g_inf + g_1 exp(-alpha t)`` [N/m], [N/m], [1/s].

    Returns
    -------
    ndarray
        Force [N].
    """
    t = np.ascontiguousarray(t, dtype=float)
    u = np.ascontiguousarray(u, dtype=float)
    out = np.empty(t.size)
    return _two_stage_kernel(
        t,
        u,
        float(k),
        float(brush_k1),
        float(brush_k2),
        float(critical_force),
        float(g_inf),
        float(g_1),
        float(alpha),
        out,
    )


def stage_relaxation(brush_k: float, g_inf: float, g_1: float, alpha: float):
    """Eq. 10 for one brush stage in stiffness units: ``(e0i, e1i, alphai)``.

    A spring ``K`` in series with the SLS ``g_inf + g_1 exp(-alpha t)`` relaxes as
    ``e0i + e1i exp(-alphai t)`` with ``e0i = K g_inf / (K + g_inf)``,
    ``e0i + e1i = K g_0 / (K + g_0)``, ``alphai = alpha (K + g_inf) / (K + g_0)``
    (``g_0 = g_inf + g_1``; :func:`brushmap.forward.cell.operators` in moduli).
    """
    g0 = g_inf + g_1
    e0 = brush_k * g_inf / (brush_k + g_inf)
    return e0, brush_k * g0 / (brush_k + g0) - e0, alpha * (brush_k + g_inf) / (brush_k + g0)


# --------------------------------------------------------------------------- models
@dataclass(frozen=True, kw_only=True)
class RelaxationModel(Law):
    """A declarative relaxation model (RHEOS style): a :class:`brushmap.forward.laws.Law`
    of family ``column`` or ``contact`` that a loading history can be fitted with.

    Attributes
    ----------
    name : str
        Identifier (the ``relax_best_model`` value).
    family : str
        ``"column"`` (the paper's linear contact, N/m) or ``"contact"`` (Lee-Radok, Pa).
    parameters : tuple of Parameter
        Natural parameters, in the order of the parameter vectors.
    relaxation : callable
        ``relaxation(t_s, p) -> G(t)`` [N/m] (the two-stage brush: stage 1, Eq. 10).
    response : callable
        ``response(history, p) -> F`` [N] at every sample (exact, cantilever included).
    to_natural, to_free : callable
        Map unconstrained vectors ``theta`` to natural ``p`` and back, given the
        data scales ``(stiffness [N/m], rate [1/s], force [N])``.
    info : str
        What the model is, with the paper's equations.
    """

    response: Callable[[LoadingHistory, np.ndarray], np.ndarray]
    to_natural: Callable[[np.ndarray, tuple[float, float, float]], np.ndarray]
    to_free: Callable[[np.ndarray, tuple[float, float, float]], np.ndarray]


def _sls_response(h: LoadingHistory, p: np.ndarray) -> np.ndarray:
    return maxwell_force(h.time_s, h.travel_m, h.spring_constant_N_per_m, p[0], p[1:2], p[2:3])


def _two_times_response(h: LoadingHistory, p: np.ndarray) -> np.ndarray:
    return maxwell_force(
        h.time_s, h.travel_m, h.spring_constant_N_per_m, p[0], p[[1, 3]], p[[2, 4]]
    )


def _brush_response(h: LoadingHistory, p: np.ndarray) -> np.ndarray:
    return two_stage_force(h.time_s, h.travel_m, h.spring_constant_N_per_m, *p)


def _log_natural(theta, scales, kinds):
    return np.array([np.exp(th) * scales[kd] for th, kd in zip(theta, kinds, strict=True)])


def _log_free(p, scales, kinds):
    return np.array([np.log(v / scales[kd]) for v, kd in zip(p, kinds, strict=True)])


_STIFF, _RATE, _FORCE = 0, 1, 2
_SLS_KINDS = (_STIFF, _STIFF, _RATE)
_TWO_KINDS = (_STIFF, _STIFF, _RATE, _STIFF, _RATE)


def _two_natural(theta, scales):
    # alpha_1 = alpha_2 (1 + e^theta_2) > alpha_2: arm 1 is the fast arm
    k_inf, k1, k2 = (np.exp(theta[i]) * scales[_STIFF] for i in (0, 1, 3))
    a2 = np.exp(theta[4]) * scales[_RATE]
    return np.array([k_inf, k1, a2 * (1.0 + np.exp(theta[2])), k2, a2])


def _two_free(p, scales):
    return np.array(
        [
            np.log(p[0] / scales[_STIFF]),
            np.log(p[1] / scales[_STIFF]),
            np.log(p[2] / p[4] - 1.0),
            np.log(p[3] / scales[_STIFF]),
            np.log(p[4] / scales[_RATE]),
        ]
    )


def _brush_natural(theta, scales):
    # (K1, K2 = K1 (1 + e^theta), F_c, g_inf, g_1, alpha)
    k1 = np.exp(theta[0]) * scales[_STIFF]
    return np.array(
        [
            k1,
            k1 * (1.0 + np.exp(theta[1])),
            np.exp(theta[2]) * scales[_FORCE],
            np.exp(theta[3]) * scales[_STIFF],
            np.exp(theta[4]) * scales[_STIFF],
            np.exp(theta[5]) * scales[_RATE],
        ]
    )


def _brush_free(p, scales):
    return np.array(
        [
            np.log(p[0] / scales[_STIFF]),
            np.log(p[1] / p[0] - 1.0),
            np.log(p[2] / scales[_FORCE]),
            np.log(p[3] / scales[_STIFF]),
            np.log(p[4] / scales[_STIFF]),
            np.log(p[5] / scales[_RATE]),
        ]
    )


def _brush_relaxation(t, p):
    e0, e1, a = stage_relaxation(p[0], p[3], p[4], p[5])
    return e0 + e1 * np.exp(-a * np.asarray(t, dtype=float))


SLS = RelaxationModel(
    name="sls",
    family="column",
    parameters=(
        Parameter("k_inf_N_per_m", "N/m", "relaxed contact stiffness k_inf (e0 of Eq. 3)"),
        Parameter("k_1_N_per_m", "N/m", "relaxing stiffness k_0 - k_inf (e1 of Eq. 3)"),
        Parameter("alpha_per_s", "1/s", "relaxation rate alpha (Eq. 3)"),
    ),
    relaxation=lambda t, p: p[0] + p[1] * np.exp(-p[2] * np.asarray(t, dtype=float)),
    response=_sls_response,
    to_natural=lambda th, sc: _log_natural(th, sc, _SLS_KINDS),
    to_free=lambda p, sc: _log_free(p, sc, _SLS_KINDS),
    info=(
        "Standard linear solid (Eqs. 2-3) in contact-stiffness units, "
        "G(t) = k_inf + (k_0 - k_inf) exp(-alpha t); behind the cantilever the hold "
        "relaxes at beta = alpha (k + k_inf) / (k + k_0) (Eq. 18)."
    ),
)

TWO_RELAXATION_TIMES = RelaxationModel(
    name="two_relaxation_times",
    family="column",
    parameters=(
        Parameter("k_inf_N_per_m", "N/m", "relaxed stiffness"),
        Parameter("k_1_N_per_m", "N/m", "stiffness of the fast arm"),
        Parameter("alpha_1_per_s", "1/s", "rate of the fast arm (> alpha_2)"),
        Parameter("k_2_N_per_m", "N/m", "stiffness of the slow arm"),
        Parameter("alpha_2_per_s", "1/s", "rate of the slow arm"),
    ),
    relaxation=lambda t, p: (
        p[0]
        + p[1] * np.exp(-p[2] * np.asarray(t, dtype=float))
        + p[3] * np.exp(-p[4] * np.asarray(t, dtype=float))
    ),
    response=_two_times_response,
    to_natural=_two_natural,
    to_free=_two_free,
    info=(
        "Generalised Maxwell solid with two arms (Eq. 3 with a second exponential), "
        "G(t) = k_inf + k_1 exp(-alpha_1 t) + k_2 exp(-alpha_2 t)."
    ),
)

TWO_STAGE_BRUSH = RelaxationModel(
    name="two_stage_brush",
    family="column",
    parameters=(
        Parameter("brush_k1_N_per_m", "N/m", "brush stiffness, stage 1 (Eq. 1, C k_b1 scaled)"),
        Parameter("brush_k2_N_per_m", "N/m", "brush tangent stiffness, stage 2 (> stage 1)"),
        Parameter("critical_force_N", "N", "brush force where stage 2 begins (from the start)"),
        Parameter("g_inf_N_per_m", "N/m", "intracellular SLS relaxed stiffness (e0, Eq. 3)"),
        Parameter("g_1_N_per_m", "N/m", "intracellular SLS relaxing stiffness (e1, Eq. 3)"),
        Parameter("alpha_per_s", "1/s", "intracellular SLS rate (alpha, Eq. 3)"),
    ),
    relaxation=_brush_relaxation,
    response=_brush_response,
    to_natural=_brush_natural,
    to_free=_brush_free,
    info=(
        "Piecewise-linear brush (Eq. 1; continuous at the critical force, symmetric in "
        "tension/compression) in series with the intracellular SLS (Eqs. 2-3); per stage "
        "the cell relaxes with Eq. 10 (stage 2 with the continuity shift). A single stage "
        "is an SLS (Eq. 10), so the model only counts where both stages occur."
    ),
)

#: The column models (the paper's contact), in order of increasing number of parameters.
COLUMN_MODELS = ("sls", "two_relaxation_times", "two_stage_brush")
#: The contact (Lee-Radok/Ting) models of a real tip (MODEL.md §10, §12).
CONTACT_MODELS = ("ting_sls", "ting_power_law", "ting_two_times", "ting_two_stage_brush")
#: Models that carry a brush (``relax_best_model`` names one only when it beats every
#: model without a brush by :data:`BIC_MARGIN`).
BRUSH_MODELS = ("two_stage_brush", "ting_two_stage_brush")
#: The column models, in order of increasing number of parameters: the comparison of a
#: curve whose tip is not known (``relax_bic_<name>`` of every measured map).
for _m in (SLS, TWO_RELAXATION_TIMES, TWO_STAGE_BRUSH):
    laws.register(_m)
MODELS: dict[str, RelaxationModel] = laws.laws("column")
#: Every relaxation model, from the one registry of laws: the column models, then the
#: contact models (registered below their entries).
ALL_MODELS: dict[str, RelaxationModel] = dict(MODELS)


def simulate(model: str | RelaxationModel, history: LoadingHistory, params) -> np.ndarray:
    """Force [N] of ``model`` with natural ``params`` (sequence or mapping) on ``history``."""
    m = ALL_MODELS[model] if isinstance(model, str) else model
    if isinstance(params, Mapping):
        params = [params[n] for n in m.parameter_names]
    return m.response(history, np.asarray(params, dtype=float))


# --------------------------------------------------------------------------- likelihood
def _loglik(r: np.ndarray, sigma) -> np.ndarray:
    """Gaussian log-likelihood terms of residuals ``r`` (..., n) with sd ``sigma`` (...)."""
    sigma = np.asarray(sigma, dtype=float)[..., None]
    return -0.5 * np.log(2.0 * np.pi) - np.log(sigma) - 0.5 * (r / sigma) ** 2


def autocorrelation_time(residual: np.ndarray) -> float:
    """Integrated autocorrelation time ``n / ESS`` of a residual series, in samples (>= 1).

    ESS by :func:`arviz.ess` (``method="mean"``; Geyer's initial monotone sequence),
    the residual taken as one chain.
    """
    import arviz as az

    r = np.asarray(residual, dtype=float)
    if r.size < 4 or float(np.std(r)) == 0.0:
        return 1.0
    ess = float(az.ess(r[None, :], method="mean"))
    if not np.isfinite(ess) or ess <= 0:
        return float(r.size)
    return float(np.clip(r.size / ess, 1.0, r.size))


@dataclass(frozen=True)
class ModelFit:
    """Least-squares fit and BIC of one model on one curve.

    Attributes
    ----------
    model : str
        Model name.
    params : dict
        Natural parameters at the maximum likelihood (least squares).
    n_parameters : int
        Parameters that count (3 for a two-stage brush that is an SLS).
    sigma_N : float
        Residual sd [N] (maximum likelihood).
    tau : float
        Autocorrelation time [grid points] the likelihood is thinned by.
    n_effective : float
        ``n / tau``, the number of independent samples the score counts.
    loglik : float
        Maximum log-likelihood of the thinned curve, ``sum_i l_i / tau`` [nats].
    bic : float
        ``-2 loglik + (n_parameters + 1) log(n_effective)`` (the 1 is ``sigma``).
    r2 : float
        Coefficient of determination of the grid force.
    engaged : bool
        Both brush stages occur (always True for the other models).
    fitted : ndarray
        Model force on the likelihood grid [N].
    converged : bool
        The optimiser reported success and everything is finite.
    theta, jac : ndarray
        Unconstrained optimum and the Jacobian of the grid force there [N] (for
        :func:`psis_loo`).
    receding : bool
        A contact model's contact receded somewhere (Lee-Radok not valid there).
    """

    model: str
    params: dict[str, float]
    n_parameters: int
    sigma_N: float
    tau: float
    n_effective: float
    loglik: float
    bic: float
    r2: float
    engaged: bool
    fitted: np.ndarray = field(repr=False)
    converged: bool
    theta: np.ndarray = field(repr=False)
    jac: np.ndarray = field(repr=False)
    receding: bool = False


def _scales(h: LoadingHistory) -> tuple[float, float, float]:
    """Data scales (stiffness [N/m], rate [1/s], force [N]) for guesses and the prior."""
    f_max = float(np.max(np.abs(h.force_N))) or 1e-12
    u_max = float(np.max(np.abs(h.travel_m - h.travel_m[0]))) or 1e-9
    return f_max / u_max, 1.0 / float(h.time_s[-1]), f_max


def _exp_conv(t: np.ndarray, x: np.ndarray, rate: float) -> np.ndarray:
    """``int exp(-rate (t - s)) dx(s)`` for piecewise-linear ``x`` (exact recursion)."""
    return _first_order_hold_recursion(t, np.diff(x - x[0], prepend=0.0), -rate, 1.0)


def _varpro_starts(h: LoadingHistory, n_arms: int, n_grid: int = 13) -> list[np.ndarray]:
    """Starting points of the Maxwell models: rates on a log grid, stiffnesses by NNLS.

    Uses the measured indentation ``delta = u - F/k`` as the input, which makes the
    force linear in the stiffnesses for fixed rates (the fit proper then solves the
    coupled cantilever recursion). Returns the three best grid points.
    """
    k = h.spring_constant_N_per_m
    delta = h.travel_m - h.travel_m[0]
    if np.isfinite(k):
        delta = delta - (h.force_N - h.force_N[0]) / k
    y = h.observed
    t_end = float(h.time_s[-1])
    dt = float(np.median(np.diff(h.time_s)))
    rates = np.geomspace(0.3 / t_end, 0.3 / dt, n_grid)
    cols = {r: h.grid(_exp_conv(h.time_s, delta, r)) for r in rates}
    base = h.grid(delta)
    combos = (
        [(r,) for r in rates]
        if n_arms == 1
        else [(r1, r2) for i, r1 in enumerate(rates) for r2 in rates[:i]]
    )
    ranked = []
    for combo in combos:
        design = np.column_stack([base, *(cols[r] for r in combo)])
        norm = np.max(np.abs(design), axis=0)
        norm[norm == 0] = 1.0
        coef, rnorm = nnls(design / norm, y)
        ranked.append((rnorm, np.r_[coef / norm, combo]))
    ranked.sort(key=lambda item: item[0])
    out = []
    for _, c in ranked[:3]:
        ks = np.maximum(c[: n_arms + 1], 1e-6 * max(float(c[: n_arms + 1].max()), 1e-12))
        if n_arms == 1:
            out.append(np.array([ks[0], ks[1], c[2]]))
        else:
            out.append(np.array([ks[0], ks[1], c[3], ks[2], c[4]]))
    return out


def _brush_starts(sls_p: np.ndarray, f_peak: float) -> list[np.ndarray]:
    """Two-stage starts: stage 1 reproduces the SLS fit, stage 2 (4x harder brush)
    engages at half and at 80 % of the peak force."""
    k_inf, k_1, alpha = sls_p
    k_0 = k_inf + k_1
    out = []
    for ratio in (2.0, 6.0):
        kb1 = ratio * k_0
        g_inf = kb1 * k_inf / (kb1 - k_inf)
        g_0 = kb1 * k_0 / (kb1 - k_0)
        a = alpha * (kb1 + g_0) / (kb1 + g_inf)
        for frac in (0.5, 0.8):
            out.append(np.array([kb1, 4.0 * kb1, frac * f_peak, g_inf, g_0 - g_inf, a]))
    return out


#: Bound of every unconstrained coordinate (natural log of a value over its data scale).
_THETA_BOUND = 25.0


def _default_starts(m: RelaxationModel, h: LoadingHistory, sls: ModelFit | None = None):
    if m.name == "sls":
        return _varpro_starts(h, 1)
    if m.name == "two_relaxation_times":
        return _varpro_starts(h, 2)
    if sls is None:
        sls = fit_model(SLS, h)
    p_sls = np.array([sls.params[nm] for nm in SLS.parameter_names])
    return _brush_starts(p_sls, float(np.max(np.abs(h.observed))))


def _least_squares(m: RelaxationModel, h: LoadingHistory, starts):
    """White-noise maximum likelihood from several starts (MINPACK Levenberg-Marquardt)."""
    y = h.observed
    scales = _scales(h)
    f_unit = scales[2]

    def residual(theta: np.ndarray) -> np.ndarray:
        th = np.clip(theta, -_THETA_BOUND, _THETA_BOUND)
        with np.errstate(all="ignore"):
            r = (y - h.grid(m.response(h, m.to_natural(th, scales)))) / f_unit
        # in units of the force scale: least_squares' tolerances are absolute
        return np.where(np.isfinite(r), r, 1e3)

    best = None
    for p0 in starts:
        th0 = np.clip(m.to_free(np.asarray(p0, dtype=float), scales), -20.0, 20.0)
        res = least_squares(residual, th0, method="lm", max_nfev=100 * (th0.size + 1))
        if best is None or res.cost < best.cost:
            best = res
    if best is None:
        raise ValueError("no starting point")
    theta = np.clip(best.x, -_THETA_BOUND, _THETA_BOUND)
    return theta, -best.jac * f_unit, best.status > 0


def fit_model(
    model: str | RelaxationModel,
    history: LoadingHistory,
    *,
    starts: list[np.ndarray] | None = None,
    tau: float | None = None,
) -> ModelFit:
    """Least-squares fit and thinned BIC of one model (module docstring).

    Parameters
    ----------
    model : str or RelaxationModel
        One of :data:`ALL_MODELS`.
    history : LoadingHistory
        The loading history.
    starts : list of ndarray, optional
        Natural-parameter starting points (default: data-driven, see the module).
    tau : float, optional
        Autocorrelation time [grid points] to thin by (default: that of this fit's
        residuals).

    Returns
    -------
    ModelFit
        For a ``two_stage_brush`` fit that does not use both stages ``engaged`` is
        False and ``n_parameters`` 3.
    """
    m = ALL_MODELS[model] if isinstance(model, str) else model
    h = history
    if m.name in CONTACT_MODELS:
        fit = _fit_contact(m, [h], None if starts is None else [list(starts)])[0]
        return fit if tau is None else _with_tau(fit, h, tau)
    theta, jac, ok = _least_squares(m, h, starts if starts is not None else _default_starts(m, h))
    p_hat = m.to_natural(theta, _scales(h))
    y = h.observed
    n = y.size
    fitted = h.grid(m.response(h, p_hat))
    r = y - fitted
    sigma = float(np.sqrt(np.mean(r**2)))
    t = autocorrelation_time(r) if tau is None else float(tau)
    engaged = True
    if m.name == "two_stage_brush":
        in2 = np.abs(h.block_mean(m.response(h, p_hat))) > p_hat[2]
        engaged = min(int(in2.sum()), int((~in2).sum())) >= MIN_STAGE_SAMPLES
    n_count = m.n_parameters if engaged else SLS.n_parameters
    loglik = float(_loglik(r, sigma).sum()) / t if sigma > 0 else float("nan")
    n_eff = n / t
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    return ModelFit(
        model=m.name,
        params=dict(zip(m.parameter_names, map(float, p_hat), strict=True)),
        n_parameters=n_count,
        sigma_N=sigma,
        tau=t,
        n_effective=n_eff,
        loglik=loglik,
        bic=float(-2.0 * loglik + (n_count + 1) * np.log(n_eff)),
        r2=1.0 - float(np.sum(r**2)) / ss_tot if ss_tot > 0 else float("nan"),
        engaged=engaged,
        fitted=fitted,
        converged=bool(ok) and bool(np.isfinite([loglik, *p_hat]).all()) and sigma > 0,
        theta=theta,
        jac=jac,
    )


def _with_tau(
    fit: ModelFit, h: LoadingHistory, tau: float, observed: np.ndarray | None = None
) -> ModelFit:
    """The same fit scored on another thinning ``tau`` (``observed``: the data on the
    grid, default the force)."""
    r = (h.observed if observed is None else observed) - fit.fitted
    loglik = float(_loglik(r, fit.sigma_N).sum()) / tau
    n_eff = r.size / tau
    bic = -2.0 * loglik + (fit.n_parameters + 1) * np.log(n_eff)
    return replace(fit, tau=float(tau), n_effective=n_eff, loglik=loglik, bic=float(bic))


# --------------------------------------------------------------------------- contact models
# Lee-Radok / Ting models of a real tip (MODEL.md §10, §12; module docstring, "Contact
# models"). Their forward response is the product-integration solver of
# brushmap.forward.lee_radok_quadrature on a model grid (a subset of the samples),
# linearly interpolated to every sample; their fits are a Levenberg-Marquardt run
# vectorised over curves and starting points (one batched forward solve per
# evaluation).

_MOD, _LEN, _PRESS, _FRAC = 3, 4, 5, 6


def _contact_scales(h: LoadingHistory) -> tuple[float, ...]:
    """(stiffness, rate, force, modulus [Pa], length [m], pressure [Pa]) scales."""
    law = _require_contact(h)
    st, rate, f = _scales(h)
    u_max = float(np.max(np.abs(h.travel_m - h.travel_m[0]))) or 1e-9
    e = f / (law.prefactor * u_max**law.exponent)
    area = law.area_coeff * u_max**law.area_exponent
    return st, rate, f, e, u_max, f / area, 1.0


def _require_contact(h: LoadingHistory):
    law = h.contact
    if law is None or law.is_column:
        raise ValueError(
            "the Lee-Radok/Ting models need the tip of the measurement: build the loading "
            "history with contact = the scene's [contact] law (sphere, cone or pyramid)"
        )
    return law


def _to_samples(values: np.ndarray, t: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Rows of grid values (n, M) at every sample time (linear in time)."""
    tg = t[idx]
    pos = np.clip(np.searchsorted(tg, t, side="right") - 1, 0, tg.size - 2)
    w = (t - tg[pos]) / (tg[pos + 1] - tg[pos])
    return values[:, pos] * (1.0 - w) + values[:, pos + 1] * w


def _contact_forward(name: str, t, u, k, law, P: np.ndarray):
    """Batched Lee-Radok force of a contact model on a grid: rows of ``P`` (n, p)."""
    n = P.shape[0]
    if name == "ting_two_stage_brush":
        return lee_radok_brush_force(
            t,
            u,
            law.prefactor,
            law.exponent,
            law.area_coeff,
            law.area_exponent,
            k,
            P[:, 6],
            P[:, 0],
            P[:, 1],
            P[:, 2],
            P[:, 3],
            P[:, 4],
            P[:, 5],
        )
    if name == "ting_sls":
        ker = RelaxationKernel.make(n, P[:, 0], P[:, 1:2], P[:, 2:3])
        dp = P[:, 3]
    elif name == "ting_two_times":
        ker = RelaxationKernel.make(n, P[:, 0], P[:, [1, 3]], P[:, [2, 4]])
        dp = P[:, 5]
    elif name == "ting_power_law":
        ker = RelaxationKernel.make(
            n,
            power_law_modulus_Pa=P[:, 0],
            power_law_exponent=P[:, 1],
            newtonian_viscosity_Pa_s=P[:, 2],
        )
        dp = P[:, 3]
    else:  # pragma: no cover - registry guards
        raise ValueError(f"unknown contact model {name!r}")
    return lee_radok_force(t, u, ker, law.prefactor, law.exponent, k, dp)


def _group_grid(histories: list[LoadingHistory]) -> np.ndarray:
    """The quadrature grid of histories with equal sample times: the union of theirs."""
    idx = histories[0].contact_grid
    for h in histories[1:]:
        if h.time_s.shape != histories[0].time_s.shape or not np.array_equal(
            h.time_s, histories[0].time_s
        ):
            raise ValueError("histories fitted together must share their sample times")
        idx = np.union1d(idx, h.contact_grid)
    return idx


def _contact_rows(name: str, histories: list[LoadingHistory], P: np.ndarray, rows: np.ndarray):
    """Force at every sample for parameter rows ``P`` (n, p), row i on history rows[i].

    All histories share their sample times (the caller groups them). Returns the
    forces (n, N) and the forward result on the model grid.
    """
    h0 = histories[0]
    idx = _group_grid(histories)
    t = h0.time_s
    u = np.stack([histories[r].travel_m[idx] - histories[r].travel_m[0] for r in rows])
    k = np.array([histories[r].spring_constant_N_per_m for r in rows])
    res = _contact_forward(name, t[idx], u, k, _require_contact(h0), P)
    return _to_samples(res.force_N, t, idx), res, idx


def _contact_response(name: str):
    def response(h: LoadingHistory, p: np.ndarray) -> np.ndarray:
        f, _, _ = _contact_rows(
            name, [h], np.atleast_2d(np.asarray(p, dtype=float)), np.zeros(1, int)
        )
        return f[0]

    return response


def _logit(x):
    return np.log(x / (1.0 - x))


def _expit(x):
    return 1.0 / (1.0 + np.exp(-x))


def _kinds_natural(kinds):
    def to_natural(theta, sc):
        th = np.asarray(theta, dtype=float)
        out = np.empty_like(th)
        for i, kd in enumerate(kinds):
            if kd in (_FRAC, _LEN):  # a share of (0, 1), of the travel for the offset
                out[..., i] = _expit(th[..., i]) * (sc[_LEN] if kd == _LEN else 1.0)
            else:
                out[..., i] = np.exp(th[..., i]) * sc[kd]
        return out

    def to_free(p, sc):
        p = np.asarray(p, dtype=float)
        out = np.empty_like(p)
        for i, kd in enumerate(kinds):
            if kd in (_FRAC, _LEN):
                out[..., i] = _logit(p[..., i] / (sc[_LEN] if kd == _LEN else 1.0))
            else:
                out[..., i] = np.log(p[..., i] / sc[kd])
        return out

    return to_natural, to_free


def _ordered_ratio(base, hi: int, lo: int):
    """Reparametrise ``p[hi] = p[lo] (1 + e^theta_hi)`` so that p[hi] > p[lo] always."""
    nat, free = base

    def to_natural(theta, sc):
        th = np.asarray(theta, dtype=float)
        p = nat(th, sc)
        p[..., hi] = p[..., lo] * (1.0 + np.exp(th[..., hi]))
        return p

    def to_free(p, sc):
        p = np.asarray(p, dtype=float)
        th = free(p, sc)
        th[..., hi] = np.log(p[..., hi] / p[..., lo] - 1.0)
        return th

    return to_natural, to_free


def _two_rates_natural(base):
    """Two-times contact model: alpha_1 = alpha_2 (1 + e^theta_2) (arm 1 the fast one)."""
    return _ordered_ratio(base, 2, 4)


def _brush_pressure_natural(base):
    """Contact brush: K2 = K1 (1 + e^theta_1) (stage 2 the harder one)."""
    return _ordered_ratio(base, 1, 0)


def _kernel_relaxation(name):
    def relaxation(t, p):
        p = np.asarray(p, dtype=float)
        if name == "ting_sls":
            ker = RelaxationKernel.make(1, p[0], p[1:2], p[2:3])
        elif name == "ting_two_times":
            ker = RelaxationKernel.make(1, p[0], p[[1, 3]], p[[2, 4]])
        elif name == "ting_power_law":
            ker = RelaxationKernel.make(1, power_law_modulus_Pa=p[0], power_law_exponent=p[1])
        else:
            e0, e1, a = stage_relaxation(p[0], p[3], p[4], p[5])
            ker = RelaxationKernel.make(1, e0, [e1], [a])
        return ker.modulus_Pa(np.asarray(t, dtype=float)[None, ...])[0]

    return relaxation


_OFFSET = Parameter(
    "contact_offset_m",
    "m",
    "indentation at the first sample (relaxed preload), in (0, travel range)",
)
TING_SLS = RelaxationModel(
    name="ting_sls",
    family="contact",
    parameters=(
        Parameter("e_inf_Pa", "Pa", "relaxed Young's modulus e0 (Eq. 3)"),
        Parameter("e_1_Pa", "Pa", "relaxing Young's modulus e1 (Eq. 3)"),
        Parameter("alpha_per_s", "1/s", "relaxation rate alpha (Eq. 3)"),
        _OFFSET,
    ),
    relaxation=_kernel_relaxation("ting_sls"),
    response=_contact_response("ting_sls"),
    to_natural=_kinds_natural((_MOD, _MOD, _RATE, _LEN))[0],
    to_free=_kinds_natural((_MOD, _MOD, _RATE, _LEN))[1],
    info=(
        "SLS (Eq. 3) under the scene's tip by Lee-Radok, F = c int E(t - s) d[delta^n], "
        "cantilever in series, free contact offset (MODEL.md §10)."
    ),
)
TING_TWO_TIMES = RelaxationModel(
    name="ting_two_times",
    family="contact",
    parameters=(
        Parameter("e_inf_Pa", "Pa", "relaxed Young's modulus"),
        Parameter("e_1_Pa", "Pa", "modulus of the fast arm"),
        Parameter("alpha_1_per_s", "1/s", "rate of the fast arm (> alpha_2)"),
        Parameter("e_2_Pa", "Pa", "modulus of the slow arm"),
        Parameter("alpha_2_per_s", "1/s", "rate of the slow arm"),
        _OFFSET,
    ),
    relaxation=_kernel_relaxation("ting_two_times"),
    response=_contact_response("ting_two_times"),
    to_natural=_two_rates_natural(_kinds_natural((_MOD, _MOD, _RATE, _MOD, _RATE, _LEN)))[0],
    to_free=_two_rates_natural(_kinds_natural((_MOD, _MOD, _RATE, _MOD, _RATE, _LEN)))[1],
    info="Generalised Maxwell solid with two arms under the scene's tip by Lee-Radok.",
)
TING_POWER_LAW = RelaxationModel(
    name="ting_power_law",
    family="contact",
    parameters=(
        Parameter("power_law_modulus_Pa", "Pa", "E0, relaxation modulus at 1 s (MODEL.md §12)"),
        Parameter("power_law_exponent", "1", "beta in (0, 1)", bounds=(0.0, 1.0)),
        Parameter("newtonian_viscosity_Pa_s", "Pa s", "Newtonian term mu (structural damping)"),
        _OFFSET,
    ),
    relaxation=_kernel_relaxation("ting_power_law"),
    response=_contact_response("ting_power_law"),
    to_natural=_kinds_natural((_MOD, _FRAC, _MOD, _LEN))[0],
    to_free=_kinds_natural((_MOD, _FRAC, _MOD, _LEN))[1],
    info=(
        "Power law E(t) = E0 (t/1 s)^-beta plus a Newtonian term mu (MODEL.md §12) under "
        "the scene's tip: the Lee-Radok quadrature (no ODE form)."
    ),
)
TING_TWO_STAGE_BRUSH = RelaxationModel(
    name="ting_two_stage_brush",
    family="contact",
    parameters=(
        Parameter("brush_k1_Pa", "Pa", "brush modulus in Lee-Radok units, stage 1 (Eq. 1)"),
        Parameter("brush_k2_Pa", "Pa", "brush tangent modulus, stage 2 (> stage 1)"),
        Parameter("critical_pressure_Pa", "Pa", "mean contact pressure where stage 2 begins"),
        Parameter("g_inf_Pa", "Pa", "intracellular SLS relaxed modulus (e0, Eq. 3)"),
        Parameter("g_1_Pa", "Pa", "intracellular SLS relaxing modulus (e1, Eq. 3)"),
        Parameter("alpha_per_s", "1/s", "intracellular SLS rate (alpha, Eq. 3)"),
        _OFFSET,
    ),
    relaxation=_kernel_relaxation("ting_two_stage_brush"),
    response=_contact_response("ting_two_stage_brush"),
    to_natural=_brush_pressure_natural(
        _kinds_natural((_MOD, _MOD, _PRESS, _MOD, _MOD, _RATE, _LEN))
    )[0],
    to_free=_brush_pressure_natural(_kinds_natural((_MOD, _MOD, _PRESS, _MOD, _MOD, _RATE, _LEN)))[
        1
    ],
    info=(
        "Two-stage brush (Eq. 1) in series with the SLS (Eq. 8 in Lee-Radok variables), "
        "stage by the mean contact pressure F/A(delta) (MODEL.md §10); counts only where "
        "both stages occur."
    ),
)

for _m in (TING_SLS, TING_POWER_LAW, TING_TWO_TIMES, TING_TWO_STAGE_BRUSH):
    laws.register(_m)
ALL_MODELS.update(laws.laws("contact"))


def _measured_indentation(h: LoadingHistory, offset: float) -> np.ndarray:
    """delta = delta_p + u - F/k from the measured force (the starts' linear input)."""
    d = offset + h.travel_m - h.travel_m[0]
    if np.isfinite(h.spring_constant_N_per_m):
        d = d - (h.force_N - h.force_N[0]) / h.spring_constant_N_per_m
    return d


def _kernel_columns(h: LoadingHistory, offsets, kernels: list[dict]) -> np.ndarray:
    """Grid force of unit kernels on the measured indentation, shape (n_off, n_ker, n_grid).

    Each kernel is the keyword set of :meth:`RelaxationKernel.make` for one unit term;
    the lever is rigid because the indentation is the measured one (varpro starts).
    """
    law = _require_contact(h)
    t = h.time_s
    idx = h.contact_grid
    n_off, n_ker = len(offsets), len(kernels)
    travel = np.stack([_measured_indentation(h, o)[idx] - o for o in offsets])  # (n_off, M)
    rows_u = np.repeat(travel, n_ker, axis=0)
    rows_dp = np.repeat(np.asarray(offsets, dtype=float), n_ker)
    keys = (
        "relaxed_Pa",
        "arm_moduli_Pa",
        "arm_rates_per_s",
        "power_law_modulus_Pa",
        "power_law_exponent",
        "newtonian_viscosity_Pa_s",
    )
    spec = {kk: [] for kk in keys}
    for _ in offsets:
        for kd in kernels:
            spec["relaxed_Pa"].append(kd.get("relaxed_Pa", 0.0))
            spec["arm_moduli_Pa"].append([kd.get("arm_moduli_Pa", 0.0)])
            spec["arm_rates_per_s"].append([kd.get("arm_rates_per_s", 1.0)])
            spec["power_law_modulus_Pa"].append(kd.get("power_law_modulus_Pa", 0.0))
            spec["power_law_exponent"].append(kd.get("power_law_exponent", 0.0))
            spec["newtonian_viscosity_Pa_s"].append(kd.get("newtonian_viscosity_Pa_s", 0.0))
    ker = RelaxationKernel.make(rows_u.shape[0], **{kk: np.asarray(v) for kk, v in spec.items()})
    res = lee_radok_force(t[idx], rows_u, ker, law.prefactor, law.exponent, np.inf, rows_dp)
    f = _to_samples(res.force_N, t, idx)
    return h.grid(f).reshape(n_off, n_ker, -1)


def _nnls_rank(y, cols: np.ndarray, n_best: int):
    """Best NNLS fits of ``y`` on column sets: cols (n_sets, n_cols, n_grid)."""
    out = []
    for i in range(cols.shape[0]):
        design = cols[i].T
        norm = np.max(np.abs(design), axis=0)
        norm[norm == 0] = 1.0
        coef, rnorm = nnls(design / norm, y)
        out.append((rnorm, i, coef / norm))
    out.sort(key=lambda item: item[0])
    return out[:n_best]


def _contact_starts(name: str, h: LoadingHistory, ting_sls: ModelFit | None = None):
    """Starting points of a contact model (natural parameters), best first."""
    y = h.observed
    u_max = float(np.max(np.abs(h.travel_m - h.travel_m[0]))) or 1e-9
    offsets = u_max * np.geomspace(0.003, 0.9, 7)
    t_end = float(h.time_s[-1])
    dt = float(np.median(np.diff(h.time_s)))
    floor = 1e-9
    if name in ("ting_sls", "ting_two_times"):
        rates = np.geomspace(0.3 / t_end, 0.3 / (8 * dt), 9)
        kernels = [{"relaxed_Pa": 1.0}] + [
            {"arm_moduli_Pa": 1.0, "arm_rates_per_s": r} for r in rates
        ]
        cols = _kernel_columns(h, offsets, kernels)
        starts = []
        if name == "ting_sls":
            sets = [(o, (i,)) for o in range(len(offsets)) for i in range(len(rates))]
        else:
            sets = [
                (o, (i, j))
                for o in range(len(offsets))
                for i in range(len(rates))
                for j in range(i)
            ]
        stack = np.stack([cols[o][[0, *(1 + np.asarray(c))]] for o, c in sets])
        for _, i, coef in _nnls_rank(y, stack, 3):
            o, c = sets[i]
            top = max(float(coef.max()), floor)
            e = np.maximum(coef, 1e-4 * top)
            if name == "ting_sls":
                starts.append(np.array([e[0], e[1], rates[c[0]], offsets[o]]))
            else:  # c = (i, j) with j < i: rates[i] the fast arm
                starts.append(np.array([e[0], e[1], rates[c[0]], e[2], rates[c[1]], offsets[o]]))
        return starts
    if name == "ting_power_law":
        betas = np.linspace(0.05, 0.65, 13)
        kernels = [{"power_law_modulus_Pa": 1.0, "power_law_exponent": b} for b in betas]
        kernels.append({"newtonian_viscosity_Pa_s": 1.0})
        cols = _kernel_columns(h, offsets, kernels)
        sets = [(o, b) for o in range(len(offsets)) for b in range(len(betas))]
        stack = np.stack([cols[o][[b, len(betas)]] for o, b in sets])
        starts = []
        for _, i, coef in _nnls_rank(y, stack, 3):
            o, b = sets[i]
            e0 = max(float(coef[0]), floor)
            starts.append(np.array([e0, betas[b], max(float(coef[1]), 1e-6 * e0), offsets[o]]))
        return starts
    if name == "ting_two_stage_brush":
        if ting_sls is None:
            ting_sls = _fit_contact(TING_SLS, [h])[0]
        p = ting_sls.params
        e_inf, e_1, alpha, dp = (p[nm] for nm in TING_SLS.parameter_names)
        law = _require_contact(h)
        f = simulate(TING_SLS, h, [e_inf, e_1, alpha, dp])
        delta = dp + h.travel_m - h.travel_m[0] - f / h.spring_constant_N_per_m
        f_abs = f + law.prefactor * e_inf * dp**law.exponent
        p_peak = float(
            np.max(f_abs / (law.area_coeff * np.maximum(delta, 1e-12) ** law.area_exponent))
        )
        e_0 = e_inf + e_1
        out = []
        for ratio in (2.0, 6.0):
            kb1 = ratio * e_0
            g_inf = kb1 * e_inf / (kb1 - e_inf)
            g_0 = kb1 * e_0 / (kb1 - e_0)
            a = alpha * (kb1 + g_0) / (kb1 + g_inf)
            for frac in (0.5, 0.8):
                out.append(np.array([kb1, 4.0 * kb1, frac * p_peak, g_inf, g_0 - g_inf, a, dp]))
        return out
    raise ValueError(f"unknown contact model {name!r}")  # pragma: no cover


def batched_lm(fun, theta0: np.ndarray, max_iter: int = CONTACT_MAX_ITER):
    """Levenberg-Marquardt on independent problems, vectorised over rows.

    ``fun(theta (r, p), rows (r,)) -> residuals (r, n)`` for the problems ``rows``;
    forward-difference Jacobians (one batched evaluation per parameter over the
    problems still running), Marquardt scaling, per-row damping and acceptance.
    A problem stops when a step lowers its cost by less than 1e-8 relative, its step
    is below 1e-9, or its damping exceeds 1e10; one still running after ``max_iter``
    counts as converged if its last iteration lowered the cost by less than 1e-5.
    Returns ``(theta, residual,
    jacobian (R, n, p), converged (R,))``.
    """
    th = np.clip(np.asarray(theta0, dtype=float), -_THETA_BOUND, _THETA_BOUND)
    R, p = th.shape
    every = np.arange(R)
    r = fun(th, every)
    cost = np.sum(r**2, axis=1)
    lam = np.full(R, 1e-2)
    done = np.zeros(R, dtype=bool)
    gain = np.full(R, np.inf)  # relative cost decrease of each row's last iteration
    J = np.zeros((R, r.shape[1], p))
    for _ in range(max_iter):
        act = np.flatnonzero(~done)
        if act.size == 0:
            break
        ta, ra = th[act], r[act]
        Ja = np.empty((act.size, r.shape[1], p))
        for i in range(p):
            step = 1e-6 * (1.0 + np.abs(ta[:, i]))
            tp = ta.copy()
            tp[:, i] += step
            Ja[:, :, i] = (fun(tp, act) - ra) / step[:, None]
        J[act] = Ja
        A = np.einsum("rni,rnj->rij", Ja, Ja)
        g = np.einsum("rni,rn->ri", Ja, ra)
        diag = np.maximum(np.einsum("rii->ri", A), 1e-12)
        pending = np.ones(act.size, dtype=bool)
        cost_before = cost[act].copy()
        for _ in range(4):
            sel = np.flatnonzero(pending)
            if sel.size == 0:
                break
            rows = act[sel]
            M = A[sel] + (lam[rows][:, None] * diag[sel])[:, :, None] * np.eye(p)
            try:
                step = -np.linalg.solve(M, g[sel][..., None])[..., 0]
            except np.linalg.LinAlgError:
                step = -g[sel] / diag[sel]
            tn = np.clip(th[rows] + step, -_THETA_BOUND, _THETA_BOUND)
            rn = fun(tn, rows)
            cn = np.sum(np.minimum(rn**2, 1e300), axis=1)
            acc = np.isfinite(cn) & (cn < cost[rows])
            rel = np.where(acc, (cost[rows] - cn) / np.maximum(cost[rows], 1e-300), 0.0)
            small = np.abs(step).max(axis=1) < 1e-9
            th[rows[acc]] = tn[acc]
            r[rows[acc]] = rn[acc]
            cost[rows[acc]] = cn[acc]
            lam[rows] = np.where(acc, lam[rows] / 3.0, lam[rows] * 4.0)
            done[rows] |= (acc & (rel < 1e-8)) | small | (lam[rows] > 1e10)
            pending[sel] = ~acc & ~done[rows]
        gain[act] = (cost_before - cost[act]) / np.maximum(cost_before, 1e-300)
    # a row still running at max_iter counts as converged when its last iteration
    # gained less than 1e-5 of its cost (a flat valley, e.g. the brush's)
    return th, r, J, done | (gain < 1e-5)


def _fit_contact(
    m: RelaxationModel,
    histories: list[LoadingHistory],
    starts: list[list[np.ndarray]] | None = None,
) -> list[ModelFit]:
    """Fit one contact model to several histories with equal sample times, vectorised.

    Every (curve, start) pair is one row of one batched Levenberg-Marquardt run; each
    curve keeps its best row. Returns one :class:`ModelFit` per history (``tau`` that
    of its own residuals; :func:`compare_models` rescores on the comparison's).
    """
    if starts is None:
        starts = [_contact_starts(m.name, h) for h in histories]
    rows = np.concatenate([np.full(len(s), i) for i, s in enumerate(starts)]).astype(int)
    scales = [_contact_scales(h) for h in histories]
    th0 = np.stack(
        [
            m.to_free(np.asarray(p0, dtype=float), scales[i])
            for i, s in enumerate(starts)
            for p0 in s
        ]
    )
    th0 = np.clip(th0, -20.0, 20.0)
    ys = [h.observed for h in histories]
    f_unit = np.array([scales[i][2] for i in rows])

    def natural(th, which):
        return np.stack([m.to_natural(th[j], scales[rows[w]]) for j, w in enumerate(which)])

    # equal sample times give equal blocks; with equal scoring masks too, the grid of
    # every row is one block mean (else one per row)
    same_grid = all(np.array_equal(h.scored, histories[0].scored) for h in histories)
    y_rows = np.stack(ys) if same_grid else None

    def fun(th, which):
        sub = rows[which]
        with np.errstate(all="ignore"):
            f, _, _ = _contact_rows(m.name, histories, natural(th, which), sub)
            if same_grid:
                out = (y_rows[sub] - histories[0].grid(f)) / f_unit[which][:, None]
            else:
                out = np.stack(
                    [
                        (ys[c] - histories[c].grid(f[j])) / f_unit[w]
                        for j, (c, w) in enumerate(zip(sub, which, strict=True))
                    ]
                )
        return np.where(np.isfinite(out), out, 1e3)

    # the brush's cost has a near-flat valley (module docstring): twice the iterations
    n_iter = CONTACT_MAX_ITER * (2 if m.name == "ting_two_stage_brush" else 1)
    th, r, J, ok = batched_lm(fun, th0, n_iter)
    cost = np.sum(r**2, axis=1)
    fits = []
    for i, h in enumerate(histories):
        mine = np.flatnonzero(rows == i)
        j = int(mine[np.argmin(cost[mine])])
        fits.append(_contact_fit(m, h, th[j], -J[j] * f_unit[j], bool(ok[j])))
    return fits


def _contact_fit(m: RelaxationModel, h: LoadingHistory, theta, jac, ok: bool) -> ModelFit:
    """The :class:`ModelFit` of a contact model at ``theta`` (scored on its own tau)."""
    p_hat = m.to_natural(theta, _contact_scales(h))
    f_all, res, idx = _contact_rows(m.name, [h], p_hat[None, :], np.zeros(1, int))
    y = h.observed
    fitted = h.grid(f_all[0])
    r = y - fitted
    sigma = float(np.sqrt(np.mean(r**2)))
    tau = autocorrelation_time(r)
    engaged = True
    n_count = m.n_parameters
    if m.name == "ting_two_stage_brush":
        st = _to_samples(res.stage2.astype(float), h.time_s, idx)[0] > 0.5
        in2 = h.grid(st.astype(float)) > 0.5
        engaged = min(int(in2.sum()), int((~in2).sum())) >= MIN_STAGE_SAMPLES
        if not engaged:
            n_count = TING_SLS.n_parameters
    loglik = float(_loglik(r, sigma).sum()) / tau if sigma > 0 else float("nan")
    n_eff = y.size / tau
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    return ModelFit(
        model=m.name,
        params=dict(zip(m.parameter_names, map(float, p_hat), strict=True)),
        n_parameters=n_count,
        sigma_N=sigma,
        tau=tau,
        n_effective=n_eff,
        loglik=loglik,
        bic=float(-2.0 * loglik + (n_count + 1) * np.log(n_eff)),
        r2=1.0 - float(np.sum(r**2)) / ss_tot if ss_tot > 0 else float("nan"),
        engaged=engaged,
        fitted=fitted,
        converged=ok and bool(np.isfinite([loglik, *p_hat]).all()) and sigma > 0,
        theta=np.asarray(theta, dtype=float),
        jac=np.asarray(jac, dtype=float),
        receding=bool(res.receding[0]),
    )


def _collapsed_contact(sls: ModelFit) -> ModelFit:
    """The contact two-stage brush as the Ting SLS it reduces to (one stage only)."""
    p = sls.params
    return replace(
        sls,
        model="ting_two_stage_brush",
        params={
            "brush_k1_Pa": float("inf"),
            "brush_k2_Pa": float("inf"),
            "critical_pressure_Pa": float("inf"),
            "g_inf_Pa": p["e_inf_Pa"],
            "g_1_Pa": p["e_1_Pa"],
            "alpha_per_s": p["alpha_per_s"],
            "contact_offset_m": p["contact_offset_m"],
        },
        engaged=False,
    )


# --------------------------------------------------------------------------- comparison
@dataclass(frozen=True)
class Comparison:
    """Per-curve model comparison: the fits (one thinning ``tau``) and the winner."""

    fits: dict[str, ModelFit]
    best: str

    @property
    def tau(self) -> float:
        return next(iter(self.fits.values())).tau


def best_model(fits: Mapping[str, ModelFit], margin: float = BIC_MARGIN) -> str:
    """Winner by BIC with a parsimony margin (module docstring).

    Candidates are ranked by the number of parameters that count; a model with more
    parameters wins only if its BIC is lower than that of every simpler candidate by
    more than ``margin`` (default 2: a Bayes factor above e, Kass & Raftery 1995).
    A model with a brush (:data:`BRUSH_MODELS`, engaged) wins only if its BIC is lower
    than that of every model without a brush by more than ``margin``, whatever their
    number of parameters; otherwise the winner is chosen among the models without one.
    """

    def rank(names):
        order = sorted(names, key=lambda nm: (fits[nm].n_parameters, list(ALL_MODELS).index(nm)))
        best = order[0]
        for i, nm in enumerate(order[1:], start=1):
            f = fits[nm]
            if all(
                f.bic < fits[o].bic - (margin if fits[o].n_parameters < f.n_parameters else 0.0)
                for o in order[:i]
            ):
                best = nm
        return best

    best = rank(list(fits))
    plain = [nm for nm in fits if nm not in BRUSH_MODELS]
    if best in BRUSH_MODELS and plain:
        if not all(fits[best].bic < fits[o].bic - margin for o in plain):
            best = rank(plain)
    return best


def _default_models(history: LoadingHistory) -> tuple[str, ...]:
    """Column models, plus the contact models when the history knows its tip."""
    if history.contact is None or history.contact.is_column:
        return COLUMN_MODELS
    return tuple(ALL_MODELS)


def compare_models(history: LoadingHistory, models: tuple[str, ...] | None = None) -> Comparison:
    """Fit every model to ``history``, score all on one thinning and pick the winner.

    ``tau`` is the autocorrelation time of the residuals of the best-fitting model
    (smallest residual sd), the same for every model of the curve. A two-stage brush
    (column or contact) that does not use both stages, or fits no better than its
    SLS, is that SLS fit (``engaged = False``, the SLS's parameters, its score).

    Parameters
    ----------
    history : LoadingHistory
        Loading history.
    models : tuple of str, optional
        Model names (default: the column models, and the contact models when the
        history carries a tip, ``history.contact``).

    Returns
    -------
    Comparison

    Raises
    ------
    ValueError
        For an unknown model name, or a contact model without a tip.
    ArithmeticError
        If a fit does not converge or its score is not finite (the caller flags the
        curve).
    """
    return compare_curves([history], models)[0]


def compare_curves(
    histories: Sequence[LoadingHistory],
    models: tuple[str, ...] | None = None,
    *,
    errors: str = "raise",
) -> list[Comparison | ArithmeticError]:
    """:func:`compare_models` for several curves; the contact models are fitted
    vectorised over the curves that share their sample times (one batched
    Levenberg-Marquardt run per model and group of curves).

    ``errors = "raise"`` raises the first curve's ArithmeticError (a fit that did not
    converge, a non-finite score); ``"return"`` puts it in that curve's place of the
    list so that the other curves keep their comparison.
    """
    if errors not in ("raise", "return"):
        raise ValueError(f"errors = {errors!r}; expected 'raise' or 'return'")
    histories = list(histories)
    if not histories:
        return []
    if models is None:
        models = _default_models(histories[0])
    models = tuple(models)
    unknown = [nm for nm in models if nm not in ALL_MODELS]
    if unknown:
        raise ValueError(f"unknown relaxation model(s) {unknown}; known: {', '.join(ALL_MODELS)}")
    names = set(models)
    if names & set(COLUMN_MODELS):
        names.add("sls")
    if "ting_two_stage_brush" in names:
        names.add("ting_sls")
    names = sorted(names, key=list(ALL_MODELS).index)
    if any(nm in CONTACT_MODELS for nm in names):
        for h in histories:
            _require_contact(h)
    per: list[dict[str, ModelFit]] = [{} for _ in histories]
    # groups of curves with equal sample times share one batched contact fit
    groups: list[list[int]] = []
    for i, h in enumerate(histories):
        for g in groups:
            h0 = histories[g[0]]
            if h0.time_s.shape == h.time_s.shape and np.array_equal(h0.time_s, h.time_s):
                g.append(i)
                break
        else:
            groups.append([i])
    for nm in names:
        m = ALL_MODELS[nm]
        if nm in CONTACT_MODELS:
            for g in groups:
                hs = [histories[i] for i in g]
                if nm == "ting_two_stage_brush":
                    starts = [
                        _contact_starts(nm, h, per[i]["ting_sls"])
                        for i, h in zip(g, hs, strict=True)
                    ]
                else:
                    starts = [_contact_starts(nm, h) for h in hs]
                for i, fit in zip(g, _fit_contact(m, hs, starts), strict=True):
                    per[i][nm] = fit
        else:
            for i, h in enumerate(histories):
                per[i][nm] = fit_model(m, h, starts=_default_starts(m, h, per[i].get("sls")))
    out: list[Comparison | ArithmeticError] = []
    for h, fits in zip(histories, per, strict=True):
        try:
            out.append(_score(h, fits, models))
        except ArithmeticError as exc:
            if errors == "raise":
                raise
            out.append(exc)
    return out


def _score(h: LoadingHistory, fits: dict[str, ModelFit], models) -> Comparison:
    """One thinning for every fit of a curve, collapsed brushes, the winner."""
    failed = [nm for nm, f in fits.items() if not f.converged]
    if failed:
        raise ArithmeticError(f"least squares did not converge for {', '.join(failed)}")
    tau = fits[min(fits, key=lambda nm: fits[nm].sigma_N)].tau
    fits = {nm: _with_tau(f, h, tau) for nm, f in fits.items()}
    brush = fits.get("two_stage_brush")
    if brush is not None and (not brush.engaged or brush.loglik <= fits["sls"].loglik):
        fits["two_stage_brush"] = _collapsed(fits["sls"])
    brush = fits.get("ting_two_stage_brush")
    if brush is not None and (not brush.engaged or brush.loglik <= fits["ting_sls"].loglik):
        fits["ting_two_stage_brush"] = _collapsed_contact(fits["ting_sls"])
    fits = {nm: fits[nm] for nm in models}
    bad = [nm for nm, f in fits.items() if not np.isfinite(f.bic)]
    if bad:
        raise ArithmeticError(f"non-finite BIC for model(s) {', '.join(bad)}")
    return Comparison(fits, best_model(fits))


def _collapsed(sls: ModelFit) -> ModelFit:
    """The two-stage brush as the SLS it reduces to (one stage only)."""
    p = sls.params
    return replace(
        sls,
        model="two_stage_brush",
        params={
            "brush_k1_N_per_m": float("inf"),
            "brush_k2_N_per_m": float("inf"),
            "critical_force_N": float("inf"),
            "g_inf_N_per_m": p["k_inf_N_per_m"],
            "g_1_N_per_m": p["k_1_N_per_m"],
            "alpha_per_s": p["alpha_per_s"],
        },
        engaged=False,
    )


# --------------------------------------------------------------------------- ELPD check
@dataclass(frozen=True)
class LooResult:
    """PSIS-LOO of one fit (the check of the criterion; module docstring)."""

    elpd_loo: float
    se: float
    p_loo: float
    pareto_k_max: float
    share_k_above_0p7: float
    proposal_k: float
    pointwise: np.ndarray = field(repr=False)


def psis_loo(
    fit: ModelFit, history: LoadingHistory, *, n_draws: int = N_DRAWS, seed: int = 0
) -> LooResult:
    """ELPD-LOO of a fit by PSIS with a Laplace proposal corrected by importance weights.

    The posterior is that of the thinned curve, ``exp(sum_i l_i / tau) prior`` (prior:
    normal, sd :data:`PRIOR_SD`, on every unconstrained coordinate around the data
    scale); the proposal a multivariate t (5 degrees of freedom) centred at the
    least-squares point with the Laplace scale (Gauss-Newton Hessian plus the prior
    precision; ``log sigma`` with curvature ``2 n / tau``). Draws carry the weights
    posterior / proposal; the leave-one-out ratios are those weights over
    ``p(y_i | theta)`` (the ``loo_approximate_posterior`` construction of the R
    package loo), smoothed with :func:`arviz.psislw`. The ELPD of the thinned curve
    is the pointwise sum over ``tau``.

    Parameters
    ----------
    fit : ModelFit
        From :func:`fit_model` or :func:`compare_models` (not a collapsed brush).
    history : LoadingHistory
        The history it was fitted to.
    n_draws, seed : int
        Proposal draws and their seed.

    Returns
    -------
    LooResult
        ``proposal_k`` > 0.7 or many ``pareto_k`` > 0.7 mean the estimate is unreliable.
    """
    import arviz as az
    from scipy.special import logsumexp
    from scipy.stats import multivariate_t

    m = ALL_MODELS[fit.model]
    if not fit.engaged and m.name in BRUSH_MODELS:
        raise ValueError("a collapsed two-stage brush is the SLS: score the SLS fit")
    h = history
    y = h.observed
    n = y.size
    tau = fit.tau
    scales = _contact_scales(h) if m.name in CONTACT_MODELS else _scales(h)
    n_p = m.n_parameters
    prior_prec = 1.0 / PRIOR_SD**2
    prec = fit.jac.T @ fit.jac / (tau * fit.sigma_N**2) + prior_prec * np.eye(n_p)
    lam, vec = np.linalg.eigh(0.5 * (prec + prec.T))
    cov = np.zeros((n_p + 1, n_p + 1))
    cov[:n_p, :n_p] = (vec / np.maximum(lam, prior_prec)) @ vec.T
    cov[n_p, n_p] = tau / (2.0 * n)
    cov = 0.5 * (cov + cov.T)
    df = 5.0
    proposal = multivariate_t(
        loc=np.r_[fit.theta, np.log(fit.sigma_N)],
        shape=cov * (df - 2.0) / df,
        df=df,
        seed=seed,
        allow_singular=True,  # eigenvalues spanning > 1e9 (weakly identified brush)
    )
    draws = np.atleast_2d(proposal.rvs(size=n_draws))
    log_q = proposal.logpdf(draws)
    ll = np.full((n_draws, n), -np.inf)
    for s in range(n_draws):
        if np.all(np.abs(draws[s, :n_p]) <= _THETA_BOUND):
            with np.errstate(all="ignore"):
                f = h.grid(m.response(h, m.to_natural(draws[s, :n_p], scales)))
            ll[s] = _loglik(y - f, np.exp(draws[s, n_p]))
    ll = np.where(np.isfinite(ll), ll, -np.inf)
    log_post = ll.sum(axis=1) / tau - 0.5 * prior_prec * np.sum(draws[:, :n_p] ** 2, axis=1)
    keep = np.isfinite(log_post)
    if keep.sum() < max(20, n_draws // 4):
        raise ArithmeticError(f"{m.name}: too few finite proposal draws ({int(keep.sum())})")
    lw = (log_post - log_q)[keep]
    ll = ll[keep]
    lw_full, k_prop = az.psislw(lw - lw.max())
    lpd_i = logsumexp(lw_full[:, None] + ll, axis=0)
    lw_loo, k_loo = az.psislw((lw[:, None] - ll).T)
    elpd_i = logsumexp(lw_loo + ll.T, axis=1)
    k_loo = np.asarray(k_loo, dtype=float)
    return LooResult(
        elpd_loo=float(elpd_i.sum()) / tau,
        se=float(np.sqrt(n / tau * np.var(elpd_i))),
        p_loo=float((lpd_i - elpd_i).sum()) / tau,
        pareto_k_max=float(np.max(k_loo)),
        share_k_above_0p7=float(np.mean(k_loo > 0.7)),
        proposal_k=float(k_prop),
        pointwise=elpd_i,
    )


# --------------------------------------------------------------------------- creep
#: Contact models that :func:`compare_creep` fits (a brush has no creep form here).
CREEP_MODELS = ("ting_sls", "ting_power_law", "ting_two_times")


def _creep_travel(name: str, h: LoadingHistory, P: np.ndarray) -> np.ndarray:
    """Travel u = δ − δ_p + F/k predicted from the measured force, rows of ``P``."""
    from brushmap.forward.lee_radok_quadrature import lee_radok_indentation

    law = _require_contact(h)
    idx = h.contact_grid
    n = P.shape[0]
    if name == "ting_sls":
        ker, dp = RelaxationKernel.make(n, P[:, 0], P[:, 1:2], P[:, 2:3]), P[:, 3]
    elif name == "ting_two_times":
        ker, dp = RelaxationKernel.make(n, P[:, 0], P[:, [1, 3]], P[:, [2, 4]]), P[:, 5]
    else:
        ker = RelaxationKernel.make(
            n,
            power_law_modulus_Pa=P[:, 0],
            power_law_exponent=P[:, 1],
            newtonian_viscosity_Pa_s=P[:, 2],
        )
        dp = P[:, 3]
    f = h.force_N[idx] - h.force_N[0]
    delta = lee_radok_indentation(h.time_s[idx], f, ker, law.prefactor, law.exponent, dp)
    u = delta - dp[:, None]
    if np.isfinite(h.spring_constant_N_per_m):
        u = u + f[None, :] / h.spring_constant_N_per_m
    return _to_samples(u, h.time_s, idx) + h.travel_m[0]


def compare_creep(
    history: LoadingHistory, models: tuple[str, ...] = CREEP_MODELS
) -> dict[str, ModelFit]:
    """Creep comparison of a constant-force hold: the height predicted at the force.

    The contact models' creep form (:func:`brushmap.forward.lee_radok_quadrature.
    lee_radok_indentation`) turns the measured force into the indentation, and the
    piezo travel follows as ``u = delta - delta_p + F/k``; the fit minimises the
    travel's misfit on the likelihood grid (white noise, sd estimated) and the score is
    the thinned BIC of the module docstring, ``tau`` from the best-fitting model. The
    starting points are the force-form fits of the same history (:func:`compare_models`).
    Returns the fits by name (``params`` natural, ``sigma_N`` holds the travel's sd
    [m]); ``best`` by :func:`best_model` on them.
    """
    unknown = [nm for nm in models if nm not in CREEP_MODELS]
    if unknown:
        raise ValueError(f"no creep form for {unknown}; known: {', '.join(CREEP_MODELS)}")
    h = history
    _require_contact(h)
    force_form = compare_models(h, tuple(models)).fits
    y = h.grid(h.travel_m)
    u_unit = float(np.max(np.abs(h.travel_m - h.travel_m[0]))) or 1e-9
    sc = _contact_scales(h)
    fits: dict[str, ModelFit] = {}
    for nm in models:
        m = ALL_MODELS[nm]
        p0 = np.array([force_form[nm].params[p] for p in m.parameter_names])
        th0 = np.clip(m.to_free(p0, sc), -20.0, 20.0)[None, :]

        def fun(th, which, m=m, nm=nm):
            with np.errstate(all="ignore"):
                P = np.stack([m.to_natural(row, sc) for row in th])
                out = (y[None, :] - h.grid(_creep_travel(nm, h, P))) / u_unit
            return np.where(np.isfinite(out), out, 1e3)

        th, _, J, ok = batched_lm(fun, th0)
        p_hat = m.to_natural(th[0], sc)
        fitted = h.grid(_creep_travel(nm, h, p_hat[None, :])[0])
        r = y - fitted
        sigma = float(np.sqrt(np.mean(r**2)))
        ss_tot = float(np.sum((y - y.mean()) ** 2))
        fits[nm] = ModelFit(
            model=nm,
            params=dict(zip(m.parameter_names, map(float, p_hat), strict=True)),
            n_parameters=m.n_parameters,
            sigma_N=sigma,
            tau=autocorrelation_time(r),
            n_effective=float("nan"),
            loglik=float("nan"),
            bic=float("nan"),
            r2=1.0 - float(np.sum(r**2)) / ss_tot if ss_tot > 0 else float("nan"),
            engaged=True,
            fitted=fitted,
            converged=bool(ok[0]) and np.isfinite(fitted).all() and sigma > 0,
            theta=th[0],
            jac=-J[0] * u_unit,
        )
    tau = fits[min(fits, key=lambda nm: fits[nm].sigma_N)].tau
    return {nm: _with_tau(f, h, tau, observed=y) for nm, f in fits.items()}
