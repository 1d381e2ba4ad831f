"""``qp_encodes_conditions``: the QP's rows are the paper's conditions, eq. (28) and the compared methods'.

A pointwise audit, no simulation: at states drawn from S_s (inside, near and on its
boundary; :func:`~ptzcbf_bench.verify.strategies.case_states`) and the scenario's own
``x0``, at times over ``[0, horizon]`` (the step grid ``t_k = k dt``, ``T`` and the steps
around it, times just before and after ``T``), it builds the method's QP at ``(x, t)`` and
compares every row the paper defines with the row computed here from the paper's formula:

- Lie derivatives from the **spec's own gradients** and the **system's** ``f``, ``g`` (exact:
  a relative tolerance of 1e-8 of each entry's magnitude); second derivatives (``ecbf``) by
  :func:`ptzcbf_bench.verify.diagnose.fd_lie` of ``L_f h_s`` (tolerance 1e-5);
- parameters (gammas, ``s_bar``, ``gain_cap``, ``c``, ``alpha``...) read from the method
  instance (``method.params``), never its code;
- rows matched by name and compared up to a positive factor (a row may be normalised):
  a row that is missing, switched off where the paper keeps it (or on where the paper's
  ``s_bar`` switch drops it), reversed, or with other numbers **fails**, with the cause
  naming the row and the equation (signature ``"row 'stability' does not encode the paper's
  condition"``, one per row name).

The formulas are a table keyed by built-in method name (:data:`FORMULAS`: ``pt_zcbf`` (28b-e)
with the capped gain ``min(T/(T - t), gain_cap)`` and the ``s_bar`` switch, ``clf_cbf``,
``ft_cbf``, ``fxt_clf_cbf``, ``ecbf``, ``segmented`` (its base's formula on the active
segment at segment-local time)), looked up along
:func:`ptzcbf_bench.model.scenario.method_lineage`, so a subclass of a built-in is audited
with its parent's formula.

**Declaring a formula** for any other method: give the method class a method
``paper_rows(self, x, t)`` returning ``{row name: (coefficients, rhs) | (coefficients, rhs,
reference) | None}``, where ``coefficients`` maps QP variable names to the row's
coefficients in ``sum coefficients[v] z[v] <= rhs`` (unlisted variables: 0) and ``None``
says the paper switches the row off at ``(x, t)`` (``b = +inf``). Compute it from the paper,
not from your ``_build``. A declared ``paper_rows`` takes precedence over the table. A method
with neither is ``not_applicable`` (the reason says this).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from hypothesis import strategies as st

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.scenario import method_lineage
from ptzcbf_bench.model.spec import SetFunction, Spec
from ptzcbf_bench.model.system import ControlAffineSystem
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, property_check, survey_items
from ptzcbf_bench.verify.diagnose import fd_lie
from ptzcbf_bench.verify.evaluation import Finding
from ptzcbf_bench.verify.findings import find_points, merge_findings
from ptzcbf_bench.verify.strategies import case_states

__all__ = ["FORMULAS", "PaperRow", "paper_rows_for", "qp_encodes_conditions"]

RTOL = 1e-8
"""Relative tolerance (of an entry's magnitude) for rows from exact gradients."""
FD_RTOL = 1e-5
"""Relative tolerance for entries from finite differences (``ecbf``'s second derivatives)."""
CAP = 1e12
"""Largest mismatch ratio recorded (structural mismatches: a row missing, off, reversed)."""


@dataclass
class PaperRow:
    """One row ``sum coefficients[v] z[v] <= rhs`` of the paper's QP (``rhs = +inf``: switched off).

    ``mag`` holds per-entry magnitudes (the sum of the absolute terms, ``"rhs"`` for ``rhs``) that
    the tolerance scales with; ``gain`` = ``(label, value, rest, factor)`` with
    ``rhs = rest - factor * value`` names the term a time-varying row depends on.
    """

    name: str
    reference: str
    coefficients: dict[str, float]
    rhs: float
    mag: dict[str, float] = field(default_factory=dict)
    rtol: float = RTOL
    gain: tuple[str, float, float, float] | None = None
    why: str = ""


Formula = Callable[[ControlAffineSystem, Spec, Mapping[str, Any], FloatArray, float], list[PaperRow]]


# -- the paper's quantities ------------------------------------------------------------------
def _fields(system: ControlAffineSystem, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    return np.asarray(system.f(x), dtype=np.float64), np.asarray(system.g(x), dtype=np.float64).reshape(x.size, -1)


def _lie(fn: SetFunction, x: FloatArray, fx: FloatArray, gx: FloatArray) -> dict[str, Any]:
    """``h``, ``L_f h``, ``L_g h`` from the spec's gradient, with the magnitudes of their sums."""
    dh = np.asarray(fn.grad(x), dtype=np.float64)
    return {
        "h": float(fn.value(x)),
        "lf": float(dh @ fx),
        "lg": dh @ gx,
        "lf_mag": float(np.abs(dh) @ np.abs(fx)),
        "lg_mag": np.abs(dh) @ np.abs(gx),
    }


def _u(system: ControlAffineSystem, values: FloatArray) -> dict[str, float]:
    return {n: float(v) for n, v in zip(system.input_names, np.ravel(values))}


def _delta2_option(p: Mapping[str, Any]) -> list[PaperRow]:
    """The optional ``delta2 >= 0`` row (methods with ``delta2_nonneg``), as ``-delta2 <= 0``."""
    if not p.get("delta2_nonneg"):
        return []
    return [PaperRow("delta2_nonneg", "delta2 >= 0 (option)", {"delta2": -1.0}, 0.0, why="-delta2 <= 0")]


def _input_rows(system: ControlAffineSystem, spec: Spec, ref: str) -> list[PaperRow]:
    U = spec.inputs
    return [
        PaperRow(name, ref, _u(system, U.A_u[i]), float(U.b_u[i]), why="A_u u <= b_u")
        for i, name in enumerate(U.row_names)
    ]


def _row(name: str, ref: str, system: ControlAffineSystem, d: dict[str, Any], extra: dict[str, float]) -> PaperRow:
    """A row ``L_g h u + extra . z <= rhs`` (rhs filled by the caller) with the magnitudes of ``L_g h``."""
    coef = {**_u(system, d["lg"]), **extra}
    mag = {**_u(system, d["lg_mag"]), **{k: abs(v) for k, v in extra.items()}}
    return PaperRow(name, ref, coef, 0.0, mag)


def _pt_zcbf(system: ControlAffineSystem, spec: Spec, p: Mapping[str, Any], x: FloatArray, t: float) -> list[PaperRow]:
    """(28b-e): the capped prescribed-time gain for ``t < T``, ``gamma2`` after, the ``s_bar`` switch."""
    fx, gx = _fields(system, x)
    g, s = _lie(spec.goal, x, fx, gx), _lie(spec.safe, x, fx, gx)
    T = spec.T
    stab = _row("stability", "(28c)" if t < T else "(28d)", system, g, {"delta1": -1.0})
    if t < T:
        gain = min(T / (T - t), float(p["gain_cap"]))
        stab.gain = ("T/(T - t)", gain, -g["lf"], float(p["gamma1"]) * g["h"])
        stab.why = f"L_f h_g + L_g h_g u + gamma1 h_g min(T/(T - t), gain_cap) <= delta1 (gamma1 = {p['gamma1']:g})"
    else:
        stab.gain = ("gamma2", float(p["gamma2"]), -g["lf"], g["h"])
        stab.why = f"L_f h_g + L_g h_g u + gamma2 h_g <= delta1 (gamma2 = {p['gamma2']:g})"
    _, value, rest, factor = stab.gain
    stab.rhs = rest - factor * value
    stab.mag["rhs"] = g["lf_mag"] + abs(factor * value)
    s_bar = p.get("s_bar")
    if s_bar is not None and s["h"] > float(s_bar):
        stab.rhs, stab.why = np.inf, f"the s_bar switch drops it: h_s = {s['h']:.6g} > s_bar = {float(s_bar):g}"
    safe = _row("safety", "(28e)", system, s, {"delta2": s["h"]})
    safe.rhs, safe.mag["rhs"], safe.why = -s["lf"], s["lf_mag"], "L_f h_s + L_g h_s u + delta2 h_s <= 0"
    rows = [*_input_rows(system, spec, "(28b)"), stab, safe]
    return rows + _delta2_option(p)


def _clf(system: ControlAffineSystem, g: dict[str, Any], c: float) -> PaperRow:
    row = _row("clf", "the exponential CLF condition", system, g, {"delta": -1.0})
    row.rhs, row.mag["rhs"] = -g["lf"] - c * g["h"], g["lf_mag"] + abs(c * g["h"])
    row.gain, row.why = ("c", c, -g["lf"], g["h"]), f"L_f V + L_g V u + c V <= delta (c = {c:g})"
    return row


def _slacked(alpha: Callable[[float], float], label: str, ref: str) -> Formula:
    """``clf_cbf`` / ``ft_cbf``: the CLF row and ``L_f h_s + L_g h_s u + alpha(h_s) <= 0``."""

    def formula(
        system: ControlAffineSystem, spec: Spec, p: Mapping[str, Any], x: FloatArray, t: float
    ) -> list[PaperRow]:
        fx, gx = _fields(system, x)
        g, s = _lie(spec.goal, x, fx, gx), _lie(spec.safe, x, fx, gx)
        a = alpha(s["h"])
        cbf = _row("cbf", ref, system, s, {})
        cbf.rhs, cbf.mag["rhs"], cbf.why = -s["lf"] - a, s["lf_mag"] + abs(a), f"L_f h_s + L_g h_s u + {label} <= 0"
        return [*_input_rows(system, spec, "u in U"), _clf(system, g, float(p["c"])), cbf]

    return formula


def _clf_cbf(system: ControlAffineSystem, spec: Spec, p: Mapping[str, Any], x: FloatArray, t: float) -> list[PaperRow]:
    gamma, cubic = float(p["gamma"]), p.get("alpha") == "cubic"
    fn = _slacked(
        (lambda h: gamma * h**3) if cubic else (lambda h: gamma * h),
        f"gamma h_s{'^3' if cubic else ''} (gamma = {gamma:g})",
        "the ZCBF condition (Ames et al. 2017)",
    )
    return fn(system, spec, p, x, t)


def _ft_cbf(system: ControlAffineSystem, spec: Spec, p: Mapping[str, Any], x: FloatArray, t: float) -> list[PaperRow]:
    gamma, rho = float(p["gamma"]), float(p["rho"])
    fn = _slacked(
        lambda h: gamma * float(np.sign(h)) * abs(h) ** rho,
        f"gamma sign(h_s)|h_s|^rho (gamma = {gamma:g}, rho = {rho:g})",
        "the finite-time CBF condition",
    )
    return fn(system, spec, p, x, t)


def _fxt(system: ControlAffineSystem, spec: Spec, p: Mapping[str, Any], x: FloatArray, t: float) -> list[PaperRow]:
    """``L_f V + L_g V u <= delta1 V - alpha1 max(0,V)^g1 - alpha2 max(0,V)^g2``; ``... <= -delta2 h_s``."""
    fx, gx = _fields(system, x)
    g, s = _lie(spec.goal, x, fx, gx), _lie(spec.safe, x, fx, gx)
    mu, a1, a2 = float(p["mu"]), float(p["alpha1"]), float(p["alpha2"])
    if p.get("T_ud") is not None:  # the SPEC's choice alpha1 = alpha2 = mu pi / (2 T_ud), so T_bar = T_ud
        a1 = a2 = mu * math.pi / (2.0 * float(p["T_ud"]))
    Vp = max(g["h"], 0.0)
    terms = a1 * Vp ** (1.0 + 1.0 / mu) + a2 * Vp ** (1.0 - 1.0 / mu)
    clf = _row("fxt_clf", "the fixed-time CLF condition (Garg et al.)", system, g, {"delta1": -g["h"]})
    clf.rhs, clf.mag["rhs"] = -g["lf"] - terms, g["lf_mag"] + terms
    clf.why = f"L_f V + L_g V u <= delta1 V - alpha1 V+^(1+1/mu) - alpha2 V+^(1-1/mu) (mu = {mu:g})"
    cbf = _row("cbf", "the CBF condition (Garg et al.)", system, s, {"delta2": s["h"]})
    cbf.rhs, cbf.mag["rhs"], cbf.why = -s["lf"], s["lf_mag"], "L_f h_s + L_g h_s u <= -delta2 h_s"
    rows = [*_input_rows(system, spec, "u in U"), clf, cbf]
    return rows + _delta2_option(p)


def _ecbf(system: ControlAffineSystem, spec: Spec, p: Mapping[str, Any], x: FloatArray, t: float) -> list[PaperRow]:
    """``L_f^2 h_s + L_g L_f h_s u + k1 L_f h_s + k0 h_s <= 0`` (second derivatives by finite differences)."""
    fx, gx = _fields(system, x)
    g, s = _lie(spec.goal, x, fx, gx), _lie(spec.safe, x, fx, gx)
    p1, p2 = (float(v) for v in p["poles"])
    k1, k0 = p1 + p2, p1 * p2

    def phi(z: FloatArray) -> FloatArray:
        return np.einsum("...i,...i->...", spec.safe.grad(z), system.f(z))

    _, lf2, lglf = fd_lie(system, SetFunction("L_f h_s", phi, phi), x)
    natural = abs(s["lf"]) + s["lf_mag"]  # |L_f h_s| at the scale its differences are taken at
    scale = 1.0 + float(np.max(np.abs(x)))
    row = PaperRow("ecbf", "the exponential CBF condition (Nguyen & Sreenath)", _u(system, lglf), 0.0, rtol=FD_RTOL)
    row.rhs = -lf2 - k1 * s["lf"] - k0 * s["h"]
    row.mag = {
        **_u(system, np.abs(lglf) + natural * np.max(np.abs(gx), axis=0) / scale),
        "rhs": abs(lf2) + k1 * s["lf_mag"] + abs(k0 * s["h"]) + natural * float(np.max(np.abs(fx))) / scale,
    }
    row.why = f"L_f^2 h_s + L_g L_f h_s u + k1 L_f h_s + k0 h_s <= 0 (k1 = {k1:g}, k0 = {k0:g})"
    return [*_input_rows(system, spec, "u in U"), _clf(system, g, float(p["c"])), row]


def _segmented(system: ControlAffineSystem, spec: Any, p: Mapping[str, Any], x: FloatArray, t: float) -> list[PaperRow]:
    """The base method's formula on the active segment's spec, at segment-local time."""
    base = FORMULAS.get(str(p["base"]))
    if base is None:
        raise LookupError(f"no paper formula for segmented's base {p['base']!r}")
    k, local = spec.segment_at(np.asarray(t, dtype=np.float64))
    rows = base(system, spec.segment_spec(int(k)), p["base_params"], x, float(local))
    for r in rows:
        r.why += f" (segment {int(k) + 1}, local time {float(local):.6g} s)"
    return rows


FORMULAS: dict[str, Formula] = {
    "pt_zcbf": _pt_zcbf,
    "clf_cbf": _clf_cbf,
    "ft_cbf": _ft_cbf,
    "fxt_clf_cbf": _fxt,
    "ecbf": _ecbf,
    "segmented": _segmented,
}
"""The paper's rows per built-in method name (SPEC.md, "Methods")."""


def _declared(method: Method, x: FloatArray, t: float) -> list[PaperRow]:
    """Rows from a method's own ``paper_rows(x, t)`` hook (see the module docstring)."""
    out = []
    for name, spec in dict(method.paper_rows(x, t)).items():  # type: ignore[attr-defined]
        if spec is None:
            out.append(PaperRow(name, "the declared condition", {}, np.inf, why="declared switched off"))
            continue
        coef, rhs, *ref = spec
        c = {str(k): float(v) for k, v in dict(coef).items()}
        mag = {**{k: abs(v) for k, v in c.items()}, "rhs": abs(float(rhs))}
        out.append(PaperRow(str(name), str(ref[0]) if ref else "the declared condition", c, float(rhs), mag))
    return out


def paper_rows_for(method: Method, x: FloatArray, t: float) -> list[PaperRow] | None:
    """The paper's rows at ``(x, t)`` for ``method``: its ``paper_rows`` hook, else :data:`FORMULAS`, else None."""
    if callable(getattr(method, "paper_rows", None)):
        return _declared(method, x, t)
    for name in reversed(method_lineage(type(method))):
        if name in FORMULAS:
            return FORMULAS[name](method.system, method.spec, method.params, np.asarray(x, dtype=np.float64), t)
    return None


def _applies(ctx: CheckContext) -> str | None:
    cls = ctx.method_cls
    lineage = method_lineage(cls)
    if callable(getattr(cls, "paper_rows", None)) or any(n in FORMULAS for n in lineage):
        return None
    return (
        f"no paper formula is known for method {ctx.method_name!r} (lineage {lineage}; known: {sorted(FORMULAS)}): "
        "declare one with a method paper_rows(x, t) returning {row name: (coefficients by variable name, rhs) "
        "or None for a row switched off} (see ptzcbf_bench.properties.qp_encodes_conditions)"
    )


# -- the comparison --------------------------------------------------------------------------
def _compare(qp: QP, pr: PaperRow) -> dict[str, Any]:
    """How row ``pr.name`` of ``qp`` differs from the paper's row: ``kind`` (None: it encodes it) and ``ratio``.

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
    mag = np.array([pr.mag.get(v, abs(pr.coefficients.get(v, 0.0))) for v in qp.var_names])
    ee = float(e @ e)
    c = float(a @ e) / ee if ee > 0 else (b / pr.rhs if pr.rhs != 0 else 1.0)
    if not c > 0:
        return {"kind": "sign", "ratio": CAP, "scale": c, "b": b}
    tol_a = pr.rtol * (np.abs(a) + c * mag) + 1e-300
    tol_b = pr.rtol * (abs(b) + c * pr.mag.get("rhs", abs(pr.rhs))) + 1e-300
    ratios = np.abs(a - c * e) / tol_a
    ratio_b = abs(b - c * pr.rhs) / tol_b
    worst = float(max(ratios.max(initial=0.0), ratio_b))
    if worst <= 1.0:
        return {"kind": None, "ratio": worst}
    bad = [qp.var_names[j] for j in np.flatnonzero(ratios > 1.0)]
    return {"kind": "values", "ratio": min(worst, CAP), "scale": c, "b": b / c, "a": (a / c).tolist(), "bad": bad}


def _describe(qp: QP, pr: PaperRow, d: dict[str, Any], t: float) -> str:
    """The mismatch in words, naming the row and the equation."""
    when = f"{t:.10g}" if float(f"{t:.10g}") == t else repr(t)  # a time just below T stays distinguishable
    head = f"row {pr.name!r} does not encode {pr.reference} at t = {when} s"
    kind = d["kind"]
    if kind == "absent":
        return f"the QP has no row {pr.name!r}: nothing encodes {pr.reference} ({pr.why}); rows: {list(qp.row_names)}"
    if kind == "on":
        return f"{head}: the row is on (b = {d['b']:.10g}) where the paper drops it ({pr.why})"
    if kind == "off":
        return f"{head}: the row is switched off (b = +inf) where the paper requires {pr.why}"
    if kind == "variables":
        return f"{head}: the QP has no variable(s) {d['missing']} the condition needs ({pr.why})"
    if kind == "sign":
        return (
            f"{head}: its coefficients are a negative multiple ({d['scale']:+.4g}) of the paper's {pr.why}: "
            "it bounds the other side"
        )
    why = f" ({pr.why})" if pr.why else ""
    msg = f"{head}: row gives b = {d['b']:.10g}, the paper's condition gives {pr.rhs:.10g}{why}"
    if pr.gain is not None and pr.gain[3] != 0.0:
        label, value, rest, factor = pr.gain
        msg += f" (gain {label} = {value:.10g} vs row's {(rest - d['b']) / factor:.10g})"
    if d["bad"]:
        coef = {v: (round(r, 12), pr.coefficients.get(v, 0.0)) for v, r in zip(qp.var_names, d["a"]) if v in d["bad"]}
        msg += f"; coefficients (row, paper) differ: {coef}"
    return msg


def _evaluate(ctx: CheckContext, example: Any) -> Evaluation | None:
    overrides, x, t = example
    x = np.asarray(x, dtype=np.float64)
    method = ctx.method(overrides)
    rows = paper_rows_for(method, x, float(t))
    if rows is None:
        return None
    qp = method.build(x, float(t))
    compared = [(pr, _compare(qp, pr)) for pr in rows]
    bad = [(pr, d) for pr, d in compared if d["kind"] is not None]
    worst = max(bad, key=lambda item: item[1]["ratio"]) if bad else None
    largest = max((d["ratio"] for _, d in compared), default=0.0)
    details: dict[str, Any] = {"rows_audited": [pr.name for pr in rows], "h_s": float(method.spec.safe.value(x))}
    if worst is not None:
        details["cause"] = _describe(qp, worst[0], worst[1], float(t))
        details["rows_mismatched"] = [pr.name for pr, _ in bad]
    ev = Evaluation(
        worst is not None,
        "largest row mismatch / tolerance",
        float(largest),
        1.0,
        state=x,
        time=float(t),
        parameters=dict(overrides),
        details=details,
    )
    ev.signature = "" if worst is None else f"row {worst[0].name!r} does not encode the paper's condition"
    return ev


# -- where to look ---------------------------------------------------------------------------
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
    claim="every QP row the paper defines encodes the paper's condition at (x, t), up to a positive factor: "
    "input rows, stability (28c) with the capped gain T/(T - t) / (28d) after T, the s_bar switch, safety (28e); "
    "the compared methods' rows likewise",
    reference="eq. (28); SPEC methods",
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
            note=f"every paper row matched at {n_pts} sampled (x, t) and {n_grid} grid points (x0, t_k)",
            statistics=statistics,
        )
    for f in findings:
        f.cause = str(f.evaluation.details.get("cause", f.signature))
    note = f"mismatch at {stats['failures']}/{n_pts} sampled (x, t) and {grid.failures}/{n_grid} grid points"
    if len(findings) > 1:
        note += f"; {len(findings)} distinct findings: " + "; ".join(f"{f.signature} ({f.count})" for f in findings)
    return Outcome("fails", note=note, statistics=statistics, findings=findings)
