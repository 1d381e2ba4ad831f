"""The report's figures, drawn from saved trajectories and returned as ``data:`` URIs.

PNGs are quantised to a 256-colour palette (line plots lose nothing visible), which keeps a
report with several methods well under a few megabytes.
"""

from __future__ import annotations

import base64
import io
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ptzcbf_bench.report.plotting import ZOOM, zoom_limits
from ptzcbf_bench.report.results import ScenarioInfo, as_list, num

__all__ = [
    "Panel",
    "bench_figure",
    "counterexample_figure",
    "method_figure",
    "overlay_figure",
    "panels_for",
    "png_uri",
    "quantity_column",
    "slack_columns",
]

DPI = 90
_METHOD_COLORS = [plt.get_cmap("tab10")(i) for i in range(10)]
_STYLES = ("-", "--", "-.", ":")


@dataclass
class Panel:
    """One axes: ``column`` against time, with dashed bounds ``hlines`` (value, label).

    ``zoom`` (low, high): the y range to show (widened to the data's maximum), for a second look
    at a column near its boundary.
    """

    column: str
    title: str
    ylabel: str
    hlines: list[tuple[float, str]] = field(default_factory=list)
    zoom: tuple[float, float] | None = None


def text(s: object) -> str:
    """``s`` for matplotlib, with ``$`` escaped so that a name never triggers mathtext."""
    return str(s).replace("$", r"\$")


def png_uri(fig: Figure, dpi: int = DPI) -> str:
    """Render ``fig`` as a palette PNG ``data:`` URI and close it."""
    from PIL import Image

    fig.set_dpi(dpi)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())  # type: ignore[attr-defined]  # Agg canvas
    plt.close(fig)
    # FASTOCTREE and no zlib optimisation: ~5x faster than MEDIANCUT + optimize, same size within 1%.
    img = Image.fromarray(rgba[..., :3]).quantize(colors=256, method=Image.Quantize.FASTOCTREE)
    out = io.BytesIO()
    img.save(out, format="PNG")
    return "data:image/png;base64," + base64.b64encode(out.getvalue()).decode("ascii")


