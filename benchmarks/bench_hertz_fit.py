"""Young's modulus of the shared force curves: ours (brushmap.data.afm.hertz_fit) vs nanite.

For every force-distance curve of the shared files with a contact, the Hertz fit of
``brushmap read`` (sphere R = 10 um, nu = 0.5: nanite's ``hertz_para`` defaults; and a
cone of half-angle 35 deg against ``hertz_cone``) beside nanite 4.2's fit of the same
model after its default preprocessing (``NANITE_PREPROCESSING``). Prints one row per
curve: E both ways and their ratio, the contact points' distance (tip-position
coordinates), R^2, the runs-test z and the time per curve.

``--residuals``: the residual statistics of the sphere fit (R = 10 um) on every shared
curve with a contact (force maps, single curves, relaxation and creep approaches, the
microrheology map's approaches): lag-1 autocorrelation and runs-test z of the raw
residual, the runs-test z of the 40 block means (the flag), the rms of the block means
against the white noise (sd of the first difference / sqrt 2).

``--moduli``: ``brushmap read`` of the microrheology map and the creep curve with a
sphere of R = 5 um: per frequency the median over pixels of E', E'', their standard
error and delta_0, beside the literal MODEL.md 10 form (F*/delta* - i w b) that puts the
drag on the tip's velocity; the power-law slope of E'; the creep features.

Used for ``docs/measured_products.md``; run ``python benchmarks/bench_hertz_fit.py``,
``python benchmarks/bench_hertz_fit.py --residuals`` and ``... --moduli``.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

from brushmap.data.afm import afm_curves as ac
from brushmap.data.afm.hertz_fit import RUNS_Z_LIMIT, fit_approach, runs_test_z, tip_law
from brushmap.data.afm.measured import _SEGMENTS, BASELINE_FRACTION, load_curves
from brushmap.scene import Contact

AFM = Path(__file__).resolve().parents[2] / "shared" / "data" / "afm"
FILES = (
    "fmt-jpk-fd_spot3-0192.jpk-force",
    "fmt-jpk-fd_map2x2_extracted.jpk-force-map",
    "fmt-jpk-fd_2020.02.07-16.29.05.036.jpk-qi-data",
)
MODELS = {
    "sphere": (Contact("sphere", radius_m=10e-6), "hertz_para", {}),
    "cone": (Contact("cone", half_angle_deg=35.0), "hertz_cone", {"alpha": 35.0}),
}


def nanite_fits(path: Path, model_key: str, params: dict) -> list[dict]:
    """nanite's fit of every curve: E, contact point (as h + F/k), R^2, time."""
    import nanite

    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for idnt in nanite.load_group(path):
            t0 = time.perf_counter()
            idnt.apply_preprocessing(list(ac.NANITE_PREPROCESSING))
            p = idnt.get_initial_fit_parameters(model_key=model_key)
            for name, value in params.items():
                p[name].set(value)
            idnt.fit_model(model_key=model_key, params_initial=p)
            dt = time.perf_counter() - t0
            fp = idnt.fit_properties
            pf = fp["params_fitted"]
            seg = idnt["segment"] == 0
            tip, force = idnt["tip position"][seg], idnt["force"][seg]
            k = idnt.metadata["spring constant"]
            offset = float(np.mean(idnt["height (measured)"][seg] + force / k - tip))
            out.append(
                {
                    "E": pf["E"].value,
                    "h_c": pf["contact_point"].value + offset,
                    "success": bool(fp["success"]),
                    "time_s": dt,
                }
            )
    return out


def ours(curve, contact: Contact) -> dict:
    """Our fit as ``brushmap read`` does it (baseline of the first 30 %, then the law)."""
    t0 = time.perf_counter()
    a = curve.segment == _SEGMENTS[curve.modality][1]
    h, f = curve.height[a], curve.force[a]
    base = ac.baseline_from_approach(h, f, BASELINE_FRACTION)
    fc = f - base(h)
    contact_ok = ac.in_contact(fc, base.sigma)
    fit = fit_approach(h, fc, curve.spring_constant, tip_law(contact), int(round(0.3 * h.size)))
    dt = time.perf_counter() - t0
    i = int(np.argmin(np.abs(h - fit.contact_height_m)))
    return {
        "E": fit.youngs_modulus_Pa,
        "E_se": fit.youngs_modulus_se_Pa,
        "h_c": fit.contact_height_m + fc[i] / curve.spring_constant,
        "r2": fit.r2,
        "z": fit.runs_z,
        "contact": contact_ok,
        "time_s": dt,
    }


