"""The compiled closed loop as ordinary code: ``run`` (a whole run, or the batch's lean runs through
``run_chunk``), its buffers and workspace. Compiled once for every method, system and disturbance.

The pair's own kernels come in as arguments of numba's first-class function type: ``build``,
``rk4`` and ``safe_lg`` are C callbacks (:data:`BUILD_SIG`, :data:`RK4_SIG`, :data:`LG_SIG`) of
the generated module (:mod:`~ptzcbf_bench.engine.codegen_methods`). So ``run``, with the gi
kernel and the check it links, is compiled and cached once; a new (method, system) pair compiles
only its small kernels (numba re-optimises a linked callee in every new caller: a generated loop
per pair paid that for the gi kernel each time).

The step is the generic loop's with the ``gi`` backend, in the same order and arithmetic: the
method's ``build`` into ``(1, ...)`` buffers, :func:`~ptzcbf_bench.solvers._gi_kernel.gi_range`
on them (warm-started from the backend's active set ``ws``), the independent check
(:func:`~ptzcbf_bench.model._kernels.passes`, the check of every engine), the status rule of
``QPController``, the records, the failure policy (``hold``, ``backup`` with the default safest
input, ``raise``), then ``rk4`` with the input held and ``build`` at the next state.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import literally, njit
from numba import types as nt

from ptzcbf_bench.engine.batch.stream import stream_step
from ptzcbf_bench.model._kernels import passes
from ptzcbf_bench.solvers._gi_kernel import carve_workspace, gi_range, workspace_offsets

__all__ = ["BUILD_SIG", "LG_SIG", "RK4_SIG", "finite", "member_buffers", "run", "run_chunk", "run_whole"]

_V, _M, _T = nt.float64[::1], nt.float64[:, ::1], nt.float64[:, :, ::1]
BUILD_SIG = nt.void(_M, nt.float64, _V, _V, _M, _T, _M, _V, _V)
"""``build(X (1, n), t, mp, sp, q (1, nz), A (1, nc, nz), b (1, nc), h_g (1,), h_s (1,))``."""
RK4_SIG = nt.void(_M, _M, nt.float64, _V, _M, nt.float64, _V, _V, _M)
"""``rk4(X (1, n), U (1, m), dt, sp, out (1, n), t, pp, dp, W (6, n))``: one RK4 step with ``U`` held
(``W``: scratch, so that no step allocates: an allocation per step is an atomic update of numba's
shared allocation counters, which two threads contend for)."""
LG_SIG = nt.void(_V, _V, _V)
"""``safe_lg(x (n,), sp, out (m,))``: ``L_g h_s`` (the backup input's sign)."""


@njit(cache=True, nogil=True, inline="always")
def finite(X: Any, r: int) -> bool:  # pragma: no cover - compiled
    """Whether the sum of row ``r`` of ``X`` is finite (the generic loop's test of a new state; by index,
    not a view: a view is a reference count update)."""
    s = 0.0
    for i in range(X.shape[1]):
        s += X[r, i]
    return math.isfinite(s)


@njit(cache=True, nogil=True, inline="always")
def _fallback(safe_lg: Any, x: Any, sp: Any, lg: Any, pol: Any, have: bool, ul: Any, box: Any, u: Any) -> int:
    """The input ``u`` (m,) of a failed step and its kind: 2, ``backup`` (``pol[0] = 1``: per input, the
    box's bound against the sign of ``L_g h_s`` at ``x``, ``box[2]`` where it is 0; 0 without a box), or
    1, ``hold`` (the last input ``ul``, ``box[2]`` before any)."""
    m = u.shape[0]
    if pol[0] == 1:
        safe_lg(x, sp, lg)
        for j in range(m):
            if pol[3] == 0:
                u[j] = 0.0
            elif lg[j] > 0.0:
                u[j] = box[0, j]
            elif lg[j] < 0.0:
                u[j] = box[1, j]
            else:
                u[j] = box[2, j]
        return 2
    for j in range(m):
        u[j] = ul[j] if have else box[2, j]
    return 1


# Compiled without numba's runtime (``_nrt=False``, as the gi kernel's pieces): it allocates nothing,
# and with the runtime every array handed to an inlined helper or a callback cost an atomic reference
# count pair per step (about 80 a step: 37 % of a lean step's time, from ``perf``).
@njit(cache=True, nogil=True, error_model="numpy", _nrt=False)  # type: ignore[call-overload]
def run(  # noqa: C901, PLR0915 - one pass over the steps, on purpose
    build: Any, rk4: Any, safe_lg: Any, x0: Any, ts: Any, dt: float, mp: Any, sp: Any, pp: Any, dp: Any,
    H: Any, Hs: Any, Lt: Any, opts: Any, P: Any, pol: Any, ul: Any, box: Any, X: Any, U: Any, R: Any,
    codes: Any, its: Any, ws: Any, wk: Any, wb: Any, red: Any, mf: Any, mi: Any, lean: bool,
) -> tuple[int, int]:  # pragma: no cover - compiled  # fmt: skip
    """Steps 0..K; returns ``(last, flag)``: flag 0 done, 1 non-finite state after step ``last``,
    2 a failed solve under ``on_failure="raise"`` at step ``last``.

    ``pol = [policy (0 hold, 1 backup, 2 raise), have a last input, warm start, has a box, nc]``;
    ``box`` (3, m) = lower, upper, safe input; ``ul``: the last input (overwritten); ``wb``: the
    step's buffers (``wb`` of :func:`member_buffers`). A whole run (``lean`` False): ``X`` (K+1, n), ``U`` (K+1, m),
    ``R`` (K+1, ns+2) = slacks, h_g, h_s, ``codes`` (K+1, 3) = (status, claimed, kind) with
    ``STATUS_CODES`` indices and kind 0 "", 1 hold, 2 backup, ``its`` (K+1,). A lean run
    (``lean`` True, the batch): ``X`` (2, n), step k's state in row 0 (the next one in row 1, then
    copied to row 0), ``U``, ``R``, ``codes``, ``its`` one row, and the streamed metrics go to ``mf``, ``mi``
    (:func:`~ptzcbf_bench.engine.batch.stream.stream_step`, which the numpy batch runs too;
    ``red = (kT and goal eps, A_pos, b_pos, A_u, b_u)``); the arithmetic is the same step for step.
    """
    K = ts.shape[0] - 1
    n = x0.shape[0]
    m = U.shape[1]
    nz = H.shape[0]
    nc = ws.shape[1]
    ns = nz - m
    literally(lean)  # compiled once per value: the dead branches of the other kind of run go
    q, A, b, hg, hs, z, y, st, itn, lg, o8, aty, W = wb
    have = pol[1] != 0
    for i in range(n):
        X[0, i] = x0[i]
    build(X[0:1], ts[0], mp, sp, q, A, b, hg, hs)
    qp = (Lt, Hs, q, A, b)
    out = (z, y, st, itn)
    q0, A0, b0, z0, y0 = q[0], A[0], b[0], z[0], y[0]  # the buffers' rows, viewed once
    xa, xb, u0, urow = X[0:1], X[1:2], U[0:1], U[0]  # a lean run's two state rows and its input row
    lim, A_pos, b_pos, A_all, b_all = red
    for k in range(K + 1):
        kx = 0 if lean else k
        kr = 0 if lean else k
        if pol[2] == 0:
            for j in range(nc):
                ws[0, j] = 0
        gi_range(0, 1, qp, out, ws, wk, opts)
        c = st[0]
        if c == 1 or c == 3:  # no answer (infeasible, error): z is NaN, the check fails
            for j in range(nz):
                z[0, j] = math.nan
            passed = False
        else:
            passed = passes(H, q0, A0, b0, z0, y0, True, P[0], P[1], P[2], o8, aty)
        stat = (0 if passed else 4) if (c == 0 or c == 4) else c
        if lean:
            mi[8] = stat
            mi[9] = c
        else:
            for j in range(ns):
                R[k, j] = z[0, m + j]
            R[k, ns] = hg[0]
            R[k, ns + 1] = hs[0]
            codes[k, 0] = stat
            codes[k, 1] = c
            its[k] = itn[0]
        if stat == 0:
            for j in range(m):
                U[kr, j] = z[0, j]
            kind = 0
        elif pol[0] == 2:
            return k, 2
        else:
            kind = _fallback(safe_lg, X[kx], sp, lg, pol, have, ul, box, U[kr])
        if not lean:
            codes[k, 2] = kind
        for j in range(m):
            ul[j] = U[kr, j]
        have = True
        if lean:
            stream_step(k, stat, z0, hg[0], hs[0], urow, lim, A_pos, b_pos, A_all, b_all, mf, mi)
        if k == K:
            break
        if lean:  # step k's state in row 0, the next one into row 1, copied to row 0 once finite
            rk4(xa, u0, dt, sp, xb, ts[k], pp, dp, W)
            if not finite(X, 1):
                return k, 1
            for i in range(n):
                X[0, i] = X[1, i]
            build(xa, ts[k + 1], mp, sp, q, A, b, hg, hs)
        else:
            nxt = X[k + 1 : k + 2]
            rk4(X[k : k + 1], U[k : k + 1], dt, sp, nxt, ts[k], pp, dp, W)
            if not finite(X, k + 1):
                return k, 1
            build(nxt, ts[k + 1], mp, sp, q, A, b, hg, hs)
    return K, 0


@njit(cache=True, nogil=True, error_model="numpy")
def run_whole(
    build: Any, rk4: Any, safe_lg: Any, x0: Any, ts: Any, dt: float, mp: Any, sp: Any, pp: Any, dp: Any,
    H: Any, Hs: Any, Lt: Any, opts: Any, P: Any, pol: Any, ul: Any, box: Any, X: Any, U: Any, R: Any,
    codes: Any, its: Any, ws: Any, wk: Any, wb: Any, red: Any, mf: Any, mi: Any,
) -> tuple[int, int]:  # pragma: no cover - compiled  # fmt: skip
    """:func:`run` of a whole run (``lean`` False), the entry point from Python: a literal argument
    passed from Python would make numba resolve it again at every call."""
    return run(build, rk4, safe_lg, x0, ts, dt, mp, sp, pp, dp, H, Hs, Lt, opts, P, pol, ul, box, X, U, R,
               codes, its, ws, wk, wb, red, mf, mi, False)  # fmt: skip


@njit(cache=True, nogil=True)
def member_buffers(nz: int, nc: int, m: int, n: int) -> tuple[Any, Any]:  # pragma: no cover - compiled
    """``(wb, wk)``: ``run``'s step buffers (q, A, b, h_g, h_s, z, y, status, iterations, L_g h_s, the
    check's residuals and scratch, the RK4 scratch (6, n)) and the gi workspace
    (:func:`ptzcbf_bench.solvers._gi_kernel.carve_workspace`) of one member, carved from one zeroed block.

    One block, not 25 allocations: where small arrays land relative to each other decides how fast a
    step runs (loads and stores 4 KiB apart alias; a run from the cache ran 0.57-1.04 us/step by heap
    state alone); in one block of a few hundred bytes their offsets are fixed.
    """
    n1, nc1 = nz + 1, max(nc, 1)
    sizes = (nz, nc * nz, nc, 1, 1, nz, nc, m, 8, nz, 6 * n)  # q A b hg hs z y lg o8 aty W
    o = np.zeros(len(sizes) + 1, dtype=np.int64)
    for i, k in enumerate(sizes):
        o[i + 1] = o[i] + k
    nf = o[-1] + workspace_offsets(nz, nc)[-1]  # the step buffers, then the gi workspace's floats
    block = np.zeros(8 * (nf + n1 + 1) + nc1, dtype=np.uint8)
    f = block[: 8 * nf].view(np.float64)
    q, A, b = f[o[0] : o[1]].reshape((1, nz)), f[o[1] : o[2]].reshape((1, nc, nz)), f[o[2] : o[3]].reshape((1, nc))
    hg, hs, z, y = f[o[3] : o[4]], f[o[4] : o[5]], f[o[5] : o[6]].reshape((1, nz)), f[o[6] : o[7]].reshape((1, nc))
    lg, o8, aty, W = f[o[7] : o[8]], f[o[8] : o[9]], f[o[9] : o[10]], f[o[10] : o[11]].reshape((6, n))
    p = 8 * nf
    Wi = block[p : p + 8 * n1].view(np.int64)
    itn = block[p + 8 * n1 : p + 8 * n1 + 4].view(np.int32)
    st = block[p + 8 * n1 + 4 : p + 8 * n1 + 5].view(np.int8)
    inW = block[p + 8 * n1 + 8 : p + 8 * n1 + 8 + nc1].view(np.bool_)
    wb = (q, A, b, hg, hs, z, y, st, itn, lg, o8, aty, W)
    return wb, carve_workspace(f[o[-1] :], Wi, inW, nz, nc)


@njit(cache=True, nogil=True, error_model="numpy")
def run_chunk(
    build: Any, rk4: Any, safe_lg: Any, lo: int, hi: int, X0: Any, ts: Any, dt: float, mp: Any, sp: Any,
    pp: Any, DP: Any, H: Any, Hs: Any, Lt: Any, opts: Any, P: Any, pol: Any, box: Any, red: Any, MF: Any,
    MI: Any, XL: Any, last: Any, flags: Any,
) -> None:  # pragma: no cover - compiled  # fmt: skip
    """The lean run of members ``lo..hi-1`` (one thread of a pool; nogil), each from
    ``X0[i]`` with its disturbance parameters ``DP[i]``, a fresh active set, workspace and buffers and
    no held input (``run`` counts no references, so the threads share the read-only arrays)."""
    nz = H.shape[0]
    nc = pol[4]
    n = X0.shape[1]
    m = box.shape[1]
    for i in range(lo, hi):
        ws = np.zeros((1, nc), dtype=np.int8)
        mf = MF[i].copy()
        mi = MI[i].copy()
        X = np.empty((2, n))
        wb, wk = member_buffers(nz, nc, m, n)
        k, f = run(build, rk4, safe_lg, X0[i].copy(), ts, dt, mp, sp, pp, DP[i].copy(), H, Hs, Lt, opts, P, pol,
                   np.zeros(m), box, X, np.empty((1, m)), np.empty((1, nz - m + 2)), np.empty((1, 3), dtype=np.int8),
                   np.empty(1, dtype=np.int32), ws, wk, wb, red, mf, mi,
                   True)  # fmt: skip
        MF[i] = mf
        MI[i] = mi
        XL[i] = X[0]
        last[i] = k
        flags[i] = f
