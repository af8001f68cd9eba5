"""Synthetic populations of normal and cancerous cells (MODEL.md §7).

Each class of the scene's ``[population.*]`` tables gives, per parameter, a
log-normal distribution (median and σ of the log; ``{mean, sd}`` entries are
moment-matched). Parameters a class does not list take the scene's ``[cell]``
defaults. Labels are drawn with the class priors.

Noise model: :mod:`brushmap.data.synthetic.noise` (MODEL.md §7 revised: an HF component is a
complex amplitude with complex Gaussian noise, a gain error and a phase error, so the
phase sd grows as σ_A/A).

Two-stage brushes: the generic columns (``brush_stiffness_stage2_N_per_m``,
``critical_brush_strain``) and the double-brush columns (``short_brush_*``) are
written only when some class (or the scene's ``[cell]``) gives them. When one
class gives k_b2 and another does not, the other's cells get k_b2 = k_b (single
stage), so that the column has no missing values.

Reproducibility: one ``numpy.random.SeedSequence(seed)`` is split into
independent streams for labels, parameters and noise; the same seed gives the
same table. The random streams (PCG64, ziggurat normals) are platform-independent
by NumPy's policy; the float arithmetic after them (exp, the forward model) is
deterministic for one NumPy build, and could differ in the last bits between
builds whose SIMD math routines differ. CSV is written with 17 significant digits,
so equal values give a byte-identical file.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ...forward.cell import CellParams
from ...forward.features import CHUNK_SIZE, RoutePlan, plan_routes, route_chunks
from ...scene import Scene, SceneError
from .noise import add_feature_noise
from .params import PARAM_COLUMNS, cell_params_from_table, derived_columns

__all__ = [
    "CHUNK_SIZE",
    "FeatureTable",
    "features_table",
    "features_with_noise",
    "make_population",
    "sample_parameters",
]

#: Cells per call of the feature computation, per route (memory bound of each route;
#: :data:`brushmap.forward.features.CHUNK_SIZE`).
CHUNK_SIZE = CHUNK_SIZE


_PARAM_INDEX = {name: j for j, name in enumerate(PARAM_COLUMNS)}


def _class_medians(scene: Scene, pops, idx: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell median and σ_log of every parameter, shape (n_params, n)."""
    med = np.empty((len(PARAM_COLUMNS), n))
    sig = np.zeros((len(PARAM_COLUMNS), n))
    for j, name in enumerate(PARAM_COLUMNS):
        for k, p in enumerate(pops):
            sel = idx == k
            if name in p.params:
                med[j, sel] = p.params[name].median
                sig[j, sel] = p.params[name].sigma_log
            else:
                dv = getattr(scene.cell, name)
                med[j, sel] = np.nan if dv is None else dv
    return med, sig


