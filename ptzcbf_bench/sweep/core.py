"""Sweeps: many cases, each stored under a content key; resumable, deterministic, local or on Dask.

:func:`plan_sweep` makes the :class:`SweepCase` list (scenario x method x solver x parameters) and
:func:`run_sweep` computes the unfinished ones. A case's **content key** is the sha256 of a canonical
JSON of everything that determines its result, the package versions and a fingerprint of
ptzcbf_bench's own source included (:mod:`~ptzcbf_bench.sweep.keys`). A rerun skips the cases whose
files match their hashes (one that does not is recomputed, with a warning); ``force=True``
recomputes them all. A worker whose versions differ from the planner's raises :class:`SweepError`.

Files under ``OUT`` (each written atomically: a temp file renamed into place; the index files are
flushed to disk too, the case files not one by one: after a machine crash a lost or torn case file
fails its hash and is recomputed)::

    cases/<key>.parquet        trajectory, timing columns removed          byte-identical
    cases/<key>.json           the case (what the key hashes) + summary    byte-identical
    cases/<key>.times.parquet  per-step solve_time_s, build_time_s         varies (timings)
    sweep.csv                  one row per finished case, sorted           byte-identical
    timings.csv                per-case solve/build time statistics        varies (timings)
    run.json                   the last run: executor, counts, elapsed     varies
    .sweep.lock                held (flock) while a sweep writes here

"Byte-identical": the same cases with the same versions on the same kind of machine give the same
bytes, whatever the executor, the number of workers, the order in which cases finish, or whether the
sweep was interrupted and resumed. A case is *finished* when its ``.json`` (written last) exists and
its files match the hashes stored with it; ``sweep.csv`` is rebuilt at the end of every completed run.
Workers only compute and return a :class:`CaseResult`; the client process writes every file, so a
Dask cluster needs no shared file system, one sweep writes a folder at a time (the lock), and
killing a worker never leaves a partial file.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.io import ensure_dir
from ptzcbf_bench.sweep.cases import (
    _LOCK,
    DETERMINISTIC_FILES,
    EXECUTORS,
    FORMAT,
    Progress,
    SweepCase,
    SweepError,
    plan_sweep,
)
from ptzcbf_bench.sweep.compute import CaseResult, compute_case
from ptzcbf_bench.sweep.executors import _EXECUTE, _check_executor
from ptzcbf_bench.sweep.files import (
    _build_timings,
    _docs,
    _dump,
    _folder_lock,
    _missing_parents,
    _remove_created,
    _remove_stale_temps,
    _write_case,
    _write_text,
    build_index,
    verify_case,
)
from ptzcbf_bench.sweep.keys import SOURCE_ID_ENV, source_fingerprint

_LOG = logging.getLogger("ptzcbf_bench.sweep")

__all__ = [
    "DETERMINISTIC_FILES",
    "EXECUTORS",
    "SOURCE_ID_ENV",
    "CaseResult",
    "SweepCase",
    "SweepError",
    "SweepResult",
    "build_index",
    "compute_case",
    "plan_sweep",
    "run_sweep",
    "source_fingerprint",
]


@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    ``corrupt``: ``(key, why)`` of the planned cases whose files did not match their hashes
    (recomputed); ``excluded``: the same for other case files in ``OUT/cases``, left out of
    ``sweep.csv``. Both are logged and kept in ``run.json``.
    """

    out: Path
    total: int
    computed: int
    skipped: int
    failed: int
    elapsed_s: float
    index: pd.DataFrame
    corrupt: list[tuple[str, str]] = field(default_factory=list)
    excluded: list[tuple[str, str]] = field(default_factory=list)


@dataclass
class _Sink:
    """The client's end of a run: checks each worker's result, writes its files, counts it."""

    cases_dir: Path
    progress: Progress | None
    counts: dict[str, int] = field(default_factory=lambda: {"done": 0, "failed": 0})
    wrote_any: bool = False
    written: set[str] = field(default_factory=set)

    def __call__(self, case: SweepCase, res: CaseResult) -> None:
        if res.fatal is not None:
            raise SweepError(f"case {case.label!r} ({case.scenario}, {case.method}/{case.solver}): {res.fatal}")
        if res.versions != case.versions:
            raise SweepError(
                f"worker {res.host} (pid {res.pid}) has versions {res.versions}, the sweep was planned "
                f"with {case.versions}; install the same versions everywhere"
            )
        _write_case(self.cases_dir, case, res)
        self.wrote_any = True
        self.written.add(case.key)
        event = "failed" if res.error else "done"
        self.counts[event] += 1
        if self.progress is not None:
            self.progress(event, case)

    @property
    def computed(self) -> int:
        return self.counts["done"] + self.counts["failed"]


