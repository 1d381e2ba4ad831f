"""The compiled Goldfarb-Idnani (GI) dual active-set kernel of the batch engine and ``solvers.gi_``.

The method is described in :mod:`ptzcbf_bench.engine.batch`. :func:`gi_range` solves members ``lo..hi-1``
of a batch and releases the GIL, so threads may run disjoint ranges; the helpers below are its pieces (warm
start, cold start adding rows, dropping a row, the QR re-factorisation both share, the final refinement),
inlined: the same operations in the same order as in one body. It imports only numpy, numba and the model.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ptzcbf_bench.model import _numba  # noqa: F401 - numba's settings before any kernel compiles
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.solution import Status

try:  # numba is a dependency; without it the same kernels run as (slow) plain Python (njit: a no-op)
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only on installs without numba
    HAVE_NUMBA = False

    def njit(*args: Any, **kwargs: Any) -> Any:  # type: ignore[no-redef]
        return args[0] if args and callable(args[0]) else lambda fn: fn


__all__ = ["EPS_DEP", "FEAS_TOL", "HAVE_NUMBA", "REFINE", "STATUS_CODES", "gi_range", "njit", "scaling", "workspace"]

OPTIMAL, INFEASIBLE, MAX_ITER, ERROR, INACCURATE = 0, 1, 2, 3, 4
_S = Status
STATUS_CODES: tuple[Status, ...] = (_S.OPTIMAL, _S.PRIMAL_INFEASIBLE, _S.MAX_ITER, _S.ERROR, _S.INACCURATE)
"""``STATUS_CODES[code]`` is the :class:`Status` of an int8 status code of the kernel."""

# Relative size below which a violated row counts as linearly dependent on the active ones.
EPS_DEP = 1e3 * np.finfo(np.float64).eps
# Scaled violation (as in the independent check) above which a row is added.
FEAS_TOL = 1e-13
# Iterative-refinement steps on the final active set.
REFINE = 1

# The pieces of gi_range: plain calls, each compiled once, which LLVM inlines (forceinline; numba's
# inline="always" costs ~2 s more of compile); no runtime (_nrt=False: else a reference-count pair per
# array handed to a piece), no Python or C wrapper; arguments never literals (int(0), bool(0)): a literal
# compiles a piece once more. (_nrt, no_*_wrapper: numba options absent from its hints.)
_OPTS: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy", "_nrt": False}
_piece = njit(**_OPTS, no_cpython_wrapper=True, no_cfunc_wrapper=True, forceinline=True)  # type: ignore[call-overload]
_part = njit(**_OPTS)  # the entry point (called from Python and the loops)


_LT_CACHE: dict[bytes, FloatArray] = {}


def scaling(H: FloatArray) -> FloatArray:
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
    Lt: FloatArray = np.ascontiguousarray(np.swapaxes(np.linalg.solve(L, eye), 1, 2))
    if key:
        if len(_LT_CACHE) > 64:
            _LT_CACHE.clear()
        _LT_CACHE[key] = Lt
    return Lt


@_piece
def _tri(M: Any, src: Any, dst: Any, diag: bool, add: bool) -> None:  # pragma: no cover - compiled
    """``dst = M' src`` (``dst += M' src`` with ``add``) for a triangular ``M``: ``Lt[li]`` gives
    ``L^-1 src``, ``Lt[li].T`` gives ``L^-T src``; ``diag``: ``M`` is diagonal, zero products skipped."""
    nz = dst.shape[0]
    for i in range(nz):
        acc = 0.0
        for jj in range(i if diag else 0, i + 1 if diag else nz):
            acc += M[jj, i] * src[jj]
        if add:
            dst[i] += acc
        else:
            dst[i] = acc


@_piece
def _forward(k: int, R: Any, v: Any, s: Any) -> None:  # pragma: no cover - compiled
    """``s = R^-T v`` on the leading ``k`` entries (forward substitution)."""
    for jj in range(k):
        acc = v[jj]
        for ll in range(jj):
            acc -= R[ll, jj] * s[ll]
        s[jj] = acc / R[jj, jj]


@_piece
def _backward(k: int, R: Any, v: Any, r: Any) -> None:  # pragma: no cover - compiled
    """``r = R^-1 v`` on the leading ``k`` entries (back substitution)."""
    for jj in range(k - 1, -1, -1):
        acc = v[jj]
        for ll in range(jj + 1, k):
            acc -= R[jj, ll] * r[ll]
        r[jj] = acc / R[jj, jj]


@_piece
def _qr(k: int, Wi: Any, G: Any, Q: Any, R: Any, d: Any) -> None:  # pragma: no cover - compiled
    """Re-factorise ``G_W' = Q R`` for the active rows ``Wi[:k]`` (Gram-Schmidt twice per column)."""
    nz = G.shape[1]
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


