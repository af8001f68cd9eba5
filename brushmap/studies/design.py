"""Protocol design: which measurement separates normal from cancerous cells best.

``brushmap design`` evaluates a grid of protocols — variants of a scene's force-clamp
protocol (indentation step z₀, approach speed v, dither frequency f and amplitude A,
record length T, …) — by two numbers each, computed under that protocol's features and
its noise model (MODEL.md §6–7):

``auc_ceiling``
    the Bayes-optimal ROC AUC between the scene's ``normal`` and ``cancer`` populations
    (:func:`brushmap.studies.ceiling.bayes_posterior`, the machinery of ``brushmap
    ceiling``) on ``n_cells`` held-out cells, with a 95 % interval: a bootstrap over
    the held-out cells (the dominant part) widened by the Monte Carlo spread of
    independent ceiling estimates (added in quadrature).
``contraction_lambda_Eb``
    the posterior contraction 1 − var_post/var_prior of log λE_b (stage 1), averaged
    over the same cells, from the Laplace (Fisher) approximation at each cell's true
    parameters: in the standardised log-parameters z of its class (prior N(0, I)),
    P = I + Jᵀ diag(1/sd²) J with J = ∂f/∂z by central differences of the forward
    model, and log λE_b = const + gᵀz. It says how well the protocol pins the brush
    down, which the AUC alone does not.

Admissibility (MODEL.md §11): every protocol also reports ``max_indentation_fraction``,
the largest quasi-static indentation Δd = z − w(l) over l_b + l_v of its held-out cells
(:mod:`brushmap.forward.admissible`), and ``admissible`` (that fraction ≤ the scene's
``[cell] max_indentation_fraction``, default 0.2). Only admissible protocols are scored
and ranked; an inadmissible one is listed with NaN scores and drawn grey
("inadmissible") in the heat map. (The review of issue 21: the old best protocol, z₀ =
10 µm and v = 2.5 µm/s, drove the piezo 30 µm into a 10.4 µm cell, a strain of 2.8.)

Cells that no route serves under a protocol (the exact route refuses a brush chattering
on its critical stress) leave its held-out set and its Fisher cells; ``n_unserved`` counts
them.

Under a curved tip the design does not use the reference route (**Decision**, issue 21
§1): ``auto`` would send every cell and ceiling draw the steady route refuses (e.g. a
dither not small against the operating indentation, :func:`~brushmap.forward.validity.
contact_steady_validity`) to the nonlinear contact in full, seconds to minutes a cell —
one protocol of the sphere's grid ran for over an hour on 44 such draws. Instead those
draws and held-out cells are left out (:func:`brushmap.studies.ceiling.
features_without_fallback`; the ceiling's draws keep zero weight and count in M, so the
posterior is the exact Bayes posterior of a cell known to lie in the steady route's
domain V, and only held-out cells in V are scored). The score is then the ceiling of the
sub-population in V, and the row says how much it leaves out: ``refused_fraction_normal``
/ ``_cancer`` (the share of each class's prior outside V, from the ceiling's draws, mean
over the repeats) and ``n_refused_cells`` (held-out cells left out). A protocol is
**ranked** (``ranked``) only when it is admissible and both refused fractions, and the
share of held-out cells left out, are at most ``DesignSettings.max_refused_fraction``
(default 0.01); one whose draws are mostly
refused is listed with its sub-population score and not ranked. Why 1 %: the AUC is a
mean over (cancer, normal) pairs, so removing shares ε_c and ε_n of the classes moves it
by at most the share of pairs touched, 1 − (1 − ε_c)(1 − ε_n) ≤ 0.02 at the limit, below
the ≈ ±0.02 bootstrap half-width of 2000 held-out cells. The column keeps ``auto`` (its
fallback, the exact route, is affordable), so its fractions are 0 and its results are
unchanged.

Every protocol also reports ``stage2_fraction_cancer`` / ``_normal``: the share of cells
whose brush reaches its second stage during the record (quasi-static closed form):
the short brush of the cancerous cells (Sokolov's double brush, MODEL.md §3) engages
only at ≈ 390 Pa, far above the few Pa of the default record, so under the default
protocol cancer-double and cancer-long-only cells give the same features.

Common random numbers: every protocol sees the same held-out cells (the same
parameters and the same standard-normal noise draws, ``make_population`` with one
seed) and the same ceiling draws, so differences between protocols are not
differences between samples.

Default grid (≥ 30 protocols, the scene's own among them): the full factorial of
z₀ ∈ {0, 1, 4, 10} µm × v ∈ {25, 250, 2500} nm/s × f ∈ {40, 100, 200} Hz at the scene's
A and T, plus A ∈ {2, 50} nm and T ∈ {2, 32} s one at a time — 40 protocols. The band
follows f (``band_Hz`` = max(the scene's, 2f) up to Nyquist). ``--vary KEY=v1,v2,…``
replaces the default grid by the Cartesian product of the given keys (any numeric
``[protocol]`` or ``[cantilever]`` key, ``protocol.`` prefix optional). Under a curved tip
(``[contact] shape`` sphere, cone, pyramid; MODEL.md §10) z₀ = 0 is replaced by 200 nm
(:data:`DEFAULT_GRID_CURVED`, Decision there), the indentation is the Lee–Radok path's
(:mod:`brushmap.forward.admissible`) and the stage-2 shares follow the mean contact
pressure.

The grid runs on the batch runner (one protocol a task; sync, local or tcp).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace

import numpy as np
import pandas as pd

from ..classify.metrics import classification_metrics
from ..data.synthetic.noise import add_feature_noise, feature_noise_sd
from ..data.synthetic.params import cell_params_from_table
from ..data.synthetic.population import make_population, sample_parameters
from ..forward.admissible import contact_quasistatic_path, indentation_fraction
from ..forward.cantilever import beam_properties
from ..forward.features import scene_features
from ..forward.quasistatic import quasistatic_response
from ..scene import Cantilever, Protocol, Scene, SceneError, check_protocol
from .ceiling import (
    CeilingSettings,
    bayes_posterior,
    class_parameters,
    features_without_fallback,
    varying_parameters,
)

__all__ = [
    "DEFAULT_GRID",
    "DEFAULT_GRID_CURVED",
    "DesignSettings",
    "DesignError",
    "design_grid",
    "evaluate_protocol",
    "parse_vary",
    "protocol_variant",
    "run_design",
]

#: Grids larger than this need an explicit confirmation (``--yes``).
MAX_PROTOCOLS = 10_000

#: Route of the design's forward features (the steady route where it is valid).
ROUTE = "auto"


class DesignError(ValueError):
    """A bad ``--vary`` key or value list, or a grid that is too large."""


_NUMERIC_KEYS = {
    **{
        f"protocol.{f.name}": "protocol"
        for f in fields(Protocol)
        if f.name not in ("kind", "segments")
    },
    **{f"cantilever.{f.name}": "cantilever" for f in fields(Cantilever)},
}

#: The default grid: a factorial over (z₀, v, f) plus A and T one at a time.
DEFAULT_GRID = {
    "factorial": {
        "protocol.step_m": (0.0, 1e-6, 4e-6, 10e-6),
        "protocol.velocity_m_per_s": (25e-9, 250e-9, 2.5e-6),
        "protocol.dither_frequency_Hz": (40.0, 100.0, 200.0),
    },
    "one_at_a_time": {
        "protocol.dither_amplitude_m": (2e-9, 50e-9),
        "protocol.record_s": (2.0, 32.0),
    },
}


#: The default grid of a curved tip (sphere, cone, pyramid): :data:`DEFAULT_GRID` with
#: z₀ = 0 replaced by 200 nm. **Decision:** a curved contact that starts at the contact
#: point has no stiffness there and the dithering lifts the tip off the cell; the steady
#: route refuses such cells and ``auto`` sends every one of them (and every ceiling draw)
#: to the reference route, hours a protocol. Pre-indented by 200 nm every cell of the
#: cervical priors is on the steady route (the accuracy study's pre-indented record,
#: docs/accuracy.md "Contact shapes"). The scene's own protocol stays the default row.
DEFAULT_GRID_CURVED = {
    "factorial": {
        **DEFAULT_GRID["factorial"],
        "protocol.step_m": (200e-9, 1e-6, 4e-6, 10e-6),
    },
    "one_at_a_time": DEFAULT_GRID["one_at_a_time"],
}


@dataclass(frozen=True)
class DesignSettings:
    """Sizes and seeds of a design study.

    ``n_cells`` held-out cells per protocol (both classes, the scene's priors);
    ``n_draws`` ceiling draws per class; ``repeats`` independent ceiling estimates;
    ``n_fisher`` cells per class for the contraction; ``seed`` of the held-out cells.

    Decision (``n_draws`` = 2¹³, two repeats): the posterior averages both repeats (2¹⁴
    draws a class in all); one repeat's Monte Carlo sd of the AUC is 0.001–0.004 against
    a bootstrap half-width of ≈ 0.02, and 2¹⁴ draws a repeat moved the AUC of the
    default, the z₀ = 0 / v = 2.5 µm/s and the best protocol by 0.0010, 0.0017 and
    0.0006 while costing 1.6 × the time (the switching cells of the exact route dominate).

    The table's ``auc_ceiling_repeats`` (the mean of the repeats' own AUCs) beside
    ``auc_ceiling`` (the AUC of their averaged posterior) is a check of the Monte Carlo:
    they agree within 0.003 on the column's and the sphere's grids; a larger gap is
    warned of in design.md (it found the sphere's phases wrapping at ±π, where the
    averaged posterior rose 0.04 above each repeat's own AUC;
    :func:`brushmap.studies.ceiling.recentre_phases`).

    ``max_refused_fraction``: under a curved tip, the largest share of either class's
    prior outside the steady route's validity with which a protocol is still ranked
    (module docstring, Decision: 0.01).
    """

    n_cells: int = 2000
    n_draws: int = 2**13
    repeats: int = 2
    n_fisher: int = 200
    seed: int = 2026
    n_boot: int = 400
    max_refused_fraction: float = 0.01

    def __post_init__(self) -> None:
        if self.n_cells < 50:
            raise DesignError(f"n_cells {self.n_cells}: need at least 50 held-out cells")
        if self.repeats < 1 or self.n_draws < 2 or self.n_fisher < 2:
            raise DesignError("repeats ≥ 1, n_draws ≥ 2 and n_fisher ≥ 2 are needed")
        if not 0.0 <= self.max_refused_fraction < 1.0:
            raise DesignError(
                f"max_refused_fraction = {self.max_refused_fraction}: must be in [0, 1)"
            )


def _canonical_key(key: str) -> str:
    k = key.strip()
    if "." not in k:
        k = f"protocol.{k}"
    if k not in _NUMERIC_KEYS:
        raise DesignError(
            f"vary {key!r}: unknown key; known: "
            + ", ".join(sorted(n.split(".", 1)[1] for n in _NUMERIC_KEYS if n.startswith("prot")))
            + " (protocol) and cantilever.<key>"
        )
    return k


def parse_vary(items: Sequence[str]) -> dict[str, tuple[float, ...]]:
    """``["step_m=0,1e-6", …]`` → ``{"protocol.step_m": (0.0, 1e-6), …}``.

    Raises
    ------
    DesignError
        An item without ``=``, an unknown key, a key given twice, or an empty or
        non-numeric value list (the message names the item).
    """
    out: dict[str, tuple[float, ...]] = {}
    for item in items:
        if "=" not in item:
            raise DesignError(f"vary {item!r}: expected KEY=v1,v2,…")
        key, values = item.split("=", 1)
        k = _canonical_key(key)
        if k in out:
            raise DesignError(f"vary {item!r}: {k} is given twice")
        parts = [v.strip() for v in values.split(",")]
        if not parts or any(v == "" for v in parts):
            raise DesignError(f"vary {item!r}: empty value list")
        try:
            vals = tuple(float(v) for v in parts)
        except ValueError:
            raise DesignError(f"vary {item!r}: values must be numbers") from None
        if not all(math.isfinite(v) for v in vals):
            raise DesignError(f"vary {item!r}: values must be finite")
        out[k] = vals
    return out


def design_grid(scene: Scene, vary: dict[str, tuple[float, ...]] | None = None) -> list[dict]:
    """The protocols to evaluate, as ``{key: value}`` overrides of the scene's protocol.

    The scene's own protocol (no override) is always the first row.
    """
    if scene.protocol.kind != "force-clamp":
        raise DesignError(
            f"{scene.source}: design varies a force-clamp protocol; scene {scene.name!r} is "
            f"{scene.protocol.kind!r}"
        )
    rows: list[dict] = [{}]
    if vary:
        keys = list(vary)
        rows += [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*vary.values())]
    else:
        grid = DEFAULT_GRID if scene.contact.shape == "column" else DEFAULT_GRID_CURVED
        fac = grid["factorial"]
        keys = list(fac)
        rows += [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*fac.values())]
        for k, vals in grid["one_at_a_time"].items():
            rows += [{k: v} for v in vals]
    # drop overrides equal to the scene's values and duplicate protocols
    seen, out = set(), []
    for r in rows:
        r = {k: v for k, v in r.items() if _current(scene, k) != v}
        key = tuple(sorted(r.items()))
        if key not in seen:
            seen.add(key)
            out.append(r)
    return out


def _current(scene: Scene, key: str) -> float:
    sec, name = key.split(".", 1)
    v = getattr(getattr(scene, sec), name)
    return v[0] if isinstance(v, tuple) else v


def protocol_variant(scene: Scene, overrides: dict) -> Scene:
    """The scene with ``overrides`` applied; the band follows the dither frequency.

    Raises
    ------
    DesignError
        The variant is not a valid protocol (e.g. a record that holds no whole number
        of periods); the message names the protocol.
    """
    prot, cant = {}, {}
    for k, v in overrides.items():
        sec, name = k.split(".", 1)
        if name == "dither_frequency_Hz":
            v = (float(v),)
        (prot if sec == "protocol" else cant)[name] = v
    p = replace(scene.protocol, **prot)
    f = max(p.dither_frequency_Hz)
    band = min(max(scene.protocol.band_Hz, 2 * f), p.sample_rate_Hz / 2)
    p = replace(p, band_Hz=band)
    try:
        check_protocol(p, f"protocol {overrides or 'default'}")
        variant = replace(scene, protocol=p, cantilever=replace(scene.cantilever, **cant))
    except (SceneError, TypeError, ValueError) as e:
        raise DesignError(str(e)) from None
    return variant


def _stage2_fraction(scene: Scene, table: pd.DataFrame) -> float:
    """Share of cells whose brush is in stage 2 at some time of the quasi-static run
    (under a curved tip: of its Lee–Radok path, the stage by the mean contact pressure,
    MODEL.md §10)."""
    cell = cell_params_from_table(table, scene.cell, src="design", allow_extra=True)
    if scene.contact.shape != "column":
        path = contact_quasistatic_path(scene, cell)
        sw = np.sum([pc.n_switches for pc in path.pieces], axis=0)
        engaged = (sw > 0) | (path.pieces[-1].end_stage_index != 0)
        return float(np.mean(engaged)) if engaged.size else 0.0
    p = scene.protocol
    qs = quasistatic_response(
        cell,
        beam_properties(scene.cantilever),
        np.array([p.record_s]),
        step_m=p.step_m,
        velocity_m_per_s=p.velocity_m_per_s,
    )
    engaged = (qs.n_switches > 0) | (qs.stage == 2)
    return float(np.mean(engaged)) if engaged.size else 0.0


def _log_lambda_eb_gradient(scene: Scene, label: str) -> np.ndarray:
    """g with log λE_b = const + gᵀz in class ``label``'s standardised z."""
    pop = {p.label: p for p in scene.populations}[label]
    var = varying_parameters(scene, label)
    brush = ("brush_density_per_m2", "brush_stiffness_N_per_m", "brush_length_m", "area_ratio")
    return np.array([pop.params[k].sigma_log if k in brush else 0.0 for k in var])


