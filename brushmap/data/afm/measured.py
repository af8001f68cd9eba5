"""Measured maps: quasi-static features from real AFM files, read with ``afmformats``.

:func:`brushmap.data.afm.readers.read_measured_map` turns one or more AFM files (JPK
force maps, QI data, single force-distance curves, stress-relaxation and
creep-compliance curves - whatever ``afmformats.load_data`` reads, or a reader recipe
registered there gives as :class:`Curve`) with :func:`curves_map` into an
:class:`xarray.Dataset` on dims ``(y, x)`` holding the quasi-static channels of
MODEL.md section 6 that the recording can give.
The curve processing (baseline, contact point, Eq. 17 relaxation fit) is in
:mod:`brushmap.data.afm.afm_curves`, the relaxation-model comparison in
:mod:`brushmap.data.afm.relaxation_models`; their docstrings state the methods and
decisions.

Layout (decision)
-----------------
* One file whose curves all carry grid indices (force map, QI map): dims ``(y, x)``
  follow the grid. Only the grid rows and columns present in the file are kept (the
  ``x``/``y`` coordinates hold the instrument's grid indices, e.g. 0 and 9 for a
  2x2 map extracted from a 10x10 grid); grid cells without a curve get
  ``qc_flag = "missing"``.
* Anything else (single curves, several files, curves without grid indices): one row,
  ``y = 1`` and ``x`` = number of curves, in the order of the files and, within a
  file, of the curves.
* ``x_m``/``y_m`` (recorded stage position of each curve) are 2-D coordinates on
  ``(y, x)``; grids are not exactly regular, so they are not index coordinates.

Channels
--------
* ``qs_force_N``: baseline-corrected force where the deflection-corrected indentation
  first reaches the scene's ``[measured] qs_indentation_m`` (or ``qs_indentation_m``).
  **Never at the end of the approach** (Decision, MODEL.md §9): a triggered approach
  ends at the instrument's setpoint, the same force for every curve by construction,
  which carries no information about the cell. Without an indentation the channel is
  not defined: the map lists it in the attribute ``undefined_channels`` with the
  reason, and keeps the end-of-approach force as the diagnostic
  ``approach_end_force_N`` (and the largest indentation as ``max_indentation_m``)
  so the user can choose one. A curve that does not reach the indentation is flagged
  ``indentation_not_reached``.
* A curve whose contact point lies at the very start of the approach (no free
  baseline before contact, e.g. ``fmt-jpk-sr_cell1-0008``) keeps its channels, flagged
  ``contact_at_start``: its baseline, contact point and indentation are not measured
  but extrapolated.
* Stress-relaxation curves (constant-height hold): ``relax_force_initial_N``
  (``F(0+)`` of the hold), ``relax_force_final_N`` (``F(inf)``), ``relax_rate_per_s``
  (``beta``), from the Eq. 17-18 closed form; plus the diagnostics (not channels)
  ``relax_best_model`` (``sls``, ``two_stage_brush`` or ``two_relaxation_times``)
  and ``relax_bic_<model>`` (BIC of each model on the thinned curve; compare within
  a curve). Present only when a curve has such a hold. With a scene whose tip is a
  sphere, cone or pyramid the Lee–Radok/Ting contact models (``ting_sls``,
  ``ting_two_times``, ``ting_power_law``, ``ting_two_stage_brush``; MODEL.md §12) are
  compared too, and ``relax_best_model`` names a brush only where it beats them.
* Creep-compliance holds are at constant *force*: the force does not relax, so no
  relaxation channel is derived from them. Their creep gives the diagnostics
  ``creep_*`` (:mod:`brushmap.data.afm.creep`: indentation at the hold's start and end, the
  creep, its rate, and with a tip the compliance J(t) and its power-law exponent).
* With a tip in the scene (``[contact]`` sphere, cone or pyramid; not the column), the
  Hertz/Sneddon fit of every approach (:mod:`brushmap.data.afm.hertz_fit`):
  ``youngs_modulus_Pa`` and the rest of :data:`HERTZ_FIELDS`, and ``hertz_qc_flag``
  (``systematic_residuals``: the fit's own quality, kept apart from ``qc_flag`` because
  it does not invalidate the model-free channels). Without a tip they are not defined
  (``undefined_channels``).
* A curve that indents deeper than ``[cell] max_indentation_fraction (l_b + l_v)``
  (MODEL.md §11; the default cell's 2.08 um without a scene) is flagged
  ``indentation_exceeds_model``; the limit is the attribute ``indentation_limit_m``.
* Measured files hold no dithering, so no dynamic (``hf_*``, ``lf_*``) channel exists.

Tested on the real JPK samples in ``../shared/data/afm`` (force map, single curves,
stress relaxation, a bad-quality curve). QI maps and creep-compliance curves follow the
same code paths (afmformats gives them the same columns and segment numbering) but no
sample file of either was available. In the stress-relaxation sample the force rises
from the very start of the approach (contact within its first samples, ~20 um of
height travel), so its ``qs_indentation_m`` is large; this is the recording, not a
detection failure.

A curve that cannot be featurised keeps NaN features and says why in ``qc_flag``
(``"ok"`` or ``;``-joined reasons: ``no_contact``, ``too_few_points``,
``no_hold_segment``, ``fit_failed``, ``relax_models_failed``, ``indentation_not_reached``,
``contact_at_start``, ``indentation_exceeds_model``, ``spikes``, ``missing``).

``spikes``: a sample of the force or the height, in any segment, is an isolated outlier
(:func:`brushmap.data.afm.afm_curves.spike_scores` above
:data:`~brushmap.data.afm.afm_curves.SPIKE_SCORE_LIMIT`, or not finite) - corrupt data (a
flipped byte, a dropped digitiser word). Decision: the curve keeps its features (a spike
away from the contact and the indentation read does not move them) and the flag says
the curve should not be trusted; no sample is repaired. A file that cannot be
read, a curve without a usable spring constant, or a file that contradicts the scene it is
read with raises
:class:`brushmap.data.afm.errors.MeasuredFileError` naming the file, the curve and the key.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from brushmap._version import __version__
from brushmap.data.afm import afm_curves as ac
from brushmap.data.afm import creep as cr
from brushmap.data.afm import hertz_fit as hf
from brushmap.data.afm import relaxation_models as rm
from brushmap.data.afm.errors import MeasuredFileError
from brushmap.data.afm.recipe import ReaderRecipe

__all__ = ["RECIPE", "Curve", "curves_map", "featurise_curve", "load_curves"]

#: Segment numbers (afmformats convention) of (pre-approach, approach, hold) per modality.
_SEGMENTS: dict[str, tuple[int | None, int, int | None]] = {
    "force-distance": (None, 0, None),
    "stress-relaxation": (0, 1, 2),
    "creep-compliance": (None, 0, 1),
}
#: The modalities the featurisation knows (what a curve recipe may return).
MODALITIES = tuple(_SEGMENTS)
#: Contact within this share of the approach (or the baseline window) counts as "at the start".
CONTACT_AT_START_FRACTION = 0.05
#: Share of the approach (from its far end) used for the baseline without a pause segment.
BASELINE_FRACTION = 0.3
_HEIGHT_COLUMNS = ("height (measured)", "height (piezo)")
_FEATURE_UNITS = {
    "qs_force_N": "N",
    "relax_force_initial_N": "N",
    "relax_force_final_N": "N",
    "relax_rate_per_s": "1/s",
}
_RELAX = ("relax_force_initial_N", "relax_force_final_N", "relax_rate_per_s")
_DIAGNOSTICS = {f"relax_bic_{name}": "1" for name in rm.MODELS}
#: BICs of the Lee–Radok/Ting contact models, compared when the scene has a tip
_CONTACT_DIAGNOSTICS = {f"relax_bic_{name}": "1" for name in rm.CONTACT_MODELS}
_STRING_DIAGNOSTICS = ("relax_best_model",)
_PIXEL_META = {
    "qs_indentation_m": "m",
    "contact_height_m": "m",
    "max_indentation_m": "m",
    "approach_end_force_N": "N",
}
#: The Hertz/Sneddon fit of the approach (:mod:`brushmap.data.afm.hertz_fit`), with a tip.
HERTZ_FIELDS = {
    "youngs_modulus_Pa": "Pa",
    "youngs_modulus_se_Pa": "Pa",
    "hertz_contact_height_m": "m",
    "hertz_contact_height_se_m": "m",
    "hertz_fit_range_start_m": "m",
    "hertz_fit_range_end_m": "m",
    "hertz_r2": "1",
    "hertz_residual_rms_N": "N",
    "hertz_residual_systematic_N": "N",
    "hertz_residual_runs_z": "1",
    "hertz_residual_lag1": "1",
}


@dataclass(frozen=True)
class Curve:
    """One force curve as read from a file (SI units, afmformats segment numbers)."""

    path: Path
    index: int
    modality: str
    spring_constant: float
    position: tuple[float, float]
    grid_index: tuple[int, int] | None
    time: np.ndarray
    height: np.ndarray
    force: np.ndarray
    segment: np.ndarray


@dataclass
class CurveFeatures:
    """Features of one curve; NaN where not available, reasons in ``flags``."""

    values: dict[str, float | str] = field(default_factory=dict)
    flags: list[str] = field(default_factory=list)
    has_hold: bool = False
    #: what the features were read from, for plots of the curve and its fits (report):
    #: ``indentation_m``/``force_N`` from the contact point on, ``hertz_amplitude`` of the
    #: contact fit F = A δ^1.5, the hold's ``hold_time_s``/``hold_force_N`` and
    #: ``decay`` (F(0+), F(∞), β), the relaxation models' ``comparison``; with a tip,
    #: ``hertz`` (the :class:`brushmap.data.afm.hertz_fit.HertzFit`); a creep hold's ``creep``.
    trace: dict = field(default_factory=dict)
    #: the Hertz fit's own quality (``hertz_qc_flag``): ``systematic_residuals``
    hertz_flags: list[str] = field(default_factory=list)
    has_creep: bool = False

    @property
    def hertz_qc_flag(self) -> str:
        """``"ok"`` or the ``;``-joined reasons of the Hertz fit ("" without a fit)."""
        if "hertz" not in self.trace:  # no fit tried (no tip, or no contact)
            return ""
        return ";".join(dict.fromkeys(self.hertz_flags)) or "ok"

    @property
    def qc_flag(self) -> str:
        """``"ok"`` or the ``;``-joined reasons."""
        return ";".join(dict.fromkeys(self.flags)) or "ok"


def _meta(metadata, key: str, default=None):
    """Metadata value, ``default`` if absent or None."""
    value = metadata.get(key)
    return default if value is None else value


def _read_curve(path: Path, data) -> Curve:
    """Copy the columns the featurisation needs out of an afmformats data object."""
    columns = list(data.columns)
    height_col = next((c for c in _HEIGHT_COLUMNS if c in columns), None)
    missing = [c for c in ("force", "time", "segment") if c not in columns]
    if height_col is None:
        missing.append(" or ".join(_HEIGHT_COLUMNS))
    if missing:
        raise MeasuredFileError(
            f"{path}: curve {data.enum} lacks the column(s) {', '.join(missing)} "
            f"(has {', '.join(columns)})"
        )
    meta = data.metadata
    gx, gy = _meta(meta, "grid index x"), _meta(meta, "grid index y")
    k = float(_meta(meta, "spring constant", np.nan))
    if not (np.isfinite(k) and k > 0):
        raise MeasuredFileError(
            f"{path}: curve {data.enum}: key 'spring constant' = {k!r}; expected a positive "
            "spring constant in N/m (deflection cannot be converted to force without it)"
        )
    return Curve(
        path=path,
        index=int(data.enum),
        modality=str(data.modality),
        spring_constant=k,
        position=(
            float(_meta(meta, "position x", np.nan)),
            float(_meta(meta, "position y", np.nan)),
        ),
        grid_index=None if gx is None or gy is None else (int(gx), int(gy)),
        time=np.asarray(data["time"], dtype=float),
        height=np.asarray(data[height_col], dtype=float),
        force=np.asarray(data["force"], dtype=float),
        segment=np.asarray(data["segment"], dtype=int),
    )


def load_curves(path: Path) -> list[Curve]:
    """Read all force curves of one file with ``afmformats.load_data``.

    Parameters
    ----------
    path : Path
        AFM file in any format ``afmformats`` reads.

    Returns
    -------
    list of Curve
        In file order.

    Raises
    ------
    MeasuredFileError
        If the file is missing, unreadable, empty, of an unsupported modality or lacks
        the force, time, segment or height columns.
    """
    import afmformats
    import afmformats.errors

    path = Path(path)
    if not path.is_file():
        raise MeasuredFileError(f"{path}: no such file")
    from ..output.io import library_output

    try:
        with library_output(str(path)):  # afmformats logs a traceback per refused file
            data = afmformats.load_data(path)
        curves = [_read_curve(path, d) for d in data]
    except MeasuredFileError:
        raise
    # afmformats raises many types for broken files; its own errors derive from
    # BaseException, not Exception (MissingMetaDataError not even from AFMFileFormatError)
    except (
        Exception,
        afmformats.errors.AFMFileFormatError,
        afmformats.errors.MissingMetaDataError,
    ) as exc:
        raise MeasuredFileError(
            f"{path}: cannot be read as an AFM file by afmformats ({type(exc).__name__}: {exc})"
        ) from exc
    if not curves:
        raise MeasuredFileError(f"{path}: holds no force curve")
    unsupported = sorted({c.modality for c in curves} - set(_SEGMENTS))
    if unsupported:
        raise MeasuredFileError(
            f"{path}: unsupported modality {', '.join(unsupported)} "
            f"(supported: {', '.join(_SEGMENTS)})"
        )
    return curves


def _nan_features(with_hold: bool) -> dict[str, float | str]:
    names = ["qs_force_N", *_PIXEL_META]
    if with_hold:
        names += [*_RELAX, *_DIAGNOSTICS, *_CONTACT_DIAGNOSTICS]
    out: dict[str, float | str] = dict.fromkeys(names, np.nan)
    if with_hold:
        out.update(dict.fromkeys(_STRING_DIAGNOSTICS, ""))
    return out


def featurise_curve(
    curve: Curve,
    qs_indentation_m: float | None = None,
    law=None,
    indentation_limit_m: float | None = None,
) -> CurveFeatures:
    """Quasi-static features of one curve (MODEL.md section 6; Eqs. 17-18 for holds).

    Parameters
    ----------
    curve : Curve
        As returned by :func:`load_curves`.
    qs_indentation_m : float, optional
        Indentation [m] at which ``qs_force_N`` is taken; ``None``: the channel is not
        defined (never the end-of-approach force, see the module docstring).
    law : ContactLaw, optional
        The tip's elastic law (:func:`brushmap.data.afm.hertz_fit.tip_law`): adds the
        Hertz/Sneddon fit of the approach (``youngs_modulus_Pa`` ...) and the creep
        compliance of a constant-force hold; ``None`` (no tip, or the column): neither.
    indentation_limit_m : float, optional
        ``max_indentation_fraction (l_b + l_v)`` (MODEL.md §11): a curve whose largest
        indentation (approach, and the creep of a constant-force hold) exceeds it is
        flagged ``indentation_exceeds_model``.

    Returns
    -------
    CurveFeatures
        Feature values (NaN where not available) and QC flags.
    """
    i_prep, i_appr, i_hold = _SEGMENTS[curve.modality]
    relaxation = curve.modality == "stress-relaxation"
    creep = curve.modality == "creep-compliance"
    out = CurveFeatures(values=_nan_features(relaxation), has_hold=relaxation, has_creep=creep)
    if law is not None:
        out.values.update(dict.fromkeys(HERTZ_FIELDS, np.nan))
    if creep:
        out.values.update(dict.fromkeys(cr.CREEP_FIELDS, np.nan))
    if ac.has_spikes(curve.force, curve.segment) or ac.has_spikes(curve.height, curve.segment):
        out.flags.append("spikes")  # corrupt samples; the features are kept, flagged
    appr = curve.segment == i_appr
    if appr.sum() < ac.MIN_POINTS:
        out.flags.append("too_few_points")
        return out
    h, f = curve.height[appr], curve.force[appr]
    prep = curve.segment == i_prep if i_prep is not None else np.zeros_like(appr)
    if prep.sum() >= ac.MIN_POINTS:
        base, i_fit = ac.baseline_from_pause(curve.force[prep]), 0
    else:
        base = ac.baseline_from_approach(h, f, BASELINE_FRACTION)
        i_fit = int(round(BASELINE_FRACTION * h.size))
    fc = f - base(h)
    if not ac.in_contact(fc, base.sigma):
        out.flags.append("no_contact")
        return out
    ic = ac.contact_point_index(h, fc, curve.spring_constant, i_fit)
    if appr.sum() - ic < 3:
        out.flags.append("too_few_points")
        return out
    if ic <= max(i_fit, int(CONTACT_AT_START_FRACTION * h.size)) and ac.contact_at_start(h, f):
        # the contact point lies in the baseline window (or the first few % of the
        # approach) and the force rises from the first samples: no free part of the
        # approach was recorded before contact. Both are required: a free approach that
        # drifts (the microrheology map's, 25-140 pN before contact) is not a contact.
        out.flags.append("contact_at_start")
    delta = ac.indentation(h, fc, ic, curve.spring_constant)
    d_in, f_in = delta[ic:], fc[ic:]
    d15 = np.clip(d_in, 0.0, None) ** 1.5
    out.trace.update(
        indentation_m=d_in,
        force_N=f_in,
        hertz_amplitude=float(d15 @ f_in / (d15 @ d15)) if d15 @ d15 > 0 else np.nan,
    )
    out.values["contact_height_m"] = float(h[ic])
    out.values["max_indentation_m"] = float(np.max(delta[ic:]))
    out.values["approach_end_force_N"] = float(fc[-1])
    if qs_indentation_m is not None:
        out.values["qs_force_N"] = ac.force_at_indentation(delta[ic:], fc[ic:], qs_indentation_m)
        out.values["qs_indentation_m"] = float(qs_indentation_m)
        if not np.isfinite(out.values["qs_force_N"]):
            out.flags.append("indentation_not_reached")
    if law is not None:
        _featurise_hertz(h, fc, curve.spring_constant, law, i_fit, out)
    if relaxation:
        _featurise_hold(curve, i_hold, base, ic, out, law)
    if creep:
        _featurise_creep(curve, i_appr, i_hold, base, law, out)
    if indentation_limit_m is not None:
        deepest = max(
            out.values["max_indentation_m"],
            out.values.get("creep_indentation_final_m", np.nan),
            key=lambda v: v if np.isfinite(v) else -np.inf,
        )
        if deepest > indentation_limit_m:
            out.flags.append("indentation_exceeds_model")
    return out


def _featurise_hertz(h, fc, k: float, law, i_fit: int, out: CurveFeatures) -> None:
    """The tip law's fit of the approach (:func:`brushmap.data.afm.hertz_fit.fit_approach`)."""
    try:
        fit = hf.fit_approach(h, fc, k, law, i_fit)
    except ValueError:
        fit = None
    if fit is None or not (
        np.isfinite(fit.youngs_modulus_Pa) and fit.youngs_modulus_Pa > 0 and fit.n_contact >= 3
    ):
        # no contact part to fit (E = 0 or < 3 samples past h_c): NaN and a flag, never E = 0
        out.trace["hertz"] = None
        out.hertz_flags.append("fit_failed")
        return
    out.trace["hertz"] = fit
    out.values.update(
        youngs_modulus_Pa=fit.youngs_modulus_Pa,
        youngs_modulus_se_Pa=fit.youngs_modulus_se_Pa,
        hertz_contact_height_m=fit.contact_height_m,
        hertz_contact_height_se_m=fit.contact_height_se_m,
        hertz_fit_range_start_m=fit.fit_range_start_m,
        hertz_fit_range_end_m=fit.fit_range_end_m,
        hertz_r2=fit.r2,
        hertz_residual_rms_N=fit.residual_rms_N,
        hertz_residual_systematic_N=fit.systematic_N,
        hertz_residual_runs_z=fit.runs_z,
        hertz_residual_lag1=fit.lag1,
    )
    if fit.systematic:
        out.hertz_flags.append("systematic_residuals")
    if law.shape == "sphere" and fit.fit_range_end_m > law.area_coeff / np.pi:
        # Hertz's sphere is a paraboloid: valid for δ ≪ R; past δ = R (a 1 nm "sphere"
        # pressed 1 µm deep gave 1.5 MPa) the modulus is not a sphere's
        out.hertz_flags.append("indentation_exceeds_tip_radius")


