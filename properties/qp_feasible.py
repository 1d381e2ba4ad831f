"""``qp_feasible``: Lemma 3 — the QP has a feasible point at every (x, t), and the solver finds it.

At each sampled ``(x, t)`` in S_s (inside, near and on its boundary) a *certificate* is built before
the solver is asked: Lemma 3's point for QPs of form (28) (:func:`lemma3_point`), else a phase-1 LP
``min s`` s.t. ``A z - b <= s (1 + |b|)``, accepted only after the independent row check. Certified
and the solver fails: a **solver** failure; no certificate (``s* > 0``): a **method** failure. The
runs' rejected steps are classified the same way, as they happened in the run's solver session.

A method-infeasible cause says how the QP encodes U where it differs from the declaration
(:func:`~ptzcbf_bench.properties.input_bounds.input_row_status`). Every distinct finding is reported
with its own counterexample (signatures ``"method infeasible: rows [...]"``, ``"solver failure:
<solver>"``, ``"solver failure on a nearly infeasible QP: <solver>"``).

``certify=True`` (``ptzcbf-bench verify --certify``) decides feasibility on the whole declared box and
``t`` in ``[0, T)`` (:mod:`ptzcbf_bench.verify.certify_feasible`); ``box``, ``min_width``, ``budget_s``
as for ``control_sharing``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.properties.control_sharing import best_safety_rate, describe_input
from ptzcbf_bench.properties.input_bounds import describe_rows, input_row_status
from ptzcbf_bench.verify import ground_truth
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, SearchStats, property_check
from ptzcbf_bench.verify.diagnose import phase1, row_violation
from ptzcbf_bench.verify.evaluation import Finding
from ptzcbf_bench.verify.findings import find_points, merge_findings
from ptzcbf_bench.verify.strategies import case_states

__all__ = ["certificate", "lemma3_point", "phase1", "qp_feasible"]

CERT_TOL = 1e-9
"""Scaled row violation a certificate may have."""
INFEASIBLE_TOL = 1e-7
"""LP optimum ``s*`` above which the QP counts as infeasible (HiGHS' own tolerance)."""
HUGE = 1e6
"""A QP whose smallest certificate has ``|z|_inf > HUGE (1 + |b|_inf)`` counts as nearly infeasible."""


def lemma3_point(method: Method, qp: QP) -> FloatArray | None:
    """Lemma 3's feasible point for a QP of form (28), built from its rows; None if not of that form."""
    names = qp.var_names
    rows = qp.row_names
    if "delta1" not in names or "delta2" not in names or "safety" not in rows or "stability" not in rows:
        return None
    m = method.system.m
    U = method.spec.inputs
    i1, i2 = names.index("delta1"), names.index("delta2")
    rs, rg = rows.index("safety"), rows.index("stability")
    a_s, b_s = qp.A[rs], qp.b[rs]
    a_g, b_g = qp.A[rg], qp.b[rg]
    z = np.zeros(qp.n_vars)
    if U.lower is not None and U.upper is not None:
        u_bar = 0.5 * (U.lower + U.upper)
    else:
        from scipy.optimize import linprog

        res = linprog(np.zeros(m), A_ub=U.A_u, b_ub=U.b_u, bounds=[(None, None)] * m, method="highs")
        if res.status != 0:
            return None
        u_bar = np.asarray(res.x)
    coef2 = a_s[i2]
    z[:m] = u_bar
    if not np.isfinite(b_s):
        z[i2] = 0.0
    elif coef2 == 0.0:  # h_s = 0: Assumption 2's input and delta2 = 0, as in (37)
        lg = a_s[:m]
        if U.lower is not None and U.upper is not None:
            z[:m] = np.where(lg > 0, U.lower, np.where(lg < 0, U.upper, u_bar))
        z[i2] = 0.0
    else:  # (34): the safety row with equality
        with np.errstate(over="ignore"):  # a subnormal h_s: the certificate is then inf, and rejected
            z[i2] = (b_s - a_s[:m] @ u_bar) / coef2
    if np.isfinite(b_g):  # (35)/(36): the stability row with equality
        if a_g[i1] == 0.0:
            return None
        z[i1] = (b_g - a_g[:m] @ z[:m] - a_g[i2] * z[i2]) / a_g[i1]
    return z


def certificate(method: Method, qp: QP) -> dict[str, Any]:
    """A verified feasible point, or the LP's evidence that none exists.

    Returns ``{"status": "feasible" | "infeasible" | "undecided", "by": "lemma3" | "lp",
    "z", "violation", "s_star", "conflict", "huge"}``.
    """
    z3 = lemma3_point(method, qp)
    v3 = row_violation(qp, z3) if z3 is not None else np.inf
    if z3 is not None and v3 <= CERT_TOL:
        return {"status": "feasible", "by": "lemma3", "z": z3, "violation": v3, **_huge(qp, z3)}
    s, z, conflict = phase1(qp)
    out: dict[str, Any] = {"s_star": s, "conflict": conflict, "lemma3_applies": z3 is not None}
    v = row_violation(qp, z) if z is not None else np.inf
    if z is not None and v <= CERT_TOL:
        return {**out, "status": "feasible", "by": "lp", "z": z, "violation": v, **_huge(qp, z)}
    if np.isfinite(s) and s > INFEASIBLE_TOL:
        return {**out, "status": "infeasible", "by": "lp", "z": z}
    return {**out, "status": "undecided", "by": "lp", "z": z}


def min_norm_point(qp: QP) -> FloatArray | None:
    """The feasible point of smallest ``|z|_inf`` (an LP), None if the LP fails."""
    from scipy.optimize import linprog

    act = np.flatnonzero(np.isfinite(qp.b))
    nz = qp.n_vars
    c = np.zeros(nz + 1)
    c[-1] = 1.0
    eye = np.eye(nz)
    A_ub = np.vstack(
        [
            np.hstack([qp.A[act], np.zeros((act.size, 1))]),
            np.hstack([eye, -np.ones((nz, 1))]),
            np.hstack([-eye, -np.ones((nz, 1))]),
        ]
    )
    b_ub = np.concatenate([qp.b[act], np.zeros(2 * nz)])
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=[(None, None)] * nz + [(0.0, None)], method="highs")
    return None if res.status != 0 or res.x is None else np.asarray(res.x[:nz])


