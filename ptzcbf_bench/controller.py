"""A QP controller: a method builds the QP, a solver backend solves it, a policy handles failure.

The simulator sees only ``controller(x, k, t) -> (u, record)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench._validation import FloatArray
from ptzcbf_bench.errors import InvalidArgument, SolverFailure
from ptzcbf_bench.method import Method
from ptzcbf_bench.qp import QP
from ptzcbf_bench.solution import Solution
from ptzcbf_bench.solvers.base import SolverBackend

__all__ = ["FAILURE_POLICIES", "QPController"]

FAILURE_POLICIES = ("hold", "raise")


class QPController:
    """Closed-loop controller around a method and a solver backend.

    Parameters
    ----------
    method : Method
    solver : SolverBackend
    on_failure : {"hold", "raise"}, default "hold"
        What to do when a solve is not ``found`` (failed the independent check):
        ``"hold"`` applies the last applied input (at the first step, the point of
        ``U`` closest to 0) and records ``fallback=True``; ``"raise"`` raises
        :class:`~ptzcbf_bench.errors.SolverFailure`.
    record_qps : bool, default False
        Keep a copy of every QP (for replay benchmarks).

    Each call records: the slack variables by name, ``h_g``, ``h_s``, ``status``,
    ``claimed`` (the solver's own status), ``fallback``, ``solve_time_s``,
    ``build_time_s`` (the backend's setup/update) and ``iterations``.
    """

    def __init__(
        self,
        method: Method,
        solver: SolverBackend,
        *,
        on_failure: str = "hold",
        record_qps: bool = False,
    ) -> None:
        if on_failure not in FAILURE_POLICIES:
            raise InvalidArgument("on_failure", on_failure, f"expected one of {FAILURE_POLICIES}")
        self.method = method
        self.solver = solver
        self.on_failure = on_failure
        self.record_qps = record_qps
        self.qps: list[QP] = []
        self.m = method.system.m
        self._slack_names = method.var_names[self.m :]
        self._u_last: FloatArray | None = None
        self._u_safe = self._nearest_zero_input()

    def _nearest_zero_input(self) -> FloatArray:
        inputs = self.method.spec.inputs
        if inputs.lower is not None and inputs.upper is not None:
            return np.clip(np.zeros(self.m), inputs.lower, inputs.upper)
        return np.zeros(self.m)

    def reset(self) -> None:
        """Start a new run (forgets the held input, keeps the solver session)."""
        self._u_last = None
        self.qps = []

    def solve(self, x: FloatArray, t: float) -> tuple[QP, Solution]:
        """Build and solve the QP at ``(x, t)`` without applying any policy."""
        qp = self.method.build(x, t)
        return qp, self.solver.solve(qp)

    def __call__(self, x: FloatArray, k: int, t: float) -> tuple[FloatArray, dict[str, Any]]:
        qp, sol = self.solve(x, t)
        if self.record_qps:
            self.qps.append(qp.copy())
        fallback = not sol.found
        if fallback:
            if self.on_failure == "raise":
                raise SolverFailure(
                    f"{sol.solver} returned {sol.status} (claimed {sol.claimed}, raw {sol.raw_status!r}) "
                    f"at step {k}, t={t:.6g}, x={x.tolist()}"
                )
            u = (self._u_last if self._u_last is not None else self._u_safe).copy()
        else:
            u = sol.z[: self.m].copy()
        self._u_last = u
        spec = self.method.spec
        rec: dict[str, Any] = {name: float(sol.z[self.m + i]) for i, name in enumerate(self._slack_names)}
        rec["h_g"] = float(spec.goal.value(x))
        rec["h_s"] = float(spec.safe.value(x))
        rec["status"] = sol.status.value
        rec["claimed"] = sol.claimed.value
        rec["fallback"] = fallback
        rec["solve_time_s"] = sol.solve_time_s
        rec["build_time_s"] = sol.build_time_s
        rec["iterations"] = sol.iterations
        return u, rec
