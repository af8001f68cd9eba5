"""Contact point and Hertz fit: ours (brushmap.data.afm.afm_curves) against nanite.

Run as ``python benchmarks/bench_contact.py [--repeats N]``. For every force-distance
curve of the shared files (2x2 map, spot3, the bad curve, QI) prints the contact
height of both (tip-position coordinates ``h + F/k``) and their difference, the
Young's modulus (ours from the fitted amplitude with nanite's R = 10 um, nu = 0.5),
the force at 50 nm of indentation, nanite's curve rating, and the time per curve of
each (median of the repeats, preprocessing + fit; the rating after a one-off rater
training). The numbers are quoted in the :mod:`brushmap.data.afm.afm_curves` docstring.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from pathlib import Path

import numpy as np

AFM_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "afm"
FILES = [
    "fmt-jpk-fd_map2x2_extracted.jpk-force-map",
    "fmt-jpk-fd_spot3-0192.jpk-force",
    "fmt-jpk-fd_single_bad_2017-01-16_1.jpk-force",
    "fmt-jpk-fd_2020.02.07-16.29.05.036.jpk-qi-data",
]
R_TIP, NU = 10e-6, 0.5


def _median_time(fn, repeats: int):
    out, times = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times)


def run(repeats: int = 5) -> list[dict]:
    """One row per curve (see the module docstring)."""
    import nanite

    from brushmap.data.afm import afm_curves as ac
    from brushmap.data.afm.measured import load_curves

    rater = ac._nanite_rater("Extra Trees", "zef18")
    rows = []
    for name in FILES:
        path = AFM_DIR / name
        if not path.is_file():
            print(f"skipped {name}: not found in {AFM_DIR}")
            continue
        curves = load_curves(path)
        # fresh nanite objects per repeat (nanite caches a fit by its settings)
        groups = [nanite.load_group(path) for _ in range(repeats + 1)]
        for i, c in enumerate(curves):
            a = c.segment == 0
            h, f, k = c.height[a], c.force[a], c.spring_constant

            def ours(h=h, f=f, k=k):
                base = ac.baseline_from_approach(h, f, 0.3)
                fc = f - base(h)
                return (
                    ac.in_contact(fc, base.sigma),
                    fc,
                    ac.fit_hertz_contact(h, fc, k, int(round(0.3 * h.size))),
                )

            (contact, fc, hz), t_ours = _median_time(ours, repeats)

            fresh = iter(g[i] for g in groups)

            def lib(fresh=fresh):
                idnt = next(fresh)
                idnt.apply_preprocessing(list(ac.NANITE_PREPROCESSING))
                idnt.fit_model(model_key="hertz_para")
                return idnt

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                _, t_lib = _median_time(lib, repeats)
                idnt = lib()
                t0 = time.perf_counter()
                rating = float(rater.rate(datasets=[idnt])[0])
                t_rate = time.perf_counter() - t0
            pf = idnt.fit_properties["params_fitted"]
            seg = idnt["segment"] == 0
            tip, force = idnt["tip position"][seg], idnt["force"][seg]
            offset = float(np.mean(idnt["height (measured)"][seg] + force / k - tip))
            hc_lib = pf["contact_point"].value + offset
            d_ours = (hz.height_m - h) - fc / k
            d_lib = pf["contact_point"].value - tip
            rows.append(
                {
                    "file": name[:32],
                    "curve": c.index,
                    "our_contact_test": contact,
                    "dh_c_nm": 1e9 * (hz.height_m - hc_lib),
                    "E_ours_Pa": 3 * hz.amplitude * (1 - NU**2) / (4 * np.sqrt(R_TIP)),
                    "E_nanite_Pa": pf["E"].value,
                    "F50_ours_pN": 1e12 * ac.force_at_indentation(d_ours, fc, 50e-9),
                    "F50_nanite_pN": 1e12
                    * ac.force_at_indentation(d_lib, force - pf["baseline"].value, 50e-9),
                    "ms_ours": 1e3 * t_ours,
                    "ms_nanite": 1e3 * t_lib,
                    "rating": rating,
                    "ms_rating": 1e3 * t_rate,
                }
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed repetitions per curve")
    args = ap.parse_args()
    import pandas as pd

    df = pd.DataFrame(run(args.repeats))
    pd.set_option("display.width", 250)
    print(df.to_string(index=False, float_format=lambda v: f"{v:.4g}"))


if __name__ == "__main__":
    main()
