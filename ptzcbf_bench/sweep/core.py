"""Sweeps: many cases, each stored under a content key; resumable, deterministic, local or on Dask.

A sweep is a list of :class:`SweepCase` (scenario x method x solver x parameters), made by
:func:`plan_sweep` and run by :func:`run_sweep`. Each case has a **content key**: the sha256 of
a canonical JSON of everything that determines its result (scenario name, method, solver,
solver profile and effective settings, every scenario parameter, method parameters, the
failure policy and fallback solvers, and the versions of ptzcbf-bench, numpy, scipy, pandas,
pyarrow, numba and the solver packages). The versions also hold a fingerprint of ptzcbf_bench's
own source (see :func:`source_fingerprint`: an editable install keeps its version while its code changes),
the distributions providing third-party plugins, and a TOML scenario file's hash. A rerun
skips the cases whose files exist and match their hashes (a case file that does not is
recomputed, with a warning; see :mod:`~ptzcbf_bench.sweep.files`); ``force=True`` recomputes
them. Every worker must have the same versions as the planner: a result computed elsewhere
raises :class:`SweepError`.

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

"Byte-identical" means: the same cases with the same package versions on the same kind of
machine give the same bytes, whatever the executor, the number of workers, the order in
which cases finish, or whether the sweep was interrupted and resumed. A case is *finished*
when its ``.json`` exists (it is written last, after its Parquet files) and its files match
the hashes stored with it (the ``.json`` holds the ``.parquet``'s sha256 and a digest of
itself, the ``.times.parquet`` a hash of its content); ``sweep.csv`` is rebuilt at the end of
every completed run from every finished case file in ``OUT/cases`` (corrupt ones left out).

Who writes: workers only compute and return a :class:`CaseResult`; the client process (the
one calling :func:`run_sweep`) writes every file. A remote Dask cluster therefore needs no
shared file system, there is a single writer per folder (enforced by the lock), and killing
a worker can never leave a partial file.

The modules: :mod:`~ptzcbf_bench.sweep.keys` (canonical JSON, versions, source fingerprint),
:mod:`~ptzcbf_bench.sweep.cases` (cases, :func:`plan_sweep`), :mod:`~ptzcbf_bench.sweep.compute`
(one case, on a worker), :mod:`~ptzcbf_bench.sweep.files` (case files, index, lock),
:mod:`~ptzcbf_bench.sweep.executors` (serial, processes, Dask) and this one (:func:`run_sweep`).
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
    _verify,
    _write_case,
    _write_text,
    build_index,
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
    ``sweep.csv``. Both are logged (logger ``ptzcbf_bench.sweep``) and kept in ``run.json``.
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
    """The cases to compute (all with ``force``), the keys verified finished, and the corrupt ones.

    ``progress("skipped", case)`` for a finished case whose files match their hashes; a case
    whose files do not is computed again, and ``(key, why)`` says so (logged as a warning).
    """
    todo, verified, corrupt = [], set(), []
    for c in cases:
        if force:
            todo.append(c)
            continue
        doc, why = _verify(cases_dir, c.key)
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
    """Rebuild ``sweep.csv`` and ``timings.csv`` from every finished case, then write ``run.json``.

    Case files this run did not write or verify are verified first; corrupt ones are left out
    (and returned as ``(key, why)``).
    """
    docs, excluded = _docs(root / "cases", trusted)
    for key, why in excluded:
        _LOG.warning("sweep: case file %s is left out of sweep.csv: %s", key[:12], why)
    index = build_index(root, docs)
    _build_timings(root, docs)
    corrupt = [{"key": k, "why": w} for k, w in run_info.pop("corrupt", [])]
    run_info = {
        **run_info,
        "recomputed_corrupt": corrupt,
        "excluded_corrupt": [{"key": k, "why": w} for k, w in excluded],
    }
    run_info = {**run_info, "elapsed_s": round(time.perf_counter() - started, 3)}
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
        Processes of the ``processes`` executor (default: the CPU count).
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
