"""The fast closed-loop engine: the generic loop, lean, with its hot pieces compiled.

:func:`ptzcbf_bench.engine.simulate.simulate` runs a :class:`~ptzcbf_bench.model.controller.QPController`
here (``engine="auto"``, the default; ``engine="generic"`` opts out). Per step it does what the
generic loop does, in the same order and with the same arithmetic, without the per-step objects:

1. the QP: the method's compiled ``build`` (:class:`StepKernels`) writes ``q``, ``A``, ``b``,
   ``h_g``, ``h_s`` into buffers that one persistent QP views; else :meth:`Method.build`;
2. the backend updates and solves (:meth:`SolverBackend.solve_raw`);
3. the independent check of :func:`~ptzcbf_bench.model.qp.residuals` runs compiled; the status,
   the failure policy (:meth:`QPController.replacement_input`) and every record follow
   :class:`~ptzcbf_bench.model.controller.QPController`;
4. the plant: without a disturbance the method's compiled ``advance``, else the system's
   :class:`PlantKernel`; with one, the compiled RK4 of ``f + g u + d`` when the system's plant
   kernel has an ``rhs`` and the disturbance a :class:`DisturbanceKernel`
   (:func:`~ptzcbf_bench.model.kernels.disturbed_plant`); else :func:`rk4_step` as the generic loop.

Before a run every kernel is compared with the Python path bit for bit (several states and times, RK4 on a
spread of inputs); one that differs is not used, and ``meta["engine"]`` says what was compiled and why not.
Both engines' trajectories are equal bit for bit on every scenario and method (``tests/test_compiled.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from ptzcbf_bench.engine.codegen_methods import plant_kernel_for, step_kernels_for
from ptzcbf_bench.model._kernels import residuals_kernel
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import SolverFailure
from ptzcbf_bench.model.kernels import (
    DisturbedPlant,
    PlantKernel,
    StepKernels,
    disturbed_plant,
    held_input_rhs,
    kernel_mismatch,
    plant_mismatch,
    rk4_step,
)
from ptzcbf_bench.model.qp import QP, Residuals, Tolerance, residuals
from ptzcbf_bench.model.record import failure_message, step_records
from ptzcbf_bench.model.solution import Solution, Status
from ptzcbf_bench.model.solver import SolverBackend
from ptzcbf_bench.model.system import ControlAffineSystem

if TYPE_CHECKING:
    from ptzcbf_bench.model.controller import QPController

__all__ = ["EnginePlan", "PlantKernel", "StepKernels", "compiled_applicable", "kernel_mismatch", "run_compiled"]


# -- the check ---------------------------------------------------------------------------
# inline: in _post and the compiled loop it is no function of its own to compile (issue 14)
@njit(cache=True, nogil=True, inline="always")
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

    ``W`` = ``[q (nz), A (nc*nz, row-major), b (nc), h_g, h_s]``; ``P`` = ``[tp, td, tg, m]``; writes
    ``R[k] = [z[m:], h_g, h_s]``. (Few arguments: numba's per-argument dispatch cost is ~0.1 us, a tenth of the check.)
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

    ``kernels``: the method's :class:`StepKernels` (``build``; ``advance`` without a disturbance);
    ``plant``: the system's :class:`PlantKernel` (no kernels, no disturbance); ``disturbed``: the
    RK4 of ``f + g u + d`` (with a disturbance). The rest runs the generic path's Python.
    """

    kernels: StepKernels | None
    plant: PlantKernel | None
    disturbance: Any
    label: str
    disturbed: DisturbedPlant | None = None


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
    kern: StepKernels | None = _checked(
        lambda: step_kernels_for(method, system),  # the QP does not depend on the disturbance
        f"{type(method).__name__}.step_kernels",
        lambda k: kernel_mismatch(k, method, system, X, 0.0, dt, per_state=True, fused=disturbance is None),
        "the kernels differ from the generic path",
        notes,
    )
    plant: PlantKernel | None = None
    dplant: DisturbedPlant | str = ""
    if disturbance is not None:
        try:
            own: Any = plant_kernel_for(system)
        except Exception as exc:  # noqa: BLE001 - a plugin system's hook: the Python plant instead
            own = f"{type(system).__name__}.plant_kernel raised {exc!r}"
        dplant = disturbed_plant(system, method, disturbance, X, dt, kern, own)
    elif kern is None:
        plant = _checked(
            lambda: plant_kernel_for(system),
            f"{type(system).__name__}.plant_kernel",
            lambda pk: plant_mismatch(pk, method, system, X, dt),
            "the plant kernel differs from rk4_step",
            notes,
        )
    dpl = dplant if isinstance(dplant, DisturbedPlant) else None
    qp_part = f"QP: {kern.name} kernel" if kern is not None else "QP: Method.build"
    if kern is not None and disturbance is None:
        plant_part = f"plant: {kern.name} kernel"
    elif plant is not None or dpl is not None:
        plant_part = f"plant: {plant.name} kernel" if plant is not None else f"plant: {getattr(dpl, 'name', '')}"
    else:
        plant_part = "plant: rk4_step" + (f" with the disturbance ({dplant})" if disturbance is not None else "")
    label = f"{qp_part}, {plant_part}" + (f"; {'; '.join(notes)}" if notes and kern is None else "")
    return EnginePlan(kern, plant, disturbance, label, dpl)


