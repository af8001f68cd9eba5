"""The field registry: name, unit, range and meaning of every parameter and channel.

This is the one table of every column of a table and variable of a map
(ARCHITECTURE.md: "everything may read `scene` and the field registry beneath it").
It sits on the ground floor: it imports nothing of brushmap, and the scene parser
(:mod:`brushmap.scene`: ``[cell]`` ranges, population parameters), table and map
validation (:mod:`brushmap.data.output.schema`), the posterior files' metadata
(:mod:`brushmap.inference`) and the classifier's channel checks read it.

Every entry has a *kind*:

``parameter``
    a cell parameter (MODEL.md §1); never NaN.
``derived``
    computed from the parameters (``brush_modulus_Pa``, ``effective_brush_modulus_Pa``,
    posterior quantities).
``feature``
    a measured or simulated channel (MODEL.md §6); NaN means "not available"
    (a channel the instrument did not record, or a curve that failed QC).
``truth``
    ground truth kept beside the features: ``label``, ``is_cancer`` and, in maps,
    ``true_<name>`` for every parameter and derived quantity. The prefix keeps a
    classifier from mistaking the truth for a feature.
``diagnostic``
    quality numbers of a measurement or a fit that are not channels.
``meta``
    identifiers, positions, QC flags, instrument settings.

Sweep channels (``hf_amplitude_<f>Hz_m``, ``hf_phase_<f>Hz_rad``, see
:func:`sweep_feature_names`), other per-frequency names and ``true_<name>`` are
recognised by pattern (:func:`lookup`).

Ranges are wide, "sensible" bounds that catch unit mistakes and corrupt values
(a force of 1 N or an amplitude of 1 mm from an AFM cantilever is not a
measurement), not physiological limits.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

__all__ = [
    "CANCER_LABEL",
    "FIELDS",
    "KINDS",
    "TRUTH_PREFIX",
    "Field",
    "feature_names",
    "frequency_tag",
    "lookup",
    "parameter_names",
    "sweep_feature_names",
    "unit_of",
]

_INF = math.inf

KINDS = ("parameter", "derived", "feature", "truth", "diagnostic", "meta")
_INF = math.inf


@dataclass(frozen=True)
class Field:
    """One column / map variable: unit, dtype, valid range, kind.

    Parameters
    ----------
    name : str
        MODEL.md §1 name (unit in the name).
    kind : str
        One of :data:`KINDS`.
    unit : str
        Unit string stored in a map variable's ``units`` attribute (udunits
        spelling: ``"1"`` for dimensionless numbers, ``""`` for strings).
    dtype : str
        ``"float"``, ``"int"`` or ``"str"``.
    lo, hi : float
        Valid range ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``).
    lo_open : bool
        Exclude ``lo``.
    nan_ok : bool
        NaN allowed (missing value).
    posinf_ok : bool
        ``+inf`` allowed (e.g. ``critical_brush_strain`` of a single-stage brush).
    empty_ok : bool
        Empty string allowed (string fields; e.g. the file of a grid cell without curve).
    description : str
        What it is.
    """

    name: str
    kind: str
    unit: str
    dtype: str = "float"
    lo: float = -_INF
    hi: float = _INF
    lo_open: bool = False
    nan_ok: bool = False
    posinf_ok: bool = False
    empty_ok: bool = False
    description: str = ""

    def range_text(self) -> str:
        """The valid values in words, e.g. ``a finite number in (0, 1e+06]``."""
        if self.dtype == "str":
            return "a string" if self.empty_ok else "a non-empty string"
        what = "an integer" if self.dtype == "int" else "a finite number"
        if self.posinf_ok:
            what = "a number (or inf)"
        lo = "-inf" if self.lo == -_INF else f"{self.lo:g}"
        hi = "inf" if self.hi == _INF else f"{self.hi:g}"
        extra = " or NaN" if self.nan_ok else ""
        return f"{what} in {'(' if self.lo_open else '['}{lo}, {hi}]{extra}"

    def bad_mask(self, values: np.ndarray) -> np.ndarray:
        """Boolean mask of values that break this field's range (numeric fields)."""
        v = np.asarray(values, dtype=np.float64)
        nan = np.isnan(v)
        bad = ~np.isfinite(v) & ~nan
        if self.posinf_ok:
            bad &= v != _INF
        bad |= nan & (not self.nan_ok)
        with np.errstate(invalid="ignore"):
            bad |= (v < self.lo) | (v > self.hi) | ((v == self.lo) & self.lo_open)
            if self.dtype == "int":
                bad |= np.isfinite(v) & (v != np.round(v))
        return bad


