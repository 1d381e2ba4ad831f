"""The exact reference of a QP sequence, and the verdict of one solve against it."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ptzcbf_bench.bench.configs import REFERENCES
from ptzcbf_bench.bench.scaling import Scaling
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.solution import Solution, Status

__all__ = ["Reference", "reference_solutions"]


@dataclass
class Reference:
    """Exact reference solutions of a QP sequence.

    Attributes
    ----------
    z : list of ndarray
        Per QP the first reference's ``z`` (the second's if the first failed; NaN if both did).
    y : list of ndarray or None
    status : list of str
        ``"optimal"``, ``"infeasible"`` (both references claim it) or ``"failed"``.
    diff : ndarray, shape (N,)
        ``||z_1 - z_2||_inf / (1 + ||z_1||_inf)`` between the two references (NaN if either failed).
    solvers : tuple of str
    """

    z: list[FloatArray]
    y: list[FloatArray | None]
    status: list[str]
    diff: FloatArray
    solvers: tuple[str, ...]

    def summary(self) -> dict[str, Any]:
        """For ``meta.json``: how far the references are apart and how many failed."""
        finite = self.diff[np.isfinite(self.diff)]
        return {
            "solvers": list(self.solvers),
            "max_rel_diff": float(finite.max(initial=0.0)),
            "n_disagree_1e-9": int(np.sum(finite > 1e-9)),
            "n_failed": int(sum(s == "failed" for s in self.status)),
            "n_infeasible": int(sum(s == "infeasible" for s in self.status)),
        }


def reference_solutions(
    qps: Sequence[QP], *, references: Sequence[str] = REFERENCES, reg: Registry | None = None
) -> Reference:
    """Solve every QP with the exact references (cold, no warm start)."""
    reg = reg or registry()
    backends = [reg.solver(name)(warm_start=False) for name in references]
    zs: list[FloatArray] = []
    ys: list[FloatArray | None] = []
    status: list[str] = []
    diff = np.full(len(qps), np.nan)
    for i, qp in enumerate(qps):
        sols = []
        for b in backends:
            b.reset()
            sols.append(b.solve(qp))
        good = [s for s in sols if s.found]
        if good:
            zs.append(good[0].z)
            ys.append(good[0].y)
            status.append("optimal")
        else:
            zs.append(np.full(qp.n_vars, np.nan))
            ys.append(None)
            infeasible = all(s.claimed is Status.PRIMAL_INFEASIBLE for s in sols)
            status.append("infeasible" if infeasible else "failed")
        if len(sols) > 1 and sols[0].found and sols[1].found:
            z1, z2 = sols[0].z, sols[1].z
            diff[i] = float(np.max(np.abs(z1 - z2), initial=0.0) / (1.0 + np.max(np.abs(z1), initial=0.0)))
    return Reference(zs, ys, status, diff, tuple(references))


_BOUNDS = Scaling(var_scale="bounds", pow2=False, name="bounds")


def _x_scale(qp: QP) -> FloatArray:
    """Each variable's scale for ``x_err_rel``: its box bound in the QP (at least 1), else 1."""
    d, _e, _c = _BOUNDS.factors(qp)
    return np.maximum(d, 1.0)


def _judge(
    sol: Solution, z_ref: FloatArray, ref_status: str, x_scale: FloatArray, x_tol: float
) -> tuple[float, float, bool, bool, bool]:
    """``(x_err, x_err_rel, x_ok, success, status_correct)`` of one solve."""
    z = sol.z
    nan = float("nan")
    x_err = x_rel = nan
    if ref_status == "optimal" and z.shape == z_ref.shape and np.all(np.isfinite(z)):
        dz = np.abs(z - z_ref)
        x_err = float(dz.max(initial=0.0))
        x_rel = float((dz / (x_scale + np.abs(z_ref))).max(initial=0.0))
    x_ok = bool(x_rel <= x_tol)  # NaN compares False
    success = bool(sol.found and x_ok)
    if sol.claimed is Status.OPTIMAL:
        correct = success
    elif sol.claimed is Status.PRIMAL_INFEASIBLE:
        correct = ref_status == "infeasible"
    elif sol.claimed is Status.DUAL_INFEASIBLE:
        correct = False  # a strictly convex QP is never unbounded
    else:
        correct = not success
    return x_err, x_rel, x_ok, success, correct