def residuals() -> None:
    """Residual statistics of the sphere fit on every shared curve with a contact."""
    from brushmap.data.afm.jpk_archive import read_archive

    law = tip_law(Contact("sphere", radius_m=10e-6))
    rows = []
    for path in sorted(AFM.glob("*jpk*")):
        if "microrheology" in path.name:
            for c in read_archive(path):
                seg = c.segments[0]
                rows.append(
                    (
                        f"microrheology #{c.index}",
                        np.asarray(seg.channels["measuredHeight"], dtype=float),
                        np.asarray(seg.channels["vDeflection"], dtype=float),
                        c.spring_constant_N_per_m,
                    )
                )
            continue
        for c in load_curves(path):
            a = c.segment == _SEGMENTS[c.modality][1]
            rows.append(
                (f"{path.name[:34]} #{c.index}", c.height[a], c.force[a], c.spring_constant)
            )
    print(
        "curve                                  n_contact F_max[nN] lag1_raw z_raw  z_block  "
        "systematic[pN] white[pN] flag"
    )
    n_flag = n_fit = 0
    for name, h, f, k in rows:
        base = ac.baseline_from_approach(h, f, BASELINE_FRACTION)
        fc = f - base(h)
        if not ac.in_contact(fc, base.sigma):
            print(f"{name:38s} no contact")
            continue
        fit = fit_approach(h, fc, k, law, int(round(BASELINE_FRACTION * h.size)))
        r = (fit.force_N - fit.fitted_N)[fit.indentation_m > 0]
        white = float(np.std(np.diff(r)) / np.sqrt(2))
        n_fit += 1
        n_flag += fit.systematic
        print(
            f"{name:38s} {fit.n_contact:9d} {fc.max() * 1e9:9.2f} {fit.lag1:8.3f} "
            f"{runs_test_z(r, n_blocks=r.size):6.1f} {fit.runs_z:7.2f} "
            f"{fit.systematic_N * 1e12:13.1f} {white * 1e12:9.1f} "
            f"{'systematic' if fit.systematic else 'ok'}"
        )
    print(f"flagged (block z < {RUNS_Z_LIMIT:g}): {n_flag} of {n_fit} curves with a contact")


def moduli() -> None:
    """E'(f), E''(f) of the microrheology map and the creep features (sphere R = 5 um)."""
    import dataclasses

    from brushmap.data.afm.readers import read_measured_map
    from brushmap.fields import frequency_tag
    from brushmap.forward.contact import linearised_stiffness_factor_m
    from brushmap.scene import load_scene

    sc = dataclasses.replace(load_scene("cervical"), contact=Contact("sphere", radius_m=5e-6))
    t0 = time.perf_counter()
    ds = read_measured_map([AFM / "microrheology_map4x4_2021-11-05.jpk-force-map"], scene=sc)
    print(f"read (16 pixels, Hertz fits, drag fit): {time.perf_counter() - t0:.1f} s")
    b = float(ds.attrs["drag_N_s_per_m"])
    print(f"drag b = {b:.4g} N s/m ({ds.attrs['drag_source']})")
    law = tip_law(sc.contact)
    print("f[Hz]  E'[Pa]  E''[Pa]  se[Pa]  delta0[nm]  |  literal (F*/d* - iwb): E'  E''")
    freqs = ds.attrs["modulation_frequencies_Hz"]
    med = []
    for f in freqs:
        tag = frequency_tag(f)
        e1 = ds[f"storage_modulus_{tag}_Pa"].values
        e2 = ds[f"loss_modulus_{tag}_Pa"].values
        se = ds[f"storage_modulus_{tag}_se_Pa"].values
        d0 = ds[f"operating_indentation_{tag}_m"].values
        kc = (
            ds[f"contact_stiffness_{tag}_real_N_per_m"].values
            + 1j * ds[f"contact_stiffness_{tag}_imag_N_per_m"].values
        )
        lit = (kc - 2j * np.pi * f * b) / linearised_stiffness_factor_m(law, d0)
        med.append(np.nanmedian(e1))
        print(
            f"{f:5g} {np.nanmedian(e1):7.1f} {np.nanmedian(e2):8.1f} {np.nanmedian(se):7.2f} "
            f"{np.nanmedian(d0) * 1e9:10.1f}  |  {np.nanmedian(lit.real):8.1f} "
            f"{np.nanmedian(lit.imag):6.1f}"
        )
    slope = np.polyfit(np.log(freqs), np.log(med), 1)[0]
    print(f"E' ~ f^{slope:.3f} (median over pixels, 1-300 Hz)")
    e = ds["youngs_modulus_Pa"].values
    print(
        f"approach E: median {np.nanmedian(e):.1f} Pa, range {np.nanmin(e):.1f}-"
        f"{np.nanmax(e):.1f} Pa; hertz_qc_flag systematic: "
        f"{int((ds['hertz_qc_flag'].values == 'systematic_residuals').sum())} of 16"
    )
    cc = read_measured_map([AFM / "fmt-jpk-cc_pr14-polymergel-2021.06.30.jpk-force"], scene=sc)
    for v in cc.data_vars:
        if v.startswith(("creep_", "youngs_", "max_indentation")):
            print(f"creep curve {v} = {float(cc[v].values[0, 0]):.4g} {cc[v].attrs['units']}")
    print(f"creep curve qc_flag = {cc['qc_flag'].values[0, 0]}")


def main() -> None:
    print(
        "model  file                    curve  E_ours[Pa]  E_nanite[Pa]  ratio  dh_c[nm]  "
        "R2     runs_z  contact  t_ours[ms] t_nanite[ms]"
    )
    for shape, (contact, key, params) in MODELS.items():
        for name in FILES:
            path = AFM / name
            libs = nanite_fits(path, key, params)
            for c, lib in zip(load_curves(path), libs, strict=True):
                o = ours(c, contact)
                print(
                    f"{shape:6s} {name[8:30]:22s} {c.index:5d}  {o['E']:10.4g}  {lib['E']:12.4g}  "
                    f"{o['E'] / lib['E']:5.3f}  {(o['h_c'] - lib['h_c']) * 1e9:8.1f}  "
                    f"{o['r2']:.4f} {o['z']:7.2f}  {str(o['contact']):7s}  "
                    f"{o['time_s'] * 1e3:9.1f} {lib['time_s'] * 1e3:11.1f}"
                )


if __name__ == "__main__":
    if "--residuals" in sys.argv[1:]:
        residuals()
    elif "--moduli" in sys.argv[1:]:
        moduli()
    else:
        main()
