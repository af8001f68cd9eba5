"""JPK archive reader (brushmap.data.afm.jpk_archive) against afmformats and by hand.

The independent checks: afmformats decodes every shared file it supports, and the
arrays (force, both heights, time) and calibration must equal ours; the microrheology
map (which afmformats rejects) is checked against a few lines of hand decoding of its
zip. The real files live outside the repository in ``../shared/data/afm``; the tests
skip when they are absent.
"""

from __future__ import annotations

import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from brushmap.data.afm.errors import MeasuredFileError
from brushmap.data.afm.jpk_archive import has_modulation_segments, read_archive

AFM_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
MR = AFM_DIR / "microrheology_map4x4_2021-11-05.jpk-force-map"
QI = AFM_DIR / "fmt-jpk-fd_2020.02.07-16.29.05.036.jpk-qi-data"
SPOT = AFM_DIR / "fmt-jpk-fd_spot3-0192.jpk-force"
#: Every shared file afmformats reads (all JPK files but the microrheology map).
AFMFORMATS_FILES = [
    "fmt-jpk-fd_map2x2_extracted.jpk-force-map",
    "fmt-jpk-fd_spot3-0192.jpk-force",
    "fmt-jpk-sr_cell1-0008.jpk-force",
    "fmt-jpk-fd_2020.02.07-16.29.05.036.jpk-qi-data",
    "fmt-jpk-cc_pr14-polymergel-2021.06.30.jpk-force",
    "fmt-jpk-fd_single_bad_2017-01-16_1.jpk-force",
    *(f"sr_oocyte_cell1-000{i}.jpk-force" for i in range(1, 6)),
]


def _need(*paths: Path) -> None:
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        pytest.skip(f"real AFM sample file(s) not found in {AFM_DIR}: {', '.join(missing)}")


def _props(text: bytes) -> dict[str, str]:
    out = {}
    for line in text.decode("latin-1").splitlines():
        if "=" in line and not line.startswith("#"):
            key, value = line.split("=", 1)
            out[key.strip()] = value.strip()
    return out


