"""quadprog backend (Goldfarb-Idnani dual active set, dense): exact, cold every call.

``quadprog.solve_qp(G, a, C, b)`` solves ``min 1/2 x'Gx - a'x  s.t.  C'x >= b``, so
``G = H``, ``a = -q``, ``C = -A[active]'``, ``b = -b[active]``. Inactive rows are dropped;
its multipliers (``>= 0``) of the kept rows are scattered back into a full-length ``y``
with zeros on the inactive rows. quadprog has no persistent session and no settings.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.solvers.base import RawResult, SolverBackend

__all__ = ["QuadprogBackend"]


_solve_qp: Any = None  # quadprog.solve_qp, imported on first use


class QuadprogBackend(SolverBackend):
    """quadprog's ``solve_qp`` on the active rows, a fresh solve every call.

    Parameters
    ----------
    settings : mapping, optional
        Must be empty: quadprog has no settings.
    profile, warm_start, tolerance
        See :class:`~ptzcbf_bench.solvers.base.SolverBackend`; ``warm_start`` has no
        effect (quadprog always starts from the unconstrained minimiser).
    """

    name: ClassVar[str] = "quadprog"
    module: ClassVar[str] = "quadprog"
    distribution: ClassVar[str] = "quadprog"
    exact: ClassVar[bool] = True
    profiles: ClassVar[Mapping[str, Mapping[str, Any]]] = {"default": {}, "matched": {}}
    known_settings: ClassVar[frozenset[str] | None] = frozenset()

    def _setup(self, qp: QP) -> None:
        self._G = np.array(qp.H, dtype=np.float64)  # a copy: quadprog factorises G in place
        self._a = -np.asarray(qp.q, dtype=np.float64)
        if math.inf not in qp.b.tolist():  # every row active: the per-step common case
            self._mask = None
            self._C = -np.asarray(qp.A, dtype=np.float64).T
            self._b = -np.asarray(qp.b, dtype=np.float64)
            return
        mask = qp.active
        self._mask = mask
        if mask.any():
            self._C = -np.asarray(qp.A[mask], dtype=np.float64).T.copy()
            self._b = -np.asarray(qp.b[mask], dtype=np.float64)
        else:
            # quadprog indexes out of bounds with zero constraints: one trivial row 0'x >= -1.
            self._C = np.zeros((qp.n_vars, 1))
            self._b = np.array([-1.0])

    def _solve(self, qp: QP) -> RawResult:
        global _solve_qp
        if _solve_qp is None:
            from quadprog import solve_qp

            _solve_qp = solve_qp
        try:
            x, _f, _xu, iters, lagr, _iact = _solve_qp(self._G, self._a, self._C, self._b, 0)
        except ValueError as exc:
            msg = str(exc)
            if "inconsistent" in msg:
                return RawResult(None, None, Status.PRIMAL_INFEASIBLE, msg)
            return RawResult(None, None, Status.ERROR, msg)
        z = np.asarray(x, dtype=np.float64)
        if not math.isfinite(sum(z.tolist())):
            return RawResult(None, None, Status.ERROR, "non-finite x", int(iters[0]))
        if self._mask is None:
            y = np.asarray(lagr, dtype=np.float64)
        else:
            y = np.zeros(qp.n_rows)
            if self._mask.any():
                y[self._mask] = np.asarray(lagr, dtype=np.float64)
        return RawResult(z, y, Status.OPTIMAL, "solved", int(iters[0]))
