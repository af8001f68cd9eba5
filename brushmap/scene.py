"""Scenes: what a run needs, as typed, validated, frozen configuration.

A scene (MODEL.md §0) declares the instrument (cantilever), the protocol, the
solver settings, the default cell, which stages run and which channels are
wanted, and, for synthetic data, the populations and the feature-noise model.
It is read from TOML; the built-in scenes live in ``brushmap/scenes/*.toml``
and are examples of the format.

Every key is checked: an unknown key, a wrong type or a value out of range
raises :class:`SceneError` whose message names the file, the key and the
allowed range.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from .fields import FIELDS, parameter_names, sweep_feature_names

__all__ = [
    "BUILTIN_SCENES",
    "Cantilever",
    "CellDefaults",
    "Contact",
    "Noise",
    "ParamDistribution",
    "Population",
    "Protocol",
    "Scene",
    "SceneError",
    "Solver",
    "sweep_feature_names",
    "load_scene",
    "loads_scene",
    "scene_to_toml",
]

BUILTIN_SCENES = ("relaxation", "force-clamp", "sweep", "cervical")


class SceneError(ValueError):
    """A scene file or value is invalid; the message names the key and the range."""


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class Cantilever:
    """Euler–Bernoulli cantilever (Eq. 13) and tip contact (paper §4 defaults).

    ``quality_factor`` sets the background dissipation γ = m ω₁ / Q
    (Decision, MODEL.md §2) unless ``damping_N_s_per_m2`` gives γ directly.

    ``model`` is ``"beam"`` (the DQM Euler–Bernoulli beam of Eqs. 13–21, the paper's
    scenes, and a measured scene whose lever geometry and material are given) or
    ``"lumped"`` (MODEL.md §10, revised: a measured scene's lever is the file's spring
    constant ``spring_constant_N_per_m`` plus a drag ``drag_N_s_per_m`` on the lever's
    absolute velocity; valid well below the lever's resonance in liquid).
    """

    length_m: float = 200e-6
    width_m: float = 20e-6
    thickness_m: float = 0.8e-6
    youngs_modulus_Pa: float = 4.0e9
    density_kg_per_m3: float = 1190.0
    contact_area_m2: float = math.pi * (300e-9) ** 2
    quality_factor: float = 20.0
    damping_N_s_per_m2: float | None = None
    spring_constant_N_per_m: float | None = None
    model: str = "beam"
    drag_N_s_per_m: float | None = None

    def __post_init__(self) -> None:
        # A measured spring constant (Decision, MODEL.md §9): the beam keeps its length,
        # thickness and material and takes the width that gives k_c = 3EI/l³ = k, so its
        # mass per length scales with EI and its natural frequencies stay those of the
        # geometry (the files hold no resonance frequency).
        k = self.spring_constant_N_per_m
        if k is not None:
            width = 4.0 * k * self.length_m**3 / (self.youngs_modulus_Pa * self.thickness_m**3)
            object.__setattr__(self, "width_m", width)


#: Contact shapes (MODEL.md §10).
CONTACT_SHAPES = ("column", "sphere", "pyramid", "cone")


@dataclass(frozen=True)
class Contact:
    """Tip–cell contact (``[contact]``, MODEL.md §10).

    ``column`` is the paper's contact: constant area ``[cantilever] contact_area_m2``,
    uniform strain δ/(l_b + l_v); the default of the built-in scenes. ``sphere``
    (Hertz) takes ``radius_m``; ``cone`` (Sneddon) and ``pyramid`` (four-sided,
    Bilodeau) take ``half_angle_deg`` (face angle for the pyramid). ``poisson_ratio``
    ν enters E* = E/(1 − ν²) of the non-column shapes (default 0.5, incompressible).
    The laws are in :mod:`brushmap.forward.contact`.
    """

    shape: str = "column"
    radius_m: float | None = None
    half_angle_deg: float | None = None
    poisson_ratio: float = 0.5


#: Segment types of a ``segmented`` protocol (measured AFM protocols, MODEL.md §9).
SEGMENT_TYPES = ("approach", "pause", "modulation")
#: Pause modes: the piezo height held (relaxation) or the force held by feedback (creep).
PAUSE_MODES = ("constant-height", "constant-force")


@dataclass(frozen=True)
class Segment:
    """One segment of a measured AFM protocol (``[[protocol.segment]]``, MODEL.md §9).

    ``approach``
        the piezo moves toward the sample at ``velocity_m_per_s`` (> 0) from the contact
        point until the force reaches ``setpoint_N`` (the instrument's trigger) or for
        ``duration_s``.
    ``pause``
        ``duration_s`` at constant height (``mode = "constant-height"``: stress
        relaxation) or at constant force (``"constant-force"``, feedback on: creep; the
        force is held at the approach's setpoint).
    ``modulation``
        the piezo height (the cantilever's fixed end) oscillates as A sin 2πft about its
        height at the segment start, ``amplitude_m`` A (the *measured* excitation),
        ``frequency_Hz`` f, for ``periods`` whole periods.

    ``sample_rate_Hz`` is the segment's own sampling rate.
    """

    type: str
    sample_rate_Hz: float
    duration_s: float | None = None
    velocity_m_per_s: float | None = None
    setpoint_N: float | None = None
    mode: str | None = None
    frequency_Hz: float | None = None
    amplitude_m: float | None = None
    periods: int | None = None

    @property
    def record_s(self) -> float:
        """Duration of the segment [s] (a modulation: its whole periods)."""
        if self.type == "modulation":
            return self.periods / self.frequency_Hz
        return float(self.duration_s) if self.duration_s is not None else math.nan

    @property
    def n_samples(self) -> int:
        return int(round(self.record_s * self.sample_rate_Hz))


@dataclass(frozen=True)
class Protocol:
    """Loading protocol (MODEL.md §4).

    ``kind`` is ``relaxation`` (step ``step_m`` at t = 0, no dithering, closed
    form), ``force-clamp`` (ramp z₀ + v t and dithering A sin 2πft of the fixed
    end), ``sweep`` (force-clamp repeated at each of ``dither_frequency_Hz``) or
    ``segmented`` (a measured AFM protocol: the ``segments`` in order, MODEL.md §9;
    the other keys are unused).
    """

    kind: str = "force-clamp"
    step_m: float = 0.0
    velocity_m_per_s: float = 25e-9
    dither_amplitude_m: float = 10e-9
    dither_frequency_Hz: tuple[float, ...] = (100.0,)
    record_s: float = 8.0
    sample_rate_Hz: float = 2000.0
    band_Hz: float = 200.0
    segments: tuple[Segment, ...] = ()

    @property
    def n_samples(self) -> int:
        return int(round(self.record_s * self.sample_rate_Hz))

    @property
    def dynamic(self) -> bool:
        return self.kind in ("force-clamp", "sweep") or any(
            s.type == "modulation" for s in self.segments
        )

    @property
    def modulations(self) -> tuple[Segment, ...]:
        """The modulation segments of a segmented protocol, in order."""
        return tuple(s for s in self.segments if s.type == "modulation")


@dataclass(frozen=True)
class Solver:
    """Numerical settings. ``route`` is the default route for dynamic features:
    ``auto`` (steady where valid, exact elsewhere; MODEL.md §5), ``steady``,
    ``exact`` or ``reference``."""

    dqm_points: int = 9
    route: str = "auto"
    rtol: float = 1e-8
    atol_m: float = 1e-16
    max_steps: int = 2_000_000


@dataclass(frozen=True)
class CellDefaults:
    """Parameters a table may leave out (MODEL.md §1, §3). Default cell: the
    normal cervical brush on a JJ012 intracellular structure.

    Two scene-wide choices of the cell law (MODEL.md §3): ``series_strain`` —
    ``"printed"`` (Eq. 8 as printed) or ``"consistent"`` (Eq. 5 carried through);
    ``critical_brush_strain_tensile`` — the brush strain beyond which a stretched
    brush enters stage 2 (``None``: the law is symmetric, the cell's own ε_c;
    ``inf``: tension stays in stage 1).

    ``intracellular`` — ``"sls"`` (Eqs. 2–3) or ``"power_law"`` (MODEL.md §12);
    ``max_indentation_fraction`` — the largest indentation over l_b + l_v a protocol or
    a measured curve may reach and stay inside the small-strain model (MODEL.md §11).

    The power law's ``power_law_modulus_Pa`` (E₀), ``power_law_exponent`` (β) and
    ``newtonian_viscosity_Pa_s`` (μ) are ``None`` for an SLS cell (they may not be given
    then, and an SLS scene's TOML and tables stay as they were) and default to
    :data:`POWER_LAW_DEFAULTS` for ``intracellular = "power_law"``.
    """

    brush_density_per_m2: float = 300e12
    brush_stiffness_N_per_m: float = 0.01
    brush_length_m: float = 2.4e-6
    brush_stiffness_stage2_N_per_m: float | None = None
    critical_brush_strain: float = math.inf
    short_brush_density_per_m2: float = 0.0
    short_brush_length_m: float = 0.0
    area_ratio: float = 1e-4
    cell_length_m: float = 8e-6
    e0_Pa: float = 230.0
    e1_Pa: float = 210.0
    alpha_per_s: float = 0.125
    series_strain: str = "printed"
    critical_brush_strain_tensile: float | None = None
    intracellular: str = "sls"
    max_indentation_fraction: float = 0.2
    power_law_modulus_Pa: float | None = None
    power_law_exponent: float | None = None
    newtonian_viscosity_Pa_s: float | None = None

    def __post_init__(self):
        if self.intracellular != "power_law":
            return
        for k, v in POWER_LAW_DEFAULTS.items():
            if getattr(self, k) is None:
                object.__setattr__(self, k, v)

    @property
    def power_law(self) -> bool:
        """True for ``intracellular = "power_law"`` (MODEL.md §12)."""
        return self.intracellular == "power_law"


#: Defaults of the intracellular power law (MODEL.md §12), used where a power-law scene
#: leaves them out. **Decision:** E₀ = 300 Pa — the relaxation modulus at 1 s of the
#: default SLS (e₀ + e₁e^{−α·1 s} ≈ 415 Pa) and the shared microrheology map's E′ at
#: 1 Hz (≈ 200 Pa, Hertz-linearised, R = 5 µm) bracket it; β = 0.15 — E′ of that map
#: rises ≈ ω^0.14 (MODEL.md §12) and cells cluster at β ≈ 0.1–0.3 (Fabry et al. 2001);
#: μ = 0 — no Newtonian term unless the scene asks for one (it matters above ≈ 100 Hz).
POWER_LAW_DEFAULTS = {
    "power_law_modulus_Pa": 300.0,
    "power_law_exponent": 0.15,
    "newtonian_viscosity_Pa_s": 0.0,
}
#: The ``[cell]`` keys of the power law (given only with ``intracellular = "power_law"``).
POWER_LAW_KEYS = tuple(POWER_LAW_DEFAULTS)


@dataclass(frozen=True)
class ParamDistribution:
    """Log-normal distribution of one parameter: median and σ of its log.

    ``sigma_log = 0`` is a fixed value. ``mean``/``sd`` in the TOML are
    moment-matched to a log-normal (MODEL.md §7: e₀ = 230 ± 150 Pa).
    """

    median: float
    sigma_log: float = 0.0


@dataclass(frozen=True)
class Population:
    """One class of synthetic cells (MODEL.md §7)."""

    label: str
    prior: float
    params: dict[str, ParamDistribution] = field(default_factory=dict)


@dataclass(frozen=True)
class Noise:
    """Feature measurement noise: relative part plus absolute floors (MODEL.md §7)."""

    relative: float = 0.02
    force_N: float = 1e-14
    amplitude_m: float = 1.5e-12
    phase_rad: float = 1e-3
    frequency_Hz: float = 0.125
    rate_per_s: float = 0.0


@dataclass(frozen=True)
class Measured:
    """How measured curves are featurised: ``qs_indentation_m`` is the indentation at
    which ``qs_force_N`` is read (``None``: at the end of the approach);
    ``brush_model`` — ``"none"`` or ``"steric"`` (the steric brush fit of each approach,
    MODEL.md §13) at ``temperature_K``; ``left_out_note`` — why channels the file
    gives are not in ``channels`` (written by ``brushmap scene``, shown by the reports;
    ``None``: none left out, or no reason recorded)."""

    qs_indentation_m: float | None = None
    brush_model: str = "none"
    temperature_K: float = 310.15
    left_out_note: str | None = None


@dataclass(frozen=True)
class Scene:
    """A complete, validated scene."""

    name: str
    description: str = ""
    stages: tuple[str, ...] = ("forward",)
    channels: tuple[str, ...] = ()
    cantilever: Cantilever = field(default_factory=Cantilever)
    contact: Contact = field(default_factory=Contact)
    protocol: Protocol = field(default_factory=Protocol)
    solver: Solver = field(default_factory=Solver)
    cell: CellDefaults = field(default_factory=CellDefaults)
    noise: Noise = field(default_factory=Noise)
    populations: tuple[Population, ...] = ()
    measured: Measured = field(default_factory=Measured)
    map_cancer_fraction: float = 0.3
    map_correlation_px: float = 6.0
    source: str = "<built-in>"

    @property
    def features(self) -> tuple[str, ...]:
        """Feature names this scene produces (its channels, or all the protocol gives)."""
        all_f = protocol_features(self.protocol)
        return self.channels if self.channels else all_f

    def with_protocol(self, **kw: Any) -> Scene:
        return replace(self, protocol=replace(self.protocol, **kw))

    def with_solver(self, **kw: Any) -> Scene:
        return replace(self, solver=replace(self.solver, **kw))

    def with_cantilever(self, **kw: Any) -> Scene:
        return replace(self, cantilever=replace(self.cantilever, **kw))

    def with_contact(self, **kw: Any) -> Scene:
        return replace(self, contact=replace(self.contact, **kw))


def protocol_features(p: Protocol) -> tuple[str, ...]:
    """All features a protocol can give (MODEL.md §6)."""
    if p.kind == "relaxation":
        return ("relax_force_initial_N", "relax_force_final_N", "relax_rate_per_s", "qs_force_N")
    if p.kind == "force-clamp":
        return (
            "qs_force_N",
            "hf_amplitude_m",
            "hf_phase_rad",
            "lf_amplitude_m",
            "peak_interval_Hz",
        )
    out: list[str] = ["qs_force_N"]
    if p.kind == "segmented":
        segs = p.segments
        if len(segs) > 1 and segs[1].type == "pause" and segs[1].mode == "constant-height":
            out = ["relax_force_initial_N", "relax_force_final_N", "relax_rate_per_s", *out]
        for m in p.modulations:
            out.extend(sweep_feature_names(m.frequency_Hz))
        return tuple(out)
    for f in p.dither_frequency_Hz:
        out.extend(sweep_feature_names(f))
    return tuple(out)


# --------------------------------------------------------------------------- validation
def _err(src: str, key: str, msg: str) -> SceneError:
    return SceneError(f"{src}: [{key}] {msg}")


def _number(
    src: str,
    key: str,
    v: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    allow_inf: bool = False,
) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(src, key, f"must be a number, got {type(v).__name__} {v!r}")
    x = float(v)
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise _err(src, key, f"must be finite, got {x!r}")
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    rng = f"{'(' if lo_open else '['}{lo_s}, {hi_s}]"
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise _err(src, key, f"= {x!r} is out of range; expected {rng}")
    if hi is not None and x > hi:
        raise _err(src, key, f"= {x!r} is out of range; expected {rng}")
    return x


def _section(src: str, name: str, cls: type, data: Any, ranges: dict[str, dict]) -> Any:
    if not isinstance(data, dict):
        raise _err(src, name, f"must be a table, got {type(data).__name__}")
    if cls is Protocol and "segments" in data:
        raise _err(src, "protocol.segments", "write segments as [[protocol.segment]] tables")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise _err(
            src,
            f"{name}.{unknown[0]}",
            f"unknown key; known keys of [{name}]: {', '.join(sorted(known))}",
        )
    out = {}
    for k, v in data.items():
        key = f"{name}.{k}"
        spec = ranges.get(k, {})
        default = getattr(cls(), k) if cls is not Population else None
        if isinstance(default, str):
            if not isinstance(v, str):
                raise _err(src, key, f"must be a string, got {v!r}")
            choices = spec.get("choices")
            if choices and v not in choices:
                raise _err(src, key, f"= {v!r}; expected one of {', '.join(choices)}")
            out[k] = v
        elif isinstance(default, tuple):
            vals = v if isinstance(v, list) else [v]
            if not vals:
                raise _err(src, key, "must not be empty")
            out[k] = tuple(_number(src, key, x, **spec) for x in vals)
        elif isinstance(default, int) and not isinstance(default, bool):
            if isinstance(v, bool) or not isinstance(v, int):
                raise _err(src, key, f"must be an integer, got {v!r}")
            _number(src, key, v, **spec)
            out[k] = int(v)
        else:
            out[k] = _number(src, key, v, **spec)
    return cls(**out)


def _registry_range(name: str) -> dict:
    """``_number`` keywords of a registered field's range (brushmap.fields, the one place)."""
    f = FIELDS[name]
    return {
        "lo": None if math.isinf(f.lo) else f.lo,
        "hi": None if math.isinf(f.hi) else f.hi,
        "lo_open": f.lo_open,
        "allow_inf": f.posinf_ok,
    }


_POS = {"lo": 0.0, "lo_open": True}
_CANT_RANGES = {
    "length_m": _POS,
    "width_m": _POS,
    "thickness_m": _POS,
    "youngs_modulus_Pa": _POS,
    "density_kg_per_m3": _POS,
    "contact_area_m2": _registry_range("contact_area_m2"),
    "quality_factor": {"lo": 0.0, "lo_open": True, "hi": 1e9},
    "damping_N_s_per_m2": {"lo": 0.0},
    "spring_constant_N_per_m": _registry_range("spring_constant_N_per_m"),
    "model": {"choices": ("beam", "lumped")},
    "drag_N_s_per_m": {"lo": 0.0, "hi": 1.0},
}
#: ``[contact]`` ranges (MODEL.md §10), the registry's (the CLI's tip options check the
#: same entries): AFM tips from a 1 nm apex to a 100 µm colloidal probe; half-angles of
#: real cones and pyramids; Poisson's ratio of a solid.
_CONTACT_RANGES = {
    "shape": {"choices": CONTACT_SHAPES},
    "radius_m": _registry_range("tip_radius_m"),
    "half_angle_deg": _registry_range("tip_half_angle_deg"),
    "poisson_ratio": _registry_range("poisson_ratio"),
}
_PROT_RANGES = {
    "kind": {"choices": ("relaxation", "force-clamp", "sweep", "segmented")},
    "step_m": {"lo": -1e-5, "hi": 1e-5},
    "velocity_m_per_s": {"lo": -1e-4, "hi": 1e-4},
    "dither_amplitude_m": {"lo": 0.0, "hi": 1e-6},
    "dither_frequency_Hz": {"lo": 0.0, "lo_open": True},
    "record_s": {"lo": 0.0, "lo_open": True, "hi": 1e5},
    "sample_rate_Hz": {"lo": 0.0, "lo_open": True, "hi": 1e8},
    "band_Hz": {"lo": 0.0, "lo_open": True},
}
_SOLVER_RANGES = {
    "dqm_points": {"lo": 5, "hi": 61},
    "route": {"choices": ("auto", "steady", "exact", "reference")},
    "rtol": {"lo": 1e-14, "hi": 1e-2},
    "atol_m": {"lo": 0.0, "lo_open": True},
    "max_steps": {"lo": 1},
}


#: ``[cell]`` ranges: the registry's (brushmap.fields), the one place they are written.
_CELL_RANGES = {
    **{name: _registry_range(name) for name in parameter_names()},
    # scene-wide choices of the cell law (not per-cell columns)
    "series_strain": {"choices": ("printed", "consistent")},
    "critical_brush_strain_tensile": {"lo": 0.0, "lo_open": True, "allow_inf": True},
    "intracellular": {"choices": ("sls", "power_law")},
    "max_indentation_fraction": {"lo": 0.0, "lo_open": True, "hi": 1.0},
    # the power law (MODEL.md §12): E₀ > 0, β in [0, 1) (the open end checked in
    # _check_power_law), μ ≥ 0
    "power_law_modulus_Pa": {"lo": 0.0, "lo_open": True, "hi": 1e12},
    "power_law_exponent": {"lo": 0.0, "hi": 1.0},
    "newtonian_viscosity_Pa_s": {"lo": 0.0, "hi": 1e9},
}


def _check_power_law(src: str, data: Any, cell: CellDefaults) -> None:
    """The power-law keys of ``[cell]``: only with ``intracellular = "power_law"``, and
    β < 1 (β = 1 is a liquid: Γ(1 − β) diverges)."""
    given = [k for k in POWER_LAW_KEYS if isinstance(data, dict) and k in data]
    if given and not cell.power_law:
        raise _err(
            src,
            f"cell.{given[0]}",
            "is a parameter of the power law; give it with [cell] intracellular = "
            "'power_law' (this scene's cell is the SLS)",
        )
    b = cell.power_law_exponent
    if b is not None and not b < 1.0:
        raise _err(src, "cell.power_law_exponent", f"= {b!r} is out of range; expected [0, 1)")


_NOISE_RANGES = {
    k: {"lo": 0.0}
    for k in ("relative", "force_N", "amplitude_m", "phase_rad", "frequency_Hz", "rate_per_s")
}

_TOP_KEYS = {
    "base",
    "name",
    "description",
    "stages",
    "channels",
    "cantilever",
    "contact",
    "protocol",
    "solver",
    "cell",
    "noise",
    "population",
    "map",
    "measured",
}
_STAGES = ("forward", "inference", "classify")


_SEGMENT_RANGES = {
    "sample_rate_Hz": {"lo": 0.0, "lo_open": True, "hi": 1e8},
    "duration_s": {"lo": 0.0, "lo_open": True, "hi": 1e5},
    "velocity_m_per_s": {"lo": 0.0, "lo_open": True, "hi": 1e-3},
    "setpoint_N": {"lo": 0.0, "lo_open": True, "hi": 1e-3},
    "frequency_Hz": {"lo": 0.0, "lo_open": True, "hi": 1e7},
    "amplitude_m": {"lo": 0.0, "lo_open": True, "hi": 1e-5},
    "periods": {"lo": 1, "hi": 1e7},
}
_SEGMENT_NEEDS = {
    "approach": ("velocity_m_per_s",),
    "pause": ("duration_s", "mode"),
    "modulation": ("frequency_Hz", "amplitude_m", "periods"),
}


def _segments(src: str, data: Any) -> tuple[Segment, ...]:
    """Parse ``[[protocol.segment]]`` tables (each key checked, messages name the index)."""
    if not isinstance(data, list) or not data:
        raise _err(src, "protocol.segment", "must be a non-empty array of tables")
    out = []
    known = {f.name for f in fields(Segment)}
    for i, body in enumerate(data):
        key = f"protocol.segment[{i}]"
        if not isinstance(body, dict):
            raise _err(src, key, "must be a table")
        unknown = sorted(set(body) - known)
        if unknown:
            raise _err(
                src, f"{key}.{unknown[0]}", f"unknown key; known: {', '.join(sorted(known))}"
            )
        kind = body.get("type")
        if kind not in SEGMENT_TYPES:
            raise _err(
                src, f"{key}.type", f"= {kind!r}; expected one of {', '.join(SEGMENT_TYPES)}"
            )
        if "sample_rate_Hz" not in body:
            raise _err(src, f"{key}.sample_rate_Hz", "is required")
        vals: dict[str, Any] = {"type": kind}
        for k, v in body.items():
            if k == "type":
                continue
            if k == "mode":
                if v not in PAUSE_MODES:
                    raise _err(
                        src, f"{key}.mode", f"= {v!r}; expected one of {', '.join(PAUSE_MODES)}"
                    )
                vals[k] = v
            elif k == "periods":
                if isinstance(v, bool) or not isinstance(v, int):
                    raise _err(src, f"{key}.periods", f"must be an integer, got {v!r}")
                vals[k] = int(_number(src, f"{key}.periods", v, **_SEGMENT_RANGES["periods"]))
            else:
                vals[k] = _number(src, f"{key}.{k}", v, **_SEGMENT_RANGES[k])
        for need in _SEGMENT_NEEDS[kind]:
            if need not in vals:
                raise _err(src, f"{key}.{need}", f"is required for a {kind} segment")
        if kind == "approach" and ("setpoint_N" in vals) == ("duration_s" in vals):
            raise _err(
                src,
                f"{key}.setpoint_N",
                "an approach ends at setpoint_N or after duration_s (exactly one)",
            )
        seg = Segment(**vals)
        if kind == "modulation":
            fs, f = seg.sample_rate_Hz, seg.frequency_Hz
            if f >= fs / 2:
                raise _err(
                    src, f"{key}.frequency_Hz", f"= {f:g} Hz is at or above Nyquist ({fs / 2:g} Hz)"
                )
            n = seg.record_s * fs
            if abs(n - round(n)) > 1e-6 * max(1.0, n) or round(n) < 8:
                raise _err(
                    src,
                    f"{key}.periods",
                    f"{seg.periods} periods of {f:g} Hz at {fs:g} Hz are {n:g} samples; "
                    "need a whole number ≥ 8",
                )
        out.append(seg)
    freqs = [sg.frequency_Hz for sg in out if sg.type == "modulation"]
    dup = sorted({f for f in freqs if freqs.count(f) > 1})
    if dup:
        i = [k for k, sg in enumerate(out) if sg.frequency_Hz == dup[0]][1]
        raise _err(
            src,
            f"protocol.segment[{i}].frequency_Hz",
            f"= {dup[0]:g} Hz repeats an earlier modulation (their channels would share a name)",
        )
    if out[0].type != "approach":
        raise _err(src, "protocol.segment[0].type", "a measured protocol starts with an approach")
    if any(s.type == "approach" for s in out[1:]):
        raise _err(src, "protocol.segment", "only the first segment may be an approach")
    held = [i for i, s in enumerate(out) if s.type == "pause" and s.mode == "constant-force"]
    if held and out[0].setpoint_N is None:
        raise _err(
            src,
            f"protocol.segment[{held[0]}].mode",
            "a constant-force pause holds the approach's setpoint_N, which segment 0 lacks",
        )
    return tuple(out)


def check_protocol(p: Protocol, src: str = "<scene>") -> None:
    """Cross-field checks of a protocol (Nyquist, whole periods, record length)."""
    if p.kind == "segmented":
        if not p.segments:
            raise _err(
                src, "protocol.segment", "a segmented protocol needs [[protocol.segment]] tables"
            )
        return
    if p.segments:
        raise _err(
            src, "protocol.segment", f"segments belong to kind = 'segmented', not {p.kind!r}"
        )
    fs, T = p.sample_rate_Hz, p.record_s
    n = T * fs
    if abs(n - round(n)) > 1e-6 * max(1.0, n) or round(n) < 8:
        raise _err(
            src,
            "protocol.record_s",
            f"record_s × sample_rate_Hz = {n:g} must be a whole number of samples ≥ 8",
        )
    if not p.dynamic:
        return
    nyq = fs / 2
    if p.band_Hz > nyq:
        raise _err(src, "protocol.band_Hz", f"= {p.band_Hz:g} exceeds Nyquist {nyq:g} Hz")
    for f in p.dither_frequency_Hz:
        if f >= nyq:
            raise _err(
                src,
                "protocol.dither_frequency_Hz",
                f"= {f:g} Hz is at or above Nyquist (sample_rate_Hz/2 = {nyq:g} Hz)",
            )
        if f > p.band_Hz:
            raise _err(
                src,
                "protocol.dither_frequency_Hz",
                f"= {f:g} Hz lies above band_Hz = {p.band_Hz:g}",
            )
        periods = T * f
        if periods < 4:
            raise _err(
                src,
                "protocol.record_s",
                f"= {T:g} s holds {periods:g} periods of {f:g} Hz; need at least 4",
            )
        if abs(periods - round(periods)) > 1e-6 * periods:
            raise _err(
                src,
                "protocol.record_s",
                f"= {T:g} s must hold a whole number of {f:g} Hz periods "
                f"(rectangular window, MODEL.md §6); it holds {periods:g}",
            )
    if p.kind == "force-clamp" and len(p.dither_frequency_Hz) != 1:
        raise _err(
            src,
            "protocol.dither_frequency_Hz",
            "a force-clamp protocol has one frequency; use kind = 'sweep' for several",
        )


def _distribution(src: str, key: str, v: Any) -> ParamDistribution:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return ParamDistribution(_number(src, key, v, lo=0.0), 0.0)
    if not isinstance(v, dict):
        raise _err(src, key, "must be a number or a table {median, sigma_log} or {mean, sd}")
    ks = set(v)
    if ks <= {"median", "sigma_log"} and "median" in ks:
        return ParamDistribution(
            _number(src, key + ".median", v["median"], lo=0.0),
            _number(src, key + ".sigma_log", v.get("sigma_log", 0.0), lo=0.0, hi=5.0),
        )
    if ks == {"mean", "sd"}:
        m = _number(src, key + ".mean", v["mean"], lo=0.0, lo_open=True)
        s = _number(src, key + ".sd", v["sd"], lo=0.0)
        s2 = math.log1p((s / m) ** 2)
        return ParamDistribution(m / math.sqrt(1 + (s / m) ** 2), math.sqrt(s2))
    raise _err(src, key, f"keys {sorted(ks)}; expected {{median, sigma_log}} or {{mean, sd}}")


#: Parameters a ``[population.<class>]`` table may give: the registry's parameters.
POPULATION_PARAMS = parameter_names()


def _populations(src: str, data: Any) -> tuple[Population, ...]:
    if not isinstance(data, dict) or not data:
        raise _err(src, "population", "must be a table of classes, e.g. [population.normal]")
    out = []
    for label, body in data.items():
        key = f"population.{label}"
        if not isinstance(body, dict):
            raise _err(src, key, "must be a table")
        body = dict(body)
        prior = _number(src, key + ".prior", body.pop("prior", 1.0 / len(data)), lo=0.0, hi=1.0)
        params = {}
        for k, v in body.items():
            if k not in POPULATION_PARAMS:
                raise _err(
                    src, f"{key}.{k}", f"unknown parameter; known: {', '.join(POPULATION_PARAMS)}"
                )
            params[k] = _distribution(src, f"{key}.{k}", v)
        out.append(Population(label=label, prior=prior, params=params))
    total = sum(p.prior for p in out)
    if abs(total - 1.0) > 1e-9:
        raise _err(src, "population", f"class priors sum to {total:g}; they must sum to 1")
    return tuple(out)


def scene_from_dict(data: dict[str, Any], src: str = "<scene>") -> Scene:
    """Build and validate a :class:`Scene` from parsed TOML."""
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise _err(
            src, unknown[0], f"unknown key; known top-level keys: {', '.join(sorted(_TOP_KEYS))}"
        )
    name = data.get("name", Path(src).stem)
    if not isinstance(name, str):
        raise _err(src, "name", "must be a string")
    stages = data.get("stages", ["forward"])
    if not isinstance(stages, list) or not all(s in _STAGES for s in stages):
        raise _err(src, "stages", f"= {stages!r}; expected a list drawn from {', '.join(_STAGES)}")
    cant = _section(src, "cantilever", Cantilever, data.get("cantilever", {}), _CANT_RANGES)
    if cant.model == "lumped" and cant.spring_constant_N_per_m is None:
        raise _err(
            src,
            "cantilever.spring_constant_N_per_m",
            'is required by a lumped lever (model = "lumped", MODEL.md §10)',
        )
    contact = _section(src, "contact", Contact, data.get("contact", {}), _CONTACT_RANGES)
    _check_contact(contact, src)
    prot_data = data.get("protocol", {})
    segs: tuple[Segment, ...] = ()
    if isinstance(prot_data, dict) and "segment" in prot_data:
        prot_data = dict(prot_data)
        segs = _segments(src, prot_data.pop("segment"))
    prot = _section(src, "protocol", Protocol, prot_data, _PROT_RANGES)
    prot = replace(prot, segments=segs)
    check_protocol(prot, src)
    solver = _section(src, "solver", Solver, data.get("solver", {}), _SOLVER_RANGES)
    cell = _section(src, "cell", CellDefaults, data.get("cell", {}), _CELL_RANGES)
    _check_power_law(src, data.get("cell", {}), cell)
    noise = _section(src, "noise", Noise, data.get("noise", {}), _NOISE_RANGES)
    pops = _populations(src, data["population"]) if "population" in data else ()
    measured_data = data.get("measured", {})
    note = None
    if isinstance(measured_data, dict) and "left_out_note" in measured_data:
        measured_data = dict(measured_data)
        note = measured_data.pop("left_out_note")
        if not isinstance(note, str):
            raise _err(src, "measured.left_out_note", f"must be a string, got {note!r}")
    measured = _section(
        src,
        "measured",
        Measured,
        measured_data,
        {
            "qs_indentation_m": _registry_range("qs_indentation_m"),
            "brush_model": {"choices": ("none", "steric")},
            "temperature_K": _registry_range("temperature_K"),
        },
    )
    if note is not None:
        measured = replace(measured, left_out_note=note)
    mp = data.get("map", {})
    if not isinstance(mp, dict) or set(mp) - {"cancer_fraction", "correlation_px"}:
        raise _err(src, "map", "keys: cancer_fraction, correlation_px")
    frac = _number(src, "map.cancer_fraction", mp.get("cancer_fraction", 0.3), lo=0.0, hi=1.0)
    corr = _number(src, "map.correlation_px", mp.get("correlation_px", 6.0), lo=0.0)
    if prot.kind == "segmented" and measured.qs_indentation_m is None:
        raise _err(
            src,
            "measured.qs_indentation_m",
            "is required by a segmented (measured) protocol: qs_force_N is read at a stated "
            "indentation, never at the trigger setpoint (MODEL.md §9)",
        )
    all_f = protocol_features(prot)
    channels = data.get("channels", [])
    if not isinstance(channels, list) or any(c not in all_f for c in channels):
        raise _err(src, "channels", f"= {channels!r}; this protocol gives {', '.join(all_f)}")
    desc = data.get("description", "")
    return Scene(
        name=name,
        description=str(desc),
        stages=tuple(stages),
        channels=tuple(channels),
        cantilever=cant,
        contact=contact,
        protocol=prot,
        solver=solver,
        cell=cell,
        noise=noise,
        populations=pops,
        measured=measured,
        map_cancer_fraction=frac,
        map_correlation_px=corr,
        source=src,
    )


def _check_contact(c: Contact, src: str) -> None:
    """The keys a contact shape needs (MODEL.md §10), and none it cannot use."""
    if c.shape == "sphere" and c.radius_m is None:
        raise _err(src, "contact.radius_m", 'is required by shape = "sphere"')
    if c.shape in ("cone", "pyramid") and c.half_angle_deg is None:
        raise _err(src, "contact.half_angle_deg", f'is required by shape = "{c.shape}"')
    if c.shape != "sphere" and c.radius_m is not None:
        raise _err(src, "contact.radius_m", f'is for shape = "sphere", not "{c.shape}"')
    if c.shape not in ("cone", "pyramid") and c.half_angle_deg is not None:
        raise _err(
            src,
            "contact.half_angle_deg",
            f'is for shape = "cone" or "pyramid", not "{c.shape}"',
        )


def _read_scene_dict(name_or_path: str | Path, base_dir: Path | None = None) -> tuple[dict, str]:
    """Parsed TOML of a built-in scene or a file, and its source name (no inheritance)."""
    s = str(name_or_path)
    if s in BUILTIN_SCENES:
        text = resources.files("brushmap").joinpath(f"scenes/{s}.toml").read_text()
        src = f"<built-in scene {s}>"
    else:
        p = Path(s)
        if base_dir is not None and not p.is_absolute():
            p = base_dir / p
        if p.suffix.lower() != ".toml" and not p.exists():
            raise SceneError(
                f"unknown scene {s!r}: built-in scenes are "
                f"{', '.join(BUILTIN_SCENES)}, or give a path to a .toml file"
            )
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise SceneError(f"{p}: not a UTF-8 text file (a scene is TOML text)") from None
        except OSError as e:
            raise SceneError(f"{p}: cannot read scene file ({e.strerror or e})") from None
        src = str(p)
    try:
        return tomllib.loads(text), src
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SceneError(f"{src}: not valid TOML ({e})") from None


def merge_scene_dicts(base: dict, over: dict) -> dict:
    """``over`` on top of ``base``: tables merge key by key (recursively), everything
    else — numbers, strings, arrays, arrays of tables — is replaced."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge_scene_dicts(out[k], v)
        else:
            out[k] = v
    return out


def _resolve_base(data: dict, src: str, seen: tuple[str, ...]) -> dict:
    """Apply ``base = "NAME_OR_TOML"`` (recursively): the base's keys, then this file's."""
    if "base" not in data:
        return data
    base = data["base"]
    if not isinstance(base, str) or not base:
        raise _err(src, "base", f"must be a built-in scene name or a .toml path, got {base!r}")
    here = Path(src).parent if not src.startswith("<") else None
    bdata, bsrc = _read_scene_dict(base, here)
    if bsrc in seen:
        raise _err(src, "base", f"= {base!r} makes a cycle ({' -> '.join((*seen, bsrc))})")
    bdata = _resolve_base(bdata, bsrc, (*seen, bsrc))
    child = {k: v for k, v in data.items() if k != "base"}
    inherited = {k: v for k, v in bdata.items() if k not in ("name",)}
    kind = (
        child.get("protocol", {}).get("kind") if isinstance(child.get("protocol"), dict) else None
    )
    if kind is not None and kind != inherited.get("protocol", {}).get("kind", "force-clamp"):
        # a protocol of another kind replaces the base's (its keys would not apply)
        inherited.pop("protocol", None)
        inherited.pop("channels", None)
    merged = merge_scene_dicts(inherited, child)
    merged.setdefault("name", Path(src).stem)
    return merged


def loads_scene(text: str, src: str) -> Scene:
    """A scene from TOML text that will live at ``src`` (its ``base`` resolves from there)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{src}: not valid TOML ({e})") from None
    return scene_from_dict(_resolve_base(data, src, (src,)), src)


def load_scene(name_or_path: str | Path) -> Scene:
    """Load a built-in scene by name or a user's TOML file.

    A file may say ``base = "cervical"`` (a built-in name, or a path relative to the
    file) and override single keys: tables merge key by key, other values replace the
    base's (:func:`merge_scene_dicts`). Bases may chain; a cycle is an error.

    Raises
    ------
    SceneError
        Unknown scene, unreadable file, invalid TOML, unknown key or value out of range.
    """
    data, src = _read_scene_dict(name_or_path)
    data = _resolve_base(data, src, (src,))
    return scene_from_dict(data, src)


def scene_to_toml(scene: Scene) -> str:
    """The scene as TOML text (stored in output files' attributes)."""
    import tomli_w  # local: only needed when writing

    def clean(d: dict) -> dict:
        # ∞ is the default of the keys that take it, except a tensile ε_c (default None:
        # the symmetric law), whose ∞ must survive the round trip
        return {
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in d.items()
            if v is not None
            and not (
                isinstance(v, float) and math.isinf(v) and k != "critical_brush_strain_tensile"
            )
        }

    out: dict[str, Any] = {
        "name": scene.name,
        "description": scene.description,
        "stages": list(scene.stages),
        "channels": list(scene.channels),
    }
    for sec in ("cantilever", "contact", "protocol", "solver", "cell", "noise", "measured"):
        out[sec] = clean(asdict(getattr(scene, sec)))
    segs = out["protocol"].pop("segments", [])
    if segs:
        out["protocol"]["segment"] = [clean(sg) for sg in segs]
    if scene.populations:
        out["population"] = {
            p.label: {
                "prior": p.prior,
                **{k: {"median": d.median, "sigma_log": d.sigma_log} for k, d in p.params.items()},
            }
            for p in scene.populations
        }
    out["map"] = {
        "cancer_fraction": scene.map_cancer_fraction,
        "correlation_px": scene.map_correlation_px,
    }
    return tomli_w.dumps(out)
