"""The check decorator :func:`property_check` and the two stages most checks are made of.

A check is ``not_applicable`` when the method cannot be built for the scenario's system, when its
``applies`` test says so, or (:data:`CLAIM_BASED` properties) when the method's ``claims`` omit it.
"""

from __future__ import annotations

import functools
import inspect
import time
import traceback
from collections.abc import Callable, Mapping
from typing import Any

from hypothesis import settings as hyp_settings
from hypothesis import strategies as st

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.registry import Registry
from ptzcbf_bench.model.scenario import Scenario
from ptzcbf_bench.model.solver import SolverBackend
from ptzcbf_bench.verify import consistency, ground_truth
from ptzcbf_bench.verify.context import CheckContext
from ptzcbf_bench.verify.evaluation import Evaluation, Finding, Outcome, PropertyFn
from ptzcbf_bench.verify.findings import find_points, find_runs
from ptzcbf_bench.verify.verdict import Verdict

__all__ = ["CLAIM_BASED", "check_points", "check_runs", "property_check"]

CLAIM_BASED = frozenset({"convergence_by_T", "slack_sign", "settling_bound"})
"""Properties skipped for a method whose ``claims`` set does not name them."""


def check_points(
    ctx: CheckContext, strategy: st.SearchStrategy[Any], evaluate: Callable[[Any], Evaluation | None]
) -> tuple[Evaluation | None, dict[str, Any]]:
    """Survey states, then search and shrink: :func:`~ptzcbf_bench.verify.findings.find_points`' primary.

    Returns the primary failing evaluation (None if none failed) and the statistics.
    """
    findings, stats = find_points(ctx, strategy, evaluate)
    return (findings[0].evaluation if findings else None), stats


def check_runs(
    ctx: CheckContext, evaluate: Callable[[dict[str, float]], Evaluation | None], *, kind: str = "run"
) -> tuple[Evaluation | None, dict[str, Any]]:
    """The scenario's own cases, then a search over its range: :func:`~ptzcbf_bench.verify.findings.find_runs`' primary.

    Returns the primary failing evaluation (None if none failed) and the statistics.
    """
    findings, stats = find_runs(ctx, evaluate, kind=kind)
    return (findings[0].evaluation if findings else None), stats


def property_check(
    key: str,
    *,
    claim: str,
    reference: str,
    applies: Callable[[CheckContext], str | None] | None = None,
) -> Callable[[PropertyFn], Callable[..., Verdict]]:
    """Make ``fn(ctx, **options) -> Outcome`` a registered check returning a :class:`Verdict`.

    The check's signature::

        check(method, scenario, *, solver="quadprog", solver_profile="default",
              settings=None, seed=None, reg=None, context=None, **options) -> Verdict

    ``method``/``scenario`` are registry names or a Method subclass / Scenario;
    ``settings`` is Hypothesis settings or a profile name (``"ci"``); ``context`` a
    :class:`CheckContext` to share runs between checks. Unknown ``options`` raise
    :class:`InvalidArgument`; anything a check raises becomes an ``error`` verdict.
    """

    def deco(fn: PropertyFn) -> Callable[..., Verdict]:
        known = {p.name for p in list(inspect.signature(fn).parameters.values())[1:]}

        @functools.wraps(fn)
        def check(
            method: str | type[Method],
            scenario: str | Scenario,
            *,
            solver: str | type[SolverBackend] = "quadprog",
            solver_profile: str = "default",
            settings: hyp_settings | str | None = None,
            seed: int | None = None,
            reg: Registry | None = None,
            context: CheckContext | None = None,
            **options: Any,
        ) -> Verdict:
            _reject_unknown(key, known, options)
            t0 = time.perf_counter()
            ctx = context or CheckContext(
                method, scenario, solver=solver, solver_profile=solver_profile, settings=settings, seed=seed, reg=reg
            )
            out = _outcome(ctx, key, fn, applies, options)
            return _verdict(ctx, key, claim, reference, out, t0)

        check.__doc__ = f"{reference}: {claim}.\n\n{fn.__doc__ or ''}"
        check.key = key  # type: ignore[attr-defined]
        check.claim = claim  # type: ignore[attr-defined]
        check.reference = reference  # type: ignore[attr-defined]
        check.options = tuple(sorted(known))  # type: ignore[attr-defined]
        return check

    return deco


def _reject_unknown(key: str, known: set[str], options: Mapping[str, Any]) -> None:
    unknown = sorted(set(options) - known)
    if unknown:
        raise InvalidArgument(unknown[0], options[unknown[0]], f"unknown option of {key!r}; known: {sorted(known)}")


