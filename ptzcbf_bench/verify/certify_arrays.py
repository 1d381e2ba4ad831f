"""Unchanged numpy code on boxes: :class:`IntervalArray` (object arrays of :class:`~ptzcbf_bench.verify.intervals.Iv`).

The state is an :class:`IntervalArray` (B, n), one row per box (:func:`box_array`, :func:`point_array`).
Ufuncs and numpy functions keep results interval arrays, with ``maximum``/``minimum``/``clip`` taken as
intervals and comparisons certain or :data:`~ptzcbf_bench.verify.intervals.MAYBE` (``where`` then takes
the hull of both branches). Inside :func:`interval_mode`, numpy's creation functions (``np.zeros``,
``np.asarray`` ...) return interval arrays where they would return floating ones, so code that fills
``np.empty(shape)`` evaluates as written; the patch is process-wide while open (under a lock), and code
that imported ``from numpy import zeros`` keeps the float version (not evaluable).
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from fractions import Fraction
from typing import Any

import numpy as np
from flint import arb

from ptzcbf_bench.verify.intervals import LOCK, MAYBE, Ambiguous, Iv, OrInf, _Maybe

__all__ = ["IntervalArray", "box_array", "interval_mode", "point_array"]

_FLOAT_KINDS = "fc"


def _floating(dtype: Any) -> bool:
    if dtype is None or dtype is object:
        return True
    try:
        return np.dtype(dtype).kind in _FLOAT_KINDS + "O"
    except TypeError:
        return False


def _to_iv(v: Any) -> Any:
    if isinstance(v, Iv | OrInf | _Maybe):
        return v
    if isinstance(v, arb):
        return Iv(v)
    if isinstance(v, float | np.floating) and not math.isfinite(float(v)):
        return float(v)  # +inf marks a switched-off row: keep it readable as a float
    if isinstance(v, int | float | np.integer | np.floating | Fraction) and not isinstance(v, bool | np.bool_):
        return Iv(v)
    return v


_TO_IV = np.frompyfunc(_to_iv, 1, 1)


def _objects(a: Any) -> Any:
    """A plain object ndarray (or scalar) of :class:`Iv` for any numeric input."""
    if isinstance(a, IntervalArray):
        return a.view(np.ndarray)
    if isinstance(a, np.ndarray):
        if a.dtype.kind == "b":
            return a
        out = _TO_IV(a) if a.size else _ORIG["array"](a, dtype=object)
        return _ORIG["asarray"](out, dtype=object)
    if isinstance(a, list | tuple):
        return _objects(_ORIG["array"](a, dtype=object))
    return _scalar(_to_iv(a))


def _scalar(v: Any) -> Any:
    """A 0-d object array holding ``v`` (ufuncs refuse a bare :class:`Iv`, by design)."""
    arr = _ORIG["empty"]((), dtype=object)
    arr[()] = v
    return arr


def _wrap(res: Any) -> Any:
    if isinstance(res, np.ndarray) and res.dtype == object and not isinstance(res, IntervalArray):
        return _objects(res).view(IntervalArray)
    if isinstance(res, tuple):
        return tuple(_wrap(r) for r in res)
    if isinstance(res, list):
        return [_wrap(r) for r in res]
    return res


def _extreme(a: Any, b: Any, lowest: bool) -> Any:
    """Interval min/max (``+inf`` in a minimum and ``-inf`` in a maximum are neutral)."""
    a, b = _to_iv(a), _to_iv(b)
    neutral = math.inf if lowest else -math.inf
    if isinstance(b, float) and b == neutral:
        return a
    if isinstance(a, float) and a == neutral:
        return b
    if not isinstance(a, Iv):
        a, b = b, a
    if not isinstance(a, Iv):
        return min(a, b) if lowest else max(a, b)
    return a.imin(b) if lowest else a.imax(b)


def _isfinite(a: Any) -> bool:
    if isinstance(a, Iv):
        if a.a.is_finite():
            return True
        raise Ambiguous("finiteness of an unbounded interval")
    return bool(np.isfinite(a))


def _compare(op: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
    def cmp(a: Any, b: Any) -> Any:
        try:
            return bool(op(a, b))
        except Ambiguous:
            return MAYBE

    return cmp


_OPS = {np.less: operator.lt, np.less_equal: operator.le, np.greater: operator.gt, np.greater_equal: operator.ge}
_OPS.update({np.equal: operator.eq, np.not_equal: operator.ne})
_COMPARISONS: dict[Any, Any] = {uf: np.frompyfunc(_compare(op), 2, 1) for uf, op in _OPS.items()}


def _hull(x: Any, y: Any) -> Any:
    """Both branches of a ``where`` whose condition is :data:`MAYBE`: their hull."""
    x, y = _to_iv(x), _to_iv(y)
    for inf, other in ((x, y), (y, x)):
        if isinstance(inf, float) and inf == math.inf and isinstance(other, Iv):
            return OrInf(other)
    if isinstance(x, Iv) and isinstance(y, Iv):
        return Iv(x.a.union(y.a))
    raise Ambiguous(f"where() with an undecided condition between {x!r} and {y!r}")


def _where3(c: Any, x: Any, y: Any) -> Any:
    if c is MAYBE:
        return _hull(x, y)
    return x if c else y


_WHERE = np.frompyfunc(_where3, 3, 1)


_IMIN = np.frompyfunc(functools.partial(_extreme, lowest=True), 2, 1)
_IMAX = np.frompyfunc(functools.partial(_extreme, lowest=False), 2, 1)
_SPECIAL: dict[Any, Any] = {
    np.minimum: _IMIN,
    np.fmin: _IMIN,
    np.maximum: _IMAX,
    np.fmax: _IMAX,
    np.isfinite: np.frompyfunc(_isfinite, 1, 1),
}


class IntervalArray(np.ndarray):
    """An object ndarray of :class:`Iv` that stays one through ufuncs, numpy functions and assignment."""

    def __setitem__(self, key: Any, value: Any) -> None:
        if isinstance(value, np.ndarray | list | tuple):
            value = _objects(value)
            if isinstance(value, np.ndarray) and value.shape == ():
                value = value[()]
        else:
            value = _to_iv(value)  # a scalar: never a 0-d array as the element itself
        super().__setitem__(key, value)

    def __array_ufunc__(self, ufunc: Any, method: str, *inputs: Any, out: Any = None, **kwargs: Any) -> Any:
        args = [_objects(a) for a in inputs]
        if getattr(ufunc, "__name__", "") == "clip":
            return _wrap(_SPECIAL[np.minimum](_SPECIAL[np.maximum](args[0], args[1]), args[2]))
        if ufunc in _COMPARISONS and method == "__call__":
            res = _COMPARISONS[ufunc](*args, **kwargs)
            flat = res.reshape(-1) if isinstance(res, np.ndarray) else [res]
            if any(v is MAYBE for v in flat):
                return _ORIG["asarray"](res, dtype=object).view(IntervalArray)
            return _ORIG["asarray"](res, dtype=bool)
        impl = _SPECIAL.get(ufunc, ufunc)
        res = getattr(impl, method)(*args, **kwargs)
        if ufunc is np.isfinite:
            res = _ORIG["asarray"](res, dtype=bool)
        if out is not None:
            target = out[0] if isinstance(out, tuple) else out
            target[...] = res
            return target
        if isinstance(res, np.ndarray) and res.dtype == object and res.shape == () and method != "at":
            res = res[()]
        return _wrap(res)

    def __array_function__(self, func: Any, types: Any, args: Any, kwargs: Any) -> Any:
        if func is np.where and len(args) == 3 and not kwargs:
            cond = _unwrap(args[0])
            if isinstance(cond, np.ndarray) and cond.dtype == object:
                return _wrap(_WHERE(cond, *(_objects(a) for a in args[1:])))
        # the implementation sees the interval arrays themselves: its ufunc calls (``np.max`` is
        # ``maximum.reduce``) come back to ``__array_ufunc__`` with their interval meaning
        return _wrap(super().__array_function__(func, types, args, kwargs))


def _unwrap(obj: Any) -> Any:
    if isinstance(obj, IntervalArray):
        return obj.view(np.ndarray)
    if isinstance(obj, tuple):
        return tuple(_unwrap(o) for o in obj)
    if isinstance(obj, list):
        return [_unwrap(o) for o in obj]
    if isinstance(obj, dict):
        return {k: _unwrap(v) for k, v in obj.items()}
    return obj


def _filled(shape: Any, value: Any) -> IntervalArray:
    arr = _ORIG["empty"](shape, dtype=object)
    arr.fill(_to_iv(value) if value is not None else None)
    return arr.view(IntervalArray)


def _has_interval(a: Any) -> bool:
    if isinstance(a, IntervalArray | Iv):
        return True
    if isinstance(a, np.ndarray):
        return a.dtype == object
    if isinstance(a, list | tuple):
        return any(_has_interval(v) for v in a)
    return False


# -- interval mode: numpy's creation functions make interval arrays -----------------------------------
_NAMES = (
    "empty", "zeros", "ones", "full", "eye", "identity", "empty_like", "zeros_like", "ones_like", "full_like",
    "broadcast_to", "array", "asarray", "asanyarray", "ascontiguousarray",
)  # fmt: skip
_ORIG: dict[str, Any] = {name: getattr(np, name) for name in _NAMES}
_DEPTH = [0]


def _made(name: str, fill: Any) -> Callable[..., Any]:
    orig = _ORIG[name]

    def make(shape: Any, *args: Any, dtype: Any = None, **kw: Any) -> Any:
        if name == "full":
            fill_value, args = args[0] if args else kw.pop("fill_value"), args[1:]
            if args:
                dtype, args = args[0], args[1:]
        elif args:
            dtype, args = args[0], args[1:]
        if not _floating(dtype):
            return orig(shape, *args, dtype=dtype, **kw) if name != "full" else orig(shape, fill_value, dtype, **kw)
        return _filled(shape, fill_value if name == "full" else fill)

    return make


def _made_like(name: str, fill: Any) -> Callable[..., Any]:
    orig = _ORIG[name]

    def make(proto: Any, *args: Any, dtype: Any = None, shape: Any = None, **kw: Any) -> Any:
        fill_value = None
        if name == "full_like":
            fill_value, args = args[0] if args else kw.pop("fill_value"), args[1:]
        if args:
            dtype, args = args[0], args[1:]
        kind = dtype if dtype is not None else getattr(_ORIG["asarray"](proto), "dtype", None)
        if not _floating(kind):
            extra = (fill_value,) if name == "full_like" else ()
            return orig(proto, *extra, *args, dtype=dtype, shape=shape, **kw)
        return _filled(np.shape(proto) if shape is None else shape, fill_value if name == "full_like" else fill)

    return make


def _eye(N: int, M: int | None = None, k: int = 0, dtype: Any = None, **kw: Any) -> Any:
    res = _ORIG["eye"](N, M, k, dtype=float if _floating(dtype) else dtype, **kw)
    return _objects(res).view(IntervalArray) if _floating(dtype) else res


def _identity(n: int, dtype: Any = None, **kw: Any) -> Any:
    return _eye(n, dtype=dtype, **kw)


def _broadcast_to(array: Any, shape: Any, subok: bool = False) -> Any:
    base = _ORIG["asarray"](array) if not isinstance(array, np.ndarray) else array
    if base.dtype.kind in _FLOAT_KINDS + "O" or _has_interval(array):
        obj = _objects(array if isinstance(array, np.ndarray) else base)
        return _ORIG["broadcast_to"](obj, shape).view(IntervalArray)
    return _ORIG["broadcast_to"](array, shape, subok=subok)


def _converter(name: str) -> Callable[..., Any]:
    orig = _ORIG[name]

    def convert(a: Any, dtype: Any = None, *args: Any, **kw: Any) -> Any:
        if _floating(dtype):
            res = orig(a, None, *args, **kw) if not _has_interval(a) else _ORIG["array"](a, dtype=object)
            if res.dtype.kind in _FLOAT_KINDS + "O":
                return _objects(res).view(IntervalArray)
            return res if dtype is None else orig(a, dtype, *args, **kw)
        return orig(a, dtype, *args, **kw)

    return convert


def _patches() -> dict[str, Any]:
    p: dict[str, Any] = {n: _made(n, v) for n, v in (("empty", None), ("zeros", 0), ("ones", 1), ("full", None))}
    p.update({n: _made_like(n, v) for n, v in (("empty_like", None), ("zeros_like", 0), ("ones_like", 1))})
    p["full_like"] = _made_like("full_like", None)
    p.update(eye=_eye, identity=_identity, broadcast_to=_broadcast_to)
    p.update({n: _converter(n) for n in ("array", "asarray", "asanyarray", "ascontiguousarray")})
    return p


_PATCHES = _patches()


@contextmanager
def interval_mode() -> Iterator[None]:
    """While open, numpy's creation functions return :class:`IntervalArray` for floating arrays.

    Re-entrant; process-wide (a lock keeps two threads from interleaving the patch).
    """
    with LOCK:
        if _DEPTH[0] == 0:
            for name, fn in _PATCHES.items():
                setattr(np, name, fn)
        _DEPTH[0] += 1
        try:
            yield
        finally:
            _DEPTH[0] -= 1
            if _DEPTH[0] == 0:
                for name, fn in _ORIG.items():
                    setattr(np, name, fn)


def box_array(lower: Any, upper: Any) -> IntervalArray:
    """Interval array of the boxes ``lower <= x <= upper`` (each (..., n), doubles); one fresh ball each."""
    lo = _ORIG["asarray"](lower, dtype=np.float64)
    hi = _ORIG["asarray"](upper, dtype=np.float64)
    out = _ORIG["empty"](lo.shape, dtype=object)
    flat = out.reshape(-1)
    for i, (a, b) in enumerate(zip(lo.reshape(-1).tolist(), hi.reshape(-1).tolist())):
        flat[i] = Iv.hull(a, b)
    return out.view(IntervalArray)


def point_array(x: Any) -> IntervalArray:
    """Interval array of exact points (doubles, or ``arb``/``Iv`` values)."""
    arr = _ORIG["asarray"](x, dtype=object) if not isinstance(x, np.ndarray) or x.dtype == object else x
    return _objects(arr).view(IntervalArray)
