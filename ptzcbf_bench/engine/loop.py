"""The compiled closed loop: all K steps of a run in one numba call, one trajectory or a batch.

``simulate(..., engine="auto")`` runs a :class:`~ptzcbf_bench.model.controller.QPController`
here when its solver is the compiled exact kernel (the ``gi`` backend) and its failure policy is
``hold``, ``backup`` (the default safest input) or ``raise``; Python runs only before (the plan,
:func:`loop_plan`) and after (the records). The kernels are generated from the method's own build,
the system's and the spec's own code (:mod:`~ptzcbf_bench.engine.codegen_methods`: any method, a
built-in or a user's, the same way), compared with ``Method.build`` and ``rk4_step`` at several
states and times to :data:`RTOL`; ``meta["engine"]`` says "bit for bit" or gives the largest
difference seen. ``engine="auto"`` runs them only where they agreed bit for bit (the run is then
the Python path's, step for step, wherever the kernels keep agreeing); ``"compiled"`` runs them
within the tolerance.

The solver is the ``gi`` kernel (:func:`~ptzcbf_bench.solvers._gi_kernel.gi_range`); every other
backend, DAQP included (through ``daqp.Model``), runs on the generic loop (the reference).

A disturbance with a compiled twin (``DisturbanceKernel``) is added to the plant's right-hand side
(``f + g u + d`` at each RK4 stage, as :func:`~ptzcbf_bench.model.kernels.held_input_rhs`). Where the
loop does not apply (another solver, a disturbance without a kernel, recorded QPs or residuals, a
controller overriding the per-step call, code that cannot be traced) the generic loop runs and
``meta["compiled_loop"]`` says why. The per-step timing columns of a compiled run hold the
loop's wall time per step (``solve_time_s``; ``build_time_s`` is 0).
"""

from __future__ import annotations

import functools
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from ptzcbf_bench.engine import loop_kernel
from ptzcbf_bench.engine import loop_source as ls
from ptzcbf_bench.engine.codegen_cache import HELPERS, compiled_copy, import_source
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import SolverFailure
from ptzcbf_bench.model.kernels import disturbance_kernel, held_input_rhs, rk4_step
from ptzcbf_bench.model.record import code_strings, failure_message, step_records

__all__ = ["RTOL", "LoopPlan", "NotOffered", "compiled_loop", "loop_plan", "no_stream", "run_loop"]


@functools.cache
def compiled_loop() -> ModuleType:
    """The module whose ``run_whole``, ``run_chunk`` and ``member_buffers`` the engines call: a compiled copy
    of :mod:`~ptzcbf_bench.engine.loop_kernel` (:func:`~ptzcbf_bench.engine.codegen_cache.compiled_copy`,
    so that an edit of the gi kernel or the check never leaves a stale compiled loop in numba's cache)."""
    return compiled_copy(loop_kernel)


RTOL = 1e-9
"""Generated kernels: ``|kernel - Method.build| <= RTOL (1 + |Method.build|)`` per entry (and RK4)."""
_POLICIES = {"hold": 0, "backup": 1, "raise": 2}
_SOLVER_HOOKS = ("solve", "solve_raw", "_solve", "_update", "_setup", "accept")


@dataclass(frozen=True)
class LoopPlan:
    """What the compiled loop runs: the pair's generated module (``build``, ``rk4``, ``safe_lg`` and
    their C callbacks ``build_c``, ``rk4_c``, ``safe_lg_c`` for :func:`~ptzcbf_bench.engine.loop_kernel.run`),
    the constants, a label.

    ``mp``, ``sp``: the QP kernels' parameter arrays; ``pp``, ``dp``: the plant's and the
    disturbance's (with a disturbance); ``label``: ``meta["engine"]``'s text; ``exact``: the
    kernels equal the Python path bit for bit where compared and call no C-library function that
    numpy computes otherwise (``libm`` says which do) (``engine="auto"`` runs only such plans;
    ``engine="compiled"`` also those within the tolerance).
    """

    module: ModuleType
    mp: FloatArray
    sp: FloatArray
    label: str
    exact: bool = True
    pp: FloatArray = field(default_factory=lambda: np.zeros(1))
    dp: FloatArray = field(default_factory=lambda: np.zeros(1))
    libm: str = ""

    @property
    def why_inexact(self) -> str:
        """Why ``exact`` is False (``""`` when it is True)."""
        if self.exact:
            return ""
        return self.libm or f"max rel. diff {self.worst:.1e} <= {RTOL:g}"

    worst: float = 0.0
    """The largest relative difference of the kernels from the Python path where compared."""


