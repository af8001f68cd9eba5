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
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent or ".")
    os.close(fd)
    tmp_p = Path(tmp)
    try:
        yield tmp_p
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_p, 0o666 & ~umask)
        os.replace(tmp_p, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_p.unlink()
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
