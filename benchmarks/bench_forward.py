"""Forward-model throughput: steady and auto routes, exact LTI and its speed-up over the reference,
and the exact route on cells whose brush switches stage (batched vs the per-cell loop).

Run as ``python benchmarks/bench_forward.py`` (prints Markdown); :func:`run` returns
the figures as a DataFrame (columns figure, value, unit, note).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pandas as pd


def _cells(n: int, seed: int = 0):
    from brushmap.forward.cell import CellParams

    rng = np.random.default_rng(seed)
    ln = lambda m, s=0.25: m * np.exp(s * rng.standard_normal(n))  # noqa: E731
    return CellParams.from_arrays(
        brush_density_per_m2=ln(300e12),
        brush_stiffness_N_per_m=ln(0.01),
        brush_length_m=ln(2.4e-6),
        area_ratio=1e-4,
        cell_length_m=8e-6,
        e0_Pa=ln(230.0, 0.6),
        e1_Pa=ln(210.0, 0.6),
        alpha_per_s=ln(0.125),
    )


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def _best(fn, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _switching_populations(quick: bool):
    """Two populations of cells that switch stage: the cervical scene pulled at 2.5 µm/s
    (the cells ``auto`` sends to exact, ≈ 3 switches each: the ramp crosses the short
    brush) and the review's stage-change cell spread by 10 % (≈ 180 switches each: the
    dithering carries σ back and forth across σ_c while the ramp passes it)."""
    from brushmap.data.synthetic.params import cell_params_from_table
    from brushmap.data.synthetic.population import sample_parameters
    from brushmap.forward.cell import CellLaw, CellParams
    from brushmap.forward.features import drives, plan_routes
    from brushmap.scene import load_scene

    s = load_scene("cervical").with_protocol(step_m=0, velocity_m_per_s=2.5e-6)
    df = sample_parameters(s, 160 if quick else 400, np.random.default_rng(1))
    cell = cell_params_from_table(df.drop(columns=["label"]), s.cell, src="x", allow_extra=True)
    idx = np.nonzero(plan_routes(s, cell, "auto").route == "exact")[0]
    yield (
        "cervical, v = 2.5 µm/s",
        cell.take(idx),
        s.cantilever,
        drives(s.protocol)[0],
        CellLaw.of(s.cell),
    )
    fc = load_scene("force-clamp")
    n = 32 if quick else 128
    rng = np.random.default_rng(0)
    base = dict(
        brush_density_per_m2=300e12, brush_stiffness_N_per_m=0.01, brush_length_m=2.4e-6,
        area_ratio=1e-4, cell_length_m=8e-6, e0_Pa=230.0, e1_Pa=210.0, alpha_per_s=0.125,
        brush_stiffness_stage2_N_per_m=0.03, critical_brush_strain=0.0038,
    )  # fmt: skip
    cols = {k: np.full(n, v) for k, v in base.items()}
    for k in ("e0_Pa", "e1_Pa", "brush_density_per_m2"):
        cols[k] = cols[k] * np.exp(0.1 * rng.standard_normal(n))
    yield (
        "stage-change cell ± 10 %",
        CellParams.from_arrays(**cols),
        fc.cantilever,
        drives(fc.protocol)[0],
        None,
    )


def switching_rows(quick: bool = False) -> list[tuple]:
    """Seconds per switching cell on the exact route: the batched stepping of
    :func:`brushmap.forward.system.solve_piecewise` on every cell of a population, the
    per-cell loop it replaced (``solve_piecewise_loop`` of tests/oracles.py) on the first of them,
    in the same run; the signals of those agree to 1e-12 (tests/forward/test_switching.py)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the oracles in tests/
    from brushmap.forward import exact
    from tests.oracles import expm_propagator, solve_piecewise_loop

    rows = []
    n_old = 4 if quick else 16
    for name, cells, cant, dr, law in _switching_populations(quick):
        new_sig = None

        def new(cells=cells, cant=cant, dr=dr, law=law):
            nonlocal new_sig
            new_sig = exact.exact_lti(cells, cant, dr, law=law)

        t_new = _best(new, 1 if quick else 2) / cells.n_cells
        sub = cells.take(np.arange(n_old))
        t0 = time.perf_counter()
        old = solve_piecewise_loop(
            sub, cant, dr, dqm_points=9, dynamic=True, quasistatic=True, max_switches=10**6,
            route="exact", one_sample=exact._one_sample, stage_propagator=expm_propagator,
            law=law,
        )  # fmt: skip
        t_old = (time.perf_counter() - t0) / n_old
        dev = float(
            (
                np.abs(new_sig.force_dynamic_N[:n_old] - old.force_dynamic_N).max(axis=1)
                / np.abs(old.force_dynamic_N).max(axis=1)
            ).max()
        )
        rows.append(
            (
                f"exact route, switching cells ({name}, {new_sig.n_switches.mean():.0f} "
                "switches per cell): per-cell loop → batched",
                t_old / t_new,
                "x fewer s/cell",
                f"{t_old:.3f} s/cell ({n_old} cells) → {t_new:.4f} s/cell ({cells.n_cells} "
                f"cells); dynamic force within {dev:.1e} of the loop's",
            )
        )
    return rows


