"""``input_bounds``: (28b) — every input the controller outputs lies in U.

The QP's answer at sampled ``(x, t)`` and every sample of the closed-loop runs (fallback inputs
included) must have ``max_i (A_u u - b_u)_i / (1 + |b_u,i|) <= tol``. Findings: ``"input rows missing:
[...]"``, ``"input rows loosened: [...]"`` (the QP lacks, switched off or loosened a row of U:
:func:`input_row_status`), ``"solver accuracy: <name>"``, ``"fallback input"``.

A Monte Carlo stage over the initial set (:func:`~ptzcbf_bench.verify.optimise.bound_stage`) bounds the
probability that a run's ``max_input_violation`` exceeds ``tol``; a violating draw becomes a finding
only when the check's own run leaves U there too.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, input_violation, property_check
from ptzcbf_bench.verify.findings import find_points, find_runs, merge_findings
from ptzcbf_bench.verify.optimise import bound_note, bound_stage
from ptzcbf_bench.verify.strategies import case_states

__all__ = ["describe_rows", "input_bounds", "input_row_status", "missing_input_rows"]


def input_row_status(method: Method, qp: QP) -> dict[str, dict[str, Any]]:
    """How each row of U appears in the QP: present, tightened, loosened, switched off or missing.

    A QP row encodes U's row ``A_u,i u <= b_u,i`` when its input coefficients are a positive
    multiple ``c A_u,i`` and its slack coefficients are 0; its bound is then ``b / c``. The QP's
    row of the same name is the one judged when there is one (so a row whose direction changed
    is missing, not matched by chance to a state-dependent row); else every row of the QP.

    Parameters
    ----------
    method : Method
        The method whose spec declares U.
    qp : QP
        One QP it built.

    Returns
    -------
    dict
        Per row name of U: ``status`` (``"present"``, ``"tightened"``, ``"loosened"``,
        ``"switched off"``: the row is there with ``b = +inf``, ``"missing"``: no row has its
        direction), ``row`` (the QP's row name, or ``""``), ``bound`` (the QP's bound on
        ``A_u,i u``; ``inf`` when switched off or missing), ``declared`` (``b_u,i``) and
        ``percent`` (``100 (bound - b_u,i) / max(|b_u,i|, 1e-12)``; 0 when present).
        A row encoded twice counts by its tightest active copy.
    """
    U = method.spec.inputs
    m = method.system.m
    out: dict[str, dict[str, Any]] = {}
    for i, name in enumerate(U.row_names):
        a = np.asarray(U.A_u[i], dtype=np.float64)
        want = float(U.b_u[i])
        n2 = float(a @ a)
        best: tuple[float, str] | None = None
        off = ""
        named = [j for j in range(qp.n_rows) if qp.row_names[j] == name]
        for j in named or range(qp.n_rows):
            row = qp.A[j]
            if n2 == 0.0 or np.any(row[m:] != 0.0):
                continue
            c = float(row[:m] @ a) / n2
            if c <= 0.0 or not np.allclose(row[:m], c * a, rtol=1e-12, atol=0.0):
                continue
            if not np.isfinite(qp.b[j]):
                off = off or qp.row_names[j]
                continue
            bound = float(qp.b[j]) / c
            if best is None or bound < best[0]:
                best = (bound, qp.row_names[j])
        if best is None:
            status, row, bound = ("switched off", off, np.inf) if off else ("missing", "", np.inf)
            pct = np.inf
        else:
            bound, row = best
            pct = 100.0 * (bound - want) / max(abs(want), 1e-12)
            if np.isclose(bound, want, rtol=1e-12, atol=1e-12):
                status, pct = "present", 0.0
            else:
                status = "loosened" if bound > want else "tightened"
        out[name] = {"status": status, "row": row, "bound": bound, "declared": want, "percent": float(pct)}
    return out


def missing_input_rows(method: Method, qp: QP) -> list[str]:
    """Rows of U that the QP does not enforce: missing, switched off or loosened (see :func:`input_row_status`)."""
    return [
        n for n, s in input_row_status(method, qp).items() if s["status"] in ("missing", "switched off", "loosened")
    ]


def describe_rows(status: dict[str, dict[str, Any]], names: list[str] | None = None) -> str:
    """``"'input_upper' loosened by 10% (bound 4455 vs declared 4050)"``, one per row not present as declared."""
    parts = []
    for n, s in status.items():
        if (names is not None and n not in names) or s["status"] == "present":
            continue
        if s["status"] in ("loosened", "tightened"):
            parts.append(
                f"{n!r} {s['status']} by {abs(s['percent']):.3g}% (QP row {s['row']!r} bounds it at "
                f"{s['bound']:.6g}, U declares {s['declared']:.6g})"
            )
        elif s["status"] == "switched off":
            parts.append(f"{n!r} switched off (QP row {s['row']!r} has b = +inf)")
        else:
            parts.append(f"{n!r} missing (no QP row has its direction)")
    return "; ".join(parts)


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
        details={"u": u.tolist(), "solver_status": sol.status.value, **_rows(method, qp)},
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
        **_rows(rec.method, qp),
        steps_outside=int(np.sum(viol > tol)),
        fallback=bool(rec.status[k] != "optimal"),
    )
    ev.signature = _signature(ctx, ev)
    return ev


def _rows(method: Method, qp: QP) -> dict[str, Any]:
    status = input_row_status(method, qp)
    missing = [n for n, s in status.items() if s["status"] in ("missing", "switched off", "loosened")]
    return {"missing_rows": missing, "input_rows": status}


def _signature(ctx: CheckContext, ev: Evaluation) -> str:
    d = ev.details
    if not ev.failed:
        return ""
    if d.get("missing_rows"):
        st = d.get("input_rows", {})
        loose = [n for n in d["missing_rows"] if st.get(n, {}).get("status") == "loosened"]
        gone = [n for n in d["missing_rows"] if n not in loose]
        return "; ".join(
            ([f"input rows missing: {gone}"] if gone else []) + ([f"input rows loosened: {loose}"] if loose else [])
        )
    return "fallback input" if d.get("fallback") else f"solver accuracy: {ctx.solver_name}"


def _cause(ctx: CheckContext, ev: Evaluation) -> str:
    d = ev.details
    if d.get("missing_rows"):
        st = d.get("input_rows")
        if not st:
            return f"the method's QP lacks (or switched off) U's row(s) {d['missing_rows']}: nothing bounds the input"
        return (
            f"the method's QP lacks or loosens U's row(s): {describe_rows(st, d['missing_rows'])}; "
            f"the answer u = {d['u']} leaves U by {ev.value:.3g} (scaled)"
        )
    if d.get("fallback"):
        return "a fallback input (the last applied one) left U"
    return (
        f"the QP contains every row of U but {ctx.solver_name}'s answer u = {d['u']} violates one by "
        f"{ev.value:.3g} (scaled) — a solver accuracy effect, within the independent check's tolerance"
    )


def column_margin(frame: Any, column: str, tol: float) -> Any:
    """``tol - frame[column]`` per run of the shared draws (a NaN counts as a violation).

    None when the runs lack the column (e.g. an input set without rows, or runs not from the batch engine).
    """
    if column not in frame or frame[column].isna().all():
        return None
    return tol - np.asarray(frame[column], dtype=np.float64)


@property_check(
    "input_bounds", claim="A_u u <= b_u + tol (1 + |b_u|) at every step and every QP answer", reference="(28b)"
)
def input_bounds(ctx: CheckContext, tol: float = 1e-7) -> Outcome:
    strat = case_states(ctx.scenario, where="anywhere", case_of=ctx.case, box=ctx.box)
    p_found, p_stats = find_points(ctx, strat, lambda e: _point(ctx, e, tol))
    r_found, r_stats = find_runs(ctx, lambda o: _run(ctx, o, tol))
    bound, sampled = bound_stage(
        ctx,
        lambda o: _run(ctx, o, tol),
        margin_of=lambda f: column_margin(f, "max_input_violation", tol),
        event="max scaled violation > tol",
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
