"""ProxQP backend (proxsuite, dense, augmented Lagrangian): persistent ``update`` + warm start.

``A z <= b`` is given as ``-BIG <= A z <= min(b, BIG)`` with ``BIG = 1e20``: ProxQP has no
documented infinity convention (``np.inf`` happened to work in proxsuite 0.8.0, but a
finite bound keeps its residual and preconditioner arithmetic free of inf), so an
inactive row keeps its place with ``u = 1e20`` and the structure never changes.
ProxQP's ``z`` is positive at an active upper bound (``H x + g + C' z = 0``), the sign of
``y >= 0`` for ``A z <= b``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.solvers.base import BIG, RawResult, SolverBackend

__all__ = ["ProxsuiteBackend"]

# QPSolverOutput member name -> common status (proxsuite 0.8.0).
_STATUS: dict[str, Status] = {
    "PROXQP_SOLVED": Status.OPTIMAL,
    "PROXQP_MAX_ITER_REACHED": Status.MAX_ITER,
    "PROXQP_PRIMAL_INFEASIBLE": Status.PRIMAL_INFEASIBLE,
    # With primal_infeasibility_solving on, an infeasible QP returns the closest
    # feasible point of the relaxed problem: the QP itself is still infeasible.
    "PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE": Status.PRIMAL_INFEASIBLE,
    "PROXQP_DUAL_INFEASIBLE": Status.DUAL_INFEASIBLE,
    "PROXQP_NOT_RUN": Status.ERROR,
}


def proxqp_settings_template() -> Any:
    """A fresh ``proxsuite.proxqp.Settings`` object (the shipped defaults)."""
    from proxsuite import proxqp

    return proxqp.dense.QP(1, 0, 0).settings


def _setting_names(template: Any) -> frozenset[str]:
    return frozenset(k for k in dir(template) if not k.startswith("_"))


class ProxsuiteBackend(SolverBackend):
    """ProxQP dense, persistent: ``init`` once per structure, then ``update`` + ``solve``.

    Parameters
    ----------
    settings : mapping, optional
        Attributes of ``proxsuite.proxqp.Settings`` by name (``eps_abs``,
        ``check_duality_gap``, ``max_iter`` ...). Enum-valued settings accept the
        member name as a string (``initial_guess="NO_INITIAL_GUESS"``). Unknown names
        raise :class:`~ptzcbf_bench.model.errors.InvalidArgument`.
    profile, warm_start, tolerance
        See :class:`~ptzcbf_bench.solvers.base.SolverBackend`. ``warm_start=True`` sets
        ``initial_guess = WARM_START_WITH_PREVIOUS_RESULT`` (unless ``settings`` names
        another ``initial_guess``): ProxQP restarts from its own previous iterate.
    """

    name: ClassVar[str] = "proxsuite"
    module: ClassVar[str] = "proxsuite"
    distribution: ClassVar[str] = "proxsuite"
    exact: ClassVar[bool] = False
    profiles: ClassVar[Mapping[str, Mapping[str, Any]]] = {
        "default": {},
        # The shipped check_duality_gap=False lets ProxQP report SOLVED with a wrong x
        # (benchmarks/README.md); matched turns the gap test on, with an absolute 1e-6 gap.
        "matched": {
            "eps_abs": 1e-6,
            "eps_rel": 0.0,
            "check_duality_gap": True,
            "eps_duality_gap_abs": 1e-6,
            "eps_duality_gap_rel": 0.0,
        },
    }

    @classmethod
    def setting_names(cls) -> frozenset[str]:
        return _setting_names(proxqp_settings_template())

    def _post_init(self) -> None:
        # Resolve enum names now so a bad value fails here, not at the first solve.
        template = proxqp_settings_template()
        self._resolved: dict[str, Any] = {}
        for key, value in self.settings.items():
            current = getattr(template, key)
            members = getattr(type(current), "__members__", None)
            if isinstance(value, str) and members is not None:
                if value not in members:
                    raise InvalidArgument(f"settings[{key!r}]", value, f"expected one of {sorted(members)}")
                value = members[value]
            self._resolved[key] = value
        self._qp: Any = None

    def _apply_settings(self, settings: Any) -> None:
        from proxsuite import proxqp

        settings.verbose = False
        if self.warm_start:
            settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        for key, value in self._resolved.items():
            setattr(settings, key, value)

    def _setup(self, qp: QP) -> None:
        from proxsuite import proxqp

        n, m = qp.n_vars, qp.n_rows
        solver = proxqp.dense.QP(n, 0, m)
        self._apply_settings(solver.settings)
        if m:
            solver.init(
                qp.H, qp.q, None, None, qp.A, np.full(m, -BIG), np.minimum(qp.b, BIG), compute_preconditioner=True
            )
        else:
            solver.init(qp.H, qp.q, None, None, None, None, None)
        self._qp = solver

    def _update(self, qp: QP) -> None:
        solver = self._qp
        upd = bool(solver.settings.update_preconditioner)
        if qp.n_rows:
            solver.update(H=qp.H, g=qp.q, C=qp.A, u=np.minimum(qp.b, BIG), update_preconditioner=upd)
        else:
            solver.update(H=qp.H, g=qp.q, update_preconditioner=upd)

    def _solve(self, qp: QP) -> RawResult:
        solver = self._qp
        solver.solve()
        res = solver.results
        status = res.info.status
        raw = str(getattr(status, "name", status))
        claimed = _STATUS.get(raw, Status.ERROR)
        iters = int(res.info.iter)
        if claimed in (Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE):
            return RawResult(None, None, claimed, raw, iters)
        z = np.array(res.x, dtype=np.float64)
        if z.shape != (qp.n_vars,) or not np.all(np.isfinite(z)):
            return RawResult(None, None, claimed, raw, iters)
        y = np.array(res.z, dtype=np.float64) if qp.n_rows else np.zeros(0)
        y[~qp.active] = 0.0
        return RawResult(z, y, claimed, raw, iters)
