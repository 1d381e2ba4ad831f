"""Rows ``A z <= b`` with ball entries: a fixed feasible point for all of them, or a proof that none exists.

``rows = (A, b)``: ``A`` a list of rows of ``arb`` balls (enclosures over a box), ``b`` per row an
``arb``, ``+inf`` (switched off) or :class:`~ptzcbf_bench.verify.intervals.OrInf` (off on part of the box).

:func:`construct_point` is Lemma 3's construction, generalised: a variable that appears in one row only
with a certain sign is that row's slack, solved from it last (``delta2`` from (34), ``delta1`` from
(35)/(36)); one whose only coefficient has an uncertain sign is 0; what remains (``u`` against the input
rows and at most one more row) takes the closed form of Assumption 2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from flint import arb

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.verify.intervals import Iv, OrInf, to_arb

__all__ = [
    "FM_MAX_ROWS",
    "Rows",
    "active",
    "construct_point",
    "fixed_point_holds",
    "fm_infeasible",
    "robust_point",
    "to_rows",
]

FM_MAX_ROWS = 400
"""Rows kept per Fourier–Motzkin step (dropping rows is a relaxation: still a proof)."""
MARGIN = 1e-9
"""Relative margin a constructed slack keeps from its row's bound."""

Rows = tuple[list[list[Any]], list[Any]]
Row = tuple[list[Any], Any]


def active(rows: Rows, *, maybe_off: bool = True) -> list[tuple[int, list[Any], Any]]:
    """``(index, a, c)`` of the rows in force: with ``maybe_off`` also those off on part of the box."""
    out = []
    for i, (a, c) in enumerate(zip(*rows)):
        if isinstance(c, OrInf):
            if maybe_off:
                out.append((i, a, c.value))
        elif not (isinstance(c, float) and c == math.inf):
            out.append((i, a, c))
    return out


def fixed_point_holds(rows: Rows, z: FloatArray) -> bool:
    """``A z <= b`` for every matrix in the enclosures (interval check of one fixed ``z``)."""
    if not np.all(np.isfinite(z)):
        return False
    zs = [arb(float(v)) for v in z]
    for _, a, c in active(rows):
        s = -c
        for aj, zj in zip(a, zs):
            s = s + aj * zj
        if not s <= 0:
            return False
    return True


def _bounds(v: Any) -> tuple[float, float]:
    return Iv(v).bounds()


def robust_point(rows: Rows, cols: Sequence[int] | None = None, use: Sequence[int] | None = None) -> FloatArray | None:
    """``z`` (all columns; 0 outside ``cols``) minimising the largest scaled robust violation, if it is < 0.

    ``min s`` s.t. ``sum_j (Aup_ij z+_j - Alo_ij z-_j) - blo_i <= s (1 + |b_i|)`` over the
    rows ``use`` (default: all in force); only the interval check afterwards counts.
    """
    from scipy.optimize import linprog

    nz = len(rows[0][0]) if rows[0] else 0
    cols = list(range(nz)) if cols is None else list(cols)
    act = [(a, c) for i, a, c in active(rows) if use is None or i in use]
    z = np.zeros(nz)
    if not act:
        return z
    Alo = np.array([[_bounds(a[j])[0] for j in cols] for a, _ in act]).reshape(len(act), len(cols))
    Aup = np.array([[_bounds(a[j])[1] for j in cols] for a, _ in act]).reshape(len(act), len(cols))
    blo = np.array([_bounds(c)[0] for _, c in act])
    if not (np.all(np.isfinite(Alo)) and np.all(np.isfinite(Aup)) and np.all(np.isfinite(blo))):
        return None
    scale = 1.0 + np.abs(blo)
    k = len(cols)
    zmax = 1e9 * (1.0 + float(np.abs(blo).max(initial=0.0)))
    c = np.zeros(2 * k + 1)
    c[-1] = 1.0
    res = linprog(
        c,
        A_ub=np.hstack([Aup, -Alo, -scale[:, None]]),
        b_ub=blo,
        bounds=[(0.0, zmax)] * (2 * k) + [(-1.0, None)],
        method="highs",
    )
    if res.status != 0 or res.x is None or not res.x[-1] < -1e-12:
        return None
    z[cols] = res.x[:k] - res.x[k : 2 * k]
    return z


def _presolve(act: list[tuple[int, list[Any], Any]], nz: int) -> tuple[list[tuple[int, int]], set[int], set[int]]:
    """Slack variables ``(column, row)`` in elimination order, and the live rows and columns left."""
    live_rows = {i for i, _, _ in act}
    live = set(range(nz))
    by_row = {i: a for i, a, _ in act}
    order: list[tuple[int, int]] = []
    changed = True
    while changed:
        changed = False
        for k in sorted(live):
            rows_k = [i for i in live_rows if not by_row[i][k].is_zero()]
            if len(rows_k) > 1:
                continue
            live.discard(k)
            changed = True
            if rows_k and (by_row[rows_k[0]][k] > 0 or by_row[rows_k[0]][k] < 0):
                order.append((k, rows_k[0]))
                live_rows.discard(rows_k[0])
    return order, live_rows, live