def _contraction(scene: Scene, label: str, channels: list[str], n: int, seed: int) -> float:
    """Mean Laplace (Fisher) contraction of log λE_b over ``n`` cells of class ``label``."""
    var = varying_parameters(scene, label)
    g = _log_lambda_eb_gradient(scene, label)
    if not np.any(g):
        return float("nan")
    z0 = np.random.default_rng(seed).standard_normal((n, len(var)))

    def feats(z: np.ndarray) -> dict[str, np.ndarray]:
        table = class_parameters(scene, label, z)
        cell = cell_params_from_table(table, scene.cell, src="design")
        if _uses_fallback(scene):
            return scene_features(scene, cell, ROUTE)
        return features_without_fallback(scene, cell)[0]  # refused cells: NaN, dropped

    h = 1e-4
    base = feats(z0)
    sd = np.column_stack([feature_noise_sd(c, base[c], scene.noise, base) for c in channels])
    J = np.empty((n, len(channels), len(var)))
    for j in range(len(var)):
        dz = np.zeros(len(var))
        dz[j] = h
        fp, fm = feats(z0 + dz), feats(z0 - dz)
        for i, c in enumerate(channels):
            d = fp[c] - fm[c]
            if c.endswith("_rad"):
                d = np.angle(np.exp(1j * d))  # a phase difference, wrapped
            J[:, i, j] = d / (2 * h)
    Jw = J / sd[:, :, None]
    ok = np.isfinite(Jw).all(axis=(1, 2))  # cells no route serves carry NaN
    if not ok.any():
        return float("nan")
    Jw = Jw[ok]
    P = np.eye(len(var))[None] + np.einsum("nci,ncj->nij", Jw, Jw)
    v_post = np.einsum("i,nij,j->n", g, np.linalg.inv(P), g)
    return float(np.mean(1.0 - v_post / (g @ g)))