def _featurise_creep(curve: Curve, i_appr: int, i_hold, base, law, out: CurveFeatures) -> None:
    """Creep features of the constant-force hold (:func:`brushmap.data.afm.creep.creep_features`).

    The contact height and time are the Hertz fit's with a tip, else the contact point's.
    """
    hold = curve.segment == i_hold
    if hold.sum() < ac.MIN_POINTS:
        out.flags.append("no_hold_segment" if hold.sum() == 0 else "too_few_points")
        return
    appr = curve.segment == i_appr
    ha, ta = curve.height[appr], curve.time[appr]
    fit = out.trace.get("hertz")
    h_c = fit.contact_height_m if fit is not None else out.values["contact_height_m"]
    law = law if fit is not None else None  # no compliance without a fitted contact
    t_c = float(np.interp(-h_c, -ha, ta))  # height decreases along the approach
    hh = curve.height[hold]
    feats = cr.creep_features(
        curve.time[hold], hh, curve.force[hold] - base(hh), curve.spring_constant, h_c, t_c, law
    )
    out.trace["creep"] = feats
    out.values.update(feats.values)
    if not feats.ok:
        out.flags.append("fit_failed")


def _featurise_or_flag(
    curve: Curve, qs_indentation_m: float | None, law=None, indentation_limit_m=None
) -> CurveFeatures:
    """:func:`featurise_curve`, with a library failure inside a fit (LAPACK's "SVD did not
    converge", scipy's ValueError on non-finite data, a FloatingPointError) turned into
    the curve's ``fit_failed`` flag and NaN features; what failed is kept in the run log
    (``library_messages``) with the file and curve (issue 23)."""
    from ..output.io import LIBRARY_MESSAGES

    try:
        return featurise_curve(curve, qs_indentation_m, law, indentation_limit_m)
    except MeasuredFileError:  # the file's own fault, named by its message: not a fit's
        raise
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        LIBRARY_MESSAGES.append(
            f"{curve.path}: curve {curve.index}: featurisation failed "
            f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        )
        relaxation = curve.modality == "stress-relaxation"
        out = CurveFeatures(
            values=_nan_features(relaxation),
            has_hold=relaxation,
            has_creep=curve.modality == "creep-compliance",
        )
        out.flags.append("fit_failed")
        return out


