"""What a solver backend returns: a :class:`Solution` with a common :class:`Status`.

A solver's own claim is kept in ``claimed``; ``status`` is the verdict after the independent check,
so a wrong answer claimed "solved" ends up ``INACCURATE`` and ``found=False``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.qp import QP, Residuals, Tolerance, residuals

__all__ = ["Solution", "Status", "finalize"]


class Status(str, Enum):
    """Common solver status, shared by every backend."""

    OPTIMAL = "optimal"
    """Solved, and the answer passed the independent check."""
    INACCURATE = "inaccurate"
    """The solver returned a point that is not accurate enough (its claim or the check)."""
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    NUMERICAL_ERROR = "numerical_error"
    ERROR = "error"
    """The solver raised, or returned something unusable."""

    def __str__(self) -> str:
        return self.value


@dataclass
class Solution:
    """One solve's outcome.

    Attributes
    ----------
    z : ndarray, shape (nz,)
        Primal point (NaN-filled when the solver returned none).
    status : Status
        Common status after the independent check.
    claimed : Status
        The solver's own status, mapped to the common one.
    raw_status : str
        The solver's status as it printed it (for reports).
    found : bool
        ``status is Status.OPTIMAL``.
    y : ndarray, shape (nc,) or None
        Multipliers of ``A z <= b`` (``>= 0``), where the solver gives them.
    residuals : Residuals
        The independent check.
    iterations : int
        Solver iterations (-1 when not reported).
    build_time_s, solve_time_s : float
        Setup/update time and solve time, seconds (``perf_counter_ns``).
    solver, solver_version : str
        Backend name and package version.
    """

    z: FloatArray
    status: Status
    claimed: Status
    raw_status: str
    y: FloatArray | None
    residuals: Residuals
    iterations: int
    build_time_s: float
    solve_time_s: float
    solver: str
    solver_version: str
    extras: dict[str, object] = field(default_factory=dict)

    @property
    def found(self) -> bool:
        """True only when the answer passed the independent check."""
        return self.status is Status.OPTIMAL

    @property
    def status_correct(self) -> bool:
        """Did the solver's own claim of success agree with the check?"""
        return (self.claimed is Status.OPTIMAL) == self.found


def finalize(
    qp: QP,
    z: FloatArray | None,
    y: FloatArray | None,
    claimed: Status,
    raw_status: str,
    *,
    iterations: int,
    build_time_s: float,
    solve_time_s: float,
    solver: str,
    solver_version: str,
    tol: Tolerance | None = None,
) -> Solution:
    """Check a raw answer and wrap it in a :class:`Solution` (used by every backend)."""
    if z is None:
        z = np.full(qp.n_vars, np.nan)
    res = residuals(qp, z, y, tol)
    if claimed in (Status.OPTIMAL, Status.INACCURATE):
        status = Status.OPTIMAL if res.passed else Status.INACCURATE
    else:
        status = claimed
    return Solution(
        z=z,
        status=status,
        claimed=claimed,
        raw_status=raw_status,
        y=y,
        residuals=res,
        iterations=iterations,
        build_time_s=build_time_s,
        solve_time_s=solve_time_s,
        solver=solver,
        solver_version=solver_version,
    )
