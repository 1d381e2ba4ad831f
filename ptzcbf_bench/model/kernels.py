"""Contracts every engine shares: the compiled-kernel interfaces, the RK4 step, the step count.

Engines (the generic loop, the fast engine, the batch engine) depend on these; methods and
systems provide kernels through them (``Method.step_kernels``, ``ControlAffineSystem.plant_kernel``)
without importing any engine.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.errors import InvalidArgument

if TYPE_CHECKING:
    from ptzcbf_bench.model.method import Method
    from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = [
    "PlantKernel",
    "StepKernels",
    "held_input_rhs",
    "kernel_mismatch",
    "n_steps",
    "plant_mismatch",
    "rk4_step",
]

RHS = Callable[[float, FloatArray], FloatArray]
"""A right-hand side ``xdot = rhs(t (s), x (n,)) -> (n,)``."""


def n_steps(dt: float, horizon: float) -> int:
    """Number of steps ``K = horizon / dt``; it must be an integer (to 1e-9 relative)."""
    dt = positive_float("dt", dt)
    horizon = positive_float("horizon", horizon)
    K = round(horizon / dt)
    if K < 1 or abs(K * dt - horizon) > 1e-9 * horizon:
        raise InvalidArgument(
            "horizon", horizon, f"must be a whole multiple of dt={dt!r} (horizon/dt={horizon / dt!r})"
        )
    return int(K)


def rk4_step(rhs: Callable[[float, FloatArray], FloatArray], t: float, x: FloatArray, dt: float) -> FloatArray:
    """One classic Runge-Kutta 4 step of ``xdot = rhs(t, x)`` (the ``ode4`` tableau)."""
    h2 = 0.5 * dt
    k1 = rhs(t, x)
    k2 = rhs(t + h2, x + h2 * k1)
    k3 = rhs(t + h2, x + h2 * k2)
    k4 = rhs(t + dt, x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def held_input_rhs(system: ControlAffineSystem, u: FloatArray, disturbance: RHS | None = None) -> RHS:
    """The plant's right-hand side over one step with the input ``u`` held (zero-order hold).

    ``rhs(t, x) = system.dynamics(x, u) + disturbance(t, x)`` (the disturbance only if
    given), the arithmetic of every engine's Python plant step: the generic loop and the
    fast engine pass it to :func:`rk4_step`, so their steps agree bit for bit.

    Parameters
    ----------
    system : ControlAffineSystem
    u : ndarray, shape (m,)
        The held input (not copied: the caller must not change it during the step).
    disturbance : callable, optional
        ``d(t (s), x (n,)) -> (n,)``, added to the dynamics.

    Returns
    -------
    callable
        ``rhs(t (s), x (n,)) -> xdot (n,)``.
    """

    def rhs(t: float, xs: FloatArray) -> FloatArray:
        dx = system.dynamics(xs, u)
        if disturbance is not None:
            dx = dx + disturbance(t, xs)
        return dx

    return rhs


@dataclass(frozen=True)
class StepKernels:
    """Compiled per-step pieces of one method on one system (numba ``njit`` functions).

    Both work on a batch of ``B`` members (the single engine passes ``B = 1``) and must
    reproduce the generic path's arithmetic exactly (same operations in the same
    order, so that results agree bit for bit; the engines check this before use).

    Attributes
    ----------
    name : str
        Label recorded in ``meta["engine"]`` (``"acc-pt_zcbf"``).
    build : callable
        ``build(X (B, n), t, mp, sp, q (B, nz), A (B, nc, nz), b (B, nc), hg (B,), hs (B,))``
        writes the QP of :meth:`Method.build` at ``(X[i], t)`` and the goal and safe
        functions' values; ``t`` in seconds.
    advance : callable
        ``advance(X (B, n), U (B, m), dt, sp, out (B, n))`` writes one classic RK4 step of
        length ``dt`` (s) of ``xdot = f(x) + g(x) u`` with ``U`` held.
    mp, sp : ndarray of float64, shape (p,)
        The method's and the system's parameters as the kernels read them.
    advance_build : callable, optional
        The single engine's fused step, one compiled call instead of two (numba's
        dispatch costs ~0.1 us per argument):
        ``advance_build(k, t_next, dt, X (K+1, n), U (K+1, m), mp, sp, q, A, b, hg, hs)``
        does ``advance`` from ``X[k]`` with ``U[k]`` into ``X[k+1]`` and returns False if
        that is not finite, else ``build`` at ``(X[k+1], t_next)`` (``B = 1`` buffers) and
        returns True. Without it the engine calls ``advance`` and ``build`` in turn.
    """

    name: str
    build: Callable[..., None]
    advance: Callable[..., None]
    mp: FloatArray
    sp: FloatArray
    advance_build: Callable[..., bool] | None = None


@dataclass(frozen=True)
class PlantKernel:
    """A system's compiled RK4 step (numba), for the fast engine when the method has no kernels.

    Attributes
    ----------
    name : str
        Label recorded in ``meta["engine"]``.
    advance : callable
        ``advance(X (B, n), U (B, m), dt, sp, out (B, n))``: one classic RK4 step of
        ``xdot = dynamics(x, u)`` with ``U`` held, the same arithmetic as
        :func:`~ptzcbf_bench.engine.simulate.rk4_step` over ``system.dynamics``.
    sp : ndarray of float64
        The system's parameters as the kernel reads them.
    """

    name: str
    advance: Callable[..., None]
    sp: FloatArray


def kernel_mismatch(
    kern: StepKernels,
    method: Method,
    system: ControlAffineSystem,
    X: FloatArray,
    t0: float,
    dt: float,
    *,
    per_state: bool,
) -> str:
    """Compare ``kern`` with the generic path at states ``X`` (B, n): ``""`` if bit-identical.

    The QP (``q``, ``A``, ``b`` with signed zeros), ``h_g`` and ``h_s`` are compared at
    ``t0``, just before ``T`` and after ``T``; the RK4 step on inputs spread over the
    first row of the input box. ``per_state``: against :meth:`Method.build` per state
    (the single engine) rather than :meth:`Method.build_batch` (the batch path).
    """
    B, n = X.shape
    nz, nc = len(method.var_names), len(method.row_names)
    T = method.spec.T
    for t in (t0, T - 0.5 * dt, T + 1.0):
        if per_state:
            qps = [method.build(X[i], t) for i in range(B)]
            ref_q = np.stack([qp.q for qp in qps])
            ref_A = np.stack([qp.A for qp in qps])
            ref_b = np.stack([qp.b for qp in qps])
        else:
            batch = method.build_batch(X, t)
            ref_q, ref_A, ref_b = batch.q, batch.A, batch.b
        q, A, b = np.zeros((B, nz)), np.zeros((B, nc, nz)), np.zeros((B, nc))
        hg, hs = np.zeros(B), np.zeros(B)
        kern.build(X, float(t), kern.mp, kern.sp, q, A, b, hg, hs)
        for name, got, want in (
            ("q", q, ref_q),
            ("A", A, ref_A),
            ("b", b, ref_b),
            ("h_g", hg, method.spec.goal.value(X)),
            ("h_s", hs, method.spec.safe.value(X)),
        ):
            want = np.asarray(want, dtype=np.float64)
            if got.shape != want.shape or not np.array_equal(np.signbit(got), np.signbit(want)):
                return f"{name} at t={t:g}"
            if not np.array_equal(got, want, equal_nan=True):
                return f"{name} at t={t:g}"
    b_u = method.spec.inputs.b_u
    scale = float(b_u[0]) if b_u.size and math.isfinite(float(b_u[0])) else 1.0
    U = np.linspace(-1.0, 1.0, B)[:, None] * np.full((1, system.m), scale)
    if per_state:

        def held(u: FloatArray) -> Callable[[float, FloatArray], FloatArray]:
            return lambda _t, xs: system.dynamics(xs, u)

        want_x = np.stack([rk4_step(held(U[i]), t0, X[i], dt) for i in range(B)])
    else:
        want_x = rk4_step(lambda _t, xs: system.dynamics(xs, U), t0, X, dt)
    got_x = np.empty((B, n))
    kern.advance(X, U, dt, kern.sp, got_x)
    if not np.array_equal(got_x, want_x, equal_nan=True):
        return "rk4 step"
    if per_state and kern.advance_build is not None:
        # the fused step against advance + build, row by row
        for i in range(B):
            Xi, Ui = np.stack([X[i], np.zeros(n)]), np.stack([U[i], U[i]])
            bufs = [np.zeros((1, nz)), np.zeros((1, nc, nz)), np.zeros((1, nc)), np.zeros(1), np.zeros(1)]
            finite = kern.advance_build(0, t0 + dt, dt, Xi, Ui, kern.mp, kern.sp, *bufs)
            ref = [np.zeros((1, nz)), np.zeros((1, nc, nz)), np.zeros((1, nc)), np.zeros(1), np.zeros(1)]
            kern.build(got_x[i : i + 1], t0 + dt, kern.mp, kern.sp, *ref)
            if not np.array_equal(Xi[1], got_x[i], equal_nan=True):
                return "advance_build step"
            same = all(
                np.array_equal(g, w, equal_nan=True) and np.array_equal(np.signbit(g), np.signbit(w))
                for g, w in zip(bufs, ref, strict=True)
            )
            if finite and not same:
                return "advance_build QP"
    return ""


def plant_mismatch(pk: PlantKernel, method: Method, system: ControlAffineSystem, X: FloatArray, dt: float) -> str:
    """Compare a plant kernel with ``rk4_step`` over ``system.dynamics`` per state: ``""`` if identical."""
    B, n = X.shape
    b_u = method.spec.inputs.b_u
    scale = float(b_u[0]) if b_u.size and math.isfinite(float(b_u[0])) else 1.0
    U = np.linspace(-1.0, 1.0, B)[:, None] * np.full((1, system.m), scale)
    got = np.empty((B, n))
    pk.advance(X, U, dt, pk.sp, got)
    for i in range(B):
        u = U[i]
        want = rk4_step(lambda _t, xs, u=u: system.dynamics(xs, u), 0.0, X[i], dt)  # type: ignore[misc]
        if not np.array_equal(got[i], want, equal_nan=True):
            return "rk4 step"
    return ""