def relaxation_history(
    curve: Curve,
    i_hold: int,
    base: ac.Baseline,
    ic: int,
    scored: str = "all",
    law=None,
) -> rm.LoadingHistory:
    """Loading history of a relaxation curve from its contact sample ``ic`` on.

    Approach from ``ic`` (index into the approach) and hold: time, height travel past
    the contact ``h[ic] - h``, baseline-corrected force, the curve's spring constant.

    Parameters
    ----------
    curve : Curve
        A stress-relaxation curve.
    i_hold : int
        Segment number of the hold.
    base : Baseline
        Force baseline.
    ic : int
        Contact index into the approach.
    scored : {"all", "hold"}
        Samples that enter the likelihood (the model is driven by the whole history).
    law : ContactLaw, optional
        The scene's tip (sphere, cone, pyramid): the history then carries it, and the
        comparison adds the Lee–Radok/Ting contact models (``ting_*``, MODEL.md §12).

    Raises
    ------
    ValueError
        From :func:`brushmap.data.afm.relaxation_models.loading_history` (e.g. no spring
        constant) or for an unknown ``scored``.
    """
    if scored not in ("all", "hold"):
        raise ValueError(f"scored = {scored!r}; expected 'all' or 'hold'")
    appr = np.flatnonzero(curve.segment == _SEGMENTS[curve.modality][1])[ic:]
    hold = np.flatnonzero(curve.segment == i_hold)
    sel = np.r_[appr, hold]
    mask = None if scored == "all" else np.r_[np.zeros(appr.size, bool), np.ones(hold.size, bool)]
    return rm.loading_history(
        curve.time[sel],
        curve.height[appr[0]] - curve.height[sel],
        curve.force[sel] - base(curve.height[sel]),
        curve.spring_constant,
        scored=mask,
        contact=law,
    )


