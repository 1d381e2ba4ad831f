"""Certify Lemma 3 (``qp_feasible``) on a box of ``(x, t)``: the QP ``A z <= b`` has a feasible point.

The method's own ``_build`` runs on interval arrays, giving enclosures of ``A`` and ``b`` over a box.
A box is vacuous where ``h_s > 0``, proved when **one fixed** ``z`` satisfies every row on the whole
box (interval check; ``z`` from :mod:`~ptzcbf_bench.verify.certify_rows`), refuted when interval
Fourier–Motzkin proves the rows infeasible on the box and again at its centre (the witness), split
otherwise; undecided boxes across ``h_s = 0`` are searched for a witness point on it.

``t`` covers ``[0, T (1 - 2^-26)]``: a ball's radius is rounded up, so a box reaching ``T^-`` would
overlap ``t >= T``; the sliver ``(T (1 - 2^-26), T)`` (75 ns for T = 5 s) is not covered.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.method import Method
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
from ptzcbf_bench.verify.certify_arrays import box_array, interval_mode, point_array
from ptzcbf_bench.verify.certify_rows import (
    Rows,
    construct_point,
    fixed_point_holds,
    fm_infeasible,
    robust_point,
    to_rows,
)
from ptzcbf_bench.verify.certify_sharing import WITNESS_PREC, boundary_witness, exact_string
from ptzcbf_bench.verify.evaluation import Outcome
from ptzcbf_bench.verify.intervals import Ambiguous, Iv, precision, to_arb

__all__ = ["certify_qp_feasible", "feasible_decider", "input_structure", "qp_rows"]

T_SLIVER = 2.0**-26
"""The relative end of ``[0, T)`` left out (see the module docstring)."""
POINT_TRIES = 200
"""Undecided boxes straddling ``h_s = 0`` searched for a witness point (at most 20 are kept)."""


def qp_rows(method: Method, X: Any, T: Any) -> list[tuple[Any, Rows]]:
    """``(h_s ball, rows)`` per box, from ``method._build`` on interval arrays ``X`` (B, n), ``T`` (B,)."""
    with interval_mode():
        _, A, b = method._build(X, T)
        h = method.spec.safe.value(X)
    B = X.shape[0]
    A, b, h = np.asarray(A, dtype=object), np.asarray(b, dtype=object), np.asarray(h, dtype=object)
    if A.ndim != 3 or A.shape[0] != B or b.shape != A.shape[:2] or h.shape != (B,):
        raise ValueError(f"QP rows on intervals have shapes A {A.shape}, b {b.shape}, h_s {h.shape}")
    return [(to_arb(h[i]), to_rows(A[i], b[i])) for i in range(B)]


def _rows_on_boxes(method: Method, n: int) -> Callable[[FloatArray, FloatArray], list[Any]]:
    """``(lo, hi) -> qp_rows`` on the boxes ``lo <= (x, t) <= hi`` (B, n + 1)."""

    def evaluate(lo: FloatArray, hi: FloatArray) -> list[Any]:
        return qp_rows(method, box_array(lo[:, :n], hi[:, :n]), box_array(lo[:, n], hi[:, n]))

    return evaluate


def input_structure(method: Method) -> Any:
    """``(input row indices, u columns, lower, upper)`` when U is a box whose rows the QP names, else None."""
    U = method.spec.inputs
    rows, names = method.row_names, method.var_names
    if U.lower is None or U.upper is None or not set(U.row_names) <= set(rows):
        return None
    if not set(method.system.input_names) <= set(names):
        return None
    return (
        {rows.index(r) for r in U.row_names},
        [names.index(u) for u in method.system.input_names],
        U.lower,
        U.upper,
    )


def _decide_one(res: Any, hint: Any, inputs: Any) -> tuple[str, Any, Any]:
    h, rows = res
    if h > 0:
        return VACUOUS, None, hint
    if hint is not None and fixed_point_holds(rows, hint):
        return PROVED, None, hint
    z, closed = construct_point(rows, inputs, hint)
    if z is not None and fixed_point_holds(rows, z):
        return PROVED, None, z
    if not closed:
        z = robust_point(rows)
        if z is not None and fixed_point_holds(rows, z):
            return PROVED, None, z
    if fm_infeasible(rows):
        return REFUTED, "fm", hint
    return SPLIT, None, z if z is not None else hint


def feasible_decider(method: Method, n: int) -> Decide:
    """The box decider of Lemma 3 for ``method`` (boxes over ``n`` states and ``t``)."""
    inputs = input_structure(method)
    tries = {"left": POINT_TRIES, "found": 0}
    evaluate = _rows_on_boxes(method, n)

    def decide(lo: FloatArray, hi: FloatArray, hints: list[Any]) -> tuple[list[str], list[Any], list[Any]]:
        status, wit, child = [], [], []
        for i, res in enumerate(per_box(evaluate, lo, hi)):
            if isinstance(res, BaseException):
                st, w, z = SPLIT, (None if isinstance(res, Ambiguous) else type(res).__name__), hints[i]
            else:
                st, w, z = _decide_one(res, hints[i], inputs)
                if st == REFUTED:
                    w = _point_witness(method, n, 0.5 * (lo[i] + hi[i]), None, lo[i], hi[i])
                    st = REFUTED if w is not None else SPLIT
                elif st == SPLIT and tries["left"] > 0 and tries["found"] < 20 and not (res[0] < 0):
                    tries["left"] -= 1
                    w = _boundary_point_witness(method, n, lo[i], hi[i])
                    tries["found"] += w is not None
            status.append(st)
            wit.append(w)
            child.append(z)
        return status, wit, child

    return decide


def _boundary_point_witness(method: Method, n: int, lo: FloatArray, hi: FloatArray) -> Any:
    """Lemma 3's boundary case: the box centre moved onto ``h_s = 0`` exactly, QP proved infeasible there."""
    found = boundary_witness(method.spec.safe, lo[:n], hi[:n])
    if found is None or "exact" not in found[0]:
        return None
    return _point_witness(method, n, 0.5 * (lo + hi), found[1], lo, hi)