_PLANS: weakref.WeakKeyDictionary[Any, dict[tuple[Any, ...], LoopPlan | str]] = weakref.WeakKeyDictionary()


def loop_plan(controller: Any, system: Any, x0: FloatArray, dt: float, disturbance: Any) -> LoopPlan | str:
    """The compiled loop for this run, or why it does not apply (then the generic loop runs).

    The kernels' comparison with the Python path is deterministic in (method, system,
    disturbance, ``x0``, ``dt``), so its outcome is kept per method object for the same system,
    parameters, disturbance, ``x0`` and ``dt`` (a repeated run skips it; anything else checks again).
    """
    why = _controller_reason(controller)
    if why:
        return why
    method = controller.method
    key = (id(system), repr(system.params), repr(method.params), float(dt), np.asarray(x0, np.float64).tobytes(),
           controller.on_failure, id(disturbance), type(controller.solver).__name__)  # fmt: skip
    try:
        seen = _PLANS.setdefault(method, {})
    except TypeError:  # a method that cannot be weakly referenced: no cache
        seen = {}
    if key not in seen:
        if len(seen) > 32:
            seen.clear()
        seen[key] = _plan(controller, system, x0, dt, disturbance)
    return seen[key]


def _plan(controller: Any, system: Any, x0: FloatArray, dt: float, disturbance: Any) -> LoopPlan | str:
    """:func:`loop_plan` without the cache: kernels generated from the method's own build, checked."""
    method = controller.method
    X = np.stack([x0, x0 * 0.5 + 0.25, x0 * 1.5 - 0.5])
    dk = disturbance_kernel(disturbance, system.n) if disturbance is not None else None
    if isinstance(dk, str):
        return dk
    from ptzcbf_bench.engine.codegen_methods import generate

    gen = generate(method, system)
    if isinstance(gen, str):
        return gen
    plant = ls.GENERATED_PLANT if dk is None else ls.disturbed_header(dk.d)
    mod = import_source(ls.PRELUDE + HELPERS + gen.source + plant + ls.CALLBACKS, "loop")
    dp = np.zeros(1) if dk is None else dk.dp
    with np.errstate(all="ignore"):
        worst = _generated_mismatch(mod, gen.sp, dp, method, system, disturbance, X, dt, RTOL)
        if not isinstance(worst, str) and controller.on_failure == "backup":
            worst = _safe_lg_mismatch(mod, gen.sp, method, system, X, RTOL, worst)
    if isinstance(worst, str):
        return f"the generated kernels differ from Method.build / rk4_step ({worst})"
    diff = "bit for bit" if worst == 0.0 else f"max rel. diff {worst:.1e} <= {RTOL:g}"
    plant_text = "generated rk4" if dk is None else f"generated rk4 + {dk.name} kernel"
    libm = f"; {gen.libm}" if gen.libm else ""
    label = f"compiled (QP: generated kernel, {diff}, solver: gi kernel, plant: {plant_text}{libm})"
    exact = worst == 0.0 and not gen.libm
    return LoopPlan(mod, np.zeros(1), gen.sp, label, exact, gen.sp, dp, gen.libm, worst)


class NotOffered(str):
    """Why the compiled loop does not apply, where nothing asked for it: the controller is not a
    ``QPController`` or its solver declares no loop kernel (``SolverBackend.loop_kernel``). ``auto``
    records other reasons in ``meta["compiled_loop"]``; these it does not (they are the usual case)."""


def _controller_reason(controller: Any) -> str:
    """Why the compiled loop cannot drive this controller (``""``: it can)."""
    from ptzcbf_bench.model.controller import QPController

    if not isinstance(controller, QPController):
        return NotOffered("the controller is not a QPController")
    cls = type(controller)
    for name in ("__call__", "solve", "replacement_input"):
        if getattr(cls, name) is not getattr(QPController, name) or name in vars(controller):
            return f"{cls.__name__} overrides {name}"
    solver = controller.solver
    scls = type(solver)
    name = getattr(solver, "name", scls.__name__)
    if getattr(scls, "loop_kernel", "") != "gi":
        return NotOffered(f"solver {name!r} is not the compiled exact kernel (gi)")
    owner = next(c for c in scls.__mro__ if "loop_kernel" in vars(c))
    for hook in _SOLVER_HOOKS:
        if getattr(scls, hook, None) is not getattr(owner, hook, None):
            return f"{scls.__name__} ({name!r}) declares the gi kernel but overrides {hook}"
    if any(h in vars(solver) for h in _SOLVER_HOOKS):
        return f"the {solver.name} backend's methods are replaced on the instance"
    if controller.on_failure not in _POLICIES:
        return f"on_failure={controller.on_failure!r} (compiled: hold, backup, raise)"
    if controller.on_failure == "backup" and controller.backup is not None:
        return "a custom backup input"
    if controller.record_qps or controller.record_residuals:
        return "recorded QPs or residuals"
    return ""