@_piece
def _row_dot(j: int, G: Any, w: Any) -> tuple[float, float]:  # pragma: no cover - compiled
    """``(g_j' w, sum |g_ji w_i|)``: a row's value and the scale of its violation."""
    gw = 0.0
    ga = 0.0
    for i in range(w.shape[0]):
        t_ = G[j, i] * w[i]
        gw += t_
        ga += abs(t_)
    return gw, ga


@_piece
def _bad_data(bi: int, q: Any, A: Any, b: Any) -> bool:  # pragma: no cover - compiled
    """Non-finite ``q`` or ``A``, or ``b`` NaN / ``-inf`` (``b = +inf`` is an inactive row)."""
    nz = q.shape[1]
    bad = False
    for i in range(nz):
        if not math.isfinite(q[bi, i]):
            bad = True
    for j in range(b.shape[1]):
        if math.isnan(b[bi, j]) or b[bi, j] == -math.inf:
            bad = True
        for i in range(nz):
            if not math.isfinite(A[bi, j, i]):
                bad = True
    return bad


@_piece
def _scale_member(bi: int, li: int, qp: Any, diag: bool, wk: Any) -> None:  # pragma: no cover - compiled
    """``c = L^-1 q = Lt' q``, ``G = A Lt``, ``w = -c``, no active row."""
    Lt, _H, q, A, _b = qp
    G, _Q, _R, _Wi, inW, c, w, _yW, _v, _d, _r, _s = wk
    nz = c.shape[0]
    _tri(Lt[li], q[bi], c, diag, bool(0))
    for i in range(nz):
        w[i] = -c[i]
    for j in range(A.shape[1]):
        inW[j] = False
        for i in range(nz):
            acc = 0.0
            for jj in range(i if diag else 0, i + 1 if diag else nz):
                acc += A[bi, j, jj] * Lt[li, jj, i]
            G[j, i] = acc


@_piece
def _warm_kkt(bi: int, k: int, b: Any, wk: Any, eps_dep: float) -> bool:  # pragma: no cover - compiled
    """Factorise the guessed rows ``Wi[:k]``: independent, with multipliers ``yW >= 0``? (``v``: their step)"""
    G, Q, R, Wi, _inW, c, _w, yW, v, d, r, s = wk
    nz = c.shape[0]
    _qr(k, Wi, G, Q, R, d)
    ok = True
    for jj in range(k):
        gn = 0.0
        for i in range(nz):
            gn += G[Wi[jj], i] * G[Wi[jj], i]
        if not R[jj, jj] > eps_dep * math.sqrt(gn):
            ok = False
    if not ok:
        return False
    # s = R^-T b_W, v = Q'c + s, r = R^-1 v, yW = -r
    for jj in range(k):
        v[jj] = b[bi, Wi[jj]]
    _forward(k, R, v, s)
    for jj in range(k):
        acc = 0.0
        for i in range(nz):
            acc += Q[i, jj] * c[i]
        v[jj] = acc + s[jj]
    _backward(k, R, v, r)
    for jj in range(k):
        yW[jj] = -r[jj]
        if not yW[jj] >= 0.0:
            ok = False
    return ok


