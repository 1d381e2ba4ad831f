"""Statistical bounds: Monte Carlo over a scenario's initial set and a Clopper-Pearson bound.

``N`` runs from points drawn uniformly from :attr:`Scenario.initial_set` give ``P(violation) <= eps``
with confidence ``1 - alpha``: ``eps = Beta^{-1}(1 - alpha; k + 1, N - k)`` for ``k`` violations
(``1`` if ``k = N``; 0 of 3000 gives 0.000998 at 95 %).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import Scenario
from ptzcbf_bench.verify.falsify import MarginFn

__all__ = ["MonteCarloResult", "clopper_pearson_upper", "monte_carlo", "monte_carlo_from"]


def clopper_pearson_upper(violations: int, n: int, confidence: float = 0.95) -> float:
    """Exact one-sided upper confidence bound on a binomial probability.

    Parameters
    ----------
    violations : int
        Violations observed, ``0 <= violations <= n``.
    n : int
        Independent runs, ``n >= 1``.
    confidence : float
        ``1 - alpha`` in (0, 1).

    Returns
    -------
    float
        ``eps`` with ``P(violation) <= eps`` at that confidence.
    """
    from scipy.stats import beta

    if isinstance(n, bool) or int(n) != n or n < 1:
        raise InvalidArgument("n", n, "expected a positive number of runs")
    if isinstance(violations, bool) or int(violations) != violations or not 0 <= violations <= n:
        raise InvalidArgument("violations", violations, f"expected an integer in 0..{n}")
    if not 0.0 < confidence < 1.0:
        raise InvalidArgument("confidence", confidence, "expected a number in (0, 1)")
    if violations == n:
        return 1.0
    return float(beta.ppf(confidence, violations + 1, n - violations))


@dataclass
class MonteCarloResult:
    """What :func:`monte_carlo` measured.

    Attributes
    ----------
    n : int
        Runs (points of the initial set simulated).
    violations : int
        Runs with margin ``< threshold``.
    bound : float
        Clopper-Pearson upper bound on the violation probability at ``confidence``.
    confidence : float
    rate : float
        ``violations / n``.
    margins : ndarray, shape (n,)
        Each run's margin, in draw order.
    points : list of dict
        The drawn points (override mappings), in draw order.
    seed : int
    """

    n: int
    violations: int
    bound: float
    confidence: float
    rate: float
    margins: FloatArray
    points: list[dict[str, Any]] = field(repr=False)
    seed: int = 0
    threshold: float = 0.0

    def statement(self) -> str:
        """``"no counterexample in N runs; P(violation) <= eps (95%)"`` (or the count found)."""
        conf = f"{100 * self.confidence:g}%"
        if self.violations == 0:
            return f"no counterexample in {self.n} runs; P(violation) <= {self.bound:.3g} ({conf})"
        return f"{self.violations} violations in {self.n} runs; P(violation) <= {self.bound:.3g} ({conf})"

    def counterexamples(self) -> list[dict[str, Any]]:
        """The points of the violating runs, in draw order."""
        return [p for p, m in zip(self.points, self.margins) if m < self.threshold]

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (no per-run data): n, violations, bound, confidence, rate, seed."""
        return {
            "n": self.n,
            "violations": self.violations,
            "bound": self.bound,
            "confidence": self.confidence,
            "rate": self.rate,
            "seed": self.seed,
            "statement": self.statement(),
        }


def monte_carlo(
    scenario: Scenario,
    margin: MarginFn,
    n: int,
    *,
    seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
    confidence: float = 0.95,
    threshold: float = 0.0,
    chunk: int = 2000,
) -> MonteCarloResult:
    """Simulate ``n`` points drawn uniformly from the scenario's initial set and bound the violation probability.

    Parameters
    ----------
    scenario : Scenario
        Must declare :attr:`Scenario.initial_set`.
    margin : MarginFn
        ``points -> margins`` (e.g. :func:`~ptzcbf_bench.verify.falsify.batch_margin`); ``< threshold``
        is a violation.
    n : int
        Runs.
    seed : int
        Seeds the draw (``numpy.random.default_rng(seed)``).
    overrides : mapping, optional
        Scenario parameters fixed for every run.
    confidence : float
        Of the Clopper-Pearson bound.
    chunk : int
        Points per call of ``margin`` (one batch each; bounds memory and time per call).

    Returns
    -------
    MonteCarloResult
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InvalidArgument("n", n, "expected a positive number of runs")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise InvalidArgument("chunk", chunk, "expected a positive number of points per batch")
    if scenario.initial_set is None:
        raise InvalidArgument("scenario", scenario.name, "declares no initial set to sample")
    rng = np.random.default_rng(seed)
    points = scenario.initial_set.sample(rng, n, scenario, overrides)
    margins = np.empty(n)
    for start in range(0, n, chunk):
        part = points[start : start + chunk]
        got = np.asarray(margin(part), dtype=np.float64).reshape(-1)
        if got.shape != (len(part),):
            raise InvalidArgument("margin", got.shape, f"expected {len(part)} margins, one per point")
        margins[start : start + len(part)] = got
    return monte_carlo_from(points, margins, seed=seed, confidence=confidence, threshold=threshold)


def monte_carlo_from(
    points: list[dict[str, Any]],
    margins: Any,
    *,
    seed: int = 0,
    confidence: float = 0.95,
    threshold: float = 0.0,
) -> MonteCarloResult:
    """The bound of runs already simulated: ``points`` drawn uniformly from the initial set, one margin each.

    A NaN margin (no finite quantity) counts as a violation, as in :func:`monte_carlo`.
    """
    m = np.asarray(margins, dtype=np.float64).reshape(-1)
    n = len(points)
    if n < 1 or m.shape != (n,):
        raise InvalidArgument("margins", m.shape, f"expected one margin per point ({n} points, at least one)")
    m = np.where(np.isnan(m), -math.inf, m)
    k = int(np.count_nonzero(m < threshold))
    return MonteCarloResult(
        n=n,
        violations=k,
        bound=clopper_pearson_upper(k, n, confidence),
        confidence=confidence,
        rate=k / n,
        margins=m,
        points=list(points),
        seed=seed,
        threshold=threshold,
    )
