"""Error against run time: every solver route and its resolution knobs (MODEL.md §5).

The report is a table of rows ``study, method, setting, metric, value,
wall_time_s`` (wall time per cell). Studies are registered functions
``study(quick: bool) -> DataFrame``; other subpackages add theirs through
benchmark modules ``benchmarks/bench_<name>.py`` with ``run(out_dir, quick=False)``
returning the same columns (``brushmap bench accuracy --with infer,classify``).

Built-in studies
----------------
routes
    For the representative cells (normal, cancerous, no brush, two-stage
    dithering across ε_c) and each feature: the error against the converged
    reference, exact LTI at N = 21 (Eqs. 19–24), of exact LTI at other N and
    sampling rates, fixed-step Radau IIA at steps-per-sample m, adaptive Radau at
    rtol (signal error on the first milliseconds, where it spends its steps),
    and the steady-state fast path.
closed-form
    Quasi-static closed form (Eqs. 15–18 with the ramp) against the exact
    route's A = 0 run: force at t = T and the largest relative force error after
    the beam ring-down (t ≥ 10 ms).
record
    Cost of the record length T on the spectral features: error of
    ``hf_amplitude_m``, ``lf_amplitude_m`` and ``peak_interval_Hz`` at T against
    a 32 s record, and the wall time.
validity
    Where the steady route stops being right (MODEL.md §5 validity Decision,
    :mod:`brushmap.forward.validity`): steady vs exact (N = 9) over a sweep of
    the quality factor Q (ring-down τ = 2Q/ω₁ against the record; also records
    of 0.1–1 s at Q = 20) and of the critical brush strain ε_c of a two-stage
    brush (k_b2 = 3k_b and k_b/3), each feature's error in units of its noise
    sd (:func:`brushmap.data.synthetic.noise.feature_noise_sd`, MODEL.md §7 revised). Rows also
    give whether the steady route refuses the case and how many stage switches the exact
    route makes; :func:`validity_crossings` finds where the error crosses the noise floor.
"""

from __future__ import annotations

import importlib.util
import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from ..data.synthetic.noise import feature_noise_sd
from ..forward.cantilever import beam_properties
from ..forward.cell import CellParams
from ..forward.exact import exact_lti
from ..forward.features import drives, scene_features
from ..forward.quasistatic import quasistatic_response
from ..forward.reference import reference
from ..forward.system import Drive, RouteError
from ..scene import Noise, Scene
from .stability import case_by_name, signal_features

__all__ = [
    "COLUMNS",
    "STUDIES",
    "register",
    "run_report",
    "validity_crossings",
    "write_report",
]

COLUMNS = ["study", "method", "setting", "metric", "value", "wall_time_s"]
FEATURES = ("qs_force_N", "hf_amplitude_m", "hf_phase_rad", "lf_amplitude_m", "peak_interval_Hz")

#: name → study(quick) -> DataFrame with :data:`COLUMNS`.
STUDIES: dict[str, Callable[[bool], pd.DataFrame]] = {}

#: External benchmark modules (``--with``): name → path relative to the repository root.
EXTERNAL = {"infer": "benchmarks/bench_infer.py", "classify": "benchmarks/bench_classify.py"}


def register(name: str) -> Callable:
    """Decorator: add a study to :data:`STUDIES`."""

    def deco(fn: Callable[[bool], pd.DataFrame]) -> Callable[[bool], pd.DataFrame]:
        STUDIES[name] = fn
        return fn

    return deco


def _err(a: float, b: float, name: str) -> float:
    if name == "hf_phase_rad":
        return float(abs((a - b + math.pi) % (2 * math.pi) - math.pi))
    if name == "peak_interval_Hz":
        return float(abs(a - b))
    return float(abs(a - b) / abs(b)) if b != 0 else float(abs(a - b))


def _cells() -> dict[str, tuple[Scene, CellParams]]:
    out = {}
    for label, case in (
        ("normal", "baseline"),
        ("cancerous", "cancer"),
        ("no-brush", "no-brush"),
        ("two-stage", "two-stage-dither"),
    ):
        c = case_by_name(case)
        out[label] = (c.scene(), c.cell_params())
    return out


def _timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def _rows(study, method, setting, errs, wall, cell):
    return [
        {
            "study": study,
            "method": method,
            "setting": setting,
            "metric": f"{k}|{cell}",
            "value": v,
            "wall_time_s": wall,
        }
        for k, v in errs.items()
    ]


