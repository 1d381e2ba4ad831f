"""Every distinct finding of a check: failures grouped by cause signature, each searched on its own.

After the survey and the search, each further signature gets one more search *restricted* to it
(an example fails only when it fails with that signature), so a known finding cannot hide a new
one and each finding gets its own shrunk counterexample.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, Any

from hypothesis import strategies as st

from ptzcbf_bench.verify import ground_truth
from ptzcbf_bench.verify.evaluation import Evaluation, Finding, SearchStats
from ptzcbf_bench.verify.search import search, survey, survey_items

if TYPE_CHECKING:
    from ptzcbf_bench.verify.context import CheckContext

__all__ = ["MAX_FINDINGS", "find_points", "find_runs", "group_findings", "merge_findings", "restricted"]

MAX_FINDINGS = 6
"""At most this many distinct signatures get their own restricted search (the rest keep their worst example)."""

Evaluate = Callable[[Any], Evaluation | None]


def restricted(evaluate: Evaluate, signature: str) -> Evaluate:
    """``evaluate`` under which only failures with ``signature`` count as failures.

    Parameters
    ----------
    evaluate : callable
        ``example -> Evaluation | None``.
    signature : str

    Returns
    -------
    callable
        The same evaluations, with ``failed`` cleared on failures of any other signature.
    """

    def inner(example: Any) -> Evaluation | None:
        ev = evaluate(example)
        if ev is None or not ev.failed or ev.signature == signature:
            return ev
        return dataclasses.replace(ev, failed=False)

    return inner


def _counts(*stats: SearchStats) -> tuple[dict[str, int], dict[str, Evaluation]]:
    counts: Counter[str] = Counter()
    worst: dict[str, Evaluation] = {}
    for s in stats:
        counts.update(s.by_signature)
        for sig, ev in s.worst_by_signature.items():
            if sig not in worst or ev.margin < worst[sig].margin:
                worst[sig] = ev
    return counts, worst


def _per_signature(
    ctx: CheckContext,
    strategy: st.SearchStrategy[Any],
    evaluate: Evaluate,
    primary: Evaluation,
    counts: dict[str, int],
    worst: dict[str, Evaluation],
    max_examples: int,
) -> list[Finding]:
    """The primary finding, then one restricted search for each further signature."""
    out = [Finding(primary.signature, primary, counts.get(primary.signature, 1))]
    others = sorted((s for s in counts if s != primary.signature), key=lambda s: (-counts[s], s))
    for i, sig in enumerate(others):
        found: Evaluation | None = None
        if i < MAX_FINDINGS - 1:
            res = search(
                strategy, restricted(evaluate, sig), settings=ctx.settings, seed=ctx.seed, max_examples=max_examples
            )
            found = res.found if res.found is not None and res.found.signature == sig else None
        out.append(Finding(sig, found or worst[sig], counts[sig]))
    return out


def group_findings(
    ctx: CheckContext,
    strategy: st.SearchStrategy[Any],
    evaluate: Evaluate,
    primary: Evaluation,
    stats: Sequence[SearchStats],
    max_examples: int,
) -> list[Finding]:
    """``primary`` (a check's own shrunk failure) first, then one restricted search per further signature.

    For a check that runs its survey and search itself (``control_sharing``): ``stats`` are their
    :class:`SearchStats`. Such a check wraps its ``evaluate`` in :func:`~ptzcbf_bench.verify.ground_truth.wrap`
    for them too, so the signatures counted there carry the ground-truth label.
    """
    evaluate = ground_truth.wrap(evaluate)  # a no-op for an evaluate already wrapped (labels are set once)
    counts, worst = _counts(*stats)
    counts.setdefault(primary.signature, 1)
    return _per_signature(ctx, strategy, evaluate, primary, counts, worst, max_examples)


def find_points(
    ctx: CheckContext, strategy: st.SearchStrategy[Any], evaluate: Evaluate
) -> tuple[list[Finding], dict[str, Any]]:
    """Survey ``budget("point")`` examples, search and shrink, then search each further signature.

    Returns
    -------
    findings : list of Finding
        Primary (the unrestricted search's shrunk example) first; ``[]`` if nothing failed.
    stats : dict
        The survey's counts (``signatures``: failing examples per signature), ``search_examples``.
    """
    evaluate = ground_truth.wrap(evaluate)  # the label joins the signature (a no-op unless active)
    n = ctx.budget("point")
    sv = survey(strategy, evaluate, settings=ctx.settings, seed=ctx.seed, max_examples=n)
    stats: dict[str, Any] = sv.to_dict()
    if not sv.failures:
        return [], stats
    res = search(strategy, evaluate, settings=ctx.settings, seed=ctx.seed, max_examples=n)
    stats["search_examples"] = res.stats.examples
    if res.note:
        stats["search_note"] = res.note
    counts, worst = _counts(sv)
    _, worst_all = _counts(sv, res.stats)
    for sig, ev in worst_all.items():  # a signature only the search met still counts
        counts.setdefault(sig, res.stats.by_signature.get(sig, 1))
        worst.setdefault(sig, ev)
    primary = res.found or sv.worst
    assert primary is not None
    findings = _per_signature(ctx, strategy, evaluate, primary, counts, worst, n)
    stats["findings"] = {f.signature: f.count for f in findings}
    return findings, stats


def find_runs(
    ctx: CheckContext, evaluate: Callable[[dict[str, float]], Evaluation | None], *, kind: str = "run"
) -> tuple[list[Finding], dict[str, Any]]:
    """The scenario's own cases, a search over its range, then one restricted search per further signature.

    ``kind="multirun"`` (several runs per example) surveys only the sweep's ends.
    Statistics: ``survey``, ``search``, ``examples``, ``failures``, ``fraction_failed``, ``worst_margin``, ``findings``.
    """
    evaluate = ground_truth.wrap(evaluate)  # the label joins the signature (a no-op unless active)
    limit = 2 if kind == "multirun" else ctx.survey_limit()
    sv = survey_items(ctx.sweep_overrides(limit), evaluate)
    strategy = ctx.run_strategy()
    budget = ctx.budget(kind)
    res = search(strategy, evaluate, settings=ctx.settings, seed=ctx.seed, max_examples=budget)
    stats: dict[str, Any] = {"survey": sv.to_dict(), "search": res.stats.to_dict()}
    if res.note:
        stats["search_note"] = res.note
    stats["examples"] = sv.examples + res.stats.examples
    stats["failures"] = sv.failures
    stats["fraction_failed"] = sv.fraction_failed
    stats["worst_margin"] = min((w.margin for w in (sv.worst, res.stats.worst) if w is not None), default=None)
    primary = res.found or (sv.worst if sv.failures else None)
    if primary is None:
        return [], stats
    counts, worst = _counts(sv, res.stats)
    findings = _per_signature(ctx, strategy, evaluate, primary, counts, worst, budget)
    stats["findings"] = {f.signature: f.count for f in findings}
    return findings, stats


def merge_findings(*groups: Iterable[Finding], order: Sequence[str] = ()) -> list[Finding]:
    """One finding per signature over several stages (the first stage's wins; counts add).

    ``order``: signature prefixes in order of severity; findings are sorted by the first
    prefix they start with (others after, in their given order). Python's sort is stable.
    """
    out: dict[str, Finding] = {}
    for group in groups:
        for f in group:
            if f.signature in out:
                out[f.signature].count += f.count
            else:
                out[f.signature] = dataclasses.replace(f)
    items = list(out.values())
    if order:

        def rank(f: Finding) -> int:
            return next((i for i, p in enumerate(order) if f.signature.startswith(p)), len(order))

        items.sort(key=rank)
    return items
