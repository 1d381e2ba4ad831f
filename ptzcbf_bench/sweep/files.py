"""A sweep's files: atomic case files, the ``sweep.csv`` index, ``timings.csv``, the folder lock.

Every output carries a hash: ``cases/<key>.json`` holds the sha256 of ``cases/<key>.parquet``
and a digest of itself; ``cases/<key>.times.parquet`` holds a hash of its content in its
metadata. A resumed sweep trusts a finished case only if all of them match (:func:`verify_case`).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ptzcbf_bench.model.io import OutputError, atomic_write, sha256_file
from ptzcbf_bench.sweep.cases import _KEY_RE, _LOCK, FORMAT, TIMING_COLUMNS, SweepCase, SweepError
from ptzcbf_bench.sweep.keys import canonical_json

if TYPE_CHECKING:
    from ptzcbf_bench.sweep.compute import CaseResult

__all__ = ["build_index"]


def _clean(value: Any) -> Any:
    """JSON-safe: numpy scalars to Python, NaN to None, +-inf to the strings "inf"/"-inf"."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def _dump(doc: Mapping[str, Any]) -> str:
    return json.dumps(_clean(dict(doc)), sort_keys=True, indent=1, allow_nan=False) + "\n"


def _write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def _write_case(cases_dir: Path, case: SweepCase, res: CaseResult) -> None:
    """The case's files: ``.times.parquet``, ``.parquet``, then (last) the ``.json`` with their hashes.

    Not flushed to disk one by one (``fsync`` cost ~4 ms a file, more than the rest of a short case).
    """
    key = case.key
    written: list[Path] = []
    try:
        outputs = _write_outputs(cases_dir, key, res, written)
        doc = _clean(
            {
                "format": FORMAT,
                "key": key,
                "label": case.label,
                "case": case.identity(),
                "error": res.error,
                "rows": 0 if res.frame is None else len(res.frame),
                "summary": res.summary,
                "outputs": outputs,
            }
        )
        text = _dump({**doc, "digest": _doc_digest(doc)})
        # last: the .json marks the case finished
        _replace_into(cases_dir / f"{key}.json", lambda p: p.write_text(text, encoding="utf-8"))
    except BaseException:  # a full disk, a kill: leave no output without its .json (no orphan .times.parquet)
        for path in written:
            path.unlink(missing_ok=True)
        raise


def _write_outputs(cases_dir: Path, key: str, res: CaseResult, written: list[Path]) -> dict[str, str]:
    """Write the case's ``.times.parquet`` and ``.parquet`` (appending each to ``written``); their hashes."""
    if res.times is not None:
        times = cases_dir / f"{key}.times.parquet"
        written.append(times)
        _write_times(res.times, times)
    outputs = {}
    if res.frame is not None:
        buf = io.BytesIO()
        pq.write_table(_arrow(res.frame), buf)  # the bytes of write_table (frame.to_parquet), in half the time
        data = buf.getvalue()
        outputs["parquet"] = hashlib.sha256(data).hexdigest()
        frame = cases_dir / f"{key}.parquet"
        written.append(frame)
        _replace_into(frame, lambda p: p.write_bytes(data))
    return outputs


_MODE: list[int] = []


def _replace_into(path: Path, write: Callable[[Path], object]) -> None:
    """``atomic_write`` without its ``fsync`` calls: ``write(temp)``, then rename it onto ``path``."""
    if not _MODE:
        mask = os.umask(0)
        os.umask(mask)
        _MODE.append(0o666 & ~mask)  # mkstemp makes 0600; results are ordinary files
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        os.chmod(tmp_path, _MODE[0])
        os.replace(tmp_path, path)
    except BaseException as exc:
        tmp_path.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise OutputError("--out", str(path), f"cannot write ({exc.strerror or exc})") from None
        raise