def _checked(hook: Callable[[], Any], name: str, check: Callable[[Any], str], differs: str, notes: list[str]) -> Any:
    """``hook()``'s kernel if ``check`` finds it equal to the Python path, else None (why: in ``notes``)."""
    try:
        got = hook()
    except Exception as exc:  # noqa: BLE001 - a plugin's hook may raise anything; it must not break a run
        got = f"{name} raised {exc!r}"
    if isinstance(got, str):
        notes.append(got)
        return None
    with np.errstate(all="ignore"):  # a diverging x0 overflows on both paths alike
        why = check(got)
    if why:
        notes.append(f"{differs} ({why})")
        return None
    return got


# -- the loop ----------------------------------------------------------------------------
@dataclass
class _Steps:
    """The per-step arrays of one run, filled by the loop; :meth:`records` ends them.

    ``t`` (K+1,): seconds; ``X`` (K+1, n), ``U`` (K+1, m); ``R`` (K+1, ns+2): slacks, ``h_g``,
    ``h_s`` (NaN where unrecorded); the lists (K+1,): ``Status`` values, bools, strings,
    seconds and iteration counts; ``res``: a :data:`RESIDUAL_RECORDS` tuple per step.
    """

    t: list[float]
    X: FloatArray
    U: FloatArray
    R: FloatArray
    status: list[Any]
    claimed: list[Any]
    fallback: list[Any]
    kinds: list[Any]
    solve_s: list[Any]
    build_s: list[Any]
    iters: list[Any]
    res: list[Any]

    @classmethod
    def empty(cls, ts: FloatArray, x0: FloatArray, m: int, ns: int) -> _Steps:
        rows = ts.shape[0]
        X = np.full((rows, x0.shape[0]), np.nan)
        X[0] = x0
        U, R, c = np.full((rows, m), np.nan), np.full((rows, ns + 2), np.nan), [None] * rows
        return cls(ts.tolist(), X, U, R, [*c], [*c], [*c], [*c], [*c], [*c], [*c], [])

    def records(self, slack_names: tuple[str, ...], rows: int, residuals: bool) -> dict[str, np.ndarray]:
        """The first ``rows`` steps in the :data:`~ptzcbf_bench.model.record.STEP_RECORD` schema."""
        ns, R = len(slack_names), self.R
        return step_records(
            slack_names,
            R[:rows, :ns],
            R[:rows, ns],
            R[:rows, ns + 1],
            [s.value for s in self.status[:rows]],
            [s.value for s in self.claimed[:rows]],
            self.fallback[:rows],
            self.kinds[:rows],
            self.solve_s[:rows],
            self.build_s[:rows],
            self.iters[:rows],
            self.res[:rows] if residuals else None,
        )