@register("routes")
def study_routes(quick: bool = False) -> pd.DataFrame:
    """Error of every route and knob against exact LTI at N = 21, per cell and feature."""
    rows: list[dict] = []
    Ns = (5, 9, 13, 31) if not quick else (5, 9)
    ms = (1, 4, 16, 64, 256) if not quick else (1, 16)
    rtols = (1e-4, 1e-6) if not quick else (1e-4,)
    for label, (scene, cell) in _cells().items():
        if quick or label == "two-stage":
            scene = scene.with_protocol(record_s=1.0)  # thousands of switches: shorter
        dr = drives(scene.protocol)[0]
        sig, w = _timed(exact_lti, cell, scene.cantilever, dr, dqm_points=21)
        anchor = {k: float(v[0]) for k, v in signal_features(scene, sig).items()}
        rows += _rows("routes", "exact", "N=21", dict.fromkeys(FEATURES, 0.0), w, label)

        def feats_of(sig, scene=scene):
            return {k: float(v[0]) for k, v in signal_features(scene, sig).items()}

        def errs(f, anchor=anchor):
            return {k: _err(f[k], anchor[k], k) for k in FEATURES}

        for N in Ns:
            s, w = _timed(exact_lti, cell, scene.cantilever, dr, dqm_points=N)
            rows += _rows("routes", "exact", f"N={N}", errs(feats_of(s)), w, label)
        for fs in (4000.0,) if not quick else ():
            sc2 = scene.with_protocol(sample_rate_Hz=fs)
            d2 = drives(sc2.protocol)[0]
            a2, _ = _timed(exact_lti, cell, sc2.cantilever, d2, dqm_points=21)
            s, w = _timed(exact_lti, cell, sc2.cantilever, d2, dqm_points=9)
            f2, fa = feats_of(s, sc2), feats_of(a2, sc2)
            e = {k: _err(f2[k], fa[k], k) for k in FEATURES}
            rows += _rows("routes", "exact", f"N=9,fs={fs:g}", e, w, label)
        for m in ms:
            s, w = _timed(
                reference,
                cell,
                scene.cantilever,
                dr,
                dqm_points=21,
                method="fixed",
                steps_per_sample=m,
            )
            rows += _rows("routes", "reference-fixed", f"N=21,m={m}", errs(feats_of(s)), w, label)
        for N in (9, 21):
            sc2 = scene.with_solver(dqm_points=N)
            try:
                scene_features(sc2, cell, "steady")
            except RouteError:
                # the steady route refuses a cell whose stress dithers across σ_c
                continue
            f, w = _timed(scene_features, sc2, cell, "steady")
            rows += _rows(
                "routes", "steady", f"N={N}", errs({k: float(v[0]) for k, v in f.items()}), w, label
            )
        if label in ("normal", "two-stage"):
            short = replace(dr, record_s=0.004)
            ex = exact_lti(cell, scene.cantilever, short, dqm_points=9, quasistatic=False)
            for rt in rtols:
                r, w = _timed(
                    reference,
                    cell,
                    scene.cantilever,
                    short,
                    dqm_points=9,
                    rtol=rt,
                    quasistatic=False,
                )
                e = float(np.max(np.abs(r.u_dynamic_m - ex.u_dynamic_m)))
                e /= float(np.max(np.abs(ex.u_dynamic_m)))
                rows.append(
                    {
                        "study": "routes",
                        "method": "reference",
                        "setting": f"N=9,rtol={rt:g},T=4ms",
                        "metric": f"signal|{label}",
                        "value": e,
                        "wall_time_s": w,
                    }
                )
    return pd.DataFrame(rows, columns=COLUMNS)


