"""numpy while a trace runs: object arrays from the constructors, nodes from ``max``/``min``/``sign``.

:func:`tracing` replaces a few numpy functions (under a lock, restored after) so that a
system written the README's way traces as it is: ``np.zeros`` / ``np.empty`` / ``np.eye`` ...
return object arrays, ``np.asarray(x, dtype=float)`` keeps a symbolic ``x``, ``np.maximum``,
``np.minimum``, ``np.max``, ``np.min``, ``np.sign``, ``np.arctan2`` record nodes, and
``np.where`` (a branch on the state) raises :class:`~ptzcbf_bench.engine.codegen.TraceError`;
``math.sin``, ``math.cos``, ``math.exp`` ... (looked up on the module at call time) record nodes too.
Other threads calling those functions during a trace (milliseconds, at a run's plan) would see
the patched versions, which behave as numpy's on numeric input.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np

from ptzcbf_bench.engine.codegen import Graph, Sym, TraceError

__all__ = ["tracing"]

_LOCK = threading.RLock()
_ACTIVE: list[Graph] = []


def _is_obj(a: Any) -> bool:
    return isinstance(a, Sym) or (isinstance(a, np.ndarray) and a.dtype == object)


def _pair(op: str, a: Any, b: Any) -> Any:
    g = _ACTIVE[-1]
    A, B = np.broadcast_arrays(_ORIG["asarray"](a, dtype=object), _ORIG["asarray"](b, dtype=object))
    out = _ORIG["empty"](A.shape, dtype=object)
    for ix in np.ndindex(A.shape):
        out[ix] = g.node(op, g.lift(A[ix]).idx, g.lift(B[ix]).idx)
    return out if out.ndim else out[()]


_ORIG: dict[str, Any] = {}
"""numpy's own functions while a trace patches them."""


def _ctor(name: str) -> Any:
    """``np.zeros``, ``np.ones``, ``np.empty`` (and ``*_like``) making object arrays."""
    fill = {"zeros": 0.0, "zeros_like": 0.0, "ones": 1.0, "ones_like": 1.0}.get(name)

    def make(*args: Any, **kw: Any) -> Any:
        kw.pop("dtype", None)
        arr = _ORIG[name](*args, **kw, dtype=object)
        arr[...] = fill
        return arr

    return make


def _t_asarray(a: Any, dtype: Any = None, **kw: Any) -> Any:
    if _is_obj(a) or (
        isinstance(a, list | tuple) and any(_is_obj(v) for v in np.ravel(_ORIG["array"](a, dtype=object)))
    ):
        return _ORIG["array"](a, dtype=object)
    return _ORIG["asarray"](a, dtype=dtype, **kw)


def _t_array(a: Any, dtype: Any = None, **kw: Any) -> Any:
    if _is_obj(a) or isinstance(a, list | tuple):
        obj = _ORIG["array"](a, dtype=object, **{k: v for k, v in kw.items() if k == "copy"})
        if any(isinstance(v, Sym) for v in np.ravel(obj)):
            return obj
    return _ORIG["array"](a, dtype=dtype, **kw)


def _reducer(op: str, name: str) -> Any:
    """``np.max``-like reductions over object arrays as chains of ``max``/``min`` nodes."""

    def red(a: Any, axis: Any = None, keepdims: bool = False, **kw: Any) -> Any:
        if not _is_obj(a):
            return _ORIG[name](a, axis=axis, keepdims=keepdims, **kw)
        arr = _ORIG["asarray"](a, dtype=object)
        ax = tuple(range(arr.ndim)) if axis is None else ((axis,) if isinstance(axis, int) else tuple(axis))
        ax = tuple(x % arr.ndim for x in ax)
        moved = np.moveaxis(arr, ax, tuple(range(-len(ax), 0)))
        flat = moved.reshape(*moved.shape[: arr.ndim - len(ax)], -1)
        out = flat[..., 0]
        for k in range(1, flat.shape[-1]):
            out = _pair(op, out, flat[..., k])
        if keepdims:
            out = np.expand_dims(_ORIG["asarray"](out, dtype=object), ax)
        return out

    return red


