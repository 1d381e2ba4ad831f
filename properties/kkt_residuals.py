"""``kkt_residuals``: every solve the solver calls optimal passes the independent KKT check.

For each solve whose solver *claimed* success — at sampled ``(x, t)`` and at every
sample of the closed-loop runs — the scaled residuals of
:func:`ptzcbf_bench.model.qp.residuals` (primal violation, dual residual, duality gap,
multiplier signs; each relative to its own scale) are divided by the check's
tolerance; the largest ratio must stay ``<= 1``. Solves the solver itself
declared infeasible or failed are ``qp_feasible``'s business, not this one's.
A solver that gives no multipliers is judged on the primal residual only.
Findings are grouped by the worst residual component (signature ``"<solver>: dual residual"``).

No Monte Carlo bound over the initial set: the batch engine solves with its own exact solver (gi),
so its runs say nothing about the residuals of the context's solver; the note says so (:data:`NO_BOUND`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model.qp import Tolerance
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, property_check
from ptzcbf_bench.verify.findings import find_points, find_runs, merge_findings
from ptzcbf_bench.verify.strategies import case_states

__all__ = ["NO_BOUND", "kkt_residuals", "residual_ratio"]

NO_BOUND = "the batch engine solves with its own exact solver (gi), not the solver under check"
"""Why ``kkt_residuals`` has no Monte Carlo bound over the initial set."""

_CLAIMED_SOLVED = ("optimal", "inaccurate")
_NAMES = ("primal", "dual", "gap", "dual_sign")


def residual_ratio(res: np.ndarray, tol: Tolerance) -> tuple[np.ndarray, np.ndarray]:
    """``(max ratio, argmax component)`` of residuals (..., 4) over ``(primal, dual, gap, dual)`` tolerances."""
    scale = np.array([tol.primal, tol.dual, tol.gap, tol.dual])
    r = np.where(np.isfinite(res), res / scale, 0.0)
    r = np.where(np.isnan(res[..., :1]), np.inf, r)  # no primal residual: the answer was not a point
    return r.max(axis=-1), r.argmax(axis=-1)


def _point(ctx: CheckContext, example: Any) -> Evaluation | None:
    overrides, x, t = example
    method = ctx.method(overrides)
    _, sol = ctx.solve(method, x, t)
    if sol.claimed.value not in _CLAIMED_SOLVED:
        return None
    r = sol.residuals
    vec = np.array([r.primal_rel, r.dual_rel, r.gap_rel, r.dual_sign])
    ratio, which = residual_ratio(vec, ctx.tolerance)
    ev = Evaluation(
        bool(ratio > 1.0),
        "max scaled KKT residual / tolerance",
        float(ratio),
        1.0,
        state=x,
        time=t,
        parameters=dict(overrides),
        details={
            "worst_component": _NAMES[int(which)],
            "residuals": dict(zip(_NAMES, vec.tolist())),
            "claimed": sol.claimed.value,
            "status": sol.status.value,
            "duals_given": sol.y is not None,
        },
    )
    ev.signature = f"{ctx.solver_name}: {_NAMES[int(which)]} residual" if ev.failed else ""
    return ev


def _run(ctx: CheckContext, overrides: dict[str, float]) -> Evaluation | None:
    rec = ctx.run(overrides)
    claimed = np.isin(rec.claimed, _CLAIMED_SOLVED)
    if not claimed.any():
        return None
    ratio, which = residual_ratio(rec.residuals, ctx.tolerance)
    ratio = np.where(claimed, ratio, -np.inf)
    k = int(np.argmax(ratio))
    ev = rec.evaluation(
        k,
        failed=bool(ratio[k] > 1.0),
        quantity="max scaled KKT residual / tolerance",
        value=float(ratio[k]),
        threshold=1.0,
        worst_component=_NAMES[int(which[k])],
        residuals=dict(zip(_NAMES, rec.residuals[k].tolist())),
        steps_over=int(np.sum(ratio > 1.0)),
    )
    ev.signature = f"{ctx.solver_name}: {_NAMES[int(which[k])]} residual" if ev.failed else ""
    return ev


@property_check(
    "kkt_residuals",
    claim="primal/dual residuals, duality gap and multiplier signs of every solve claimed optimal are within tolerance",
    reference="solver correctness",
)
def kkt_residuals(ctx: CheckContext) -> Outcome:
    strat = case_states(ctx.scenario, where="safe", case_of=ctx.case, box=ctx.box)
    p_found, p_stats = find_points(ctx, strat, lambda e: _point(ctx, e))
    r_found, r_stats = find_runs(ctx, lambda o: _run(ctx, o))
    stats = {"points": p_stats, "runs": r_stats, "tolerance": vars(ctx.tolerance), "bound_skipped": NO_BOUND}
    findings = merge_findings(p_found, r_found)
    note = f"no Monte Carlo bound: {NO_BOUND}"
    if not findings:
        return Outcome("holds", note=note, statistics=stats)
    for f in findings:
        d, ev = f.evaluation.details, f.evaluation
        f.cause = (
            f"{ctx.solver_name} claimed {d.get('claimed', 'optimal')} but its answer fails the independent check: "
            f"{d['worst_component']} residual {d['residuals'][d['worst_component']]:.3g} (scaled) is "
            f"{ev.value:.3g} x the tolerance"
        )
    return Outcome("fails", note=note, statistics=stats, findings=findings)
