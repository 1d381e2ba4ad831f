"""The batch path's exact solver on one QP: ptzcbf_bench's own Goldfarb-Idnani kernel (numba).

The batched solver of :mod:`ptzcbf_bench.engine.batch` (dual active set on the Cholesky-scaled
problem: :mod:`ptzcbf_bench.solvers._gi_kernel`) run on a batch of one. It is the per-trajectory
reference of the batch path: a closed loop through this backend does, per step, the arithmetic the
batch path does for that member (the same compiled kernel on the same data, the
active set carried over between steps as the batch path carries it), so the two agree
bit for bit where the data agree. Against another exact solver (quadprog, DAQP) they
agree per QP to rounding, and a closed loop can amplify that rounding (see
``benchmarks/perf_batch.py``).
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.solvers.base import RawResult, SolverBackend

__all__ = ["GIBackend"]


class GIBackend(SolverBackend):
    """Goldfarb-Idnani dual active set compiled with numba (the batch path's kernel).

    Parameters
    ----------
    settings : mapping, optional
        ``max_iter``: active-set iterations per solve (default ``10 (nz + nc) + 20``,
        as in :func:`~ptzcbf_bench.engine.batch.solve_qp_batch`).
    profile, warm_start, tolerance
        See :class:`~ptzcbf_bench.solvers.base.SolverBackend`. ``warm_start=True``
        starts from the previous solve's active set (accepted only where it satisfies
        the KKT conditions, as the batch path does); the answer is exact either way.
    """

    name: ClassVar[str] = "gi"
    module: ClassVar[str] = "numba"
    distribution: ClassVar[str] = "numba"
    exact: ClassVar[bool] = True
    loop_kernel: ClassVar[str] = "gi"
    profiles: ClassVar[Mapping[str, Mapping[str, Any]]] = {"default": {}, "matched": {}}
    known_settings: ClassVar[frozenset[str] | None] = frozenset({"max_iter"})

    def _post_init(self) -> None:
        mi = self.settings.get("max_iter")
        if mi is not None and (not isinstance(mi, numbers.Integral) or isinstance(mi, bool) or mi < 1):
            raise InvalidArgument("settings", dict(self.settings), "max_iter must be an integer >= 1")
        self._H_bytes = b""

    def _setup(self, qp: QP) -> None:
        from ptzcbf_bench.solvers._gi_kernel import scaling, workspace  # numba loads on first use, not on import

        nz, nc = qp.n_vars, qp.n_rows
        H = np.ascontiguousarray(qp.H, dtype=np.float64)
        self._Lt = scaling(H)  # raises InvalidArgument unless H is symmetric positive definite
        self._Hs = H[None].copy()
        self._diag = bool(np.all(H[~np.eye(nz, dtype=bool)] == 0.0))
        self._H_bytes = H.tobytes()
        mi = self.settings.get("max_iter")
        self._max_iter = int(mi) if mi is not None else 10 * (nz + nc) + 20
        self._ws = np.zeros((1, nc), dtype=np.int8)
        self._status = np.empty(1, dtype=np.int8)
        self._iters = np.empty(1, dtype=np.int32)
        self._wk = workspace(nz, nc)

    def _update(self, qp: QP) -> None:
        if qp.H.tobytes() != self._H_bytes:
            ws = self._ws
            self._setup(qp)
            self._ws = ws

    def _solve(self, qp: QP) -> RawResult:
        from ptzcbf_bench.solvers._gi_kernel import EPS_DEP, FEAS_TOL, REFINE, STATUS_CODES, gi_range

        nz, nc = qp.n_vars, qp.n_rows
        q = np.ascontiguousarray(qp.q, dtype=np.float64).reshape(1, nz)
        A = np.ascontiguousarray(qp.A, dtype=np.float64).reshape(1, nc, nz)
        b = np.ascontiguousarray(qp.b, dtype=np.float64).reshape(1, nc)
        z = np.empty((1, nz))
        y = np.empty((1, nc))
        if not self.warm_start:
            self._ws[:] = 0
        data = (self._Lt, self._Hs, q, A, b)
        opts = (FEAS_TOL, EPS_DEP, self._max_iter, REFINE, self._diag, bool(self.warm_start))
        gi_range(0, 1, data, (z, y, self._status, self._iters), self._ws, self._wk, opts)
        claimed = STATUS_CODES[int(self._status[0])]
        iters = int(self._iters[0])
        if claimed is Status.PRIMAL_INFEASIBLE or claimed is Status.ERROR:
            return RawResult(None, None, claimed, claimed.value, iters)
        return RawResult(z[0], y[0], claimed, claimed.value, iters)