@dataclass(frozen=True)
class _Workspace:
    """The compiled build's QP buffers: ``W = [q (nz), A (nc*nz, row-major), b (nc), h_g, h_s]``.

    ``q`` (1, nz), ``A`` (1, nc, nz), ``b`` (1, nc), ``hg``, ``hs`` (1,) view ``W`` (the kernels
    write them, :func:`_post` reads ``W``); ``qp`` is the persistent QP viewing them (with
    the cost ``H`` (nz, nz)); ``P`` = ``[tp, td, tg, m]`` the check's tolerances.
    """

    W: FloatArray
    q: FloatArray
    A: FloatArray
    b: FloatArray
    hg: FloatArray
    hs: FloatArray
    H: FloatArray
    qp: QP
    P: FloatArray

    @classmethod
    def create(cls, method: Any, tol: Tolerance) -> _Workspace:
        nz, nc, m = len(method.var_names), len(method.row_names), method.system.m
        H = np.ascontiguousarray(method.cost_matrix(), dtype=np.float64)
        W = np.zeros(nz + nc * nz + nc + 2)
        o = nz + nc * nz
        qb, Ab, bb = W[:nz].reshape(1, nz), W[nz:o].reshape(1, nc, nz), W[o : o + nc].reshape(1, nc)
        hg, hs = W[o + nc : o + nc + 1], W[o + nc + 1 : o + nc + 2]
        qp = QP(H, qb[0], Ab[0], bb[0], method.var_names, method.row_names, validate=False)
        P = np.array([tol.primal, tol.dual, tol.gap, float(m)])
        return cls(W, qb, Ab, bb, hg, hs, H, qp, P)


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
    K = ts.shape[0] - 1
    ws = _Workspace.create(method, controller.solver.tolerance)
    steps = _Steps.empty(ts, x0, system.m, len(method.var_names) - system.m)
    kern = plan.kernels
    if kern is not None:
        kern.build(steps.X[0:1], steps.t[0], kern.mp, kern.sp, ws.q, ws.A, ws.b, ws.hg, ws.hs)
    chunk = max(1, K // 100)
    with np.errstate(over="ignore", invalid="ignore"):
        last, terminated = _loop(controller, plan, system, ws, steps, dt, progress, chunk)
    if progress is not None:
        progress(K - (K // chunk) * chunk)
    records = steps.records(controller.slack_names, last + 1, controller.record_residuals)
    return steps.X, steps.U, records, last, terminated


def _loop(
    controller: QPController,
    plan: EnginePlan,
    system: ControlAffineSystem,
    ws: _Workspace,
    steps: _Steps,
    dt: float,
    progress: Callable[[int], None] | None,
    chunk: int,
) -> tuple[int, str]:
    """Steps ``0..K`` into ``steps``; returns ``(last, terminated)``. Inline: the hot path (a raw
    solve on the kernels' buffers, the fused plant step); in the helpers below: the rest."""
    method, solver = controller.method, controller.solver
    # the base class's solve is solve_raw + the check; any other solve (a subclass's, or one set
    # on the instance) is called as it is and its Solution used
    raw_solve = getattr(solver.solve, "__func__", None) is SolverBackend.solve
    tl, X, U, R = steps.t, steps.X, steps.U, steps.R
    m, nz, nc, K = system.m, len(method.var_names), len(method.row_names), len(tl) - 1
    build, mp, ksp, fused = _compiled(plan)
    advance = _plant_step(plan, system, steps, ws, dt)  # without a fused step
    H, W, P, qb, Ab, bb, hg, hs, kqp = ws.H, ws.W, ws.P, ws.q, ws.A, ws.b, ws.hg, ws.hs, ws.qp
    status, claimed, fallback, kinds = steps.status, steps.claimed, steps.fallback, steps.kinds
    st, bt, its, res_rows = steps.solve_s, steps.build_s, steps.iters, steps.res
    record_qps, record_res, tol = controller.record_qps, controller.record_residuals, solver.tolerance
    OPT, INACC, f64 = Status.OPTIMAL, Status.INACCURATE, np.dtype(np.float64)
    u_last, nan_z = controller.last_input, np.full(nz, np.nan)
    last, terminated = K, ""
    for k in range(K + 1):
        t = tl[k]
        qp = kqp if build is not None else method.build(X[k], t)
        if record_qps:
            controller.qps.append(qp.copy())
        if raw_solve:
            raw, bns, sns = solver.solve_raw(qp)
            z, y, cl = raw.z, raw.y, raw.claimed
            if (type(z) is not np.ndarray or z.dtype is not f64 or z.ndim != 1) or (
                y is not None and (type(y) is not np.ndarray or y.dtype is not f64 or y.ndim != 1)
            ):
                z, y = _as_vectors(z, y, nan_z)
            ok_shape = z.shape[0] == nz and (y is None or y.shape[0] == nc)
            if build is None or not ok_shape:
                passed = _check_other(controller, k, qp, X[k], z, y, ok_shape, ws, R)
            elif y is None:
                passed = _post(k, False, H, W, z, z, R, P)
            else:
                passed = _post(k, True, H, W, z, y, R, P)
            stat = (OPT if passed else INACC) if (cl is OPT or cl is INACC) else cl
            found = stat is OPT
            if record_res:  # the values the generic loop records (finalize's check)
                res_rows.append(_residual_row(residuals(qp, z, y, tol)))
            if found:
                solver.accept(z, y)
            iters, raw_status, solve_s, build_s = raw.iterations, raw.raw_status, sns * 1e-9, bns * 1e-9
        else:
            z, sol = _solve_other(controller, qp, k, X[k], R, ws, res_rows)
            stat, cl, found, iters, raw_status = sol.status, sol.claimed, sol.found, sol.iterations, sol.raw_status
            solve_s, build_s = sol.solve_time_s, sol.build_time_s
        uk = U[k]
        if found:
            uk[:] = z[:m]
            kind = ""
        else:
            kind = _replace(controller, qp, X[k], t, k, u_last, uk, (stat, cl, raw_status))
        u_last = uk
        status[k], claimed[k], fallback[k], kinds[k] = stat, cl, not found, kind
        st[k], bt[k], its[k] = solve_s, build_s, iters
        if k == K:
            break
        finite = fused(k, tl[k + 1], dt, X, U, mp, ksp, qb, Ab, bb, hg, hs) if fused is not None else advance(k)
        if not finite:
            last, terminated = k, f"non-finite state after step {k} (t={t:.6g})"
            break
        if progress is not None and (k + 1) % chunk == 0:
            progress(chunk)
    controller.last_input = u_last
    return last, terminated


def _compiled(plan: EnginePlan) -> tuple[Any, Any, Any, Any]:
    """The kernels' ``(build, mp, sp, advance_build)`` (the last without a disturbance), or Nones."""
    kern = plan.kernels
    if kern is None:
        return None, None, None, None
    return kern.build, kern.mp, kern.sp, (kern.advance_build if plan.disturbance is None else None)


def _as_vectors(z: Any, y: Any, nan_z: FloatArray) -> tuple[FloatArray, FloatArray | None]:
    """A backend's raw ``z`` (NaN (nz,) when None) and ``y`` as 1-D float64 arrays."""
    f64 = np.dtype(np.float64)
    if z is None:
        z = nan_z.copy()
    elif type(z) is not np.ndarray or z.dtype is not f64 or z.ndim != 1:
        z = np.asarray(z, dtype=f64).reshape(-1)
    if y is not None and (type(y) is not np.ndarray or y.dtype is not f64 or y.ndim != 1):
        y = np.asarray(y, dtype=f64).reshape(-1)
    return z, y


def _residual_row(r: Residuals) -> tuple[float, float, float, float]:
    """The :data:`~ptzcbf_bench.model.record.RESIDUAL_RECORDS` of one check."""
    return (r.primal_rel, r.dual_rel, r.gap_rel, r.dual_sign)


def _check_other(
    controller: QPController, k: int, qp: QP, x: FloatArray, z: FloatArray, y: Any, ok: bool, ws: _Workspace, R: Any
) -> bool:
    """The check off the hot path: a misshapen answer, or a QP from :meth:`Method.build`.

    Records step ``k``'s slacks, ``h_g`` and ``h_s`` (at ``x`` (n,)) in ``R``; returns whether
    the answer passed (a misshapen one never does, as in the generic check).
    """
    m, nz, built = controller.m, qp.H.shape[0], qp is ws.qp
    ns, P = nz - m, ws.P
    if built:  # ok is False here (a misshapen answer): record what the generic loop records
        nan_z = np.full(nz, np.nan)
        _post(k, False, ws.H, ws.W, nan_z, nan_z, R, P)
        passed = False
    elif not ok:
        passed = False
    elif y is None:
        passed = _check(qp.H, qp.q, qp.A, qp.b, z, z, False, P[0], P[1], P[2])
    else:
        passed = _check(qp.H, qp.q, qp.A, qp.b, z, y, True, P[0], P[1], P[2])
    R[k, :ns] = z[m:nz] if z.shape[0] >= nz else np.nan
    if not built:
        R[k, ns] = controller.goal_value(x)
        R[k, ns + 1] = controller.safe_value(x)
    return bool(passed)


def _solve_other(
    controller: QPController, qp: QP, k: int, x: FloatArray, R: FloatArray, ws: _Workspace, res: list[Any]
) -> tuple[FloatArray, Solution]:
    """A solve that is not the base class's (a subclass's, or one set on the instance), as it is.

    Records step ``k``'s slacks, ``h_g`` and ``h_s`` (at ``x`` (n,)) in ``R`` and the
    residuals in ``res``; returns ``(z, solution)``.
    """
    sol = controller.solver.solve(qp)
    if controller.record_residuals:
        res.append(_residual_row(sol.residuals))
    z = sol.z
    ns = R.shape[1] - 2
    R[k, :ns] = z[controller.m :]
    if qp is ws.qp:  # the kernels' QP: they computed h_g, h_s
        R[k, ns], R[k, ns + 1] = ws.hg[0], ws.hs[0]
    else:
        R[k, ns], R[k, ns + 1] = controller.goal_value(x), controller.safe_value(x)
    return z, sol


def _replace(
    controller: QPController, qp: QP, x: FloatArray, t: float, k: int, u_last: Any, uk: FloatArray, verdict: Any
) -> str:
    """The failure policy at step ``k``: raise, or write the replacement input into ``uk``.

    ``x`` (n,) at ``t`` (s); ``u_last``: the input applied at step ``k - 1`` (None at the
    first); ``verdict`` = ``(status, claimed, raw_status)`` of the primary solve. Returns
    the step's ``fallback_kind``.
    """
    if controller.on_failure == "raise":
        status, claimed, raw_status = verdict
        raise SolverFailure(failure_message(controller.solver.name, status, claimed, raw_status, k, t, x))
    controller.last_input = u_last
    u, kind = controller.replacement_input(qp, x, t)
    uk[:] = u
    return kind


def _plant_step(
    plan: EnginePlan, system: ControlAffineSystem, steps: _Steps, ws: _Workspace, dt: float
) -> Callable[[int], bool]:
    """The plant step when there is no fused kernel step: ``step(k)`` writes ``X[k+1]``.

    A compiled ``advance`` (see :class:`EnginePlan`; with a disturbance fused with the kernels'
    ``build``), else :func:`rk4_step` over :func:`held_input_rhs`; then the kernels' ``build`` at
    ``X[k+1]``. ``step(k)`` returns False (and builds nothing) when ``X[k+1]`` is not finite.
    """
    kern, disturbance, dpl = plan.kernels, plan.disturbance, plan.disturbed
    tl, X, U = steps.t, steps.X, steps.U
    build, mp, ksp, _fused = _compiled(plan)
    qb, Ab, bb, hg, hs = ws.q, ws.A, ws.b, ws.hg, ws.hs
    if dpl is not None and build is not None and dpl.advance_build is not None:
        fused, sp, dp = dpl.advance_build, dpl.sp, dpl.dp
        return lambda k: fused(k, tl[k], tl[k + 1], dt, X, U, sp, dp, mp, ksp, qb, Ab, bb, hg, hs)
    advance, asp = None, None
    if kern is not None and disturbance is None:
        advance, asp = kern.advance, kern.sp
    elif plan.plant is not None:
        advance, asp = plan.plant.advance, plan.plant.sp

    def step(k: int) -> bool:
        if advance is not None:
            xn = X[k + 1 : k + 2]
            advance(X[k : k + 1], U[k : k + 1], dt, asp, xn)
            finite = math.isfinite(sum(xn[0].tolist()))
        elif dpl is not None:
            finite = bool(dpl.advance(k, tl[k], dt, X, U, dpl.sp, dpl.dp))
        else:
            x_next = rk4_step(held_input_rhs(system, U[k], disturbance), tl[k], X[k], dt)
            finite = math.isfinite(sum(x_next.tolist()))
            if finite:
                X[k + 1] = x_next
        if finite and build is not None:
            build(X[k + 1 : k + 2], tl[k + 1], mp, ksp, qb, Ab, bb, hg, hs)
        return finite

    return step