@_piece
def _warm_start(bi: int, b: Any, ws: Any, wk: Any, feas_tol: float, eps_dep: float) -> int:  # pragma: no cover
    """The previous active set ``ws[bi]`` if it satisfies the KKT conditions (independent rows,
    multipliers >= 0, every other row feasible to ``feas_tol``): its size; else 0, a cold start."""
    G, Q, _R, Wi, inW, c, w, _yW, v, _d, _r, _s = wk
    nz = c.shape[0]
    nc = b.shape[1]
    k = int(0)  # noqa: UP018, RUF046 - see _piece
    for j in range(nc):
        if ws[bi, j] != 0 and math.isfinite(b[bi, j]) and k < nz:
            Wi[k] = j
            k += 1
    if k == 0:
        return 0
    ok = _warm_kkt(bi, k, b, wk, eps_dep)
    if ok:  # w = -c + Q v on the guessed rows; every other row feasible?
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
            gw, ga = _row_dot(j, G, w)
            if gw - b[bi, j] > feas_tol * (1.0 + max(abs(b[bi, j]), ga)):
                ok = False
                break
    if ok:
        return k
    for j in range(nc):
        inW[j] = False
    for i in range(nz):
        w[i] = -c[i]
    return 0


@_piece
def _project(p: int, k: int, G: Any, Q: Any, R: Any, v: Any, d: Any, r: Any) -> float:  # pragma: no cover - compiled
    """``v = Q' g_p``, ``d = (I - Q Q') g_p`` (twice), ``r = R^-1 v``; returns ``|d|^2``."""
    nz = d.shape[0]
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
    _backward(k, R, v, r)
    dn2 = 0.0
    for i in range(nz):
        dn2 += d[i] * d[i]
    return dn2


@_piece
def _append_row(p: int, k: int, yp: float, dn2: float, wk: Any) -> int:  # pragma: no cover - compiled
    """Row ``p`` joins the active set (a new column of ``Q R``, multiplier ``yp``); the new size."""
    _G, Q, R, Wi, inW, _c, _w, yW, v, d, _r, _s = wk
    dn = math.sqrt(dn2)
    for i in range(d.shape[0]):
        Q[i, k] = d[i] / dn
    for jj in range(k):
        R[jj, k] = v[jj]
    R[k, k] = dn
    Wi[k] = p
    yW[k] = yp
    inW[p] = True
    return k + 1


@_piece
def _drop_row(drop: int, k: int, wk: Any) -> int:  # pragma: no cover - compiled
    """Active row ``Wi[drop]`` leaves (partial step); ``Q R`` re-factorised; the new size."""
    G, Q, R, Wi, inW, _c, _w, yW, _v, d, _r, _s = wk
    inW[Wi[drop]] = False
    for jj in range(drop, k - 1):
        Wi[jj] = Wi[jj + 1]
        yW[jj] = yW[jj + 1]
    k -= 1
    _qr(k, Wi, G, Q, R, d)
    return k


@_piece
def _add_row(
    bi: int, p: int, k: int, it: int, b: Any, wk: Any, eps_dep: float, max_iter: int
) -> tuple[int, int, int]:  # pragma: no cover - compiled
    """Steps until row ``p`` is active, dropping rows on partial steps: ``(status, iterations, k)``."""
    G, Q, R, _Wi, _inW, _c, w, yW, v, d, r, _s = wk
    nz = w.shape[0]
    yp = 0.0
    gn2 = 0.0
    for i in range(nz):
        gn2 += G[p, i] * G[p, i]
    while True:
        it += 1
        if it > max_iter:
            return MAX_ITER, it, k
        dn2 = _project(p, k, G, Q, R, v, d, r)
        t2 = math.inf  # the full step: row p tight
        if dn2 > eps_dep * eps_dep * gn2 and gn2 > 0.0:
            num = -b[bi, p]
            den = 0.0
            for i in range(nz):
                num += G[p, i] * w[i]
                den += G[p, i] * d[i]
            t2 = max(num, 0.0) / den
        t1 = math.inf  # the partial step: an active multiplier reaches 0
        drop = int(-1)  # noqa: UP018, RUF046 - see _piece
        for jj in range(k):
            if r[jj] > 0.0:
                ratio = yW[jj] / r[jj]
                if ratio < t1:
                    t1 = ratio
                    drop = jj
        if t1 == math.inf and t2 == math.inf:
            return INFEASIBLE, it, k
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
            return OPTIMAL, it, _append_row(p, k, yp, dn2, wk)
        k = _drop_row(drop, k, wk)


