"""The lumped lever of the shared microrheology map (MODEL.md §10; issue 20 §2): figures.

    python benchmarks/bench_lever.py

1. The drag coefficient b from the free part of the approach and the retract
   (hysteresis F_approach − F_retract = b (v_approach + v_retract) over the top 1 µm of
   the common height range, per curve).
2. b fitted over the map (:func:`brushmap.data.afm.microrheology.fit_drag_coefficient`, the
   lumped lever with the drag on the base velocity, φ = 0) against the same fit with the
   drag on the tip's absolute velocity (φ = 1): χ²/dof of each.
3. The contact stiffness K(ω) = −(kX + iωb)/(1 + X) implied by each pixel's measured
   ratio X under the lumped lever (φ = 0): sign of K′ at every frequency (the SU-8 beam
   gave K′ < 0 at 300 Hz).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
MR = ROOT.parent / "shared" / "data" / "afm" / "microrheology_map4x4_2021-11-05.jpk-force-map"


def fit(freqs, x, se, k, phi):
    """The drag fit of fit_drag_coefficient with the drag on ẇ₀ + φu̇ (same parameters)."""
    f = np.asarray(freqs, dtype=float)
    n = x.shape[0]
    k_app = np.abs(-k * x[:, 0] / (1 + x[:, 0]))
    p0 = np.concatenate(
        [[1.0], np.column_stack([np.log(k_app), np.full(n, 0.2), np.full(n, 0.1)]).ravel()]
    )
    lo = np.concatenate([[0.0], np.tile([-np.inf, 0.0, 0.0], n)])
    hi = np.concatenate([[np.inf], np.tile([np.inf, 1.0, np.inf], n)])
    w = 2 * np.pi * f

    def model(p):
        q = p[1:].reshape(n, 3)
        c = p[0] * 1e-6
        kc = np.exp(q[:, :1]) * (1j * f) ** q[:, 1:2] + 1j * w * q[:, 2:3] * 1e-6
        return -(kc + 1j * w * c) / (k + kc + 1j * w * c * phi)

    def resid(p):
        r = (model(p) - x) / se
        return np.concatenate([r.real.ravel(), r.imag.ravel()])

    r = least_squares(resid, p0, bounds=(lo, hi), x_scale="jac", xtol=1e-12, ftol=1e-12)
    dof = r.fun.size - r.x.size
    return r.x[0] * 1e-6, float(r.fun @ r.fun) / dof


def main() -> None:
    from brushmap.data.afm.measured_scene import free_part_drag
    from brushmap.data.afm.microrheology import ratio_from_map, read_microrheology

    hy = free_part_drag(MR)
    print(
        f"free-part hysteresis: b median {hy.median_N_s_per_m:.3g} N s/m, "
        f"quartiles {hy.q25_N_s_per_m:.3g} … {hy.q75_N_s_per_m:.3g}, "
        f"se of the median {hy.se_N_s_per_m:.2g} ({hy.n_curves} curves)"
    )
    ds, _ = read_microrheology(MR)
    freqs, x, se, k = ratio_from_map(ds)
    order = np.argsort(freqs)
    freqs, x, se = np.asarray(freqs)[order], x[:, order], se[:, order]
    for phi in (0.0, 1.0):
        b, chi2 = fit(freqs, x, se, k, phi)
        print(
            f"map fit, drag on {'tip' if phi else 'base'} velocity: b = {b:.4g} N s/m, "
            f"chi2/dof {chi2:.3f}"
        )
        if phi == 0.0:
            w = 2 * np.pi * freqs
            K = -(k * x + 1j * w * b) / (1 + x)
            for j, f in enumerate(freqs):
                print(
                    f"  {f:5g} Hz: K' median {np.median(K[:, j].real):.4g} N/m, "
                    f"min {K[:, j].real.min():.4g}; K'' median {np.median(K[:, j].imag):.4g}"
                )


if __name__ == "__main__":
    main()
