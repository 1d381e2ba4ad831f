"""What every engine shares: the RK4 step, the held-input right-hand side, the step count, and a
disturbance's compiled twin (a ``kernel`` attribute, see :func:`with_kernel`), which a disturbance
provides without importing any engine. Methods and systems provide nothing compiled: the engines
trace their own numpy code (:mod:`ptzcbf_bench.engine.codegen_methods`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.disturbance_kernels import (
    DisturbanceKernel,
    disturbance_kernel,
    with_kernel,
)
from ptzcbf_bench.model.errors import InvalidArgument

if TYPE_CHECKING:
    from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = [
    "DisturbanceKernel",
    "disturbance_kernel",
    "held_input_rhs",
    "n_steps",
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
    compiled loop pass it to :func:`rk4_step`, so their steps agree bit for bit.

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
