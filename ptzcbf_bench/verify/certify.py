"""Certified verdicts over state sets: branch and bound on boxes with rigorous interval arithmetic.

A pointwise claim (``control_sharing``, ``qp_feasible``) is judged on a whole declared box (and
``t`` in ``[0, T)`` where the QP depends on time). Each box is **proved** (an interval enclosure
shows the condition everywhere in it), **vacuous** (the condition cannot apply there), **refuted**
(it fails everywhere it applies, with a verified witness point) or split along its widest relative
dimension down to ``min_width``; while ``budget_s`` lasts, undecided boxes are split ``refine`` and,
at a face of the box, ``face_refine`` more times. What is left is **undecided**. Volumes are
fractions of the declared box (dimensions of zero width do not count).

Verdicts: ``proved`` (no undecided volume, budget not exhausted), ``fails`` (refuted boxes or
verified failing points, ``point_witnesses``, for a claim that fails on a set of measure zero),
``holds`` (nothing refuted, part undecided), ``not_applicable`` (not evaluable on intervals, or
nothing decided).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.verify.boxes import merge_boxes
from ptzcbf_bench.verify.evaluation import Evaluation, Outcome
from ptzcbf_bench.verify.intervals import Ambiguous

__all__ = [
    "DEFAULT_BUDGET_S",
    "DEFAULT_FACE_REFINE",
    "DEFAULT_MIN_WIDTH",
    "DEFAULT_REFINE",
    "CertifyResult",
    "Region",
    "branch_and_bound",
    "certified_outcome",
    "certify_region",
    "merge_boxes",
    "parse_box",
    "per_box",
    "region_of",
    "touches_face",
]

DEFAULT_MIN_WIDTH = 2.0**-8
"""Smallest relative width (fraction of the declared box's side) a box is split down to."""
DEFAULT_BUDGET_S = 60.0
"""Seconds of branch and bound per claim; boxes not reached are undecided."""
DEFAULT_REFINE = 4
"""Extra halvings of the boxes still undecided at ``min_width``, while the budget lasts."""
DEFAULT_FACE_REFINE = 2
"""Further halvings, after ``refine``, of the undecided boxes that touch a face of the declared box."""
MAX_BOXES_OUT = 4000
"""Refuted / undecided boxes written into a verdict (the counts are always complete)."""

PROVED, VACUOUS, REFUTED, SPLIT = "proved", "vacuous", "refuted", "split"


@dataclass(frozen=True)
class Region:
    """The declared box: ``lower <= x <= upper`` over ``names``; ``splittable`` per dimension."""

    names: tuple[str, ...]
    lower: FloatArray
    upper: FloatArray
    splittable: tuple[bool, ...]

    @property
    def span(self) -> FloatArray:
        return self.upper - self.lower

    def relative_widths(self, lo: FloatArray, hi: FloatArray) -> FloatArray:
        """``(hi - lo) / span`` (K, n); 0 where the declared box has no width."""
        span = self.span
        safe = np.where(span > 0, span, 1.0)
        return np.where(span > 0, (hi - lo) / safe, 0.0)

    def volume(self, lo: FloatArray, hi: FloatArray) -> FloatArray:
        """Volume of each box (K,) as a fraction of the declared box."""
        rel = self.relative_widths(lo, hi)
        return np.prod(np.where(self.span > 0, rel, 1.0), axis=-1)

    def to_dict(self) -> dict[str, Any]:
        return {
            "names": list(self.names),
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "splittable": list(self.splittable),
        }


def parse_box(items: Sequence[str] | Mapping[str, Any] | None) -> dict[str, tuple[float, float]]:
    """``["v_f=0:40", ...]`` (the CLI's ``--box``) or ``{"v_f": (0, 40)}`` -> ``{name: (lo, hi)}``."""
    out: dict[str, tuple[float, float]] = {}
    if not items:
        return out
    pairs = items.items() if isinstance(items, Mapping) else [_split_item(s) for s in items]
    for name, value in pairs:
        try:
            lo, hi = (float(v) for v in value)
        except (TypeError, ValueError):
            raise InvalidArgument("box", f"{name}={value}", "expected NAME=LO:HI with two numbers") from None
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
            raise InvalidArgument("box", f"{name}={lo}:{hi}", "expected finite LO <= HI")
        out[str(name)] = (lo, hi)
    return out


def _split_item(item: str) -> tuple[str, tuple[str, str]]:
    name, sep, rng = str(item).partition("=")
    lo, sep2, hi = rng.partition(":")
    if not (sep and sep2 and name.strip()):
        raise InvalidArgument("box", item, "expected NAME=LO:HI (e.g. v_f=0:40)")
    return name.strip(), (lo, hi)


def region_of(
    names: Sequence[str],
    lower: FloatArray,
    upper: FloatArray,
    overrides: Mapping[str, tuple[float, float]] | None = None,
    *,
    time_span: tuple[float, float] | None = None,
    time_splittable: bool = True,
) -> Region:
    """The declared region: the state box with ``overrides`` applied, plus ``t`` if ``time_span``.

    Raises
    ------
    InvalidArgument
        For an override name that is not a state (or ``t`` when the claim has a time).
    """
    all_names = [*names, *(["t"] if time_span is not None else [])]
    lo = [*np.asarray(lower, dtype=np.float64).tolist(), *([time_span[0]] if time_span else [])]
    hi = [*np.asarray(upper, dtype=np.float64).tolist(), *([time_span[1]] if time_span else [])]
    for name, (a, b) in (overrides or {}).items():
        if name not in all_names:
            raise InvalidArgument("box", name, f"not a coordinate of this claim; known: {all_names}")
        i = all_names.index(name)
        lo[i], hi[i] = a, b
    L, H = np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)
    split = [bool(H[i] > L[i]) for i in range(len(all_names))]
    if time_span is not None and not time_splittable:
        split[-1] = False
    return Region(tuple(all_names), L, H, tuple(split))


