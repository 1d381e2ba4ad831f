"""The compiled single-trajectory engine: the generic closed loop with its hot pieces compiled.

:func:`ptzcbf_bench.simulate.simulate` runs a :class:`~ptzcbf_bench.controller.QPController`
here when its method provides :class:`StepKernels` for the system (``engine="auto"``,
the default; ``engine="generic"`` opts out). Per step it does what the generic loop
does, in the same order and with the same arithmetic:

1. the method's compiled ``build`` writes ``q``, ``A``, ``b``, ``h_g``, ``h_s`` into buffers
   that one persistent :class:`~ptzcbf_bench.qp.QP` views (no per-step objects);
2. the backend updates and solves (:meth:`SolverBackend.solve_raw`, the backend's own
   session, warm start and timing);
3. the independent check of :func:`ptzcbf_bench.qp.residuals` runs compiled on the
   answer; the status, the failure policy and every record follow
   :class:`~ptzcbf_bench.controller.QPController` (its ``_replace`` handles failures);
4. the compiled ``advance`` takes the RK4 step of the plant with the input held.

Before a run the kernels are compared with :meth:`Method.build` and the plant's
:func:`~ptzcbf_bench.simulate.rk4_step` bit for bit (three times, RK4 on a spread of
inputs); on any difference the generic loop runs instead and ``meta["engine"]`` says
why. Trajectories of the two engines are equal bit for bit (``tests/test_compiled.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from ptzcbf_bench._kernels import residuals_kernel
from ptzcbf_bench._validation import FloatArray
from ptzcbf_bench.errors import SolverFailure
from ptzcbf_bench.qp import QP
from ptzcbf_bench.solution import Status
from ptzcbf_bench.solvers.base import SolverBackend
from ptzcbf_bench.system import ControlAffineSystem

if TYPE_CHECKING:
    from ptzcbf_bench.controller import QPController
    from ptzcbf_bench.method import Method

__all__ = ["StepKernels", "compiled_applicable", "kernel_mismatch", "run_compiled"]


@dataclass(frozen=True)
class StepKernels:
    """Compiled per-step pieces of one method on one system (numba ``njit`` functions).

    Both work on a batch of ``B`` members (the single engine passes ``B = 1``) and must
    reproduce the generic path's arithmetic exactly (same operations in the same
    order, so that results agree bit for bit; the engines check this before use).

    Attributes
    ----------
    name : str
        Label recorded in ``meta["engine"]`` (``"acc-pt_zcbf"``).
    build : callable
        ``build(X (B, n), t, mp, sp, q (B, nz), A (B, nc, nz), b (B, nc), hg (B,), hs (B,))``
        writes the QP of :meth:`Method.build` at ``(X[i], t)`` and the goal and safe
        functions' values; ``t`` in seconds.
    advance : callable
        ``advance(X (B, n), U (B, m), dt, sp, out (B, n))`` writes one classic RK4 step of
        length ``dt`` (s) of ``xdot = f(x) + g(x) u`` with ``U`` held.
    mp, sp : ndarray of float64, shape (p,)
        The method's and the system's parameters as the kernels read them.
    advance_build : callable, optional
        The single engine's fused step, one compiled call instead of two (numba's
        dispatch costs ~0.1 us per argument):
        ``advance_build(k, t_next, dt, X (K+1, n), U (K+1, m), mp, sp, q, A, b, hg, hs)``
        does ``advance`` from ``X[k]`` with ``U[k]`` into ``X[k+1]`` and returns False if
        that is not finite, else ``build`` at ``(X[k+1], t_next)`` (``B = 1`` buffers) and
        returns True. Without it the engine calls ``advance`` and ``build`` in turn.
    """

    name: str
    build: Callable[..., None]
    advance: Callable[..., None]
    mp: FloatArray
    sp: FloatArray
    advance_build: Callable[..., bool] | None = None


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


# -- the guard ---------------------------------------------------------------------------
def kernel_mismatch(
    kern: StepKernels,
    method: Method,
    system: ControlAffineSystem,
    X: FloatArray,
    t0: float,
    dt: float,
    *,
    per_state: bool,
) -> str:
    """Compare ``kern`` with the generic path at states ``X`` (B, n): ``""`` if bit-identical.

    The QP (``q``, ``A``, ``b`` with signed zeros), ``h_g`` and ``h_s`` are compared at
    ``t0``, just before ``T`` and after ``T``; the RK4 step on inputs spread over the
    first row of the input box. ``per_state``: against :meth:`Method.build` per state
    (the single engine) rather than :meth:`Method.build_batch` (the batch path).
    """
    from ptzcbf_bench.simulate import rk4_step

    B, n = X.shape
    nz, nc = len(method.var_names), len(method.row_names)
    T = method.spec.T
    for t in (t0, T - 0.5 * dt, T + 1.0):
        if per_state:
            qps = [method.build(X[i], t) for i in range(B)]
            ref_q = np.stack([qp.q for qp in qps])
            ref_A = np.stack([qp.A for qp in qps])
            ref_b = np.stack([qp.b for qp in qps])
        else:
            batch = method.build_batch(X, t)
            ref_q, ref_A, ref_b = batch.q, batch.A, batch.b
        q, A, b = np.zeros((B, nz)), np.zeros((B, nc, nz)), np.zeros((B, nc))
        hg, hs = np.zeros(B), np.zeros(B)
        kern.build(X, float(t), kern.mp, kern.sp, q, A, b, hg, hs)
        for name, got, want in (
            ("q", q, ref_q),
            ("A", A, ref_A),
            ("b", b, ref_b),
            ("h_g", hg, method.spec.goal.value(X)),
            ("h_s", hs, method.spec.safe.value(X)),
        ):
            want = np.asarray(want, dtype=np.float64)
            if got.shape != want.shape or not np.array_equal(np.signbit(got), np.signbit(want)):
                return f"{name} at t={t:g}"
            if not np.array_equal(got, want, equal_nan=True):
                return f"{name} at t={t:g}"
    b_u = method.spec.inputs.b_u
    scale = float(b_u[0]) if b_u.size and math.isfinite(float(b_u[0])) else 1.0
    U = np.linspace(-1.0, 1.0, B)[:, None] * np.full((1, system.m), scale)
    if per_state:

        def held(u: FloatArray) -> Callable[[float, FloatArray], FloatArray]:
            return lambda _t, xs: system.dynamics(xs, u)

        want_x = np.stack([rk4_step(held(U[i]), t0, X[i], dt) for i in range(B)])
    else:
        want_x = rk4_step(lambda _t, xs: system.dynamics(xs, U), t0, X, dt)
    got_x = np.empty((B, n))
    kern.advance(X, U, dt, kern.sp, got_x)
    if not np.array_equal(got_x, want_x, equal_nan=True):
        return "rk4 step"
    if per_state and kern.advance_build is not None:
        # the fused step against advance + build, row by row
        for i in range(B):
            Xi, Ui = np.stack([X[i], np.zeros(n)]), np.stack([U[i], U[i]])
            bufs = [np.zeros((1, nz)), np.zeros((1, nc, nz)), np.zeros((1, nc)), np.zeros(1), np.zeros(1)]
            finite = kern.advance_build(0, t0 + dt, dt, Xi, Ui, kern.mp, kern.sp, *bufs)
            ref = [np.zeros((1, nz)), np.zeros((1, nc, nz)), np.zeros((1, nc)), np.zeros(1), np.zeros(1)]
            kern.build(got_x[i : i + 1], t0 + dt, kern.mp, kern.sp, *ref)
            if not np.array_equal(Xi[1], got_x[i], equal_nan=True):
                return "advance_build step"
            same = all(
                np.array_equal(g, w, equal_nan=True) and np.array_equal(np.signbit(g), np.signbit(w))
                for g, w in zip(bufs, ref, strict=True)
            )
            if finite and not same:
                return "advance_build QP"
    return ""


def compiled_applicable(
    controller: Any, system: ControlAffineSystem, x0: FloatArray, dt: float, disturbance: Any
) -> StepKernels | str:
    """The kernels the compiled engine would use for this run, or why it cannot run it."""
    from ptzcbf_bench.controller import QPController

    if not isinstance(controller, QPController):
        return "the controller is not a QPController"
    cls = type(controller)
    if cls.__call__ is not QPController.__call__ or cls.solve is not QPController.solve:
        return f"{cls.__name__} overrides the per-step call"
    if controller.record_qps:
        return "record_qps=True (the generic loop copies every QP)"
    if disturbance is not None:
        return "a disturbance is given"
    method = controller.method
    try:
        kern = method.step_kernels(system, disturbance)
    except Exception as exc:  # a plugin's hook failing must not break a run
        return f"{type(method).__name__}.step_kernels raised {exc!r}"
    if isinstance(kern, str):
        return kern
    X = np.stack([x0, x0 * 0.5 + 0.25, x0 * 1.5 - 0.5])
    with np.errstate(all="ignore"):  # a diverging x0 overflows on both paths alike
        why = kernel_mismatch(kern, method, system, X, 0.0, dt, per_state=True)
    if why:
        return f"the kernels differ from the generic path ({why})"
    return kern


# -- the loop ----------------------------------------------------------------------------
def run_compiled(
    controller: QPController,
    kern: StepKernels,
    system: ControlAffineSystem,
    x0: FloatArray,
    ts: FloatArray,
    dt: float,
    progress: Callable[[int], None] | None = None,
) -> tuple[FloatArray, FloatArray, dict[str, np.ndarray], int, str]:
    """The closed loop of :func:`~ptzcbf_bench.simulate.simulate` on compiled kernels.

    Returns ``(X (K+1, n), U (K+1, m), records, last, terminated)`` exactly as the
    generic loop leaves them (``last``: index of the last recorded sample).
    """
    method = controller.method
    solver: SolverBackend = controller.solver
    raw_solve = type(solver).solve is SolverBackend.solve  # else the backend's own solve (and check)
    n, m = system.n, system.m
    K = ts.shape[0] - 1
    nz, nc = len(method.var_names), len(method.row_names)
    ns = nz - m
    H = np.ascontiguousarray(method.cost_matrix(), dtype=np.float64)
    mp, sp = kern.mp, kern.sp
    build, advance = kern.build, kern.advance
    # one flat workspace: q, A, b, h_g, h_s (views for the build kernel, one array for _post)
    W = np.zeros(nz + nc * nz + nc + 2)
    o = nz + nc * nz
    qb, Ab, bb = W[:nz].reshape(1, nz), W[nz:o].reshape(1, nc, nz), W[o : o + nc].reshape(1, nc)
    hg, hs = W[o + nc : o + nc + 1], W[o + nc + 1 : o + nc + 2]
    q0, A0, b0 = qb[0], Ab[0], bb[0]
    P = np.array([0.0, 0.0, 0.0, float(m)])
    qp = QP(H, q0, A0, b0, method.var_names, method.row_names, validate=False)
    X = np.full((K + 1, n), np.nan)
    U = np.full((K + 1, m), np.nan)
    R = np.full((K + 1, ns + 2), np.nan)  # slacks, h_g, h_s
    X[0] = x0
    none: list[Any] = [None] * (K + 1)
    status, claimed, fallback, kinds = list(none), list(none), list(none), list(none)
    st, bt, its = list(none), list(none), list(none)
    tol = solver.tolerance
    P[:3] = tol.primal, tol.dual, tol.gap
    OPT, INACC = Status.OPTIMAL, Status.INACCURATE
    policy = controller.on_failure
    u_last = controller._u_last
    nan_z = np.full(nz, np.nan)
    last = K
    terminated = ""
    chunk = max(1, K // 100)
    f64 = np.dtype(np.float64)
    fused = kern.advance_build
    build(X[0:1], float(ts[0]), mp, sp, qb, Ab, bb, hg, hs)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K + 1):
            t = float(ts[k])
            if raw_solve:
                raw, bns, sns = solver.solve_raw(qp)
                z, y, cl = raw.z, raw.y, raw.claimed
                if z is None:
                    z = nan_z.copy()
                elif type(z) is not np.ndarray or z.dtype is not f64 or z.ndim != 1:
                    z = np.asarray(z, dtype=f64).reshape(-1)
                if y is not None and (type(y) is not np.ndarray or y.dtype is not f64 or y.ndim != 1):
                    y = np.asarray(y, dtype=f64).reshape(-1)
                if z.shape[0] != nz or (y is not None and y.shape[0] != nc):
                    passed = False  # the generic check fails these; record what it records
                    _post(k, False, H, W, nan_z, nan_z, R, P)
                    R[k, :ns] = z[m:nz] if z.shape[0] >= nz else np.nan
                elif y is None:
                    passed = _post(k, False, H, W, z, z, R, P)
                else:
                    passed = _post(k, True, H, W, z, y, R, P)
                stat = (OPT if passed else INACC) if (cl is OPT or cl is INACC) else cl
                found = stat is OPT
                if found:
                    solver.accept(z, y)
                iters, raw_status = raw.iterations, raw.raw_status
                solve_s, build_s = sns * 1e-9, bns * 1e-9
            else:
                sol = solver.solve(qp)
                z, stat, cl, found = sol.z, sol.status, sol.claimed, sol.found
                iters, raw_status = sol.iterations, sol.raw_status
                solve_s, build_s = sol.solve_time_s, sol.build_time_s
                R[k, :ns] = z[m:]
                R[k, ns] = hg[0]
                R[k, ns + 1] = hs[0]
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
                finite = fused(k, float(ts[k + 1]), dt, X, U, mp, sp, qb, Ab, bb, hg, hs)
            else:
                xn = X[k + 1 : k + 2]
                advance(X[k : k + 1], U[k : k + 1], dt, sp, xn)
                finite = math.isfinite(sum(xn[0].tolist()))
                if finite:
                    build(xn, float(ts[k + 1]), mp, sp, qb, Ab, bb, hg, hs)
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
    return X, U, records, last, terminated
