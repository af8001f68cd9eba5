"""The intracellular power law on the segmented steady route (MODEL.md §12): throughput
beside the SLS route and the error against the grid size, in one run.

Run as ``PYTHONPATH=. python benchmarks/bench_power_law.py [--cells N] [--repeat R]``.
The scene is the one a user derives from the shared microrheology map::

    python -m brushmap scene /work/shared/data/afm/microrheology_map4x4_2021-11-05.jpk-force-map \\
        --out /tmp/h1mr.toml --tip-radius-m 5e-6

(a 5 µm sphere, the lumped lever, a triggered approach, a 0.5 s constant-force pause and
six modulations), run once by this script into a temporary folder. Printed:

* cells/s of ``scene_features(..., "steady")`` for the SLS scene and for the same scene
  with ``[cell] intracellular = "power_law"`` on the same N cells (the SLS parameters
  drawn from the scene's normal population, E₀ log-normal about 300 Pa with σ_log 0.25,
  β uniform in [0.1, 0.3]), best of R, and their ratio;
* the largest error of every feature family (``qs_force_N`` relative, amplitudes
  relative, phases in rad) against a grid of 1024 + 1024 nodes for M approach and M pause
  nodes, M = 16 … 256, and the observed order between successive M.

Quoted in docs/power_law.md.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from brushmap.data.synthetic.params import cell_params_from_table
from brushmap.data.synthetic.population import sample_parameters
from brushmap.forward.features import scene_features
from brushmap.forward.power_law_segmented import PowerLawGrid, power_law_segmented_features
from brushmap.scene import load_scene

MR = (
    Path(__file__).resolve().parents[2]
    / "shared/data/afm/microrheology_map4x4_2021-11-05.jpk-force-map"
)


def derived_scene(folder: Path) -> Path:
    out = folder / "mr.toml"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "brushmap",
            "scene",
            str(MR),
            "--out",
            str(out),
            "--tip-radius-m",
            "5e-6",
        ],
        check=True,
        capture_output=True,
    )
    return out


def cells(sls, pl, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    df = sample_parameters(sls, n, rng)
    df = df.drop(columns=["label", "cell_id"])
    sls_cells = cell_params_from_table(df, sls.cell, allow_extra=True)
    m = len(df)
    df = df.assign(
        power_law_modulus_Pa=300.0 * np.exp(0.25 * rng.standard_normal(m)),
        power_law_exponent=rng.uniform(0.1, 0.3, m),
    )
    return sls_cells, cell_params_from_table(df, pl.cell, allow_extra=True)


def best_time(fn, repeat: int) -> float:
    fn()  # compile / warm
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return min(out)


def errors(pl, cell, Ms, ref_M=1024):
    ref = power_law_segmented_features(pl, cell, grid=PowerLawGrid(ref_M, ref_M))
    rows = []
    for M in Ms:
        f = power_law_segmented_features(pl, cell, grid=PowerLawGrid(M, M))
        qs = float(np.nanmax(np.abs(f["qs_force_N"] / ref["qs_force_N"] - 1)))
        amp = max(float(np.max(np.abs(f[k] / ref[k] - 1))) for k in f if "amplitude" in k)
        ph = max(float(np.max(np.abs(f[k] - ref[k]))) for k in f if "phase" in k)
        rows.append((M, qs, amp, ph))
    return rows


def fast_arm(sls) -> None:
    """The SLS route against scipy's Radau for a fast arm (α = 1000 /s), beside the
    quadrature with an SLS kernel: why the test uses Radau as the oracle there."""
    from scipy.integrate import solve_ivp

    import brushmap.forward.segmented_steady as ss
    from brushmap.forward.cell import CellParams
    from brushmap.forward.lee_radok_quadrature import RelaxationKernel
    from brushmap.forward.power_law import sls_complex_modulus_Pa
    from brushmap.forward.power_law_segmented import kernel_segmented_features
    from brushmap.forward.segmented import segmented_features

    e0, e1, al = 50.0, 2000.0, 1e3
    cell = CellParams.from_arrays(
        brush_density_per_m2=300e12,
        brush_stiffness_N_per_m=0.01,
        brush_length_m=2.4e-6,
        area_ratio=1e-4,
        cell_length_m=8e-6,
        e0_Pa=e0,
        e1_Pa=e1,
        alpha_per_s=al,
    )
    sc = replace(sls, channels=("qs_force_N",))
    c = ss.segmented_setup(sc)
    ops = cell.stage_operators()
    A0, Ag, p1 = (
        float(x[0])
        for x in ss.young_moduli(ops.p1_s[0], ops.q0_Pa[0], ops.q1_Pa_s[0], ops.total_length_m, c)
    )
    n, k, v, d = (
        c.contact_exponent,
        c.spring_constant_N_per_m,
        c.velocity_m_per_s,
        c.qs_indentation_m,
    )

    def f(t, y):
        dl = max(v * t - y[0] / k, 0.0)
        g = p1 * Ag * n * dl ** (n - 1)
        return [(A0 * dl**n - y[0] + g * v) / (p1 + g / k)]

    def hit(t, y):
        return v * t - y[0] / k - d

    hit.terminal = True
    ref = solve_ivp(f, (0, 100.0), [0.0], method="Radau", rtol=1e-12, atol=1e-24, events=hit)
    F_ref = ref.y_events[0][0][0]
    print(f"\nfast SLS arm (e0 {e0:g} Pa, e1 {e1:g} Pa, alpha {al:g} /s), qs_force_N vs Radau:")
    print("| route | nodes | relative error |")
    print("|---|---|---|")
    saved = ss.LEE_RADOK_NODES
    try:
        for M in (4, 64, 256, 1024):
            ss.LEE_RADOK_NODES = M
            F = segmented_features(sc, cell, "steady")["qs_force_N"][0]
            print(
                f"| SLS route (exponential integrator, Richardson) | {M} + {2 * M} | "
                f"{abs(F / F_ref - 1):.2e} |"
            )
    finally:
        ss.LEE_RADOK_NODES = saved
    ker = RelaxationKernel.make(1, relaxed_Pa=e0, arm_moduli_Pa=[[e1]], arm_rates_per_s=[[al]])

    def mod(w):
        return sls_complex_modulus_Pa(w[None, :], e0, e1, al)

    for M in (64, 256, 1024):
        F = kernel_segmented_features(
            sc, cell, ker, mod, grid=PowerLawGrid(M, 16), names=["qs_force_N"]
        )["qs_force_N"][0]
        print(f"| quadrature, SLS kernel | {M} | {abs(F / F_ref - 1):.2e} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--error-cells", type=int, default=20)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        sls = load_scene(derived_scene(Path(tmp)))
    pl = replace(sls, cell=replace(sls.cell, intracellular="power_law"))
    c_sls, c_pl = cells(sls, pl, args.cells)
    n = c_sls.n_cells
    t_sls = best_time(lambda: scene_features(sls, c_sls, "steady"), args.repeat)
    t_pl = best_time(lambda: scene_features(pl, c_pl, "steady"), args.repeat)
    print(f"scene {sls.name}: {n} cells, best of {args.repeat}")
    print("| route | s | cells/s |")
    print("|---|---|---|")
    print(f"| SLS, segmented steady | {t_sls:.3f} | {n / t_sls:,.0f} |")
    print(f"| power law, segmented steady | {t_pl:.3f} | {n / t_pl:,.0f} |")
    print(f"power law / SLS time ratio: {t_pl / t_sls:.1f}")
    sub = c_pl.take(np.arange(min(args.error_cells, n)))
    rows = errors(pl, sub, [16, 32, 64, 128, 256])
    print(f"\nerror against 1024 + 1024 nodes ({sub.n_cells} cells, β in [0.1, 0.3]):")
    print("| M (approach = pause nodes) | qs_force_N (rel) | amplitudes (rel) | phases (rad) |")
    print("|---|---|---|---|")
    for M, qs, amp, ph in rows:
        print(f"| {M} | {qs:.2e} | {amp:.2e} | {ph:.2e} |")
    q = [np.log2(a[1] / b[1]) for a, b in zip(rows[:-1], rows[1:], strict=True)]
    a = [np.log2(x[2] / y[2]) for x, y in zip(rows[:-1], rows[1:], strict=True)]
    print("observed order, qs_force_N: " + ", ".join(f"{x:.2f}" for x in q))
    print("observed order, amplitudes: " + ", ".join(f"{x:.2f}" for x in a))
    fast_arm(sls)


if __name__ == "__main__":
    main()
