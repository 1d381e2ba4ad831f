"""Figures of closed-loop sweeps (the seed's Figs. 2-7 and their overlays)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ptzcbf_bench.engine.io import atomic_write
from ptzcbf_bench.engine.simulate import Trajectory

__all__ = ["sweep_figure"]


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
) -> Path:
    """One line per run of ``column`` against time; ``T`` and bounds drawn dashed. Written atomically (PNG)."""
    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=110)
    colors = plt.get_cmap(cmap)(np.linspace(0.0, 1.0, max(len(trajs), 2)))
    if reverse:
        colors = colors[::-1]
    for traj, label, color in zip(trajs, labels, colors, strict=True):
        if column in traj.state_names:
            y = traj.state(column)
        elif column in traj.input_names:
            y = traj.u[:, traj.input_names.index(column)]
        else:
            y = traj.records[column]
        ax.plot(traj.t, y, color=color, lw=1.1, label=label)
    if T is not None:
        ax.axvline(T, color="k", ls="--", lw=0.9, label=f"T = {T:g} s")
    for value, name in hlines:
        ax.axhline(value, color="r", ls=":", lw=0.9, label=name)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    if len(trajs) <= 20:
        ax.legend(fontsize=6, ncol=3, loc="best")
    fig.tight_layout()
    out = atomic_write(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)
    return out
