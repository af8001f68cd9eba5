"""Reader of JPK zip archives: every curve's segments and channels, decoded to SI.

JPK instruments write ``.jpk-force`` (one curve), ``.jpk-force-map`` (a grid of curves)
and ``.jpk-qi-data`` (QI maps) as zip archives of Java property files and raw channel
data::

    header.properties                      general header (map grid, instrument)
    shared-data/header.properties          shared channel codecs and segment settings
    index/<n>/header.properties            curve <n> (maps; absent in single curves)
    index/<n>/segments/<k>/segment-header.properties
    index/<n>/segments/<k>/channels/<channel>.dat

(a single curve has ``segments/<k>/...`` at the top level). A header key ending in
``.*`` (``channel.height.lcd-info.*=0``, ``force-segment-header.force-segment-header-info.*=2``)
pulls the block ``lcd-info.0.*`` / ``force-segment-header-info.2.*`` of the shared header
under its own prefix. A ``.dat`` file holds big-endian numbers: integers (``signedshort``,
``signedinteger``, ... per ``encoder.type``) scaled by the encoder (raw -> volts, or raw ->
metres for sensor heights) or ``float-data`` / ``double-data`` without an encoder; then the
conversion chain walks from the channel's ``conversions.base`` slot to the requested slot
(``vDeflection``: volts -> distance [m] (sensitivity) -> force [N] (spring constant);
``height``: volts -> nominal -> calibrated [m]; ``measuredHeight``: absolute -> nominal [m]).

Why this module exists (measured)
---------------------------------
``afmformats`` (0.18.7) reads every shared JPK file except the microrheology map, and the
project keeps using it for them (:mod:`brushmap.data.afm.measured`). On
``microrheology_map4x4_2021-11-05.jpk-force-map``, ``afmformats.load_data`` raises
``FileFormatNotSupportedError: Could not determine file format recipe for '...'!``: its
JPK detection calls ``JPKReader.get_metadata``, which raises
``ValueError('Unexpected number of segments: 9!')`` (``get_imaging_mode`` knows 2, 3 or 4
segments) and, for segments 2-7, ``KeyError('modulation')`` (its curve-type map knows
``extend``, ``pause`` and ``retract`` only). This reader handles any number of segments of
any of the styles in :data:`SEGMENT_STYLES`.

Agreement with afmformats (decision and test)
---------------------------------------------
Each channel is decoded to the header's default slot (``conversions.default``), which on
every shared file is the slot afmformats uses (``force`` for ``vDeflection``,
``calibrated`` for ``height``, ``nominal`` for measured heights). Segment times follow
afmformats: segment ``k`` starts at the sum of the durations of segments ``0..k-1`` and
is sampled at ``duration / num-points``. The grid index is afmformats' nearest grid centre
(``position-pattern.grid`` centre, size and shape; rotation ignored, as afmformats does).
``tests/data/test_jpk_archive.py`` checks force, both heights, time and spring constant
against afmformats on every shared file afmformats reads (<= 1e-9 relative).

Speed
-----
The property files are parsed with ``jprops`` (the parser afmformats itself uses, so no
extra dependency); that parse is most of the time: 0.24 s for the 16-curve, 144-segment
microrheology map, and 0.45x afmformats' time to load the 2x2 force map with its forces
(``benchmarks/bench_microrheology.py``). Shared-header blocks are cut out once per
archive and reused by every segment that refers to them.

Errors
------
Anything the reader cannot decode raises
:class:`brushmap.data.afm.errors.MeasuredFileError` naming the file, the curve (its index
number), the segment and the header key: a truncated or corrupt archive, a segment of
unknown style, a listed channel without data file or of the wrong length, an unknown data
type, a missing or non-positive spring constant or sensitivity.
"""

from __future__ import annotations

import io
import re
import zipfile
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import jprops
import numpy as np

from brushmap.data.afm.errors import MeasuredFileError

__all__ = [
    "JPK_SUFFIXES",
    "SEGMENT_STYLES",
    "ArchiveCurve",
    "ChannelCodec",
    "Segment",
    "has_modulation_segments",
    "read_archive",
]