def _auc_interval(y: np.ndarray, p: np.ndarray, n_boot: int, seed: int) -> tuple[float, float]:
    """95 % bootstrap interval of the AUC over held-out cells."""
    from ..classify.metrics import _auc_fast

    rng = np.random.default_rng(seed)
    vals = np.empty(n_boot)
    for i in range(n_boot):  # each resample vectorised over cells
        idx = rng.integers(0, y.size, y.size)
        vals[i] = _auc_fast(y[idx], p[idx]) if 0 < y[idx].sum() < y.size else np.nan
    lo, hi = np.nanpercentile(vals, [2.5, 97.5])
    return float(lo), float(hi)


@dataclass(frozen=True)
class ProtocolTask:
    """One protocol of the grid (a batch-runner task)."""

    scene: Scene
    overrides: dict
    settings: DesignSettings
    channels: tuple[str, ...]


def _uses_fallback(scene: Scene) -> bool:
    """Whether ``auto`` may send refused cells to its fallback route: the column's exact
    route, yes; a curved tip's reference route, no (module docstring, Decision)."""
    return scene.contact.shape == "column"


def held_out_cells(scene: Scene, n_cells: int, seed: int) -> tuple[pd.DataFrame, np.ndarray]:
    """The protocol's held-out cells, and which of them the steady route refuses.

    The column (and any scene whose fallback is the exact route): ``make_population(scene,
    n_cells, seed, route="auto")``, nothing refused. A curved tip: the same parameters
    and the same noise draws — the table ``make_population`` gives, cell for cell (the
    noise is drawn per cell from one stream, and a refused cell's NaN features stay NaN)
    — but the cells the steady route refuses are not sent to the reference route: they
    are dropped from the returned table, and ``refused`` (one entry per drawn cell) marks
    them.

    Returns
    -------
    table : DataFrame
        ``cell_id``, ``label``, the parameters and the noisy features of the served cells.
    refused : ndarray of bool (n_cells,)
    """
    if _uses_fallback(scene) or scene.measured.brush_model == "steric":
        return make_population(scene, n_cells, seed, route=ROUTE), np.zeros(n_cells, bool)
    ss = np.random.SeedSequence(int(seed))
    rng_pop, rng_noise = (np.random.default_rng(x) for x in ss.spawn(2))
    df = sample_parameters(scene, int(n_cells), rng_pop)  # make_population's streams
    cell = cell_params_from_table(df.drop(columns=["label"]), scene.cell, src="design")
    feats, refused = features_without_fallback(scene, cell)
    out = df.copy()
    for k, v in add_feature_noise(feats, scene.noise, rng_noise).items():
        out[k] = v
    return out[~refused].reset_index(drop=True), refused


