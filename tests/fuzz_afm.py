"""Seeded corruptions of real AFM files (issue 23 §4), shared by tests/test_fuzz.py and
benchmarks/fuzz_readers.py.

A JPK file is a zip archive of header ``.properties`` members and binary channel
members (``segments/N/channels/*.dat``). Each corruption is deterministic given its seed:

``truncate``         the archive cut at a random fraction of its bytes
``flip-raw``         random bytes of the archive flipped (zip CRCs then usually fail)
``flip-data``        bytes flipped inside deflection channel members (``vDeflection.dat``,
                     the force, which every reader reads), archive rewritten (valid
                     CRCs: the reader sees corrupt numbers)
``flip-header``      bytes flipped inside header members, archive rewritten
``drop-segment``     the last segment's header entry removed from the archive
``spring-type``      the spring constant (the force conversion's multiplier) made a
                     string, ``abc``
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np

MODES = ("truncate", "flip-raw", "flip-data", "flip-header", "drop-segment", "spring-type")


def _rewrite(src: Path, dst: Path, edit) -> None:
    """Copy the archive ``src`` to ``dst`` with ``edit(name, bytes) -> bytes | None``
    applied to every member (None drops it)."""
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for info in zi.infolist():
            data = edit(info.filename, zi.read(info.filename))
            if data is not None:
                zo.writestr(info, data)


def _flip(data: bytes, rng: np.random.Generator, n: int) -> bytes:
    if not data:
        return data
    b = bytearray(data)
    for i in rng.integers(0, len(b), size=n):
        b[i] ^= int(rng.integers(1, 256))
    return bytes(b)


def corrupt(src: Path, dst: Path, mode: str, seed: int) -> str:
    """Write a corrupted copy of ``src`` to ``dst``; return a short description."""
    rng = np.random.default_rng([seed, MODES.index(mode)])
    raw = src.read_bytes()
    if mode == "truncate":
        frac = float(rng.uniform(0.05, 0.95))
        dst.write_bytes(raw[: int(len(raw) * frac)])
        return f"truncated to {frac:.0%}"
    if mode == "flip-raw":
        n = max(1, len(raw) // 2000)
        dst.write_bytes(_flip(raw, rng, n))
        return f"{n} archive bytes flipped"
    with zipfile.ZipFile(src) as z:
        names = z.namelist()
    # the deflection (the force): read for every curve by every reader; flips in a channel
    # no reader reads (hDeflection, error, aux*) cannot change the map and were "ok"
    data_members = [n for n in names if n.endswith("/vDeflection.dat")]
    header_members = [n for n in names if n.endswith(".properties")]
    if mode == "flip-data":
        pick = set(rng.choice(data_members, size=min(3, len(data_members)), replace=False))
        _rewrite(src, dst, lambda n, b: _flip(b, rng, max(1, len(b) // 100)) if n in pick else b)
        return f"bytes flipped in {len(pick)} channel member(s)"
    if mode == "flip-header":
        pick = set(rng.choice(header_members, size=min(2, len(header_members)), replace=False))
        _rewrite(src, dst, lambda n, b: _flip(b, rng, max(1, len(b) // 200)) if n in pick else b)
        return f"bytes flipped in {len(pick)} header member(s)"
    if mode == "drop-segment":
        segs = sorted(n for n in header_members if n.endswith("segment-header.properties"))
        victim = segs[-1] if segs else header_members[-1]
        _rewrite(src, dst, lambda n, b: None if n == victim else b)
        return f"{victim} removed"
    if mode == "spring-type":
        pat = re.compile(rb"(conversion\.force\.scaling\.multiplier=)[^\r\n]*")
        _rewrite(src, dst, lambda n, b: pat.sub(rb"\1abc", b) if n in header_members else b)
        return "spring constant = 'abc'"
    raise ValueError(f"unknown corruption {mode!r}; known: {', '.join(MODES)}")


def run_read(bad: Path, out: Path, timeout_s: float = 60.0) -> dict:
    """``brushmap read BAD --out OUT`` in this process; the outcome of one case.

    Returns ``{"outcome", "rc", "lines", "leftovers", "seconds"}`` (and ``reasons``, the
    ``qc_flag`` reasons of a map) with outcome one of
    ``refused`` (exit 2, one line naming the file, nothing written), ``flagged`` (a
    valid map, some qc_flag not ok), ``ok`` (a valid map, every curve ok: the
    corruption missed what is read) or ``FAILED: why`` (a traceback, more than one
    line, a library record or warning on the terminal, a hang past ``timeout_s``, a
    half-written or invalid file).
    """
    import contextlib
    import io
    import logging
    import signal
    import time
    import warnings

    from brushmap.cli import main
    from brushmap.data.io import read_netcdf
    from brushmap.data.schema import validate_map

    class _Timeout(BaseException):
        pass

    def alarm(signum, frame):
        raise _Timeout

    records: list[logging.LogRecord] = []

    class _Keep(logging.Handler):
        def emit(self, record):
            if record.levelno >= logging.WARNING:
                records.append(record)

    root = logging.getLogger()
    handler = _Keep()
    root.addHandler(handler)
    err = io.StringIO()
    t0 = time.monotonic()
    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        with contextlib.redirect_stderr(err), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                rc = main(["read", str(bad), "--out", str(out), "--quiet"])
            except SystemExit as e:
                rc = e.code
    except _Timeout:
        return {"outcome": f"FAILED: no answer within {timeout_s:g} s", "rc": None}
    except BaseException as e:  # noqa: BLE001 - anything escaping main is a failure
        return {"outcome": f"FAILED: {type(e).__name__}: {e}", "rc": None}
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        root.removeHandler(handler)
    seconds = time.monotonic() - t0
    lines = err.getvalue().strip().splitlines()
    left = sorted(p.name for p in out.parent.iterdir() if p.name != bad.name)
    res = {"rc": rc, "lines": lines, "leftovers": left, "seconds": seconds}
    noise = [f"{r.name}: {r.getMessage()}" for r in records] + [str(w.message) for w in caught]
    if noise:
        return {**res, "outcome": f"FAILED: terminal noise {noise[:2]}"}
    if any("Traceback" in x for x in lines):
        return {**res, "outcome": "FAILED: traceback"}
    if rc == 2:
        if len(lines) != 1 or str(bad) not in lines[0]:
            return {**res, "outcome": f"FAILED: not one line naming the file: {lines}"}
        if left:
            return {**res, "outcome": f"FAILED: left files behind: {left}"}
        return {**res, "outcome": "refused"}
    if rc != 0:
        return {**res, "outcome": f"FAILED: exit {rc}"}
    if lines:
        return {**res, "outcome": f"FAILED: --quiet printed {lines}"}
    if any(n.endswith(".part") for n in left):
        return {**res, "outcome": "FAILED: a .part file left"}
    try:
        ds = read_netcdf(out)
        validate_map(ds, str(out))
        flags = [str(f) for f in np.asarray(ds["qc_flag"].values).ravel()]
    except Exception as e:  # noqa: BLE001 - an invalid map is a failure
        return {**res, "outcome": f"FAILED: invalid map ({type(e).__name__}: {e})"}
    outcome = "flagged" if any(f != "ok" for f in flags) else "ok"
    reasons = sorted({r for f in flags for r in f.split(";")} - {"ok"})
    return {**res, "outcome": outcome, "reasons": reasons}