def _unfinished(
    cases: list[SweepCase], cases_dir: Path, force: bool, progress: Progress | None
) -> tuple[list[SweepCase], set[str], list[tuple[str, str]]]:
    """The cases to compute (all with ``force``), the keys verified finished, and ``(key, why)`` of the corrupt ones."""
    todo, verified, corrupt = [], set(), []
    for c in cases:
        if force:
            todo.append(c)
            continue
        doc, why = verify_case(cases_dir, c.key)
        if doc is not None:
            verified.add(c.key)
            if progress is not None:
                progress("skipped", c)
            continue
        if why:
            _LOG.warning("sweep: case %s (%s) is recomputed: %s", c.key[:12], c.label, why)
            corrupt.append((c.key, why))
        todo.append(c)
    return todo, verified, corrupt


def _finish(root: Path, run_info: dict[str, Any], started: float, trusted: set[str]) -> tuple[pd.DataFrame, list[Any]]:
    """Rebuild ``sweep.csv`` and ``timings.csv`` from every finished case (the index and ``(key, why)`` of the
    corrupt ones, left out), then write ``run.json``."""
    docs, excluded = _docs(root / "cases", trusted)
    for key, why in excluded:
        _LOG.warning("sweep: case file %s is left out of sweep.csv: %s", key[:12], why)
    index = build_index(root, docs)
    _build_timings(root, docs)
    corrupt = run_info.pop("corrupt", [])
    run_info = {
        **run_info,
        "recomputed_corrupt": [{"key": k, "why": w} for k, w in corrupt],
        "excluded_corrupt": [{"key": k, "why": w} for k, w in excluded],
        "elapsed_s": round(time.perf_counter() - started, 3),
    }
    _write_text(root / "run.json", _dump({"format": FORMAT, **run_info}))
    return index, excluded


def run_sweep(
    cases: Sequence[SweepCase],
    out: str | os.PathLike[str],
    *,
    executor: str = "auto",
    workers: int | None = None,
    scheduler: str | None = None,
    dask_local: int | None = None,
    connect_timeout: float = 10.0,
    force: bool = False,
    progress: Progress | None = None,
    command: str = "",
) -> SweepResult:
    """Compute every unfinished case of ``cases`` and write its files under ``out``.

    Parameters
    ----------
    cases : sequence of SweepCase
        From :func:`plan_sweep`.
    out : path
        Results folder (created if needed).
    executor : {"auto", "serial", "processes", "dask"}, default "auto"
        ``auto``: dask if ``scheduler`` or ``dask_local`` is given, processes if
        ``workers`` is, else serial.
    workers : int, optional
        Processes of the ``processes`` executor (default: :func:`~ptzcbf_bench.model.paths.usable_cpus`).
    scheduler : str, optional
        Address of a running ``distributed`` scheduler (``tcp://HOST:8786``).
    dask_local : int, optional
        Start a ``distributed.LocalCluster`` with this many single-threaded worker processes.
    connect_timeout : float, default 10
        Seconds to wait for ``scheduler``.
    force : bool, default False
        Recompute finished cases too.
    progress : callable, optional
        ``progress(event, case)`` per case: ``"skipped"``, ``"done"`` or ``"failed"``.

    Raises
    ------
    KeyboardInterrupt
        After cancelling the pending cases: finished cases are kept (their files are
        complete), nothing partial is left, ``sweep.csv`` is not rewritten.
    SweepError
        The folder is locked by another sweep, a worker's package versions differ from
        the planner's, or a case raised a typed error on a worker.
    """
    started = time.perf_counter()
    executor, n = _check_executor(executor, workers, scheduler, dask_local)
    if connect_timeout <= 0 or not math.isfinite(connect_timeout):
        raise InvalidArgument("--connect-timeout", connect_timeout, "expected a finite number of seconds > 0")
    unique = list({c.key: c for c in cases}.values())
    root_path = Path(out)
    created = _missing_parents(root_path)
    root = ensure_dir(root_path)
    try:
        cases_dir = ensure_dir(root / "cases")
    except BaseException:
        _remove_created(created)
        raise
    sink = _Sink(cases_dir, progress)
    try:
        with _folder_lock(root):
            _remove_stale_temps(root, cases_dir)
            todo, verified, corrupt = _unfinished(unique, cases_dir, force, progress)
            used = _EXECUTE[executor](todo, sink, n, scheduler, connect_timeout) if todo else 0
            skipped = len(unique) - len(todo)
            counts = {"total": len(unique), "computed": sink.computed, "failed": sink.counts["failed"]}
            run_info = {"command": command, "executor": executor, "workers": used, "scheduler": scheduler}
            info = {**run_info, **counts, "skipped": skipped, "corrupt": corrupt}
            index, excluded = _finish(root, info, started, verified | sink.written)
    except BaseException:
        if not sink.wrote_any:
            _remove_created(created, root / _LOCK)
        raise
    elapsed = time.perf_counter() - started
    failed = sink.counts["failed"]
    return SweepResult(root, len(unique), sink.computed, skipped, failed, elapsed, index, corrupt, excluded)


source_fingerprint()  # at import: the code this process runs (see its docstring)
