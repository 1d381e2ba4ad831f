"""The batch path: B closed-loop trajectories advanced together, one vectorized step at a time.

Verification means many closed-loop runs (a sweep of initial states or of a scenario
parameter). This module advances all ``B`` members of a sweep per step:

1. the method builds all ``B`` QPs at once (:meth:`Method.build_batch`, numpy);
2. :func:`solve_qp_batch` solves them *exactly* with a dual active-set method
   (Goldfarb-Idnani) compiled with numba and run in parallel over the batch;
3. :func:`batch_residuals` checks every answer independently (the definitions of
   :func:`ptzcbf_bench.model.qp.residuals`, vectorized), so no unchecked answer counts;
4. the plant advances with the same zero-order hold and classic RK4 as
   :func:`ptzcbf_bench.engine.simulate.simulate`;
5. per-member metrics are kept as running reductions (the keys of
   :func:`ptzcbf_bench.engine.metrics.summarize`), and full trajectories only for the
   members listed in ``keep``, so a 10,000-member sweep needs a few MB, not GB.

The solver
----------
For ``min 1/2 z'Hz + q'z s.t. A z <= b`` with ``H = L L'`` (Cholesky), the change of
variables ``w = L' z`` gives ``min 1/2 |w|^2 + c'w s.t. G w <= b`` with ``c = L^-1 q``,
``G = A L^-T``: badly scaled costs (the ACC's ``w_u = 2/M^2`` against ``w2 = 400``)
become a well-scaled projection. From the unconstrained minimiser ``w = -c`` the
Goldfarb-Idnani iteration adds the most violated row (violation scaled as in the
independent check), moves primal and dual along the step that keeps the active rows
tight, drops a row whose multiplier reaches zero (partial step), and reports primal
infeasibility when a violated row is a non-negative combination of the active ones.
The active normals are kept orthonormalised (Gram-Schmidt twice, recomputed on a
drop), and the final point and multipliers are re-solved from the final active set.
Rows with ``b = +inf`` are inactive and get multiplier 0.

Per-member parameters
---------------------
A disturbance of the batch path is a callable ``d(t, X)`` with ``X`` of shape
``(B, n)``; per-member parameters are arrays of shape ``(B,)`` aligned with ``X``'s rows.
:func:`prepare_scenario_batch` builds one from a scenario's per-member cases by
rebinding the numeric closure variables of their disturbance functions to such
arrays (checked against the per-member function on probe points, with a per-member
loop as the fallback), so a sweep over e.g. ``C_delta`` of ``acc_seed_4_3`` is batched.
"""

from __future__ import annotations

import itertools
import math
import numbers
import os
import time
import types
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from ptzcbf_bench.engine.simulate import Trajectory, n_steps, rk4_step
from ptzcbf_bench.model._validation import FloatArray, as_float_array
from ptzcbf_bench.model.errors import InvalidArgument, ShapeError, SolverFailure
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QPBatch, Tolerance
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.model.system import ControlAffineSystem

try:  # numba is a dependency; without it the same kernel runs as (slow) plain Python
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only on installs without numba
    HAVE_NUMBA = False

    def njit(*args: Any, **kwargs: Any) -> Any:  # type: ignore[no-redef]
        if args and callable(args[0]):
            return args[0]
        return lambda fn: fn


__all__ = [
    "STATUS_CODES",
    "BatchDisturbance",
    "BatchResiduals",
    "BatchResult",
    "BatchSetup",
    "BatchSolution",
    "batch_residuals",
    "default_threads",
    "prepare_scenario_batch",
    "run_scenario_batch",
    "simulate_batch",
    "solve_batch",
    "solve_qp_batch",
]

if TYPE_CHECKING:
    from ptzcbf_bench.engine.fast import StepKernels

BatchDisturbance = Callable[[float, FloatArray], FloatArray]

# -- status codes -----------------------------------------------------------------------
_OPTIMAL, _INFEASIBLE, _MAX_ITER, _ERROR, _INACCURATE = 0, 1, 2, 3, 4
STATUS_CODES: tuple[Status, ...] = (
    Status.OPTIMAL,
    Status.PRIMAL_INFEASIBLE,
    Status.MAX_ITER,
    Status.ERROR,
    Status.INACCURATE,
)
"""``STATUS_CODES[code]`` is the :class:`Status` of an int8 status code of the batch path."""
_STATUS_NAMES = np.array([s.value for s in STATUS_CODES])

# Relative size below which a violated row counts as linearly dependent on the active ones.
_EPS_DEP = 1e3 * np.finfo(np.float64).eps
# Scaled violation (as in the independent check) above which a row is added.
_FEAS_TOL = 1e-13
# Iterative-refinement steps on the final active set.
_REFINE = 1


