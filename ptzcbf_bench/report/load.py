"""Read a results folder (what ``reproduce``, the verifier and the benchmarks wrote) for the report.

Everything here is tolerant: a missing optional file gives an empty part and a note, an
unknown key is ignored, a missing key falls back to a default. Only a missing folder or a
missing ``summary.csv`` is an error.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from ptzcbf_bench.model.errors import InvalidArgument

__all__ = ["Bench", "Results", "ScenarioInfo", "as_dict", "as_list", "load_results", "number"]

VERDICTS = ("holds", "fails", "not_applicable", "error")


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
    summary: pd.DataFrame
    meta: dict[str, Any]
    profile_png: bytes | None
    profile_svg: str | None
    notes: list[str]


@dataclass
class Results:
    root: Path
    manifest: dict[str, Any]
    summary: pd.DataFrame
    scenarios: dict[str, ScenarioInfo]
    methods: list[str]
    verdicts: list[dict[str, Any]] | None
    verdicts_meta: dict[str, Any]
    bench: Bench | None
    notes: list[str]
    _frames: dict[tuple[str, str], pd.DataFrame | None] = field(default_factory=dict)

    def trajectories(self, scenario: str, method: str) -> pd.DataFrame | None:
        """The saved long table of ``scenario``/``method`` (column ``case`` first), or None."""
        key = (scenario, method)
        if key not in self._frames:
            self._frames[key] = self._read_frame(scenario, method)
        return self._frames[key]

    def _read_frame(self, scenario: str, method: str) -> pd.DataFrame | None:
        path = (self.root / scenario / method / "trajectories.parquet").resolve()
        if self.root.resolve() not in path.parents or not path.is_file():
            return None
        try:
            return pd.read_parquet(path)
        except (OSError, ValueError) as exc:
            self.notes.append(f"could not read {path.relative_to(self.root.resolve())}: {exc}")
            return None


def load_results(results_dir: str | Path) -> Results:
    """Load ``results_dir``; raise InvalidArgument (naming ``results_dir``) if it is unusable."""
    root = Path(results_dir)
    if not root.is_dir():
        raise InvalidArgument("results_dir", str(results_dir), "no such folder (expected the output of reproduce)")
    summary_path = root / "summary.csv"
    if not summary_path.is_file():
        raise InvalidArgument(
            "results_dir", str(results_dir), "has no summary.csv (run `ptzcbf-bench reproduce --out` into it first)"
        )
    try:
        summary = pd.read_csv(summary_path)
    except (OSError, ValueError) as exc:
        raise InvalidArgument("results_dir", str(results_dir), f"summary.csv is unreadable: {exc}") from None
    notes: list[str] = []
    manifest = _read_json(root / "manifest.json", notes)
    if not isinstance(manifest, dict):
        manifest = {}
    for col in ("scenario", "method", "case"):
        if col not in summary.columns:
            summary[col] = ""
        summary[col] = summary[col].fillna("").astype(str)
    methods = [str(m) for m in as_list(manifest.get("methods")) if isinstance(m, str)]
    methods += [m for m in dict.fromkeys(summary["method"]) if m not in methods]
    names = [str(s) for s in as_list(manifest.get("scenarios")) if isinstance(s, str)]
    names += [s for s in dict.fromkeys(summary["scenario"]) if s not in names]
    info = as_dict(manifest.get("scenario_info"))
    scenarios = {name: _scenario_info(name, info.get(name), manifest) for name in names}
    verdicts, verdicts_meta = _load_verdicts(root / "verdicts.json", notes)
    return Results(
        root=root,
        manifest=manifest,
        summary=summary,
        scenarios=scenarios,
        methods=methods,
        verdicts=verdicts,
        verdicts_meta=verdicts_meta,
        bench=_load_bench(root / "bench", notes),
        notes=notes,
    )


def as_dict(value: Any) -> dict[str, Any]:
    """``value`` if it is a dict, else ``{}`` (JSON from other tools may hold anything)."""
    return value if isinstance(value, dict) else {}


def as_list(value: Any) -> list[Any]:
    """``value`` if it is a list, else ``[]``."""
    return value if isinstance(value, list) else []


def _read_json(path: Path, notes: list[str]) -> Any:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        notes.append(f"{path.name} is unreadable and was ignored: {exc}")
        return None


def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _nums(value: Any) -> list[float] | None:
    if isinstance(value, int | float) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list) or not value:
        return None
    out = [_num(v) for v in value]
    return None if any(v is None for v in out) else [float(v) for v in out if v is not None]


def _scenario_info(name: str, raw: Any, manifest: dict[str, Any]) -> ScenarioInfo:
    """From the manifest's ``scenario_info`` when recorded; else from the registered scenario's defaults."""
    if isinstance(raw, dict):
        extras = as_dict(raw.get("extras"))
        figs = as_list(raw.get("figures"))
        methods = as_dict(raw.get("methods"))
        params = as_dict(raw.get("params"))
        upper = _nums(raw.get("input_upper"))
        if upper is None and _num(extras.get("u_max")) is not None:
            upper = [float(extras["u_max"])]
        lower = _nums(raw.get("input_lower"))
        if lower is None and upper is not None and _num(extras.get("u_max")) is not None:
            lower = [-u for u in upper]
        return ScenarioInfo(
            name=name,
            T=_num(raw.get("T")),
            v_d=_num(extras.get("v_d")),
            u_lower=lower,
            u_upper=upper,
            s_bar=_num(raw.get("s_bar", params.get("s_bar"))),
            state_names=[str(s) for s in as_list(raw.get("state_names"))],
            input_names=[str(s) for s in as_list(raw.get("input_names"))],
            figures={
                str(f["column"]): int(f["number"])
                for f in figs
                if isinstance(f, dict) and "column" in f and isinstance(f.get("number"), int)
            },
            params=params,
            description=str(raw.get("description", "")),
            reference=str(raw.get("reference", "")),
            system=str(raw.get("system", "")),
            sweep=raw.get("sweep") if isinstance(raw.get("sweep"), str) else None,
            cases=[str(c) for c in as_list(raw.get("cases"))],
            methods={str(k): v for k, v in methods.items() if isinstance(v, dict)},
        )
    return _from_registry(name, manifest)


def _from_registry(name: str, manifest: dict[str, Any]) -> ScenarioInfo:
    """Older manifests record no parameters: take the registered scenario's (with the run's overrides)."""
    try:
        from ptzcbf_bench.model.registry import registry

        sc = registry().scenario(name)
        overrides = as_dict(manifest.get("overrides"))
        case = sc.cases(overrides)[0]
    except Exception:  # noqa: BLE001 - plugin code (any error): a broken scenario only costs the figures' bounds
        return ScenarioInfo(name=name, source="unknown")
    spec = case.spec
    lower = spec.inputs.lower.tolist() if spec.inputs.lower is not None else None
    upper = spec.inputs.upper.tolist() if spec.inputs.upper is not None else None
    return ScenarioInfo(
        name=name,
        T=float(spec.T),
        v_d=_num(spec.extras.get("v_d")),
        u_lower=lower,
        u_upper=upper,
        s_bar=_num(case.params.get("s_bar")),
        state_names=list(case.system.state_names),
        input_names=list(case.system.input_names),
        params={k: v for k, v in case.params.items() if k != sc.sweep},
        description=sc.description,
        reference=sc.reference,
        system=case.system.name,
        sweep=sc.sweep,
        source="registry (the manifest records no parameters)",
    )


def _load_verdicts(path: Path, notes: list[str]) -> tuple[list[dict[str, Any]] | None, dict[str, Any]]:
    data = _read_json(path, notes)
    if data is None:
        return None, {}
    if isinstance(data, list):
        data = {"verdicts": data}
    if not isinstance(data, dict) or not isinstance(data.get("verdicts"), list):
        notes.append("verdicts.json has no 'verdicts' list and was ignored")
        return None, {}
    out = []
    for raw in data["verdicts"]:
        if not isinstance(raw, dict):
            continue
        v = dict(raw)
        verdict = str(v.get("verdict", "")).lower()
        if verdict not in VERDICTS:
            v["cause"] = f"unknown verdict {v.get('verdict')!r}" + (f"; {v['cause']}" if v.get("cause") else "")
            verdict = "error"
        v["verdict"] = verdict
        for key in ("method", "scenario", "property"):
            v[key] = "" if v.get(key) is None else str(v[key])
        cex = v.get("counterexample")
        v["counterexample"] = _counterexample(cex) if isinstance(cex, dict) else None
        # the verifier writes "statistics" and, for not_applicable/error, "message"
        stats = as_dict(v.get("stats")) or as_dict(v.get("statistics"))
        v["stats"] = {k: (number(x) if isinstance(x, str) and number(x) is not None else x) for k, x in stats.items()}
        if not v.get("cause") and v.get("message"):
            v["cause"] = str(v["message"])
        out.append(v)
    meta = as_dict(data.get("meta"))
    return out, meta


_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def number(value: Any) -> float | None:
    """A float from a JSON value (non-finite floats may be written as ``"NaN"``, ``"Infinity"``); else None."""
    if isinstance(value, str):
        return _NONFINITE.get(value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def _counterexample(cex: dict[str, Any]) -> dict[str, Any]:
    out = dict(cex)
    for key in ("time", "value", "threshold", "excess", "margin"):
        if key in out and number(out[key]) is not None:
            out[key] = number(out[key])
    if isinstance(out.get("state"), list):
        out["state"] = [number(s) if number(s) is not None else s for s in out["state"]]
    return out


def _load_bench(folder: Path, notes: list[str]) -> Bench | None:
    path = folder / "summary.csv"
    if not path.is_file():
        return None
    try:
        summary = pd.read_csv(path)
    except (OSError, ValueError) as exc:
        notes.append(f"bench/summary.csv is unreadable and was ignored: {exc}")
        return None
    meta = _read_json(folder / "meta.json", notes)
    bench_notes: list[str] = []
    png = None
    png_path = folder / "perf_profile.png"
    if png_path.is_file():
        data = png_path.read_bytes()
        if data.startswith(b"\x89PNG\r\n\x1a\n"):
            png = data
        else:
            bench_notes.append("bench/perf_profile.png is not a PNG file and was left out")
    svg = None
    svg_path = folder / "perf_profile.svg"
    if png is None and svg_path.is_file():
        svg = svg_path.read_text(encoding="utf-8", errors="replace")
    return Bench(summary, meta if isinstance(meta, dict) else {}, png, svg, bench_notes)