def _generated_mismatch(
    mod: Any,
    sp: FloatArray,
    dp: FloatArray,
    method: Any,
    system: Any,
    disturbance: Any,
    X: FloatArray,
    dt: float,
    rtol: float,
) -> float | str:
    """The largest relative difference of the generated kernels from the Python path, or where it is too large.

    At the states ``X`` (B, n) and times 0, just before ``T``, after ``T`` (and each segment's
    start): ``q``, ``A``, ``b`` (``+inf`` where and only where ``Method.build`` has it), ``h_g``,
    ``h_s``; then one RK4 step from each state on inputs spread over the input box.
    """
    nz, nc, m = len(method.var_names), len(method.row_names), system.m
    T = float(method.spec.T)
    times = [0.0, T - 0.5 * dt, T + 1.0, *[float(s) + 0.5 * dt for s in getattr(method.spec, "starts", [])]]
    worst = 0.0
    empty = np.zeros(1)
    for t in times:
        for x in X:
            qp = method.build(x, t)
            bufs = [np.zeros((1, nz)), np.zeros((1, nc, nz)), np.zeros((1, nc)), np.zeros(1), np.zeros(1)]
            mod.build(x[None, :].copy(), t, empty, sp, *bufs)
            wants = (qp.q, qp.A, qp.b, method.spec.goal.value(x), method.spec.safe.value(x))
            for name, got, want in zip(("q", "A", "b", "h_g", "h_s"), bufs, wants, strict=True):
                d = _rel(got.reshape(-1), np.asarray(want, dtype=np.float64).reshape(-1))
                if d is None or d > rtol:
                    return f"{name} at t={t:g}, x={x.tolist()}: {'inf pattern' if d is None else f'{d:.2e}'}"
                worst = max(worst, d)
    b_u = method.spec.inputs.b_u
    scale = float(b_u[0]) if b_u.size and np.isfinite(b_u[0]) else 1.0
    for t in (0.0, 0.37 * dt + 0.5):
        for i, x in enumerate(X):
            u = np.full(m, scale * (-1.0 + 2.0 * i / max(len(X) - 1, 1)))
            want = rk4_step(held_input_rhs(system, u, disturbance), t, x, dt)
            got = np.zeros((1, system.n))
            mod.rk4(x[None, :].copy(), u[None, :], dt, sp, got, t, sp, dp, np.empty((6, system.n)))
            d = _rel(got[0], want)
            if d is None or d > rtol:
                return f"rk4 step from x={x.tolist()} at t={t:g}"
            worst = max(worst, d)
    return worst


def _safe_lg_mismatch(
    mod: Any, sp: FloatArray, method: Any, system: Any, X: FloatArray, rtol: float, worst: float
) -> Any:
    """``worst``, or where the generated ``L_g h_s`` (the backup input's sign) is off ``lie_derivatives``."""
    from ptzcbf_bench.model.spec import lie_derivatives

    for x in X:
        want = np.asarray(lie_derivatives(system, method.spec.safe, x)[2], dtype=np.float64).reshape(system.m)
        got = np.zeros(system.m)
        mod.safe_lg(x.copy(), sp, got)
        d = _rel(got, want)
        if d is None or d > rtol or not np.array_equal(np.sign(got), np.sign(want)):
            return f"L_g h_s at x={x.tolist()}"
        worst = max(worst, d)
    return worst


def _rel(got: FloatArray, want: FloatArray) -> float | None:
    """``max |got - want| / (1 + |want|)`` over finite entries; None if the non-finite ones differ."""
    fin = np.isfinite(want)
    if not np.array_equal(fin, np.isfinite(got)) or not np.array_equal(got[~fin], want[~fin], equal_nan=True):
        return None
    if not fin.any():
        return 0.0
    return float(np.max(np.abs(got[fin] - want[fin]) / (1.0 + np.abs(want[fin]))))