def _rewrite(src: Path, dst: Path, edit: Callable[[str, bytes], bytes | None]) -> Path:
    """Copy a zip archive member by member; ``edit`` returns new bytes or None (drop)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = edit(info.filename, zin.read(info.filename))
            if data is not None:
                zout.writestr(info.filename, data)
    return dst


def _edit_line(member: str, key: str, value: str | None) -> Callable[[str, bytes], bytes]:
    """An ``edit`` that sets (or, with None, removes) ``key`` in one properties member."""

    def edit(name: str, data: bytes) -> bytes:
        if name != member:
            return data
        lines = data.decode("latin-1").splitlines()
        kept = [ln for ln in lines if not ln.startswith(key + "=")]
        assert len(kept) < len(lines) or value is not None, f"{key} not in {member}"
        if value is not None:
            kept.append(f"{key}={value}")
        return ("\n".join(kept) + "\n").encode("latin-1")

    return edit


# -- afmformats equality -------------------------------------------------------------------


@pytest.mark.parametrize("name", AFMFORMATS_FILES)
def test_arrays_and_calibration_equal_afmformats(name: str) -> None:
    import afmformats
    from afmformats.formats.fmt_jpk.jpk_data import find_column_dat

    path = AFM_DIR / name
    _need(path)
    ours = read_archive(path)
    ref = afmformats.load_data(path)
    assert len(ours) == len(ref) >= 1
    for curve, data in zip(ours, ref, strict=True):
        meta = data.metadata
        assert curve.index == meta["enum"]
        np.testing.assert_allclose(curve.spring_constant_N_per_m, meta["spring constant"], 1e-12)
        np.testing.assert_allclose(curve.sensitivity_m_per_V, meta["sensitivity"], 1e-12)
        if "grid index x" in meta:
            assert curve.grid_index == (meta["grid index x"], meta["grid index y"])
        for ax, i in (("x", 0), ("y", 1)):
            if meta.get(f"position {ax}") is not None:
                assert curve.position_m[i] == pytest.approx(meta[f"position {ax}"], rel=1e-12)
        seg = np.asarray(data["segment"])
        assert [s.number for s in curve.segments] == sorted(set(seg.tolist()))
        for column in ("force", "height (measured)", "height (piezo)", "time"):
            parts = []
            for s in curve.segments:
                if column == "force":
                    parts.append(s.channels["vDeflection"])
                    assert s.units["vDeflection"] == "N"
                elif column == "time":
                    parts.append(s.time_s)
                else:
                    # afmformats' own choice of channel among the segment's files
                    chan, _, _ = find_column_dat(
                        [f"segments/{s.number}/channels/{c}.dat" for c in sorted(s.channels)],
                        column,
                    )
                    parts.append(s.channels[chan])
                    assert s.units[chan] == "m"
            np.testing.assert_allclose(
                np.concatenate(parts), np.asarray(data[column]), rtol=1e-9, atol=0
            )


def test_float_channel_of_qi_data_is_read() -> None:
    """The QI file's ``smoothedMeasuredHeight`` is float32 data (no encoder): it must
    agree with the integer-encoded ``measuredHeight`` it smooths (independent channel)."""
    _need(QI)
    for curve in read_archive(QI):
        for s in curve.segments:
            assert s.codecs["smoothedMeasuredHeight"].dtype == ">f4"
            assert s.codecs["measuredHeight"].dtype == ">i4"
            smooth, raw = s.channels["smoothedMeasuredHeight"], s.channels["measuredHeight"]
            assert s.units["smoothedMeasuredHeight"] == "m"
            assert np.ptp(raw) > 1e-6  # the segment moves by > 1 um
            # smoothing: < 1 nm rms, < 10 nm at the segment edges, over > 1 um of travel
            assert np.sqrt(np.mean((smooth - raw) ** 2)) < 1e-9
            assert np.max(np.abs(smooth - raw)) < 1e-8


def test_short_inline_channels_of_single_curve() -> None:
    """fmt-jpk-fd_spot3 keeps the channel codecs inline (no shared header), int16 data."""
    _need(SPOT)
    (curve,) = read_archive(SPOT)
    assert curve.grid_index is None
    assert {c.dtype for c in curve.segments[0].codecs.values()} == {">i2"}
    assert curve.styles == ("extend", "retract")


# -- the microrheology map, by hand --------------------------------------------------------


def test_microrheology_map_segments_and_settings() -> None:
    _need(MR)
    curves = read_archive(MR)
    assert [c.index for c in curves] == list(range(16))
    assert {c.grid_index for c in curves} == {(x, y) for x in range(4) for y in range(4)}
    freqs = (300.0, 3.0, 100.0, 30.0, 1.0, 10.0)
    for c in curves:
        assert c.styles == ("extend", "pause", *["modulation"] * 6, "retract")
        assert c.spring_constant_N_per_m == pytest.approx(0.009727186009888375, rel=1e-15)
        pause = c.segments[1]
        assert pause.kind == "constant-force-pause"
        assert pause.settings["pause-option.type"] == "feedback-on"
        assert pause.duration_s == 0.5 and pause.num_points == 1024
        for s, f in zip(c.segments[2:8], freqs, strict=True):
            assert s.kind == "sine-z-modulation-segment-settings"
            assert s.setting("frequency") == f
            assert s.setting("amplitude") == pytest.approx(15e-9, rel=1e-12)
            # whole periods: 10-20 of them
            assert s.duration_s * f == pytest.approx(round(s.duration_s * f), abs=1e-9)
            assert 5 <= round(s.duration_s * f) <= 20
        starts = np.cumsum([0.0, *(s.duration_s for s in c.segments[:-1])])
        np.testing.assert_allclose([s.start_time_s for s in c.segments], starts, rtol=1e-12)
    assert has_modulation_segments(MR)


def test_microrheology_deflection_and_height_decoded_by_hand() -> None:
    """raw int32 -> volts (encoder) -> m (sensitivity) -> N (spring constant), from the
    shared header; measuredHeight: raw -> m (encoder) -> nominal (offset 15 um)."""
    _need(MR)
    curves = read_archive(MR)
    with zipfile.ZipFile(MR) as z:
        shared = _props(z.read("shared-data/header.properties"))

        # (lcd-info number, conversion slots after the encoder) of each channel
        chains = {
            "vDeflection": ("1", ("distance", "force")),
            "measuredHeight": ("2", ("nominal",)),
        }
        for channel, (i, slots) in chains.items():
            assert shared[f"lcd-info.{i}.channel.name"] == channel
            scalings = ["encoder.scaling"] + [
                f"conversion-set.conversion.{s}.scaling" for s in slots
            ]
            steps = [
                (
                    float(shared[f"lcd-info.{i}.{sc}.multiplier"]),
                    float(shared[f"lcd-info.{i}.{sc}.offset"]),
                )
                for sc in scalings
            ]
            for c in (curves[0], curves[9]):
                for s in c.segments:
                    raw = z.read(f"index/{c.index}/segments/{s.number}/channels/{channel}.dat")
                    v = np.frombuffer(raw, ">i4").astype(float)
                    for m, o in steps:
                        v = v * m + o
                    np.testing.assert_allclose(s.channels[channel], v, rtol=1e-12, atol=0)
        k = float(shared["lcd-info.1.conversion-set.conversion.force.scaling.multiplier"])
        s = curves[3].segments[4]
        np.testing.assert_allclose(
            s.values("vDeflection", "distance"), s.channels["vDeflection"] / k, rtol=1e-12
        )


def test_no_modulation_in_the_other_files() -> None:
    paths = [AFM_DIR / n for n in AFMFORMATS_FILES[:3]]
    _need(*paths)
    assert not any(has_modulation_segments(p) for p in paths)


# -- bad input -----------------------------------------------------------------------------


def _raises(path: Path, *parts: str) -> str:
    with pytest.raises(MeasuredFileError) as info:
        read_archive(path)
    msg = str(info.value)
    assert str(path) in msg
    for p in parts:
        assert p in msg, msg
    return msg


def test_missing_and_non_zip_files(tmp_path: Path) -> None:
    _raises(tmp_path / "nothing.jpk-force", "no such file")
    bad = tmp_path / "text.jpk-force"
    bad.write_text("not a zip")
    _raises(bad, "not a readable JPK zip archive")


def test_truncated_archive(tmp_path: Path) -> None:
    _need(MR)
    dst = tmp_path / MR.name
    shutil.copy(MR, dst)
    dst.chmod(0o644)
    with open(dst, "r+b") as fh:
        fh.truncate(MR.stat().st_size // 2)
    _raises(dst, "truncated or corrupt")


def test_corrupt_member(tmp_path: Path) -> None:
    """Central directory intact, a channel file's bytes damaged (CRC fails)."""
    _need(SPOT)
    dst = tmp_path / SPOT.name
    shutil.copy(SPOT, dst)
    dst.chmod(0o644)
    with zipfile.ZipFile(dst) as z:
        info = z.getinfo("segments/1/channels/vDeflection.dat")
        start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    with open(dst, "r+b") as fh:
        fh.seek(start + 10)
        fh.write(b"\x00\xff" * 50)
    _raises(dst, "curve 0, segment 1", "segments/1/channels/vDeflection.dat", "cannot be read")


