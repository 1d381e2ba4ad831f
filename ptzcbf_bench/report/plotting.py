"""Figures of closed-loop sweeps (the seed's Figs. 2-7 and their overlays)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from ptzcbf_bench.engine.simulate import Trajectory
from ptzcbf_bench.model.io import atomic_write

__all__ = ["ZOOM", "sweep_figure", "zoom_limits"]

# Columns drawn a second time zoomed on a band around a boundary: a +0.3 m violation of h_s <= 0
# is invisible on the -120..0 m axis of a whole run.
ZOOM: dict[str, tuple[float, float]] = {"h_s": (-5.0, 1.0)}


def zoom_limits(band: tuple[float, float], values: Sequence[np.ndarray]) -> tuple[float, float]:
    """``band``, widened upwards so that the highest finite value of ``values`` stays in view."""
    lo, hi = band
    peaks = [float(np.max(v[np.isfinite(v)])) for v in values if np.isfinite(v).any()]
    top = max(peaks, default=hi)
    if top > hi:
        hi = top + 0.1 * (top - lo)
    return lo, hi


def _column(traj: Trajectory, column: str) -> np.ndarray:
    if column in traj.state_names:
        return np.asarray(traj.state(column), dtype=float)
    if column in traj.input_names:
        return np.asarray(traj.u[:, traj.input_names.index(column)], dtype=float)
    return np.asarray(traj.records[column], dtype=float)


def _bounds(ax: Axes, T: float | None, hlines: Sequence[tuple[float, str]], *, labels: bool) -> None:
    if T is not None:
        ax.axvline(T, color="k", ls="--", lw=0.9, label=f"T = {T:g} s" if labels else None)
    for value, name in hlines:
        ax.axhline(value, color="r", ls=":", lw=0.9, label=name if labels else None)
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)


def sweep_figure(
    trajs: Sequence[Trajectory],
    labels: Sequence[str],
    column: str,
    path: str | Path,
    *,
    title: str,
    ylabel: str,
    T: float | None = None,
    hlines: Sequence[tuple[float, str]] = (),
    cmap: str = "viridis",
    reverse: bool = False,
    zoom: tuple[float, float] | None = None,
) -> Path:
    """One line per run of ``column`` against time; ``T`` and bounds drawn dashed. Written atomically (PNG).

    ``zoom`` (default :data:`ZOOM` for the column, e.g. ``h_s`` on [-5, +1] m) adds a second panel
    on that band of values, widened to the highest value, so that a small excess past a boundary shows.
    """
    if len(trajs) != len(labels):
        raise ValueError(f"{len(trajs)} trajectories but {len(labels)} labels")
    zoom = zoom if zoom is not None else ZOOM.get(column)
    ncols = 1 if zoom is None else 2
    fig, axes = plt.subplots(1, ncols, figsize=(7.0 if zoom is None else 11.0, 4.2), dpi=110, squeeze=False)
    ax = axes[0, 0]
    # one colour per run (a single run gets the colormap's first colour)
    colors = plt.get_cmap(cmap)(np.linspace(0.0, 1.0, max(len(trajs), 2)))[: len(trajs)]
    if reverse:
        colors = colors[::-1]
    series = [_column(traj, column) for traj in trajs]
    for traj, y, label, color in zip(trajs, series, labels, colors, strict=True):
        ax.plot(traj.t, y, color=color, lw=1.1, label=label)
        if zoom is not None:
            axes[0, 1].plot(traj.t, y, color=color, lw=1.1)
    _bounds(ax, T, hlines, labels=True)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    if zoom is not None:
        zax = axes[0, 1]
        _bounds(zax, T, hlines, labels=False)
        lo, hi = zoom_limits(zoom, series)
        zax.set_ylim(lo, hi)
        zax.set_title(f"zoom: {ylabel} on [{lo:.3g}, {hi:.3g}]", fontsize=10)
    if len(trajs) <= 20:
        ax.legend(fontsize=6, ncol=3, loc="best")
    fig.tight_layout()
    out = atomic_write(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)
    return out