def _featurise_hold(
    curve: Curve, i_hold: int, base: ac.Baseline, ic: int, out: CurveFeatures, law=None
) -> None:
    """Eq. 17 fit of the hold and the relaxation-model comparison; fills ``out``.

    The Eq. 17-18 closed form gives ``relax_force_initial_N``, ``relax_force_final_N``
    and ``relax_rate_per_s`` from the hold alone. The models of
    :mod:`brushmap.data.afm.relaxation_models` are fitted to the loading history from the
    contact sample ``ic`` over the approach and the hold (height travel past the
    contact, baseline-corrected force, the curve's spring constant) and compared by
    the BIC of the thinned curve: ``relax_best_model`` and ``relax_bic_<model>``.
    A comparison that cannot be made (no spring constant, too few samples, a fit that
    does not converge) leaves them empty / NaN and flags ``relax_models_failed``.
    With the scene's tip (``law``) the Ting contact models enter the comparison, so a
    brush is named only where it beats every model without one, the growing contact's
    included (issue 20 §4).
    """
    hold = curve.segment == i_hold
    if hold.sum() == 0:
        out.flags.append("no_hold_segment")
        return
    if hold.sum() < ac.MIN_POINTS:
        out.flags.append("too_few_points")
        return
    th, hh = curve.time[hold], curve.height[hold]
    fh = curve.force[hold] - base(hh)
    fit = ac.fit_exponential_decay(th - th[0], fh)
    out.trace.update(hold_time_s=th - th[0], hold_force_N=fh)
    if fit.ok:
        out.trace["decay"] = (fit.force_initial, fit.force_final, fit.rate)
        out.values.update(
            relax_force_initial_N=fit.force_initial,
            relax_force_final_N=fit.force_final,
            relax_rate_per_s=fit.rate,
        )
    else:
        out.flags.append("fit_failed")
    try:
        history = relaxation_history(curve, i_hold, base, ic, law=law)
        out.trace["history"] = history
        comparison = rm.compare_models(history)
    except (ValueError, ArithmeticError):
        out.flags.append("relax_models_failed")
        return
    out.trace["comparison"] = comparison
    out.values["relax_best_model"] = comparison.best
    for name, model_fit in comparison.fits.items():
        out.values[f"relax_bic_{name}"] = model_fit.bic


