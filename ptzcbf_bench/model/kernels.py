"""Contracts every engine shares: the compiled-kernel interfaces, the RK4 step, the step count.

Engines (the generic loop, the fast engine, the batch engine) depend on these; methods, systems and
disturbances provide kernels through them (``Method.step_kernels``, ``ControlAffineSystem.plant_kernel``,
a disturbance's ``kernel`` attribute, see :func:`with_kernel`) without importing any engine. A system's
plant kernel with an ``rhs`` and a disturbance with a kernel make :func:`disturbed_plant`: the compiled
RK4 of ``f + g u + d``, checked against :func:`rk4_step` over :func:`held_input_rhs` before use.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.disturbance_kernels import (
    DisturbanceKernel,
    disturbance_kernel,
    with_kernel,
)
from ptzcbf_bench.model.errors import InvalidArgument

if TYPE_CHECKING:
    from ptzcbf_bench.model.method import Method
    from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = [
    "DisturbanceKernel",
    "DisturbedPlant",
    "PlantKernel",
    "StepKernels",
    "disturbance_kernel",
    "disturbed_plant",
    "held_input_rhs",
    "kernel_mismatch",
    "n_steps",
    "plant_mismatch",
    "rk4_step",
    "with_kernel",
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
        Label recorded in ``meta["engine"]`` (``"generated"``).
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
    rhs : callable, optional
        ``rhs(x (n,), u (m,), sp, out (n,))`` writes ``dynamics(x, u)`` at one state, the
        same arithmetic as :meth:`~ptzcbf_bench.model.system.ControlAffineSystem.dynamics`.
        With it, a disturbance that has a :class:`DisturbanceKernel` runs compiled too.
    """

    name: str
    advance: Callable[..., None]
    sp: FloatArray
    rhs: Callable[..., None] | None = None


