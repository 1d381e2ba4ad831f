"""``input_bounds``: (28b) — every input the controller outputs lies in U.

Two stages: the QP's answer at sampled ``(x, t)`` (anywhere in the sampling box,
near and on the boundary of S_s, times around T), and every sample of the
closed-loop runs (fallback inputs included). The quantity is the largest scaled
violation ``max_i (A_u u - b_u)_i / (1 + |b_u,i|)``, which must stay ``<= tol``.
The cause separates a method whose QP lacks (or switched off) a row of U from a
solver whose answer leaves U although the row is there, and from a held (fallback) input;
each is its own finding (signatures ``"input rows missing: [...]"``, ``"solver accuracy: <name>"``,
``"fallback input"``).

Over a scenario's initial set, a Monte Carlo stage (:func:`~ptzcbf_bench.verify.optimise.bound_stage`,
the context's shared draws through the batch engine) bounds the probability that a run's
``max_input_violation`` exceeds ``tol``; a violating draw becomes a finding only when the check's
own run (the context's solver) leaves U there too.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.verify.core import (
    CheckContext,
    Evaluation,
    Outcome,
    input_violation,
    property_check,
)
from ptzcbf_bench.verify.findings import find_points, find_runs, merge_findings
from ptzcbf_bench.verify.optimise import bound_note, bound_stage
from ptzcbf_bench.verify.strategies import case_states

__all__ = ["input_bounds", "missing_input_rows"]


def missing_input_rows(method: Method, qp: QP) -> list[str]:
    """Rows of U that the QP does not contain as an active row (``[A_u,i, 0] z <= b_u,i``)."""
    U = method.spec.inputs
    m = method.system.m
    act = np.isfinite(qp.b)
    missing = []
    for i, name in enumerate(U.row_names):
        want = np.zeros(qp.n_vars)
        want[:m] = U.A_u[i]
        hit = act & np.all(np.isclose(qp.A, want, rtol=1e-12, atol=0.0), axis=1)
        hit &= np.isclose(np.where(act, qp.b, 0.0), U.b_u[i], rtol=1e-12, atol=1e-12)
        if not hit.any():
            missing.append(name)
    return missing


def _point(ctx: CheckContext, example: Any, tol: float) -> Evaluation | None:
    overrides, x, t = example
    method = ctx.method(overrides)
    qp, sol = ctx.solve(method, x, t)
    if not sol.found:
        return None  # the controller would hold its last input: judged along the runs
    U = method.spec.inputs
    u = sol.z[: method.system.m]
    v = float(input_violation(U.A_u, U.b_u, u))
    ev = Evaluation(
        v > tol,
        "max_i (A_u u - b_u)_i / (1 + |b_u,i|)",
        v,
        tol,
        state=x,
        time=t,
        parameters=dict(overrides),
        details={"u": u.tolist(), "missing_rows": missing_input_rows(method, qp), "solver_status": sol.status.value},
    )
    ev.signature = _signature(ctx, ev)
    return ev


def _run(ctx: CheckContext, overrides: dict[str, float], tol: float) -> Evaluation | None:
    rec = ctx.run(overrides)
    U = rec.case.spec.inputs
    viol = input_violation(U.A_u, U.b_u, rec.traj.u)
    k = int(np.argmax(viol))
    qp = rec.qps[k]
    ev = rec.evaluation(
        k,
        failed=bool(viol[k] > tol),
        quantity="max_i (A_u u - b_u)_i / (1 + |b_u,i|)",
        value=float(viol[k]),
        threshold=tol,
        missing_rows=missing_input_rows(rec.method, qp),
        steps_outside=int(np.sum(viol > tol)),
        fallback=bool(rec.status[k] != "optimal"),
    )
    ev.signature = _signature(ctx, ev)
    return ev


def _signature(ctx: CheckContext, ev: Evaluation) -> str:
    d = ev.details
    if not ev.failed:
        return ""
    if d.get("missing_rows"):
        return f"input rows missing: {d['missing_rows']}"
    return "fallback input" if d.get("fallback") else f"solver accuracy: {ctx.solver_name}"


def _cause(ctx: CheckContext, ev: Evaluation) -> str:
    d = ev.details
    if d.get("missing_rows"):
        return f"the method's QP lacks (or switched off) U's row(s) {d['missing_rows']}: nothing bounds the input"
    if d.get("fallback"):
        return "a fallback input (the last applied one) left U"
    return (
        f"the QP contains every row of U but {ctx.solver_name}'s answer u = {d['u']} violates one by "
        f"{ev.value:.3g} (scaled) — a solver accuracy effect, within the independent check's tolerance"
    )


def _mc_margin(frame: Any, tol: float) -> Any:
    """``tol - max_input_violation`` per run of the shared draws; None when the runs lack it (an input set
    without rows, or runs not from the batch engine); a NaN (no finite input) counts as a violation."""
    if "max_input_violation" not in frame or frame["max_input_violation"].isna().all():
        return None
    return tol - np.asarray(frame["max_input_violation"], dtype=np.float64)


@property_check(
    "input_bounds", claim="A_u u <= b_u + tol (1 + |b_u|) at every step and every QP answer", reference="(28b)"
)
def input_bounds(ctx: CheckContext, tol: float = 1e-7) -> Outcome:
    strat = case_states(ctx.scenario, where="anywhere", case_of=ctx.case, box=ctx.box)
    p_found, p_stats = find_points(ctx, strat, lambda e: _point(ctx, e, tol))
    r_found, r_stats = find_runs(ctx, lambda o: _run(ctx, o, tol))
    bound, sampled = bound_stage(
        ctx, lambda o: _run(ctx, o, tol), margin_of=lambda f: _mc_margin(f, tol), event="max scaled violation > tol"
    )
    stats: dict[str, Any] = {"points": p_stats, "runs": r_stats}
    if bound is not None:
        stats["bound"] = bound
    findings = merge_findings(p_found, r_found, sampled)
    if not findings:
        worst = max(-(p_stats.get("worst_margin") or -tol) + tol, -(r_stats.get("worst_margin") or -tol) + tol)
        note = f"largest scaled violation seen: {worst:.3g}" + bound_note(bound)
        return Outcome("holds", note=note, statistics=stats)
    note = f"QP answers outside U at {p_stats['failures']}/{p_stats['examples']} sampled states"
    note += f"; {r_stats['survey']['failures']}/{r_stats['survey']['examples']} of the scenario's runs leave U"
    note += bound_note(bound)
    for f in findings:
        f.cause = _cause(ctx, f.evaluation)
    return Outcome("fails", note=note, statistics=stats, findings=findings)
