"""The Bayes ceiling: the best any classifier can do on a scene's synthetic cells.

Generative model of a scene (MODEL.md §7): class c with prior π_c → parameters
θ ~ p(θ | c) (independent log-normals, ``[population.c]``) → noiseless features
f(θ) on the auto route (steady where valid, :func:`brushmap.forward.features.scene_features`) →
measured features x = f(θ) + ε, ε ~ N(0, diag sd(f(θ))²) with the scene's noise
model (:func:`brushmap.data.synthetic.noise.feature_noise_sd`). The class likelihood

.. math:: p(x \\mid c) = \\int N\\bigl(x;\\ f(θ),\\ \\mathrm{diag}\\,sd(f(θ))^2\\bigr)\\,
          p(θ \\mid c)\\, dθ

has no closed form; it is estimated by (quasi-)Monte Carlo over M draws θ_m of
each class,

.. math:: \\hat p(x \\mid c) = \\frac1M \\sum_m N\\bigl(x;\\ f(θ_m),\\ sd(f(θ_m))^2\\bigr),

in log space with log-sum-exp. The same draws serve every test cell: the
Gaussian exponent is a quadratic form whose cell-dependent part is one matrix
product, (x², x) · (w, −2wf)ᵀ with w = 1/sd², so the cost is the M × n kernel
evaluation, not M × n forward solves. The Bayes posterior
P(cancer | x) = π₁ p̂(x|1) / Σ_c π_c p̂(x|c) is the ceiling; its ROC AUC on the
held-out cells is the best AUC any classifier of those channels can reach on them.

Variance and bias: the noise (2 %, 1 mrad) is small beside the cell-to-cell
spread (σ_log = 0.25), so only a small fraction of the draws lies near any one
cell (ESS = (Σ w)² / Σ w² of the kernel weights is reported per cell). Where
few do, log p̂ is biased low (Jensen, ≈ −1/(2 ESS)), which pulls the ceiling
AUC down — a bias that repeating with other seeds does not reveal. So the MC
error of the ceiling AUC is measured both ways: the spread over independent
seeds (scrambled Sobol draws, :func:`ceiling_study`) and the change with the
number of draws (``benchmarks/bench_classify.py``, study ``ceiling-draws``). A
per-cell importance-sampling stage with a Gaussian proposal from the first
stage's weighted moments was tried and dropped: the posterior in z-space is a
thin curved ridge and the Gaussian proposal had a lower ESS than the prior.


Draws the steady route refuses (``CeilingSettings.fallback``). By default they take
``auto``'s fallback route (exact for the column; the reference route, the nonlinear
contact in full, under a curved tip). With ``fallback=False`` they are left out: zero
kernel weight, still counted in M, so p̂(x | c) estimates p(x, θ ∈ V | c) with V the
steady route's domain of validity, and the posterior is the exact Bayes posterior of a
cell *known to lie in V*: the ceiling of the sub-population the steady route serves.
Their share per class is reported (``attrs["refused_draw_fraction"]`` of
:func:`bayes_posterior`); a caller applies it only to held-out cells in V as well
(:func:`features_without_fallback` marks them) and says how much of the prior that
leaves out (``brushmap design`` under a curved tip, :mod:`brushmap.studies.design`).

Phases are circular (**Decision**, issue 21 §1): the kernel is a Gaussian in the phase
itself, which is right only away from the branch cut at ±π. Under a 5 µm sphere the HF
phase sits 0.5–6 mrad above −π, and the phase noise (sd ≈ 1.1 mrad at its ≈ 3 nm HF
amplitude, MODEL.md §7) carries 4–10 % of the cells to just below +π, 2π from every
draw — ≈ 5700 sd, a log-likelihood of ≈ −1.6·10⁷ and a posterior of 0 or 1 set by one
draw (the column's 2 nm dither wrapped 86 of 2000 cells the same way). Where a phase
channel's cells and draws span more than π, all of them are rotated by their circular
mean and wrapped before the kernel (:func:`recentre_phases`); a channel that does not
straddle the cut (the column's, −3.09 to −2.43 rad) is left as it is.

A check with a closed-form answer (tests): when f is linear in Gaussian θ and the
noise is homoscedastic, p(x|c) is Gaussian, N(A μ_c + b, A Σ_c Aᵀ + σ² I).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd
from scipy.special import expit

from ..classify.metrics import classification_metrics, paired_auc_difference
from ..classify.model import NEGATIVE_LABEL, POSITIVE_LABEL, ClassifierModel, truth_from_table
from ..data.synthetic.noise import feature_noise_sd
from ..data.synthetic.params import PARAM_COLUMNS, cell_params_from_table
from ..data.synthetic.population import make_population
from ..forward.cell import CellParams
from ..forward.features import plan_routes, scene_features
from ..scene import Scene, SceneError

__all__ = [
    "CeilingSettings",
    "FeatureDraws",
    "bayes_posterior",
    "ceiling_study",
    "class_parameters",
    "features_without_fallback",
    "mc_log_likelihood",
    "recentre_phases",
    "scene_feature_draws",
    "varying_parameters",
]


@dataclass(frozen=True)
class CeilingSettings:
    """Monte Carlo settings of the Bayes ceiling.

    Parameters
    ----------
    n_draws : int
        Parameter draws θ per class (rounded up to a power of 2 with ``qmc``).
    qmc : bool
        Scrambled Sobol (randomised quasi-Monte Carlo) instead of pseudo-random draws.
    float32 : bool
        Evaluate the kernel matrix in float32 (see :func:`mc_log_likelihood`).
    chunk_elements : int
        Kernel matrix entries (cells × draws) evaluated at once (memory bound).
    seed : int
        Seed of the draws (the scrambling with ``qmc``).
    fallback : bool
        Draws the steady route refuses take ``auto``'s fallback route (True, the default:
        exact for the column, reference under a curved tip), or are left out with zero
        weight and counted (False; module docstring, "Draws the steady route refuses").
    """

    n_draws: int = 2**18
    qmc: bool = True
    float32: bool = True
    chunk_elements: int = 2**23
    seed: int = 0
    fallback: bool = True

    def __post_init__(self) -> None:
        if self.n_draws < 2:
            raise ValueError(f"n_draws = {self.n_draws}: need at least 2 draws per class")


@dataclass(frozen=True)
class FeatureDraws:
    """Noiseless features ``mean`` (M × d), their noise sd (M × d) and the standard
    normals ``z`` (M × k) behind them, of M draws of a class; ``n_refused`` of the M
    draws lie outside the steady route's validity and were left out (NaN means, zero
    weight; ``CeilingSettings.fallback = False``)."""

    mean: np.ndarray
    sd: np.ndarray
    z: np.ndarray | None = None
    n_refused: int = 0


def _population(scene: Scene, label: str):
    for p in scene.populations:
        if p.label == label:
            return p
    raise SceneError(
        f"{scene.source}: scene {scene.name!r} has no [population.{label}] "
        f"(classes: {', '.join(p.label for p in scene.populations) or 'none'})"
    )


def varying_parameters(scene: Scene, label: str) -> list[str]:
    """Parameters of class ``label`` with σ_log > 0, in ``PARAM_COLUMNS`` order."""
    pop = _population(scene, label)
    return [k for k in PARAM_COLUMNS if k in pop.params and pop.params[k].sigma_log > 0]


def class_parameters(scene: Scene, label: str, z: np.ndarray) -> pd.DataFrame:
    """Parameter table of class ``label`` from standard normals ``z`` (M × n_varying).

    Column j of ``z`` drives the j-th of :func:`varying_parameters`: value =
    median · exp(σ_log · z), as :func:`brushmap.data.synthetic.population.sample_parameters`
    draws them; the class's fixed parameters take their median, and parameters
    the class does not list are left to the scene's ``[cell]`` defaults.
    """
    pop = _population(scene, label)
    var = varying_parameters(scene, label)
    z = np.atleast_2d(np.asarray(z, dtype=np.float64))
    if z.shape[1] != len(var):
        raise ValueError(f"z has {z.shape[1]} columns; class {label!r} varies {len(var)}")
    m = z.shape[0]
    cols: dict[str, np.ndarray] = {}
    for k in PARAM_COLUMNS:
        if k in pop.params:
            cols[k] = np.full(m, pop.params[k].median)
    for j, k in enumerate(var):
        d = pop.params[k]
        cols[k] = d.median * np.exp(d.sigma_log * z[:, j])
    return pd.DataFrame(cols)


def _standard_normals(n: int, d: int, seed: int, qmc: bool) -> np.ndarray:
    if d == 0:
        return np.zeros((n, 0))
    if not qmc:
        return np.random.default_rng(seed).standard_normal((n, d))
    from scipy.stats import norm
    from scipy.stats import qmc as sqmc

    m = int(np.ceil(np.log2(n)))
    u = sqmc.Sobol(d, scramble=True, seed=np.random.default_rng(seed)).random_base2(m)
    return norm.ppf(np.clip(u, 1e-16, 1 - 1e-16))


def features_without_fallback(
    scene: Scene, cell: CellParams
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The scene's noiseless features where the steady route serves a cell, NaN elsewhere.

    ``auto`` without its fallback (:func:`brushmap.forward.features.plan_routes`): the
    cells the steady route refuses (the stage changes during the record, the cantilever
    rings down, a curved tip's dither is not small against its operating indentation)
    get NaN features instead of going to the exact or reference route. Where no cell is
    refused this is ``scene_features(scene, cell, "auto")`` itself (the same call, the
    same numbers); otherwise the served cells are computed together on ``auto``, which
    takes the steady route for every one of them (the validity is per cell).

    Returns
    -------
    features : dict of ndarray (n,)
    refused : ndarray of bool (n,)
        The cells left out.
    """
    plan = plan_routes(scene, cell, "auto")
    refused = np.isin(plan.route.astype(str), ("exact", "reference"))
    if not refused.any():
        return scene_features(scene, cell, "auto"), refused
    n = cell.n_cells
    feats = {}
    if (~refused).any():
        part = scene_features(scene, cell.take(np.flatnonzero(~refused)), "auto")
        for k, v in part.items():
            feats[k] = np.full(n, np.nan)
            feats[k][~refused] = v
    else:
        feats = {k: np.full(n, np.nan) for k in scene.features}
    return feats, refused


