"""Segmented (measured-protocol) forward model: exact-route cost, steady error and speed.

The scene is the derived scene of the shared microrheology map (issue 13 §3): base
``cervical``, k = 9.73 mN/m, approach at 5 µm/s to a 13 nN setpoint, a 0.5 s
constant-force pause, then modulations at 300, 3, 100, 30, 1 and 10 Hz (20/10/20/20/10/20
periods, 2000 samples each, 11 nm measured excitation), qs indentation 500 nm.

Run as ``python benchmarks/bench_segmented.py [--quick]`` (prints Markdown); :func:`run`
returns the figures as a DataFrame (columns figure, value, unit, note). Figures that are
ratios are measured within one run.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

SCENE = """
base = "cervical"
[cantilever]
spring_constant_N_per_m = 0.00973
[measured]
qs_indentation_m = 500e-9
[protocol]
kind = "segmented"
[[protocol.segment]]
type = "approach"
velocity_m_per_s = 5e-6
setpoint_N = 1.3e-8
sample_rate_Hz = 2000
[[protocol.segment]]
type = "pause"
mode = "constant-force"
duration_s = 0.5
sample_rate_Hz = 2048
"""
MODULATIONS = ((300, 20), (3, 10), (100, 20), (30, 20), (1, 10), (10, 20))


def derived_scene(modulations=MODULATIONS):
    from brushmap.scene import load_scene

    text = SCENE
    for f, p in modulations:
        text += (
            f'[[protocol.segment]]\ntype = "modulation"\nfrequency_Hz = {float(f)}\n'
            f"amplitude_m = 1.1e-8\nperiods = {p}\nsample_rate_Hz = {f * 2000 // p}\n"
        )
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "derived.toml"
        path.write_text(text)
        return load_scene(path)


def _cells(scene, n: int, seed: int):
    from brushmap.data.synthetic.params import cell_params_from_table
    from brushmap.data.synthetic.population import sample_parameters

    df = sample_parameters(scene, n, np.random.default_rng(seed))
    return cell_params_from_table(df.drop(columns=["label"]), scene.cell)


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def run(quick: bool = False) -> pd.DataFrame:
    from brushmap.forward import segmented as sm
    from brushmap.forward.cantilever import beam_properties
    from brushmap.forward.curve_features import lockin_weights

    scene = derived_scene()
    rows = []
    n_ex = 16 if quick else 64
    cells = _cells(scene, n_ex, 0)
    sm.segmented_features(scene, cells.take(np.arange(2)), "exact")  # warm caches
    fe, t_ex = _timed(lambda: sm.segmented_features(scene, cells, "exact"))
    fs, t_st = _timed(lambda: sm.segmented_features(scene, cells, "steady"))
    rows.append(
        (
            f"exact route, 6-frequency protocol ({n_ex} cells)",
            t_ex / n_ex * 1e3,
            "ms/cell",
            f"{t_ex:.2f} s in one call",
        )
    )
    big = _cells(scene, 2_000 if quick else 20_000, 1)
    _, t_big = _timed(lambda: sm.segmented_features(scene, big, "steady"))
    rows.append(
        (
            f"steady route ({big.n_cells} cells)",
            t_big / big.n_cells * 1e6,
            "µs/cell",
            f"{t_big:.2f} s in one call",
        )
    )
    rows.append(
        (
            "steady speed-up over exact (per cell)",
            (t_ex / n_ex) / (t_big / big.n_cells),
            "x",
            f"same run; steady on {n_ex} cells alone: {t_st * 1e3:.1f} ms",
        )
    )
    (mask, why), t_v = _timed(lambda: sm.segmented_steady_valid(scene, cells))
    rows.append(
        (
            "segmented_steady_valid: cells where steady is valid",
            float(mask.mean()) * 100,
            "%",
            f"{int(mask.sum())}/{mask.size}; {t_v:.2f} s (3 reference cells on the exact route)",
        )
    )
    nz = scene.noise
    for f, _ in MODULATIONS:
        a, p = f"hf_amplitude_{f}Hz_m", f"hf_phase_{f}Hz_rad"
        A = fe[a]
        sd_a = np.sqrt(nz.amplitude_m**2 + (nz.relative * A) ** 2)
        sd_p = np.sqrt((nz.amplitude_m / A) ** 2 + nz.phase_rad**2)
        ea = np.max(np.abs(fs[a] - A) / sd_a)
        ep = np.max(np.abs(np.angle(np.exp(1j * (fs[p] - fe[p])))) / sd_p)
        rows.append(
            (
                f"steady error at {f} Hz, amplitude / phase (max over cells)",
                ea,
                "noise sd",
                f"phase {ep:.3g} sd; |U| median {np.median(A) * 1e12:.3g} pm; "
                f"rel. amplitude error max {np.max(np.abs(fs[a] / A - 1)):.2e}",
            )
        )
    q = np.max(np.abs(fs["qs_force_N"] / fe["qs_force_N"] - 1))
    rows.append(("steady vs exact qs_force_N (max relative)", q, "1", "linear interpolation"))
    # lock-in leak of the slow relaxation alone, by drift degree (chooses DEFAULT_DRIFT_ORDER)
    bp = beam_properties(scene.cantilever)
    law = sm._law(cells, bp)
    plan = sm._plan(scene, cells, law)
    segs = scene.protocol.segments
    for order in (1, 3, 5, 7):
        worst = []
        for k, s in enumerate(segs):
            if s.type != "modulation":
                continue
            tk = np.arange(s.n_samples) / s.sample_rate_Hz
            _, u, _ = sm._slow_samples(plan, k, tk)
            leak = np.abs(u @ lockin_weights(tk, s.frequency_Hz, order))
            A = fe[f"hf_amplitude_{s.frequency_Hz:g}Hz_m"]
            sd = np.sqrt(nz.amplitude_m**2 + (nz.relative * A) ** 2)
            worst.append(f"{s.frequency_Hz:g} Hz {np.max(leak / sd):.2g}")
        rows.append(
            (
                f"lock-in leak of the slow drift, drift degree {order}",
                float(order),
                "degree",
                "max over cells, in noise sd: " + ", ".join(worst),
            )
        )
    return pd.DataFrame(rows, columns=["figure", "value", "unit", "note"])


def markdown(df: pd.DataFrame) -> str:
    lines = ["| figure | value | unit | note |", "|---|---|---|---|"]
    for r in df.itertuples(index=False):
        lines.append(f"| {r.figure} | {r.value:.4g} | {r.unit} | {r.note} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(markdown(run(quick="--quick" in sys.argv)))
