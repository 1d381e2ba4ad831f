"""The report's verdict section: the property x method matrix, counterexamples and errors."""

from __future__ import annotations

from typing import Any

from ptzcbf_bench.report import figures
from ptzcbf_bench.report.load import Results
from ptzcbf_bench.report.sections import fmt, kv_rows

__all__ = ["MAX_COUNTEREXAMPLE_PLOTS", "verdicts"]

MAX_COUNTEREXAMPLE_PLOTS = 40


def verdicts(res: Results) -> dict[str, Any] | None:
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
        "meta": kv_rows(res.verdicts_meta),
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
