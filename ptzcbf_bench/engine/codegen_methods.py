"""Generated step kernels: the built-in methods' QP over any traced system and spec.

:mod:`~ptzcbf_bench.engine.codegen` traces a system's ``dynamics``, ``f`` and ``g``, and a spec's
functions and gradients on a symbolic state. Here each built-in method's ``_build`` is written
once more over those nodes (:data:`EMITTERS`, keyed by the method's exact class, so a subclass
that changes the QP never gets them): the same rows, in the same order, as the method's
``Method.build``, which stays the reference. Lie derivatives are the dot products of the traced
gradients with ``f`` and ``g``. ``ecbf``'s second Lie derivatives repeat the method's own
arithmetic (:func:`~ptzcbf_bench.methods.ecbf.second_lie_derivatives`: the same central
differences, steps and ``np.where`` choices, and numpy's summation order of its ``np.einsum`` and
``np.linalg.norm`` calls on one state, :func:`_np_sum` and :func:`_np_dot`), so they can equal
``Method.build`` bit for bit; where that cannot be traced they are differentiated exactly on the
graph (:meth:`Graph.diff`), which agrees only to :data:`~ptzcbf_bench.engine.loop.RTOL_ECBF`. The
result is the source of ``build``, ``rk4`` and ``safe_lg`` (:func:`generate`), compared with
``Method.build`` and ``rk4_step`` before use (:mod:`ptzcbf_bench.engine.loop`: ``engine="auto"``
runs it only where they agree bit for bit).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ptzcbf_bench.engine.codegen import Graph, Sym, TraceError, libm_disagreement
from ptzcbf_bench.engine.codegen_trace import tracing

__all__ = ["EMITTERS", "Generated", "generate"]


def _dot(a: Any, b: Any) -> Any:
    """``sum_i a_i b_i`` left to right (``dh @ f`` of one state)."""
    acc = a[0] * b[0]
    for i in range(1, len(a)):
        acc = acc + a[i] * b[i]
    return acc


def _np_sum(terms: list[Any]) -> Any:
    """``np.add.reduce`` of one contiguous row, in numpy's order: left to right below 8 terms, else its
    pairwise sum (8 accumulators, combined as a tree, then the remainder)."""
    n = len(terms)
    if n < 8:
        acc = terms[0]
        for v in terms[1:]:
            acc = acc + v
        return acc
    if n > 128:
        raise TraceError("a reduction over more than 128 state entries (numpy's order not repeated)")
    r = list(terms[:8])
    i = 8
    while i < n - n % 8:
        r = [r[j] + terms[i + j] for j in range(8)]
        i += 8
    acc = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    for v in terms[i:]:
        acc = acc + v
    return acc


def _np_dot(a: Any, b: Any) -> Any:
    """``np.einsum("...i,...i->...", a, b)`` of one state in numpy's order (its SIMD loop: two lanes,
    the last pair zero-filled, then the lanes added); left to right from 8 terms (not numpy's: the
    kernels' comparison then finds any difference)."""
    n = len(a)
    if n >= 8:
        return _dot(a, b)
    t = [a[i] * b[i] for i in range(n)] + [0.0] * (n % 2)
    lo, hi = t[0], t[1]
    for i in range(2, len(t), 2):
        lo, hi = lo + t[i], hi + t[i + 1]
    return lo + hi


def _qform(w: Any, H: Any, f: Any) -> Any:
    """``np.einsum("...i,ij,...j->...", w, H, f)`` of one state in numpy's order: terms ``(w_i H_ij) f_j``,
    summed row by row for ``n = 2``, else all left to right (``i`` outer)."""
    n = len(w)
    rows = [[(w[i] * H[i][j]) * f[j] for j in range(n)] for i in range(n)]
    if n == 2:
        return (rows[0][0] + rows[0][1]) + (rows[1][0] + rows[1][1])
    acc = rows[0][0]
    for v in [v for r in rows for v in r][1:]:
        acc = acc + v
    return acc


def _pos_where(G: Graph, c: Any, p: Any, q: Any) -> Any:
    """``np.where(c > 0, p, q)`` (a select node where ``c`` is traced)."""
    if not isinstance(c, Sym):
        return p if c > 0 else q
    return G.node("sel", "gt", c.idx, G.const(0.0).idx, G.lift(p).idx, G.lift(q).idx)


def _sqrt(v: Any) -> Any:
    return v.sqrt() if isinstance(v, Sym) else float(np.sqrt(v))


@dataclass
class _Traced:
    """One trace: ``x`` (n,), ``f`` (n,), ``g`` (n, m) of object nodes; functions by role."""

    G: Graph
    x: np.ndarray
    f: np.ndarray
    g: np.ndarray
    system: Any

    def fn(self, sf: Any) -> tuple[Any, np.ndarray]:
        """``(h(x), grad h(x) (n,))`` of a :class:`SetFunction`, traced."""
        h = np.asarray(sf.value(self.x), dtype=object).reshape(())[()]
        dh = np.asarray(sf.grad(self.x), dtype=object).reshape(self.x.shape[-1])
        return h, dh

    def lie(self, sf: Any) -> tuple[Any, Any, list[Any]]:
        """``h, L_f h, L_g h (m,)``."""
        h, dh = self.fn(sf)
        m = self.g.shape[1]
        return h, _dot(dh, self.f), [_dot(dh, self.g[:, j]) for j in range(m)]

    def lie2(self, sf: Any) -> tuple[Any, Any, Any, list[Any]]:
        """``h, L_f h, L_f^2 h, L_g L_f h (m,)``, differentiated exactly."""
        h, lf, _ = self.lie(sf)
        n, m = self.g.shape
        dphi = [self.G.diff(self.G.lift(lf), i) for i in range(n)]
        dphi = [d if d is not None else self.G.const(0.0) for d in dphi]
        return h, lf, _dot(dphi, self.f), [_dot(dphi, self.g[:, j]) for j in range(m)]

    def lie2_fd(self, sf: Any, step: float) -> tuple[Any, Any, Any, list[Any]]:
        """``h, L_f h, L_f^2 h, L_g L_f h (m,)`` as ``second_lie_derivatives(system, sf, x, step)`` computes
        them for one state, operation for operation (its central differences along ``f, g_1 .. g_m``)."""
        G, system = self.G, self.system
        n, m = self.g.shape
        h, dh = self.fn(sf)
        xs = [G.lift(v) for v in self.x.reshape(n)]
        f = list(self.f)
        lf = _np_dot(dh, f)
        W = [f] + [list(self.g[:, j]) for j in range(m)]
        scale = step * (1.0 + _sqrt(_np_sum([v * v for v in xs])))
        eps, inv, XP, XM = [], [], np.empty((m + 1, n), dtype=object), np.empty((m + 1, n), dtype=object)
        for k, w in enumerate(W):
            wn = _sqrt(_np_sum([v * v for v in w]))
            e = _pos_where(G, wn, scale / _pos_where(G, wn, wn, 1.0), 0.0)
            eps.append(e)
            inv.append(_pos_where(G, e, 1.0 / _pos_where(G, e, 2.0 * e, 1.0), 0.0))
            for i in range(n):
                XP[k, i], XM[k, i] = G.lift(xs[i] + e * w[i]), G.lift(xs[i] - e * w[i])
        if sf.hess is not None:
            Hx = np.asarray(sf.hess(self.x), dtype=object).reshape(n, n)
            fp = np.asarray(system.f(XP), dtype=object).reshape(m + 1, n)
            fm = np.asarray(system.f(XM), dtype=object).reshape(m + 1, n)
            d = [
                _qform(W[k], Hx, f) + _np_dot(dh, [(fp[k, i] - fm[k, i]) * inv[k] for i in range(n)])
                for k in range(m + 1)
            ]
        else:

            def phi(Z: np.ndarray) -> list[Any]:
                gz = np.asarray(sf.grad(Z), dtype=object).reshape(m + 1, n)
                fz = np.asarray(system.f(Z), dtype=object).reshape(m + 1, n)
                return [_np_dot(list(gz[k]), list(fz[k])) for k in range(m + 1)]

            d = [(p - q) * inv[k] for k, (p, q) in enumerate(zip(phi(XP), phi(XM), strict=True))]
        return h, lf, d[0], d[1:]

    def u_ref(self, method: Any) -> list[Any]:
        m = self.g.shape[1]
        ur = np.asarray(method._u_ref(self.x), dtype=object).reshape(m)
        return [-method._w_u[j] * ur[j] for j in range(m)]


def _base(method: Any) -> tuple[list[Any], list[list[Any]], list[Any]]:
    """The constant part of the QP (``q = 0``, ``A0``, ``b0``) as nested lists."""
    A0, b0 = method._A0, method._b0
    nz = A0.shape[1]
    return [0.0] * nz, [list(map(float, r)) for r in A0], list(map(float, b0))


Emitted = tuple[list[Any], list[list[Any]], list[Any]]


def _pt_zcbf(tr: _Traced, method: Any, t: Any) -> Emitted:
    p, m, T = method.params, tr.g.shape[1], method.spec.T
    h_g, lf_g, lg_g = tr.lie(method.spec.goal)
    h_s, lf_s, lg_s = tr.lie(method.spec.safe)
    G = tr.G
    gain = G.lift(T) / (G.lift(T) - t)
    gain = G.node("sel", "lt", G.lift(p["gain_cap"]).idx, gain.idx, G.lift(p["gain_cap"]).idx, gain.idx)
    coef = G.node("sel", "lt", G.lift(t).idx, G.lift(T).idx, (p["gamma1"] * gain).idx, G.lift(p["gamma2"]).idx)
    q, A, b = _base(method)
    rs, rh = method._row_stab, method._row_safe
    for j in range(m):
        A[rs][j] = lg_g[j]
        A[rh][j] = lg_s[j]
    A[rh][m + 1] = h_s
    stab = -lf_g - coef * h_g
    if p["s_bar"] is not None:
        stab = G.node("sel", "gt", G.lift(h_s).idx, G.lift(p["s_bar"]).idx, G.lift(np.inf).idx, G.lift(stab).idx)
    b[rs], b[rh] = stab, -lf_s
    return q, A, b


def _slacked(tr: _Traced, method: Any, t: Any) -> Emitted:
    """``clf_cbf`` and ``ft_cbf`` (``SlackedCLFCBF._build``; ``alpha_fn`` traced)."""
    p, m = method.params, tr.g.shape[1]
    V, lf_v, lg_v = tr.lie(method.spec.goal)
    h, lf_h, lg_h = tr.lie(method.spec.safe)
    q, A, b = _base(method)
    rv, rh = method._row_clf, method._row_cbf
    for j in range(m):
        A[rv][j] = lg_v[j]
        A[rh][j] = lg_h[j]
    b[rv] = -lf_v - p["c"] * V
    b[rh] = -lf_h - method.alpha_fn(h)
    q[:m] = tr.u_ref(method)
    return q, A, b


def _ecbf(tr: _Traced, method: Any, t: Any) -> Emitted:
    p, m = method.params, tr.g.shape[1]
    V, lf_v, lg_v = tr.lie(method.spec.goal)
    try:  # the method's own central differences (bit for bit where numpy's order is repeated)
        h, lf_h, lf2_h, lglf_h = tr.lie2_fd(method.spec.safe, float(p["fd_step"]))
    except TraceError:  # exact derivatives: within RTOL_ECBF of the differences
        h, lf_h, lf2_h, lglf_h = tr.lie2(method.spec.safe)
    q, A, b = _base(method)
    rv, rh = method._row_clf, method._row_cbf
    for j in range(m):
        A[rv][j] = lg_v[j]
        A[rh][j] = lglf_h[j]
    b[rv] = -lf_v - p["c"] * V
    b[rh] = -lf2_h - method.k1 * lf_h - method.k0 * h
    q[:m] = tr.u_ref(method)
    return q, A, b


def _fxt(tr: _Traced, method: Any, t: Any) -> Emitted:
    p, m = method.params, tr.g.shape[1]
    V, lf_v, lg_v = tr.lie(method.spec.goal)
    h, lf_h, lg_h = tr.lie(method.spec.safe)
    G = tr.G
    Vp = G.node("max", G.lift(V).idx, G.const(0.0).idx)
    q, A, b = _base(method)
    rv, rh = method._row_clf, method._row_cbf
    for j in range(m):
        A[rv][j] = lg_v[j]
        A[rh][j] = lg_h[j]
    A[rv][m] = -V
    b[rv] = -lf_v - p["alpha1"] * Vp ** G.lift(method.gamma1) - p["alpha2"] * Vp ** G.lift(method.gamma2)
    A[rh][m + 1] = h
    b[rh] = -lf_h
    q[:m] = tr.u_ref(method)
    q[m] = p["q1"]
    return q, A, b


def _segmented(tr: _Traced, method: Any, t: Any) -> Emitted:
    """Each segment's base QP at its local time; the active one chosen as ``segment_at``."""
    spec, G = method.spec, tr.G
    starts = [float(s) for s in spec.starts]
    tt = t + 1e-9 * spec.T
    parts = []
    for k, base in enumerate(method.bases):
        emit = EMITTERS.get(_key(base))
        if emit is None or emit is _segmented:
            raise TraceError(f"no generated kernel for the base method {type(base).__name__}")
        local = G.node("max", G.lift(t - starts[k]).idx, G.const(0.0).idx)
        parts.append(emit(tr, base, local))

    def choose(vals: list[Any]) -> Any:
        out = G.lift(vals[0])
        for k in range(1, len(vals)):
            out = G.node("sel", "ge", G.lift(tt).idx, G.lift(starts[k]).idx, G.lift(vals[k]).idx, out.idx)
        return out

    q0, A0, b0 = parts[0]
    q = [choose([pt[0][j] for pt in parts]) for j in range(len(q0))]
    A = [[choose([pt[1][i][j] for pt in parts]) for j in range(len(A0[0]))] for i in range(len(A0))]
    b = [choose([pt[2][i] for pt in parts]) for i in range(len(b0))]
    return q, A, b


def _key(method: Any) -> str:
    cls = type(method)
    return f"{cls.__module__}.{cls.__qualname__}"


EMITTERS: dict[str, Callable[[_Traced, Any, Any], Emitted]] = {
    "ptzcbf_bench.methods.pt_zcbf.PTZCBF": _pt_zcbf,
    "ptzcbf_bench.methods.clf_cbf.CLFCBF": _slacked,
    "ptzcbf_bench.methods.ft_cbf.FTCBF": _slacked,
    "ptzcbf_bench.methods.ecbf.ECBF": _ecbf,
    "ptzcbf_bench.methods.fxt_clf_cbf.FxTCLFCBF": _fxt,
    "ptzcbf_bench.methods.segmented.SegmentedMethod": _segmented,
}
"""The QP of each built-in method over traced nodes, by the method's exact class."""


@dataclass(frozen=True)
class Generated:
    """A generated kernel's source (the body of ``build``, ``rhs``, ``safe_lg``) and its constants.

    ``source`` defines ``build(X (1, n), t, mp, sp, q (1, nz), A (1, nc, nz), b (1, nc), hg (1,),
    hs (1,))``, ``rhs(x (n,), u (m,), sp, out (n,))``, ``rk4_plain(X (1, n), U (1, m), dt, sp, out (1, n))``
    and ``safe_lg(x (n,), sp, out (m,))`` (``L_g h_s``, for the backup input); ``sp`` (p,) holds
    every number of the traced code (so new parameter values reuse the compiled module).
    """

    source: str
    sp: np.ndarray
    libm: str = ""
    """Where numpy's functions differ from the C library's the kernels call (:func:`libm_disagreement`)."""


def generate(method: Any, system: Any) -> Generated | str:
    """Trace ``system`` and ``method``'s spec and emit the kernels' source, or why not."""
    emit = EMITTERS.get(_key(method))
    if emit is None:
        return f"no generated kernel for method class {_key(method)} (built-in methods only)"
    n, m = system.n, system.m
    G = Graph()
    try:
        with tracing(G):
            x = G.state(n).reshape(1, n)  # a batch of one: the batch code path, the one every system has
            u = G.state(m, "u").reshape(1, m)
            f = np.asarray(system.f(x), dtype=object).reshape(n)
            g = np.asarray(system.g(x), dtype=object).reshape(n, m)
            dyn = np.asarray(system.dynamics(x, u), dtype=object).reshape(n)
            tr = _Traced(G, x, f, g, system)
            q, A, b = emit(tr, method, G.node("t"))
            hg = np.asarray(method.spec.goal.value(x), dtype=object).reshape(())[()]
            hs, _lf, lg = tr.lie(method.spec.safe)
            outs = [G.lift(v) for v in [*q, *[a for row in A for a in row], *b, hg, hs]]
            dyn_s = [G.lift(v) for v in dyn]
            lg_s = [G.lift(v) for v in lg]
    except TraceError as exc:
        return f"cannot trace the system or spec: {exc}"
    except Exception as exc:  # noqa: BLE001 - user code on symbolic input may raise anything
        return f"cannot trace the system or spec ({type(exc).__name__}: {exc})"
    nz, nc = len(q), len(b)
    sp = np.array(G.consts, dtype=np.float64)
    return Generated(_source(G, outs, dyn_s, lg_s, nz, nc), sp, libm_disagreement(G))


def _source(G: Graph, outs: list[Sym], dyn: list[Sym], lg: list[Sym], nz: int, nc: int) -> str:
    """The module text of the three functions (see :class:`Generated`)."""
    head = "@njit(cache=True, nogil=True, error_model='numpy')"
    lines, names = G.emit(outs)
    src = [head, "def build(X, t, mp, sp, q, A, b, hg, hs):", "    x = X[0]"]
    src += [ln.replace("X[0, ", "x[") for ln in lines]
    k = 0
    for j in range(nz):
        src.append(f"    q[0, {j}] = {names[k]}")
        k += 1
    for i in range(nc):
        for j in range(nz):
            src.append(f"    A[0, {i}, {j}] = {names[k]}")
            k += 1
    for i in range(nc):
        src.append(f"    b[0, {i}] = {names[k]}")
        k += 1
    src += [f"    hg[0] = {names[k]}", f"    hs[0] = {names[k + 1]}", ""]
    for fname, args, vals in (("rhs", "x, u, sp, out", dyn), ("safe_lg", "x, sp, out", lg)):
        body, nm = G.emit(vals)
        src += [head, f"def {fname}({args}):"]
        src += [ln.replace("X[0, ", "x[") for ln in body]
        src += [f"    out[{i}] = {v}" for i, v in enumerate(nm)] + ["    return", ""]
    return "\n".join(src) + _RK4


_RK4 = '''

@njit(cache=True, nogil=True, error_model='numpy')
def rk4_plain(X, U, dt, sp, out):
    """rk4_step over rhs with U held (the ode4 tableau, numpy's order of operations)."""
    n = X.shape[1]
    x, u = X[0], U[0]
    W = np.empty((5, n))
    k1, k2, k3, k4, y = W[0], W[1], W[2], W[3], W[4]
    h2 = 0.5 * dt
    rhs(x, u, sp, k1)
    for i in range(n):
        y[i] = x[i] + h2 * k1[i]
    rhs(y, u, sp, k2)
    for i in range(n):
        y[i] = x[i] + h2 * k2[i]
    rhs(y, u, sp, k3)
    for i in range(n):
        y[i] = x[i] + dt * k3[i]
    rhs(y, u, sp, k4)
    c6 = dt / 6.0
    for i in range(n):
        out[0, i] = x[i] + c6 * (((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + k4[i])
'''