def _point_witness(method: Method, n: int, c: FloatArray, x: Any, lo: FloatArray, hi: FloatArray) -> Any:
    """The QP at the point ``(x or c[:n], c[n])`` proved infeasible by Fourier–Motzkin, or None."""
    try:
        with precision(WITNESS_PREC):
            X = x if x is not None else point_array(c[None, :n])
            ((h, rows),) = qp_rows(method, X, point_array(c[None, n:]).reshape(1))
            if h > 0 or not fm_infeasible(rows):
                return None
            X0 = np.asarray(X, dtype=object)[0]
            state = [float(to_arb(v).mid()) for v in X0] + [float(c[n])]
            exact = [exact_string(v) for v in X0] + [exact_string(float(c[n]))]
    except Ambiguous:
        return None
    names = method.row_names
    return {
        "state": state,
        "exact_state": exact,
        "h_s_at_witness": list(Iv(h).bounds()),
        "value": 1.0,
        "infeasible_by": "interval Fourier-Motzkin on the QP at this point (balls of its exact data)",
        "rows": list(names),
        "box": [lo.tolist(), hi.tolist()],
    }


def _time_dependent(method: Method, n: int, c: FloatArray, t_hi: float) -> bool:
    """Whether the QP's enclosures at the state ``c`` differ between ``t`` in ``[0, t_hi]`` and ``t = 0``."""
    try:
        ((_, (A1, b1)),) = qp_rows(method, point_array(c[None, :]), box_array(np.zeros(1), np.full(1, t_hi)))
        ((_, (A0, b0)),) = qp_rows(method, point_array(c[None, :]), point_array(np.zeros(1)))
    except Ambiguous:
        return True
    flat1 = [v for row in A1 for v in row] + list(b1)
    flat0 = [v for row in A0 for v in row] + list(b0)
    return any(str(u) != str(v) for u, v in zip(flat1, flat0))


def certify_qp_feasible(
    ctx: Any, box: Any = None, min_width: float | None = None, budget_s: float | None = None
) -> Any:
    """Lemma 3 certified on the declared box of ``ctx`` and ``t`` in ``[0, T)``."""
    method = ctx.method()
    system = method.system
    n = system.n
    t_hi = float(method.spec.T) * (1.0 - T_SLIVER)
    centre = 0.5 * (ctx.box.lower + ctx.box.upper)
    try:
        dep = _time_dependent(method, n, centre, t_hi)
    except Exception as exc:  # noqa: BLE001 - a user's method: any failure is the reason
        return Outcome("not_applicable", message=f"method not evaluable on intervals: {type(exc).__name__}: {exc}")
    region = region_of(system.state_names, ctx.box.lower, ctx.box.upper, parse_box(box), time_span=(0.0, t_hi),
                       time_splittable=dep)  # fmt: skip
    res = certify_region(region, _rows_on_boxes(method, n), feasible_decider(method, n), "method", min_width, budget_s)
    if isinstance(res, Outcome):
        return res

    def cause(w: dict[str, Any]) -> str:
        return (
            f"the QP is infeasible (certified) at (x, t) = {w['state']} (h_s in {w['h_s_at_witness']}): "
            f"{w['infeasible_by']}; rows {w['rows']}"
        )

    return certified_outcome(
        res, quantity="QP infeasible (certified)", n_state=n, cause=cause, what="a feasible point of the QP"
    )
