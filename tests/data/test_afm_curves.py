"""Curve processing against nanite on the shared files (brushmap.data.afm_curves).

nanite (the library) computes the same contact point and paraboloidal Hertz fit; the
tests state where the two agree and within which tolerance, and where nanite fails
(the measured reason for keeping our code, see the module docstring). Also: the
contact-at-start rule and nanite's curve rating.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from brushmap.data import afm_curves as ac
from brushmap.data.measured import _SEGMENTS, load_curves, read_measured_map

AFM_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
MAP = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
SPOT = AFM_DIR / "fmt-jpk-fd_spot3-0192.jpk-force"
BAD = AFM_DIR / "fmt-jpk-fd_single_bad_2017-01-16_1.jpk-force"
QI = AFM_DIR / "fmt-jpk-fd_2020.02.07-16.29.05.036.jpk-qi-data"
CREEP = AFM_DIR / "fmt-jpk-cc_pr14-polymergel-2021.06.30.jpk-force"
SR8 = AFM_DIR / "fmt-jpk-sr_cell1-0008.jpk-force"
SR_OOCYTE = [AFM_DIR / f"sr_oocyte_cell1-000{i}.jpk-force" for i in range(1, 6)]
R_TIP, NU = 10e-6, 0.5  # nanite's hertz_para defaults


def _need(*paths: Path) -> None:
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        pytest.skip(f"shared AFM file(s) not found in {AFM_DIR}: {', '.join(missing)}")


def _approach(curve) -> tuple[np.ndarray, np.ndarray]:
    a = curve.segment == _SEGMENTS[curve.modality][1]
    return curve.height[a], curve.force[a]


def _ours(curve) -> dict:
    h, f = _approach(curve)
    base = ac.baseline_from_approach(h, f, 0.3)
    fc = f - base(h)
    hz = ac.fit_hertz_contact(h, fc, curve.spring_constant, int(round(0.3 * h.size)))
    delta = (hz.height_m - h) - fc / curve.spring_constant
    return {
        "h_c": hz.height_m,
        "E": 3 * hz.amplitude * (1 - NU**2) / (4 * np.sqrt(R_TIP)),
        "F50": ac.force_at_indentation(delta, fc, 50e-9),
    }


def _nanite(path: Path) -> list[dict]:
    import nanite

    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for idnt in nanite.load_group(path):
            idnt.apply_preprocessing(list(ac.NANITE_PREPROCESSING))
            idnt.fit_model(model_key="hertz_para")
            fp = idnt.fit_properties
            pf = fp["params_fitted"]
            seg = idnt["segment"] == 0
            tip, force = idnt["tip position"][seg], idnt["force"][seg]
            k = idnt.metadata["spring constant"]
            # nanite's tip position is h + F/k minus an offset: undo it
            offset = float(np.mean(idnt["height (measured)"][seg] + force / k - tip))
            delta = pf["contact_point"].value - tip
            out.append(
                {
                    "h_c": pf["contact_point"].value + offset,
                    "E": pf["E"].value,
                    "F50": ac.force_at_indentation(delta, force - pf["baseline"].value, 50e-9),
                    "success": fp["success"],
                }
            )
    return out


# -- ours against nanite ---------------------------------------------------------------


def test_spot3_ours_equals_nanite() -> None:
    _need(SPOT)
    ours = _ours(load_curves(SPOT)[0])
    (lib,) = _nanite(SPOT)
    assert abs(ours["h_c"] - lib["h_c"]) < 2e-9
    assert ours["E"] == pytest.approx(lib["E"], rel=0.02)
    assert ours["F50"] == pytest.approx(lib["F50"], rel=0.02)


def test_map_ours_within_50_nm_of_nanite() -> None:
    _need(MAP)
    curves = load_curves(MAP)
    libs = _nanite(MAP)
    assert len(libs) == len(curves) == 4
    for c, lib in zip(curves, libs, strict=True):
        ours = _ours(c)
        assert lib["success"]
        assert abs(ours["h_c"] - lib["h_c"]) < 50e-9, (c.index, ours, lib)
        assert ours["E"] == pytest.approx(lib["E"], rel=0.4)


def test_qi_nanite_contact_lies_in_the_baseline() -> None:
    # The measured reason to keep our fit: on the QI curves nanite reports success with
    # the contact hundreds of nm out in the baseline and a modulus of tens of Pa.
    _need(QI)
    curves = load_curves(QI)
    libs = _nanite(QI)
    for c, lib in zip(curves, libs, strict=True):
        ours = _ours(c)
        h, _ = _approach(c)
        assert lib["success"] and lib["h_c"] - ours["h_c"] > 300e-9
        assert lib["E"] < 100.0 < 1000.0 < ours["E"]
        assert h.min() < ours["h_c"] < h.min() + 100e-9  # ours: the rise at the end


def test_fit_hertz_contact_recovers_amplitude_and_height() -> None:
    h = np.linspace(10e-6, 8e-6, 4000)
    k, h_c, amp = 0.02, 8.5e-6, 5.0
    f = np.zeros_like(h)
    for _ in range(50):  # fixed point: delta = (h_c - h) - F/k
        f = amp * np.clip(h_c - h - f / k, 0, None) ** 1.5
    noisy = f + np.random.default_rng(5).normal(0, 5e-12, h.size)
    fit = ac.fit_hertz_contact(h, noisy, k, i_start=1000)
    assert abs(fit.height_m - h_c) < 10e-9
    assert fit.amplitude == pytest.approx(amp, rel=0.02)
    assert fit.index == ac.contact_point_index(h, noisy, k, i_start=1000)
    assert h[fit.index] <= fit.height_m < h[fit.index - 1]


# -- contact at the start of the approach ----------------------------------------------


def test_contact_at_start_on_the_relaxation_curves() -> None:
    # fmt-jpk-sr_cell1-0008 rises from the first approach sample; so do the five other
    # curves of the series (measured: 50-64 sigma across the first 10 %, module docstring).
    _need(SR8, *SR_OOCYTE)
    for path in [SR8, *SR_OOCYTE]:
        h, f = _approach(load_curves(path)[0])
        assert ac.contact_at_start(h, f), path.name


def test_no_contact_at_start_on_the_force_distance_curves() -> None:
    _need(MAP, SPOT, BAD, QI, CREEP)
    for path in (MAP, SPOT, BAD, QI, CREEP):
        for c in load_curves(path):
            h, f = _approach(c)
            assert not ac.contact_at_start(h, f), (path.name, c.index)


def test_contact_at_start_on_synthetic_curves() -> None:
    h = np.linspace(10e-6, 8e-6, 2000)
    noise = np.random.default_rng(1).normal(0, 5e-12, h.size)
    for h_c, expected in ((9e-6, False), (10.2e-6, True)):
        f = 0.5 * np.clip(h_c - h, 0, None) ** 1.5 + noise
        assert ac.contact_at_start(h, f) is expected
    # a steep tilted baseline (virtual deflection) before a contact is not contact
    tilt = 2e-4 * (h[0] - h)  # 0.4 nN over the record
    f = tilt + 2.0 * np.clip(9e-6 - h, 0, None) ** 1.5 + noise
    assert not ac.contact_at_start(h, f)
    with pytest.raises(ValueError, match="does not decrease"):
        ac.contact_at_start(h[::-1], f)
    with pytest.raises(ValueError, match="samples"):
        ac.contact_at_start(h[:5], f[:5])


# -- nanite's curve rating -------------------------------------------------------------


def test_curve_rating_is_low_for_the_bad_curve() -> None:
    _need(MAP, SPOT, BAD)
    bad = ac.curve_ratings(BAD)[0]
    good = [*ac.curve_ratings(MAP).values(), ac.curve_ratings(SPOT)[0]]
    assert 0.0 <= bad < 1.0
    assert all(2.0 < g <= 10.0 for g in good), good


def test_curve_rating_in_a_measured_map() -> None:
    _need(SPOT, BAD, SR8)
    ds = read_measured_map([SPOT, BAD, SR8], rate_curves=True)
    r = ds["curve_rating"].values[0]
    assert ds["curve_rating"].attrs["units"] == "1"
    assert r[1] < 1.0 < 2.0 < r[0]
    assert np.isnan(r[2])  # a relaxation curve is not rated
    assert "curve_rating" not in read_measured_map([SPOT])


# ---------------------------------------------------------------- isolated spikes (issue 23)
def _smooth_curve(n: int = 2000, seed: int = 0) -> np.ndarray:
    """A force-curve-like channel: flat noisy baseline, a kink at contact, a steep
    rise, quantised to a digitiser step (the shared files are integers times a scale)."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 1.0, n)
    f = np.clip(x - 0.6, 0.0, None) ** 1.5 * 1e-8 + rng.normal(0, 2e-12, n)
    return np.round(f / 1e-13) * 1e-13


