"""Closed-loop simulation: zero-order hold and classic fixed-step RK4 (MATLAB ``ode4``).

Time is ``t_k = k * dt`` from the integer step index, never accumulated.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Sequence
from typing import Any, Literal

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, as_float_array, positive_float
from ptzcbf_bench.model.controller import QPController
from ptzcbf_bench.model.errors import InvalidArgument, ShapeError
from ptzcbf_bench.model.kernels import held_input_rhs, n_steps, rk4_step
from ptzcbf_bench.model.record import RESIDUAL_RECORDS, Trajectory, step_records
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = [
    "DEFAULT_MAX_MEMORY",
    "ENGINES",
    "REFERENCE_ENV",
    "STEP_OVERHEAD_BYTES",
    "EngineName",
    "Trajectory",
    "check_memory",
    "estimate_memory",
    "format_bytes",
    "n_steps",
    "rk4_step",
    "simulate",
]

log = logging.getLogger(__name__)

DEFAULT_MAX_MEMORY = 2 * 1024**3
"""Default limit of a run's estimated memory, bytes (2 GiB; ``max_memory=None``: no limit)."""

STEP_OVERHEAD_BYTES = 1024
"""Estimated bytes per step beyond its 8-byte columns: the per-step Python objects of the records
(times, statuses, iteration counts) and the output table's copies (measured: 750-950 bytes)."""

EngineName = Literal["auto", "compiled", "generic"]
"""Closed-loop engines of :func:`simulate`."""

ENGINES: tuple[EngineName, ...] = ("auto", "compiled", "generic")
"""Closed-loop engines of :func:`simulate`."""

