"""SLS against power law per pixel on the shared microrheology map (MODEL.md §12).

Run as ``python benchmarks/bench_spectrum_models.py [--radius-m R]``. A rough E*(f) per
pixel from the existing reader's outputs (until the read products of issue 20 §3 land):

1. the complex ratio X = Z_deflection/Z_height and its error per pixel and frequency
   (:func:`brushmap.data.afm.microrheology.ratio_from_map`);
2. the drag coefficient c shared by the pixels
   (:func:`brushmap.data.afm.microrheology.fit_drag_coefficient`);
3. the contact stiffness K* = −(k X + iωc)/(1 + X) (tip force balance k d = −K (h + d)
   − c dh/dt), its error by linear propagation, |dK/dX| = |k − iωc|/|1 + X|²;
4. E* = K* (1 − ν²)/(2 √(R δ₀)) (Hertz linearised about the operating indentation
   δ₀ = the pixel's largest approach indentation ``max_indentation_m``, MODEL.md §10),
   R = 5 µm by default.

The scale factor of step 4 multiplies E′, E″ and their errors alike, so the model
choice (χ², BIC) does not depend on R or δ₀. Prints per pixel the BIC of each model,
their difference and the winner, the fitted parameters, and the medians.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

MAP = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "data"
    / "afm"
    / "microrheology_map4x4_2021-11-05.jpk-force-map"
)


def spectra(radius_m: float = 5e-6, poisson_ratio: float = 0.5):
    """(f, E′, E″, se′, se″) of the ok pixels of the shared map (rough, see above)."""
    from brushmap.data.afm.microrheology import (
        fit_drag_coefficient,
        ratio_from_map,
        read_microrheology_map,
    )

    ds = read_microrheology_map(MAP)
    f, X, se_X, k = ratio_from_map(ds)
    drag = fit_drag_coefficient(f, X, se_X, k)
    c = drag.drag_coefficient_N_s_per_m
    w = 2 * np.pi * f
    K = -(k * X + 1j * w * c) / (1.0 + X)
    se_K = np.abs(k - 1j * w * c) / np.abs(1.0 + X) ** 2 * se_X
    ok = (ds["qc_flag"].values == "ok").ravel()
    d0 = ds["max_indentation_m"].values.ravel()[ok]
    factor = (1.0 - poisson_ratio**2) / (2.0 * np.sqrt(radius_m * d0))[:, None]
    E = K * factor
    se = se_K * factor
    return f, E.real, E.imag, se, se, c


def main() -> None:
    from brushmap.data.afm.spectrum_models import compare_spectra

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius-m", type=float, default=5e-6)
    args = ap.parse_args()
    f, Ep, Epp, s1, s2, c = spectra(args.radius_m)
    print(f"drag coefficient c = {c:.3g} N s/m; frequencies {f.tolist()} Hz; {Ep.shape[0]} pixels")
    t0 = time.perf_counter()
    res = {nt: compare_spectra(f, Ep, Epp, s1, s2, newtonian=nt) for nt in (True, False)}
    seconds = time.perf_counter() - t0
    for nt, cmp in res.items():
        sls, plw = cmp.fits["sls"], cmp.fits["power_law"]
        d = plw.bic - sls.bic
        print(f"\npower law {'with' if nt else 'without'} the Newtonian term:")
        print(
            " pixel  E'(1Hz)  bic_sls  bic_pl  pl-sls  best       E0      beta    mu"
            "    | e0   e1   alpha"
        )
        for i in range(Ep.shape[0]):
            mu = plw.params.get("newtonian_viscosity_Pa_s", np.zeros(Ep.shape[0]))[i]
            print(
                f" {i:4d}  {Ep[i, np.argmin(f)]:7.1f}  {sls.bic[i]:7.1f}  {plw.bic[i]:7.1f}"
                f"  {d[i]:7.1f}  {cmp.best[i]:9s}  {plw.params['power_law_modulus_Pa'][i]:6.1f}"
                f"  {plw.params['power_law_exponent'][i]:.3f}"
                f"  {mu:.3g} | {sls.params['e0_Pa'][i]:.0f} {sls.params['e1_Pa'][i]:.0f}"
                f" {sls.params['alpha_per_s'][i]:.3g}"
            )
        print(
            f" power law preferred on {int(np.sum(cmp.best == 'power_law'))}/{Ep.shape[0]} pixels;"
            f" median BIC(power law) - BIC(SLS) = {np.median(d):.1f}"
            f" (range {d.min():.1f} .. {d.max():.1f});"
            f" median beta = {np.median(plw.params['power_law_exponent']):.3f};"
            f" median chi2/dof: SLS {np.median(sls.chi2_per_dof):.2f},"
            f" power law {np.median(plw.chi2_per_dof):.2f}"
        )
    print(f"\ncompare_spectra (both variants, {Ep.shape[0]} pixels): {seconds:.2f} s")


if __name__ == "__main__":
    main()
