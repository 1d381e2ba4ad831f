"""numpy while a trace runs: object arrays from the constructors, nodes from comparisons and selections.

:func:`tracing` lets code written the README's way (``out = np.zeros(...)``, ``np.where``,
``np.minimum``, ``t < T``) run on symbolic input as it is:

- numpy's constructors (``np.zeros``, ``np.empty``, ``np.eye``, ``np.broadcast_to`` ...) return
  object arrays (:class:`TracedArray`), and ``np.asarray(x, dtype=float)`` keeps a symbolic ``x``;
- a comparison of traced values (``x[..., 0] > 0``, ``t < T``) is a :class:`~ptzcbf_bench.engine.codegen.Cond`,
  on a bare node or elementwise on a :class:`TracedArray`; ``np.where`` on it records ``sel`` nodes;
- ``np.maximum``, ``np.minimum``, ``np.clip``, ``np.max``, ``np.min``, ``np.sign``, ``np.arctan2``
  record nodes; ``math.sin``, ``math.cos``, ``math.exp`` ... (looked up on the module at call time) too.

A branch in Python on a comparison (``if x[0] > 0``), ``float(x)`` or an unknown function raises
:class:`~ptzcbf_bench.engine.codegen.TraceError`, and :func:`trace_site` names the line.

**Threads.** The names above are module attributes of ``numpy`` and ``math``, so for the duration of
a trace (milliseconds, at a run's plan; one trace at a time, under a lock) they are wrappers. Each
wrapper checks which thread calls it: only the tracing thread gets the tracing behaviour; any other
thread gets numpy's own function, unchanged (``tests/test_codegen_methods.py`` runs a thread calling
``np.zeros`` and ``np.maximum`` throughout traces).
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import traceback
from collections.abc import Callable, Iterator
from functools import partialmethod
from types import TracebackType
from typing import Any

import numpy as np

from ptzcbf_bench.engine.codegen import Cond, Graph, Sym, TraceError, select

__all__ = ["TracedArray", "trace_site", "tracing"]

_LOCK = threading.RLock()
_ACTIVE: list[Graph] = []
_OWNER: list[int] = []
"""The thread that traces (``threading.get_ident()``), while one does."""

_ORIG: dict[str, Any] = {}
"""numpy's own functions, by name (filled once, at import)."""
_MATH_ORIG: dict[str, Any] = {}


class TracedArray(np.ndarray):
    """An object array of traced values whose comparisons are :class:`Cond` elements, not bools.

    numpy compares object arrays by calling ``bool`` on each element's comparison; here ``<``,
    ``<=``, ``>``, ``>=``, ``==``, ``!=`` compare element by element and keep the :class:`Cond`.
    Results of ufuncs on it are :class:`TracedArray` again (numpy wraps outputs in the subclass).
    """

    def _compare(self, other: Any, op: str) -> Any:
        A, B = np.broadcast_arrays(_obj(self), _obj(other))
        out = _ORIG["empty"](A.shape, dtype=object)
        for ix in np.ndindex(A.shape):
            out[ix] = _compare(A[ix], B[ix], op)
        return out.view(TracedArray)

    __lt__ = partialmethod(_compare, op="lt")
    __le__ = partialmethod(_compare, op="le")
    __gt__ = partialmethod(_compare, op="gt")
    __ge__ = partialmethod(_compare, op="ge")
    __eq__ = partialmethod(_compare, op="eq")
    __ne__ = partialmethod(_compare, op="ne")
    __hash__ = None


_PY_CMP: dict[str, Callable[[Any, Any], bool]] = {
    "lt": lambda a, b: a < b, "le": lambda a, b: a <= b, "gt": lambda a, b: a > b,
    "ge": lambda a, b: a >= b, "eq": lambda a, b: a == b, "ne": lambda a, b: a != b,
}  # fmt: skip


def _compare(a: Any, b: Any, op: str) -> Any:
    """One element's comparison: a :class:`Cond` if either side is traced, else numpy's bool."""
    if isinstance(a, Sym):
        return a._cmp(b, op)
    if isinstance(b, Sym):
        flipped = {"lt": "gt", "le": "ge", "gt": "lt", "ge": "le", "eq": "eq", "ne": "ne"}[op]
        return b._cmp(a, flipped)
    return np.bool_(_PY_CMP[op](a, b))


