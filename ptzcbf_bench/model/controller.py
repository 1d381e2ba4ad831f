"""A QP controller: a method builds the QP, a solver backend solves it, a policy handles failure.

The simulator sees only ``controller(x, k, t) -> (u, record)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument, SolverFailure
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.solution import Solution
from ptzcbf_bench.model.solver import SolverBackend

__all__ = ["FAILURE_POLICIES", "RESIDUAL_RECORDS", "QPController", "safest_input"]

RESIDUAL_RECORDS = ("primal_rel", "dual_rel", "gap_rel", "dual_sign")
"""The per-step records of ``QPController(record_residuals=True)``."""

FAILURE_POLICIES = ("raise", "hold", "fallback", "backup")
BackupInput = Callable[[FloatArray, float], FloatArray]


def safest_input(method: Method, x: FloatArray) -> FloatArray:
    """The default backup input: the corner of a box ``U`` that decreases ``h_s`` fastest.

    ``u_i = u_min_i`` where ``(L_g h_s)_i > 0``, ``u_max_i`` where it is ``< 0``, and the box
    point nearest 0 where it is 0 (for the ACC: full braking). For a polytope ``U`` the
    point nearest 0 is used (no LP on the failure path).
    """
    inputs = method.spec.inputs
    m = method.system.m
    if inputs.lower is None or inputs.upper is None:
        return np.zeros(m)
    from ptzcbf_bench.model.spec import lie_derivatives

    _h, _lf, lg = lie_derivatives(method.system, method.spec.safe, x)
    u = np.clip(np.zeros(m), inputs.lower, inputs.upper)
    lg = np.asarray(lg, dtype=np.float64).reshape(m)
    u = np.where(lg > 0, inputs.lower, np.where(lg < 0, inputs.upper, u))
    return np.asarray(u, dtype=np.float64)


class QPController:
    """Closed-loop controller around a method and a solver backend.

    Parameters
    ----------
    method : Method
    solver : SolverBackend
    on_failure : {"hold", "raise", "fallback", "backup"}, default "hold"
        What to do when a solve is not ``found`` (it failed the independent check or
        the solver gave up):

        - ``"raise"``: raise :class:`~ptzcbf_bench.model.errors.SolverFailure`;
        - ``"hold"``: apply the last applied input (at the first step, the point of ``U``
          nearest 0);
        - ``"fallback"``: solve the same QP with each of ``fallback_solvers`` in turn
          and apply the first checked answer; if none passes, hold;
        - ``"backup"``: apply ``backup(x, t)`` (default :func:`safest_input`).

        Whatever the policy, ``status`` records the primary solver's verdict, so a
        failure is never recorded as a success; ``fallback`` is True whenever the
        applied input did not come from the primary solver, and ``fallback_kind``
        says what replaced it (``"solver:<name>"``, ``"hold"``, ``"backup"``).
    fallback_solvers : sequence of SolverBackend, optional
        For ``on_failure="fallback"`` (required there, at least one).
    backup : callable, optional
        ``(x (n,), t) -> u (m,)`` for ``on_failure="backup"``.
    record_qps : bool, default False
        Keep a copy of every QP (for replay benchmarks).
    record_residuals : bool, default False
        Also record the independent check's scaled residuals of every solve
        (``primal_rel``, ``dual_rel``, ``gap_rel``, ``dual_sign``; see
        :class:`~ptzcbf_bench.model.qp.Residuals`), as the property checks need.

    Each call records: the slack variables by name, ``h_g``, ``h_s``, ``status``,
    ``claimed`` (the solver's own status), ``fallback``, ``fallback_kind``,
    ``solve_time_s``, ``build_time_s`` (the backend's setup/update) and ``iterations``.
    """

    def __init__(
        self,
        method: Method,
        solver: SolverBackend,
        *,
        on_failure: str = "hold",
        fallback_solvers: Sequence[SolverBackend] = (),
        backup: BackupInput | None = None,
        record_qps: bool = False,
        record_residuals: bool = False,
    ) -> None:
        if on_failure not in FAILURE_POLICIES:
            raise InvalidArgument("on_failure", on_failure, f"expected one of {FAILURE_POLICIES}")
        if on_failure == "fallback" and not fallback_solvers:
            raise InvalidArgument("fallback_solvers", list(fallback_solvers), "on_failure='fallback' needs solvers")
        for fb in fallback_solvers:
            if not isinstance(fb, SolverBackend):
                raise InvalidArgument("fallback_solvers", fb, "expected SolverBackend instances")
        self.method = method
        self.solver = solver
        self.on_failure = on_failure
        self.fallback_solvers = tuple(fallback_solvers)
        self.backup = backup
        self.record_qps = record_qps
        self.record_residuals = bool(record_residuals)
        self.qps: list[QP] = []
        self.m = method.system.m
        self._slack_names = method.var_names[self.m :]
        self._u_last: FloatArray | None = None
        self._u_safe = self._nearest_zero_input()
        self._goal = method.spec.goal.value
        self._safe = method.spec.safe.value

    def _nearest_zero_input(self) -> FloatArray:
        inputs = self.method.spec.inputs
        if inputs.lower is not None and inputs.upper is not None:
            return np.clip(np.zeros(self.m), inputs.lower, inputs.upper)
        return np.zeros(self.m)

    def reset(self) -> None:
        """Start a new run (forgets the held input, keeps the solver sessions)."""
        self._u_last = None
        self.qps = []

    def solve(self, x: FloatArray, t: float) -> tuple[QP, Solution]:
        """Build and solve the QP at ``(x, t)`` without applying any policy."""
        qp = self.method.build(x, t)
        return qp, self.solver.solve(qp)

    def _replace(self, qp: QP, x: FloatArray, t: float) -> tuple[FloatArray, str]:
        """The input applied when the primary solve failed, and what it came from."""
        if self.on_failure == "fallback":
            for fb in self.fallback_solvers:
                sol = fb.solve(qp)
                if sol.found:
                    return sol.z[: self.m].copy(), f"solver:{fb.name}"
        if self.on_failure == "backup":
            u = self.backup(x, t) if self.backup is not None else safest_input(self.method, x)
            u = np.asarray(u, dtype=np.float64).reshape(self.m)
            return u, "backup"
        held = self._u_last if self._u_last is not None else self._u_safe
        return held.copy(), "hold"

    def __call__(self, x: FloatArray, k: int, t: float) -> tuple[FloatArray, dict[str, Any]]:
        qp, sol = self.solve(x, t)
        if self.record_qps:
            self.qps.append(qp.copy())
        if sol.found:
            u = sol.z[: self.m].copy()
            kind = ""
        elif self.on_failure == "raise":
            raise SolverFailure(
                f"{sol.solver} returned {sol.status} (claimed {sol.claimed}, raw {sol.raw_status!r}) "
                f"at step {k}, t={t:.6g}, x={x.tolist()}"
            )
        else:
            u, kind = self._replace(qp, x, t)
        self._u_last = u
        z = sol.z.tolist()
        rec: dict[str, Any] = {name: z[self.m + i] for i, name in enumerate(self._slack_names)}
        rec["h_g"] = float(self._goal(x))
        rec["h_s"] = float(self._safe(x))
        rec["status"] = sol.status.value
        rec["claimed"] = sol.claimed.value
        rec["fallback"] = not sol.found
        rec["fallback_kind"] = kind
        rec["solve_time_s"] = sol.solve_time_s
        rec["build_time_s"] = sol.build_time_s
        rec["iterations"] = sol.iterations
        if self.record_residuals:
            r = sol.residuals
            rec["primal_rel"] = r.primal_rel
            rec["dual_rel"] = r.dual_rel
            rec["gap_rel"] = r.gap_rel
            rec["dual_sign"] = r.dual_sign
        return u, rec
