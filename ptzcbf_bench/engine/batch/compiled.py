"""The batch on the compiled loop: every member a lean run of :mod:`ptzcbf_bench.engine.loop` (the same
``run``, keeping only what the streamed metrics need), chunks of members on the batch solver's threads.

:func:`~ptzcbf_bench.engine.batch.simulate_batch` runs here where a single run of the same method
with the ``gi`` solver would run on the compiled loop. With ``engine="auto"``, on kernels that agreed
with ``Method.build`` / ``rk4_step`` bit for bit (the plan is ``exact``): each member's metrics are
those of the single run from a fresh controller, bit for bit, and so are the kept members'
trajectories (run by the single loop itself). Kernels within the tolerance only (numpy sums a batch
in another order than one state; libm) keep the numpy batch, the reference.

``engine="compiled"`` also runs kernels within the tolerance only, as ``simulate`` does. Members are
grouped by their disturbance's kernel (a group shares the loop module; each member brings its own
disturbance parameters). Anywhere else :func:`compiled_batch` says why and the numpy batch runs.
"""

from __future__ import annotations

import dataclasses
import itertools
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.engine.batch.solve import STATUS_CODES
from ptzcbf_bench.engine.batch.stream import Streams
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument, SolverFailure
from ptzcbf_bench.model.kernels import disturbance_kernel
from ptzcbf_bench.model.record import Trajectory

__all__ = [
    "CompiledBatch",
    "choose",
    "compiled_batch",
    "kept_trajectories",
    "numba_threads",
    "result",
    "run_compiled_batch",
]

_NSTAT = len(STATUS_CODES)


@dataclass
class CompiledBatch:
    """What the compiled batch runs: one ``(plan, members, DP)`` per disturbance kernel, and the controller.

    ``bit_for_bit``: what each member equals bit for bit: ``"single runs"``, or ``"neither (within the
    tolerance)"`` (``engine="compiled"`` on kernels within the tolerance of single runs).
    """

    controller: Any
    groups: list[tuple[Any, np.ndarray, FloatArray]]
    label: str
    dt: float
    bit_for_bit: str = "single runs"


def _controller(method: Any, on_failure: str, tol: Any, warm_start: bool) -> Any:
    from ptzcbf_bench.model.controller import QPController
    from ptzcbf_bench.solvers.gi_ import GIBackend

    return QPController(method, GIBackend(warm_start=warm_start, tolerance=tol), on_failure=on_failure)  # type: ignore[arg-type]


def _kernel_groups(
    B: int, n: int, disturbance: Any, members: Sequence[Any] | None
) -> list[tuple[Any, np.ndarray]] | str:
    """``[(representative disturbance, member indices)]`` by disturbance kernel (``n`` states), or why not."""
    if members is None:
        if disturbance is None:
            return [(None, np.arange(B))]
        members = [disturbance] * B
    if len(members) != B:
        return f"{len(members)} member disturbances for {B} members"
    keys: dict[Any, list[int]] = {}
    first: dict[Any, Any] = {}
    for i, d in enumerate(members):
        if d is None:
            key: Any = None
        else:
            dk = disturbance_kernel(d, n)
            if isinstance(dk, str):
                return dk
            key = (dk.name, getattr(dk.d, "py_func", dk.d), np.shape(dk.dp))
        keys.setdefault(key, []).append(i)
        first.setdefault(key, d)
    return [(first[k], np.asarray(v, dtype=np.int64)) for k, v in keys.items()]