@register("closed-form")
def study_closed_form(quick: bool = False) -> pd.DataFrame:
    """Quasi-static closed form against the exact route's A = 0 run."""
    rows = []
    for label, (scene, cell) in _cells().items():
        if label == "two-stage":
            continue
        p = scene.protocol
        dr = Drive(p.step_m, p.velocity_m_per_s, 0.0, 0.0, p.record_s, p.sample_rate_Hz)
        ex = exact_lti(cell, scene.cantilever, dr, dynamic=False, dqm_points=21)
        bp = beam_properties(scene.cantilever)
        t = dr.t_s
        qs, w = _timed(
            quasistatic_response,
            cell,
            bp,
            t,
            step_m=p.step_m,
            velocity_m_per_s=p.velocity_m_per_s,
            end_s=p.record_s,
        )
        late = t >= 10e-3
        e_t = np.abs(qs.force_N[0, late] - ex.force_quasistatic_N[0, late])
        e_t = float(np.max(e_t / np.abs(ex.force_quasistatic_N[0, late])))
        e_T = _err(float(qs.final_force_N[0]), float(ex.final_force_quasistatic_N[0]), "qs")
        for metric, v in (("qs_force_N", e_T), ("force_t>=10ms_max", e_t)):
            rows.append(
                {
                    "study": "closed-form",
                    "method": "closed-form",
                    "setting": "vs exact N=21, A=0",
                    "metric": f"{metric}|{label}",
                    "value": v,
                    "wall_time_s": w,
                }
            )
    return pd.DataFrame(rows, columns=COLUMNS)


@register("record")
def study_record(quick: bool = False) -> pd.DataFrame:
    """Spectral features against record length T (anchor: a 32 s record), exact N = 9."""
    scene, cell = _cells()["normal"]
    Ts = (0.1, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0) if not quick else (0.1, 1.0, 8.0)
    T_ref = 32.0 if not quick else 16.0
    sa = scene.with_protocol(record_s=T_ref)
    fa = scene_features(sa, cell, "exact")
    rows = []
    for T in Ts:
        st = scene.with_protocol(record_s=T)
        f, w = _timed(scene_features, st, cell, "exact")
        for k in ("hf_amplitude_m", "lf_amplitude_m", "peak_interval_Hz"):
            rows.append(
                {
                    "study": "record",
                    "method": "exact",
                    "setting": f"T={T:g}s",
                    "metric": f"{k}|normal",
                    "value": _err(float(f[k][0]), float(fa[k][0]), k),
                    "wall_time_s": w,
                }
            )
    return pd.DataFrame(rows, columns=COLUMNS)


# --------------------------------------------------------------------------- validity
def _standardised(fs: dict, fe: dict, noise: Noise) -> dict[str, np.ndarray]:
    """|steady − exact| / noise sd per feature (phase difference wrapped)."""
    out = {}
    for k in FEATURES:
        d = np.asarray(fs[k]) - np.asarray(fe[k])
        if k == "hf_phase_rad":
            d = np.angle(np.exp(1j * d))
        out[k] = np.abs(d) / feature_noise_sd(k, np.asarray(fe[k]), noise, fe)
    return out


def _validity_rows(setting, scene, cell, labels, noise) -> list[dict]:
    from ..forward.features import _steady_route  # the route without its refusal

    (fs, val), w_s = _timed(_steady_route, scene, cell)
    dr = drives(scene.protocol)[0]
    sig, w_e = _timed(exact_lti, cell, scene.cantilever, dr, dqm_points=scene.solver.dqm_points)
    z = _standardised(fs, signal_features(scene, sig), noise)
    n = cell.n_cells
    rows = []

    def row(method, metric, value, wall):
        rows.append(
            {
                "study": "validity",
                "method": method,
                "setting": setting,
                "metric": metric,
                "value": float(value),
                "wall_time_s": wall / n,
            }
        )

    for i, lab in enumerate(labels):
        for k, v in z.items():
            row("steady", f"{k}|{lab}", v[i], w_s)
        row("steady", f"refused|{lab}", not val.ok[i], w_s)
        row("exact", f"switches|{lab}", sig.n_switches[i], w_e)
    return rows


#: Quality factors of the validity study (τ/T = 6.7e-6·Q on the 8 s record).
VALIDITY_Q = (20, 50, 100, 200, 300, 500, 700, 850, 1000, 1500, 2000, 5000, 1e4, 3e4, 1e5, 1e6)
#: Critical brush strains of the two-stage sweep (σ_c = 720 Pa · ε_c for the normal cell).
VALIDITY_EPS = (0.002, 0.0038, 0.006, 0.0075, 0.0082, 0.0086, 0.009, 0.0095, 0.011)