def _p(name: str, unit: str, lo: float, hi: float, lo_open: bool = False, **kw: Any) -> Field:
    return Field(name, "parameter", unit, "float", lo, hi, lo_open, **kw)


def _f(name: str, unit: str, lo: float, hi: float, description: str) -> Field:
    return Field(name, "feature", unit, "float", lo, hi, nan_ok=True, description=description)


_FIELD_LIST: tuple[Field, ...] = (
    # parameters (MODEL.md §1, §3); order is the order of PARAM_COLUMNS in params.py
    _p("brush_density_per_m2", "1/m2", 0.0, 1e20, description="brush density C (long brush)"),
    _p("brush_stiffness_N_per_m", "N/m", 0.0, 1e6, True, description="segmental stiffness k_b"),
    _p("brush_length_m", "m", 0.0, 1e-4, description="brush length l_b (long brush)"),
    _p(
        "brush_stiffness_stage2_N_per_m",
        "N/m",
        0.0,
        1e6,
        True,
        description="stage-2 tangent stiffness k_b2 (generic two-stage brush)",
    ),
    _p(
        "critical_brush_strain",
        "1",
        0.0,
        _INF,
        True,
        posinf_ok=True,
        description="critical brush strain eps_c (inf: single stage)",
    ),
    _p("short_brush_density_per_m2", "1/m2", 0.0, 1e20, description="short brush density"),
    _p("short_brush_length_m", "m", 0.0, 1e-4, description="short brush length"),
    _p("area_ratio", "1", 0.0, 1e6, True, description="area ratio lambda (Eq. 4)"),
    _p("cell_length_m", "m", 0.0, 1e-2, True, description="intracellular length l_v"),
    _p("e0_Pa", "Pa", 0.0, 1e12, True, description="SLS relaxed modulus e0 (Eq. 3)"),
    _p("e1_Pa", "Pa", 0.0, 1e12, description="SLS relaxing modulus e1 (Eq. 3)"),
    _p("alpha_per_s", "1/s", 0.0, 1e12, True, description="SLS relaxation rate alpha (Eq. 3)"),
    # the intracellular power law (MODEL.md §12; brushmap.forward.power_law). Not
    # population columns: kind "derived" keeps parameter_names(), the population tables
    # and their random streams unchanged; fits of measured data report them, and the
    # parameter table of a power-law scene may carry them per cell
    # (brushmap.data.synthetic.params; the scene's [cell] keys of the same names).
    Field(
        "power_law_modulus_Pa",
        "derived",
        "Pa",
        lo=0.0,
        hi=1e12,
        lo_open=True,
        nan_ok=True,
        description="power-law modulus E0: relaxation modulus at t0 = 1 s (MODEL.md §12)",
    ),
    Field(
        "power_law_exponent",
        "derived",
        "1",
        lo=0.0,
        hi=1.0,
        nan_ok=True,
        description="power-law exponent beta in [0, 1): 0 elastic, 1 viscous (MODEL.md §12)",
    ),
    Field(
        "newtonian_viscosity_Pa_s",
        "derived",
        "Pa s",
        lo=0.0,
        hi=1e9,
        nan_ok=True,
        description="Newtonian term mu of the power-law cell, E* += i omega mu (MODEL.md §12)",
    ),
    # derived
    Field(
        "brush_modulus_Pa",
        "derived",
        "Pa",
        lo=0.0,
        description="brush modulus E_b = C k_b l_b, stage 1 (Eq. 1); 0 without brush",
    ),
    Field(
        "effective_brush_modulus_Pa",
        "derived",
        "Pa",
        lo=0.0,
        posinf_ok=True,
        description="lambda E_b, stage 1 (Eq. 4); inf without brush (SLS limit)",
    ),
    # derived quantities of a posterior (brushmap.inference.posterior; Eqs. 8, 10, 12b)
    Field(
        "series_brush_modulus_Pa",
        "derived",
        "Pa",
        lo=0.0,
        posinf_ok=True,
        description="brush modulus K in Eq. 8: lambda E_b (series_strain printed) or "
        "lambda C k_b l_v (consistent), MODEL.md section 3",
    ),
    Field(
        "relaxed_series_modulus_Pa",
        "derived",
        "Pa",
        lo=0.0,
        description="a = K e0/(K + e0): brush and intracellular SLS in series, relaxed",
    ),
    Field(
        "glassy_series_modulus_Pa",
        "derived",
        "Pa",
        lo=0.0,
        description="g = K E2/(K + E2), E2 = e0 + e1: brush and SLS in series, glassy",
    ),
    Field("e0i_Pa", "derived", "Pa", lo=0.0, description="cell relaxed modulus e0i (Eq. 10)"),
    Field("e1i_Pa", "derived", "Pa", lo=0.0, description="cell relaxing modulus e1i (Eq. 10)"),
    Field(
        "alphai_per_s", "derived", "1/s", lo=0.0, description="cell relaxation rate alphai (Eq. 10)"
    ),
    Field(
        "storage_modulus_Pa",
        "derived",
        "Pa",
        description="storage modulus E' at the (first) dithering frequency (Eq. 12b)",
    ),
    Field(
        "loss_modulus_Pa",
        "derived",
        "Pa",
        description="loss modulus E'' at the (first) dithering frequency (Eq. 12b)",
    ),
    # features (MODEL.md §6)
    _f("qs_force_N", "N", -1e-3, 1e-3, "quasi-static interaction force at t = T"),
    _f("relax_force_initial_N", "N", -1e-3, 1e-3, "relaxation force F(0+) (Eq. 17)"),
    _f("relax_force_final_N", "N", -1e-3, 1e-3, "relaxation force F(inf) (Eq. 17)"),
    _f("relax_rate_per_s", "1/s", 0.0, 1e9, "relaxation rate beta (Eq. 18)"),
    _f("hf_amplitude_m", "m", 0.0, 1e-3, "HF spectral peak amplitude of the difference signal"),
    _f("hf_phase_rad", "rad", -math.pi, math.pi, "phase of the HF peak, a sin(2 pi f t + phi)"),
    _f("lf_amplitude_m", "m", 0.0, 1e-3, "LF spectral peak amplitude of the difference signal"),
    _f("peak_interval_Hz", "Hz", -1e6, 1e6, "HF peak frequency minus LF peak frequency"),
    # the steric brush fit of force curves (MODEL.md §13; brushmap.data.afm.brush_fit): an
    # absent brush has length and density 0, a curve not fitted NaN
    _f("steric_brush_length_m", "m", 0.0, 1e-4, "steric fit: length L of the longer brush"),
    _f(
        "steric_brush_density_per_m2",
        "1/m2",
        0.0,
        1e20,
        "steric fit: grafting density N of the longer brush",
    ),
    _f("steric_short_brush_length_m", "m", 0.0, 1e-4, "steric fit: length of the short brush"),
    _f(
        "steric_short_brush_density_per_m2",
        "1/m2",
        0.0,
        1e20,
        "steric fit: grafting density of the short brush",
    ),
    _f("brush_count", "1", 0.0, 2.0, "steric fit: number of brushes (0, 1, 2) chosen by BIC"),
    _f(
        "steric_youngs_modulus_Pa",
        "Pa",
        0.0,
        1e9,
        "steric fit: Young's modulus of the Hertz body in series with the brushes",
    ),
    *(
        Field(name, "diagnostic", unit, lo=lo, hi=hi, nan_ok=True, posinf_ok=pinf, description=d)
        for name, unit, lo, hi, pinf, d in (
            (
                "steric_contact_height_m",
                "m",
                -1.0,
                1.0,
                False,
                "steric fit: height H0 of contact with the undeformed body",
            ),
            (
                "steric_brush_length_se_m",
                "m",
                0.0,
                _INF,
                True,
                "standard error of steric_brush_length_m",
            ),
            (
                "steric_brush_density_se_per_m2",
                "1/m2",
                0.0,
                _INF,
                True,
                "standard error of steric_brush_density_per_m2",
            ),
            (
                "steric_short_brush_length_se_m",
                "m",
                0.0,
                _INF,
                True,
                "standard error of steric_short_brush_length_m",
            ),
            (
                "steric_short_brush_density_se_per_m2",
                "1/m2",
                0.0,
                _INF,
                True,
                "standard error of steric_short_brush_density_per_m2",
            ),
            (
                "steric_youngs_modulus_se_Pa",
                "Pa",
                0.0,
                _INF,
                True,
                "standard error of steric_youngs_modulus_Pa",
            ),
            (
                "steric_contact_height_se_m",
                "m",
                0.0,
                _INF,
                True,
                "standard error of steric_contact_height_m",
            ),
            *(
                (
                    f"steric_bic_{n}_brushes",
                    "1",
                    -_INF,
                    _INF,
                    False,
                    f"BIC of the steric fit with {n} brush(es) (compare within a curve)",
                )
                for n in (0, 1, 2)
            ),
            (
                "steric_h_over_L_min",
                "1",
                -_INF,
                _INF,
                False,
                "smallest h/L of the longer brush over the curve's bins in contact",
            ),
            (
                "steric_h_over_L_max",
                "1",
                -_INF,
                _INF,
                False,
                "largest h/L of the longer brush over the curve's bins in contact",
            ),
        )
    ),
    Field(
        "steric_flag",
        "meta",
        "",
        "str",
        description="steric fit: 'ok' or ';'-joined reasons (brushmap.data.afm.brush_fit)",
    ),
    # truth
    Field("label", "truth", "", "str", description="class label of the cell"),
    Field("is_cancer", "truth", "1", "int", 0, 1, description="1 for a cancerous cell, else 0"),
    # outputs of classify (brushmap.classify)
    Field(
        "mapping_index",
        "diagnostic",
        "1",
        lo=0.0,
        hi=1.0,
        nan_ok=True,
        description="P(cancer | data): map-level with --spatial/--group, else per cell",
    ),
    Field(
        "mapping_index_cell",
        "diagnostic",
        "1",
        lo=0.0,
        hi=1.0,
        nan_ok=True,
        description="per-cell mapping index P(cancer | own features), at the stated prevalence",
    ),
    Field(
        "evidence",
        "diagnostic",
        "1",
        "int",
        0,
        1,
        description="1 if the cell contributed evidence to the map-level index, else 0",
    ),
    # domain checks (classify, inference) and diagnostics of measured curves
    Field(
        "in_domain",
        "diagnostic",
        "1",
        "int",
        0,
        1,
        description="1 if the row's channels lie inside the model's domain (inference: its "
        "prior predictive; classify: its training data), else 0",
    ),
    Field(
        "domain_p_value",
        "diagnostic",
        "1",
        lo=0.0,
        hi=1.0,
        nan_ok=True,
        description="classify: conformal p-value of the joint (Mahalanobis) domain check",
    ),
    Field(
        "domain_tail_prob",
        "diagnostic",
        "1",
        lo=0.0,
        hi=1.0,
        nan_ok=True,
        description="prior-predictive tail probability of the observed channels (inference)",
    ),
    # admissible protocols (MODEL.md §11)
    Field(
        "indentation_fraction",
        "diagnostic",
        "1",
        lo=0.0,
        hi=_INF,
        description="largest quasi-static indentation z - w(l) over l_b + l_v during the record",
    ),
    Field(
        "admissible",
        "diagnostic",
        "1",
        "int",
        0,
        1,
        description="1 if indentation_fraction <= [cell] max_indentation_fraction, else 0",
    ),
    # meta
    Field("cell_id", "meta", "1", "int", 0, 2**63 - 1, description="cell identifier"),
    Field("x", "meta", "1", "int", -(2**31), 2**31, description="pixel / grid index along x"),
    Field("y", "meta", "1", "int", -(2**31), 2**31, description="pixel / grid index along y"),
    Field("x_m", "meta", "m", lo=-1.0, hi=1.0, nan_ok=True, description="stage position x"),
    Field("y_m", "meta", "m", lo=-1.0, hi=1.0, nan_ok=True, description="stage position y"),
    Field("qc_flag", "meta", "", "str", description="'ok' or ';'-joined QC reasons"),
    Field("source_file", "meta", "", "str", empty_ok=True, description="AFM file of the curve"),
    Field("curve_index", "meta", "1", "int", -1, 2**31, description="curve number in its file"),
    Field(
        "spring_constant_N_per_m",
        "meta",
        "N/m",
        lo=0.0,
        hi=1e3,
        lo_open=True,
        nan_ok=True,
        description="recorded cantilever spring constant",
    ),
    Field(
        "qs_indentation_m",
        "meta",
        "m",
        lo=1e-10,
        hi=1e-3,
        nan_ok=True,
        description="indentation at which qs_force_N was taken (0.1 nm .. 1 mm: a value "
        "below is a length in nm or µm given as metres)",
    ),
    # instrument and contact settings (CLI options and scene keys; MODEL.md §1, §10):
    # the ranges catch unit slips (a radius of 5 m, an indentation of 1.4e-16 m)
    Field(
        "tip_radius_m",
        "meta",
        "m",
        lo=1e-9,
        hi=1e-4,
        description="spherical tip radius R: 1 nm apex .. 100 µm colloidal probe "
        "([contact] radius_m)",
    ),
    Field(
        "tip_half_angle_deg",
        "meta",
        "deg",
        lo=1.0,
        hi=85.0,
        description="half-angle of a cone or pyramid tip ([contact] half_angle_deg)",
    ),
    Field(
        "poisson_ratio",
        "meta",
        "1",
        lo=0.0,
        hi=0.5,
        description="Poisson's ratio of the cell ([contact] poisson_ratio)",
    ),
    Field(
        "contact_area_m2",
        "meta",
        "m2",
        lo=0.0,
        hi=1e-8,
        lo_open=True,
        description="tip-cell contact area S of the column contact (at most a 56 µm radius disc)",
    ),
    Field(
        "velocity_m_per_s",
        "meta",
        "m/s",
        lo=-1e-3,
        hi=1e-3,
        description="piezo (approach) speed",
    ),
    Field(
        "frequency_Hz",
        "meta",
        "Hz",
        lo=0.0,
        hi=1e8,
        description="a frequency (modulation, dither, evaluation of a modulus)",
    ),
    Field(
        "temperature_K",
        "meta",
        "K",
        lo=200.0,
        hi=400.0,
        description="temperature of the steric brush law (MODEL.md §13; [measured] temperature_K)",
    ),
    Field(
        "pixel_size_m",
        "meta",
        "m",
        lo=0.0,
        hi=1e-2,
        lo_open=True,
        description="pixel spacing of a map",
    ),
    Field(
        "relax_best_model",
        "diagnostic",
        "",
        "str",
        empty_ok=True,
        description="relaxation model of lowest thinned-curve BIC ('' if not compared)",
    ),
    *(
        Field(
            f"relax_bic_{name}",
            "diagnostic",
            "1",
            nan_ok=True,
            description=f"BIC of the {name} relaxation model (thinned curve; within a curve)",
        )
        for name in (
            "sls",
            "two_stage_brush",
            "two_relaxation_times",
            "ting_sls",
            "ting_power_law",
            "ting_two_times",
            "ting_two_stage_brush",
        )
    ),
    # per-pixel comparison of the SLS and the power law on a complex-modulus spectrum
    # (brushmap.data.afm.spectrum_models)
    Field(
        "spectrum_best_model",
        "diagnostic",
        "",
        "str",
        empty_ok=True,
        description="model of lowest BIC on the pixel's E'(f), E''(f): 'sls' or "
        "'power_law' ('' if not compared)",
    ),
    *(
        Field(
            f"spectrum_{stat}_{name}",
            "diagnostic",
            "1",
            nan_ok=True,
            description=f"{what} of the {name} fit to the pixel's E'(f), E''(f) spectrum",
        )
        for stat, what in (("bic", "BIC"), ("chi2_per_dof", "chi2 per degree of freedom"))
        for name in ("sls", "power_law")
    ),
    *(
        Field(
            f"spectrum_{name}{se}",
            "diagnostic",
            unit,
            nan_ok=True,
            description=f"{what} of the power law fitted to the pixel's E'(f), E''(f) "
            f"(MODEL.md §12){' (standard error)' if se else ''}",
        )
        for name, unit, what in (
            ("power_law_modulus_Pa", "Pa", "E0, relaxation modulus at 1 s"),
            ("power_law_exponent", "1", "exponent beta"),
            ("newtonian_viscosity_Pa_s", "Pa s", "Newtonian viscosity mu"),
        )
        for se in ("", "_se")
    ),
    Field(
        "curve_rating",
        "diagnostic",
        "1",
        lo=0.0,
        hi=10.0,
        nan_ok=True,
        description="nanite curve rating (0 worst .. 10 best, zef18 training set)",
    ),
    Field(
        "pause_force_mean_N",
        "meta",
        "N",
        lo=-1e-3,
        hi=1e-3,
        nan_ok=True,
        description="baseline-corrected mean force over the pause (microrheology)",
    ),
    Field(
        "pause_force_end_N",
        "diagnostic",
        "N",
        lo=-1e-3,
        hi=1e-3,
        nan_ok=True,
        description="baseline-corrected force at the end of the pause (a constant-force "
        "pause: the feedback setpoint by construction; not a channel)",
    ),
    Field(
        "pause_height_change_m",
        "meta",
        "m",
        lo=-1e-2,
        hi=1e-2,
        nan_ok=True,
        description="change of the measured height over the pause (creep at constant force)",
    ),
    Field(
        "max_indentation_m",
        "meta",
        "m",
        lo=-1e-2,
        hi=1e-2,
        nan_ok=True,
        description="largest deflection-corrected indentation of the approach",
    ),
    Field(
        "approach_end_force_N",
        "diagnostic",
        "N",
        lo=-1e-3,
        hi=1e-3,
        nan_ok=True,
        description="force at the end of the approach: the trigger setpoint of a triggered "
        "curve, the same for every curve by construction (not a channel, MODEL.md §9)",
    ),
    Field(
        "contact_height_m",
        "meta",
        "m",
        lo=-1.0,
        hi=1.0,
        nan_ok=True,
        description="piezo height at the contact point",
    ),
    # the Hertz/Sneddon fit of a measured approach (brushmap.data.afm.hertz_fit; MODEL.md §10)
    Field(
        "youngs_modulus_Pa",
        "diagnostic",
        "Pa",
        lo=0.0,
        hi=1e12,
        nan_ok=True,
        description="Young's modulus E of the tip law's fit to the approach (Hertz sphere, "
        "Sneddon cone, Bilodeau pyramid; deflection-corrected indentation)",
    ),
    Field(
        "youngs_modulus_se_Pa",
        "diagnostic",
        "Pa",
        lo=0.0,
        posinf_ok=True,
        nan_ok=True,
        description="standard error of youngs_modulus_Pa (Gauss-Newton, independent residuals)",
    ),
    Field(
        "hertz_contact_height_m",
        "meta",
        "m",
        lo=-1.0,
        hi=1.0,
        nan_ok=True,
        description="contact height h_c of the Hertz fit (approach height coordinates)",
    ),
    Field(
        "hertz_contact_height_se_m",
        "diagnostic",
        "m",
        lo=0.0,
        posinf_ok=True,
        nan_ok=True,
        description="standard error of hertz_contact_height_m",
    ),
    Field(
        "hertz_fit_range_start_m",
        "meta",
        "m",
        lo=-1.0,
        hi=1.0,
        nan_ok=True,
        description="indentation at the first sample of the Hertz fit (<= 0: before contact)",
    ),
    Field(
        "hertz_fit_range_end_m",
        "meta",
        "m",
        lo=-1.0,
        hi=1.0,
        nan_ok=True,
        description="largest indentation in the Hertz fit",
    ),
    Field(
        "hertz_r2",
        "diagnostic",
        "1",
        lo=-_INF,
        hi=1.0,
        nan_ok=True,
        description="coefficient of determination of the Hertz fit over its range",
    ),
    Field(
        "hertz_residual_rms_N",
        "diagnostic",
        "N",
        lo=0.0,
        hi=1e-3,
        nan_ok=True,
        description="rms residual of the Hertz fit in contact (delta > 0)",
    ),
    Field(
        "hertz_residual_systematic_N",
        "diagnostic",
        "N",
        lo=0.0,
        hi=1e-3,
        nan_ok=True,
        description="rms of the 40 block means of the contact residual (its systematic part)",
    ),
    Field(
        "hertz_residual_runs_z",
        "diagnostic",
        "1",
        nan_ok=True,
        description="Wald-Wolfowitz runs-test z of the block-mean residual signs "
        "(< -3: systematic_residuals)",
    ),
    Field(
        "hertz_residual_lag1",
        "diagnostic",
        "1",
        lo=-1.0,
        hi=1.0,
        nan_ok=True,
        description="lag-1 autocorrelation of the raw contact residual",
    ),
    Field(
        "hertz_qc_flag",
        "meta",
        "",
        "str",
        empty_ok=True,
        description="'ok' or the Hertz fit's quality reasons (systematic_residuals, "
        "fit_failed); '' where no fit was made",
    ),
    # creep of a constant-force hold (brushmap.data.afm.creep)
    Field(
        "creep_indentation_initial_m",
        "diagnostic",
        "m",
        lo=-1e-2,
        hi=1e-2,
        nan_ok=True,
        description="deflection-corrected indentation at the start of the constant-force hold",
    ),
    Field(
        "creep_indentation_final_m",
        "diagnostic",
        "m",
        lo=-1e-2,
        hi=1e-2,
        nan_ok=True,
        description="deflection-corrected indentation at the end of the constant-force hold",
    ),
    Field(
        "creep_indentation_change_m",
        "diagnostic",
        "m",
        lo=-1e-2,
        hi=1e-2,
        nan_ok=True,
        description="creep: indentation change over the constant-force hold",
    ),
    Field(
        "creep_force_N",
        "diagnostic",
        "N",
        lo=-1e-3,
        hi=1e-3,
        nan_ok=True,
        description="mean baseline-corrected force of the constant-force hold (F0)",
    ),
    Field(
        "creep_rate_per_s",
        "diagnostic",
        "1/s",
        lo=0.0,
        hi=1e9,
        nan_ok=True,
        description="1/tau of delta(t) = delta_inf + (delta_0 - delta_inf) exp(-t/tau) in the hold",
    ),
    Field(
        "creep_compliance_initial_per_Pa",
        "diagnostic",
        "1/Pa",
        lo=0.0,
        hi=1e3,
        nan_ok=True,
        description="creep compliance J = c delta^n / F0 at the start of the hold (tip law)",
    ),
    Field(
        "creep_compliance_final_per_Pa",
        "diagnostic",
        "1/Pa",
        lo=0.0,
        hi=1e3,
        nan_ok=True,
        description="creep compliance J = c delta^n / F0 at the end of the hold (tip law)",
    ),
    Field(
        "creep_power_law_exponent",
        "diagnostic",
        "1",
        lo=-10.0,
        hi=10.0,
        nan_ok=True,
        description="beta of J(t) ~ t^beta over the hold, t from the contact point",
    ),
)