@_piece
def _cold_start(bi: int, b: Any, wk: Any, opts: Any) -> tuple[int, int, int]:  # pragma: no cover - compiled
    """From no active row, add the most violated row (violation scaled as in the independent check)
    until none is above ``feas_tol``: ``(status, iterations, k)``."""
    G, _Q, _R, _Wi, inW, _c, w, _yW, _v, _d, _r, _s = wk
    feas_tol, eps_dep, max_iter, _refine, _diag, _warm = opts
    k = int(0)  # noqa: UP018, RUF046 - see _piece
    it = int(0)  # noqa: UP018, RUF046 - see _piece
    while True:
        best = feas_tol
        p = int(-1)  # noqa: UP018, RUF046 - see _piece
        for j in range(b.shape[1]):
            if inW[j] or not math.isfinite(b[bi, j]):
                continue
            gw, ga = _row_dot(j, G, w)
            viol = gw - b[bi, j]
            if viol > 0.0:
                sc = viol / (1.0 + max(abs(b[bi, j]), ga))
                if sc > best:
                    best = sc
                    p = j
        if p < 0:
            return OPTIMAL, it, k
        st, it, k = _add_row(bi, p, k, it, b, wk, eps_dep, max_iter)
        if st != OPTIMAL:
            return st, it, k


@_piece
def _refine(bi: int, li: int, k: int, qp: Any, z: Any, diag: bool, wk: Any) -> None:  # pragma: no cover - compiled
    """One step of iterative refinement on the active set ``Wi[:k]`` with residuals of the original data.

    ``e = L^-1 r_d``, ``r_d = -(H z + q + A_W' y_W)``, ``r_p = b_W - A_W z``; with ``G_W' = Q R``,
    ``s = R^-T r_p``, ``t = Q'e``: ``dy = R^-1 (t - s)``, ``dw = e - Q (t - s)``, ``z += L^-T dw``.
    It makes each component accurate to rounding, also when rows of very different scale are
    active (the ACC's delta1 ~ 1e7 next to u at its bound).
    """
    Lt, H, q, A, b = qp
    _G, Q, R, Wi, _inW, c, w, yW, v, d, r, s = wk
    nz = q.shape[1]
    for i in range(nz):
        acc = q[bi, i]
        for jj in range(i if diag else 0, i + 1 if diag else nz):
            acc += H[li, i, jj] * z[bi, jj]
        for jj in range(k):
            acc += A[bi, Wi[jj], i] * yW[jj]
        d[i] = -acc
    _tri(Lt[li], d, c, diag, bool(0))
    for jj in range(k):
        acc = b[bi, Wi[jj]]
        for i in range(nz):
            acc -= A[bi, Wi[jj], i] * z[bi, i]
        v[jj] = acc
    _forward(k, R, v, s)
    for jj in range(k):
        acc = 0.0
        for i in range(nz):
            acc += Q[i, jj] * c[i]
        v[jj] = acc - s[jj]
    _backward(k, R, v, r)
    for i in range(nz):
        w[i] = c[i]
    for jj in range(k):
        h = v[jj]
        for i in range(nz):
            w[i] -= Q[i, jj] * h
    _tri(Lt[li].T, w, z[bi], diag, bool(1))
    for jj in range(k):
        yW[jj] = max(yW[jj] + r[jj], 0.0)


@njit(cache=True, nogil=True)
def workspace_offsets(nz: int, nc: int) -> Any:  # pragma: no cover - compiled
    """Where ``G, Q, R, c, w, yW, v, d, r, s`` start in the workspace's float block, and its end (last)."""
    n1 = nz + 1
    return np.cumsum(np.array([0, max(nc, 1) * nz, nz * n1, n1 * n1, nz, nz, n1, n1, nz, n1, n1]))


