"""The batch path's independent check: :func:`ptzcbf_bench.model.qp.residuals` for ``B`` QPs at once.

:func:`batch_residuals` is the vectorized numpy reference; :func:`check_range` the compiled
pass the solver runs on every answer (threads run disjoint member ranges).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from ptzcbf_bench.model._kernels import passes
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.qp import Tolerance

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
@njit(cache=True, nogil=True)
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
    """:func:`~ptzcbf_bench.model._kernels.passes` (the one check of every engine) on members
    ``lo..hi-1``; ``out`` (B, 7) gets the first seven residuals (see :class:`BatchResiduals`)."""
    shared = H.shape[0] == 1
    o8 = np.empty(8)
    aty = np.empty(q.shape[1])
    for bi in range(lo, hi):
        Hm = H[0] if shared else H[bi]
        passed[bi] = passes(Hm, q[bi], A[bi], b[bi], z[bi], y[bi], True, tp, td, tg, o8, aty)
        for c in range(7):
            out[bi, c] = o8[c]