def per_box(fn: Callable[[FloatArray, FloatArray], list[Any]], lo: FloatArray, hi: FloatArray) -> list[Any]:
    """``fn(lo, hi)`` (one result per box), halving the batch around boxes that raise.

    A box whose evaluation raises gets the exception as its result (the caller decides:
    :class:`~ptzcbf_bench.verify.intervals.Ambiguous` means split, others undecided).
    """
    try:
        res = fn(lo, hi)
        if len(res) != lo.shape[0]:
            raise ValueError(f"decider returned {len(res)} results for {lo.shape[0]} boxes")
        return res
    # a user's function may raise anything on an interval box: it is that box's result, never a crash
    except Exception as exc:  # noqa: BLE001
        if lo.shape[0] == 1:
            return [exc]
        k = lo.shape[0] // 2
        return per_box(fn, lo[:k], hi[:k]) + per_box(fn, lo[k:], hi[k:])


Decide = Callable[[FloatArray, FloatArray, list[Any]], tuple[list[str], list[Any], list[Any]]]
"""``(lo (B, n), hi (B, n), hints) -> (status per box, witness per box, hint per box for its children)``.

A witness is a dict: for a refuted box, its verified point; for a split box, a verified
failing *point* inside it (a zero-volume refutation, e.g. on ``h_s = 0``). A string for a
split box names an evaluation error (counted in ``evaluation_errors``).
"""


