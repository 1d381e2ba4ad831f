"""``forward_invariance``: Theorem 3 / Lemma 1 — closed-loop runs from x0 in S_s stay in S_s.

Each example is a closed-loop run of the scenario (its own cases, then a search
over its swept parameter); the quantity is ``max_t h_s(x(t))``, which must stay
``<= tol``. A run whose ``x0`` is outside S_s says nothing. At the first sample
past the boundary the cause is diagnosed: whether any input could still make
``h_s`` decrease there (Assumption 2), whether the input was at a bound, whether
the solve had failed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.properties.control_sharing import best_safety_rate, describe_input
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, RunRecord, check_runs, property_check

__all__ = ["crossing_diagnosis", "forward_invariance"]


def crossing_diagnosis(rec: RunRecord, tol: float) -> dict[str, Any]:
    """What happened where ``h_s`` first exceeded ``tol``: the state just before, the rates."""
    h = rec.h_s
    over = np.flatnonzero(h > tol)
    if over.size == 0:
        return {}
    k = int(over[0])
    kb = max(k - 1, 0)
    case = rec.case
    x = rec.traj.x[kb]
    r, u_best, lf, lg = best_safety_rate(case.system, case.spec, x)
    u = rec.traj.u[kb]
    rate = lf + float(np.asarray(lg) @ u)
    U = case.spec.inputs
    at_bound = bool(np.any(U.A_u @ u >= U.b_u - 1e-7 * (1 + np.abs(U.b_u))))
    return {
        "first_crossing_t": float(rec.traj.t[k]),
        "state_before_crossing": x.tolist(),
        "h_s_before": float(h[kb]),
        "applied_u": u.tolist(),
        "applied_u_at_bound": at_bound,
        "applied_dh_s_dt": rate,
        "best_dh_s_dt": float(r),
        "best_u": describe_input(U, u_best, case.system.input_names),
        "solver_status_before": str(rec.status[kb]),
        "fallback_steps_before": int(np.sum(rec.status[: k + 1] != "optimal")),
    }


def _eval(ctx: CheckContext, overrides: dict[str, float], tol: float) -> Evaluation | None:
    rec = ctx.run(overrides)
    if float(rec.case.spec.safe.value(rec.case.x0)) > 0:
        return None
    h = rec.h_s
    k = int(np.argmax(h))
    return rec.evaluation(
        k,
        failed=bool(h[k] > tol),
        quantity="max_t h_s",
        value=float(h[k]),
        threshold=tol,
        **crossing_diagnosis(rec, tol),
    )


def _cause(d: dict[str, Any]) -> str:
    if not d:
        return ""
    where = f"at the first crossing (t = {d['first_crossing_t']:.4g} s)"
    if d["best_dh_s_dt"] >= 0:
        return (
            f"control_sharing fails here: {where} no input keeps h_s from growing — the best, "
            f"{d['best_u']}, gives dh_s/dt = {d['best_dh_s_dt']:+.4g}; the input bound is active "
            f"(Assumption 2 fails on the boundary, so Theorem 3 does not apply)"
        )
    if d["fallback_steps_before"] > 0:
        return f"{where}: {d['fallback_steps_before']} solves had failed before (the controller held its input)"
    if d["applied_u_at_bound"]:
        return (
            f"{where} the input was at its bound while a better one existed (best dh_s/dt = {d['best_dh_s_dt']:+.4g}, "
            f"applied {d['applied_dh_s_dt']:+.4g}): the QP chose it (a method effect)"
        )
    return (
        f"{where} the applied input gave dh_s/dt = {d['applied_dh_s_dt']:+.4g} at h_s = {d['h_s_before']:.3g}: "
        f"h_s grew between samples (zero-order hold; see sampled_data_gap)"
    )


@property_check(
    "forward_invariance",
    claim="max_t h_s(x(t)) <= tol for closed-loop runs from x0 in S_s",
    reference="Thm 3, Lemma 1",
)
def forward_invariance(ctx: CheckContext, tol: float = 1e-6) -> Outcome:
    found, stats = check_runs(ctx, lambda o: _eval(ctx, o, tol))
    sv = stats["survey"]
    if found is None:
        return Outcome(
            "holds",
            note=f"max h_s over {stats['examples']} runs: {-(stats['worst_margin'] or 0) + tol:.4g}",
            statistics=stats,
        )
    note = f"{sv['failures']}/{sv['examples']} of the scenario's own cases leave S_s"
    if sv["worst"] is not None:
        note += f"; worst max h_s = {sv['worst']['value']:.4g} at {sv['worst']['parameters']}"
    return Outcome("fails", counterexample=found, cause=_cause(found.details), note=note, statistics=stats)
