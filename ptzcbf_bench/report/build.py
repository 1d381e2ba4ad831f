"""Build one self-contained HTML report from a results folder.

The page has no scripts and references nothing outside itself: figures are inline
``data:`` URIs, styles an inline ``<style>``. Templates are rendered with autoescaping on,
so every name that came from a config or a plugin shows as text.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
import pandas as pd

from ptzcbf_bench.engine.io import atomic_write
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.report import figures
from ptzcbf_bench.report.load import Results, ScenarioInfo, as_dict, load_results

__all__ = ["MAX_COUNTEREXAMPLE_PLOTS", "build_report", "render_report"]

MAX_COUNTEREXAMPLE_PLOTS = 40

STATIC_LIMITATIONS = (
    "The paper gives neither the step dt, the horizon nor the leader's acceleration profile; the "
    "scenarios use dt = 0.01 s, a 20 s horizon and a_L = 0 unless the parameters above say otherwise.",
    "Runs are sampled-data (zero-order hold, fixed-step RK4): the paper's continuous-time guarantees "
    "(Theorems 1 and 3) are checked at the samples t_k = k dt only; violations between samples are not seen.",
    "The prescribed-time gain T/(T - t) is unbounded as t -> T; pt_zcbf caps it (gain_cap, recorded in "
    "the method parameters). On the grid t_k = k dt the cap engages only when dt < T / gain_cap.",
    "The safety-priority switch (s_bar) drops the stability rows while h_s > s_bar, so convergence by T "
    "is not claimed for runs that come near the safe-set boundary.",
    "A property that 'holds' means that no counterexample was found in the examples tried (see each "
    "verdict's statistics), not a proof.",
    "Solve times are wall-clock times on the machine recorded in the setup; compare them within one report only.",
)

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
_DELTA1_PREMISE = ("pt_zcbf",)

_BENCH_ORDER = (
    "solver",
    "settings",
    "tier",
    "n",
    "success_rate",
    "correct_status_rate",
    "time_median_us",
    "time_p90_us",
    "time_p99_us",
    "time_max_us",
    "sgm_time_us",
    "failures",
)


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


def _cell(value: Any, bad: bool = False) -> dict[str, str]:
    return {"text": fmt(value), "cls": "bad" if bad else ""}


def _finite(values: Iterable[Any]) -> list[float]:
    out = []
    for v in values:
        try:
            f = float(v)
        except (TypeError, ValueError):
            continue
        if math.isfinite(f):
            out.append(f)
    return out


def _kv_rows(mapping: dict[str, Any] | None) -> list[tuple[str, str]]:
    return [(str(k), fmt(v)) for k, v in (mapping or {}).items()]


def _setup(res: Results) -> dict[str, Any]:
    m = res.manifest
    date = m.get("date")
    if not date:
        path = res.root / "manifest.json"
        if path.is_file():
            stamp = _dt.datetime.fromtimestamp(path.stat().st_mtime, tz=_dt.timezone.utc)
            date = f"not recorded (manifest.json modified {stamp.isoformat(timespec='seconds')})"
        else:
            date = "not recorded"
    bench_cpu = res.bench.meta.get("cpu") if res.bench is not None else None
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
        ("not run", "; ".join(f"{m} on {sc}" for sc, m, _ in _skipped(res)) or "—"),
        ("scenarios", ", ".join(res.scenarios) or "none"),
    ]
    versions = as_dict(m.get("versions"))
    n_cases, ran = len(res.summary), res.summary["method"].nunique()
    glance = (
        f"{ran} method{'s' * (ran != 1)} on {len(res.scenarios)} "
        f"scenario{'s' * (len(res.scenarios) != 1)}, {n_cases} closed-loop run{'s' * (n_cases != 1)}"
    )
    return {"rows": [(k, fmt(v)) for k, v in rows], "versions": _kv_rows(versions), "glance": glance}


def _method_s_bar(info: ScenarioInfo, method: str) -> float | None:
    params = info.methods.get(method, {}).get("params")
    if isinstance(params, dict):
        v = params.get("s_bar")
        return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None
    return info.s_bar


def _scenario_section(res: Results, index: int, name: str) -> dict[str, Any]:
    info = res.scenarios[name]
    rows = res.summary[res.summary["scenario"] == name]
    methods = [mth for mth in res.methods if (rows["method"] == mth).any()]
    spec = [
        ("system", info.system or "not recorded"),
        ("prescribed time T", f"{info.T:g} s" if info.T is not None else "not recorded"),
        ("desired speed v_d", f"{info.v_d:g} m/s" if info.v_d is not None else "—"),
        (
            "input set",
            ", ".join(
                f"{lo:.6g} <= {n} <= {hi:.6g}"
                for n, lo, hi in zip(info.input_names or ["u"], info.u_lower or [], info.u_upper or [], strict=False)
            )
            or "not recorded",
        ),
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
        "cases": info.cases,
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
            rows.append([_cell(key), *[_cell(s[part].get(key)) for s in sections]])
    return {"header": header, "rows": rows}


def _closed_loop(res: Results) -> list[dict[str, Any]]:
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
            line: list[dict[str, str]] = [_cell(mth), _cell(len(g))]
            for col, _, how in cols:
                vals = pd.to_numeric(g[col], errors="coerce")
                fin = _finite(vals)
                if how == "sum":
                    v: float = float(np.sum(fin)) if fin else float("nan")
                    line.append(_cell(int(v) if fin else None, bad=v > 0))
                elif col == "goal_entry_time_s":
                    never = int(vals.isna().sum())
                    text = fmt(max(fin)) if fin else "—"
                    cell = {"text": text + (f" (never in {never})" if never else ""), "cls": "bad" if never else ""}
                    line.append(cell)
                    if info.T is not None:
                        ok = int((vals <= info.T).sum())
                        line.insert(3, {"text": f"{ok}/{len(g)}", "cls": "bad" if ok < len(g) else ""})
                else:
                    v = (max(fin) if how == "max" else float(np.median(fin))) if fin else float("nan")
                    if col == "solve_time_median_s":
                        v *= 1e6
                    bad = (col == "max_h_s" and v > 0) or (col == "input_use" and v > 1 + 1e-6)
                    bad = bad or (col == "max_delta1" and v > 0 and mth in _DELTA1_PREMISE)
                    line.append(_cell(v, bad=bool(bad)))
            body.append(line)
        detail_cols = [c for c in rows.columns if c not in ("scenario",)]
        detail = [[_cell(r[c]) for c in detail_cols] for _, r in rows.iterrows()]
        out.append({"name": name, "header": header, "rows": body, "detail_header": detail_cols, "detail": detail})
    return out


def _verdicts(res: Results) -> dict[str, Any] | None:
    if res.verdicts is None:
        return None
    vs = res.verdicts
    props = list(dict.fromkeys(v["property"] for v in vs))
    methods = [m for m in res.methods if any(v["method"] == m for v in vs)]
    methods += [m for m in dict.fromkeys(v["method"] for v in vs) if m not in methods]
    several = len({v["scenario"] for v in vs}) > 1
    failures: list[dict[str, Any]] = []
    errors: list[dict[str, Any]] = []
    anchors: dict[int, str] = {}
    for i, v in enumerate(vs):
        if v["verdict"] == "fails":
            anchors[i] = f"cex-{len(failures) + 1}"
            failures.append(_failure(res, v, anchors[i], plot=len(failures) < MAX_COUNTEREXAMPLE_PLOTS))
        elif v["verdict"] == "error":
            anchors[i] = f"err-{len(errors) + 1}"
            errors.append({"anchor": anchors[i], "v": _plain(v)})
    matrix = []
    for mth in methods:
        cells = []
        for prop in props:
            entries = []
            for i, v in enumerate(vs):
                if v["method"] == mth and v["property"] == prop:
                    entries.append(
                        {
                            "verdict": v["verdict"],
                            "label": v["verdict"].replace("_", " "),
                            "scenario": v["scenario"] if several else "",
                            "anchor": anchors.get(i, ""),
                            "title": str(v.get("cause") or ""),
                        }
                    )
            cells.append(entries)
        matrix.append({"method": mth, "cells": cells})
    counts = {k: sum(v["verdict"] == k for v in vs) for k in ("holds", "fails", "not_applicable", "error")}
    return {
        "properties": props,
        "matrix": matrix,
        "failures": failures,
        "errors": errors,
        "counts": counts,
        "meta": _kv_rows(res.verdicts_meta),
        "plots_capped": max(0, len(failures) - MAX_COUNTEREXAMPLE_PLOTS),
    }


def _plain(v: dict[str, Any]) -> dict[str, Any]:
    stats = v.get("stats") or {}
    about = [(k, str(v[k])) for k in ("claim", "reference", "note", "reproduce") if v.get(k)]
    return {
        "method": v["method"],
        "scenario": v["scenario"] or "—",
        "property": v["property"],
        "cause": str(v.get("cause") or "—"),
        "about": about,
        "stats": [
            ("seed", fmt(v.get("seed"))),
            ("examples", fmt(stats.get("examples"))),
            ("worst margin", fmt(stats.get("worst_margin"))),
            *[(str(k), fmt(stats[k])) for k in ("failures", "fraction_failed") if k in stats],
            ("elapsed [s]", fmt(v.get("elapsed_s"))),
        ],
    }


def _failure(res: Results, v: dict[str, Any], anchor: str, *, plot: bool) -> dict[str, Any]:
    cex = v.get("counterexample")
    info = res.scenarios.get(v["scenario"])
    rows: list[tuple[str, str]] = []
    if cex:
        state = cex.get("state")
        names = [str(n) for n in cex.get("state_names") or []] or (info.state_names if info else [])
        if isinstance(state, list) and len(names) == len(state):
            rows.append(("state", ", ".join(f"{n} = {fmt(s)}" for n, s in zip(names, state, strict=True))))
        elif state is not None:
            rows.append(("state", fmt(state)))
        first = ("time", "quantity", "value", "threshold", "excess", "margin", "kind", "parameters")
        rows += [(key, fmt(cex[key])) for key in first if key in cex]
        rows += [(str(k), fmt(val)) for k, val in cex.items() if k not in (*first, "state", "state_names")]
    figure = None
    if plot:
        df = res.trajectories(v["scenario"], v["method"]) if v["scenario"] and v["method"] else None
        figure = figures.counterexample_figure(v, df, info) if cex else None
    return {"anchor": anchor, "v": _plain(v), "rows": rows, "figure": figure, "has_cex": bool(cex)}


def _bench(res: Results) -> dict[str, Any] | None:
    b = res.bench
    if b is None:
        return None
    df = b.summary
    cols = [c for c in _BENCH_ORDER if c in df.columns] + [c for c in df.columns if c not in _BENCH_ORDER]
    groups: list[tuple[str, pd.DataFrame]] = (
        [(f"tier {t}", g) for t, g in df.groupby("tier", sort=False)] if "tier" in df.columns else [("", df)]
    )
    tables = []
    for label, g in groups:
        body = []
        for _, r in g.iterrows():
            line = []
            for c in cols:
                val = r[c]
                num = pd.to_numeric(pd.Series([val]), errors="coerce").iloc[0]
                bad = (c in ("success_rate", "correct_status_rate") and num < 1) or (c == "failures" and num > 0)
                line.append(_cell(val, bad=bool(bad)))
            body.append(line)
        tables.append({"label": label, "header": cols, "rows": body})
    fig: str | None
    if b.profile_png is not None:
        fig, caption = figures.bytes_uri(b.profile_png, "image/png"), "performance profile (bench/perf_profile.png)"
    elif b.profile_svg is not None:
        fig = figures.bytes_uri(b.profile_svg.encode("utf-8"), "image/svg+xml")
        caption = "performance profile (bench/perf_profile.svg)"
    else:
        fig, caption = figures.bench_figure(df), "solve times drawn from bench/summary.csv"
    return {"tables": tables, "meta": _kv_rows(b.meta), "figure": fig, "caption": caption, "notes": b.notes}


def _skipped(res: Results) -> list[tuple[str, str, str]]:
    """(scenario, method, reason) for every method reproduce skipped as not applicable."""
    return [
        (str(sc), str(m), str(reason))
        for sc, methods in as_dict(res.manifest.get("skipped")).items()
        for m, reason in as_dict(methods).items()
    ]


def _limitations(res: Results, verdicts: dict[str, Any] | None) -> list[str]:
    out: list[str] = [f"Method {m} was not run on {sc}: {reason}" for sc, m, reason in _skipped(res)]
    if res.verdicts is None:
        out.append("No verdicts.json in the results folder: no property was checked for this report.")
    else:
        for v in res.verdicts:
            where = f" on {v['scenario']}" if v["scenario"] else ""
            if v["verdict"] == "fails":
                cause = f": {v['cause']}" if v.get("cause") else ""
                out.append(f"Claim {v['property']} fails for method {v['method']}{where}{cause}")
            elif v["verdict"] == "error":
                cause = f": {v['cause']}" if v.get("cause") else ""
                out.append(f"Check {v['property']} could not run for method {v['method']}{where}{cause}")
    s = res.summary
    for (sc, mth), g in s.groupby(["scenario", "method"], sort=False):
        if "n_failures" in g.columns and (bad := int(pd.to_numeric(g["n_failures"], errors="coerce").fillna(0).sum())):
            out.append(f"{mth} on {sc}: {bad} controller steps did not get an optimal QP solution.")
        if "terminated" in g.columns:
            term = g["terminated"].dropna().astype(str)
            term = term[term.str.strip() != ""]
            if len(term):
                out.append(f"{mth} on {sc}: {len(term)} run(s) stopped early ({term.iloc[0]}).")
        if "max_h_s" in g.columns:
            hs = pd.to_numeric(g["max_h_s"], errors="coerce")
            if (hs > 0).any():
                out.append(
                    f"{mth} on {sc}: h_s > 0 (outside the safe set) in {int((hs > 0).sum())} of {len(g)} cases "
                    f"(max {hs.max():.4g} m)."
                )
        d1 = pd.to_numeric(g.get("max_delta1", pd.Series([], dtype=float)), errors="coerce")
        if mth in _DELTA1_PREMISE and d1.gt(0).any():
            out.append(
                f"{mth} on {sc}: delta1 > 0 at some step in {int(d1.gt(0).sum())} of {len(g)} cases "
                f"(max {d1.max():.4g}), so Theorem 3's premise delta1 <= 0 does not hold along these runs."
            )
        info = res.scenarios.get(str(sc))
        if "goal_entry_time_s" in g.columns and info is not None and info.T is not None:
            te = pd.to_numeric(g["goal_entry_time_s"], errors="coerce")
            late = int((~(te <= info.T)).sum())
            if late:
                out.append(
                    f"{mth} on {sc}: the goal band is not reached by T = {info.T:g} s in {late} of {len(g)} cases."
                )
    if res.bench is None:
        out.append("No bench/summary.csv in the results folder: no solver benchmark in this report.")
    else:
        df = res.bench.summary
        if "solver" in df.columns:
            for solver, g in df.groupby("solver", sort=False):
                msgs = []
                if "failures" in g.columns and (f := pd.to_numeric(g["failures"], errors="coerce").fillna(0).sum()):
                    msgs.append(f"{int(f)} failures")
                for col in ("success_rate", "correct_status_rate"):
                    if col in g.columns and (low := pd.to_numeric(g[col], errors="coerce").min()) < 1:
                        msgs.append(f"{col} down to {low:.4g}")
                if msgs:
                    out.append(f"Solver {solver}: {', '.join(msgs)} in the benchmark.")
    return out + res.notes


def _environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.PackageLoader("ptzcbf_bench.report", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )


_FORK_RESULTS: Results | None = None


def _section_in_child(arg: tuple[int, str]) -> dict[str, Any]:
    assert _FORK_RESULTS is not None
    return _scenario_section(_FORK_RESULTS, *arg)


def _scenario_sections(res: Results) -> list[dict[str, Any]]:
    """Every scenario's section; with two or more scenarios and cores, drawn in forked processes.

    Drawing the figures is most of a report's time, and scenarios are independent; the
    children inherit ``res`` through the fork and return only strings (HTML and data URIs).
    """
    import multiprocessing

    names = list(res.scenarios)
    jobs = min(len(names), os.cpu_count() or 1, 2)
    if jobs < 2 or "fork" not in multiprocessing.get_all_start_methods():
        return [_scenario_section(res, i, name) for i, name in enumerate(names)]
    import concurrent.futures

    global _FORK_RESULTS
    _FORK_RESULTS = res
    try:
        ctx = multiprocessing.get_context("fork")
        with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            return list(pool.map(_section_in_child, list(enumerate(names))))
    finally:
        _FORK_RESULTS = None


def render_report(results_dir: str | Path, *, title: str | None = None) -> str:
    """The report's HTML for ``results_dir`` (see :func:`build_report`)."""
    res = load_results(results_dir)
    verdicts = _verdicts(res)
    ctx = {
        "title": title or f"ptzcbf_bench results: {Path(results_dir).resolve().name}",
        "generated": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "setup": _setup(res),
        "scenarios": _scenario_sections(res),
        "closed_loop": _closed_loop(res),
        "verdicts": verdicts,
        "bench": _bench(res),
        "static_limitations": STATIC_LIMITATIONS,
        "limitations": _limitations(res, verdicts),
    }
    return _environment().get_template("report.html.j2").render(**ctx)