@dataclass
class CertifyResult:
    """What branch and bound decided, with volumes as fractions of the declared region."""

    region: Region
    min_width: float
    budget_s: float
    volume: dict[str, float] = field(default_factory=lambda: {PROVED: 0.0, VACUOUS: 0.0, REFUTED: 0.0})
    counts: dict[str, int] = field(default_factory=lambda: {PROVED: 0, VACUOUS: 0, REFUTED: 0, "undecided": 0})
    boxes: int = 0
    refuted_lo: list[FloatArray] = field(default_factory=list)
    refuted_hi: list[FloatArray] = field(default_factory=list)
    witnesses: list[dict[str, Any]] = field(default_factory=list)
    undecided_lo: list[FloatArray] = field(default_factory=list)
    undecided_hi: list[FloatArray] = field(default_factory=list)
    point_witnesses: list[dict[str, Any]] = field(default_factory=list)
    budget_exhausted: bool = False
    finest_width: float = 0.0
    face_width: float = 0.0
    refine_stopped: bool = False
    elapsed_s: float = 0.0
    errors: dict[str, int] = field(default_factory=dict)

    @property
    def undecided_volume(self) -> float:
        return max(0.0, 1.0 - sum(self.volume.values()))

    @property
    def decided_volume(self) -> float:
        return min(1.0, sum(self.volume.values()))

    @property
    def refuted(self) -> bool:
        return bool(self.counts[REFUTED] or self.point_witnesses)

    def boxes_of(self, kind: str) -> tuple[FloatArray, FloatArray]:
        """``(lower, upper)`` arrays (K, n) of the ``"refuted"`` or ``"undecided"`` boxes."""
        lo, hi = (self.refuted_lo, self.refuted_hi) if kind == REFUTED else (self.undecided_lo, self.undecided_hi)
        n = len(self.region.names)
        return (np.vstack(lo) if lo else np.zeros((0, n))), (np.vstack(hi) if hi else np.zeros((0, n)))

    def to_dict(self, max_boxes: int = MAX_BOXES_OUT) -> dict[str, Any]:
        """The ``statistics.certify`` block of a verdict."""
        rlo, rhi = merge_boxes(*self.boxes_of(REFUTED))
        ulo, uhi = merge_boxes(*self.boxes_of("undecided"))
        return {
            "mode": "certify",
            "region": self.region.to_dict(),
            "min_width": self.min_width,
            "finest_width": self.finest_width,
            "face_finest_width": self.face_width,
            "refine_stopped": self.refine_stopped,
            "budget_s": self.budget_s,
            "elapsed_s": self.elapsed_s,
            "budget_exhausted": self.budget_exhausted,
            "boxes": self.boxes,
            "counts": dict(self.counts),
            "proved_fraction": self.volume[PROVED] + self.volume[VACUOUS],
            "vacuous_fraction": self.volume[VACUOUS],
            "refuted_fraction": self.volume[REFUTED],
            "decided_fraction": self.decided_volume,
            "undecided_fraction": self.undecided_volume,
            "complete": self.undecided_volume == 0.0 and not self.budget_exhausted,
            "refuted_boxes": [[a.tolist(), b.tolist()] for a, b in zip(rlo[:max_boxes], rhi[:max_boxes])],
            "undecided_boxes": [[a.tolist(), b.tolist()] for a, b in zip(ulo[:max_boxes], uhi[:max_boxes])],
            "boxes_truncated": bool(len(rlo) > max_boxes or len(ulo) > max_boxes),
            "witnesses": self.witnesses[:20],
            "point_witnesses": self.point_witnesses[:20],
            "evaluation_errors": dict(self.errors),
            "arithmetic": _arithmetic(),
        }


def _arithmetic() -> str:
    import flint

    return f"python-flint {flint.__version__} arb balls, {flint.ctx.prec}-bit working precision"


