"""What the report reads from a results folder, whatever wrote it: the data classes and JSON helpers.

:mod:`ptzcbf_bench.report.load` fills them from a ``reproduce`` folder and
:mod:`ptzcbf_bench.report.sources` from a ``bench`` or ``sweep`` folder.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

__all__ = [
    "KINDS",
    "Bench",
    "Results",
    "ScenarioInfo",
    "as_dict",
    "as_list",
    "check_parquet",
    "modified",
    "num",
    "number",
    "nums",
    "read_csv",
    "read_json",
    "registry_info",
]

# What wrote the folder: ``reproduce --out``, ``bench --out`` or ``sweep --out``.
KINDS = ("reproduce", "bench", "sweep")


@dataclass
class ScenarioInfo:
    """What the figures need to draw a scenario's bounds (each may be unknown: ``None``).

    Attributes
    ----------
    T : float or None
        Prescribed time, seconds.
    v_d : float or None
        Desired speed, m/s (the tracking target).
    u_lower, u_upper : list of float or None
        Input box, one entry per input (newtons for the ACC).
    s_bar : float or None
        The safety-priority switch level of ``h_s``, metres.
    figures : dict of str to int
        Column -> the paper's figure number (``{"v_f": 2, "h_s": 3, "u": 4}``).
    """

    name: str
    T: float | None = None
    v_d: float | None = None
    u_lower: list[float] | None = None
    u_upper: list[float] | None = None
    s_bar: float | None = None
    state_names: list[str] = field(default_factory=list)
    input_names: list[str] = field(default_factory=list)
    figures: dict[str, int] = field(default_factory=dict)
    params: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    reference: str = ""
    system: str = ""
    sweep: str | None = None
    cases: list[str] = field(default_factory=list)
    methods: dict[str, dict[str, Any]] = field(default_factory=dict)
    source: str = "manifest"


@dataclass
class Bench:
    """A solver benchmark (``bench --out``): its summary per configuration and what came with it."""

    summary: pd.DataFrame
    meta: dict[str, Any]
    profile_png: bytes | None
    profile_svg: str | None
    notes: list[str]
    closed_loop: pd.DataFrame | None = None
    folder: str = "bench"  # where its files are, relative to the results folder ("" at its root)
    qpbenchmark: pd.DataFrame | None = None  # qpbenchmark.csv: qpbenchmark's metrics per configuration


@dataclass
class Results:
    """One results folder, read.

    ``kind`` is what wrote it (:data:`KINDS`). ``summary`` has one row per closed-loop run (columns
    ``scenario``, ``method``, ``case`` and the metrics; empty for a bench folder). ``frame_files`` maps
    (scenario, method) to its trajectory files as (case label, path) (a sweep's, one per case); without
    an entry, ``<scenario>/<method>/trajectories.parquet``.
    """

    root: Path
    manifest: dict[str, Any]
    summary: pd.DataFrame
    scenarios: dict[str, ScenarioInfo]
    methods: list[str]
    verdicts: list[dict[str, Any]] | None
    verdicts_meta: dict[str, Any]
    bench: Bench | None
    notes: list[str]
    kind: str = "reproduce"
    certify: list[dict[str, Any]] | None = None  # certify.json: interval branch-and-bound verdicts (regions)
    frame_files: dict[tuple[str, str], list[tuple[str, Path]]] = field(default_factory=dict)
    damaged: list[str] = field(default_factory=list)  # "FILE: why" of each part that could not be read
    partial: dict[tuple[str, str], int] = field(default_factory=dict)  # (scenario, method) -> cases left out
    viability: dict[str, Any] | None = None  # viability.json: the methods on the viable set (reproduce)
    _frames: dict[tuple[str, str], pd.DataFrame | None] = field(default_factory=dict)

    def trajectories(self, scenario: str, method: str) -> pd.DataFrame | None:
        """The saved long table of ``scenario``/``method`` (column ``case`` first), or None."""
        key = (scenario, method)
        if key not in self._frames:
            files = self.frame_files.get(key)
            path = self.root / scenario / method / "trajectories.parquet"
            self._frames[key] = self._read_cases(files) if files else self._read_parquet(path)
        return self._frames[key]

    def _read_parquet(self, path: Path) -> pd.DataFrame | None:
        root = self.root.resolve()
        path = path.resolve()
        if root not in path.parents or not path.is_file():
            return None
        try:
            return pd.read_parquet(path)
        except (OSError, ValueError) as exc:
            self.notes.append(f"could not read {path.relative_to(root)}: {exc}")
            return None

    def _read_cases(self, files: list[tuple[str, Path]]) -> pd.DataFrame | None:
        frames = []
        for label, path in files:
            df = self._read_parquet(path)
            if df is not None:
                frames.append(df.drop(columns=["case"], errors="ignore").assign(case=label))
        if not frames:
            return None
        out = pd.concat(frames, ignore_index=True)
        return out[["case", *[c for c in out.columns if c != "case"]]]


def as_dict(value: Any) -> dict[str, Any]:
    """``value`` if it is a dict, else ``{}`` (JSON from other tools may hold anything)."""
    return value if isinstance(value, dict) else {}


def as_list(value: Any) -> list[Any]:
    """``value`` if it is a list, else ``[]``."""
    return value if isinstance(value, list) else []


def read_json(path: Path, notes: list[str], damaged: list[str] | None = None, name: str | None = None) -> Any:
    """The JSON in ``path``; None if it is missing or unreadable (a note, or given ``damaged`` a damaged part)."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        if damaged is not None:
            damaged.append(f"{name or path.name}: {_why(exc)}")
        else:
            notes.append(f"{path.name} is unreadable and was ignored: {exc}")
        return None


def read_csv(path: Path, damaged: list[str], name: str) -> pd.DataFrame | None:
    """The table in ``path``; None if it is missing or unreadable (then ``"NAME: unreadable (why)"`` in ``damaged``)."""
    if not path.is_file():
        return None
    try:
        return pd.read_csv(path)
    except (OSError, ValueError) as exc:
        damaged.append(f"{name}: unreadable ({' '.join(str(exc).split())[:200]})")
        return None


def modified(path: Path) -> str:
    """``not recorded (NAME modified <UTC time>)``: the date of a folder that records none."""
    stamp = _dt.datetime.fromtimestamp(path.stat().st_mtime, tz=_dt.timezone.utc)
    return f"not recorded ({path.name} modified {stamp.isoformat(timespec='seconds')})"


def _why(exc: BaseException) -> str:
    """An exception as a short reason (its first line)."""
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def check_parquet(path: Path, damaged: list[str], name: str, *, missing_ok: bool = False) -> bool:
    """Whether ``path`` is a readable Parquet file (its footer and schema: cheap); else a damaged part
    (an absent file too, unless ``missing_ok``: then it is only ``False``)."""
    import pyarrow.parquet as pq

    if not path.is_file():
        if not missing_ok:
            damaged.append(f"{name}: missing")
        return False
    try:
        pq.read_metadata(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises ArrowInvalid, OSError ... on a truncated file
        damaged.append(f"{name}: not a readable Parquet file ({_why(exc)})")
        return False
    return True


def num(value: Any) -> float | None:
    """A finite float, else None (booleans are not numbers here)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def nums(value: Any) -> list[float] | None:
    """A non-empty list of finite floats (a scalar counts as one), else None."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list) or not value:
        return None
    out = [num(v) for v in value]
    return None if any(v is None for v in out) else [float(v) for v in out if v is not None]


_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def number(value: Any) -> float | None:
    """A float from a JSON value (non-finite floats may be written as ``"NaN"``, ``"Infinity"``); else None."""
    if isinstance(value, str):
        return _NONFINITE.get(value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def registry_info(name: str, overrides: Mapping[str, Any] | None) -> ScenarioInfo:
    """The registered scenario ``name``'s bounds and parameters (with ``overrides``), for folders that record none."""
    try:
        from ptzcbf_bench.model.registry import registry

        sc = registry().scenario(name)
        case = sc.cases(dict(overrides or {}))[0]
    except Exception:  # noqa: BLE001 - plugin code (any error): a broken scenario only costs the figures' bounds
        return ScenarioInfo(name=name, source="unknown (not a registered scenario)")
    spec = case.spec
    lower = spec.inputs.lower.tolist() if spec.inputs.lower is not None else None
    upper = spec.inputs.upper.tolist() if spec.inputs.upper is not None else None
    return ScenarioInfo(
        name=name,
        T=float(spec.T),
        v_d=num(spec.extras.get("v_d")),
        u_lower=lower,
        u_upper=upper,
        s_bar=num(case.params.get("s_bar")),
        state_names=list(case.system.state_names),
        input_names=list(case.system.input_names),
        params={k: v for k, v in case.params.items() if k != sc.sweep},
        description=sc.description,
        reference=sc.reference,
        system=case.system.name,
        sweep=sc.sweep,
        source="registry (the folder records no parameters)",
    )
