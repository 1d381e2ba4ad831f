"""``qp_encodes_conditions``: every QP row encodes the condition its method declares for it.

A pointwise audit, no simulation: at states of S_s and the scenario's ``x0``, at times over
``[0, horizon]`` (the step grid, ``T`` and the steps around it, segment starts), the method's QP is
compared row by row, by name and up to a positive factor, with the rows rebuilt from what the method
**declares** (:meth:`~ptzcbf_bench.model.method.Method.row_meanings`, rebuilt by
:mod:`ptzcbf_bench.properties._declared_rows` from ``f``, ``g`` and differences of the spec's ``h``).

- A declared row missing, switched off where it should be on (or the reverse), reversed or with
  other numbers fails (``"row 'stability' does not encode its declared condition"``); the cause names
  the row, its reference and how it differs ("loosened by x %", the gain ``alpha(h, t)`` it implies).
- An undeclared row (not even :class:`~ptzcbf_bench.model.rows.Extra`) that cuts into the feasible set
  of the declared rows (an LP) fails (``"row 'cap' is not declared and cuts the declared feasible set"``).
- When a mismatched row's function fails the spec-gradient audit, the spec is blamed
  (``"spec function 'h_s': its gradient disagrees with its values"``).

A method that declares nothing is ``not_applicable``. The older hook ``paper_rows(self, x, t)``
(``{row name: (coefficients by variable, rhs[, reference]) | None}``) is still read, without the
undeclared-row audit.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import strategies as st

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.spec import Spec
from ptzcbf_bench.verify.consistency import gradient_mismatch
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, property_check, survey_items
from ptzcbf_bench.verify.evaluation import Finding
from ptzcbf_bench.verify.findings import find_points, merge_findings
from ptzcbf_bench.verify.strategies import case_states

# relative, so that mypy (which checks properties/ as `properties`) sees these types, not Any
from ._declared_rows import HOW_TO_DECLARE, PaperRow, declared_rows, paper_rows_for

__all__ = ["HOW_TO_DECLARE", "PaperRow", "declared_rows", "paper_rows_for", "qp_encodes_conditions"]

CAP = 1e12
"""Largest mismatch ratio recorded (structural mismatches: a row missing, off, reversed)."""


def _applies(ctx: CheckContext) -> str | None:
    method = ctx.method()
    if callable(getattr(method, "paper_rows", None)) or method.row_meanings() is not None:
        return None
    return f"method {ctx.method_name!r} declares no row meanings (Method.row_meanings returns None): {HOW_TO_DECLARE}"


def _compare(qp: QP, pr: PaperRow) -> dict[str, Any]:
    """How row ``pr.name`` of ``qp`` differs from its declared row: ``kind`` (None: it encodes it) and ``ratio``.

    ``ratio``: the largest entry difference over its tolerance, after scaling by the fitted factor.
    """
    if pr.name not in qp.row_names:
        return {"kind": "absent", "ratio": CAP}
    i = qp.row_names.index(pr.name)
    a, b = qp.A[i], float(qp.b[i])
    if not np.isfinite(pr.rhs):
        return {"kind": None, "ratio": 0.0} if b == np.inf else {"kind": "on", "ratio": CAP, "b": b}
    if not np.isfinite(b):
        return {"kind": "off", "ratio": CAP}
    missing = [v for v in pr.coefficients if v not in qp.var_names]
    if missing:
        return {"kind": "variables", "ratio": CAP, "missing": missing}
    e = np.array([pr.coefficients.get(v, 0.0) for v in qp.var_names])
    tol_e = np.array([pr.tol.get(v, pr.rtol * abs(pr.coefficients.get(v, 0.0))) for v in qp.var_names])
    tol_rhs = pr.tol.get("rhs", pr.rtol * abs(pr.rhs))
    sure = np.abs(e) > 10.0 * tol_e  # the factor is fitted on entries well above their own uncertainty
    ee = float(e[sure] @ e[sure])
    if ee > 0:
        c = float(a[sure] @ e[sure]) / ee
    elif abs(pr.rhs) > 10.0 * tol_rhs:
        c = b / pr.rhs
    else:
        c = 1.0
    if not c > 0:
        return {"kind": "sign", "ratio": CAP, "scale": c, "b": b}
    tol_a = pr.rtol * np.abs(a) + c * tol_e + 1e-300
    tol_b = pr.rtol * abs(b) + c * tol_rhs + 1e-300
    ratios = np.abs(a - c * e) / tol_a
    ratio_b = abs(b - c * pr.rhs) / tol_b
    worst = float(max(ratios.max(initial=0.0), ratio_b))
    if worst <= 1.0:
        return {"kind": None, "ratio": worst}
    bad = [qp.var_names[j] for j in np.flatnonzero(ratios > 1.0)]
    return {"kind": "values", "ratio": min(worst, CAP), "scale": c, "b": b / c, "a": (a / c).tolist(), "bad": bad}


def _cuts(qp: QP, i: int, declared: list[int]) -> dict[str, Any] | None:
    """Whether undeclared row ``i`` cuts into the feasible set of the declared rows (an LP), and by how much."""
    from scipy.optimize import linprog

    a, b = qp.A[i], float(qp.b[i])
    if not np.isfinite(b) or not np.any(a):
        return None
    rows = [j for j in declared if np.isfinite(qp.b[j])]
    nz = qp.A.shape[1]
    res = linprog(-a, A_ub=qp.A[rows] if rows else None, b_ub=qp.b[rows] if rows else None,
                  bounds=[(None, None)] * nz, method="highs")  # fmt: skip
    if res.status == 2:  # the declared rows alone are infeasible: nothing to cut (qp_feasible's finding)
        return None
    top = math.inf if res.status == 3 else float(-res.fun)
    if top <= b + 1e-9 * (1.0 + abs(b)):
        return None
    ratio = CAP if not math.isfinite(top) else min(CAP, (top - b) / (1e-9 * (1.0 + abs(b))))
    return {"kind": "undeclared", "ratio": ratio, "top": top, "b": b, "i": i}


def _input_reach(qp: QP, spec: Spec, i: int, m: int) -> float | None:
    """``max a u`` over ``U`` for a row on the inputs alone (None if it involves other variables)."""
    a = qp.A[i]
    if np.any(a[m:] != 0.0):
        return None
    from scipy.optimize import linprog

    U = spec.inputs
    res = linprog(-a[:m], A_ub=U.A_u, b_ub=U.b_u, bounds=[(None, None)] * m, method="highs")
    return float(-res.fun) if res.status == 0 else None


def _when(t: float) -> str:
    return f"{t:.10g}" if float(f"{t:.10g}") == t else repr(t)  # a time just below T stays distinguishable


def _describe(qp: QP, pr: PaperRow, d: dict[str, Any], t: float) -> str:
    """The mismatch in words, naming the row and its declared reference."""
    head = f"row {pr.name!r} does not encode {pr.reference} at t = {_when(t)} s"
    kind = d["kind"]
    if kind == "absent":
        return f"the QP has no row {pr.name!r}: nothing encodes {pr.reference} ({pr.why}); rows: {list(qp.row_names)}"
    if kind == "on":
        return f"{head}: the row is on (b = {d['b']:.10g}) where the declaration drops it ({pr.why})"
    if kind == "off":
        return f"{head}: the row is switched off (b = +inf) where the declaration requires {pr.why}"
    if kind == "variables":
        return f"{head}: the QP has no variable(s) {d['missing']} the condition needs ({pr.why})"
    if kind == "sign":
        return (
            f"{head}: its coefficients are a negative multiple ({d['scale']:+.4g}) of the declared {pr.why}: "
            "it bounds the other side"
        )
    why = f" ({pr.why})" if pr.why else ""
    if not d["bad"] and pr.rhs != d["b"]:
        pct = 100.0 * abs(d["b"] - pr.rhs) / abs(pr.rhs) if pr.rhs != 0.0 else math.inf
        way = "loosened" if d["b"] > pr.rhs else "tightened"
        by = f"by {pct:.4g} %" if math.isfinite(pct) else f"by {abs(d['b'] - pr.rhs):.6g} (absolute)"
        head = f"row {pr.name!r} is {way} {by}: it does not encode {pr.reference} at t = {_when(t)} s"
    msg = f"{head}: row gives b = {d['b']:.10g}, the declared condition gives {pr.rhs:.10g}{why}"
    if pr.gain is not None:
        _, value, rest = pr.gain
        msg += f" (alpha(h, t) = {value:.10g} declared vs the row's {rest - d['b']:.10g})"
    if d["bad"]:
        coef = {v: (round(r, 12), pr.coefficients.get(v, 0.0)) for v, r in zip(qp.var_names, d["a"]) if v in d["bad"]}
        msg += f"; coefficients (row, declared) differ: {coef}"
    return msg


def _describe_undeclared(qp: QP, d: dict[str, Any], method: Method, t: float, declared: list[str]) -> str:
    name = qp.row_names[d["i"]]
    head = f"row {name!r} is not declared (declared: {declared}) and cuts the declared feasible set at t = {_when(t)} s"
    reach = _input_reach(qp, method.spec, d["i"], method.system.m)
    top = "unbounded" if not math.isfinite(d["top"]) else f"{d['top']:.8g}"
    fix = "; declare it (Extra(purpose)) or drop it"
    if reach is not None and reach > d["b"]:
        share = f" (it leaves {100.0 * d['b'] / reach:.4g} %)" if d["b"] > 0 and reach > 0 else ""
        return (
            f"{head}: it limits the input below U: a u <= {d['b']:.8g} where U reaches a u = {reach:.8g}{share} "
            f"and the declared rows {top}{fix}"
        )
    return f"{head}: max of its a z over the declared rows is {top}, the row allows <= {d['b']:.8g}{fix}"


def _evaluate(ctx: CheckContext, example: Any) -> Evaluation | None:
    overrides, x, t = example
    x = np.asarray(x, dtype=np.float64)
    method = ctx.method(overrides)
    decl = declared_rows(method, x, float(t))
    if decl is None:
        return None
    qp = method.build(x, float(t))
    compared = [(pr, _compare(qp, pr)) for pr in decl.rows]
    bad = [(pr, d) for pr, d in compared if d["kind"] is not None]
    names = [pr.name for pr in decl.rows]
    undeclared: list[dict[str, Any]] = []
    if decl.audit_undeclared:
        known = set(names) | set(decl.extra)
        idx = [qp.row_names.index(n) for n in names if n in qp.row_names]
        for i, n in enumerate(qp.row_names):
            if n not in known:
                cut = _cuts(qp, i, idx)
                if cut is not None:
                    undeclared.append(cut)
    largest = max([d["ratio"] for _, d in compared] + [d["ratio"] for d in undeclared], default=0.0)
    details: dict[str, Any] = {"rows_audited": names, "h_s": float(method.spec.safe.value(x))}
    if decl.extra:
        details["rows_extra"] = dict(decl.extra)
    signature, cause = "", ""
    if bad:
        pr, d = max(bad, key=lambda item: item[1]["ratio"])
        cause = _describe(qp, pr, d, float(t))
        signature = f"row {pr.name!r} does not encode its declared condition"
        fault = None if pr.function is None else gradient_mismatch(pr.function, x, tuple(method.system.state_names))
        if fault is not None:  # the row is built from a gradient that disagrees with its function: the spec's fault
            signature = f"spec function {pr.function.name!r}: its gradient disagrees with its values"  # type: ignore[union-attr]
            cause = f"{fault} (model_consistency: a spec fault, not the method's); so {cause}"
        details["rows_mismatched"] = [p.name for p, _ in bad]
    elif undeclared:
        d = max(undeclared, key=lambda item: item["ratio"])
        cause = _describe_undeclared(qp, d, method, float(t), names + sorted(decl.extra))
        signature = f"row {qp.row_names[d['i']]!r} is not declared and cuts the declared feasible set"
    if undeclared:
        details["rows_undeclared_cutting"] = [qp.row_names[d["i"]] for d in undeclared]
    if cause:
        details["cause"] = cause
    ev = Evaluation(
        bool(signature),
        "largest row mismatch / tolerance",
        float(largest),
        1.0,
        state=x,
        time=float(t),
        parameters=dict(overrides),
        details=details,
    )
    ev.signature = signature
    return ev


def _anchors(spec: Spec) -> list[float]:
    """``T`` and, for a segmented spec, every segment start: where a time-varying row switches."""
    starts = getattr(spec, "starts", None)
    return sorted({float(spec.T), *([] if starts is None else [float(s) for s in np.ravel(starts)[1:]])})


def _examples(ctx: CheckContext) -> st.SearchStrategy[Any]:
    """``(overrides, x, t)``: states of S_s; times drawn, on the step grid, or steps around ``T``."""
    base = case_states(ctx.scenario, where="safe", case_of=ctx.case, box=ctx.box)

    @st.composite
    def draw(data: Any) -> tuple[dict[str, float], FloatArray, float]:
        overrides, x, t = data(base)
        case = ctx.case(overrides)
        dt, K = case.dt, round(case.horizon / case.dt)
        mode = data(st.sampled_from(("drawn", "grid", "near")))
        if mode == "grid":
            t = data(st.integers(0, K)) * dt
        elif mode == "near":
            anchor = data(st.sampled_from(_anchors(case.spec)))
            t = max(0.0, (round(anchor / dt) + data(st.integers(-2, 2))) * dt)
        return overrides, x, float(t)

    return draw()


def _grid(ctx: CheckContext) -> list[tuple[dict[str, float], FloatArray, float]]:
    """The scenario's own ``x0`` at ``t_k = k dt`` for ``k = 0, 1``, the steps around ``T``, mid-run, the end."""
    out = []
    for o in ctx.sweep_overrides(5):
        case = ctx.case(o)
        K = round(case.horizon / case.dt)
        ks = {0, 1, K // 2, K}
        for anchor in _anchors(case.spec):
            kT = round(anchor / case.dt)
            ks |= {k for k in range(kT - 2, kT + 3) if 0 <= k <= K}
        out += [(o, np.asarray(case.x0, dtype=np.float64), k * case.dt) for k in sorted(ks)]
    return out


@property_check(
    "qp_encodes_conditions",
    claim="every QP row encodes the condition its method declares for it at (x, t), up to a positive factor "
    "(rebuilt from the system's f, g and finite differences of the spec's h), and no undeclared row cuts "
    "the declared feasible set: for pt_zcbf the input rows, stability (28c) with the capped gain T/(T - t) / "
    "(28d) after T, the s_bar switch, safety (28e); the compared methods' rows likewise",
    reference="eq. (28); SPEC methods; Method.row_meanings",
    applies=_applies,
)
def qp_encodes_conditions(ctx: CheckContext) -> Outcome:
    findings, stats = find_points(ctx, _examples(ctx), lambda e: _evaluate(ctx, e))
    grid = survey_items(_grid(ctx), lambda e: _evaluate(ctx, e))
    grid_findings = [Finding(s, ev, grid.by_signature[s]) for s, ev in grid.worst_by_signature.items()]
    findings = merge_findings(findings, grid_findings)
    statistics: dict[str, Any] = {"points": stats, "grid": grid.to_dict()}
    n_pts, n_grid = stats["examples"], grid.examples
    if not findings:
        return Outcome(
            "holds",
            note=f"every declared row matched at {n_pts} sampled (x, t) and {n_grid} grid points (x0, t_k)",
            statistics=statistics,
        )
    for f in findings:
        f.cause = str(f.evaluation.details.get("cause", f.signature))
    note = f"mismatch at {stats['failures']}/{n_pts} sampled (x, t) and {grid.failures}/{n_grid} grid points"
    if len(findings) > 1:
        note += f"; {len(findings)} distinct findings: " + "; ".join(f"{f.signature} ({f.count})" for f in findings)
    return Outcome("fails", note=note, statistics=statistics, findings=findings)
