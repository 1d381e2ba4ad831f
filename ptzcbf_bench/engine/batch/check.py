"""The batch path's independent check: :func:`ptzcbf_bench.model.qp.residuals` for ``B`` QPs at once.

:func:`batch_residuals` is the vectorized numpy reference; :func:`check_range` the compiled
pass the solver runs on every answer (threads run disjoint member ranges).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.qp import Tolerance
from ptzcbf_bench.solvers._gi_kernel import njit

__all__ = ["BatchResiduals", "batch_residuals", "check_range"]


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


# -- the compiled check --------------------------------------------------------------------
# A deliberate copy of ptzcbf_bench.model._kernels.residuals_kernel (the same definitions, the
# same numbers on every answer of the solver) without its two allocations per call: called per
# member it costs ~9x this pass (~590 vs ~65 ns per member at nz = 3, nc = 6), more than the
# solve. tests/test_batch.py::test_batch_residuals_equal_qp_residuals holds the three equal
# (qp.residuals, which runs residuals_kernel; batch_residuals; and this pass inside
# solve_qp_batch). Compiled without numba's runtime like the solver kernel (see
# ptzcbf_bench.solvers._gi_kernel): it allocates nothing.
_piece = njit(inline="always", cache=True, nogil=True)


@_piece
def _primal(bi: int, A: Any, b: Any, z: Any, y: Any) -> tuple[float, float, bool]:  # pragma: no cover - compiled
    """``(r_p, r_p_rel, multipliers finite on the active rows)`` of member ``bi``."""
    nz = z.shape[1]
    r_p = 0.0
    r_p_rel = 0.0
    y_ok = True
    for j in range(b.shape[1]):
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
    return r_p, r_p_rel, y_ok


@_piece
def _dual_gap(
    bi: int, Hm: Any, q: Any, A: Any, b: Any, z: Any, y: Any, out: Any
) -> float:  # pragma: no cover - compiled
    """Writes ``out[bi, 2:7]`` (dual, dual_rel, gap, gap_rel, dual_sign); returns dual_sign / its scale."""
    nz = q.shape[1]
    nc = b.shape[1]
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
    return neg / d_scale


# _nrt: numba's option "nrt" (TargetOptions), underscored and absent from its type hints
@njit(cache=True, nogil=True, _nrt=False)  # type: ignore[call-overload]
def check_range(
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
        r_p, r_p_rel, y_ok = _primal(bi, A, b, z, y)
        out[bi, 0] = r_p
        out[bi, 1] = r_p_rel
        if not y_ok:
            for c in range(2, 7):
                out[bi, c] = np.nan
            passed[bi] = False
            continue
        neg_rel = _dual_gap(bi, Hm, q, A, b, z, y, out)
        passed[bi] = r_p_rel <= tp and out[bi, 3] <= td and out[bi, 5] <= tg and neg_rel <= td