def _obj(a: Any) -> np.ndarray:
    return _ORIG["asarray"](a, dtype=object)


def _traced(a: Any) -> Any:
    """``a`` as a :class:`TracedArray` where it is an object array (else unchanged)."""
    if isinstance(a, np.ndarray) and a.dtype == object and not isinstance(a, TracedArray):
        return a.view(TracedArray)
    return a


def _is_obj(a: Any) -> bool:
    return isinstance(a, Sym | Cond) or (isinstance(a, np.ndarray) and a.dtype == object)


def _has_sym(a: Any) -> bool:
    if isinstance(a, Sym | Cond):
        return True
    if isinstance(a, np.ndarray):
        return a.dtype == object and any(isinstance(v, Sym | Cond) for v in a.flat)
    if isinstance(a, list | tuple):
        return any(_has_sym(v) for v in a)
    return False


def _pair(op: str, a: Any, b: Any) -> Any:
    g = _ACTIVE[-1]
    A, B = np.broadcast_arrays(_obj(a), _obj(b))
    out = _ORIG["empty"](A.shape, dtype=object)
    for ix in np.ndindex(A.shape):
        out[ix] = g.node(op, g.lift(A[ix]).idx, g.lift(B[ix]).idx)
    return _traced(out) if out.ndim else out[()]


def _ctor(name: str) -> Any:
    """``np.zeros``, ``np.ones``, ``np.empty`` (and ``*_like``) making object arrays."""
    fill = {"zeros": 0.0, "zeros_like": 0.0, "ones": 1.0, "ones_like": 1.0, "empty": 0.0, "empty_like": 0.0}[name]

    def make(*args: Any, **kw: Any) -> Any:
        kw.pop("dtype", None)
        kw.pop("like", None)
        if name.endswith("_like"):
            args = (_ORIG["asarray"](args[0], dtype=object), *args[1:])
        arr = _ORIG[name](*args, **kw, dtype=object)
        arr[...] = fill
        return _traced(arr)

    return make


def _t_asarray(a: Any, dtype: Any = None, **kw: Any) -> Any:
    if _has_sym(a):
        return _traced(_ORIG["array"](a, dtype=object))
    return _ORIG["asarray"](a, dtype=dtype, **kw)


def _t_array(a: Any, dtype: Any = None, **kw: Any) -> Any:
    if _has_sym(a):
        return _traced(_ORIG["array"](a, dtype=object, **{k: v for k, v in kw.items() if k == "copy"}))
    return _ORIG["array"](a, dtype=dtype, **kw)


def _t_broadcast_to(a: Any, shape: Any, **kw: Any) -> Any:
    """A writable object copy (a method fills the broadcast constant rows with traced ones)."""
    out = _ORIG["empty"](shape, dtype=object)
    out[...] = _ORIG["broadcast_to"](_obj(a), shape)
    return _traced(out)


def _reducer(op: str, name: str) -> Any:
    """``np.max``-like reductions over object arrays as chains of ``max``/``min`` nodes."""

    def red(a: Any, axis: Any = None, keepdims: bool = False, **kw: Any) -> Any:
        if not _is_obj(a):
            return _ORIG[name](a, axis=axis, keepdims=keepdims, **kw)
        arr = _obj(a)
        ax = tuple(range(arr.ndim)) if axis is None else ((axis,) if isinstance(axis, int) else tuple(axis))
        ax = tuple(x % arr.ndim for x in ax)
        moved = np.moveaxis(arr, ax, tuple(range(-len(ax), 0)))
        flat = moved.reshape(*moved.shape[: arr.ndim - len(ax)], -1)
        out = flat[..., 0]
        for k in range(1, flat.shape[-1]):
            out = _pair(op, out, flat[..., k])
        if keepdims:
            out = np.expand_dims(_obj(out), ax)
        return _traced(out)

    return red


