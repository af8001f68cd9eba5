"""Figures of the shared 4x4 microrheology map (``brushmap.data.afm.microrheology``).

Run as ``python benchmarks/bench_microrheology.py``; :func:`run` returns the figures
quoted in the module docstrings of :mod:`brushmap.data.afm.microrheology` and
:mod:`brushmap.data.afm.jpk_archive`: read times, the per-frequency amplitudes, phases,
excitation and noise floor, the drift-order study, the stationarity of the response,
the drag-coefficient fits and the pause-force baseline variants. The sample file lives
outside the repository in ``../shared/data/afm``.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np

AFM = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "afm"
MR = AFM / "microrheology_map4x4_2021-11-05.jpk-force-map"
MAP2 = AFM / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"


def _timed(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _q(a) -> list[float]:
    """min, median, max."""
    a = np.asarray(a, dtype=float)
    return [float(np.min(a)), float(np.median(a)), float(np.max(a))]


def run(repeats: int = 3, path: Path = MR) -> dict:
    """All figures of the map (see the module docstring)."""
    import afmformats
    from threadpoolctl import threadpool_limits

    from brushmap.data.afm import afm_curves as ac
    from brushmap.data.afm.jpk_archive import read_archive
    from brushmap.data.afm.microrheology import (
        demodulate,
        fit_drag_coefficient,
        ratio_from_map,
        read_microrheology,
    )

    if not path.is_file():
        raise FileNotFoundError(f"{path}: sample not found")
    out: dict = {"file": path.name}
    out["read_microrheology_s"] = _timed(lambda: read_microrheology(path), repeats)
    out["read_archive_s"] = _timed(lambda: read_archive(path), repeats)
    if MAP2.is_file():
        t_ours = _timed(lambda: read_archive(MAP2), repeats)
        t_afm = _timed(lambda: [d["force"] for d in afmformats.load_data(MAP2)], repeats)
        out["map2x2_read_archive_over_afmformats"] = t_ours / t_afm

    ds, protocol = read_microrheology(path)
    out["protocol"] = protocol.to_dict()
    curves = read_archive(path)
    mods = protocol.modulation
    per_f = {}
    with threadpool_limits(limits=1, user_api="blas"):
        for m in mods:
            k = m.segment
            t = curves[0].segments[k].time_s
            h = np.stack([c.segments[k].channels["measuredHeight"] for c in curves])
            d = np.stack([c.segments[k].values("vDeflection", "distance") for c in curves])
            r = demodulate(t, h, d, m.frequency_Hz)
            # drift order study: |A(order) - A(6)| / white-noise SE(6), median over pixels
            by_order = [demodulate(t, h, d, m.frequency_Hz, drift_order=o) for o in range(7)]
            ref = by_order[6]
            shift = [
                float(np.median(np.abs(b.amplitude_m - ref.amplitude_m) / ref.amplitude_se_white_m))
                for b in by_order[:6]
            ]
            # stationarity: second half against first half (whole periods each)
            n = t.size * (m.n_periods // 2) // m.n_periods
            halves = [
                demodulate(t[sl], h[:, sl], d[:, sl], m.frequency_Hz)
                for sl in (slice(0, n), slice(n, t.size))
            ]
            ratio2 = np.abs(halves[1].ratio) / np.abs(halves[0].ratio)
            per_f[str(m.frequency_Hz)] = {
                "deflection_amplitude_nm": _q(r.amplitude_m * 1e9),
                "phase_rad": _q(r.phase_rad),
                "ratio_abs": _q(np.abs(r.ratio)),
                "excitation_nm": _q(r.excitation_amplitude_m * 1e9),
                "command_nm": m.command_amplitude_m * 1e9,
                "excitation_lag_rad": m.excitation_lag_rad,
                "excitation_delay_us": m.excitation_lag_rad / (2 * np.pi * m.frequency_Hz) * 1e6,
                "se_local_pm": _q(r.amplitude_se_m * 1e12),
                "se_white_pm": _q(r.amplitude_se_white_m * 1e12),
                "se_local_over_white": float(np.median(r.amplitude_se_m / r.amplitude_se_white_m)),
                "phase_se_rad": _q(r.phase_se_rad),
                "residual_rms_pm": _q(r.residual_rms_m * 1e12),
                "drift_order_shift_in_white_se": shift,
                "second_over_first_half": _q(ratio2),
            }
    out["per_frequency"] = per_f

    f, x, se, k = ratio_from_map(ds)
    lag = np.array([next(m.excitation_lag_rad for m in mods if m.frequency_Hz == v) for v in f])
    fits = {
        "measured_se": fit_drag_coefficient(f, x, se, k),
        "measured_se_f_le_100Hz": fit_drag_coefficient(
            f[f <= 100], x[:, f <= 100], se[:, f <= 100], k
        ),
        "uniform_2pc_se": fit_drag_coefficient(f, x, 0.02 * np.abs(x) + 0.003, k),
        "command_phase_uniform_2pc_se": fit_drag_coefficient(
            f, x * np.exp(-1j * lag), 0.02 * np.abs(x) + 0.003, k
        ),
    }
    from brushmap.data.afm.microrheology import drag_model_ratio

    low = fits["measured_se_f_le_100Hz"]
    pred = drag_model_ratio(
        np.array([300.0]),
        k,
        low.contact_stiffness_N_per_m,
        low.power_law_exponent,
        low.contact_viscosity_N_s_per_m,
        low.drag_coefficient_N_s_per_m,
    )[:, 0]
    out["drag"] = {
        name: {
            "c_N_s_per_m": d.drag_coefficient_N_s_per_m,
            "se_N_s_per_m": d.drag_coefficient_se_N_s_per_m,
            "chi2_per_dof": d.chi2_per_dof,
            "beta_median": float(np.median(d.power_law_exponent)),
            "K0_median_N_per_m": float(np.median(d.contact_stiffness_N_per_m)),
            "mu_median_N_s_per_m": float(np.median(d.contact_viscosity_N_s_per_m)),
            "free_lever_ratio": {str(v): float(d.free_lever_ratio(v)) for v in f},
        }
        for name, d in fits.items()
    }
    out["drag"]["f_le_100Hz_predicts_300Hz"] = {
        "abs_pred_median": float(np.median(np.abs(pred))),
        "abs_meas_median": float(np.median(np.abs(x[:, f == 300.0]))),
        "phase_pred_median": float(np.median(np.angle(pred))),
        "phase_meas_median": float(np.median(np.angle(x[:, f == 300.0]))),
    }

    # pause force under three baselines
    variants = {"line_first_30pc": [], "const_first_30pc": [], "const_last_third_free": []}
    slopes = []
    for c in curves:
        a, p = c.segments[protocol.approach_segment], c.segments[protocol.pause_segment]
        h, F = a.channels["measuredHeight"], a.channels["vDeflection"]
        hp, fp = p.channels["measuredHeight"], p.channels["vDeflection"]
        n_end = round(0.05 * fp.size)
        line = ac.baseline_from_approach(h, F, 0.3)
        n30 = round(0.3 * h.size)
        ic = ac.contact_point_index(h, F - line(h), c.spring_constant_N_per_m, n30)
        variants["line_first_30pc"].append(np.mean(fp[-n_end:] - line(hp[-n_end:])))
        variants["const_first_30pc"].append(np.mean(fp[-n_end:]) - np.mean(F[:n30]))
        variants["const_last_third_free"].append(
            np.mean(fp[-n_end:]) - np.mean(F[2 * ic // 3 : ic])
        )
        slopes.append(
            [
                np.polyfit(
                    h[j * ic // 3 : (j + 1) * ic // 3], F[j * ic // 3 : (j + 1) * ic // 3], 1
                )[0]
                for j in range(3)
            ]
        )
    out["pause_force_pN"] = {kk: _q(np.array(v) * 1e12) for kk, v in variants.items()}
    out["free_approach_slope_pN_per_um_by_third"] = (np.array(slopes) * 1e6).round(1).tolist()
    out["pause_height_change_nm"] = _q(ds["pause_height_change_m"].values * 1e9)
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=1, default=float))
