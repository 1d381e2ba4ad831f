"""The report's certified regions: certify's proved / refuted / undecided boxes on 2-D views.

A certify verdict (``verify --certify``; ``reproduce --verify`` writes ``certify.json``) carries
``statistics.certify``: the ``region`` (names, lower, upper), ``refuted_boxes`` and ``undecided_boxes``
(each ``[[lower], [upper]]``) and the ``witnesses`` (and ``point_witnesses``) it verified exactly. Each
view is a slice through a pair of the region's coordinates: refuted boxes red, undecided amber, the rest
green; on top, the sampled counterexamples of the same property and certify's witnesses.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from ptzcbf_bench.report import figures
from ptzcbf_bench.report.results import Results, as_dict, as_list, num
from ptzcbf_bench.report.sections import fmt

__all__ = ["MAX_PANELS", "certify_blocks", "certify_figure", "certify_section", "sampled_points"]

MAX_PANELS = 3
"""2-D views per certify verdict (the first pairs of the region's coordinates)."""

_COLORS = {"proved": "#cfe9d6", "undecided": "#f2c14e", "refuted": "#d64545"}

Point = dict[str, float]


def certify_blocks(res: Results) -> list[dict[str, Any]]:
    """Every verdict of ``certify.json`` (a ``not_applicable`` one says why), then each of ``verdicts.json``
    with a ``statistics.certify`` block; once per method, scenario and property."""
    out: dict[tuple[str, str, str], dict[str, Any]] = {}
    for v in res.certify or []:
        out.setdefault((v["method"], v["scenario"], v["property"]), v)
    for v in res.verdicts or []:
        if as_dict(as_dict(v.get("stats")).get("certify")):
            out.setdefault((v["method"], v["scenario"], v["property"]), v)
    return list(out.values())


def _point(cex: Any) -> Point | None:
    """A counterexample as ``{coordinate: value}`` (its state by name, and ``t`` from its time)."""
    c = as_dict(cex)
    state, names = as_list(c.get("state")), [str(n) for n in as_list(c.get("state_names"))]
    if not state or len(names) != len(state):
        return None
    p = {n: float(x) for n, x in zip(names, state) if num(x) is not None}
    if num(c.get("time")) is not None:
        p["t"] = float(c["time"])
    return p


def sampled_points(res: Results, v: dict[str, Any]) -> list[Point]:
    """The failing non-certify verdicts' counterexamples (and their findings') of ``v``'s property on its
    scenario: of ``v``'s method, or of any for ``control_sharing`` (a claim on the system and spec alone)."""
    free = v["property"] == "control_sharing"
    out: list[Point] = []
    for w in res.verdicts or []:
        if as_dict(w.get("stats")).get("certify") or w["verdict"] != "fails":
            continue
        if w["property"] != v["property"] or w["scenario"] != v["scenario"] or not (free or w["method"] == v["method"]):
            continue
        for cex in [w.get("counterexample"), *(as_dict(f).get("counterexample") for f in as_list(w.get("findings")))]:
            p = _point(cex)
            if p is not None and p not in out:
                out.append(p)
    return out


def _boxes(block: dict[str, Any], key: str, n: int) -> np.ndarray:
    """``block[key]`` as an array (k, 2, n) of lower/upper corners (malformed entries dropped)."""
    good = []
    for b in as_list(block.get(key)):
        lo, hi = (as_list(b[0]), as_list(b[1])) if isinstance(b, list) and len(b) == 2 else ([], [])
        if len(lo) == len(hi) == n and all(num(x) is not None for x in (*lo, *hi)):
            good.append([lo, hi])
    return np.asarray(good, dtype=np.float64).reshape(-1, 2, n)


def _pairs(lower: np.ndarray, upper: np.ndarray) -> list[tuple[int, int]]:
    spread = [i for i in range(len(lower)) if upper[i] > lower[i]]
    return list(itertools.combinations(spread, 2))[:MAX_PANELS]


def _draw_boxes(ax: Any, boxes: np.ndarray, i: int, j: int, color: str) -> None:
    from matplotlib.collections import PolyCollection

    if not len(boxes):
        return
    corners = ((0, 0), (1, 0), (1, 1), (0, 1))  # (lower or upper) of i, of j: the box's corners in order
    verts = np.stack([np.stack([boxes[:, a, i], boxes[:, b, j]], axis=1) for a, b in corners], axis=1)
    ax.add_collection(PolyCollection(list(verts), facecolors=color, edgecolors="none", linewidths=0))


def _draw_points(ax: Any, points: Sequence[Point], names: Sequence[str], i: int, j: int, **style: Any) -> int:
    xy = [(p[names[i]], p[names[j]]) for p in points if names[i] in p and names[j] in p]
    if xy:
        a = np.asarray(xy)
        ax.scatter(a[:, 0], a[:, 1], zorder=5, **style)
    return len(xy)


def _slice_at(names: Sequence[str], lower: np.ndarray, upper: np.ndarray, points: Sequence[Point]) -> np.ndarray:
    """Where the slices cut the other coordinates: the first point with every coordinate, else the centre."""
    for p in points:
        if all(n in p for n in names):
            return np.clip(np.asarray([p[n] for n in names], dtype=np.float64), lower, upper)
    return 0.5 * (lower + upper)


def _on_slice(boxes: np.ndarray, others: Sequence[int], at: np.ndarray) -> np.ndarray:
    """The boxes (k, 2, n) that the slice through ``at`` (fixed ``others`` coordinates) cuts."""
    if not len(boxes) or not others:
        return boxes
    k = list(others)
    keep = np.all((boxes[:, 0, k] <= at[k]) & (at[k] <= boxes[:, 1, k]), axis=1)
    return boxes[keep]


def _split_points(
    points: Sequence[Point], names: Sequence[str], others: Sequence[int], at: np.ndarray, tol: np.ndarray
) -> tuple[list[Point], list[Point]]:
    """``(on the slice, off it)``: on when every other coordinate is within ``tol`` of ``at``."""
    on: list[Point] = []
    off: list[Point] = []
    for p in points:
        near = all(names[k] in p and abs(p[names[k]] - at[k]) <= tol[k] for k in others)
        (on if near else off).append(p)
    return on, off


def certify_figure(block: dict[str, Any], samples: Sequence[Point], *, title: str) -> str | None:
    """The 2-D views of one certify block as a PNG ``data:`` URI (None without two varying coordinates)."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    region = as_dict(block.get("region"))
    names = [str(n) for n in as_list(region.get("names"))]
    lower = np.asarray(as_list(region.get("lower")), dtype=np.float64)
    upper = np.asarray(as_list(region.get("upper")), dtype=np.float64)
    if not (len(names) == len(lower) == len(upper)) or not (pairs := _pairs(lower, upper)):
        return None
    n = len(names)
    refuted, undecided = _boxes(block, "refuted_boxes", n), _boxes(block, "undecided_boxes", n)
    found = [*as_list(block.get("witnesses")), *as_list(block.get("point_witnesses"))]
    witnesses = [p for w in found if (p := _point({**as_dict(w), "state_names": names}))]
    fig, axes = plt.subplots(1, len(pairs), figsize=(4.3 * len(pairs), 3.9), squeeze=False)
    shown = {"samples": 0, "witnesses": 0}
    at = _slice_at(names, lower, upper, [*samples, *witnesses])
    tol = 1e-6 * np.maximum(upper - lower, 1e-300)
    for ax, (i, j) in zip(axes[0], pairs):
        others = [k for k in range(n) if k not in (i, j) and upper[k] > lower[k]]
        ax.add_patch(
            plt.Rectangle((lower[i], lower[j]), upper[i] - lower[i], upper[j] - lower[j], color=_COLORS["proved"])
        )
        _draw_boxes(ax, _on_slice(undecided, others, at), i, j, _COLORS["undecided"])
        _draw_boxes(ax, _on_slice(refuted, others, at), i, j, _COLORS["refuted"])
        w_on, w_off = _split_points(witnesses, names, others, at, tol)
        s_on, s_off = _split_points(samples, names, others, at, tol)
        shown["witnesses"] += _draw_points(ax, w_on, names, i, j, marker="x", s=28, c="k", linewidths=1.2)
        shown["witnesses"] += _draw_points(ax, w_off, names, i, j, marker="x", s=20, c="0.45", linewidths=0.8)
        dot = {"marker": "o", "s": 22, "edgecolors": "#2857b8", "linewidths": 0.8}
        shown["samples"] += _draw_points(ax, s_on, names, i, j, facecolors="#2857b8", **dot)
        shown["samples"] += _draw_points(ax, s_off, names, i, j, facecolors="none", **dot)
        ax.set_xlim(lower[i], upper[i])
        ax.set_ylim(lower[j], upper[j])
        ax.set_xlabel(figures.text(names[i]))
        ax.set_ylabel(figures.text(names[j]))
        where = ", ".join(f"{names[k]} = {at[k]:.4g}" for k in others) or "the whole region"
        ax.set_title(figures.text(f"{names[i]} x {names[j]}, slice at {where}"), fontsize=9)
    handles: list[Any] = [
        Patch(color=_COLORS["proved"], label="proved or vacuous"),
        Patch(color=_COLORS["undecided"], label=f"undecided ({len(undecided)} boxes)"),
        Patch(color=_COLORS["refuted"], label=f"refuted ({len(refuted)} boxes)"),
    ]
    if shown["witnesses"]:
        handles.append(plt.Line2D([], [], ls="", marker="x", c="k", label="certify witness (exact)"))
    if samples:
        label = "sampled counterexample (hollow: off the slice)"
        handles.append(plt.Line2D([], [], ls="", marker="o", mfc="#2857b8", mec="#2857b8", label=label))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle(figures.text(title), fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    return figures.png_uri(fig)


def _pct(value: Any) -> str:
    v = num(value)
    return "—" if v is None else f"{100 * v:.4g} %"


def _item(res: Results, v: dict[str, Any], index: int) -> dict[str, Any]:
    block = as_dict(as_dict(v.get("stats")).get("certify"))
    region = as_dict(block.get("region"))
    names = [str(x) for x in as_list(region.get("names"))]
    box = ", ".join(
        f"{n} in [{fmt(lo)}, {fmt(hi)}]"
        for n, lo, hi in zip(names, as_list(region.get("lower")), as_list(region.get("upper")))
    )
    samples = sampled_points(res, v)
    title = f"{v['property']} on {v['scenario']} ({v['method']}): {v['verdict']}"
    if not block:
        return {**_head(v, index), "rows": [], "figure": None}
    counts = as_dict(block.get("counts"))
    rows = [
        ("region", box or "—"),
        ("decided / proved / refuted / undecided", " / ".join(_pct(block.get(f"{k}_fraction")) for k in
                                                              ("decided", "proved", "refuted", "undecided"))),
        ("boxes", f"{fmt(block.get('boxes'))} ({', '.join(f'{k} {fmt(c)}' for k, c in counts.items())})"),
        ("smallest width (relative)", fmt(block.get("min_width"))),
        ("time [s]", f"{fmt(block.get('elapsed_s'))} of a {fmt(block.get('budget_s'))} s budget"
                     + (" (exhausted)" if block.get("budget_exhausted") else "")),
        ("arithmetic", fmt(block.get("arithmetic"))),
        ("sampled counterexamples drawn", str(len(samples))),
    ]  # fmt: skip
    if block.get("boxes_truncated"):
        rows.append(("note", "the verdict lists only part of its boxes; the figure draws those"))
    return {**_head(v, index), "rows": rows, "figure": certify_figure(block, samples, title=title)}


def _head(v: dict[str, Any], index: int) -> dict[str, Any]:
    return {
        "id": f"certify-{index + 1}",
        "method": v["method"],
        "scenario": v["scenario"] or "—",
        "property": v["property"],
        "verdict": v["verdict"],
        "label": v["verdict"].replace("_", " "),
        "cause": str(v.get("cause") or v.get("message") or ""),
    }


def certify_section(res: Results) -> dict[str, Any] | None:
    """Per certify verdict: its region, volumes, boxes and time, and the figure of its 2-D views."""
    blocks = certify_blocks(res)
    if not blocks:
        return None
    return {"entries": [_item(res, v, i) for i, v in enumerate(blocks)]}