def _layout(curves: list[Curve], single_file: bool) -> tuple[list[tuple[int, int]], dict]:
    """Pixel ``(iy, ix)`` of every curve and the ``x``/``y`` index coordinates."""
    grid = [c.grid_index for c in curves]
    if single_file and len(curves) > 1 and all(g is not None for g in grid):
        xs = sorted({g[0] for g in grid})
        ys = sorted({g[1] for g in grid})
        pix = [(ys.index(g[1]), xs.index(g[0])) for g in grid]
        if len(set(pix)) != len(pix):
            raise MeasuredFileError(f"{curves[0].path}: several curves share a grid position")
        return pix, {"y": np.asarray(ys, dtype=np.int64), "x": np.asarray(xs, dtype=np.int64)}
    pix = [(0, i) for i in range(len(curves))]
    return pix, {"y": np.zeros(1, np.int64), "x": np.arange(len(curves), dtype=np.int64)}


def _version() -> str:
    return __version__


def check_scene_matches(curves: list[Curve], scene) -> None:
    """Refuse a scene that contradicts the file it is read with (MODEL.md §9).

    Checked where both say something: the spring constant (``[cantilever]
    spring_constant_N_per_m``, 1 %), and for a segmented scene the kind of pause
    (a constant-height pause needs stress-relaxation curves, a constant-force pause
    creep curves, no pause force-distance curves).

    Raises
    ------
    MeasuredFileError
        Naming the file, the curve and the scene key.
    """
    k_scene = scene.cantilever.spring_constant_N_per_m
    pauses = [sg for sg in scene.protocol.segments if sg.type == "pause"]
    want = (
        None
        if scene.protocol.kind != "segmented"
        else {
            (): "force-distance",
            ("constant-height",): "stress-relaxation",
            ("constant-force",): "creep-compliance",
        }.get(tuple(sg.mode for sg in pauses[:1]))
    )
    for c in curves:
        if k_scene is not None and abs(c.spring_constant / k_scene - 1) > 0.01:
            raise MeasuredFileError(
                f"{c.path}: curve {c.index}: spring constant {c.spring_constant:.6g} N/m "
                f"contradicts the scene's [cantilever.spring_constant_N_per_m] = {k_scene:.6g}"
            )
        if want is not None and c.modality != want:
            raise MeasuredFileError(
                f"{c.path}: curve {c.index}: a {c.modality} curve contradicts the scene's "
                f"[protocol.segment] (its pause makes it a {want} protocol)"
            )


