"""Kernels generated from a system's and a spec's own numpy code: a trace, then numba source.

The code of ``f``, ``g``, ``dynamics``, ``h(x)``, ``grad h(x)`` and ``u_ref(x)`` is run once on a
*symbolic* state: ``x`` is an object array of :class:`Sym` nodes, so every ``+``, ``*``,
``np.sin``, ``@``, ``np.einsum`` ... records a node of an expression graph (:class:`Graph`).
While tracing (:func:`~ptzcbf_bench.engine.codegen_trace.tracing`), numpy's array constructors
(``np.zeros``, ``np.empty``, ``np.eye`` ...) return object arrays and ``np.maximum``, ``np.max``
... record select nodes, so the usual way of writing a system (``out = np.zeros(...);
out[..., 1] = ...``, see the README) traces as it is. The graph is emitted as straight-line
Python (one assignment per node, every number read from a constant table ``sp`` so that new
parameter values reuse the compiled code), written to a module file in the kernel cache
(:mod:`~ptzcbf_bench.engine.codegen_cache`) and imported, so numba's ``cache=True`` keeps it
compiled on disk across processes. Code that branches on the state (``if x[0] > 0``, ``np.where``),
converts it to a float or calls a function the trace does not know raises :class:`TraceError`
with the reason, and the engine keeps the Python path, saying why.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partialmethod
from typing import Any

import numpy as np

__all__ = ["Cond", "Graph", "Sym", "TraceError", "libm_disagreement", "select"]


class TraceError(Exception):
    """The code cannot be traced (the reason is the message)."""


_UNARY = {
    "sin": "math.sin",
    "cos": "math.cos",
    "tan": "math.tan",
    "exp": "math.exp",
    "log": "math.log",
    "sqrt": "math.sqrt",
    "tanh": "math.tanh",
    "sinh": "math.sinh",
    "cosh": "math.cosh",
    "arctan": "math.atan",
    "arcsin": "math.asin",
    "arccos": "math.acos",
    "abs": "abs",
    "sign": "_sign",
}


_LIBM: dict[str, tuple[Callable[..., float], Callable[[np.ndarray], np.ndarray]]] = {
    "sin": (math.sin, lambda s: s), "cos": (math.cos, lambda s: s), "tan": (math.tan, lambda s: s),
    "exp": (math.exp, lambda s: np.clip(s, -700.0, 700.0)), "log": (math.log, lambda s: np.abs(s[s != 0.0])),
    "tanh": (math.tanh, lambda s: s), "sinh": (math.sinh, lambda s: np.clip(s, -700.0, 700.0)),
    "cosh": (math.cosh, lambda s: np.clip(s, -700.0, 700.0)), "arctan": (math.atan, lambda s: s),
    "arcsin": (math.asin, lambda s: np.clip(s / 1000.0, -1.0, 1.0)),
    "arccos": (math.acos, lambda s: np.clip(s / 1000.0, -1.0, 1.0)),
}  # fmt: skip
"""The C library's functions the generated code calls (numba lowers ``math.*`` to them), with the
domain their audit samples (:func:`libm_disagreement`)."""

_AUDITED: dict[str, tuple[int, int]] = {}


def _audit_sample() -> np.ndarray:
    rng = np.random.default_rng(20261216)
    mag = np.logspace(-4, 3, 2048)
    return np.concatenate([rng.uniform(-10.0, 10.0, 4096), mag, -mag, [0.0, -0.0]])


def libm_disagreement(g: Graph) -> str:
    """``""`` if numpy computes every transcendental function ``g`` uses as the C library does; else which not.

    The traced Python path calls numpy's functions (which may have their own SIMD versions, as
    numpy's ``tanh`` does on x86-64), the generated code the C library's; a kernel comparison at a
    few states cannot find a function that differs on a fraction of its inputs. Each function is
    compared once per process on up to 8,194 values in its domain (bit for bit, ``arctan2`` on pairs).
    """
    ops = sorted({node[0] for node in g.nodes if node[0] in _LIBM or node[0] == "atan2"})
    bad = []
    for op in ops:
        if op not in _AUDITED:
            s = _audit_sample()
            if op == "atan2":
                y, x = s, np.roll(s, 7)
                want = np.array([math.atan2(float(a), float(b)) for a, b in zip(y, x, strict=True)])
                got = np.arctan2(y, x)
            else:
                fn, domain = _LIBM[op]
                v = domain(s)
                want = np.array([fn(float(a)) for a in v])
                got = getattr(np, op)(v)
            _AUDITED[op] = (int(np.count_nonzero(want.view(np.int64) != got.view(np.int64))), int(want.size))
        n_bad, size = _AUDITED[op]
        if n_bad:
            bad.append(f"numpy's {op} differs from the C library's at {n_bad} of {size} sampled values")
    return "; ".join(bad)


class Graph:
    """An expression graph: nodes in creation order (a topological order), constants in a table.

    A node is a tuple ``(op, *args)``: ``("x", i)`` the state, ``("u", j)`` the input, ``("t",)``
    the time, ``("c", j)`` constant ``consts[j]``, ``("lit", v)`` a literal (exponents),
    arithmetic ``add sub mul div pow neg``, a unary function (``_UNARY``), ``("atan2", y, x)``,
    ``("max"|"min", a, b)`` (numpy's, NaN-propagating), ``("sel", cmp, a, b, p, q)``
    (``p if a cmp b else q``).
    """

    def __init__(self) -> None:
        self.nodes: list[tuple[Any, ...]] = []
        self.consts: list[float] = []
        self._memo: dict[tuple[Any, ...], int] = {}
        self._const_memo: dict[bytes, int] = {}

    def node(self, *key: Any) -> Sym:
        """The node ``key`` (shared if it exists)."""
        idx = self._memo.get(key)
        if idx is None:
            idx = len(self.nodes)
            self.nodes.append(key)
            self._memo[key] = idx
        return Sym(self, idx)

    def const(self, value: float) -> Sym:
        """A number, read from the constant table at run time."""
        v = float(value)
        k = np.float64(v).tobytes()
        j = self._const_memo.get(k)
        if j is None:
            j = len(self.consts)
            self.consts.append(v)
            self._const_memo[k] = j
        return self.node("c", j)

    def lift(self, v: Any) -> Sym:
        """``v`` as a node (numbers become constants)."""
        if isinstance(v, Sym):
            if v.g is not self:
                raise TraceError("nodes of two traces mixed")
            return v
        if isinstance(v, bool | np.bool_):
            raise TraceError("a boolean in arithmetic (a comparison of the state)")
        if isinstance(v, int | float | np.integer | np.floating):
            return self.const(float(v))
        if isinstance(v, np.ndarray) and v.ndim == 0:
            return self.lift(v[()])
        raise TraceError(f"a {type(v).__name__} value in the traced arithmetic")

    def state(self, n: int, name: str = "x") -> np.ndarray:
        """A symbolic vector (n,) of ``("x", i)`` (or ``("u", i)``) nodes, as an object array."""
        out = np.empty(n, dtype=object)
        for i in range(n):
            out[i] = self.node(name, i)
        return out

    # -- emission ---------------------------------------------------------------------
    def emit(self, outputs: list[Sym], indent: str = "    ") -> tuple[list[str], list[str]]:
        """Lines computing every node ``outputs`` need, and the expression naming each output."""
        need: set[int] = set()
        stack = [o.idx for o in outputs]
        while stack:
            i = stack.pop()
            if i in need:
                continue
            need.add(i)
            op, *a = self.nodes[i]
            if op not in ("x", "u", "t", "c", "lit"):
                stack.extend(x for x in (a[1:] if op == "sel" else a) if isinstance(x, int))
        lines = []
        for i in sorted(need):
            expr = self._expr(i)
            if self.nodes[i][0] not in ("lit",):
                lines.append(f"{indent}v{i} = {expr}")
        return lines, [self._name(o.idx) for o in outputs]

    def _name(self, i: int) -> str:
        op = self.nodes[i]
        return repr(float(op[1])) if op[0] == "lit" else f"v{i}"

    def _expr(self, i: int) -> str:
        op, *a = self.nodes[i]
        n = self._name
        binops = {"add": "+", "sub": "-", "mul": "*", "div": "/", "pow": "**"}
        if op == "x":
            return f"x[{a[0]}]"
        if op == "u":
            return f"u[{a[0]}]"
        if op == "t":
            return "t"
        if op == "c":
            return f"sp[{a[0]}]"
        if op == "lit":
            return repr(float(a[0]))
        if op in binops:
            return f"{n(a[0])} {binops[op]} {n(a[1])}"
        if op == "neg":
            return f"-{n(a[0])}"
        if op in _UNARY:
            return f"{_UNARY[op]}({n(a[0])})"
        if op == "atan2":
            return f"math.atan2({n(a[0])}, {n(a[1])})"
        if op in ("max", "min"):
            return f"_{op}({n(a[0])}, {n(a[1])})"
        if op == "sel":
            cmp = {"lt": "<", "le": "<=", "gt": ">", "ge": ">=", "eq": "==", "ne": "!="}[a[0]]
            return f"{n(a[3])} if {n(a[1])} {cmp} {n(a[2])} else {n(a[4])}"
        raise TraceError(f"cannot emit {op}")  # pragma: no cover - every op above


class Sym:
    """One node of a :class:`Graph`, with the operators numpy calls on object arrays."""

    __slots__ = ("g", "idx")
    __array_priority__ = 1000

    def __init__(self, g: Graph, idx: int) -> None:
        self.g, self.idx = g, idx

    def _bin(self, op: str, other: Any, swap: bool = False) -> Sym:
        g = self.g
        if isinstance(other, np.ndarray) and other.ndim > 0:
            return NotImplemented  # numpy broadcasts, then calls back per element
        if not isinstance(other, Sym) and isinstance(other, int) and not isinstance(other, bool):
            if op == "add" and other == 0:  # numpy's object sum / einsum start from the integer 0
                return self
            if op == "pow" and not swap:
                return g.node("pow", self.idx, g.node("lit", other).idx)
        if op == "pow" and not swap and isinstance(other, float | np.floating) and float(other).is_integer():
            return g.node("pow", self.idx, g.node("lit", float(other)).idx)
        o = g.lift(other)
        a, b = (o, self) if swap else (self, o)
        return g.node(op, a.idx, b.idx)

    __add__ = partialmethod(_bin, "add")
    __radd__ = partialmethod(_bin, "add", swap=True)
    __sub__ = partialmethod(_bin, "sub")
    __rsub__ = partialmethod(_bin, "sub", swap=True)
    __mul__ = partialmethod(_bin, "mul")
    __rmul__ = partialmethod(_bin, "mul", swap=True)
    __truediv__ = partialmethod(_bin, "div")
    __rtruediv__ = partialmethod(_bin, "div", swap=True)
    __pow__ = partialmethod(_bin, "pow")
    __rpow__ = partialmethod(_bin, "pow", swap=True)

    def __neg__(self) -> Sym:
        return self.g.node("neg", self.idx)

    def __pos__(self) -> Sym:
        return self

    def __abs__(self) -> Sym:
        return self.g.node("abs", self.idx)

    def __bool__(self) -> bool:
        raise TraceError("the code branches on the state (a comparison used as a bool)")

    def __float__(self) -> float:
        raise TraceError("the code converts the state to a float (float(), math.*, dtype=float)")

    def __index__(self) -> int:
        raise TraceError("the code uses the state as an index")

    def _cmp(self, o: Any, op: str) -> Cond:
        if isinstance(o, np.ndarray) and o.ndim > 0:
            return NotImplemented
        return Cond(self.g, ("cmp", op, self.idx, self.g.lift(o).idx))

    __lt__ = partialmethod(_cmp, op="lt")
    __le__ = partialmethod(_cmp, op="le")
    __gt__ = partialmethod(_cmp, op="gt")
    __ge__ = partialmethod(_cmp, op="ge")
    __eq__ = partialmethod(_cmp, op="eq")
    __ne__ = partialmethod(_cmp, op="ne")
    __hash__ = object.__hash__

    def __getitem__(self, key: Any) -> Any:
        arr = np.empty((), dtype=object)
        arr[()] = self
        return arr[key]

    def arctan2(self, o: Any) -> Sym:
        return self.g.node("atan2", self.idx, self.g.lift(o).idx)

    def __getattr__(self, name: str) -> Any:
        if name in _UNARY:
            return lambda: self.g.node(name, self.idx)
        if name in ("square", "conjugate"):
            return (lambda: self * self) if name == "square" else (lambda: self)
        raise AttributeError(name)


class Cond:
    """A comparison of traced values (``x[0] > 0``, ``t < T``), or ``&``, ``|``, ``~`` of such.

    It is no Python bool: ``if`` on it raises :class:`TraceError` (a branch on the state); it
    selects in :func:`select` (``np.where`` while tracing). ``terms`` is ``("cmp", op, a, b)`` (node
    indices) or ``("and" | "or", Cond, Cond)``; ``neg``: negated (the branches swap, so NaN behaves
    as numpy's ``~(a < b)``, which holds where ``a < b`` is False).
    """

    __slots__ = ("g", "neg", "terms")

    def __init__(self, g: Graph, terms: tuple[Any, ...], neg: bool = False) -> None:
        self.g, self.terms, self.neg = g, terms, neg

    def __bool__(self) -> bool:
        raise TraceError("the code branches on the state (a comparison used as a bool; use np.where)")

    def __invert__(self) -> Cond:
        return Cond(self.g, self.terms, not self.neg)

    def _join(self, o: Any, op: str) -> Any:
        if isinstance(o, np.ndarray):
            return NotImplemented
        if isinstance(o, bool | np.bool_):
            keep = bool(o) if op == "and" else not bool(o)
            return self if keep else bool(o)
        if not isinstance(o, Cond):
            raise TraceError(f"{op} of a comparison with a {type(o).__name__}")
        return Cond(self.g, (op, self, o))

    def __and__(self, o: Any) -> Any:
        return self._join(o, "and")

    __rand__ = __and__

    def __or__(self, o: Any) -> Any:
        return self._join(o, "or")

    __ror__ = __or__

    def select(self, p: Any, q: Any) -> Sym:
        """``p`` where this holds, else ``q`` (``np.where(self, p, q)`` of one element), as ``sel`` nodes."""
        g = self.g
        if self.neg:
            p, q = q, p
        kind = self.terms[0]
        if kind == "cmp":
            _, op, a, b = self.terms
            return g.node("sel", op, a, b, g.lift(p).idx, g.lift(q).idx)
        left, right = self.terms[1], self.terms[2]
        if kind == "and":
            return left.select(right.select(p, q), q)
        return left.select(p, right.select(p, q))


def select(cond: Any, p: Any, q: Any) -> Any:
    """``np.where(cond, p, q)`` for one element: ``sel`` nodes for a :class:`Cond`, else ``p`` or ``q``."""
    if isinstance(cond, Cond):
        return cond.select(p, q)
    if isinstance(cond, Sym):
        raise TraceError("np.where on a traced number (not a comparison)")
    return p if bool(cond) else q
