"""Read a results folder for the report: what ``reproduce``, ``bench`` or ``sweep`` wrote with ``--out``.

Tolerant: a missing optional file gives an empty part and a note, an unknown key is ignored, a
missing key falls back to a default. Only a missing folder or one without any of their files is an error.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.report.results import (
    KINDS,
    Bench,
    Results,
    ScenarioInfo,
    as_dict,
    as_list,
    check_parquet,
    num,
    number,
    nums,
    read_csv,
    read_json,
    registry_info,
)
from ptzcbf_bench.report.sources import folder_kind, load_bench, load_bench_folder, load_sweep_folder

__all__ = [
    "KINDS",
    "Bench",
    "Results",
    "ScenarioInfo",
    "as_dict",
    "as_list",
    "check_folder",
    "folder_kind",
    "load_results",
    "number",
]

VERDICTS = ("proved", "holds", "fails", "not_applicable", "error")
EXPECTED = (
    "expected a folder written by `ptzcbf-bench reproduce --out`, `bench --out` or `sweep --out` "
    "(summary.csv, or sweep.csv and cases/)"
)


def check_folder(results_dir: str | Path) -> str:
    """The kind of results folder ``results_dir`` is (see :data:`KINDS`); InvalidArgument naming it if none."""
    root = Path(results_dir)
    if not root.is_dir():
        what = "is a file, not a folder" if root.exists() else "no such folder"
        raise InvalidArgument("results_dir", str(results_dir), f"{what} ({EXPECTED})")
    kind = folder_kind(root)
    if kind is None:
        raise InvalidArgument("results_dir", str(results_dir), f"has no summary.csv or sweep.csv ({EXPECTED})")
    return kind


def load_results(results_dir: str | Path) -> Results:
    """Load ``results_dir``; raise InvalidArgument (naming ``results_dir``) if it is unusable.

    Parts that cannot be read are listed in ``Results.damaged`` (``"FILE: why"``).
    """
    root = Path(results_dir)
    kind = check_folder(root)
    if kind == "sweep":
        res = load_sweep_folder(root)
    elif kind == "bench":
        res = load_bench_folder(root)
    else:
        res = _load_reproduce(root)
    if res.verdicts is None:
        res.verdicts, res.verdicts_meta = _load_verdicts(root / "verdicts.json", res.notes, res.damaged)
    if res.certify is None:
        res.certify, _ = _load_verdicts(root / "certify.json", res.notes, res.damaged)
    return res


_SUMMARY_KEYS = ("scenario", "method")


def _read_summary(root: Path, damaged: list[str]) -> pd.DataFrame:
    """The run summary; an unreadable one, or one without its key columns or rows, is a damaged part (empty)."""
    summary = read_csv(root / "summary.csv", damaged, "summary.csv")
    lacking = [] if summary is None else [c for c in _SUMMARY_KEYS if c not in summary.columns]
    if lacking:
        damaged.append(f"summary.csv: not a run summary (no column {', '.join(map(repr, lacking))})")
    if summary is None or lacking:
        summary = pd.DataFrame()
    elif not len(summary):
        damaged.append("summary.csv: no rows")
    for col in ("scenario", "method", "case"):
        if col not in summary.columns:
            summary[col] = pd.Series([], dtype=str) if not len(summary) else ""
        summary[col] = summary[col].fillna("").astype(str)
    return summary


def _load_reproduce(root: Path) -> Results:
    damaged: list[str] = []
    summary = _read_summary(root, damaged)
    notes: list[str] = []
    before = len(damaged)
    manifest = read_json(root / "manifest.json", notes, damaged)
    if (root / "manifest.json").is_file() and len(damaged) == before and not isinstance(manifest, dict):
        damaged.append("manifest.json: not a JSON object")
    if not isinstance(manifest, dict):
        manifest = {}
    methods = [str(m) for m in as_list(manifest.get("methods")) if isinstance(m, str)]
    methods += [m for m in dict.fromkeys(summary["method"]) if m and m not in methods]
    names = [str(s) for s in as_list(manifest.get("scenarios")) if isinstance(s, str)]
    names += [s for s in dict.fromkeys(summary["scenario"]) if s and s not in names]
    info = as_dict(manifest.get("scenario_info"))
    scenarios = {name: _scenario_info(name, info.get(name), manifest) for name in names}
    partial: dict[tuple[str, str], int] = {}
    for (sc, m), g in summary.groupby(["scenario", "method"], sort=False) if len(summary) else ():
        path = root / str(sc) / str(m) / "trajectories.parquet"
        if sc and m and path.is_file() and not check_parquet(path, damaged, f"{sc}/{m}/trajectories.parquet"):
            partial[(str(sc), str(m))] = len(g)  # an absent file is a folder without trajectories (a note)
    viability = read_json(root / "viability.json", notes, damaged)
    if viability is not None and not isinstance(viability, dict):
        damaged.append("viability.json: not a JSON object")
        viability = None
    return Results(
        root=root,
        manifest=manifest,
        summary=summary,
        scenarios=scenarios,
        methods=methods,
        verdicts=None,
        verdicts_meta={},
        bench=load_bench(root / "bench", notes, damaged=damaged),
        notes=notes,
        damaged=damaged,
        partial=partial,
        viability=viability,
    )


def _scenario_info(name: str, raw: Any, manifest: dict[str, Any]) -> ScenarioInfo:
    """From the manifest's ``scenario_info`` when recorded; else from the registered scenario's defaults."""
    if not isinstance(raw, dict):
        return registry_info(name, as_dict(manifest.get("overrides")))
    extras = as_dict(raw.get("extras"))
    figs = as_list(raw.get("figures"))
    methods = as_dict(raw.get("methods"))
    params = as_dict(raw.get("params"))
    upper = nums(raw.get("input_upper"))
    if upper is None and num(extras.get("u_max")) is not None:
        upper = [float(extras["u_max"])]
    lower = nums(raw.get("input_lower"))
    if lower is None and upper is not None and num(extras.get("u_max")) is not None:
        lower = [-u for u in upper]
    return ScenarioInfo(
        name=name,
        T=num(raw.get("T")),
        v_d=num(extras.get("v_d")),
        u_lower=lower,
        u_upper=upper,
        s_bar=num(raw.get("s_bar", params.get("s_bar"))),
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


def _load_verdicts(
    path: Path, notes: list[str], damaged: list[str]
) -> tuple[list[dict[str, Any]] | None, dict[str, Any]]:
    data = read_json(path, notes, damaged)
    if data is None:
        return None, {}
    if isinstance(data, list):
        data = {"verdicts": data}
    if not isinstance(data, dict) or not isinstance(data.get("verdicts"), list):
        damaged.append(f"{path.name}: has no 'verdicts' list")
        return None, {}
    out = [_verdict(raw) for raw in data["verdicts"] if isinstance(raw, dict)]
    return out, as_dict(data.get("meta"))


def _numbers(value: Any) -> Any:
    """``value`` with ``"NaN"``/``"Infinity"`` strings read as floats, in nested dicts too."""
    if isinstance(value, dict):
        return {k: _numbers(x) for k, x in value.items()}
    if isinstance(value, str) and number(value) is not None:
        return number(value)
    return value


def _verdict(raw: dict[str, Any]) -> dict[str, Any]:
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
    # the verifier writes "statistics" (nested per part: points, runs, survey, search) and "message"
    v["stats"] = _numbers(as_dict(v.get("stats")) or as_dict(v.get("statistics")))
    if not v.get("cause") and v.get("message"):
        v["cause"] = str(v["message"])
    return v


def _counterexample(cex: dict[str, Any]) -> dict[str, Any]:
    out = dict(cex)
    for key in ("time", "value", "threshold", "excess", "margin"):
        if key in out and number(out[key]) is not None:
            out[key] = number(out[key])
    if isinstance(out.get("state"), list):
        out["state"] = [number(s) if number(s) is not None else s for s in out["state"]]
    return out