#: Suffixes of the JPK archives (force curve, force map, QI map).
JPK_SUFFIXES = (".jpk-force", ".jpk-force-map", ".jpk-qi-data")
#: Segment styles (``force-segment-header.settings.style``) this reader knows.
SEGMENT_STYLES = ("extend", "retract", "pause", "modulation")

#: Big-endian dtype of each integer encoder type.
_ENCODER_DTYPES = {
    "signedshort": ">i2",
    "unsignedshort": ">u2",
    "signedinteger": ">i4",
    "unsignedinteger": ">u4",
    "signedlong": ">i8",
}
#: Big-endian dtype of raw floating-point data (no encoder).
_FLOAT_DTYPES = {"float-data": ">f4", "float": ">f4", "double-data": ">f8", "double": ">f8"}

#: What a truncated or corrupt zip archive raises.
# NotImplementedError: a corrupt header can claim an unsupported zip version or compression
_ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError, NotImplementedError)
_SEG = "force-segment-header."
_SETTINGS = _SEG + "settings.segment-settings."
_VDEFL = "vDeflection"
_K_KEY = "conversion-set.conversion.force.scaling.multiplier"
_SENS_KEY = "conversion-set.conversion.distance.scaling.multiplier"


def _props(text: bytes) -> dict[str, str]:
    """Parse one Java properties file (latin-1 with ``\\uXXXX`` escapes)."""
    return dict(jprops.load_properties(io.BytesIO(text)))


@dataclass(frozen=True)
class ChannelCodec:
    """How one channel's ``.dat`` file turns into numbers in a calibration slot.

    Attributes
    ----------
    name : str
        JPK channel name (``vDeflection``, ``height``, ``measuredHeight``, ...).
    dtype : str
        Big-endian NumPy dtype of the stored numbers.
    encoder : tuple of float
        ``(multiplier, offset)`` from stored number to the base slot; ``(1, 0)`` for
        floating-point data.
    base_slot, base_unit : str
        Slot and unit after the encoder (``volts``/``V``, ``absolute``/``m``).
    default_slot : str
        The header's default slot.
    conversions : mapping
        ``slot -> (base_calibration_slot, multiplier, offset, unit)``.
    """

    name: str
    dtype: str
    encoder: tuple[float, float]
    base_slot: str
    base_unit: str
    default_slot: str
    conversions: Mapping[str, tuple[str, float, float, str]]

    def chain(self, slot: str) -> list[tuple[float, float]]:
        """``(multiplier, offset)`` steps from the base slot to ``slot``, in order."""
        steps: list[tuple[float, float]] = []
        cur = slot
        while cur != self.base_slot:
            if cur not in self.conversions or len(steps) > len(self.conversions):
                raise KeyError(cur)
            base, mult, off, _ = self.conversions[cur]
            steps.append((mult, off))
            cur = base
        return steps[::-1]

    def unit(self, slot: str) -> str:
        """Unit of ``slot``."""
        return self.base_unit if slot == self.base_slot else self.conversions[slot][3]

    def decode(self, raw: bytes, slot: str | None = None) -> np.ndarray:
        """Numbers of ``raw`` (a ``.dat`` file's bytes) in ``slot`` (default slot if None)."""
        mult, off = self.encoder
        values = np.frombuffer(raw, dtype=self.dtype).astype(np.float64) * mult + off
        for m, o in self.chain(slot or self.default_slot):
            values = m * values + o
        return values


