"""Column and Lee-Radok/Ting relaxation models on the shared curves (issue 20 §4).

Run as ``python benchmarks/bench_relaxation_contact.py [--radius-m R] [--creep]``.
For the six shared stress-relaxation curves (``fmt-jpk-sr_cell1-0008`` and
``sr_oocyte_cell1-0001 ... 0005``) it builds each loading history as
:func:`brushmap.data.afm.measured.featurise_curve` does, attaches the tip of the scene
``benchmarks/scenes/oocyte_relaxation.toml`` (a sphere of R = 25 um, the colloidal probe
assumed for this oocyte series; see docs/relaxation_contact.md) and compares every model of
:data:`brushmap.data.afm.relaxation_models.ALL_MODELS` with
:func:`brushmap.data.afm.relaxation_models.compare_curves` (the contact models fitted
vectorised over the six curves). It prints per curve and model the BIC of the thinned
curve and its difference to the winner, the residual sd, R^2 and the fitted
parameters, then the wall time of the whole comparison. ``--creep`` adds the
constant-force creep curve (``fmt-jpk-cc_pr14-polymergel``), fitted as a loading
history driven by its measured height (see the docs page for what that means);
``--timing`` times each contact model's batched fit on the six relaxation curves alone;
``--grid-error`` measures the quadrature grid's error against the full-rate quadrature
on ``sr_oocyte_cell1-0001``; ``--radius-check`` fits two models with R = 5 and 25 um;
``--creep-form`` scores the creep curve the creep way (the height predicted at the measured force,
:func:`brushmap.data.afm.relaxation_models.compare_creep`);
``--csv FILE`` writes the rows.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import pandas as pd

AFM_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "afm"
FILES = ["fmt-jpk-sr_cell1-0008.jpk-force"] + [
    f"sr_oocyte_cell1-000{i}.jpk-force" for i in range(1, 6)
]
CREEP = "fmt-jpk-cc_pr14-polymergel-2021.06.30.jpk-force"
#: The scene of these curves: its ``[contact]`` is the tip (a 25 um sphere, assumed).
SCENE = Path(__file__).resolve().parent / "scenes" / "oocyte_relaxation.toml"


def _law(radius_m: float | None):
    """The scene's contact law (``radius_m`` overrides its radius)."""
    from brushmap.forward.contact import contact_law
    from brushmap.scene import load_scene

    contact = load_scene(SCENE).contact
    if radius_m is not None:
        contact = dataclasses.replace(contact, radius_m=radius_m)
    return contact_law(contact)


def _history(path: Path):
    """The curve's loading history, built with measured.py's own steps."""
    from brushmap.data.afm import afm_curves as ac
    from brushmap.data.afm.measured import (
        _SEGMENTS,
        BASELINE_FRACTION,
        load_curves,
        relaxation_history,
    )

    curve = load_curves(path)[0]
    i_prep, i_appr, i_hold = _SEGMENTS[curve.modality]
    appr = curve.segment == i_appr
    h, f = curve.height[appr], curve.force[appr]
    prep = curve.segment == i_prep if i_prep is not None else np.zeros_like(appr)
    if prep.sum() >= ac.MIN_POINTS:
        base, i_fit = ac.baseline_from_pause(curve.force[prep]), 0
    else:
        base = ac.baseline_from_approach(h, f, BASELINE_FRACTION)
        i_fit = int(round(BASELINE_FRACTION * h.size))
    ic = ac.contact_point_index(h, f - base(h), curve.spring_constant, i_fit)
    return relaxation_history(curve, i_hold, base, ic, "all")


def run(radius_m: float | None = None, creep: bool = False) -> tuple[pd.DataFrame, float]:
    """Compare every model on every shared curve; rows per curve and model."""
    from brushmap.data.afm import relaxation_models as rm

    law = _law(radius_m)
    names = [n for n in FILES if (AFM_DIR / n).is_file()]
    hists = [dataclasses.replace(_history(AFM_DIR / n), contact=law) for n in names]
    if creep and (AFM_DIR / CREEP).is_file():
        names.append(CREEP)
        hists.append(dataclasses.replace(_history(AFM_DIR / CREEP), contact=law))
    t0 = time.perf_counter()
    comparisons = rm.compare_curves(hists, errors="return")
    seconds = time.perf_counter() - t0
    rows = []
    for name, cmp in zip(names, comparisons, strict=True):
        if isinstance(cmp, ArithmeticError):
            print(f"{name}: comparison failed: {cmp}")
            continue
        best = cmp.fits[cmp.best].bic
        for model, fit in cmp.fits.items():
            rows.append(
                {
                    "curve": name.removesuffix(".jpk-force"),
                    "model": model,
                    "winner": cmp.best,
                    "bic": fit.bic,
                    "delta_bic": fit.bic - best,
                    "n_parameters": fit.n_parameters,
                    "engaged": fit.engaged,
                    "sigma_nN": 1e9 * fit.sigma_N,
                    "r2": fit.r2,
                    "receding": fit.receding,
                    "params": ", ".join(f"{k}={v:.4g}" for k, v in fit.params.items()),
                }
            )
    return pd.DataFrame(rows), seconds


def timing(radius_m: float | None = None) -> None:
    """Wall time of each contact model's fit, vectorised over the six curves."""
    from brushmap.data.afm import relaxation_models as rm

    law = _law(radius_m)
    hists = [dataclasses.replace(_history(AFM_DIR / n), contact=law) for n in FILES]
    rm._fit_contact(rm.TING_SLS, hists[:1])  # compile the numba kernels once
    sls = None
    for name in rm.CONTACT_MODELS:
        t0 = time.perf_counter()
        if name == "ting_two_stage_brush":
            starts = [rm._contact_starts(name, h, f) for h, f in zip(hists, sls, strict=True)]
        else:
            starts = [rm._contact_starts(name, h) for h in hists]
        fits = rm._fit_contact(rm.ALL_MODELS[name], hists, starts)
        sec = time.perf_counter() - t0
        if name == "ting_sls":
            sls = fits
        ok = sum(f.converged for f in fits)
        grid = hists[0].contact_grid.size
        print(f"{name:22s} {sec:6.1f} s for {len(hists)} curves ({ok} converged; grid {grid})")