def decimate(t: np.ndarray, y: np.ndarray, buckets: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """At most ``2 buckets`` points of ``(t, y)``: each bucket's min and max in time order (a panel a few
    hundred pixels wide shows the same picture, a chattering input keeps its envelope)."""
    n = len(t)
    if n <= 2 * buckets or not np.all(np.isfinite(y)):
        return t, y
    size = -(-n // buckets)
    rows = np.pad(y, (0, size * buckets - n), mode="edge").reshape(buckets, size)
    base = np.arange(buckets) * size
    pick = np.unique(np.concatenate([[0, n - 1], base + rows.argmin(axis=1), base + rows.argmax(axis=1)]))
    pick = pick[pick < n]
    return t[pick], y[pick]


def bytes_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def slack_columns(df: pd.DataFrame, info: ScenarioInfo) -> list[str]:
    """The slack columns of a trajectory table: between the last input and ``h_g``."""
    cols = [c for c in df.columns if c not in ("case", "t")]
    if "h_g" not in cols:
        return []
    end = cols.index("h_g")
    known = [c for c in (*info.state_names, *info.input_names) if c in cols[:end]]
    if known and len(known) == len(info.state_names) + len(info.input_names):
        start = max(cols.index(c) for c in known) + 1
        return cols[start:end]
    return [c for c in cols[:end] if c.startswith(("delta", "slack"))]


def _input_columns(df: pd.DataFrame, info: ScenarioInfo) -> list[str]:
    if info.input_names:
        return [c for c in info.input_names if c in df.columns]
    return ["u"] if "u" in df.columns else []


def _fig_label(info: ScenarioInfo, column: str) -> str:
    n = info.figures.get(column)
    return f"Fig. {n}: " if n is not None else ""


def panels_for(info: ScenarioInfo, frames: Sequence[pd.DataFrame], s_bar: float | None) -> list[Panel]:
    """Tracking, ``h_s``, each input and each slack (union over ``frames``), with their bounds."""
    cols: list[str] = list(dict.fromkeys(c for df in frames for c in df.columns))
    panels = []
    track = "v_f" if "v_f" in cols else (info.state_names[0] if info.state_names else None)
    if track is not None and track in cols:
        hl = [(info.v_d, f"v_d = {info.v_d:g}")] if info.v_d is not None and track == "v_f" else []
        panels.append(Panel(track, f"{_fig_label(info, track)}tracking {track}(t)", f"{track} [m/s]", hl))
    if "h_s" in cols:
        hl = [(0.0, "h_s = 0 (boundary)")]
        if s_bar is not None:
            hl.append((s_bar, f"s_bar = {s_bar:g}"))
        panels.append(Panel("h_s", f"{_fig_label(info, 'h_s')}safe-set function h_s(t)", "h_s [m]", hl))
        lo, hi = ZOOM["h_s"]
        zoomed = Panel("h_s", f"h_s(t) near the boundary (zoom {lo:g}..{hi:+g} m)", "h_s [m]", hl, zoom=(lo, hi))
        panels.append(zoomed)
    inputs = list(dict.fromkeys(c for df in frames for c in _input_columns(df, info)))
    for i, name in enumerate(inputs):
        hl = []
        if info.u_upper is not None and i < len(info.u_upper):
            hl.append((info.u_upper[i], f"+u_max = {info.u_upper[i]:.4g}"))
        if info.u_lower is not None and i < len(info.u_lower):
            hl.append((info.u_lower[i], f"-u_max = {info.u_lower[i]:.4g}"))
        panels.append(Panel(name, f"{_fig_label(info, name)}input {name}(t)", f"{name} [N]", hl))
    slacks = list(dict.fromkeys(c for df in frames for c in slack_columns(df, info)))
    for name in slacks:
        panels.append(Panel(name, f"slack {name}(t)", name))
    return panels


def _grid(n_panels: int, n_legend: int) -> tuple[Figure, list[Axes], Axes | None]:
    """Panels three to a row; the legend takes the first spare cell (None: no spare cell, it goes below).

    Margins are fixed in inches: ``tight_layout`` costs more than drawing the lines.
    """
    ncols = min(3, max(n_panels, 1))
    nrows = math.ceil(n_panels / ncols)
    below = 0.0 if n_panels % ncols else 0.35 + 0.14 * math.ceil(n_legend / 9)
    width, height = 4.4 * ncols, 2.9 * nrows + 0.35 + below
    fig, axes = plt.subplots(nrows, ncols, figsize=(width, height), squeeze=False)
    fig.subplots_adjust(
        left=0.65 / width,
        right=1 - 0.15 / width,
        top=1 - 0.6 / height,
        bottom=(0.5 + below) / height,
        wspace=0.32,
        hspace=0.45,
    )
    flat = list(axes.ravel())
    for ax in flat[n_panels:]:
        ax.set_axis_off()
    return fig, flat[:n_panels], flat[n_panels] if n_panels < len(flat) else None


def _finish(
    fig: Figure, legend_ax: Axes | None, handles: list[Any], title: str, *, suptitle: str, T: float | None
) -> str:
    """The legend (with ``T``'s dashed line), in ``legend_ax`` or below the panels; the PNG ``data:`` URI."""
    if T is not None:
        handles.append(plt.Line2D([], [], color="k", ls="--", lw=0.8, label=f"T = {T:g} s"))
    labels = [str(h.get_label()) for h in handles]
    style: dict[str, Any] = {"fontsize": 7, "title": text(title), "title_fontsize": 8}
    if legend_ax is not None:
        legend_ax.legend(handles, labels, loc="center", ncol=2 if len(handles) > 8 else 1, **style)
    else:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(handles), 9), frameon=False, **style)
    fig.suptitle(text(suptitle), fontsize=10)
    return png_uri(fig)