def run(quick: bool = False) -> pd.DataFrame:
    """Steady and auto cells/s (1e5 cells), exact cells/s, speed-up over the reference, and
    the exact route's seconds per switching cell before/after batching (:func:`switching_rows`)."""
    from brushmap.forward.cell import CellParams
    from brushmap.forward.exact import exact_lti
    from brushmap.forward.features import drives, scene_features, scene_features_routed
    from brushmap.forward.reference import reference
    from brushmap.scene import load_scene

    scene = load_scene("force-clamp")
    rows = []
    n = 100_000
    cells = _cells(n)
    scene_features(scene, cells.take(np.arange(10)), "steady")
    t = _best(lambda: scene_features(scene, cells, "steady"))
    rows.append(("steady cells/s (1e5 cells, one call)", n / t, "cells/s", f"{t:.3f} s"))
    # auto: the same cells with every 1000th given a brush that changes stage in the
    # record (steady refuses those 100; exact serves them in chunks of 256)
    mixed = cells.as_dict()
    kb2 = mixed["brush_stiffness_N_per_m"].copy()
    eps = mixed["critical_brush_strain"].copy()
    kb2[::1000] *= 3.0
    eps[::1000] = 0.0038
    mixed = CellParams.from_arrays(
        **mixed | {"brush_stiffness_stage2_N_per_m": kb2, "critical_brush_strain": eps}
    )
    (_, plan), t = _timed(scene_features_routed, scene, mixed, "auto")
    split = plan.split()
    rows.append(
        (
            "auto cells/s (1e5 cells, 0.1 % switching stage → exact)",
            n / t,
            "cells/s",
            f"{t:.2f} s; {split.get('steady', 0)} steady, {split.get('exact', 0)} exact",
        )
    )
    m = 64 if quick else 256
    c = _cells(m, 1)
    scene_features(scene, c.take(np.arange(2)), "exact")
    t = _best(lambda: scene_features(scene, c, "exact"), 1 if quick else 2)
    rows.append((f"exact cells/s ({m} cells, 8 s at 2 kHz, N=9)", m / t, "cells/s", f"{t:.2f} s"))
    # reference at equal accuracy: adaptive Radau on the ring-down (4 ms) vs exact
    one = c.take(np.arange(1))
    dr = replace(drives(scene.protocol)[0], record_s=0.004)
    ex = exact_lti(one, scene.cantilever, dr, quasistatic=False)
    t_ex = _best(lambda: exact_lti(one, scene.cantilever, dr, quasistatic=False))
    t0 = time.perf_counter()
    r = reference(one, scene.cantilever, dr, rtol=1e-6, quasistatic=False)
    t_ref = time.perf_counter() - t0
    err = float(np.max(np.abs(r.u_dynamic_m - ex.u_dynamic_m)) / np.max(np.abs(ex.u_dynamic_m)))
    rows.append(
        (
            "exact speed-up over adaptive reference (4 ms record, rtol=1e-6)",
            t_ref / t_ex,
            "x",
            f"reference {t_ref:.1f} s vs exact {t_ex * 1e3:.1f} ms; reference error {err:.1e}",
        )
    )
    full = drives(scene.protocol)[0]
    t_fx = _best(lambda: reference(one, scene.cantilever, full, method="fixed"))
    t_e8 = _best(lambda: exact_lti(one, scene.cantilever, full))
    rows.append(
        (
            "fixed-step Radau (m from rtol=1e-8) vs exact, full 8 s record, 1 cell",
            t_fx / t_e8,
            "x time",
            f"{t_fx * 1e3:.0f} ms vs {t_e8 * 1e3:.0f} ms",
        )
    )
    rows += switching_rows(quick)
    return pd.DataFrame(rows, columns=["figure", "value", "unit", "note"])


COLUMNS = ["figure", "value", "unit", "note"]


def markdown(df: pd.DataFrame) -> str:
    lines = ["| figure | value | unit | note |", "|---|---|---|---|"]
    for r in df.itertuples(index=False):
        lines.append(f"| {r.figure} | {r.value:.4g} | {r.unit} | {r.note} |")
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    if "--switching" in sys.argv:  # only the rows of the switching cells
        print(markdown(pd.DataFrame(switching_rows("--quick" in sys.argv), columns=COLUMNS)))
    else:
        print(markdown(run("--quick" in sys.argv)))
