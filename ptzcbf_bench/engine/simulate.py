"""Closed-loop simulation: zero-order hold and classic fixed-step RK4 (MATLAB ``ode4``).

Time is ``t_k = k * dt`` from the integer step index, never accumulated.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, as_float_array
from ptzcbf_bench.model.errors import InvalidArgument, ShapeError
from ptzcbf_bench.model.kernels import n_steps, rk4_step
from ptzcbf_bench.model.record import Trajectory
from ptzcbf_bench.model.system import ControlAffineSystem

if TYPE_CHECKING:
    pass

__all__ = ["ENGINES", "Trajectory", "n_steps", "rk4_step", "simulate"]

ENGINES = ("auto", "fast", "generic")
"""Closed-loop engines of :func:`simulate`."""

Controller = Callable[[FloatArray, int, float], tuple[FloatArray, dict[str, Any]]]
Disturbance = Callable[[float, FloatArray], FloatArray]
Progress = Callable[[int], None]


def simulate(
    system: ControlAffineSystem,
    controller: Controller,
    x0: Any,
    *,
    dt: float,
    horizon: float,
    disturbance: Disturbance | None = None,
    progress: Progress | None = None,
    meta: dict[str, Any] | None = None,
    engine: str = "auto",
) -> Trajectory:
    """Run ``controller`` on ``system`` from ``x0`` (n,) for ``horizon`` seconds.

    Parameters
    ----------
    system : ControlAffineSystem
    controller : callable
        ``(x (n,), k, t_k) -> (u (m,), record dict)``.
    x0 : array_like, shape (n,)
        Initial state (finite).
    dt, horizon : float
        Step and horizon, seconds; ``horizon/dt`` must be an integer.
    disturbance : callable, optional
        ``d(t, x) -> (n,)`` added to the plant's right-hand side only.
    progress : callable, optional
        Called with the number of steps just done (for progress bars).
    engine : {"auto", "fast", "generic"}, default "auto"
        ``"fast"``: the lean loop of :mod:`ptzcbf_bench.engine.fast` for a
        :class:`~ptzcbf_bench.model.controller.QPController` (no per-step objects; the QP build
        and the plant step compiled where the method / system provide kernels, the
        check always compiled): the same trajectory bit for bit, 2-4x faster; raises
        :class:`InvalidArgument` saying why when it does not apply (another kind of
        controller, or a subclass overriding the per-step call).
        ``"generic"``: call ``controller`` once per step. ``"auto"``: fast where it
        applies. ``meta["engine"]`` records which ran, what was compiled, and why not.

    Returns
    -------
    Trajectory
        If the state turns non-finite the run stops there and
        ``meta["terminated"]`` says when; the arrays are cut at that sample.
    """
    x = as_float_array("x0", x0, (system.n,))
    K = n_steps(dt, horizon)
    if engine not in ENGINES:
        raise InvalidArgument("engine", engine, f"expected one of {ENGINES}")
    kern: Any = "engine='generic'"
    if engine != "generic":
        from ptzcbf_bench.engine.fast import compiled_applicable

        kern = compiled_applicable(controller, system, x, dt, disturbance)
        if isinstance(kern, str) and engine == "fast":
            raise InvalidArgument("engine", engine, f"the fast engine does not apply: {kern}")
    if not isinstance(kern, str):
        return _simulate_compiled(system, controller, kern, x, K, dt, horizon, progress, meta)
    n, m = system.n, system.m
    ts: FloatArray = np.arange(K + 1, dtype=np.float64) * dt
    X = np.full((K + 1, n), np.nan)
    U = np.full((K + 1, m), np.nan)
    recs: list[dict[str, Any]] = []
    X[0] = x
    u_hold = np.zeros(m)

    def rhs(t: float, xs: FloatArray) -> FloatArray:
        dx = system.dynamics(xs, u_hold)
        if disturbance is not None:
            dx = dx + disturbance(t, xs)
        return dx

    last = K
    terminated = ""
    chunk = max(1, K // 100)
    # Overflow in a diverging run is detected per step (non-finite state) and reported,
    # so numpy's warnings are silenced for the loop.
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K + 1):
            t = ts[k]
            u, rec = controller(X[k], k, float(t))
            if type(u) is not np.ndarray or u.dtype != np.float64:
                u = np.asarray(u, dtype=np.float64)
            if u.shape != (m,):
                raise ShapeError("controller output u", u.shape, f"expected shape ({m},)")
            U[k] = u
            recs.append(rec)
            if k == K:
                break
            u_hold = u
            x_next = rk4_step(rhs, float(t), X[k], dt)
            if not math.isfinite(sum(x_next.tolist())):  # a NaN or inf anywhere makes the sum non-finite
                last = k
                terminated = f"non-finite state after step {k} (t={t:.6g})"
                break
            X[k + 1] = x_next
            if progress is not None and (k + 1) % chunk == 0:
                progress(chunk)
    if progress is not None:
        progress(K - (K // chunk) * chunk)
    rows = last + 1
    records = {key: np.array([r[key] for r in recs[:rows]]) for key in (recs[0] if recs else {})}
    info = dict(meta or {})
    info.update({"dt": dt, "horizon": horizon, "steps": K, "integrator": "rk4-zoh"})
    info["engine"] = f"generic ({kern})"
    if terminated:
        info["terminated"] = terminated
    return Trajectory(ts[:rows], X[:rows], U[:rows], system.state_names, system.input_names, records, info)


def _simulate_compiled(
    system: ControlAffineSystem,
    controller: Any,
    kern: Any,
    x: FloatArray,
    K: int,
    dt: float,
    horizon: float,
    progress: Progress | None,
    meta: dict[str, Any] | None,
) -> Trajectory:
    from ptzcbf_bench.engine.fast import run_compiled

    ts: FloatArray = np.arange(K + 1, dtype=np.float64) * dt
    X, U, records, last, terminated = run_compiled(controller, kern, system, x, ts, dt, progress)
    rows = last + 1
    info = dict(meta or {})
    info.update({"dt": dt, "horizon": horizon, "steps": K, "integrator": "rk4-zoh"})
    info["engine"] = f"fast ({kern.label})"
    if terminated:
        info["terminated"] = terminated
    return Trajectory(ts[:rows], X[:rows], U[:rows], system.state_names, system.input_names, records, info)