# -- the compiled kernel ----------------------------------------------------------------
@njit(cache=True, nogil=True, error_model="numpy")
def _gi_range(
    lo: int,
    hi: int,
    Lt: Any,
    H: Any,
    q: Any,
    A: Any,
    b: Any,
    z: Any,
    y: Any,
    status: Any,
    iters: Any,
    feas_tol: float,
    eps_dep: float,
    max_iter: int,
    refine: int,
    diag: bool,
    ws: Any,
    warm: bool,
) -> None:  # pragma: no cover - compiled
    """Solve members ``lo..hi-1`` (releases the GIL: threads run disjoint ranges)."""
    nz = q.shape[1]
    nc = b.shape[1]
    shared = Lt.shape[0] == 1
    G = np.empty((max(nc, 1), nz))
    c = np.empty(nz)
    w = np.empty(nz)
    Q = np.empty((nz, nz + 1))
    R = np.zeros((nz + 1, nz + 1))
    Wi = np.empty(nz + 1, dtype=np.int64)
    inW = np.empty(max(nc, 1), dtype=np.bool_)
    yW = np.empty(nz + 1)
    v = np.empty(nz + 1)
    d = np.empty(nz)
    r = np.empty(nz + 1)
    s = np.empty(nz + 1)
    for bi in range(lo, hi):
        li = 0 if shared else bi
        st = 0
        it = 0
        for _once in range(1):  # one pass; `break` leaves the member with status st
            for i in range(nz):
                z[bi, i] = np.nan
            for j in range(nc):
                y[bi, j] = np.nan
            # finite data (b may be +inf: an inactive row)
            bad = False
            for i in range(nz):
                if not math.isfinite(q[bi, i]):
                    bad = True
            for j in range(nc):
                if math.isnan(b[bi, j]) or b[bi, j] == -math.inf:
                    bad = True
                for i in range(nz):
                    if not math.isfinite(A[bi, j, i]):
                        bad = True
            if bad:
                st = 3
                break
            # c = L^-1 q = Lt' q, G = A Lt, w = -c
            for i in range(nz):
                acc = 0.0
                for jj in range(i if diag else 0, i + 1 if diag else nz):
                    acc += Lt[li, jj, i] * q[bi, jj]
                c[i] = acc
                w[i] = -acc
            for j in range(nc):
                inW[j] = False
                for i in range(nz):
                    acc = 0.0
                    for jj in range(i if diag else 0, i + 1 if diag else nz):
                        acc += A[bi, j, jj] * Lt[li, jj, i]
                    G[j, i] = acc
            k = 0
            it = 0
            cold = True
            if warm:
                # warm start: the previous active set, accepted only if it satisfies the KKT conditions
                # (independent rows, multipliers >= 0, every other row feasible to feas_tol);
                # otherwise the cold start below. Accepted or not, the refinement below finishes.
                for j in range(nc):
                    if ws[bi, j] != 0 and math.isfinite(b[bi, j]) and k < nz:
                        Wi[k] = j
                        k += 1
                if k > 0:
                    for qj in range(k):
                        qrow = Wi[qj]
                        for qi in range(nz):
                            d[qi] = G[qrow, qi]
                        for ql in range(qj):
                            R[ql, qj] = 0.0
                        for _q in range(2):
                            for ql in range(qj):
                                qh = 0.0
                                for qi in range(nz):
                                    qh += Q[qi, ql] * d[qi]
                                R[ql, qj] += qh
                                for qi in range(nz):
                                    d[qi] -= qh * Q[qi, ql]
                        qdn = 0.0
                        for qi in range(nz):
                            qdn += d[qi] * d[qi]
                        qdn = math.sqrt(qdn)
                        R[qj, qj] = qdn
                        for qi in range(nz):
                            Q[qi, qj] = d[qi] / qdn
                    ok = True
                    for jj in range(k):
                        gn = 0.0
                        for i in range(nz):
                            gn += G[Wi[jj], i] * G[Wi[jj], i]
                        if not R[jj, jj] > eps_dep * math.sqrt(gn):
                            ok = False
                    if ok:
                        for jj in range(k):
                            acc = b[bi, Wi[jj]]
                            for ll in range(jj):
                                acc -= R[ll, jj] * s[ll]
                            s[jj] = acc / R[jj, jj]
                        for jj in range(k):
                            acc = 0.0
                            for i in range(nz):
                                acc += Q[i, jj] * c[i]
                            v[jj] = acc + s[jj]
                        for jj in range(k - 1, -1, -1):
                            acc = v[jj]
                            for ll in range(jj + 1, k):
                                acc -= R[jj, ll] * r[ll]
                            r[jj] = acc / R[jj, jj]
                        for jj in range(k):
                            yW[jj] = -r[jj]
                            if not yW[jj] >= 0.0:
                                ok = False
                    if ok:
                        for i in range(nz):
                            acc = -c[i]
                            for jj in range(k):
                                acc += Q[i, jj] * v[jj]
                            w[i] = acc
                        for jj in range(k):
                            inW[Wi[jj]] = True
                        for j in range(nc):
                            if inW[j] or not math.isfinite(b[bi, j]):
                                continue
                            gw = 0.0
                            ga = 0.0
                            for i in range(nz):
                                t_ = G[j, i] * w[i]
                                gw += t_
                                ga += abs(t_)
                            if gw - b[bi, j] > feas_tol * (1.0 + max(abs(b[bi, j]), ga)):
                                ok = False
                                break
                    cold = not ok
                    if cold:
                        for j in range(nc):
                            inW[j] = False
                        for i in range(nz):
                            w[i] = -c[i]
                        k = 0
            while cold:
                # the most violated inactive row (violation scaled as in the independent check)
                best = feas_tol
                p = -1
                for j in range(nc):
                    if inW[j] or not math.isfinite(b[bi, j]):
                        continue
                    gw = 0.0
                    ga = 0.0
                    for i in range(nz):
                        t_ = G[j, i] * w[i]
                        gw += t_
                        ga += abs(t_)
                    viol = gw - b[bi, j]
                    if viol > 0.0:
                        sc = viol / (1.0 + max(abs(b[bi, j]), ga))
                        if sc > best:
                            best = sc
                            p = j
                if p < 0:
                    break
                yp = 0.0
                gn2 = 0.0
                for i in range(nz):
                    gn2 += G[p, i] * G[p, i]
                while True:
                    it += 1
                    if it > max_iter:
                        st = 2
                        break
                    # v = Q' g_p, d = (I - Q Q') g_p (twice), r = R^-1 v
                    for i in range(nz):
                        d[i] = G[p, i]
                    for jj in range(k):
                        v[jj] = 0.0
                    for _ in range(2):
                        for jj in range(k):
                            h = 0.0
                            for i in range(nz):
                                h += Q[i, jj] * d[i]
                            v[jj] += h
                            for i in range(nz):
                                d[i] -= h * Q[i, jj]
                    for jj in range(k - 1, -1, -1):
                        acc = v[jj]
                        for ll in range(jj + 1, k):
                            acc -= R[jj, ll] * r[ll]
                        r[jj] = acc / R[jj, jj]
                    dn2 = 0.0
                    for i in range(nz):
                        dn2 += d[i] * d[i]
                    t2 = math.inf
                    if dn2 > eps_dep * eps_dep * gn2 and gn2 > 0.0:
                        num = -b[bi, p]
                        den = 0.0
                        for i in range(nz):
                            num += G[p, i] * w[i]
                            den += G[p, i] * d[i]
                        t2 = max(num, 0.0) / den
                    t1 = math.inf
                    drop = -1
                    for jj in range(k):
                        if r[jj] > 0.0:
                            ratio = yW[jj] / r[jj]
                            if ratio < t1:
                                t1 = ratio
                                drop = jj
                    if t1 == math.inf and t2 == math.inf:
                        st = 1
                        break
                    full = t2 <= t1
                    t = t2 if full else t1
                    if t2 != math.inf:
                        for i in range(nz):
                            w[i] -= t * d[i]
                    for jj in range(k):
                        yW[jj] -= t * r[jj]
                        if yW[jj] < 0.0:
                            yW[jj] = 0.0
                    yp += t
                    if full:
                        dn = math.sqrt(dn2)
                        for i in range(nz):
                            Q[i, k] = d[i] / dn
                        for jj in range(k):
                            R[jj, k] = v[jj]
                        R[k, k] = dn
                        Wi[k] = p
                        yW[k] = yp
                        inW[p] = True
                        k += 1
                        break
                    # partial step: row Wi[drop] leaves the active set
                    inW[Wi[drop]] = False
                    for jj in range(drop, k - 1):
                        Wi[jj] = Wi[jj + 1]
                        yW[jj] = yW[jj + 1]
                    k -= 1
                    for qj in range(k):
                        qrow = Wi[qj]
                        for qi in range(nz):
                            d[qi] = G[qrow, qi]
                        for ql in range(qj):
                            R[ql, qj] = 0.0
                        for _q in range(2):
                            for ql in range(qj):
                                qh = 0.0
                                for qi in range(nz):
                                    qh += Q[qi, ql] * d[qi]
                                R[ql, qj] += qh
                                for qi in range(nz):
                                    d[qi] -= qh * Q[qi, ql]
                        qdn = 0.0
                        for qi in range(nz):
                            qdn += d[qi] * d[qi]
                        qdn = math.sqrt(qdn)
                        R[qj, qj] = qdn
                        for qi in range(nz):
                            Q[qi, qj] = d[qi] / qdn
                if st != 0:
                    break
            if st != 0:
                break
            for i in range(nz):
                acc = 0.0
                for jj in range(i if diag else 0, i + 1 if diag else nz):
                    acc += Lt[li, i, jj] * w[jj]
                z[bi, i] = acc
            # Iterative refinement on the final active set with residuals of the original data:
            # e = L^-1 r_d, r_d = -(H z + q + A_W' y_W), r_p = b_W - A_W z; with G_W' = Q R,
            # s = R^-T r_p, t = Q'e: dy = R^-1 (t - s), dw = e - Q (t - s), z += L^-T dw.
            # It makes each component accurate to rounding, also when rows of very different
            # scale are active (the ACC's delta1 ~ 1e7 next to u at its bound).
            for _ in range(refine):
                if k == 0:
                    break
                for i in range(nz):
                    acc = q[bi, i]
                    for jj in range(i if diag else 0, i + 1 if diag else nz):
                        acc += H[li, i, jj] * z[bi, jj]
                    for jj in range(k):
                        acc += A[bi, Wi[jj], i] * yW[jj]
                    d[i] = -acc
                for i in range(nz):
                    acc = 0.0
                    for jj in range(i if diag else 0, i + 1 if diag else nz):
                        acc += Lt[li, jj, i] * d[jj]
                    c[i] = acc
                for jj in range(k):
                    acc = b[bi, Wi[jj]]
                    for i in range(nz):
                        acc -= A[bi, Wi[jj], i] * z[bi, i]
                    v[jj] = acc
                for jj in range(k):
                    acc = v[jj]
                    for ll in range(jj):
                        acc -= R[ll, jj] * s[ll]
                    s[jj] = acc / R[jj, jj]
                for jj in range(k):
                    acc = 0.0
                    for i in range(nz):
                        acc += Q[i, jj] * c[i]
                    v[jj] = acc - s[jj]
                for jj in range(k - 1, -1, -1):
                    acc = v[jj]
                    for ll in range(jj + 1, k):
                        acc -= R[jj, ll] * r[ll]
                    r[jj] = acc / R[jj, jj]
                for i in range(nz):
                    w[i] = c[i]
                for jj in range(k):
                    h = v[jj]
                    for i in range(nz):
                        w[i] -= Q[i, jj] * h
                for i in range(nz):
                    acc = 0.0
                    for jj in range(i if diag else 0, i + 1 if diag else nz):
                        acc += Lt[li, i, jj] * w[jj]
                    z[bi, i] += acc
                for jj in range(k):
                    yW[jj] = max(yW[jj] + r[jj], 0.0)
            for j in range(nc):
                y[bi, j] = 0.0
                ws[bi, j] = 0
            for jj in range(k):
                y[bi, Wi[jj]] = yW[jj]
                ws[bi, Wi[jj]] = 1
        status[bi] = st
        iters[bi] = it


