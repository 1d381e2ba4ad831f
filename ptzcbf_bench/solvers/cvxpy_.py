"""cvxpy backend: one DPP problem per structure, re-solved with new parameter values.

The problem is ``min 1/2 ||L z||^2 + q'z  s.t.  A z <= b`` with ``L = chol(H)'``, ``q``,
``A``, ``b`` all :class:`cvxpy.Parameter` s, so ``H`` may change between steps without
recompiling. An inactive row (``b = +inf``) becomes ``0'z <= 1``: always satisfied,
with slack 1 (``0'z <= 0`` would pin an interior point solver's slack to 0), and its
reported multiplier is set to 0. cvxpy's duals of ``A z <= b`` are ``>= 0``.

cvxpy changes some inner solvers' defaults (OSQP eps 1e-5 and polishing on, ProxQP
eps_abs 1e-8, DAQP eps_prox 0 or 1e-5), so "default" here is *cvxpy's* default.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.metadata
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.solvers.base import (
    CLARABEL_MATCHED,
    OSQP_MATCHED,
    Availability,
    RawResult,
    SolverBackend,
    clarabel_setting_names,
    osqp_setting_names,
)

__all__ = ["CvxpyBackend"]

_STATUS: dict[str, Status] = {
    "optimal": Status.OPTIMAL,
    "optimal_inaccurate": Status.INACCURATE,  # the check decides
    "infeasible": Status.PRIMAL_INFEASIBLE,
    "infeasible_inaccurate": Status.PRIMAL_INFEASIBLE,
    "unbounded": Status.DUAL_INFEASIBLE,
    "unbounded_inaccurate": Status.DUAL_INFEASIBLE,
    # A strictly convex QP is never unbounded, so "infeasible or unbounded" is infeasible.
    "infeasible_or_unbounded": Status.PRIMAL_INFEASIBLE,
    "user_limit": Status.MAX_ITER,  # cvxpy's iteration *or* time limit (raw_status keeps it)
    "solver_error": Status.ERROR,
}

# Keyword arguments of Problem.solve (not the inner solver's) that may be passed through.
_CVXPY_KWARGS = frozenset({"verbose", "canon_backend", "ignore_dpp", "enforce_dpp"})

# Distribution of each inner solver, for the version string.
_DISTRIBUTION = {
    "CLARABEL": "clarabel",
    "OSQP": "osqp",
    "PROXQP": "proxsuite",
    "DAQP": "daqp",
    "SCS": "scs",
    "HIGHS": "highspy",
    "PIQP": "piqp",
    "QPALM": "qpalm",
    "ECOS": "ecos",
}


def _inner_setting_names(inner: str) -> frozenset[str] | None:
    """Setting names cvxpy forwards to ``inner`` (``None``: not known, passed unchecked)."""
    if inner == "CLARABEL":
        return clarabel_setting_names() | {"use_quad_obj"}
    if inner == "OSQP":
        return osqp_setting_names() - {"warm_start"}  # that name is cvxpy's own
    if inner == "PROXQP":
        # cvxpy 1.9's ProxQP interface reads only these and silently drops the rest
        # (check_duality_gap among them).
        return frozenset({"backend", "eps_abs", "eps_rel", "max_iter", "rho", "mu_eq", "mu_in"})
    if inner == "DAQP":
        from cvxpy.reductions.solvers.qp_solvers.daqp_qpif import DAQP

        return frozenset(DAQP.ALLOWED_SOLVER_OPTS)
    return None


def _inner_matched(inner: str) -> dict[str, Any]:
    """The "matched" settings of ``inner`` (eps_abs 1e-6, eps_rel 0, gap checks on)."""
    if inner == "CLARABEL":
        return dict(CLARABEL_MATCHED)
    if inner == "OSQP":
        return dict(OSQP_MATCHED)
    if inner == "PROXQP":
        return {"eps_abs": 1e-6, "eps_rel": 0.0}  # no duality-gap switch through cvxpy
    if inner == "DAQP":
        return {"primal_tol": 1e-6}
    if inner == "SCS":
        return {"eps_abs": 1e-6, "eps_rel": 0.0}
    return {}


class CvxpyBackend(SolverBackend):
    """A cvxpy DPP problem solved by an inner solver (``settings["inner"]``).

    Parameters
    ----------
    settings : mapping, optional
        ``inner``: the cvxpy solver name (default ``"CLARABEL"``; one of
        ``cvxpy.installed_solvers()``). Every other key is passed to
        ``Problem.solve``: the inner solver's settings by its own names, plus
        ``verbose``, ``canon_backend``, ``ignore_dpp``, ``enforce_dpp``. For CLARABEL,
        OSQP, PROXQP and DAQP unknown names raise
        :class:`~ptzcbf_bench.model.errors.InvalidArgument`; for other inner solvers they
        are passed unchecked (the solver may reject them at solve time: an ERROR).
    profile : {"default", "matched"}
        ``"default"`` is cvxpy's default for the inner solver; ``"matched"`` the inner
        solver's matched settings (the native backend's, where there is one).
    warm_start, tolerance
        See :class:`~ptzcbf_bench.solvers.base.SolverBackend`; ``warm_start`` is
        passed to ``Problem.solve`` (cvxpy keeps the inner solver's session).
    """

    name: ClassVar[str] = "cvxpy"
    module: ClassVar[str] = "cvxpy"
    distribution: ClassVar[str] = "cvxpy"
    exact: ClassVar[bool] = False
    # "matched" depends on the inner solver: filled in by __init__.
    profiles: ClassVar[Mapping[str, Mapping[str, Any]]] = {"default": {}, "matched": {}}

    @classmethod
    def availability(cls, *, check_import: bool = False) -> Availability:
        """As :meth:`SolverBackend.availability` (package metadata; cvxpy is not imported), and
        the version of ``cvxpy-base`` (cvxpy without bundled solvers) when that is what is installed.

        Whether the inner solver is installed is checked when the backend is constructed
        (``cvxpy.installed_solvers()`` needs cvxpy imported).
        """
        avail = super().availability(check_import=check_import)
        if avail.available and avail.version == "unknown":
            with contextlib.suppress(importlib.metadata.PackageNotFoundError):
                avail = dataclasses.replace(avail, version=importlib.metadata.version("cvxpy-base"))
        return avail

    def _post_init(self) -> None:
        import cvxpy as cp

        user = dict(self.settings)
        inner_raw = user.pop("inner", "CLARABEL")
        # cvxpy's installed_solvers() has no annotations (cvxpy is untyped).
        installed = list(cp.installed_solvers())  # type: ignore[no-untyped-call]
        inner = str(inner_raw).upper()
        if inner not in installed:
            raise InvalidArgument("inner", inner_raw, f"not an installed cvxpy solver; installed: {installed}")
        known = _inner_setting_names(inner)
        if known is not None:
            unknown = sorted(set(user) - known - _CVXPY_KWARGS)
            if unknown:
                raise InvalidArgument(
                    "settings",
                    dict(self.settings),
                    f"unknown setting(s) {unknown} for cvxpy with inner solver {inner!r}; "
                    f"known: {sorted(known | _CVXPY_KWARGS)}",
                )
        for reserved in ("solver", "warm_start"):
            if reserved in user:
                raise InvalidArgument(
                    "settings", dict(self.settings), f"{reserved!r} is set by the backend (use 'inner')"
                )
        opts: dict[str, Any] = {"verbose": False}
        if self.profile == "matched":
            opts.update(_inner_matched(inner))
        opts.update(user)
        self.inner = inner
        self.solve_options = opts
        """Keyword arguments of every ``Problem.solve`` call (besides solver and warm_start)."""
        try:
            inner_version = importlib.metadata.version(_DISTRIBUTION.get(inner, inner.lower()))
            self.version = f"{self.version} ({inner} {inner_version})"
        except importlib.metadata.PackageNotFoundError:
            self.version = f"{self.version} ({inner})"
        self._problem: Any = None

    def _setup(self, qp: QP) -> None:
        import cvxpy as cp

        n, m = qp.n_vars, qp.n_rows
        self._z = cp.Variable(n, name="z")
        self._L = cp.Parameter((n, n), name="L")
        self._q = cp.Parameter(n, name="q")
        objective = cp.Minimize(0.5 * cp.sum_squares(self._L @ self._z) + self._q @ self._z)
        constraints = []
        if m:
            self._A = cp.Parameter((m, n), name="A")
            self._b = cp.Parameter(m, name="b")
            self._con = self._A @ self._z <= self._b
            constraints.append(self._con)
        self._problem = cp.Problem(objective, constraints)
        self._update(qp)

    def _update(self, qp: QP) -> None:
        self._L.value = np.linalg.cholesky(qp.H).T
        self._q.value = qp.q
        if qp.n_rows:
            act = qp.active
            self._A.value = np.where(act[:, None], qp.A, 0.0)
            self._b.value = np.where(act, qp.b, 1.0)

    def _solve(self, qp: QP) -> RawResult:
        import cvxpy as cp

        prob = self._problem
        try:
            prob.solve(solver=self.inner, warm_start=self.warm_start, **self.solve_options)
        except cp.error.SolverError as exc:
            return RawResult(None, None, Status.ERROR, f"SolverError: {exc}")
        raw = str(prob.status)
        claimed = _STATUS.get(raw, Status.ERROR)
        stats = prob.solver_stats
        iters = -1 if stats is None or stats.num_iters is None else int(stats.num_iters)
        if claimed in (Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE):
            return RawResult(None, None, claimed, raw, iters)
        zval = self._z.value
        if zval is None or not np.all(np.isfinite(zval)):
            return RawResult(None, None, claimed, raw, iters)
        y: np.ndarray | None = np.zeros(0)
        if qp.n_rows:
            dual = self._con.dual_value
            if dual is None:
                y = None
            else:
                y = np.array(dual, dtype=np.float64).reshape(-1)
                y[~qp.active] = 0.0
        return RawResult(np.array(zval, dtype=np.float64), y, claimed, raw, iters)
