"""The batch path's independent check: :func:`ptzcbf_bench.model.qp.residuals` for ``B`` QPs at once.

:func:`check_range` is the compiled pass (:func:`~ptzcbf_bench.model._kernels.passes`, the one
check of every engine) the solver runs on every answer (threads run disjoint member ranges);
:func:`batch_residuals` runs it on given answers.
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
    """:func:`ptzcbf_bench.model.qp.residuals` for ``B`` QPs at once (the same compiled pass, :func:`check_range`).

    Parameters
    ----------
    H : ndarray, shape (nz, nz) or (B, nz, nz)
    q : (B, nz); A : (B, nc, nz); b : (B, nc) (``+inf``: inactive row)
    z : (B, nz); y : (B, nc) or None
    """
    tol = tol or Tolerance()
    f8 = np.float64
    z = np.ascontiguousarray(z, dtype=f8)
    B = z.shape[0]
    Hs = np.ascontiguousarray(H[None] if np.ndim(H) == 2 else H, dtype=f8)
    b = np.ascontiguousarray(b, dtype=f8)
    yy = np.zeros_like(b) if y is None else np.ascontiguousarray(y, dtype=f8)
    out = np.empty((B, 7))
    passed = np.empty(B, dtype=np.bool_)
    q, A = np.ascontiguousarray(q, dtype=f8), np.ascontiguousarray(A, dtype=f8)
    check_range(0, B, Hs, q, A, b, z, yy, tol.primal, tol.dual, tol.gap, out, passed, y is not None)
    return BatchResiduals(out[:, 0], out[:, 1], out[:, 2], out[:, 3], out[:, 4], out[:, 5], out[:, 6], passed)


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
    use_y: bool = True,
) -> None:  # pragma: no cover - compiled
    """:func:`~ptzcbf_bench.model._kernels.passes` (the one check of every engine) on members
    ``lo..hi-1``; ``out`` (B, 7) gets the first seven residuals (see :class:`BatchResiduals`);
    ``use_y`` False: the multipliers are not checked (their residuals NaN)."""
    shared = H.shape[0] == 1
    o8 = np.empty(8)
    aty = np.empty(q.shape[1])
    for bi in range(lo, hi):
        Hm = H[0] if shared else H[bi]
        passed[bi] = passes(Hm, q[bi], A[bi], b[bi], z[bi], y[bi], use_y, tp, td, tg, o8, aty)
        for c in range(7):
            out[bi, c] = o8[c]
