"""A sweep's files: atomic case files, the ``sweep.csv`` index, ``timings.csv``, the folder lock."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from ptzcbf_bench.engine.io import atomic_write, write_table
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
    key = case.key
    if res.times is not None:
        write_table(res.times, cases_dir / f"{key}.times.parquet")
    if res.frame is not None:
        write_table(res.frame, cases_dir / f"{key}.parquet")
    doc = {
        "format": FORMAT,
        "key": key,
        "label": case.label,
        "case": case.identity(),
        "error": res.error,
        "rows": 0 if res.frame is None else len(res.frame),
        "summary": res.summary,
    }
    _write_text(cases_dir / f"{key}.json", _dump(doc))  # last: its presence marks the case finished


def _read_doc(path: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == FORMAT else None


def _finished(cases_dir: Path, key: str) -> bool:
    doc = _read_doc(cases_dir / f"{key}.json")
    if doc is None or doc.get("key") != key:
        return False
    return bool(doc.get("error")) or (cases_dir / f"{key}.parquet").is_file()


def _docs(cases_dir: Path) -> list[dict[str, Any]]:
    docs = []
    for path in sorted(cases_dir.glob("*.json")):
        if not _KEY_RE.match(path.stem):
            continue
        doc = _read_doc(path)
        if doc is not None and doc.get("key") == path.stem:
            docs.append(doc)
    return docs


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


def build_index(out: str | os.PathLike[str]) -> pd.DataFrame:
    """Rebuild ``OUT/sweep.csv`` from every finished case file; return it as a DataFrame.

    Columns: ``key, scenario, label, method, solver, solver_profile, on_failure, error``,
    then the scenario parameters that differ between cases (sorted by name), then the
    summary metrics (in the order :func:`ptzcbf_bench.engine.metrics.case_summary` gives them).
    Rows are sorted by scenario, method, solver, profile, policy, parameter values, key.
    Floats are written as Python's shortest round-trip ``repr``, NaN as an empty cell.
    """
    root = Path(out)
    docs = _docs(root / "cases")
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
        times = pd.read_parquet(path)
        c = d["case"]
        row: list[Any] = [d["key"], c["scenario"], d["label"], c["method"], c["solver"], c["solver_profile"]]
        row.append(len(times))
        for col in TIMING_COLUMNS:
            v = times[col].to_numpy(dtype=float) if col in times else np.full(1, np.nan)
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