def _huge(qp: QP, z: FloatArray) -> dict[str, Any]:
    b = qp.b[np.isfinite(qp.b)]
    lim = HUGE * (1.0 + float(np.abs(b).max(initial=0.0)))
    size = float(np.abs(z).max(initial=0.0))
    if size > lim:  # the certificate at hand is large: is there a small one?
        z_min = min_norm_point(qp)
        if z_min is not None and row_violation(qp, z_min) <= CERT_TOL:
            size = min(size, float(np.abs(z_min).max(initial=0.0)))
    return {"huge": bool(size > lim), "z_norm": size}


def _classify(cert: dict[str, Any], solved: bool, **info: Any) -> dict[str, Any]:
    """The certificate's evidence, ``info`` and ``kind``: ok / method / solver / near_infeasible / undecided."""
    out: dict[str, Any] = {"certificate": cert["status"], "certified_by": cert["by"], **info}
    if "s_star" in cert:
        out["lp_s_star"] = cert["s_star"]
    if cert["status"] == "infeasible":
        out["conflicting_rows"] = cert.get("conflict", [])
        kind = "method"
    elif cert["status"] == "undecided":
        kind = "undecided"
    elif solved:
        kind = "ok"
    else:
        out["certificate_z"] = np.asarray(cert["z"]).tolist()
        out["certificate_norm"] = cert.get("z_norm")
        kind = "near_infeasible" if cert.get("huge") else "solver"
    out["kind"] = kind
    return out


