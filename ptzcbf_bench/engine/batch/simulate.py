""":func:`simulate_batch`: ``B`` closed-loop trajectories advanced together, one vectorized step at a time."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.engine.batch import compiled as cbatch
from ptzcbf_bench.engine.batch.solve import STATUS_CODES, BatchSolution, solve_qp_batch
from ptzcbf_bench.engine.batch.stream import Kept, Streams
from ptzcbf_bench.model._validation import FloatArray, as_float_array
from ptzcbf_bench.model.errors import InvalidArgument, ShapeError, SolverFailure
from ptzcbf_bench.model.kernels import n_steps, rk4_step
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QPBatch, Tolerance
from ptzcbf_bench.model.record import Trajectory
from ptzcbf_bench.model.system import ControlAffineSystem
from ptzcbf_bench.solvers._gi_kernel import OPTIMAL

__all__ = ["BatchDisturbance", "BatchResult", "simulate_batch"]

BatchDisturbance = Callable[[float, FloatArray], FloatArray]


@dataclass
class BatchResult:
    """What :func:`simulate_batch` returns.

    Attributes
    ----------
    metrics : pandas.DataFrame
        One row per member (index ``0..B-1``): ``h_g_at_T``, ``goal_entry_time_s``,
        ``max_h_s``, ``t_max_h_s``, ``input_use``, ``max_abs_u``, ``max_<slack>``,
        ``n_failures``, ``n_fallbacks``, ``steps``, ``terminated`` — the same values as
        :func:`ptzcbf_bench.engine.metrics.summarize` on that member's full trajectory —
        plus ``max_input_violation`` (the largest ``max_i (A_u u - b_u)_i / (1 + |b_u,i|)`` of the
        applied inputs; NaN for an input set without rows) and ``max_<slack>_found`` (each slack's
        largest value over the steps whose solve was found), which ``summarize`` does not give,
        and any columns the caller passed (the sweep's parameters).
    kept : dict of int to Trajectory
        Full trajectories of the members in ``keep`` (records as the per-trajectory
        controller writes them; ``solve_time_s``/``build_time_s`` are the batch's
        per-step times divided by ``B``).
    meta : dict
        ``dt``, ``horizon``, ``steps``, ``B``, wall times per phase (seconds), status counts.
    """

    metrics: pd.DataFrame
    kept: dict[int, Trajectory]
    meta: dict[str, Any] = field(default_factory=dict)


# -- arguments -----------------------------------------------------------------------------
def _check_keep(keep: Any, B: int) -> np.ndarray:
    if keep is None:
        return np.zeros(0, dtype=np.int64)
    try:
        arr = np.asarray(keep)
    except (TypeError, ValueError):  # pragma: no cover - np.asarray accepts nearly anything
        raise InvalidArgument("keep", keep, "expected a sequence of member indices") from None
    if arr.dtype == bool:
        if arr.shape != (B,):
            raise ShapeError("keep", keep, f"a boolean mask must have shape ({B},), got {arr.shape}")
        return np.flatnonzero(arr)
    arr = np.atleast_1d(arr)
    if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
        raise InvalidArgument("keep", keep, "expected integer member indices (or a boolean mask)")
    arr = arr.astype(np.int64)
    if arr.size and (arr.min() < 0 or arr.max() >= B):
        raise InvalidArgument("keep", keep, f"member indices must lie in [0, {B})")
    if np.unique(arr).size != arr.size:
        raise InvalidArgument("keep", keep, "member indices must be unique")
    return arr


def _check_args(
    system: Any,
    method: Any,
    X0: Any,
    dt: float,
    horizon: float,
    on_failure: str,
    goal_eps: float | None,
    disturbance: Any,
    columns: Mapping[str, Any] | None,
    keep: Any,
) -> tuple[FloatArray, int, float, dict[str, np.ndarray], np.ndarray]:
    """``(X (B, n): a copy of X0, K steps, goal band, extra columns, kept members)``; errors name the argument."""
    if not isinstance(system, ControlAffineSystem):
        raise InvalidArgument("system", system, "expected a ControlAffineSystem")
    if not isinstance(method, Method):
        raise InvalidArgument("method", method, "expected a Method instance")
    n, m = system.n, system.m
    if method.system.n != n or method.system.m != m:
        raise ShapeError("method", method, f"method's system has (n, m) = {(method.system.n, method.system.m)}")
    X = as_float_array("X0", X0, (None, n)).copy()
    B = X.shape[0]
    if B < 1:
        raise ShapeError("X0", X0, "expected at least one member (shape (B, n) with B >= 1)")
    K = n_steps(dt, horizon)
    if on_failure not in ("hold", "raise"):
        raise InvalidArgument("on_failure", on_failure, "expected 'hold' or 'raise'")
    eps = 0.01 if goal_eps is None else float(goal_eps)
    if not np.isfinite(eps):
        raise InvalidArgument("goal_eps", goal_eps, "expected a finite number")
    if disturbance is not None and not callable(disturbance):
        raise InvalidArgument("disturbance", disturbance, "expected a callable d(t, X) or None")
    extra: dict[str, np.ndarray] = {}
    for key, value in (columns or {}).items():
        col = np.asarray(value)
        if col.shape != (B,):
            raise ShapeError(f"columns[{key!r}]", value, f"expected shape ({B},), got {col.shape}")
        extra[key] = col
    return X, K, eps, extra, _check_keep(keep, B)


def _first_qps(method: Method, X: FloatArray, t0: float) -> QPBatch:
    """The QPs at the initial states, the method's output validated once."""
    qps = method.build_batch(X, t0)
    B = X.shape[0]
    nz = len(method.var_names)
    nc = len(method.row_names)
    for name, arr, shape in (
        ("q", qps.q, (B, nz)),
        ("A", qps.A, (B, nc, nz)),
        ("b", qps.b, (B, nc)),
        ("H", qps.H, (nz, nz)),
    ):
        if np.shape(arr) != shape:
            raise ShapeError(f"{method.name}.build_batch {name}", np.shape(arr), f"expected shape {shape}")
    return qps


# -- the closed loop -----------------------------------------------------------------------
class _Loop:
    """The closed loop's state between steps: states, QPs, held inputs, alive members, timings, status counts."""

    def __init__(
        self,
        system: ControlAffineSystem,
        method: Method,
        X: FloatArray,
        qps: QPBatch,
        disturbance: BatchDisturbance | None,
        K: int,
        warm_start: bool,
    ) -> None:
        B = X.shape[0]
        self.system, self.method, self.disturbance = system, method, disturbance
        self.m = system.m
        self.X, self.qps = X, qps
        self.alive = np.ones(B, dtype=bool)
        self.all_alive = True
        self.last = np.full(B, K, dtype=np.int64)
        self.term_msg: dict[int, str] = {}
        self.active = np.zeros((B, len(method.row_names)), dtype=np.int8) if warm_start else None
        self.u_last = np.tile(method.spec.inputs.nearest_zero(), (B, 1))
        self.U = self.u_last
        self.timing = {"build_s": 0.0, "solve_s": 0.0, "check_s": 0.0, "integrate_s": 0.0, "metrics_s": 0.0}
        self.counts = np.zeros(len(STATUS_CODES), dtype=np.int64)

    def build(self, k: int, t: float) -> float:
        """The QPs at step ``k`` (those of step 0 are built already); seconds taken."""
        tb0 = time.perf_counter_ns()
        if k > 0:
            self.qps = self.method.build_batch(self.X, t)
        return (time.perf_counter_ns() - tb0) * 1e-9

    def apply(self, k: int, t: float, sol: BatchSolution, on_failure: str) -> np.ndarray:
        """The inputs applied from step ``k`` (a failed member holds its last one); whether each was found."""
        m = self.m
        found = sol.status == OPTIMAL
        if self.all_alive and found.all():
            U = np.ascontiguousarray(sol.z[:, :m])
        else:
            if on_failure == "raise" and np.any(~found & self.alive):
                i = int(np.flatnonzero(~found & self.alive)[0])
                raise SolverFailure(
                    f"batch solver returned {STATUS_CODES[sol.status[i]]} (claimed {STATUS_CODES[sol.claimed[i]]}) "
                    f"for member {i} at step {k}, t={t:.6g}, x={self.X[i].tolist()}"
                )
            U = np.where(found[:, None], sol.z[:, :m], self.u_last)
        self.U = self.u_last = U
        self.counts += np.bincount(
            sol.status[self.alive] if not self.all_alive else sol.status, minlength=len(STATUS_CODES)
        )
        return found

    def values(self, wanted: bool) -> tuple[Any, Any]:
        """``(h_g, h_s)`` at the current states; ``None`` if not wanted."""
        if wanted:
            spec = self.method.spec
            return spec.goal.value(self.X), spec.safe.value(self.X)
        return None, None

    def _rhs(self, t: float, xs: FloatArray) -> FloatArray:
        dx = self.system.dynamics(xs, self.U)
        if self.disturbance is not None:
            dx = dx + self.disturbance(t, xs)
        return dx

    def advance(self, k: int, t: float, dt: float) -> None:
        """One RK4 step with the inputs held; a member turning non-finite stops (frozen, masked out)."""
        X = self.X
        with np.errstate(over="ignore", invalid="ignore"):  # divergence is detected just below
            X_next = rk4_step(self._rhs, t, X, dt)
        bad = ~np.all(np.isfinite(X_next), axis=1)
        if bad.any():
            newly = bad & self.alive
            for j in np.flatnonzero(newly).tolist():
                self.last[j] = k
                self.term_msg[j] = f"non-finite state after step {k} (t={t:.6g})"
            self.alive &= ~bad
            self.all_alive = False
            X_next[bad] = X[bad]  # frozen: dead members keep a finite state and are masked out
        self.X = X_next


def _run(
    loop: _Loop,
    streams: Streams | None,
    kept: Kept,
    ts: np.ndarray,
    dt: float,
    kT: int,
    eps: float,
    tol: Tolerance | None,
    threads: int | None,
    on_failure: str,
) -> float:
    """Steps ``k = 0..K``: build, solve, apply, record, advance; the wall time (s)."""
    K = ts.shape[0] - 1
    nk = kept.kidx.size
    timing = loop.timing
    wall0 = time.perf_counter()
    for k in range(K + 1):
        t = float(ts[k])
        build_s = loop.build(k, t)
        qps = loop.qps
        sol = solve_qp_batch(qps.H, qps.q, qps.A, qps.b, tol=tol, validate=k == 0, threads=threads, active=loop.active)
        timing["build_s"] += build_s
        timing["solve_s"] += sol.solve_time_s
        timing["check_s"] += sol.check_time_s
        tm0 = time.perf_counter_ns()
        loop.apply(k, t, sol, on_failure)
        h_g, h_s = loop.values(streams is not None or nk > 0)
        if streams is not None:
            streams.update(k, h_g, h_s, loop.U, sol, loop.alive)
        if nk:
            kept.record(k, loop.X, loop.U, sol, loop.m, h_g, h_s, build_s)
        tm1 = time.perf_counter_ns()
        timing["metrics_s"] += (tm1 - tm0) * 1e-9
        if k == K:
            break
        loop.advance(k, t, dt)
        timing["integrate_s"] += (time.perf_counter_ns() - tm1) * 1e-9
    return time.perf_counter() - wall0


DEFAULT_MAX_BATCH_STEPS = 1_000_000_000
"""Most closed-loop steps (members x steps) :func:`simulate_batch` runs unless told otherwise (~10-20 min)."""


def _check_size(
    B: int, K: int, horizon: float, kept: int, columns: int, max_steps: int | None, max_memory: float | None
) -> None:
    """Refuse a batch past ``max_steps`` member-steps, or whose kept trajectories pass ``max_memory``."""
    from ptzcbf_bench.engine.simulate import DEFAULT_MAX_MEMORY, check_memory

    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 0):
        raise InvalidArgument("max_steps", max_steps, "expected a number of closed-loop steps >= 0, or None")
    if max_steps and max_steps < B * K:
        raise InvalidArgument(
            "horizon",
            horizon,
            f"{B} members x {K} steps = {B * K:.3g} closed-loop steps exceed max_steps={max_steps:.3g}; "
            "shorten the horizon, or pass max_steps=None to run it anyway",
        )
    if kept:
        check_memory(K, 1 + columns + 10, DEFAULT_MAX_MEMORY if max_memory is None else max_memory, runs=kept)


