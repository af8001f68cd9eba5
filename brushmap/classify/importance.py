"""How much each channel carries: channel ablation and permutation importance.

Channels are grouped by what an instrument measures (:func:`channel_groups`):
``qs_force`` (quasi-static force), ``hf_amplitude``, ``hf_phase``,
``lf_amplitude``, ``peak_interval`` of the single-frequency force-clamp run, and
``sweep`` (amplitude and phase at every frequency of a sweep protocol, measured
on the same cells in a separate run with independent noise).

Both studies run on the same repeated stratified K-fold splits of one synthetic
population (``repeats`` × ``folds`` splits):

* **Ablation** — for every non-empty subset of groups, a classifier is trained on
  the training folds using only those channels and its ROC AUC is measured on the
  held-out fold.
* **Permutation importance** — the classifier on all groups is trained on the
  training folds; on the held-out fold the rows of one group's channels are
  permuted jointly (``permutation_repeats`` times) and the drop in AUC is recorded.

Confidence intervals: the split-to-split values of repeated cross-validation are
correlated (training sets overlap), so the naive standard error is too small. We
use the corrected resampled t interval of Nadeau & Bengio (2003, *Machine
Learning* 52:239): variance σ̂² (1/J + n_test/n_train) over the J splits,
Student t with J − 1 degrees of freedom.

The classifier of the studies is the uncalibrated base model of a candidate
(``logistic-quadratic`` by default): calibration does not change the ranking
that AUC measures, and leaving it out makes the 2^G − 1 ablation fits affordable.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from ..data.output.html import REPORT_DPI
from ..data.output.io import atomic_path, write_table, write_text
from ..data.synthetic.noise import add_feature_noise
from ..data.synthetic.params import cell_params_from_table
from ..data.synthetic.population import make_population
from ..forward.features import scene_features
from ..scene import Scene, load_scene
from .model import _base_estimator, truth_from_table
from .train import noise_floors
from .transforms import ChannelTransform

__all__ = [
    "GROUP_ORDER",
    "ImportanceResult",
    "ImportanceSettings",
    "ablation_and_permutation",
    "channel_groups",
    "corrected_interval",
    "importance_population",
    "importance_study",
    "plot_importance",
    "summarise_findings",
    "sweep_variant",
]

#: AUC effect below which a statistically detectable group is called negligible.
NEGLIGIBLE_AUC = 0.005

#: Display order of the channel groups.
GROUP_ORDER = ("qs_force", "hf_amplitude", "hf_phase", "lf_amplitude", "peak_interval", "sweep")


@dataclass(frozen=True)
class ImportanceSettings:
    """Settings of the importance studies.

    Parameters
    ----------
    n_cells : int
        Cells of the synthetic population the splits are drawn from.
    folds, repeats : int
        Repeated stratified K-fold: ``repeats`` × ``folds`` splits.
    permutation_repeats : int
        Permutations per group and split.
    method : str
        Base classifier (a name of :data:`brushmap.classify.model.CANDIDATES`).
    confidence : float
        Level of the intervals.
    seed : int
        Seed of the population, splits and permutations.
    """

    n_cells: int = 8000
    folds: int = 5
    repeats: int = 2
    permutation_repeats: int = 5
    method: str = "logistic-quadratic"
    confidence: float = 0.95
    seed: int = 0


def channel_groups(channels: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """Group channels by measurement (see the module docstring), in :data:`GROUP_ORDER`."""
    single = {
        "qs_force_N": "qs_force",
        "hf_amplitude_m": "hf_amplitude",
        "hf_phase_rad": "hf_phase",
        "lf_amplitude_m": "lf_amplitude",
        "peak_interval_Hz": "peak_interval",
    }
    groups: dict[str, list[str]] = {}
    for c in channels:
        if c in single:
            g = single[c]
        elif c.startswith("sweep:") or c.startswith("hf_amplitude_") or c.startswith("hf_phase_"):
            g = "sweep"
        else:
            g = c
        groups.setdefault(g, []).append(c)
    order = [g for g in GROUP_ORDER if g in groups] + [g for g in groups if g not in GROUP_ORDER]
    return {g: tuple(groups[g]) for g in order}


def sweep_variant(scene: Scene, sweep: str | Scene = "sweep") -> Scene:
    """``scene`` (its populations, cell, noise) with the protocol of the sweep scene."""
    sw = load_scene(sweep) if isinstance(sweep, str) else sweep
    return replace(scene, protocol=sw.protocol, channels=())


def importance_population(
    scene: Scene, n: int, seed: int, sweep: str | Scene | None = "sweep"
) -> tuple[pd.DataFrame, tuple[str, ...], tuple[float, ...]]:
    """Population for the studies: the scene's channels, plus a sweep run on the same cells.

    The sweep channels (all but its ``qs_force_N``, which duplicates the force-clamp
    run's) come from the steady route on the same parameters with independent noise.

    Returns
    -------
    table, channels, floors
        Population with truth; the channels to study; their absolute noise floors.
    """
    df = make_population(scene, n, seed)
    chans = list(scene.features)
    if sweep is not None:
        sv = sweep_variant(scene, sweep)
        params = df.drop(columns=["label"] + [c for c in df.columns if c in chans])
        cell = cell_params_from_table(params, scene.cell, src="population", allow_extra=True)
        f = scene_features(sv, cell, "auto")
        f = {k: v for k, v in f.items() if k != "qs_force_N"}
        rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
        f = add_feature_noise(f, scene.noise, rng)
        for k, v in f.items():
            df[k] = v
        chans += list(f)
    floors = tuple(noise_floors(chans, scene.noise))
    return df, tuple(chans), floors


def corrected_interval(
    values: np.ndarray, n_train: int, n_test: int, confidence: float = 0.95
) -> tuple[float, float, float, float]:
    """Mean, corrected sd, and the Nadeau–Bengio interval of repeated-CV values.

    Returns
    -------
    mean, sd_corrected, lo, hi
    """
    from scipy.stats import t

    v = np.asarray(values, dtype=np.float64)
    J = v.size
    mean = float(v.mean())
    if J < 2:
        return mean, float("nan"), float("nan"), float("nan")
    sd = float(np.sqrt(v.var(ddof=1) * (1.0 / J + n_test / n_train)))
    h = float(t.ppf(0.5 + confidence / 2, J - 1)) * sd
    return mean, sd, mean - h, mean + h


def _fit(method: str, channels, floors, X: pd.DataFrame, y: np.ndarray, seed: int):
    from sklearn.pipeline import Pipeline

    est = Pipeline(
        [
            ("channels", ChannelTransform(tuple(channels), tuple(floors))),
            ("classifier", _base_estimator(method, seed)),
        ]
    )
    return est.fit(X, y)


def ablation_and_permutation(
    table: pd.DataFrame,
    channels: Sequence[str],
    floors: Sequence[float],
    settings: ImportanceSettings | None = None,
    *,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Run both studies on the repeated K-fold splits of ``table``.

    Returns
    -------
    ablation : DataFrame
        One row per subset of groups: ``subset`` (groups joined by ``+``),
        ``n_groups``, ``channels``, ``auc_mean``, ``auc_sd``, ``auc_lo``, ``auc_hi``,
        ``n_splits``, and one 0/1 column per group.
    permutation : DataFrame
        One row per group: ``group``, ``channels``, ``importance_mean`` (AUC drop),
        ``importance_sd``, ``importance_lo``, ``importance_hi``, ``n_splits``.
    """
    from sklearn.metrics import roc_auc_score
    from sklearn.model_selection import RepeatedStratifiedKFold

    settings = settings or ImportanceSettings()
    channels = tuple(channels)
    floor_of = dict(zip(channels, floors, strict=True))
    groups = channel_groups(channels)
    names = list(groups)
    y = truth_from_table(table)
    X = table[list(channels)].reset_index(drop=True)
    splits = list(
        RepeatedStratifiedKFold(
            n_splits=settings.folds, n_repeats=settings.repeats, random_state=settings.seed
        ).split(X, y)
    )
    subsets = [s for r in range(1, len(names) + 1) for s in itertools.combinations(names, r)]
    auc = np.empty((len(subsets), len(splits)))
    perm = np.empty((len(names), len(splits)))
    rng = np.random.default_rng(np.random.SeedSequence([settings.seed, 2]))
    jobs = list(itertools.product(range(len(splits)), range(len(subsets))))
    it = progress(jobs) if progress is not None else jobs
    for k, i in it:
        tr, te = splits[k]
        sub = subsets[i]
        ch = [c for g in sub for c in groups[g]]
        est = _fit(settings.method, ch, [floor_of[c] for c in ch], X.iloc[tr], y[tr], settings.seed)
        Xte = X.iloc[te].reset_index(drop=True)
        auc[i, k] = roc_auc_score(y[te], est.predict_proba(Xte)[:, 1])
        if len(sub) == len(names):  # the full model: permutation importance on this split
            for j, g in enumerate(names):
                drops = []
                for _ in range(settings.permutation_repeats):
                    Xp = Xte.copy()
                    order = rng.permutation(len(Xp))
                    cols = list(groups[g])
                    Xp[cols] = Xte[cols].to_numpy()[order]
                    drops.append(auc[i, k] - roc_auc_score(y[te], est.predict_proba(Xp)[:, 1]))
                perm[j, k] = float(np.mean(drops))
    n_te = len(splits[0][1])
    n_tr = len(splits[0][0])
    rows = []
    for i, sub in enumerate(subsets):
        m, sd, lo, hi = corrected_interval(auc[i], n_tr, n_te, settings.confidence)
        row = {
            "subset": "+".join(sub),
            "n_groups": len(sub),
            "channels": " ".join(c for g in sub for c in groups[g]),
            "auc_mean": m,
            "auc_sd": sd,
            "auc_lo": lo,
            "auc_hi": hi,
            "n_splits": len(splits),
        }
        row.update({g: int(g in sub) for g in names})
        rows.append(row)
    ablation = pd.DataFrame(rows)
    prow = []
    for j, g in enumerate(names):
        m, sd, lo, hi = corrected_interval(perm[j], n_tr, n_te, settings.confidence)
        prow.append(
            {
                "group": g,
                "channels": " ".join(groups[g]),
                "importance_mean": m,
                "importance_sd": sd,
                "importance_lo": lo,
                "importance_hi": hi,
                "n_splits": len(splits),
            }
        )
    return ablation, pd.DataFrame(prow)


def _leave_one_out(ablation: pd.DataFrame, groups: list[str]) -> dict[str, float]:
    full = ablation.loc[ablation["n_groups"] == len(groups), "auc_mean"].iloc[0]
    out = {}
    for g in groups:
        rest = "+".join(h for h in groups if h != g)
        sel = ablation[ablation["subset"] == rest]
        out[g] = float(full - sel["auc_mean"].iloc[0]) if len(sel) else float("nan")
    return out


def plot_importance(ablation: pd.DataFrame, permutation: pd.DataFrame, path: str | Path) -> None:
    """Bar charts: AUC of single groups, of the best subsets, and permutation importance."""
    import matplotlib.pyplot as plt

    groups = list(permutation["group"])
    single = ablation[ablation["n_groups"] == 1].set_index("subset").loc[groups]
    top = ablation.sort_values("auc_mean", ascending=False).head(12)[::-1]
    # at the report's width (10.6 in at REPORT_DPI): the single groups and the permutation
    # importance side by side, the best subsets (long names) below across the figure
    fig = plt.figure(figsize=(10.6, 8.4), constrained_layout=True)
    gs = fig.add_gridspec(2, 2, height_ratios=[1, 1.3])
    axes = [fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[1, :]), fig.add_subplot(gs[0, 1])]

    def bars(ax, labels, mean, lo, hi, xlabel, title, ref=None):
        yy = np.arange(len(labels))
        err = np.vstack([mean - lo, hi - mean])
        ax.barh(yy, mean, xerr=err, color="#4c78a8", ecolor="k", capsize=3)
        ax.set_yticks(yy, labels, fontsize=8)
        ax.set_xlabel(xlabel, fontsize=9)
        ax.set_title(title, fontsize=10)
        ax.tick_params(axis="x", labelsize=8)
        if ref is not None:
            ax.axvline(ref, color="0.4", ls="--", lw=1)

    bars(
        axes[0],
        groups,
        single["auc_mean"].to_numpy(),
        single["auc_lo"].to_numpy(),
        single["auc_hi"].to_numpy(),
        "held-out ROC AUC [1]",
        "one channel group alone",
        ref=0.5,
    )
    axes[0].set_xlim(0.45, max(0.55, float(single["auc_hi"].max()) + 0.02))
    bars(
        axes[1],
        list(top["subset"]),
        top["auc_mean"].to_numpy(),
        top["auc_lo"].to_numpy(),
        top["auc_hi"].to_numpy(),
        "held-out ROC AUC [1]",
        "best channel subsets",
    )
    lo_ = float(top["auc_lo"].min())
    axes[1].set_xlim(lo_ - 0.02, float(top["auc_hi"].max()) + 0.01)
    bars(
        axes[2],
        groups,
        permutation["importance_mean"].to_numpy(),
        permutation["importance_lo"].to_numpy(),
        permutation["importance_hi"].to_numpy(),
        "AUC drop when the group is permuted [1]",
        "permutation importance (all groups)",
        ref=0.0,
    )
    n = int(ablation["n_splits"].iloc[0])
    fig.suptitle(f"channel importance, 95 % corrected CV intervals over {n} splits", fontsize=11)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=REPORT_DPI)
    plt.close(fig)