def check_microrheology_scene(path: Path, protocol, scene) -> None:
    """Refuse a scene whose modulation segments or spring constant contradict the file."""
    k_scene = scene.cantilever.spring_constant_N_per_m
    k = protocol.spring_constant_N_per_m
    if k_scene is not None and abs(k / k_scene - 1) > 0.01:
        raise MeasuredFileError(
            f"{path}: curve 0: spring constant {k:.6g} N/m contradicts the scene's "
            f"[cantilever.spring_constant_N_per_m] = {k_scene:.6g}"
        )
    if scene.protocol.kind != "segmented":
        return
    want = [m.frequency_Hz for m in scene.protocol.modulations]
    have = list(protocol.frequencies_Hz)
    if [round(f, 9) for f in want] != [round(f, 9) for f in have]:
        raise MeasuredFileError(
            f"{path}: curve 0: modulation frequencies {have} Hz contradict the scene's "
            f"[protocol.segment] frequency_Hz {want}"
        )


def _steric_vars(curves, scene, grid, data_vars) -> list[str]:
    """The steric brush fit of every approach (MODEL.md §13, :mod:`.brush_fit`) as map
    variables; returns the channel names it adds."""
    from ...fields import lookup
    from .brush_fit import BRUSH_CHANNELS, BRUSH_DIAGNOSTICS, featurise_measured_curves

    try:
        fit = featurise_measured_curves(curves, scene)
    except ValueError as exc:
        raise MeasuredFileError(f"{curves[0].path}: {exc}") from None
    for name in (*BRUSH_CHANNELS, *BRUSH_DIAGNOSTICS):
        data_vars[name] = xr.Variable(
            ("y", "x"), grid(fit.values[name], np.nan, np.float64), {"units": lookup(name).unit}
        )
    data_vars["steric_flag"] = xr.Variable(("y", "x"), grid(fit.flags, "missing", object))
    return list(BRUSH_CHANNELS)