@njit(cache=True, nogil=True)
def _check_range(
    lo: int,
    hi: int,
    H: Any,
    q: Any,
    A: Any,
    b: Any,
    z: Any,
    y: Any,
    tp: float,
    td: float,
    tg: float,
    out: Any,
    passed: Any,
) -> None:  # pragma: no cover - compiled
    """The definitions of :func:`batch_residuals` (and ``qp.residuals``), compiled; ``out`` (B, 7)."""
    nz = q.shape[1]
    nc = b.shape[1]
    shared = H.shape[0] == 1
    for bi in range(lo, hi):
        Hm = H[0] if shared else H[bi]
        ok = True
        for i in range(nz):
            if not math.isfinite(z[bi, i]):
                ok = False
        if not ok:
            for c in range(7):
                out[bi, c] = np.nan
            passed[bi] = False
            continue
        r_p = 0.0
        r_p_rel = 0.0
        y_ok = True
        for j in range(nc):
            if not math.isfinite(b[bi, j]):
                continue
            az = 0.0
            sa = 0.0
            for i in range(nz):
                az += A[bi, j, i] * z[bi, i]
                sa += abs(A[bi, j, i]) * abs(z[bi, i])
            viol = max(az - b[bi, j], 0.0)
            r_p = max(r_p, viol)
            r_p_rel = max(r_p_rel, viol / (1.0 + max(abs(b[bi, j]), sa)))
            if not math.isfinite(y[bi, j]):
                y_ok = False
        out[bi, 0] = r_p
        out[bi, 1] = r_p_rel
        if not y_ok:
            for c in range(2, 7):
                out[bi, c] = np.nan
            passed[bi] = False
            continue
        r_d = 0.0
        m_hz = 0.0
        m_q = 0.0
        m_aty = 0.0
        zhz = 0.0
        qz = 0.0
        by = 0.0
        neg = 0.0
        for i in range(nz):
            hz = 0.0
            for jj in range(nz):
                hz += Hm[i, jj] * z[bi, jj]
            aty = 0.0
            for j in range(nc):
                if math.isfinite(b[bi, j]):
                    aty += A[bi, j, i] * y[bi, j]
            r_d = max(r_d, abs(hz + q[bi, i] + aty))
            m_hz = max(m_hz, abs(hz))
            m_q = max(m_q, abs(q[bi, i]))
            m_aty = max(m_aty, abs(aty))
            zhz += z[bi, i] * hz
            qz += q[bi, i] * z[bi, i]
        for j in range(nc):
            if math.isfinite(b[bi, j]):
                by += b[bi, j] * y[bi, j]
                neg = max(neg, -y[bi, j])
        d_scale = 1.0 + max(max(m_hz, m_q), m_aty)
        r_g = abs(zhz + qz + by)
        g_scale = 1.0 + max(max(abs(zhz), abs(qz)), abs(by))
        out[bi, 2] = r_d
        out[bi, 3] = r_d / d_scale
        out[bi, 4] = r_g
        out[bi, 5] = r_g / g_scale
        out[bi, 6] = neg
        passed[bi] = r_p_rel <= tp and r_d / d_scale <= td and r_g / g_scale <= tg and neg / d_scale <= td