def sample_parameters(
    scene: Scene, n: int, rng: np.random.Generator, labels: np.ndarray | None = None
) -> pd.DataFrame:
    """Draw ``n`` cells from the scene's populations.

    Returns a DataFrame with ``cell_id``, ``label`` and every parameter column.
    ``labels`` (array of class labels) fixes the classes instead of drawing them.
    A power-law scene is refused (MODEL.md §7's populations are SLS cells).
    """
    from ...forward.power_law_segmented import refuse_power_law

    refuse_power_law(
        scene,
        "the synthetic populations",
        "MODEL.md §7: the populations draw the SLS e0, e1, alpha of JJ012",
        route_hint=False,
    )
    pops = scene.populations
    if not pops:
        raise SceneError(f"{scene.source}: scene {scene.name!r} has no [population.*] tables")
    names = [p.label for p in pops]
    rng_lab, rng_par = rng.spawn(2)
    if labels is None:
        priors = np.array([p.prior for p in pops])
        idx = rng_lab.choice(len(pops), size=n, p=priors)
    else:
        labels = np.asarray(labels).astype(str)
        unknown = sorted(set(labels.tolist()) - set(names))
        if unknown:
            raise ValueError(
                f"labels: {unknown[0]!r} is not a class of scene {scene.name!r} "
                f"(classes: {', '.join(names)})"
            )
        if labels.shape != (n,):
            raise ValueError(f"labels: expected {n} labels, got shape {labels.shape}")
        idx = pd.Categorical(labels, categories=names).codes.astype(np.int64)
    cols: dict[str, np.ndarray] = {}
    z = rng_par.standard_normal((len(PARAM_COLUMNS), n))
    med_all, sig_all = _class_medians(scene, pops, idx, n)
    # A double brush needs its short brush shorter than its long one; the log-normal
    # tails allow the opposite (about 1 draw in 3 million for the cervical scene).
    # Such cells are redrawn (rejection sampling, so the distribution is the log-normal
    # conditioned on a valid brush); the redraws come from the same stream.
    jl, js = _PARAM_INDEX["brush_length_m"], _PARAM_INDEX["short_brush_length_m"]
    jd = _PARAM_INDEX["short_brush_density_per_m2"]
    for _ in range(100):
        val = med_all * np.exp(sig_all * z)
        bad = (val[jd] > 0) & (val[js] >= val[jl])
        if not bad.any():
            break
        z[:, bad] = rng_par.standard_normal((len(PARAM_COLUMNS), int(bad.sum())))
    for j, name in enumerate(PARAM_COLUMNS):
        cols[name] = med_all[j] * np.exp(sig_all[j] * z[j])
    # a generic two-stage law is only written when some class gives one; classes
    # without it are single-stage (k_b2 = k_b)
    kb2 = cols["brush_stiffness_stage2_N_per_m"]
    cols["brush_stiffness_stage2_N_per_m"] = np.where(
        np.isnan(kb2), cols["brush_stiffness_N_per_m"], kb2
    )
    given = {name for p in pops for name in p.params}
    for name in ("brush_stiffness_stage2_N_per_m", "critical_brush_strain"):
        default = getattr(scene.cell, name)
        if name not in given and (default is None or np.isinf(default)):
            del cols[name]
    # likewise a double brush: no short-brush columns when no class has a short brush
    if not given & {"short_brush_density_per_m2", "short_brush_length_m"} and (
        scene.cell.short_brush_density_per_m2 == 0
    ):
        del cols["short_brush_density_per_m2"], cols["short_brush_length_m"]
    df = pd.DataFrame(
        {"cell_id": np.arange(n), "label": np.array(names, dtype=object)[idx], **cols}
    )
    return df


@dataclass(frozen=True)
class FeatureTable:
    """Features of a parameter table: ``features`` (name → array per row), the route
    ``plan`` that served every row, and ``notes`` (why some rows have NaN channels:
    never a silent NaN)."""

    features: dict[str, np.ndarray]
    plan: RoutePlan
    notes: tuple[str, ...]
    #: largest quasi-static indentation over l_b + l_v per row (MODEL.md §11), or None
    #: where it is not computed (a protocol the indentation's route refuses: noted)
    indentation_fraction: np.ndarray | None = None

    def admissibility_columns(self, scene: Scene) -> dict[str, np.ndarray]:
        """``indentation_fraction`` and ``admissible`` (1 within ``[cell]
        max_indentation_fraction``, else 0) per row; empty where not computed."""
        if self.indentation_fraction is None:
            return {}
        f = self.indentation_fraction
        return {
            "indentation_fraction": f,
            "admissible": (f <= scene.cell.max_indentation_fraction).astype(np.int64),
        }


