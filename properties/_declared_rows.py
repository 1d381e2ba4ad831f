"""The rows a method declares, rebuilt from ``f``, ``g`` and ``h`` (the reference side of ``qp_encodes_conditions``).

Not a property plugin: :func:`declared_rows` turns a method's ``row_meanings()`` (or its older
``paper_rows`` hook) at ``(x, t)`` into :class:`PaperRow` objects, each with the tolerance of its entries.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.rows import (
    CBF,
    CLF,
    HOCBF,
    Extra,
    Input,
    OffWhile,
    Row,
    SlackSign,
    Switched,
    as_gain,
    is_off,
    resolve_function,
)
from ptzcbf_bench.model.spec import SetFunction, Spec
from ptzcbf_bench.model.system import ControlAffineSystem
from ptzcbf_bench.verify.consistency import fd_directional
from ptzcbf_bench.verify.diagnose import fd_lie

__all__ = ["FD_RTOL", "HOW_TO_DECLARE", "HO_RTOL", "RTOL", "Declared", "PaperRow", "declared_rows", "paper_rows_for"]

RTOL = 1e-8
"""Relative tolerance of exact entries (input rows, slack signs, values of ``h``)."""
FD_RTOL = 1e-7
"""Relative tolerance of entries from first differences (plus 10x their error estimate)."""
HO_RTOL = 1e-5
"""Relative tolerance of entries from second derivatives (:class:`HOCBF`)."""

HOW_TO_DECLARE = (
    "declare what each row encodes (ptzcbf_bench.model.rows), e.g.\n"
    "    from ptzcbf_bench import CBF, input_rows, linear\n"
    "    def row_meanings(self): return {**input_rows(self.spec), 'cbf': CBF('h_s', alpha=linear(2.0))}"
)
"""The two-line example a method that declares nothing is shown."""


@dataclass
class PaperRow:
    """One row ``sum coefficients[v] z[v] <= rhs`` the method declares (``rhs = +inf``: switched off).

    ``tol`` holds each entry's absolute tolerance at factor 1 (``"rhs"`` for ``rhs``; missing:
    ``rtol`` of the entry); ``gain = (label, value, rest)`` with ``rhs = rest - value`` names the
    ``alpha(h, t)`` term of a condition row; ``function`` the spec function it is built from.
    """

    name: str
    reference: str
    coefficients: dict[str, float]
    rhs: float
    tol: dict[str, float] = field(default_factory=dict)
    rtol: float = RTOL
    gain: tuple[str, float, float] | None = None
    why: str = ""
    kind: str = "condition"
    function: SetFunction | None = None


@dataclass
class Declared:
    """The rows a method declares at ``(x, t)``: audited rows, the names declared as extra, where."""

    rows: list[PaperRow]
    extra: dict[str, str]
    audit_undeclared: bool = True
    where: str = ""


def _fields(system: ControlAffineSystem, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    return np.asarray(system.f(x), dtype=np.float64), np.asarray(system.g(x), dtype=np.float64).reshape(x.size, -1)


def _lie_fd(fn: SetFunction, x: FloatArray, fx: FloatArray, gx: FloatArray) -> tuple[float, Any, Any, Any, Any]:
    """``h``, ``L_f h`` and its error, ``L_g h`` (m,) and its errors (m,): central differences of ``h``."""
    lf, ef = fd_directional(fn.value, x, fx)
    lg = [fd_directional(fn.value, x, gx[:, j]) for j in range(gx.shape[1])]
    return float(fn.value(x)), lf, ef, np.array([p[0] for p in lg]), np.array([p[1] for p in lg])


def _u(system: ControlAffineSystem, values: FloatArray) -> dict[str, float]:
    return {n: float(v) for n, v in zip(system.input_names, np.ravel(values))}


def _reference(ref: Any, t: float) -> str:
    return str(ref(t)) if callable(ref) else str(ref)


def _condition(name: str, row: CBF | CLF, system: ControlAffineSystem, spec: Spec, x: FloatArray, t: float) -> PaperRow:
    """``L_f h + L_g h u + alpha(h, t) [+ gain_variable h] <= slack [* h]``, rebuilt from differences of ``h``."""
    fx, gx = _fields(system, x)
    fn = resolve_function(spec, row.function)
    h, lf, ef, lg, eg = _lie_fd(fn, x, fx, gx)
    coef = _u(system, lg)
    tol = {u: FD_RTOL * abs(v) + 10.0 * float(e) for (u, v), e in zip(coef.items(), eg)}
    gain = as_gain(row.alpha if isinstance(row, CBF) else row.rate)
    terms = [f"L_f {fn.name} + L_g {fn.name} u"]
    if isinstance(row, CBF) and row.gain_variable:
        coef[row.gain_variable], tol[row.gain_variable] = h, RTOL * abs(h)
        terms.append(f"{row.gain_variable} {fn.name}")
    a = gain(h, t) if gain is not None else 0.0
    if gain is not None:
        terms.append(f"alpha = {gain.label}")
    rhs_side = "0"
    if row.slack:
        scaled = isinstance(row, CLF) and row.slack_scaled
        coef[row.slack], tol[row.slack] = (-h, RTOL * abs(h)) if scaled else (-1.0, 0.0)
        rhs_side = f"{row.slack} {fn.name}" if scaled else row.slack
    pr = PaperRow(name, _reference(row.reference, t), coef, -lf - a, tol, rtol=FD_RTOL, function=fn)
    pr.tol["rhs"] = FD_RTOL * (abs(lf) + abs(a)) + 10.0 * ef
    pr.why = " + ".join(terms) + f" <= {rhs_side}"
    if gain is not None:
        pr.gain = (gain.label, a, -lf)
    if is_off(row, spec, x, t):
        sw = row.off_while
        if isinstance(sw, OffWhile):
            f_sw = resolve_function(spec, sw.function)
            why = f"the declared switch drops it: {f_sw.name} = {float(f_sw.value(x)):.6g} > {sw.label} = {sw.above:g}"
        else:
            why = "its declared switch turns it off here"
        pr.rhs, pr.why = np.inf, why
    return pr


def _hocbf(name: str, row: HOCBF, system: ControlAffineSystem, spec: Spec, x: FloatArray) -> PaperRow:
    """``L_f^2 h + L_g L_f h u + k1 L_f h + k0 h <= 0`` (second derivatives: differences of ``grad h . f``)."""
    fn = resolve_function(spec, row.function)
    fx, gx = _fields(system, x)
    dh = np.asarray(fn.grad(x), dtype=np.float64)
    h, lf = float(fn.value(x)), float(dh @ fx)
    lf_mag = float(np.abs(dh) @ np.abs(fx))

    def phi(z: FloatArray) -> FloatArray:
        return np.einsum("...i,...i->...", fn.grad(z), system.f(z))

    _, lf2, lglf = fd_lie(system, SetFunction(f"L_f {fn.name}", phi, phi), x)
    natural = abs(lf) + lf_mag  # |L_f h| at the scale its differences are taken at
    scale = 1.0 + float(np.max(np.abs(x)))
    k1, k0 = float(row.k1), float(row.k0)
    mag = np.abs(lglf) + natural * np.max(np.abs(gx), axis=0) / scale
    pr = PaperRow(name, _reference(row.reference, 0.0), _u(system, lglf), -lf2 - k1 * lf - k0 * h, rtol=HO_RTOL)
    pr.tol = {u: HO_RTOL * float(m) for u, m in zip(system.input_names, mag)}
    pr.tol["rhs"] = HO_RTOL * (abs(lf2) + k1 * lf_mag + abs(k0 * h) + natural * float(np.max(np.abs(fx))) / scale)
    pr.why = f"L_f^2 {fn.name} + L_g L_f {fn.name} u + k1 L_f {fn.name} + k0 {fn.name} <= 0 (k1 = {k1:g}, k0 = {k0:g})"
    pr.function = fn
    return pr


def _rebuild(name: str, row: Row, system: ControlAffineSystem, spec: Spec, x: FloatArray, t: float) -> PaperRow:
    if isinstance(row, Input):
        U = spec.inputs
        coef = _u(system, U.A_u[row.index])
        pr = PaperRow(name, row.reference, coef, float(U.b_u[row.index]), why="A_u u <= b_u", kind="input")
        pr.tol = {**{u: RTOL * abs(v) for u, v in coef.items()}, "rhs": RTOL * abs(float(U.b_u[row.index]))}
        return pr
    if isinstance(row, SlackSign):
        sgn = float(np.sign(row.sign)) or 1.0
        why = f"{'-' if sgn > 0 else ''}{row.variable} <= 0"
        return PaperRow(name, row.reference, {row.variable: -sgn}, 0.0, why=why, kind="sign")
    if isinstance(row, HOCBF):
        return _hocbf(name, row, system, spec, x)
    if isinstance(row, (CBF, CLF)):
        return _condition(name, row, system, spec, x, t)
    raise TypeError(f"row {name!r}: {row!r} is not a row meaning of ptzcbf_bench.model.rows")


def declared_rows(method: Method, x: FloatArray, t: float) -> Declared | None:
    """The rows ``method`` declares, rebuilt at ``(x, t)`` from ``f``, ``g`` and ``h``; None if it declares none."""
    x = np.asarray(x, dtype=np.float64)
    if callable(getattr(method, "paper_rows", None)):
        return Declared(_paper_rows_hook(method, x, t), {}, audit_undeclared=False)
    decl = method.row_meanings()
    if decl is None:
        return None
    spec, local, where = method.spec, float(t), ""
    if isinstance(decl, Switched):
        k, local = decl.select(float(t))
        spec, decl = decl.cases[int(k)]
        where = f" (segment {int(k) + 1}, local time {float(local):.6g} s)"
    rows, extra = [], {}
    for name, row in dict(decl).items():
        if isinstance(row, Extra):
            extra[str(name)] = row.purpose
            continue
        pr = _rebuild(str(name), row, method.system, spec, x, float(local))
        pr.why += where
        rows.append(pr)
    return Declared(rows, extra, where=where)


def _paper_rows_hook(method: Method, x: FloatArray, t: float) -> list[PaperRow]:
    """Rows from a method's ``paper_rows(x, t)`` hook (see the module docstring)."""
    out = []
    for name, spec in dict(method.paper_rows(x, t)).items():  # type: ignore[attr-defined]
        if spec is None:
            out.append(PaperRow(name, "the declared condition", {}, np.inf, why="declared switched off"))
            continue
        coef, rhs, *ref = spec
        c = {str(k): float(v) for k, v in dict(coef).items()}
        tol = {**{k: RTOL * abs(v) for k, v in c.items()}, "rhs": RTOL * abs(float(rhs))}
        out.append(PaperRow(str(name), str(ref[0]) if ref else "the declared condition", c, float(rhs), tol))
    return out


def paper_rows_for(method: Method, x: FloatArray, t: float) -> list[PaperRow] | None:
    """The declared rows at ``(x, t)`` (:func:`declared_rows`'s audited rows), or None."""
    d = declared_rows(method, x, t)
    return None if d is None else d.rows
