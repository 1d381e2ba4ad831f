"""python-control interop: systems and closed loops as ``control.NonlinearIOSystem``.

- :func:`to_iosystem`: the open-loop plant ``xdot = f(x) + g(x) u``; inputs ``u`` (the
  system's input names), outputs the state.
- :func:`closed_loop_iosystem`: plant + controller (a :class:`~ptzcbf_bench.QPController`
  or any ``(x, k, t) -> (u, record)``), no inputs, outputs the state then the applied
  input. ``dt=None`` gives a continuous-time system whose right-hand side calls the
  controller at every evaluation (``u`` evaluated continuously, not held: what the
  papers' theorems assume); ``dt > 0`` gives a discrete-time system stepping exactly as
  :func:`~ptzcbf_bench.engine.simulate`: zero-order hold over ``[t_k, t_k + dt)`` and one
  classic RK4 step, so ``control.input_output_response`` on the grid ``k dt`` reproduces
  the built-in simulator.

Then ``control.input_output_response(sys, timepts, inputs, initial_state)`` runs it
(``solve_ivp`` for continuous time; pass ``solve_ivp_kwargs`` for tolerances).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ptzcbf_bench.engine.simulate import rk4_step
from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["closed_loop_iosystem", "to_iosystem"]

Controller = Callable[[FloatArray, int, float], tuple[FloatArray, dict[str, Any]]]
Disturbance = Callable[[float, FloatArray], FloatArray]


def _control() -> Any:
    import control

    return control


def to_iosystem(system: ControlAffineSystem, *, name: str | None = None) -> Any:
    """The plant as a continuous-time ``control.NonlinearIOSystem`` (inputs ``u``, outputs ``x``)."""
    ct = _control()

    def updfcn(t: float, x: FloatArray, u: FloatArray, params: Any) -> FloatArray:
        x = np.asarray(x, dtype=np.float64)
        return system.f(x) + system.g(x) @ np.atleast_1d(np.asarray(u, dtype=np.float64))

    def outfcn(t: float, x: FloatArray, u: FloatArray, params: Any) -> FloatArray:
        return np.asarray(x, dtype=np.float64)

    return ct.NonlinearIOSystem(
        updfcn,
        outfcn,
        inputs=list(system.input_names),
        outputs=list(system.state_names),
        states=list(system.state_names),
        name=name or system.name,
    )


def closed_loop_iosystem(
    system: ControlAffineSystem,
    controller: Controller,
    *,
    dt: float | None = None,
    disturbance: Disturbance | None = None,
    name: str | None = None,
) -> Any:
    """Plant + controller as one ``control.NonlinearIOSystem`` with no inputs.

    Parameters
    ----------
    system : ControlAffineSystem
    controller : QPController or callable
        ``(x (n,), k, t) -> (u (m,), record)``; ``k`` is ``floor(t/dt)`` in discrete
        time and ``0`` in continuous time.
    dt : float or None
        ``None``: continuous time, ``u(t) = controller(x(t), 0, t)`` at every evaluation.
        ``dt > 0``: discrete time, the built-in simulator's ZOH + RK4 step.
    disturbance : callable, optional
        ``d(t, x)`` (n,) added to the plant only.

    Returns
    -------
    control.NonlinearIOSystem
        Outputs: the states, then the inputs (``y = (x, u)``).
    """
    ct = _control()
    if hasattr(controller, "reset"):
        controller.reset()
    step = None if dt is None else positive_float("dt", dt)
    cache: dict[tuple[float, bytes], FloatArray] = {}

    def control_at(t: float, x: FloatArray) -> FloatArray:
        key = (float(t), x.tobytes())
        u = cache.get(key)
        if u is None:
            k = 0 if step is None else int(np.floor(t / step + 1e-9))
            u = np.asarray(controller(x, k, float(t))[0], dtype=np.float64)
            if len(cache) > 8:
                cache.clear()
            cache[key] = u
        return u

    def rhs(t: float, x: FloatArray, u: FloatArray) -> FloatArray:
        dx = system.f(x) + system.g(x) @ u
        if disturbance is not None:
            dx = dx + disturbance(t, x)
        return dx

    if step is None:

        def updfcn(t: float, x: FloatArray, u_ext: FloatArray, params: Any) -> FloatArray:
            x = np.asarray(x, dtype=np.float64)
            return rhs(t, x, control_at(t, x))

    else:
        h = step

        def updfcn(t: float, x: FloatArray, u_ext: FloatArray, params: Any) -> FloatArray:
            x = np.asarray(x, dtype=np.float64)
            u = control_at(t, x)
            return rk4_step(lambda s, xs: rhs(s, xs, u), float(t), x, h)

    def outfcn(t: float, x: FloatArray, u_ext: FloatArray, params: Any) -> FloatArray:
        x = np.asarray(x, dtype=np.float64)
        return np.concatenate([x, control_at(t, x)])

    return ct.NonlinearIOSystem(
        updfcn,
        outfcn,
        inputs=0,
        outputs=[*system.state_names, *system.input_names],
        states=list(system.state_names),
        dt=0 if step is None else step,
        name=name or f"{system.name}_closed_loop",
    )
