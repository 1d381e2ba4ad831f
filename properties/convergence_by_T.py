"""``convergence_by_T``: Theorem 1 — h_g(x(t)) <= eps from t = T on, while no row is switched off.

Each example is a closed-loop run. The judged samples are those with ``t >= T``
at which the method keeps every QP row on (a safety-priority switch such as
PT-ZCBF's ``s_bar`` drops the stability row on purpose; the claim is not made
there). The quantity is ``max h_g`` over them, which must stay ``<= eps``
(``eps`` defaults to the spec's ``extras["goal_eps"]``, else 0.01: ``|v_f - v_d| <= 0.1``
for the ACC). A run with no judged sample says nothing. The first entry time into
``{h_g <= eps}`` is recorded.
"""

# ruff: noqa: N999 - the module is named by its registry key, like every property
from __future__ import annotations

import numpy as np

from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, check_runs, property_check, tight_rows

__all__ = ["convergence_by_T", "judged_mask"]


def judged_mask(t: np.ndarray, rows_off: np.ndarray, T: float) -> np.ndarray:
    """Samples with ``t >= T`` (to rounding) and every row on."""
    return (t >= T * (1 - 1e-12)) & ~rows_off.any(axis=1)


def _eval(ctx: CheckContext, overrides: dict[str, float], eps: float | None) -> Evaluation | None:
    rec = ctx.run(overrides)
    spec = rec.case.spec
    e = float(spec.extras.get("goal_eps", 0.01)) if eps is None else float(eps)
    t = rec.traj.t
    judged = judged_mask(t, rec.rows_off, spec.T)
    if not judged.any():
        return None
    h = np.where(judged, rec.h_g, -np.inf)
    k = int(np.argmax(h))
    inside = np.flatnonzero(rec.h_g <= e)
    idx_T = np.flatnonzero(t >= spec.T * (1 - 1e-12))
    slack = {n: float(rec.z[k, i]) for i, n in enumerate(rec.method.var_names) if i >= rec.method.system.m}
    return rec.evaluation(
        k,
        failed=bool(h[k] > e),
        quantity="max h_g over t >= T (rows on)",
        value=float(h[k]),
        threshold=e,
        entry_time=float(t[inside[0]]) if inside.size else None,
        h_g_at_T=float(rec.h_g[idx_T[0]]) if idx_T.size else None,
        judged_samples=int(judged.sum()),
        judged_until=float(t[np.flatnonzero(judged)[-1]]),
        tight_rows=tight_rows(rec.qps[k], rec.z[k]),
        slacks=slack,
    )


def _cause(ev: Evaluation) -> str:
    d = ev.details
    tight = d.get("tight_rows", [])
    inputs = [r for r in tight if r.startswith("input")]
    parts = [f"h_g = {ev.value:.4g} > {ev.threshold:g} at t = {ev.time:.4g} s (entry time {d.get('entry_time')})"]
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
    claim="h_g(x(t)) <= eps for t >= T while every QP row is on (the safety switch inactive)",
    reference="Thm 1",
    applies=_applies,
)
def convergence_by_T(ctx: CheckContext, eps: float | None = None) -> Outcome:
    found, stats = check_runs(ctx, lambda o: _eval(ctx, o, eps))
    sv = stats["survey"]
    if found is None:
        if not stats["examples"]:
            return Outcome(
                "not_applicable", message="no run had a judged sample (every row on after T)", statistics=stats
            )
        w = sv.get("worst") or stats["search"].get("worst")
        note = "" if w is None else f"largest h_g after T with every row on: {w['value']:.3g}"
        return Outcome("holds", note=note, statistics=stats)
    note = f"{sv['failures']}/{sv['examples']} of the scenario's own cases miss the goal after T"
    return Outcome("fails", counterexample=found, cause=_cause(found), note=note, statistics=stats)