@register("validity")
def study_validity(quick: bool = False) -> pd.DataFrame:
    """Steady-vs-exact error in noise sd over Q, record length and ε_c (see module doc)."""
    from ..scene import load_scene

    scene = load_scene("force-clamp")
    noise = load_scene("cervical").noise
    parts = {label: _cells()[label][1].as_dict() for label in ("normal", "cancerous", "no-brush")}
    cells = CellParams.from_arrays(
        **{k: np.concatenate([p[k] for p in parts.values()]) for k in parts["normal"]}
    )
    labels = tuple(parts)
    rows: list[dict] = []
    for Q in (20, 100, 500, 1000, 1e4, 1e6) if quick else VALIDITY_Q:
        sc = scene.with_cantilever(quality_factor=float(Q))
        tau = beam_properties(sc.cantilever).ringdown_s
        rows += _validity_rows(f"Q={Q:g},tau/T={tau / 8.0:.3g}", sc, cells, labels, noise)
    sc = scene.with_cantilever(damping_N_s_per_m2=0.0)
    rows += _validity_rows("gamma=0,tau/T=inf", sc, cells, labels, noise)
    for T in (0.1, 1.0) if quick else (0.1, 0.2, 0.5, 1.0):
        sc = scene.with_protocol(record_s=T)
        tau = beam_properties(sc.cantilever).ringdown_s
        rows += _validity_rows(f"Q=20,T={T:g}s,tau/T={tau / T:.3g}", sc, cells, labels, noise)
    eps = (0.0038, 0.009) if quick else VALIDITY_EPS
    normal = parts["normal"]
    for kb2 in (0.03, 0.01 / 3):
        two = CellParams.from_arrays(
            **{k: np.repeat(v[:1], len(eps)) for k, v in normal.items()}
            | {
                "brush_stiffness_stage2_N_per_m": np.full(len(eps), kb2),
                "critical_brush_strain": np.array(eps),
            }
        )
        labs = tuple(f"eps_c={e:g};kb2={kb2 / 0.01:.3g}kb" for e in eps)
        rows += _validity_rows("eps_c sweep", scene, two, labs, noise)
    return pd.DataFrame(rows, columns=COLUMNS)


def validity_crossings(df: pd.DataFrame) -> dict[str, float]:
    """Where the steady route's error crosses the noise floor (its sd).

    ``tau_over_T``: over the Q and record-length sweeps, the worst cell's worst
    channel (qs_force_N, hf_amplitude_m, hf_phase_rad, lf_amplitude_m), log-log
    interpolated between the last τ/T below 1 sd and the first at or above.
    ``stage_change_min_sd``: over the ε_c sweep, the smallest worst-channel error
    of the cells the exact route switches, and ``agree`` = 1 when the steady
    route refuses exactly the cells the exact route switches.
    """
    v = df[df.study == "validity"].copy()
    v["feature"] = v.metric.str.split("|").str[0]
    v["cell"] = v.metric.str.split("|").str[1]
    amp = v[v.feature.isin(["qs_force_N", "hf_amplitude_m", "hf_phase_rad", "lf_amplitude_m"])]
    ring = amp[amp.setting.str.contains("tau/T=") & ~amp.setting.str.endswith("inf")]
    worst = ring.groupby("setting").value.max()
    x = np.array([float(s.split("tau/T=")[1]) for s in worst.index])
    y = worst.to_numpy()
    order = np.argsort(x)
    x, y = x[order], y[order]
    out: dict[str, float] = {}
    above = np.nonzero(y >= 1)[0]
    if above.size:
        i = int(above[0])
        if i == 0:
            out["tau_over_T"] = float(x[0])
        else:
            f = -np.log(y[i - 1]) / (np.log(y[i]) - np.log(y[i - 1]))
            out["tau_over_T"] = float(x[i - 1] * (x[i] / x[i - 1]) ** f)
    sweep = v[v.setting == "eps_c sweep"]
    switches = sweep[sweep.feature == "switches"].set_index("cell").value
    refused = sweep[sweep.feature == "refused"].set_index("cell").value
    err = amp[amp.setting == "eps_c sweep"].groupby("cell").value.max()
    if len(switches):
        sw = switches[switches > 0].index
        if len(sw):
            out["stage_change_min_sd"] = float(err[sw].min())
        out["agree"] = float(((switches > 0) == (refused > 0)).all())
    return out


# --------------------------------------------------------------------------- report
def _external(name: str, root: Path, out_dir: Path, quick: bool) -> pd.DataFrame:
    path = root / EXTERNAL[name]
    if not path.is_file():
        raise FileNotFoundError(f"with_ {name}: {path} not found")
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    df = mod.run(out_dir, quick=quick)
    missing = set(COLUMNS) - set(df.columns)
    if missing:
        raise ValueError(f"{path}: run() returned no columns {sorted(missing)}")
    return df[COLUMNS]


