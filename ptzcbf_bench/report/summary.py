"""The report's first screen: every method's verdicts with a one-line reason, and the key findings.

The matrix has a row per property and a column per method; a cell holds one line per scenario
(verdict, scenario, reason), linked to the details. The findings are a few sentences per
scenario from the closed-loop summary (safety, convergence by T, failed QP steps), or per
benchmark tier from a solver benchmark.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.bench.aggregate import QPB_SUCCESS, SUCCESS
from ptzcbf_bench.report.results import Results, ScenarioInfo, as_dict
from ptzcbf_bench.report.sections import fmt, plural
from ptzcbf_bench.report.verdicts import links, one_line, prop_anchor

__all__ = ["summary"]


def summary(res: Results) -> dict[str, Any]:
    """The summary section's data: verdict matrix (or None), findings, the scenario short names."""
    short = _short_names([*res.scenarios, *(v["scenario"] for v in res.verdicts or [])])
    findings = [_scenario_findings(res, name, info, short) for name, info in res.scenarios.items()]
    findings = [f for f in findings if f["points"]]
    benchmark = _bench_findings(res.bench.summary, res.bench.meta) if res.bench is not None else []
    legend = [(s, n) for n, s in short.items() if s != n]
    return {"matrix": _matrix(res, short), "findings": findings, "bench": benchmark, "legend": legend}


def _short_names(names: list[str]) -> dict[str, str]:
    """Scenario names without their common prefix (up to an underscore): ``acc_seed_4_2`` -> ``4_2``."""
    names = [n for n in dict.fromkeys(names) if n]
    if len(names) < 2:
        return {n: n for n in names}
    prefix = names[0]
    for n in names[1:]:
        while not n.startswith(prefix):
            prefix = prefix[:-1]
    # cut after an underscore, keeping at least 3 characters of every name (acc_seed_4_2 -> 4_2, not 2)
    cuts = [i + 1 for i, ch in enumerate(prefix) if ch == "_" and all(len(n) - i - 1 >= 3 for n in names)]
    cut = cuts[-1] if cuts else 0
    return {n: n[cut:] for n in names}


def _matrix(res: Results, short: dict[str, str]) -> dict[str, Any] | None:
    vs = res.verdicts
    if not vs:
        return None
    hrefs = links(vs)
    methods = [m for m in res.methods if any(v["method"] == m for v in vs)]
    methods += [m for m in dict.fromkeys(v["method"] for v in vs) if m not in methods]
    several = len({v["scenario"] for v in vs}) > 1
    rows: dict[str, dict[str, list[dict[str, str]]]] = {}
    for i, v in enumerate(vs):
        cells = rows.setdefault(v["property"], {m: [] for m in methods})
        cells[v["method"]].append(
            {
                "verdict": v["verdict"],
                "label": v["verdict"].replace("_", " "),
                "scenario": short.get(v["scenario"], v["scenario"]) if several else "",
                "reason": one_line(v),
                "title": " ".join(str(v.get("cause") or v.get("note") or "").split()),
                "href": hrefs[i],
            }
        )
    body = [
        {"property": p, "anchor": prop_anchor(p), "cells": [cells[m] for m in methods]} for p, cells in rows.items()
    ]
    return {"methods": methods, "rows": body}


def _item(text: str, cls: str = "") -> dict[str, str]:
    return {"text": text, "cls": cls}


def _names(pairs: list[tuple[str, str]], most: int = 4) -> str:
    """``a (detail), b (detail)``; beyond ``most`` names, ``and N more``."""
    text = ", ".join(f"{m} ({detail})" if detail else m for m, detail in pairs[:most])
    return text + (f" and {len(pairs) - most} more" if len(pairs) > most else "")


def _scenario_findings(res: Results, name: str, info: ScenarioInfo, short: dict[str, str]) -> dict[str, Any]:
    rows = res.summary[res.summary["scenario"] == name]
    methods = [m for m in res.methods if (rows["method"] == m).any()]
    n_cases = int(rows.groupby("method")["case"].size().max()) if len(rows) else 0
    swept = f", {info.sweep} swept" if info.sweep else ""
    head = f"{plural(n_cases, 'case')}{swept}"
    lost = {m: n for (sc, m), n in res.partial.items() if sc == name}
    items: list[dict[str, str]] = []
    if lost:
        items.append(_item(f"Cases whose files cannot be read (left out below): {_names(list(_lost(lost)))}.", "bad"))
    if "max_h_s" in rows.columns:
        items += _safety(rows, methods, lost)
    if "goal_entry_time_s" in rows.columns and info.T is not None:
        items += _convergence(rows, methods, info.T, lost)
    items += _solver_steps(rows, methods)
    return {"name": name, "short": short.get(name, name), "head": head, "points": items}


def _lost(lost: dict[str, int]) -> list[tuple[str, str]]:
    return [(m, plural(n, "case")) for m, n in lost.items()]


def _every(ok: list[tuple[str, str]], lost: dict[str, int], rows: pd.DataFrame) -> tuple[str, list[tuple[str, str]]]:
    """``"in every case"``, or ``"in every case read"`` with the counts where a method's cases are missing."""
    if not any(lost.get(m) for m, _ in ok):
        return "in every case", ok
    out = []
    for m, detail in ok:
        n = int((rows["method"] == m).sum())
        counts = f"{n} read, {lost[m]} unreadable" if lost.get(m) else ""
        out.append((m, ", ".join(filter(None, (detail, counts)))))
    return "in every case read", out


def _col(g: pd.DataFrame, col: str) -> pd.Series:
    return pd.to_numeric(g[col], errors="coerce") if col in g.columns else pd.Series(np.nan, index=g.index)


Pairs = list[tuple[str, str]]


