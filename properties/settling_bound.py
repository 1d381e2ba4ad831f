"""``settling_bound``: the measured settling time is at most the method's fixed-time bound T_bar.

Applies only to methods exposing ``settling_bound(delta1=0.0) -> T_bar`` (seconds),
e.g. the fixed-time CLF-CBF QP (Garg & Panagou), whose bound depends on the
slack ``delta1``: the bound used is ``settling_bound(delta1=d)`` with ``d`` the
largest ``delta1`` the run used before settling (``settling_bound()`` when the
method has no such slack or the bound takes no argument). The settling time
is the first sample after which ``h_g <= eps`` at every later sample with every
QP row on; it must be ``<= T_bar + dt``. A run that never settles fails; a bound
that is infinite or NaN for the slack used says nothing.
"""

from __future__ import annotations

import inspect
import math
from typing import Any

import numpy as np

from ptzcbf_bench.model.method import Method
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, check_runs, property_check

__all__ = ["settling_bound", "settling_time"]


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
    return rec.evaluation(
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
    found, stats = check_runs(ctx, lambda o: _eval(ctx, o, eps, vacuous))
    if found is None:
        if not stats["examples"]:
            why = vacuous[0] if vacuous else ""
            return Outcome("not_applicable", message=f"the bound is not finite for any run: {why}", statistics=stats)
        w: Any = stats["survey"].get("worst") or {}
        return Outcome(
            "holds", note=f"worst: settling {w.get('value')} s vs bound {w.get('threshold')}", statistics=stats
        )
    d = found.details
    cause = (
        f"settled at {found.value:.4g} s, after the bound T_bar = {d['T_bar']:.4g} s "
        f"(delta1 used {d['delta1_used']}; T_bar(0) = {d['T_bar_delta1_0']:.4g} s)"
    )
    return Outcome("fails", counterexample=found, cause=cause, statistics=stats)
