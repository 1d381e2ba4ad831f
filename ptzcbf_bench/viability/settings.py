"""What a viability kernel is computed with and answers: :class:`ViabilitySettings`, the labels, :class:`GroundTruth`.

Numpy-free; :mod:`~ptzcbf_bench.viability.kernel` re-exports every name.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ptzcbf_bench.model.errors import InvalidArgument

__all__ = [
    "AVOIDABLE",
    "DEFAULT_POINTS",
    "MAX_STATES",
    "UNAVOIDABLE",
    "UNDECIDED",
    "GroundTruth",
    "ProgressFn",
    "ViabilitySettings",
]

AVOIDABLE = "avoidable"
"""Inside the kernel with margin: some admissible input keeps the state safe (a violation is the method's)."""
UNAVOIDABLE = "unavoidable"
"""Outside the kernel with margin: no admissible input keeps it safe (S_s is not control invariant there)."""
UNDECIDED = "undecided"
"""Within the grid's error of the kernel's boundary, or outside the grid's box."""

MAX_STATES = 4
"""Largest state dimension a grid is built for (31^4 nodes is already ~10^6; 5 states would need ~10^7)."""

DEFAULT_POINTS = {1: 201, 2: 101, 3: 41, 4: 21}
"""Grid nodes per state by state dimension (the defaults of :class:`ViabilitySettings`)."""

_FORMAT = 1  # bump when the cache file's layout or the key's content changes
ProgressFn = Callable[[float, float], None]
"""``progress(done, total)``: seconds of horizon computed so far out of the whole."""


@dataclass(frozen=True)
class ViabilitySettings:
    """How a kernel is computed and judged.

    Attributes
    ----------
    grid : tuple of int or None
        Nodes per state (each >= 5); ``None``: the system's ``viability_grid()`` if it declares one, else
        :data:`DEFAULT_POINTS` for the state dimension.
    horizon : float or None
        Seconds over which safety must be kept; ``None``: the case's simulation horizon.
    accuracy : str
        hj-reachability's ``SolverSettings.with_accuracy``: ``low``, ``medium``, ``high`` (WENO3, RK3) or
        ``very_high`` (WENO5).
    robust : bool
        Also against the system's declared bounded disturbance (``system.viability_disturbance()``).
    error_cells : float
        The undecided band, in cells: ``|V| <= error_cells * sum_i dx_i slope_i`` (default half a cell: the
        farthest a point lies from a node along each axis). Not part of the cache key.
    chunks : int
        The horizon is solved in this many pieces (progress is reported after each).
    """

    grid: tuple[int, ...] | None = None
    horizon: float | None = None
    accuracy: str = "high"
    robust: bool = False
    error_cells: float = 0.5
    chunks: int = 20

    def __post_init__(self) -> None:
        if self.accuracy not in ("low", "medium", "high", "very_high"):
            raise InvalidArgument("accuracy", self.accuracy, "expected low, medium, high or very_high")
        if self.grid is not None and any(int(n) < 5 for n in self.grid):
            raise InvalidArgument("grid", self.grid, "each axis needs at least 5 nodes")
        if self.horizon is not None and not (math.isfinite(self.horizon) and self.horizon > 0):
            raise InvalidArgument("horizon", self.horizon, "must be a positive number of seconds")
        if not (math.isfinite(self.error_cells) and self.error_cells >= 0):
            raise InvalidArgument("error_cells", self.error_cells, "must be >= 0")
        if int(self.chunks) < 1:
            raise InvalidArgument("chunks", self.chunks, "must be >= 1")


@dataclass(frozen=True)
class GroundTruth:
    """One state's answer.

    Attributes
    ----------
    label : str
        :data:`AVOIDABLE`, :data:`UNAVOIDABLE` or :data:`UNDECIDED`.
    value : float
        ``V(x)`` interpolated (units of ``-h_s``; >= 0 viable); NaN outside the grid's box.
    bound : float
        The error bound at ``x`` (same units).
    margin : float
        ``|value| - bound``: > 0 decided, <= 0 undecided.
    reason : str
        Why undecided, else ``""``.
    """

    label: str
    value: float
    bound: float
    margin: float
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"label": self.label}
        for key in ("value", "bound", "margin"):
            v = float(getattr(self, key))
            out[key] = v if math.isfinite(v) else None
        if self.reason:
            out["reason"] = self.reason
        return out