def _doc_digest(doc: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of a case document without its ``digest``."""
    body = _clean({k: v for k, v in doc.items() if k != "digest"})
    return hashlib.sha256(canonical_json(body).encode("utf-8")).hexdigest()


def _table_digest(table: pa.Table) -> str:
    """sha256 of a table's column names, types and values (as numpy reads them back)."""
    h = hashlib.sha256()
    for name, col in zip(table.column_names, table.columns, strict=True):
        values = np.ascontiguousarray(col.to_numpy(zero_copy_only=False))
        h.update(f"{name}\0{col.type}\0".encode())
        h.update(values.tobytes() if values.dtype.kind in "biuf" else repr(values.tolist()).encode())
    return h.hexdigest()


def _arrow(frame: pd.DataFrame) -> pa.Table:
    """``frame`` as pandas' ``to_parquet(index=False)`` converts it, on this thread (no thread pool per call)."""
    return pa.Table.from_pandas(frame, preserve_index=False, nthreads=1)


def _write_times(times: pd.DataFrame, path: Path) -> None:
    table = _arrow(times)
    meta = {**(table.schema.metadata or {}), _TIMES_DIGEST: _table_digest(table).encode()}
    table = table.replace_schema_metadata(meta)
    _replace_into(path, lambda p: pq.write_table(table, p))


_TIMES_DIGEST = b"ptzcbf_bench.sha256"


def _read_doc(path: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == FORMAT else None


def verify_case(cases_dir: Path, key: str) -> tuple[dict[str, Any] | None, str]:
    """``(doc, "")`` if case ``key`` is finished and every file of it matches its hash, else ``(None, why)``
    (``why`` is ``""`` when there is no ``.json``: never finished)."""
    path = cases_dir / f"{key}.json"
    if not path.is_file():
        return None, ""
    doc = _read_doc(path)
    if doc is None:
        return None, "the .json is unreadable or of another case-file format"
    if doc.get("key") != key or doc.get("digest") != _doc_digest(doc):
        return None, "the .json does not match its digest (edited or damaged)"
    outputs: dict[str, Any] = doc["outputs"] if isinstance(doc.get("outputs"), dict) else {}
    pq_path = cases_dir / f"{key}.parquet"
    if "parquet" in outputs:
        if not pq_path.is_file():
            return None, "the .parquet is missing"
        if sha256_file(pq_path) != outputs["parquet"]:
            return None, "the .parquet does not match its sha256 (truncated or damaged)"
    elif not doc.get("error"):
        return None, "the .json names no .parquet"
    times = cases_dir / f"{key}.times.parquet"
    if times.exists():
        try:
            table = pq.read_table(times)
            ok = (table.schema.metadata or {}).get(_TIMES_DIGEST) == _table_digest(table).encode()
        except (OSError, ValueError, pa.ArrowException):
            ok = False
        if not ok:
            return None, "the .times.parquet does not match its hash (truncated or damaged)"
    return doc, ""


def _docs(cases_dir: Path, trusted: set[str] | None = None) -> tuple[list[dict[str, Any]], list[tuple[str, str]]]:
    """Every finished case's document, and ``(key, why)`` of the corrupt case files (those in ``trusted``,
    written or verified by this run, are not verified again)."""
    docs, corrupt = [], []
    for path in sorted(cases_dir.glob("*.json")):
        key = path.stem
        if not _KEY_RE.match(key):
            continue
        if trusted is not None and key in trusted:
            doc = _read_doc(path)
            if doc is not None and doc.get("key") == key:
                docs.append(doc)
            continue
        doc, why = verify_case(cases_dir, key)
        if doc is not None:
            docs.append(doc)
        elif why:
            corrupt.append((key, why))
    return docs, corrupt


_ID_COLS = ("key", "scenario", "label", "method", "solver", "solver_profile", "on_failure", "error")


def _sort_key(doc: dict[str, Any], names: list[str]) -> tuple[Any, ...]:
    c = doc["case"]
    params = c["params"]
    vals = tuple((0, 0.0) if params.get(n) is None else (1, float(params[n])) for n in names)
    return (c["scenario"], c["method"], c["solver"], c["solver_profile"], c["on_failure"], vals, doc["key"])


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _csv(header: list[str], rows: list[list[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([_cell(v) for v in row])
    return buf.getvalue()


def build_index(out: str | os.PathLike[str], docs: list[dict[str, Any]] | None = None) -> pd.DataFrame:
    """Rebuild ``OUT/sweep.csv`` from ``docs`` (default: every case whose files match their hashes); return it.

    Columns: ``key, scenario, label, method, solver, solver_profile, on_failure, error``, the scenario
    parameters that differ between cases (sorted by name), then the summary metrics (in
    :func:`ptzcbf_bench.engine.metrics.case_summary`'s order). Rows are sorted by scenario, method,
    solver, profile, policy, parameter values, key; floats written as their shortest ``repr``, NaN empty.
    """
    root = Path(out)
    if docs is None:
        docs = _docs(root / "cases")[0]
    all_params = sorted({n for d in docs for n in d["case"]["params"]})
    varying = [n for n in all_params if len({canonical_json(d["case"]["params"].get(n)) for d in docs}) > 1]
    docs.sort(key=lambda d: _sort_key(d, varying))
    metrics = list(dict.fromkeys(k for d in docs for k in d["summary"]))
    header = [*_ID_COLS, *varying, *metrics]
    rows = []
    for d in docs:
        c = d["case"]
        ident = [d["key"], c["scenario"], d["label"], c["method"], c["solver"], c["solver_profile"], c["on_failure"]]
        rows.append(
            [
                *ident,
                d.get("error"),
                *(c["params"].get(n) for n in varying),
                *(d["summary"].get(k) for k in metrics),
            ]
        )
    text = _csv(header, rows)
    _write_text(root / "sweep.csv", text)
    return pd.read_csv(io.StringIO(text)) if rows else pd.DataFrame(columns=header)


def _build_timings(root: Path, docs: list[dict[str, Any]]) -> None:
    header = ["key", "scenario", "label", "method", "solver", "solver_profile", "steps"]
    stats = ("median", "mean", "p95", "max", "total")
    header += [f"{col}_{s}" for col in TIMING_COLUMNS for s in stats]
    rows = []
    for d in sorted(docs, key=lambda d: d["key"]):
        path = root / "cases" / f"{d['key']}.times.parquet"
        if not path.is_file():
            continue
        times = pq.read_table(path)  # pyarrow, not pandas: a tenth of the time per file
        c = d["case"]
        row: list[Any] = [d["key"], c["scenario"], d["label"], c["method"], c["solver"], c["solver_profile"]]
        row.append(times.num_rows)
        for col in TIMING_COLUMNS:
            have = col in times.column_names
            v = (
                np.asarray(times.column(col).to_numpy(zero_copy_only=False), dtype=float)
                if have
                else np.full(1, np.nan)
            )
            row += [float(np.median(v)), float(np.mean(v)), float(np.quantile(v, 0.95)), float(v.max()), float(v.sum())]
        rows.append(row)
    _write_text(root / "timings.csv", _csv(header, rows))


@contextlib.contextmanager
def _folder_lock(root: Path) -> Iterator[None]:
    """One sweep writes into a folder at a time (released by the OS if the process dies)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        yield
        return
    fh = open(root / _LOCK, "a+")  # noqa: SIM115 - held for the whole block
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise SweepError(f"another sweep is writing into {str(root)!r}; wait for it or use another --out") from None
        yield
    finally:
        fh.close()


def _remove_stale_temps(*folders: Path) -> None:
    """Temp files left by a killed writer (only safe while holding the folder lock)."""
    for folder in folders:
        for tmp in folder.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)


def _missing_parents(path: Path) -> list[Path]:
    """``path`` and its ancestors that do not exist yet (deepest first)."""
    out = []
    p = path.absolute()
    while not p.exists() and p != p.parent:
        out.append(p)
        p = p.parent
    return out


def _remove_created(created: list[Path], *files: Path) -> None:
    """Undo the folders this run created (if they are still empty but for ``files``)."""
    if not created:
        return
    for f in files:
        with contextlib.suppress(OSError):
            f.unlink(missing_ok=True)
    for p in [created[0] / "cases", *created]:
        with contextlib.suppress(OSError):
            p.rmdir()