@njit(cache=True, nogil=True)
def _pmax(a: float, b: float) -> float:  # pragma: no cover - compiled
    """``np.maximum`` on scalars (NaN propagates)."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@njit(cache=True, nogil=True)
def _reduce_step(
    k: int,
    kT: int,
    eps: float,
    h_g: Any,
    h_s: Any,
    U: Any,
    z: Any,
    m: int,
    found: Any,
    alive: Any,
    A_pos: Any,
    b_pos: Any,
    max_h_s: Any,
    k_max_h_s: Any,
    goal_k: Any,
    h_g_T: Any,
    use: Any,
    max_abs_u: Any,
    max_slack: Any,
    n_fail: Any,
) -> None:  # pragma: no cover - compiled
    """One step of the streamed metrics, with the semantics of ``metrics.summarize`` (np.max, argmax)."""
    B = h_g.shape[0]
    ns = max_slack.shape[1]
    npos = A_pos.shape[0]
    mm = U.shape[1]
    for bi in range(B):
        if not alive[bi]:
            continue
        hs = h_s[bi]
        if hs != hs:
            max_h_s[bi] = math.nan
        elif hs > max_h_s[bi]:
            max_h_s[bi] = hs
            k_max_h_s[bi] = k
        if goal_k[bi] < 0 and h_g[bi] <= eps:
            goal_k[bi] = k
        if k == kT:
            h_g_T[bi] = h_g[bi]
        if npos > 0:
            uu = -math.inf
            for r in range(npos):
                acc = 0.0
                for j in range(mm):
                    acc += U[bi, j] * A_pos[r, j]
                uu = _pmax(uu, acc / b_pos[r])
            use[bi] = _pmax(use[bi], uu)
        au = -math.inf
        for j in range(mm):
            au = _pmax(au, abs(U[bi, j]))
        max_abs_u[bi] = _pmax(max_abs_u[bi], au)
        for j in range(ns):
            max_slack[bi, j] = _pmax(max_slack[bi, j], z[bi, m + j])
        if not found[bi]:
            n_fail[bi] += 1


# -- results ---------------------------------------------------------------------------
@dataclass(frozen=True)
class BatchResiduals:
    """The independent check of :func:`ptzcbf_bench.model.qp.residuals`, one entry per member.

    Every attribute is an array of shape ``(B,)`` with the meaning of the field of the
    same name of :class:`~ptzcbf_bench.model.qp.Residuals` (NaN where that one is NaN).
    """

    primal: FloatArray
    primal_rel: FloatArray
    dual: FloatArray
    dual_rel: FloatArray
    gap: FloatArray
    gap_rel: FloatArray
    dual_sign: FloatArray
    passed: np.ndarray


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
        return np.asarray(self.status == _OPTIMAL)

    def status_names(self) -> np.ndarray:
        """Status values as strings (``"optimal"``, ``"primal_infeasible"`` ...), shape (B,)."""
        return np.asarray(_STATUS_NAMES[self.status])

    def __len__(self) -> int:
        return int(self.z.shape[0])


# -- the independent check, vectorized ----------------------------------------------------
def batch_residuals(
    H: FloatArray,
    q: FloatArray,
    A: FloatArray,
    b: FloatArray,
    z: FloatArray,
    y: FloatArray | None = None,
    tol: Tolerance | None = None,
) -> BatchResiduals:
    """:func:`ptzcbf_bench.model.qp.residuals` for ``B`` QPs at once.

    Parameters
    ----------
    H : ndarray, shape (nz, nz) or (B, nz, nz)
    q : (B, nz); A : (B, nc, nz); b : (B, nc) (``+inf``: inactive row)
    z : (B, nz); y : (B, nc) or None
    """
    tol = tol or Tolerance()
    B = z.shape[0]
    nan = np.full(B, np.nan)
    z_ok = np.all(np.isfinite(z), axis=1)
    zz = np.where(z_ok[:, None], z, 0.0)
    act = np.isfinite(b)
    ba = np.where(act, b, 0.0)
    Az = np.einsum("bij,bj->bi", A, zz)
    viol = np.where(act, np.maximum(Az - ba, 0.0), 0.0)
    scale = 1.0 + np.maximum(np.abs(ba), np.einsum("bij,bj->bi", np.abs(A), np.abs(zz)))
    r_p = viol.max(axis=1, initial=0.0)
    r_p_rel = (viol / scale).max(axis=1, initial=0.0)
    passed = z_ok & (r_p_rel <= tol.primal)
    r_p = np.where(z_ok, r_p, np.nan)
    r_p_rel = np.where(z_ok, r_p_rel, np.nan)
    if y is None:
        return BatchResiduals(r_p, r_p_rel, nan, nan.copy(), nan.copy(), nan.copy(), nan.copy(), passed)
    y_ok = z_ok & np.all(np.isfinite(y) | ~act, axis=1)
    ya = np.where(act & np.isfinite(y), y, 0.0)
    Hz = np.einsum("ij,bj->bi", H, zz) if H.ndim == 2 else np.einsum("bij,bj->bi", H, zz)
    ATy = np.einsum("bij,bi->bj", A, ya)
    r_d = np.abs(Hz + q + ATy).max(axis=1, initial=0.0)
    d_scale = 1.0 + np.maximum(
        np.maximum(np.abs(Hz).max(axis=1, initial=0.0), np.abs(q).max(axis=1, initial=0.0)),
        np.abs(ATy).max(axis=1, initial=0.0),
    )
    zHz = np.einsum("bi,bi->b", zz, Hz)
    qz = np.einsum("bi,bi->b", q, zz)
    by = np.einsum("bi,bi->b", ba, ya)
    r_g = np.abs(zHz + qz + by)
    g_scale = 1.0 + np.maximum(np.maximum(np.abs(zHz), np.abs(qz)), np.abs(by))
    neg = np.maximum(-ya, 0.0).max(axis=1, initial=0.0)
    d_rel = r_d / d_scale
    g_rel = r_g / g_scale
    passed = passed & y_ok & (d_rel <= tol.dual) & (g_rel <= tol.gap) & (neg / d_scale <= tol.dual)

    def cut(a: FloatArray) -> FloatArray:
        return np.where(y_ok, a, np.nan)

    return BatchResiduals(r_p, r_p_rel, cut(r_d), cut(d_rel), cut(r_g), cut(g_rel), cut(neg), passed)


# -- the batched solver ------------------------------------------------------------------
_LT_CACHE: dict[bytes, FloatArray] = {}


def _scaling(H: FloatArray) -> FloatArray:
    """``L^-T`` for ``H = L L'``, shape (1 or B, nz, nz); InvalidArgument unless ``H`` is SPD."""
    Hs = H[None] if H.ndim == 2 else H
    key = Hs.tobytes() + bytes(str(Hs.shape), "ascii") if Hs.shape[0] == 1 else b""
    if key and key in _LT_CACHE:
        return _LT_CACHE[key]
    amax = float(np.abs(Hs).max(initial=0.0))
    if not np.allclose(Hs, np.swapaxes(Hs, 1, 2), rtol=1e-12, atol=1e-14 * max(1.0, amax)):
        raise InvalidArgument("H", H, "cost matrix is not symmetric")
    try:
        L = np.linalg.cholesky(Hs)
    except np.linalg.LinAlgError:
        raise InvalidArgument("H", H, "cost matrix is not positive definite") from None
    eye = np.broadcast_to(np.eye(Hs.shape[1]), Hs.shape)
    Lt = np.ascontiguousarray(np.swapaxes(np.linalg.solve(L, eye), 1, 2))
    if key:
        if len(_LT_CACHE) > 64:
            _LT_CACHE.clear()
        _LT_CACHE[key] = Lt
    return Lt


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
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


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
    if validate:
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
    else:
        Ha, qa, Aa, ba = H, q, A, b
    Bn, nz = qa.shape
    nc = ba.shape[1]
    Lt = _scaling(Ha)
    qa = np.ascontiguousarray(qa, dtype=np.float64)
    Aa = np.ascontiguousarray(Aa, dtype=np.float64)
    ba = np.ascontiguousarray(ba, dtype=np.float64)
    z = np.empty((Bn, nz))
    y = np.empty((Bn, nc))
    claimed = np.empty(Bn, dtype=np.int8)
    iters = np.empty(Bn, dtype=np.int32)
    mi = int(max_iter) if max_iter is not None else 10 * (nz + nc) + 20
    warm = active is not None
    if active is None:
        ws = np.zeros((Bn, nc), dtype=np.int8)
    else:
        if not isinstance(active, np.ndarray) or active.shape != (Bn, nc) or active.dtype != np.int8:
            raise ShapeError("active", active, f"expected an int8 array of shape ({Bn}, {nc})")
        if not active.flags.c_contiguous or not active.flags.writeable:
            raise InvalidArgument("active", active, "must be a writeable C-contiguous array (it is updated)")
        ws = active
    Hs = np.ascontiguousarray(Ha[None] if Ha.ndim == 2 else Ha, dtype=np.float64)
    diag = bool(np.all(Hs[:, ~np.eye(nz, dtype=bool)] == 0.0))  # then L is diagonal: skip the zero products
    tol = tol or Tolerance()
    out = np.empty((Bn, 7))
    passed = np.empty(Bn, dtype=np.bool_)
    ns = [0, 0]

    def work(lo: int, hi: int) -> tuple[int, int]:
        t0 = time.perf_counter_ns()
        _gi_range(lo, hi, Lt, Hs, qa, Aa, ba, z, y, claimed, iters, _FEAS_TOL, _EPS_DEP, mi, _REFINE, diag, ws, warm)
        t1 = time.perf_counter_ns()
        _check_range(lo, hi, Hs, qa, Aa, ba, z, y, tol.primal, tol.dual, tol.gap, out, passed)
        return t1 - t0, time.perf_counter_ns() - t1

    nt = _threads(threads, Bn)
    w0 = time.perf_counter_ns()
    if nt <= 1:
        if Bn:
            ns = list(work(0, Bn))
    else:
        # chunks pulled from a shared counter, so a thread the OS does not schedule (other
        # processes on the cores) delays at most its current chunk, not half the batch
        n_chunks = max(nt, min(3 * nt, Bn // 1024))
        bounds = [Bn * i // n_chunks for i in range(n_chunks + 1)]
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
        ns = [wall * sum(a for a, _ in parts) // total, wall * sum(c for _, c in parts) // total]
    res = BatchResiduals(out[:, 0], out[:, 1], out[:, 2], out[:, 3], out[:, 4], out[:, 5], out[:, 6], passed)
    status = claimed.copy()
    status[(claimed == _OPTIMAL) & ~res.passed] = _INACCURATE
    return BatchSolution(z, y, status, claimed, iters, res, ns[0] * 1e-9, ns[1] * 1e-9)


def solve_batch(qps: QPBatch, *, tol: Tolerance | None = None, validate: bool = True) -> BatchSolution:
    """:func:`solve_qp_batch` on a :class:`~ptzcbf_bench.model.qp.QPBatch` (``H`` shared)."""
    return solve_qp_batch(qps.H, qps.q, qps.A, qps.b, tol=tol, validate=validate)


# -- simulation --------------------------------------------------------------------------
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
        plus any columns the caller passed (the sweep's parameters).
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


def _check_keep(keep: Any, B: int) -> np.ndarray:
    if keep is None:
        return np.zeros(0, dtype=np.int64)
    try:
        arr = np.asarray(keep)
    except Exception:  # pragma: no cover - np.asarray accepts nearly anything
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


def _nearest_zero_input(method: Method) -> FloatArray:
    inputs = method.spec.inputs
    m = method.system.m
    if inputs.lower is not None and inputs.upper is not None:
        return np.clip(np.zeros(m), inputs.lower, inputs.upper)
    return np.zeros(m)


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
    fast: bool | None = None,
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
    fast : bool, optional
        The fused path: the method's compiled step kernels
        (:meth:`Method.step_kernels`; built in for the seed's ACC with :class:`PTZCBF`,
        no disturbance) build the QPs and take the RK4 step instead of ``build_batch``
        and ``rk4_step`` in numpy. ``None`` (default): used when it applies and reproduces the generic path
        bit for bit on the initial states (checked at three times and one RK4 step),
        else the generic path; ``True``: required; ``False``: never.
        ``meta["path"]`` says which ran.

    Returns
    -------
    BatchResult
    """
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
    kidx = _check_keep(keep, B)
    nk = kidx.size
    spec = method.spec
    slack_names = method.var_names[m:]
    ns = len(slack_names)
    ts = np.arange(K + 1, dtype=np.float64) * dt
    kT = round(spec.T / dt)
    A_u, b_u = spec.inputs.A_u, spec.inputs.b_u
    pos = b_u > 0
    A_pos = np.ascontiguousarray(A_u[pos], dtype=np.float64)
    b_pos = np.ascontiguousarray(b_u[pos], dtype=np.float64)

    # first QPs: validate the method's output once
    qps = method.build_batch(X, float(ts[0]))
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

    # the fused path (the method's compiled step kernels, e.g. the seed's ACC + PT-ZCBF): used
    # only where it reproduces the generic path bit for bit
    from ptzcbf_bench.engine.fast import kernel_mismatch

    path = "generic"
    fused: StepKernels | None = None
    if fast is not False:
        try:
            got = method.step_kernels(system, disturbance)
        except Exception as exc:  # a plugin's hook failing must not break a sweep
            got = f"{type(method).__name__}.step_kernels raised {exc!r}"
        if isinstance(got, str):
            if fast:
                raise InvalidArgument("fast", fast, f"the fused path does not apply: {got}")
            path = f"generic ({got})"
        else:
            with np.errstate(all="ignore"):
                why = kernel_mismatch(got, method, system, X, float(ts[0]), dt, per_state=False)
            if why:
                if fast:
                    raise InvalidArgument("fast", fast, f"the fused path differs from the generic one: {why}")
                path = f"generic (fused check failed: {why})"
            else:
                fused = got
                path = f"fused-{got.name}"
    if fused is not None:
        fq = np.zeros((B, nz))
        fA = np.zeros((B, nc, nz))
        fb = np.zeros((B, nc))
        fhg = np.zeros(B)
        fhs = np.zeros(B)
        fX = np.empty((B, n))
        fused.build(X, float(ts[0]), fused.mp, fused.sp, fq, fA, fb, fhg, fhs)
        qps = QPBatch(qps.H, fq, fA, fb, qps.var_names, qps.row_names)

    # running reductions
    alive = np.ones(B, dtype=bool)
    all_alive = True
    last = np.full(B, K, dtype=np.int64)
    term_msg: dict[int, str] = {}
    max_h_s = np.full(B, -np.inf)
    k_max_h_s = np.zeros(B, dtype=np.int64)
    goal_k = np.full(B, -1, dtype=np.int64)
    h_g_T = np.full(B, np.nan)
    use = np.full(B, -np.inf)
    max_abs_u = np.full(B, -np.inf)
    max_slack = np.full((B, ns), -np.inf)
    n_fail = np.zeros(B, dtype=np.int64)
    # kept trajectories
    KX = np.full((K + 1, nk, n), np.nan)
    KU = np.full((K + 1, nk, m), np.nan)
    KS = np.full((K + 1, nk, ns), np.nan)
    Khg = np.full((K + 1, nk), np.nan)
    Khs = np.full((K + 1, nk), np.nan)
    Kst = np.zeros((K + 1, nk), dtype=np.int8)
    Kcl = np.zeros((K + 1, nk), dtype=np.int8)
    Kit = np.zeros((K + 1, nk), dtype=np.int32)
    Kbt = np.zeros(K + 1)
    Kst_t = np.zeros(K + 1)

    active = np.zeros((B, nc), dtype=np.int8) if warm_start else None
    u_last = np.tile(_nearest_zero_input(method), (B, 1))
    U = u_last
    timing = {"build_s": 0.0, "solve_s": 0.0, "check_s": 0.0, "integrate_s": 0.0, "metrics_s": 0.0}
    counts = np.zeros(len(STATUS_CODES), dtype=np.int64)

    def rhs(t: float, xs: FloatArray) -> FloatArray:
        dx = system.dynamics(xs, U)
        if disturbance is not None:
            dx = dx + disturbance(t, xs)
        return dx

    wall0 = time.perf_counter()
    for k in range(K + 1):
        t = float(ts[k])
        tb0 = time.perf_counter_ns()
        if k > 0:
            if fused is not None:
                fused.build(X, t, fused.mp, fused.sp, fq, fA, fb, fhg, fhs)
            else:
                qps = method.build_batch(X, t)
        tb1 = time.perf_counter_ns()
        sol = solve_qp_batch(qps.H, qps.q, qps.A, qps.b, tol=tol, validate=k == 0, threads=threads, active=active)
        timing["build_s"] += (tb1 - tb0) * 1e-9
        timing["solve_s"] += sol.solve_time_s
        timing["check_s"] += sol.check_time_s
        tm0 = time.perf_counter_ns()
        found = sol.status == _OPTIMAL
        if all_alive and found.all():
            U = np.ascontiguousarray(sol.z[:, :m])
        else:
            if on_failure == "raise" and np.any(~found & alive):
                i = int(np.flatnonzero(~found & alive)[0])
                raise SolverFailure(
                    f"batch solver returned {STATUS_CODES[sol.status[i]]} (claimed {STATUS_CODES[sol.claimed[i]]}) "
                    f"for member {i} at step {k}, t={t:.6g}, x={X[i].tolist()}"
                )
            U = np.where(found[:, None], sol.z[:, :m], u_last)
        u_last = U
        counts += np.bincount(sol.status[alive] if not all_alive else sol.status, minlength=len(STATUS_CODES))
        if fused is not None:
            h_g, h_s = fhg, fhs
        elif metrics or nk:
            h_g = spec.goal.value(X)
            h_s = spec.safe.value(X)
        if metrics:
            _reduce_step(
                k,
                kT,
                eps,
                np.ascontiguousarray(h_g, dtype=np.float64),
                np.ascontiguousarray(h_s, dtype=np.float64),
                U,
                sol.z,
                m,
                found,
                alive,
                A_pos,
                b_pos,
                max_h_s,
                k_max_h_s,
                goal_k,
                h_g_T,
                use,
                max_abs_u,
                max_slack,
                n_fail,
            )
        if nk:
            KX[k] = X[kidx]
            KU[k] = U[kidx]
            KS[k] = sol.z[kidx, m:]
            Khg[k] = h_g[kidx]
            Khs[k] = h_s[kidx]
            Kst[k] = sol.status[kidx]
            Kcl[k] = sol.claimed[kidx]
            Kit[k] = sol.iterations[kidx]
            Kbt[k] = (tb1 - tb0) * 1e-9 / B
            Kst_t[k] = sol.solve_time_s / B
        tm1 = time.perf_counter_ns()
        timing["metrics_s"] += (tm1 - tm0) * 1e-9
        if k == K:
            break
        with np.errstate(over="ignore", invalid="ignore"):  # divergence is detected just below
            if fused is not None:
                fused.advance(X, U, dt, fused.sp, fX)
                X_next, fX = fX, X
            else:
                X_next = rk4_step(rhs, t, X, dt)
        bad = ~np.all(np.isfinite(X_next), axis=1)
        if bad.any():
            newly = bad & alive
            for j in np.flatnonzero(newly).tolist():
                last[j] = k
                term_msg[j] = f"non-finite state after step {k} (t={t:.6g})"
            alive &= ~bad
            all_alive = False
            X_next[bad] = X[bad]  # frozen: dead members keep a finite state and are masked out
        X = X_next
        timing["integrate_s"] += (time.perf_counter_ns() - tm1) * 1e-9
    wall = time.perf_counter() - wall0

    info: dict[str, Any] = dict(meta or {})
    info.update(
        {
            "dt": dt,
            "horizon": horizon,
            "steps": K,
            "B": B,
            "integrator": "rk4-zoh",
            "solver": "batch_gi",
            "path": path,
            "wall_s": wall,
            **timing,
            "status_counts": {STATUS_CODES[i].value: int(c) for i, c in enumerate(counts) if c},
        }
    )
    table: dict[str, Any] = dict(extra)
    if metrics:
        table["h_g_at_T"] = np.where(last >= kT, h_g_T, np.nan) if kT >= 0 else np.full(B, np.nan)
        table["goal_entry_time_s"] = np.where(goal_k >= 0, ts[np.maximum(goal_k, 0)], np.nan)
        table["max_h_s"] = max_h_s
        table["t_max_h_s"] = ts[k_max_h_s]
        table["input_use"] = use if A_pos.shape[0] else np.full(B, np.nan)
        table["max_abs_u"] = max_abs_u
        for j, name in enumerate(slack_names):
            table[f"max_{name}"] = max_slack[:, j]
        table["n_failures"] = n_fail
        table["n_fallbacks"] = n_fail.copy()
        table["steps"] = last
        table["terminated"] = np.array([term_msg.get(i, "") for i in range(B)], dtype=object)
    frame = pd.DataFrame(table, index=pd.RangeIndex(B, name="member"))

    kept: dict[int, Trajectory] = {}
    for j, i in enumerate(kidx.tolist()):
        rows = int(last[i]) + 1
        st = _STATUS_NAMES[Kst[:rows, j]]
        recs: dict[str, np.ndarray] = {name: KS[:rows, j, s].copy() for s, name in enumerate(slack_names)}
        recs["h_g"] = Khg[:rows, j].copy()
        recs["h_s"] = Khs[:rows, j].copy()
        recs["status"] = st
        recs["claimed"] = _STATUS_NAMES[Kcl[:rows, j]]
        recs["fallback"] = st != Status.OPTIMAL.value
        recs["solve_time_s"] = Kst_t[:rows].copy()
        recs["build_time_s"] = Kbt[:rows].copy()
        recs["iterations"] = Kit[:rows, j].astype(np.int64)
        tmeta = {**info, "member": i}
        tmeta.pop("status_counts", None)
        if i in term_msg:
            tmeta["terminated"] = term_msg[i]
        kept[i] = Trajectory(
            ts[:rows].copy(),
            KX[:rows, j].copy(),
            KU[:rows, j].copy(),
            system.state_names,
            system.input_names,
            recs,
            tmeta,
        )
    return BatchResult(frame, kept, info)


# -- scenarios ---------------------------------------------------------------------------
def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _batched_disturbance(fns: Sequence[Callable[[float, FloatArray], FloatArray]]) -> BatchDisturbance | None:
    """One ``d(t, X)`` for members whose disturbances share code and differ in numeric closure values."""
    first = fns[0]
    code = getattr(first, "__code__", None)
    if code is None or any(getattr(f, "__code__", None) is not code for f in fns):
        return None
    closure = first.__closure__ or ()
    cells = []
    for ci in range(len(closure)):
        vals = [f.__closure__[ci].cell_contents for f in fns]  # type: ignore[index]
        v0 = vals[0]
        if all(_is_number(v) for v in vals):
            arr = np.asarray(vals, dtype=np.float64)
            cells.append(types.CellType(v0 if np.all(arr == arr[0]) else arr))
        elif all(v is v0 for v in vals):
            cells.append(types.CellType(v0))
        else:
            return None
    return types.FunctionType(code, first.__globals__, first.__name__, first.__defaults__, tuple(cells))


def _combine_disturbances(dists: Sequence[Any], X0: FloatArray, t_probe: Sequence[float]) -> BatchDisturbance | None:
    """A batched disturbance from one per-member ``d_i(t, x)`` (or None) each."""
    B = len(dists)
    groups: list[tuple[np.ndarray, BatchDisturbance]] = []
    by_code: dict[Any, list[int]] = {}
    for i, d in enumerate(dists):
        if d is not None:
            by_code.setdefault(getattr(d, "__code__", id(d)), []).append(i)
    for idx_list in by_code.values():
        idx = np.asarray(idx_list, dtype=np.int64)
        fns = [dists[i] for i in idx_list]
        fn = _batched_disturbance(fns)
        if fn is not None:
            # check against the per-member functions on a few members and times
            probe = np.unique(np.linspace(0, idx.size - 1, min(idx.size, 5)).astype(np.int64))
            for tp in t_probe:
                try:
                    got = np.asarray(fn(tp, X0[idx]))
                except Exception:
                    fn = None
                    break
                if got.shape != (idx.size, X0.shape[1]) or any(
                    not np.array_equal(got[j], np.asarray(fns[j](tp, X0[idx[j]])), equal_nan=True) for j in probe
                ):
                    fn = None
                    break
        if fn is None:

            def fn(t: float, X: FloatArray, _fns: Sequence[Any] = fns) -> FloatArray:
                return np.stack([np.asarray(f(t, X[j])) for j, f in enumerate(_fns)])

        groups.append((idx, fn))
    if not groups:
        return None
    if len(groups) == 1 and groups[0][0].size == B:
        return groups[0][1]

    def combined(t: float, X: FloatArray) -> FloatArray:
        out = np.zeros(X.shape)
        for idx, fn in groups:
            out[idx] = fn(t, X[idx])
        return out

    return combined


def _same_setup(case0: Any, case: Any, method: Any) -> str:
    """Why ``case`` cannot share ``case0``'s system, spec and method (``""`` if it can)."""
    if type(case.system) is not type(case0.system) or case.system.params != case0.system.params:
        return "the system's parameters"
    s0, s1 = case0.spec, case.spec
    if (
        s0.T != s1.T
        or s0.extras != s1.extras
        or not np.array_equal(s0.inputs.A_u, s1.inputs.A_u)
        or not np.array_equal(s0.inputs.b_u, s1.inputs.b_u)
    ):
        return "the spec"
    if case.params_for(method) != case0.params_for(method):
        return "the method's parameters"
    if case.dt != case0.dt or case.horizon != case0.horizon:
        return "dt or horizon"
    return ""


@dataclass
class BatchSetup:
    """Everything :func:`simulate_batch` needs for a scenario sweep (see :func:`prepare_scenario_batch`)."""

    system: ControlAffineSystem
    method: Method
    X0: FloatArray
    dt: float
    horizon: float
    disturbance: BatchDisturbance | None
    columns: dict[str, np.ndarray]
    params: list[dict[str, Any]]
    """Full scenario parameters of each member (what :meth:`Scenario.cases` would take)."""

    def run(self, **kwargs: Any) -> BatchResult:
        """:func:`simulate_batch` on this setup (``keep``, ``goal_eps`` ... pass through)."""
        return simulate_batch(
            self.system,
            self.method,
            self.X0,
            dt=self.dt,
            horizon=self.horizon,
            disturbance=self.disturbance,
            columns=self.columns,
            **kwargs,
        )


def prepare_scenario_batch(
    scenario_name: str,
    method: str,
    overrides: Mapping[str, Any] | None = None,
    *,
    x0_sweep: Any = None,
    param_sweep: Mapping[str, Any] | None = None,
    method_params: Mapping[str, Any] | None = None,
    reg: Any = None,
) -> BatchSetup:
    """Turn a scenario sweep into one batch.

    Parameters
    ----------
    scenario_name, method : str
        Registry names.
    overrides : mapping, optional
        Scenario parameters fixed for every member (as ``--set``).
    x0_sweep : array_like, shape (B, n), optional
        Initial states of the members (the scenario's ``x0`` is replaced).
    param_sweep : mapping of str to array_like (B,), optional
        Per-member values of scenario parameters (e.g. ``{"C_delta": ...}`` or
        ``{"v_f0": ..., "D0": ...}``). Each member's case is built by the scenario's
        factory; the members must share system, spec, method parameters, ``dt`` and
        ``horizon`` (parameters that change those cannot be batched and raise
        :class:`InvalidArgument`), and may differ in ``x0`` and the disturbance.
    method_params : mapping, optional
        Method parameters over the scenario's.

    Without ``x0_sweep`` and ``param_sweep`` the scenario's own sweep is the batch.
    """
    from ptzcbf_bench.model.registry import registry

    reg = reg or registry()
    scen = reg.scenario(scenario_name)
    overrides = dict(overrides or {})
    columns: dict[str, np.ndarray] = {}
    if param_sweep:
        if not isinstance(param_sweep, Mapping):
            raise InvalidArgument("param_sweep", param_sweep, "expected a mapping of parameter name to values")
        sweep_vals: dict[str, FloatArray] = {}
        size = None
        for key, vals in param_sweep.items():
            if key not in scen.defaults:
                raise InvalidArgument(
                    "param_sweep", key, f"unknown parameter of scenario {scen.name!r}; known: {scen.parameters}"
                )
            arr = as_float_array(f"param_sweep[{key!r}]", vals, (None,))
            if size is not None and arr.shape[0] != size:
                raise ShapeError(f"param_sweep[{key!r}]", vals, f"expected {size} values like the others")
            size = arr.shape[0]
            sweep_vals[key] = arr
        if not size:
            raise ShapeError("param_sweep", param_sweep, "expected at least one member")
        base = scen.resolve({**overrides, **{k: float(v[0]) for k, v in sweep_vals.items()}})[0]
        plist = [{**base, **{k: float(v[i]) for k, v in sweep_vals.items()}} for i in range(size)]
        columns.update(sweep_vals)
    else:
        if x0_sweep is not None and scen.sweep and scen.sweep not in overrides:
            # the members are the rows of x0_sweep: the scenario's own sweep stays at its default
            plist = scen.resolve({**overrides, scen.sweep: scen.defaults[scen.sweep]})
        else:
            plist = scen.resolve(overrides)
        if scen.sweep and len(plist) > 1:
            columns[scen.sweep] = np.array([p[scen.sweep] for p in plist], dtype=np.float64)
    from ptzcbf_bench.model.scenario import Case

    cases = [
        Case(
            scenario=scen.name,
            label=f"member {i}",
            params=p,
            dt=float(p["dt"] or 0.0),
            horizon=float(p["horizon"] or 0.0),
            **scen.factory(p),
        )
        for i, p in enumerate(plist)
    ]
    case0 = cases[0]
    dt, horizon = case0.dt, case0.horizon
    for i, case in enumerate(cases[1:], start=1):
        why = _same_setup(case0, case, reg.method(method))
        if why:
            changed = sorted(k for k in plist[i] if plist[i][k] != plist[0][k])
            raise InvalidArgument(
                "param_sweep" if param_sweep else "overrides",
                changed,
                f"member {i} changes {why}; a batch shares system, spec and method "
                "(sweep x0 or disturbance parameters, or run separate batches)",
            )
    n = case0.system.n
    if x0_sweep is not None:
        X0 = as_float_array("x0_sweep", x0_sweep, (None, n))
        if len(plist) > 1 and any(not np.array_equal(c.x0, case0.x0) for c in cases):
            raise InvalidArgument("x0_sweep", "...", "the parameter sweep already varies x0; give one or the other")
        if len(plist) > 1 and X0.shape[0] != len(plist):
            raise ShapeError("x0_sweep", X0.shape, f"expected {len(plist)} rows like the parameter sweep")
        if len(plist) == 1:
            dists = [case0.disturbance] * X0.shape[0]
            plist = [dict(plist[0]) for _ in range(X0.shape[0])]
        else:
            dists = [c.disturbance for c in cases]
        for j, name in enumerate(case0.system.state_names):
            columns[f"x0_{name}"] = X0[:, j].copy()
    else:
        X0 = np.stack([np.asarray(c.x0, dtype=np.float64) for c in cases])
        dists = [c.disturbance for c in cases]
    if x0_sweep is not None and len(cases) == 1:
        d0 = dists[0]
        disturbance = None if d0 is None else _per_row(d0)
    else:
        disturbance = _combine_disturbances(dists, X0, (0.0, 0.37 * dt + 0.5, horizon))
    method_cls = reg.method(method)
    mp = {**case0.params_for(method_cls), **(method_params or {})}
    known = set(getattr(method_cls, "defaults", {}))
    mp = {k: v for k, v in mp.items() if k in known or k in (method_params or {})}
    meth = method_cls(case0.system, case0.spec, **mp)
    return BatchSetup(case0.system, meth, X0, dt, horizon, disturbance, columns, plist)


def _per_row(d: Callable[[float, FloatArray], FloatArray]) -> BatchDisturbance:
    """A disturbance shared by every member: it is already vectorized over ``(..., n)``, or looped."""

    def fn(t: float, X: FloatArray) -> FloatArray:
        try:
            out = np.asarray(d(t, X))
        except Exception:  # not vectorized: evaluate member by member
            out = np.empty(0)
        if out.shape == X.shape:
            return out
        return np.stack([np.asarray(d(t, x)) for x in X])

    return fn


def run_scenario_batch(
    scenario_name: str,
    method: str,
    overrides: Mapping[str, Any] | None = None,
    *,
    x0_sweep: Any = None,
    param_sweep: Mapping[str, Any] | None = None,
    method_params: Mapping[str, Any] | None = None,
    goal_eps: float | None = None,
    reg: Any = None,
) -> pd.DataFrame:
    """Metrics per member of a scenario sweep run as one batch (see :func:`prepare_scenario_batch`).

    Returns
    -------
    pandas.DataFrame
        One row per member: the swept values (``param_sweep`` keys, ``x0_<state>``
        for ``x0_sweep``, or the scenario's sweep parameter), then the metrics of
        :class:`BatchResult`; ``frame.attrs`` holds scenario, method, steps and
        status counts. For kept trajectories use :meth:`BatchSetup.run` with ``keep``.
    """
    setup = prepare_scenario_batch(
        scenario_name,
        method,
        overrides,
        x0_sweep=x0_sweep,
        param_sweep=param_sweep,
        method_params=method_params,
        reg=reg,
    )
    res = setup.run(goal_eps=goal_eps)
    frame = res.metrics
    frame.attrs["scenario"] = scenario_name
    frame.attrs["method"] = setup.method.describe()
    frame.attrs["steps"] = res.meta["steps"]
    frame.attrs["status_counts"] = res.meta["status_counts"]
    return frame