def test_spike_scores_find_a_single_corrupt_sample_and_not_steps_kinks_or_sines() -> None:
    f = _smooth_curve()
    assert ac.spike_scores(f).max() < 10  # noise alone (max of 2000 samples)
    assert not ac.has_spikes(f)
    # the scale is 1.4826 MAD(Δ²f) ≈ √6 σ = 4.9e-12 N: these are 80-160 scales
    for i, amp in [(100, 4e-10), (1500, -8e-10), (1999 - 1, 5e-10)]:
        g = f.copy()
        g[i] += amp  # one corrupted sample
        s = ac.spike_scores(g)
        assert np.argmax(s) == i and ac.has_spikes(g), (i, s.max())
    # a step (snap-in, adhesion rupture) moves one difference only: not a spike
    step = f + np.where(np.arange(f.size) >= 700, 5e-10, 0.0)
    assert not ac.has_spikes(step)
    # a modulation sampled at 6 points per period: crests are on one side of both
    # neighbours, but so is every crest; the second differences set the scale
    t = np.arange(3000)
    sine = 1e-9 * np.sin(2 * np.pi * t / 6) + np.random.default_rng(1).normal(0, 1e-12, t.size)
    assert not ac.has_spikes(sine)
    # a non-finite sample is a spike; a segment boundary is not a neighbour
    g = f.copy()
    g[10] = np.nan
    assert ac.has_spikes(g) and np.isinf(ac.spike_scores(g)[10])
    seg = (np.arange(f.size) >= 700).astype(int)
    assert not ac.has_spikes(step, seg) and ac.spike_scores(step, seg)[[699, 700]].max() == 0


