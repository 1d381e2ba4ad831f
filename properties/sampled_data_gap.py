"""``sampled_data_gap``: how much max h_s changes as dt shrinks (ZOH vs continuous time).

The paper's claims are about the continuous-time closed loop; the simulation
holds each input over ``dt``. Each example runs one case at ``dt``, ``dt/2`` and
``dt/4`` and estimates the ``dt -> 0`` limit ``L`` of ``max_t h_s`` by Richardson
extrapolation (order fitted from the three runs, at least 1; the ``dt/4`` value
when the differences do not shrink). The claim checked: the scenario's ``dt``
is fine enough, ``|max h_s(dt) - L| <= atol + rtol |L|``. Either way the note
says whether a safety violation persists as ``dt -> 0`` (the method's own) or
vanishes (a sampling effect).
"""

from __future__ import annotations

import math

import numpy as np

from ptzcbf_bench.engine.simulate import n_steps
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, check_runs, property_check

__all__ = ["richardson", "sampled_data_gap"]

FACTORS = (1, 2, 4)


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
    return rec.evaluation(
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


def _verdict_note(ev: Evaluation, tol: float) -> str:
    d = ev.details
    seq = ", ".join(f"{m:+.4g} (dt={dt:g})" for m, dt in zip(d["max_h_s"], d["dts"]))
    coarse, finest, limit = d["max_h_s"][0], d["max_h_s"][-1], d["limit"]
    if max(d["max_h_s"]) <= tol and limit <= tol:
        what = "no safety violation at any dt"
    elif coarse > tol and limit > tol and finest > tol:
        what = "the safety violation persists as dt -> 0: the method's own, not a sampling effect"
    elif coarse > tol:
        what = "the safety violation vanishes as dt -> 0: a sampling (zero-order hold) effect"
    else:
        what = "a violation appears only at finer dt: the scenario's dt hides it"
    return f"max h_s: {seq}; limit ~ {d['limit']:+.4g}: {what}"


@property_check(
    "sampled_data_gap",
    claim="max_t h_s at the scenario's dt is within atol + rtol |L| of its dt -> 0 limit L (dt, dt/2, dt/4)",
    reference="ZOH vs continuous time",
)
def sampled_data_gap(ctx: CheckContext, atol: float = 1e-3, rtol: float = 0.05, tol: float = 1e-6) -> Outcome:
    found, stats = check_runs(ctx, lambda o: _eval(ctx, o, atol, rtol, tol), kind="multirun")
    sv = stats["survey"]
    worst = found
    if worst is None and sv.get("worst") is not None:
        worst = _eval(ctx, {k: v for k, v in sv["worst"]["parameters"].items() if k != "x0"}, atol, rtol, tol)
    note = "" if worst is None else _verdict_note(worst, tol)
    if found is None:
        return Outcome("holds", note=note, statistics=stats)
    d = found.details
    cause = (
        f"max h_s moves from {d['max_h_s'][0]:+.4g} at dt = {d['dts'][0]:g} to {d['max_h_s'][-1]:+.4g} at "
        f"dt = {d['dts'][-1]:g} (limit ~ {d['limit']:+.4g}): the scenario's dt is too coarse for this method"
    )
    return Outcome("fails", counterexample=found, cause=cause, note=note, statistics=stats)