def features_table(
    scene: Scene,
    cell: CellParams,
    *,
    route: str | None = None,
    names=None,
    chunk_size: int | None = None,
    runner: Callable | None = None,
    progress: Callable[[Iterable, int], Iterable] | None = None,
    run_dir=None,
    manifest: dict | None = None,
) -> FeatureTable:
    """The scene's noise-free features of every cell, computed in chunks of one route.

    The library function behind ``brushmap features`` and the populations. The route
    plan (:func:`brushmap.forward.features.plan_routes`; ``auto``: steady where valid,
    exact elsewhere, none for cells no route represents) splits the cells into chunks
    of at most ``chunk_size`` (default :data:`CHUNK_SIZE` of the route). ``runner(fn,
    tasks, run_dir=, manifest=)`` runs them elsewhere (the batch runner; a run folder
    makes the run resumable); ``progress`` wraps the chunks of an in-process run.

    Raises
    ------
    RouteError
        ``--route steady`` on a cell outside its validity (naming the cell, ``names[i]``).
    """
    from ...tasks import features_chunk

    plan = plan_routes(scene, cell, route, names=names)
    chunks = route_chunks(plan, chunk_size)
    # under auto the exact route (reference under a curved tip) is the fallback: a cell it
    # refuses too gets NaN, noted
    lenient = plan.requested == "auto" and scene.protocol.kind != "segmented"
    routes = [f"{r}-lenient" if lenient and r in ("exact", "reference") else r for r, _ in chunks]
    tasks = [(scene, cell.take(idx), r) for r, (_, idx) in zip(routes, chunks, strict=True)]
    if runner is not None:
        # chunks on a scheduler (brushmap.batch): same numbers, in order
        kw = {} if run_dir is None else {"run_dir": run_dir, "manifest": manifest}
        parts = runner(features_chunk, tasks, **kw)
    else:
        it = progress(tasks, len(tasks)) if progress is not None else tasks
        parts = [features_chunk(t) for t in it]
    feats = {}
    for k in parts[0] if parts else scene.features:
        feats[k] = np.full(cell.n_cells, np.nan)  # cells no route serves stay NaN
        for (_, idx), part in zip(chunks, parts, strict=True):
            feats[k][idx] = part[k]
    notes = []
    refused_all = np.zeros(cell.n_cells, dtype=bool)
    lost = int((plan.route == "none").sum())
    if lost:
        notes.append(
            f"{lost} of {cell.n_cells} cells change brush stage during the modulation "
            "segments, which no route represents: their features are NaN"
        )
    if lenient and feats:
        first = next(iter(feats.values()))
        for fb in ("exact", "reference"):
            refused = np.isnan(first) & (plan.route == fb)
            refused_all |= refused
            if refused.any():
                why = (
                    "e.g. a brush chattering on its critical stress"
                    if fb == "exact"
                    else "e.g. a curved tip the dithering lifts off the cell"
                )
                notes.append(
                    f"{int(refused.sum())} of {cell.n_cells} cells are refused by the {fb} "
                    f"route too ({why}): their features are NaN"
                )
    nan_qs = (
        np.isnan(feats["qs_force_N"]) & (plan.route != "none") & ~refused_all
        if "qs_force_N" in feats
        else np.zeros(cell.n_cells, dtype=bool)
    )
    if nan_qs.any():
        notes.append(
            f"{int(nan_qs.sum())} of {cell.n_cells} cells do not reach the scene's "
            "qs_indentation_m before the end of the approach: their qs_force_N is NaN"
        )
    frac = _indentation_fraction(scene, cell, notes)
    return FeatureTable(feats, plan, tuple(notes), frac)


def _indentation_fraction(scene: Scene, cell: CellParams, notes: list[str]) -> np.ndarray | None:
    """Largest indentation over l_b + l_v per cell (MODEL.md §11), notes on cells beyond
    ``[cell] max_indentation_fraction`` and on scenes where it is not computed."""
    from ...forward.admissible import AdmissibilityError, indentation_fraction
    from ...forward.system import RouteError

    try:
        frac = indentation_fraction(scene, cell)
    except (AdmissibilityError, RouteError) as e:
        # the route refuses (a brush chattering on σ_c, a curved approach that never
        # triggers; forward/admissible.py): the columns are absent, and the note says why
        notes.append(f"indentation_fraction: not computed ({e})")
        return None
    lim = scene.cell.max_indentation_fraction
    over = int((frac > lim).sum())
    if over:
        notes.append(
            f"{over} of {cell.n_cells} cells are indented beyond max_indentation_fraction = "
            f"{lim:g} of l_b + l_v (up to {np.max(frac):.3g}; MODEL.md §11): outside the "
            "small-strain model, admissible = 0"
        )
    return frac


