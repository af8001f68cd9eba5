"""Contact shapes on the routes (MODEL.md §10): error against run time, steady throughput.

Run as ``python benchmarks/bench_contact_routes.py [--cells N] [--oracle-rtol R]``.
Prints (and the numbers are quoted in docs/accuracy.md, "Contact shapes"):

1. **Throughput** of the steady route, cells/s, column beside sphere in the same run
   (``scene_features(..., "steady")``, validity included; the cervical force-clamp
   protocol pre-indented by a 200 nm step so that every sphere cell is steady-valid),
   the best of three repeats each.
2. **Error against run time** of each route under each shape on one cell (the normal
   cervical cell): the reference route at a tight tolerance is the oracle; each route's
   features are compared with it in units of their noise sd (MODEL.md §7 revised),
   and its time per cell is shown. The scene is short and its lever strongly damped
   (T = 0.25 s, Q = 2; ring-down 0.1 ms) so that the adaptive reference stays
   affordable; the dithering is the paper's 10 nm at 100 Hz about ≈ 150 nm.
3. **The drifting operating point** (contact_steady Decision): a 2 s ramp at
   100 nm/s from 200 nm: the steady route's record average of U and U at the record's
   end, against the reference.
4. **Near contact** (``--threshold``): the steady route against the reference (rtol
   1e-6) under the sphere as the pre-indentation step shrinks, beside the largest
   |δ*|/δ₀ of the record — the measurement behind
   ``validity.CONTACT_DITHER_MAX_FRACTION``.
5. **Step count** (``--steps``): the steady route's features at 8, 12, 16 Runge–Kutta
   steps against 128, largest relative difference over 2000 cervical cells under the
   sphere, pre-indented by 200 nm and from the contact point — the measurement behind
   ``contact_steady.CONTACT_STEADY_STEPS``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from brushmap.data.synthetic.noise import feature_noise_sd
from brushmap.data.synthetic.params import cell_params_from_table
from brushmap.data.synthetic.population import sample_parameters
from brushmap.forward.cell import CellLaw
from brushmap.forward.contact import contact_law
from brushmap.forward.contact_steady import contact_steady_features, contact_steady_setup
from brushmap.forward.features import drives, scene_features, spectral_features
from brushmap.forward.reference import reference
from brushmap.forward.steady import steady_setup
from brushmap.scene import load_scene

FEATURES = ("qs_force_N", "hf_amplitude_m", "hf_phase_rad", "lf_amplitude_m")
SHAPES = {
    "column": {},
    "sphere": {"radius_m": 5e-6},
    "cone": {"half_angle_deg": 35.0},
    "pyramid": {"half_angle_deg": 35.0},
}


def _scene(shape: str, **protocol):
    sc = load_scene("cervical").with_protocol(**({"step_m": 200e-9} | protocol))
    if shape != "column":
        sc = sc.with_contact(shape=shape, **SHAPES[shape])
    return sc


def throughput(n_cells: int, repeats: int = 3) -> dict[str, float]:
    col = _scene("column")
    sph = _scene("sphere")
    df = sample_parameters(col, n_cells, np.random.default_rng(0))
    cell = cell_params_from_table(df, col.cell, allow_extra=True)
    best = {}
    for _ in range(repeats):
        for name, sc in (("column", col), ("sphere", sph)):
            t0 = time.perf_counter()
            scene_features(sc, cell, "steady")
            dt = time.perf_counter() - t0
            best[name] = min(best.get(name, np.inf), dt)
    return {k: n_cells / v for k, v in best.items()}


def _ref_features(scene, cell, rtol, atol_m):
    dr = drives(scene.protocol)[0]
    law = None if scene.contact.shape == "column" else contact_law(scene.contact)
    t0 = time.perf_counter()
    sig = reference(cell, scene.cantilever, dr, rtol=rtol, atol_m=atol_m, contact=law)
    dt = time.perf_counter() - t0
    f = spectral_features(
        sig.u_dynamic_m - sig.u_quasistatic_m, dr.sample_rate_Hz, dr.frequency_Hz,
        scene.protocol.band_Hz,
    )  # fmt: skip
    f["qs_force_N"] = sig.final_force_quasistatic_N
    return f, dt / cell.n_cells


def _sd(scene, f):
    return {k: np.asarray(feature_noise_sd(k, f[k], scene.noise, f)) for k in FEATURES}


def _errors(scene, f, oracle):
    sd = _sd(scene, oracle)
    out = {}
    for k in FEATURES:
        d = f[k][0] - oracle[k][0]
        if k == "hf_phase_rad":
            d = (d + np.pi) % (2 * np.pi) - np.pi
        out[k] = abs(d) / sd[k][0]
    return out


def error_vs_time(oracle_rtol: float) -> list[dict]:
    rows = []
    base = load_scene("cervical")
    df = sample_parameters(base, 1, np.random.default_rng(3), labels=np.array(["normal"]))
    cell = cell_params_from_table(df, base.cell, allow_extra=True)
    for shape in SHAPES:
        sc = _scene(shape, record_s=0.25).with_cantilever(quality_factor=2.0)
        oracle, t_or = _ref_features(sc, cell, oracle_rtol, 1e-14)
        rows.append(dict(shape=shape, route=f"reference rtol={oracle_rtol:g}", s_per_cell=t_or,
                         **dict.fromkeys(FEATURES, 0.0)))  # fmt: skip
        for rtol in (1e-5, 1e-6):
            f, t = _ref_features(sc, cell, rtol, 1e-13)
            rows.append(dict(shape=shape, route=f"reference rtol={rtol:g}", s_per_cell=t,
                             **_errors(sc, f, oracle)))  # fmt: skip
        if shape == "column":
            t0 = time.perf_counter()
            f = scene_features(sc, cell, "exact")
            rows.append(dict(shape=shape, route="exact", s_per_cell=time.perf_counter() - t0,
                             **_errors(sc, f, oracle)))  # fmt: skip
        t0 = time.perf_counter()
        f = scene_features(sc, cell, "steady")
        rows.append(dict(shape=shape, route="steady", s_per_cell=time.perf_counter() - t0,
                         **_errors(sc, f, oracle)))  # fmt: skip
    return rows


def drift(oracle_rtol: float) -> dict:
    sc = _scene("sphere", record_s=2.0, velocity_m_per_s=100e-9).with_cantilever(quality_factor=2.0)
    base = load_scene("cervical")
    df = sample_parameters(base, 1, np.random.default_rng(3), labels=np.array(["normal"]))
    cell = cell_params_from_table(df, base.cell, allow_extra=True)
    oracle, _ = _ref_features(sc, cell, oracle_rtol, 1e-14)
    c = steady_setup(sc)
    ops = cell.stage_operators(CellLaw.of(sc.cell))
    p1, q0, q1, _ = ops.select(np.zeros(1, dtype=np.int64))
    ex: dict = {}
    avg = contact_steady_features(
        p1, q0, q1, c, contact_steady_setup(contact_law(sc.contact)), extras=ex
    )
    Ur, Ui = ex["U_end"][0]
    end = dict(avg, hf_amplitude_m=np.hypot(Ur, Ui), hf_phase_rad=np.arctan2(Ui, Ur))
    return {
        "record average": _errors(sc, avg, oracle),
        "record end": _errors(sc, end, oracle),
        "delta_range_m": (float(ex["delta_m"][0][0]), float(ex["delta_m"][-1][0])),
    }


def threshold(steps_m=(200e-9, 100e-9, 50e-9, 25e-9, 12e-9)) -> list[dict]:
    base = load_scene("cervical")
    df = sample_parameters(base, 1, np.random.default_rng(3), labels=np.array(["normal"]))
    cell = cell_params_from_table(df, base.cell, allow_extra=True)
    rows = []
    for z0 in steps_m:
        sc = _scene("sphere", record_s=0.25, step_m=z0).with_cantilever(quality_factor=2.0)
        c = steady_setup(sc)
        ops = cell.stage_operators(CellLaw.of(sc.cell))
        p1, q0, q1, _ = ops.select(np.zeros(1, dtype=np.int64))
        ex: dict = {}
        st = contact_steady_features(
            p1, q0, q1, c, contact_steady_setup(contact_law(sc.contact)), extras=ex
        )
        ratio = max(float(a[0] / d[0]) for a, d in zip(ex["dither_m"], ex["delta_m"], strict=True))
        try:
            ref, _ = _ref_features(sc, cell, 1e-6, 1e-13)
            err = _errors(sc, st, ref)
        except Exception as e:  # the reference refuses a tip that leaves the cell
            err = {k: str(e)[:60] for k in FEATURES}
        rows.append(dict(step_m=z0, max_dither_over_indentation=ratio, **err))
    return rows


def steps_convergence(n_cells: int = 2000) -> list[dict]:
    rows = []
    base = load_scene("cervical")
    df = sample_parameters(base, n_cells, np.random.default_rng(0))
    cell = cell_params_from_table(df, base.cell, allow_extra=True)
    for z0 in (200e-9, 0.0):
        sc = _scene("sphere", step_m=z0)
        c = steady_setup(sc)
        ops = cell.stage_operators(CellLaw.of(sc.cell))
        p1, q0, q1, _ = ops.select(np.zeros(cell.n_cells, dtype=np.int64))
        law = contact_law(sc.contact)
        ref = contact_steady_features(p1, q0, q1, c, contact_steady_setup(law, steps=128))
        for N in (8, 12, 16):
            f = contact_steady_features(p1, q0, q1, c, contact_steady_setup(law, steps=N))
            err = {k: float(np.max(np.abs(f[k] / ref[k] - 1))) for k in FEATURES}
            rows.append(dict(step_m=z0, steps=N, **err))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=20000)
    ap.add_argument("--oracle-rtol", type=float, default=1e-8)
    ap.add_argument("--skip-reference", action="store_true")
    ap.add_argument("--threshold", action="store_true", help="only the near-contact rows")
    ap.add_argument("--steps", action="store_true", help="only the step-count rows")
    a = ap.parse_args()
    if a.steps:
        for r in steps_convergence():
            print(r)
        return
    if a.threshold:
        for r in threshold():
            print(r)
        return
    tp = throughput(a.cells)
    print(f"steady throughput ({a.cells} cells, best of 3, same run):")
    for k, v in tp.items():
        print(f"  {k:8s} {v:12,.0f} cells/s")
    print(f"  column/sphere time ratio {tp['column'] / tp['sphere']:.2f}")
    if a.skip_reference:
        return
    print("\nerror (noise sd) against the oracle, time per cell:")
    print(f"  {'shape':8s} {'route':22s} {'s/cell':>9s} " + " ".join(f"{k:>15s}" for k in FEATURES))
    for r in error_vs_time(a.oracle_rtol):
        print(f"  {r['shape']:8s} {r['route']:22s} {r['s_per_cell']:9.3g} "
              + " ".join(f"{r[k]:15.3g}" for k in FEATURES))  # fmt: skip
    d = drift(a.oracle_rtol)
    print(f"\ndrifting operating point (sphere, δ₀ {d['delta_range_m'][0]:.3g} → "
          f"{d['delta_range_m'][1]:.3g} m over 2 s), error in noise sd:")  # fmt: skip
    for k in ("record average", "record end"):
        print(f"  {k:15s} " + " ".join(f"{f}={d[k][f]:.3g}" for f in FEATURES))


if __name__ == "__main__":
    main()