def _split(
    bad: Pairs, good: Pairs, said: tuple[str, str], lost: dict[str, int], rows: pd.DataFrame
) -> list[dict[str, str]]:
    """The methods that fail a finding (``said[0]``) and those that meet it in every case read (``said[1]``)."""
    out = [_item(f"{said[0]}: {_names(bad)}.", "bad")] if bad else []
    if good:
        every, good = _every(good, lost, rows)
        out.append(_item(f"{said[1]} {every}: {_names(good)}.", "ok"))
    return out


def _safety(rows: pd.DataFrame, methods: list[str], lost: dict[str, int]) -> list[dict[str, str]]:
    unsafe, safe = [], []
    for m in methods:
        hs = _col(rows[rows["method"] == m], "max_h_s")
        if hs.notna().any() and (hs > 0).any():
            unsafe.append((m, f"{int((hs > 0).sum())}/{len(hs)}, up to {hs.max():+.3g} m"))
        elif hs.notna().any():
            safe.append((m, ""))
    return _split(unsafe, safe, ("Leaves the safe set (h_s > 0)", "Safe"), lost, rows)


def _convergence(rows: pd.DataFrame, methods: list[str], T: float, lost: dict[str, int]) -> list[dict[str, str]]:
    late, on_time = [], []
    for m in methods:
        te = _col(rows[rows["method"] == m], "goal_entry_time_s")
        miss = int((~(te <= T)).sum())
        if miss:
            never = int(te.isna().sum())
            late.append((m, f"{miss}/{len(te)}" + (f", never in {never}" if never else "")))
        else:
            on_time.append((m, ""))
    said = (f"Goal band not entered by T = {T:g} s", "Goal band entered by T")
    return _split(late, on_time, said, lost, rows)


def _solver_steps(rows: pd.DataFrame, methods: list[str]) -> list[dict[str, str]]:
    bad, garbage = [], []
    for m in methods:
        g = rows[rows["method"] == m]
        parts = []
        for col, what in (("n_failures", "failed QP steps"), ("n_fallbacks", "fallbacks")):
            if total := int(_col(g, col).fillna(0).sum()):
                parts.append(f"{total} {what}")
        term = g["terminated"].dropna().astype(str).str.strip() if "terminated" in g.columns else pd.Series([])
        if (term != "").any():
            parts.append(f"{int((term != '').sum())} runs stopped early")
        if parts:
            bad.append((m, ", ".join(parts)))
        if "failed_check" in g.columns:
            said = g["failed_check"].astype(object).fillna("").astype(str).str.strip()  # an empty column reads as float
            if (said != "").any():
                garbage.append((m, f"{int((said != '').sum())}/{len(g)}"))
    out = []
    if garbage:
        out.append(
            _item(
                "Inputs mostly not the QP's (more than 5 % of the steps, or the first, failed the independent "
                f"check; the failure policy chose them): {_names(garbage)}.",
                "bad",
            )
        )
    if bad:
        out.append(_item(f"QP trouble: {_names(bad)}.", "bad"))
    elif "n_failures" in rows.columns:
        out.append(_item("Every QP step solved."))
    return out


def _bench_findings(df: pd.DataFrame, meta: dict[str, Any]) -> list[dict[str, Any]]:
    """Per tier: the fastest configuration that solved every QP correctly, and the ones that did not."""
    if "config" not in df.columns and "solver" not in df.columns:
        return []
    label = "config" if "config" in df.columns else "solver"
    groups = [(str(t), g) for t, g in df.groupby("tier", sort=False)] if "tier" in df.columns else [("", df)]
    replay = as_dict(meta.get("replay"))
    out = []
    for tier, g in groups:
        items = []
        ok = pd.Series(True, index=g.index)
        for col in ("success_rate", "correct_status_rate"):
            if col in g.columns:
                ok &= pd.to_numeric(g[col], errors="coerce") >= 1
        t = _col(g, "time_median_us")
        good = g[ok & t.notna()]
        if len(good):
            best = good.iloc[int(np.argmin(t[good.index].to_numpy()))]
            median = fmt(best["time_median_us"])
            items.append(_item(f"Fastest with every QP solved correctly: {best[label]} (median {median} µs).", "ok"))
        if "success_rate" in g.columns and (rate := _col(g, "success_rate")).lt(1).any():
            low = rate[rate < 1].sort_values()
            worst = _names([(str(g.loc[i, label]), f"{100 * low[i]:.3g}%") for i in low.index], most=2)
            items.append(_item(f"{SUCCESS.capitalize()} below 100% in {len(low)} of {len(g)}: {worst}.", "bad"))
        differ = [x for x in meta.get("check_vs_qpbenchmark", []) or [] if isinstance(x, str) and f"({tier})" in x]
        if differ:
            items.append(
                _item(
                    f"{QPB_SUCCESS} (qpbenchmark's absolute tolerances) is not {SUCCESS} for {len(differ)} "
                    f"configuration{'s' * (len(differ) != 1)}: {differ[0]}" + (" ..." if len(differ) > 1 else "")
                )
            )
        if "n_false_optimal" in g.columns and (fo := _col(g, "n_false_optimal").fillna(0)).gt(0).any():
            wrong = fo[fo > 0].sort_values(ascending=False)
            names = _names([(str(g.loc[i, label]), str(int(wrong[i]))) for i in wrong.index], most=2)
            items.append(_item(f"Wrong 'optimal' answers in {len(wrong)}: {names}.", "bad"))
        n = fmt(g["n"].max()) if "n" in g.columns else "?"
        head = f"{len(g)} configurations, {n} QPs" + (f" from {replay.get('source')}" if replay.get("source") else "")
        name = f"benchmark, tier {tier}" if tier else "benchmark"
        out.append({"name": name, "short": "", "head": head, "points": items})
    return out
