"""A scene from a measurement: the instrument and protocol of AFM files (MODEL.md §9).

:func:`derive_scene` reads one or more AFM files and writes a scene whose instrument
and protocol come from the files, so that the forward model simulates *that*
measurement, and whose remaining parts (tip geometry → contact area S, λ, l_v,
populations, priors, noise) come from the command-line options or from a base scene.
The TOML it writes says in a comment, for every value, where it came from.

What comes from the file (decisions)
------------------------------------
* ``[cantilever] spring_constant_N_per_m``: the curves' recorded spring constant (all
  curves of one scene must share it within 1 %: one cantilever). The beam keeps the
  base scene's length, thickness and material and takes the width that gives this
  k_c (:class:`brushmap.scene.Cantilever`): the files hold no resonance frequency.
* ``[[protocol.segment]]`` ``approach``: ``velocity_m_per_s`` from the slope of the
  recorded (measured, not piezo) height over the approach, ``sample_rate_Hz`` from the
  recorded time stamps (afmformats' ``rate approach`` metadata disagrees between curves
  of one recording); it ends at ``setpoint_N`` (the recorded
  trigger setpoint) when the file has one, else after ``duration_s`` = the median time
  from the contact point to the end of the approach.
* A hold after the approach: a stress-relaxation curve holds the height
  (``mode = "constant-height"``), a creep-compliance curve the force
  (``"constant-force"``); ``duration_s`` and ``sample_rate_Hz`` are those of the
  recorded hold.
* ``[measured] qs_indentation_m``: half the smallest largest-indentation among the
  curves that have a contact point (rounded to two significant digits), so that every
  curve reaches it well before its end; ``--qs-indentation-m`` overrides it. The
  quasi-static force is read there, never at the trigger setpoint (MODEL.md §9).

What comes from the options or the base
---------------------------------------
* ``--contact-area-m2 S`` sets S; ``--tip-radius-m R`` sets S = π R δ*, the contact
  area of a sphere of radius R at the read indentation δ* (Hertz: contact radius
  a = √(R δ)). Without either, the base scene's S (the paper's π (300 nm)²) — the file
  holds no tip geometry, and the comment says so.
* ``--cell-length-m`` sets l_v (``[cell] cell_length_m``); λ, the populations, the
  noise model and the solver come from ``--base`` (default ``cervical``) through the
  scene's ``base`` key, so the derived file overrides only what the measurement says.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...fields import sweep_feature_names
from ...scene import BUILTIN_SCENES, Scene, SceneError, load_scene, loads_scene
from .errors import MeasuredFileError
from .measured import Curve, featurise_curve, load_curves

__all__ = [
    "DRAG_MAX_FRACTION",
    "DerivedScene",
    "FreePartDrag",
    "derive_scene",
    "free_part_drag",
    "leave_out_channels",
    "speed_spread_effect",
]

#: A microrheology scene's channels keep the modulations whose free-lever drag deflection
#: c ω/k is at most this share of the excitation. Above it the drag, not the cell, makes
#: the response, and the beam-damping model of the drag is not good enough: on the shared
#: map it makes the 300 Hz response (drag 0.59 of the excitation) imply a negative storage
#: modulus in all 16 pixels, while 1–100 Hz (≤ 0.20) give E′ > 0 (tests/inference).
DRAG_MAX_FRACTION = 0.25


#: :func:`derive_scene` parameter of each ``[contact]`` key (messages name the parameter;
#: the CLI translates it into its flag, ``tip_radius_m`` → ``--tip-radius-m``).
TIP_OPTIONS = {
    "radius_m": "tip_radius_m",
    "half_angle_deg": "tip_half_angle_deg",
    "poisson_ratio": "poisson_ratio",
    "shape": "tip_shape",
}


@dataclass(frozen=True)
class TipSpec:
    """The ``[contact]`` a derived scene writes (MODEL.md §10), from the options."""

    shape: str
    radius_m: float | None
    half_angle_deg: float | None
    poisson_ratio: float | None

    def lines(self) -> list[str]:
        """The ``[contact]`` section (nothing for the column without a Poisson ratio)."""
        if self.shape == "column" and self.poisson_ratio is None:
            return []
        out = [
            "",
            "[contact]",
            _line("shape", self.shape, "option --tip-shape (or --tip-radius-m)"),
        ]
        if self.radius_m is not None:
            out.append(_line("radius_m", self.radius_m, "option --tip-radius-m"))
        if self.half_angle_deg is not None:
            out.append(_line("half_angle_deg", self.half_angle_deg, "option --tip-half-angle-deg"))
        if self.poisson_ratio is not None:
            out.append(_line("poisson_ratio", self.poisson_ratio, "option --poisson-ratio"))
        else:
            out.append("# poisson_ratio = 0.5 (default: incompressible; --poisson-ratio sets it)")
        return out


def tip_spec(
    shape: str | None,
    radius_m: float | None,
    half_angle_deg: float | None,
    poisson_ratio: float | None,
    contact_area_m2: float | None = None,
) -> TipSpec:
    """Validate the tip options against the scene parser's ``[contact]`` ranges.

    ``--tip-radius-m`` alone means a sphere; without a shape or a radius the contact is
    the paper's column (``--contact-area-m2`` or the base scene's S).

    Raises
    ------
    SceneError
        One line naming the option and its range (radius 1 nm–100 µm, half-angle 1–85°,
        Poisson's ratio 0–0.5), or an option the shape cannot use.
    """
    from ...scene import _CONTACT_RANGES, CONTACT_SHAPES

    if shape is None:
        shape = "sphere" if radius_m is not None else ("cone" if half_angle_deg else "column")
    if shape not in CONTACT_SHAPES:
        raise SceneError(f"tip_shape = {shape!r}: expected one of {', '.join(CONTACT_SHAPES)}")
    for key, v in (
        ("radius_m", radius_m),
        ("half_angle_deg", half_angle_deg),
        ("poisson_ratio", poisson_ratio),
    ):
        if v is None:
            continue
        r = _CONTACT_RANGES[key]
        if not (math.isfinite(v) and r["lo"] <= v <= r["hi"]):
            unit = {"radius_m": " m", "half_angle_deg": " deg", "poisson_ratio": ""}[key]
            raise SceneError(
                f"{TIP_OPTIONS[key]} = {v!r}: expected {r['lo']:g} to {r['hi']:g}{unit}"
            )
    if shape == "sphere" and radius_m is None:
        raise SceneError("tip_shape 'sphere': needs tip_radius_m")
    if shape in ("cone", "pyramid") and half_angle_deg is None:
        raise SceneError(f"tip_shape {shape!r}: needs tip_half_angle_deg")
    if shape != "sphere" and radius_m is not None:
        raise SceneError(f"tip_radius_m is for tip_shape='sphere', not {shape}")
    if shape not in ("cone", "pyramid") and half_angle_deg is not None:
        raise SceneError(f"tip_half_angle_deg is for tip_shape='cone' or 'pyramid', not {shape}")
    if shape != "column" and contact_area_m2 is not None:
        raise SceneError(f"contact_area_m2 is for tip_shape='column', not {shape}")
    return TipSpec(shape, radius_m, half_angle_deg, poisson_ratio)


#: Height range (from the top of the range both the approach and the retract cover) over
#: which :func:`free_part_drag` compares the two: far from the contact point.
FREE_PART_M = 1.0e-6


@dataclass(frozen=True)
class FreePartDrag:
    """Drag coefficient b from the free part of the approach and the retract, per curve.

    In the free part (no contact) the lever feels only the drag b on its velocity, so the
    approach reads F_a = F₀ + b v_a and the retract F_r = F₀ − b v_r (speeds v > 0), and
    b = (F_a − F_r)/(v_a + v_r), the standard hysteresis estimate: a constant-velocity
    approach alone has one velocity and cannot separate b v from the baseline F₀.
    ``values_N_s_per_m`` per curve; ``se_N_s_per_m`` the standard error of the median
    (1.2533 · 1.4826 MAD/√n).
    """

    values_N_s_per_m: np.ndarray
    median_N_s_per_m: float
    q25_N_s_per_m: float
    q75_N_s_per_m: float
    se_N_s_per_m: float
    n_curves: int


def free_part_drag(path: Path | str, *, channel: str | None = None) -> FreePartDrag:
    """b by the free-part hysteresis of every curve of a JPK archive (:class:`FreePartDrag`).

    Per curve: the straight lines of force against the recorded height over the top
    :data:`FREE_PART_M` of the height range that both the approach (segment 0) and the
    retract (last segment) cover, compared at its middle; the speeds are the slopes of the
    recorded height over each segment.

    Raises
    ------
    MeasuredFileError
        A curve without a retract, or whose free parts have fewer than 20 samples.
    """
    from .jpk_archive import read_archive
    from .microrheology import _excitation_channel

    path = Path(path)
    curves = read_archive(path)
    ch = channel or _excitation_channel(curves, [0])
    out = []
    for c in curves:
        if len(c.segments) < 2:
            raise MeasuredFileError(f"{path}: curve {c.index}: no retract segment")
        a, r = c.segments[0], c.segments[-1]
        ha, fa = np.asarray(a.channels[ch], float), np.asarray(a.channels["vDeflection"], float)
        hr, fr = np.asarray(r.channels[ch], float), np.asarray(r.channels["vDeflection"], float)
        va = abs(float(np.polyfit(a.time_s, ha, 1)[0]))
        vr = abs(float(np.polyfit(r.time_s, hr, 1)[0]))
        hi = min(ha.max(), hr.max())
        lo = hi - FREE_PART_M
        ma, mr = (ha > lo) & (ha <= hi), (hr > lo) & (hr <= hi)
        if ma.sum() < 20 or mr.sum() < 20:
            raise MeasuredFileError(
                f"{path}: curve {c.index}: fewer than 20 samples in the free part of the "
                "approach or the retract"
            )
        hm = 0.5 * (lo + hi)
        Fa = np.polyfit(ha[ma] - hm, fa[ma], 1)[1]
        Fr = np.polyfit(hr[mr] - hm, fr[mr], 1)[1]
        out.append((Fa - Fr) / (va + vr))
    v = np.asarray(out)
    med = float(np.median(v))
    mad = float(np.median(np.abs(v - med)))
    return FreePartDrag(
        v,
        med,
        float(np.quantile(v, 0.25)),
        float(np.quantile(v, 0.75)),
        1.2533 * 1.4826 * mad / math.sqrt(v.size),
        int(v.size),
    )


@dataclass(frozen=True)
class DerivedScene:
    """The scene derived from files: its TOML text (with provenance comments) and the
    validated :class:`~brushmap.scene.Scene`."""

    toml: str
    scene: Scene


def _sig2(x: float) -> float:
    """``x`` rounded to two significant digits."""
    if x == 0 or not math.isfinite(x):
        return x
    return float(f"{x:.2g}")


def _fmt(v) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return repr(float(f"{float(v):.10g}"))  # 10 digits: no float noise of the recording


def _line(key: str, value, why: str) -> str:
    return f"{key} = {_fmt(value)}  # {why}"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _metadata(path: Path) -> list[dict]:
    """afmformats metadata of every curve of one file (same order as load_curves)."""
    import afmformats

    return [dict(d.metadata) for d in afmformats.load_data(path)]


def _common(values: list[float], what: str, key: str, paths: Sequence[Path], tol=0.01) -> float:
    arr = np.asarray(values, dtype=float)
    med = float(np.median(arr))
    if not np.all(np.isfinite(arr)) or np.any(np.abs(arr / med - 1) > tol):
        i = int(np.argmax(~np.isfinite(arr) | (np.abs(arr / med - 1) > tol)))
        raise MeasuredFileError(
            f"{paths[min(i, len(paths) - 1)]}: curve {i}: {key} = {arr[i]!r} differs from the "
            f"other curves' {med!r} by more than {tol:.0%}: one scene describes one {what}"
        )
    return med


def derive_scene(
    paths: Sequence[str | Path],
    *,
    base: str = "cervical",
    tip_radius_m: float | None = None,
    contact_area_m2: float | None = None,
    cell_length_m: float | None = None,
    qs_indentation_m: float | None = None,
    name: str | None = None,
    base_dir: Path | None = None,
    tip_shape: str | None = None,
    tip_half_angle_deg: float | None = None,
    poisson_ratio: float | None = None,
    lever: str = "lumped",
    brush_model: str | None = None,
    temperature_K: float | None = None,
) -> DerivedScene:
    """Derive a scene from AFM files (module docstring: what comes from where).

    Parameters
    ----------
    paths : sequence of path
        AFM files read with afmformats (force maps, single curves, relaxation, creep).
    base : str
        Built-in scene name or TOML path for everything the files do not hold.
    tip_radius_m, contact_area_m2 : float, optional
        Tip geometry (at most one): the sphere's radius R (``[contact] shape = "sphere"``;
        ``--tip-radius-m`` alone means a sphere) or the column's contact area S.
    tip_shape : str, optional
        ``sphere``, ``cone``, ``pyramid`` or ``column`` (``[contact] shape``; default:
        ``sphere`` with a radius, ``column`` otherwise).
    tip_half_angle_deg, poisson_ratio : float, optional
        Half-angle of a cone or pyramid; Poisson's ratio (default 0.5).
    lever : str
        ``"lumped"`` (default, MODEL.md §10: the file's k and a drag on the lever's
        velocity) or ``"beam"`` (the base scene's SU-8 DQM beam with the file's k and the
        drag as its distributed damping: only where the base scene gives the lever's
        geometry and material).
    cell_length_m : float, optional
        Intracellular length l_v.
    qs_indentation_m : float, optional
        Indentation δ* at which ``qs_force_N`` is read (default: from the curves).
    name : str, optional
        Scene name (default: the first file's stem).
    base_dir : Path, optional
        Folder the written scene will live in: a base given as a path is written
        relative to it (so the scene file keeps working where it is put).
    brush_model : {"none", "steric"}, optional
        ``steric``: the steric brush fit of each approach (MODEL.md §13); needs
        ``tip_radius_m`` and writes ``[contact] shape = "sphere"`` with that radius.
    temperature_K : float, optional
        ``[measured] temperature_K`` of the steric law (default 310.15 K).

    Returns
    -------
    DerivedScene
        TOML text and the validated scene.

    Raises
    ------
    MeasuredFileError
        A file cannot be read, its curves disagree on the cantilever or protocol, or
        no curve has a contact point.
    SceneError
        An option is out of range or the base scene is invalid.
    ValueError
        Both ``tip_radius_m`` and ``contact_area_m2`` are given.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("paths: at least one AFM file is required")
    if tip_radius_m is not None and contact_area_m2 is not None:
        raise ValueError("tip_radius_m and contact_area_m2: give one of them, not both")
    for key, v in (
        ("contact_area_m2", contact_area_m2),
        ("cell_length_m", cell_length_m),
        ("qs_indentation_m", qs_indentation_m),
    ):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise SceneError(f"{key} = {v!r}: expected a positive, finite number (SI units)")
    tip = tip_spec(tip_shape, tip_radius_m, tip_half_angle_deg, poisson_ratio, contact_area_m2)
    if lever not in ("lumped", "beam"):
        raise SceneError(f"lever = {lever!r}: expected 'lumped' or 'beam'")
    steric_lines = _steric_lines(brush_model, temperature_K, tip_radius_m)
    base_scene = load_scene(base)  # fails early, naming the base
    from .jpk_archive import JPK_SUFFIXES, has_modulation_segments

    if any(
        p.suffix.lower() in JPK_SUFFIXES and p.is_file() and has_modulation_segments(p)
        for p in paths
    ):
        if len(paths) > 1:
            raise MeasuredFileError(f"{paths[0]}: derive the scene of a microrheology file alone")
        if steric_lines[0] or steric_lines[1]:
            raise SceneError(
                f"{paths[0]}: brush_model and temperature_K are for force curves; the steric "
                "fit of a microrheology file's approach is not implemented"
            )
        return _derive_microrheology(
            paths[0],
            base,
            base_scene,
            tip=tip,
            lever=lever,
            contact_area_m2=contact_area_m2,
            cell_length_m=cell_length_m,
            qs_indentation_m=qs_indentation_m,
            name=name,
            base_dir=base_dir,
        )
    curves: list[Curve] = []
    metas: list[dict] = []
    owner: list[Path] = []
    for p in paths:
        cs = load_curves(p)
        curves += cs
        metas += _metadata(p)
        owner += [p] * len(cs)
    modalities = sorted({c.modality for c in curves})
    if len(modalities) > 1:
        raise MeasuredFileError(
            f"{paths[0]}: the files mix {', '.join(modalities)} curves; one scene describes "
            "one protocol"
        )
    modality = modalities[0]
    k = _common([c.spring_constant for c in curves], "cantilever", "spring constant", owner)
    # speed and rate from the recorded height and time of the approach (afmformats'
    # 'rate approach' metadata differs between curves of one recording: 2005, 271 and
    # 690 Hz in the shared 2x2 map, all sampled at 2005 Hz)
    speeds, rates = [], []
    for c, o in zip(curves, owner, strict=True):
        appr = c.segment == (1 if c.modality == "stress-relaxation" else 0)
        t, h = c.time[appr], c.height[appr]
        if t.size < 3 or not (np.all(np.isfinite(t)) and np.all(np.isfinite(h))):
            # one line naming the file and curve, not LAPACK's SVD failure (issue 23)
            raise MeasuredFileError(
                f"{o}: curve {c.index}: the approach holds {t.size} point(s)"
                f"{'' if t.size < 3 else ' with non-finite values'}; its speed and sample "
                "rate need at least 3 finite points"
            )
        speeds.append(-float(np.polyfit(t - t[0], h, 1)[0]))
        rates.append(1.0 / float(np.median(np.diff(t))))
    speed = float(np.median(speeds))
    if not np.all(np.isfinite(speeds)) or speed <= 0:
        raise MeasuredFileError(f"{paths[0]}: an approach speed is not finite or not positive")
    rate = _common(rates, "protocol", "approach sample rate (recorded time)", owner)
    setpoints = [m.get("setpoint") for m in metas]
    has_setpoint = all(s is not None and float(s) > 0 for s in setpoints)

    feats = [featurise_curve(c, None) for c in curves]
    max_ind = np.array([f.values.get("max_indentation_m", np.nan) for f in feats])
    good = np.isfinite(max_ind) & (max_ind > 0)
    if not good.any():
        raise MeasuredFileError(
            f"{paths[0]}: no curve has a contact point ({', '.join(f.qc_flag for f in feats)}); "
            "a scene cannot be derived from it"
        )
    at_start = sum("contact_at_start" in f.flags for f in feats)
    if qs_indentation_m is None:
        delta = _sig2(0.5 * float(max_ind[good].min()))
        delta_why = (
            f"file: half the smallest largest indentation of {int(good.sum())} curves with a "
            f"contact point ({max_ind[good].min():.3g} m); set --qs-indentation-m to change"
        )
    else:
        delta, delta_why = float(qs_indentation_m), "option --qs-indentation-m"

    lines = [
        "# Scene derived from a measurement by `brushmap scene` "
        f"({_dt.date.today().isoformat()}). MODEL.md §9: the instrument and protocol come",
        "# from the file(s); everything not set here comes from the base scene (`base`).",
    ]
    for p in paths:
        lines.append(f"#   {p} (sha256 {_sha256(p)[:16]})")
    scene_name = name or paths[0].name.split(".")[0]
    base_ref = base
    if base not in BUILTIN_SCENES and base_dir is not None:
        try:
            base_ref = str(Path(base).resolve().relative_to(base_dir.resolve()))
        except ValueError:
            base_ref = str(Path(base).resolve())
    lines += [
        _line("name", scene_name, "option --name or the first file's name"),
        _line("base", base_ref, "option --base"),
        _line(
            "description",
            f"{modality} measurement of {len(curves)} curve(s) from {paths[0].name}",
            "brushmap scene",
        ),
        "",
        "[cantilever]",
        _line(
            "spring_constant_N_per_m",
            k,
            "file: 'spring constant' "
            + (
                "(one curve); "
                if len(curves) == 1
                else f"(median of {len(curves)} curves, all within 1 %); "
            )
            + "the beam's width follows from it",
        ),
    ]
    if lever == "lumped":
        lines.append(
            _line("model", "lumped", "MODEL.md §10: the file's k; no drag measured (no modulation)")
        )
    if contact_area_m2 is not None:
        lines.append(_line("contact_area_m2", contact_area_m2, "option --contact-area-m2"))
    elif tip.shape == "column":
        lines.append(
            f"# contact_area_m2 = {base_scene.cantilever.contact_area_m2!r} from the base scene: "
            "the file holds no tip geometry (--tip-radius-m or --contact-area-m2 set it)"
        )
    lines += tip.lines()
    if cell_length_m is not None:
        lines += ["", "[cell]", _line("cell_length_m", cell_length_m, "option --cell-length-m")]
    else:
        lines += [
            "",
            f"# [cell] cell_length_m = {base_scene.cell.cell_length_m!r} and area_ratio = "
            f"{base_scene.cell.area_ratio!r} from the base scene (--cell-length-m sets l_v)",
        ]
    lines += ["", "[measured]", _line("qs_indentation_m", delta, delta_why), *steric_lines[0]]
    if at_start:
        lines.append(
            f"# note: {at_start} of {len(curves)} curves touch the sample from the start of the "
            "approach (qc_flag contact_at_start): their contact point and indentation are "
            "extrapolated"
        )
    lines += ["", "[protocol]", _line("kind", "segmented", "a measured AFM protocol")]
    lines += [
        "",
        "[[protocol.segment]]",
        _line("type", "approach", f"file: the approach segment of the {modality} curves"),
        _line(
            "velocity_m_per_s",
            speed,
            f"file: median slope of the recorded approach height over {len(speeds)} curves "
            f"({min(speeds):.3g} to {max(speeds):.3g} m/s)",
        ),
        _line("sample_rate_Hz", rate, "file: recorded approach sample rate"),
    ]
    if has_setpoint:
        sp = _common([float(s) for s in setpoints], "protocol", "setpoint", owner)
        lines.append(_line("setpoint_N", sp, "file: 'setpoint' (the trigger force)"))
    else:
        t_left = []
        for c in curves:
            appr = c.segment == (1 if c.modality == "stress-relaxation" else 0)
            t = c.time[appr]
            t_left.append(float(t[-1] - t[0]))
        dur = float(np.median(t_left))
        lines.append(
            _line(
                "duration_s",
                dur,
                "file: the approach's duration (no trigger setpoint recorded; contact is "
                "taken at its start)",
            )
        )
    if modality in ("stress-relaxation", "creep-compliance"):
        i_hold = 2 if modality == "stress-relaxation" else 1
        holds = [c.time[c.segment == i_hold] for c in curves]
        holds = [t for t in holds if t.size > 1]
        if not holds:
            raise MeasuredFileError(f"{paths[0]}: the {modality} curves hold no pause segment")
        dur = float(np.median([t[-1] - t[0] + np.median(np.diff(t)) for t in holds]))
        fs = float(np.median([1.0 / np.median(np.diff(t)) for t in holds]))
        mode = "constant-height" if modality == "stress-relaxation" else "constant-force"
        lines += [
            "",
            "[[protocol.segment]]",
            _line("type", "pause", f"file: the hold segment of the {modality} curves"),
            _line("mode", mode, f"file: a {modality} hold"),
            _line("duration_s", dur, "file: recorded hold duration"),
            _line("sample_rate_Hz", fs, "file: recorded hold sample rate"),
        ]
    if not tip.lines():  # the steric fit's sphere, unless the tip options wrote [contact]
        lines += steric_lines[1]
    text = "\n".join(lines) + "\n"
    src = str((base_dir or Path.cwd()) / f"{scene_name}.toml")
    scene = loads_scene(text, src)
    eff = speed_spread_effect(scene, speeds)
    if eff > 1.0:  # NaN (not evaluated) is not refused
        raise MeasuredFileError(
            f"{paths[0]}: the approach speeds spread from {min(speeds):.3g} to "
            f"{max(speeds):.3g} m/s, which changes qs_force_N by {eff:.2g} noise sd at the "
            "base populations' median cells (more than 1): one scene cannot describe them"
        )
    text += (
        f"# approach speed spread {min(speeds):.3g} to {max(speeds):.3g} m/s "
        f"({(max(speeds) - min(speeds)) / speed:.1%} of the median): it changes qs_force_N "
        f"by at most {eff:.2g} noise sd at the base populations' median cells, so the "
        "median serves every curve\n"
    )
    return DerivedScene(text, loads_scene(text, src))


def speed_spread_effect(scene: Scene, speeds: Sequence[float]) -> float:
    """Largest change of ``qs_force_N``, in noise sd, when the approach runs at the slowest
    or fastest of ``speeds`` instead of the scene's (median) speed.

    Evaluated at the median cell of each of the scene's populations (its base's; none: 0)
    by the segmented steady route (the column's closed form or Lee–Radok), the noise sd
    of the scene's ``[noise]`` (:func:`brushmap.data.synthetic.noise.feature_noise_sd`). Decision:
    a spread that moves the channel by at most one noise sd is one protocol (the median
    describes every curve); a larger one is refused (issue 20 §5).
    """
    from dataclasses import replace

    from ...forward import cell as _cell
    from ...forward.segmented_steady import (
        approach_force_at_indentation,
        lee_radok_to_indentation,
        segmented_setup,
    )
    from ..synthetic.noise import feature_noise_sd

    pops = scene.populations
    if not pops or len(speeds) == 0 or min(speeds) == max(speeds):
        return 0.0  # one speed (a single curve): no spread to evaluate
    try:
        c = segmented_setup(scene)
    except ValueError:
        # a protocol the segmented steady route does not serve (e.g. a curved tip on an
        # approach without a trigger): the spread's effect cannot be evaluated, so it is
        # not refused on it; the TOML comment says "nan"
        return float("nan")

    def med(p, k):
        return p.params[k].median

    lv = scene.cell.cell_length_m
    lam = scene.cell.area_ratio
    K, lb, e0, e1, al = (
        np.array(v, dtype=float)
        for v in zip(
            *[
                (
                    lam * med(p, "brush_density_per_m2") * med(p, "brush_stiffness_N_per_m")
                    * med(p, "brush_length_m"),
                    med(p, "brush_length_m"),
                    med(p, "e0_Pa"),
                    med(p, "e1_Pa"),
                    med(p, "alpha_per_s"),
                )
                for p in pops
            ],
            strict=True,
        )
    )  # fmt: skip
    Ks = _cell.series_brush_modulus(K, lb, lv, scene.cell.series_strain)
    p1, q0, q1 = _cell.operators(Ks, e0, e1, al, lb, lv)
    L = lb + lv

    def force(v):
        cv = replace(c, velocity_m_per_s=float(v))
        if cv.is_column:
            return approach_force_at_indentation(p1, q0, q1, L, cv)
        return lee_radok_to_indentation(p1, q0, q1, L, cv, cv.qs_indentation_m)[0]

    F = force(c.velocity_m_per_s)
    sd = feature_noise_sd("qs_force_N", F, scene.noise)
    worst = 0.0
    for v in (min(speeds), max(speeds)):
        worst = max(worst, float(np.max(np.abs(force(v) - F) / sd)))
    return worst


#: Physical ranges of the steric options (those of the scene keys they write).
_TEMPERATURE_RANGE_K = (200.0, 400.0)
_RADIUS_RANGE_M = (1e-9, 1e-4)


def _steric_lines(brush_model, temperature_K, tip_radius_m) -> tuple[list[str], list[str]]:
    """``[measured]`` lines and the ``[contact]`` block of the steric brush fit (§13).

    Raises
    ------
    SceneError
        An unknown model, a steric model without a tip radius, a temperature or radius
        out of its physical range (naming the option).
    """
    if brush_model is None and temperature_K is None:
        return [], []
    model = brush_model or "none"
    if model not in ("none", "steric"):
        raise SceneError(f"brush_model {model!r}: expected none or steric")
    measured, contact = [], []
    if temperature_K is not None:
        lo, hi = _TEMPERATURE_RANGE_K
        if not (math.isfinite(temperature_K) and lo <= temperature_K <= hi):
            raise SceneError(
                f"temperature_K {temperature_K!r}: expected a temperature in [{lo:g}, {hi:g}] K"
            )
    if model == "steric":
        if tip_radius_m is None:
            raise SceneError(
                "brush_model 'steric': needs tip_radius_m (the steric law is for a sphere)"
            )
        lo, hi = _RADIUS_RANGE_M
        if not lo <= tip_radius_m <= hi:
            raise SceneError(
                f"tip_radius_m {tip_radius_m!r}: expected a sphere radius in [{lo:g}, {hi:g}] m"
            )
        measured.append(_line("brush_model", "steric", "option --brush-model"))
        contact = [
            "",
            "[contact]",
            _line("shape", "sphere", "option --brush-model steric: a spherical tip"),
            _line("radius_m", tip_radius_m, "option --tip-radius-m"),
        ]
    if temperature_K is not None:
        measured.append(_line("temperature_K", temperature_K, "option --temperature-K"))
    return measured, contact


def _geometry_lines(
    base_scene: Scene,
    tip: TipSpec,
    contact_area_m2: float | None,
    cell_length_m: float | None,
) -> tuple[list[str], list[str], list[str]]:
    """``[cantilever]`` contact-area line(s), the ``[contact]`` and the ``[cell]`` block."""
    if contact_area_m2 is not None:
        cant = [_line("contact_area_m2", contact_area_m2, "option --contact-area-m2")]
    elif tip.shape == "column":
        cant = [
            f"# contact_area_m2 = {base_scene.cantilever.contact_area_m2!r} from the base scene: "
            "the file holds no tip geometry (--tip-radius-m, --tip-shape or --contact-area-m2 "
            "set it)"
        ]
    else:
        cant = []
    if cell_length_m is not None:
        cell = ["", "[cell]", _line("cell_length_m", cell_length_m, "option --cell-length-m")]
    else:
        cell = [
            "",
            f"# [cell] cell_length_m = {base_scene.cell.cell_length_m!r} and area_ratio = "
            f"{base_scene.cell.area_ratio!r} from the base scene (--cell-length-m sets l_v)",
        ]
    return cant, tip.lines(), cell


def _derive_microrheology(
    path: Path,
    base: str,
    base_scene: Scene,
    *,
    tip: TipSpec,
    lever: str,
    contact_area_m2,
    cell_length_m,
    qs_indentation_m,
    name,
    base_dir,
) -> DerivedScene:
    """The scene of a microrheology file (approach, pause, modulation segments).

    Beyond what :func:`derive_scene` takes from force–distance files: every modulation
    segment (frequency, whole periods, sample rate and the *measured* excitation
    amplitude, the median over pixels of the height sensor's amplitude — not the
    header's set amplitude); the lever (MODEL.md §10) and its hydrodynamic drag; and the
    amplitude noise floor, the largest per-frequency median of the demodulation's
    standard errors (the file's own noise, tens of pm, not the 1.5 pm of the paper's 8 s
    records).

    The lever (decisions, measured by ``benchmarks/bench_lever.py``)
        ``lever = "lumped"`` (default): the file's k and the drag b on the base velocity
        (:mod:`brushmap.forward.lever`). b is the fit over the map
        (:func:`brushmap.data.afm.microrheology.fit_drag_coefficient`, the lumped lever's own
        response): on the shared map 3.04·10⁻⁶ ± 0.04·10⁻⁶ N s/m. The free-part
        hysteresis of approach and retract (:func:`free_part_drag`) gives
        8.9·10⁻⁶ ± 1.4·10⁻⁶ N s/m (quartiles 6.7–12·10⁻⁶, one curve negative): the free
        part's force is not flat (it rises by 25–140 pN before contact, more than the
        expected b·v ≈ 15 pN), so the hysteresis mixes the drag with that baseline and
        is 3× the modulations' value; the TOML comment gives both and takes the fit.
        ``lever = "beam"``: the base scene's DQM beam with the drag as distributed damping
        γ = 8c/(3l) (reproduces c ω/k to 0.1 % below 30 Hz).

    Channels (decision): with the lumped lever every modulation whose implied contact
    stiffness K(ω) = −(kX + iωb)/(1 + X) (X the measured ratio) has K′ > 0 in at least
    half the pixels — on the shared map all six (at 300 Hz K′ ≥ 1.7 mN/m in every pixel;
    the over-damped beam gave K′ < 0 there); with the beam those whose free-lever drag
    c ω/k is at most :data:`DRAG_MAX_FRACTION`. ``qs_force_N`` enters when the contact
    is a sphere, cone or pyramid (one contact law serves the approach at δ* and the
    modulations at the pause's indentation); a column has one constant S and leaves it
    out.
    """
    from .microrheology import fit_drag_coefficient, ratio_from_map, read_microrheology

    ds, prot = read_microrheology(path)
    max_ind = ds["max_indentation_m"].values.ravel()
    good = np.isfinite(max_ind) & (max_ind > 0)
    if not good.any():
        raise MeasuredFileError(f"{path}: no curve has a contact point; no scene can be derived")
    if qs_indentation_m is None:
        delta = _sig2(0.5 * float(max_ind[good].min()))
        delta_why = (
            f"file: half the smallest largest indentation of {int(good.sum())} curves "
            f"({max_ind[good].min():.3g} m); set --qs-indentation-m to change"
        )
    else:
        delta, delta_why = float(qs_indentation_m), "option --qs-indentation-m"
    freqs, ratio, ratio_se, k = ratio_from_map(ds)
    drag = fit_drag_coefficient(freqs, ratio, ratio_se, k)
    c = drag.drag_coefficient_N_s_per_m
    se = [float(np.nanmedian(ds[f"hf_amplitude_{_tag(f)}_se_m"].values)) for f in freqs]
    floor = max(se)
    cant, contact, cell = _geometry_lines(base_scene, tip, contact_area_m2, cell_length_m)
    kf = prot.spring_constant_N_per_m
    fit_why = (
        f"fitted over the map's {ratio.shape[0]} pixels x {len(freqs)} frequencies "
        f"(+- {drag.drag_coefficient_se_N_s_per_m:.2g}, chi2/dof {drag.chi2_per_dof:.2g})"
    )
    if lever == "lumped":
        try:
            hy = free_part_drag(path)
            hy_why = (
                f"; the free-part approach/retract hysteresis gives {hy.median_N_s_per_m:.2g} "
                f"+- {hy.se_N_s_per_m:.2g} (quartiles {hy.q25_N_s_per_m:.2g} to "
                f"{hy.q75_N_s_per_m:.2g}, {hy.n_curves} curves): the free part's force is not "
                "flat before contact, so it mixes the drag with the baseline; the fit is used"
            )
        except MeasuredFileError as e:
            hy_why = f"; no free-part hysteresis ({e})"
        lever_lines = [
            _line("model", "lumped", "MODEL.md §10: a measured scene's lever is lumped"),
            _line("drag_N_s_per_m", c, "file: drag on the base velocity " + fit_why + hy_why),
        ]
        w = 2 * np.pi * np.asarray(freqs)
        K = -(kf * ratio + 1j * w * c) / (1 + ratio)
        pos = np.mean(K.real > 0, axis=0)
        kept = [f for f, p in zip(freqs, pos, strict=True) if p >= 0.5]
        why_ch = (
            "the modulations whose implied contact stiffness K' = Re(-(kX + i w b)/(1 + X)) "
            "is > 0 in at least half the pixels under the lumped lever (min K' "
            + ", ".join(f"{f:g} Hz {np.min(K[:, j].real):.2g}" for j, f in enumerate(freqs))
            + " N/m)"
        )
    else:
        gamma = 8.0 * c / (3.0 * base_scene.cantilever.length_m)
        lever_lines = [
            _line(
                "damping_N_s_per_m2",
                gamma,
                f"file: hydrodynamic drag c = {c:.3g} N s/m {fit_why}, gamma = 8c/(3l) on "
                "the base scene's beam (option --lever beam)",
            )
        ]
        drag_ratio = c * 2 * np.pi * np.asarray(freqs) / kf
        kept = [f for f, r in zip(freqs, drag_ratio, strict=True) if r <= DRAG_MAX_FRACTION]
        why_ch = (
            f"the modulations whose free-lever drag c w/k is at most {DRAG_MAX_FRACTION:g} of "
            "the excitation (the beam's drag model is not good enough above)"
        )
    dropped = [f for f in freqs if f not in kept]
    channel_names = [n for f in kept for n in sweep_feature_names(f)]
    if tip.shape != "column":
        channel_names = ["qs_force_N", *channel_names]
        qs_why = (
            f"; qs_force_N enters: one {tip.shape} contact law serves the approach at delta* "
            "and the modulations at the pause's indentation"
        )
    else:
        qs_why = (
            "; qs_force_N is left out: it is read at delta* on the approach, where a column's "
            "one contact area is not the modulations' (add it to use it)"
        )
    lines = [
        "# Scene derived from a microrheology measurement by `brushmap scene` "
        f"({_dt.date.today().isoformat()}); MODEL.md §9.",
        f"#   {path} (sha256 {_sha256(path)[:16]})",
        _line("name", name or path.name.split(".")[0], "option --name or the file's name"),
        _line("base", base, "option --base"),
        _line(
            "description",
            f"microrheology map of {prot.n_curves} curves, {len(freqs)} frequencies",
            "brushmap scene",
        ),
        f"channels = [{', '.join(_fmt(n) for n in channel_names)}]  # {why_ch}"
        + (f" (left out: {', '.join(f'{f:g} Hz' for f in dropped)})" if dropped else "")
        + qs_why,
        "",
        "[cantilever]",
        _line("spring_constant_N_per_m", kf, "file: vDeflection force conversion"),
        *lever_lines,
        *cant,
        *contact,
        *cell,
        "",
        "[noise]",
        _line(
            "amplitude_m",
            floor,
            "file: largest per-frequency median standard error of the demodulated "
            "deflection ("
            + ", ".join(f"{f:g} Hz {v:.2g} m" for f, v in zip(freqs, se, strict=True))
            + ")",
        ),
        "",
        "[measured]",
        _line("qs_indentation_m", delta, delta_why),
        "",
        "[protocol]",
        _line("kind", "segmented", "a measured AFM protocol"),
        "",
        "[[protocol.segment]]",
        _line("type", "approach", "file: segment 0"),
        _line(
            "velocity_m_per_s",
            prot.approach_speed_measured_m_per_s,
            f"file: measured height (nominal {prot.approach_speed_nominal_m_per_s:g} m/s)",
        ),
        _line("setpoint_N", prot.trigger_force_N, "file: trigger setpoint x sensitivity x k"),
        _line("sample_rate_Hz", _approach_rate(path), "file: recorded approach sample rate"),
    ]
    if prot.pause_segment is not None:
        lines += [
            "",
            "[[protocol.segment]]",
            _line("type", "pause", f"file: segment {prot.pause_segment}"),
            _line("mode", prot.pause_mode, "file: the pause's feedback setting"),
            _line("duration_s", prot.pause_duration_s, "file: recorded pause duration"),
            _line("sample_rate_Hz", _pause_rate(path, prot.pause_segment), "file"),
        ]
    for m in prot.modulation:
        lines += [
            "",
            "[[protocol.segment]]",
            _line("type", "modulation", f"file: segment {m.segment}"),
            _line("frequency_Hz", m.frequency_Hz, "file"),
            _line(
                "amplitude_m",
                m.excitation_amplitude_m,
                "file: measured height amplitude, median over pixels "
                f"(set {m.set_amplitude_m:.3g} m)",
            ),
            _line("periods", int(m.n_periods), "file"),
            _line("sample_rate_Hz", m.sample_rate_Hz, "file"),
        ]
    text = "\n".join(lines) + "\n"
    scene = loads_scene(text, str((base_dir or Path.cwd()) / "microrheology.toml"))
    return DerivedScene(text, scene)


def _tag(f: float) -> str:
    from ...fields import frequency_tag

    return frequency_tag(f)


def _approach_rate(path: Path) -> float:
    from .jpk_archive import read_archive

    return float(read_archive(path)[0].segments[0].sample_rate_Hz)


def _pause_rate(path: Path, k: int) -> float:
    from .jpk_archive import read_archive

    return float(read_archive(path)[0].segments[k].sample_rate_Hz)


def leave_out_channels(
    derived: DerivedScene, keep: Sequence[str], note: str, base_dir: Path | None = None
) -> DerivedScene:
    """``derived`` with ``channels`` reduced to ``keep`` and the reason kept twice: on the
    ``channels`` line's comment and as ``[measured] left_out_note`` (which the reports
    show). The caller measures the reason (``brushmap.api.scene_from_file`` screens the
    channels by the prior predictive, :func:`brushmap.inference.domain.screen_channels`).
    """
    out, done_ch, done_m = [], False, False
    for line in derived.toml.splitlines():
        if not done_ch and line.startswith("channels = ["):
            comment = line.split("  # ", 1)[1] if "  # " in line else ""
            line = f"channels = [{', '.join(_fmt(n) for n in keep)}]  # {comment}" + (
                f"; left out by `brushmap scene`: {note}"
            )
            done_ch = True
        out.append(line)
        if not done_m and line.strip() == "[measured]":
            out.append(
                _line("left_out_note", note, "brushmap scene: why channels of the file are out")
            )
            done_m = True
    if not done_ch:
        raise ValueError("the derived scene has no channels line")
    if not done_m:
        out += ["", "[measured]", _line("left_out_note", note, "brushmap scene")]
    text = "\n".join(out) + "\n"
    src = str((base_dir or Path.cwd()) / f"{derived.scene.name}.toml")
    return DerivedScene(text, loads_scene(text, src))
