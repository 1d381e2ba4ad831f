"""Closed-loop runs as the checks see them (:class:`RunRecord`) and small QP helpers.

A run is recorded only up to its first sample outside the case's validity limits (past them,
e.g. a gap ``D < 0``, the model means nothing): :func:`validity_stop`, :attr:`RunRecord.stopped`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ptzcbf_bench.engine.run import run_case
from ptzcbf_bench.engine.simulate import Trajectory
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.controller import RESIDUAL_RECORDS, QPController
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QP, QPBatch
from ptzcbf_bench.model.scenario import Case
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.model.solver import SolverBackend
from ptzcbf_bench.model.validity import start_outside as start_outside  # re-exported: the commands share them
from ptzcbf_bench.model.validity import validity_stop as validity_stop
from ptzcbf_bench.verify.evaluation import Evaluation

__all__ = ["RunRecord", "input_violation", "record_run", "start_outside", "status_found", "tight_rows", "validity_stop"]


def tight_rows(qp: QP, z: FloatArray, rtol: float = 1e-7) -> list[str]:
    """Names of the active (``b < inf``) rows that hold with equality at ``z``."""
    if not np.all(np.isfinite(z)):
        return []
    act = np.isfinite(qp.b)
    Az = qp.A @ z
    scale = 1.0 + np.maximum(np.abs(np.where(act, qp.b, 0.0)), np.abs(qp.A) @ np.abs(z))
    tight = act & (Az >= np.where(act, qp.b, np.inf) - rtol * scale)
    return [qp.row_names[i] for i in np.flatnonzero(tight)]


def input_violation(A_u: FloatArray, b_u: FloatArray, u: FloatArray) -> FloatArray:
    """``max_i (A_u u - b_u)_i / (1 + |b_u,i|)`` for ``u`` (..., m) -> (...)."""
    u = np.asarray(u, dtype=np.float64)
    r = (u @ A_u.T - b_u) / (1.0 + np.abs(b_u))
    return np.max(r, axis=-1)


@dataclass
class RunRecord:
    """One closed-loop run with what the checks need.

    Attributes
    ----------
    traj : Trajectory
    z : ndarray, shape (K+1, nz)
        Applied input and the solver's slacks per sample.
    qps : QPBatch
        The QP at every sample (rebuilt from the recorded states and times).
    rows_off : ndarray of bool, shape (K+1, nc)
        Rows the method switched off (``b = +inf``).
    residuals : ndarray, shape (K+1, 4)
        Scaled primal, dual, gap residuals and dual-sign violation of each solve.
    claimed, status : ndarray of str, shape (K+1,)
    stopped : dict or None
        Where the run left the model's validity limits and was cut (``t``, ``state``, ``limit``,
        ``samples_dropped``); None if it stayed inside.
    """

    case: Case
    overrides: dict[str, float]
    method: Method
    traj: Trajectory
    z: FloatArray
    qps: QPBatch
    rows_off: np.ndarray
    residuals: FloatArray
    claimed: np.ndarray
    status: np.ndarray
    stopped: dict[str, Any] | None = None
    _rejected: dict[str, Any] | None = field(default=None, repr=False)

    def rejected(self) -> dict[str, Any]:
        """Rejected steps (``status != optimal``), each classified by its QP's feasibility (cached).

        ``{"rejected", "solver", "method", "undecided", "solver_steps", "method_steps", "conflict"}``:
        ``solver`` steps had a feasible QP (the solver failed), ``method`` steps an infeasible one.
        """
        if self._rejected is None:
            from ptzcbf_bench.verify.diagnose import classify_rejected

            self._rejected = classify_rejected(self.qps, self.status)
        return self._rejected

    def stop_note(self) -> str:
        """``"recorded up to t = ... s, where D = -0.02 left its validity limit D >= 0"``, or ``""``."""
        s = self.stopped
        if not s:
            return ""
        return f"recorded up to t = {s['t']:.4g} s, where {s['limit']} stops holding (the model is not valid past it)"

    @property
    def h_s(self) -> FloatArray:
        return np.asarray(self.traj.records["h_s"], dtype=np.float64)

    @property
    def h_g(self) -> FloatArray:
        return np.asarray(self.traj.records["h_g"], dtype=np.float64)

    @property
    def parameters(self) -> dict[str, Any]:
        return {**self.overrides, "x0": self.case.x0.tolist()}

    def evaluation(
        self, k: int, *, failed: bool, quantity: str, value: float, threshold: float, **details: Any
    ) -> Evaluation:
        """An :class:`Evaluation` of this run, placed at sample ``k``."""
        return Evaluation(
            failed=failed,
            quantity=quantity,
            value=float(value),
            threshold=float(threshold),
            state=self.traj.x[k].copy(),
            time=float(self.traj.t[k]),
            parameters=self.parameters,
            details={"u": self.traj.u[k].tolist(), "status": str(self.status[k]), **details},
            kind="run",
        )


def record_run(
    case: Case, overrides: dict[str, float], method: Method, solver: SolverBackend, method_name: str, solver_name: str
) -> RunRecord:
    """Run ``case`` in closed loop with ``method`` and ``solver`` and collect what the checks need."""
    ctrl = QPController(method, solver, on_failure="hold", record_residuals=True)
    traj = run_case(case, method_name, solver_name, controller=ctrl)
    traj, stopped = validity_stop(case, traj)
    rows = len(traj)
    m = method.system.m
    slack_names = method.var_names[m:]
    slacks = [np.asarray(traj.records[n], dtype=np.float64) for n in slack_names]
    z = np.column_stack([traj.u, *slacks]) if slacks else traj.u.copy()
    qps = method.build_batch(traj.x, traj.t)
    residuals = np.column_stack([np.asarray(traj.records[k], dtype=np.float64) for k in RESIDUAL_RECORDS])
    return RunRecord(
        case=case,
        overrides=overrides,
        method=method,
        traj=traj,
        z=z,
        qps=qps,
        rows_off=~np.isfinite(qps.b),
        residuals=residuals.reshape(rows, 4),
        claimed=np.asarray(traj.records["claimed"]),
        status=np.asarray(traj.records["status"]),
        stopped=stopped,
    )


def status_found(status: str) -> bool:
    return status == Status.OPTIMAL.value