@njit(cache=True, nogil=True)
def carve_workspace(f: Any, Wi: Any, inW: Any, nz: int, nc: int) -> Any:  # pragma: no cover - compiled
    """:func:`gi_range`'s scratch as views of ``f`` (``workspace_offsets(nz, nc)[-1]`` float64), ``Wi`` (nz + 1
    int64), ``inW`` (max(nc, 1) bool): ``G = A L^-T``; ``G_W' = Q R`` on the active rows ``Wi[:k]`` (mask ``inW``);
    ``c = L^-1 q``; ``w = L' z``; ``yW`` the active multipliers; ``v``, ``d``, ``r``, ``s`` the steps' vectors."""
    n1, nc1, o = nz + 1, max(nc, 1), workspace_offsets(nz, nc)
    G, Q, R = f[o[0] : o[1]].reshape((nc1, nz)), f[o[1] : o[2]].reshape((nz, n1)), f[o[2] : o[3]].reshape((n1, n1))
    c, w, yW, v = f[o[3] : o[4]], f[o[4] : o[5]], f[o[5] : o[6]], f[o[6] : o[7]]
    d, r, s = f[o[7] : o[8]], f[o[8] : o[9]], f[o[9] : o[10]]
    return G, Q, R, Wi, inW, c, w, yW, v, d, r, s


def workspace(nz: int, nc: int) -> tuple[np.ndarray, ...]:
    """:func:`carve_workspace` on fresh zeroed arrays, for ``nz`` variables, ``nc`` rows (one per thread; reusable)."""
    f = np.zeros(workspace_offsets(nz, nc)[-1])
    return carve_workspace(f, np.zeros(nz + 1, dtype=np.int64), np.zeros(max(nc, 1), dtype=np.bool_), nz, nc)  # type: ignore[no-any-return]


@_part
def gi_range(lo: int, hi: int, qp: Any, out: Any, ws: Any, wk: Any, opts: Any) -> None:  # pragma: no cover - compiled
    """Solve members ``lo..hi-1`` (releases the GIL: threads run disjoint ranges, each with its own ``wk``).

    ``qp = (Lt, H, q, A, b)``: ``H`` (1 or B, nz, nz), ``Lt`` its :func:`scaling`, ``q`` (B, nz),
    ``A`` (B, nc, nz), ``b`` (B, nc). ``out = (z, y, status, iters)`` is written: ``z`` (B, nz) and
    ``y`` (B, nc), NaN unless optimal, ``status`` (B,) int8 codes into :data:`STATUS_CODES`,
    ``iters`` (B,). ``ws`` (B, nc) int8: the active set (read as the warm start, written for every
    optimal member). ``wk``: a :func:`workspace`. ``opts = (feas_tol, eps_dep, max_iter, refine,
    diag, warm)``: :data:`FEAS_TOL`, :data:`EPS_DEP`, iterations per member, :data:`REFINE`,
    whether ``H`` is diagonal, whether to try ``ws`` first. Compiled without numba's runtime (the
    note at ``_piece``).
    """
    Lt, _H, q, A, b = qp
    z, y, status, iters = out
    _G, _Q, _R, Wi, _inW, _c, w, yW, _v, _d, _r, _s = wk
    feas_tol, eps_dep, _max_iter, refine, diag, warm = opts
    shared = Lt.shape[0] == 1
    for bi in range(lo, hi):
        li = 0 if shared else bi
        status[bi], iters[bi] = ERROR, 0
        z[bi, :] = np.nan
        y[bi, :] = np.nan
        if _bad_data(bi, q, A, b):
            continue
        _scale_member(bi, li, qp, diag, wk)
        k = _warm_start(bi, b, ws, wk, feas_tol, eps_dep) if warm else 0
        st, it = OPTIMAL, 0
        if k == 0:  # cold start (also after a rejected warm start)
            st, it, k = _cold_start(bi, b, wk, opts)
        status[bi], iters[bi] = st, it
        if st != OPTIMAL:
            continue  # z, y stay NaN, ws[bi] unchanged
        _tri(Lt[li].T, w, z[bi], diag, bool(0))
        for _ in range(refine):
            if k == 0:
                break
            _refine(bi, li, k, qp, z, diag, wk)
        for j in range(y.shape[1]):  # multipliers (0 on inactive rows), the active set for the next warm start
            y[bi, j] = 0.0
            ws[bi, j] = 0
        for jj in range(k):
            y[bi, Wi[jj]] = yW[jj]
            ws[bi, Wi[jj]] = 1
