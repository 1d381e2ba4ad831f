"""Name the fault: audit a QP against the safety claim with quantities computed apart from the method.

The claim is ``L_f h_s + L_g h_s u <= -alpha(h_s)``: on ``h_s = 0`` every input the safety row admits
keeps ``dh_s/dt <= 0``. The Lie derivatives here are central differences of the spec's ``value`` only
(:func:`fd_lie`), and feasibility is an LP phase 1 apart from the solver (:func:`feasibility`), so that
a solver failure is told from a method failure. Only the method's public QP, system and spec are read.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.spec import InputSet, SetFunction
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = [
    "SAFETY_WORDS",
    "audit_safety_row",
    "best_rate",
    "classify_rejected",
    "fd_lie",
    "feasibility",
    "phase1",
    "project_to_boundary",
    "row_violation",
    "safety_row",
]

SAFETY_WORDS = ("safety", "cbf", "barrier")
"""A QP row whose name contains one of these is a safety row (``safety``, ``cbf``, ``ecbf``...)."""
CERT_TOL = 1e-9
"""Scaled row violation an LP point may have to count as feasible."""
INFEASIBLE_TOL = 1e-7
"""LP optimum ``s*`` above which the QP counts as infeasible."""
RATE_RTOL = 1e-6
"""Relative tolerance of a boundary rate (finite differences of a smooth ``h`` are far finer)."""


def _fd(fn: SetFunction, x: FloatArray, v: FloatArray) -> float:
    """Central difference of ``fn`` at ``x`` along ``v`` (the directional derivative)."""
    nv = float(np.max(np.abs(v)))
    if nv == 0.0 or not np.isfinite(nv):
        return 0.0 if nv == 0.0 else float("nan")
    e = 1e-6 * (1.0 + float(np.max(np.abs(x)))) / nv
    return float((fn.value(x + e * v) - fn.value(x - e * v)) / (2.0 * e))


def fd_lie(system: ControlAffineSystem, fn: SetFunction, x: FloatArray) -> tuple[float, float, FloatArray]:
    """``(h, L_f h, L_g h)`` at ``x`` (n,) by central differences of ``fn.value`` along ``f`` and ``g``'s columns."""
    x = np.asarray(x, dtype=np.float64)
    fx = np.asarray(system.f(x), dtype=np.float64)
    gx = np.asarray(system.g(x), dtype=np.float64).reshape(x.size, -1)
    lg = np.array([_fd(fn, x, gx[:, j]) for j in range(gx.shape[1])])
    return float(fn.value(x)), _fd(fn, x, fx), lg


def _fd_grad(fn: SetFunction, x: FloatArray) -> FloatArray:
    return np.array([_fd(fn, x, np.eye(x.size)[i]) for i in range(x.size)])


def project_to_boundary(fn: SetFunction, x: FloatArray, iters: int = 6) -> FloatArray:
    """A point near ``x`` with ``fn = 0`` (Newton steps along the finite-difference gradient)."""
    y = np.asarray(x, dtype=np.float64).copy()
    for _ in range(iters):
        h = float(fn.value(y))
        g = _fd_grad(fn, y)
        gg = float(g @ g)
        if not np.isfinite(h) or gg == 0.0 or abs(h) <= 1e-12 * (1.0 + float(np.max(np.abs(y)))):
            break
        y = y - h * g / gg
    return y


def best_rate(system: ControlAffineSystem, spec: Any, x: FloatArray) -> tuple[float, FloatArray, float, FloatArray]:
    """``(min_{u in U} dh_s/dt, u*, L_f h_s, L_g h_s)`` at ``x`` with :func:`fd_lie` (Assumption 2 there)."""
    _, lf, lg = fd_lie(system, spec.safe, x)
    U: InputSet = spec.inputs
    if U.lower is not None and U.upper is not None:
        u = np.where(lg > 0, U.lower, np.where(lg < 0, U.upper, np.clip(0.0, U.lower, U.upper)))
        return lf + float(lg @ u), np.asarray(u, dtype=np.float64), lf, lg
    from scipy.optimize import linprog

    res = linprog(lg, A_ub=U.A_u, b_ub=U.b_u, bounds=[(None, None)] * U.m, method="highs")
    if res.status == 3:
        return -np.inf, np.full(U.m, np.nan), lf, lg
    u = np.asarray(res.x, dtype=np.float64)
    return lf + float(lg @ u), u, lf, lg


def _input_rows(method: Method, qp: QP) -> set[int]:
    """Rows of the QP that are rows of U (``[A_u,i, 0] z <= b_u,i``)."""
    U = method.spec.inputs
    m = method.system.m
    out: set[int] = set()
    for i in range(U.A_u.shape[0]):
        want = np.zeros(qp.n_vars)
        want[:m] = U.A_u[i]
        out |= set(np.flatnonzero(np.all(np.isclose(qp.A, want, rtol=1e-12, atol=0.0), axis=1)).tolist())
    return out


