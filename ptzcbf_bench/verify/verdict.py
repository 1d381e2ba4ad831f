"""Verdicts of property checks, and the ``verdicts.json`` file that holds them.

A property check (``ptzcbf_bench.properties.<key>``) judges one claim for one
method on one scenario and returns one :class:`Verdict`.

``verdicts.json`` schema (version 1)
------------------------------------
::

    {
      "meta": {
        "schema": 1,
        "date": "2025-01-01T12:00:00+00:00",      # UTC, ISO 8601
        "command": "ptzcbf-bench verify ...",     # how the file was made
        "profile": "ci",                          # hypothesis profile name
        "settings": {"max_examples": 40, "derandomize": true, ...},
        "solver": "quadprog", "solver_profile": "default",
        "versions": {"ptzcbf_bench": "0.1.0", "python": "3.11.9", "numpy": ..., "scipy": ...,
                     "hypothesis": ..., "solvers": {"quadprog": "0.1.13", ...}},
        "elapsed_s": 12.3
      },
      "verdicts": [record, ...]                   # one per method x scenario x property
    }

Each ``record`` is :meth:`Verdict.to_dict`::

    {
      "method": "pt_zcbf", "scenario": "acc_seed_4_2", "property": "forward_invariance",
      "verdict": "holds" | "proved" | "fails" | "not_applicable" | "error",
      "claim": "max_t h_s(x(t)) <= tol ...",     # what was checked, in words
      "reference": "Thm 3, Lemma 1",              # where the claim comes from
      "solver": "quadprog",
      "counterexample": null | {                  # present exactly when verdict == "fails"
        "kind": "state" | "run",                  # a sampled (x, t), or a closed-loop run
        "state": [..] | null, "state_names": [..],
        "time": 1.23 | null,                      # s
        "parameters": {..},                       # scenario parameters of the case (run: all)
        "quantity": "max_t h_s",                  # the failing quantity
        "value": 0.31, "threshold": 1e-6,
        "excess": 0.31,                           # how far past the threshold (> 0)
        "details": {..}                           # property-specific (inputs, rows, ...)
      },
      "cause": "control_sharing fails here: the input bound is active ...",  # "" unless fails
      "findings": [                               # every distinct finding; [] unless fails
        {"signature": "safety row switched off",  # the cause signature the failures are grouped by
         "cause": "...",                          # that finding's cause, in words
         "count": 12,                             # failing examples with this signature
         "counterexample": {..},                  # its own shrunk counterexample (form as above)
         "reproduce": "ptzcbf-bench verify ..."}, # command that checks it again
        ...                                       # the first is the primary: counterexample/cause above
      ],
      "note": "...",                              # observations, whatever the verdict
      "message": "...",                           # not_applicable: why; error: the exception
      "seed": 123456789,                          # hypothesis seed of the search
      "reproduce": "ptzcbf-bench verify --method ... --seed 123456789",
      "statistics": {
        "examples": 57,                           # evaluations (generation + shrinking)
        "failures": 12, "fraction_failed": 0.21,  # over the survey (see "survey")
        "worst_margin": -0.43,                    # min over examples of threshold - value
        "worst": {..},                            # the worst example's quantity and place
        ...                                       # property-specific
      },
      "elapsed_s": 3.2
    }

``proved`` (distinct from ``holds``: no counterexample found) comes only from ``verify --certify``:
interval arithmetic showed the claim on the whole declared region. Such a record's
``statistics.certify`` (:attr:`Verdict.certify`) is
:meth:`~ptzcbf_bench.verify.certify.CertifyResult.to_dict` (region, boxes, volume fractions, witnesses).

Margins are ``threshold - value``: ``>= 0`` holds, ``< 0`` fails. Non-finite floats are written as the
strings ``"NaN"``, ``"Infinity"`` and ``"-Infinity"`` (strict JSON) and read back as floats.
"""

from __future__ import annotations

import builtins
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ptzcbf_bench.model.errors import InvalidArgument

__all__ = [
    "SCHEMA_VERSION",
    "VERDICTS",
    "Counterexample",
    "Verdict",
    "from_jsonable",
    "read_verdicts",
    "to_jsonable",
    "verdicts_cover",
    "write_verdicts",
]