def _decorate(ax: Axes, panel: Panel, T: float | None, values: Sequence[np.ndarray]) -> None:
    if T is not None:
        ax.axvline(T, color="k", ls="--", lw=0.8)
    data = np.concatenate([v[np.isfinite(v)] for v in values]) if values else np.zeros(0)
    middle = float(np.median(data)) if data.size else 0.0
    lo, hi = -math.inf, math.inf
    if panel.zoom is not None:
        lo, hi = zoom_limits(panel.zoom, values)
        ax.set_ylim(lo, hi)
        middle = 0.5 * (lo + hi)
    for i, (value, label) in enumerate(panel.hlines):
        if not lo <= value <= hi:
            continue  # off a zoomed panel: its label would sit outside the axes
        ax.axhline(value, color="r", ls=":", lw=0.9)
        # on the side of the line where the data are (so inside the axes); alternate ends so close lines' labels
        # (h_s = 0 and s_bar) do not overlap
        ax.annotate(
            text(label),
            (0.99 if i % 2 == 0 else 0.01, value),
            xycoords=("axes fraction", "data"),
            fontsize=6.5,
            color="r",
            ha="right" if i % 2 == 0 else "left",
            va="top" if value > middle else "bottom",
        )
    finite = [np.abs(v[np.isfinite(v)]) for v in values]
    peak = max((float(f.max()) for f in finite if f.size), default=0.0)
    if panel.column.startswith(("delta", "slack")) and peak > 1e3:
        ax.set_yscale("symlog", linthresh=1.0)
    ax.set_title(text(panel.title), fontsize=9)
    ax.set_xlabel("t [s]", fontsize=8)
    ax.set_ylabel(text(panel.ylabel), fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, alpha=0.3)