def _signature(ctx: CheckContext, info: dict[str, Any]) -> str:
    kind = info["kind"]
    if kind == "solver":
        return f"solver failure: {ctx.solver_name}"
    if kind == "near_infeasible":
        return f"solver failure on a nearly infeasible QP: {ctx.solver_name}"
    if kind == "method":
        return f"method infeasible: rows {info.get('conflicting_rows', [])}"
    return ""


def _point_eval(ctx: CheckContext, example: Any) -> Evaluation | None:
    overrides, x, t = example
    method = ctx.method(overrides)
    qp, sol = ctx.solve(method, x, t)
    info = _classify(
        certificate(method, qp),
        sol.found,
        solver_status=sol.status.value,
        solver_claimed=sol.claimed.value,
        solver_raw=sol.raw_status,
        h_s=float(method.spec.safe.value(x)),
    )
    if info["kind"] == "undecided":
        return None
    failed = info["kind"] != "ok"
    value = 1.0 if info["kind"] in ("solver", "near_infeasible") else float(info.get("lp_s_star", -1.0))
    quantity = {
        "solver": "solver failure on a certified-feasible QP",
        "near_infeasible": "solver failure on a nearly infeasible QP",
    }.get(info["kind"], "LP phase-1 s* (infeasibility)")
    ev = Evaluation(failed, quantity, value, 0.0, state=x, time=t, parameters=dict(overrides), details=info)
    ev.signature = _signature(ctx, info) if failed else ""
    return ev


def _step_info(ctx: CheckContext, rec: Any, k: int) -> dict[str, Any]:
    """A rejected closed-loop step judged as it happened: the run's own status, the QP's certificate.

    The solve is not repeated on a fresh solver: the step failed in the session's state (warm
    start, history), and a fresh solve that succeeds would hide an intermittent solver failure.
    """
    return _classify(
        certificate(rec.method, rec.qps[k]),
        False,
        solver_status=str(rec.status[k]),
        solver_claimed=str(rec.claimed[k]),
        h_s=float(rec.method.spec.safe.value(rec.traj.x[k])),
        judged_in="the run's solver session",
    )


def _run_evals(ctx: CheckContext, overrides: dict[str, float]) -> list[Evaluation]:
    """One evaluation per kind of rejected step of the run (its first such step), or one passing evaluation."""
    rec = ctx.run(overrides)
    bad = np.flatnonzero(rec.status != "optimal")
    kinds: dict[str, int] = {}
    first: dict[str, tuple[int, dict[str, Any]]] = {}
    for k in bad:
        info = _step_info(ctx, rec, int(k))
        kinds[info["kind"]] = kinds.get(info["kind"], 0) + 1
        if info["kind"] != "undecided":
            first.setdefault(_signature(ctx, info), (int(k), info))
    n_fail = sum(v for k, v in kinds.items() if k != "undecided")
    out = []
    for sig, (k0, info) in first.items():
        ev = rec.evaluation(
            k0,
            failed=True,
            quantity="steps without an accepted QP solution",
            value=kinds[info["kind"]],
            threshold=0.0,
            kinds=kinds,
            **info,
        )
        ev.signature = sig
        out.append(ev)
    if not out:
        out.append(
            rec.evaluation(
                0, failed=False, quantity="steps without an accepted QP solution", value=n_fail, threshold=0.0
            )
        )
    return out


