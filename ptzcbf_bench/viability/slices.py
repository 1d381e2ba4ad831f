"""2-D slices of a viability kernel as PNG: avoidable / undecided / unavoidable, S_s's boundary, overlays.

A drawn figure is cached as ``<cache_dir>/figures/<key>.png``, keyed by its content (rasters, overlays, text,
:data:`FIGURE_VERSION`, matplotlib's version): a warm rerun copies the PNG and imports no matplotlib.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from ptzcbf_bench.model.errors import InvalidArgument

__all__ = ["FIGURE_VERSION", "fixed_values", "slice_axes", "write_slice"]

FIGURE_VERSION = 1
"""Bump when :func:`write_slice`'s drawing changes (part of each cached figure's key)."""


def slice_axes(case: Any, text: str | None = None) -> tuple[int, int]:
    """The slice's state indices: ``"X,Y"`` by name, else the first two states with dynamics at ``case.x0``."""
    names = tuple(case.system.state_names)
    if text:
        parts = [t.strip() for t in text.split(",")]
        if len(parts) != 2 or any(p not in names for p in parts) or parts[0] == parts[1]:
            raise InvalidArgument("--slice", text, f"expected two different states of {', '.join(names)}")
        return names.index(parts[0]), names.index(parts[1])
    if len(names) < 2:
        raise InvalidArgument("--slice", text, "a slice needs two states")
    probe = np.asarray(case.x0, dtype=np.float64)[None, :]
    f = np.abs(np.asarray(case.system.f(probe))[0])
    g = np.abs(np.asarray(case.system.g(probe))[0]).sum(axis=1)
    active = [i for i in range(len(names)) if f[i] > 0 or g[i] > 0]
    active += [i for i in range(len(names)) if i not in active]
    return active[0], active[1]


def fixed_values(case: Any, kernel: Any, items: list[str], axes: tuple[int, int]) -> dict[str, float]:
    """The sliced-away states' values: ``case.x0`` clipped to the box, then ``NAME=VALUE`` items."""
    names = tuple(case.system.state_names)
    fixed = {names[i]: float(np.clip(case.x0[i], kernel.lower[i], kernel.upper[i])) for i in range(len(names))}
    for item in items:
        key, _, text = item.partition("=")
        key = key.strip()
        if key not in names:
            raise InvalidArgument("--at", item, f"not a state; states: {', '.join(names)}")
        try:
            fixed[key] = float(text)
        except ValueError:
            raise InvalidArgument("--at", item, "expected NAME=VALUE") from None
    return {k: v for k, v in fixed.items() if names.index(k) not in axes}


def write_slice(
    kernel: Any,
    case: Any,
    axes: tuple[int, int],
    fixed: dict[str, float],
    path: Path,
    points: dict[str, np.ndarray] | None = None,
    resolution: int = 241,
) -> Path:
    """A PNG of the kernel's slice: avoidable / undecided / unavoidable, S_s's boundary, optional overlays.

    Parameters
    ----------
    axes : (int, int)
        State indices on the horizontal and vertical axis.
    fixed : dict of str to float
        The other states' values (state units).
    points : dict of str to ndarray (k, n), optional
        Overlaid states by legend label (e.g. a method's unsafe starts, counterexamples).
    """
    names = tuple(case.system.state_names)
    i, j = axes
    xs = np.linspace(kernel.lower[i], kernel.upper[i], resolution)
    ys = np.linspace(kernel.lower[j], kernel.upper[j], resolution)
    XX, YY = np.meshgrid(xs, ys)
    X = np.tile([fixed.get(name, 0.0) for name in names], (XX.size, 1))
    X[:, i], X[:, j] = XX.ravel(), YY.ravel()
    value, bound, _ = kernel.evaluate(X)
    hs = np.asarray(case.spec.safe.value(X), dtype=np.float64).reshape(XX.shape)
    code = np.where(value > bound, 2, np.where(value < -bound, 0, 1)).reshape(XX.shape).astype(float)
    code[hs > 0] = np.nan
    overlays = {label: np.atleast_2d(np.asarray(P, dtype=np.float64)) for label, P in (points or {}).items()}
    at = ", ".join(f"{k} = {v:g}" for k, v in fixed.items())
    title = f"{case.scenario}: viability kernel of S_s" + (f" at {at}" if at else "")
    cached = _figure_path(kernel, (xs, ys, code, hs, value), overlays, (title, names[i], names[j]), axes)
    if cached is not None and cached.is_file():
        return _copy(cached, path)
    _draw(XX, YY, code, hs, value, overlays, axes, (title, names[i], names[j]), path)
    if cached is not None:
        try:
            cached.parent.mkdir(parents=True, exist_ok=True)
            _copy(path, cached)
        except OSError:  # a cache that cannot be written only costs the next run a drawing
            pass
    return path


