"""The records a property check is made of: one judged example, counts over many, a check's outcome."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.verify.verdict import Counterexample

__all__ = ["Evaluation", "Finding", "Outcome", "PropertyFn", "SearchResult", "SearchStats"]


@dataclass
class Evaluation:
    """One example judged: the quantity, its threshold, where, and whether it fails.

    ``margin = threshold - value`` (``< 0`` usually means fails; ``failed`` decides).
    ``signature`` names the cause a failing example shows (``"safety row switched off"``,
    ``"solver failure: quadprog"``, ...): failures are grouped by it into findings.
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
    signature: str = ""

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
    by_signature: dict[str, int] = field(default_factory=dict)
    worst_by_signature: dict[str, Evaluation] = field(default_factory=dict)

    def add(self, ev: Evaluation | None) -> None:
        if ev is None:
            self.vacuous += 1
            return
        self.examples += 1
        self.failures += int(ev.failed)
        if self.worst is None or _rank(ev) < _rank(self.worst):
            self.worst = ev
        if ev.failed:
            sig = ev.signature
            self.by_signature[sig] = self.by_signature.get(sig, 0) + 1
            w = self.worst_by_signature.get(sig)
            if w is None or _rank(ev) < _rank(w):
                self.worst_by_signature[sig] = ev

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
            "signatures": dict(self.by_signature),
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
class Finding:
    """One distinct cause of failure: its signature, its own (shrunk) counterexample, its cause.

    Attributes
    ----------
    signature : str
        The cause signature the failures are grouped by.
    evaluation : Evaluation
        The finding's counterexample (from a search restricted to this signature).
    count : int
        Failing examples with this signature (survey and search).
    cause : str
        The cause in words (filled by the property).
    """

    signature: str
    evaluation: Evaluation
    count: int = 1
    cause: str = ""


@dataclass
class Outcome:
    """What a property function returns; the decorator makes the :class:`Verdict`.

    ``findings`` (primary first) lists every distinct cause; when it is given and
    ``counterexample`` is not, the primary finding's evaluation and cause are used.
    """

    verdict: str
    counterexample: Evaluation | None = None
    cause: str = ""
    note: str = ""
    message: str = ""
    statistics: dict[str, Any] = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)


PropertyFn = Callable[..., Outcome]