def _binary(op: str, name: str) -> Any:
    """``np.maximum``, ``np.minimum``, ``np.arctan2``: nodes on object input, numpy's otherwise."""

    def fn(a: Any, b: Any, *args: Any, **kw: Any) -> Any:
        return _pair(op, a, b) if _is_obj(a) or _is_obj(b) else _ORIG[name](a, b, *args, **kw)

    return fn


def _t_clip(a: Any, a_min: Any = None, a_max: Any = None, **kw: Any) -> Any:
    if not (_is_obj(a) or _is_obj(a_min) or _is_obj(a_max)):
        return _ORIG["clip"](a, a_min, a_max, **kw)
    out = a if a_min is None else _pair("max", a, a_min)
    return out if a_max is None else _pair("min", out, a_max)


def _t_where(cond: Any, *ab: Any) -> Any:
    if len(ab) != 2:
        raise TraceError("np.where(cond) without both branches (indices of the state)")
    p, q = ab
    if not (_is_obj(cond) or _is_obj(p) or _is_obj(q)):
        return _ORIG["where"](cond, p, q)
    C, P, Q = np.broadcast_arrays(_obj(cond), _obj(p), _obj(q))
    out = _ORIG["empty"](C.shape, dtype=object)
    for ix in np.ndindex(C.shape):
        out[ix] = select(C[ix], P[ix], Q[ix])
    return _traced(out) if out.ndim else out[()]


def _t_sign(a: Any, *args: Any, **kw: Any) -> Any:
    if not _is_obj(a):
        return _ORIG["sign"](a, *args, **kw)
    if isinstance(a, Sym):
        return a.sign()
    return _traced(
        np.vectorize(lambda v: v.sign() if isinstance(v, Sym) else float(_ORIG["sign"](v)), otypes=[object])(a)
    )


def _t_norm(x: Any, ord: Any = None, axis: Any = None, keepdims: bool = False) -> Any:
    """``np.linalg.norm`` (the 2-norm, ``ord=None``) of traced values: ``sqrt`` of the sum of squares."""
    if not _is_obj(x):
        return _ORIG["norm"](x, ord=ord, axis=axis, keepdims=keepdims)
    if ord is not None:
        raise TraceError(f"np.linalg.norm with ord={ord!r} on traced values (only the 2-norm)")
    arr = _obj(x)
    sq = np.add.reduce(arr * arr, axis=axis, keepdims=bool(keepdims))  # type: ignore[call-overload]
    g = _ACTIVE[-1]
    root = np.vectorize(lambda v: g.lift(v).sqrt(), otypes=[object])(_obj(sq))
    return _traced(root) if root.ndim else root[()]


def _wrap_result(name: str) -> Any:
    """numpy's function, its object results viewed as :class:`TracedArray` (comparisons stay traced)."""

    def fn(*args: Any, **kw: Any) -> Any:
        return _traced(_ORIG[name](*args, **kw))

    return fn


def _as_obj(a: np.ndarray) -> np.ndarray:
    out = _ORIG["empty"](a.shape, dtype=object)
    out[...] = a
    return _traced(out)


def _patched() -> dict[str, Any]:
    """The numpy functions replaced while tracing, by name."""
    new: dict[str, Any] = {n: _ctor(n) for n in ("zeros", "ones", "empty", "zeros_like", "ones_like", "empty_like")}
    new["eye"] = lambda *a, **kw: _as_obj(_ORIG["eye"](*a, **kw))
    new["identity"] = lambda *a, **kw: _as_obj(_ORIG["identity"](*a, **kw))
    new["full"] = lambda shape, value, **kw: _traced(_ORIG["full"](shape, value, dtype=object))
    new.update(asarray=_t_asarray, array=_t_array, where=_t_where, sign=_t_sign, broadcast_to=_t_broadcast_to)
    new.update(
        maximum=_binary("max", "maximum"), minimum=_binary("min", "minimum"), arctan2=_binary("atan2", "arctan2")
    )
    new.update(fmax=_binary("max", "fmax"), fmin=_binary("min", "fmin"), clip=_t_clip)
    new.update(max=_reducer("max", "max"), min=_reducer("min", "min"))
    new.update(amax=_reducer("max", "amax"), amin=_reducer("min", "amin"))
    new["norm"] = _t_norm
    for name in ("einsum", "concatenate", "stack", "swapaxes", "moveaxis", "dot", "outer", "cross"):
        new[name] = _wrap_result(name)
    return new


