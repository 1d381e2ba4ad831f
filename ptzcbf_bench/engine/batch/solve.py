"""The batched exact solver: :func:`solve_qp_batch` runs the compiled Goldfarb-Idnani kernel
(:mod:`ptzcbf_bench.solvers._gi_kernel`) over ``B`` QPs, threads over disjoint member ranges,
and checks every answer independently (:mod:`.check`)."""

from __future__ import annotations

import itertools
import numbers
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from ptzcbf_bench.engine.batch.check import BatchResiduals, check_range
from ptzcbf_bench.model._validation import FloatArray, as_float_array
from ptzcbf_bench.model.errors import InvalidArgument, ShapeError
from ptzcbf_bench.model.paths import usable_cpus
from ptzcbf_bench.model.qp import QPBatch, Tolerance
from ptzcbf_bench.solvers._gi_kernel import (
    EPS_DEP,
    FEAS_TOL,
    INACCURATE,
    OPTIMAL,
    REFINE,
    STATUS_CODES,
    gi_range,
    scaling,
    workspace,
)

__all__ = ["STATUS_CODES", "BatchSolution", "default_threads", "solve_batch", "solve_qp_batch"]

STATUS_NAMES = np.array([s.value for s in STATUS_CODES])
"""``STATUS_NAMES[code]``: the status value (``"optimal"`` ...) of an int8 status code."""


@dataclass
class BatchSolution:
    """``B`` solves: ``z`` (B, nz), duals ``y`` (B, nc) (``>= 0``, 0 on inactive rows).

    ``status`` holds int8 codes into :data:`STATUS_CODES` after the independent check
    (a claimed optimum failing it is ``inaccurate``); ``claimed`` the solver's own.
    Rows of ``z``/``y`` are NaN where the solver returned no point.
    """

    z: FloatArray
    y: FloatArray
    status: np.ndarray
    claimed: np.ndarray
    iterations: np.ndarray
    residuals: BatchResiduals
    solve_time_s: float = 0.0
    check_time_s: float = 0.0

    @property
    def found(self) -> np.ndarray:
        """Boolean (B,): the answer passed the independent check."""
        return np.asarray(self.status == OPTIMAL)

    def status_names(self) -> np.ndarray:
        """Status values as strings (``"optimal"``, ``"primal_infeasible"`` ...), shape (B,)."""
        return np.asarray(STATUS_NAMES[self.status])

    def __len__(self) -> int:
        return int(self.z.shape[0])


# -- threads -------------------------------------------------------------------------------
_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0
_MIN_PER_THREAD = 2048
"""Members per thread below which the batch is solved on the calling thread alone."""


def default_threads() -> int:
    """Threads the batched solver uses by default: ``PTZCBF_BATCH_THREADS`` or the usable cores."""
    env = os.environ.get("PTZCBF_BATCH_THREADS", "")
    if env.strip():
        try:
            return max(1, int(env))
        except ValueError:
            raise InvalidArgument("PTZCBF_BATCH_THREADS", env, "expected an integer >= 1") from None
    return usable_cpus()