def simulate_batch(
    system: ControlAffineSystem,
    method: Method,
    X0: Any,
    *,
    dt: float,
    horizon: float,
    disturbance: BatchDisturbance | None = None,
    keep: Any = None,
    metrics: bool = True,
    goal_eps: float | None = None,
    on_failure: str = "hold",
    tol: Tolerance | None = None,
    columns: Mapping[str, Any] | None = None,
    meta: Mapping[str, Any] | None = None,
    warm_start: bool = True,
    threads: int | None = None,
    max_steps: int | None = DEFAULT_MAX_BATCH_STEPS,
    max_memory: float | None = None,
    engine: str = "auto",
    member_disturbances: Sequence[Any] | None = None,
) -> BatchResult:
    """Run ``method`` with the exact batched solver on ``B`` trajectories at once.

    The same closed loop as :func:`ptzcbf_bench.engine.simulate.simulate` with a
    :class:`~ptzcbf_bench.model.controller.QPController` per member: ``t_k = k dt`` from the
    step index, the controller evaluated at every sample ``k = 0..K``, its input held
    over ``[t_k, t_{k+1})`` and the plant advanced with classic RK4; a member whose
    solve fails the independent check holds its last applied input (at ``k = 0`` the
    point of ``U`` closest to 0), and a member whose state turns non-finite stops there
    (its metrics cover the samples it reached; ``terminated`` says when).

    Parameters
    ----------
    system : ControlAffineSystem
        The plant (``f``, ``g`` vectorized over ``(B, n)``).
    method : Method
        Builds the QPs with :meth:`Method.build_batch`.
    X0 : array_like, shape (B, n)
        Initial states (finite).
    dt, horizon : float
        Step and horizon, seconds; ``horizon/dt`` must be an integer.
    disturbance : callable, optional
        ``d(t, X (B, n)) -> (B, n)`` added to the plant only; per-member parameters are
        ``(B,)`` arrays aligned with ``X``'s rows (see :func:`prepare_scenario_batch`).
    keep : sequence of int or boolean mask, optional
        Members whose full trajectory is recorded; the others only stream metrics.
    metrics : bool, default True
        Stream the per-member metrics (``False``: only the kept trajectories).
    goal_eps : float, optional
        Goal band of ``goal_entry_time_s`` (default 0.01, as in ``summarize``).
    on_failure : {"hold", "raise"}
    tol : Tolerance, optional
        Of the independent check.
    columns : mapping of str to array (B,), optional
        Extra per-member columns put first in ``metrics`` (e.g. the swept parameter).
    meta : mapping, optional
        Recorded in ``BatchResult.meta`` and every kept trajectory's ``meta``.
    warm_start : bool, default True
        Try each member's previous active set first (see :func:`solve_qp_batch`).
    threads : int, optional
        Solver threads (see :func:`solve_qp_batch`).
    max_steps : int or None, default :data:`DEFAULT_MAX_BATCH_STEPS`
        Refuse (InvalidArgument, before anything runs) a batch of more than ``B * K``
        closed-loop steps than this (``horizon=1e7`` is refused rather than running for days);
        ``None`` or 0: no limit.
    max_memory : float or None
        Bytes the kept trajectories may take (estimated as ``simulate`` does); default
        :data:`~ptzcbf_bench.engine.simulate.DEFAULT_MAX_MEMORY`; ``0``: no limit.
    engine : {"auto", "compiled", "numpy"}, default "auto"
        ``"auto"``: where a single run of ``method`` with the ``gi`` solver runs on the compiled
        loop bit for bit (``simulate(..., engine="auto")``'s rule), every member is such a run, all
        in one numba ``prange`` call on ``threads`` threads keeping only the metrics
        (:mod:`~ptzcbf_bench.engine.batch.compiled`): each member's metrics and kept trajectory
        equal that single run's bit for bit (``meta["bit_for_bit"]``: ``"single runs"``). Elsewhere the numpy
        batch above, ``meta["compiled_loop"]`` saying why. ``"compiled"``: the compiled loop, also
        with kernels within the tolerance (as ``simulate``; ``meta["bit_for_bit"]`` may then be
        ``"neither (within the tolerance)"``), else InvalidArgument; ``"numpy"``: never.
        ``meta["engine"]`` says which ran.
    member_disturbances : sequence of callables or None, optional
        Each member's own ``d(t, x)`` (what ``disturbance`` batches): the compiled loop runs their
        kernels (:func:`prepare_scenario_batch` passes them); without, it needs ``disturbance``'s own.

    Returns
    -------
    BatchResult
    """
    X, K, eps, extra, kidx = _check_args(
        system, method, X0, dt, horizon, on_failure, goal_eps, disturbance, columns, keep
    )
    B, n = X.shape
    m = system.m
    spec = method.spec
    slack_names = method.var_names[m:]
    _check_size(B, K, horizon, len(kidx), n + m + len(slack_names), max_steps, max_memory)
    ts = np.arange(K + 1, dtype=np.float64) * dt
    kT = round(spec.T / dt)
    pos = spec.inputs.b_u > 0
    A_pos = np.ascontiguousarray(spec.inputs.A_u[pos], dtype=np.float64)
    b_pos = np.ascontiguousarray(spec.inputs.b_u[pos], dtype=np.float64)
    cb = cbatch.choose(system, method, X, dt, disturbance, member_disturbances, on_failure, tol, warm_start, engine)
    if not isinstance(cb, str):
        run = (system, X, ts, horizon, kT, eps, A_pos, b_pos, threads, kidx)
        return BatchResult(*cbatch.result(cb, run, extra, metrics, meta))
    qps = _first_qps(method, X, float(ts[0]))
    loop = _Loop(system, method, X, qps, disturbance, K, warm_start)
    streams = Streams.new(B, len(slack_names), kT, eps, A_pos, b_pos, spec.inputs.A_u, spec.inputs.b_u)
    kept = Kept.new(kidx, K, n, m, len(slack_names))
    wall = _run(loop, streams if metrics else None, kept, ts, dt, kT, eps, tol, threads, on_failure)

    info: dict[str, Any] = dict(meta or {})
    info.update(
        {
            "dt": dt,
            "horizon": horizon,
            "steps": K,
            "B": B,
            "integrator": "rk4-zoh",
            "solver": "batch_gi",
            "engine": "numpy",
            "compiled_loop": cb,
            "wall_s": wall,
            **loop.timing,
            "status_counts": {STATUS_CODES[i].value: int(c) for i, c in enumerate(loop.counts) if c},
        }
    )
    table: dict[str, Any] = dict(extra)
    if metrics:
        table.update(streams.table(ts, kT, loop.last, loop.term_msg, slack_names))
    frame = pd.DataFrame(table, index=pd.RangeIndex(B, name="member"))
    return BatchResult(frame, kept.trajectories(ts, loop.last, loop.term_msg, info, system, slack_names), info)
