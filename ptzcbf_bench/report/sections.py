"""The report's sections from a loaded results folder: setup, scenarios, closed-loop comparison.

Each function returns plain data (strings, lists, dicts) for the templates; figures come as
``data:`` URIs from :mod:`ptzcbf_bench.report.figures`.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.report import figures
from ptzcbf_bench.report.results import Results, ScenarioInfo, as_dict, modified

__all__ = ["cell", "closed_loop", "fmt", "kv_rows", "plural", "scenario_section", "setup", "skipped"]

# Closed-loop comparison: summary column -> (heading, aggregate over a method's cases).
_AGG = (
    ("goal_entry_time_s", "convergence time, worst case [s]", "max"),
    ("t_within_0.1_s", "|v_f - v_d| < 0.1 from [s], worst case", "max"),
    ("abs_vf_err_at_T", "max |v_f(T) - v_d| [m/s]", "max"),
    ("max_h_s", "max h_s [m]", "max"),
    ("input_use", "max input use (|u|/u_max)", "max"),
    ("max_delta1", "max delta1", "max"),
    ("n_failures", "failed steps", "sum"),
    ("n_fallbacks", "fallbacks", "sum"),
    ("solve_time_median_s", "median solve time [µs]", "median"),
)

# Methods whose theory assumes delta1 <= 0 along runs (the seed's Theorem 3); for others delta1 is a free relaxation.
DELTA1_PREMISE = ("pt_zcbf",)


def fmt(value: Any) -> str:
    """A table cell: numbers to 4 significant digits, NaN/None as an em dash."""
    if value is None:
        return "—"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        v = float(value)
        if math.isnan(v):
            return "—"
        return f"{v:.4g}"
    if isinstance(value, dict | list | tuple):
        return json.dumps(value, default=str)
    return str(value)


def cell(value: Any, bad: bool = False) -> dict[str, str]:
    return {"text": fmt(value), "cls": "bad" if bad else ""}


def plural(n: int, word: str) -> str:
    """``1 case``, ``2 cases``."""
    return f"{n} {word}{'s' * (n != 1)}"


def kv_rows(mapping: dict[str, Any] | None) -> list[tuple[str, str]]:
    return [(str(k), fmt(v)) for k, v in (mapping or {}).items()]


def setup(res: Results) -> dict[str, Any]:
    m = res.manifest
    date = m.get("date")
    if not date:
        path = res.root / "manifest.json"
        date = modified(path) if path.is_file() else "not recorded"
    bench_meta = res.bench.meta if res.bench is not None else {}
    bench_cpu = bench_meta.get("cpu") or as_dict(bench_meta.get("machine")).get("cpu_model")
    rows = [
        ("command", m.get("command") or "not recorded"),
        ("date", date),
        ("elapsed", f"{m['elapsed_s']:.1f} s" if isinstance(m.get("elapsed_s"), int | float) else "not recorded"),
        ("CPU", m.get("cpu") or bench_cpu or "not recorded"),
        ("platform", m.get("platform") or "not recorded"),
        ("python", m.get("python") or "not recorded"),
        ("solver", m.get("solver") or "not recorded"),
        ("overrides", fmt(m.get("overrides")) if m.get("overrides") else "none"),
        ("methods", ", ".join(res.methods) or "none"),
        ("not run", "; ".join(f"{m} on {sc}" for sc, m, _ in skipped(res)) or "—"),
        ("scenarios", ", ".join(res.scenarios) or "none"),
    ]
    if res.kind == "sweep":
        rows.insert(3, ("executor", m.get("executor") or "not recorded"))
    elif res.kind == "bench":  # no closed-loop runs of its own
        rows = [r for r in rows if r[0] not in ("elapsed", "overrides", "methods", "not run", "scenarios")]
    runs = f"{plural(len(res.scenarios), 'scenario')}, {plural(len(res.summary), 'closed-loop run')}"
    glance = f"{plural(res.summary['method'].nunique(), 'method')} on {runs}"
    if res.kind == "bench" and res.bench is not None:
        glance = f"solver benchmark: {plural(len(res.bench.summary), 'solver configuration')} on one QP sequence"
    elif res.kind == "sweep":
        n_m, n_s = m.get("n_methods"), m.get("n_solvers")
        if isinstance(n_m, int) and isinstance(n_s, int):  # the labels combine method, solver ...: count each
            glance = f"{plural(n_m, 'method')}, {plural(n_s, 'solver')} on {runs}"
        glance = f"sweep: {glance}"
    return {"rows": [(k, fmt(v)) for k, v in rows], "versions": kv_rows(as_dict(m.get("versions"))), "glance": glance}


def _method_s_bar(info: ScenarioInfo, method: str) -> float | None:
    params = info.methods.get(method, {}).get("params")
    if isinstance(params, dict):
        v = params.get("s_bar")
        return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None
    return info.s_bar


def scenario_section(res: Results, index: int, name: str) -> dict[str, Any]:
    info = res.scenarios[name]
    rows = res.summary[res.summary["scenario"] == name]
    methods = [mth for mth in res.methods if (rows["method"] == mth).any()]
    bounds = zip(info.input_names or ["u"], info.u_lower or [], info.u_upper or [], strict=False)
    spec = [
        ("system", info.system or "not recorded"),
        ("prescribed time T", f"{info.T:g} s" if info.T is not None else "not recorded"),
        ("desired speed v_d", f"{info.v_d:g} m/s" if info.v_d is not None else "—"),
        ("input set", ", ".join(f"{lo:.6g} <= {n} <= {hi:.6g}" for n, lo, hi in bounds) or "not recorded"),
        ("safety switch s_bar", f"{info.s_bar:g} m" if info.s_bar is not None else "—"),
        ("swept", f"{info.sweep} over {len(info.cases)} cases" if info.sweep and info.cases else info.sweep or "—"),
        ("cases", ", ".join(info.cases) or "—"),
        ("parameters from", info.source),
    ]
    m_sections = []
    frames: dict[str, pd.DataFrame] = {}
    for mth in methods:
        df = res.trajectories(name, mth)
        minfo = info.methods.get(mth, {})
        solver = as_dict(minfo.get("solver"))
        section: dict[str, Any] = {
            "name": mth,
            "params": {k: v for k, v in as_dict(minfo.get("params")).items() if k != "method"},
            "solver": {f"solver {k}": v for k, v in solver.items() if k != "settings"},
            "settings": {f"setting {k}": v for k, v in as_dict(solver.get("settings")).items()},
            "figure": None,
            "note": "",
        }
        if df is None or df.empty or "t" not in df.columns:
            section["note"] = f"no saved trajectories ({name}/{mth}/trajectories.parquet)"
        else:
            frames[mth] = df
            section["figure"] = figures.method_figure(info, mth, df, s_bar=_method_s_bar(info, mth))
        m_sections.append(section)
    overlay = figures.overlay_figure(info, frames, s_bar=info.s_bar) if frames else None
    params = sorted(info.params.items())
    return {
        "name": name,
        "anchor": f"scenario-{index + 1}",
        "description": info.description,
        "reference": info.reference,
        "spec": spec,
        "params": [(k, fmt(v)) for k, v in params],
        "methods": m_sections,
        "method_table": _method_table(m_sections),
        "overlay": overlay,
        "figures": sorted(info.figures.items(), key=lambda kv: kv[1]),
    }


def _method_table(sections: list[dict[str, Any]]) -> dict[str, Any]:
    """Methods side by side: one row per parameter (then solver and its settings), ``—`` where a method has none."""
    header = ["", *[s["name"] for s in sections]]
    rows = []
    for part in ("params", "solver", "settings"):
        for key in dict.fromkeys(k for s in sections for k in s[part]):
            rows.append([cell(key), *[cell(s[part].get(key)) for s in sections]])
    return {"header": header, "rows": rows}


def closed_loop(res: Results) -> list[dict[str, Any]]:
    out = []
    s = res.summary
    for name, info in res.scenarios.items():
        rows = s[s["scenario"] == name]
        if rows.empty:
            continue
        cols = [c for c in _AGG if c[0] in rows.columns]
        header = ["method", "cases", *[h for _, h, _ in cols]]
        if "goal_entry_time_s" in rows.columns and info.T is not None:
            header.insert(3, f"converged by T = {info.T:g} s")
        body = []
        for mth in [m for m in res.methods if (rows["method"] == m).any()]:
            g = rows[rows["method"] == mth]
            line: list[dict[str, str]] = [cell(mth), cell(len(g))]
            for col, _, how in cols:
                vals = pd.to_numeric(g[col], errors="coerce")
                fin = vals[np.isfinite(vals)].astype(float).tolist()
                if how == "sum":
                    v: float = float(np.sum(fin)) if fin else float("nan")
                    line.append(cell(int(v) if fin else None, bad=v > 0))
                elif col == "goal_entry_time_s":
                    never = int(vals.isna().sum())
                    text = fmt(max(fin)) if fin else "—"
                    entry = {"text": text + (f" (never in {never})" if never else ""), "cls": "bad" if never else ""}
                    line.append(entry)
                    if info.T is not None:
                        ok = int((vals <= info.T).sum())
                        line.insert(3, {"text": f"{ok}/{len(g)}", "cls": "bad" if ok < len(g) else ""})
                else:
                    v = (max(fin) if how == "max" else float(np.median(fin))) if fin else float("nan")
                    if col == "solve_time_median_s":
                        v *= 1e6
                    bad = (col == "max_h_s" and v > 0) or (col == "input_use" and v > 1 + 1e-6)
                    bad = bad or (col == "max_delta1" and v > 0 and mth in DELTA1_PREMISE)
                    line.append(cell(v, bad=bool(bad)))
            body.append(line)
        detail_cols = [c for c in rows.columns if c not in ("scenario",)]
        detail = [[cell(r[c]) for c in detail_cols] for _, r in rows.iterrows()]
        out.append({"name": name, "header": header, "rows": body, "detail_header": detail_cols, "detail": detail})
    return out


def skipped(res: Results) -> list[tuple[str, str, str]]:
    """(scenario, method, reason) for every method reproduce skipped as not applicable."""
    return [
        (str(sc), str(m), str(reason))
        for sc, methods in as_dict(res.manifest.get("skipped")).items()
        for m, reason in as_dict(methods).items()
    ]
