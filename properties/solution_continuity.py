"""``solution_continuity``: Theorem 2 / Assumption 6 — x -> z*(x) is (locally Lipschitz) continuous.

Each example is a segment ``x(s) = x_a + s r (x_b - x_a)``, ``s in [0, 1]``, inside S_s at one
time ``t`` (:func:`_segments`). The distance of two solutions is
``max_i |z_i - z'_i| / (1 + max(|z|_inf, |z'|_inf))``. ``z*`` is solved on :data:`GRID` + 1 points
(statistics ``lipschitz_max``, ``lipschitz_median`` of the grid intervals), then the intervals are
halved best first by their defect (:func:`_candidate`, :func:`_bisect`) down to :data:`MIN_WIDTH`,
at most :data:`MAX_SOLVES` solves per segment (``segments_undecided``: where it ran out).

A jump that persists fails the claim. Findings are grouped by its cause (:func:`jump_signature`):
``"rows switched off: ['stability']"``, ``"QP data jump: rows ['safety']"`` (or ``"QP data jump:
cost q"``: a threshold in the method's build), ``"active set change: rows ['input_upper']"``.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable
from typing import Any

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, property_check, tight_rows
from ptzcbf_bench.verify.findings import find_points
from ptzcbf_bench.verify.strategies import case_states, states_in, times

__all__ = ["DATA_RTOL", "DIVE_WIDTH", "GRID", "MAX_SOLVES", "MIN_WIDTH", "jump_signature", "solution_continuity"]

DATA_RTOL = 1e-8
"""Relative change of a QP row (or the cost) across a located jump that counts as a jump of the data."""
MIN_WIDTH = 1e-13
"""Relative width (to the box) at which an interval that still jumps is a jump."""
GRID = 8
"""Intervals of the first, even grid along a segment."""
DIVE_WIDTH = 2.0**-10
"""Width (a fraction of the segment) below which a candidate interval is followed alone."""
MAX_SOLVES = 120
"""QP solves per segment at most in the best-first search (the grid and the final dive apart)."""

Interval = tuple[float, float, FloatArray, FloatArray]
"""``(s_a, s_b, z*(x(s_a)), z*(x(s_b)))``."""


def _dist(z0: FloatArray, z1: FloatArray) -> float:
    return float(np.max(np.abs(z1 - z0)) / (1.0 + max(np.max(np.abs(z0)), np.max(np.abs(z1)))))


def _inside_end(h: Any, x_in: FloatArray, x_out: FloatArray) -> FloatArray:
    """The point of ``[x_in, x_out]`` nearest ``x_out`` that bisection keeps inside S_s (``h(x_in) < 0``)."""
    if float(h.value(x_out)) < 0:
        return x_out
    a, b = 0.0, 1.0
    for _ in range(40):
        m = 0.5 * (a + b)
        a, b = (m, b) if float(h.value(x_in + m * (x_out - x_in))) < 0 else (a, m)
    return x_in + a * (x_out - x_in)


def _chord(ctx: CheckContext, h: Any, x: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """The chord of the box through ``x`` along ``d``, its two ends pulled inside S_s."""
    lo, hi = ctx.box.lower - x, ctx.box.upper - x
    with np.errstate(divide="ignore", invalid="ignore"):
        s1, s2 = np.where(d != 0, lo / d, -np.inf), np.where(d != 0, hi / d, np.inf)
    s_lo, s_hi = float(np.max(np.minimum(s1, s2))), float(np.min(np.maximum(s1, s2)))
    if not (np.isfinite(s_lo) and np.isfinite(s_hi) and s_hi > s_lo):
        return None
    return _inside_end(h, x, x + s_lo * d), _inside_end(h, x, x + s_hi * d)


def _segments(ctx: CheckContext) -> st.SearchStrategy[Any]:
    """``(overrides, x_a, x_b, t)``: a segment inside S_s of one case, at one time.

    Three kinds: the segment between two states of S_s (scaled by ``r = 10^-6 .. 1``, mostly 1), the
    chord of the box through them, the chord through the first along one axis (a threshold in that
    coordinate is crossed wherever it lies); chord ends are pulled inside S_s.
    """

    @st.composite
    def segment(draw: Any) -> tuple[dict[str, float], FloatArray, FloatArray, float]:
        overrides, xa, _ = draw(
            case_states(ctx.scenario, where="interior", case_of=ctx.case, box=ctx.box, with_time=False)
        )
        case = ctx.case(overrides)
        end = float(max(case.spec.T, case.horizon))  # uniform times first, then 0, T and around T
        t = draw(st.one_of(st.floats(0.0, end), times(case.spec.T, case.horizon)))
        xb = draw(states_in(case.spec.safe, ctx.box, strict=True))
        assume(ctx.box.contains(xa) and ctx.box.contains(xb))  # moved inside S_s, but out of the box
        kind = draw(st.sampled_from(("pair", "chord", "axis")))
        if kind == "pair":
            return overrides, xa, xa + 10.0 ** draw(st.one_of(st.just(0.0), st.floats(-6.0, 0.0))) * (xb - xa), t
        d = np.asarray(xb - xa, dtype=np.float64)
        if kind == "axis":
            d = np.eye(ctx.box.n)[draw(st.integers(0, ctx.box.n - 1))]
        ends = _chord(ctx, case.spec.safe, xa, d)
        assume(ends is not None)
        assert ends is not None
        return overrides, ends[0], ends[1], t

    return segment()


def _dive(z_at: Callable[[float], FloatArray | None], iv: Interval, tol: float, rel_len: float) -> Interval | None:
    """Halve one interval, following the half with the larger change, down to ``MIN_WIDTH``.

    None when both halves change by at most ``tol`` or a midpoint is outside S_s.
    """
    a, b, za, zb = iv
    while (b - a) * rel_len >= MIN_WIDTH:
        m = 0.5 * (a + b)
        zm = z_at(m)
        if zm is None:
            return None
        da, db = _dist(za, zm), _dist(zm, zb)
        if max(da, db) <= tol:
            return None
        a, b, za, zb = (a, m, za, zm) if da >= db else (m, b, zm, zb)
    return a, b, za, zb


def _candidate(
    z_at: Callable[[float], FloatArray | None], iv: Interval, tol: float, parent: float | None
) -> tuple[float, Interval, float, FloatArray] | None:
    """The interval with its midpoint solution and its defect, or None if it cannot hold a jump.

    A jump ``J`` keeps the defect ``e = |z*(m) - (z*(a) + z*(b)) / 2|`` at about ``J / 2`` however far
    it is halved; smooth change loses it quadratically, a kink linearly. From a parent's defect
    ``e_p`` Richardson gives ``J ~ 8 / 3 (e - e_p / 4)`` (trusted once ``e_p < 4 tol``). Dropped: ends
    within ``tol``, ``e < tol / 4``, estimated jump ``< tol / 4``, or an unsolved midpoint.
    """
    a, b, za, zb = iv
    if _dist(za, zb) <= tol:
        return None
    m = 0.5 * (a + b)
    zm = z_at(m)
    if zm is None:
        return None
    e = _dist(zm, 0.5 * (za + zb))
    smooth = parent is not None and parent < 4.0 * tol and 8.0 / 3.0 * (e - 0.25 * parent) < 0.25 * tol
    if e <= 0.25 * tol or smooth:
        return None
    return e, iv, m, zm


def _bisect(
    z_at: Callable[[float], FloatArray | None], grid: list[Interval], tol: float, rel_len: float
) -> tuple[Interval | None, bool]:
    """An interval, ``MIN_WIDTH`` wide, on which ``z*`` still jumps by more than ``tol``.

    Best first: the largest defect is halved next. Returns ``(interval or None, decided)``;
    ``decided`` is False when :data:`MAX_SOLVES` ran out first.
    """
    heap: list[tuple[float, int, Interval, float, FloatArray]] = []
    solves = 0

    def push(iv: Interval, parent: float | None = None) -> None:
        nonlocal solves
        solves += 1
        c = _candidate(z_at, iv, tol, parent)
        if c is not None:
            heapq.heappush(heap, (-c[0], solves, c[1], c[2], c[3]))

    for iv in grid:
        push(iv)
    while heap:
        if solves >= MAX_SOLVES:
            return None, False
        neg_e, _, (a, b, za, zb), m, zm = heapq.heappop(heap)
        if b - a < DIVE_WIDTH:  # still a candidate this narrow: follow it alone, one solve a level
            found = _dive(z_at, (a, b, za, zb), tol, rel_len)
            if found is not None:
                return found, True
            continue
        push((a, m, za, zm), -neg_e)
        push((m, b, zm, zb), -neg_e)
    return None, True


def _eval(ctx: CheckContext, example: Any, jump_tol: float, seen: dict[str, list[float]]) -> Evaluation | None:
    """One segment: the grid, the best-first search, the two sides of a jump found.

    ``seen`` collects each grid interval's Lipschitz estimate (``"lip"``) and a 1 per undecided segment.
    """
    overrides, x0, xb, t = example
    method = ctx.method(overrides)
    h = method.spec.safe
    step = np.asarray(xb) - x0
    span = np.maximum(ctx.box.span, 1e-12)
    rel_len = float(np.max(np.abs(step) / span))
    if not rel_len > 0:
        return None

    def z_at(s: float) -> FloatArray | None:
        x = x0 + s * step
        if not float(h.value(x)) < 0:
            return None
        _, sol = ctx.solve(method, x, t)
        return sol.z.copy() if sol.found else None

    s_grid = np.linspace(0.0, 1.0, GRID + 1)
    zs = [z_at(float(s)) for s in s_grid]
    grid: list[Interval] = [
        (float(s_grid[i]), float(s_grid[i + 1]), za, zb)
        for i, (za, zb) in enumerate(itertools.pairwise(zs))
        if za is not None and zb is not None
    ]
    if not grid:
        return None
    dists = [_dist(iv[2], iv[3]) for iv in grid]
    seen["lip"].extend(d / (rel_len / GRID) for d in dists)
    D = max(dists)
    found, decided = _bisect(z_at, grid, jump_tol, rel_len) if jump_tol < D else (None, True)
    if not decided:
        seen["undecided"].append(1.0)
    jump = 0.0 if found is None else _dist(found[2], found[3])
    failed = jump > jump_tol
    details: dict[str, Any] = {
        "segment_start": np.asarray(x0).tolist(),
        "segment_end": (x0 + step).tolist(),
        "relative_length": rel_len,
        "largest_grid_change": D,
        "decided": decided,
        "lipschitz_estimate": D / (rel_len / GRID),
    }
    if found is not None and failed:
        a, b, za, zb = found
        xa, xb_ = x0 + a * step, x0 + b * step
        details.update(_sides(ctx, method, xa, xb_, t, za, zb))
        state = xb_
    else:
        state = x0
    ev = Evaluation(
        failed,
        "jump of z* across a vanishing step (relative)",
        jump,
        jump_tol,
        state=state,
        time=t,
        parameters=dict(overrides),
        details=details,
    )
    ev.signature = jump_signature(details) if failed and "z_left" in details else ""
    return ev


def jump_signature(d: dict[str, Any]) -> str:
    """The cause of a located jump, by the rows involved (see the module docstring)."""
    if d["rows_off_left"] != d["rows_off_right"]:
        return f"rows switched off: {sorted(set(d['rows_off_left']) ^ set(d['rows_off_right']))}"
    if d.get("rows_data_jump"):
        return f"QP data jump: rows {sorted(d['rows_data_jump'])}" + (" and cost q" if d.get("cost_jumps") else "")
    if d.get("cost_jumps"):
        return "QP data jump: cost q"
    return f"active set change: rows {sorted(set(d['tight_left']) ^ set(d['tight_right']))}"


def _sides(
    ctx: CheckContext, method: Method, xa: FloatArray, xb: FloatArray, t: float, za: FloatArray, zb: FloatArray
) -> dict[str, Any]:
    qa, _ = ctx.solve(method, xa, t)
    qb, _ = ctx.solve(method, xb, t)
    off_a = [qa.row_names[i] for i in np.flatnonzero(~np.isfinite(qa.b))]
    off_b = [qb.row_names[i] for i in np.flatnonzero(~np.isfinite(qb.b))]
    return {
        **_data_jumps(qa, qb),
        "x_left": xa.tolist(),
        "x_right": xb.tolist(),
        "z_left": za.tolist(),
        "z_right": zb.tolist(),
        "rows_off_left": off_a,
        "rows_off_right": off_b,
        "tight_left": tight_rows(qa, za),
        "tight_right": tight_rows(qb, zb),
        "h_s": float(method.spec.safe.value(xb)),
        "state_names": list(ctx.state_names),
    }


def _data_jumps(qa: QP, qb: QP, rtol: float = DATA_RTOL) -> dict[str, Any]:
    """The QP data that jump between the two sides (a continuous method's data change by ~1e-13 there).

    ``rows_data_jump``: rows on at both sides whose ``A`` row or ``b`` differ by more than ``rtol``
    (relative), with their ``b_left``/``b_right``; ``cost_jumps``: ``q`` does.
    """

    def differs(u: FloatArray, v: FloatArray) -> bool:
        return bool(np.max(np.abs(u - v), initial=0.0) > rtol * (1.0 + max(np.max(np.abs(u)), np.max(np.abs(v)))))

    on = np.isfinite(qa.b) & np.isfinite(qb.b)
    rows = [i for i in np.flatnonzero(on) if differs(qa.A[i], qb.A[i]) or differs(qa.b[i : i + 1], qb.b[i : i + 1])]
    return {
        "rows_data_jump": [qa.row_names[i] for i in rows],
        "b_left": [float(qa.b[i]) for i in rows],
        "b_right": [float(qb.b[i]) for i in rows],
        "cost_jumps": differs(qa.q, qb.q),
    }


def _cause(ev: Evaluation, names: tuple[str, ...]) -> str:
    d = ev.details
    vars_ = ", ".join(f"{n}: {a:.4g} -> {b:.4g}" for n, a, b in zip(names, d["z_left"], d["z_right"]) if a != b)
    if d["rows_off_left"] != d["rows_off_right"]:
        switched = sorted(set(d["rows_off_left"]) ^ set(d["rows_off_right"]))
        return (
            f"z* jumps ({vars_}) where the method switches row(s) {switched} off (b = +inf) at h_s = {d['h_s']:.6g}: "
            f"a switching rule (e.g. the safety-priority switch s_bar), outside QP (28) and Theorem 2"
        )
    if d.get("rows_data_jump") or d.get("cost_jumps"):
        rows = ", ".join(
            f"{r} (b: {bl:.6g} -> {br:.6g})" for r, bl, br in zip(d["rows_data_jump"], d["b_left"], d["b_right"])
        )
        what = " and ".join(p for p in (f"row(s) {rows}" if rows else "", "the cost q" if d["cost_jumps"] else "") if p)
        return (
            f"z* jumps ({vars_}) where the method's QP data jump: {what}, at {_where(ev)}: "
            f"the method's rows are discontinuous in x here (a threshold in its build), outside Theorem 2"
        )
    return (
        f"z* jumps ({vars_}) where the active set changes from {d['tight_left']} to {d['tight_right']}: "
        f"strict complementarity (Assumption 4) fails or the QP is degenerate there"
    )


@property_check(
    "solution_continuity",
    claim="x -> z*(x) is continuous on Int(S_s) (segments across S_s bisected on changes of z*; no jumps)",
    reference="Thm 2, Assumption 6",
)
def solution_continuity(ctx: CheckContext, jump_tol: float | None = None) -> Outcome:
    tol = jump_tol if jump_tol is not None else (1e-4 if ctx.exact_solver else 1e-2)
    seen: dict[str, list[float]] = {"lip": [], "undecided": []}
    memo: dict[Any, Evaluation | None] = {}  # shrinking meets the same segment under other choices

    def evaluate(example: Any) -> Evaluation | None:
        overrides, xa, xb, t = example
        key = (tuple(sorted(overrides.items())), np.asarray(xa).tobytes(), np.asarray(xb).tobytes(), float(t))
        if key not in memo:
            memo[key] = _eval(ctx, example, tol, seen)
        return memo[key]

    findings, stats = find_points(ctx, _segments(ctx), evaluate)
    finite = [v for v in seen["lip"] if np.isfinite(v)]
    stats["segments_undecided"] = len(seen["undecided"])
    stats["lipschitz_max"] = max(finite, default=float("nan"))
    stats["lipschitz_median"] = float(np.median(finite)) if finite else float("nan")
    stats["jump_tol"] = tol
    note = (
        f"local Lipschitz estimate (relative z per relative x): median {stats['lipschitz_median']:.3g}, "
        f"max {stats['lipschitz_max']:.3g}; {stats['segments_undecided']} segment(s) not bisected to the end "
        f"({MAX_SOLVES} solves each)"
    )
    if not findings:
        return Outcome("holds", note=note, statistics=stats)
    names = ctx.method().var_names
    for f in findings:
        f.cause = _cause(f.evaluation, names)
    return Outcome("fails", note=note, statistics=stats, findings=findings)


def _where(ev: Evaluation) -> str:
    """``v_f = 20, v_l = 0.1, D = 84.8`` (the state names the counterexample carries)."""
    names = ev.details.get("state_names") or [f"x[{i}]" for i in range(len(ev.details["x_right"]))]
    return ", ".join(f"{n} = {v:.6g}" for n, v in zip(names, ev.details["x_right"]))
