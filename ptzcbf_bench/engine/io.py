"""Atomic file output: a result file is either complete or absent."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from ptzcbf_bench.model.errors import InvalidArgument

__all__ = ["TABLE_SUFFIXES", "atomic_write", "ensure_dir", "write_table"]

TABLE_SUFFIXES = (".csv", ".parquet")


def ensure_dir(path: str | os.PathLike[str], name: str = "--out") -> Path:
    """Create ``path`` (and parents); raise InvalidArgument if that is impossible or it is not writable."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidArgument(name, str(path), f"cannot create the folder ({exc.strerror})") from None
    if not os.access(p, os.W_OK):
        raise InvalidArgument(name, str(path), "folder is not writable")
    return p


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp_path)`` then rename onto ``path``; on any error remove the temp file."""
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise InvalidArgument("--out", str(path), f"folder {str(parent)!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; results are ordinary files
        os.replace(tmp_path, target)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    return target


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_table(df: pd.DataFrame, path: str | os.PathLike[str]) -> Path:
    """Write ``df`` as CSV or Parquet by the file's suffix, atomically."""
    suffix = Path(path).suffix.lower()
    if suffix not in TABLE_SUFFIXES:
        raise InvalidArgument("--out", str(path), f"unsupported file type {suffix!r}; use one of {TABLE_SUFFIXES}")
    if suffix == ".csv":
        return atomic_write(path, lambda p: df.to_csv(p, index=False, float_format="%.17g"))
    return atomic_write(path, lambda p: df.to_parquet(p, index=False))
