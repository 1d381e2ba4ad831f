"""Generated step kernels: any method's own QP build, traced, over any traced system and spec.

:mod:`~ptzcbf_bench.engine.codegen` records numpy code run on a symbolic state as an expression
graph. Here the method's own :meth:`~ptzcbf_bench.model.method.Method._build` is that code: it runs
once, unchanged, on a symbolic ``x`` (n,) and ``t``, with the system's ``f``, ``g`` and the spec's
functions it calls traced along (no table of methods, no restatement of any formula: a user's
method written from scratch gets kernels exactly as a built-in does). A switch written with
``np.where``/``np.minimum``/``np.maximum`` on the state or time (``s_bar``, the gain cap
``min(T/(T - t), cap)``, a segment's start) becomes ``sel`` nodes; a Python ``if`` on them, a
``float()`` of the state or an unknown function raises :class:`TraceError`, and the engines keep
the Python build and say which line (:func:`~ptzcbf_bench.engine.codegen_trace.trace_site`). The
result is the source of ``build``, ``rk4`` and ``safe_lg`` (:func:`generate`), compared with
``Method.build`` and ``rk4_step`` before use (:mod:`ptzcbf_bench.engine.loop`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ptzcbf_bench.engine.codegen import Graph, Sym, TraceError, libm_disagreement
from ptzcbf_bench.engine.codegen_trace import TracedArray, trace_site, tracing
from ptzcbf_bench.engine.loop_source import RK4_PLAIN

__all__ = ["Generated", "generate"]


def _dot(a: Any, b: Any) -> Any:
    """``sum_i a_i b_i`` left to right (``dh @ g[:, j]`` of one state, as numpy's 1-D ``@``)."""
    acc = a[0] * b[0]
    for i in range(1, len(a)):
        acc = acc + a[i] * b[i]
    return acc


@dataclass(frozen=True)
class Generated:
    """A generated kernel's source (the body of ``build``, ``rhs``, ``safe_lg``) and its constants.

    ``source`` defines ``build(X (1, n), t, mp, sp, q (1, nz), A (1, nc, nz), b (1, nc), hg (1,),
    hs (1,))``, ``rhs(x (n,), u (m,), sp, out (n,))``, ``rk4_plain(X (1, n), U (1, m), dt, sp, out (1, n),
    W (5, n) scratch)`` and ``safe_lg(x (n,), sp, out (m,))`` (``L_g h_s``, for the backup input); ``sp`` (p,) holds
    every number of the traced code (so new parameter values reuse the compiled module).
    """

    source: str
    sp: np.ndarray
    libm: str = ""
    """Where numpy's functions differ from the C library's the kernels call (:func:`libm_disagreement`)."""


def generate(method: Any, system: Any) -> Generated | str:
    """Trace ``system`` and ``method``'s own ``build`` and emit the kernels' source, or why not.

    The method's :meth:`~ptzcbf_bench.model.method.Method._build` runs once, unchanged, on a symbolic
    state ``x`` (n,) and time ``t`` (as :meth:`Method.build` calls it); its ``q``, ``A``, ``b`` (numbers
    or traced nodes) are the kernel's outputs. The system's ``dynamics`` is traced on a batch of one
    (the plant), the spec's ``h_g``, ``h_s`` and ``L_g h_s`` (the backup input's sign) on ``x``.
    """
    whys: list[str] = []
    for batch in (False, True):
        got = _trace(method, system, batch)
        if not isinstance(got, str):
            G, outs, dyn_s, lg_s = got
            break
        whys.append(got if not batch else f"on a batch of one, {got}")
    else:
        return whys[0] if whys[1] == f"on a batch of one, {whys[0]}" else "; ".join(whys)
    nz, nc = len(method.var_names), len(method.row_names)
    sp = np.array(G.consts, dtype=np.float64)
    return Generated(_source(G, outs, dyn_s, lg_s, nz, nc), sp, libm_disagreement(G))


def _trace(method: Any, system: Any, batch: bool) -> tuple[Graph, list[Sym], list[Sym], list[Sym]] | str:
    """One trace of the method's build (on ``x`` (n,), or a batch of one (1, n)), the plant and the spec."""
    n, m = system.n, system.m
    nz, nc = len(method.var_names), len(method.row_names)
    G = Graph()
    what = "the system"
    lead: tuple[int, ...] = (1,) if batch else ()
    try:
        with tracing(G):
            xs = G.state(n)
            u = G.state(m, "u").reshape(1, m)
            dyn = np.asarray(system.dynamics(xs.reshape(1, n).view(TracedArray), u), dtype=object).reshape(n)
            what = f"method {getattr(method, 'name', type(method).__name__)!r}'s build"
            x = xs.reshape(*lead, n).view(TracedArray)
            t = np.full(lead, G.node("t"), dtype=object).view(TracedArray)
            q, A, b = (np.asarray(v, dtype=object) for v in method._build(x, t))
            if q.shape != (*lead, nz) or A.shape != (*lead, nc, nz) or b.shape != (*lead, nc):
                raise TraceError(f"_build returned q {q.shape}, A {A.shape}, b {b.shape} for x {x.shape}")
            what = "the spec"
            hg = np.asarray(method.spec.goal.value(x), dtype=object).reshape(())[()]
            hs = np.asarray(method.spec.safe.value(x), dtype=object).reshape(())[()]
            dh = np.asarray(method.spec.safe.grad(x), dtype=object).reshape(n)
            gx = np.asarray(system.g(x), dtype=object).reshape(n, m)
            lg = [_dot(dh, gx[:, j]) for j in range(m)]
            outs = [G.lift(v) for v in [*q.reshape(-1), *A.reshape(-1), *b.reshape(-1), hg, hs]]
            dyn_s = [G.lift(v) for v in dyn]
            lg_s = [G.lift(v) for v in lg]
    except TraceError as exc:
        return f"cannot trace {what}: {exc}{trace_site(exc)}"
    except Exception as exc:  # noqa: BLE001 - user code on symbolic input may raise anything
        return f"cannot trace {what} ({type(exc).__name__}: {exc}){trace_site(exc)}"
    return G, outs, dyn_s, lg_s


def _source(G: Graph, outs: list[Sym], dyn: list[Sym], lg: list[Sym], nz: int, nc: int) -> str:
    """The module text of the three functions (see :class:`Generated`)."""
    head = "@njit(cache=True, nogil=True, error_model='numpy', _nrt=False)"
    lines, names = G.emit(outs, indent="        ")
    src = [head, "def build(X, t, mp, sp, q, A, b, hg, hs):", "    for i in range(X.shape[0]):", "        x = X[i]"]
    src += lines
    k = 0
    for j in range(nz):
        src.append(f"        q[i, {j}] = {names[k]}")
        k += 1
    for r in range(nc):
        for j in range(nz):
            src.append(f"        A[i, {r}, {j}] = {names[k]}")
            k += 1
    for r in range(nc):
        src.append(f"        b[i, {r}] = {names[k]}")
        k += 1
    src += [f"        hg[i] = {names[k]}", f"        hs[i] = {names[k + 1]}", ""]
    for fname, args, vals in (("rhs", "x, u, sp, out", dyn), ("safe_lg", "x, sp, out", lg)):
        body, nm = G.emit(vals)
        src += [head, f"def {fname}({args}):"]
        src += body
        src += [f"    out[{i}] = {v}" for i, v in enumerate(nm)] + ["    return", ""]
    return "\n".join(src) + RK4_PLAIN


GENERATED = "generated"
"""The name of generated kernels in ``meta["engine"]`` (``QP: generated kernel``)."""