def _scene_features_of_z(
    scene: Scene,
    label: str,
    channels: Sequence[str],
    chunk: int = 200_000,
    *,
    fallback: bool = True,
):
    """z ↦ (noiseless features, noise sd, refused) of class ``label``: the generative map
    in z-space; ``refused`` marks the draws left out (``fallback=False``: the steady
    route refuses them, :func:`features_without_fallback`)."""

    def fn(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z = np.asarray(z, dtype=np.float64)
        z = z.reshape(len(z), len(varying_parameters(scene, label)))
        table = class_parameters(scene, label, z)
        d = len(channels)
        F = np.full((len(table), d), np.nan)
        S = np.ones((len(table), d))
        refused = np.zeros(len(table), dtype=bool)
        # a double brush whose short brush outgrows the long one is no valid cell
        # (cell_params_from_table refuses it; make_population would fail on it): such
        # draws, vanishingly rare under the prior, get zero likelihood (NaN features).
        valid = np.ones(len(table), dtype=bool)
        if "short_brush_length_m" in table.columns:
            ll = table.get("brush_length_m", pd.Series(scene.cell.brush_length_m, table.index))
            valid &= ~(table["short_brush_length_m"].to_numpy() >= ll.to_numpy())
        idx = np.flatnonzero(valid)
        for i in range(0, idx.size, chunk):
            rows = idx[i : i + chunk]
            part = table.iloc[rows]
            cell = cell_params_from_table(part, scene.cell, src=f"ceiling draws ({label})")
            if fallback:
                f = scene_features(scene, cell, "auto")  # steady where valid (MODEL.md §5)
            else:  # steady where valid, the others left out (NaN: zero weight)
                f, refused[rows] = features_without_fallback(scene, cell)
            missing = [c for c in channels if c not in f]
            if missing:
                raise SceneError(
                    f"{scene.source}: scene {scene.name!r} does not give channel(s) "
                    f"{', '.join(missing)}"
                )
            F[rows] = np.column_stack([f[c] for c in channels])
            S[rows] = np.column_stack([feature_noise_sd(c, f[c], scene.noise, f) for c in channels])
        S[refused] = 1.0  # left out by their NaN means (mc_log_likelihood: zero weight)
        return F, S, refused

    return fn


def scene_feature_draws(
    scene: Scene,
    label: str,
    channels: Sequence[str],
    n_draws: int,
    seed: int,
    *,
    qmc: bool = True,
    fallback: bool = True,
) -> FeatureDraws:
    """Noiseless features and noise sd of ``n_draws`` cells of class ``label`` (steady
    where valid; elsewhere the fallback route, or left out with ``fallback=False``)."""
    z = _standard_normals(n_draws, len(varying_parameters(scene, label)), seed, qmc)
    F, S, refused = _scene_features_of_z(scene, label, channels, fallback=fallback)(z)
    return FeatureDraws(F, S, z, int(refused.sum()))


def _diag_gauss_logpdf(x: np.ndarray, mu: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Σ_j log N(x_j; μ_j, s_j²) over the last axis (broadcasting)."""
    r = (x - mu) / s
    return (
        -0.5 * np.sum(r * r, axis=-1)
        - np.sum(np.log(s), axis=-1)
        - 0.5 * x.shape[-1] * np.log(2 * np.pi)
    )


def mc_log_likelihood(
    x: np.ndarray,
    draws: FeatureDraws,
    *,
    chunk_elements: int = 2**23,
    dtype: type = np.float64,
) -> tuple[np.ndarray, np.ndarray]:
    """Monte Carlo log p(x) of a mixture of M diagonal Gaussians with equal weights.

    .. math:: \\log \\hat p(x) = \\log \\frac1M \\sum_m \\prod_j
              N(x_j;\\ μ_{mj},\\ s_{mj}^2)

    Parameters
    ----------
    x : ndarray (n, d)
        Cells.
    draws : FeatureDraws
        Component means μ (M × d) and sds s (M × d > 0); a draw with non-finite
        means (no valid cell) has weight 0 but counts in M.
    chunk_elements : int
        Entries of the (cells × M) kernel matrix held in memory at once.
    dtype : numpy float type
        Precision of the kernel matrix. ``float32`` is about twice as fast; the
        exponents that matter are O(1) and its rounding of the expanded quadratic
        form is ~1e-7·(x/s)², i.e. ≲ 1e-3 in log p for cells within ~100 sd.

    Returns
    -------
    loglik : ndarray (n,)
    ess : ndarray (n,)
        Effective number of draws per cell, (Σ_m w_m)² / Σ_m w_m².
    """
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    mu, s = draws.mean, draws.sd
    M, d = mu.shape
    if x.shape[1] != d:
        raise ValueError(f"x has {x.shape[1]} features, the draws have {d}")
    ok = np.all(np.isfinite(mu), axis=1)
    if not ok.all():  # invalid draws (no cell): zero kernel weight, still counted in M
        mu, s = mu[ok], s[ok]
    if np.any(~(s > 0)):
        raise ValueError("noise sd must be > 0 for every draw and feature")
    # standardise by a common offset and scale per feature (cancels in the ratio
    # except through the Jacobian term, added back below): keeps the expanded
    # quadratic form well conditioned (terms of order (x/s)² instead of 1e-24 m²).
    ref = mu.mean(axis=0)
    sc = np.median(s, axis=0)
    xs, ms, ss = (x - ref) / sc, (mu - ref) / sc, s / sc
    w = 1.0 / ss**2
    B = np.vstack([w.T, -2.0 * (w * ms).T]).astype(dtype)  # (2d, M)
    c = (w * ms**2).sum(axis=1)  # (M,)
    lognorm = -np.log(ss).sum(axis=1) - 0.5 * d * np.log(2 * np.pi)
    c_ln = (-0.5 * c + lognorm).astype(dtype)
    const = -np.log(sc).sum() - np.log(M)
    M = mu.shape[0]
    n = x.shape[0]
    loglik, ess = np.empty(n), np.empty(n)
    rows = max(1, chunk_elements // M)
    for i in range(0, n, rows):
        xi = xs[i : i + rows]
        a = np.hstack([xi**2, xi]).astype(dtype) @ B
        a *= -0.5
        a += c_ln
        amax = a.max(axis=1, keepdims=True)
        a -= amax
        e = np.exp(a, out=a)
        s1 = e.sum(axis=1, dtype=np.float64)
        loglik[i : i + rows] = np.log(s1) + amax[:, 0].astype(np.float64) + const
        ess[i : i + rows] = s1**2 / np.einsum("ij,ij->i", e, e, dtype=np.float64)
    return loglik, ess


def recentre_phases(
    channels: Sequence[str], x: np.ndarray, draws: Sequence[FeatureDraws]
) -> tuple[np.ndarray, list[FeatureDraws]]:
    """Phases rotated away from the branch cut where they straddle it (module docstring).

    For each phase channel (name ending ``_rad``) whose finite values over the cells
    ``x`` and every draw's means span more than π, all of them are rotated by their
    circular mean c and wrapped, φ ↦ arg e^{i(φ − c)} ∈ (−π, π]: a cell measured at
    −π + 2.6 mrad and one whose noise carried it to +π − 10 mrad are then 13 mrad apart,
    as on the circle, instead of 2π. A channel that spans at most π is left as it is
    (bit for bit). Returns new arrays; the inputs are not changed. (The classifier's
    transform does the same for its inputs, :mod:`brushmap.classify.transforms`.)
    """
    x = np.array(x, dtype=np.float64, copy=True)
    means = [d.mean.copy() for d in draws]
    for j, c in enumerate(channels):
        if not c.endswith("_rad"):
            continue
        vals = np.concatenate([x[:, j], *(m[:, j] for m in means)])
        vals = vals[np.isfinite(vals)]
        if vals.size == 0 or np.ptp(vals) <= np.pi:
            continue
        centre = np.angle(np.mean(np.exp(1j * vals)))
        x[:, j] = np.angle(np.exp(1j * (x[:, j] - centre)))
        for m in means:
            m[:, j] = np.angle(np.exp(1j * (m[:, j] - centre)))  # NaN stays NaN
    return x, [replace(d, mean=m) for d, m in zip(draws, means, strict=True)]


def bayes_posterior(
    scene: Scene,
    x: pd.DataFrame | np.ndarray,
    channels: Sequence[str],
    settings: CeilingSettings | None = None,
) -> pd.DataFrame:
    """Bayes-optimal P(cancer | x) per cell under the scene's generative model.

    Parameters
    ----------
    scene
        Scene with ``normal`` and ``cancer`` populations and a noise model.
    x
        Cells: DataFrame with the channel columns, or an (n, d) array in ``channels`` order.
    channels
        Channels observed (the others are marginalised, i.e. ignored, since noise
        is independent across channels).
    settings
        Draws, QMC, seed.

    Returns
    -------
    DataFrame
        ``p_bayes``, ``log_odds``, ``loglik_normal``, ``loglik_cancer``,
        ``ess_normal``, ``ess_cancer``; ``attrs["refused_draw_fraction"]`` is the share
        of each class's draws left out (``{"normal": …, "cancer": …}``, zeros unless
        ``settings.fallback`` is False and the steady route refuses some).
    """
    settings = settings or CeilingSettings()
    channels = list(channels)
    X = x[channels].to_numpy(dtype=np.float64) if isinstance(x, pd.DataFrame) else np.asarray(x)
    X = np.atleast_2d(X).astype(np.float64)
    prior = {p.label: p.prior for p in scene.populations}
    if not all(lab in prior for lab in (NEGATIVE_LABEL, POSITIVE_LABEL)):
        raise SceneError(f"{scene.source}: needs populations {NEGATIVE_LABEL} and {POSITIVE_LABEL}")
    out: dict[str, np.ndarray] = {}
    refused: dict[str, float] = {}
    labels = (NEGATIVE_LABEL, POSITIVE_LABEL)
    draws = [
        scene_feature_draws(
            scene,
            label,
            channels,
            settings.n_draws,
            settings.seed + 7919 * j,
            qmc=settings.qmc,
            fallback=settings.fallback,
        )
        for j, label in enumerate(labels)
    ]
    X, draws = recentre_phases(channels, X, draws)
    for label, dr in zip(labels, draws, strict=True):
        refused[label] = dr.n_refused / dr.mean.shape[0]
        ll, ess = mc_log_likelihood(
            X,
            dr,
            chunk_elements=settings.chunk_elements,
            dtype=np.float32 if settings.float32 else np.float64,
        )
        out[f"loglik_{label}"] = ll
        out[f"ess_{label}"] = ess
    lo = (
        out[f"loglik_{POSITIVE_LABEL}"]
        - out[f"loglik_{NEGATIVE_LABEL}"]
        + np.log(prior[POSITIVE_LABEL])
        - np.log(prior[NEGATIVE_LABEL])
    )
    post = pd.DataFrame(
        {
            "p_bayes": expit(lo),
            "log_odds": lo,
            **{k: out[k] for k in sorted(out)},
        }
    )
    post.attrs["refused_draw_fraction"] = refused
    return post


def ceiling_study(
    scene: Scene | None,
    model: ClassifierModel,
    *,
    n_test: int = 4000,
    test_seed: int = 12345,
    repeats: int = 3,
    settings: CeilingSettings | None = None,
    test: pd.DataFrame | None = None,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The classifier's and the Bayes ceiling's scores on the same held-out cells.

    Parameters
    ----------
    scene
        The scene the model was trained on (its generative model defines the ceiling);
        None: the scene stored in the model file.
    model
        Fitted classifier.
    n_test, test_seed
        Held-out cells, drawn with ``make_population(scene, n_test, test_seed)``
        (choose a seed different from the training seed) unless ``test`` is given.
    repeats
        Independent ceiling estimates (seeds ``settings.seed + r``): their spread
        is the Monte Carlo error of the ceiling.
    settings
        Draws per class, QMC, base seed.
    test
        Held-out cells with truth (overrides ``n_test``/``test_seed``).
    progress
        Wrapper of the loop over repeats.

    Returns
    -------
    summary : DataFrame
        One row per quantity: ``quantity``, ``value``, ``note``.
    cells : DataFrame
        Per held-out cell: truth, mapping index, the mean Bayes posterior and the
        ESS of the first repeat.
    """
    settings = settings or CeilingSettings()
    if scene is None:
        scene = model.scene
        if scene is None:
            raise ValueError("the model carries no scene; give the scene of its training cells")
    if test is None:
        if test_seed == model.meta.get("seed"):
            raise ValueError(
                f"test_seed {test_seed}: is the training seed; held-out cells need another"
            )
        test = make_population(scene, n_test, test_seed)
    y = truth_from_table(test, "held-out cells")
    p_clf = model.predict_proba(test, "held-out cells")[:, 1]
    m_clf = classification_metrics(y, p_clf)
    reps, posts, times = [], [], []
    it = range(repeats) if progress is None else progress(range(repeats))
    first = None
    for r in it:
        t0 = time.perf_counter()
        s_r = replace(settings, seed=settings.seed + 1000 * r)
        post = bayes_posterior(scene, test, model.channels, s_r)
        times.append(time.perf_counter() - t0)
        first = post if first is None else first
        posts.append(post["p_bayes"].to_numpy())
        reps.append(classification_metrics(y, posts[-1]))
    aucs = np.array([m["auc"] for m in reps])
    p_mean = np.mean(posts, axis=0)
    m_bayes = classification_metrics(y, p_mean)
    diff = paired_auc_difference(y, p_clf, p_mean, seed=test_seed)
    mc_sd = float(aucs.std(ddof=1)) if repeats > 1 else float("nan")
    ess_min = np.minimum(first["ess_normal"], first["ess_cancer"]).to_numpy()
    rows = [
        ("n_test", len(test), f"make_population(seed={test_seed})" if n_test else "given"),
        ("classifier", model.method, ", ".join(model.channels)),
        ("auc_classifier", m_clf["auc"], ""),
        ("brier_classifier", m_clf["brier"], ""),
        ("ece_classifier", m_clf["ece"], "15 equal-width bins"),
        ("auc_ceiling", m_bayes["auc"], f"posterior averaged over {repeats} repeats"),
        ("brier_ceiling", m_bayes["brier"], ""),
        ("ece_ceiling", m_bayes["ece"], ""),
        ("auc_gap", m_bayes["auc"] - m_clf["auc"], "ceiling minus classifier"),
        ("auc_gap_ci_lo", -diff["diff_hi"], "paired bootstrap 95 % over held-out cells"),
        ("auc_gap_ci_hi", -diff["diff_lo"], ""),
        ("auc_ceiling_mc_sd", mc_sd, f"sd of the AUC of {repeats} independent estimates"),
        ("auc_ceiling_mc_se", mc_sd / np.sqrt(repeats), "standard error of the averaged ceiling"),
        (
            "n_draws_per_class",
            int(len(_standard_normals(settings.n_draws, 1, 0, settings.qmc))),
            "prior draws shared by all cells",
        ),
        ("qmc", bool(settings.qmc), "scrambled Sobol"),
        ("ess_median", float(np.median(ess_min)), "min over classes, per cell"),
        ("ess_p01", float(np.percentile(ess_min, 1)), "1st percentile"),
        ("ceiling_time_s", float(np.mean(times)), "per repeat"),
    ]
    for r, a in enumerate(aucs):
        rows.append((f"auc_ceiling_repeat{r}", float(a), f"seed {settings.seed + 1000 * r}"))
    summary = pd.DataFrame(rows, columns=["quantity", "value", "note"])
    cells = pd.DataFrame(
        {
            "is_cancer": y,
            "mapping_index": p_clf,
            "p_bayes": p_mean,
            "ess_normal": first["ess_normal"].to_numpy(),
            "ess_cancer": first["ess_cancer"].to_numpy(),
        }
    )
    return summary, cells
