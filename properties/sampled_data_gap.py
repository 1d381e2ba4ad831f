"""``sampled_data_gap``: how much max h_s changes as dt shrinks (ZOH vs continuous time).

The paper's claims are about the continuous-time closed loop; the simulation
holds each input over ``dt``. Each example runs one case at ``dt``, ``dt/2`` and
``dt/4`` and estimates the ``dt -> 0`` limit ``L`` of ``max_t h_s`` by Richardson
extrapolation (order fitted from the three runs, at least 1; the ``dt/4`` value
when the differences do not shrink). The claim checked: the scenario's ``dt``
is fine enough, ``|max h_s(dt) - L| <= atol + rtol |L|``. Either way the note
says whether a safety violation persists as ``dt -> 0`` (the method's own) or
vanishes (a sampling effect).

Findings are grouped by how ``max h_s`` grows with ``dt`` against its limit (signature):
``"violation persists as dt -> 0"`` (the method's own), ``"violation vanishes as dt -> 0"`` (a
zero-order-hold effect), ``"violation only at finer dt"`` (the scenario's dt hides it),
``"no violation: max h_s converges slowly"`` (inside S_s at every dt, yet far from the limit); each
with ``", no fitted order"`` when the differences do not shrink (the dt/4 value taken as the limit).

No Monte Carlo bound: each draw would need three runs (dt, dt/2, dt/4: seven times the steps of
one), and the batch engine streams no refinement (the note says so).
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
    """``(limit, order)`` from values at ``dt, dt/2, dt/4``."""
    d1, d2 = m1 - m2, m2 - m4
    if d2 == 0.0 or d1 == 0.0 or (d1 > 0) != (d2 > 0) or abs(d1) <= abs(d2):
        return m4, float("nan")
    p = max(1.0, math.log2(abs(d1 / d2)))
    return m4 - d2 / (2.0**p - 1.0), p


def _eval(ctx: CheckContext, overrides: dict[str, float], atol: float, rtol: float, tol: float) -> Evaluation | None:
    base = ctx.case(overrides)
    maxes = []
    for f in FACTORS:
        dt = base.dt / f
        try:
            n_steps(dt, base.horizon)
        except InvalidArgument:  # dt/f does not divide the horizon: this example says nothing
            return None
        maxes.append(float(np.max(ctx.run(overrides, dt=dt).h_s)))
    limit, order = richardson(*maxes)
    gap = abs(maxes[0] - limit)
    rec = ctx.run(overrides)
    k = int(np.argmax(rec.h_s))
    ev = rec.evaluation(
        k,
        failed=bool(gap > atol + rtol * abs(limit)),
        quantity="|max h_s(dt) - max h_s(dt -> 0)|",
        value=gap,
        threshold=atol + rtol * abs(limit),
        dts=[base.dt / f for f in FACTORS],
        max_h_s=maxes,
        limit=limit,
        order=order,
        violation_persists=bool(limit > tol),
    )
    ev.signature = gap_signature(maxes, limit, order, tol) if ev.failed else ""
    return ev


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
        d = f.evaluation.details
        f.cause = (
            f"max h_s moves from {d['max_h_s'][0]:+.4g} at dt = {d['dts'][0]:g} to {d['max_h_s'][-1]:+.4g} at "
            f"dt = {d['dts'][-1]:g} (limit ~ {d['limit']:+.4g}): the scenario's dt is too coarse for this method"
        )
    return Outcome("fails", note=note, statistics=stats, findings=findings)