def test_spike_scores_by_hand() -> None:
    """Score = min of the two neighbour differences over 1.4826 MAD(Δ²x) (closed form)."""
    x = np.array([0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 9.0, 0.0, 1.0, 0.0])
    d2 = x[2:] - 2 * x[1:-1] + x[:-2]
    scale = 1.4826 * np.median(np.abs(d2 - np.median(d2)))
    s = ac.spike_scores(x)
    assert s[7] == pytest.approx(9.0 / scale)
    assert s[0] == s[-1] == 0.0


def test_no_shared_curve_has_spikes() -> None:
    """The threshold leaves every clean shared curve unflagged (force and height, every
    segment): the false-positive count on the shared files is 0."""
    files = sorted(AFM_DIR.glob("*.jpk-*"))
    if not files:
        pytest.skip(f"no shared AFM files in {AFM_DIR}")
    from brushmap.data.jpk_archive import read_archive, segment_styles

    worst = 0.0
    for path in files:
        if segment_styles(path) - {"extend", "retract", "pause"}:
            for c in read_archive(path):
                for sg in c.segments:
                    for name in ("vDeflection", "measuredHeight", "height"):
                        if name in sg.channels:
                            x = np.asarray(sg.channels[name], dtype=float)
                            worst = max(worst, ac.spike_scores(x).max())
        else:
            for c in load_curves(path):
                for x in (c.force, c.height):
                    worst = max(worst, ac.spike_scores(x, c.segment).max())
    assert worst < ac.SPIKE_SCORE_LIMIT / 2, worst  # 9.4 measured
