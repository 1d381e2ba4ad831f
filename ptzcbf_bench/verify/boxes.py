"""The sampling box of states, the projection of a state onto ``{h = 0}`` and box helpers of certify."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import Case
from ptzcbf_bench.model.spec import SetFunction
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["BOUNDARY_TOL", "StateBox", "boundary_point", "box_vertices", "derive_box", "merge_boxes", "state_box"]

BOUNDARY_TOL = 1e-9
"""``|h(x)|`` of every state :func:`~ptzcbf_bench.verify.strategies.states_on_boundary` yields."""


@dataclass(frozen=True)
class StateBox:
    """An axis-aligned box of states, ``lower <= x <= upper`` (each (n,))."""

    lower: FloatArray
    upper: FloatArray
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=np.float64)
        hi = np.asarray(self.upper, dtype=np.float64)
        if lo.shape != hi.shape or lo.ndim != 1 or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise InvalidArgument("state box", (self.lower, self.upper), "expected two finite (n,) arrays")
        if np.any(lo > hi):
            raise InvalidArgument("state box", (lo.tolist(), hi.tolist()), "lower > upper")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @property
    def n(self) -> int:
        return int(self.lower.shape[0])

    @property
    def span(self) -> FloatArray:
        return self.upper - self.lower

    @property
    def scale(self) -> float:
        """A length scale: the box diagonal (at least 1)."""
        return max(1.0, float(np.linalg.norm(self.span)))

    def contains(self, x: FloatArray, rtol: float = 1e-12) -> bool:
        slack = rtol * (1.0 + np.abs(self.span))
        return bool(np.all(x >= self.lower - slack) and np.all(x <= self.upper + slack))

    def exit_distance(self, x: FloatArray, d: FloatArray) -> float:
        """Largest ``s >= 0`` with ``x + s d`` in the box (inf if unbounded along ``d``)."""
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            up = np.where(d > 0, (self.upper - x) / d, np.inf)
            dn = np.where(d < 0, (self.lower - x) / d, np.inf)
        return float(max(0.0, min(np.min(up), np.min(dn))))

    def to_dict(self) -> dict[str, Any]:
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist(), "names": list(self.names)}


def derive_box(x0s: Sequence[FloatArray], names: tuple[str, ...] = ()) -> StateBox:
    """A box around initial states: their hull, padded per coordinate.

    Each coordinate ``i`` gets ``[lo_i - p_i, hi_i + p_i]`` with
    ``p_i = max(hi_i - lo_i, |(lo_i + hi_i)/2|, 1)``, clipped at 0 when every
    ``x0_i`` has one strict sign (speeds and gaps stay non-negative). For the seed's ACC
    (``v_f0`` in 14..30, ``v_l0 = 10``, ``D0 = 150``) this gives
    ``[0, 52] x [0, 20] x [0, 300]``, which contains the boundary ``D = tau_d v_f``.
    """
    X = np.atleast_2d(np.asarray(x0s, dtype=np.float64))
    lo, hi = X.min(axis=0), X.max(axis=0)
    pad = np.maximum.reduce([hi - lo, np.abs(0.5 * (lo + hi)), np.ones_like(lo)])
    lower, upper = lo - pad, hi + pad
    lower = np.where(lo > 0, np.maximum(lower, 0.0), lower)
    upper = np.where(hi < 0, np.minimum(upper, 0.0), upper)
    return StateBox(lower, upper, names)


def state_box(system: ControlAffineSystem, cases: Sequence[Case] | None = None) -> StateBox:
    """The sampling box: ``system.state_bounds()`` if given, else :func:`derive_box` of the cases' x0."""
    hook = getattr(system, "state_bounds", None)
    bounds = hook() if callable(hook) else None
    if bounds is not None:
        lo, hi = bounds
        return StateBox(np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64), system.state_names)
    if not cases:
        raise InvalidArgument("cases", cases, f"system {system.name!r} has no state_bounds(); give cases with x0")
    return derive_box([c.x0 for c in cases], system.state_names)


def _h(fn: SetFunction, x: FloatArray) -> float:
    return float(fn.value(x))


def _line_root(fn: SetFunction, x: FloatArray, d: FloatArray, s_max: float) -> float | None:
    """Smallest-|s| root of ``h(x + s d)`` with ``|s| <= s_max`` (a bracket, then brentq)."""
    from scipy.optimize import brentq

    h0 = _h(fn, x)
    if h0 == 0.0:
        return 0.0
    if not (s_max > 0 and math.isfinite(h0)):
        return None
    best: float | None = None
    for sign in (1.0, -1.0):
        prev_s, prev_h = 0.0, h0
        for i in range(31):  # a geometric grid s_max 2^-30 .. s_max, then brentq in the bracket
            s = s_max * 2.0 ** (i - 30)
            if not s > prev_s:
                continue
            hs = _h(fn, x + sign * s * d)
            if not math.isfinite(hs):
                break
            if hs == 0.0 or (hs > 0) != (prev_h > 0):
                if hs == 0.0:
                    root = s
                else:
                    root = brentq(
                        lambda r, sg=sign: _h(fn, x + sg * r * d), prev_s, s, xtol=1e-15, rtol=1e-15, maxiter=200
                    )
                if best is None or root < abs(best):
                    best = sign * root
                break
            prev_s, prev_h = s, hs
    return best


