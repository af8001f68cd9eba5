"""Measured maps from real AFM files (brushmap.data.measured, brushmap.data.afm_curves).

The real JPK files live outside the repository in ``../shared/data/afm``; the tests
skip when they are absent. Numbers are checked against independent routes: the raw
``vDeflection`` channel decoded straight from the JPK zip container, and synthetic
relaxation data from a time-stepped spring-dashpot network (not from the closed form).
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from scipy.integrate import solve_ivp

from brushmap.data import afm_curves as ac
from brushmap.data import relaxation_models as rm
from brushmap.data.measured import MeasuredFileError, read_measured_map

AFM_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
MAP = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
SR = AFM_DIR / "fmt-jpk-sr_cell1-0008.jpk-force"
SPOT = AFM_DIR / "fmt-jpk-fd_spot3-0192.jpk-force"
BAD = AFM_DIR / "fmt-jpk-fd_single_bad_2017-01-16_1.jpk-force"


def _need(*paths: Path) -> None:
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        pytest.skip(f"real AFM sample file(s) not found in {AFM_DIR}: {', '.join(missing)}")


@pytest.fixture(scope="module")
def map_ds() -> xr.Dataset:
    _need(MAP)
    return read_measured_map([MAP], qs_indentation_m=100e-9)


@pytest.fixture(scope="module")
def sr_ds() -> xr.Dataset:
    _need(SR)
    return read_measured_map([SR], qs_indentation_m=1e-6)


def _properties(text: str) -> dict[str, str]:
    out = {}
    for line in text.splitlines():
        if "=" in line and not line.startswith("#"):
            key, value = line.split("=", 1)
            out[key.strip()] = value.strip()
    return out


def _raw_map_deflection(path: Path) -> list[dict]:
    """Decode every curve's approach vDeflection from the JPK zip by hand.

    JPK stores ``vDeflection`` as big-endian int32 with an encoder (raw -> V), a
    distance conversion (V -> m, the sensitivity) and a force conversion
    (m -> N, the spring constant), all in ``shared-data/header.properties``.
    """
    with zipfile.ZipFile(path) as z:
        shared = _properties(z.read("shared-data/header.properties").decode("latin-1"))
        i = next(k.split(".")[1] for k, v in shared.items() if v == "vDeflection")
        pre = f"lcd-info.{i}."
        enc_off = float(shared[pre + "encoder.scaling.offset"])
        enc_mul = float(shared[pre + "encoder.scaling.multiplier"])
        sens = float(shared[pre + "conversion-set.conversion.distance.scaling.multiplier"])
        k = float(shared[pre + "conversion-set.conversion.force.scaling.multiplier"])
        curves = []
        for name in sorted(
            n for n in z.namelist() if n.count("/") == 2 and n.endswith("header.properties")
        ):
            idx = name.split("/")[1]
            head = _properties(z.read(name).decode("latin-1"))
            raw = np.frombuffer(
                z.read(f"index/{idx}/segments/0/channels/vDeflection.dat"), dtype=">i4"
            )
            curves.append(
                {
                    "x_m": float(head["force-scan-series.header.position.x"]),
                    "y_m": float(head["force-scan-series.header.position.y"]),
                    "deflection_m": (raw * enc_mul + enc_off) * sens,
                    "spring_constant": k,
                }
            )
    return curves


# -- real files ---------------------------------------------------------------------------


def test_map_gives_four_finite_forces_in_plausible_range(map_ds: xr.Dataset) -> None:
    assert map_ds.sizes == {"y": 2, "x": 2}
    assert map_ds.attrs["kind"] == "measured"
    assert map_ds.attrs["channels"] == "qs_force_N"
    assert not any(v.startswith("relax_") or v.startswith(("hf_", "lf_")) for v in map_ds)
    f = map_ds["qs_force_N"].values
    assert map_ds["qs_force_N"].dtype == np.float64 and map_ds["qs_force_N"].attrs["units"] == "N"
    assert np.isfinite(f).all()
    assert ((f > 10e-12) & (f < 100e-9)).all(), f
    # read at 100 nm, below the 2 nN trigger setpoint where every approach ends
    end = map_ds["approach_end_force_N"].values
    assert (f < 0.5 * end).all() and np.ptp(end) / np.median(end) < 0.05
    assert np.allclose(map_ds["qs_indentation_m"].values, 100e-9)
    assert (map_ds["qc_flag"].values == "ok").all()
    # The extracted map keeps the instrument's grid indices 0 and 9.
    assert list(map_ds["x"].values) == [0, 9] and list(map_ds["y"].values) == [0, 9]


def test_map_force_equals_spring_constant_times_raw_deflection(map_ds: xr.Dataset) -> None:
    import afmformats

    raw = _raw_map_deflection(MAP)
    assert len(raw) == 4
    # afmformats' own force column is k times the deflection decoded independently.
    for data, r in zip(afmformats.load_data(MAP), raw, strict=True):
        appr = np.asarray(data["segment"]) == 0
        np.testing.assert_allclose(
            data["force"][appr], r["spring_constant"] * r["deflection_m"], rtol=1e-9, atol=0
        )
    for r in raw:
        pix = np.isclose(map_ds["x_m"].values, r["x_m"], rtol=0, atol=1e-12) & np.isclose(
            map_ds["y_m"].values, r["y_m"], rtol=0, atol=1e-12
        )
        assert int(pix.sum()) == 1
        k = float(map_ds["spring_constant_N_per_m"].values[pix][0])
        assert k == pytest.approx(r["spring_constant"], rel=1e-12)
        d = r["deflection_m"]
        # Independent estimate: end deflection above the median of the far half: the
        # end-of-approach force is k·deflection at the trigger (a diagnostic, not a channel)
        end_indep = k * (d[-1] - np.median(d[: d.size // 2]))
        end = float(map_ds["approach_end_force_N"].values[pix][0])
        assert end == pytest.approx(end_indep, rel=0.02, abs=30e-12)
        assert end == pytest.approx(2e-9, rel=0.05)  # the header's setpoint


def test_relaxation_file_gives_finite_decay(sr_ds: xr.Dataset) -> None:
    import afmformats

    assert sr_ds.sizes == {"y": 1, "x": 1}
    channels = sr_ds.attrs["channels"].split(",")
    # all six oocyte curves touch the cell from the first samples of the approach, and
    # indent 19.7 um, beyond 0.2 (l_b + l_v) of the default cell (MODEL.md 11)
    assert str(sr_ds["qc_flag"].values[0, 0]) == "contact_at_start;indentation_exceeds_model"
    assert channels == [
        "qs_force_N",
        "relax_force_initial_N",
        "relax_force_final_N",
        "relax_rate_per_s",
    ]
    px = sr_ds.isel(y=0, x=0)
    f0, finf = float(px["relax_force_initial_N"]), float(px["relax_force_final_N"])
    rate = float(px["relax_rate_per_s"])
    assert np.isfinite([f0, finf, rate]).all()
    assert rate > 0 and f0 > finf > 0
    # Independent: afmformats' columns, baseline = mean of the pre-approach pause.
    d = afmformats.load_data(SR)[0]
    seg, force, time = np.asarray(d["segment"]), np.asarray(d["force"]), np.asarray(d["time"])
    base = force[seg == 0].mean()
    hold = force[seg == 2] - base
    end = float(px["approach_end_force_N"])
    assert end == pytest.approx(force[seg == 1][-1] - base, rel=1e-9)
    assert 0 < float(px["qs_force_N"]) < end
    assert finf == pytest.approx(hold[-hold.size // 10 :].mean(), rel=0.1)
    assert hold[-1] < f0 <= hold[0]
    # The Eq. 17 closed form at the reported values describes the hold (R^2 > 0.9).
    th = time[seg == 2] - time[seg == 2][0]
    assert ac.r_squared(hold, ac.exponential_decay(th, f0, finf, rate)) > 0.9
    # The model comparison: a winner among the three models, finite BIC for each.
    assert str(px["relax_best_model"].values) in rm.MODELS
    bic = {m: float(px[f"relax_bic_{m}"]) for m in rm.MODELS}
    assert np.isfinite(list(bic.values())).all()
    assert bic[str(px["relax_best_model"].values)] == min(bic.values())


def test_bad_curve_is_flagged_not_crashing() -> None:
    _need(BAD)
    ds = read_measured_map([BAD], qs_indentation_m=100e-9)
    flag = str(ds["qc_flag"].values[0, 0])
    assert flag == "no_contact"
    assert np.isnan(ds["qs_force_N"].values[0, 0])
    assert ds["spring_constant_N_per_m"].values[0, 0] == pytest.approx(0.018)


def test_several_files_make_one_row_and_flag_missing_hold() -> None:
    _need(SR, SPOT, BAD)
    ds = read_measured_map([SPOT, SR, BAD], qs_indentation_m=100e-9)
    assert ds.sizes == {"y": 1, "x": 3}
    assert list(ds["source_file"].values[0]) == [str(SPOT), str(SR), str(BAD)]
    assert list(ds["qc_flag"].values[0]) == [
        "no_hold_segment",
        "contact_at_start;indentation_exceeds_model",
        "no_contact;no_hold_segment",
    ]
    assert np.isfinite(ds["qs_force_N"].values[0, :2]).all()
    assert np.isnan(ds["relax_rate_per_s"].values[0, [0, 2]]).all()


def test_force_at_set_indentation_is_monotone_and_below_end_force() -> None:
    _need(SPOT)
    f_end = float(read_measured_map([SPOT])["approach_end_force_N"].values[0, 0])
    f_50 = float(read_measured_map([SPOT], qs_indentation_m=50e-9)["qs_force_N"].values[0, 0])
    f_100 = float(read_measured_map([SPOT], qs_indentation_m=100e-9)["qs_force_N"].values[0, 0])
    assert 0 < f_50 < f_100 < f_end
    far = read_measured_map([SPOT], qs_indentation_m=1e-3)
    assert str(far["qc_flag"].values[0, 0]) == "indentation_not_reached"
    with pytest.raises(ValueError, match="qs_indentation_m"):
        read_measured_map([SPOT], qs_indentation_m=-1e-9)


# -- broken files -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "content"),
    [("junk.jpk-force", b"this is not an AFM file"), ("empty.jpk-force-map", b"")],
)
def test_junk_file_raises_naming_the_file(tmp_path: Path, name: str, content: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(MeasuredFileError, match=name):
        read_measured_map([path])


def test_truncated_file_raises_naming_the_file(tmp_path: Path) -> None:
    _need(SR)
    path = tmp_path / "truncated.jpk-force"
    data = SR.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(MeasuredFileError, match="truncated.jpk-force"):
        read_measured_map([path])
    assert issubclass(MeasuredFileError, ValueError)


def test_missing_file_raises(tmp_path: Path) -> None:
    with pytest.raises(MeasuredFileError, match="nothing.jpk-force"):
        read_measured_map([tmp_path / "nothing.jpk-force"])


# -- NetCDF -------------------------------------------------------------------------------


def test_netcdf_round_trip(tmp_path: Path, map_ds: xr.Dataset) -> None:
    _need(SR, SPOT, BAD)
    for i, ds in enumerate([map_ds, read_measured_map([SPOT, SR, BAD])]):
        path = tmp_path / f"map{i}.nc"
        ds.to_netcdf(path, engine="h5netcdf")
        with xr.open_dataset(path, engine="h5netcdf") as back:
            xr.testing.assert_identical(back.load(), ds)
    assert map_ds.attrs["brushmap_version"]
    assert map_ds.attrs["source_files"] == str(MAP)


# -- the fitters on synthetic data --------------------------------------------------------


def _sls_network(t: np.ndarray, drive, k_c: float, k_0: float, k_inf: float, alpha: float):
    """Force of an SLS cell (spring k_inf parallel to Maxwell arm k_1, eta) behind a
    cantilever spring k_c whose base follows ``drive(t)``; time-stepped, not closed form.
    ``k_c = inf`` is a rigid cantilever."""
    k_1 = k_0 - k_inf
    eta = k_1 / alpha

    def node(z: float, x_d: float) -> float:  # cell deformation from the force balance
        if np.isinf(k_c):
            return z
        return (k_c * z + k_1 * x_d) / (k_c + k_inf + k_1)

    def rhs(tt, y):
        return [k_1 * (node(drive(tt), y[0]) - y[0]) / eta]

    sol = solve_ivp(rhs, (t[0], t[-1]), [0.0], t_eval=t, method="LSODA", rtol=1e-10, atol=1e-16)
    x_d = sol.y[0]
    u = np.array([node(drive(tt), x) for tt, x in zip(t, x_d, strict=True)])
    return k_inf * u + k_1 * (u - x_d)


def test_decay_fit_recovers_eq18_parameters_of_a_simulated_network() -> None:
    # Step z0 held from t = 0 (paper's relaxation protocol, 30 s at 100 Hz).
    k_c, k_0, k_inf, alpha, z0 = 1.0, 0.6, 0.2, 0.125, 200e-9
    t = np.arange(3000) / 100.0
    force = _sls_network(t, lambda _t: z0, k_c, k_0, k_inf, alpha)
    rng = np.random.default_rng(1)
    noisy = force + rng.normal(0.0, 0.5e-9, t.size)
    fit = ac.fit_exponential_decay(t, noisy)
    beta = alpha * (k_c + k_inf) / (k_c + k_0)  # Eq. 18 in stiffness form
    assert fit.ok
    assert fit.rate == pytest.approx(beta, rel=0.02)
    assert fit.force_initial == pytest.approx(z0 * k_c * k_0 / (k_c + k_0), rel=0.01)
    assert fit.force_final == pytest.approx(z0 * k_c * k_inf / (k_c + k_inf), rel=0.01)
    assert fit.r2 > 0.99


@pytest.mark.parametrize(("f0", "finf", "rate"), [(3e-7, 1.2e-7, 0.3), (2e-9, 0.5e-9, 4.0)])
def test_decay_fit_recovers_known_exponential_with_noise(f0: float, finf: float, rate: float):
    t = np.arange(0, 30, 1 / 256)
    rng = np.random.default_rng(7)
    noise = 0.01 * (f0 - finf)
    y = finf + (f0 - finf) * np.exp(-rate * t) + rng.normal(0, noise, t.size)
    fit = ac.fit_exponential_decay(t, y)
    assert fit.ok
    assert fit.rate == pytest.approx(rate, rel=0.02)
    assert fit.force_initial == pytest.approx(f0, rel=0.01)
    assert fit.force_final == pytest.approx(finf, rel=0.01)


def test_decay_fit_flags_a_flat_hold() -> None:
    t = np.arange(0, 10, 0.01)
    y = np.random.default_rng(3).normal(1e-9, 1e-12, t.size)
    assert not ac.fit_exponential_decay(t, y).ok


def _ramp_hold_maxwell(t: np.ndarray, v: float, t_r: float, k_inf: float, arms) -> np.ndarray:
    """Closed-form force of a generalised Maxwell solid under a ramp (rate v up to t_r)
    then hold, rigid indenter: F = k_inf d(t) + sum_i k_i v/a_i (e^{-a_i(t-min(t,t_r))}
    - e^{-a_i t})."""
    tm = np.minimum(t, t_r)
    force = k_inf * v * tm
    for k_i, a_i in arms:
        force += k_i * v / a_i * (np.exp(-a_i * (t - tm)) - np.exp(-a_i * t))
    return force


def test_history_models_exact_for_sls_and_two_times_win_otherwise() -> None:
    # Ramp 1 um in 1 s, then hold 20 s (like the sr file); rigid indenter.
    t = np.r_[np.arange(0, 1, 1 / 1024), np.arange(1, 21, 1 / 128)]
    travel = np.clip(t, 0, 1) * 1e-6
    # One relaxation time: the SLS history model is exact (also vs the ODE network).
    sls = _ramp_hold_maxwell(t, 1e-6, 1.0, 0.2, [(0.4, 0.5)])
    ode = _sls_network(t, lambda tt: min(tt, 1.0) * 1e-6, np.inf, 0.6, 0.2, 0.5)
    np.testing.assert_allclose(ode, sls, rtol=1e-5, atol=1e-12)
    noise = np.random.default_rng(2).normal(0, 1e-10, t.size)
    fit = rm.fit_model("sls", rm.loading_history(t, travel, sls + noise, np.inf))
    assert fit.r2 > 0.99999
    np.testing.assert_allclose(list(fit.params.values()), [0.2, 0.4, 0.5], rtol=1e-3)
    # Two relaxation times: one SLS must compromise between ramp and hold, and the
    # comparison picks the two-time model.
    two = _ramp_hold_maxwell(t, 1e-6, 1.0, 0.2, [(0.6, 5.0), (0.3, 0.1)])
    cmp = rm.compare_models(rm.loading_history(t, travel, two + noise, np.inf))
    assert cmp.fits["sls"].r2 < 0.995 < cmp.fits["two_relaxation_times"].r2
    assert cmp.best == "two_relaxation_times"


def test_contact_point_of_a_synthetic_hertz_curve() -> None:
    h = np.linspace(10e-6, 8e-6, 4000)  # approach: height decreasing
    k, h_c, amp = 0.02, 8.5e-6, 5.0  # N/m, m, N/m^1.5
    f = np.zeros_like(h)
    for _ in range(50):  # fixed point: delta = (h_c - h) - F/k
        f = amp * np.clip(h_c - h - f / k, 0, None) ** 1.5
    noisy = f + np.random.default_rng(5).normal(0, 5e-12, h.size)
    i = ac.contact_point_index(h, noisy, k, i_start=1000)
    assert abs(h[i] - h_c) < 10e-9


def test_without_an_indentation_qs_force_is_not_defined_and_says_why() -> None:
    """Issue 13 §2: never the trigger setpoint; the map names what it could not define."""
    _need(MAP)
    ds = read_measured_map([MAP])
    assert "qs_force_N" not in ds and ds.attrs["channels"] == ""
    why = ds.attrs["undefined_channels"]
    assert "qs_force_N" in why and "trigger setpoint" in why
    assert re.search(r"\(1\.9\de-09 N here\)", why), why
    assert np.isfinite(ds["approach_end_force_N"].values).all()


def test_scene_that_contradicts_its_file_is_refused(tmp_path: Path) -> None:
    from brushmap.scene import load_scene

    _need(MAP)
    p = tmp_path / "wrong.toml"
    p.write_text('base = "cervical"\n[cantilever]\nspring_constant_N_per_m = 0.03\n')
    with pytest.raises(MeasuredFileError, match=r"curve 0.*spring_constant_N_per_m"):
        read_measured_map([MAP], scene=load_scene(p))


def test_zero_spring_constant_is_refused_naming_file_curve_and_key(tmp_path: Path) -> None:
    """A curve without a spring constant cannot give a force (issue 13 'bad input')."""
    import zipfile

    _need(SPOT)
    bad = tmp_path / "k0.jpk-force"
    with zipfile.ZipFile(SPOT) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename.endswith("header.properties"):
                text = data.decode("latin-1")
                lines = [
                    (ln.split("=")[0] + "=0.0")
                    if ln.split("=")[0].endswith("conversion.force.scaling.multiplier")
                    else ln
                    for ln in text.splitlines()
                ]
                data = "\n".join(lines).encode("latin-1")
            zout.writestr(item, data)
    with pytest.raises(MeasuredFileError, match=r"k0\.jpk-force.*curve 0.*spring constant"):
        read_measured_map([bad])


def test_a_tip_puts_the_contact_models_in_the_relaxation_comparison() -> None:
    """Issue 20 §4: with the scene's sphere the Ting models enter ``read``'s comparison;
    their BICs are those of the comparison run on the curve's own loading history with
    that law, and the winner is the lowest BIC over column and contact models."""
    from brushmap.data import hertz_fit as hf
    from brushmap.data.measured import load_curves
    from brushmap.data.measured_scene import derive_scene

    scene = derive_scene([SR], tip_radius_m=5e-6).scene
    ds = read_measured_map([SR], scene=scene)
    bics = {m: float(ds[f"relax_bic_{m}"].values.ravel()[0]) for m in rm.ALL_MODELS}
    assert all(np.isfinite(v) for v in bics.values()), bics
    best = str(ds["relax_best_model"].values.ravel()[0])
    assert best.startswith("ting_")  # the growing contact describes the approach
    # the history read kept carries the tip; without it the comparison has no Ting fits
    from brushmap.data.measured import featurise_curve

    law = hf.tip_law(scene.contact)
    out = featurise_curve(load_curves(SR)[0], None, law)
    history = out.trace["history"]
    assert history.contact == law
    direct = rm.compare_models(history)
    for m, fit in direct.fits.items():
        np.testing.assert_allclose(bics[m], fit.bic, rtol=1e-9)
    assert best == direct.best == min(bics, key=bics.get)
    # without a tip: the column models only
    plain = read_measured_map([SR])
    assert "relax_bic_ting_sls" not in plain
