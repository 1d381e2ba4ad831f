"""``convergence_by_T``: Theorem 1 — h_g(x(t)) <= eps from t = T on, while the safety constraint is inactive.

Each example is a closed-loop run; ``max h_g`` over the judged samples must stay ``<= eps`` (default
the spec's ``extras["goal_eps"]``, else 0.01). Judged are the samples with ``t >= T`` where the safety
constraint is inactive, alike for every method: ``h_s <= s_bar`` when the scenario declares a
safety-priority level (:func:`safety_inactive`), and the safety row not shaping ``u`` (the QP without
it gives the same ``u``: :func:`worst_judged`). Whether the row is *tight* is not used: a row relaxed
by a decision variable (PT-ZCBF's ``delta2 h_s``) is tight at almost every solution. A row the method
switches off is no excuse of its own: the cause names it. A run with no judged sample says nothing.

No Monte Carlo bound over the initial set (:data:`NO_BOUND`).
"""

# ruff: noqa: N999 - the module is named by its registry key, like every property
from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.verify.core import (
    CheckContext,
    Evaluation,
    Outcome,
    RunRecord,
    check_runs,
    property_check,
    tight_rows,
)
from ptzcbf_bench.verify.diagnose import safety_row

__all__ = ["NO_BOUND", "convergence_by_T", "judged_mask", "safety_inactive"]

NO_BOUND = (
    "a sample is judged only where the safety row does not shape u (a QP solve without it), "
    "which the batch engine's per-run metrics cannot tell"
)
"""Why ``convergence_by_T`` has no Monte Carlo bound over the initial set."""


def judged_mask(t: np.ndarray, rows_off: np.ndarray, T: float) -> np.ndarray:
    """Samples with ``t >= T`` (to rounding) and every row on."""
    return (t >= T * (1 - 1e-12)) & ~rows_off.any(axis=1)


def safety_inactive(rec: RunRecord) -> tuple[np.ndarray, dict[str, Any]]:
    """Samples at which the safety constraint is inactive (see the module docstring), and what was used."""
    n = len(rec.traj)
    inactive = np.ones(n, dtype=bool)
    used: dict[str, Any] = {}
    s_bar = rec.case.params.get("s_bar")
    if s_bar is not None and np.isfinite(float(s_bar)):
        inactive &= rec.h_s <= float(s_bar)
        used["h_s_at_most"] = float(s_bar)
    assert inactive.shape == (n,)
    return inactive, used


def _binding(ctx: CheckContext, rec: RunRecord, k: int, row: int) -> bool:
    """Whether the safety row shapes the applied input at sample ``k``: the QP without it gives another ``u``."""
    qp = rec.qps[k]
    b = qp.b.copy()
    b[row] = np.inf
    free = QP(qp.H, qp.q, qp.A, b, qp.var_names, qp.row_names, validate=False)
    solver = ctx.new_solver()
    sol = solver.solve(free)
    if not sol.found:
        return False
    m = rec.method.system.m
    u, u_free = rec.z[k, :m], np.asarray(sol.z[:m])
    return bool(np.max(np.abs(u_free - u) / (1.0 + np.abs(u))) > 1e-6)


def worst_judged(ctx: CheckContext, rec: RunRecord, judged: np.ndarray, eps: float) -> tuple[int, int]:
    """The judged sample of largest ``h_g`` at which the safety row does not shape the input, and how many it excused.

    Samples are taken in order of decreasing ``h_g``; one whose input the safety row (by name, else by
    structure) shapes is excused — safety, not the method's tracking, keeps it from the goal. Only samples
    past ``eps`` are tested (one QP solve each); ``-1`` when none is left.
    """
    row, _how = safety_row(rec.method, rec.qps[0], rec.traj.x[0])
    order = np.flatnonzero(judged)[np.argsort(-rec.h_g[judged], kind="stable")]
    excused = 0
    for k in order:
        if rec.h_g[k] <= eps or row is None or not _binding(ctx, rec, int(k), row):
            return int(k), excused
        excused += 1
    return -1, excused


def footing(used: dict[str, Any]) -> str:
    """What was judged, in words (``"... h_s <= -10 (the scenario's s_bar), the safety row not shaping ..."``)."""
    parts = []
    if "h_s_at_most" in used:
        parts.append(f"h_s <= {used['h_s_at_most']:g} (the scenario's s_bar)")
    if used.get("safety_row_not_binding"):
        parts.append("the safety row not shaping the input (the QP without it gives the same u)")
    return "judged on t >= T where the safety constraint is inactive: " + (", ".join(parts) or "everywhere")