def curves_map(
    curves: list[Curve],
    paths: Sequence[Path],
    *,
    qs_indentation_m: float | None = None,
    scene=None,
    rate_curves: bool = False,
) -> xr.Dataset:
    """Featurise every curve into a measured map (the shared part of every curve recipe).

    :func:`brushmap.data.afm.readers.read_measured_map` reads the files with their
    recipes and calls this with all their curves, in file order; its docstring states
    the parameters and the map. ``paths`` are the files read (the layout: one file of
    grid curves is a grid). ``rate_curves`` reads the files with nanite (afmformats
    formats).
    """
    if scene is not None:
        check_scene_matches(curves, scene)
        if qs_indentation_m is None:
            qs_indentation_m = scene.measured.qs_indentation_m
    law, limit = tip_and_limit(scene)
    from ..output.io import library_output

    # numpy/scipy warnings and LAPACK lines of the fits go to the run log (issue 23)
    with library_output(f"{paths[0]}{' ...' if len(paths) > 1 else ''}", fd=True):
        feats = [_featurise_or_flag(c, qs_indentation_m, law, limit) for c in curves]
    has_creep = any(f.has_creep for f in feats)
    has_hold = any(f.has_hold for f in feats)
    for f in feats:
        if has_hold and not f.has_hold:
            f.flags.append("no_hold_segment")
    pix, index_coords = _layout(curves, single_file=len(paths) == 1)
    shape = (index_coords["y"].size, index_coords["x"].size)
    iy, ix = (np.asarray(v) for v in zip(*pix, strict=True))

    def grid(values, fill, dtype) -> np.ndarray:
        arr = np.full(shape, fill, dtype=dtype)
        arr[iy, ix] = values
        return arr

    features = [
        *(["qs_force_N"] if qs_indentation_m is not None else []),
        *(_RELAX if has_hold else ()),
    ]
    undefined = {}
    if qs_indentation_m is None:
        ends = np.asarray([f.values.get("approach_end_force_N", np.nan) for f in feats])
        ok = np.isfinite(ends)
        # say only what is known: no "nan N", no "every curve" of one curve (issue 23)
        if not ok.any():
            here = "; no curve here reached it"
        elif ok.sum() == 1:
            here = f" ({ends[ok][0]:.3g} N here)"
        else:
            here = f" ({np.median(ends[ok]):.3g} N here), the same for every curve by construction"
        undefined["qs_force_N"] = (
            "no indentation to read it at (give scene=SCENE with [measured] qs_indentation_m, or "
            f"qs_indentation_m=…); the end-of-approach force is the trigger setpoint{here}, "
            "kept as approach_end_force_N"
        )
    if not has_hold:
        undefined["relax_*"] = "no constant-height hold in these curves"
    if not has_creep:
        undefined["creep_*"] = "no constant-force hold in these curves"
    if law is None:
        undefined["youngs_modulus_Pa"] = NO_TIP_REASON
    undefined["hf_*"] = "no modulation segments in these curves"
    float_vars = {**{n: _FEATURE_UNITS[n] for n in features}, **(_DIAGNOSTICS if has_hold else {})}
    if has_hold and law is not None:
        float_vars.update(_CONTACT_DIAGNOSTICS)
    float_vars.update(_PIXEL_META)
    if law is not None:
        float_vars.update(HERTZ_FIELDS)
    if has_creep:
        float_vars.update(
            {n: u for n, u in cr.CREEP_FIELDS.items() if law is not None or "compliance" not in n}
        )
        if law is None:
            float_vars.pop("creep_power_law_exponent")
    data_vars: dict[str, xr.Variable] = {}
    for name, units in float_vars.items():
        vals = [f.values.get(name, np.nan) for f in feats]
        data_vars[name] = xr.Variable(("y", "x"), grid(vals, np.nan, np.float64), {"units": units})
    if rate_curves:
        ratings = {p: ac.curve_ratings(p) for p in dict.fromkeys(c.path for c in curves)}
        vals = [ratings[c.path].get(c.index, np.nan) for c in curves]
        data_vars["curve_rating"] = xr.Variable(
            ("y", "x"), grid(vals, np.nan, np.float64), {"units": "1"}
        )
    for name in _STRING_DIAGNOSTICS if has_hold else ():
        vals = [f.values.get(name, "") for f in feats]
        data_vars[name] = xr.Variable(("y", "x"), grid(vals, "", object))
    data_vars["qc_flag"] = xr.Variable(
        ("y", "x"), grid([f.qc_flag for f in feats], "missing", object)
    )
    if law is not None:
        data_vars["hertz_qc_flag"] = xr.Variable(
            ("y", "x"), grid([f.hertz_qc_flag for f in feats], "", object)
        )
    data_vars["spring_constant_N_per_m"] = xr.Variable(
        ("y", "x"), grid([c.spring_constant for c in curves], np.nan, np.float64), {"units": "N/m"}
    )
    data_vars["source_file"] = xr.Variable(
        ("y", "x"), grid([str(c.path) for c in curves], "", object)
    )
    data_vars["curve_index"] = xr.Variable(
        ("y", "x"), grid([c.index for c in curves], -1, np.int64)
    )
    coords = {
        "y": ("y", index_coords["y"]),
        "x": ("x", index_coords["x"]),
        "x_m": (
            ("y", "x"),
            grid([c.position[0] for c in curves], np.nan, np.float64),
            {"units": "m"},
        ),
        "y_m": (
            ("y", "x"),
            grid([c.position[1] for c in curves], np.nan, np.float64),
            {"units": "m"},
        ),
    }
    if scene is not None and scene.measured.brush_model == "steric":
        features += _steric_vars(curves, scene, grid, data_vars)
    qs_ref = "undefined" if qs_indentation_m is None else f"indentation {qs_indentation_m!r} m"
    attrs = {
        "kind": "measured",
        "channels": ",".join(features),
        "source_files": ",".join(str(p) for p in paths),
        "brushmap_version": _version(),
        "qs_force_reference": qs_ref,
        "contact_point_method": "Hertz (exponent 1.5) fit with free contact height",
        "undefined_channels": " | ".join(f"{k}: {v}" for k, v in undefined.items()),
        **hertz_attrs(law, limit, scene),
    }
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