@dataclass(frozen=True)
class Segment:
    """One segment of a curve (approach, pause, modulation, retract, ...), SI units.

    Attributes
    ----------
    number : int
        Segment number ``k`` within its curve.
    style : str
        One of :data:`SEGMENT_STYLES`.
    kind : str
        JPK segment-settings type (``z-extend-force``, ``constant-force-pause``,
        ``sine-z-modulation-segment-settings``, ...).
    duration_s : float
        Recorded duration.
    num_points : int
        Samples per channel.
    start_time_s : float
        Sum of the durations of the curve's earlier segments.
    settings : mapping
        ``force-segment-header.settings.segment-settings.*`` with the prefix removed
        (``frequency``, ``amplitude``, ``pause-option.type``, ``z-start``, ...), as strings.
    channels : mapping
        Channel name -> values in the default slot (``vDeflection`` in N, heights in m).
    units : mapping
        Channel name -> unit of ``channels``.
    """

    path: Path
    curve: int
    number: int
    style: str
    kind: str
    duration_s: float
    num_points: int
    start_time_s: float
    settings: Mapping[str, str]
    channels: Mapping[str, np.ndarray]
    units: Mapping[str, str]
    codecs: Mapping[str, ChannelCodec] = field(repr=False)
    raw: Mapping[str, bytes] = field(repr=False)

    @property
    def time_s(self) -> np.ndarray:
        """Sample times [s] from the start of the curve (afmformats' convention)."""
        return np.linspace(
            self.start_time_s,
            self.start_time_s + self.duration_s,
            self.num_points,
            endpoint=False,
        )

    @property
    def sample_rate_Hz(self) -> float:
        """``num_points / duration_s``."""
        return self.num_points / self.duration_s

    def where(self) -> str:
        """``"<file>: curve <n>, segment <k>"`` for messages."""
        return f"{self.path}: curve {self.curve}, segment {self.number}"

    def values(self, channel: str, slot: str | None = None) -> np.ndarray:
        """One channel in a calibration slot (``"distance"`` gives the deflection in m)."""
        if channel not in self.codecs:
            raise MeasuredFileError(
                f"{self.where()}: no channel {channel!r} (key 'channels.list' has "
                f"{', '.join(self.codecs) or 'none'})"
            )
        codec = self.codecs[channel]
        try:
            return codec.decode(self.raw[channel], slot)
        except KeyError as exc:
            raise MeasuredFileError(
                f"{self.where()}: channel {channel!r} has no conversion to slot "
                f"{slot!r} (key 'channel.{channel}.conversion-set.conversion.{exc.args[0]}')"
            ) from None

    def setting(self, key: str) -> float:
        """A numeric segment setting (``frequency``, ``amplitude``, ``z-start``, ...)."""
        full = _SETTINGS + key
        if key not in self.settings:
            raise MeasuredFileError(f"{self.where()}: missing key {full!r}")
        try:
            return float(self.settings[key])
        except ValueError:
            raise MeasuredFileError(
                f"{self.where()}: key {full!r} = {self.settings[key]!r} is not a number"
            ) from None


@dataclass(frozen=True)
class ArchiveCurve:
    """One curve (index entry) of a JPK archive.

    Attributes
    ----------
    path : Path
        The archive.
    index : int
        Curve number in the archive (``index/<n>``; 0 for a single curve).
    spring_constant_N_per_m : float
        Cantilever spring constant (``vDeflection`` force conversion).
    sensitivity_m_per_V : float
        Optical lever sensitivity (``vDeflection`` distance conversion).
    position_m : tuple of float
        Recorded ``(x, y)`` stage position [m]; NaN if not recorded.
    grid_index : tuple of int or None
        ``(x, y)`` grid index of maps (nearest grid centre, as afmformats); None otherwise.
    segments : tuple of Segment
        In recording order.
    """

    path: Path
    index: int
    spring_constant_N_per_m: float
    sensitivity_m_per_V: float
    position_m: tuple[float, float]
    grid_index: tuple[int, int] | None
    segments: tuple[Segment, ...]

    @property
    def styles(self) -> tuple[str, ...]:
        """Style of every segment."""
        return tuple(s.style for s in self.segments)