def build_report(results_dir: str | Path, out_html: str | Path, *, title: str | None = None) -> Path:
    """Write one self-contained HTML report of ``results_dir`` to ``out_html`` (atomically).

    Parameters
    ----------
    results_dir : path
        A folder written by ``reproduce`` (``summary.csv``, ``manifest.json``,
        ``<scenario>/<method>/trajectories.parquet``); optionally ``verdicts.json`` and
        ``bench/summary.csv`` (+ ``bench/meta.json``, ``bench/perf_profile.png``).
    out_html : path
        The ``.html`` file to write; its folder must exist.
    title : str, optional
        Page title (default: the results folder's name).

    Returns
    -------
    Path
        ``out_html``.

    Raises
    ------
    InvalidArgument
        Naming ``results_dir`` (missing, or without ``summary.csv``) or ``out_html``
        (wrong suffix, folder missing or not writable).
    """
    out = Path(out_html)
    if out.suffix.lower() not in (".html", ".htm"):
        raise InvalidArgument("out_html", str(out_html), "expected a file name ending in .html")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InvalidArgument("out_html", str(out_html), f"folder {str(parent)!r} does not exist")
    if out.is_dir():
        raise InvalidArgument("out_html", str(out_html), "is a folder; give a file name ending in .html")
    if not os.access(parent, os.W_OK):
        raise InvalidArgument("out_html", str(out_html), f"folder {str(parent)!r} is not writable")
    html = render_report(results_dir, title=title)

    def write(path: Path) -> None:
        path.write_text(html, encoding="utf-8")
        path.chmod(0o644)  # a report is for reading; mkstemp's 0600 would hide it from a web server

    try:
        return atomic_write(out, write)
    except OSError as exc:
        raise InvalidArgument("out_html", str(out_html), f"cannot write the file ({exc.strerror or exc})") from None
