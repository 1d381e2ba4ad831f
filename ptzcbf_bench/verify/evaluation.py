"""The records a property check is made of: one judged example, counts over many, a check's outcome.

- :class:`Evaluation` — one example judged (quantity, threshold, where, failed);
- :class:`SearchStats` / :class:`SearchResult` — counts over the evaluated examples
  and what a search found;
- :class:`Outcome` — what a property function returns (the check decorator of
  :mod:`ptzcbf_bench.verify.checks` turns it into a :class:`~ptzcbf_bench.verify.verdict.Verdict`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.verify.verdict import Counterexample

__all__ = ["Evaluation", "Outcome", "PropertyFn", "SearchResult", "SearchStats"]


@dataclass
class Evaluation:
    """One example judged: the quantity, its threshold, where, and whether it fails.

    ``margin = threshold - value`` (``< 0`` usually means fails; ``failed`` decides).
    """

    failed: bool
    quantity: str
    value: float
    threshold: float
    state: FloatArray | None = None
    time: float | None = None
    parameters: dict[str, Any] = field(default_factory=dict)
    details: dict[str, Any] = field(default_factory=dict)
    kind: str = "state"

    @property
    def margin(self) -> float:
        return float(self.threshold - self.value)

    def counterexample(self, state_names: Sequence[str]) -> Counterexample:
        return Counterexample(
            kind=self.kind,
            quantity=self.quantity,
            value=float(self.value),
            threshold=float(self.threshold),
            state=None if self.state is None else [float(v) for v in np.asarray(self.state).ravel()],
            state_names=list(state_names),
            time=None if self.time is None else float(self.time),
            parameters=dict(self.parameters),
            details=dict(self.details),
        )

    def place(self) -> dict[str, Any]:
        """Where, for statistics (``worst``)."""
        return {
            "quantity": self.quantity,
            "value": self.value,
            "threshold": self.threshold,
            "state": None if self.state is None else np.asarray(self.state).tolist(),
            "time": self.time,
            "parameters": dict(self.parameters),
        }


@dataclass
class SearchStats:
    """Counts over evaluated examples (vacuous ones are counted apart)."""

    examples: int = 0
    vacuous: int = 0
    failures: int = 0
    worst: Evaluation | None = None

    def add(self, ev: Evaluation | None) -> None:
        if ev is None:
            self.vacuous += 1
            return
        self.examples += 1
        self.failures += int(ev.failed)
        if self.worst is None or _rank(ev) < _rank(self.worst):
            self.worst = ev

    @property
    def fraction_failed(self) -> float:
        return self.failures / self.examples if self.examples else float("nan")

    def to_dict(self) -> dict[str, Any]:
        return {
            "examples": self.examples,
            "vacuous": self.vacuous,
            "failures": self.failures,
            "fraction_failed": self.fraction_failed,
            "worst_margin": None if self.worst is None else self.worst.margin,
            "worst": None if self.worst is None else self.worst.place(),
        }


def _rank(ev: Evaluation) -> tuple[int, float]:
    m = ev.margin
    return (0 if ev.failed else 1, m if math.isfinite(m) else (-math.inf if ev.failed else math.inf))


@dataclass
class SearchResult:
    """A search's outcome: the shrunk failing evaluation (or None) and the counts."""

    found: Evaluation | None
    example: Any
    stats: SearchStats
    note: str = ""


@dataclass
class Outcome:
    """What a property function returns; the decorator makes the :class:`Verdict`."""

    verdict: str
    counterexample: Evaluation | None = None
    cause: str = ""
    note: str = ""
    message: str = ""
    statistics: dict[str, Any] = field(default_factory=dict)


PropertyFn = Callable[..., Outcome]
