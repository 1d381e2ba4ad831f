"""The optimisation and Monte Carlo stages of a run-based check, beside the Hypothesis search.

For a scenario that declares an :attr:`~ptzcbf_bench.model.scenario.Scenario.initial_set`,
:func:`falsify_stage` minimises the property's margin over it
(:func:`~ptzcbf_bench.verify.falsify.falsify`) and :func:`bound_stage` bounds the probability of a
violation by Monte Carlo (Clopper-Pearson). Both simulate through the batch engine with its exact
compiled solver (gi), so they judge the method, not the context's solver; a point either reports is
run again by the check's own ``evaluate`` and only a confirmed one becomes a finding.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.verify.evaluation import Evaluation, Finding

if TYPE_CHECKING:
    from ptzcbf_bench.verify.context import CheckContext

__all__ = [
    "batchable",
    "bound_note",
    "bound_stage",
    "compiled_loop_applies",
    "falsify_budget",
    "falsify_stage",
    "max_h_s_margin",
    "monte_carlo_draws",
    "monte_carlo_runs",
]

Evaluate = Callable[[dict[str, Any]], Evaluation | None]

BATCH_FROM = 64
"""Smaller groups of points (a population of the search) run one by one: on the compiled loop
(solver gi) a run costs ~1-2 us a step, less than a small batch's numpy steps."""


def falsify_budget(ctx: CheckContext) -> int:
    """Simulations of the optimisation search: ``2.5 max_examples`` in [100, 300]."""
    return int(min(300, max(100, 2.5 * int(ctx.settings.max_examples))))


def monte_carlo_runs(ctx: CheckContext) -> int:
    """Runs of the Monte Carlo bound: ``25 max_examples`` in [1000, 20000]."""
    return int(min(20000, max(1000, 25 * int(ctx.settings.max_examples))))


def batchable(ctx: CheckContext) -> str | None:
    """Why the batch-engine stages cannot run for this context (None if they can)."""
    sc = ctx.scenario
    if sc.initial_set is None:
        return f"scenario {ctx.scenario_name!r} declares no initial set"
    try:
        registered = ctx.reg.get("methods", ctx.method_name) is ctx.method_cls
    except Exception:  # noqa: BLE001 - an unknown or broken name: not batchable by name
        registered = False
    if not registered:
        return f"method {ctx.method_name!r} is not registered under its name (the batch engine builds by name)"
    return None


def compiled_loop_applies(ctx: CheckContext) -> bool:
    """Whether a single run of this method runs on the compiled loop (solver gi), decided by the engine.

    Deterministic: it decides how the stages run the search's small populations, never what they find.
    """
    from ptzcbf_bench.engine.loop import loop_plan
    from ptzcbf_bench.engine.run import make_controller

    case = ctx.case()
    try:
        ctrl = make_controller(case, ctx.method_name, "gi", method_params=ctx.method_params or None, reg=ctx.reg)
        plan = loop_plan(ctrl, case.system, case.x0, case.dt, case.disturbance)
    except Exception:  # noqa: BLE001 - a plugin the engine cannot plan for: the batch path then
        return False
    # engine="auto" (what a single run uses) takes the compiled loop only where it is bit for bit
    return not isinstance(plan, str) and bool(getattr(plan, "exact", False))


def _overrides(point: Mapping[str, Any]) -> dict[str, Any]:
    """A falsifier point as ``CheckContext.run`` overrides (``x0`` a plain list)."""
    return {k: (list(np.asarray(v, dtype=float).tolist()) if k == "x0" else v) for k, v in point.items()}