def protocol_indentation_fraction(scene: Scene, n_cells: int, seed: int) -> float:
    """Largest indentation over l_b + l_v of the protocol over its held-out cells.

    The cells are those :func:`~brushmap.data.synthetic.population.make_population` draws with the
    same seed (the same parameter stream), without their features; the indentation is
    the quasi-static Δd = z − w(l) of :func:`brushmap.forward.admissible.indentation_fraction`
    (MODEL.md §4, §11).
    """
    rng_pop = np.random.default_rng(np.random.SeedSequence(int(seed)).spawn(2)[0])
    df = sample_parameters(scene, int(n_cells), rng_pop)
    cell = cell_params_from_table(df.drop(columns=["label"]), scene.cell, src="design")
    return float(np.max(indentation_fraction(scene, cell)))


def evaluate_protocol(task: ProtocolTask) -> dict:
    """Ceiling AUC with its interval, contraction and stage-2 shares of one protocol.

    An inadmissible protocol (its largest indentation over l_b + l_v above the scene's
    ``[cell] max_indentation_fraction``, MODEL.md §11) is not evaluated further: its row
    has ``admissible = False`` and NaN scores (Decision: the issue lets them be listed
    without the ceiling, and the ceiling of a protocol outside the model's small-strain
    domain would rank a physically meaningless number).
    """
    s = task.settings
    sc = protocol_variant(task.scene, task.overrides)
    channels = list(task.channels) or [c for c in sc.features if c != "peak_interval_Hz"]
    channels = [c for c in channels if c in sc.features]
    frac = protocol_indentation_fraction(sc, s.n_cells, s.seed)
    admissible = bool(frac <= sc.cell.max_indentation_fraction)
    head = {k.split(".", 1)[1]: _current(sc, k) for k in sorted(_GRID_COLUMNS)}
    if not admissible:
        nan = float("nan")
        return {
            **head,
            "auc_ceiling": nan,
            "auc_ceiling_lo": nan,
            "auc_ceiling_hi": nan,
            "auc_ceiling_mc_sd": nan,
            "auc_ceiling_repeats": nan,
            "contraction_lambda_Eb": nan,
            "stage2_fraction_cancer": nan,
            "stage2_fraction_normal": nan,
            "channels": ",".join(channels),
            "n_unserved": 0,
            "is_default": not task.overrides,
            "max_indentation_fraction": frac,
            "admissible": False,
            "refused_fraction_normal": nan,
            "refused_fraction_cancer": nan,
            "n_refused_cells": 0,
            "ranked": False,
        }
    fallback = _uses_fallback(sc)
    test, refused_cells = held_out_cells(sc, s.n_cells, s.seed)
    # cells no route serves (NaN channels, noted by the population) leave the test set
    served = test[channels].notna().all(axis=1).to_numpy()
    n_unserved = int((~served).sum())
    test = test[served].reset_index(drop=True)
    y = (test["label"] == "cancer").to_numpy().astype(np.int64)
    posts, aucs, refused = [], [], []
    for r in range(s.repeats):
        cs = CeilingSettings(n_draws=s.n_draws, seed=s.seed + 1000 * r, fallback=fallback)
        post = bayes_posterior(sc, test, channels, cs)
        p = post["p_bayes"].to_numpy()
        refused.append(post.attrs["refused_draw_fraction"])
        posts.append(p)
        aucs.append(classification_metrics(y, p)["auc"])
    ref_n = float(np.mean([r["normal"] for r in refused]))
    ref_c = float(np.mean([r["cancer"] for r in refused]))
    p_mean = np.mean(posts, axis=0)
    auc = classification_metrics(y, p_mean)["auc"]
    lo, hi = _auc_interval(y, p_mean, s.n_boot, s.seed)
    mc_sd = float(np.std(aucs, ddof=1)) if s.repeats > 1 else 0.0
    half_lo, half_hi = math.hypot(auc - lo, mc_sd), math.hypot(hi - auc, mc_sd)
    cancer, normal = test[test["label"] == "cancer"], test[test["label"] == "normal"]
    row = {
        **head,
        "auc_ceiling": auc,
        "auc_ceiling_lo": auc - half_lo,
        "auc_ceiling_hi": auc + half_hi,
        "auc_ceiling_mc_sd": mc_sd,
        "auc_ceiling_repeats": float(np.mean(aucs)),
        "contraction_lambda_Eb": float(
            np.nanmean(
                [
                    _contraction(sc, lab, channels, s.n_fisher, s.seed + 17 * j)
                    for j, lab in enumerate(("normal", "cancer"))
                ]
            )
        ),
        "stage2_fraction_cancer": _stage2_fraction(sc, cancer.drop(columns=["label"])),
        "stage2_fraction_normal": _stage2_fraction(sc, normal.drop(columns=["label"])),
        "channels": ",".join(channels),
        "n_unserved": n_unserved,
        "is_default": not task.overrides,
        "max_indentation_fraction": frac,
        "admissible": True,
        "refused_fraction_normal": ref_n,
        "refused_fraction_cancer": ref_c,
        "n_refused_cells": int(refused_cells.sum()),
        "ranked": bool(max(ref_n, ref_c, refused_cells.mean()) <= s.max_refused_fraction),
    }
    return row