REFERENCE_ENV = "PTZCBF_BENCH_ENGINE"
"""``PTZCBF_BENCH_ENGINE=generic`` makes ``engine="auto"`` run the generic loop (the reference: one
controller call per step, no generated kernels) everywhere, e.g. under ``verify``, to check that a
verdict does not depend on the engine (``tests/test_engine_verdicts.py``)."""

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
    engine: EngineName = "auto",
    max_memory: float | None = DEFAULT_MAX_MEMORY,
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
    engine : {"auto", "compiled", "generic"}, default "auto"
        ``"compiled"``: all K steps in one numba call (:mod:`ptzcbf_bench.engine.loop`), for a
        :class:`QPController` with the ``gi`` solver and the ``hold``, ``backup`` or ``raise``
        policy, its kernels generated from the method's own build within :data:`~ptzcbf_bench.engine.loop.RTOL`;
        raises :class:`InvalidArgument` saying why where it does not apply. ``"generic"``: call
        ``controller`` once per step (the reference). ``"auto"``: the compiled loop where it applies and
        its kernels agree with the Python path bit for bit (the same trajectory), else the generic loop
        (``meta["compiled_loop"]`` says why). ``meta["engine"]`` records which ran.
    max_memory : float or None, default :data:`DEFAULT_MAX_MEMORY` (2 GiB)
        Refuse, before anything is allocated, a run whose estimated memory
        (:func:`estimate_memory`) is larger, bytes; ``None`` or ``0``: no limit.

    Returns
    -------
    Trajectory
        If the state turns non-finite the run stops there,
        ``meta["terminated"]`` says when (also logged as a warning on the
        ``ptzcbf_bench`` logger); the arrays are cut at that sample.
        A :class:`~ptzcbf_bench.model.controller.QPController`'s records follow
        :data:`~ptzcbf_bench.model.record.STEP_RECORD` on either engine; any other
        controller's records are its dicts' keys, each stacked into an array.
    """
    x = as_float_array("x0", x0, (system.n,))
    dt, horizon = positive_float("dt", dt), positive_float("horizon", horizon)
    if not math.isfinite(horizon / dt):
        raise InvalidArgument("dt", dt, f"too small for horizon={horizon!r}")
    K = n_steps(dt, horizon)
    names = getattr(controller, "record_names", None) if isinstance(controller, QPController) else None
    check_memory(K, 1 + system.n + system.m + (len(names) if names else 10), max_memory)
    if engine == "fast":  # merged into the compiled loop (0.9)
        raise InvalidArgument("engine", engine, "the fast engine is gone: 'auto' runs the compiled loop where it can")
    if engine not in ENGINES:
        raise InvalidArgument("engine", engine, f"expected one of {ENGINES}")
    if engine == "auto" and os.environ.get(REFERENCE_ENV, "") == "generic":
        engine = "generic"
    loop: Any = "engine='generic'"
    if engine != "generic":
        from ptzcbf_bench.engine.loop import loop_plan

        loop = loop_plan(controller, system, x, dt, disturbance)
        if engine == "auto" and not isinstance(loop, str) and not loop.exact:
            loop = (
                f"its generated kernels agree within the tolerance, not bit for bit ({loop.why_inexact}); "
                "engine='compiled' runs them"
            )
        if isinstance(loop, str) and engine == "compiled":
            raise InvalidArgument("engine", engine, f"the compiled loop does not apply: {loop}")
    ts: FloatArray = np.arange(K + 1, dtype=np.float64) * dt
    if not isinstance(loop, str):
        from ptzcbf_bench.engine.loop import run_loop

        X, U, records, last, terminated = run_loop(controller, loop, system, x, ts, dt, progress)
        label = loop.label
    else:
        X, U, recs, last, terminated = _generic_loop(system, controller, x, ts, dt, disturbance, progress)
        records = _generic_records(controller, recs[: last + 1])
        label = f"generic ({loop})"
    rows = last + 1
    info = dict(meta or {})
    info.update({"dt": dt, "horizon": horizon, "steps": K, "integrator": "rk4-zoh"})
    info["engine"] = label
    if isinstance(loop, str) and engine == "auto" and not _not_offered(loop):
        info["compiled_loop"] = f"not used: {loop}"
    if terminated:
        info["terminated"] = terminated
        where = " ".join(str(info[k]) for k in ("scenario", "case") if info.get(k))
        log.warning("run %sstopped early: %s", f"{where} " if where else "", terminated)
    return Trajectory(ts[:rows], X[:rows], U[:rows], system.state_names, system.input_names, records, info)


def _not_offered(why: str) -> bool:
    """The compiled loop was not offered at all (no loop kernel declared, not a QPController): no note."""
    from ptzcbf_bench.engine.loop import NotOffered

    return isinstance(why, NotOffered)


def estimate_memory(steps: int, columns: int) -> int:
    """Estimated peak memory of a run of ``steps`` steps recording ``columns`` columns, bytes.

    ``(steps + 1) * (columns * 8 + STEP_OVERHEAD_BYTES)``: every sample's 8-byte columns
    (time, states, inputs, step records) plus :data:`STEP_OVERHEAD_BYTES` of per-step Python
    objects and output-table copies.
    """
    return (int(steps) + 1) * (int(columns) * 8 + STEP_OVERHEAD_BYTES)


def check_memory(steps: int, columns: int, max_memory: float | None, *, runs: int = 1) -> int:
    """:func:`estimate_memory` of ``runs`` such runs; raise InvalidArgument past ``max_memory`` bytes.

    ``max_memory`` ``None`` or ``0``: no limit. Returns the estimate.
    """
    need = runs * estimate_memory(steps, columns)
    if max_memory is None or max_memory == 0:
        return need
    limit = positive_float("max_memory", max_memory)
    if need > limit:
        what = f"{runs} runs of " if runs > 1 else ""
        raise InvalidArgument(
            "steps",
            int(steps) if steps < 10**15 else float(steps),
            f"{what}{steps:.6g} steps x {columns} columns need about {format_bytes(need)}, over the limit of "
            f"{format_bytes(limit)}; shorten the horizon, take a larger dt, or raise the limit "
            "(--max-memory SIZE on the command line, max_memory= in Python; 0: no limit)",
        )
    return need


def format_bytes(n: float) -> str:
    """``2147483648`` -> ``"2 GiB"``."""
    for unit, size in (("TiB", 1024**4), ("GiB", 1024**3), ("MiB", 1024**2), ("KiB", 1024)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def _generic_loop(
    system: ControlAffineSystem,
    controller: Controller,
    x: FloatArray,
    ts: FloatArray,
    dt: float,
    disturbance: Disturbance | None,
    progress: Progress | None,
) -> tuple[FloatArray, FloatArray, list[dict[str, Any]], int, str]:
    """One ``controller`` call and one RK4 step per sample.

    Returns ``(X (K+1, n), U (K+1, m), per-step record dicts, last, terminated)``;
    ``last``: index of the last recorded sample; ``terminated``: why the run stopped
    early (``""`` if it did not).
    """
    K = ts.shape[0] - 1
    n, m = system.n, system.m
    X = np.full((K + 1, n), np.nan)
    U = np.full((K + 1, m), np.nan)
    recs: list[dict[str, Any]] = []
    X[0] = x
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
            x_next = rk4_step(held_input_rhs(system, u, disturbance), float(t), X[k], dt)
            if not math.isfinite(sum(x_next.tolist())):  # a NaN or inf anywhere makes the sum non-finite
                last = k
                terminated = f"non-finite state after step {k} (t={t:.6g})"
                break
            X[k + 1] = x_next
            if progress is not None and (k + 1) % chunk == 0:
                progress(chunk)
    if progress is not None:
        progress(K - (K // chunk) * chunk)
    return X, U, recs, last, terminated


def _generic_records(controller: Controller, recs: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    """The generic loop's per-step dicts as columns.

    A :class:`QPController`'s (keys :attr:`~QPController.record_names`) go through
    :func:`~ptzcbf_bench.model.record.step_records`, as the compiled loop's do; any other
    controller's keep their keys (those of the first step), each stacked into an array.
    """
    if not recs:
        return {}
    if isinstance(controller, QPController) and tuple(recs[0]) == controller.record_names:
        slack_names = controller.slack_names

        def col(key: str) -> list[Any]:
            return [r[key] for r in recs]

        residuals = [[r[key] for key in RESIDUAL_RECORDS] for r in recs] if controller.record_residuals else None
        return step_records(
            slack_names,
            [[r[name] for name in slack_names] for r in recs],
            col("h_g"),
            col("h_s"),
            col("status"),
            col("claimed"),
            col("fallback"),
            col("fallback_kind"),
            col("solve_time_s"),
            col("build_time_s"),
            col("iterations"),
            residuals,
        )
    return {key: np.array([r[key] for r in recs]) for key in recs[0]}