def compiled_batch(
    system: Any,
    method: Any,
    X0: FloatArray,
    dt: float,
    disturbance: Any,
    members: Sequence[Any] | None,
    *,
    on_failure: str,
    tol: Any,
    warm_start: bool,
    engine: str,
) -> CompiledBatch | str:
    """The compiled batch for these members, or why it does not apply (then the numpy batch runs).

    ``disturbance``: the batch's shared ``d(t, X)``; ``members``: each member's own ``d(t, x)``
    (or None), which the compiled loop needs to run a member's disturbance kernel. Each group's
    plan is :func:`~ptzcbf_bench.engine.loop.loop_plan` of its first member's run; its last and
    middle members' runs must plan the same loop module (the kernels' comparison is per run: a
    group's members differ only in ``x0`` and disturbance parameters). Under ``"auto"`` those plans
    must be exact (bit for bit with single runs).
    """
    from ptzcbf_bench.engine.loop import loop_plan

    ctrl = _controller(method, on_failure, tol, warm_start)
    groups = _kernel_groups(X0.shape[0], X0.shape[1], disturbance, members)
    if isinstance(groups, str):
        return groups
    out = []
    labels = []
    exact = "single runs"
    for dist, idx in groups:
        plan: Any = None
        inexact = False
        for j in dict.fromkeys((0, idx.size - 1, idx.size // 2)):
            i = int(idx[j])
            d = dist if members is None or j == 0 else members[i]
            got = loop_plan(ctrl, system, X0[i], dt, d)
            if isinstance(got, str):
                return got if j == 0 else f"member {i}: {got}"
            inexact |= not got.exact
            if plan is not None and got.module is not plan.module:
                return f"member {i} plans another compiled loop than member {int(idx[0])}"
            plan = plan or got
        if inexact:
            if engine == "auto":
                return (
                    f"{plan.label}: within the tolerance, not bit for bit with single runs (engine='compiled' runs it)"
                )
            exact = "neither (within the tolerance)"
        if dist is None:
            DP = np.tile(plan.dp, (idx.size, 1))
        else:
            ds = [members[i] if members is not None else dist for i in idx.tolist()]
            DP = np.stack([np.asarray(disturbance_kernel(d, X0.shape[1]).dp, dtype=np.float64) for d in ds])  # type: ignore[union-attr]
        out.append((plan, idx, np.ascontiguousarray(DP)))
        labels.append(plan.label)
    label = "; ".join(dict.fromkeys(labels))
    if exact != "single runs":
        label += f"; members equal {exact} bit for bit, not single runs"
    return CompiledBatch(ctrl, out, label, float(dt), exact)


def numba_threads(threads: int | None, B: int) -> int:
    """numba threads for ``B`` members: ``threads`` (default :func:`default_threads`), at most B and numba's."""
    import numba

    from ptzcbf_bench.engine.batch.solve import default_threads

    nt = default_threads() if threads is None else int(threads)
    return max(1, min(nt, B, int(getattr(numba.config, "NUMBA_NUM_THREADS", nt))))


def _run_group(
    cb: CompiledBatch, plan: Any, X0: FloatArray, DP: FloatArray, ts: FloatArray, streams: Streams, threads: int
) -> Any:
    """One group's members on ``threads`` threads: ``(MF, MI, XL, last, flags)`` (see ``run`` and
    ``run_chunk`` of :mod:`~ptzcbf_bench.engine.loop_kernel`; ``streams``: the group's fresh accumulators):
    chunks of members through ``run_chunk`` (nogil) on the batch solver's thread pool."""
    from ptzcbf_bench.engine.batch.solve import _pool
    from ptzcbf_bench.engine.loop import _POLICIES, _box, _solver_data

    ctrl = cb.controller
    nc = len(ctrl.method.row_names)
    H, Hs, Lt, opts, P = _solver_data(ctrl)
    box, has_box = _box(ctrl)
    pol = np.array([_POLICIES[ctrl.on_failure], 0, bool(ctrl.solver.warm_start), has_box, nc])
    B = X0.shape[0]
    MF, MI, red = streams.MF, streams.MI, streams.red
    XL = np.full(X0.shape, np.nan)
    last, flags = np.zeros(B, dtype=np.int64), np.zeros(B, dtype=np.int64)
    X0 = np.ascontiguousarray(X0, dtype=np.float64)
    from ptzcbf_bench.engine.loop import compiled_loop

    run_chunk = compiled_loop().run_chunk

    mod = plan.module
    fns = (mod.build_c, mod.rk4_c, mod.safe_lg_c)
    args = (X0, ts, cb.dt, plan.mp, plan.sp, plan.pp, DP, H, Hs, Lt, opts, P, pol, box, red, MF, MI, XL, last, flags)
    with np.errstate(all="ignore"):
        if threads <= 1 or B < 2:
            run_chunk(*fns, 0, B, *args)
        else:  # a few chunks per thread (members differ in cost: failures, early ends), this one and the pool's
            edges = np.unique(np.linspace(0, B, min(B, 4 * threads) + 1).astype(np.int64)).tolist()
            chunks = iter(list(itertools.pairwise(edges)))
            lock = threading.Lock()

            def work() -> None:
                while True:
                    with lock:
                        nxt = next(chunks, None)
                    if nxt is None:
                        return
                    run_chunk(*fns, nxt[0], nxt[1], *args)

            jobs = [_pool(threads).submit(work) for _ in range(threads - 1)]
            work()
            for job in jobs:
                job.result()
    return MF, MI, XL, last, flags


def run_compiled_batch(
    cb: CompiledBatch,
    X0: FloatArray,
    ts: FloatArray,
    kT: int,
    eps: float,
    A_pos: FloatArray,
    b_pos: FloatArray,
    threads: int,
) -> tuple[Streams, np.ndarray, dict[int, str], np.ndarray, float]:
    """All members on ``threads`` threads (see :func:`_run_group`): ``(streams, last, terminated
    messages, status counts, wall s)``.

    Raises :class:`SolverFailure` as the numpy batch does under ``on_failure="raise"`` (the first
    step any member failed at, the lowest such member).
    """
    B, n = X0.shape
    ns = len(cb.controller.method.var_names) - cb.controller.m
    inputs = cb.controller.method.spec.inputs
    streams = Streams.new(B, ns, kT, eps, A_pos, b_pos, inputs.A_u, inputs.b_u)
    MF, MI = streams.MF, streams.MI
    XL, last, flags = np.zeros((B, n)), np.zeros(B, dtype=np.int64), np.zeros(B, dtype=np.int64)
    t0 = time.perf_counter()
    for plan, idx, DP in cb.groups:
        group = Streams(MF[idx], MI[idx], streams.red)
        MF[idx], MI[idx], XL[idx], last[idx], flags[idx] = _run_group(cb, plan, X0[idx], DP, ts, group, threads)
    wall = time.perf_counter() - t0
    raised = np.flatnonzero(flags == 2)
    if raised.size:
        i = int(raised[np.argmin(last[raised])])
        k = int(last[i])
        raise SolverFailure(
            f"batch solver returned {STATUS_CODES[MI[i, 3 + _NSTAT]]} (claimed {STATUS_CODES[MI[i, 4 + _NSTAT]]}) "
            f"for member {i} at step {k}, t={float(ts[k]):.6g}, x={XL[i].tolist()}"
        )
    term = {int(i): f"non-finite state after step {last[i]} (t={ts[last[i]]:.6g})" for i in np.flatnonzero(flags == 1)}
    return streams, last, term, MI[:, 3 : 3 + _NSTAT].sum(axis=0), wall


def kept_trajectories(
    cb: CompiledBatch,
    system: Any,
    X0: FloatArray,
    kidx: np.ndarray,
    ts: FloatArray,
    dt: float,
    info: dict[str, Any],
) -> dict[int, Trajectory]:
    """The kept members' trajectories: each run alone on the compiled loop (a fresh controller), as
    a single run from its ``x0`` records it (without the ``fallback_kind`` column, as the numpy batch)."""
    from ptzcbf_bench.engine.loop import run_loop

    ctrl0 = cb.controller
    where = {int(i): (plan, DP[j]) for plan, idx, DP in cb.groups for j, i in enumerate(idx.tolist())}
    kept: dict[int, Trajectory] = {}
    for i in kidx.tolist():
        plan, dp = where[i]
        ctrl = _controller(ctrl0.method, ctrl0.on_failure, ctrl0.solver.tolerance, bool(ctrl0.solver.warm_start))
        with np.errstate(all="ignore"):
            X, U, recs, last, terminated = run_loop(ctrl, dataclasses.replace(plan, dp=dp), system, X0[i], ts, dt)
        del recs["fallback_kind"]
        rows = last + 1
        tmeta = {**info, "member": i}
        tmeta.pop("status_counts", None)
        if terminated:
            tmeta["terminated"] = terminated
        kept[i] = Trajectory(
            ts[:rows].copy(), X[:rows].copy(), U[:rows].copy(), system.state_names, system.input_names, recs, tmeta
        )
    return kept


def choose(
    system: Any, method: Any, X: FloatArray, dt: float, disturbance: Any, members: Any, on_failure: str, tol: Any,
    warm_start: bool, engine: str,
) -> CompiledBatch | str:  # fmt: skip
    """The compiled batch (``engine``), or why the numpy batch runs (InvalidArgument if ``"compiled"`` cannot)."""
    if engine not in ("auto", "compiled", "numpy"):
        raise InvalidArgument("engine", engine, "expected 'auto', 'compiled' or 'numpy'")
    if engine == "numpy":
        return "engine='numpy'"
    kw = {"on_failure": on_failure, "tol": tol, "warm_start": warm_start, "engine": engine}
    why = compiled_batch(system, method, X, dt, disturbance, members, **kw)
    if not isinstance(why, str):
        return why
    if engine == "compiled":
        raise InvalidArgument("engine", engine, f"the compiled loop does not apply: {why}")
    return why


def result(
    cb: CompiledBatch, run: tuple[Any, ...], extra: dict[str, np.ndarray], metrics: bool, meta: Mapping[str, Any] | None
) -> tuple[pd.DataFrame, dict[int, Trajectory], dict[str, Any]]:
    """``simulate_batch``'s ``(metrics, kept, meta)`` on the compiled loop; ``run`` = ``(system, X (B, n), ts,
    horizon, kT, goal eps, A_pos, b_pos, threads, kept members)``."""
    system, X, ts, horizon, kT, eps, A_pos, b_pos, threads, kidx = run
    B = X.shape[0]
    nt = numba_threads(threads, B)
    streams, last, term, counts, wall = run_compiled_batch(cb, X, ts, kT, eps, A_pos, b_pos, nt)
    info: dict[str, Any] = dict(meta or {})
    info.update({"dt": cb.dt, "horizon": horizon, "steps": ts.shape[0] - 1, "B": B, "integrator": "rk4-zoh"})
    info.update({"solver": "gi", "engine": "compiled-loop", "path": f"compiled-loop ({cb.label})", "threads": nt})
    info["bit_for_bit"] = cb.bit_for_bit
    info.update({"wall_s": wall, "loop_s": wall})
    info["status_counts"] = {STATUS_CODES[i].value: int(c) for i, c in enumerate(counts) if c}
    table: dict[str, Any] = dict(extra)
    if metrics:
        table.update(streams.table(ts, kT, last, term, cb.controller.method.var_names[system.m :]))
    frame = pd.DataFrame(table, index=pd.RangeIndex(B, name="member"))
    return frame, kept_trajectories(cb, system, X, kidx, ts, cb.dt, info), info