def grid_error() -> None:
    """Force on the model grid (interpolated) against the quadrature at every sample."""
    from brushmap.data.afm import relaxation_models as rm
    from brushmap.forward import lee_radok_quadrature as lq

    law = _law(None)
    h = _history(AFM_DIR / FILES[1])
    t, u = h.time_s, h.travel_m - h.travel_m[0]
    kernels = {
        "power law + mu (E0 300 Pa, beta 0.23, mu 0.5 Pa s)": lq.RelaxationKernel.make(
            1, power_law_modulus_Pa=300.0, power_law_exponent=0.23, newtonian_viscosity_Pa_s=0.5
        ),
        "two times (141 + 200 e^-0.56t + 84 e^-0.12t Pa)": lq.RelaxationKernel.make(
            1, 141.0, [[200.0, 84.0]], [[0.56, 0.12]]
        ),
    }
    k, dp = h.spring_constant_N_per_m, 0.5e-6
    idx = h.contact_grid
    for name, ker in kernels.items():
        full = lq.lee_radok_force(t, u, ker, law.prefactor, law.exponent, k, dp).force_N[0]
        g = lq.lee_radok_force(t[idx], u[idx], ker, law.prefactor, law.exponent, k, dp)
        e = rm._to_samples(g.force_N, t, idx)[0] - full
        print(
            f"{name}: grid {idx.size} of {t.size} samples; error rms"
            f" {1e9 * np.sqrt(np.mean(e**2)):.3f} nN, max {1e9 * np.abs(e).max():.3f} nN"
            f" at t = {t[np.argmax(np.abs(e))]:.3f} s"
            f" (peak {1e9 * full.max():.0f} nN)"
        )


def radius_check() -> None:
    """The BIC of two contact models with R = 5 and 25 um (the moduli scale as 1/sqrt R)."""
    from brushmap.data.afm import relaxation_models as rm

    h0 = _history(AFM_DIR / FILES[1])
    for R in (5e-6, 25e-6):
        h = dataclasses.replace(h0, contact=_law(R))
        fits = [rm._fit_contact(rm.ALL_MODELS[m], [h])[0] for m in ("ting_sls", "ting_two_times")]
        tau = fits[1].tau
        bic = [round(rm._with_tau(f, h, tau).bic, 3) for f in fits]
        print(
            f"R = {R:.0e} m: BIC ting_sls, ting_two_times = {bic}; "
            f"ting_sls e_inf = {fits[0].params['e_inf_Pa']:.2f} Pa"
        )


def creep_form() -> None:
    """The creep curve scored by its height at the held force (compare_creep)."""
    from brushmap.data.afm import relaxation_models as rm

    h = dataclasses.replace(_history(AFM_DIR / CREEP), contact=_law(None))
    t0 = time.perf_counter()
    fits = rm.compare_creep(h)
    seconds = time.perf_counter() - t0
    best = rm.best_model(fits)
    for nm, f in fits.items():
        print(
            f"{nm:16s} BIC {f.bic:8.1f} (delta {f.bic - fits[best].bic:6.1f})"
            f"  height residual sd {1e9 * f.sigma_N:.2f} nm  R2 {f.r2:.5f}"
            f"  {', '.join(f'{k}={v:.4g}' for k, v in f.params.items())}"
        )
    print(f"best: {best}; compare_creep {seconds:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius-m", type=float, default=None, help="default: the scene's")
    ap.add_argument("--creep", action="store_true")
    ap.add_argument("--timing", action="store_true")
    ap.add_argument("--csv", type=Path)
    ap.add_argument("--grid-error", action="store_true")
    ap.add_argument("--radius-check", action="store_true")
    ap.add_argument("--creep-form", action="store_true")
    args = ap.parse_args()
    if args.creep_form:
        creep_form()
        return
    if args.timing:
        timing(args.radius_m)
        return
    if args.grid_error:
        grid_error()
        return
    if args.radius_check:
        radius_check()
        return
    df, seconds = run(args.radius_m, args.creep)
    if args.csv:
        df.to_csv(args.csv, index=False)
    with pd.option_context("display.width", 250, "display.max_colwidth", 120):
        print(df.drop(columns="params").to_string(index=False, float_format="%.4g"))
        print()
        for _, r in df.iterrows():
            print(f"{r.curve:32s} {r.model:22s} {r.params}")
    piv = df.pivot(index="curve", columns="model", values="bic")
    print("\nBIC differences per curve:")
    col = piv.drop(columns=[c for c in piv.columns if c.startswith("ting_")])
    tt = piv["ting_two_times"]
    print("  column two_stage_brush - best other column model:")
    print((col["two_stage_brush"] - col.drop(columns="two_stage_brush").min(axis=1)).round(1))
    print("  ting_two_times - column two_stage_brush:")
    print((tt - piv["two_stage_brush"]).round(1))
    print("  ting_two_stage_brush - best contact model without brush:")
    plain = piv[["ting_sls", "ting_power_law", "ting_two_times"]].min(axis=1)
    print((piv["ting_two_stage_brush"] - plain).round(1))
    print(f"\ncompare_curves on {len(piv)} curves: {seconds:.1f} s wall")


if __name__ == "__main__":
    main()
