"""Accuracy of the segmented steady route's Lee–Radok approach (MODEL.md §10): figures.

    python benchmarks/bench_segmented_contact.py [--cells 60]

Cells of the broad prior of the shared microrheology map's derived scene (sphere,
R = 5 µm, lumped lever), the force at δ* and the indentation at the trigger from
:func:`brushmap.forward.segmented_steady.lee_radok_to_indentation` / ``_to_force``
against scipy's Radau (rtol 1e-12) of F + p₁Ḟ = A₀δⁿ + p₁A_g d(δⁿ)/dt, δ = vt − F/k:
the largest relative error for one pass of M nodes and for M and 2M with Richardson.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
MR = ROOT.parent / "shared" / "data" / "afm" / "microrheology_map4x4_2021-11-05.jpk-force-map"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=60)
    a = ap.parse_args()
    from brushmap.data.afm.measured_scene import derive_scene
    from brushmap.forward import segmented_steady as ss
    from brushmap.forward.cell import operators, series_brush_modulus
    from brushmap.inference.priors import make_prior

    with tempfile.TemporaryDirectory() as td:
        sc = derive_scene([MR], tip_radius_m=5e-6, base_dir=Path(td)).scene
    c = ss.segmented_setup(sc)
    raw = make_prior(sc, "broad").sample_raw(a.cells, np.random.default_rng(7))
    lb, lv = raw["brush_length_m"], sc.cell.cell_length_m
    K = sc.cell.area_ratio * raw["brush_density_per_m2"] * raw["brush_stiffness_N_per_m"] * lb
    Ks = series_brush_modulus(K, lb, lv, sc.cell.series_strain)
    p1, q0, q1 = operators(Ks, raw["e0_Pa"], raw["e1_Pa"], raw["alpha_per_s"], lb, lv)
    L = lb + lv
    A0, Ag, _ = ss.young_moduli(p1, q0, q1, L, c)
    n, k, v = c.contact_exponent, c.spring_constant_N_per_m, c.velocity_m_per_s
    refF, refd = [], []
    for i in range(a.cells):

        def rhs(t, y, i=i):
            d = max(v * t - y[0] / k, 0.0)
            g = p1[i] * Ag[i] * n * d ** (n - 1)
            return [(A0[i] * d**n - y[0] + g * v) / (p1[i] + g / k)]

        def at_d(t, y):
            return v * t - y[0] / k - c.qs_indentation_m

        def at_f(t, y):
            return y[0] - c.setpoint_N

        at_d.terminal = at_f.terminal = True
        r = solve_ivp(rhs, (0, 1e3), [0.0], "Radau", rtol=1e-12, atol=1e-26, events=[at_d, at_f])
        refF.append(r.y_events[0][0][0] if r.t_events[0].size else np.nan)
        r = solve_ivp(rhs, (0, 1e3), [0.0], "Radau", rtol=1e-12, atol=1e-26, events=[at_f])
        refd.append(v * r.t_events[0][0] - c.setpoint_N / k if r.t_events[0].size else np.nan)
    refF, refd = np.array(refF), np.array(refd)
    print(f"cells {a.cells}: alpha_i {1 / p1.max():.2g} to {1 / p1.min():.2g} /s")
    for M, rich in ((12, False), (4, True), (6, True)):
        ss.LEE_RADOK_NODES, ss.LEE_RADOK_RICHARDSON = M, rich
        F, _ = ss.lee_radok_to_indentation(p1, q0, q1, L, c, c.qs_indentation_m)
        d, _ = ss.lee_radok_to_force(p1, q0, q1, L, c, c.setpoint_N)
        print(
            f"M = {M}{' + Richardson' if rich else ''}: force at delta* "
            f"{np.nanmax(np.abs(F / refF - 1)):.2e}, indentation at the trigger "
            f"{np.nanmax(np.abs(d / refd - 1)):.2e} (largest relative error)"
        )


if __name__ == "__main__":
    main()