#: Every named column / variable of the schema.
FIELDS: dict[str, Field] = {f.name: f for f in _FIELD_LIST}

#: Truth prefix of parameter / derived variables in maps.
TRUTH_PREFIX = "true_"
#: Strings (``label``) that count as the cancerous class.
CANCER_LABEL = "cancer"

#: The frequency part of per-frequency names (:func:`frequency_tag`).
_TAG = r"[0-9]+(?:p[0-9]+)?(?:e[-+]?[0-9]+)?Hz"

#: Families of per-frequency names: ``(pattern, template field)``; a matching name
#: gets the template with its own name (the unit, range and kind of the family).
FREQUENCY_FAMILIES: tuple[tuple[re.Pattern, Field], ...] = (
    (re.compile(rf"^hf_amplitude_{_TAG}_m$"), FIELDS["hf_amplitude_m"]),
    (re.compile(rf"^hf_phase_{_TAG}_rad$"), FIELDS["hf_phase_rad"]),
    # posterior quantities per frequency (brushmap.inference.posterior; Eq. 12b)
    (
        re.compile(rf"^storage_modulus_{_TAG}_Pa$"),
        Field(
            "storage_modulus_<f>Hz_Pa",
            "derived",
            "Pa",
            nan_ok=True,
            description="storage modulus E' at frequency f (posterior: Eq. 12b; measured "
            "map: Young's E' by the linearised contact, MODEL.md §10)",
        ),
    ),
    (
        re.compile(rf"^loss_modulus_{_TAG}_Pa$"),
        Field(
            "loss_modulus_<f>Hz_Pa",
            "derived",
            "Pa",
            nan_ok=True,
            description="loss modulus E'' at frequency f (posterior: Eq. 12b; measured "
            "map: Young's E'' by the linearised contact, drag-corrected, MODEL.md §10)",
        ),
    ),
    # model-free products of a measured modulation (brushmap.data.afm.modulation_moduli)
    (
        re.compile(rf"^storage_modulus_{_TAG}_se_Pa$"),
        Field(
            "storage_modulus_<f>Hz_se_Pa",
            "diagnostic",
            "Pa",
            lo=0.0,
            posinf_ok=True,
            nan_ok=True,
            description="standard error of storage_modulus_<f>Hz_Pa (lock-in errors)",
        ),
    ),
    (
        re.compile(rf"^loss_modulus_{_TAG}_se_Pa$"),
        Field(
            "loss_modulus_<f>Hz_se_Pa",
            "diagnostic",
            "Pa",
            lo=0.0,
            posinf_ok=True,
            nan_ok=True,
            description="standard error of loss_modulus_<f>Hz_Pa (lock-in errors)",
        ),
    ),
    (
        re.compile(rf"^contact_stiffness_{_TAG}_real_N_per_m$"),
        Field(
            "contact_stiffness_<f>Hz_real_N_per_m",
            "diagnostic",
            "N/m",
            lo=-1e3,
            hi=1e3,
            nan_ok=True,
            description="Re F*/delta* at f (F = k d, delta = z - d; no drag correction)",
        ),
    ),
    (
        re.compile(rf"^contact_stiffness_{_TAG}_imag_N_per_m$"),
        Field(
            "contact_stiffness_<f>Hz_imag_N_per_m",
            "diagnostic",
            "N/m",
            lo=-1e3,
            hi=1e3,
            nan_ok=True,
            description="Im F*/delta* at f (F = k d, delta = z - d; no drag correction)",
        ),
    ),
    (
        re.compile(rf"^contact_stiffness_{_TAG}_se_N_per_m$"),
        Field(
            "contact_stiffness_<f>Hz_se_N_per_m",
            "diagnostic",
            "N/m",
            lo=0.0,
            posinf_ok=True,
            nan_ok=True,
            description="standard error of each quadrature of F*/delta* at f",
        ),
    ),
    (
        re.compile(rf"^operating_indentation_{_TAG}_m$"),
        Field(
            "operating_indentation_<f>Hz_m",
            "diagnostic",
            "m",
            lo=-1e-2,
            hi=1e-2,
            nan_ok=True,
            description="mean deflection-corrected indentation delta_0 of the modulation at f",
        ),
    ),
    # per-frequency metadata of measured sweeps (brushmap.data.afm.microrheology)
    (
        re.compile(rf"^excitation_amplitude_{_TAG}_m$"),
        Field(
            "excitation_amplitude_<f>Hz_m",
            "meta",
            "m",
            lo=0.0,
            hi=1e-3,
            nan_ok=True,
            description="measured excitation (base height) amplitude at f",
        ),
    ),
    (
        re.compile(rf"^hf_amplitude_{_TAG}_se_m$"),
        Field(
            "hf_amplitude_<f>Hz_se_m",
            "diagnostic",
            "m",
            lo=0.0,
            hi=1e-3,
            nan_ok=True,
            description="standard error of hf_amplitude_<f>Hz_m",
        ),
    ),
    (
        re.compile(rf"^hf_phase_{_TAG}_se_rad$"),
        Field(
            "hf_phase_<f>Hz_se_rad",
            "diagnostic",
            "rad",
            lo=0.0,
            posinf_ok=True,
            nan_ok=True,
            description="standard error of hf_phase_<f>Hz_rad (inf for a zero amplitude)",
        ),
    ),
)