def _polish(fn: SetFunction, x: FloatArray, tol: float) -> FloatArray | None:
    """Walk the coordinate with the largest gradient by single floats towards ``h == 0``."""
    g = np.asarray(fn.grad(x), dtype=np.float64)
    best, best_h = x.copy(), abs(_h(fn, x))
    if best_h == 0.0:
        return best
    order = np.argsort(-np.abs(g))
    for j in order[: min(2, len(order))]:
        if g[j] == 0:
            continue
        y = best.copy()
        for _ in range(64):
            h = _h(fn, y)
            if h == 0.0:
                return y
            if abs(h) < best_h:
                best, best_h = y.copy(), abs(h)
            toward = -math.inf if (h > 0) == (g[j] > 0) else math.inf
            y[j] = math.nextafter(y[j], toward)
            h_new = _h(fn, y)
            if h_new != 0.0 and (h_new > 0) != (h > 0):  # stepped over zero: keep the smaller side
                if abs(h_new) < best_h:
                    best, best_h = y.copy(), abs(h_new)
                break
    return best if best_h <= tol else None


def boundary_point(
    fn: SetFunction,
    x: FloatArray,
    *,
    direction: FloatArray | None = None,
    box: StateBox | None = None,
    tol: float = BOUNDARY_TOL,
) -> FloatArray | None:
    """A point with ``|h| <= tol`` on the line through ``x`` (``h == 0`` where floats allow).

    Parameters
    ----------
    fn : SetFunction
    x : ndarray, shape (n,)
    direction : ndarray, shape (n,), optional
        Line direction; default the gradient at ``x`` (projection along the gradient).
    box : StateBox, optional
        Look for the root inside the box first (along ``direction``, then the
        gradient, then each coordinate axis); fall back to the gradient line.
    tol : float
        Largest accepted ``|h|``.

    Returns
    -------
    ndarray (n,) or None
        None when no root was found or it could not be polished to ``tol``.
    """
    x = np.asarray(x, dtype=np.float64)
    g = np.asarray(fn.grad(x), dtype=np.float64)
    gn = float(np.linalg.norm(g))
    lines: list[FloatArray] = []
    if direction is not None and np.linalg.norm(direction) > 0:
        lines.append(np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction))
    if gn > 0:
        lines.append(g / gn)
    if box is not None:
        lines.extend(np.eye(x.shape[0])[np.argsort(-np.abs(g))])
    scale = box.scale if box is not None else max(1.0, float(np.linalg.norm(x)))
    fallback: FloatArray | None = None
    for d in lines:
        s_max = max(box.exit_distance(x, d), box.exit_distance(x, -d)) if box is not None else 1e3 * scale
        s = _line_root(fn, x, d, s_max)
        if s is None:
            continue
        y = _polish(fn, x + s * d, tol)
        if y is None:
            continue
        if box is None or box.contains(y, rtol=1e-9):
            return y
        if fallback is None:
            fallback = y
    if fallback is None and gn > 0:  # the gradient line without the box limit
        s = _line_root(fn, x, g / gn, 1e3 * scale)
        if s is not None:
            fallback = _polish(fn, x + s * g / gn, tol)
    return fallback


def box_vertices(lo: FloatArray, hi: FloatArray, most: int) -> FloatArray:
    """The ``2**d`` vertices of the box ``[lo, hi]`` (d,), or none when there are more than ``most``."""
    d = lo.size
    if d == 0 or 2**d > most:
        return np.zeros((0, d))
    bits = (np.arange(2**d)[:, None] >> np.arange(d)[None, :]) & 1
    return np.where(bits == 1, hi, lo)


def merge_boxes(lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The same union of boxes (K, n) in fewer boxes: neighbours that together form a box are merged.

    Two boxes merge when they agree on every coordinate but one and touch along it; bounds are compared
    exactly (they come from the same halvings).
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    n = lo.shape[1] if lo.ndim == 2 else 0
    changed = lo.shape[0] > 1
    while changed:
        changed = False
        for j in range(n):
            others = [k for k in range(n) if k != j]
            keys = np.column_stack([lo[:, others], hi[:, others], lo[:, j]])
            order = np.lexsort(keys.T[::-1])
            lo, hi = lo[order], hi[order]
            keep = np.ones(lo.shape[0], dtype=bool)
            i = 0
            while i < lo.shape[0]:
                k = i + 1
                while (
                    k < lo.shape[0]
                    and np.array_equal(lo[k, others], lo[i, others])
                    and np.array_equal(hi[k, others], hi[i, others])
                    and lo[k, j] == hi[i, j]
                ):
                    hi[i, j] = hi[k, j]
                    keep[k] = False
                    k += 1
                i = k
            if not keep.all():
                changed = True
                lo, hi = lo[keep], hi[keep]
    return lo, hi
