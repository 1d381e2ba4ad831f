"""A QP controller: a method builds the QP, a solver backend solves it, a policy handles failure.

The simulator sees only ``controller(x, k, t) -> (u, record)``; the compiled loop, which does not call it
per step, repeats its status rule, failure policies and record schema (:attr:`QPController.record_names`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Literal

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument, SolverFailure
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.record import RESIDUAL_RECORDS, STEP_RECORD, failure_message
from ptzcbf_bench.model.solution import Solution
from ptzcbf_bench.model.solver import SolverBackend
from ptzcbf_bench.model.spec import lie_derivatives

__all__ = ["FAILURE_POLICIES", "RESIDUAL_RECORDS", "BackupInput", "FailurePolicy", "QPController", "safest_input"]

FailurePolicy = Literal["raise", "hold", "fallback", "backup"]
"""What a :class:`QPController` does when a solve is not ``found``."""

FAILURE_POLICIES: tuple[FailurePolicy, ...] = ("raise", "hold", "fallback", "backup")
BackupInput = Callable[[FloatArray, float], FloatArray]
"""``backup(x (n,), t (s)) -> u (m,)``, the input of ``on_failure="backup"``."""

_FIXED_RECORDS = tuple(f.name for f in STEP_RECORD[1:])  # after the slacks: h_g, h_s, status ...


def safest_input(method: Method, x: FloatArray) -> FloatArray:
    """The default backup input: the corner of a box ``U`` that decreases ``h_s`` fastest (ACC: full braking).

    ``u_i = u_min_i`` where ``(L_g h_s)_i > 0``, ``u_max_i`` where it is ``< 0``, else the box point nearest 0;
    zero for a polytope ``U`` (no LP on the failure path).
    """
    inputs = method.spec.inputs
    m = method.system.m
    if inputs.lower is None or inputs.upper is None:
        return np.zeros(m)
    _h, _lf, lg = lie_derivatives(method.system, method.spec.safe, x)
    lg = np.asarray(lg, dtype=np.float64).reshape(m)
    u = np.where(lg > 0, inputs.lower, np.where(lg < 0, inputs.upper, inputs.nearest_zero()))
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

        ``status`` always records the primary solver's verdict; ``fallback`` and ``fallback_kind``
        say what replaced a failed solve. Subclasses may override :meth:`replacement_input`.
    fallback_solvers : sequence of SolverBackend, optional
        For ``on_failure="fallback"`` (required there, at least one).
    backup : callable, optional
        ``(x (n,), t) -> u (m,)`` for ``on_failure="backup"``.
    record_qps : bool, default False
        Keep a copy of every QP (for replay benchmarks).
    record_residuals : bool, default False
        Also record the check's scaled residuals of every solve (:data:`RESIDUAL_RECORDS`).

    Each call records the columns of :data:`~ptzcbf_bench.model.record.STEP_RECORD` (:attr:`record_names`).
    """

    def __init__(
        self,
        method: Method,
        solver: SolverBackend,
        *,
        on_failure: FailurePolicy = "hold",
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
        self.on_failure: FailurePolicy = on_failure
        self.fallback_solvers = tuple(fallback_solvers)
        self.backup = backup
        self.record_qps = record_qps
        self.record_residuals = bool(record_residuals)
        self.qps: list[QP] = []
        self.m = method.system.m
        self._slack_names = method.var_names[self.m :]
        self._u_last: FloatArray | None = None
        self._u_safe = method.spec.inputs.nearest_zero()
        self._goal = method.spec.goal.value
        self._safe = method.spec.safe.value

    # -- the public hook of the engines ----------------------------------------------------
    @property
    def slack_names(self) -> tuple[str, ...]:
        """The method's slack variables ``z[m:]``, by name (length ``nz - m``)."""
        return tuple(self._slack_names)

    @property
    def record_names(self) -> tuple[str, ...]:
        """The keys of each step's record, in order: :data:`~ptzcbf_bench.model.record.STEP_RECORD`
        with the slacks by name, then :data:`RESIDUAL_RECORDS` with ``record_residuals``."""
        extra = RESIDUAL_RECORDS if self.record_residuals else ()
        return (*self._slack_names, *_FIXED_RECORDS, *extra)

    @property
    def last_input(self) -> FloatArray | None:
        """The input applied at the previous step, shape (m,), or None at the start of a run (``"hold"``'s input).

        An engine that does not call the controller per step sets it before :meth:`replacement_input`.
        """
        return self._u_last

    @last_input.setter
    def last_input(self, u: FloatArray | None) -> None:
        self._u_last = u

    def goal_value(self, x: FloatArray) -> float:
        """``h_g(x)`` of the method's spec at one state ``x`` (n,) (``<= 0``: in the goal set)."""
        return float(self._goal(x))

    def safe_value(self, x: FloatArray) -> float:
        """``h_s(x)`` of the method's spec at one state ``x`` (n,) (``<= 0``: in the safe set)."""
        return float(self._safe(x))

    def reset(self) -> None:
        """Start a new run (forgets the held input, keeps the solver sessions)."""
        self._u_last = None
        self.qps = []

    def solve(self, x: FloatArray, t: float) -> tuple[QP, Solution]:
        """Build and solve the QP at ``(x, t)`` without applying any policy."""
        qp = self.method.build(x, t)
        return qp, self.solver.solve(qp)

    def replacement_input(self, qp: QP, x: FloatArray, t: float) -> tuple[FloatArray, str]:
        """The input applied when the primary solve of ``qp`` failed, and what it came from.

        The policy for ``"hold"``, ``"fallback"`` and ``"backup"`` (under ``"raise"`` the engines raise
        :class:`~ptzcbf_bench.model.errors.SolverFailure` instead; called anyway, it holds).

        Parameters
        ----------
        qp : QP
            The step's QP (``nz`` variables, the input first: ``z[:m]``).
        x : ndarray, shape (n,)
            The state at ``t``.
        t : float
            Seconds.

        Returns
        -------
        u : ndarray, shape (m,)
            A new array (the engine keeps it as the applied input).
        kind : str
            The step's ``fallback_kind`` record: ``"solver:<name>"``, ``"backup"`` or ``"hold"``.
        """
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
            raise SolverFailure(failure_message(sol.solver, sol.status, sol.claimed, sol.raw_status, k, t, x))
        else:
            u, kind = self.replacement_input(qp, x, t)
        self._u_last = u
        z = sol.z.tolist()
        rec: dict[str, Any] = {name: z[self.m + i] for i, name in enumerate(self._slack_names)}
        rec["h_g"] = self.goal_value(x)
        rec["h_s"] = self.safe_value(x)
        rec["status"] = sol.status.value
        rec["claimed"] = sol.claimed.value
        rec["fallback"] = not sol.found
        rec["fallback_kind"] = kind
        rec["solve_time_s"] = sol.solve_time_s
        rec["build_time_s"] = sol.build_time_s
        rec["iterations"] = sol.iterations
        if self.record_residuals:
            rec.update({name: getattr(sol.residuals, name) for name in RESIDUAL_RECORDS})
        return u, rec