def _figure_path(
    kernel: Any, arrays: tuple[np.ndarray, ...], overlays: dict[str, np.ndarray], text: tuple[str, ...], axes: Any
) -> Path | None:
    """``<cache_dir>/figures/<sha256 of the figure's content>.png`` (``None`` without matplotlib's version)."""
    import importlib.metadata

    from ptzcbf_bench.viability.kernel import cache_dir

    try:
        mpl = importlib.metadata.version("matplotlib")
    except importlib.metadata.PackageNotFoundError:
        return None
    h = hashlib.sha256(json.dumps([FIGURE_VERSION, mpl, list(text), list(axes), sorted(overlays)]).encode())
    for arr in (*arrays, *(overlays[k] for k in sorted(overlays))):
        a = np.ascontiguousarray(arr, dtype=np.float64)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return cache_dir() / "figures" / f"{h.hexdigest()[:32]}.png"


def _copy(src: Path, dst: Path) -> Path:
    """Copy ``src`` onto ``dst`` through a temporary file beside it and a rename (never a half-written PNG)."""
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    try:
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
    return dst


def _draw(
    XX: np.ndarray,
    YY: np.ndarray,
    code: np.ndarray,
    hs: np.ndarray,
    value: np.ndarray,
    overlays: dict[str, np.ndarray],
    axes: tuple[int, int],
    text: tuple[str, str, str],
    path: Path,
) -> None:
    """Draw the slice (rasters of shape (resolution, resolution)) and write it to ``path`` (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    from ptzcbf_bench.model.io import atomic_write

    i, j = axes
    title, xlabel, ylabel = text
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=110)
    cmap = ListedColormap(["#e58e8e", "#f2d38a", "#8fcf9a"])
    ax.pcolormesh(XX, YY, code, cmap=cmap, vmin=-0.5, vmax=2.5, shading="auto")
    ax.contour(XX, YY, hs, levels=[0.0], colors="black", linewidths=1.5)
    ax.contour(XX, YY, value.reshape(XX.shape), levels=[0.0], colors="#1f5fa8", linewidths=1.0, linestyles="--")
    handles = [
        plt.Rectangle((0, 0), 1, 1, color="#8fcf9a", label="avoidable (viable)"),
        plt.Rectangle((0, 0), 1, 1, color="#f2d38a", label="undecided (grid error)"),
        plt.Rectangle((0, 0), 1, 1, color="#e58e8e", label="unavoidable"),
        plt.Line2D([], [], color="black", label="h_s = 0 (S_s's boundary)"),
        plt.Line2D([], [], color="#1f5fa8", linestyle="--", label="V = 0 (kernel's boundary)"),
    ]
    for (label, P), marker in zip(overlays.items(), ("x", "o", "^", "s", "v", "D")):
        if P.size:
            (h,) = ax.plot(P[:, i], P[:, j], marker, ms=5, ls="none", label=label, color="black", mfc="none")
            handles.append(h)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(handles=handles, fontsize=7, loc="best")
    fig.tight_layout()

    def write(tmp: Path) -> None:
        fig.savefig(tmp, format="png")

    try:
        atomic_write(path, write)
    finally:
        plt.close(fig)
