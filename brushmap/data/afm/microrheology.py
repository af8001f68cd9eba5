"""Microrheology maps: amplitude and phase of the deflection at each modulation frequency.

A JPK microrheology recording (read by :mod:`brushmap.data.afm.jpk_archive`; afmformats
rejects it, see there) holds per pixel an approach (``extend``), a pause, several
``modulation`` segments in which the piezo height oscillates sinusoidally at one frequency
each, and a retract. :func:`read_microrheology_map` turns it into a measured map with
the sweep channels of MODEL.md section 6 (``hf_amplitude_<f>Hz_m``,
``hf_phase_<f>Hz_rad``) and the pause's quasi-static force ``qs_force_N``;
:func:`demodulate` is the featurisation on plain arrays, so the same code runs on
simulated signals.

Demodulation (decision)
-----------------------
Per modulation segment, the excitation (height) and the deflection are each fitted by
linear least squares with ``s sin(2 pi f t) + c cos(2 pi f t) + P(t)``, ``P`` a Legendre
polynomial of degree :data:`DRIFT_ORDER` in the segment time, over the whole segment
(whole periods; a record with a fractional last period is cut to whole periods). The
component is ``a sin(2 pi f t + phi)`` with ``a e^{i phi} = s + i c``. The deflection phase
is taken against the excitation, ``phi = arg(Z_deflection / Z_height)`` wrapped to
``(-pi, pi]``: the deflection component is ``a sin(2 pi f t + phi)`` when the excitation is
``A sin(2 pi f t)`` (MODEL.md section 6). The polynomial plays the part of the
quasi-static signal that MODEL.md subtracts (the difference signal): the cell creeps and
the piezo drifts during a segment.

*Drift order 3 (measured, ``benchmarks/bench_microrheology.py``).* On the shared map
(16 pixels), the deflection amplitude with drift orders 0..5 differs from that with
order 6, in units of the white-noise standard error (median over pixels), by
7.8 / 2.9 / 2.9 / 1.1 / 1.4 / 0.3 at 1 Hz (5 periods in 5 s), 13.6 / 1.1 / 1.1 / 1.0 /
0.9 / 0.1 at 3 Hz and <= 0.84 at 10-300 Hz. Orders 0-2 leave a 3-14 standard-error bias
in the long low-frequency segments (the cell relaxes over seconds after the pause);
from order 3 on the changes stay near one white-noise standard error, i.e. 0.2-0.5 of
the standard error actually reported (below), and higher orders only start to trade
the drift against the noise next to ``f`` (5 periods at 1 Hz leave few degrees of
freedom between them).

*Excitation = the measured height (``measuredHeight``), not the piezo ``height``.* With
the closed loop off, JPK's ``height`` channel is the commanded piezo drive converted
with a nominal calibration: on the shared map it is a perfect sine (residual < 0.04 nm)
of 11.887 nm = 15 nm (header set amplitude) x 0.7925 (the head's nominal calibration
factor) at every frequency. ``measuredHeight`` is the capacitive height sensor:
10.1-10.7 nm, lagging the command by a near-constant delay of 131-144 us at 100-300 Hz
(0.25 rad at 300 Hz), with piezo creep visible after the pause; it is the actual base
motion. (If part of that delay were the sensor's own filtering, the 300 Hz phase would be
off by up to 0.25 rad; but fitting the drag model below with the command's phase fits
worse: chi^2/dof 2.3 against 1.3 with a uniform 2 % + 0.003 error on the ratio.) Other
instruments call the sensor ``capacitiveSensorHeight`` or ``strainGaugeHeight``; the first
of :data:`EXCITATION_CHANNELS` present is used.

*Signs.* JPK heights grow away from the sample (``measuredHeight`` falls by 2.1-3.6 um
during the approach and rises by 2.7 um in the retract), as MODEL.md's base dithering
``w(0, t)`` (positive away from the cell); ``vDeflection`` is positive for a repulsive
force (it rises by 0.39-0.49 nN as the tip indents the cell), as MODEL.md's bending
deflection ``u``. So no sign changes: ``phi`` is the model's phase. On the cell the
measured ``phi`` lies between -3.08 and -2.04 rad: near -pi (lifting the base relieves the
repulsion), advanced by the loss angle, and pulled towards -pi/2 at 100-300 Hz by the
hydrodynamic drag (a deflection ``-(c/k) dh/dt``, i.e. phase -pi/2 against the height).
At 1 Hz some pixels sit within 0.06 rad of the wrap at -pi (phase error up to 0.16 rad),
so a likelihood should compare phases circularly (or the complex ratio).

*Standard errors (the noise floor).* ``hf_amplitude_<f>Hz_se_m`` is the rms of the
residual's sine and cosine coefficients at the :data:`SIDE_BINS` whole-period frequencies
on each side of ``f`` (``f (m +- j) / m``, ``m`` periods; harmonics of ``f`` and bins at or
above Nyquist excluded): the noise actually present next to ``f``, including slow drift
and the non-stationarity of the response. On the shared map (median over pixels) it is
113, 46, 30, 37, 54 and 101 pm at 1, 3, 10, 30, 100 and 300 Hz, 2.2-5.3x the
white-noise least-squares error (13-30 pm; per-sample deflection noise 0.45-0.95 nm,
about the thermal noise sqrt(kT/k) = 0.65 nm of this lever); the 300 Hz response grows
by 6 % (3.6-11 %) from the first to the second half of its segment. The phase error
``hf_phase_<f>Hz_se_rad`` (0.013-0.096 rad) combines the deflection's and the
excitation's relative errors. A noise-free (simulated) signal gives ~0.

Pause (decision)
----------------
``qs_force_N`` is the baseline-corrected force at the end of the pause (mean of its
last :data:`PAUSE_END_FRACTION`), ``pause_force_mean_N`` the mean over the pause, and
``pause_height_change_m`` the change of the measured height over the pause. **On the
shared map the pause is a constant-force pause (feedback on) at the approach's trigger
setpoint** (0.5 nN above the instrument's baseline), so ``qs_force_N`` is that setpoint
by construction, up to the baseline definition, and says little about the cell; the
cell's creep at constant force shows in ``pause_height_change_m`` (-98 to -180 nm).

*Baseline: constant, from the far part of the approach* (the mean of its first
:data:`brushmap.data.afm.measured.BASELINE_FRACTION`, via
:func:`brushmap.data.afm.afm_curves.baseline_from_pause`), not the straight line in height
that :mod:`brushmap.data.afm.measured` fits there. On the shared map the force before contact
is not flat in 14 of 16 pixels: its mean rises by 25-140 pN from the first to the last
third of the ~2 um of free approach before the Hertz contact point (slopes of -6 to
-180 pN/um; a start-up transient or a long-range repulsion), while the two flat pixels
show slopes <= 7 pN/um (the optical "virtual deflection", ~20 pN over the approach). Extrapolating
the line over the 2-3 um to the pause gives 86-532 pN; the constant far baseline gives
408-518 pN, consistent with the feedback holding 500 pN above the instrument's own
baseline (taken at the start of the approach); a constant baseline just before contact
(last third of the free approach) gives 275-525 pN. That spread is the systematic
uncertainty of ``qs_force_N`` on this file.

Hydrodynamic drag
-----------------
:func:`fit_drag_coefficient` estimates the drag coefficient ``c`` of the cantilever
from the complex ratio ``X(f) = Z_deflection / Z_height`` of all pixels with the model
``X = -(K(f) + i w c) / (k + K(f))``: tip force balance ``k d = -K (h + d) - c dh/dt``
with the cell's contact stiffness ``K(f) = K0 (i f / 1 Hz)^beta + i w mu`` (power-law
structural damping plus a Newtonian term, per pixel) and ``c`` shared by all pixels
(drag on the lever, as in the correction of Alcaraz et al., Langmuir 18, 716 (2002)).
The drag enters differently from the cell's viscosity (it bypasses the contact, and
makes the apparent storage stiffness ``-k X / (1 + X)`` negative at 300 Hz), which
separates ``c`` from ``mu``. On the shared map: ``c = 3.04e-6 +- 0.04e-6 N s/m``
(chi^2/dof 3.0 with the reported standard errors, beta = 0.14, K0 = 1.1 mN/m,
mu = 1.8e-6 N s/m, medians); from 1-100 Hz alone ``c = 2.6e-6 +- 0.17e-6 N s/m``, which
predicts the 300 Hz ratio within 3 % in modulus and 0.05 rad in phase. The free lever's
drag deflection ``c w / k`` is then 0.59, 0.20, 0.06 and 0.02 of the excitation at 300,
100, 30 and 10 Hz: 59, 37, 16 and 7 standard errors of the deflection amplitude (1.3 at
3 Hz).

Model-free products (issue 20 §3)
--------------------------------
Per pixel and frequency the contact stiffness F*/δ* = −kX/(1 + X)
(``contact_stiffness_<f>Hz_real_N_per_m``, ``..._imag_...``, ``..._se_...``) and the
operating indentation δ₀ (``operating_indentation_<f>Hz_m``, :func:`operating_indentation_m`);
with a tip in the scene, the Hertz fit of each approach and Young's E′, E″
(``storage_modulus_<f>Hz_Pa``, ``loss_modulus_<f>Hz_Pa`` and their ``_se_Pa``) linearised
about δ₀ and drag-corrected (:mod:`brushmap.data.afm.modulation_moduli`; the drag from the
scene's lever or fitted over the map, attributes ``drag_N_s_per_m``, ``drag_source``).

Layout and errors follow :func:`brushmap.data.afm.readers.read_measured_map`; bad input raises
:class:`brushmap.data.afm.errors.MeasuredFileError` naming the file, curve and key.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from scipy.optimize import least_squares
from threadpoolctl import threadpool_limits

from brushmap.data.afm import afm_curves as ac
from brushmap.data.afm.errors import MeasuredFileError
from brushmap.data.afm.jpk_archive import (
    JPK_SUFFIXES,
    ArchiveCurve,
    Segment,
    read_archive,
    segment_styles,
)
from brushmap.data.afm.measured import (
    BASELINE_FRACTION,
    _layout,
    _version,
    check_microrheology_scene,
)
from brushmap.data.afm.recipe import ReaderRecipe
from brushmap.fields import frequency_tag, lookup
from brushmap.forward.curve_features import (
    DEFAULT_DRIFT_ORDER,
    SIDE_BINS,
    Demodulation,
    demodulate,
)
from brushmap.scene import sweep_feature_names

__all__ = [
    "DRIFT_ORDER",
    "RECIPE",
    "PAUSE_END_FRACTION",
    "SIDE_BINS",
    "Demodulation",
    "DragFit",
    "MicrorheologyProtocol",
    "ModulationSegment",
    "demodulate",
    "drag_model_ratio",
    "excitation_name",
    "fit_drag_coefficient",
    "read_microrheology",
    "read_microrheology_map",
    "operating_indentation_m",
    "ratio_from_map",
    "se_names",
]

#: Degree of the Legendre drift polynomial fitted with the sine: the forward model's
#: (:data:`brushmap.forward.curve_features.DEFAULT_DRIFT_ORDER`), so that simulated and
#: measured segments are featurised alike (orders 0-2 bias the 1 and 3 Hz amplitudes of
#: the shared map by 3-14 white-noise SE; from order 3 on the changes stay ~1 SE).
DRIFT_ORDER = DEFAULT_DRIFT_ORDER
#: Share of the pause (from its end) averaged for ``qs_force_N``.
PAUSE_END_FRACTION = 0.05
#: Height-sensor channels, in order of preference (afmformats' "height (measured)").
EXCITATION_CHANNELS = ("measuredHeight", "capacitiveSensorHeight", "strainGaugeHeight")
#: The piezo command channel (optional; gives the command amplitude and the sensor lag).
COMMAND_CHANNEL = "height"


def excitation_name(freq_Hz: float) -> str:
    """Name of the measured excitation amplitude: ``excitation_amplitude_<f>Hz_m``."""
    tag = sweep_feature_names(freq_Hz)[0][len("hf_amplitude_") : -len("Hz_m")]
    return f"excitation_amplitude_{tag}Hz_m"


def se_names(freq_Hz: float) -> tuple[str, str]:
    """Names of the standard errors of the sweep channels (``hf_amplitude_<f>Hz_se_m``, ...)."""
    amp, ph = sweep_feature_names(freq_Hz)
    return amp[: -len("_m")] + "_se_m", ph[: -len("_rad")] + "_se_rad"


# --------------------------------------------------------------------------- demodulation


# --------------------------------------------------------------------------- protocol
@dataclass(frozen=True)
class ModulationSegment:
    """One modulation segment of the protocol (same for every pixel).

    ``command_amplitude_m`` is the piezo ``height`` channel (the commanded drive),
    ``excitation_amplitude_m`` the measured height (median over pixels), and
    ``excitation_lag_rad`` the phase of the measured height against the command (median).
    """

    segment: int
    frequency_Hz: float
    duration_s: float
    n_periods: int
    num_points: int
    sample_rate_Hz: float
    set_amplitude_m: float
    command_amplitude_m: float
    excitation_amplitude_m: float
    excitation_lag_rad: float


@dataclass(frozen=True)
class MicrorheologyProtocol:
    """What a scene needs from a microrheology file (instrument and protocol).

    Speeds are magnitudes; ``*_nominal_*`` come from the header's segment settings, the
    measured ones from ``measuredHeight`` (median over pixels; approach: the baseline part).
    ``pause_setpoint_N`` is the feedback setpoint of a constant-force pause (NaN at
    constant height); ``trigger_force_N`` the approach's trigger setpoint (both relative
    to the baseline). ``pause_height_change_m`` is the median creep of the measured
    height over the pause (negative: towards the sample).
    """

    source_file: str
    n_curves: int
    spring_constant_N_per_m: float
    sensitivity_m_per_V: float
    approach_segment: int
    approach_speed_nominal_m_per_s: float
    approach_speed_measured_m_per_s: float
    trigger_force_N: float
    pause_segment: int | None
    pause_duration_s: float
    pause_mode: str
    pause_setpoint_N: float
    pause_height_change_m: float
    modulation: tuple[ModulationSegment, ...]
    retract_speed_nominal_m_per_s: float

    @property
    def frequencies_Hz(self) -> tuple[float, ...]:
        """Modulation frequencies in recording order."""
        return tuple(m.frequency_Hz for m in self.modulation)

    def to_dict(self) -> dict:
        """Plain ``dict`` (lists for the modulation segments), e.g. for TOML or JSON."""
        return asdict(self)


_PAUSE_MODES = {
    "constant-force-pause": "constant-force",
    "constant-height-pause": "constant-height",
}


def _pause_mode(seg: Segment) -> str:
    mode = _PAUSE_MODES.get(seg.kind)
    option = seg.settings.get("pause-option.type", "")
    if mode is None:
        mode = {"feedback-on": "constant-force", "constant-height": "constant-height"}.get(
            option, seg.kind or option or "unknown"
        )
    return mode


def _nominal_speed(seg: Segment) -> float:
    """``|z-start - z-end| / programmed duration`` of an extend or retract segment."""
    dur = seg.setting("duration") if "duration" in seg.settings else seg.duration_s
    return abs(seg.setting("z-start") - seg.setting("z-end")) / dur


def _structure(curves: list[ArchiveCurve]) -> tuple[int, int | None, list[int], int | None]:
    """Segment numbers of approach, pause, modulation segments and retract (shared by all)."""
    first = curves[0]
    for c in curves[1:]:
        if c.styles != first.styles:
            raise MeasuredFileError(
                f"{c.path}: curve {c.index}: segment styles {c.styles} differ from curve "
                f"{first.index}'s {first.styles} (key 'force-segment-header.settings.style')"
            )
    styles = first.styles
    mods = [k for k, s in enumerate(styles) if s == "modulation"]
    if not mods:
        raise MeasuredFileError(
            f"{first.path}: curve {first.index}: no segment of style 'modulation' "
            f"(styles {styles}); not a microrheology recording"
        )
    extends = [k for k in range(mods[0]) if styles[k] == "extend"]
    if not extends:
        raise MeasuredFileError(
            f"{first.path}: curve {first.index}: no approach ('extend' segment) before the "
            "first modulation segment"
        )
    appr = extends[0]
    pauses = [k for k in range(appr + 1, mods[0]) if styles[k] == "pause"]
    retracts = [k for k in range(mods[-1], len(styles)) if styles[k] == "retract"]
    return appr, (pauses[0] if pauses else None), mods, (retracts[0] if retracts else None)


def _frequencies(curves: list[ArchiveCurve], mods: list[int]) -> list[float]:
    freqs = []
    for k in mods:
        seg0 = curves[0].segments[k]
        f = seg0.setting("frequency")
        if not (np.isfinite(f) and f > 0):
            raise MeasuredFileError(
                f"{seg0.where()}: key 'force-segment-header.settings.segment-settings."
                f"frequency' = {f!r}; expected a positive frequency in Hz"
            )
        for c in curves[1:]:
            if c.segments[k].setting("frequency") != f:
                raise MeasuredFileError(
                    f"{c.segments[k].where()}: modulation frequency "
                    f"{c.segments[k].setting('frequency')!r} Hz differs from curve "
                    f"{curves[0].index}'s {f!r} Hz (key "
                    "'force-segment-header.settings.segment-settings.frequency')"
                )
        freqs.append(f)
    names = [sweep_feature_names(f)[0] for f in freqs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise MeasuredFileError(
            f"{curves[0].path}: several modulation segments share the channel {dup[0]!r}"
        )
    return freqs


def _excitation_channel(curves: list[ArchiveCurve], used: list[int]) -> str:
    """The first height-sensor channel present in every used segment of every curve."""
    for name in EXCITATION_CHANNELS:
        if all(name in c.segments[k].channels for c in curves for k in used):
            return name
    for c in curves:
        for k in used:
            seg = c.segments[k]
            if not any(n in seg.channels for n in EXCITATION_CHANNELS):
                raise MeasuredFileError(
                    f"{seg.where()}: no height-sensor channel ({', '.join(EXCITATION_CHANNELS)}) "
                    f"in key 'channels.list' = {' '.join(seg.channels)!r}; the excitation is "
                    "taken from the measured height"
                )
    raise MeasuredFileError(
        f"{curves[0].path}: the curves do not share one height-sensor channel "
        f"({', '.join(EXCITATION_CHANNELS)})"
    )


def _demodulate_segment(curves: list[ArchiveCurve], k: int, f: float, channel: str) -> list[dict]:
    """Demodulate segment ``k`` of every curve (batched over curves of equal length)."""
    out: list[dict] = [{} for _ in curves]
    groups: dict[tuple[int, float], list[int]] = {}
    for i, c in enumerate(curves):
        s = c.segments[k]
        groups.setdefault((s.num_points, s.duration_s), []).append(i)
    for idx in groups.values():
        segs = [curves[i].segments[k] for i in idx]
        t = segs[0].time_s
        h = np.stack([s.channels[channel] for s in segs])
        has_cmd = all(COMMAND_CHANNEL in s.channels for s in segs)
        cmd = np.stack([s.channels[COMMAND_CHANNEL] if has_cmd else h[0] * 0 for s in segs])
        d = np.stack([s.values("vDeflection", "distance") for s in segs])
        try:
            dm = demodulate(t, np.concatenate([h, h]), np.concatenate([d, cmd]), f)
        except ValueError as exc:
            raise MeasuredFileError(
                f"{segs[0].where()}: cannot demodulate at {f:g} Hz: {exc}"
            ) from None
        n = len(idx)
        for j, i in enumerate(idx):
            out[i] = {
                "amplitude": dm.amplitude_m[j],
                "phase": dm.phase_rad[j],
                "amplitude_se": dm.amplitude_se_m[j],
                "phase_se": dm.phase_se_rad[j],
                "excitation": dm.excitation_amplitude_m[j],
                "excitation_se": dm.excitation_se_m[j],
                # the command (height) relative to the measured height, and its amplitude
                "command_amplitude": dm.amplitude_m[n + j] if has_cmd else np.nan,
                "lag": dm.phase_rad[n + j] if has_cmd else np.nan,
                "n_periods": dm.n_periods,
            }
    return out


def _pause_features(
    curve: ArchiveCurve, appr: int, pause: int | None, channel: str
) -> tuple[dict, list[str]]:
    """Baseline-corrected pause force (end, mean), height creep, approach speed."""
    seg = curve.segments[appr]
    h, force = seg.channels[channel], seg.channels["vDeflection"]
    vals = dict.fromkeys(("qs", "mean", "dh", "speed"), np.nan)
    flags: list[str] = []
    if h.size < ac.MIN_POINTS:
        return vals, ["too_few_points"]
    n_base = max(int(round(BASELINE_FRACTION * h.size)), ac.MIN_POINTS)
    # constant far-field baseline (see the module docstring for why not a line in height)
    base = ac.baseline_from_pause(force[:n_base])
    vals["speed"] = abs(float(np.polyfit(seg.time_s[:n_base], h[:n_base], 1)[0]))
    if not ac.in_contact(force - base(h), base.sigma):
        flags.append("no_contact")
    if pause is None:
        return vals, [*flags, "no_pause_segment"]
    p = curve.segments[pause]
    hp = p.channels[channel]
    fp = p.channels["vDeflection"] - base(hp)
    n_end = max(int(round(PAUSE_END_FRACTION * fp.size)), 1)
    vals.update(
        qs=float(np.mean(fp[-n_end:])),
        mean=float(np.mean(fp)),
        dh=float(np.mean(hp[-n_end:]) - np.mean(hp[:n_end])),
    )
    return vals, flags


def _approach_features(
    curve: ArchiveCurve,
    appr: int,
    channel: str,
    qs_indentation_m: float | None,
    law=None,
    indentation_limit_m: float | None = None,
):
    """The approach through the force-map featurisation (:func:`measured.featurise_curve`):
    contact point, indentation, and ``qs_force_N`` at ``qs_indentation_m`` — the same code
    for every measured file, so the quasi-static channel means the same everywhere."""
    from .measured import Curve, featurise_curve

    seg = curve.segments[appr]
    c = Curve(
        path=curve.path,
        index=curve.index,
        modality="force-distance",
        spring_constant=curve.spring_constant_N_per_m,
        position=curve.position_m,
        grid_index=curve.grid_index,
        time=seg.time_s,
        height=np.asarray(seg.channels[channel], dtype=float),
        force=np.asarray(seg.channels["vDeflection"], dtype=float),
        segment=np.zeros(seg.num_points, dtype=int),
    )
    return featurise_curve(c, qs_indentation_m, law, indentation_limit_m)


def operating_indentation_m(
    curve: ArchiveCurve, appr: int, segment: int, channel: str, contact_height_m: float
) -> float:
    """δ₀ of one modulation segment: its mean deflection-corrected indentation.

    δ₀ = (h_c − mean h) − mean(F − F_base(h))/k over the segment, with the approach's
    baseline (a line over its first :data:`brushmap.data.afm.measured.BASELINE_FRACTION`, as
    the Hertz fit uses) and ``h_c`` the Hertz fit's contact height (same coordinates).
    The creep of the pause and of the earlier segments is in it (MODEL.md §10).
    """
    a = curve.segments[appr]
    base = ac.baseline_from_approach(
        np.asarray(a.channels[channel], dtype=float),
        np.asarray(a.channels["vDeflection"], dtype=float),
        BASELINE_FRACTION,
    )
    seg = curve.segments[segment]
    h = np.asarray(seg.channels[channel], dtype=float)
    f = np.asarray(seg.channels["vDeflection"], dtype=float) - base(h)
    return float(contact_height_m - h.mean() - f.mean() / curve.spring_constant_N_per_m)


def _modulation_products(curves, appr, mods, freqs, channel, demod, approach, law, scene, ok):
    """Per frequency: δ₀, F*/δ* and (with a tip) E′, E″ (:mod:`.modulation_moduli`).

    Returns the variables (name → (values, units)) and the drag's attributes.
    """
    from .modulation_moduli import contact_stiffness_N_per_m, drag_from_scene, youngs_moduli_Pa

    n = len(curves)
    k = np.array([c.spring_constant_N_per_m for c in curves])
    h_c = np.array(
        [
            a.values.get("hertz_contact_height_m", a.values.get("contact_height_m", np.nan))
            for a in approach
        ],
        dtype=float,
    )
    fs = np.asarray(freqs, dtype=float)
    x = np.empty((n, fs.size), complex)
    x_se = np.empty((n, fs.size))
    d0 = np.full((n, fs.size), np.nan)
    for j, (kseg, f) in enumerate(zip(mods, freqs, strict=True)):
        for i, r in enumerate(demod[f]):
            x[i, j] = r["amplitude"] / r["excitation"] * np.exp(1j * r["phase"])
            x_se[i, j] = np.hypot(r["amplitude_se"], abs(x[i, j]) * r["excitation_se"])
            x_se[i, j] /= r["excitation"]
            if np.isfinite(h_c[i]):
                d0[i, j] = operating_indentation_m(curves[i], appr, kseg, channel, h_c[i])
    kc, kc_se = contact_stiffness_N_per_m(x, x_se, k[:, None])
    out: dict[str, tuple[np.ndarray, str]] = {}
    attrs: dict[str, object] = {}
    moduli = None
    if law is not None:
        b, source = drag_from_scene(scene)
        if b is None:
            use = np.asarray(ok) & np.isfinite(x).all(axis=1) & (x_se > 0).all(axis=1)
            if use.sum() >= 1 and fs.size >= 4:
                drag = fit_drag_coefficient(fs, x[use], x_se[use], float(np.median(k)))
                b = drag.drag_coefficient_N_s_per_m
                source = (
                    f"fitted over the map's {int(use.sum())} ok pixels "
                    f"(fit_drag_coefficient, se {drag.drag_coefficient_se_N_s_per_m:.2g} N s/m, "
                    f"chi2/dof {drag.chi2_per_dof:.2g})"
                )
        if b is not None:
            moduli = youngs_moduli_Pa(x, x_se, k[:, None], fs[None, :], b, law, d0)
            attrs.update(drag_N_s_per_m=float(b), drag_source=source)
        else:
            attrs["drag_source"] = "none: fewer than 4 frequencies or no ok pixel to fit b on"
    for j, f in enumerate(freqs):
        tag = frequency_tag(f)
        out[f"operating_indentation_{tag}_m"] = (d0[:, j], "m")
        out[f"contact_stiffness_{tag}_real_N_per_m"] = (kc[:, j].real, "N/m")
        out[f"contact_stiffness_{tag}_imag_N_per_m"] = (kc[:, j].imag, "N/m")
        out[f"contact_stiffness_{tag}_se_N_per_m"] = (kc_se[:, j], "N/m")
        if moduli is not None:
            out[f"storage_modulus_{tag}_Pa"] = (moduli[0][:, j], "Pa")
            out[f"loss_modulus_{tag}_Pa"] = (moduli[1][:, j], "Pa")
            out[f"storage_modulus_{tag}_se_Pa"] = (moduli[2][:, j], "Pa")
            out[f"loss_modulus_{tag}_se_Pa"] = (moduli[2][:, j], "Pa")
    return out, attrs


def _spectrum_columns(products: dict, freqs) -> dict[str, np.ndarray]:
    """SLS against the power law with a Newtonian term on each pixel's E′(f), E″(f)
    (:func:`brushmap.data.afm.spectrum_models.compare_spectra`, MODEL.md §12):
    ``spectrum_best_model`` and ``spectrum_bic_<model>``. Needs the moduli (a tip) and
    at least 4 frequencies (2 n_f data for 3 parameters); pixels without finite moduli
    get '' and NaN. Empty without them."""
    from .spectrum_models import compare_spectra

    tags = [frequency_tag(f) for f in freqs]
    if len(tags) < 4 or f"storage_modulus_{tags[0]}_Pa" not in products:
        return {}
    arr = {
        k: np.stack([products[f"{k}_modulus_{t}_{u}"][0] for t in tags], axis=1)
        for k, u in (("storage", "Pa"), ("loss", "Pa"))
    }
    se = np.stack([products[f"storage_modulus_{t}_se_Pa"][0] for t in tags], axis=1)
    n = se.shape[0]
    use = np.isfinite(arr["storage"]).all(1) & np.isfinite(arr["loss"]).all(1)
    use &= np.isfinite(se).all(1) & (se > 0).all(1)
    best = np.full(n, "", dtype=object)
    bic = {m: np.full(n, np.nan) for m in ("sls", "power_law")}
    chi = {m: np.full(n, np.nan) for m in ("sls", "power_law")}
    pl = {f"spectrum_{k}{e}": np.full(n, np.nan) for k in _PL_PARAMS for e in ("", "_se")}
    if use.any():
        cmp = compare_spectra(
            np.asarray(freqs, float), arr["storage"][use], arr["loss"][use], se[use], se[use]
        )
        best[use] = cmp.best
        for m, fit in cmp.fits.items():
            bic[m][use] = fit.bic
            chi[m][use] = fit.chi2_per_dof
        fit = cmp.fits["power_law"]
        for k in _PL_PARAMS:
            if k in fit.params:
                pl[f"spectrum_{k}"][use] = fit.params[k]
                pl[f"spectrum_{k}_se"][use] = fit.errors[k]
    return {
        "spectrum_best_model": best,
        **{f"spectrum_bic_{m}": v for m, v in bic.items()},
        **{f"spectrum_chi2_per_dof_{m}": v for m, v in chi.items()},
        **pl,
    }


#: The power law's parameters written per pixel by :func:`_spectrum_columns` (MODEL.md §12).
_PL_PARAMS = ("power_law_modulus_Pa", "power_law_exponent", "newtonian_viscosity_Pa_s")


def read_microrheology(
    path: Path | str, *, qs_indentation_m: float | None = None, scene=None
) -> tuple[xr.Dataset, MicrorheologyProtocol]:
    """Read a JPK microrheology file into a measured map and its protocol facts.

    Parameters
    ----------
    path : Path or str
        JPK archive with ``modulation`` segments (e.g. the shared 4x4 map).
    qs_indentation_m : float, optional
        Indentation at which ``qs_force_N`` is read on the approach.
    scene : Scene, optional
        Its ``[contact]`` tip gives the Hertz fit of each approach and the Young's moduli
        E′, E″ of each modulation (:mod:`brushmap.data.afm.modulation_moduli`), its lever the
        drag b (else b is fitted over the map), its ``[cell]`` the §11 indentation limit.
        Without one: the contact stiffness F*/δ* only (no tip, no moduli).

    Returns
    -------
    ds : xarray.Dataset
        Dims ``(y, x)`` (grid indices), as :func:`brushmap.data.afm.readers.read_measured_map`:
        channels ``qs_force_N`` and per frequency ``hf_amplitude_<f>Hz_m``,
        ``hf_phase_<f>Hz_rad``; per frequency ``excitation_amplitude_<f>Hz_m``,
        ``hf_amplitude_<f>Hz_se_m``, ``hf_phase_<f>Hz_se_rad``; ``pause_force_mean_N``,
        ``pause_height_change_m``, ``qc_flag``, ``spring_constant_N_per_m``,
        ``source_file``, ``curve_index``; coords ``x``, ``y``, ``x_m``, ``y_m``. Attrs
        ``kind = "measured"``, ``channels``, ``modulation_frequencies_Hz`` (ascending),
        ``excitation_channel``, ``drift_order``, and the references of the channels.
    protocol : MicrorheologyProtocol

    ``qs_force_N`` is read on the approach at ``qs_indentation_m`` by the force-map
    featurisation (never at the end of the pause: the pause of the shared file is at
    constant force, so its force is the feedback setpoint by construction, kept as the
    diagnostic ``pause_force_end_N``); without an indentation it is not defined
    (attribute ``undefined_channels``).

    Raises
    ------
    MeasuredFileError
        Naming the file, curve and key (see :mod:`brushmap.data.afm.jpk_archive`), or if the
        curves do not share one modulation protocol.
    """
    path = Path(path)
    curves = read_archive(path)
    appr, pause, mods, retract = _structure(curves)
    freqs = _frequencies(curves, mods)
    channel = _excitation_channel(curves, [appr, *([pause] if pause is not None else []), *mods])
    # single-threaded BLAS: the matrices are small; OpenBLAS threads made the demodulation
    # ~3x slower on a loaded 2-core machine (as brushmap.batch found for expm)
    with threadpool_limits(limits=1, user_api="blas"):
        demod = {
            f: _demodulate_segment(curves, k, f, channel) for k, f in zip(mods, freqs, strict=True)
        }
    pause_feats = [_pause_features(c, appr, pause, channel) for c in curves]
    pix, index_coords = _layout(curves, single_file=True)
    shape = (index_coords["y"].size, index_coords["x"].size)
    iy, ix = (np.asarray(v) for v in zip(*pix, strict=True))

    def grid(values, fill=np.nan, dtype=np.float64) -> np.ndarray:
        arr = np.full(shape, fill, dtype=dtype)
        arr[iy, ix] = values
        return arr

    def fvar(values, units: str, **attrs) -> xr.Variable:
        return xr.Variable(("y", "x"), grid(values), {"units": units, **attrs})

    from .measured import HERTZ_FIELDS, NO_TIP_REASON, hertz_attrs, tip_and_limit

    law, limit = tip_and_limit(scene)
    approach = [_approach_features(c, appr, channel, qs_indentation_m, law, limit) for c in curves]
    data_vars: dict[str, xr.Variable] = {}
    channels: list[str] = []
    if qs_indentation_m is not None:
        data_vars["qs_force_N"] = fvar([a.values["qs_force_N"] for a in approach], "N")
        channels.append("qs_force_N")
    for name in ("qs_indentation_m", "contact_height_m", "max_indentation_m"):
        data_vars[name] = fvar([a.values.get(name, np.nan) for a in approach], "m")
    data_vars["approach_end_force_N"] = fvar(
        [a.values.get("approach_end_force_N", np.nan) for a in approach], "N"
    )
    data_vars["pause_force_end_N"] = fvar(
        [v["qs"] for v, _ in pause_feats],
        "N",
        description="baseline-corrected force at the end of the pause",
    )
    for f in sorted(freqs):
        amp, ph = sweep_feature_names(f)
        amp_se, ph_se = se_names(f)
        rows = demod[f]
        data_vars[amp] = fvar([r["amplitude"] for r in rows], "m")
        data_vars[ph] = fvar([r["phase"] for r in rows], "rad")
        channels += [amp, ph]
    for f in sorted(freqs):
        amp_se, ph_se = se_names(f)
        rows = demod[f]
        data_vars[excitation_name(f)] = fvar([r["excitation"] for r in rows], "m")
        data_vars[amp_se] = fvar([r["amplitude_se"] for r in rows], "m")
        data_vars[ph_se] = fvar([r["phase_se"] for r in rows], "rad")
    if law is not None:
        for name, units in HERTZ_FIELDS.items():
            data_vars[name] = fvar([a.values.get(name, np.nan) for a in approach], units)
        data_vars["hertz_qc_flag"] = xr.Variable(
            ("y", "x"), grid([a.hertz_qc_flag for a in approach], "", object)
        )
    ok_pixels = [
        not a.flags and not fl and all(np.isfinite(demod[f][i]["amplitude"]) for f in freqs)
        for i, (a, (_, fl)) in enumerate(zip(approach, pause_feats, strict=True))
    ]
    products, drag_attrs = _modulation_products(
        curves, appr, mods, freqs, channel, demod, approach, law, scene, ok_pixels
    )
    for name, (values, units) in sorted(products.items()):
        data_vars[name] = fvar(values, units)
    spectrum = _spectrum_columns(products, freqs)
    for name, values in spectrum.items():
        if name == "spectrum_best_model":
            data_vars[name] = xr.Variable(("y", "x"), grid(list(values), "", object))
        else:
            data_vars[name] = fvar(values, lookup(name).unit)
    data_vars["pause_force_mean_N"] = fvar([v["mean"] for v, _ in pause_feats], "N")
    data_vars["pause_height_change_m"] = fvar([v["dh"] for v, _ in pause_feats], "m")
    flags = []
    for i, (_, fl) in enumerate(pause_feats):
        bad = [
            f
            for f in freqs
            if not np.isfinite([demod[f][i]["amplitude"], demod[f][i]["phase"]]).all()
        ]
        spiky = any(
            ac.has_spikes(np.asarray(sg.channels[name], dtype=float))
            for sg in curves[i].segments
            for name in ("vDeflection", channel)
            if name in sg.channels
        )
        fl = [
            *approach[i].flags,
            *fl,
            *(["fit_failed"] if bad else []),
            *(["spikes"] if spiky else []),
        ]
        flags.append(";".join(dict.fromkeys(fl)) or "ok")
    data_vars["qc_flag"] = xr.Variable(("y", "x"), grid(flags, "missing", object))
    data_vars["spring_constant_N_per_m"] = fvar([c.spring_constant_N_per_m for c in curves], "N/m")
    data_vars["source_file"] = xr.Variable(("y", "x"), grid([str(path)] * len(curves), "", object))
    data_vars["curve_index"] = xr.Variable(
        ("y", "x"), grid([c.index for c in curves], -1, np.int64)
    )
    coords = {
        "y": ("y", index_coords["y"]),
        "x": ("x", index_coords["x"]),
        "x_m": (("y", "x"), grid([c.position_m[0] for c in curves]), {"units": "m"}),
        "y_m": (("y", "x"), grid([c.position_m[1] for c in curves]), {"units": "m"}),
    }
    protocol = _protocol(path, curves, appr, pause, mods, retract, freqs, demod, pause_feats)
    pause_ref = (
        "undefined" if qs_indentation_m is None else f"approach, indentation {qs_indentation_m!r} m"
    )
    undefined = {}
    if qs_indentation_m is None:
        undefined["qs_force_N"] = (
            "no indentation to read it at (give scene=SCENE with [measured] qs_indentation_m, or "
            "qs_indentation_m=…); the end of the approach is the trigger setpoint and the "
            f"{protocol.pause_mode} pause holds "
            + ("that setpoint" if protocol.pause_mode == "constant-force" else "the height")
            + " (pause_force_end_N is kept as a diagnostic)"
        )
    attrs = {
        "kind": "measured",
        "channels": ",".join(channels),
        "source_files": str(path),
        "brushmap_version": _version(),
        "modulation_frequencies_Hz": np.asarray(sorted(freqs), dtype=np.float64),
        "excitation_channel": f"{channel} (height sensor; the piezo command "
        f"{COMMAND_CHANNEL!r} is not the realised motion)",
        "phase_convention": "deflection a sin(2 pi f t + phi) for excitation A sin(2 pi f t), "
        "phi in (-pi, pi]",
        "drift_order": DRIFT_ORDER,
        "qs_force_reference": pause_ref,
        "pause_mode": protocol.pause_mode,
        "undefined_channels": " | ".join(f"{k}: {v}" for k, v in undefined.items()),
        "contact_point_method": "Hertz (exponent 1.5) fit with free contact height",
        "contact_stiffness_convention": "F*/delta* = -k X/(1 + X), X = deflection/height "
        "(complex), F = k d, delta = z - d; no drag correction",
        **hertz_attrs(law, limit, scene),
        **drag_attrs,
    }
    if law is None:
        attrs["undefined_channels"] = " | ".join(
            filter(
                None,
                [
                    attrs["undefined_channels"],
                    "youngs_modulus_Pa, storage_modulus_*, loss_modulus_*: " + NO_TIP_REASON,
                ],
            )
        )
    return xr.Dataset(data_vars, coords=coords, attrs=attrs), protocol


def read_microrheology_map(
    path: Path | str, *, qs_indentation_m: float | None = None, scene=None
) -> xr.Dataset:
    """The measured map of :func:`read_microrheology` (without the protocol facts).

    With a scene, ``qs_indentation_m`` defaults to its ``[measured] qs_indentation_m``
    and the file is checked against it
    (:func:`brushmap.data.afm.measured.check_microrheology_scene`): the map recipe of
    :data:`RECIPE`.
    """
    if scene is not None and qs_indentation_m is None:
        qs_indentation_m = scene.measured.qs_indentation_m
    ds, protocol = read_microrheology(path, qs_indentation_m=qs_indentation_m, scene=scene)
    if scene is not None:
        check_microrheology_scene(Path(path), protocol, scene)
    return ds


def _has_segments_afmformats_cannot_read(path: Path) -> bool:
    # afmformats reads extend/retract/pause segments; anything else (modulation, or a
    # style nobody knows) goes to our archive reader, which names what it cannot read
    return path.is_file() and bool(segment_styles(path) - {"extend", "retract", "pause"})


#: The JPK archive with modulation segments (or any segment style afmformats does not
#: read): a map of its own, read alone.
RECIPE = ReaderRecipe(
    name="jpk-microrheology",
    description="microrheology file (modulation segments)",
    suffixes=JPK_SUFFIXES,
    modalities=("microrheology",),
    detect=_has_segments_afmformats_cannot_read,
    read_map=read_microrheology_map,
)


def _protocol(path, curves, appr, pause, mods, retract, freqs, demod, pause_feats):
    c0 = curves[0]
    ks = np.array([c.spring_constant_N_per_m for c in curves])
    sens = np.array([c.sensitivity_m_per_V for c in curves])
    if np.ptp(ks) > 1e-12 * ks.max() or np.ptp(sens) > 1e-12 * sens.max():
        raise MeasuredFileError(
            f"{path}: the curves record different spring constants or sensitivities "
            f"({ks.min():g}..{ks.max():g} N/m); a map needs one cantilever calibration"
        )
    k, s = float(ks[0]), float(sens[0])
    a = c0.segments[appr]
    trigger = a.setting("setpoint") * s * k if "setpoint" in a.settings else np.nan
    if pause is not None:
        p = c0.segments[pause]
        mode = _pause_mode(p)
        setpoint = p.setting("setpoint") * s * k if mode == "constant-force" else np.nan
        pause_dur = p.duration_s
    else:
        mode, setpoint, pause_dur = "none", np.nan, 0.0
    modulation = []
    for kseg, f in zip(mods, freqs, strict=True):
        seg = c0.segments[kseg]
        rows = demod[f]
        modulation.append(
            ModulationSegment(
                segment=kseg,
                frequency_Hz=f,
                duration_s=seg.duration_s,
                n_periods=int(rows[0]["n_periods"]),
                num_points=seg.num_points,
                sample_rate_Hz=seg.sample_rate_Hz,
                set_amplitude_m=seg.setting("amplitude"),
                command_amplitude_m=float(np.median([r["command_amplitude"] for r in rows])),
                excitation_amplitude_m=float(np.median([r["excitation"] for r in rows])),
                excitation_lag_rad=float(np.median([r["lag"] for r in rows])),
            )
        )
    return MicrorheologyProtocol(
        source_file=str(path),
        n_curves=len(curves),
        spring_constant_N_per_m=k,
        sensitivity_m_per_V=s,
        approach_segment=appr,
        approach_speed_nominal_m_per_s=_nominal_speed(a),
        approach_speed_measured_m_per_s=float(np.nanmedian([v["speed"] for v, _ in pause_feats])),
        trigger_force_N=float(trigger),
        pause_segment=pause,
        pause_duration_s=float(pause_dur),
        pause_mode=mode,
        pause_setpoint_N=float(setpoint),
        pause_height_change_m=float(np.nanmedian([v["dh"] for v, _ in pause_feats])),
        modulation=tuple(modulation),
        retract_speed_nominal_m_per_s=(
            _nominal_speed(c0.segments[retract]) if retract is not None else np.nan
        ),
    )


# --------------------------------------------------------------------------- drag
@dataclass(frozen=True)
class DragFit:
    """Hydrodynamic drag coefficient from a microrheology map (see the module docstring).

    Attributes
    ----------
    drag_coefficient_N_s_per_m : float
        ``c``, shared by all pixels.
    drag_coefficient_se_N_s_per_m : float
        Its standard error (Gauss-Newton, scaled by ``sqrt(chi2_per_dof)`` when > 1).
    chi2_per_dof : float
        Reduced chi-square of the fit with the given standard errors.
    frequencies_Hz : tuple of float
        Frequencies used.
    contact_stiffness_N_per_m, power_law_exponent, contact_viscosity_N_s_per_m : ndarray
        Per pixel ``K0`` (at 1 Hz), ``beta`` and ``mu`` of ``K(f)``.
    spring_constant_N_per_m : float
        ``k`` used.
    """

    drag_coefficient_N_s_per_m: float
    drag_coefficient_se_N_s_per_m: float
    chi2_per_dof: float
    frequencies_Hz: tuple[float, ...]
    contact_stiffness_N_per_m: np.ndarray
    power_law_exponent: np.ndarray
    contact_viscosity_N_s_per_m: np.ndarray
    spring_constant_N_per_m: float

    def free_lever_ratio(self, frequency_Hz: float | np.ndarray) -> np.ndarray:
        """Drag deflection per excitation amplitude of the free lever, ``c w / k``."""
        w = 2 * np.pi * np.asarray(frequency_Hz, dtype=float)
        return self.drag_coefficient_N_s_per_m * w / self.spring_constant_N_per_m


def drag_model_ratio(
    frequency_Hz: np.ndarray,
    spring_constant_N_per_m: float,
    contact_stiffness_N_per_m: np.ndarray,
    power_law_exponent: np.ndarray,
    contact_viscosity_N_s_per_m: np.ndarray,
    drag_coefficient_N_s_per_m: float,
) -> np.ndarray:
    """Model ratio ``X = Z_deflection / Z_height = -(K + i w c) / (k + K)``.

    ``K(f) = K0 (i f / 1 Hz)^beta + i w mu``; parameters broadcast against
    ``frequency_Hz`` (pixels on a leading axis, frequencies last).
    """
    f = np.asarray(frequency_Hz, dtype=float)
    w = 2 * np.pi * f
    k0 = np.asarray(contact_stiffness_N_per_m, dtype=float)[..., None]
    beta = np.asarray(power_law_exponent, dtype=float)[..., None]
    mu = np.asarray(contact_viscosity_N_s_per_m, dtype=float)[..., None]
    kc = k0 * (1j * f) ** beta + 1j * w * mu
    return -(kc + 1j * w * drag_coefficient_N_s_per_m) / (spring_constant_N_per_m + kc)


def fit_drag_coefficient(
    frequency_Hz: Sequence[float],
    ratio: np.ndarray,
    ratio_se: np.ndarray,
    spring_constant_N_per_m: float,
) -> DragFit:
    """Fit the drag coefficient shared by all pixels (and ``K0, beta, mu`` per pixel).

    Parameters
    ----------
    frequency_Hz : sequence of float, length F
        Modulation frequencies.
    ratio : complex ndarray, shape (P, F)
        ``Z_deflection / Z_height`` per pixel and frequency
        (``hf_amplitude / excitation_amplitude * exp(i hf_phase)``).
    ratio_se : ndarray, shape (P, F)
        Standard error of each quadrature of ``ratio`` (``hf_amplitude_se /
        excitation_amplitude``).
    spring_constant_N_per_m : float
        Cantilever spring constant.

    Returns
    -------
    DragFit

    Raises
    ------
    ValueError
        Bad shapes, non-finite input, or fewer than 4 frequencies (each pixel has three
        parameters of its own).
    """
    f = np.asarray(frequency_Hz, dtype=float)
    x = np.atleast_2d(np.asarray(ratio, dtype=complex))
    se = np.atleast_2d(np.asarray(ratio_se, dtype=float))
    k = float(spring_constant_N_per_m)
    if x.shape != se.shape or x.shape[-1] != f.size:
        raise ValueError(f"ratio {x.shape} and ratio_se {se.shape} must be (pixels, {f.size})")
    if f.size < 4:
        raise ValueError(f"at least 4 frequencies are needed, got {f.size}")
    if not (np.isfinite(x).all() and np.isfinite(se).all() and (se > 0).all() and k > 0):
        raise ValueError("ratio, ratio_se (> 0) and the spring constant (> 0) must be finite")
    n_pix = x.shape[0]
    c_scale, mu_scale = 1e-6, 1e-6
    # start: apparent stiffness -kX/(1+X) at the lowest frequency
    k_app = np.abs(-k * x[:, np.argmin(f)] / (1 + x[:, np.argmin(f)]))
    p0 = np.concatenate(
        [[1.0], np.column_stack([np.log(k_app), np.full(n_pix, 0.2), np.full(n_pix, 0.1)]).ravel()]
    )
    lo = np.concatenate([[0.0], np.tile([-np.inf, 0.0, 0.0], n_pix)])
    hi = np.concatenate([[np.inf], np.tile([np.inf, 1.0, np.inf], n_pix)])

    def unpack(p):
        q = p[1:].reshape(n_pix, 3)
        return p[0] * c_scale, np.exp(q[:, 0]), q[:, 1], q[:, 2] * mu_scale

    def resid(p):
        c, k0, beta, mu = unpack(p)
        r = (drag_model_ratio(f, k, k0, beta, mu, c) - x) / se
        return np.concatenate([r.real.ravel(), r.imag.ravel()])

    fit = least_squares(resid, p0, bounds=(lo, hi), x_scale="jac", xtol=1e-12, ftol=1e-12)
    dof = fit.fun.size - fit.x.size
    chi2 = float(fit.fun @ fit.fun) / dof if dof > 0 else np.nan
    jac = fit.jac
    try:
        cov = np.linalg.pinv(jac.T @ jac)
        se_c = float(np.sqrt(cov[0, 0]) * c_scale * np.sqrt(max(chi2, 1.0)))
    except np.linalg.LinAlgError:
        se_c = np.nan
    c, k0, beta, mu = unpack(fit.x)
    return DragFit(
        drag_coefficient_N_s_per_m=float(c),
        drag_coefficient_se_N_s_per_m=se_c,
        chi2_per_dof=chi2,
        frequencies_Hz=tuple(float(v) for v in f),
        contact_stiffness_N_per_m=k0,
        power_law_exponent=beta,
        contact_viscosity_N_s_per_m=mu,
        spring_constant_N_per_m=k,
    )


def ratio_from_map(
    ds: xr.Dataset, frequencies_Hz: Sequence[float] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """``(frequencies, ratio, ratio_se, k)`` of the ``ok`` pixels of a microrheology map."""
    freqs = np.asarray(
        ds.attrs["modulation_frequencies_Hz"] if frequencies_Hz is None else frequencies_Hz,
        dtype=float,
    ).ravel()
    ok = (ds["qc_flag"].values == "ok").ravel()
    cols, ses = [], []
    for f in freqs:
        amp, ph = sweep_feature_names(f)
        amp_se, _ = se_names(f)
        exc = ds[excitation_name(f)].values.ravel()[ok]
        cols.append(ds[amp].values.ravel()[ok] / exc * np.exp(1j * ds[ph].values.ravel()[ok]))
        ses.append(ds[amp_se].values.ravel()[ok] / exc)
    k = float(np.nanmedian(ds["spring_constant_N_per_m"].values))
    return freqs, np.column_stack(cols), np.column_stack(ses), k
