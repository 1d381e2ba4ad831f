"""Property verification: method x scenario x property -> :class:`~ptzcbf_bench.verify.verdict.Verdict`.

The pieces a property check is made of, and the runner that calls every check
(this module re-exports them from where they live):

- :class:`~ptzcbf_bench.verify.context.CheckContext` — one method on one scenario
  with one solver: cases, method instances, fresh solves at a state, and cached
  closed-loop runs (:class:`~ptzcbf_bench.verify.runs.RunRecord`; one run serves
  every property that looks at it);
- :class:`~ptzcbf_bench.verify.evaluation.Evaluation`, ``SearchStats``,
  ``SearchResult``, ``Outcome`` — the records (:mod:`ptzcbf_bench.verify.evaluation`);
- :func:`~ptzcbf_bench.verify.search.search` — Hypothesis looks for an example whose
  :class:`Evaluation` fails and shrinks it; the shrunk example is the counterexample.
  Searches run with an explicit seed and no example database, so ``seed`` + profile
  reproduce them anywhere; :func:`~ptzcbf_bench.verify.search.survey` samples without
  stopping (for the fraction of failing examples and the worst margin, steered by ``target``);
- :func:`~ptzcbf_bench.verify.checks.property_check` — the decorator that turns
  ``fn(ctx, **options) -> Outcome`` into the registered check ``check(method, scenario,
  *, solver, settings, seed, ...) -> Verdict`` (timing, applicability, errors as
  verdicts), with the stages :func:`check_points` and :func:`check_runs`;
- :func:`~ptzcbf_bench.verify.jobs.verify` — the runner; ``ptzcbf-bench verify`` is its
  command line; :func:`~ptzcbf_bench.verify.meta.verdict_meta` — the provenance block.

Applicability: a check returns ``not_applicable`` when the method cannot be built
for the scenario's system, when its own ``applies`` test says so, or — for
claim-based properties (``convergence_by_T``, ``slack_sign``, ``settling_bound``) —
when the method class declares ``claims`` (a set of property keys) without it.
"""

from __future__ import annotations

from ptzcbf_bench.verify.checks import CLAIM_BASED, check_points, check_runs, property_check
from ptzcbf_bench.verify.context import CheckContext
from ptzcbf_bench.verify.context import default_seed as default_seed
from ptzcbf_bench.verify.evaluation import Evaluation, Outcome, SearchResult, SearchStats
from ptzcbf_bench.verify.evaluation import PropertyFn as PropertyFn
from ptzcbf_bench.verify.jobs import verify
from ptzcbf_bench.verify.meta import verdict_meta
from ptzcbf_bench.verify.runs import RunRecord, input_violation, tight_rows
from ptzcbf_bench.verify.runs import status_found as status_found
from ptzcbf_bench.verify.search import search, survey, survey_items

__all__ = [
    "CLAIM_BASED",
    "CheckContext",
    "Evaluation",
    "Outcome",
    "RunRecord",
    "SearchResult",
    "SearchStats",
    "check_points",
    "check_runs",
    "input_violation",
    "property_check",
    "search",
    "survey",
    "survey_items",
    "tight_rows",
    "verdict_meta",
    "verify",
]