class _Archive:
    """An open archive with its general and shared headers."""

    def __init__(self, path: Path):
        self.path = path
        if not path.is_file():
            raise MeasuredFileError(f"{path}: no such file")
        try:
            self.zip = zipfile.ZipFile(path)
            self.names = set(self.zip.namelist())
        except _ZIP_ERRORS as exc:
            raise MeasuredFileError(
                f"{path}: not a readable JPK zip archive (truncated or corrupt: {exc})"
            ) from exc
        try:
            if "header.properties" not in self.names:
                raise MeasuredFileError(f"{path}: not a JPK archive (no 'header.properties')")
            self.general = _props(self.read("header.properties"))
            shared = "shared-data/header.properties"
            self.shared = _props(self.read(shared)) if shared in self.names else {}
        except BaseException:
            self.zip.close()
            raise
        self.indexed = any(n.startswith("index/") for n in self.names)
        self._blocks: dict[str, dict[str, str]] = {}
        #: curve number -> sorted segment numbers with a segment header
        self.segment_numbers: dict[int, list[int]] = {}
        pattern = re.compile(r"^(?:index/(\d+)/)?segments/(\d+)/segment-header\.properties$")
        for name in self.names:
            m = pattern.match(name)
            if m and (m.group(1) is not None) == self.indexed:
                self.segment_numbers.setdefault(int(m.group(1) or 0), []).append(int(m.group(2)))
        for ks in self.segment_numbers.values():
            ks.sort()

    def __enter__(self) -> _Archive:
        return self

    def __exit__(self, *exc) -> None:
        self.zip.close()

    def read(self, name: str, where: str = "") -> bytes:
        try:
            return self.zip.read(name)
        except KeyError:
            raise MeasuredFileError(
                f"{self.path}: {where + ': ' if where else ''}missing archive member {name!r}"
            ) from None
        except _ZIP_ERRORS as exc:
            raise MeasuredFileError(
                f"{self.path}: {where + ': ' if where else ''}archive member {name!r} cannot "
                f"be read (truncated or corrupt archive: {exc})"
            ) from exc

    def curve_numbers(self) -> list[int]:
        if not self.indexed:
            return [0]
        nums = {
            int(m.group(1))
            for n in self.names
            if (m := re.match(r"^index/(\d+)/header\.properties$", n))
        }
        if not nums:
            raise MeasuredFileError(f"{self.path}: no curve header 'index/<n>/header.properties'")
        return sorted(nums)

    def curve_dir(self, n: int) -> str:
        return f"index/{n}/" if self.indexed else ""

    def _block(self, start: str) -> dict[str, str]:
        """The shared keys under ``start`` (prefix removed), cached."""
        if start not in self._blocks:
            n = len(start)
            self._blocks[start] = {k[n:]: v for k, v in self.shared.items() if k.startswith(start)}
        return self._blocks[start]

    def expand(self, props: dict[str, str], where: str) -> dict[str, str]:
        """Substitute the ``<prefix>.<mediator>.*=<i>`` references from the shared header."""
        out = dict(props)
        for key, value in props.items():
            if not key.endswith(".*"):
                continue
            head, mediator = key[:-2].rsplit(".", 1) if key.count(".") > 1 else ("", key[:-2])
            start = f"{mediator}.{value}."
            block = self._block(start)
            if not block:
                raise MeasuredFileError(
                    f"{where}: key {key!r} refers to {start}* which the shared header "
                    "'shared-data/header.properties' does not hold"
                )
            for rest, v in block.items():
                out[f"{head}.{rest}" if head else rest] = v
        return out


def _float(props: Mapping[str, str], key: str, where: str) -> float:
    if key not in props:
        raise MeasuredFileError(f"{where}: missing key {key!r}")
    try:
        return float(props[key])
    except ValueError:
        raise MeasuredFileError(f"{where}: key {key!r} = {props[key]!r} is not a number") from None


