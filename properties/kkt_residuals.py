"""``kkt_residuals``: every solve the solver calls optimal passes the independent KKT check.

For each solve whose solver *claimed* success (at sampled ``(x, t)`` and along the closed-loop runs)
the scaled residuals of :func:`ptzcbf_bench.model.qp.residuals` over the check's tolerance must stay
``<= 1``; a solve fails exactly where the independent check fails it (``Solution.status`` is
``inaccurate`` after a claimed success). Solves declared infeasible or failed are ``qp_feasible``'s;
a solver without multipliers is judged on the primal residual only.

The cause names the part of the answer that is wrong (:func:`answer_diagnosis`, signature
``"<solver>: <part>"``), in this order, since a point moved off the optimum drags the dual residual
with it: ``primal violation`` (a row violated), ``primal not optimal`` (feasible, but no ``y >= 0``
on its active rows makes it stationary), ``multipliers`` (the solver's own ``y`` fail). A run's
worst step is solved again by a fresh solver; if that passes (a warm-start effect) the cause says so.

No Monte Carlo bound over the initial set (:data:`NO_BOUND`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import nnls

from ptzcbf_bench.model.qp import QP, Tolerance
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, property_check
from ptzcbf_bench.verify.findings import find_points, find_runs, merge_findings
from ptzcbf_bench.verify.strategies import case_states

__all__ = ["NO_BOUND", "answer_diagnosis", "kkt_residuals", "residual_ratio"]

NO_BOUND = "the batch engine solves with its own exact solver (gi), not the solver under check"
"""Why ``kkt_residuals`` has no Monte Carlo bound over the initial set."""

_CLAIMED_SOLVED = ("optimal", "inaccurate")
_NAMES = ("primal", "dual", "gap", "dual_sign")
PARTS = ("primal violation", "primal not optimal", "multipliers")
"""The parts of an answer :func:`answer_diagnosis` can blame, in the order it tries them."""


def residual_ratio(res: np.ndarray, tol: Tolerance) -> tuple[np.ndarray, np.ndarray]:
    """``(max ratio, argmax component)`` of residuals (..., 4) over ``(primal, dual, gap, dual)`` tolerances."""
    scale = np.array([tol.primal, tol.dual, tol.gap, tol.dual])
    r = np.where(np.isfinite(res), res / scale, 0.0)
    r = np.where(np.isnan(res[..., :1]), np.inf, r)  # no primal residual: the answer was not a point
    return r.max(axis=-1), r.argmax(axis=-1)


def _dual_scale(qp: QP, z: np.ndarray, aty: np.ndarray) -> float:
    """``1 + max(|Hz|, |q|, |A'y|)``: the scale of the stationarity residual and of the sign violation."""
    return 1.0 + max(
        float(np.abs(qp.H @ z).max(initial=0.0)),
        float(np.abs(qp.q).max(initial=0.0)),
        float(np.abs(aty).max(initial=0.0)),
    )


def answer_diagnosis(qp: QP, z: np.ndarray, y: np.ndarray | None, tol: Tolerance) -> dict[str, Any]:
    """Which part of a solver's answer ``(z, y)`` to ``qp`` fails, independently of ``y``'s values.

    Parameters
    ----------
    qp : QP
        The problem that was solved.
    z : ndarray, shape (nz,)
        The solver's primal answer.
    y : ndarray, shape (nc,) or None
        The solver's multipliers (None: the solver gives none).
    tol : Tolerance
        The independent check's tolerances.

    Returns
    -------
    dict
        ``part`` (one of :data:`PARTS`, or ``"none"``), ``row`` and ``primal_rel`` (the most violated
        active row, its scaled violation), ``stationarity_rel`` (scaled ``||Hz + q + A_S' y*||`` with the
        best ``y* >= 0`` on the rows ``S`` active at ``z``, by non-negative least squares) and
        ``components`` (the scaled residuals of the solver's own ``y`` over tolerance, by name).
    """
    act = np.flatnonzero(np.isfinite(qp.b))
    A, b = qp.A[act], qp.b[act]
    Az = A @ z
    scale = 1.0 + np.maximum(np.abs(b), np.abs(A) @ np.abs(z))
    viol = np.maximum(Az - b, 0.0) / scale
    i = int(np.argmax(viol)) if viol.size else -1
    primal_rel = float(viol[i]) if viol.size else 0.0
    g = qp.H @ z + qp.q
    near = np.flatnonzero((b - Az) / scale <= max(tol.primal, 1e-9))  # the rows active at z
    if near.size:
        y_star, _ = nnls(A[near].T, -g)
        aty = A[near].T @ y_star
    else:
        aty = np.zeros_like(g)
    stat_rel = float(np.abs(g + aty).max(initial=0.0)) / _dual_scale(qp, z, aty)
    comps: dict[str, float] = {}
    if primal_rel > tol.primal:
        comps["primal"] = primal_rel / tol.primal
    if y is not None and np.all(np.isfinite(y[act])):
        ya = y[act]
        aty_s = A.T @ ya
        ds = _dual_scale(qp, z, aty_s)
        zhz, qz, by = float(z @ qp.H @ z), float(qp.q @ z), float(b @ ya)
        rel = {
            "dual": float(np.abs(g + aty_s).max(initial=0.0)) / ds,
            "gap": abs(zhz + qz + by) / (1.0 + max(abs(zhz), abs(qz), abs(by))),
            "dual_sign": float(np.maximum(-ya, 0.0).max(initial=0.0)) / ds,
        }
        lim = {"dual": tol.dual, "gap": tol.gap, "dual_sign": tol.dual}
        comps.update({k: v / lim[k] for k, v in rel.items() if v > lim[k]})
    if primal_rel > tol.primal:
        part = PARTS[0]
    elif stat_rel > tol.dual:
        part = PARTS[1]
    elif comps:
        part = PARTS[2]
    else:
        part = "none"
    return {
        "part": part,
        "row": qp.row_names[int(act[i])] if i >= 0 else "",
        "primal_rel": primal_rel,
        "stationarity_rel": stat_rel,
        "components": comps,
    }


def _point(ctx: CheckContext, example: Any) -> Evaluation | None:
    overrides, x, t = example
    method = ctx.method(overrides)
    qp, sol = ctx.solve(method, x, t)
    if sol.claimed.value not in _CLAIMED_SOLVED:
        return None
    r = sol.residuals
    # Residuals.dual_sign is unscaled: scaled as the check scales it, this fails where the check does
    vec = np.array([r.primal_rel, r.dual_rel, r.gap_rel, _sign_rel(qp, sol.z, sol.y, r.dual_sign)])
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
    if ev.failed:
        ev.details["diagnosis"] = answer_diagnosis(qp, np.asarray(sol.z, dtype=np.float64), sol.y, ctx.tolerance)
        ev.signature = _signature(ctx.solver_name, ev.details)
    return ev


def _sign_rel(qp: QP, z: np.ndarray, y: np.ndarray | None, neg: float) -> float:
    """``max(-y, 0) / (1 + max(|Hz|, |q|, |A'y|))`` over active rows: the check's scaled sign violation."""
    if y is None or not np.isfinite(neg):
        return neg
    act = np.isfinite(qp.b)
    z = np.asarray(z, dtype=np.float64)
    aty = qp.A[act].T @ np.asarray(y, dtype=np.float64)[act]
    return float(neg) / _dual_scale(qp, z, aty)


def _signature(solver: str, d: dict[str, Any]) -> str:
    part = d.get("diagnosis", {}).get("part", "none")
    return f"{solver}: {part}" if part != "none" else f"{solver}: {d['worst_component']} residual"


def _run(ctx: CheckContext, overrides: dict[str, float]) -> Evaluation | None:
    rec = ctx.run(overrides)
    claimed = np.isin(rec.claimed, _CLAIMED_SOLVED)
    if not claimed.any():
        return None
    ratio, which = residual_ratio(rec.residuals, ctx.tolerance)
    ratio = np.where(claimed, ratio, -np.inf)
    # failed where the check failed it: the recorded dual_sign is unscaled, its ratio alone could mislead
    over = claimed & (rec.status != "optimal")
    # shown: the worst primal violation if a failing step has one (it drags the dual residual along)
    p_over = over & (rec.residuals[:, 0] > ctx.tolerance.primal)
    if p_over.any():
        k = int(np.argmax(np.where(p_over, rec.residuals[:, 0], -np.inf)))
    else:
        k = int(np.argmax(np.where(over, ratio, -np.inf))) if over.any() else int(np.argmax(ratio))
    ev = rec.evaluation(
        k,
        failed=bool(over.any()),
        quantity="max scaled KKT residual / tolerance",
        value=float(ratio[k]),
        threshold=1.0,
        worst_component=_NAMES[int(which[k])],
        residuals=dict(zip(_NAMES, rec.residuals[k].tolist())),
        steps_over=int(np.sum(over)),
        steps_primal_over=int(np.sum(p_over)),
        steps_claimed=int(np.sum(claimed)),
    )
    if ev.failed:
        qp, sol = ctx.solve(ctx.method(overrides), rec.traj.x[k], float(rec.traj.t[k]))  # a fresh solve
        d = answer_diagnosis(qp, np.asarray(sol.z, dtype=np.float64), sol.y, ctx.tolerance)
        d["fresh_solve"] = d["part"] != "none"
        if d["part"] == "none":  # not reproduced by a fresh solve: judge the recorded residuals
            d["part"] = PARTS[0] if rec.residuals[k, 0] > ctx.tolerance.primal else PARTS[2]
        ev.details["diagnosis"] = d
        ev.signature = _signature(ctx.solver_name, ev.details)
    return ev


def _cause(solver: str, ev: Evaluation, tol: Tolerance) -> str:
    d = ev.details
    diag = d.get("diagnosis", {})
    part = diag.get("part", "none")
    res = d["residuals"]
    claimed = d.get("claimed", "optimal")
    head = f"{solver} claimed {claimed} but its answer fails the independent check: "
    if part == PARTS[0]:
        what = (
            f"primal violation: row '{diag['row']}' is violated by {diag['primal_rel']:.3g} (scaled), "
            f"{diag['primal_rel'] / tol.primal:.3g} x the primal tolerance {tol.primal:g}: the point is not feasible"
        )
    elif part == PARTS[1]:
        what = (
            f"primal not optimal: the point is feasible (scaled violation {diag['primal_rel']:.3g}) but no "
            f"multipliers >= 0 on its active rows make it stationary (best scaled stationarity residual "
            f"{diag['stationarity_rel']:.3g}, {diag['stationarity_rel'] / tol.dual:.3g} x the dual tolerance): "
            "the point itself is off the optimum"
        )
    elif part == PARTS[2]:
        comps = diag.get("components") or {d["worst_component"]: ev.value}
        names = ", ".join(f"{k} {v:.3g} x tolerance" for k, v in comps.items())
        what = (
            "multipliers: the point is feasible and optimal (multipliers >= 0 exist that make it stationary, scaled "
            f"residual {diag['stationarity_rel']:.3g}), but the solver's own multipliers fail: {names}"
        )
    else:
        wc = d["worst_component"]
        what = f"{wc} residual {res[wc]:.3g} (scaled) is {ev.value:.3g} x the tolerance"
    if part in PARTS[:2]:
        extra = {k: v for k, v in (diag.get("components") or {}).items() if k != "primal"}
        if extra:
            what += "; also over tolerance, as a moved point brings them along (no evidence against the multipliers): "
            what += ", ".join(f"{k} {v:.3g} x" for k, v in extra.items())
    if "steps_over" in d:
        what += (
            f" ({d['steps_over']} of {d['steps_claimed']} claimed-solved steps over tolerance, "
            f"{d['steps_primal_over']} of them with a primal violation)"
        )
        if not diag.get("fresh_solve", True):
            what += "; a fresh solve of this step's QP passes, so the part is judged from the recorded residuals"
    return head + what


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
    margins = [m for m in (p_stats.get("worst_margin"), r_stats.get("worst_margin")) if m is not None]
    if margins:  # what was measured: the largest ratio over every judged solve (margin = 1 - ratio)
        note = (
            f"largest scaled KKT residual / tolerance over the solves claimed optimal: {1.0 - min(margins):.3g} "
            f"(must be <= 1); {note}"
        )
    if not findings:
        return Outcome("holds", note=note, statistics=stats)
    for f in findings:
        f.cause = _cause(ctx.solver_name, f.evaluation, ctx.tolerance)
    return Outcome("fails", note=note, statistics=stats, findings=findings)