def _split(region: Region, lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Both halves of each box (2K, n) along its widest relative splittable dimension."""
    rel = np.where(np.asarray(region.splittable), region.relative_widths(lo, hi), -1.0)
    j = np.argmax(rel, axis=1)
    k = np.arange(lo.shape[0])
    mid = 0.5 * (lo[k, j] + hi[k, j])
    lo2, hi1 = lo.copy(), hi.copy()
    hi1[k, j] = mid
    lo2[k, j] = mid
    return np.vstack([lo, lo2]), np.vstack([hi1, hi])


def branch_and_bound(
    region: Region,
    decide: Decide,
    *,
    min_width: float = DEFAULT_MIN_WIDTH,
    budget_s: float = DEFAULT_BUDGET_S,
    batch: int = 256,
    refine: int = DEFAULT_REFINE,
    face_refine: int = DEFAULT_FACE_REFINE,
) -> CertifyResult:
    """Decide the region box by box, breadth first (see the module docstring).

    The result's ``min_width`` stays the one asked for; ``finest_width`` is the smallest width the
    ``refine`` levels reached, ``face_width`` the one the ``face_refine`` levels reached at the faces.
    """
    if not (min_width > 0 and math.isfinite(budget_s) and budget_s >= 0):
        raise InvalidArgument("min_width / budget_s", (min_width, budget_s), "expected min_width > 0, budget_s >= 0")
    for name, k in (("refine", refine), ("face_refine", face_refine)):
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise InvalidArgument(name, k, "expected a number of extra halvings >= 0")
    t0 = time.perf_counter()
    res = CertifyResult(region, float(min_width), float(budget_s))
    res.finest_width = float(min_width)
    deadline = t0 + budget_s
    lo_q, hi_q = region.lower[None, :].copy(), region.upper[None, :].copy()
    ulo, uhi, left = _bisect(res, decide, lo_q, hi_q, [None], min_width, deadline, batch)
    for level in range(1, refine + 1):
        if left or not len(ulo) or time.perf_counter() >= deadline:
            break
        width = min_width * 0.5**level
        rlo, rhi, rleft = _bisect(res, decide, ulo, uhi, [None] * len(ulo), width, deadline, batch)
        if rleft:  # the budget ran out inside this level: keep the level before it (all of it decided as far)
            res.refine_stopped = True
            rlo, rhi = np.vstack([rlo, rleft[0]]), np.vstack([rhi, rleft[1]])
        ulo, uhi = rlo, rhi
        res.finest_width = width
    res.face_width = res.finest_width
    if not (left or res.refine_stopped):
        ulo, uhi = _refine_faces(res, decide, ulo, uhi, face_refine, deadline, batch)
    if left:
        res.budget_exhausted = True
        ulo, uhi = np.vstack([ulo, left[0]]), np.vstack([uhi, left[1]])
    res.counts["undecided"] += int(ulo.shape[0])
    res.undecided_lo.extend(ulo)
    res.undecided_hi.extend(uhi)
    res.elapsed_s = time.perf_counter() - t0
    return res


def touches_face(region: Region, lo: FloatArray, hi: FloatArray) -> np.ndarray:
    """Which boxes (K, n) reach a face of the declared box along a splittable coordinate (K,)."""
    split = np.asarray(region.splittable)
    at = (lo <= region.lower) | (hi >= region.upper)
    return np.asarray(np.any(at & split, axis=1))


def _refine_faces(
    res: CertifyResult, decide: Decide, ulo: FloatArray, uhi: FloatArray, levels: int, deadline: float, batch: int
) -> tuple[FloatArray, FloatArray]:
    """The undecided boxes after splitting those that touch a face of the region ``levels`` more times.

    Where the claim's edge meets a face at an angle, the decided side between them is a sliver
    thinner than the finest box. Level ``k`` splits the undecided boxes at a face to
    ``finest_width / 2**k``; a level the budget cuts short keeps what it decided.
    """
    done_lo, done_hi = [ulo[:0]], [uhi[:0]]
    for level in range(1, levels + 1):
        face = touches_face(res.region, ulo, uhi)
        if not face.any() or time.perf_counter() >= deadline:
            break
        done_lo.append(ulo[~face])
        done_hi.append(uhi[~face])
        width = res.finest_width * 0.5**level
        hints: list[Any] = [None] * int(face.sum())
        ulo, uhi, left = _bisect(res, decide, ulo[face], uhi[face], hints, width, deadline, batch)
        if left:
            res.refine_stopped = True
            ulo, uhi = np.vstack([ulo, left[0]]), np.vstack([uhi, left[1]])
            break
        res.face_width = width
    return np.vstack([*done_lo, ulo]), np.vstack([*done_hi, uhi])


def _bisect(
    res: CertifyResult,
    decide: Decide,
    lo_q: FloatArray,
    hi_q: FloatArray,
    hints: list[Any],
    min_width: float,
    deadline: float,
    batch: int,
) -> tuple[FloatArray, FloatArray, tuple[FloatArray, FloatArray] | tuple[()]]:
    """Decide the queued boxes down to ``min_width``; ``(undecided lo, hi, what the deadline left)``."""
    region = res.region
    n = len(region.names)
    splittable = np.asarray(region.splittable)
    und_lo, und_hi = [np.zeros((0, n))], [np.zeros((0, n))]
    while lo_q.shape[0] and time.perf_counter() < deadline:
        lo, hi, hint = lo_q[:batch], hi_q[:batch], hints[:batch]
        lo_q, hi_q, hints = lo_q[batch:], hi_q[batch:], hints[batch:]
        status, wit, child_hint = decide(lo, hi, hint)
        st = np.asarray(status)
        _tally(res, lo, hi, st, wit)
        todo = np.flatnonzero(st == SPLIT)
        rel = region.relative_widths(lo[todo], hi[todo])
        small = ~np.any((rel > min_width) & splittable, axis=1) if todo.size else np.zeros(0, bool)
        und_lo.append(lo[todo[small]])
        und_hi.append(hi[todo[small]])
        go = todo[~small]
        if go.size:
            clo, chi = _split(region, lo[go], hi[go])
            lo_q, hi_q = np.vstack([lo_q, clo]), np.vstack([hi_q, chi])
            hints = hints + [child_hint[i] for i in go] * 2
    left: tuple[FloatArray, FloatArray] | tuple[()] = (lo_q, hi_q) if lo_q.shape[0] else ()
    return np.vstack(und_lo), np.vstack(und_hi), left


def _tally(res: CertifyResult, lo: FloatArray, hi: FloatArray, st: np.ndarray, wit: list[Any]) -> None:
    """Count one batch's decided boxes and keep its refuted boxes and witnesses."""
    res.boxes += lo.shape[0]
    vol = res.region.volume(lo, hi)
    for kind in (PROVED, VACUOUS, REFUTED):
        sel = st == kind
        res.volume[kind] += float(vol[sel].sum())
        res.counts[kind] += int(sel.sum())
    for i in np.flatnonzero(st == REFUTED):
        res.refuted_lo.append(lo[i])
        res.refuted_hi.append(hi[i])
        if wit[i] is not None:
            res.witnesses.append(wit[i])
    for i in np.flatnonzero(st == SPLIT):
        if isinstance(wit[i], str):
            res.errors[wit[i]] = res.errors.get(wit[i], 0) + 1
        elif isinstance(wit[i], dict):
            res.point_witnesses.append(wit[i])


def certify_region(
    region: Region,
    evaluate: Callable[[FloatArray, FloatArray], list[Any]],
    decide: Decide,
    what: str,
    min_width: float | None = None,
    budget_s: float | None = None,
) -> CertifyResult | Outcome:
    """:func:`branch_and_bound` with the default ``min_width`` / ``budget_s`` for ``None``.

    Returns ``not_applicable`` instead when ``evaluate`` fails on intervals at the region's centre
    point; ``what`` names the functions evaluated in its message.
    """
    c = (0.5 * (region.lower + region.upper))[None, :]
    try:
        evaluate(c, c)
    except Ambiguous:
        pass
    except Exception as exc:  # noqa: BLE001 - a user's function: any failure is the reason
        return Outcome("not_applicable", message=f"{what} not evaluable on intervals: {type(exc).__name__}: {exc}")
    return branch_and_bound(
        region,
        decide,
        min_width=DEFAULT_MIN_WIDTH if min_width is None else float(min_width),
        budget_s=DEFAULT_BUDGET_S if budget_s is None else float(budget_s),
    )


def certified_outcome(
    res: CertifyResult, *, quantity: str, n_state: int, cause: Callable[[dict[str, Any]], str], what: str
) -> Outcome:
    """``proved`` / ``fails`` / ``not_applicable`` from a :class:`CertifyResult` (module docstring)."""
    info = res.to_dict()
    stats: dict[str, Any] = {
        "certify": info,
        "examples": res.boxes,
        "failures": res.counts[REFUTED] + len(res.point_witnesses),
        "fraction_failed": res.volume[REFUTED],
        "worst_margin": None,
    }
    where = (
        f"{info['decided_fraction']:.4%} of the region decided in {res.boxes} boxes, {res.elapsed_s:.1f} s "
        f"(proved {info['proved_fraction']:.4%}, of it vacuous {info['vacuous_fraction']:.4%}; "
        f"refuted {info['refuted_fraction']:.4%}; undecided {info['undecided_fraction']:.3g}"
        + ("; budget exhausted" if res.budget_exhausted else "")
        + ")"
    )
    if res.refuted:
        w = max(res.witnesses + res.point_witnesses, key=lambda d: d.get("value", -math.inf))
        state = np.asarray(w["state"][:n_state], dtype=np.float64)
        t = w["state"][n_state] if len(w["state"]) > n_state else None
        ev = Evaluation(True, quantity, float(w["value"]), 0.0, state=state, time=t, details=dict(w))
        note = f"certified: {res.counts[REFUTED]} refuted boxes, {len(res.point_witnesses)} refuted points; {where}"
        return Outcome("fails", counterexample=ev, cause=cause(w), note=note, statistics=stats)
    if info["complete"] and res.volume[VACUOUS] >= 1.0:  # nothing in the region meets the claim's premise
        rg = res.region
        region = ", ".join(f"{n} in [{a:g}, {b:g}]" for n, a, b in zip(rg.names, rg.lower, rg.upper, strict=True))
        message = (
            f"nothing to prove: the region ({region}) never meets the claim's premise (vacuous everywhere; "
            f"for Assumption 2, h_s = 0); give --box ranges that cross it: {where}"
        )
        return Outcome("not_applicable", message=message, statistics=stats)
    if info["complete"]:
        return Outcome("proved", note=f"{what} proved everywhere in the region: {where}", statistics=stats)
    if res.volume[PROVED] + res.volume[VACUOUS] > 0:
        note = f"not proved: {what} proved on part of the region only, nothing refuted: {where}"
        return Outcome("holds", note=note, statistics=stats)
    return Outcome("not_applicable", message=f"certify decided nothing: {where}", statistics=stats)
