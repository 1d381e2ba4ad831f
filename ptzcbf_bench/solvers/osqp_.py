"""OSQP 1.x backend (ADMM, first order): persistent session with ``update`` + warm start.

``A z <= b`` is given to OSQP as ``-inf <= A z <= b``; an inactive row (``b = +inf``)
stays in place with ``u = +inf`` (OSQP clips it to its own ``OSQP_INFTY = 1e30``), so
the structure never changes. OSQP's ``y`` is positive at an active upper bound, which
is already the sign of ``y >= 0`` for ``A z <= b``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.solvers.base import (
    OSQP_MATCHED,
    RawResult,
    SolverBackend,
    dense_csc,
    osqp_setting_names,
    triu_csc,
    triu_data,
)

__all__ = ["OSQPBackend"]

# OSQP SolverStatus member name -> common status. Checked against osqp 1.1.3's
# ``osqp.SolverStatus``; a name missing here maps to ERROR.
_STATUS: dict[str, Status] = {
    "OSQP_SOLVED": Status.OPTIMAL,
    "OSQP_SOLVED_INACCURATE": Status.INACCURATE,  # the independent check decides
    "OSQP_PRIMAL_INFEASIBLE": Status.PRIMAL_INFEASIBLE,
    "OSQP_PRIMAL_INFEASIBLE_INACCURATE": Status.PRIMAL_INFEASIBLE,  # raw_status keeps "inaccurate"
    "OSQP_DUAL_INFEASIBLE": Status.DUAL_INFEASIBLE,
    "OSQP_DUAL_INFEASIBLE_INACCURATE": Status.DUAL_INFEASIBLE,
    "OSQP_MAX_ITER_REACHED": Status.MAX_ITER,
    "OSQP_TIME_LIMIT_REACHED": Status.TIME_LIMIT,
    "OSQP_NON_CVX": Status.ERROR,
    "OSQP_SIGINT": Status.ERROR,
    "OSQP_UNSOLVED": Status.ERROR,
}


class OSQPBackend(SolverBackend):
    """OSQP, persistent: ``setup`` once per structure, then ``update`` + ``solve``.

    Parameters
    ----------
    settings : mapping, optional
        OSQP settings by OSQP's names (``eps_abs``, ``max_iter``, ``polishing`` ...);
        unknown names raise :class:`~ptzcbf_bench.model.errors.InvalidArgument`.
    profile, warm_start, tolerance
        See :class:`~ptzcbf_bench.solvers.base.SolverBackend`. ``warm_start=True``
        warm-starts from the last checked-good ``(z, y)``; ``False`` sets OSQP's
        ``warm_starting`` off so every solve starts from zero.
    """

    name: ClassVar[str] = "osqp"
    module: ClassVar[str] = "osqp"
    distribution: ClassVar[str] = "osqp"
    exact: ClassVar[bool] = False
    profiles: ClassVar[Mapping[str, Mapping[str, Any]]] = {
        "default": {},
        "matched": OSQP_MATCHED,  # eps_abs 1e-6, eps_rel 0, polishing off: see base.OSQP_MATCHED
    }

    @classmethod
    def setting_names(cls) -> frozenset[str]:
        return osqp_setting_names()

    def _post_init(self) -> None:
        self._solver: Any = None

    def _setup(self, qp: QP) -> None:
        import osqp

        opts: dict[str, Any] = {"verbose": False, "warm_starting": self.warm_start}
        opts.update(self.settings)
        solver = osqp.OSQP()
        solver.setup(
            triu_csc(qp.H),
            qp.q.astype(np.float64),
            dense_csc(qp.A),
            np.full(qp.n_rows, -np.inf),
            qp.b.astype(np.float64),
            **opts,
        )
        self._solver = solver

    def _update(self, qp: QP) -> None:
        self._solver.update(
            q=qp.q.astype(np.float64),
            u=qp.b.astype(np.float64),
            Px=triu_data(qp.H),
            Ax=qp.A.ravel(order="F").astype(np.float64),
        )

    def _solve(self, qp: QP) -> RawResult:
        import osqp

        z0, y0 = self._last_z, self._last_y
        if self.warm_start and z0 is not None and z0.shape == (qp.n_vars,):
            if y0 is None or y0.shape != (qp.n_rows,):
                y0 = np.zeros(qp.n_rows)
            self._solver.warm_start(x=z0, y=y0)
        res = self._solver.solve(raise_error=False)
        try:
            status_name = osqp.SolverStatus(int(res.info.status_val)).name
        except ValueError:
            status_name = f"status_val={res.info.status_val}"
        claimed = _STATUS.get(status_name, Status.ERROR)
        raw = f"{res.info.status} ({status_name})"
        iters = int(res.info.iter)
        if claimed in (Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE):
            return RawResult(None, None, claimed, raw, iters)  # x holds no primal point
        z = None if res.x is None else np.array(res.x, dtype=np.float64)
        if z is not None and not np.all(np.isfinite(z)):
            z = None
        y = None if res.y is None else np.array(res.y, dtype=np.float64)
        if y is not None:
            y[~qp.active] = 0.0
        return RawResult(z, y, claimed, raw, iters)