def safety_row(method: Method, qp: QP, x: FloatArray) -> tuple[int | None, str]:
    """The index of the QP's safety row and how it was found (``"name"``, ``"structure"`` or ``"none"``).

    By name first (a row named with one of :data:`SAFETY_WORDS`); else the active non-input row whose
    input coefficients are a positive multiple of the independent ``L_g h_s`` and whose right-hand side
    is ``-c L_f h_s`` within 1e-6 (a row that encodes the claim); else none.
    """
    named = [i for i, n in enumerate(qp.row_names) if any(w in n.lower() for w in SAFETY_WORDS)]
    if named:
        return named[0], "name"
    m = method.system.m
    _, lf, lg = fd_lie(method.system, method.spec.safe, x)
    skip = _input_rows(method, qp)
    for i in range(qp.A.shape[0]):
        if i in skip or not np.isfinite(qp.b[i]) or float(lg @ lg) == 0.0:
            continue
        a = qp.A[i, :m]
        c = float(a @ lg) / float(lg @ lg)
        if c > 0 and np.allclose(a, c * lg, rtol=1e-6) and abs(qp.b[i] + c * lf) <= 1e-6 * (1 + abs(c * lf)):
            return i, "structure"
    return None, "none"


def audit_safety_row(method: Method, x: FloatArray, t: float, qp: QP, z: FloatArray | None) -> dict[str, Any]:
    """Audit the safety row of ``qp`` (built at ``(x, t)``) against ``L_f h + L_g h u <= -alpha(h)``.

    Returns
    -------
    dict
        ``status``: ``"absent"`` (no such row), ``"off"`` (``b = +inf``), ``"direction"`` (its input
        coefficients are not a positive multiple of ``L_g h_s``), ``"slackened"`` (a slack lets it allow
        ``dh_s/dt > 0`` on ``h_s = 0``), ``"mismatch"`` (it allows ``dh_s/dt > 0`` on ``h_s = 0`` by
        itself), ``"unaudited"`` (``L_g h_s = 0``: a higher relative degree) or ``"ok"``; with ``row``,
        the row's and the independent numbers (``row_L_g``, ``L_g``, ``row_L_f``, ``L_f``,
        ``boundary_rate``...).
    """
    m = method.system.m
    i, how = safety_row(method, qp, x)
    out: dict[str, Any] = {"row": None if i is None else qp.row_names[i], "found_by": how}
    if i is None:
        return {**out, "status": "absent", "rows": list(qp.row_names)}
    if not np.isfinite(qp.b[i]):
        return {**out, "status": "off"}
    _, lf, lg = fd_lie(method.system, method.spec.safe, x)
    out.update({"L_f": lf, "L_g": lg.tolist(), "row_L_g": qp.A[i, :m].tolist()})
    if float(lg @ lg) <= 1e-24 * (1.0 + lf * lf):
        return {**out, "status": "unaudited"}
    a = qp.A[i, :m]
    c = float(a @ lg) / float(lg @ lg)
    if c <= 0 or not np.allclose(a, c * lg, rtol=1e-6, atol=1e-12 * float(np.max(np.abs(lg)))):
        return {**out, "status": "direction", "scale": c}
    xb = project_to_boundary(method.spec.safe, x)
    try:
        qb = method.build(xb, float(t))
        _, lf_b, lg_b = fd_lie(method.system, method.spec.safe, xb)
    except Exception as exc:  # noqa: BLE001 - a method may refuse the projected state; the audit then says so
        return {**out, "status": "unaudited", "scale": c, "error": f"{type(exc).__name__}: {exc}"}
    a_b, b_b = qb.A[i, :m], float(qb.b[i])
    if not np.isfinite(b_b):
        return {**out, "status": "off", "where": "on h_s = 0 nearby", "boundary_state": xb.tolist()}
    c_b = float(a_b @ lg_b) / float(lg_b @ lg_b) if float(lg_b @ lg_b) > 0 else c
    s = np.zeros(qb.n_vars - m) if z is None or not np.all(np.isfinite(z)) else np.asarray(z[m:], dtype=np.float64)
    slack = float(qb.A[i, m:] @ s) / c_b
    rate = lf_b + b_b / c_b
    out.update(
        {
            "scale": c,
            "row_L_f": -b_b / c_b,
            "boundary_L_f": lf_b,
            "boundary_state": xb.tolist(),
            "boundary_rate": rate,
            "slack_term": slack,
        }
    )
    tol = RATE_RTOL * (1.0 + abs(lf_b) + abs(b_b / c_b))
    if rate > tol:
        return {**out, "status": "mismatch"}
    if rate - slack > tol:
        return {**out, "status": "slackened"}
    return {**out, "status": "ok"}