def _threads(threads: int | None, B: int) -> int:
    nt = default_threads() if threads is None else int(threads)
    if nt < 1:
        raise InvalidArgument("threads", threads, "expected an integer >= 1 (or None for the default)")
    return max(1, min(nt, B // _MIN_PER_THREAD))


def _pool(nt: int) -> ThreadPoolExecutor:
    global _POOL, _POOL_SIZE
    if _POOL is None or nt - 1 > _POOL_SIZE:
        if _POOL is not None:
            _POOL.shutdown(wait=False)
        _POOL = ThreadPoolExecutor(max_workers=max(1, nt - 1), thread_name_prefix="ptzcbf-batch")
        _POOL_SIZE = nt - 1
    return _POOL


def _run_ranges(work: Callable[[int, int], tuple[int, int]], nt: int, B: int) -> list[int]:
    """``work(lo, hi)`` over members ``0..B-1`` on ``nt`` threads: ``[solve ns, check ns]`` of wall time."""
    if nt <= 1:
        return list(work(0, B)) if B else [0, 0]
    w0 = time.perf_counter_ns()
    # chunks pulled from a shared counter, so a thread the OS does not schedule (other
    # processes on the cores) delays at most its current chunk, not half the batch
    n_chunks = max(nt, min(3 * nt, B // 1024))
    bounds = [B * i // n_chunks for i in range(n_chunks + 1)]
    counter = itertools.count()

    def pull() -> list[tuple[int, int]]:
        done = []
        while (i := next(counter)) < n_chunks:
            done.append(work(bounds[i], bounds[i + 1]))
        return done

    futures = [_pool(nt).submit(pull) for _ in range(nt - 1)]
    parts = pull()
    for f in futures:
        parts.extend(f.result())
    # wall time split in the ratio of the threads' summed solve and check times
    total = max(1, sum(a + c for a, c in parts))
    wall = time.perf_counter_ns() - w0
    return [wall * sum(a for a, _ in parts) // total, wall * sum(c for _, c in parts) // total]


# -- the solver ----------------------------------------------------------------------------
def _validated(H: Any, q: Any, A: Any, b: Any, max_iter: int | None) -> tuple[Any, Any, Any, Any]:
    """``H, q, A, b`` as float arrays of consistent shapes (ShapeError / InvalidArgument naming the argument)."""
    Ha = as_float_array("H", H)
    if Ha.ndim not in (2, 3) or Ha.shape[-1] != Ha.shape[-2]:
        raise ShapeError("H", H, f"expected shape (nz, nz) or (B, nz, nz), got {Ha.shape}")
    nz = Ha.shape[-1]
    qa = as_float_array("q", q, (None, nz), finite=False)
    Bn = qa.shape[0]
    Aa = as_float_array("A", A, (Bn, None, nz), finite=False)
    ba = as_float_array("b", b, (Bn, Aa.shape[1]), finite=False)
    if Ha.ndim == 3 and Ha.shape[0] != Bn:
        raise ShapeError("H", H, f"per-member H must have shape ({Bn}, {nz}, {nz}), got {Ha.shape}")
    if max_iter is not None and (not isinstance(max_iter, numbers.Integral) or max_iter < 1):
        raise InvalidArgument("max_iter", max_iter, "expected an integer >= 1")
    return Ha, qa, Aa, ba


def _active_set(active: np.ndarray | None, B: int, nc: int) -> np.ndarray:
    """The kernel's active-set buffer: ``active`` itself (checked; updated in place) or zeros."""
    if active is None:
        return np.zeros((B, nc), dtype=np.int8)
    if not isinstance(active, np.ndarray) or active.shape != (B, nc) or active.dtype != np.int8:
        raise ShapeError("active", active, f"expected an int8 array of shape ({B}, {nc})")
    if not active.flags.c_contiguous or not active.flags.writeable:
        raise InvalidArgument("active", active, "must be a writeable C-contiguous array (it is updated)")
    return active


def solve_qp_batch(
    H: Any,
    q: Any,
    A: Any,
    b: Any,
    *,
    tol: Tolerance | None = None,
    max_iter: int | None = None,
    validate: bool = True,
    threads: int | None = None,
    active: np.ndarray | None = None,
) -> BatchSolution:
    """Solve ``B`` strictly convex QPs ``min 1/2 z'Hz + q'z s.t. A z <= b`` exactly.

    Parameters
    ----------
    H : array_like, shape (nz, nz) (shared) or (B, nz, nz) (per member)
        Symmetric positive definite.
    q : array_like, shape (B, nz)
    A : array_like, shape (B, nc, nz)
    b : array_like, shape (B, nc)
        ``+inf`` marks an inactive row; NaN / ``-inf`` give that member status ``error``.
    tol : Tolerance, optional
        Of the independent check (:func:`batch_residuals`).
    max_iter : int, optional
        Active-set iterations per member (default ``10 (nz + nc) + 20``).
    validate : bool, default True
        Check shapes and ``H``; the simulator passes ``False`` after its first step.
    threads : int, optional
        Threads over the batch (the compiled kernel releases the GIL); default
        :func:`default_threads`, and one thread below 2048 members per thread.
    active : ndarray of int8, shape (B, nc), optional
        Warm start (in/out): rows believed active (1) from a previous solve; the guess is
        accepted only where it satisfies the KKT conditions (independent rows,
        multipliers >= 0, every other row feasible), else that member starts cold.
        On return it holds each member's final active set. Either way the answer is the
        exact solution (the refinement runs on the final active set); ``iterations`` is 0
        where the guess was accepted.

    Returns
    -------
    BatchSolution
    """
    Ha, qa, Aa, ba = _validated(H, q, A, b, max_iter) if validate else (H, q, A, b)
    Bn, nz = qa.shape
    nc = ba.shape[1]
    Lt = scaling(Ha)
    qa = np.ascontiguousarray(qa, dtype=np.float64)
    Aa = np.ascontiguousarray(Aa, dtype=np.float64)
    ba = np.ascontiguousarray(ba, dtype=np.float64)
    z = np.empty((Bn, nz))
    y = np.empty((Bn, nc))
    claimed = np.empty(Bn, dtype=np.int8)
    iters = np.empty(Bn, dtype=np.int32)
    mi = int(max_iter) if max_iter is not None else 10 * (nz + nc) + 20
    warm = active is not None
    ws = _active_set(active, Bn, nc)
    Hs = np.ascontiguousarray(Ha[None] if Ha.ndim == 2 else Ha, dtype=np.float64)
    diag = bool(np.all(Hs[:, ~np.eye(nz, dtype=bool)] == 0.0))  # then L is diagonal: skip the zero products
    tol = tol or Tolerance()
    out = np.empty((Bn, 7))
    passed = np.empty(Bn, dtype=np.bool_)
    data, outs, opts = (Lt, Hs, qa, Aa, ba), (z, y, claimed, iters), (FEAS_TOL, EPS_DEP, mi, REFINE, diag, warm)

    def work(lo: int, hi: int) -> tuple[int, int]:
        t0 = time.perf_counter_ns()
        gi_range(lo, hi, data, outs, ws, workspace(nz, nc), opts)
        t1 = time.perf_counter_ns()
        check_range(lo, hi, Hs, qa, Aa, ba, z, y, tol.primal, tol.dual, tol.gap, out, passed)
        return t1 - t0, time.perf_counter_ns() - t1

    ns = _run_ranges(work, _threads(threads, Bn), Bn)
    res = BatchResiduals(out[:, 0], out[:, 1], out[:, 2], out[:, 3], out[:, 4], out[:, 5], out[:, 6], passed)
    status = claimed.copy()
    status[(claimed == OPTIMAL) & ~res.passed] = INACCURATE
    return BatchSolution(z, y, status, claimed, iters, res, ns[0] * 1e-9, ns[1] * 1e-9)


def solve_batch(qps: QPBatch, *, tol: Tolerance | None = None, validate: bool = True) -> BatchSolution:
    """:func:`solve_qp_batch` on a :class:`~ptzcbf_bench.model.qp.QPBatch` (``H`` shared)."""
    return solve_qp_batch(qps.H, qps.q, qps.A, qps.b, tol=tol, validate=validate)
