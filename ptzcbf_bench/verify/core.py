"""Property verification: method x scenario x property -> :class:`~ptzcbf_bench.verify.verdict.Verdict`.

Re-exports the pieces a check is made of: :class:`~ptzcbf_bench.verify.context.CheckContext`
(cases, solves and cached runs of one method x scenario x solver), the records of
:mod:`~ptzcbf_bench.verify.evaluation`, the Hypothesis searches of :mod:`~ptzcbf_bench.verify.search`,
the decorator :func:`~ptzcbf_bench.verify.checks.property_check` and the runner
:func:`~ptzcbf_bench.verify.jobs.verify` (``ptzcbf-bench verify``).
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
