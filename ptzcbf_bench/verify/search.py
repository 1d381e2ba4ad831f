"""Hypothesis searches over examples: :func:`search` (find and shrink), :func:`survey` (sample all).

Searches run with an explicit seed and no example database, so ``seed`` + profile reproduce them anywhere.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import numpy as np
from hypothesis import HealthCheck, Phase, Verbosity, given, target
from hypothesis import seed as hypothesis_seed
from hypothesis import settings as hyp_settings
from hypothesis import strategies as st
from hypothesis.errors import Flaky, Unsatisfiable

from ptzcbf_bench.verify.evaluation import Evaluation, SearchResult, SearchStats

__all__ = ["search", "survey", "survey_items"]


class _Found(Exception):
    def __init__(self, example: Any, ev: Evaluation) -> None:
        super().__init__(ev.quantity)
        self.example = example
        self.ev = ev


def _hyp_settings(base: hyp_settings, max_examples: int, phases: Sequence[Phase]) -> hyp_settings:
    return hyp_settings(
        base,
        max_examples=max(1, int(max_examples)),
        database=None,
        derandomize=False,
        deadline=None,
        phases=tuple(phases),
        report_multiple_bugs=False,
        suppress_health_check=list(HealthCheck),
        print_blob=False,
        verbosity=Verbosity.quiet,
    )


@contextlib.contextmanager
def _reproducible() -> Iterator[None]:
    """Keep Hypothesis from drawing constants found in whatever local modules are imported.

    Which modules are loaded differs between ``ptzcbf-bench verify``, pytest and a script, so with
    them the same seed would give different examples. A no-op on a Hypothesis without that feature.
    """
    try:
        from hypothesis.internal.conjecture import providers
        from hypothesis.internal.constants_ast import Constants

        original = providers._get_local_constants
        cache = providers.CONSTANTS_CACHE
    except (ImportError, AttributeError):  # pragma: no cover - other Hypothesis versions
        yield
        return
    empty = Constants()
    providers._get_local_constants = lambda: empty
    cache.cache.clear()
    try:
        yield
    finally:
        providers._get_local_constants = original
        cache.cache.clear()


def _target(ev: Evaluation) -> None:
    m = ev.margin
    if math.isfinite(m):
        target(float(np.clip(-m, -1e300, 1e300)), label=ev.quantity)


def _run(
    strategy: st.SearchStrategy[Any],
    body: Callable[[Any], None],
    settings: hyp_settings,
    seed: int,
    max_examples: int,
    phases: Sequence[Phase],
) -> None:
    """Run ``body`` on the examples Hypothesis draws (seeded, without local constants)."""
    inner = hypothesis_seed(seed)(_hyp_settings(settings, max_examples, phases)(given(strategy)(body)))
    with _reproducible():
        inner()


def search(
    strategy: st.SearchStrategy[Any],
    evaluate: Callable[[Any], Evaluation | None],
    *,
    settings: hyp_settings,
    seed: int,
    max_examples: int,
) -> SearchResult:
    """Look for a failing example and shrink it (Hypothesis, explicit seed, no database).

    ``evaluate(example)`` returns an :class:`Evaluation` (``None``: the example says
    nothing, e.g. the QP had no solution). Every call is counted in the stats,
    shrinking included. The shrunk example is the last failing call: Hypothesis
    replays the minimal example last.
    """
    stats = SearchStats()
    last: list[tuple[Any, Evaluation]] = []

    def body(example: Any) -> None:
        ev = evaluate(example)
        stats.add(ev)
        if ev is None:
            return
        _target(ev)
        if ev.failed:
            last[:] = [(example, ev)]
            raise _Found(example, ev)

    try:
        _run(strategy, body, settings, seed, max_examples, (Phase.generate, Phase.target, Phase.shrink))
    except _Found as found:
        return SearchResult(found.ev, found.example, stats)
    except (Flaky, Unsatisfiable) as exc:  # flaky replays, no valid example: keep the last failure if any
        if last:
            ex, ev = last[0]
            return SearchResult(ev, ex, stats, note=f"not shrunk ({type(exc).__name__})")
        return SearchResult(None, None, stats, note=f"no valid examples ({type(exc).__name__})")
    return SearchResult(None, None, stats)


def survey(
    strategy: st.SearchStrategy[Any],
    evaluate: Callable[[Any], Evaluation | None],
    *,
    settings: hyp_settings,
    seed: int,
    max_examples: int,
) -> SearchStats:
    """Evaluate ``max_examples`` examples without stopping at a failure (targeted at the worst)."""
    stats = SearchStats()

    def body(example: Any) -> None:
        ev = evaluate(example)
        stats.add(ev)
        if ev is not None:
            _target(ev)

    with contextlib.suppress(Unsatisfiable):  # no valid example: the stats say so (no examples)
        _run(strategy, body, settings, seed, max_examples, (Phase.generate, Phase.target))
    return stats


def survey_items(items: Iterable[Any], evaluate: Callable[[Any], Evaluation | None]) -> SearchStats:
    """Evaluate a fixed list (e.g. the scenario's own sweep values)."""
    stats = SearchStats()
    for item in items:
        stats.add(evaluate(item))
    return stats