def _binary(op: str, name: str) -> Any:
    """``np.maximum``, ``np.minimum``, ``np.arctan2``: nodes on object input, numpy's otherwise."""

    def fn(a: Any, b: Any, *args: Any, **kw: Any) -> Any:
        return _pair(op, a, b) if _is_obj(a) or _is_obj(b) else _ORIG[name](a, b, *args, **kw)

    return fn


def _t_where(cond: Any, *ab: Any) -> Any:
    raise TraceError("np.where on a condition of the state (write it with np.maximum/np.minimum)")


def _t_sign(a: Any, *args: Any, **kw: Any) -> Any:
    if not _is_obj(a):
        return _ORIG["sign"](a, *args, **kw)
    if isinstance(a, Sym):
        return a.sign()
    return np.vectorize(lambda v: v.sign() if isinstance(v, Sym) else float(_ORIG["sign"](v)), otypes=[object])(a)


def _patched() -> dict[str, Any]:
    """The numpy functions replaced while tracing (object arrays; select nodes for max/min)."""
    new: dict[str, Any] = {n: _ctor(n) for n in ("zeros", "ones", "empty", "zeros_like", "ones_like", "empty_like")}
    new["eye"] = lambda *a, **kw: _as_obj(_ORIG["eye"](*a, **kw))
    new["identity"] = lambda *a, **kw: _as_obj(_ORIG["identity"](*a, **kw))
    new["full"] = lambda shape, value, **kw: _ORIG["full"](shape, value, dtype=object)
    new.update(asarray=_t_asarray, array=_t_array, where=_t_where, sign=_t_sign)
    new.update(
        maximum=_binary("max", "maximum"), minimum=_binary("min", "minimum"), arctan2=_binary("atan2", "arctan2")
    )
    new.update(max=_reducer("max", "max"), min=_reducer("min", "min"))
    new.update(amax=_reducer("max", "amax"), amin=_reducer("min", "amin"))
    return new


_MATH = {"sin": "sin", "cos": "cos", "tan": "tan", "exp": "exp", "tanh": "tanh", "sinh": "sinh", "cosh": "cosh",
         "atan": "arctan", "fabs": "abs"}  # fmt: skip
"""``math`` functions recorded as nodes on a symbolic argument (those raising only on overflow or
``inf``, where the compiled kernel gives ``inf`` or NaN instead)."""
_MATH_ORIG: dict[str, Any] = {}


def _math_fn(name: str, op: str) -> Any:
    orig = _MATH_ORIG[name]

    def fn(v: Any) -> Any:
        return v.g.node(op, v.idx) if isinstance(v, Sym) else orig(v)

    return fn


def _math_atan2(y: Any, x: Any) -> Any:
    if isinstance(y, Sym) or isinstance(x, Sym):
        g = y.g if isinstance(y, Sym) else x.g
        return g.node("atan2", g.lift(y).idx, g.lift(x).idx)
    return _MATH_ORIG["atan2"](y, x)


def _as_obj(a: np.ndarray) -> np.ndarray:
    out = _ORIG["empty"](a.shape, dtype=object)
    out[...] = a
    return out


@contextlib.contextmanager
def tracing(g: Graph) -> Iterator[Graph]:
    """numpy's constructors and selections patched for tracing into ``g`` (one trace at a time)."""
    with _LOCK:
        names: tuple[str, ...] = ("zeros", "ones", "empty", "zeros_like", "ones_like", "empty_like", "eye")
        names += (
            "identity",
            "full",
            "asarray",
            "array",
            "maximum",
            "minimum",
            "where",
            "sign",
            "arctan2",
            "max",
            "min",
            "amax",
            "amin",
        )
        orig = {n: getattr(np, n) for n in names}
        _ORIG.clear()
        _ORIG.update(orig)
        _MATH_ORIG.clear()
        _MATH_ORIG.update({n: getattr(math, n) for n in (*_MATH, "atan2")})
        new = _patched()
        _ACTIVE.append(g)
        try:
            for n, fn in new.items():
                setattr(np, n, fn)
            for n, op in _MATH.items():
                setattr(math, n, _math_fn(n, op))
            math.atan2 = _math_atan2
            with np.errstate(all="ignore"):
                yield g
        finally:
            for n, fn in orig.items():
                setattr(np, n, fn)
            for n, fn in _MATH_ORIG.items():
                setattr(math, n, fn)
            _ACTIVE.pop()