_MATH = {"sin": "sin", "cos": "cos", "tan": "tan", "exp": "exp", "tanh": "tanh", "sinh": "sinh", "cosh": "cosh",
         "atan": "arctan", "fabs": "abs"}  # fmt: skip
"""``math`` functions recorded as nodes on a symbolic argument (those raising only on overflow or
``inf``, where the compiled kernel gives ``inf`` or NaN instead)."""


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


def _per_thread(traced: Any, orig: Any) -> Any:
    """``traced`` in the tracing thread, ``orig`` (numpy's or math's own) in every other thread."""

    def fn(*args: Any, **kw: Any) -> Any:
        if _OWNER and threading.get_ident() == _OWNER[-1]:
            return traced(*args, **kw)
        return orig(*args, **kw)

    fn.__name__ = getattr(orig, "__name__", "fn")
    fn.__doc__ = getattr(orig, "__doc__", None)
    return fn


_NP_NAMES = (
    "zeros", "ones", "empty", "zeros_like", "ones_like", "empty_like", "eye", "identity", "full", "asarray",
    "array", "maximum", "minimum", "fmax", "fmin", "clip", "where", "sign", "arctan2", "max", "min", "amax", "amin",
    "broadcast_to", "einsum", "concatenate", "stack", "swapaxes", "moveaxis", "dot", "outer", "cross",
)  # fmt: skip
_ORIG.update({n: getattr(np, n) for n in _NP_NAMES})
_ORIG["norm"] = np.linalg.norm
_MATH_ORIG.update({n: getattr(math, n) for n in (*_MATH, "atan2")})
_WRAPPERS: dict[str, Any] = {}
_MATH_WRAPPERS: dict[str, Any] = {}


def _wrappers() -> tuple[dict[str, Any], dict[str, Any]]:
    if not _WRAPPERS:
        _WRAPPERS.update({n: _per_thread(fn, _ORIG[n]) for n, fn in _patched().items()})
        traced_math = {n: _math_fn(n, op) for n, op in _MATH.items()}
        traced_math["atan2"] = _math_atan2
        _MATH_WRAPPERS.update({n: _per_thread(fn, _MATH_ORIG[n]) for n, fn in traced_math.items()})
    return _WRAPPERS, _MATH_WRAPPERS


@contextlib.contextmanager
def tracing(g: Graph) -> Iterator[Graph]:
    """numpy's constructors, comparisons and selections traced into ``g`` in this thread (one trace at a time)."""
    with _LOCK:
        np_new, math_new = _wrappers()
        outer = bool(_OWNER)  # a trace inside a trace (same thread: the lock is re-entrant)
        _ACTIVE.append(g)
        _OWNER.append(threading.get_ident())
        try:
            if not outer:
                for n, fn in np_new.items():
                    setattr(np.linalg if n == "norm" else np, n, fn)
                for n, fn in math_new.items():
                    setattr(math, n, fn)
            with np.errstate(all="ignore"):
                yield g
        finally:
            if not outer:
                for n in np_new:
                    setattr(np.linalg if n == "norm" else np, n, _ORIG[n])
                for n in math_new:
                    setattr(math, n, _MATH_ORIG[n])
            _OWNER.pop()
            _ACTIVE.pop()


_HERE = os.path.dirname(os.path.abspath(__file__))
_NUMPY = os.path.dirname(os.path.abspath(np.__file__))


def trace_site(exc: BaseException) -> str:
    """Where user code stopped a trace: ``" at FILE:LINE (SOURCE)"`` of the innermost frame that is
    neither the tracer's nor numpy's, or ``""``."""
    tb: TracebackType | None = exc.__traceback__
    site = ""
    for frame in traceback.extract_tb(tb):
        path = os.path.abspath(frame.filename)
        if path.startswith((_HERE + os.sep + "codegen", _NUMPY)) or frame.filename.startswith("<"):
            continue
        site = f" at {os.path.basename(frame.filename)}:{frame.lineno} ({(frame.line or '').strip()})"
    return site