def _codec(props: Mapping[str, str], name: str, where: str) -> ChannelCodec:
    """The codec of channel ``name`` from a (substituted) segment header."""
    p = f"channel.{name}."
    enc_prefix = next(
        (q for q in (p + "data.encoder.", p + "encoder.") if q + "type" in props), None
    )
    if enc_prefix is not None:
        enc = props[enc_prefix + "type"]
        if enc not in _ENCODER_DTYPES:
            raise MeasuredFileError(
                f"{where}: key {enc_prefix + 'type'!r} = {enc!r} is not a known data encoder "
                f"({', '.join(_ENCODER_DTYPES)})"
            )
        dtype = _ENCODER_DTYPES[enc]
        encoder = (
            _float(props, enc_prefix + "scaling.multiplier", where),
            _float(props, enc_prefix + "scaling.offset", where),
        )
        base_unit = props.get(enc_prefix + "scaling.unit.unit", props.get(p + "unit.unit", ""))
    else:
        type_key = next((q for q in (p + "data.type", p + "type") if q in props), p + "type")
        kind = props.get(type_key)
        if kind not in _FLOAT_DTYPES:
            raise MeasuredFileError(
                f"{where}: channel {name!r} has neither an encoder ('{p}data.encoder.type') "
                f"nor a floating-point data type (key {type_key!r} = {kind!r})"
            )
        dtype, encoder = _FLOAT_DTYPES[kind], (1.0, 0.0)
        base_unit = props.get(p + "unit.unit", "")
    cs = p + "conversion-set."
    base = props.get(cs + "conversions.base")
    if base is None:
        raise MeasuredFileError(f"{where}: missing key {cs + 'conversions.base'!r}")
    conversions = {}
    for slot in props.get(cs + "conversions.list", "").split():
        c = f"{cs}conversion.{slot}."
        if props.get(c + "defined", "true") == "false":
            continue  # listed but not calibrated (e.g. hDeflection's distance/force)
        conversions[slot] = (
            props.get(c + "base-calibration-slot", base),
            _float(props, c + "scaling.multiplier", where),
            _float(props, c + "scaling.offset", where),
            props.get(c + "scaling.unit.unit", props.get(c + "scaling.unit", "")),
        )
    return ChannelCodec(
        name=name,
        dtype=dtype,
        encoder=encoder,
        base_slot=base,
        base_unit=base_unit,
        default_slot=props.get(cs + "conversions.default", base),
        conversions=conversions,
    )


def _read_segment(
    arc: _Archive,
    curve: int,
    k: int,
    start: float,
    channels: Iterable[str] | None,
) -> tuple[Segment, dict[str, str]]:
    seg_dir = f"{arc.curve_dir(curve)}segments/{k}/"
    where = f"{arc.path}: curve {curve}, segment {k}"
    props = arc.expand(_props(arc.read(seg_dir + "segment-header.properties", where)), where)
    style_key = _SEG + "settings.style"
    style = props.get(style_key)
    if style is None:
        raise MeasuredFileError(f"{where}: missing key {style_key!r}")
    if style not in SEGMENT_STYLES:
        raise MeasuredFileError(
            f"{where}: key {style_key!r} = {style!r} is not a known segment style "
            f"({', '.join(SEGMENT_STYLES)})"
        )
    duration = _float(props, _SEG + "duration", where)
    n = _float(props, _SEG + "num-points", where)
    if not (np.isfinite(duration) and duration > 0):
        raise MeasuredFileError(f"{where}: key '{_SEG}duration' = {duration!r} is not positive")
    if n != int(n) or n < 1:
        raise MeasuredFileError(f"{where}: key '{_SEG}num-points' = {n!r} is not a count >= 1")
    n = int(n)
    listed = props.get("channels.list", "").split()
    wanted = listed if channels is None else list(channels)
    codecs: dict[str, ChannelCodec] = {}
    raw: dict[str, bytes] = {}
    for name in wanted:
        if name not in listed:
            raise MeasuredFileError(
                f"{where}: no channel {name!r} (key 'channels.list' = {' '.join(listed)!r})"
            )
        fkey = f"channel.{name}.data.file.name"
        member = seg_dir + props.get(fkey, f"channels/{name}.dat")
        if member not in arc.names:
            raise MeasuredFileError(
                f"{where}: channel {name!r} has no data file {member!r} (key {fkey!r})"
            )
        codec = _codec(props, name, where)
        data = arc.read(member, where)
        size = np.dtype(codec.dtype).itemsize
        if len(data) != n * size:
            raise MeasuredFileError(
                f"{where}: channel file {member!r} holds {len(data)} bytes; key "
                f"'{_SEG}num-points' = {n} needs {n * size} ({codec.dtype})"
            )
        codecs[name], raw[name] = codec, data
    values, units = {}, {}
    for name, codec in codecs.items():
        try:
            values[name] = codec.decode(raw[name])
            units[name] = codec.unit(codec.default_slot)
        except KeyError as exc:
            raise MeasuredFileError(
                f"{where}: channel {name!r} lacks the conversion "
                f"'channel.{name}.conversion-set.conversion.{exc.args[0]}'"
            ) from None
    settings = {k[len(_SETTINGS) :]: v for k, v in props.items() if k.startswith(_SETTINGS)}
    seg = Segment(
        path=arc.path,
        curve=curve,
        number=k,
        style=style,
        kind=settings.get("type", ""),
        duration_s=duration,
        num_points=n,
        start_time_s=start,
        settings=settings,
        channels=values,
        units=units,
        codecs=codecs,
        raw=raw,
    )
    return seg, props