def test_unknown_segment_style(tmp_path: Path) -> None:
    _need(MR)
    dst = _rewrite(
        MR,
        tmp_path / MR.name,
        _edit_line(
            "shared-data/header.properties",
            "force-segment-header-info.4.settings.style",
            "wobble",
        ),
    )
    msg = _raises(dst, "curve 0, segment 4", "'force-segment-header.settings.style'", "'wobble'")
    assert "modulation" in msg  # lists the known styles


def test_missing_channel_file(tmp_path: Path) -> None:
    _need(MR)
    member = "index/5/segments/3/channels/measuredHeight.dat"
    dst = _rewrite(MR, tmp_path / MR.name, lambda n, d: None if n == member else d)
    _raises(dst, "curve 5, segment 3", "'measuredHeight'", member)


def test_channel_missing_from_list(tmp_path: Path) -> None:
    _need(MR)
    seg = "index/7/segments/2/segment-header.properties"
    dst = _rewrite(MR, tmp_path / MR.name, _edit_line(seg, "channels.list", "height vDeflection"))
    read_archive(dst, channels=["vDeflection", "height"])  # what is there still reads
    with pytest.raises(MeasuredFileError) as info:
        read_archive(dst, channels=["vDeflection", "measuredHeight"])
    msg = str(info.value)
    assert str(dst) in msg and "curve 7, segment 2" in msg and "'channels.list'" in msg


def test_channel_file_of_wrong_length(tmp_path: Path) -> None:
    _need(MR)
    member = "index/2/segments/6/channels/vDeflection.dat"
    dst = _rewrite(MR, tmp_path / MR.name, lambda n, d: d[:-8] if n == member else d)
    _raises(dst, "curve 2, segment 6", member, "num-points")


@pytest.mark.parametrize("value", ["0.0", "-0.01", "NaN", None])
def test_zero_or_missing_spring_constant(tmp_path: Path, value: str | None) -> None:
    _need(MR)
    key = "lcd-info.1.conversion-set.conversion.force.scaling.multiplier"
    dst = _rewrite(MR, tmp_path / MR.name, _edit_line("shared-data/header.properties", key, value))
    _raises(
        dst,
        "curve 0, segment 0",
        "'channel.vDeflection.conversion-set.conversion.force.scaling.multiplier'",
    )


def test_missing_spring_constant_of_single_curve(tmp_path: Path) -> None:
    _need(SPOT)
    key = "channel.vDeflection.conversion-set.conversion.force.scaling.multiplier"
    dst = _rewrite(
        SPOT, tmp_path / SPOT.name, _edit_line("segments/1/segment-header.properties", key, None)
    )
    _raises(dst, "curve 0, segment 1", f"missing key '{key}'")


def test_unknown_data_encoder(tmp_path: Path) -> None:
    _need(SPOT)
    key = "channel.height.data.encoder.type"
    dst = _rewrite(
        SPOT, tmp_path / SPOT.name, _edit_line("segments/0/segment-header.properties", key, "bcd")
    )
    _raises(dst, "curve 0, segment 0", f"'{key}'", "'bcd'")


def test_missing_segment_header(tmp_path: Path) -> None:
    _need(MR)
    member = "index/3/segments/2/segment-header.properties"
    dst = _rewrite(MR, tmp_path / MR.name, lambda n, d: None if n == member else d)
    _raises(dst, "curve 3", "segment headers [0, 1, 3, 4, 5, 6, 7, 8]", "not 0..K-1")