def describe_audit(a: dict[str, Any], where: str) -> str:
    """The audit's finding in words (``""`` for ``ok``/``unaudited``)."""
    row = a.get("row")
    st = a.get("status")
    if st == "absent":
        rows = a.get("rows")
        return f"the QP has no safety row {where} (rows: {rows}): nothing encodes L_f h_s + L_g h_s u <= -alpha(h_s)"
    if st == "off":
        return f"the safety row {row!r} is absent {where}: switched off (b = +inf)"
    if st == "direction":
        return (
            f"the safety row {row!r} does not encode L_f h_s + L_g h_s u <= -alpha(h_s) {where}: its input "
            f"coefficients {_v(a['row_L_g'])} are not a positive multiple of the independent L_g h_s = {_v(a['L_g'])} "
            f"(row gives {a['scale']:+.4g} x L_g h_s: it bounds dh_s/dt from the wrong side)"
        )
    if st == "mismatch":
        return (
            f"the safety row {row!r} does not encode L_f h_s + L_g h_s u <= -alpha(h_s) {where}: on h_s = 0 it "
            f"allows dh_s/dt up to {a['boundary_rate']:+.4g} > 0 (row gives L_f h_s = {a['row_L_f']:.6g}, "
            f"independent gives {a['boundary_L_f']:.6g}, with input coefficients {a['scale']:.4g} x L_g h_s)"
        )
    if st == "slackened":
        return (
            f"the safety row {row!r} is slackened {where}: with the applied slacks it allows dh_s/dt up to "
            f"{a['boundary_rate'] - a['slack_term']:+.4g} > 0 on h_s = 0"
        )
    return ""


def _v(v: Any) -> str:
    return "[" + ", ".join(f"{float(x):.6g}" for x in np.asarray(v).ravel()) + "]"


def row_violation(qp: QP, z: FloatArray) -> float:
    """``max_i (A z - b)_i / (1 + max(|b_i|, |A_i| |z|))`` over the active rows (``inf`` for a non-finite ``z``)."""
    act = np.isfinite(qp.b)
    if not np.all(np.isfinite(z)):
        return np.inf
    A, b = qp.A[act], qp.b[act]
    scale = 1.0 + np.maximum(np.abs(b), np.abs(A) @ np.abs(z))
    return float(np.max((A @ z - b) / scale, initial=-np.inf))


def phase1(qp: QP) -> tuple[float, FloatArray | None, list[str]]:
    """``(s*, z, conflicting rows)`` of ``min s`` s.t. ``A z - b <= s (1 + |b|)``, ``s >= -1``."""
    from scipy.optimize import linprog

    act = np.flatnonzero(np.isfinite(qp.b))
    if act.size == 0:
        return -1.0, np.zeros(qp.n_vars), []
    A, b = qp.A[act], qp.b[act]
    scale = 1.0 + np.abs(b)
    nz = qp.n_vars
    c = np.zeros(nz + 1)
    c[-1] = 1.0
    A_ub = np.hstack([A, -scale[:, None]])
    res = linprog(c, A_ub=A_ub, b_ub=b, bounds=[(None, None)] * nz + [(-1.0, None)], method="highs")
    if res.status != 0 or res.x is None:
        return np.nan, None, []
    duals = -np.asarray(res.ineqlin.marginals) if getattr(res, "ineqlin", None) is not None else np.zeros(act.size)
    conflict = [qp.row_names[act[i]] for i in np.flatnonzero(duals > 1e-9)]
    return float(res.x[-1]), np.asarray(res.x[:nz]), conflict


def feasibility(qp: QP) -> dict[str, Any]:
    """``{"status": "feasible" | "infeasible" | "undecided", "s_star", "conflict", "z"}`` by LP phase 1.

    ``feasible`` only when the LP's point passes the independent row check (scaled violation <= 1e-9).
    """
    s, z, conflict = phase1(qp)
    if z is not None and row_violation(qp, z) <= CERT_TOL:
        return {"status": "feasible", "s_star": s, "conflict": [], "z": z}
    if np.isfinite(s) and s > INFEASIBLE_TOL:
        return {"status": "infeasible", "s_star": s, "conflict": conflict, "z": z}
    return {"status": "undecided", "s_star": s, "conflict": conflict, "z": z}


def classify_rejected(qps: Any, status: np.ndarray, upto: int | None = None) -> dict[str, Any]:
    """Classify each closed-loop step whose solve was rejected (``status != optimal``) by its QP's feasibility.

    Parameters
    ----------
    qps : QPBatch
        The QP at every sample (``qps[k]``).
    status : ndarray of str
    upto : int, optional
        Only steps ``k <= upto``.

    Returns
    -------
    dict
        ``solver`` (the QP was feasible: the solver failed), ``method`` (infeasible: the method's QP
        had no point), ``undecided``: counts; ``solver_steps`` / ``method_steps`` / ``undecided_steps``:
        their step indices; ``conflict``: rows of the first infeasible QP.
    """
    end = len(status) if upto is None else upto + 1
    bad = np.flatnonzero(np.asarray(status[:end]) != "optimal")
    out: dict[str, Any] = {"rejected": int(bad.size), "solver": 0, "method": 0, "undecided": 0}
    kinds = {"feasible": "solver", "infeasible": "method", "undecided": "undecided"}
    for k in bad:
        f = feasibility(qps[int(k)])
        kind = kinds[f["status"]]
        out[kind] += 1
        out.setdefault(f"{kind}_steps", []).append(int(k))
        if kind == "method":
            out.setdefault("conflict", f["conflict"])
    return out