def _grid_index(general: Mapping[str, str], pos: tuple[float, float]) -> tuple[int, int] | None:
    """afmformats' grid index: the nearest of ``shape`` cell centres over ``size``."""

    def find(suffix: str) -> float | None:
        key = next((k for k in general if k.endswith(".position-pattern.grid." + suffix)), None)
        try:
            return None if key is None else float(general[key])
        except ValueError:
            return None

    out = []
    for ax, (c, s, n) in {
        0: ("xcenter", "ulength", "ilength"),
        1: ("ycenter", "vlength", "jlength"),
    }.items():
        center, size, shape = find(c), find(s), find(n)
        if None in (center, size, shape) or not np.isfinite(pos[ax]) or shape < 1:
            return None
        x, dx = np.linspace(center - size / 2, center + size / 2, int(shape), False, retstep=True)
        out.append(int(np.nanargmin(np.abs(x + dx / 2 - pos[ax]))))
    return out[0], out[1]


def _position(curve_props: Mapping[str, str], seg0: Mapping[str, str]) -> tuple[float, float]:
    out = []
    for ax in ("x", "y"):
        key = next((k for k in curve_props if k.endswith(".header.position." + ax)), None)
        src = curve_props
        if key is None and _SEG + "position." + ax in seg0:
            key, src = _SEG + "position." + ax, seg0
        try:
            out.append(float(src[key]) if key is not None else float("nan"))
        except ValueError:
            out.append(float("nan"))
    return out[0], out[1]


def _calibration(props: Mapping[str, str], where: str) -> tuple[float, float]:
    """Spring constant and sensitivity of one segment; both finite and > 0."""
    vals = []
    for what, suffix, unit in (
        ("spring constant", _K_KEY, "N/m"),
        ("sensitivity", _SENS_KEY, "m/V"),
    ):
        key = f"channel.{_VDEFL}.{suffix}"
        if key not in props:
            raise MeasuredFileError(f"{where}: missing key {key!r} ({what} in {unit})")
        v = _float(props, key, where)
        if not (np.isfinite(v) and v > 0):
            raise MeasuredFileError(
                f"{where}: key {key!r} ({what}) = {v!r}; expected a finite number > 0 {unit}"
            )
        vals.append(v)
    return vals[0], vals[1]


def read_archive(path: Path | str, *, channels: Iterable[str] | None = None) -> list[ArchiveCurve]:
    """Read every curve of a JPK archive with all its segments.

    Parameters
    ----------
    path : Path or str
        ``.jpk-force``, ``.jpk-force-map`` or ``.jpk-qi-data`` file.
    channels : iterable of str, optional
        Channels to decode (each must be present in every segment); default: all listed.
        ``vDeflection`` must be listed in every segment (it carries the calibration).

    Returns
    -------
    list of ArchiveCurve
        In index order.

    Raises
    ------
    MeasuredFileError
        Naming the file, curve, segment and header key (see the module docstring).
    """
    with _Archive(Path(path)) as arc:
        return _read_curves(arc, None if channels is None else list(dict.fromkeys(channels)))


