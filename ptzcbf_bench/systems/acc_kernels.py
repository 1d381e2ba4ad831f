"""Compiled kernels of the seed's ACC (numba): the plant's RK4 step and right-hand side, the
Lie derivatives of ``acc_spec``, and the seed scenarios' disturbance.

The same arithmetic as :func:`ptzcbf_bench.engine.simulate.rk4_step` over :meth:`ACC.dynamics`
(:func:`acc_rhs`: ``ACC.dynamics`` at one state), as :func:`ptzcbf_bench.model.spec.lie_derivatives`
over ``ACC.f``, ``ACC.g`` and ``acc_spec``'s ``h_g = (v_f - v_d)^2``, ``h_s = tau_d v_f - D``
(the zero terms of the dot products kept, so that signed zeros agree), and as the
disturbance of :mod:`ptzcbf_bench.scenarios.acc_seed` (:func:`acc_seed_disturbance`). Every
user of these kernels (the fast engine, the batch path) compares them with the Python path
bit for bit before a run. ``sp`` is ``(M, f0, f1, f2, a_L[, v_d, tau_d])``.
"""

from __future__ import annotations

import math
from typing import Any

from numba import njit

__all__ = ["acc_lie", "acc_rhs", "acc_rk4", "acc_seed_disturbance"]


@njit(cache=True, nogil=True)
def acc_rhs(x: Any, u: Any, sp: Any, out: Any) -> None:  # pragma: no cover - compiled
    """``ACC.dynamics(x, u)`` at one state ``x`` (3,), ``u`` (1,): ``(-F_r(v_f)/M + u/M, a_L, v_l - v_f)``."""
    M, f0, f1, f2, aL = sp[0], sp[1], sp[2], sp[3], sp[4]
    vf = x[0]
    fr = f0 + f1 * vf + f2 * vf * vf
    out[0] = -fr / M + (1.0 / M) * u[0]
    out[1] = aL
    out[2] = x[1] - vf


@njit(cache=True, nogil=True)
def acc_seed_disturbance(t: float, x: Any, dp: Any, out: Any) -> None:  # pragma: no cover - compiled
    """The seed scenarios' ``d(t, x) = (C_delta/M |v_f - v_d|, a_amp sin(w t), 0)`` (eq. (51) and the leader).

    ``dp`` is ``(C_delta / M, v_d, a_amp, w)``; ``t`` in seconds.
    """
    out[0] = dp[0] * abs(x[0] - dp[1])
    out[1] = dp[2] * math.sin(dp[3] * t)
    for i in range(2, out.shape[0]):
        out[i] = 0.0


@njit(cache=True, nogil=True)
def acc_lie(
    vf: float, vl: float, D: float, sp: Any
) -> tuple[float, float, float, float, float, float]:  # pragma: no cover - compiled
    """``(h_g, L_f h_g, L_g h_g, h_s, L_f h_s, L_g h_s)`` at one state ``(v_f, v_l, D)``."""
    M, f0, f1, f2, aL, v_d, tau_d = sp[0], sp[1], sp[2], sp[3], sp[4], sp[5], sp[6]
    invM = 1.0 / M
    fx0 = -(f0 + f1 * vf + f2 * vf * vf) / M
    fx2 = vl - vf
    e = vf - v_d
    V = e * e
    dg0 = 2.0 * (vf - v_d)
    lf_v = dg0 * fx0 + 0.0 * aL + 0.0 * fx2
    lg_v = dg0 * invM + 0.0 * 0.0 + 0.0 * 0.0
    h = tau_d * vf - D
    lf_h = tau_d * fx0 + 0.0 * aL + -1.0 * fx2
    lg_h = tau_d * invM + 0.0 * 0.0 + -1.0 * 0.0
    return V, lf_v, lg_v, h, lf_h, lg_h


@njit(cache=True, nogil=True)
def acc_rk4(X: Any, U: Any, dt: float, sp: Any, out: Any) -> None:  # pragma: no cover - compiled
    """``rk4_step`` over ``ACC.dynamics`` (``f + g u``) with the input held."""
    M, f0, f1, f2, aL = sp[0], sp[1], sp[2], sp[3], sp[4]
    invM = 1.0 / M
    h2 = 0.5 * dt
    c6 = dt / 6.0
    for i in range(X.shape[0]):
        u = U[i, 0]
        gu0 = invM * u
        gu1 = 0.0 * u
        x0 = X[i, 0]
        x1 = X[i, 1]
        x2 = X[i, 2]  # D does not enter the ACC's dynamics
        a0 = -(f0 + f1 * x0 + f2 * x0 * x0) / M + gu0
        a1 = aL + gu1
        a2 = (x1 - x0) + gu1
        y0 = x0 + h2 * a0
        y1 = x1 + h2 * a1
        b0_ = -(f0 + f1 * y0 + f2 * y0 * y0) / M + gu0
        b1_ = aL + gu1
        b2_ = (y1 - y0) + gu1
        y0 = x0 + h2 * b0_
        y1 = x1 + h2 * b1_
        c0 = -(f0 + f1 * y0 + f2 * y0 * y0) / M + gu0
        c1 = aL + gu1
        c2 = (y1 - y0) + gu1
        y0 = x0 + dt * c0
        y1 = x1 + dt * c1
        d0 = -(f0 + f1 * y0 + f2 * y0 * y0) / M + gu0
        d1 = aL + gu1
        d2 = (y1 - y0) + gu1
        out[i, 0] = x0 + c6 * (a0 + 2.0 * b0_ + 2.0 * c0 + d0)
        out[i, 1] = x1 + c6 * (a1 + 2.0 * b1_ + 2.0 * c1 + d1)
        out[i, 2] = x2 + c6 * (a2 + 2.0 * b2_ + 2.0 * c2 + d2)
