"""Compiled kernels for the per-step hot path (numba, compiled on first use, cached on disk)."""

from __future__ import annotations

import numpy as np
from numba import njit

from ptzcbf_bench.model import _numba  # noqa: F401 - numba's settings before any kernel compiles

__all__ = ["passes", "residuals_kernel"]


@njit(cache=True, nogil=True, fastmath=False, inline="always")
def residuals_kernel(H, q, A, b, z, y, use_y, out, aty):  # type: ignore[no-untyped-def]  # noqa: C901 - one compiled pass over the rows, on purpose
    """The definitions of :func:`ptzcbf_bench.model.qp.residuals` in one pass.

    Writes and returns ``out`` (8,): primal, primal_rel, dual, dual_rel, gap, gap_rel, dual_sign,
    dual_sign_rel; ``out[0] = NaN`` flags a non-finite ``z``, ``out[2] = NaN`` with ``use_y`` a
    non-finite multiplier on an active row. ``aty`` (nz,) is scratch. It allocates nothing, so
    every engine (the Python check, the compiled loop, the batch solver) runs this one pass.
    """
    nz = z.shape[0]
    nc = b.shape[0]
    for j in range(8):
        out[j] = np.nan
    for j in range(nz):
        if not np.isfinite(z[j]):
            return out
    r_p = 0.0
    r_p_rel = 0.0
    for i in range(nc):
        bi = b[i]
        if not bi < np.inf:
            continue
        az = 0.0
        absaz = 0.0
        for j in range(nz):
            a = A[i, j]
            az += a * z[j]
            absaz += abs(a) * abs(z[j])
        v = az - bi
        if v > 0.0:
            r_p = max(r_p, v)
            r_p_rel = max(r_p_rel, v / (1.0 + max(abs(bi), absaz)))
    out[0] = r_p
    out[1] = r_p_rel
    if not use_y:
        return out
    by = 0.0
    neg = 0.0
    for j in range(nz):
        aty[j] = 0.0
    for i in range(nc):
        if not b[i] < np.inf:
            continue
        yi = y[i]
        if not np.isfinite(yi):
            return out
        if yi != 0.0:
            for j in range(nz):
                aty[j] += A[i, j] * yi
            by += b[i] * yi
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
            hz += H[j, k] * z[k]
        r_d = max(r_d, abs(hz + q[j] + aty[j]))
        m_hz = max(m_hz, abs(hz))
        m_q = max(m_q, abs(q[j]))
        m_aty = max(m_aty, abs(aty[j]))
        zhz += z[j] * hz
        qz += q[j] * z[j]
    d_scale = 1.0 + max(m_hz, max(m_q, m_aty))
    r_g = abs(zhz + qz + by)
    g_scale = 1.0 + max(abs(zhz), max(abs(qz), abs(by)))
    out[2] = r_d
    out[3] = r_d / d_scale
    out[4] = r_g
    out[5] = r_g / g_scale
    out[6] = neg
    out[7] = neg / d_scale
    return out


@njit(cache=True, nogil=True, inline="always")
def passes(H, q, A, b, z, y, use_y, tp, td, tg, out, aty):  # type: ignore[no-untyped-def]
    """``residuals(qp, z, y, tol).passed`` from :func:`residuals_kernel` (the same decisions)."""
    residuals_kernel(H, q, A, b, z, y, use_y, out, aty)
    if out[0] != out[0]:  # non-finite z
        return False
    ok = out[1] <= tp
    if not use_y:
        return ok
    if out[2] != out[2]:  # non-finite multiplier on an active row
        return False
    return ok and out[3] <= td and out[5] <= tg and out[7] <= td