SCHEMA_VERSION = 1
VERDICTS = ("holds", "proved", "fails", "not_applicable", "error")
_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def to_jsonable(obj: Any) -> Any:
    """Plain JSON types: numpy scalars/arrays to Python, non-finite floats to strings."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, str | bool) or obj is None:
        return obj
    if isinstance(obj, int) and not isinstance(obj, bool):
        return int(obj)
    if hasattr(obj, "tolist") and not isinstance(obj, float):  # numpy arrays and scalars
        return to_jsonable(obj.tolist())
    if isinstance(obj, float):
        if math.isnan(obj):
            return "NaN"
        if math.isinf(obj):
            return "Infinity" if obj > 0 else "-Infinity"
        return obj
    if isinstance(obj, Sequence | set | frozenset):
        return [to_jsonable(v) for v in obj]
    return str(obj)


def from_jsonable(obj: Any) -> Any:
    """Inverse of :func:`to_jsonable` for non-finite floats."""
    if isinstance(obj, dict):
        return {k: from_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_jsonable(v) for v in obj]
    if isinstance(obj, str) and obj in _NONFINITE:
        return _NONFINITE[obj]
    return obj


@dataclass
class Counterexample:
    """Where a claim fails, by how much (the shrunk example of the search).

    Attributes
    ----------
    kind : {"state", "run"}
        A sampled state/time, or a closed-loop run (then ``state``/``time`` are where
        the failing quantity is worst along it).
    state : list of float or None
        ``x`` (n,), in the system's units.
    state_names : list of str
    time : float or None
        Seconds.
    parameters : dict
        Scenario parameters of the case (only those the search varied, plus ``x0``
        for runs).
    quantity : str
        The failing quantity (``"max_t h_s"``, ``"delta1*"`` ...).
    value, threshold : float
        The quantity and the bound it must stay below.
    excess : float
        ``value - threshold`` (> 0).
    details : dict
        Property-specific evidence (input, active rows, solver status ...).
    """

    kind: str
    quantity: str
    value: float
    threshold: float
    state: list[float] | None = None
    state_names: list[str] = field(default_factory=list)
    time: float | None = None
    parameters: dict[str, Any] = field(default_factory=dict)
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def excess(self) -> float:
        return float(self.value - self.threshold)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "state": self.state,
            "state_names": list(self.state_names),
            "time": self.time,
            "parameters": dict(self.parameters),
            "quantity": self.quantity,
            "value": self.value,
            "threshold": self.threshold,
            "excess": self.excess,
            "details": dict(self.details),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Counterexample:
        return cls(
            kind=d["kind"],
            quantity=d["quantity"],
            value=float(d["value"]),
            threshold=float(d["threshold"]),
            state=None if d.get("state") is None else [float(v) for v in d["state"]],
            state_names=list(d.get("state_names", [])),
            time=None if d.get("time") is None else float(d["time"]),
            parameters=dict(d.get("parameters", {})),
            details=dict(d.get("details", {})),
        )

    def short(self) -> str:
        """One line: where and by how much."""
        where = []
        if self.parameters:
            where.append(", ".join(f"{k}={_fmt(v)}" for k, v in self.parameters.items() if k != "x0"))
        if self.state is not None:
            names = self.state_names or [f"x{i}" for i in range(len(self.state))]
            where.append("x=(" + ", ".join(f"{n}={_fmt(v)}" for n, v in zip(names, self.state)) + ")")
        if self.time is not None:
            where.append(f"t={_fmt(self.time)}")
        return f"{self.quantity} = {_fmt(self.value)} > {_fmt(self.threshold)} at " + "; ".join(w for w in where if w)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


@dataclass
class Verdict:
    """One property's verdict for one method on one scenario (see the module docstring)."""

    method: str
    scenario: str
    property: str
    verdict: str
    claim: str = ""
    reference: str = ""
    solver: str = ""
    counterexample: Counterexample | None = None
    cause: str = ""
    note: str = ""
    message: str = ""
    seed: int | None = None
    reproduce: str = ""
    statistics: dict[str, Any] = field(default_factory=dict)
    elapsed_s: float = 0.0
    findings: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise InvalidArgument("verdict", self.verdict, f"expected one of {VERDICTS}")
        if self.verdict == "fails" and self.counterexample is None:
            raise InvalidArgument("counterexample", None, "a 'fails' verdict needs its counterexample")

    @builtins.property  # the field ``property`` shadows the builtin in this class body
    def holds(self) -> bool:
        return self.verdict == "holds"

    @builtins.property
    def signatures(self) -> list[str]:
        """The cause signatures of :attr:`findings`, primary first."""
        return [str(f.get("signature", "")) for f in self.findings]

    @builtins.property
    def certify(self) -> dict[str, Any] | None:
        """The certify block (regions, volumes, boxes) of a ``--certify`` verdict, else None."""
        block = self.statistics.get("certify")
        return block if isinstance(block, dict) else None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record (non-finite floats as strings), its keys in :data:`_RECORD_KEYS` order."""
        out = {k: getattr(self, k) for k in _RECORD_KEYS}
        out["counterexample"] = None if self.counterexample is None else self.counterexample.to_dict()
        return to_jsonable(out)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Verdict:
        d = from_jsonable(dict(d))
        ce = d.get("counterexample")
        kw: dict[str, Any] = {k: d[k] for k in ("method", "scenario", "property", "verdict")}
        kw.update({k: d.get(k, "") for k in ("claim", "reference", "solver", "cause", "note", "message", "reproduce")})
        return cls(
            **kw,
            counterexample=None if ce is None else Counterexample.from_dict(ce),
            seed=d.get("seed"),
            statistics=dict(d.get("statistics", {})),
            elapsed_s=float(d.get("elapsed_s", 0.0)),
            findings=[dict(f) for f in d.get("findings", [])],
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), allow_nan=False, sort_keys=False)

    @classmethod
    def from_json(cls, text: str) -> Verdict:
        return cls.from_dict(json.loads(text))

    def summary(self) -> str:
        """One line for tables and assertion messages."""
        head = f"{self.method} / {self.scenario} / {self.property}: {self.verdict}"
        if self.verdict == "fails" and self.counterexample is not None:
            return f"{head}: {self.counterexample.short()}" + (f" — {self.cause}" if self.cause else "")
        if self.message:
            return f"{head}: {self.message}"
        return head


_RECORD_KEYS = (
    *("method", "scenario", "property", "verdict", "claim", "reference", "solver", "counterexample", "cause"),
    *("findings", "note", "message", "seed", "reproduce", "statistics", "elapsed_s"),
)
"""The keys of :meth:`Verdict.to_dict`, in the order ``verdicts.json`` writes them."""


def write_verdicts(
    path: str | os.PathLike[str], verdicts: Iterable[Verdict], meta: Mapping[str, Any] | None = None
) -> Path:
    """Write ``{"meta": ..., "verdicts": [...]}`` atomically (see the module docstring)."""
    from ptzcbf_bench.model.io import atomic_write

    doc = {
        "meta": to_jsonable({"schema": SCHEMA_VERSION, **(meta or {})}),
        "verdicts": [v.to_dict() for v in verdicts],
    }
    text = json.dumps(doc, indent=2, allow_nan=False)
    return atomic_write(path, lambda p: p.write_text(text + "\n"))


def read_verdicts(path: str | os.PathLike[str]) -> tuple[dict[str, Any], list[Verdict]]:
    """Read a ``verdicts.json``: ``(meta, verdicts)``.

    Raises InvalidArgument naming ``path``: ``"no such file"`` when it is missing, ``"cannot
    read it (...)"`` when the system refuses, ``"malformed: <reason>"`` when it is not a
    verdicts file of this schema (bad JSON, no ``verdicts`` list, a record lacking a key).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InvalidArgument("path", str(path), "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidArgument("path", str(path), f"cannot read it ({exc})") from None
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise InvalidArgument("path", str(path), f"malformed: not JSON ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("verdicts"), list):
        raise InvalidArgument("path", str(path), "malformed: not a verdicts file (no 'verdicts' list)")
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise InvalidArgument("path", str(path), f"malformed: 'meta' is a {type(meta).__name__}, not an object")
    verdicts = []
    for i, record in enumerate(doc["verdicts"]):
        try:
            if not isinstance(record, dict):
                raise TypeError(f"a {type(record).__name__}, not an object")
            verdicts.append(Verdict.from_dict(record))
        except KeyError as exc:
            raise InvalidArgument("path", str(path), f"malformed: verdicts[{i}] has no {exc}") from None
        except (TypeError, ValueError) as exc:
            raise InvalidArgument("path", str(path), f"malformed: verdicts[{i}]: {exc}") from None
    return from_jsonable(meta), verdicts


def verdicts_cover(
    path: str | os.PathLike[str],
    methods: Iterable[str],
    scenarios: Iterable[str],
    properties: Iterable[str],
    *,
    solver: str,
    profile: str,
) -> bool:
    """``path`` reads back and holds one verdict per method x scenario x property, of ``solver`` and ``profile``."""
    if not Path(path).is_file():
        return False
    try:
        meta, verdicts = read_verdicts(path)
    except InvalidArgument:
        return False
    want = {(m, s, p) for m in methods for s in scenarios for p in properties}
    have = [(v.method, v.scenario, v.property) for v in verdicts]
    same = meta.get("profile") == profile and meta.get("solver") == solver
    return same and len(have) == len(want) == len(set(have) & want)
