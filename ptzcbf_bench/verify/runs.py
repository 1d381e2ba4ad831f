"""Closed-loop runs as the checks see them (:class:`RunRecord`) and small QP helpers."""

from __future__ import annotations

from dataclasses import dataclass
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
from ptzcbf_bench.verify.evaluation import Evaluation

__all__ = ["RunRecord", "input_violation", "record_run", "status_found", "tight_rows"]


# -- small QP helpers ----------------------------------------------------------------------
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


# -- closed-loop runs ------------------------------------------------------------------------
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
    )


def status_found(status: str) -> bool:
    return status == Status.OPTIMAL.value