def _closed_form(
    act: list[tuple[int, list[Any], Any]], live_rows: set[int], live: set[int], inputs: Any
) -> dict[int, float] | None:
    """Assumption 2's input for a core of input rows and at most one more row (box ``U``), else None."""
    if inputs is None:
        return None
    rows_in, cols_u, lower, upper = inputs
    if not live <= set(cols_u):
        return None
    others = [i for i in live_rows if i not in rows_in]
    if len(others) > 1:
        return None
    a = {i: ai for i, ai, _ in act}[others[0]] if others else None
    out = {}
    for j, col in enumerate(cols_u):
        if col not in live:
            continue
        g = a[col] if a is not None else arb(0)
        out[col] = float(lower[j]) if g > 0 else float(upper[j]) if g < 0 else float(np.clip(0.0, lower[j], upper[j]))
    return out


def construct_point(rows: Rows, inputs: Any = None, hint: FloatArray | None = None) -> tuple[FloatArray | None, bool]:
    """Lemma 3's construction (module docstring) and whether it was the closed form.

    ``inputs = (input rows, u columns, lower, upper)`` or None. The closed form minimises every
    row's supremum over the enclosures: when it fails, so would any fixed point (the caller skips the LP).
    """
    act = active(rows)
    nz = len(rows[0][0]) if rows[0] else 0
    order, live_rows, live = _presolve(act, nz)
    z = np.zeros(nz)
    core = _closed_form(act, live_rows, live, inputs)
    closed = core is not None or not live_rows
    if core is None and live_rows:
        if hint is not None and np.all(np.isfinite(hint)):
            core = {k: float(hint[k]) for k in live}
        else:
            zc = robust_point(rows, sorted(live), sorted(live_rows))
            if zc is None:
                return None, False
            core = {k: float(zc[k]) for k in live}
    for k, v in (core or {}).items():
        z[k] = v
    by_row = {i: (a, c) for i, a, c in act}
    for k, r in reversed(order):
        a, c = by_row[r]
        s = c
        for j, aj in enumerate(a):
            if j != k and z[j] != 0.0:
                s = s - aj * arb(float(z[j]))
        q = s / a[k]  # a[k] z_k <= s: z_k <= q if a[k] > 0, z_k >= q if a[k] < 0
        lo, hi = _bounds(q)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            return None, closed
        z[k] = lo - MARGIN * (1.0 + abs(lo)) if a[k] > 0 else hi + MARGIN * (1.0 + abs(hi))
    return z, closed


def _combine(p: Row, q: Row, k: int) -> Row:
    lp, lq = -q[0][k], p[0][k]  # both > 0: the k-th coefficient cancels exactly
    a = [lp * x + lq * y for x, y in zip(p[0], q[0])]
    a[k] = arb(0)
    return a, lp * p[1] + lq * q[1]


def _contradiction(rows: list[Row]) -> bool:
    return any(all(x.is_zero() for x in a) and c < 0 for a, c in rows)


def fm_infeasible(rows: Rows) -> bool:
    """Interval Fourier–Motzkin: True only if ``A z <= b`` is infeasible for every ``A, b`` in the balls."""
    cur: list[Row] = [
        (a, c) for _, a, c in active(rows, maybe_off=False) if c.is_finite() and all(x.is_finite() for x in a)
    ]
    left = set(range(len(rows[0][0]) if rows[0] else 0))
    while left:
        if _contradiction(cur):
            return True
        k = min(left, key=lambda j: sum(1 for a, _ in cur if a[j] > 0) * sum(1 for a, _ in cur if a[j] < 0))
        left.discard(k)
        pos = [r for r in cur if r[0][k] > 0]
        neg = [r for r in cur if r[0][k] < 0]
        keep = [r for r in cur if r[0][k].is_zero()]  # uncertain signs are dropped (a relaxation)
        cur = keep + [_combine(p, q, k) for p in pos for q in neg][: max(0, FM_MAX_ROWS - len(keep))]
    return _contradiction(cur)


def to_rows(A: Any, b: Any) -> Rows:
    """``Rows`` from object arrays ``A`` (nc, nz) and ``b`` (nc,) of a QP on intervals."""

    def rhs(v: Any) -> Any:
        if isinstance(v, float) and v == math.inf:
            return v
        if isinstance(v, OrInf):
            return OrInf(to_arb(v.value))
        return to_arb(v)

    return [[to_arb(v) for v in row] for row in A], [rhs(v) for v in b]