def kernel_mismatch(
    kern: StepKernels,
    method: Method,
    system: ControlAffineSystem,
    X: FloatArray,
    t0: float,
    dt: float,
    *,
    per_state: bool,
    fused: bool = False,
) -> str:
    """Compare ``kern`` with the generic path at states ``X`` (B, n): ``""`` if bit-identical.

    The QP (``q``, ``A``, ``b`` with signed zeros), ``h_g`` and ``h_s`` are compared at ``t0``, just before
    ``T`` and after ``T``; the RK4 step on inputs spread over the first row of the input box. ``per_state``:
    against :meth:`Method.build` per state (the single engine) rather than :meth:`Method.build_batch` (the
    batch path); ``fused`` (with ``per_state``): also ``advance_build`` against ``advance`` + ``build``, for
    an engine that runs it (the fast engine); off, it is not called, so not compiled (issue 14).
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
    U = _spread_inputs(method, system, B)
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
    if per_state and fused and kern.advance_build is not None:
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
    U = _spread_inputs(method, system, B)
    got = np.empty((B, n))
    pk.advance(X, U, dt, pk.sp, got)
    for i in range(B):
        u = U[i]
        want = rk4_step(lambda _t, xs, u=u: system.dynamics(xs, u), 0.0, X[i], dt)  # type: ignore[misc]
        if not np.array_equal(got[i], want, equal_nan=True):
            return "rk4 step"
    return ""


# -- the compiled plant step with a disturbance: RK4 of f + g u + d ----------------------------
@dataclass(frozen=True)
class DisturbedPlant:
    """The fast engine's compiled plant step with a disturbance (made by :func:`disturbed_plant`).

    The arithmetic of :func:`rk4_step` over :func:`held_input_rhs` (``dynamics(x, u) + d(t, x)``
    at each stage, in that order), from the system's :attr:`PlantKernel.rhs` and the
    disturbance's :attr:`DisturbanceKernel.d`.

    Attributes
    ----------
    name : str
        Label recorded in ``meta["engine"]`` (``"generated kernel + generated d(t, x) kernel"``).
    advance : callable
        ``advance(k, t, dt, X (K+1, n), U (K+1, m), sp, dp) -> bool`` writes one RK4 step from
        ``X[k]`` at ``t`` (s) with ``U[k]`` held into ``X[k+1]``; returns whether that is finite
        (the generic loop's test: ``math.isfinite(sum(x_next))``).
    advance_build : callable or None
        With the method's :class:`StepKernels`:
        ``advance_build(k, t, t_next, dt, X, U, sp, dp, mp, ksp, q, A, b, hg, hs) -> bool``,
        ``advance`` then (if finite) the kernels' ``build`` at ``(X[k+1], t_next)``.
    sp, dp : ndarray of float64
        The system's and the disturbance's parameters.
    """

    name: str
    advance: Callable[..., bool]
    advance_build: Callable[..., bool] | None
    sp: FloatArray
    dp: FloatArray


_COMPILED: dict[tuple[Any, Any, Any], tuple[Any, Any]] = {}


def _compile_disturbed(rhs: Any, d: Any, build: Any) -> tuple[Any, Any]:
    """numba's ``advance`` and (if ``build``) ``advance_build`` over ``rhs`` and ``d``, made once per process.

    Closures over the kernels (numba cannot cache them on disk): each compiles on its first
    call, about a second, once per process; the engine calls one of them.
    """
    key = (rhs, d, build)
    if key in _COMPILED:
        return _COMPILED[key]
    import numba

    @numba.njit(nogil=True, inline="always")
    def rk4(k: Any, t: Any, dt: Any, X: Any, U: Any, sp: Any, dp: Any) -> bool:  # pragma: no cover
        n = X.shape[1]
        x, u = X[k], U[k]
        W = np.empty((6, n))  # k1..k4, the stage state, the stage's disturbance
        y, dd = W[4], W[5]
        h2 = 0.5 * dt
        for st in range(4):  # rhs(t, x), rhs(t + h2, x + h2 k1), rhs(t + h2, x + h2 k2), rhs(t + dt, x + dt k3)
            ks = W[st]
            if st == 0:
                rhs(x, u, sp, ks)
                d(t, x, dp, dd)
            else:
                c = dt if st == 3 else h2
                for i in range(n):
                    y[i] = x[i] + c * W[st - 1, i]
                rhs(y, u, sp, ks)
                d(t + c, y, dp, dd)
            for i in range(n):
                ks[i] = ks[i] + dd[i]
        c6 = dt / 6.0
        s = 0.0
        for i in range(n):
            v = x[i] + c6 * (W[0, i] + 2.0 * W[1, i] + 2.0 * W[2, i] + W[3, i])
            X[k + 1, i] = v
            s += v
        return math.isfinite(s)

    @numba.njit(nogil=True)
    def advance(k: Any, t: Any, dt: Any, X: Any, U: Any, sp: Any, dp: Any) -> bool:  # pragma: no cover
        return rk4(k, t, dt, X, U, sp, dp)

    advance_build = None
    if build is not None:

        @numba.njit(nogil=True)
        def advance_build(k, t, t_next, dt, X, U, sp, dp, mp, ksp, q, A, b, hg, hs):  # type: ignore[no-untyped-def]  # pragma: no cover
            if not rk4(k, t, dt, X, U, sp, dp):
                return False
            build(X[k + 1 : k + 2], t_next, mp, ksp, q, A, b, hg, hs)
            return True

    _COMPILED[key] = (advance, advance_build)
    return advance, advance_build


def disturbed_plant(
    system: ControlAffineSystem,
    method: Method,
    disturbance: Any,
    X: FloatArray,
    dt: float,
    kernels: StepKernels | None = None,
    plant: PlantKernel | str | None = None,
) -> DisturbedPlant | str:
    """The compiled RK4 of ``f + g u + d`` for this system and disturbance, or why there is none.

    Needs a :class:`PlantKernel` with an ``rhs`` (``plant``, or the system's ``plant_kernel()``) and the disturbance's
    :class:`DisturbanceKernel`; the method's ``kernels`` (already verified by
    :func:`kernel_mismatch`) add the fused ``advance_build`` over their ``build``. Before it is
    returned, the step is compared bit for bit with :func:`rk4_step` over :func:`held_input_rhs`
    at the states ``X`` (B, n), on inputs spread over the input box, at several times (the
    disturbance itself too).
    """
    dk = disturbance_kernel(disturbance, system.n)
    if isinstance(dk, str):
        return dk
    hook = getattr(system, "plant_kernel", None)
    try:
        if plant is not None:
            pk = plant
        else:
            pk = hook() if hook is not None else f"system {system.name!r} has no plant kernel"
    except Exception as exc:  # noqa: BLE001 - a plugin system's hook: the Python plant instead
        pk = f"{type(system).__name__}.plant_kernel raised {exc!r}"
    if isinstance(pk, str):
        return pk
    if not isinstance(pk, PlantKernel) or pk.rhs is None:
        return f"the system's plant kernel {getattr(pk, 'name', pk)!r} has no rhs"
    try:
        advance, advance_build = _compile_disturbed(pk.rhs, dk.d, None if kernels is None else kernels.build)
        out = DisturbedPlant(f"{pk.name} kernel + {dk.name} kernel", advance, advance_build, pk.sp, dk.dp)
        with np.errstate(all="ignore"):
            why = _disturbed_mismatch(out, dk, method, system, disturbance, X, dt, kernels)
    except Exception as exc:  # noqa: BLE001 - a kernel numba cannot type: the Python plant instead
        return f"compiling f + g u + d failed ({type(exc).__name__})"
    return f"the compiled f + g u + d differs from rk4_step ({why})" if why else out


def _same(got: FloatArray, want: Any) -> bool:
    """Equal bit for bit, signed zeros too; NaN equals NaN (whatever its sign bit)."""
    want = np.asarray(want, dtype=np.float64)
    if got.shape != want.shape:
        return False
    if got.tobytes() == want.tobytes():  # the usual case, and the cheapest test
        return True
    if not np.array_equal(got, want, equal_nan=True):
        return False
    num = ~np.isnan(got)
    return bool(np.array_equal(np.signbit(got[num]), np.signbit(want[num])))


def _spread_inputs(method: Method, system: ControlAffineSystem, B: int) -> FloatArray:
    """``B`` inputs spread over ``[-1, 1]`` times the first bound of the input box (1 if unbounded)."""
    b_u = method.spec.inputs.b_u
    scale = float(b_u[0]) if b_u.size and math.isfinite(float(b_u[0])) else 1.0
    U: FloatArray = np.linspace(-1.0, 1.0, B)[:, None] * np.full((1, system.m), scale)
    return U


def _disturbed_mismatch(
    plant: DisturbedPlant,
    dk: DisturbanceKernel,
    method: Method,
    system: ControlAffineSystem,
    disturbance: Any,
    X: FloatArray,
    dt: float,
    kernels: StepKernels | None,
) -> str:
    """``""`` if ``plant`` (and ``dk.d``) equal the Python path at ``X`` (B, n) bit for bit, else where not.

    At four times (0, mid-step, just before ``T``, late), each state with its own input: the step
    the engine will call (``advance_build`` with kernels, its QP against their ``build`` at the
    Python step's state; else ``advance``) against :func:`rk4_step` over :func:`held_input_rhs`.
    """
    B, n = X.shape
    nz, nc = len(method.var_names), len(method.row_names)
    U, T = _spread_inputs(method, system, B), float(method.spec.T)
    Xb, Ub, got_d = np.full((2, n), np.nan), np.zeros((2, system.m)), np.zeros(n)
    fused = plant.advance_build if kernels is not None else None
    for t in (0.0, 0.37 * dt + 0.5, T - 0.5 * dt, 1000.0 / 3.0):
        for i in range(B):
            x, u = np.ascontiguousarray(X[i]), np.ascontiguousarray(U[i])
            dk.d(t, x, plant.dp, got_d)
            if not _same(got_d, disturbance(t, x)):
                return f"the disturbance at t={t:g}"
            want = rk4_step(held_input_rhs(system, u, disturbance), t, x, dt)
            Xb[0], Ub[0] = x, u
            got = [np.zeros((1, nz)), np.zeros((1, nc, nz)), np.zeros((1, nc)), np.zeros(1), np.zeros(1)]
            if fused is not None and kernels is not None:
                kp = (kernels.mp, kernels.sp)
                finite = fused(0, t, t + dt, dt, Xb, Ub, plant.sp, plant.dp, *kp, *got)
            else:
                finite = plant.advance(0, t, dt, Xb, Ub, plant.sp, plant.dp)
            if not _same(Xb[1], want) or bool(finite) != math.isfinite(sum(want.tolist())):
                return f"rk4 step at t={t:g}"
            if fused is not None and kernels is not None and finite:
                ref = [np.zeros((1, nz)), np.zeros((1, nc, nz)), np.zeros((1, nc)), np.zeros(1), np.zeros(1)]
                kernels.build(want[None, :], t + dt, kernels.mp, kernels.sp, *ref)
                if not all(_same(g, r) for g, r in zip(got, ref, strict=True)):
                    return f"advance_build QP at t={t:g}"
    return ""
