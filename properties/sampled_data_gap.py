"""``sampled_data_gap``: how much max h_s changes as dt shrinks (ZOH vs continuous time).

Each example runs one case at ``dt``, ``dt/2`` and ``dt/4`` and estimates the ``dt -> 0`` limit ``L``
of ``max_t h_s`` (:func:`richardson_fit`). The claim: ``|max h_s(dt) - L| <= atol + rtol |L|``, about
the convergence in ``dt``, not safety (it can fail inside S_s; the cause then says so). The
counterexample is the largest ``h_s`` of the three runs; the note says whether a violation persists
as ``dt -> 0`` (the method's own) or vanishes (a sampling effect).

Findings are grouped by :func:`gap_signature`: ``"violation persists as dt -> 0"``, ``"violation
vanishes as dt -> 0"``, ``"violation only at finer dt"``, ``"no violation: max h_s converges
slowly"``, each with ``", no fitted order"`` when the differences do not shrink.

No Monte Carlo bound over the initial set (:data:`NO_BOUND`).
"""

from __future__ import annotations

import math

import numpy as np

from ptzcbf_bench.engine.simulate import n_steps
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, property_check
from ptzcbf_bench.verify.findings import find_runs

__all__ = ["NO_BOUND", "gap_signature", "richardson", "sampled_data_gap"]

FACTORS = (1, 2, 4)
NO_BOUND = "a draw needs runs at dt, dt/2 and dt/4 (seven times one run's steps); the batch engine runs one dt"
"""Why ``sampled_data_gap`` has no Monte Carlo bound over the initial set."""


def _growth(maxes: list[float], limit: float, tol: float) -> str:
    coarse, finest = maxes[0], maxes[-1]
    if max(maxes) <= tol and limit <= tol:
        return "no violation"
    if coarse > tol and limit > tol and finest > tol:
        return "persists"
    return "vanishes" if coarse > tol else "finer only"


def gap_signature(maxes: list[float], limit: float, order: float, tol: float) -> str:
    """How ``max h_s`` changes with ``dt`` against its ``dt -> 0`` limit (see the module docstring)."""
    sig = {
        "no violation": "no violation: max h_s converges slowly",
        "persists": "violation persists as dt -> 0",
        "vanishes": "violation vanishes as dt -> 0",
        "finer only": "violation only at finer dt",
    }[_growth(maxes, limit, tol)]
    return sig + (", no fitted order" if not math.isfinite(order) else "")


def richardson(m1: float, m2: float, m4: float) -> tuple[float, float]:
    """``(limit, order)`` from values at ``dt, dt/2, dt/4`` (the order used: the fitted one, at least 1)."""
    limit, order, _ = richardson_fit(m1, m2, m4)
    return limit, order


def richardson_fit(m1: float, m2: float, m4: float) -> tuple[float, float, float]:
    """``(limit, order used, order fitted)`` from values at ``dt, dt/2, dt/4``.

    The fitted order is ``log2(|m1 - m2| / |m2 - m4|)``; the extrapolation uses at least 1. When
    the differences do not shrink (or change sign), the limit is ``m4`` and both orders are NaN.
    """
    d1, d2 = m1 - m2, m2 - m4
    if d2 == 0.0 or d1 == 0.0 or (d1 > 0) != (d2 > 0) or abs(d1) <= abs(d2):
        return m4, float("nan"), float("nan")
    fitted = math.log2(abs(d1 / d2))
    p = max(1.0, fitted)
    return m4 - d2 / (2.0**p - 1.0), p, fitted


def _eval(ctx: CheckContext, overrides: dict[str, float], atol: float, rtol: float, tol: float) -> Evaluation | None:
    base = ctx.case(overrides)
    maxes = []
    recs = []
    for f in FACTORS:
        dt = base.dt / f
        try:
            n_steps(dt, base.horizon)
        except InvalidArgument:  # dt/f does not divide the horizon: this example says nothing
            return None
        recs.append(ctx.run(overrides, dt=dt))
        maxes.append(float(np.max(recs[-1].h_s)))
    limit, order, fitted = richardson_fit(*maxes)
    gap = abs(maxes[0] - limit)
    # the sample shown: the largest h_s over the three runs (where the violation is, if any), not the
    # scenario's dt run alone, whose h_s can be negative where the finer runs leave S_s
    j = int(np.argmax(maxes))
    rec = recs[j]
    k = int(np.argmax(rec.h_s))
    threshold = atol + rtol * abs(limit)
    ev = rec.evaluation(
        k,
        failed=bool(gap > threshold),
        quantity="|max h_s(dt) - max h_s(dt -> 0)|",
        value=gap,
        threshold=threshold,
        dts=[base.dt / f for f in FACTORS],
        max_h_s=maxes,
        limit=limit,
        order=order,
        order_fitted=fitted,
        shown_dt=base.dt / FACTORS[j],
        h_s_shown=float(rec.h_s[k]),
        rule=f"fails when |max h_s(dt) - L| > atol + rtol |L| = {atol:g} + {rtol:g} x {abs(limit):.4g}",
        violation_persists=bool(limit > tol),
    )
    ev.signature = gap_signature(maxes, limit, order, tol) if ev.failed else ""
    return ev


