"""``forward_invariance``: Theorem 3 / Lemma 1 — closed-loop runs from x0 in S_s stay in S_s.

Each example is a closed-loop run; ``max_t h_s(x(t))`` must stay ``<= tol``. A run from outside S_s
says nothing; a run is judged up to its first sample outside ``Case.validity`` (the verdict says so).

At the first sample past the boundary the cause is diagnosed apart from the method
(:mod:`ptzcbf_bench.verify.diagnose`), in this order (:func:`_signature`):

1. the safety row switched off (``b = +inf``) or absent before the crossing;
2. the row does not encode ``L_f h_s + L_g h_s u <= -alpha(h_s)``: ``"safety row mismatch"`` /
   ``"safety row slackened"``;
3. solves failed on feasible QPs: ``"solver failure: <name>"``;
4. no input makes ``h_s`` decrease there: ``"assumption2 fails"``;
5. solves failed on infeasible QPs: ``"method infeasible: rows [...]"``;
6. else ``h_s`` grew between samples: ``"zero-order hold"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.properties.control_sharing import describe_input
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, RunRecord, property_check
from ptzcbf_bench.verify.diagnose import audit_safety_row, best_rate, describe_audit, safety_row
from ptzcbf_bench.verify.findings import find_runs, merge_findings
from ptzcbf_bench.verify.optimise import bound_stage, falsify_stage

__all__ = ["ORDER", "crossing_diagnosis", "forward_invariance"]

ORDER = ("safety row", "solver failure", "assumption2 fails", "method infeasible", "zero-order hold")
"""Signatures by severity: a fault in the QP's rows first, the scenario's assumption after, sampling last."""


def _off_scan(rec: RunRecord, k: int) -> dict[str, Any]:
    """Steps ``<= k`` at which the safety row was switched off (or the QP had none)."""
    i, _how = safety_row(rec.method, rec.qps[k], rec.traj.x[k])
    if i is None:
        return {"row_status": "absent", "rows": list(rec.qps[k].row_names)}
    off = np.flatnonzero(rec.rows_off[: k + 1, i])
    if off.size == 0:
        return {}
    xs = rec.traj.x[off]
    return {
        "row_status": "off",
        "row": rec.qps[k].row_names[i],
        "off_steps": int(off.size),
        "steps_before": int(k + 1),
        "off_t": [float(rec.traj.t[off[0]]), float(rec.traj.t[off[-1]])],
        "off_ranges": {n: [float(xs[:, j].min()), float(xs[:, j].max())] for j, n in enumerate(rec.traj.state_names)},
    }


def crossing_diagnosis(rec: RunRecord, tol: float, solver: str = "the solver") -> dict[str, Any]:
    """What happened where ``h_s`` first exceeded ``tol``: rows, solves, rates; ``signature`` names it."""
    h = rec.h_s
    over = np.flatnonzero(h > tol)
    if over.size == 0:
        return {}
    k = int(over[0])
    kb = max(k - 1, 0)
    case = rec.case
    x, u = rec.traj.x[kb], rec.traj.u[kb]
    r, u_best, lf, lg = best_rate(case.system, case.spec, x)
    U = case.spec.inputs
    rej = rec.rejected()
    d: dict[str, Any] = {
        "first_crossing_t": float(rec.traj.t[k]),
        "t_before": float(rec.traj.t[kb]),
        "state_before_crossing": x.tolist(),
        "h_s_before": float(h[kb]),
        "applied_u": u.tolist(),
        "applied_u_at_bound": bool(np.any(U.A_u @ u >= U.b_u - 1e-7 * (1 + np.abs(U.b_u)))),
        "applied_dh_s_dt": lf + float(lg @ u),
        "best_dh_s_dt": float(r),
        "best_u": describe_input(U, u_best, case.system.input_names),
        "solver_status_before": str(rec.status[kb]),
        "fallback_steps_before": int(np.sum(rec.status[: k + 1] != "optimal")),
        "solver_failures_before": sum(1 for s in rej.get("solver_steps", []) if s <= k),
        "method_failures_before": sum(1 for s in rej.get("method_steps", []) if s <= k),
    }
    scan = _off_scan(rec, kb)
    audit = {} if scan else audit_safety_row(rec.method, x, float(rec.traj.t[kb]), rec.qps[kb], rec.z[kb])
    d["row_audit"] = scan or audit
    d["signature"] = _signature(d, scan, audit, solver, rej.get("conflict", []))
    return d


def _signature(d: dict[str, Any], scan: dict[str, Any], audit: dict[str, Any], solver: str, conflict: list[str]) -> str:
    st = scan["row_status"] if scan else audit.get("status")
    if st in ("absent", "off"):
        return "safety row absent" if st == "absent" else "safety row switched off"
    if st in ("direction", "mismatch"):
        return "safety row mismatch"
    if st == "slackened":
        return "safety row slackened"
    if d["solver_failures_before"]:
        return f"solver failure: {solver}"
    if d["best_dh_s_dt"] >= 0:
        return "assumption2 fails"
    if d["method_failures_before"]:
        return f"method infeasible: rows {conflict}"
    return "zero-order hold"


def _eval(ctx: CheckContext, overrides: dict[str, float], tol: float, seen: dict[str, Any]) -> Evaluation | None:
    rec = ctx.run(overrides)
    if float(rec.case.spec.safe.value(rec.case.x0)) > 0:
        return None
    h = rec.h_s
    k = int(np.argmax(h))
    failed = bool(h[k] > tol)
    rej = rec.rejected() if (rec.status != "optimal").any() else {"solver": 0, "method": 0}
    seen[repr(sorted(overrides.items()))] = (rej["solver"], rej["method"], rec.stopped is not None)
    d = crossing_diagnosis(rec, tol, ctx.solver_name) if failed else {}
    sig = str(d.pop("signature", ""))
    if rec.stopped is not None:
        d["stopped"] = rec.stopped
    ev = rec.evaluation(k, failed=failed, quantity="max_t h_s", value=float(h[k]), threshold=tol, **d)
    ev.signature = sig
    return ev


def _cause(ev: Evaluation) -> str:
    d = ev.details
    if "first_crossing_t" not in d:
        return ""
    where = f"at the first crossing (t = {d['first_crossing_t']:.4g} s)"
    text = _row_cause(d, where) or _other_cause(d, where, ev.signature)
    if d.get("stopped"):
        s = d["stopped"]
        text += f"; the run is recorded up to t = {s['t']:.4g} s, where {s['limit']} stops holding (model not valid)"
    return text


def _row_cause(d: dict[str, Any], where: str) -> str:
    a = d.get("row_audit") or {}
    if a.get("row_status") == "absent":
        return f"the QP has no safety row before the crossing (rows: {a['rows']}) {where}"
    if a.get("row_status") == "off":
        rng = ", ".join(f"{n} in [{lo:.4g}, {hi:.4g}]" for n, (lo, hi) in a["off_ranges"].items())
        return (
            f"the safety row {a['row']!r} is absent at {a['off_steps']} of the {a['steps_before']} steps before "
            f"the crossing: switched off (b = +inf) for t in [{a['off_t'][0]:.4g}, {a['off_t'][1]:.4g}] s ({rng}); "
            f"{where} h_s went past 0"
        )
    return describe_audit(a, f"at t = {d['t_before']:.4g} s, the step before the first crossing")


def _other_cause(d: dict[str, Any], where: str, sig: str) -> str:
    if sig.startswith("solver failure"):
        return (
            f"{where}: {d['solver_failures_before']} solves before it failed on QPs that were feasible "
            f"({sig}; an LP phase 1 found a point), and the controller held its input"
        )
    if d["best_dh_s_dt"] >= 0:
        return (
            f"control_sharing fails here: {where} no input keeps h_s from growing — the best, "
            f"{d['best_u']}, gives dh_s/dt = {d['best_dh_s_dt']:+.4g}; the input bound is active "
            f"(Assumption 2 fails on the boundary, so Theorem 3 does not apply)"
        )
    if d["method_failures_before"]:
        n = d["method_failures_before"]
        return f"{where}: {n} QPs before it were infeasible ({sig}); the controller held its input"
    bound = " (the input at its bound, as the row allows)" if d["applied_u_at_bound"] else ""
    return (
        f"{where} the applied input gave dh_s/dt = {d['applied_dh_s_dt']:+.4g} at h_s = {d['h_s_before']:.3g}{bound}; "
        f"the safety row encodes L_f h_s + L_g h_s u <= -alpha(h_s) there (independent check): "
        f"h_s grew between samples (zero-order hold; see sampled_data_gap)"
    )


def _search_note(stats: dict[str, Any]) -> str:
    """The optimisation search and the Monte Carlo bound in words (empty when they did not run)."""
    out = ""
    opt = stats.get("optimisation") or {}
    if "simulations" in opt:
        first = opt["first_counterexample"]
        if first is None:
            out += f"; optimisation search: no counterexample in {opt['simulations']} simulations"
        else:
            verdict = "confirmed" if opt["confirmed"] else "not confirmed by the check's own run"
            out += f"; optimisation search: counterexample after {first} simulations ({verdict})"
    b = stats.get("bound")
    if b:
        out += f"; Monte Carlo over the initial set: {b['statement']}"
    return out


def _rejected_stats(seen: dict[str, Any]) -> dict[str, int]:
    vals = list(seen.values())
    return {
        "solver": sum(v[0] for v in vals),
        "method": sum(v[1] for v in vals),
        "runs_with_solver_failures": sum(1 for v in vals if v[0]),
        "runs_stopped_at_validity": sum(1 for v in vals if v[2]),
        "runs": len(vals),
    }


@property_check(
    "forward_invariance", claim="max_t h_s(x(t)) <= tol for closed-loop runs from x0 in S_s", reference="Thm 3, Lemma 1"
)
def forward_invariance(ctx: CheckContext, tol: float = 1e-6) -> Outcome:
    seen: dict[str, Any] = {}
    evaluate = lambda o: _eval(ctx, o, tol, seen)  # noqa: E731
    found, stats = find_runs(ctx, evaluate)
    opt, stats["optimisation"] = falsify_stage(ctx, evaluate, tol=tol)
    bound, sampled = bound_stage(ctx, evaluate, tol=tol)
    if bound is not None:
        stats["bound"] = bound
    rej = _rejected_stats(seen)
    stats["rejected_steps"] = rej
    extra = ""
    if rej["solver"] or rej["method"]:
        extra = f"; rejected steps: {rej['solver']} solver failures (QP feasible), {rej['method']} method failures"
    if rej["runs_stopped_at_validity"]:
        extra += f"; {rej['runs_stopped_at_validity']} runs cut at the model's validity limits"
    sv = stats["survey"]
    extra += _search_note(stats)
    if not found and not opt and not sampled:
        note = f"max h_s over {stats['examples']} runs: {-(stats['worst_margin'] or 0) + tol:.4g}"
        return Outcome("holds", note=note + extra, statistics=stats)
    note = f"{sv['failures']}/{sv['examples']} of the scenario's own cases leave S_s"
    if sv["worst"] is not None:
        note += f"; worst max h_s = {sv['worst']['value']:.4g} at {sv['worst']['parameters']}"
    findings = merge_findings(found, opt, sampled, order=ORDER)
    for f in findings:
        f.cause = _cause(f.evaluation)
    return Outcome("fails", note=note + extra, statistics=stats, findings=findings)
