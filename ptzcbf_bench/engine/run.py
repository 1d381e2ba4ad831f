"""Glue from registry names to a recorded run: case + method + solver -> Trajectory."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ptzcbf_bench.engine.simulate import EngineName, Progress, Trajectory, simulate
from ptzcbf_bench.model.controller import FailurePolicy, QPController
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Case

__all__ = ["make_controller", "run_case"]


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
    **kwargs: Any,
) -> Trajectory:
    """Simulate one case; ``meta`` records scenario, case, method (with parameters) and solver.

    ``engine`` is passed to :func:`~ptzcbf_bench.engine.simulate.simulate` (``"auto"``: the
    fast engine wherever it applies; the trajectory is the same).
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
    )
    if ctrl.record_qps:
        traj.qps = list(ctrl.qps)
    return traj