def lookup(name: str) -> Field | None:
    """The registry entry of ``name`` (with the per-frequency and ``true_`` patterns), or None."""
    f = FIELDS.get(name)
    if f is not None:
        return f
    for pattern, template in FREQUENCY_FAMILIES:
        if pattern.match(name):
            return replace(template, name=name)
    if name.startswith(TRUTH_PREFIX):
        base = lookup(name[len(TRUTH_PREFIX) :])
        if base is not None and base.kind in ("parameter", "derived"):
            return replace(base, name=name, kind="truth", description="true " + base.description)
    return None


def parameter_names() -> tuple[str, ...]:
    """The parameter columns, in schema order."""
    return tuple(f.name for f in _FIELD_LIST if f.kind == "parameter")


def feature_names(names: Iterable[str]) -> list[str]:
    """The names among ``names`` that are features (channels), in the given order."""
    out = []
    for n in names:
        f = lookup(str(n))
        if f is not None and f.kind == "feature":
            out.append(str(n))
    return out


def frequency_tag(freq_Hz: float) -> str:
    """The frequency part of per-frequency names: ``100`` → ``100Hz``, ``0.5`` → ``0p5Hz``."""
    return f"{freq_Hz:g}".replace(".", "p") + "Hz"


def sweep_feature_names(freq_Hz: float) -> tuple[str, str]:
    """Names of the amplitude and phase channels of one dithering frequency."""
    tag = frequency_tag(freq_Hz)
    return f"hf_amplitude_{tag}_m", f"hf_phase_{tag}_rad"


def unit_of(name: str) -> str:
    """The registered unit of ``name`` (udunits spelling).

    Raises
    ------
    KeyError
        If ``name`` is not in the registry (never guessed from the name's suffix).
    """
    f = lookup(name)
    if f is None:
        raise KeyError(f"{name!r} is not a registered field (brushmap.fields)")
    return f.unit