def _cases(df: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    if "case" not in df.columns:
        return [("", df)]
    return [(str(k), g) for k, g in df.groupby("case", sort=False)]


def method_figure(info: ScenarioInfo, method: str, df: pd.DataFrame, *, s_bar: float | None) -> str:
    """One method's sweep: every case a line, coloured along the sweep, in each panel."""
    panels = panels_for(info, [df], s_bar)
    cases = _cases(df)
    fig, axes, legend_ax = _grid(len(panels), len(cases) + 1)
    colors = plt.get_cmap("viridis")(np.linspace(0, 1, max(len(cases), 2)))
    for ax, panel in zip(axes, panels, strict=True):
        values = []
        for (_, g), color in zip(cases, colors, strict=False):
            if panel.column in g.columns:
                values.append(g[panel.column].to_numpy(dtype=float))
                ax.plot(*decimate(g["t"].to_numpy(), values[-1]), color=color, lw=0.9)
        _decorate(ax, panel, info.T, values)
    handles = [
        plt.Line2D([], [], color=c, lw=1.2, label=text(label)) for (label, _), c in zip(cases, colors, strict=False)
    ]
    title, suptitle = f"{info.name} / {method}", f"{info.name}: method {method}"
    return _finish(fig, legend_ax, handles, title, suptitle=suptitle, T=info.T)


def overlay_figure(info: ScenarioInfo, frames: Mapping[str, pd.DataFrame], *, s_bar: float | None) -> str:
    """Every method in one colour (and line style), all its cases thin, in each panel."""
    panels = panels_for(info, list(frames.values()), s_bar)
    fig, axes, legend_ax = _grid(len(panels), len(frames) + 1)
    handles = []
    for i, (method, df) in enumerate(frames.items()):
        color = _METHOD_COLORS[i % len(_METHOD_COLORS)]
        style = _STYLES[(i // len(_METHOD_COLORS)) % len(_STYLES)]
        handles.append(plt.Line2D([], [], color=color, ls=style, lw=1.4, label=text(method)))
        for ax, panel in zip(axes, panels, strict=True):
            if panel.column not in df.columns:
                continue
            for _, g in _cases(df):
                t, y = decimate(g["t"].to_numpy(), g[panel.column].to_numpy(dtype=float))
                ax.plot(t, y, color=color, ls=style, lw=0.8, alpha=0.6)
    for ax, panel in zip(axes, panels, strict=True):
        values = [df[panel.column].to_numpy(dtype=float) for df in frames.values() if panel.column in df.columns]
        _decorate(ax, panel, info.T, values)
    suptitle = f"{info.name}: all methods overlaid"
    return _finish(fig, legend_ax, handles, "method (all cases)", suptitle=suptitle, T=info.T)


def _match_case(df: pd.DataFrame, params: Mapping[str, Any], sweep: str | None) -> str | None:
    if "case" not in df.columns:
        return None
    labels = set(df["case"].astype(str))
    for key, value in params.items():
        if isinstance(value, int | float) and not isinstance(value, bool):
            label = f"{key}={value:g}"
            if label in labels and (sweep is None or key == sweep):
                return label
    return None


def quantity_column(quantity: str, columns: Sequence[str]) -> str | None:
    """The trajectory column a failing quantity is about: ``"max_t h_s"`` -> ``h_s``, ``"delta1*"`` -> ``delta1``."""
    if quantity in columns:
        return quantity
    tokens = [tok for tok in re.split(r"[^\w]+", quantity) if tok]
    return next((tok for tok in reversed(tokens) if tok in columns), None)


def counterexample_figure(verdict: Mapping[str, Any], df: pd.DataFrame | None, info: ScenarioInfo | None) -> str:
    """Where a counterexample sits: the failing quantity and the states against time, the point in red.

    Saved runs of the same scenario and method are drawn grey (the case the counterexample's parameters
    name in black); the quantity's threshold, when recorded, dashed red.
    """
    cex = verdict.get("counterexample") or {}
    state = [float(s) if isinstance(s, int | float) else float("nan") for s in as_list(cex.get("state"))]
    time = num(cex.get("time"))
    quantity = str(cex.get("quantity", "") or "")
    value = num(cex.get("value"))
    threshold = num(cex.get("threshold"))
    names = [str(n) for n in as_list(cex.get("state_names"))] or (list(info.state_names) if info else [])
    names = (names + [f"x[{i}]" for i in range(len(names), len(state))])[: len(state)]
    cols = list(df.columns) if df is not None and "t" in df.columns else []
    # (title, trajectory column or None, the counterexample's value, threshold)
    panels: list[tuple[str, str | None, float | None, float | None]] = []
    if quantity or value is not None:
        panels.append((quantity or "value", quantity_column(quantity, cols), value, threshold))
    panels += [(n, n if n in cols else None, s, None) for n, s in zip(names, state, strict=True)][:4]
    fig, axes = plt.subplots(1, max(len(panels), 1), figsize=(2.9 * max(len(panels), 1), 2.3), squeeze=False)
    match = _match_case(df, cex.get("parameters") or {}, info.sweep if info else None) if df is not None else None
    for ax, (title, col, point, limit) in zip(axes[0], panels, strict=False):
        if df is not None and col is not None:
            for label, g in _cases(df):
                hit = label == match
                t, y = decimate(g["t"].to_numpy(), g[col].to_numpy(dtype=float))
                ax.plot(t, y, color="k" if hit else "0.7", lw=1.1 if hit else 0.6, zorder=3 if hit else 1)
            if info is not None and info.T is not None:
                ax.axvline(info.T, color="k", ls="--", lw=0.7)
        if point is not None and math.isfinite(point):
            if time is not None:
                ax.plot([time], [point], "o", color="r", ms=6, zorder=5)
                ax.axvline(time, color="r", ls=":", lw=0.7)
            else:
                ax.axhline(point, color="r", lw=1.2)
        if limit is not None:
            ax.axhline(limit, color="r", ls="--", lw=0.8)
        ax.set_title(text(title if col in (None, title) else f"{title} (column {col})"), fontsize=8)
        ax.set_xlabel("t [s]" if col is not None or time is not None else "", fontsize=7)
        ax.tick_params(labelsize=6.5)
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return png_uri(fig, dpi=72)


def bench_figure(summary: pd.DataFrame) -> str | None:
    """When no ``perf_profile.png`` was saved: median and p99 solve time per solver and settings."""
    need = {"solver", "time_median_us"}
    if not need <= set(summary.columns) or summary.empty:
        return None
    df = summary.copy()
    df["label"] = df["solver"].astype(str)
    if "settings" in df.columns:
        df["label"] += " / " + df["settings"].astype(str)
    keys = ["label", "tier"] if "tier" in df.columns else ["label"]
    agg = {"time_median_us": "median"}
    if "time_p99_us" in df.columns:
        agg["time_p99_us"] = "max"
    g = df.groupby(keys, sort=True).agg(agg).reset_index()
    fig, ax = plt.subplots(figsize=(8.0, 0.32 * len(g) + 1.2))
    labels = [text(" | ".join(str(r[k]) for k in keys)) for _, r in g.iterrows()]
    y = np.arange(len(g))
    ax.barh(y, g["time_median_us"], color="C0", label="median")
    if "time_p99_us" in g.columns:
        ax.plot(g["time_p99_us"], y, "|", color="C3", ms=10, mew=2, label="p99")
    ax.set_yticks(y, labels, fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("solve time [µs]", fontsize=8)
    ax.legend(fontsize=7)
    ax.grid(True, axis="x", alpha=0.3)
    ax.set_title("solve time per solver (no perf_profile.png was saved)", fontsize=9)
    fig.tight_layout()
    return png_uri(fig)
