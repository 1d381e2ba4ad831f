"""Glue from registry names to a recorded run: case + method + solver -> Trajectory."""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from typing import Any

from ptzcbf_bench.engine.simulate import DEFAULT_MAX_MEMORY, EngineName, Progress, Trajectory, check_memory, simulate
from ptzcbf_bench.model.controller import FailurePolicy, QPController
from ptzcbf_bench.model.kernels import n_steps
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Case

__all__ = ["check_study_memory", "make_controller", "run_case", "watch_parent"]


def make_controller(
    case: Case,
    method: str,
    solver: str,
    *,
    method_params: Mapping[str, Any] | None = None,
    solver_settings: Mapping[str, Any] | None = None,
    solver_profile: str = "default",
    on_failure: FailurePolicy = "hold",
    fallback_solvers: Sequence[str] = (),
    record_qps: bool = False,
    record_residuals: bool = False,
    reg: Registry | None = None,
) -> QPController:
    """A :class:`QPController` for ``case`` from registry names.

    ``fallback_solvers`` are registry names, built with the same profile and settings
    of their own defaults (used by ``on_failure="fallback"``).
    """
    reg = reg or registry()
    method_cls = reg.method(method)
    solver_cls = reg.solver(solver)
    params = {**case.params_for(method_cls), **(method_params or {})}
    known = set(getattr(method_cls, "defaults", {}))
    params = {k: v for k, v in params.items() if k in known or k in (method_params or {})}
    m = method_cls(case.system, case.spec, **params)
    s = solver_cls(solver_settings, profile=solver_profile)
    fbs = [reg.solver(name)(profile=solver_profile) for name in fallback_solvers]
    return QPController(
        m, s, on_failure=on_failure, fallback_solvers=fbs, record_qps=record_qps, record_residuals=record_residuals
    )


def run_case(
    case: Case,
    method: str,
    solver: str,
    *,
    controller: QPController | None = None,
    progress: Progress | None = None,
    engine: EngineName = "auto",
    max_memory: float | None = DEFAULT_MAX_MEMORY,
    **kwargs: Any,
) -> Trajectory:
    """Simulate one case; ``meta`` records scenario, case, method (with parameters) and solver.

    ``engine`` and ``max_memory`` are passed to :func:`~ptzcbf_bench.engine.simulate.simulate`
    (``"auto"``: the compiled loop wherever it gives the same trajectory; a run whose
    estimated memory is over ``max_memory`` bytes, default 2 GiB, is refused before it starts).
    Other keyword arguments go to :func:`make_controller`.
    """
    ctrl = controller or make_controller(case, method, solver, **kwargs)
    ctrl.reset()
    meta = {
        "scenario": case.scenario,
        "case": case.label,
        "params": dict(case.params),
        "method": ctrl.method.describe(),
        "solver": ctrl.solver.name,
        "solver_version": ctrl.solver.version,
        "solver_profile": ctrl.solver.profile,
        "solver_settings": dict(ctrl.solver.settings),
        "on_failure": ctrl.on_failure,
        "fallback_solvers": [fb.name for fb in ctrl.fallback_solvers],
    }
    traj = simulate(
        case.system,
        ctrl,
        case.x0,
        dt=case.dt,
        horizon=case.horizon,
        disturbance=case.disturbance,
        progress=progress,
        meta=meta,
        engine=engine,
        max_memory=max_memory,
    )
    if ctrl.record_qps:
        traj.qps = list(ctrl.qps)
    return traj


def check_study_memory(
    groups: Sequence[tuple[Sequence[Case], Sequence[str]]],
    solver: str,
    max_memory: float | None,
    concurrent: int = 1,
    reg: Registry | None = None,
) -> None:
    """Refuse (InvalidArgument) a study whose ``concurrent`` largest groups would need more than ``max_memory`` bytes.

    ``groups``: per scenario, its cases and the methods that run them all (each method's
    trajectories of every case are held together). ``None`` or ``0``: no limit.
    """
    if max_memory is None or max_memory == 0:
        return
    worst = (0, 0, 0, 0)  # (estimate, steps, columns, runs)
    for cases, methods in groups:
        steps = max(n_steps(c.dt, c.horizon) for c in cases)
        for method in methods:
            ctrl = make_controller(cases[0], method, solver, reg=reg)
            columns = 1 + cases[0].system.n + cases[0].system.m + len(ctrl.record_names)
            worst = max(worst, (check_memory(steps, columns, None, runs=len(cases)), steps, columns, len(cases)))
    if worst[0]:
        check_memory(worst[1], worst[2], max_memory, runs=worst[3] * max(1, concurrent))


def watch_parent(parent: int) -> None:
    """Process-pool worker initializer: Ctrl-C is the parent's to handle; exit as soon as the parent is gone.

    A pool worker holds both ends of its task pipe, so after a ``kill -9`` of the parent it would
    wait for work forever: a daemon thread checks twice a second that ``parent`` (a pid) is still
    the worker's parent, and ends the worker when it is not.
    """
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="ptzcbf-parent-watch", daemon=True).start()