def features_with_noise(
    scene: Scene,
    df: pd.DataFrame,
    rng_noise: np.random.Generator,
    *,
    noisy: bool = True,
    route: str = "auto",
    progress: Callable[[Iterable, int], Iterable] | None = None,
    src: str = "population",
    runner: Callable | None = None,
) -> pd.DataFrame:
    """Add derived moduli and the scene's (noisy) features to a parameter table.

    Features by :func:`features_table`; noise is drawn once for the whole table, so the
    result does not depend on the chunking. The split is in ``out.attrs["route_split"]``
    (cells per route), the notes on NaN channels in ``out.attrs["notes"]``.
    """
    cell = cell_params_from_table(df.drop(columns=["label"]), scene.cell, src=src)
    out = df.copy()
    for k, v in derived_columns(cell).items():
        out[k] = v
    names = df["cell_id"].to_numpy() if "cell_id" in df else None
    ft = features_table(scene, cell, route=route, names=names, runner=runner, progress=progress)
    feats = ft.features
    if ft.notes:
        out.attrs["notes"] = list(ft.notes)
    if noisy:
        feats = add_feature_noise(feats, scene.noise, rng_noise)
    for k, v in feats.items():
        out[k] = v
    for k, v in ft.admissibility_columns(scene).items():
        out[k] = v
    out.attrs["route_split"] = ft.plan.split()
    if scene.measured.brush_model == "steric":
        _add_brush_channels(scene, out, rng_noise if noisy else None)
    return out


def _add_brush_channels(scene: Scene, out: pd.DataFrame, rng: np.random.Generator | None) -> None:
    """The steric brush fit's channels (MODEL.md §13): each cell's force curve simulated
    with the scene's instrument and fitted by the code that reads measured curves
    (:func:`brushmap.data.afm.brush_fit.simulate_brush_features`). The curve carries its
    own noise (the lever's thermal noise), so no feature noise is added on top; the
    curve noise comes from a child stream of ``rng`` (``None``: noise-free curves)."""
    from ..afm.brush_fit import BRUSH_CHANNELS, simulate_brush_features

    child = None if rng is None else rng.spawn(1)[0]
    fit = simulate_brush_features(scene, out, child)
    for k in BRUSH_CHANNELS:
        out[k] = fit.values[k]
    flagged = [f for f in fit.flags if f != "ok"]
    if flagged:
        from collections import Counter

        counts = Counter(r for f in flagged for r in f.split(";"))
        out.attrs.setdefault("notes", []).append(
            f"steric brush fit: {len(flagged)} of {len(out)} curves flagged: "
            + ", ".join(f"{k} ({n})" for k, n in counts.most_common())
        )


def make_population(
    scene: Scene,
    n: int,
    seed: int,
    *,
    noisy: bool = True,
    route: str = "auto",
    progress: Callable[[Iterable, int], Iterable] | None = None,
) -> pd.DataFrame:
    """A synthetic population: truth, derived moduli and (noisy) features per cell.

    Parameters
    ----------
    scene : Scene
        With ``[population.*]`` tables (e.g. the built-in ``cervical``).
    n : int
        Number of cells (≥ 1).
    seed : int
        Seed (≥ 0) of one ``SeedSequence``; the same seed gives the same table.
    noisy : bool
        Add the scene's feature noise (``False``: the forward model's values).
    route : str
        Solver route of the dynamic features (``auto``: steady where valid, exact
        elsewhere; ``steady``, ``exact``, ``reference``).
    progress : callable, optional
        ``progress(chunks, total)`` wraps the feature chunks (a progress bar).

    Returns
    -------
    DataFrame
        ``cell_id``, ``label``, the parameters, ``brush_modulus_Pa``,
        ``effective_brush_modulus_Pa``, then the scene's features.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n = {n!r}: a population needs a whole number ≥ 1 of cells")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed = {seed!r}: expected a whole number ≥ 0")
    ss = np.random.SeedSequence(int(seed))
    rng_pop, rng_noise = (np.random.default_rng(s) for s in ss.spawn(2))
    df = sample_parameters(scene, int(n), rng_pop)
    return features_with_noise(scene, df, rng_noise, noisy=noisy, route=route, progress=progress)
