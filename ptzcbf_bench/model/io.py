"""Atomic file output: a result file is either complete or absent.

A file is written to a temp file in its folder, fsynced, renamed onto its name, and the folder fsynced:
after a crash the name holds the old content or the new. An operating-system error raises
:class:`OutputError` naming the file, never a bare ``OSError``.
"""

from __future__ import annotations

import errno as _errno
import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ptzcbf_bench.model.errors import InvalidArgument

if TYPE_CHECKING:  # pandas is imported by the callers that make tables, not by every atomic write (0.3 s)
    import pandas as pd

__all__ = [
    "TABLE_SUFFIXES",
    "OutputError",
    "atomic_write",
    "check_writable",
    "ensure_dir",
    "folders_at",
    "json_default",
    "plain_json",
    "prune_new_folders",
    "read_record",
    "remove_temp_files",
    "sha256_file",
    "write_record",
    "write_table",
]

TABLE_SUFFIXES = (".csv", ".parquet")


class OutputError(InvalidArgument):
    """An output file or folder cannot be written (full disk, read-only folder, no permission ...).

    The message names the path and the operating system's reason (``"No space left on device"``).
    """


def _os_reason(exc: OSError) -> str:
    code = _errno.errorcode.get(exc.errno or 0, "")
    text = exc.strerror or str(exc) or type(exc).__name__
    return f"{text} [{code}]" if code else text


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


def check_writable(path: str | os.PathLike[str], name: str = "--out") -> Path:
    """Check, creating nothing, that folder ``path`` exists writable or could be created; return it.

    Raises InvalidArgument when ``path`` (or the nearest existing folder above it) is a file or not writable.
    """
    p = Path(path)
    probe = p
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        where = "" if probe == p else f" ({str(probe)!r} is a file)"
        raise InvalidArgument(name, str(path), f"cannot create the folder (not a folder{where})")
    if probe.exists() and not os.access(probe, os.W_OK):
        raise InvalidArgument(name, str(path), f"folder {str(probe)!r} is not writable")
    return p


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp_path)``, flush it to disk, rename it onto ``path``; on any error remove the temp file.

    Raises
    ------
    OutputError
        When the operating system refuses (full disk, read-only folder ...); nothing is left behind.
    """
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise InvalidArgument("--out", str(path), f"folder {str(parent)!r} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=parent)
    except OSError as exc:
        raise OutputError("--out", str(path), f"cannot write ({_os_reason(exc)})") from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        _fsync(tmp_path)
        os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; results are ordinary files
        os.replace(tmp_path, target)
    except BaseException as exc:
        tmp_path.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise OutputError("--out", str(path), f"cannot write ({_os_reason(exc)})") from None
        raise
    _fsync(parent, folder=True)
    return target


def _fsync(path: Path, *, folder: bool = False) -> None:
    """Flush ``path``'s data (a folder: its entries) to disk; a folder some file systems cannot flush is skipped."""
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if folder else 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        if folder:  # e.g. no folder handles on this platform: the rename itself is still atomic
            return
        raise
    try:
        os.fsync(fd)
    except OSError as exc:
        if not (folder and exc.errno in (_errno.EINVAL, _errno.ENOTSUP, _errno.EBADF)):
            raise
    finally:
        os.close(fd)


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


def sha256_file(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def remove_temp_files(root: str | os.PathLike[str]) -> None:
    """Remove the temp files of :func:`atomic_write` (``.<name>.<random>.tmp``) left under ``root`` by a crash."""
    for path in Path(root).rglob(".*.tmp"):
        path.unlink(missing_ok=True)


def folders_at(root: str | os.PathLike[str]) -> set[Path]:
    """The folders at and under ``root`` now, and the nearest existing one above it (for :func:`prune_new_folders`)."""
    top = Path(root)
    probe = top
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    return {probe, *((top, *(p for p in top.rglob("*") if p.is_dir())) if top.is_dir() else ())}


def prune_new_folders(root: str | os.PathLike[str], existed: set[Path]) -> None:
    """Remove the empty folders at, under and above ``root`` not in ``existed`` (:func:`folders_at` before a run)."""
    top = Path(root)
    if top.is_dir():
        for folder in sorted((p for p in top.rglob("*") if p.is_dir()), key=lambda p: len(p.parts), reverse=True):
            if folder not in existed and not any(folder.iterdir()):
                folder.rmdir()
    folder = top
    while folder not in existed and folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()
        folder = folder.parent


def json_default(value: Any) -> Any:
    """``json.dumps(default=...)``: numpy arrays and scalars as plain values, anything else as text."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def plain_json(value: Any) -> Any:
    """``value`` exactly as JSON reads it back (numpy values made plain; floats round-trip exactly)."""
    return json.loads(json.dumps(value, default=json_default))


def write_record(path: str | os.PathLike[str], signature: Any, payload: dict[str, Any], files: Sequence[str]) -> Path:
    """A JSON record marking ``files`` (names in its folder) finished: their SHA-256, ``signature`` and ``payload``.

    Written last: its presence with intact files (:func:`read_record`) says the work is done.
    """
    folder = Path(path).parent
    doc = {"signature": signature, "files": {n: sha256_file(folder / n) for n in files}, **payload}
    text = json.dumps(doc, indent=1, default=json_default)
    return atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def read_record(path: str | os.PathLike[str], signature: Any) -> dict[str, Any] | None:
    """The record :func:`write_record` wrote for ``signature``, if its files are all there unchanged; else ``None``."""
    folder = Path(path).parent
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        if not isinstance(doc, dict) or doc.get("signature") != signature or not doc.get("files"):
            return None
        if any(sha256_file(folder / name) != digest for name, digest in doc["files"].items()):
            return None
    except (OSError, ValueError, TypeError, AttributeError):
        return None
    return doc
