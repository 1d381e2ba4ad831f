"""Declared row meanings: what each row of a method's QP encodes, as data.

A method says what its rows mean with :meth:`~ptzcbf_bench.model.method.Method.row_meanings`, a
mapping from QP row name to one of the kinds below; the property ``qp_encodes_conditions`` rebuilds
every declared row from ``f``, ``g`` and ``h`` by finite differences and compares it with the QP.

Conventions (the paper's): ``h <= 0`` is inside, ``L_f h = dh/dx f``, ``L_g h = dh/dx g``.

==================  =========================================================================
kind                the row it declares (``z`` = the QP's variables, ``u`` the inputs)
==================  =========================================================================
:class:`CBF`        ``L_f h + L_g h u + alpha(h, t) + gain_variable * h <= slack``
:class:`CLF`        ``L_f V + L_g V u + rate(V, t) <= slack * (1 or V)``
:class:`HOCBF`      ``L_f^2 h + L_g L_f h u + k1 L_f h + k0 h <= 0`` (relative degree 2)
:class:`Input`      row ``i`` of the spec's input set, ``A_u[i] u <= b_u[i]``
:class:`SlackSign`  ``-sign * z[variable] <= 0`` (a slack's declared sign)
:class:`Extra`      any other row, with its purpose (not audited; declared, so not a finding)
==================  =========================================================================

``alpha`` and ``rate`` are :class:`Gain` objects (:func:`linear`, :func:`cubic`, :func:`signed_power`,
:func:`prescribed_time`, :func:`fixed_time`) or plain callables ``(h, t) -> float``; a switched-off row
(``b = +inf``) declares when with ``off_while``; rows over a time-selected sub-spec are :class:`Switched`.
Example: see :meth:`~ptzcbf_bench.model.method.Method.row_meanings`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.spec import SetFunction, Spec

__all__ = [
    "CBF",
    "CLF",
    "HOCBF",
    "Extra",
    "Gain",
    "Input",
    "OffWhile",
    "Row",
    "SlackSign",
    "Switched",
    "cubic",
    "fixed_time",
    "input_rows",
    "linear",
    "prescribed_time",
    "resolve_function",
    "signed_power",
]


@dataclass(frozen=True)
class Gain:
    """A declared ``alpha(h, t)``: a callable of the function's value and time, with a label.

    Attributes
    ----------
    label : str
        How causes print it (``"1000 h min(T/(T - t), 1e4)"``).
    fn : callable
        ``(h, t) -> alpha`` on floats.
    time_varying : bool
        Whether ``fn`` depends on ``t`` (causes then print the gain the row implies).
    """

    label: str
    fn: Callable[[float, float], float]
    time_varying: bool = False

    def __call__(self, h: float, t: float) -> float:
        return float(self.fn(float(h), float(t)))


AlphaLike = Gain | Callable[[float, float], float]


def as_gain(alpha: AlphaLike | None) -> Gain | None:
    """``alpha`` as a :class:`Gain` (a plain callable gets its ``__name__`` as label)."""
    if alpha is None or isinstance(alpha, Gain):
        return alpha
    if not callable(alpha):
        raise InvalidArgument("alpha", alpha, "expected a Gain or a callable (h, t) -> float")
    return Gain(getattr(alpha, "__name__", repr(alpha)), alpha, time_varying=True)


def linear(gamma: float) -> Gain:
    """``alpha(h, t) = gamma h`` (class-K, exponential)."""
    g = float(gamma)
    return Gain(f"{g:g} h", lambda h, t: g * h)


def cubic(gamma: float) -> Gain:
    """``alpha(h, t) = gamma h^3`` (the reciprocal barrier in zeroing form)."""
    g = float(gamma)
    return Gain(f"{g:g} h^3", lambda h, t: g * h**3)


def signed_power(gamma: float, rho: float) -> Gain:
    """``alpha(h, t) = gamma sign(h) |h|^rho`` (finite-time class-K)."""
    g, r = float(gamma), float(rho)
    return Gain(f"{g:g} sign(h)|h|^{r:g}", lambda h, t: g * math.copysign(abs(h) ** r, h) if h != 0.0 else 0.0)


def prescribed_time(gamma1: float, T: float, cap: float = math.inf, gamma2: float | None = None) -> Gain:
    """``gamma1 h min(T/(T - t), cap)`` for ``t < T``, ``gamma2 h`` after (default ``gamma1``): eq. (28c)/(28d)."""
    g1, TT, c = float(gamma1), float(T), float(cap)
    g2 = g1 if gamma2 is None else float(gamma2)

    def fn(h: float, t: float) -> float:
        return g1 * h * min(TT / (TT - t), c) if t < TT else g2 * h

    cap_txt = "" if math.isinf(c) else f", {c:g}"
    return Gain(f"{g1:g} h min(T/(T - t){cap_txt}) for t < T = {TT:g}, {g2:g} h after", fn, time_varying=True)


def fixed_time(alpha1: float, alpha2: float, mu: float) -> Gain:
    """``alpha1 max(0, V)^(1 + 1/mu) + alpha2 max(0, V)^(1 - 1/mu)`` (the fixed-time CLF rate)."""
    a1, a2, m = float(alpha1), float(alpha2), float(mu)

    def fn(h: float, t: float) -> float:
        v = max(h, 0.0)
        return float(a1 * v ** (1.0 + 1.0 / m) + a2 * v ** (1.0 - 1.0 / m))

    return Gain(f"{a1:g} V+^(1+1/{m:g}) + {a2:g} V+^(1-1/{m:g})", fn)


@dataclass(frozen=True)
class OffWhile:
    """The row is switched off (``b = +inf``) while ``function(x) > above``; ``label`` names the threshold."""

    function: str
    above: float
    label: str = "the threshold"

    def __call__(self, fn: SetFunction, x: Any) -> bool:
        return bool(float(fn.value(x)) > self.above)


Switch = OffWhile | Callable[[Any, float], bool] | None
Reference = str | Callable[[float], str]
"""Where a condition comes from: text, or ``t -> text`` (``"(28c)"`` before ``T``, ``"(28d)"`` after)."""


@dataclass(frozen=True)
class CBF:
    """``L_f h + L_g h u + alpha(h, t) + gain_variable * h <= slack`` on the spec function ``function``.

    Attributes
    ----------
    function : str
        ``"h_s"`` / ``"safe"`` or ``"h_g"`` / ``"goal"`` (the spec's functions, by name or role).
    alpha : Gain or callable, optional
        ``(h, t) -> alpha``; None: no such term.
    gain_variable : str, optional
        A QP variable multiplying ``h`` (an adaptive gain: ``pt_zcbf``'s ``delta2``).
    slack : str, optional
        A QP variable on the right-hand side (coefficient -1 in the row).
    off_while : OffWhile or callable, optional
        When the row is switched off.
    reference : str or callable
        Where the condition comes from (causes name it); a callable ``t -> str`` may name it per time.
    """

    function: str = "h_s"
    alpha: AlphaLike | None = None
    gain_variable: str | None = None
    slack: str | None = None
    off_while: Switch = None
    reference: Reference = "the declared CBF condition"


@dataclass(frozen=True)
class CLF:
    """``L_f V + L_g V u + rate(V, t) <= slack * (V if slack_scaled else 1)`` on the spec function ``function``.

    Attributes
    ----------
    function : str
        ``"h_g"`` / ``"goal"`` by default.
    rate : Gain or callable
        ``(V, t) -> rate`` (:func:`linear` ``c``, :func:`prescribed_time`, :func:`fixed_time`).
    slack : str, optional
        The relaxing QP variable (``delta1``).
    slack_scaled : bool
        The slack multiplies ``V`` (the fixed-time CLF's ``delta1 V``).
    off_while : OffWhile or callable, optional
        When the row is switched off.
    reference : str or callable
        As :class:`CBF`'s.
    """

    function: str = "h_g"
    rate: AlphaLike | None = None
    slack: str | None = None
    slack_scaled: bool = False
    off_while: Switch = None
    reference: Reference = "the declared CLF condition"


@dataclass(frozen=True)
class HOCBF:
    """``L_f^2 h + L_g L_f h u + k1 L_f h + k0 h <= 0`` (exponential CBF for relative degree 2)."""

    function: str = "h_s"
    k1: float = 0.0
    k0: float = 0.0
    reference: str = "the declared exponential CBF condition"


@dataclass(frozen=True)
class Input:
    """Row ``index`` of the spec's input set: ``A_u[index] u <= b_u[index]``."""

    index: int
    reference: str = "u in U"


@dataclass(frozen=True)
class SlackSign:
    """``-sign * z[variable] <= 0``: the variable's declared sign (``sign = +1``: ``z >= 0``)."""

    variable: str
    sign: float = 1.0
    reference: str = "the declared slack sign"


@dataclass(frozen=True)
class Extra:
    """A row the claim does not know, declared with its purpose (not audited, not a finding)."""

    purpose: str


Row = CBF | CLF | HOCBF | Input | SlackSign | Extra


@dataclass(frozen=True)
class Switched:
    """Rows that depend on a time-selected sub-spec (waypoint segments).

    Attributes
    ----------
    select : callable
        ``t -> (k, local_t)``: the active case and the time its rows are read at.
    cases : sequence of (Spec, mapping)
        Per case, the spec its functions resolve against and its row meanings.
    """

    select: Callable[[float], tuple[int, float]]
    cases: Sequence[tuple[Spec, Mapping[str, Row]]] = field(default_factory=tuple)


def input_rows(spec: Spec, reference: str = "u in U") -> dict[str, Input]:
    """Every row of ``spec.inputs`` by its name, declared as :class:`Input`."""
    return {name: Input(i, reference) for i, name in enumerate(spec.inputs.row_names)}


def resolve_function(spec: Spec, name: str) -> SetFunction:
    """The spec's function ``name``: ``"safe"``/``"goal"`` or a function's own name (``"h_s"``)."""
    if name in ("safe", "goal"):
        return spec.safe if name == "safe" else spec.goal
    for fn in (spec.safe, spec.goal):
        if fn.name == name:
            return fn
    raise InvalidArgument("function", name, f"no spec function {name!r} (the spec has {spec.goal.name!r}, "
                          f"{spec.safe.name!r}; or say 'safe' / 'goal')")  # fmt: skip


def is_off(row: CBF | CLF, spec: Spec, x: Any, t: float) -> bool:
    """Whether ``row``'s declared switch turns it off at ``(x, t)``."""
    sw = row.off_while
    if sw is None:
        return False
    if isinstance(sw, OffWhile):
        return sw(resolve_function(spec, sw.function), x)
    return bool(sw(np.asarray(x, dtype=np.float64), float(t)))
