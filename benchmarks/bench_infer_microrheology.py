"""``brushmap infer`` on the shared microrheology map (issue 13 §3): figures for the README.

    python benchmarks/bench_infer_microrheology.py [--out DIR]

Derives the scene (``brushmap scene … --tip-radius-m 5e-6``), reads the map (``brushmap
read … --scene``) and runs, in this process:

1. ``infer`` with every channel of the scene under ``--prior broad`` → the refusal
   (no pixel in domain) and what it names;
2. ``infer --prior population`` on the 1–100 Hz channels → the refusal;
3. ``infer --prior broad`` (batched NUTS, defaults 4 × 1000 + 200) on the scene's own
   channels (the 1–100 Hz pairs) → R-hat max, ESS min, divergences, PPC coverage (all 13
   channels; the 10 fitted; per channel), wall time;
4. the same with the measured per-pixel excitation folded into the amplitudes
   (amplitude × A_scene/A_pixel: U is linear in A) → the shift of the posterior means of
   the series moduli in posterior sd: does the pixel-to-pixel spread of the excitation
   matter against the noise?;
5. diagnostics of the two findings that set the scene's channels: the cell impedance
   implied at 300 Hz by the scene's beam (Re Z < 0: no passive cell), and the ratio of the
   predicted to the measured ``qs_force_N`` against δ_max/δ* (contact area: the scene has
   one S = πRδ_mod, the modulations'; δ* on the approach is shallower).

Rows go to ``DIR/bench_infer_microrheology.csv`` and stdout. Wall times on this shared
2-core machine move by ±20 %; the compiled density comes from the disk cache after the
first run (``$BRUSHMAP_CACHE_DIR``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
MR = ROOT.parent / "shared" / "data" / "afm" / "microrheology_map4x4_2021-11-05.jpk-force-map"
HF = [
    f"hf_{k}_{f}Hz_{u}"
    for f in (1, 3, 10, 30, 100)
    for k, u in (("amplitude", "m"), ("phase", "rad"))
]


def _cli(args: list[str]) -> tuple[int, str, float]:
    from brushmap.cli import main

    err = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stderr(err):
        rc = main(args)
    return rc, err.getvalue(), time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    import tempfile

    from brushmap.inference.ppc import ppc_table
    from brushmap.inference.steady_pt import steady_constants
    from brushmap.scene import load_scene

    rows: list[tuple[str, object]] = []
    with tempfile.TemporaryDirectory() as td:
        d = Path(td)
        toml, nc = d / "mr.toml", d / "mr.nc"
        _cli(["scene", str(MR), "--out", str(toml), "--tip-radius-m", "5e-6", "--quiet"])
        _cli(["read", str(MR), "--scene", str(toml), "--out", str(nc), "--quiet"])
        scene = load_scene(toml)
        base = ["infer", str(nc), "--scene", str(toml), "--quiet"]
        from brushmap.inference.model import likelihood_features, model_features

        # the derived scene's own channels are the 1-100 Hz pairs (drag, contact area)
        assert list(likelihood_features(scene)) == HF, likelihood_features(scene)
        every = ",".join(model_features(scene))
        rc, err, _ = _cli(
            base + ["--channels", every, "--out", str(d / "a.nc"), "--summary", str(d / "a.csv")]
        )
        rows.append(("all 13 channels, broad prior: exit code", rc))
        rows.append(("all 13 channels, broad prior: message", err.strip().splitlines()[-1]))
        rc, err, _ = _cli(
            base + ["--prior", "population", "--channels", ",".join(HF), "--out",
                    str(d / "p.nc"), "--summary", str(d / "p.csv")]
        )  # fmt: skip
        rows.append(("1-100 Hz, population prior: exit code", rc))
        rows.append(("1-100 Hz, population prior: message", err.strip().splitlines()[-1]))
        out, summ = d / "post.nc", d / "post.csv"
        rc, err, wall = _cli(
            base + ["--prior", "broad", "--out", str(out),
                    "--summary", str(summ), "--report", str(d / "rep")]
        )  # fmt: skip
        assert rc == 0, err
        s = pd.read_csv(summ)
        chans = [c for c in s.columns if c.startswith("ppc_") and c.endswith("_pit")]
        chans = [c[4:-4] for c in chans]
        inside = {c: ((s[f"ppc_{c}_pit"] >= 0.05) & (s[f"ppc_{c}_pit"] <= 0.95)) for c in chans}
        cov_all = float(np.mean([v.mean() for v in inside.values()]))
        cov_fit = float(np.mean([inside[c].mean() for c in HF]))
        rows += [
            ("1-100 Hz, broad prior, NUTS 4 x 1000 + 200: wall time incl. report [s]",
             round(wall, 1)),
            ("pixels", len(s)),
            ("R-hat max", round(float(s["r_hat_max"].max()), 4)),
            ("bulk ESS min", round(float(s["ess_bulk_min"].min()), 0)),
            ("divergences (all pixels)", int(s["divergences"].sum())),
            ("pixels sampled twice (retry)", int((s["attempts"] > 1).sum())),
            ("in domain", int(s["in_domain"].sum())),
            ("PPC coverage, all 13 channels", round(cov_all, 3)),
            ("PPC coverage, the 10 fitted channels", round(cov_fit, 3)),
        ]  # fmt: skip
        tab = ppc_table(s, chans, HF)
        for r in tab.itertuples():
            rows.append(
                (f"PPC {r.channel} ({'fitted' if r.in_likelihood else 'predicted'}): "
                 "inside 90 % / median PIT", f"{r.inside_interval:.2f} / {r.median_pit:.3f}")
            )  # fmt: skip
        for q in (
            "glassy_series_modulus_Pa", "relaxed_series_modulus_Pa", "alphai_per_s",
            "series_brush_modulus_Pa", "storage_modulus_1Hz_Pa", "loss_modulus_1Hz_Pa",
            "storage_modulus_100Hz_Pa", "loss_modulus_100Hz_Pa", "brush_length_m",
        ):  # fmt: skip
            rows.append(
                (f"{q}: median over pixels of mean / contraction",
                 f"{s[f'{q}_mean'].median():.4g} / {s[f'{q}_contraction'].median():.3f}")
            )  # fmt: skip
        # 4. per-pixel excitation folded into the amplitudes
        import xarray as xr

        c = steady_constants(scene)
        ds = xr.open_dataset(nc)
        ds2 = ds.copy()
        spread = []
        for j, f in enumerate(c.frequencies_Hz):
            tag = f"{f:g}Hz"
            ratio = c.amplitudes_m[j] / ds[f"excitation_amplitude_{tag}_m"]
            spread.append(float(np.abs(1 / ratio - 1).max()))
            ds2[f"hf_amplitude_{tag}_m"] = ds[f"hf_amplitude_{tag}_m"] * ratio
        nc2 = d / "mr_exc.nc"
        ds2.to_netcdf(nc2)
        ds.close()
        rows.append(("largest |A_pixel/A_scene - 1| over frequencies", round(max(spread), 4)))
        rc, err, _ = _cli(
            ["infer", str(nc2), "--scene", str(toml), "--quiet", "--prior", "broad",
             "--channels", ",".join(HF), "--out", str(d / "e.nc"), "--summary", str(d / "e.csv")]
        )  # fmt: skip
        assert rc == 0, err
        e = pd.read_csv(d / "e.csv")
        for q in ("glassy_series_modulus_Pa", "relaxed_series_modulus_Pa", "alphai_per_s"):
            shift = np.abs(np.log(e[f"{q}_mean"]) - np.log(s[f"{q}_mean"]))
            sd = s[f"{q}_sd"] / s[f"{q}_mean"]
            rows.append((f"per-pixel excitation: |shift of log {q}| / posterior sd, max",
                         round(float((shift / sd).max()), 3)))  # fmt: skip
        # 5. the two findings
        for j, f in enumerate(c.frequencies_Hz):
            tag = f"{f:g}Hz"
            U = s[f"hf_amplitude_{tag}_m"].to_numpy() * np.exp(
                1j * s[f"hf_phase_{tag}_rad"].to_numpy()
            )
            HA, HP = complex(c.H_A_re[j], c.H_A_im[j]), complex(c.H_P_re[j], c.H_P_im[j])
            Z = (HA / (1 + U / c.amplitudes_m[j]) - 1) / HP
            E = Z * scene.cell.cell_length_m / c.contact_area_m2
            Er = E.real
            rows.append((f"{tag}: implied E' = Re Z l_v/S over pixels [Pa] (min / median / max)",
                         f"{Er.min():.0f} / {np.median(Er):.0f} / {Er.max():.0f}"))  # fmt: skip
        pred = 0.5 * (s["ppc_qs_force_N_low"] + s["ppc_qs_force_N_high"])
        ratio = pred / s["qs_force_N"]
        depth = s["max_indentation_m"] / scene.measured.qs_indentation_m
        rows.append(("qs_force_N predicted/measured (median; range)",
                     f"{ratio.median():.2f}; {ratio.min():.2f}-{ratio.max():.2f}"))  # fmt: skip
        rows.append(("corr(predicted/measured qs, delta_max/delta*) over pixels",
                     round(float(np.corrcoef(ratio, depth)[0, 1]), 3)))  # fmt: skip
    df = pd.DataFrame(rows, columns=["figure", "value"])
    path = a.out / "bench_infer_microrheology.csv"
    df.to_csv(path, index=False)
    with pd.option_context("display.max_colwidth", 400, "display.width", 250):
        print(df.to_string(index=False))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