def summarise_findings(ablation: pd.DataFrame, permutation: pd.DataFrame) -> str:
    """Markdown: what each channel group carries (alone, permuted, left out)."""
    groups = list(permutation["group"])
    loo = _leave_one_out(ablation, groups)
    single = ablation[ablation["n_groups"] == 1].set_index("subset")
    full = ablation[ablation["n_groups"] == len(groups)].iloc[0]
    best = ablation.sort_values("auc_mean", ascending=False).iloc[0]
    lines = [
        "| group | AUC alone (95 % CI) | permutation AUC drop (95 % CI) | "
        "full − without it | carries information? |",
        "|---|---|---|---|---|",
    ]
    for _, r in permutation.iterrows():
        g = r["group"]
        s = single.loc[g]
        significant = s["auc_lo"] > 0.5 or r["importance_lo"] > 0
        # effect size of the measures that are significant
        size = max(
            s["auc_mean"] - 0.5 if s["auc_lo"] > 0.5 else 0.0,
            r["importance_mean"] if r["importance_lo"] > 0 else 0.0,
        )
        if not significant:
            verdict = "no (CI includes chance)"
        elif size < NEGLIGIBLE_AUC:
            verdict = f"negligible (< {NEGLIGIBLE_AUC:g} AUC)"
        else:
            verdict = "yes"
        lines.append(
            f"| {g} | {s['auc_mean']:.3f} ({s['auc_lo']:.3f}–{s['auc_hi']:.3f}) | "
            f"{r['importance_mean']:+.4f} ({r['importance_lo']:+.4f} to "
            f"{r['importance_hi']:+.4f}) | {loo[g]:+.4f} | "
            f"{verdict} |"
        )
    lines += [
        "",
        f"All groups: AUC {full['auc_mean']:.3f} ({full['auc_lo']:.3f}–{full['auc_hi']:.3f}); "
        f"best subset: {best['subset']} with {best['auc_mean']:.3f} "
        f"({best['auc_lo']:.3f}–{best['auc_hi']:.3f}).",
        "A group carries information when its AUC alone is above 0.5 or its permutation "
        "importance above 0 at the 95 % level; it is negligible when the significant effects "
        f"(AUC alone − 0.5, permutation drop) stay below {NEGLIGIBLE_AUC:g}. "
        "Permutation importance overstates groups that are correlated with others "
        "(the model leans on their differences); the leave-one-out column is the "
        "information no other group carries.",
    ]
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class ImportanceResult:
    """What :func:`importance_study` wrote: the two tables, the findings text, the files."""

    ablation: pd.DataFrame
    permutation: pd.DataFrame
    findings: str
    files: tuple[Path, ...]
    seconds: float


