"""Backends of the benchmark: the ``qpsolvers`` tier as a backend, and one backend per configuration."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.bench.configs import BenchConfig
from ptzcbf_bench.bench.scaling import ScaledBackend, Scaling, scaling_preset
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP, Tolerance
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.model.solver import RawResult, SolverBackend

__all__ = ["QpsolversBackend", "make_backend"]

_QPSOLVERS_MATCHED: dict[str, dict[str, Any]] = {
    "osqp": {"eps_abs": 1e-6, "eps_rel": 0.0},
    "clarabel": {"tol_gap_abs": 1e-6, "tol_gap_rel": 0.0, "tol_feas": 1e-6},
    "proxqp": {
        "eps_abs": 1e-6,
        "eps_rel": 0.0,
        "check_duality_gap": True,
        "eps_duality_gap_abs": 1e-6,
        "eps_duality_gap_rel": 0.0,
    },
    "daqp": {"primal_tol": 1e-6},
    "quadprog": {},
}
_QPSOLVERS_SPARSE = frozenset({"osqp", "clarabel"})
_QPSOLVERS_DIST = {"proxqp": "proxsuite", "highs": "highspy"}


def _qpsolvers_claim(solver: str, sol: Any) -> tuple[Status, str, int]:
    """The solver's own status from a qpsolvers Solution's ``extras`` (else from ``found``)."""
    info = sol.extras.get("info")
    try:
        if solver == "osqp" and info is not None:
            import osqp

            from ptzcbf_bench.solvers.osqp_ import _STATUS as OSQP_STATUS

            name = osqp.SolverStatus(int(info.status_val)).name
            return OSQP_STATUS.get(name, Status.ERROR), name, int(info.iter)
        if solver == "clarabel" and "status" in sol.extras:
            from ptzcbf_bench.solvers.clarabel_ import _STATUS as CLARABEL_STATUS

            raw = str(sol.extras["status"])
            return CLARABEL_STATUS.get(raw, Status.ERROR), raw, -1
        if solver == "proxqp" and info is not None:
            from ptzcbf_bench.solvers.proxsuite_ import _STATUS as PROXQP_STATUS

            raw = str(getattr(info.status, "name", info.status))
            return PROXQP_STATUS.get(raw, Status.ERROR), raw, int(info.iter)
        if solver == "quadprog" and "iterations" in sol.extras:
            iters = int(np.asarray(sol.extras["iterations"]).reshape(-1)[0])
            return (Status.OPTIMAL if sol.found else Status.ERROR), f"found={sol.found}", iters
    except (AttributeError, TypeError, ValueError):
        pass  # an unexpected extras layout: fall back on ``found``
    return (Status.OPTIMAL if sol.found else Status.ERROR), f"found={sol.found}", -1


class QpsolversBackend(SolverBackend):
    """``qpsolvers.solve_problem`` per call (tier c): it builds the solver on every call.

    Parameters
    ----------
    settings : mapping
        ``solver``: the qpsolvers name (``"proxqp"``); every other key is passed to
        ``solve_problem`` (the solver's own setting names).
    profile : {"default", "matched"}
        ``matched`` uses the same settings as the native backend's matched profile.

    Inactive rows (``b = +inf``) are dropped; ``build_us`` is building the
    ``qpsolvers.Problem`` (CSC matrices for OSQP and Clarabel, dense otherwise);
    ``solve_us`` is the ``solve_problem`` call.
    """

    name: ClassVar[str] = "qpsolvers"
    module: ClassVar[str] = "qpsolvers"
    distribution: ClassVar[str] = "qpsolvers"

    def _post_init(self) -> None:
        opts = dict(self.settings)
        solver = str(opts.pop("solver", ""))
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise InvalidArgument(
                "solver", solver, f"not a qpsolvers solver installed here; available: {qpsolvers.available_solvers}"
            )
        merged = dict(_QPSOLVERS_MATCHED.get(solver, {})) if self.profile == "matched" else {}
        merged.update(opts)
        self.solver_name = solver
        self.options = merged
        self.settings = {"solver": solver, **merged}
        import importlib.metadata

        try:
            inner_version = importlib.metadata.version(_QPSOLVERS_DIST.get(solver, solver))
        except importlib.metadata.PackageNotFoundError:
            inner_version = "?"
        self.version = f"{self.version} ({solver} {inner_version})"
        self._problem: Any = None
        self._mask: np.ndarray | None = None

    def _setup(self, qp: QP) -> None:
        import scipy.sparse as sp
        from qpsolvers import Problem

        mask = qp.active
        P: Any = qp.H
        G: Any = qp.A[mask] if mask.any() else None
        h = qp.b[mask] if mask.any() else None
        if self.solver_name in _QPSOLVERS_SPARSE:
            P = sp.csc_matrix(P)
            G = None if G is None else sp.csc_matrix(G)
        self._problem = Problem(P, qp.q, G, h)
        self._mask = mask

    def _solve(self, qp: QP) -> RawResult:
        from qpsolvers import solve_problem

        sol = solve_problem(self._problem, solver=self.solver_name, **self.options)
        claimed, raw, iters = _qpsolvers_claim(self.solver_name, sol)
        if claimed in (Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE) or sol.x is None:
            return RawResult(None, None, claimed, raw, iters)
        assert self._mask is not None
        y: FloatArray | None = None
        if sol.z is not None or not self._mask.any():
            y = np.zeros(qp.n_rows)
            if self._mask.any():
                y[self._mask] = np.asarray(sol.z, dtype=np.float64)
        return RawResult(np.asarray(sol.x, dtype=np.float64), y, claimed, raw, iters)


def make_backend(cfg: BenchConfig, reg: Registry | None = None, tolerance: Tolerance | None = None) -> SolverBackend:
    """A fresh backend for ``cfg`` (wrapped in :class:`ScaledBackend` unless ``scaling="none"``)."""
    reg = reg or registry()
    ws = cfg.warm_start != "off"
    backend: SolverBackend
    if cfg.tier == "qpsolvers":
        backend = QpsolversBackend({"solver": cfg.inner}, profile=cfg.settings, tolerance=tolerance)
    else:
        settings = {"inner": cfg.inner} if cfg.tier == "cvxpy" else None
        backend = reg.solver(cfg.solver)(settings, profile=cfg.settings, warm_start=ws, tolerance=tolerance)
    scaling: Scaling = scaling_preset(cfg.scaling, "--scaling")
    return backend if scaling.identity else ScaledBackend(backend, scaling)