def run_report(
    quick: bool = False,
    studies: tuple[str, ...] | None = None,
    with_: tuple[str, ...] = (),
    out_dir: Path | None = None,
    root: Path | None = None,
) -> pd.DataFrame:
    """Run the registered studies (and external benchmark modules) into one table."""
    parts = [STUDIES[s](quick) for s in (studies or tuple(STUDIES))]
    root = root or Path(__file__).resolve().parents[2]
    for name in with_:
        parts.append(_external(name, root, out_dir or Path("."), quick))
    return pd.concat(parts, ignore_index=True)


def markdown(df: pd.DataFrame) -> str:
    """Per study: method × setting rows, worst error over cells per feature, time per cell."""
    out = []
    for study, g in df.groupby("study", sort=False):
        g = g.copy()
        g["feature"] = g["metric"].str.split("|").str[0]
        piv = g.pivot_table(
            index=["method", "setting"],
            columns="feature",
            values="value",
            aggfunc="max",
            sort=False,
        )
        wall = g.groupby(["method", "setting"], sort=False)["wall_time_s"].median()
        piv.insert(0, "wall_time_s_per_cell", wall)
        cols = list(piv.columns)
        units = (
            "steady vs exact in units of the noise sd (MODEL.md §7); refused: 1 where the "
            "steady route refuses; switches: stage switches of the exact route"
            if study == "validity"
            else "phase in rad, interval in Hz, else relative"
        )
        out.append(f"### {study}\n\n(worst over cells; {units})\n")
        out.append("| method | setting | " + " | ".join(cols) + " |")
        out.append("|---|---|" + "---|" * len(cols))
        for (m, s), row in piv.iterrows():
            out.append(
                f"| {m} | {s} | "
                + " | ".join("" if pd.isna(v) else f"{v:.2g}" for v in row.to_numpy())
                + " |"
            )
        out.append("")
    return "\n".join(out)


def plot(df: pd.DataFrame, path: Path, feature: str = "hf_amplitude_m") -> None:
    """Log–log error vs wall time per cell, one curve per route (worst over cells)."""
    import matplotlib.pyplot as plt

    g = df[(df.study == "routes") & df.metric.str.startswith(feature + "|")]
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for method, gm in g.groupby("method", sort=False):
        agg = gm.groupby("setting", sort=False).agg(
            err=("value", "max"), t=("wall_time_s", "median")
        )
        agg = agg.sort_values("t")
        err = np.maximum(agg.err.to_numpy(), 1e-16)
        ax.loglog(agg.t, err, "o-", label=method)
        for s, x, y in zip(agg.index, agg.t, err, strict=True):
            ax.annotate(s.replace("N=21,", ""), (x, y), fontsize=6)
    r = df[(df.study == "routes") & (df.method == "reference")]
    if len(r):
        agg = r.groupby("setting", sort=False).agg(
            err=("value", "max"), t=("wall_time_s", "median")
        )
        ax.loglog(agg.t, agg.err, "s--", label="reference (adaptive, 4 ms signal)")
    ax.set_xlabel("wall time per cell [s]")
    ax.set_ylabel(f"error of {feature} vs exact N=21 (worst cell)")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(df: pd.DataFrame, out_dir: Path) -> dict[str, Path]:
    """Write ``accuracy.csv``, ``accuracy.md`` and ``accuracy.png`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {k: out_dir / f"accuracy.{k}" for k in ("csv", "md", "png")}
    df.to_csv(paths["csv"], index=False, float_format="%.6g")
    text = "# Error against run time\n\n" + markdown(df) + "\n"
    if (df.study == "validity").any():
        c = validity_crossings(df)
        text += (
            "\nValidity of the steady route: the worst channel crosses 1 noise sd at "
            f"τ/T = {c.get('tau_over_T', float('nan')):.3g} (ring-down 2Q/ω₁ over the record); "
            "over the ε_c sweep the steady route refuses exactly the cells the exact route "
            f"switches: {'yes' if c.get('agree') == 1 else 'no'} (smallest error of a "
            f"switching cell: {c.get('stage_change_min_sd', float('nan')):.2g} sd).\n"
        )
    paths["md"].write_text(text)
    plot(df, paths["png"])
    return paths