#: Protocol columns of design.csv (the keys the default grid varies, plus the rest).
_GRID_COLUMNS = (
    "protocol.step_m",
    "protocol.velocity_m_per_s",
    "protocol.dither_frequency_Hz",
    "protocol.dither_amplitude_m",
    "protocol.record_s",
    "protocol.band_Hz",
)


def ranked_rows(df: pd.DataFrame) -> pd.Series:
    """Which rows of a design table are ranked: ``ranked`` (admissible and served by the
    steady route, module docstring), or ``admissible`` in a table written before it."""
    col = "ranked" if "ranked" in df else "admissible" if "admissible" in df else None
    return df[col].astype(bool) if col else pd.Series(True, index=df.index)


def influence(df: pd.DataFrame, keys: Sequence[str]) -> dict[str, float]:
    """Range of the mean ``auc_ceiling`` over the levels of each key (larger: more
    influential), over the ranked protocols."""
    out = {}
    df = df[ranked_rows(df)]
    for k in keys:
        if df[k].nunique() > 1:
            m = df.groupby(k)["auc_ceiling"].mean()
            out[k] = float(m.max() - m.min())
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def plot_design(df: pd.DataFrame, keys: Sequence[str], path, title: str = "") -> tuple[str, str]:
    """PNG heat map of the ceiling AUC over the two most influential keys (others at
    their best ranked level; a grey cell where no protocol there is ranked: "inadmissible"
    where every one indents beyond ``max_indentation_fraction``, else "steady refuses",
    more of its draws outside the steady route than ``max_refused_fraction``, "not in
    grid" where the grid has no protocol with the two values); returns the two keys."""
    import matplotlib
    import matplotlib.pyplot as plt

    inf = list(influence(df, keys))
    if len(inf) < 2:
        inf = [*inf, *[k for k in keys if k not in inf]][:2]
    kx, ky = inf[0], inf[1]
    shown = df.assign(auc_ceiling=df["auc_ceiling"].where(ranked_rows(df)))
    piv = shown.pivot_table(index=ky, columns=kx, values="auc_ceiling", aggfunc="max", dropna=False)
    adm = (
        df.assign(_adm=df["admissible"].astype(float))
        .pivot_table(index=ky, columns=kx, values="_adm", aggfunc="max", dropna=False)
        .reindex(index=piv.index, columns=piv.columns)
        .to_numpy()
        if "admissible" in df
        else np.zeros(piv.shape)
    )
    fig, ax = plt.subplots(figsize=(6, 4.5))
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.85")  # inadmissible: grey
    im = ax.imshow(piv.to_numpy(), origin="lower", aspect="auto", cmap=cmap)
    ax.set_xticks(range(piv.shape[1]), [f"{v:g}" for v in piv.columns])
    ax.set_yticks(range(piv.shape[0]), [f"{v:g}" for v in piv.index])
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    for (i, j), v in np.ndenumerate(piv.to_numpy()):
        if np.isfinite(v):
            ax.text(j, i, f"{v:.3f}", ha="center", va="center", color="w", fontsize=8)
        else:
            why = (
                "not in grid"  # the grid has no protocol with these two values
                if np.isnan(adm[i, j])
                else "steady refuses"
                if adm[i, j] == 1
                else "inadmissible"
            )
            ax.text(j, i, why, ha="center", va="center", color="k", fontsize=6)
    fig.colorbar(im, ax=ax, label="Bayes ceiling AUC (best over the other keys)")
    ax.set_title(title or "protocol design")
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)
    return kx, ky