def _solver_data(controller: Any) -> tuple[Any, ...]:
    """The gi backend's session (set up as ``solve_raw`` would), its arrays and options."""
    from ptzcbf_bench.solvers._gi_kernel import EPS_DEP, FEAS_TOL, REFINE

    method, solver = controller.method, controller.solver
    key = (method.var_names, method.row_names)
    H = np.ascontiguousarray(method.cost_matrix(), dtype=np.float64)
    nz, nc = len(method.var_names), len(method.row_names)
    if solver._key != key or solver._H_bytes != H.tobytes():
        from ptzcbf_bench.model.qp import QP

        qp = QP(H, np.zeros(nz), np.zeros((nc, nz)), np.zeros(nc), *key, validate=False)
        if solver._key != key:
            solver._setup(qp)
            solver._key = key
            solver.n_setups += 1
        else:
            solver._update(qp)
    opts = (FEAS_TOL, EPS_DEP, solver._max_iter, REFINE, solver._diag, bool(solver.warm_start))
    P = np.array([solver.tolerance.primal, solver.tolerance.dual, solver.tolerance.gap])
    return H, solver._Hs, solver._Lt, opts, P


def _box(controller: Any) -> tuple[FloatArray, bool]:
    """``(3, m)``: the input box's lower and upper bounds and the hold input at the start; has a box."""
    inputs, m = controller.method.spec.inputs, controller.m
    safe = inputs.nearest_zero()
    if inputs.lower is None or inputs.upper is None:
        return np.stack([np.zeros(m), np.zeros(m), safe]), False
    return np.stack([np.asarray(inputs.lower, float), np.asarray(inputs.upper, float), safe]), True


def no_stream(m: int) -> tuple[FloatArray, ...]:
    """``run``'s ``red`` for a whole run (no streamed metrics), typed as the lean batch's (one compilation)."""
    return np.zeros(2), np.zeros((0, m)), np.zeros(0), np.zeros((0, m)), np.zeros(0)


def run_loop(
    controller: Any,
    plan: LoopPlan,
    system: Any,
    x0: FloatArray,
    ts: FloatArray,
    dt: float,
    progress: Callable[[int], None] | None = None,
) -> tuple[FloatArray, FloatArray, dict[str, np.ndarray], int, str]:
    """One run on the compiled loop; returns ``(X (K+1, n), U (K+1, m), records, last, terminated)``
    as the generic loop does (``last``: the last recorded sample)."""
    from ptzcbf_bench.solvers._gi_kernel import STATUS_CODES

    method, solver = controller.method, controller.solver
    K, n, m = ts.shape[0] - 1, system.n, system.m
    nz = len(method.var_names)
    H, Hs, Lt, opts, P = _solver_data(controller)
    box, has_box = _box(controller)
    u_last = controller.last_input
    nc = len(method.row_names)
    pol = np.array([_POLICIES[controller.on_failure], u_last is not None, bool(solver.warm_start), has_box, nc])
    u0 = np.zeros(m) if u_last is None else np.asarray(u_last, dtype=np.float64).reshape(m)
    X, U = np.full((K + 1, n), np.nan), np.full((K + 1, m), np.nan)
    R = np.full((K + 1, nz - m + 2), np.nan)
    codes, its = np.zeros((K + 1, 3), dtype=np.int8), np.zeros(K + 1, dtype=np.int32)
    lk = compiled_loop()
    wb, wk = lk.member_buffers(nz, nc, m, n)
    t0 = time.perf_counter_ns()
    mod = plan.module
    with np.errstate(all="ignore"):
        last, flag = lk.run_whole(
            mod.build_c, mod.rk4_c, mod.safe_lg_c, np.ascontiguousarray(x0, dtype=np.float64), ts, dt,
            plan.mp, plan.sp, plan.pp, plan.dp, H, Hs, Lt, opts, P, pol, u0.copy(),
            box, X, U, R, codes, its, solver._ws, wk, wb, no_stream(m),
            np.zeros(1), np.zeros(1, np.int64),
        )  # fmt: skip
    per_step = (time.perf_counter_ns() - t0) * 1e-9 / (last + 1)
    if flag == 2:
        st, cl = STATUS_CODES[codes[last, 0]], STATUS_CODES[codes[last, 1]]
        raise SolverFailure(failure_message(solver.name, st, cl, cl.value, last, float(ts[last]), X[last]))
    if progress is not None:
        progress(K)
    controller.last_input = U[last]
    rows = last + 1
    names = [s.value for s in STATUS_CODES]
    ns = nz - m
    records = step_records(
        controller.slack_names, R[:rows, :ns], R[:rows, ns], R[:rows, ns + 1],
        code_strings(names, codes[:rows, 0]), code_strings(names, codes[:rows, 1]), codes[:rows, 0] != 0,
        code_strings(["", "hold", "backup"], codes[:rows, 2]), np.full(rows, per_step), np.zeros(rows),
        its[:rows].astype(np.int64),
    )  # fmt: skip
    terminated = f"non-finite state after step {last} (t={ts[last]:.6g})" if flag == 1 else ""
    return X, U, records, last, terminated
