"""Microrheology featurisation (brushmap.data.afm.microrheology).

Independent checks: a plain nonlinear least-squares sine fit (scipy.optimize.curve_fit,
amplitude and phase as parameters) of the raw segments decoded by hand from the zip;
synthetic signals whose amplitude and phase are known exactly (with drift and noise,
and the noise statistics of many realisations against the reported standard errors);
the header's own settings for the protocol facts; synthetic ratios for the drag fit.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from scipy.optimize import curve_fit

from brushmap.data.afm.errors import MeasuredFileError
from brushmap.data.afm.microrheology import (
    DRIFT_ORDER,
    demodulate,
    drag_model_ratio,
    excitation_name,
    fit_drag_coefficient,
    ratio_from_map,
    read_microrheology,
    read_microrheology_map,
    se_names,
)
from brushmap.data.output.schema import feature_names, validate_map
from brushmap.scene import sweep_feature_names
from tests.data.test_jpk_archive import _edit_line, _props, _rewrite

AFM_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
MR = AFM_DIR / "microrheology_map4x4_2021-11-05.jpk-force-map"
MAP2 = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
FREQS = (300.0, 3.0, 100.0, 30.0, 1.0, 10.0)  # segments 2..7


def _need(*paths: Path) -> None:
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        pytest.skip(f"real AFM sample file(s) not found in {AFM_DIR}: {', '.join(missing)}")


@pytest.fixture(scope="module")
def mr():
    _need(MR)
    return read_microrheology(MR, qs_indentation_m=300e-9)


@pytest.fixture(scope="module")
def raw_segments() -> dict:
    """``(curve, segment) -> (t, measuredHeight [m], deflection [m], force [N])`` decoded
    by hand: int32 * encoder multiplier + offset, then the conversion multipliers."""
    _need(MR)
    out = {}
    with zipfile.ZipFile(MR) as z:
        sh = _props(z.read("shared-data/header.properties"))

        def scale(i: str, what: str) -> tuple[float, float]:
            return float(sh[f"lcd-info.{i}.{what}.multiplier"]), float(
                sh[f"lcd-info.{i}.{what}.offset"]
            )

        assert sh["lcd-info.1.channel.name"] == "vDeflection"
        assert sh["lcd-info.2.channel.name"] == "measuredHeight"
        m_d, o_d = scale("1", "encoder.scaling")
        sens = float(sh["lcd-info.1.conversion-set.conversion.distance.scaling.multiplier"])
        k = float(sh["lcd-info.1.conversion-set.conversion.force.scaling.multiplier"])
        m_h, o_h = scale("2", "encoder.scaling")
        m_n, o_n = scale("2", "conversion-set.conversion.nominal.scaling")
        for c in range(16):
            for s in range(9):
                d = f"index/{c}/segments/{s}/"
                head = _props(z.read(d + "segment-header.properties"))
                n = int(head["force-segment-header.num-points"])
                dur = float(head["force-segment-header.duration"])
                vd = np.frombuffer(z.read(d + "channels/vDeflection.dat"), ">i4") * m_d + o_d
                hh = np.frombuffer(z.read(d + "channels/measuredHeight.dat"), ">i4")
                out[c, s] = (
                    np.arange(n) * (dur / n),
                    (hh * m_h + o_h) * m_n + o_n,
                    vd * sens,
                    vd * sens * k,
                )
    return out


# -- the real map --------------------------------------------------------------------------


def test_map_has_16_pixels_and_6_frequencies_all_finite(mr, tmp_path: Path) -> None:
    ds, _ = mr
    assert ds.sizes == {"y": 4, "x": 4}
    assert list(ds["x"].values) == [0, 1, 2, 3] and list(ds["y"].values) == [0, 1, 2, 3]
    assert sorted(ds["curve_index"].values.ravel()) == list(range(16))
    assert (ds["qc_flag"].values == "ok").all()
    assert ds.attrs["kind"] == "measured"
    np.testing.assert_array_equal(ds.attrs["modulation_frequencies_Hz"], sorted(FREQS))
    names = ["qs_force_N"] + [n for f in sorted(FREQS) for n in sweep_feature_names(f)]
    assert ds.attrs["channels"].split(",") == names
    assert feature_names(ds.data_vars) == names
    for f in FREQS:
        for n in (*sweep_feature_names(f), *se_names(f), excitation_name(f)):
            v = ds[n].values
            assert v.shape == (4, 4) and np.isfinite(v).all(), n
        amp, ph = sweep_feature_names(f)
        assert ((ds[ph] > -np.pi) & (ds[ph] <= np.pi)).all()
        assert ((ds[amp] > 0.5e-9) & (ds[amp] < 10e-9)).all()
        assert ((ds[excitation_name(f)] > 10e-9) & (ds[excitation_name(f)] < 11e-9)).all()
        # the noise floor is small against the signal, but not the paper's 1.5 pm
        se = ds[se_names(f)[0]].values
        assert (se > 5e-12).all() and (se < 0.3 * ds[amp].values).all()
    np.testing.assert_allclose(ds["spring_constant_N_per_m"], 0.009727186009888375, rtol=1e-15)
    validate_map(ds, str(MR))
    out = tmp_path / "mr.nc"
    ds.to_netcdf(out, engine="h5netcdf")
    with xr.open_dataset(out, engine="h5netcdf") as back:
        validate_map(back, str(out))
        xr.testing.assert_identical(back.load(), ds)


def _sine_fit(t: np.ndarray, y: np.ndarray, f: float) -> tuple[float, float]:
    """Plain nonlinear least squares ``A sin(2 pi f t + phi) + cubic`` (curve_fit);
    the same drift order as the reader, so both estimate the same thing."""
    tau = 2 * (t - t[0]) / (t[-1] - t[0]) - 1
    w = 2 * np.pi * f

    def model(tt, amp, phi, *c):
        return amp * np.sin(w * tt + phi) + np.polyval(c[::-1], tau)

    spec = np.fft.rfft(y - y.mean())
    kbin = int(round(f * (t[-1] - t[0] + t[1] - t[0])))
    a0, phi0 = 2 * np.abs(spec[kbin]) / y.size, np.angle(spec[kbin]) + np.pi / 2
    p0 = [a0, phi0, y.mean(), *[0.0] * DRIFT_ORDER]
    p, _ = curve_fit(model, t, y, p0=p0, xtol=1e-14, ftol=1e-14, gtol=1e-14, maxfev=20000)
    amp, phi = p[0], p[1]
    if amp < 0:
        amp, phi = -amp, phi + np.pi
    return float(amp), float(phi)


def test_matches_plain_curve_fit_of_the_raw_segments(mr, raw_segments) -> None:
    ds, _ = mr
    iy, ix = np.unravel_index(np.argsort(ds["curve_index"].values.ravel()), (4, 4))
    worst_amp, worst_phase = 0.0, 0.0
    for c in range(16):
        for seg, f in zip(range(2, 8), FREQS, strict=True):
            t, h, d, _ = raw_segments[c, seg]
            a_h, p_h = _sine_fit(t, h, f)
            a_d, p_d = _sine_fit(t, d, f)
            amp, ph = sweep_feature_names(f)
            mine_a = float(ds[amp].values[iy[c], ix[c]])
            mine_p = float(ds[ph].values[iy[c], ix[c]])
            mine_h = float(ds[excitation_name(f)].values[iy[c], ix[c]])
            dphi = np.angle(np.exp(1j * (mine_p - (p_d - p_h))))
            worst_amp = max(worst_amp, abs(mine_a / a_d - 1), abs(mine_h / a_h - 1))
            worst_phase = max(worst_phase, abs(dphi))
    print(f"worst relative amplitude {worst_amp:.2e}, phase {worst_phase:.2e} rad")
    assert worst_amp <= 1e-3, worst_amp
    assert worst_phase <= 1e-3, worst_phase


def test_pause_force_by_hand(mr, raw_segments) -> None:
    """pause_force_end_N: mean of the last 5 % of the pause minus the mean of the first 30 %
    of the approach (the constant far-field baseline) — a diagnostic: the pause is at
    constant force, so this is the setpoint; qs_force_N is read on the approach."""
    ds, protocol = mr
    iy, ix = np.unravel_index(np.argsort(ds["curve_index"].values.ravel()), (4, 4))
    for c in range(16):
        f_appr = raw_segments[c, 0][3]
        f_pause = raw_segments[c, 1][3]
        base = f_appr[: round(0.3 * f_appr.size)].mean()
        qs = f_pause[-round(0.05 * f_pause.size) :].mean() - base
        np.testing.assert_allclose(ds["pause_force_end_N"].values[iy[c], ix[c]], qs, rtol=1e-9)
        np.testing.assert_allclose(
            ds["pause_force_mean_N"].values[iy[c], ix[c]], f_pause.mean() - base, rtol=1e-9
        )
    # a constant-force pause at the 0.5 nN setpoint (relative to the instrument baseline)
    assert protocol.pause_mode == "constant-force"
    assert ((ds["pause_force_end_N"] > 0.3e-9) & (ds["pause_force_end_N"] < 0.6e-9)).all()
    assert (ds["pause_height_change_m"] < 0).all()  # creep towards the sample
    # qs_force_N at 300 nm of the approach: below the setpoint, and the same code as a force map
    qs = ds["qs_force_N"].values
    assert np.isfinite(qs).all() and (qs < ds["pause_force_end_N"].values).all()
    assert ds.attrs["qs_force_reference"] == "approach, indentation 3e-07 m"
    bare, _ = read_microrheology(MR)
    assert "qs_force_N" not in bare and "setpoint" in bare.attrs["undefined_channels"]


def test_protocol_facts_from_the_header(mr) -> None:
    _, p = mr
    with zipfile.ZipFile(MR) as z:
        sh = _props(z.read("shared-data/header.properties"))
        gen = _props(z.read("header.properties"))
    k = float(sh["lcd-info.1.conversion-set.conversion.force.scaling.multiplier"])
    sens = float(sh["lcd-info.1.conversion-set.conversion.distance.scaling.multiplier"])
    cal = float(sh["lcd-info.0.conversion-set.conversion.calibrated.scaling.multiplier"])
    seg = "force-scan-map.settings.force-settings.segment."
    setpoint_v = float(gen[seg + "1.setpoint"])
    assert p.spring_constant_N_per_m == k and p.sensitivity_m_per_V == sens
    assert p.n_curves == 16
    assert p.approach_segment == 0 and p.pause_segment == 1
    assert p.approach_speed_nominal_m_per_s == pytest.approx(5e-6, rel=1e-12)
    assert p.retract_speed_nominal_m_per_s == pytest.approx(5e-6, rel=1e-12)
    # measured approach speed: the nominal speed times the head's calibration (0.7925)
    assert p.approach_speed_measured_m_per_s == pytest.approx(5e-6 * cal, rel=0.03)
    assert p.pause_duration_s == 0.5 and p.pause_mode == "constant-force"
    assert p.pause_setpoint_N == pytest.approx(setpoint_v * sens * k, rel=1e-12)
    assert p.trigger_force_N == pytest.approx(p.pause_setpoint_N, rel=1e-12)
    assert p.frequencies_Hz == FREQS
    assert [m.segment for m in p.modulation] == list(range(2, 8))
    assert [m.n_periods for m in p.modulation] == [20, 10, 20, 20, 5, 20]
    assert [m.num_points for m in p.modulation] == [2000, 2000, 4000, 4000, 1000, 4000]
    np.testing.assert_allclose(
        [m.sample_rate_Hz for m in p.modulation], [3e4, 600, 2e4, 6e3, 200, 2e3], rtol=1e-12
    )
    for m in p.modulation:
        assert m.set_amplitude_m == pytest.approx(15e-9, rel=1e-12)
        assert m.duration_s == pytest.approx(m.n_periods / m.frequency_Hz, rel=1e-12)
        # the 'height' channel is the command: set amplitude x calibration, a pure sine
        assert m.command_amplitude_m == pytest.approx(15e-9 * cal, rel=2e-3)
        assert 10e-9 < m.excitation_amplitude_m < 11e-9 < m.command_amplitude_m
    lag = {m.frequency_Hz: m.excitation_lag_rad for m in p.modulation}
    # the measured height lags the command by a near-constant delay at 100-300 Hz
    delays = [lag[f] / (2 * np.pi * f) for f in (100.0, 300.0)]
    assert all(100e-6 < d < 170e-6 for d in delays), delays
    d = p.to_dict()
    assert d["modulation"][0]["frequency_Hz"] == 300.0 and d["pause_mode"] == "constant-force"


def test_drag_coefficient_of_the_map(mr) -> None:
    ds, _ = mr
    f, x, se, k = ratio_from_map(ds)
    assert x.shape == (16, 6)
    fit = fit_drag_coefficient(f, x, se, k)
    assert 2e-6 < fit.drag_coefficient_N_s_per_m < 4e-6
    assert fit.drag_coefficient_se_N_s_per_m < 0.1 * fit.drag_coefficient_N_s_per_m
    assert np.isfinite(fit.chi2_per_dof)
    # the drag is what turns the phase towards -pi/2 at 300 Hz: c w / k ~ 0.6
    assert 0.4 < fit.free_lever_ratio(300.0) < 0.8
    assert ((fit.power_law_exponent > 0.02) & (fit.power_law_exponent < 0.4)).all()


# -- synthetic signals ---------------------------------------------------------------------


def _signals(n=4000, fs=20000.0, f=100.0, a_h=10e-9, a=3e-9, phi=-2.3, theta=0.4):
    t = np.arange(n) / fs
    tau = t / t[-1]
    h = a_h * np.sin(2 * np.pi * f * t + theta) + 30e-9 * (tau - 0.5) ** 3 + 2e-9 * tau
    d = a * np.sin(2 * np.pi * f * t + theta + phi) + 5e-9 * tau**2 - 3e-9 * tau**3 + 40e-9
    return t, h, d


def test_exact_amplitude_and_phase_with_cubic_drift() -> None:
    t, h, d = _signals()
    r = demodulate(t, h, d, 100.0)
    assert r.n_periods == 20 and r.n_samples == 4000
    np.testing.assert_allclose(r.amplitude_m, 3e-9, rtol=1e-10)
    np.testing.assert_allclose(r.excitation_amplitude_m, 10e-9, rtol=1e-10)
    np.testing.assert_allclose(r.phase_rad, -2.3, atol=1e-10)
    np.testing.assert_allclose(r.excitation_phase_rad, 0.4, atol=1e-10)
    assert r.amplitude_se_m < 1e-12 * 3e-9 * 1e3  # noise-free: ~ rounding only
    np.testing.assert_allclose(r.ratio, 0.3 * np.exp(-2.3j), rtol=1e-10)


@pytest.mark.parametrize("phi", [-np.pi + 1e-3, -np.pi / 2, 0.0, 1.0, np.pi - 1e-3, np.pi])
def test_phase_convention(phi: float) -> None:
    """Excitation A sin(wt), deflection a sin(wt + phi): phi back, in (-pi, pi]."""
    t = np.arange(2000) / 2000.0
    f = 10.0
    h = 1e-8 * np.sin(2 * np.pi * f * t)
    d = 2e-9 * np.sin(2 * np.pi * f * t + phi)
    r = demodulate(t, h, d, f)
    expected = np.pi if np.isclose(abs(phi), np.pi) else phi
    assert -np.pi < float(r.phase_rad) <= np.pi
    np.testing.assert_allclose(r.phase_rad, expected, atol=1e-9)


def test_noise_statistics_match_the_standard_errors() -> None:
    """1000 noisy realisations at once (leading axis): unbiased, and the spread of the
    estimates equals the reported standard errors (white noise)."""
    rng = np.random.default_rng(20240613)
    t, h, d = _signals(n=2000, fs=30000.0, f=300.0)
    sigma_d, sigma_h = 0.7e-9, 0.2e-9
    n_rep = 1000
    hh = h + sigma_h * rng.standard_normal((n_rep, t.size))
    dd = d + sigma_d * rng.standard_normal((n_rep, t.size))
    r = demodulate(t, hh, dd, 300.0)
    assert r.amplitude_m.shape == (n_rep,)
    sd_a, sd_p = r.amplitude_m.std(), r.phase_rad.std()
    assert abs(r.amplitude_m.mean() - 3e-9) < 4 * sd_a / np.sqrt(n_rep)
    assert abs(r.phase_rad.mean() + 2.3) < 4 * sd_p / np.sqrt(n_rep)
    # expected sd of a quadrature: sigma sqrt(2 / n) (drift columns add little)
    assert sd_a == pytest.approx(sigma_d * np.sqrt(2 / t.size), rel=0.1)
    assert np.mean(r.amplitude_se_m) == pytest.approx(sd_a, rel=0.1)
    assert np.mean(r.amplitude_se_white_m) == pytest.approx(sd_a, rel=0.1)
    assert np.mean(r.residual_rms_m) == pytest.approx(sigma_d, rel=0.02)
    assert np.mean(r.phase_se_rad) == pytest.approx(sd_p, rel=0.1)


def test_slow_exponential_drift_leaves_no_bias() -> None:
    """A cell relaxing with tau = 1 s through a 2 s, 10 Hz segment (3 nm of creep)."""
    t = np.arange(4000) / 2000.0
    h = 10e-9 * np.sin(2 * np.pi * 10 * t)
    d = 1.5e-9 * np.sin(2 * np.pi * 10 * t - 2.8) + 3e-9 * np.exp(-t / 1.0)
    r = demodulate(t, h, d, 10.0)
    np.testing.assert_allclose(r.amplitude_m, 1.5e-9, rtol=1e-4)
    np.testing.assert_allclose(r.phase_rad, -2.8, atol=1e-4)


def test_fractional_last_period_is_cut() -> None:
    t, h, d = _signals(n=4100)  # 20.5 periods at 100 Hz
    cut = demodulate(t, h, d, 100.0)
    whole = demodulate(t[:4000], h[:4000], d[:4000], 100.0)
    assert cut.n_periods == 20 and cut.n_samples == 4000
    np.testing.assert_allclose(cut.amplitude_m, whole.amplitude_m, rtol=1e-12)
    np.testing.assert_allclose(cut.phase_rad, whole.phase_rad, atol=1e-12)


def test_bad_signals_raise() -> None:
    t, h, d = _signals()
    with pytest.raises(ValueError, match="Nyquist"):
        demodulate(t, h, d, 10000.0)
    with pytest.raises(ValueError, match="shorter than one period"):
        demodulate(t, h, d, 1.0)
    bad = d.copy()
    bad[7] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        demodulate(t, h, bad, 100.0)
    with pytest.raises(ValueError, match="equally spaced"):
        demodulate(t[::-1], h, d, 100.0)
    with pytest.raises(ValueError, match="shape"):
        demodulate(t, h[:-1], d[:-1], 100.0)
    with pytest.raises(ValueError, match="zero excitation"):
        demodulate(t, 0 * h, d, 100.0)


def test_drag_fit_recovers_a_known_coefficient() -> None:
    rng = np.random.default_rng(7)
    f = np.array(FREQS)
    n_pix, k, c = 16, 0.0097, 3e-6
    k0 = 1.1e-3 * np.exp(0.2 * rng.standard_normal(n_pix))
    beta = 0.14 + 0.03 * rng.standard_normal(n_pix)
    mu = 1.8e-6 * np.exp(0.2 * rng.standard_normal(n_pix))
    truth = drag_model_ratio(f, k, k0, beta, mu, c)
    se = np.full(truth.shape, 0.004)
    x = truth + se * (rng.standard_normal(truth.shape) + 1j * rng.standard_normal(truth.shape))
    fit = fit_drag_coefficient(f, x, se, k)
    assert abs(fit.drag_coefficient_N_s_per_m - c) < 3 * fit.drag_coefficient_se_N_s_per_m
    assert fit.drag_coefficient_se_N_s_per_m < 0.1 * c
    assert 0.6 < fit.chi2_per_dof < 1.5
    np.testing.assert_allclose(fit.free_lever_ratio(300.0), c * 2 * np.pi * 300 / k, rtol=0.1)
    with pytest.raises(ValueError, match="at least 4 frequencies"):
        fit_drag_coefficient(f[:3], x[:, :3], se[:, :3], k)


# -- bad files -----------------------------------------------------------------------------


def _raises(path: Path, *parts: str) -> None:
    with pytest.raises(MeasuredFileError) as info:
        read_microrheology_map(path)
    msg = str(info.value)
    assert str(path) in msg
    for p in parts:
        assert p in msg, msg


def test_file_without_modulation_segments() -> None:
    _need(MAP2)
    _raises(MAP2, "curve 0", "no segment of style 'modulation'")


def test_curve_with_another_frequency(tmp_path: Path) -> None:
    _need(MR)
    member = "index/5/segments/4/segment-header.properties"
    key = "force-segment-header.force-segment-header-info.*"
    dst = _rewrite(MR, tmp_path / MR.name, _edit_line(member, key, "2"))  # 300 Hz settings
    _raises(dst, "curve 5, segment 4", "frequency")


def test_bad_archives_name_file_curve_and_key(tmp_path: Path) -> None:
    _need(MR)
    cases = {
        "style": (
            _edit_line(
                "shared-data/header.properties",
                "force-segment-header-info.6.settings.style",
                "ramp",
            ),
            ("curve 0, segment 6", "'force-segment-header.settings.style'"),
        ),
        "channel": (
            lambda n, d: None if n == "index/11/segments/7/channels/measuredHeight.dat" else d,
            ("curve 11, segment 7", "'measuredHeight'"),
        ),
        "spring": (
            _edit_line(
                "shared-data/header.properties",
                "lcd-info.1.conversion-set.conversion.force.scaling.multiplier",
                "0",
            ),
            ("curve 0", "force.scaling.multiplier", "spring constant"),
        ),
    }
    for name, (edit, parts) in cases.items():
        _raises(_rewrite(MR, tmp_path / f"{name}.jpk-force-map", edit), *parts)
    trunc = tmp_path / "trunc.jpk-force-map"
    trunc.write_bytes(MR.read_bytes()[: MR.stat().st_size - 1000])
    _raises(trunc, "truncated or corrupt")