def run_design(
    scene: Scene,
    *,
    vary: dict[str, tuple[float, ...]] | None = None,
    settings: DesignSettings | None = None,
    channels: Sequence[str] = (),
    runner: Callable | None = None,
    allow_large: bool = False,
) -> pd.DataFrame:
    """Evaluate every protocol of the grid (module docstring); one row per protocol.

    Parameters
    ----------
    scene : Scene
        With ``normal`` and ``cancer`` populations and a force-clamp protocol.
    vary : dict, optional
        :func:`parse_vary` output; default: :data:`DEFAULT_GRID`.
    settings : DesignSettings, optional
    channels : sequence of str
        Channels observed (default: all the protocol gives but the peak interval).
    runner : callable, optional
        ``runner(fn, tasks) -> results`` (the batch runner; default: in process).
    allow_large : bool
        Allow more than :data:`MAX_PROTOCOLS` protocols.

    Raises
    ------
    DesignError
        Too many protocols, or a protocol that is not valid (checked before any work).
    """
    settings = settings or DesignSettings()
    grid = design_grid(scene, vary)
    if len(grid) > MAX_PROTOCOLS and not allow_large:
        raise DesignError(
            f"the grid has {len(grid)} protocols (> {MAX_PROTOCOLS}); pass allow_large=True to "
            "run it"
        )
    for g in grid:
        protocol_variant(scene, g)  # every protocol valid before any work
    tasks = [ProtocolTask(scene, g, settings, tuple(channels)) for g in grid]
    rows = (
        runner(evaluate_protocol, tasks)
        if runner is not None
        else list(map(evaluate_protocol, tasks))
    )
    df = pd.DataFrame(rows)
    df.insert(0, "protocol", np.arange(len(df)))
    return df