def _per_dt(d: dict[str, object], tol: float) -> str:
    maxes = d["max_h_s"]
    dts = d["dts"]
    assert isinstance(maxes, list) and isinstance(dts, list)
    return ", ".join(f"{m:+.4g} at dt = {dt:g} ({'outside' if m > tol else 'inside'} S_s)" for m, dt in zip(maxes, dts))


def _limit_text(d: dict[str, object]) -> str:
    order, fitted = d["order"], d.get("order_fitted", d["order"])
    assert isinstance(order, float) and isinstance(fitted, float)
    if not math.isfinite(order):
        how = "the differences do not shrink, so the dt/4 value is taken"
    elif fitted < order:
        how = f"Richardson, fitted order {fitted:.2g} raised to {order:g}: the runs are not yet in the asymptotic range"
    else:
        how = f"Richardson, order {order:.2g}"
    return f"L ~ {d['limit']:+.4g} ({how})"


def _verdict_note(ev: Evaluation, tol: float) -> str:
    d = ev.details
    seq = ", ".join(f"{m:+.4g} (dt={dt:g})" for m, dt in zip(d["max_h_s"], d["dts"]))
    what = {
        "no violation": "no safety violation at any dt",
        "persists": "the safety violation persists as dt -> 0: the method's own, not a sampling effect",
        "vanishes": "the safety violation vanishes as dt -> 0: a sampling (zero-order hold) effect",
        "finer only": "a violation appears only at finer dt: the scenario's dt hides it",
    }[_growth(d["max_h_s"], d["limit"], tol)]
    return f"max h_s: {seq}; limit ~ {d['limit']:+.4g}: {what}"


def _cause(ev: Evaluation, tol: float) -> str:
    """The quantity measured, the rule, the values per dt and what they say about safety."""
    d = ev.details
    growth = _growth(d["max_h_s"], d["limit"], tol)
    safety = {
        "no violation": "max h_s is inside S_s at every dt: no safety conclusion changes with dt, what fails is "
        "only the convergence of max h_s",
        "persists": "outside S_s at every dt and in the limit: the violation is the method's own",
        "vanishes": "the violation at the scenario's dt vanishes as dt -> 0: a sampling (zero-order hold) effect",
        "finer only": "inside S_s at the scenario's dt but outside at a finer one: the scenario's dt hides a violation",
    }[growth]
    return (
        f"measured |max h_s(dt) - L| = {ev.value:.4g} at dt = {d['dts'][0]:g}, over atol + rtol |L| = "
        f"{ev.threshold:.4g} (the rule); max_t h_s: {_per_dt(d, tol)}; {_limit_text(d)}; {safety}; the sample "
        f"shown is the largest h_s = {d['h_s_shown']:+.4g}, of the run at dt = {d['shown_dt']:g}"
    )


@property_check(
    "sampled_data_gap",
    claim="max_t h_s at the scenario's dt is within atol + rtol |L| of its dt -> 0 limit L (dt, dt/2, dt/4)",
    reference="ZOH vs continuous time",
)
def sampled_data_gap(ctx: CheckContext, atol: float = 1e-3, rtol: float = 0.05, tol: float = 1e-6) -> Outcome:
    findings, stats = find_runs(ctx, lambda o: _eval(ctx, o, atol, rtol, tol), kind="multirun")
    stats["bound_skipped"] = NO_BOUND
    found = findings[0].evaluation if findings else None
    sv = stats["survey"]
    worst = found
    if worst is None and sv.get("worst") is not None:
        worst = _eval(ctx, {k: v for k, v in sv["worst"]["parameters"].items() if k != "x0"}, atol, rtol, tol)
    note = ("" if worst is None else _verdict_note(worst, tol) + "; ") + f"no Monte Carlo bound: {NO_BOUND}"
    if found is None:
        return Outcome("holds", note=note, statistics=stats)
    for f in findings:
        f.cause = _cause(f.evaluation, tol)
    return Outcome("fails", note=note, statistics=stats, findings=findings)
