"""Certify Assumption 2 (``control_sharing``) on a box: ``min_{u in U} dh_s/dt < 0`` wherever ``h_s = 0``.

For a box input set the best rate has a closed form,

    r(x) = L_f h_s(x) + sum_i min((L_g h_s)_i(x) lower_i, (L_g h_s)_i(x) upper_i),

evaluated on boxes with intervals from the model's own :func:`~ptzcbf_bench.model.spec.lie_derivatives`.
A box is vacuous where ``h_s`` excludes 0, proved where ``r < 0``, refuted where ``r >= 0`` and a
verified boundary point of it is found (:func:`boundary_witness`), split otherwise.

A claim that fails only on a set of measure zero (``L_g h_s = 0`` where ``L_f h_s = 0``: a car at
rest on the boundary) leaves no box refuted, so :func:`degenerate_points` then looks for verified
failing *points* in the undecided boxes: the certified verdict decides the same strict claim as the
sampled check.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.spec import SetFunction, Spec, lie_derivatives
from ptzcbf_bench.model.system import ControlAffineSystem
from ptzcbf_bench.verify.boxes import box_vertices
from ptzcbf_bench.verify.certify import (
    PROVED,
    REFUTED,
    SPLIT,
    VACUOUS,
    Decide,
    certified_outcome,
    certify_region,
    parse_box,
    per_box,
    region_of,
)
from ptzcbf_bench.verify.certify_arrays import IntervalArray, box_array, interval_mode, point_array
from ptzcbf_bench.verify.evaluation import Outcome
from ptzcbf_bench.verify.intervals import Ambiguous, Iv, precision, to_arb

__all__ = ["WITNESS_PREC", "boundary_witness", "degenerate_points", "exact_string", "sharing_decider"]

WITNESS_PREC = 212
"""Bits of the witness evaluations (products of doubles are exact there)."""
BISECTIONS = 40
MAX_VERTICES = 64
"""Vertices of a box the boundary-point search tries (boxes of up to 6 splittable coordinates)."""
MAX_POINT_BOXES = 256
"""Undecided boxes the point search (:func:`degenerate_points`) tries, at most."""


def exact_string(v: Any) -> str:
    """An exact ``m*2^e`` (or the ball) of an ``arb``/``Iv`` value."""
    a = to_arb(v)
    if a.is_exact():
        man, exp = a.mid().man_exp()
        return f"{int(man)}*2^{int(exp)}"
    return a.str(radius=True)


def _rates(system: ControlAffineSystem, spec: Spec, X: IntervalArray) -> list[tuple[Any, Any]]:
    """``(h_s, r)`` balls per row of ``X`` (B, n)."""
    with interval_mode():
        h, lf, lg = lie_derivatives(system, spec.safe, X)
    B = X.shape[0]
    h, lf, lg = np.asarray(h, dtype=object), np.asarray(lf, dtype=object), np.asarray(lg, dtype=object)
    if h.shape != (B,) or lf.shape != (B,) or lg.shape != (B, system.m):
        raise ValueError(f"Lie derivatives on intervals have shapes {h.shape}, {lf.shape}, {lg.shape}")
    U = spec.inputs
    assert U.lower is not None and U.upper is not None
    lows, ups = [to_arb(float(v)) for v in U.lower], [to_arb(float(v)) for v in U.upper]
    out = []
    for i in range(B):
        r = to_arb(lf[i])
        for j in range(system.m):
            g = to_arb(lg[i, j])
            r = r + (g * lows[j]).min(g * ups[j])
        out.append((to_arb(h[i]), r))
    return out


def _rates_on_boxes(system: ControlAffineSystem, spec: Spec) -> Callable[[FloatArray, FloatArray], list[Any]]:
    """``(lo, hi) -> (h_s, r)`` balls on the boxes ``lo <= x <= hi`` (B, n)."""

    def evaluate(lo: FloatArray, hi: FloatArray) -> list[Any]:
        return _rates(system, spec, box_array(lo, hi))

    return evaluate


def _h_points(fn: SetFunction, X: IntervalArray) -> list[Any]:
    with interval_mode():
        h = fn.value(X)
    return [to_arb(v) for v in np.asarray(h, dtype=object).reshape(-1)]


def _newton_zero(fn: SetFunction, c: FloatArray, lo: FloatArray, hi: FloatArray) -> list[Any] | None:
    """A point of the box with ``h == 0`` exactly (a Newton step along one coordinate), or None."""
    with precision(WITNESS_PREC):
        x = point_array(c[None, :])
        with interval_mode():
            h0 = np.asarray(fn.value(x), dtype=object).reshape(-1)[0]
            g0 = np.asarray(fn.grad(x), dtype=object).reshape(-1)
        h0 = to_arb(h0)
        order = np.argsort([-abs(float(to_arb(g).mid())) * (hi[j] - lo[j]) for j, g in enumerate(g0)])
        for j in order:
            g = to_arb(g0[j])
            if not (g > 0 or g < 0):
                continue
            xj = (to_arb(float(c[j])) - h0 / g).mid()
            if not (xj >= float(lo[j]) and xj <= float(hi[j])):
                continue
            pt = [to_arb(float(v)) for v in c]
            pt[j] = xj
            if _h_points(fn, point_array(np.array([pt], dtype=object)))[0].is_zero():
                return pt
    return None


def _ivt_segment(
    fn: SetFunction, c: FloatArray, lo: FloatArray, hi: FloatArray
) -> tuple[FloatArray, FloatArray] | None:
    """A short segment of the box on whose ends ``h`` has certain opposite signs, or None.

    Tried: through the centre along each coordinate, the diagonal, then from the centre to each
    vertex (up to ``MAX_VERTICES``; where ``{h = 0}`` only cuts a corner, the lines through the centre miss it).
    """
    lines = [(np.where(np.arange(c.size) == j, lo, c), np.where(np.arange(c.size) == j, hi, c)) for j in range(c.size)]
    lines.append((lo.copy(), hi.copy()))
    for a, b in lines:
        seg = _sign_change(fn, a, b)
        if seg is not None:
            return seg
    verts = box_vertices(lo, hi, MAX_VERTICES)
    if not len(verts):
        return None
    (hc,) = _h_points(fn, point_array(c[None, :]))
    for v, hv in zip(verts, _h_points(fn, point_array(verts))):
        if hv.is_zero():
            return v, v
        if (hv < 0 and hc > 0) or (hv > 0 and hc < 0):
            return _sign_change(fn, c, v)
    return None


def _sign_change(fn: SetFunction, a: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """``[a, b]`` narrowed by bisection, if ``h`` has certain opposite signs on its ends, else None."""
    ha, hb = _h_points(fn, point_array(np.vstack([a, b])))
    if not ((ha < 0 and hb > 0) or (ha > 0 and hb < 0)):
        return None
    neg_at_a = bool(ha < 0)
    for _ in range(BISECTIONS):
        m = 0.5 * (a + b)
        if np.array_equal(m, a) or np.array_equal(m, b):
            break
        (hm,) = _h_points(fn, point_array(m[None, :]))
        if hm.is_zero():
            return m, m
        if (hm < 0) == neg_at_a and (hm < 0 or hm > 0):
            a = m
        elif hm < 0 or hm > 0:
            b = m
        else:
            break
    return a, b


def boundary_witness(fn: SetFunction, lo: FloatArray, hi: FloatArray) -> tuple[dict[str, Any], IntervalArray] | None:
    """A verified point of ``{h = 0}`` in the box, and the point as a (1, n) interval array.

    Exact (``"exact"``: ``h == 0`` there in ball arithmetic) or by a sign change of ``h``
    on a segment of the box (``"segment"``; the point is the segment's midpoint).
    """
    c = 0.5 * (lo + hi)
    pt = _newton_zero(fn, c, lo, hi)
    if pt is not None:
        w = {"state": [float(v) for v in pt], "exact": [exact_string(v) for v in pt], "on_boundary": "exact zero"}
        return w, point_array(np.array([pt], dtype=object))
    seg = _ivt_segment(fn, c, lo, hi)
    if seg is None:
        return None
    a, b = seg
    mid = 0.5 * (a + b)
    w = {
        "state": mid.tolist(),
        "segment": [a.tolist(), b.tolist()],
        "on_boundary": "h_s changes sign on the segment (a zero within it, intermediate value theorem)",
    }
    return w, point_array(mid[None, :])


def _witness(system: ControlAffineSystem, spec: Spec, lo: FloatArray, hi: FloatArray, r_box: Any) -> Any:
    found = boundary_witness(spec.safe, lo, hi)
    if found is None:
        return None
    w, x = found
    with precision(WITNESS_PREC):
        ((h, r),) = _rates(system, spec, x)
    w.update(
        value=float(r.mid()),
        rate_at_witness=list(Iv(r).bounds()),
        h_s_at_witness=list(Iv(h).bounds()),
        rate_on_box=list(Iv(r_box).bounds()),
        best_u=_best_u(system, spec, w["state"]),
        box=[lo.tolist(), hi.tolist()],
    )
    return w


def _best_u(system: ControlAffineSystem, spec: Spec, state: Any) -> list[float]:
    """The closed-form best input of a box ``U`` at ``state`` (the midpoint where ``L_g h_s = 0``)."""
    _, _, lg = lie_derivatives(system, spec.safe, np.asarray(state, dtype=np.float64))
    lg = np.asarray(lg, dtype=np.float64).reshape(-1)
    U = spec.inputs
    assert U.lower is not None and U.upper is not None
    return np.where(lg > 0, U.lower, np.where(lg < 0, U.upper, 0.5 * (U.lower + U.upper))).tolist()


def _failing_point(
    system: ControlAffineSystem, spec: Spec, head: dict[str, Any], X: IntervalArray, lo: FloatArray, hi: FloatArray
) -> dict[str, Any] | None:
    """The witness ``head`` (``kind``, ``state``, ...) completed, if ``r >= 0`` certainly holds on ``X`` (1, n)."""
    with precision(WITNESS_PREC):
        ((h, r),) = _rates(system, spec, X)
        with interval_mode():
            _, _, lg_b = lie_derivatives(system, spec.safe, X)
        lg_zero = all(to_arb(v).is_zero() for v in np.asarray(lg_b, dtype=object).reshape(-1))
    if not r >= 0:
        return None
    return {
        **head,
        "value": float(r.mid()),
        "rate_at_witness": list(Iv(r).bounds()),
        "h_s_at_witness": list(Iv(h).bounds()),
        "best_u": _best_u(system, spec, head["state"]),
        "box": [lo.tolist(), hi.tolist()],
        "degenerate": bool(lg_zero),
        "equality": bool(r.is_zero()),
    }


def degenerate_points(
    system: ControlAffineSystem, spec: Spec, lo: FloatArray, hi: FloatArray, most: int = MAX_POINT_BOXES
) -> list[dict[str, Any]]:
    """Verified boundary points with ``min_u dh_s/dt >= 0`` in the boxes ``[lo, hi]`` (K, n), at most one per box.

    Candidates per box: its centre with every coordinate whose range holds 0 set to 0, then the
    centre itself, each moved onto ``h_s = 0`` exactly by a Newton step (else a segment with a
    certain sign change of ``h_s``, :func:`_segment_point`). Each witness has ``kind = "point"``,
    ``degenerate`` (``L_g h_s = 0`` exactly there) and ``equality`` (``r = 0`` exactly).
    """
    out: list[dict[str, Any]] = []
    seen: set[bytes] = set()
    for a, b in zip(np.asarray(lo)[:most], np.asarray(hi)[:most]):
        c = 0.5 * (a + b)
        snapped = np.where((a <= 0.0) & (b >= 0.0), 0.0, c)
        for cand in (snapped, c) if not np.array_equal(snapped, c) else (c,):
            pt = _newton_zero(spec.safe, cand, a, b)
            if pt is None:
                w = _segment_point(system, spec, cand, a, b)
                if w is not None:
                    out.append(w)
                    break
                continue
            key = np.array([float(v) for v in pt]).tobytes()
            if key in seen:
                break
            seen.add(key)
            state, exact = [float(v) for v in pt], [exact_string(v) for v in pt]
            head = {"kind": "point", "state": state, "exact": exact, "on_boundary": "exact zero"}
            w = _failing_point(system, spec, head, point_array(np.array([pt], dtype=object)), a, b)
            if w is not None:
                out.append(w)
                break
    return out


def _segment_point(
    system: ControlAffineSystem, spec: Spec, c: FloatArray, lo: FloatArray, hi: FloatArray
) -> dict[str, Any] | None:
    """A segment through ``c`` along one coordinate on which ``h_s`` changes sign and ``r >= 0`` everywhere.

    Where ``{h_s = 0}`` holds no point with double coordinates (``theta^2 = 0.45^2``), no exact zero
    exists to check; a segment with certain opposite signs of ``h_s`` at its ends holds a zero (the
    intermediate value theorem), and ``r >= 0`` on the segment's interval box covers it.
    """
    for j in range(c.size):
        if not hi[j] > lo[j]:
            continue
        a_pt, b_pt = c.copy(), c.copy()
        a_pt[j], b_pt[j] = lo[j], hi[j]
        seg = _sign_change(spec.safe, a_pt, b_pt)
        if seg is None:
            continue
        s_lo, s_hi = np.minimum(*seg), np.maximum(*seg)
        head = {
            "kind": "point",
            "state": (0.5 * (s_lo + s_hi)).tolist(),
            "exact": [f"[{x:.17g}, {y:.17g}]" for x, y in zip(s_lo, s_hi)],
            "segment": [s_lo.tolist(), s_hi.tolist()],
            "on_boundary": "h_s changes sign on the segment (a zero within it, intermediate value theorem); "
            "the bound on dh_s/dt holds on the whole segment",
        }
        w = _failing_point(system, spec, head, box_array(s_lo[None, :], s_hi[None, :]), lo, hi)
        if w is not None:
            return w
    return None


def sharing_decider(system: ControlAffineSystem, spec: Spec) -> Decide:
    """The box decider of Assumption 2 for ``system`` and ``spec`` (a box ``U``)."""
    evaluate = _rates_on_boxes(system, spec)

    def one(res: Any, lo: FloatArray, hi: FloatArray) -> tuple[str, Any]:
        if isinstance(res, BaseException):
            return SPLIT, (None if isinstance(res, Ambiguous) else type(res).__name__)
        h, r = res
        if h < 0 or h > 0:
            return VACUOUS, None
        if r < 0:
            return PROVED, None
        if r >= 0:
            w = _witness(system, spec, lo, hi, r)
            return (REFUTED if w is not None else SPLIT), w
        return SPLIT, None

    def decide(lo: FloatArray, hi: FloatArray, hints: list[Any]) -> tuple[list[str], list[Any], list[Any]]:
        got = [one(res, lo[i], hi[i]) for i, res in enumerate(per_box(evaluate, lo, hi))]
        return [g[0] for g in got], [g[1] for g in got], [None] * len(got)

    return decide


def certify_control_sharing(
    ctx: Any, box: Any = None, min_width: float | None = None, budget_s: float | None = None
) -> Any:
    """Assumption 2 certified on the declared box of ``ctx`` (a :class:`~ptzcbf_bench.verify.core.CheckContext`)."""
    case = ctx.case()
    system, spec = case.system, case.spec
    if spec.inputs.lower is None or spec.inputs.upper is None:
        return Outcome("not_applicable", message="certify needs a box input set U (the closed-form best input)")
    region = region_of(system.state_names, ctx.box.lower, ctx.box.upper, parse_box(box))
    res = certify_region(
        region, _rates_on_boxes(system, spec), sharing_decider(system, spec), "system/spec", min_width, budget_s
    )
    if isinstance(res, Outcome):
        return res
    if not res.refuted and res.undecided_lo:  # a failure of measure zero leaves undecided boxes only
        res.point_witnesses.extend(
            degenerate_points(system, spec, np.vstack(res.undecided_lo), np.vstack(res.undecided_hi))
        )

    def cause(w: dict[str, Any]) -> str:
        if w.get("kind") == "point":
            why = "L_g h_s = 0 exactly there (no input acts on h_s)" if w["degenerate"] else "the best input"
            eq = (
                "dh_s/dt = 0 exactly: the strict inequality < 0 fails, the non-strict <= 0 holds"
                if w["equality"]
                else f"dh_s/dt in {w['rate_at_witness']} (>= 0)"
            )
            boxes = "; no box is refuted" if not res.counts["refuted"] else ""
            where = (
                f"on the segment {w['segment']} (h_s changes sign on it: a boundary point within it)"
                if "segment" in w
                else f"at {w['state']} (exact {w['exact']}, h_s = 0 exactly)"
            )
            return (
                f"Assumption 2 fails at a verified boundary point (certified): {where} {why} gives {eq}{boxes}: "
                f"a set of measure zero, the boxes around it stay undecided ({res.undecided_volume:.3g} of the region)"
            )
        return (
            f"Assumption 2 fails on whole boxes (certified): in the box {w['box']} every boundary point has "
            f"min_u dh_s/dt in {w['rate_on_box']} (>= 0), e.g. at the verified boundary point {w['state']} "
            f"({w['on_boundary']}) the best input {w['best_u']} gives dh_s/dt in {w['rate_at_witness']}"
        )

    out = certified_outcome(
        res,
        quantity="min_{u in U} dh_s/dt on h_s = 0 (certified)",
        n_state=system.n,
        cause=cause,
        what="min_{u in U} dh_s/dt < 0 on h_s = 0",
    )
    if out.verdict == "holds" and res.undecided_lo:  # where the sampled check could still say fails
        n = min(len(res.undecided_lo), MAX_POINT_BOXES)
        out.note += (
            f"; the undecided boxes ({n} searched) hold no verified failing point, which does not exclude a "
            "failure on a set of measure zero there (the claim is strict): the sampled check may still find one"
        )
    return out
