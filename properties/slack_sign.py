"""``slack_sign``: Theorem 3's premise — the goal slack delta1*(x) <= 0 for x in S_s.

Measured at sampled ``(x, t)`` in S_s and along the closed-loop runs: the fraction of places where
it fails and what binds there. The slack is the method's variable named by its class attribute
``goal_slack`` (default ``"delta1"``); methods without it are not applicable. Findings are grouped
by :func:`slack_signature`. A Monte Carlo stage over the initial set
(:func:`~ptzcbf_bench.verify.optimise.bound_stage`) bounds the probability of ``<slack>* > tol`` at a
found solve; a violating draw becomes a finding only when the check's own run confirms it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.properties.input_bounds import column_margin
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, property_check, tight_rows
from ptzcbf_bench.verify.findings import find_points, find_runs, merge_findings
from ptzcbf_bench.verify.optimise import bound_note, bound_stage
from ptzcbf_bench.verify.strategies import case_states

__all__ = ["goal_slack", "slack_sign", "slack_signature"]


def goal_slack(ctx: CheckContext) -> str:
    return str(getattr(ctx.method_cls, "goal_slack", "delta1"))


def _point(ctx: CheckContext, example: Any, tol: float) -> Evaluation | None:
    overrides, x, t = example
    method = ctx.method(overrides)
    qp, sol = ctx.solve(method, x, t)
    if not sol.found:
        return None
    i = method.var_names.index(goal_slack(ctx))
    d1 = float(sol.z[i])
    ev = Evaluation(
        d1 > tol,
        f"{goal_slack(ctx)}*",
        d1,
        tol,
        state=x,
        time=t,
        parameters=dict(overrides),
        details={"z": sol.z.tolist(), "tight_rows": tight_rows(qp, sol.z), "h_s": float(method.spec.safe.value(x))},
    )
    ev.signature = slack_signature(goal_slack(ctx), ev.details["tight_rows"]) if ev.failed else ""
    return ev


def slack_signature(slack: str, tight: list[str]) -> str:
    """What binds where the slack is positive: the input rows at their bound, else the safety row, else nothing."""
    inputs = [r for r in tight if r.startswith("input")]
    if inputs:
        return f"{slack} > 0: input saturated ({', '.join(inputs)})"
    if "safety" in tight:
        return f"{slack} > 0: safety row active"
    return f"{slack} > 0: no input bound active"


def _run(ctx: CheckContext, overrides: dict[str, float], tol: float) -> Evaluation | None:
    rec = ctx.run(overrides)
    i = rec.method.var_names.index(goal_slack(ctx))
    d1 = np.where(rec.status == "optimal", rec.z[:, i], -np.inf)
    if not np.isfinite(d1).any():
        return None
    k = int(np.argmax(d1))
    bad = d1 > tol
    sat = np.array(
        [any(r.startswith("input") for r in tight_rows(rec.qps[int(j)], rec.z[j])) for j in np.flatnonzero(bad)]
    )
    ev = rec.evaluation(
        k,
        failed=bool(bad.any()),
        quantity=f"max_t {goal_slack(ctx)}*",
        value=float(d1[k]),
        threshold=tol,
        fraction_of_steps=float(bad.mean()),
        steps_positive=int(bad.sum()),
        positive_while_input_saturated=int(sat.sum()) if sat.size else 0,
        tight_rows=tight_rows(rec.qps[k], rec.z[k]),
    )
    ev.signature = slack_signature(goal_slack(ctx), ev.details["tight_rows"]) if ev.failed else ""
    return ev


def _cause(ev: Evaluation) -> str:
    tight = ev.details.get("tight_rows", [])
    inputs = [r for r in tight if r.startswith("input")]
    if inputs:
        return (
            f"{ev.quantity} = {ev.value:.4g} > 0 while the input saturates ({', '.join(inputs)} active): "
            f"the stability row cannot hold within U, so the QP relaxes it"
        )
    if "safety" in tight:
        return f"{ev.quantity} = {ev.value:.4g} > 0 while the safety row is active: safety and stability conflict"
    return (
        f"{ev.quantity} = {ev.value:.4g} > 0 with no input bound active: the soft stability row is traded "
        f"against the input cost (finite weight w1, q = 0), so delta1* > 0 wherever h_g > 0 and it binds"
    )


def _applies(ctx: CheckContext) -> str | None:
    name = goal_slack(ctx)
    if name not in ctx.method().var_names:
        return f"the method has no goal slack variable {name!r} (set its class attribute goal_slack)"
    return None


@property_check(
    "slack_sign",
    claim="delta1*(x) <= tol for sampled x in S_s and along runs (Theorem 3's premise)",
    reference="Thm 3 premise",
    applies=_applies,
)
def slack_sign(ctx: CheckContext, tol: float = 1e-6) -> Outcome:
    strat = case_states(ctx.scenario, where="safe", case_of=ctx.case, box=ctx.box)
    seen: list[Evaluation | None] = []

    def point(e: Any) -> Evaluation | None:
        seen.append(_point(ctx, e, tol))
        return seen[-1]

    p_found, p_stats = find_points(ctx, strat, point)
    surveyed = [ev for ev in seen[: p_stats["examples"] + p_stats["vacuous"]] if ev is not None and ev.failed]
    saturated = sum(any(r.startswith("input") for r in ev.details["tight_rows"]) for ev in surveyed)
    p_stats["failures_input_saturated"] = saturated
    p_stats["failures_input_free"] = len(surveyed) - saturated
    r_found, r_stats = find_runs(ctx, lambda o: _run(ctx, o, tol))
    name = goal_slack(ctx)
    bound, sampled = bound_stage(
        ctx,
        lambda o: _run(ctx, o, tol),
        margin_of=lambda f: column_margin(f, f"max_{name}_found", tol),
        event=f"{name}* > tol",
    )
    stats: dict[str, Any] = {"points": p_stats, "runs": r_stats}
    if bound is not None:
        stats["bound"] = bound
    sv = r_stats["survey"]
    w = sv.get("worst") or {}
    note = (
        f"delta1* > {tol:g} at {p_stats['failures']}/{p_stats['examples']} sampled states of S_s "
        f"({p_stats['fraction_failed']:.0%}; input saturated at {saturated} of them); "
        f"{sv['failures']}/{sv['examples']} scenario runs have delta1* > 0, "
        f"max {w.get('value', float('nan')):.4g} at t = {w.get('time')}"
    ) + bound_note(bound)
    findings = merge_findings(p_found, r_found, sampled)
    if not findings:
        return Outcome("holds", note=note, statistics=stats)
    for f in findings:
        f.cause = _cause(f.evaluation)
    return Outcome("fails", note=note, statistics=stats, findings=findings)
