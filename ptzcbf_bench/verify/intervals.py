"""Rigorous real intervals for a user's numpy code: :class:`Iv`, a thin wrapper of python-flint's ``arb``.

Every Arb operation returns a ball guaranteed to contain the exact result (transcendental functions
included), which float intervals cannot promise without directed rounding. :class:`Iv` is what
numpy's object loops see (operators, and ``sqrt``, ``exp``, ``sin`` ... by name). Soundness guards:

- an :class:`Iv` has no ``float()``: code that converts the state to a float is not evaluable;
- a comparison whose truth differs across the ball raises :class:`Ambiguous` (callers split the box);
- ``x * x`` of one ball is its square (the constructors never share a non-degenerate ball);
- ``sqrt`` is taken on the part of the ball where it is defined (the float code gives NaN elsewhere).

Constants in the user's code are taken at their double values, so what is certified is the code as written.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from fractions import Fraction
from typing import Any

import numpy as np
from flint import arb, fmpq

__all__ = ["LOCK", "MAYBE", "Ambiguous", "Iv", "OrInf", "precision", "to_arb"]

LOCK = threading.RLock()
"""Guards process-wide state: python-flint's precision, numpy's patched creation functions."""


class Ambiguous(ArithmeticError):
    """A comparison (or truth value) of intervals that is true somewhere in them and false elsewhere."""


def to_arb(v: Any) -> arb:
    """The exact ``arb`` of a number (doubles and integers are exact; ``Iv`` gives its ball)."""
    if isinstance(v, Iv):
        return v.a
    if isinstance(v, arb):
        return v
    if isinstance(v, bool | np.bool_ | int | np.integer):
        return arb(int(v))
    if isinstance(v, float | np.floating):
        return arb(float(v))  # inf/nan become the indeterminate ball: sound
    if isinstance(v, Fraction):
        return arb(fmpq(v.numerator, v.denominator))
    raise TypeError(f"cannot use {type(v).__name__} in interval arithmetic")


def _sqr(a: arb) -> arb:
    if a >= 0 or a <= 0:
        return a * a
    top = a.abs_upper()
    return arb(0).union(top * top)


class Iv:
    """A real interval (an ``arb`` ball) for numpy object arrays; see the module docstring."""

    __slots__ = ("a",)
    __array_ufunc__ = None  # numpy scalars defer to our reflected operators

    def __init__(self, a: Any) -> None:
        self.a = to_arb(a)

    @staticmethod
    def hull(lo: float, hi: float) -> Iv:
        """The ball containing ``[lo, hi]`` (doubles)."""
        return Iv(arb(float(lo)).union(arb(float(hi))))

    def _bin(self, other: Any, fn: Callable[[arb, arb], arb]) -> Any:
        try:
            b = to_arb(other)
        except TypeError:
            return NotImplemented
        return Iv(fn(self.a, b))

    def __add__(self, o: Any) -> Any:
        return self._bin(o, lambda a, b: a + b)

    __radd__ = __add__

    def __sub__(self, o: Any) -> Any:
        return self._bin(o, lambda a, b: a - b)

    def __rsub__(self, o: Any) -> Any:
        return self._bin(o, lambda a, b: b - a)

    def __mul__(self, o: Any) -> Any:
        if o is self:
            return Iv(_sqr(self.a))
        return self._bin(o, lambda a, b: a * b)

    __rmul__ = __mul__

    def __truediv__(self, o: Any) -> Any:
        return self._bin(o, lambda a, b: a / b)

    def __rtruediv__(self, o: Any) -> Any:
        return self._bin(o, lambda a, b: b / a)

    def __pow__(self, o: Any) -> Any:
        if isinstance(o, int | np.integer) and not isinstance(o, bool):
            k = int(o)
            if k == 2 or (k > 0 and k % 2 == 0):
                return Iv(_sqr(self.a) ** (k // 2))
            if k < 0:
                return Iv(1 / (self ** (-k)).a)
            return Iv(self.a**k)
        if isinstance(o, float | np.floating) and float(o).is_integer() and abs(float(o)) < 2**31:
            return self ** int(o)
        return self._bin(o, lambda a, b: a**b)

    def __rpow__(self, o: Any) -> Any:
        return self._bin(o, lambda a, b: b**a)

    def __neg__(self) -> Iv:
        return Iv(-self.a)

    def __pos__(self) -> Iv:
        return self

    def __abs__(self) -> Iv:
        return Iv(abs(self.a))

    def sqrt(self) -> Iv:
        """On the part of the ball where it is defined (``x >= 0``; numpy gives NaN elsewhere).

        A ball hull ``[0, x]`` reaches a little below 0 (its radius is rounded up), and a sum
        of squares ``d . d`` is such a hull: without this its root would be indeterminate.
        """
        a = self.a
        if not a >= 0 and not a < 0:
            a = a.nonnegative_part()
        return Iv(a.sqrt())

    def conjugate(self) -> Iv:
        return self

    def square(self) -> Iv:
        return Iv(_sqr(self.a))

    def imin(self, o: Any) -> Iv:
        return Iv(self.a.min(to_arb(o)))

    def imax(self, o: Any) -> Iv:
        return Iv(self.a.max(to_arb(o)))

    def _cmp(self, o: Any, yes: Callable[[arb, arb], bool], no: Callable[[arb, arb], bool]) -> Any:
        try:
            b = to_arb(o)
        except TypeError:
            return NotImplemented
        if yes(self.a, b):
            return True
        if no(self.a, b):
            return False
        raise Ambiguous(f"comparison of {self.a} with {b} is not decided on this interval")

    def __lt__(self, o: Any) -> Any:
        return self._cmp(o, lambda a, b: a < b, lambda a, b: a >= b)

    def __le__(self, o: Any) -> Any:
        return self._cmp(o, lambda a, b: a <= b, lambda a, b: a > b)

    def __gt__(self, o: Any) -> Any:
        return self._cmp(o, lambda a, b: a > b, lambda a, b: a <= b)

    def __ge__(self, o: Any) -> Any:
        return self._cmp(o, lambda a, b: a >= b, lambda a, b: a < b)

    def __eq__(self, o: Any) -> Any:
        return self._cmp(o, lambda a, b: bool((a - b).is_zero()), lambda a, b: a != b)

    def __ne__(self, o: Any) -> Any:
        return self._cmp(o, lambda a, b: a != b, lambda a, b: bool((a - b).is_zero()))

    __hash__ = None  # type: ignore[assignment]

    def __bool__(self) -> bool:
        return bool(self.__ne__(0))

    def __float__(self) -> float:
        raise TypeError(
            "an interval has no single float value (code that converts the state to float cannot be "
            "evaluated on intervals)"
        )

    def __int__(self) -> int:
        raise TypeError("an interval has no single integer value")

    def bounds(self) -> tuple[float, float]:
        """Outward float bounds (``-inf, inf`` for an indeterminate ball)."""
        a = self.a
        if not a.is_finite():
            return -math.inf, math.inf
        la, ha = a.lower(), a.upper()
        lo, hi = float(la), float(ha)
        if arb(lo) > la:
            lo = math.nextafter(lo, -math.inf)
        if arb(hi) < ha:
            hi = math.nextafter(hi, math.inf)
        return lo, hi

    def __repr__(self) -> str:
        return f"Iv({self.a.str(radius=True)})"


def _unary(arb_name: str) -> Callable[[Iv], Iv]:
    def fn(self: Iv) -> Iv:
        return Iv(getattr(self.a, arb_name)())

    return fn


# numpy's object loops call these by their numpy names (arb's names, but for the inverse functions)
_SAME_NAME = ("exp", "expm1", "log", "log1p", "sin", "cos", "tan", "tanh", "sinh", "cosh")
for _name, _arb_name in [(n, n) for n in _SAME_NAME] + [("arctan", "atan"), ("arcsin", "asin"), ("arccos", "acos")]:
    setattr(Iv, _name, _unary(_arb_name))


class _Maybe:
    """The truth of a comparison that holds on part of an interval only (element of comparison arrays)."""

    __slots__ = ()

    def __bool__(self) -> bool:
        raise Ambiguous("a comparison is true on part of the interval only")

    def __repr__(self) -> str:
        return "MAYBE"


MAYBE = _Maybe()


class OrInf:
    """``value`` or ``+inf``: a row switched off (``b = +inf``, the Method convention) on part of a box only.

    A feasibility proof must satisfy the row with ``value``; an infeasibility proof must drop it.
    No arithmetic is defined on it (code that computes with it is not evaluable on the box).
    """

    __slots__ = ("value",)

    def __init__(self, value: Any) -> None:
        self.value = value

    def __repr__(self) -> str:
        return f"OrInf({self.value!r})"


@contextmanager
def precision(bits: int) -> Iterator[None]:
    """Arb's working precision (bits) inside the block (python-flint's context is global)."""
    import flint

    with LOCK:
        old = flint.ctx.prec
        flint.ctx.prec = int(bits)
        try:
            yield
        finally:
            flint.ctx.prec = old
