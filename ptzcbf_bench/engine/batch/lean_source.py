"""The source of the lean batch loop, as text: ``run_lean`` (the compiled loop's step, only the
streamed metrics kept), ``run_chunk_lean`` (members ``lo..hi-1``, nogil, for a thread pool) and
``run_batch_lean`` (numba ``prange``).

:mod:`ptzcbf_bench.engine.batch.compiled` writes it into its own module of the kernel cache after
:func:`lean_header`, which imports ``build``, ``rk4``, ``finite``, ``safe_lg`` and ``workspace`` from
the single run's loop module (:mod:`ptzcbf_bench.engine.loop_source`), so that module, its numba
cache and the single runs stay as they are. ``run_lean`` repeats ``run``'s arithmetic step for step
(the same kernels, the same status rule and failure policies); its check ``_check_lean`` is
``engine.fast._check`` without allocations (the same decisions: ``tests/test_loop_batch.py``).
"""

from __future__ import annotations

__all__ = ["LEAN_SOURCE", "lean_header"]

LEAN_SOURCE = """

@njit(cache=True, nogil=True, inline="always")
def _pmax(a, b):
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@njit(cache=True, nogil=True, inline="always")
def _check_lean(H, q, A, b, z, y, tp, td, tg, aty):
    \"\"\"_check(H, q[0], A[0], b[0], z[0], y[0], True, tp, td, tg) on the (1, ...) buffers without
    allocating: residuals_kernel's arithmetic in its order (the same decision; tests/test_loop_batch.py).\"\"\"
    nz = z.shape[1]
    nc = b.shape[1]
    for j in range(nz):
        if not np.isfinite(z[0, j]):
            return False
    r_p_rel = 0.0
    for i in range(nc):
        bi = b[0, i]
        if not bi < np.inf:
            continue
        az = 0.0
        absaz = 0.0
        for j in range(nz):
            a = A[0, i, j]
            az += a * z[0, j]
            absaz += abs(a) * abs(z[0, j])
        v = az - bi
        if v > 0.0:
            r_p_rel = max(r_p_rel, v / (1.0 + max(abs(bi), absaz)))
    if not r_p_rel <= tp:
        return False
    by = 0.0
    neg = 0.0
    for j in range(nz):
        aty[j] = 0.0
    for i in range(nc):
        if not b[0, i] < np.inf:
            continue
        yi = y[0, i]
        if not np.isfinite(yi):
            return False
        if yi != 0.0:
            for j in range(nz):
                aty[j] += A[0, i, j] * yi
            by += b[0, i] * yi
            if -yi > neg:
                neg = -yi
    r_d = 0.0
    m_hz = 0.0
    m_q = 0.0
    m_aty = 0.0
    zhz = 0.0
    qz = 0.0
    for j in range(nz):
        hz = 0.0
        for k in range(nz):
            hz += H[j, k] * z[0, k]
        r_d = max(r_d, abs(hz + q[0, j] + aty[j]))
        m_hz = max(m_hz, abs(hz))
        m_q = max(m_q, abs(q[0, j]))
        m_aty = max(m_aty, abs(aty[j]))
        zhz += z[0, j] * hz
        qz += q[0, j] * z[0, j]
    d_scale = 1.0 + max(m_hz, max(m_q, m_aty))
    r_g = abs(zhz + qz + by)
    g_scale = 1.0 + max(abs(zhz), max(abs(qz), abs(by)))
    if r_d != r_d:
        return False
    return r_d / d_scale <= td and r_g / g_scale <= tg and neg / d_scale <= td


@njit(cache=True, nogil=True, error_model="numpy")
def run_lean(x0, ts, dt, mp, sp, pp, dp, H, Hs, Lt, opts, P, pol, box, red, A_pos, b_pos, A_all, b_all, mf, mi, xl,
             ws, wk):
    \"\"\"run's steps from x0 (no held input), keeping only the streamed metrics; (last, flag) as run.
    red = [kT, goal eps]; mf = [max h_s, h_g at kT, input use, max |u|, max input violation, max
    slack (ns), max slack of found solves (ns)] and mi = [k of max h_s, goal entry k, failures,
    status counts (5), last status, last claimed], initialised by the caller; xl: the last state.\"\"\"
    K = ts.shape[0] - 1
    n = x0.shape[0]
    m = box.shape[1]
    nz = H.shape[0]
    nc = ws.shape[1]
    ns = nz - m
    kT = int(red[0])
    eps = red[1]
    npos = A_pos.shape[0]
    q = np.zeros((1, nz))
    A = np.zeros((1, nc, nz))
    b = np.zeros((1, nc))
    hg = np.zeros(1)
    hs = np.zeros(1)
    z = np.empty((1, nz))
    y = np.empty((1, nc))
    st = np.empty(1, dtype=np.int8)
    itn = np.empty(1, dtype=np.int32)
    lg = np.empty(m)
    aty = np.empty(nz)
    xa = np.empty((1, n))
    xb = np.empty((1, n))
    u = np.zeros((1, m))
    have = False
    for i in range(n):
        xa[0, i] = x0[i]
    build(xa, ts[0], mp, sp, q, A, b, hg, hs)
    qp = (Lt, Hs, q, A, b)
    out = (z, y, st, itn)
    for k in range(K + 1):
        if pol[2] == 0:
            for j in range(nc):
                ws[0, j] = 0
        gi_range(0, 1, qp, out, ws, wk, opts)
        c = st[0]
        if c == 1 or c == 3:
            for j in range(nz):
                z[0, j] = math.nan
            passed = False
        else:
            passed = _check_lean(H, q, A, b, z, y, P[0], P[1], P[2], aty)
        stat = (0 if passed else 4) if (c == 0 or c == 4) else c
        mi[8] = stat
        mi[9] = c
        if stat == 0:
            for j in range(m):
                u[0, j] = z[0, j]
        elif pol[0] == 2:
            for i in range(n):
                xl[i] = xa[0, i]
            return k, 2
        elif pol[0] == 1:
            safe_lg(xa[0], sp, lg)
            for j in range(m):
                if pol[3] == 0:
                    u[0, j] = 0.0
                elif lg[j] > 0.0:
                    u[0, j] = box[0, j]
                elif lg[j] < 0.0:
                    u[0, j] = box[1, j]
                else:
                    u[0, j] = box[2, j]
        elif not have:
            for j in range(m):
                u[0, j] = box[2, j]
        have = True
        h = hs[0]
        if h != h:
            if mf[0] == mf[0]:
                mi[0] = k
            mf[0] = math.nan
        elif h > mf[0]:
            mf[0] = h
            mi[0] = k
        if mi[1] < 0 and hg[0] <= eps:
            mi[1] = k
        if k == kT:
            mf[1] = hg[0]
        if npos > 0:
            uu = -math.inf
            for r in range(npos):
                acc = 0.0
                for j in range(m):
                    acc += u[0, j] * A_pos[r, j]
                uu = _pmax(uu, acc / b_pos[r])
            mf[2] = _pmax(mf[2], uu)
        au = -math.inf
        for j in range(m):
            au = _pmax(au, abs(u[0, j]))
        mf[3] = _pmax(mf[3], au)
        for r in range(A_all.shape[0]):
            acc = 0.0
            for j in range(m):
                acc += u[0, j] * A_all[r, j]
            mf[4] = _pmax(mf[4], (acc - b_all[r]) / (1.0 + abs(b_all[r])))
        for j in range(ns):
            mf[5 + j] = _pmax(mf[5 + j], z[0, m + j])
            if stat == 0:
                mf[5 + ns + j] = _pmax(mf[5 + ns + j], z[0, m + j])
        if stat != 0:
            mi[2] += 1
        mi[3 + stat] += 1
        if k == K:
            break
        rk4(xa, u, dt, sp, xb, ts[k], pp, dp)
        if not finite(xb[0]):
            for i in range(n):
                xl[i] = xa[0, i]
            return k, 1
        xa, xb = xb, xa
        build(xa, ts[k + 1], mp, sp, q, A, b, hg, hs)
    for i in range(n):
        xl[i] = xa[0, i]
    return K, 0


@njit(cache=True, parallel=True, error_model="numpy")
def run_batch_lean(X0, ts, dt, mp, sp, pp, DP, H, Hs, Lt, opts, P, pol, box, red, A_pos, b_pos, A_all, b_all, MF, MI,
                   XL, last, flags):
    \"\"\"run_lean for each member X0[i] with its disturbance parameters DP[i] (prange): a fresh
    active set and workspace per member, every array it touches its own copy (see run_batch).\"\"\"
    nz = H.shape[0]
    nc = pol[4]
    for i in prange(X0.shape[0]):
        ws = np.zeros((1, nc), dtype=np.int8)
        wk = workspace(nz, nc)
        mf = MF[i].copy()
        mi = MI[i].copy()
        xl = np.empty(X0.shape[1])
        k, f = run_lean(X0[i].copy(), ts.copy(), dt, mp.copy(), sp.copy(), pp.copy(), DP[i].copy(), H.copy(),
                        Hs.copy(), Lt.copy(), opts, P.copy(), pol.copy(), box.copy(), red.copy(), A_pos.copy(),
                        b_pos.copy(), A_all.copy(), b_all.copy(), mf, mi, xl, ws, wk)
        MF[i] = mf
        MI[i] = mi
        XL[i] = xl
        last[i] = k
        flags[i] = f


@njit(cache=True, nogil=True, error_model="numpy")
def run_chunk_lean(lo, hi, X0, ts, dt, mp, sp, pp, DP, H, Hs, Lt, opts, P, pol, box, red, A_pos, b_pos, A_all, b_all,
                   MF, MI, XL, last, flags):
    \"\"\"run_lean for members lo..hi-1 (one thread of a pool; nogil): a fresh active set and
    workspace per member, every array it touches its own copy.\"\"\"
    nz = H.shape[0]
    nc = pol[4]
    ts, mp, sp, pp, H, Hs, Lt = ts.copy(), mp.copy(), sp.copy(), pp.copy(), H.copy(), Hs.copy(), Lt.copy()
    P, pol, box, red, A_pos, b_pos = P.copy(), pol.copy(), box.copy(), red.copy(), A_pos.copy(), b_pos.copy()
    A_all, b_all = A_all.copy(), b_all.copy()
    for i in range(lo, hi):
        ws = np.zeros((1, nc), dtype=np.int8)
        wk = workspace(nz, nc)
        mf = MF[i].copy()
        mi = MI[i].copy()
        xl = np.empty(X0.shape[1])
        k, f = run_lean(X0[i].copy(), ts, dt, mp, sp, pp, DP[i].copy(), H, Hs, Lt, opts, P, pol, box, red, A_pos,
                        b_pos, A_all, b_all, mf, mi, xl, ws, wk)
        MF[i] = mf
        MI[i] = mi
        XL[i] = xl
        last[i] = k
        flags[i] = f
"""
"""The lean batch: ``run_lean`` (``run``'s arithmetic, only the streamed metrics kept), ``run_chunk_lean``
(members ``lo..hi-1``) and ``run_batch_lean`` (``prange``), per-member disturbance parameters ``DP``."""


def lean_header(module: str) -> str:
    """A header importing the loop module's kernels (its numba cache stays as it is)."""
    return f"from {module} import build, finite, rk4, safe_lg, workspace\n"
