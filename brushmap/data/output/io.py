"""File IO at the edges: tables (CSV/Parquet), NetCDF, atomic writes.

Every output is written to a temporary file in the destination folder and
renamed over the target only when complete (``os.replace`` is atomic on POSIX),
so an interrupted run never leaves a half-written file at the output path.
Reading errors raise :class:`InputError` naming the file and what is wrong.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pandas as pd

__all__ = [
    "InputError",
    "atomic_path",
    "read_table",
    "write_table",
    "write_netcdf",
    "read_netcdf",
    "write_text",
]


class InputError(ValueError):
    """An input file cannot be used; the message names it."""


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    On any exception (or KeyboardInterrupt) the temporary file is removed and
    ``path`` is left as it was.
    """
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise InputError(f"{path}: output folder {path.parent} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent or ".")
    except OSError as e:  # the user's path, never the temporary one (issue 23)
        raise InputError(f"{path}: cannot write here ({e.strerror or e})") from e
    os.close(fd)
    tmp_p = Path(tmp)
    try:
        yield tmp_p
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_p, 0o666 & ~umask)
        os.replace(tmp_p, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp_p.unlink()
        if isinstance(e, OSError) and not isinstance(e, InputError):
            raise InputError(f"{path}: cannot write ({e.strerror or e})") from e
        raise


def write_table(df: pd.DataFrame, path: str | Path) -> None:
    """Write CSV or Parquet (by suffix) atomically."""
    path = Path(path)
    suf = path.suffix.lower()
    if suf not in (".csv", ".parquet"):
        raise InputError(f"{path}: table outputs must end in .csv or .parquet")
    with atomic_path(path) as tmp:
        if suf == ".csv":
            df.to_csv(tmp, index=False, float_format="%.17g")
        else:
            df.to_parquet(tmp, index=False)


def write_text(text: str, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def read_table(path: str | Path) -> pd.DataFrame:
    """Read a CSV or Parquet table; errors name the file."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    suf = path.suffix.lower()
    try:
        if suf == ".parquet":
            df = pd.read_parquet(path)
        elif suf == ".csv":
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("error", pd.errors.ParserWarning)
                df = pd.read_csv(path, index_col=False)
        else:
            raise InputError(f"{path}: expected a .csv or .parquet table")
    except InputError:
        raise
    except pd.errors.EmptyDataError:
        raise InputError(f"{path}: the file is empty") from None
    except pd.errors.ParserWarning as e:
        raise InputError(
            f"{path}: rows have more fields than the header ({str(e).splitlines()[0]})"
        ) from None
    except (ValueError, OSError, UnicodeDecodeError, pd.errors.ParserError) as e:
        raise InputError(f"{path}: cannot read as {suf[1:]} ({str(e).splitlines()[0]})") from None
    except Exception as e:  # pyarrow raises its own error types
        raise InputError(
            f"{path}: cannot read as {suf[1:]} ({type(e).__name__}: "
            f"{str(e).splitlines()[0] if str(e) else ''})"
        ) from None
    if len(df.columns) == 0:
        raise InputError(f"{path}: the table has no columns")
    return df


def write_netcdf(ds, path: str | Path, *, compress: bool = False) -> None:
    """Write an xarray Dataset or an ArviZ InferenceData atomically.

    Decision: uncompressed by default. Posterior draws in float32 shrink by only
    ~20 % under zlib, while compressing a 64×64 map's posterior took 19 s
    against 2 s uncompressed; ``compress=True`` (``brushmap infer --compress``)
    applies zlib to every numeric variable.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        if hasattr(ds, "groups") and callable(ds.groups):  # InferenceData
            ds.to_netcdf(str(tmp), compress=compress)
        else:
            enc = None
            if compress:
                enc = {v: {"zlib": True} for v in ds.data_vars if ds[v].dtype.kind in "fiub"}
            ds.to_netcdf(tmp, engine="h5netcdf", encoding=enc)


def read_netcdf(path: str | Path):
    """Open a NetCDF file as an xarray Dataset (loaded into memory); errors name the file."""
    import xarray as xr

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            return ds.load()
    except Exception as e:
        raise InputError(
            f"{path}: not a readable NetCDF file ({type(e).__name__}: "
            f"{str(e).splitlines()[0] if str(e) else ''})"
        ) from None


#: Library messages (warnings, log records, LAPACK lines) routed away from the terminal by
#: :func:`library_output` in this process; the run log (``OUT.log.json``) records them.
LIBRARY_MESSAGES: list[str] = []

#: Loggers of the libraries the readers call.
_LIBRARY_LOGGERS = ("afmformats", "nanite")


@contextlib.contextmanager
def library_output(where: str, *, fd: bool = False) -> Iterator[None]:
    """Route library noise inside a reader or fit to the log, not the terminal (issue 23).

    Warnings (numpy's RuntimeWarning, scipy's OptimizeWarning ...) and the records of the
    readers' loggers (afmformats logs a traceback for every file it cannot load) are kept
    in :data:`LIBRARY_MESSAGES`, prefixed with ``where`` (the file, the curve), and logged
    at DEBUG on the ``brushmap`` logger. With ``fd=True`` the process's stdout and stderr
    file descriptors are captured too: LAPACK's ``** On entry to DLASCL parameter number
    4 had an illegal value`` is written by Fortran straight to the descriptor. Errors
    propagate unchanged; callers turn them into one line naming the file and curve.
    """
    import logging
    import sys
    import warnings

    log = logging.getLogger("brushmap")

    def note(text: str) -> None:
        text = " ".join(str(text).split())
        if text:
            LIBRARY_MESSAGES.append(f"{where}: {text}")
            log.debug("%s: %s", where, text)

    class _Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            note(f"{record.name}: {record.getMessage()}")

    handler = _Keep()
    libs = [logging.getLogger(n) for n in _LIBRARY_LOGGERS]
    saved = [lg.propagate for lg in libs]
    for lg in libs:
        lg.propagate = False
        lg.addHandler(handler)
    captured = None
    dups: tuple[int, int] = (-1, -1)
    if fd:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
            tmpf = tempfile.TemporaryFile()
            dups = (os.dup(1), os.dup(2))
            os.dup2(tmpf.fileno(), 1)
            os.dup2(tmpf.fileno(), 2)
            captured = tmpf
        except (OSError, ValueError, AttributeError):  # no real descriptors (a test's capture)
            captured = None
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield
        for w in caught:
            note(f"{w.category.__name__}: {w.message}")
    finally:
        for lg, prop in zip(libs, saved, strict=True):
            lg.removeHandler(handler)
            lg.propagate = prop
        if captured is not None:
            os.dup2(dups[0], 1)
            os.dup2(dups[1], 2)
            os.close(dups[0])
            os.close(dups[1])
            captured.seek(0)
            for line in captured.read().decode("utf-8", "replace").splitlines():
                note(line)
            captured.close()
