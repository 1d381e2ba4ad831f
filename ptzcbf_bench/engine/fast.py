"""The fast closed-loop engine: the generic loop, lean, with its hot pieces compiled.

:func:`ptzcbf_bench.engine.simulate.simulate` runs a :class:`~ptzcbf_bench.model.controller.QPController`
here (``engine="auto"``, the default; ``engine="generic"`` opts out). Per step it does
what the generic loop does, in the same order and with the same arithmetic, without
the per-step objects (QP, Solution, Residuals, record dicts):

1. the QP: the method's compiled ``build`` (:class:`StepKernels`) writes ``q``, ``A``,
   ``b``, ``h_g``, ``h_s`` into buffers that one persistent :class:`~ptzcbf_bench.model.qp.QP`
   views; without kernels, :meth:`Method.build` as in the generic loop;
2. the backend updates and solves (:meth:`SolverBackend.solve_raw`: the backend's own
   session, warm start and timing);
3. the independent check of :func:`ptzcbf_bench.model.qp.residuals` runs compiled on the
   answer; the status, the failure policy and every record follow
   :class:`~ptzcbf_bench.model.controller.QPController` (its ``_replace`` handles failures);
4. the plant: the method's compiled ``advance`` (no disturbance), else the system's
   :class:`PlantKernel` (no disturbance), else :func:`~ptzcbf_bench.engine.simulate.rk4_step`
   over ``system.dynamics`` plus the disturbance, as in the generic loop.

Before a run every kernel is compared with :meth:`Method.build` and the plant's
:func:`~ptzcbf_bench.engine.simulate.rk4_step` bit for bit (three states, three times, RK4 on a
spread of inputs); a kernel that differs is not used and ``meta["engine"]`` says why.
Trajectories of the two engines are equal bit for bit on every scenario and method
(``tests/test_compiled.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from ptzcbf_bench.model._kernels import residuals_kernel
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.controller import RESIDUAL_RECORDS
from ptzcbf_bench.model.errors import SolverFailure
from ptzcbf_bench.model.kernels import PlantKernel, StepKernels, kernel_mismatch, plant_mismatch, rk4_step
from ptzcbf_bench.model.qp import QP, residuals
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.model.solver import SolverBackend
from ptzcbf_bench.model.system import ControlAffineSystem

if TYPE_CHECKING:
    from ptzcbf_bench.model.controller import QPController

__all__ = ["EnginePlan", "PlantKernel", "StepKernels", "compiled_applicable", "kernel_mismatch", "run_compiled"]


# -- the check ---------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _check(H: Any, q: Any, A: Any, b: Any, z: Any, y: Any, use_y: bool, tp: float, td: float, tg: float) -> bool:
    """``residuals(qp, z, y, tol).passed``, compiled (same kernel, same decisions)."""  # pragma: no cover
    out = residuals_kernel(H, q, A, b, z, y, use_y)
    if out[0] != out[0]:  # non-finite z
        return False
    passed = out[1] <= tp
    if not use_y:
        return passed
    if out[2] != out[2]:  # non-finite multiplier on an active row
        return False
    return passed and out[3] <= td and out[5] <= tg and out[7] <= td


@njit(cache=True, nogil=True)
def _post(k: int, use_y: bool, H: Any, W: Any, z: Any, y: Any, R: Any, P: Any) -> bool:  # pragma: no cover
    """:func:`_check` on the QP packed in ``W``, and record step ``k`` in ``R``.

    ``W`` = ``[q (nz), A (nc*nz, row-major), b (nc), h_g, h_s]``; ``P`` = ``[tp, td, tg, m]``;
    writes ``R[k] = [z[m:], h_g, h_s]``. (Few arguments: numba's per-argument dispatch
    cost is ~0.1 us, a tenth of the whole check.)
    """
    nz = H.shape[0]
    m = int(P[3])
    ns = nz - m
    nc = (W.shape[0] - nz - 2) // (nz + 1)
    q = W[:nz]
    A = W[nz : nz + nc * nz].reshape((nc, nz))
    b = W[nz + nc * nz : nz + nc * nz + nc]
    for j in range(ns):
        R[k, j] = z[m + j]
    R[k, ns] = W[nz + nc * nz + nc]
    R[k, ns + 1] = W[nz + nc * nz + nc + 1]
    return _check(H, q, A, b, z, y, use_y, P[0], P[1], P[2])


@dataclass(frozen=True)
class EnginePlan:
    """What the fast engine compiles for one run: the QP build, the plant step, both or neither.

    ``kernels``: the method's :class:`StepKernels` (their ``build`` is used; their
    ``advance`` too unless a disturbance is given); ``plant``: the system's
    :class:`PlantKernel` when the method has no kernels. Whatever is not compiled
    runs the generic path's own Python (:meth:`Method.build`, :func:`rk4_step`).
    """

    kernels: StepKernels | None
    plant: PlantKernel | None
    disturbance: Any
    label: str


def compiled_applicable(
    controller: Any, system: ControlAffineSystem, x0: FloatArray, dt: float, disturbance: Any
) -> EnginePlan | str:
    """How the fast engine would run this controller, or why it cannot (then: the generic loop)."""
    from ptzcbf_bench.model.controller import QPController

    if not isinstance(controller, QPController):
        return "the controller is not a QPController"
    cls = type(controller)
    if cls.__call__ is not QPController.__call__ or cls.solve is not QPController.solve:
        return f"{cls.__name__} overrides the per-step call"
    if "solve" in vars(controller) or "__call__" in vars(controller):
        return "the controller's per-step call is replaced on the instance"
    method = controller.method
    X = np.stack([x0, x0 * 0.5 + 0.25, x0 * 1.5 - 0.5])
    notes: list[str] = []
    kern: StepKernels | None = None
    try:
        got = method.step_kernels(system, None)  # the QP does not depend on the disturbance
    except Exception as exc:  # a plugin's hook failing must not break a run
        got = f"{type(method).__name__}.step_kernels raised {exc!r}"
    if isinstance(got, str):
        notes.append(got)
    else:
        with np.errstate(all="ignore"):  # a diverging x0 overflows on both paths alike
            why = kernel_mismatch(got, method, system, X, 0.0, dt, per_state=True)
        if why:
            notes.append(f"the kernels differ from the generic path ({why})")
        else:
            kern = got
    plant: PlantKernel | None = None
    if kern is None and disturbance is None:
        hook = getattr(system, "plant_kernel", None)
        try:
            pk = hook() if hook is not None else f"system {system.name!r} has no plant kernel"
        except Exception as exc:
            pk = f"{type(system).__name__}.plant_kernel raised {exc!r}"
        if isinstance(pk, str):
            notes.append(pk)
        else:
            with np.errstate(all="ignore"):
                why = plant_mismatch(pk, method, system, X, dt)
            if why:
                notes.append(f"the plant kernel differs from rk4_step ({why})")
            else:
                plant = pk
    qp_part = f"QP: {kern.name} kernel" if kern is not None else "QP: Method.build"
    if kern is not None and disturbance is None:
        plant_part = f"plant: {kern.name} kernel"
    elif plant is not None:
        plant_part = f"plant: {plant.name} kernel"
    else:
        plant_part = "plant: rk4_step" + (" with the disturbance" if disturbance is not None else "")
    label = f"{qp_part}, {plant_part}" + (f"; {'; '.join(notes)}" if notes and kern is None else "")
    return EnginePlan(kern, plant, disturbance, label)


# -- the loop ----------------------------------------------------------------------------
def run_compiled(
    controller: QPController,
    plan: EnginePlan,
    system: ControlAffineSystem,
    x0: FloatArray,
    ts: FloatArray,
    dt: float,
    progress: Callable[[int], None] | None = None,
) -> tuple[FloatArray, FloatArray, dict[str, np.ndarray], int, str]:
    """The closed loop of :func:`~ptzcbf_bench.engine.simulate.simulate`, lean, with compiled pieces.

    Returns ``(X (K+1, n), U (K+1, m), records, last, terminated)`` exactly as the
    generic loop leaves them (``last``: index of the last recorded sample).
    """
    method = controller.method
    solver: SolverBackend = controller.solver
    # the base class's solve is solve_raw + the check; any other solve (a subclass's, or one set
    # on the instance) is called as it is and its Solution used
    raw_solve = getattr(solver.solve, "__func__", None) is SolverBackend.solve
    n, m = system.n, system.m
    K = ts.shape[0] - 1
    tl = ts.tolist()
    nz, nc = len(method.var_names), len(method.row_names)
    ns = nz - m
    H = np.ascontiguousarray(method.cost_matrix(), dtype=np.float64)
    kern, plant, disturbance = plan.kernels, plan.plant, plan.disturbance
    record_qps = controller.record_qps
    record_res = controller.record_residuals
    res_rows: list[Any] = []
    goal, safe = controller._goal, controller._safe
    X = np.full((K + 1, n), np.nan)
    U = np.full((K + 1, m), np.nan)
    R = np.full((K + 1, ns + 2), np.nan)  # slacks, h_g, h_s
    X[0] = x0
    # kernel build: one flat workspace q, A, b, h_g, h_s (views for the kernel, one array for _post)
    W = np.zeros(nz + nc * nz + nc + 2)
    o = nz + nc * nz
    qb, Ab, bb = W[:nz].reshape(1, nz), W[nz:o].reshape(1, nc, nz), W[o : o + nc].reshape(1, nc)
    hg, hs = W[o + nc : o + nc + 1], W[o + nc + 1 : o + nc + 2]
    kqp = QP(H, qb[0], Ab[0], bb[0], method.var_names, method.row_names, validate=False)
    P = np.array([0.0, 0.0, 0.0, float(m)])
    tol = solver.tolerance
    P[:3] = tol.primal, tol.dual, tol.gap
    tp, td, tg = tol.primal, tol.dual, tol.gap
    none: list[Any] = [None] * (K + 1)
    status, claimed, fallback, kinds = list(none), list(none), list(none), list(none)
    st, bt, its = list(none), list(none), list(none)
    OPT, INACC = Status.OPTIMAL, Status.INACCURATE
    policy = controller.on_failure
    u_last = controller._u_last
    nan_z = np.full(nz, np.nan)
    last = K
    terminated = ""
    chunk = max(1, K // 100)
    f64 = np.dtype(np.float64)
    # which pieces are compiled
    build = kern.build if kern is not None else None
    mp = kern.mp if kern is not None else None
    ksp = kern.sp if kern is not None else None
    fused = kern.advance_build if (kern is not None and disturbance is None) else None
    advance, asp = None, None
    if kern is not None and disturbance is None:
        advance, asp = kern.advance, kern.sp
    elif plant is not None:
        advance, asp = plant.advance, plant.sp
    u_hold = np.zeros(m)

    def rhs(t: float, xs: FloatArray) -> FloatArray:
        dx = system.dynamics(xs, u_hold)
        if disturbance is not None:
            dx = dx + disturbance(t, xs)
        return dx

    if build is not None:
        build(X[0:1], tl[0], mp, ksp, qb, Ab, bb, hg, hs)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K + 1):
            t = tl[k]
            qp = kqp if build is not None else method.build(X[k], t)
            if record_qps:
                controller.qps.append(qp.copy())
            if raw_solve:
                raw, bns, sns = solver.solve_raw(qp)
                z, y, cl = raw.z, raw.y, raw.claimed
                if z is None:
                    z = nan_z.copy()
                elif type(z) is not np.ndarray or z.dtype is not f64 or z.ndim != 1:
                    z = np.asarray(z, dtype=f64).reshape(-1)
                if y is not None and (type(y) is not np.ndarray or y.dtype is not f64 or y.ndim != 1):
                    y = np.asarray(y, dtype=f64).reshape(-1)
                ok_shape = z.shape[0] == nz and (y is None or y.shape[0] == nc)
                if build is not None:
                    if not ok_shape:
                        passed = False  # the generic check fails these; record what it records
                        _post(k, False, H, W, nan_z, nan_z, R, P)
                        R[k, :ns] = z[m:nz] if z.shape[0] >= nz else np.nan
                    elif y is None:
                        passed = _post(k, False, H, W, z, z, R, P)
                    else:
                        passed = _post(k, True, H, W, z, y, R, P)
                else:
                    if not ok_shape:
                        passed = False
                    elif y is None:
                        passed = _check(qp.H, qp.q, qp.A, qp.b, z, z, False, tp, td, tg)
                    else:
                        passed = _check(qp.H, qp.q, qp.A, qp.b, z, y, True, tp, td, tg)
                    R[k, :ns] = z[m:nz] if z.shape[0] >= nz else np.nan
                stat = (OPT if passed else INACC) if (cl is OPT or cl is INACC) else cl
                found = stat is OPT
                if record_res:  # the values the generic loop records (finalize's check)
                    r = residuals(qp, z, y, tol)
                    res_rows.append((r.primal_rel, r.dual_rel, r.gap_rel, r.dual_sign))
                if found:
                    solver.accept(z, y)
                iters, raw_status = raw.iterations, raw.raw_status
                solve_s, build_s = sns * 1e-9, bns * 1e-9
            else:
                sol = solver.solve(qp)
                z, stat, cl, found = sol.z, sol.status, sol.claimed, sol.found
                if record_res:
                    r = sol.residuals
                    res_rows.append((r.primal_rel, r.dual_rel, r.gap_rel, r.dual_sign))
                iters, raw_status = sol.iterations, sol.raw_status
                solve_s, build_s = sol.solve_time_s, sol.build_time_s
                R[k, :ns] = z[m:]
                if build is not None:
                    R[k, ns] = hg[0]
                    R[k, ns + 1] = hs[0]
            if build is None:
                R[k, ns] = float(goal(X[k]))
                R[k, ns + 1] = float(safe(X[k]))
            uk = U[k]
            if found:
                uk[:] = z[:m]
                kind = ""
            elif policy == "raise":
                raise SolverFailure(
                    f"{solver.name} returned {stat} (claimed {cl}, raw {raw_status!r}) "
                    f"at step {k}, t={t:.6g}, x={X[k].tolist()}"
                )
            else:
                controller._u_last = u_last
                u, kind = controller._replace(qp, X[k], t)
                uk[:] = u
            u_last = uk
            status[k] = stat
            claimed[k] = cl
            fallback[k] = not found
            kinds[k] = kind
            st[k] = solve_s
            bt[k] = build_s
            its[k] = iters
            if k == K:
                break
            if fused is not None:
                finite = fused(k, tl[k + 1], dt, X, U, mp, ksp, qb, Ab, bb, hg, hs)
            else:
                if advance is not None:
                    xn = X[k + 1 : k + 2]
                    advance(X[k : k + 1], U[k : k + 1], dt, asp, xn)
                    finite = math.isfinite(sum(xn[0].tolist()))
                else:
                    u_hold = uk
                    x_next = rk4_step(rhs, t, X[k], dt)
                    finite = math.isfinite(sum(x_next.tolist()))
                    if finite:
                        X[k + 1] = x_next
                if finite and build is not None:
                    build(X[k + 1 : k + 2], tl[k + 1], mp, ksp, qb, Ab, bb, hg, hs)
            if not finite:
                last = k
                terminated = f"non-finite state after step {k} (t={t:.6g})"
                break
            if progress is not None and (k + 1) % chunk == 0:
                progress(chunk)
    controller._u_last = u_last
    if progress is not None:
        progress(K - (K // chunk) * chunk)
    rows = last + 1
    records: dict[str, np.ndarray] = {}
    for i, name in enumerate(controller._slack_names):
        records[name] = R[:rows, i].copy()
    records["h_g"] = R[:rows, ns].copy()
    records["h_s"] = R[:rows, ns + 1].copy()
    records["status"] = np.array([s.value for s in status[:rows]])
    records["claimed"] = np.array([s.value for s in claimed[:rows]])
    records["fallback"] = np.array(fallback[:rows])
    records["fallback_kind"] = np.array(kinds[:rows])
    records["solve_time_s"] = np.array(st[:rows])
    records["build_time_s"] = np.array(bt[:rows])
    records["iterations"] = np.array(its[:rows])
    if record_res:
        for j, name in enumerate(RESIDUAL_RECORDS):
            records[name] = np.array([r[j] for r in res_rows[:rows]])
    return X, U, records, last, terminated
