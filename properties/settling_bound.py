"""``settling_bound``: the measured settling time is at most the method's fixed-time bound T_bar.

Applies to methods exposing ``settling_bound(delta1=0.0) -> T_bar`` (s), e.g. ``fxt_clf_cbf``; the
bound used is ``settling_bound(delta1=d)`` with ``d`` the largest ``delta1`` before settling (or
``settling_bound()``). The settling time (:func:`settling_time`, ``h_g <= eps`` from then on at every
sample with every QP row on) must be ``<= T_bar + dt``. A run that never settles fails; a bound that
is not finite says nothing. Findings: ``"never settles"``, ``"after T_bar(0)"``, ``"after
T_bar(delta1)"`` (:func:`settling_signature`).

No Monte Carlo bound over the initial set (:data:`NO_BOUND`).
"""

from __future__ import annotations

import inspect
import math
from typing import Any

import numpy as np

from ptzcbf_bench.model.method import Method
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, property_check
from ptzcbf_bench.verify.findings import find_runs

__all__ = ["NO_BOUND", "settling_bound", "settling_signature", "settling_time"]

NO_BOUND = (
    "the settling time needs every QP row's state and the largest delta1 before settling at each sample, "
    "which the batch engine does not stream"
)
"""Why ``settling_bound`` has no Monte Carlo bound over the initial set."""


def settling_signature(ts: float, delta1: float | None) -> str:
    """Which bound a run exceeds: none reached (``never settles``), ``T_bar(0)`` or ``T_bar(delta1)``."""
    if not math.isfinite(ts):
        return "never settles"
    return "after T_bar(delta1)" if delta1 is not None and delta1 > 0 else "after T_bar(0)"


def settling_time(t: np.ndarray, h_g: np.ndarray, judged: np.ndarray, eps: float) -> float:
    """First ``t_k`` after which every judged sample has ``h_g <= eps`` (inf if none)."""
    bad = judged & (h_g > eps)
    if not bad.any():
        return float(t[0])
    last_bad = int(np.flatnonzero(bad)[-1])
    return float(t[last_bad + 1]) if last_bad + 1 < len(t) else math.inf


def _bound(method: Method, delta1: float | None) -> float:
    fn = method.settling_bound  # type: ignore[attr-defined]
    try:
        takes = "delta1" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        takes = False
    return float(fn(delta1=delta1) if (takes and delta1 is not None) else fn())


def _eval(ctx: CheckContext, overrides: dict[str, float], eps: float | None, vacuous: list[str]) -> Evaluation | None:
    rec = ctx.run(overrides)
    spec = rec.case.spec
    e = float(spec.extras.get("goal_eps", 0.01)) if eps is None else float(eps)
    judged = np.asarray(~rec.rows_off.any(axis=1), dtype=bool)
    ts = settling_time(rec.traj.t, rec.h_g, judged, e)
    names = rec.method.var_names
    d1: float | None = None
    if "delta1" in names:
        before = rec.traj.t <= (ts if math.isfinite(ts) else np.inf)
        col = rec.z[before, names.index("delta1")]
        d1 = float(np.max(col[np.isfinite(col)], initial=0.0))
    T_bar = _bound(rec.method, d1)
    if not math.isfinite(T_bar):
        vacuous.append(f"T_bar = {T_bar} for the largest delta1 the run used ({d1})")
        return None
    k = int(np.searchsorted(rec.traj.t, min(ts, rec.traj.t[-1])))
    ev = rec.evaluation(
        min(k, len(rec.traj.t) - 1),
        failed=bool(ts > T_bar + rec.case.dt),
        quantity="settling time (s)",
        value=ts,
        threshold=T_bar + rec.case.dt,
        T_bar=T_bar,
        T_bar_delta1_0=_bound(rec.method, 0.0),
        delta1_used=d1,
        eps=e,
    )
    ev.signature = settling_signature(ts, d1) if ev.failed else ""
    return ev


def _applies(ctx: CheckContext) -> str | None:
    if not callable(getattr(ctx.method_cls, "settling_bound", None)):
        return f"method {ctx.method_name!r} exposes no settling_bound() (no fixed-time claim)"
    return None


@property_check(
    "settling_bound",
    claim="measured settling time (h_g <= eps from then on, rows on) <= T_bar = method.settling_bound(delta1)",
    reference="fxt_clf_cbf (Garg & Panagou)",
    applies=_applies,
)
def settling_bound(ctx: CheckContext, eps: float | None = None) -> Outcome:
    vacuous: list[str] = []
    findings, stats = find_runs(ctx, lambda o: _eval(ctx, o, eps, vacuous))
    stats["bound_skipped"] = NO_BOUND
    if not findings:
        if not stats["examples"]:
            why = vacuous[0] if vacuous else ""
            return Outcome("not_applicable", message=f"the bound is not finite for any run: {why}", statistics=stats)
        w: Any = stats["survey"].get("worst") or {}
        note = f"worst: settling {w.get('value')} s vs bound {w.get('threshold')}; no Monte Carlo bound: {NO_BOUND}"
        return Outcome("holds", note=note, statistics=stats)
    for f in findings:
        f.cause = _cause(f.evaluation)
    return Outcome("fails", statistics=stats, findings=findings, note=f"no Monte Carlo bound: {NO_BOUND}")


def _cause(ev: Evaluation) -> str:
    d = ev.details
    if not math.isfinite(ev.value):
        return (
            f"never settles: h_g > eps = {d['eps']:g} at a judged sample up to the horizon (T_bar = {d['T_bar']:.4g} s)"
        )
    return (
        f"settled at {ev.value:.4g} s, after the bound T_bar = {d['T_bar']:.4g} s "
        f"(delta1 used {d['delta1_used']}; T_bar(0) = {d['T_bar_delta1_0']:.4g} s)"
    )