def _read_curves(arc: _Archive, wanted: list[str] | None) -> list[ArchiveCurve]:
    curves = []
    for n in arc.curve_numbers():
        where_c = f"{arc.path}: curve {n}"
        head = f"{arc.curve_dir(n)}header.properties"
        curve_props = _props(arc.read(head, where_c)) if arc.indexed else arc.general
        ks = arc.segment_numbers.get(n, [])
        # The header's ``force-segments.count`` may exceed the recorded segments (segments
        # without data are not written, e.g. in fmt-jpk-fd_spot3-0192), so it is not checked.
        if not ks or ks != list(range(len(ks))):
            raise MeasuredFileError(
                f"{where_c}: segment headers {ks} in the archive are not 0..K-1 "
                "(incomplete archive)"
            )
        segments, start, calib, seg0 = [], 0.0, None, {}
        for k in ks:
            where = f"{where_c}, segment {k}"
            need = None if wanted is None else list(dict.fromkeys([_VDEFL, *wanted]))
            seg, props = _read_segment(arc, n, k, start, need)
            if _VDEFL not in seg.codecs:
                raise MeasuredFileError(
                    f"{where}: no channel {_VDEFL!r} (key 'channels.list'); it carries the "
                    "spring constant and sensitivity"
                )
            c = _calibration(props, where)
            if calib is not None and not np.allclose(c, calib, rtol=1e-12, atol=0):
                raise MeasuredFileError(
                    f"{where}: spring constant / sensitivity {c} differ from segment 0's {calib}"
                )
            calib = calib or c
            seg0 = seg0 or props
            if wanted is not None:
                seg = _drop_unwanted(seg, wanted)
            segments.append(seg)
            start += seg.duration_s
        pos = _position(curve_props, seg0)
        curves.append(
            ArchiveCurve(
                path=arc.path,
                index=n,
                spring_constant_N_per_m=calib[0],
                sensitivity_m_per_V=calib[1],
                position_m=pos,
                grid_index=_grid_index(arc.general, pos) if arc.indexed else None,
                segments=tuple(segments),
            )
        )
    return curves


def _drop_unwanted(seg: Segment, wanted: list[str]) -> Segment:
    """``seg`` with only the requested channels (``vDeflection`` was read for calibration)."""
    keep = set(wanted)
    return replace(
        seg,
        channels={k: v for k, v in seg.channels.items() if k in keep},
        units={k: v for k, v in seg.units.items() if k in keep},
        codecs={k: v for k, v in seg.codecs.items() if k in keep},
        raw={k: v for k, v in seg.raw.items() if k in keep},
    )


def segment_styles(path: Path | str) -> set[str]:
    """The styles of every segment of a JPK archive (headers only; unknown ones included)."""
    pattern = re.compile(r"^(index/\d+/)?segments/\d+/segment-header\.properties$")
    out = set()
    with _Archive(Path(path)) as arc:
        for name in sorted(n for n in arc.names if pattern.match(n)):
            props = arc.expand(_props(arc.read(name)), f"{arc.path}: {name}")
            out.add(props.get(_SEG + "settings.style", ""))
    return out


def has_modulation_segments(path: Path | str) -> bool:
    """Whether any segment of a JPK archive is a ``modulation`` segment (headers only).

    The dispatch test for :mod:`brushmap.data.afm.microrheology`: such files are not read
    by afmformats (see the module docstring).
    """
    pattern = re.compile(r"^(index/\d+/)?segments/\d+/segment-header\.properties$")
    with _Archive(Path(path)) as arc:
        for name in sorted(n for n in arc.names if pattern.match(n)):
            props = arc.expand(_props(arc.read(name)), f"{arc.path}: {name}")
            if props.get(_SEG + "settings.style") == "modulation":
                return True
    return False