def falsify_stage(ctx: CheckContext, evaluate: Evaluate, *, tol: float) -> tuple[list[Finding], dict[str, Any]]:
    """Search the initial set by optimisation; confirmed counterexamples as findings.

    Parameters
    ----------
    ctx : CheckContext
    evaluate : callable
        The check's own ``overrides -> Evaluation | None`` (it re-runs a point with the
        context's solver and diagnoses it).
    tol : float
        The property's tolerance on ``max_t h_s`` (same units as ``h_s``).

    Returns
    -------
    findings : list of Finding
        At most one: the first confirmed counterexample (its signature from ``evaluate``).
    stats : dict
        ``optimizer``, ``design`` (:attr:`~ptzcbf_bench.verify.falsify.FalsifyResult.design`), ``budget``,
        ``simulations``, ``first_counterexample`` (1-based, or None), ``best_margin``, ``best_point``,
        ``confirmed``; or ``skipped`` with the reason.
    """
    from ptzcbf_bench.verify.falsify import batch_margin, falsify

    why = batchable(ctx)
    if why is not None:
        return [], {"skipped": why}
    budget = falsify_budget(ctx)
    try:
        single = compiled_loop_applies(ctx)
        # a method off the compiled loop runs each population as one batch: fewer, larger generations
        pop = None if single else max(8, budget // 4)
        margin = batch_margin(
            ctx.scenario,
            ctx.method_name,
            tol=tol,
            method_params=ctx.method_params or None,
            reg=ctx.reg,
            batch_from=BATCH_FROM if single else 4,  # single runs on the compiled loop: populations one by one
        )
        res = falsify(ctx.scenario, margin, budget=budget, seed=ctx.seed % 2**32, population=pop)
    except (InvalidArgument, NotImplementedError) as exc:
        return [], {"skipped": f"{type(exc).__name__}: {exc}"}
    stats: dict[str, Any] = {
        "optimizer": res.optimizer,
        "design": res.design,
        "budget": budget,
        "simulations": res.simulations,
        "first_counterexample": res.first_counterexample,
        "best_margin": res.best_margin,
        "best_point": res.to_dict()["best_point"],
        "confirmed": False,
    }
    for cand in res.counterexamples()[:3]:  # confirm with the check's own run (its solver, its diagnosis)
        ev = evaluate(_overrides(cand.point))
        if ev is not None and ev.failed:
            stats["confirmed"] = True
            stats["confirmed_at"] = cand.index
            ev.details["found_by"] = f"optimisation ({res.optimizer}, simulation {cand.index} of {budget})"
            return [Finding(ev.signature, ev, 1)], stats
    return [], stats


MC_CHUNK = 2000
"""Draws per call of the batch margin (one batch each), as :func:`~ptzcbf_bench.verify.montecarlo.monte_carlo`."""


def monte_carlo_draws(ctx: CheckContext) -> tuple[list[dict[str, Any]], Any] | str:
    """The context's Monte Carlo draws over the initial set and each run's batch metrics, or why there are none.

    ``monte_carlo_runs(ctx)`` uniform draws, simulated once per context and cached in ``ctx.shared``:
    every run-based property judges the same runs by its own margin of their metrics. Returns
    ``(points, frame)``, the frame's rows aligned with the points.
    """
    import pandas as pd

    from ptzcbf_bench.verify.falsify import batch_margin

    n, seed = monte_carlo_runs(ctx), ctx.seed % 2**32
    cache = ctx.shared
    key = ("monte_carlo", n, seed)
    if key in cache:
        return cast("tuple[list[dict[str, Any]], Any] | str", cache[key])
    why = batchable(ctx)
    if why is not None:
        cache[key] = why
        return why
    frames: list[Any] = []

    def capture(frame: Any) -> Any:  # each group's metrics kept; its margins are the rows' positions
        start = sum(len(f) for f in frames)
        frames.append(frame.reset_index(drop=True))
        return np.arange(start, start + len(frame), dtype=np.float64)

    try:
        margin = batch_margin(
            ctx.scenario, ctx.method_name, margin_of=capture, method_params=ctx.method_params or None, reg=ctx.reg
        )
        assert ctx.scenario.initial_set is not None  # batchable() checked it
        points = ctx.scenario.initial_set.sample(np.random.default_rng(seed), n, ctx.scenario, None)
        rows = [int(i) for start in range(0, n, MC_CHUNK) for i in margin(points[start : start + MC_CHUNK])]
    except (InvalidArgument, NotImplementedError) as exc:
        cache[key] = f"{type(exc).__name__}: {exc}"
        return cast(str, cache[key])
    frame = pd.concat(frames, ignore_index=True).iloc[rows].reset_index(drop=True)
    cache[key] = got = (points, frame)
    return got


def max_h_s_margin(tol: float) -> Callable[[Any], Any]:
    """``tol - max_t h_s`` per run (forward invariance)."""
    return lambda frame: tol - np.asarray(frame["max_h_s"], dtype=np.float64)


def bound_stage(
    ctx: CheckContext,
    evaluate: Evaluate,
    *,
    tol: float = 1e-6,
    margin_of: Callable[[Any], Any] | None = None,
    event: str = "max_t h_s > tol",
) -> tuple[dict[str, Any] | None, list[Finding]]:
    """Monte Carlo over the initial set: the bound, and the first violation it met as a finding.

    Parameters
    ----------
    ctx : CheckContext
    evaluate : callable
        The check's own ``overrides -> Evaluation | None`` (it re-runs a point with the
        context's solver and diagnoses it).
    tol : float
        Tolerance of the default margin, ``tol - max_t h_s`` (forward invariance).
    margin_of : callable, optional
        ``metrics frame -> margins`` (``< 0``: a violation) over the shared draws'
        metrics (:func:`monte_carlo_draws`); ``None`` returned: the batch metrics cannot
        judge this property (no bound).
    event : str
        What a violation is, in words (``statistics["bound"]["event"]``).

    Returns
    -------
    bound : dict or None
        ``{"n", "violations", "upper", "confidence", "rate", "engine", "event", "statement"}``: ``upper``
        is the Clopper-Pearson upper bound (95%) on the probability that a run from a point drawn
        uniformly from the initial set violates the property. None when the stage does not
        apply (:func:`batchable`).
    findings : list of Finding
        At most one: the first violating draw, confirmed by the check's own ``evaluate``.
    """
    from ptzcbf_bench.verify.montecarlo import monte_carlo_from

    got = monte_carlo_draws(ctx)
    if isinstance(got, str):
        return None, []
    points, frame = got
    margins = (margin_of or max_h_s_margin(tol))(frame)
    if margins is None:
        return None, []
    mc = monte_carlo_from(points, margins, seed=ctx.seed % 2**32)
    bound = {
        "n": mc.n,
        "violations": mc.violations,
        "upper": mc.bound,
        "confidence": mc.confidence,
        "rate": mc.rate,
        "engine": "batch engine, exact compiled solver (gi)",
        "event": event,
        "statement": mc.statement(),
    }
    for point in mc.counterexamples()[:3]:
        ev = evaluate(_overrides(point))
        if ev is not None and ev.failed:
            ev.details["found_by"] = f"Monte Carlo over the initial set ({mc.n} draws)"
            bound["confirmed"] = True
            return bound, [Finding(ev.signature, ev, 1)]
    if mc.violations:
        bound["confirmed"] = False
    return bound, []


def bound_note(bound: dict[str, Any] | None, why: str = "") -> str:
    """``"; Monte Carlo over the initial set: no counterexample in N runs; P(violation) <= eps (95%)"``.

    An unconfirmed violation is said too; without a bound, ``"; no Monte Carlo bound: <why>"`` if ``why``.
    """
    if not bound:
        return f"; no Monte Carlo bound: {why}" if why else ""
    out = f"; Monte Carlo over the initial set: {bound['statement']}"
    if bound.get("confirmed") is False:
        out += " (batch engine, gi; not confirmed by the check's own run)"
    return out