#: Why the products that need a tip are missing.
NO_TIP_REASON = (
    "no tip geometry (give scene=SCENE with [contact] shape = sphere, cone or pyramid and its "
    "radius_m / half_angle_deg; the column contact has no Young's modulus)"
)


def tip_and_limit(scene) -> tuple:
    """The tip law of ``scene`` (None: no scene or a column) and the §11 indentation limit.

    Without a scene the limit is that of the default cell (:class:`brushmap.scene.CellDefaults`:
    l_b + l_v = 10.4 um, fraction 0.2, 2.08 um): the cell the model assumes unless told.
    """
    from brushmap.scene import CellDefaults

    law = hf.tip_law(scene.contact) if scene is not None else None
    limit = hf.indentation_limit_m(scene.cell if scene is not None else CellDefaults())
    return law, limit


def hertz_attrs(law, limit: float, scene=None) -> dict:
    """Map attributes that say which tip law the Young's modulus used, and the §11 limit."""
    out = {"indentation_limit_m": float(limit)}
    if law is not None:
        out["hertz_tip"] = hf.tip_description(scene.contact) if scene is not None else law.shape
        out["hertz_model"] = (
            f"{law.shape}: F = {law.prefactor:.6g} E delta^{law.exponent:g} (MODEL.md 10), "
            "delta = (h_c - h) - F/k, free contact height, fit from the end of the baseline "
            "window to the end of the approach"
        )
    return out


#: The afmformats reader: every file the other recipes do not take (tried last, so an
#: unknown format gets afmformats' refusal, naming the file).
RECIPE = ReaderRecipe(
    name="afmformats",
    description="force-curve file read by afmformats",
    suffixes=(),
    modalities=MODALITIES,
    load_curves=load_curves,
)
