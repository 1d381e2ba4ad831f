"""Compiled step kernels of the built-in methods on the seed's ACC: pt_zcbf, clf_cbf, ft_cbf, fxt_clf_cbf.

The same arithmetic as those methods' ``_build`` with ``lie_derivatives`` over the
ACC's ``f``, ``g`` and ``acc_spec``'s ``h_g``, ``h_s`` (:func:`acc_lie`), in the
:class:`~ptzcbf_bench.model.kernels.StepKernels` contract. The engines compare them with
``Method.build`` / ``build_batch`` and ``rk4_step`` bit for bit before every run and
use the Python path on any difference, so a kernel here can only make a run faster.
Private to the built-in methods.

The ``*_advance_build`` functions are deliberate copies that differ only in the build they
call: numba caches each compiled function on disk only when it calls module-level
functions, not a build passed in or closed over. ``kernel_mismatch`` (run before every
run, and in ``tests/test_compiled.py`` on every scenario x method pair) holds each equal to
``advance`` followed by ``build``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from ptzcbf_bench.systems.acc_kernels import acc_lie, acc_rk4

__all__ = ["acc_kernel_reason", "fxt_kernels", "ptzcbf_kernels", "slacked_kernels"]


@njit(cache=True, nogil=True)
def _sign(h: float) -> float:  # pragma: no cover - compiled
    """``np.sign`` on a scalar (0.0 at +-0, NaN at NaN)."""
    if h > 0.0:
        return 1.0
    if h < 0.0:
        return -1.0
    if h == 0.0:
        return 0.0
    return math.nan


@njit(cache=True, nogil=True)
def ptzcbf_build(
    X: Any, t: float, mp: Any, sp: Any, q: Any, A: Any, b: Any, hg: Any, hs: Any
) -> None:  # pragma: no cover - compiled
    """``pt_zcbf`` (28): ``z = (u, delta1, delta2)``, rows input_upper, input_lower, stability, safety.

    ``mp``: T, gamma1, gamma2, gain_cap, s_bar (NaN: none), u_hi, -u_lo.
    """
    T, gamma1, gamma2, cap, s_bar, b0, b1 = mp[0], mp[1], mp[2], mp[3], mp[4], mp[5], mp[6]
    coef = gamma1 * min(T / (T - t), cap) if t < T else gamma2
    has_sbar = s_bar == s_bar
    for i in range(X.shape[0]):
        h_g, lf_g, lg_g, h_s, lf_s, lg_s = acc_lie(X[i, 0], X[i, 1], X[i, 2], sp)
        hg[i] = h_g
        hs[i] = h_s
        for j in range(3):
            q[i, j] = 0.0
        A[i, 0, 0] = 1.0
        A[i, 0, 1] = 0.0
        A[i, 0, 2] = 0.0
        A[i, 1, 0] = -1.0
        A[i, 1, 1] = 0.0
        A[i, 1, 2] = 0.0
        A[i, 2, 0] = lg_g
        A[i, 2, 1] = -1.0
        A[i, 2, 2] = 0.0
        A[i, 3, 0] = lg_s
        A[i, 3, 1] = 0.0
        A[i, 3, 2] = h_s
        b[i, 0] = b0
        b[i, 1] = b1
        b[i, 2] = math.inf if (has_sbar and h_s > s_bar) else -lf_g - coef * h_g
        b[i, 3] = -lf_s


@njit(cache=True, nogil=True)
def ptzcbf_advance_build(
    k: int, t_next: float, dt: float, X: Any, U: Any, mp: Any, sp: Any, q: Any, A: Any, b: Any, hg: Any, hs: Any
) -> bool:  # pragma: no cover - compiled
    """RK4 from ``X[k]`` with ``U[k]`` into ``X[k+1]``, then :func:`ptzcbf_build` there (if finite)."""
    nxt = X[k + 1 : k + 2]
    acc_rk4(X[k : k + 1], U[k : k + 1], dt, sp, nxt)
    for j in range(nxt.shape[1]):
        if not math.isfinite(nxt[0, j]):
            return False
    ptzcbf_build(nxt, t_next, mp, sp, q, A, b, hg, hs)
    return True


@njit(cache=True, nogil=True)
def slacked_build(
    X: Any, t: float, mp: Any, sp: Any, q: Any, A: Any, b: Any, hg: Any, hs: Any
) -> None:  # pragma: no cover - compiled
    """``clf_cbf`` / ``ft_cbf``: ``z = (u, delta)``, rows input_upper, input_lower, clf, cbf.

    ``mp``: c, kind (0: ``gamma h``, 1: ``gamma h^3``, 2: ``gamma sign(h)|h|^rho``),
    gamma, rho, q_u (``-w_u u_ref``), u_hi, -u_lo.
    """
    c, kind, gamma, rho, qu, b0, b1 = mp[0], mp[1], mp[2], mp[3], mp[4], mp[5], mp[6]
    for i in range(X.shape[0]):
        V, lf_v, lg_v, h, lf_h, lg_h = acc_lie(X[i, 0], X[i, 1], X[i, 2], sp)
        hg[i] = V
        hs[i] = h
        q[i, 0] = qu
        q[i, 1] = 0.0
        A[i, 0, 0] = 1.0
        A[i, 0, 1] = 0.0
        A[i, 1, 0] = -1.0
        A[i, 1, 1] = 0.0
        A[i, 2, 0] = lg_v
        A[i, 2, 1] = -1.0
        A[i, 3, 0] = lg_h
        A[i, 3, 1] = 0.0
        if kind == 0.0:
            alpha = gamma * h
        elif kind == 1.0:
            alpha = gamma * h * h * h
        else:
            alpha = gamma * (_sign(h) * abs(h) ** rho)
        b[i, 0] = b0
        b[i, 1] = b1
        b[i, 2] = -lf_v - c * V
        b[i, 3] = -lf_h - alpha


@njit(cache=True, nogil=True)
def slacked_advance_build(
    k: int, t_next: float, dt: float, X: Any, U: Any, mp: Any, sp: Any, q: Any, A: Any, b: Any, hg: Any, hs: Any
) -> bool:  # pragma: no cover - compiled
    """RK4 from ``X[k]`` with ``U[k]`` into ``X[k+1]``, then :func:`slacked_build` there (if finite)."""
    nxt = X[k + 1 : k + 2]
    acc_rk4(X[k : k + 1], U[k : k + 1], dt, sp, nxt)
    for j in range(nxt.shape[1]):
        if not math.isfinite(nxt[0, j]):
            return False
    slacked_build(nxt, t_next, mp, sp, q, A, b, hg, hs)
    return True


@njit(cache=True, nogil=True)
def fxt_build(
    X: Any, t: float, mp: Any, sp: Any, q: Any, A: Any, b: Any, hg: Any, hs: Any
) -> None:  # pragma: no cover - compiled
    """``fxt_clf_cbf``: ``z = (u, delta1, delta2)``, rows input_upper, input_lower, fxt_clf, cbf.

    ``mp``: alpha1, alpha2, gamma1, gamma2, q1, q_u, u_hi, -u_lo.
    """
    a1, a2, g1, g2, q1, qu, b0, b1 = mp[0], mp[1], mp[2], mp[3], mp[4], mp[5], mp[6], mp[7]
    for i in range(X.shape[0]):
        V, lf_v, lg_v, h, lf_h, lg_h = acc_lie(X[i, 0], X[i, 1], X[i, 2], sp)
        hg[i] = V
        hs[i] = h
        Vp = V if V >= 0.0 else (0.0 if V < 0.0 else math.nan)  # np.maximum(V, 0.0)
        q[i, 0] = qu
        q[i, 1] = q1
        q[i, 2] = 0.0
        A[i, 0, 0] = 1.0
        A[i, 0, 1] = 0.0
        A[i, 0, 2] = 0.0
        A[i, 1, 0] = -1.0
        A[i, 1, 1] = 0.0
        A[i, 1, 2] = 0.0
        A[i, 2, 0] = lg_v
        A[i, 2, 1] = -V
        A[i, 2, 2] = 0.0
        A[i, 3, 0] = lg_h
        A[i, 3, 1] = 0.0
        A[i, 3, 2] = h
        b[i, 0] = b0
        b[i, 1] = b1
        b[i, 2] = -lf_v - a1 * Vp**g1 - a2 * Vp**g2
        b[i, 3] = -lf_h


@njit(cache=True, nogil=True)
def fxt_advance_build(
    k: int, t_next: float, dt: float, X: Any, U: Any, mp: Any, sp: Any, q: Any, A: Any, b: Any, hg: Any, hs: Any
) -> bool:  # pragma: no cover - compiled
    """RK4 from ``X[k]`` with ``U[k]`` into ``X[k+1]``, then :func:`fxt_build` there (if finite)."""
    nxt = X[k + 1 : k + 2]
    acc_rk4(X[k : k + 1], U[k : k + 1], dt, sp, nxt)
    for j in range(nxt.shape[1]):
        if not math.isfinite(nxt[0, j]):
            return False
    fxt_build(nxt, t_next, mp, sp, q, A, b, hg, hs)
    return True


def acc_kernel_reason(
    method: Any, exact_class: Any, system: Any, disturbance: Any, *, u_ref: bool = True
) -> str | np.ndarray:
    """The system parameters ``sp`` for these kernels, or why they do not apply.

    ``disturbance`` is not a reason here: the fast engine asks without it and takes the
    plant step in Python when there is one.
    """
    from ptzcbf_bench.systems.acc import ACC

    if type(method) is not exact_class or type(system) is not ACC or type(method.system) is not ACC:
        return f"not the ACC with the {exact_class.name} method"
    if disturbance is not None:
        return "a disturbance is given"
    if method.system.params != system.params:
        return "model mismatch"
    spec = method.spec
    ex, inp = spec.extras, spec.inputs
    if "v_d" not in ex or "tau_d" not in ex or inp.lower is None or inp.upper is None or inp.m != 1:
        return "not the seed's spec"
    if inp.A_u.shape != (2, 1) or inp.A_u[0, 0] != 1.0 or inp.A_u[1, 0] != -1.0:
        return "not the seed's input box"
    p = method.params
    if u_ref and not isinstance(p.get("u_ref"), float):
        return "u_ref is not a constant"
    if u_ref and not isinstance(p.get("w_u"), float):
        return "w_u is not a single weight"
    sp_ = system.params
    return np.array([sp_["M"], sp_["f0"], sp_["f1"], sp_["f2"], sp_["a_L"], ex["v_d"], ex["tau_d"]], dtype=np.float64)


def ptzcbf_kernels(method: Any, exact_class: Any, system: Any, disturbance: Any) -> Any:
    """:class:`StepKernels` for ``pt_zcbf`` (without ``delta2_nonneg``), or a reason."""
    from ptzcbf_bench.model.kernels import StepKernels

    sp = acc_kernel_reason(method, exact_class, system, disturbance, u_ref=False)
    if isinstance(sp, str):
        return sp
    p = method.params
    if p["delta2_nonneg"]:
        return "delta2_nonneg"
    b_u = method.spec.inputs.b_u
    sb = p["s_bar"]
    mp = np.array(
        [method.spec.T, p["gamma1"], p["gamma2"], p["gain_cap"], np.nan if sb is None else sb, b_u[0], b_u[1]],
        dtype=np.float64,
    )
    return StepKernels("acc-pt_zcbf", ptzcbf_build, acc_rk4, mp, sp, ptzcbf_advance_build)


def slacked_kernels(method: Any, exact_class: Any, system: Any, disturbance: Any, kind: int, rho: float) -> Any:
    """:class:`StepKernels` for ``clf_cbf`` (kind 0 / 1) and ``ft_cbf`` (kind 2), or a reason."""
    from ptzcbf_bench.model.kernels import StepKernels

    sp = acc_kernel_reason(method, exact_class, system, disturbance)
    if isinstance(sp, str):
        return sp
    p = method.params
    b_u = method.spec.inputs.b_u
    qu = -method._w_u[0] * p["u_ref"]
    gamma = p["gamma"]
    mp = np.array([p["c"], float(kind), gamma, rho, qu, b_u[0], b_u[1]], dtype=np.float64)
    return StepKernels(f"acc-{exact_class.name}", slacked_build, acc_rk4, mp, sp, slacked_advance_build)


def fxt_kernels(method: Any, exact_class: Any, system: Any, disturbance: Any) -> Any:
    """:class:`StepKernels` for ``fxt_clf_cbf`` (without ``delta2_nonneg``), or a reason."""
    from ptzcbf_bench.model.kernels import StepKernels

    sp = acc_kernel_reason(method, exact_class, system, disturbance)
    if isinstance(sp, str):
        return sp
    p = method.params
    if p["delta2_nonneg"]:
        return "delta2_nonneg"
    b_u = method.spec.inputs.b_u
    qu = -method._w_u[0] * p["u_ref"]
    mp = np.array(
        [p["alpha1"], p["alpha2"], method.gamma1, method.gamma2, p["q1"], qu, b_u[0], b_u[1]], dtype=np.float64
    )
    return StepKernels(f"acc-{exact_class.name}", fxt_build, acc_rk4, mp, sp, fxt_advance_build)