def _not_applicable(ctx: CheckContext, key: str, applies: Callable[[CheckContext], str | None] | None) -> str | None:
    """Why ``key`` does not apply to this method x scenario (None if it does)."""
    reason = ctx.not_applicable()
    claims = ctx.claims()
    if reason is None and claims is not None and key in CLAIM_BASED and key not in claims:
        reason = f"method {ctx.method_name!r} does not claim {key!r} (claims: {sorted(claims)})"
    if reason is None and applies is not None:
        reason = applies(ctx)
    return reason


def _outcome(
    ctx: CheckContext,
    key: str,
    fn: PropertyFn,
    applies: Callable[[CheckContext], str | None] | None,
    options: Mapping[str, Any],
) -> Outcome:
    """The property function's outcome (``not_applicable`` without calling it; ``error`` if it raised)."""
    try:
        reason = _not_applicable(ctx, key, applies)
        if reason is not None:
            return Outcome("not_applicable", message=reason)
        with ground_truth.labelling(ctx, key):  # avoidable / unavoidable labels on safety findings
            return ground_truth.finish(fn(ctx, **options))
    # A check (a user's plugin, the method or the solver under it) may raise anything: the boundary
    # turns it into an error verdict, never a crash of the suite.
    except Exception as exc:  # noqa: BLE001
        tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
        return Outcome("error", message=f"{type(exc).__name__}: {exc}", statistics={"traceback": "".join(tb[-6:])})


def _verdict(ctx: CheckContext, key: str, claim: str, reference: str, out: Outcome, t0: float) -> Verdict:
    """The :class:`Verdict` of an outcome (a ``fails`` without a counterexample is a check defect)."""
    _summarize(out.statistics)
    out = consistency.annotate(ctx, key, out)  # a cause read off an inconsistent model names the audit
    if out.verdict == "fails" and out.counterexample is None and out.findings:
        out.counterexample, out.cause = out.findings[0].evaluation, out.cause or out.findings[0].cause
    ce = out.counterexample.counterexample(ctx.state_names) if out.counterexample is not None else None
    if out.verdict == "fails" and ce is None:
        out = Outcome("error", message="check reported 'fails' without a counterexample (a check defect)")
    findings: list[dict[str, Any]] = []
    if out.verdict == "fails" and out.counterexample is not None:
        count = int(out.statistics.get("failures") or 1)
        items = out.findings or [Finding(out.counterexample.signature, out.counterexample, count, out.cause)]
        findings = [_finding_dict(ctx, key, f) for f in items]
    return Verdict(
        method=ctx.method_name,
        scenario=ctx.scenario_name,
        property=key,
        claim=claim,
        reference=reference,
        solver=ctx.solver_name,
        seed=ctx.seed,
        reproduce=ctx.reproduce(key),
        verdict=out.verdict,
        counterexample=ce if out.verdict == "fails" else None,
        cause=out.cause if out.verdict == "fails" else "",
        note=out.note,
        message=out.message,
        statistics=out.statistics,
        elapsed_s=time.perf_counter() - t0,
        findings=findings,
    )


def _finding_dict(ctx: CheckContext, key: str, f: Finding) -> dict[str, Any]:
    """A finding as the verdict records it (``counterexample`` in :meth:`Counterexample.to_dict` form)."""
    cmd = ctx.reproduce(key, overrides=dict(f.evaluation.parameters))  # the case as ``--set k=v`` (x0 too)
    return {
        "signature": f.signature,
        "cause": f.cause,
        "count": int(f.count),
        **({"ground_truth": f.evaluation.details["ground_truth"]} if "ground_truth" in f.evaluation.details else {}),
        "counterexample": f.evaluation.counterexample(ctx.state_names).to_dict(),
        "reproduce": cmd,
    }


def _summarize(stats: dict[str, Any]) -> None:
    """Top-level ``examples``, ``failures``, ``fraction_failed``, ``worst_margin`` over a check's stages."""
    stages = [stats[k] for k in ("points", "runs") if isinstance(stats.get(k), dict)]
    if "examples" in stats or not stages:
        return
    stats["examples"] = sum(int(st_.get("examples") or 0) for st_ in stages)
    stats["failures"] = sum(int(st_.get("failures") or 0) for st_ in stages)
    surveyed = sum(int((st_.get("survey") or st_).get("examples") or 0) for st_ in stages)
    stats["fraction_failed"] = stats["failures"] / surveyed if surveyed else float("nan")
    margins = [st_.get("worst_margin") for st_ in stages if st_.get("worst_margin") is not None]
    stats["worst_margin"] = min(margins) if margins else None
