"""``control_sharing``: Assumption 2 — on the boundary of S_s some u in U makes h_s decrease.

For every sampled ``x`` with ``h_s(x) = 0``, ``r*(x) = min_{u in U} L_f h_s + L_g h_s u`` exactly
(:func:`best_safety_rate`) must be ``< 0``: strict, so ``r* = 0`` fails, in both modes (the note
counts the failing samples with ``L_g h_s = 0`` and with ``r* = 0`` exactly). The verdict concerns
the system and spec only, the same for every method on one scenario.

``certify=True`` (``ptzcbf-bench verify --certify``) decides it on the whole declared box
(:mod:`ptzcbf_bench.verify.certify_sharing`): ``box`` overrides coordinates (``["v_f=0:40"]`` or
``{"v_f": (0, 40)}``), ``min_width`` is the smallest relative box width, ``budget_s`` the seconds of
branch and bound.

Findings are grouped by where the best input sits (:func:`sharing_signature`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.spec import InputSet, Spec, lie_derivatives
from ptzcbf_bench.model.system import ControlAffineSystem
from ptzcbf_bench.verify import ground_truth
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, property_check, search, survey
from ptzcbf_bench.verify.findings import group_findings
from ptzcbf_bench.verify.strategies import case_states

__all__ = ["best_safety_rate", "control_sharing", "describe_input", "sharing_signature"]


def best_safety_rate(
    system: ControlAffineSystem, spec: Spec, x: FloatArray
) -> tuple[float, FloatArray, float, FloatArray]:
    """``(r*, u*, L_f h_s, L_g h_s)``: the smallest ``dh_s/dt`` over ``u in U`` at ``x`` (n,).

    ``r* = -inf`` when ``U`` is unbounded along ``-L_g h_s``.
    """
    _, lf_arr, lg_arr = lie_derivatives(system, spec.safe, np.asarray(x, dtype=np.float64))
    lf = float(lf_arr)
    lg: FloatArray = np.asarray(lg_arr, dtype=np.float64).reshape(-1)
    U = spec.inputs
    if U.lower is not None and U.upper is not None:
        u: FloatArray = np.where(lg > 0, U.lower, np.where(lg < 0, U.upper, np.clip(0.0, U.lower, U.upper)))
        return lf + float(lg @ u), u, lf, lg
    from scipy.optimize import linprog

    res = linprog(lg, A_ub=U.A_u, b_ub=U.b_u, bounds=[(None, None)] * U.m, method="highs")
    if res.status == 3:
        return -np.inf, np.full(U.m, np.nan), lf, lg  # U unbounded along -L_g h_s
    u = np.asarray(res.x, dtype=np.float64)
    return lf + float(lg @ u), u, lf, lg


def _rows_at(U: InputSet, u: FloatArray, rtol: float) -> list[str]:
    """The rows of U that ``u`` (m,) sits on, to ``rtol (1 + |b_u|)``."""
    return [U.row_names[i] for i in np.flatnonzero(U.A_u @ u >= U.b_u - rtol * (1 + np.abs(U.b_u)))]


def describe_input(U: InputSet, u: FloatArray, names: tuple[str, ...], rtol: float = 1e-9) -> str:
    """``"u = -4046.6 (at input_lower)"``: the input and which rows of U it sits on."""
    vals = ", ".join(f"{n} = {v:.6g}" for n, v in zip(names, np.asarray(u).ravel()))
    on = _rows_at(U, u, rtol)
    return f"{vals}" + (f" (at {', '.join(on)})" if on else " (inside U)")


def sharing_signature(U: InputSet, u: FloatArray, lg: FloatArray, rtol: float = 1e-9) -> str:
    """Where Assumption 2 fails: ``L_g h_s = 0`` (no input acts), else the rows of U the best input sits on."""
    if not np.any(np.asarray(lg) != 0.0):
        return "L_g h_s = 0 (degenerate)"
    u = np.asarray(u, dtype=np.float64)
    if not np.all(np.isfinite(u)):
        return "best input unbounded"
    on = _rows_at(U, u, rtol)
    return f"best input at {', '.join(on)}" if on else "best input inside U"


def _evaluate(ctx: CheckContext, example: Any) -> Evaluation | None:
    overrides, x, _t = example
    case = ctx.case(overrides)
    r, u, lf, lg = best_safety_rate(case.system, case.spec, x)
    if not np.isfinite(lf):
        return None
    ev = Evaluation(
        failed=bool(r >= 0.0),
        quantity="min_{u in U} dh_s/dt on h_s = 0",
        value=float(r),
        threshold=0.0,
        state=x,
        parameters=dict(overrides),
        details={
            "h_s": float(case.spec.safe.value(x)),
            "L_f h_s": lf,
            "L_g h_s": lg.tolist(),
            "best_u": u.tolist(),
            "best_u_at": describe_input(case.spec.inputs, u, case.system.input_names),
        },
    )
    ev.signature = sharing_signature(case.spec.inputs, u, lg) if ev.failed else ""
    return ev


STRICT = "the claim is strict (r* < 0): r* = 0 fails it"
"""How both the sampled and the certified check read Assumption 2 (the same claim)."""


def _cause(ev: Evaluation) -> str:
    d = ev.details
    eq = ev.value == 0.0
    tail = (
        "; r* = 0 exactly: the strict inequality fails, the non-strict r* <= 0 holds here"
        if eq
        else "; no u in U keeps the state in S_s"
    )
    if ev.signature.startswith("L_g h_s = 0"):
        return (
            f"Assumption 2 fails here: L_g h_s = 0, no input acts on h_s, and L_f h_s = {d['L_f h_s']:.4g} >= 0 "
            f"on h_s = 0 (degenerate: where L_g h_s = 0 is typically a set of measure zero of the boundary, "
            f"which --certify finds as a refuted point with the boxes around it undecided){tail}"
        )
    return (
        f"Assumption 2 fails here: even the best input {d['best_u_at']} gives dh_s/dt = {ev.value:+.4g} >= 0 "
        f"on h_s = 0 (L_f h_s = {d['L_f h_s']:.4g}){tail}"
    )


class _Tally:
    """Counts a survey's failing samples that are degenerate (``L_g h_s = 0``) or at equality (``r* = 0``)."""

    def __init__(self, evaluate: Callable[[Any], Evaluation | None]) -> None:
        self.evaluate, self.degenerate, self.equality = evaluate, 0, 0

    def __call__(self, example: Any) -> Evaluation | None:
        ev = self.evaluate(example)
        if ev is not None and ev.failed:
            self.degenerate += int(ev.signature.startswith("L_g h_s = 0"))
            self.equality += int(ev.value == 0.0)
        return ev

    def note(self, failures: int) -> str:
        if not failures:
            return ""
        parts = []
        if self.degenerate:
            parts.append(f"{self.degenerate} with L_g h_s = 0 (no input acts)")
        if self.equality:
            parts.append(f"{self.equality} with r* = 0 exactly (only the strict inequality fails)")
        return f" ({'; '.join(parts)}; {STRICT})" if parts else ""


