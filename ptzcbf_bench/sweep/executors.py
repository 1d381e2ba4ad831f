"""Where a sweep's cases are computed: serially, in local processes, or on a Dask cluster.

Each executor hands every result to the client's ``sink`` (which checks and writes it) as
soon as it arrives, and returns the number of workers it used. Workers run
:func:`ptzcbf_bench.sweep.compute.compute_case`, looked up when the executor starts.
"""

from __future__ import annotations

import itertools
import os
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.paths import usable_cpus
from ptzcbf_bench.sweep import compute
from ptzcbf_bench.sweep.cases import EXECUTORS, SweepCase, SweepError
from ptzcbf_bench.sweep.compute import CaseResult

Sink = Callable[[SweepCase, CaseResult], None]


def _check_executor(
    executor: str, workers: int | None, scheduler: str | None, dask_local: int | None
) -> tuple[str, int]:
    if scheduler is not None and dask_local is not None:
        raise InvalidArgument("--scheduler", scheduler, "give either --scheduler or --dask-local, not both")
    if executor == "auto":
        dask = scheduler is not None or dask_local is not None
        executor = "dask" if dask else ("processes" if workers is not None else "serial")
    if executor not in EXECUTORS:
        raise InvalidArgument("--executor", executor, f"expected one of {EXECUTORS}")
    if (scheduler is not None or dask_local is not None) and executor != "dask":
        what = "--scheduler" if scheduler is not None else "--dask-local"
        raise InvalidArgument("--executor", executor, f"{what} needs the dask executor")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InvalidArgument("--workers", workers, "expected a whole number >= 1")
    if executor == "serial" and workers not in (None, 1):
        raise InvalidArgument("--workers", workers, "the serial executor runs one case at a time; use processes")
    if executor == "dask":
        if scheduler is None and dask_local is None:
            raise InvalidArgument("--executor", executor, "the dask executor needs --scheduler or --dask-local")
        if dask_local is not None and (isinstance(dask_local, bool) or not isinstance(dask_local, int)):
            raise InvalidArgument("--dask-local", dask_local, "expected a whole number >= 1")
        if dask_local is not None and dask_local < 1:
            raise InvalidArgument("--dask-local", dask_local, "expected a whole number >= 1")
        if scheduler is not None and not re.match(r"^(tcp|tls|ws|wss|ucx)://[^/\s]+$", scheduler):
            raise InvalidArgument("--scheduler", scheduler, "expected a scheduler address like tcp://HOST:8786")
        if workers is not None:
            raise InvalidArgument("--workers", workers, "with dask, the cluster sets the workers (--dask-local N)")
    if executor == "processes":
        return executor, workers or usable_cpus()
    return executor, dask_local or 1


def _run_serial(todo: list[SweepCase], sink: Sink, n: int, scheduler: str | None, timeout: float) -> int:
    compute_case = compute.compute_case
    for case in todo:
        sink(case, compute_case(case))
    return 1


def _alive(pid: int) -> bool:
    """Is process ``pid`` running? A zombie (killed, not yet reaped by its parent) is not."""
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, PermissionError):  # PermissionError: the pid was reused by another user's process
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:  # not Linux: trust kill(pid, 0)
        return True
    return stat.rpartition(")")[2].split()[0] not in ("Z", "X")


def _worker_init(client_pid: int) -> None:
    """Worker initializer: Ctrl-C is the client's to handle; exit when the client is gone (after a ``kill -9``
    a pool worker, holding both ends of its task pipe, would wait for work forever)."""
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while _alive(client_pid):
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="ptzcbf-sweep-client-watch", daemon=True).start()


_IN_FLIGHT_PER_WORKER = 4
"""Cases submitted ahead per worker: enough to keep workers busy; a finished case's result (its
trajectory) is dropped once written, so the client's memory does not grow with the sweep."""


def _run_processes(todo: list[SweepCase], sink: Sink, n: int, scheduler: str | None, timeout: float) -> int:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    methods = multiprocessing.get_all_start_methods()
    if "forkserver" in methods:
        ctx: Any = multiprocessing.get_context("forkserver")
        # Workers fork from a server that has imported everything once (about 1.5 s each otherwise).
        ctx.set_forkserver_preload(["ptzcbf_bench.sweep.core", "ptzcbf_bench.model.registry"])
    else:  # pragma: no cover - not POSIX
        ctx = multiprocessing.get_context("spawn")
    n = min(n, len(todo))
    pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),))
    futures: dict[Any, SweepCase] = {}
    queue = iter(todo)
    try:
        while True:
            for case in itertools.islice(queue, max(0, _IN_FLIGHT_PER_WORKER * n - len(futures))):
                futures[pool.submit(compute.compute_case, case)] = case
            if not futures:
                break
            done, _pending = wait(futures, return_when=FIRST_COMPLETED)
            for fut in done:
                sink(futures.pop(fut), fut.result())
    except BaseException:
        for fut in futures:
            fut.cancel()
        for proc in list(getattr(pool, "_processes", {}).values()):  # no public terminate before 3.14
            proc.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return n


def _run_dask(todo: list[SweepCase], sink: Sink, n: int, scheduler: str | None, timeout: float) -> int:
    import logging

    try:
        import distributed
    except ImportError:
        raise SweepError("the dask executor needs the 'distributed' package; pip install distributed") from None
    cluster = None
    client = None
    try:
        if scheduler is not None:
            try:
                client = distributed.Client(scheduler, timeout=timeout, set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise InvalidArgument(
                    "--scheduler", scheduler, f"cannot connect within {timeout:g} s ({type(exc).__name__})"
                ) from None
        else:
            cluster = distributed.LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",  # a free port, never a clash (nor its warning) with 8787
                silence_logs=logging.ERROR,
            )
            client = distributed.Client(cluster, set_as_default=False)
        n = len(client.scheduler_info().get("workers", {})) if scheduler is not None else n
        futures = client.map(compute.compute_case, todo, pure=False)
        by_key = {fut.key: case for fut, case in zip(futures, todo, strict=True)}
        try:
            for fut in distributed.as_completed(futures, loop=client.loop):
                sink(by_key.pop(fut.key), fut.result())
                fut.release()  # the cluster may forget the result: it is written
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    return n


_EXECUTE: dict[str, Callable[[list[SweepCase], Sink, int, str | None, float], int]] = {
    "serial": _run_serial,
    "processes": _run_processes,
    "dask": _run_dask,
}