def _cause(ctx: CheckContext, ev: Evaluation) -> str:
    d = ev.details
    kind = d.get("kind")
    if kind == "solver":
        raw = f", raw {d['solver_raw']!r}" if "solver_raw" in d else ""
        where = f" at step t = {ev.time:.4g} s of a closed-loop run (as it happened there)" if "judged_in" in d else ""
        return (
            f"solver failure, not a method failure: {ctx.solver_name} returned {d['solver_status']} "
            f"(claimed {d['solver_claimed']}{raw}) on a QP certified feasible by {d['certified_by']}{where}"
        )
    if kind == "near_infeasible":
        return (
            f"the QP is nearly infeasible: its smallest feasible point has |z| = {d['certificate_norm']:.3g} "
            f"(h_s = {d['h_s']:.3g}); {ctx.solver_name} returned {d['solver_status']}"
        )
    case = ctx.case(ev.parameters if ev.kind == "state" else {k: v for k, v in ev.parameters.items() if k != "x0"})
    assert ev.state is not None
    s_star = d.get("lp_s_star", float("nan"))
    msg = f"the QP is infeasible (LP s* = {s_star:.3g}; rows in conflict: {d.get('conflicting_rows', [])})"
    t = float(ev.time if ev.time is not None else 0.0)
    rows = describe_rows(input_row_status(ctx.method_for(case), ctx.method_for(case).build(np.asarray(ev.state), t)))
    if rows:  # the QP does not encode U as declared: say how, rather than leave "input_upper" to read as U's
        msg += f"; U's rows in this QP: {rows}"
    if abs(d.get("h_s", 1.0)) <= 1e-9:
        r, u, _, _ = best_safety_rate(case.system, case.spec, np.asarray(ev.state))
        msg += (
            f": on h_s = 0 the safety row loses its delta2 term and Assumption 2 fails "
            f"(best input {describe_input(case.spec.inputs, u, case.system.input_names)} gives dh_s/dt = {r:+.4g}), "
            f"so Lemma 3's boundary case does not apply"
        )
    return msg


@property_check(
    "qp_feasible",
    claim="the QP has a feasible point at every sampled (x, t) and the solver's answer satisfies every row; "
    "a solver that fails on a certified-feasible QP is a solver failure",
    reference="Lemma 3",
)
def qp_feasible(
    ctx: CheckContext,
    certify: bool = False,
    box: Any = None,
    min_width: float | None = None,
    budget_s: float | None = None,
) -> Outcome:
    if certify:
        from ptzcbf_bench.verify.certify_feasible import certify_qp_feasible

        return certify_qp_feasible(ctx, box=box, min_width=min_width, budget_s=budget_s)
    strat = case_states(ctx.scenario, where="safe", case_of=ctx.case, box=ctx.box)
    findings, stats = find_points(ctx, strat, lambda e: _point_eval(ctx, e))
    runs = SearchStats()
    label = ground_truth.wrap(lambda ev: ev)  # the runs' rejected steps get the label as the sampled states do
    for o in ctx.sweep_overrides(ctx.survey_limit()):
        evs = [e for e in map(label, _run_evals(ctx, o)) if e is not None]
        runs.examples += 1
        runs.failures += int(any(e.failed for e in evs))
        for e in evs:
            if e.failed:
                runs.by_signature[e.signature] = runs.by_signature.get(e.signature, 0) + 1
                w = runs.worst_by_signature.get(e.signature)
                if w is None or e.value > w.value:
                    runs.worst_by_signature[e.signature] = e
    statistics: dict[str, Any] = {**stats, "runs": runs.to_dict()}
    run_findings = [Finding(sig, ev, runs.by_signature[sig]) for sig, ev in runs.worst_by_signature.items()]
    findings = merge_findings(findings, run_findings)
    if not findings:
        return Outcome(
            "holds",
            note=f"certified and solved at {stats['examples']} states; runs: {runs.examples}",
            statistics=statistics,
        )
    for f in findings:
        f.cause = _cause(ctx, f.evaluation)
    note = (
        f"fails at {stats['failures']}/{stats['examples']} sampled states; "
        f"{runs.failures}/{runs.examples} runs had steps without an accepted solution"
    )
    if len(findings) > 1:
        note += f"; {len(findings)} distinct findings: " + "; ".join(f"{f.signature} ({f.count})" for f in findings)
    return Outcome("fails", note=note, statistics=statistics, findings=findings)
