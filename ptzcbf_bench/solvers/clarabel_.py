"""Clarabel backend (interior point): persistent ``update`` while the active rows stay the same.

Inactive rows (``b = +inf``) are dropped before Clarabel sees the problem. Clarabel's
presolve would drop them too (it removes rows with ``b >= 1e20``), but a solver with
rows removed by presolve refuses data updates, and with presolve off an infinite (or
1e20) ``b`` ends in ``InsufficientProgress``; a finite big value (1e10) is solved but
takes 33 iterations instead of 6 on a 2-variable test, so dropping is the honest choice.
When the set of active rows changes, the solver is rebuilt (counted in ``n_rebuilds``);
otherwise ``DefaultSolver.update`` loads the new data into the existing factorisation
structure (allowed because every entry of ``P`` and ``A`` is stored explicitly and
nothing is presolved away).

Clarabel solves ``A x + s = b, s >= 0`` with duals ``z >= 0`` and
``P x + q + A' z = 0``: ``z`` is ``y`` of ``A z <= b`` as is.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.solvers.base import (
    CLARABEL_MATCHED,
    RawResult,
    SolverBackend,
    clarabel_setting_names,
    dense_csc,
    triu_csc,
    triu_data,
)

__all__ = ["ClarabelBackend"]

# str(clarabel.SolverStatus) -> common status (names from clarabel 0.11.1).
_STATUS: dict[str, Status] = {
    "Solved": Status.OPTIMAL,
    "AlmostSolved": Status.INACCURATE,  # reduced tolerances met; the check decides
    "PrimalInfeasible": Status.PRIMAL_INFEASIBLE,
    "AlmostPrimalInfeasible": Status.PRIMAL_INFEASIBLE,
    "DualInfeasible": Status.DUAL_INFEASIBLE,
    "AlmostDualInfeasible": Status.DUAL_INFEASIBLE,
    "MaxIterations": Status.MAX_ITER,
    "MaxTime": Status.TIME_LIMIT,
    "NumericalError": Status.NUMERICAL_ERROR,
    "InsufficientProgress": Status.NUMERICAL_ERROR,
    "CallbackTerminated": Status.ERROR,
    "Unsolved": Status.ERROR,
}


class ClarabelBackend(SolverBackend):
    """Clarabel on the active rows; ``update`` while the active set of rows is unchanged.

    Parameters
    ----------
    settings : mapping, optional
        ``clarabel.DefaultSettings`` fields by name (``tol_gap_abs``, ``max_iter`` ...);
        unknown names raise :class:`~ptzcbf_bench.model.errors.InvalidArgument`.
    profile, warm_start, tolerance
        See :class:`~ptzcbf_bench.solvers.base.SolverBackend`. Clarabel has no warm
        start (interior point), so ``warm_start`` has no effect.
    """

    name: ClassVar[str] = "clarabel"
    module: ClassVar[str] = "clarabel"
    distribution: ClassVar[str] = "clarabel"
    exact: ClassVar[bool] = False
    profiles: ClassVar[Mapping[str, Mapping[str, Any]]] = {
        "default": {},
        "matched": CLARABEL_MATCHED,  # gap 1e-6 absolute, tol_feas 1e-6: see base.CLARABEL_MATCHED
    }

    @classmethod
    def setting_names(cls) -> frozenset[str]:
        return clarabel_setting_names()

    def _post_init(self) -> None:
        self._solver: Any = None
        self._mask: np.ndarray | None = None
        self.n_rebuilds = 0
        """Rebuilds inside one structure because the set of active rows changed."""

    def _build(self, qp: QP) -> None:
        import clarabel

        settings = clarabel.DefaultSettings()
        settings.verbose = False
        for key, value in self.settings.items():
            setattr(settings, key, value)
        mask = qp.active
        A = qp.A[mask]
        cones = [clarabel.NonnegativeConeT(int(mask.sum()))] if mask.any() else []
        self._solver = clarabel.DefaultSolver(
            triu_csc(qp.H), qp.q.astype(np.float64), dense_csc(A), qp.b[mask].astype(np.float64), cones, settings
        )
        self._mask = mask

    def _setup(self, qp: QP) -> None:
        self._build(qp)

    def _update(self, qp: QP) -> None:
        mask = qp.active
        if self._mask is None or not np.array_equal(mask, self._mask) or not self._solver.is_data_update_allowed():
            self.n_rebuilds += 1
            self._build(qp)
            return
        self._solver.update(
            P=triu_data(qp.H),
            q=qp.q.astype(np.float64),
            A=qp.A[mask].ravel(order="F").astype(np.float64),
            b=qp.b[mask].astype(np.float64),
        )

    def _solve(self, qp: QP) -> RawResult:
        sol = self._solver.solve()
        raw = str(sol.status)
        claimed = _STATUS.get(raw, Status.ERROR)
        iters = int(sol.iterations)
        if claimed in (Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE):
            return RawResult(None, None, claimed, raw, iters)  # x, z are a certificate
        z = np.asarray(sol.x, dtype=np.float64)
        if z.shape != (qp.n_vars,) or not np.all(np.isfinite(z)):
            return RawResult(None, None, claimed, raw, iters)
        y = np.zeros(qp.n_rows)
        assert self._mask is not None
        y[self._mask] = np.asarray(sol.z, dtype=np.float64)
        return RawResult(z, y, claimed, raw, iters)