@property_check(
    "control_sharing",
    claim="on the boundary of S_s some u in U gives L_f h_s + L_g h_s u < 0 (exact: closed form for a box, LP else)",
    reference="Assumption 2",
)
def control_sharing(
    ctx: CheckContext,
    certify: bool = False,
    box: Any = None,
    min_width: float | None = None,
    budget_s: float | None = None,
) -> Outcome:
    if certify:
        from ptzcbf_bench.verify.certify_sharing import certify_control_sharing

        return certify_control_sharing(ctx, box=box, min_width=min_width, budget_s=budget_s)
    strat = case_states(ctx.scenario, where="boundary", case_of=ctx.case, box=ctx.box, with_time=False)
    n = ctx.budget("point")
    # labelled as find_points does: an avoidable failure beside unavoidable ones gets its own search
    evaluate = ground_truth.wrap(functools.partial(_evaluate, ctx))
    tally = _Tally(evaluate)
    stats = survey(strat, tally, settings=ctx.settings, seed=ctx.seed, max_examples=n)
    res = search(strat, evaluate, settings=ctx.settings, seed=ctx.seed, max_examples=n)
    statistics = {**stats.to_dict(), "search_examples": res.stats.examples, "search_note": res.note}
    if res.found is None and stats.failures == 0:
        w = stats.worst
        note = "" if w is None else f"largest best rate on the boundary: {w.value:.4g} (must be < 0)"
        return Outcome("holds", note=note, statistics=statistics)
    ev = res.found or stats.worst
    assert ev is not None
    found = group_findings(ctx, strat, evaluate, ev, [stats, res.stats], n)
    for f in found:
        f.cause = _cause(f.evaluation)
    statistics["findings"] = {f.signature: f.count for f in found}
    note = f"fails at {stats.failures}/{stats.examples} sampled boundary states" + tally.note(stats.failures)
    return Outcome("fails", note=note, statistics=statistics, findings=found)
