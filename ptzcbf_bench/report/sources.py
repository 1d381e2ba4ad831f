"""Results folders other than ``reproduce``'s: a solver benchmark (``bench --out``) and a sweep (``sweep --out``).

A bench folder holds ``summary.csv`` (one row per solver configuration, *not* per closed-loop
run), ``meta.json`` (machine, versions, the replay, the configurations), ``perf_profile.png``
and, with ``--closed-loop``, ``closed_loop_summary.csv``. A sweep folder holds ``sweep.csv``
(one row per finished case), ``run.json`` and ``cases/<key>.json`` + ``cases/<key>.parquet``.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import pandas as pd

from ptzcbf_bench.report.results import (
    Bench,
    Results,
    ScenarioInfo,
    as_dict,
    check_parquet,
    modified,
    num,
    read_csv,
    read_json,
    registry_info,
)

__all__ = ["folder_kind", "load_bench", "load_bench_folder", "load_sweep_folder"]

_BENCH_META_KEYS = ("configs", "replay", "reference", "tolerance")
_BENCH_COLUMNS = {"config", "tier", "solver"}
_SWEEP_ID = ("key", "scenario", "label", "method", "solver", "solver_profile", "on_failure", "error")


def folder_kind(root: Path) -> str | None:
    """``"sweep"``, ``"bench"``, ``"reproduce"`` or None (none of their files) for the folder ``root``."""
    if (root / "sweep.csv").is_file() and (root / "cases").is_dir():
        return "sweep"
    if not (root / "summary.csv").is_file():
        return None
    if (root / "solves.parquet").is_file() or (root / "problems.parquet").is_file():
        return "bench"
    meta = read_json(root / "meta.json", [])
    if isinstance(meta, dict) and any(k in meta for k in _BENCH_META_KEYS):
        return "bench"
    try:
        header = set(pd.read_csv(root / "summary.csv", nrows=0).columns)
    except (OSError, ValueError):
        return "reproduce"  # the reproduce loader names the unreadable file
    return "bench" if header >= _BENCH_COLUMNS and "case" not in header else "reproduce"


def load_bench(
    folder: Path, notes: list[str], prefix: str = "bench/", damaged: list[str] | None = None
) -> Bench | None:
    """The benchmark in ``folder`` (``summary.csv``, ``meta.json``, ``perf_profile.png``, ``qpbenchmark.csv``), or None.

    ``prefix``: how the report names the folder's files (``bench/`` inside a reproduce folder, ``""`` at its root).
    Unreadable files (the tables, ``meta.json``, the Parquet files) go to ``damaged`` as ``"FILE: why"``.
    """
    damaged = [] if damaged is None else damaged
    summary = read_csv(folder / "summary.csv", damaged, f"{prefix}summary.csv")
    if summary is None:
        return None
    if not _BENCH_COLUMNS & set(summary.columns):
        damaged.append(f"{prefix}summary.csv: not a benchmark summary (no column config, tier or solver)")
        return None
    for name in ("solves.parquet", "problems.parquet", "summary.parquet"):
        if (folder / name).exists():
            check_parquet(folder / name, damaged, f"{prefix}{name}")
    meta = read_json(folder / "meta.json", notes, damaged, f"{prefix}meta.json")
    bench_notes: list[str] = []
    png = None
    png_path = folder / "perf_profile.png"
    if png_path.is_file():
        data = png_path.read_bytes()
        if data.startswith(b"\x89PNG\r\n\x1a\n"):
            png = data
        else:
            bench_notes.append(f"{prefix}perf_profile.png is not a PNG file and was left out")
    svg = None
    svg_path = folder / "perf_profile.svg"
    if png is None and svg_path.is_file():
        svg = svg_path.read_text(encoding="utf-8", errors="replace")
    closed = read_csv(folder / "closed_loop_summary.csv", damaged, f"{prefix}closed_loop_summary.csv")
    qpb = read_csv(folder / "qpbenchmark.csv", damaged, f"{prefix}qpbenchmark.csv")
    meta = meta if isinstance(meta, dict) else {}
    return Bench(summary, meta, png, svg, bench_notes, closed_loop=closed, folder=prefix.rstrip("/"), qpbenchmark=qpb)


def load_bench_folder(root: Path) -> Results:
    """A ``bench --out`` folder: no closed-loop runs of its own, the benchmark is the whole report."""
    notes: list[str] = []
    damaged: list[str] = []
    bench = load_bench(root, notes, prefix="", damaged=damaged)
    meta = bench.meta if bench is not None else {}
    machine = as_dict(meta.get("machine"))
    manifest: dict[str, Any] = {
        "command": meta.get("command"),
        "date": meta.get("created") or modified(root / "summary.csv"),
        "cpu": machine.get("cpu_model"),
        "platform": machine.get("platform"),
        "python": machine.get("python"),
        "versions": as_dict(meta.get("versions")),
        "solver": ", ".join(dict.fromkeys(str(s) for s in bench.summary.get("solver", []))) if bench else None,
    }
    empty = pd.DataFrame({"scenario": [], "method": [], "case": []}, dtype=str)
    return Results(root, manifest, empty, {}, [], None, {}, bench, notes, kind="bench", damaged=damaged)


def _case_docs(cases: Path, keys: list[str], damaged: list[str]) -> dict[str, dict[str, Any]]:
    """The case records of ``keys`` whose files all match their hashes (as a sweep checks them before reuse);
    every other one is a damaged part."""
    from ptzcbf_bench.sweep.files import verify_case

    docs = {}
    for key in keys:
        doc, why = verify_case(cases, key)
        if doc is None:
            damaged.append(f"cases/{key}: {why or 'the .json is missing'}")
        elif isinstance(doc.get("case"), dict):
            docs[key] = doc
        else:
            damaged.append(f"cases/{key}.json: not a case record (no 'case' object)")
    return docs


def _label(value: Any) -> str:
    v = num(value)
    return f"{v:g}" if v is not None else str(value)


def _run_labels(index: pd.DataFrame, metrics: set[str]) -> tuple[list[str], list[str]]:
    """A short method label per row (method, plus solver/profile/policy where they vary) and a case label."""
    extra = [c for c in ("solver", "solver_profile", "on_failure") if index[c].nunique() > 1]
    methods = [" / ".join(str(r[c]) for c in ("method", *extra)) for _, r in index.iterrows()]
    varying = [c for c in index.columns if c not in _SWEEP_ID and c not in metrics and index[c].nunique() > 1]
    cases = []
    for _, r in index.iterrows():
        parts = [f"{c}={_label(r[c])}" for c in varying if not (isinstance(r[c], float) and math.isnan(r[c]))]
        cases.append(",".join(parts) or str(r["label"]))
    return methods, cases


def load_sweep_folder(root: Path) -> Results:
    """A ``sweep --out`` folder: ``sweep.csv`` as the run summary, ``cases/<key>.parquet`` as trajectories."""
    notes: list[str] = []
    try:
        index = pd.read_csv(root / "sweep.csv", dtype={c: str for c in _SWEEP_ID})
    except (OSError, ValueError) as exc:
        from ptzcbf_bench.model.errors import InvalidArgument

        raise InvalidArgument("results_dir", str(root), f"sweep.csv is unreadable: {exc}") from None
    for col in _SWEEP_ID:
        index[col] = index[col].fillna("").astype(str) if col in index.columns else ""
    damaged: list[str] = []
    if not len(index) or not (index["key"] != "").all():
        damaged.append("sweep.csv: " + ("no rows" if not len(index) else "rows without a case key"))
    keys = [k for k in index["key"] if k]
    docs = _case_docs(root / "cases", keys, damaged)
    n_methods, n_solvers = index["method"].nunique(), index["solver"].nunique()
    metrics = {k for d in docs.values() for k in as_dict(d.get("summary"))}
    methods, cases = _run_labels(index, metrics)  # labels over every row, read or not: the same either way
    index = index.assign(method=methods, case=cases)
    read = index["key"].isin(set(docs))
    lost = index.loc[~read, ["scenario", "method"]].itertuples(index=False)
    partial = dict(Counter((str(sc), str(label)) for sc, label in lost))
    index = index[read].reset_index(drop=True)
    methods = list(index["method"])
    errors = index[index["error"] != ""]
    notes += [f"case {r['case']} ({r['method']} on {r['scenario']}) failed: {r['error']}" for _, r in errors.iterrows()]
    files: dict[tuple[str, str], list[tuple[str, Path]]] = {}
    for _, r in index.iterrows():
        path = root / "cases" / f"{r['key']}.parquet"
        if path.is_file():
            files.setdefault((r["scenario"], r["method"]), []).append((r["case"], path))
    summary = index[["scenario", "case", "method", "solver", *[c for c in index.columns if c in metrics]]]
    scenarios = {name: _sweep_info(name, index, docs) for name in dict.fromkeys(index["scenario"])}
    run = read_json(root / "run.json", notes, damaged)
    run = run if isinstance(run, dict) else {}
    first = next(iter(docs.values()), {})
    manifest: dict[str, Any] = {
        "command": run.get("command"),
        "date": modified(root / "sweep.csv"),
        "elapsed_s": run.get("elapsed_s"),
        "solver": ", ".join(dict.fromkeys(index["solver"])),
        "versions": {k: str(v) for k, v in as_dict(as_dict(first.get("case")).get("versions")).items()},
        "executor": run.get("executor"),
        "n_methods": n_methods,
        "n_solvers": n_solvers,
    }
    kept = list(dict.fromkeys(methods))
    return Results(
        root, manifest, summary, scenarios, kept, None, {}, None, notes, kind="sweep", frame_files=files,
        damaged=damaged, partial=partial,
    )  # fmt: skip


def _sweep_info(name: str, index: pd.DataFrame, docs: dict[str, dict[str, Any]]) -> ScenarioInfo:
    """The scenario's bounds from the registry, with the parameters of its first case; the swept ones named."""
    rows = index[index["scenario"] == name]
    params = [as_dict(as_dict(docs[k].get("case")).get("params")) for k in rows["key"] if k in docs]
    first = params[0] if params else {}
    info = registry_info(name, first)
    if info.T is None and num(first.get("T")) is not None:
        info.T = num(first.get("T"))
    swept = sorted(k for k in first if len({json.dumps(p.get(k), sort_keys=True) for p in params}) > 1)
    info.params = {k: v for k, v in first.items() if k not in swept}
    info.sweep = ", ".join(swept) or None
    info.cases = list(dict.fromkeys(rows["case"]))
    for _, r in rows.drop_duplicates("method").iterrows():
        case = as_dict(docs.get(r["key"], {}).get("case"))
        solver = {"name": r["solver"], "profile": r["solver_profile"], "on_failure": r["on_failure"]}
        info.methods[r["method"]] = {
            "params": as_dict(case.get("method_params")),
            "solver": {**solver, "settings": as_dict(case.get("solver_settings"))},
        }
    info.source = "sweep case files (cases/<key>.json)" + ("" if info.system else "; bounds unknown")
    return info