def _eval(ctx: CheckContext, overrides: dict[str, float], eps: float | None) -> Evaluation | None:
    rec = ctx.run(overrides)
    spec = rec.case.spec
    e = float(spec.extras.get("goal_eps", 0.01)) if eps is None else float(eps)
    t = rec.traj.t
    after = t >= spec.T * (1 - 1e-12)
    inactive, used = safety_inactive(rec) if after.any() else (np.zeros(len(t), dtype=bool), {})
    judged = after & inactive
    k, excused = worst_judged(ctx, rec, judged, e) if judged.any() else (-1, 0)
    if k < 0:
        return None
    used["safety_row_not_binding"] = True
    inside = np.flatnonzero(rec.h_g <= e)
    idx_T = np.flatnonzero(after)
    slack = {n: float(rec.z[k, i]) for i, n in enumerate(rec.method.var_names) if i >= rec.method.system.m}
    return rec.evaluation(
        k,
        failed=bool(rec.h_g[k] > e),
        quantity="max h_g over t >= T (safety inactive)",
        value=float(rec.h_g[k]),
        threshold=e,
        entry_time=float(t[inside[0]]) if inside.size else None,
        h_g_at_T=float(rec.h_g[idx_T[0]]) if idx_T.size else None,
        judged_samples=int(judged.sum()),
        judged_until=float(t[np.flatnonzero(judged)[-1]]),
        tight_rows=tight_rows(rec.qps[k], rec.z[k]),
        slacks=slack,
        after_T_samples=int(after.sum()),
        excused_by_safety=excused,
        judged_on=used,
        rows_off=[n for n, off in zip(rec.qps[k].row_names, rec.rows_off[k]) if off],
    )


def _cause(ev: Evaluation) -> str:
    d = ev.details
    tight = d.get("tight_rows", [])
    inputs = [r for r in tight if r.startswith("input")]
    parts = [f"h_g = {ev.value:.4g} > {ev.threshold:g} at t = {ev.time:.4g} s (entry time {d.get('entry_time')})"]
    if d.get("rows_off"):
        parts.append(f"row(s) {d['rows_off']} switched off (b = +inf) here: the QP does not pursue the goal")
    if inputs:
        parts.append(f"the input bound is active ({', '.join(inputs)}): it cannot track faster")
    if any(v > 1e-6 for k, v in d.get("slacks", {}).items() if k.startswith("delta1")):
        parts.append(f"the stability row is relaxed (slacks {d['slacks']})")
    if "safety" in tight:
        parts.append("the safety row is active: safety overrides tracking")
    return "; ".join(parts)


def _applies(ctx: CheckContext) -> str | None:
    spec = ctx.case().spec
    if spec.goal is None or not np.isfinite(spec.T):
        return "the spec has no goal set or prescribed time"
    return None


@property_check(
    "convergence_by_T",
    claim="h_g(x(t)) <= eps for t >= T while the safety constraint is inactive (judged alike for every method: "
    "h_s <= the scenario's s_bar if it declares one, the safety row not shaping u)",
    reference="Thm 1",
    applies=_applies,
)
def convergence_by_T(ctx: CheckContext, eps: float | None = None) -> Outcome:
    used: dict[str, Any] = {}

    def evaluate(o: dict[str, float]) -> Evaluation | None:
        ev = _eval(ctx, o, eps)
        if ev is not None:
            used.update(ev.details.get("judged_on", {}))
        return ev

    found, stats = check_runs(ctx, evaluate)
    stats["judged_on"] = dict(used)
    stats["bound_skipped"] = NO_BOUND
    no_bound = f"; no Monte Carlo bound: {NO_BOUND}"
    sv = stats["survey"]
    if found is None:
        if not stats["examples"]:
            return Outcome(
                "not_applicable",
                message="no run had a judged sample (after T the safety constraint was active throughout)",
                statistics=stats,
            )
        w = sv.get("worst") or stats["search"].get("worst")
        note = footing(used) + ("" if w is None else f"; largest h_g there: {w['value']:.3g}") + no_bound
        return Outcome("holds", note=note, statistics=stats)
    note = f"{sv['failures']}/{sv['examples']} of the scenario's own cases miss the goal after T; {footing(used)}"
    note += no_bound
    return Outcome("fails", counterexample=found, cause=_cause(found), note=note, statistics=stats)
