"""The report's section "Methods on the viable set" from ``reproduce``'s ``viability.json``.

Per scenario: the viable share of S_s and of the drawn starts, a row per method (:data:`HEADER`), where
Assumption 2 holds on the boundary of S_s, and the kernel's 2-D slices (``viability/<scenario>/*.png``).
"""

from __future__ import annotations

import math
from typing import Any

from ptzcbf_bench.report.figures import bytes_uri
from ptzcbf_bench.report.results import Results, as_dict, num
from ptzcbf_bench.report.sections import cell, fmt

__all__ = ["HEADER", "viability_section"]

HEADER = [
    "method",
    "viable starts",
    "kept safe",
    "share kept safe (95 % CI)",
    "max h_s: median, worst",
    "runs with rejected QP answers",
    "safety rows dropped",
    "cost ratio (h_g integral)",
    "h_g integral: with, without",
    "time-to-goal ratio",
]


def _x(value: Any) -> float | None:
    """A number as float (inf and NaN kept), else None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def _pct(value: Any) -> str:
    v = num(value)
    return "—" if v is None or math.isnan(v) else f"{v:.1%}"


def _row(name: str, m: dict[str, Any]) -> list[dict[str, str]]:
    if "not_applicable" in m:
        return [cell(name), cell(f"not applicable: {m['not_applicable']}")] + [cell(None)] * 8
    ci = m.get("ci95") or [None, None]
    share = num(m.get("share_kept_safe"))
    c = as_dict(m.get("cost"))
    ratio = _x(c.get("cost_ratio"))
    if "not_applicable" in c:
        cost = [cell(None), cell(f"n/a: {c['not_applicable']}"), cell(None), cell(None)]
    else:
        cost = [
            cell(", ".join(c.get("safety_rows") or []) or None),
            cell(ratio),
            cell(f"{fmt(_x(c.get('h_g_integral')))}, {fmt(_x(c.get('h_g_integral_without')))}"),
            cell(_x(c.get("goal_time_ratio"))),
        ]
    rejected = num(m.get("share_failed_steps")) or 0.0
    return [
        cell(name),
        cell(m.get("viable_starts")),
        cell(m.get("kept_safe")),
        cell(f"{_pct(share)} ({_pct(ci[0])} .. {_pct(ci[1])})", bad=share is not None and share < 1),
        cell(f"{fmt(_x(m.get('median_max_h_s')))}, {fmt(_x(m.get('worst_max_h_s')))}"),
        cell(_pct(rejected), bad=rejected > 0),
        *cost,
    ]


def _assumption2(a2: dict[str, Any]) -> str:
    """One paragraph on where the scenario's Assumption 2 holds on the sampled ∂S_s (``""`` without the record)."""
    points = num(a2.get("points"))
    if not points:
        return str(a2.get("note", ""))
    fails, fl, hl = int(num(a2.get("fails")) or 0), as_dict(a2.get("fails_labels")), as_dict(a2.get("holds_labels"))
    text = (
        f"Assumption 2 (control sharing: some u in U gives dh_s/dt < 0) holds at {_pct(a2.get('holds_share'))} of "
        f"{int(points)} sampled states of the boundary h_s = 0 in the box."
    )
    if fails:
        text += (
            f" Of the {fails} where it fails, {fmt(fl.get('unavoidable'))} are outside the kernel with margin "
            f"({_pct(a2.get('fails_unavoidable_share'))}), {fmt(fl.get('undecided'))} within the grid's error and "
            f"{fmt(fl.get('avoidable'))} viable with margin;"
        )
    text += f" of the states where it holds, {fmt(hl.get('unavoidable'))} are outside the kernel."
    if fails:
        text += (
            " The failures coincide with the non-viable part of the boundary."
            if a2.get("coincide")
            else " The failures do not coincide with the non-viable part of the boundary."
        )
    return text


def _goal_time_notes(methods: dict[str, Any]) -> list[str]:
    """A note per method whose time-to-goal ratio is below 1 (the safety row brought the first entry forward)."""
    notes = []
    for name, raw in methods.items():
        c = as_dict(as_dict(raw).get("cost"))
        ratio = _x(c.get("goal_time_ratio"))
        if ratio is None or math.isnan(ratio) or ratio >= 1:
            continue
        notes.append(
            f"{name}: time-to-goal ratio {fmt(ratio)} < 1: with its safety row it first enters the goal band sooner "
            f"(median {fmt(_x(c.get('goal_time_s')))} s, reached by {_pct(c.get('goal_reached'))} of the starts, "
            f"against {fmt(_x(c.get('goal_time_without_s')))} s and {_pct(c.get('goal_reached_without'))} without): "
            "the row is active far inside S_s and shapes the input there, which can speed the first entry; the "
            f"h_g integral (ratio {fmt(_x(c.get('cost_ratio')))}) counts the time spent off the goal afterwards."
        )
    return notes


def viability_section(res: Results) -> dict[str, Any] | None:
    """The section's data (None without ``viability.json``): ``scenarios`` (name, table, figure) and the definitions."""
    data = res.viability
    if not isinstance(data, dict):
        return None
    out: list[dict[str, Any]] = []
    for name, raw in as_dict(data.get("scenarios")).items():
        sc = as_dict(raw)
        if "error" in sc:
            out.append({"name": name, "error": str(sc["error"]), "rows": [], "figures": []})
            continue
        share = as_dict(as_dict(sc.get("kernel")).get("share_of_safe_set"))
        starts = as_dict(sc.get("starts"))
        rows = [_row(str(m), as_dict(v)) for m, v in as_dict(sc.get("methods")).items()]
        figures: list[dict[str, str]] = []
        for s in sc.get("slices") or []:
            s = as_dict(s)
            path = res.root / str(s.get("file", ""))
            if path.is_file():
                at = ", ".join(f"{k} = {fmt(v)}" for k, v in as_dict(s.get("at")).items())
                figures.append(
                    {
                        "uri": bytes_uri(path.read_bytes(), "image/png"),
                        "file": str(s.get("file")),
                        "axes": " x ".join(str(a) for a in s.get("axes") or []),
                        "at": at,
                        "overlay": ", ".join(str(o) for o in s.get("overlay") or []) or "none (every run kept safe)",
                    }
                )
            else:
                res.notes.append(f"viability.json names {s.get('file')!r}, which is not in the folder")
        out.append(
            {
                "name": name,
                "error": "",
                "viable": _pct(share.get("viable")),
                "avoidable": _pct(share.get("avoidable")),
                "undecided": _pct(share.get("undecided")),
                "drawn": fmt(starts.get("drawn")),
                "kept": fmt(starts.get("avoidable")),
                "unavoidable": fmt(starts.get("unavoidable")),
                "undecided_starts": fmt(starts.get("undecided")),
                "key": str(as_dict(sc.get("kernel")).get("key", "")),
                "wall_s": fmt(num(sc.get("wall_s"))),
                "rows": rows,
                "figures": figures,
                "assumption2": _assumption2(as_dict(sc.get("assumption2"))),
                "goal_time_notes": _goal_time_notes(as_dict(sc.get("methods"))),
            }
        )
    return {
        "header": HEADER,
        "scenarios": out,
        "samples": fmt(data.get("samples")),
        "seed": fmt(data.get("seed")),
        "definition": str(data.get("cost_definition", "")),
        "assumption2_definition": str(data.get("assumption2_definition", "")),
    }