def importance_study(
    scene: Scene,
    out_dir: str | Path,
    settings: ImportanceSettings | None = None,
    *,
    sweep: str | Scene | None = "sweep",
    progress: Callable[[Iterable], Iterable] | None = None,
) -> ImportanceResult:
    """``brushmap importance``: both studies on ``scene``, written to ``out_dir``.

    Writes ``ablation.csv``, ``permutation.csv``, ``importance.png`` and ``findings.md``.
    ``sweep`` adds the sweep channels of that scene's protocol (None: the scene's own).
    """
    import time

    settings = settings or ImportanceSettings()
    if not scene.populations:
        raise ValueError(f"scene {scene.name!r}: has no [population.*] tables")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table, channels, floors = importance_population(scene, settings.n_cells, settings.seed, sweep)
    t0 = time.perf_counter()
    abl, perm = ablation_and_permutation(table, channels, floors, settings, progress=progress)
    files = (out / "ablation.csv", out / "permutation.csv", out / "importance.png")
    write_table(abl, files[0])
    write_table(perm, files[1])
    plot_importance(abl, perm, files[2])
    sweep_name = sweep.name if isinstance(sweep, Scene) else sweep
    seconds = time.perf_counter() - t0
    text = (
        f"# Channel importance — scene {scene.name}\n\n"
        f"{settings.n_cells} cells, {settings.repeats}×{settings.folds}-fold CV, "
        f"classifier {settings.method}, seed {settings.seed}"
        + (f", sweep channels from scene {sweep_name}" if sweep_name else "")
        + f"; {seconds:.0f} s.\n\n"
        + summarise_findings(abl, perm)
    )
    write_text(text, out / "findings.md")
    return ImportanceResult(abl, perm, text, (*files, out / "findings.md"), seconds)
