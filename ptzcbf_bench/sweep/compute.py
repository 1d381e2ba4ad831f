"""Computing one sweep case: what runs on a worker (or in the client, when serial)."""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from typing import Any

import pandas as pd

from ptzcbf_bench.engine.metrics import case_summary, failed_check
from ptzcbf_bench.engine.run import run_case
from ptzcbf_bench.model.errors import ControllerFailure, InvalidArgument, PtzcbfError, SolverFailure
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.validity import validity_stop
from ptzcbf_bench.sweep.cases import _TIMING_SUMMARY, TIMING_COLUMNS, SweepCase, _names, _scenario
from ptzcbf_bench.sweep.keys import _versions

__all__ = ["CaseResult", "compute_case"]


@dataclass
class CaseResult:
    """What a worker sends back to the client (which writes the files)."""

    key: str
    frame: pd.DataFrame | None
    times: pd.DataFrame | None
    summary: dict[str, Any]
    error: str | None
    fatal: str | None
    versions: dict[str, str]
    host: str
    pid: int


def compute_case(case: SweepCase) -> CaseResult:
    """Run one case where this function is called (a worker, or the client when serial).

    A :class:`SolverFailure` or :class:`ControllerFailure` (``on_failure="raise"``) is a
    result: the case is finished with ``error`` set. Any other :class:`PtzcbfError` comes
    back as ``fatal`` (the client raises :class:`SweepError`); other exceptions propagate.
    """
    reg = registry()
    base = CaseResult(case.key, None, None, {}, None, None, {}, socket.gethostname(), os.getpid())
    try:
        sc_name = case.scenario_file or case.scenario
        method, solvers = _names(reg, case.method, case.solver, case.fallback_solvers)  # module:Class imported
        scenario = _scenario(reg, sc_name)[0]
        base.versions = _versions(reg, scenario.name, case.scenario_file, method, solvers)
        cases = scenario.cases(case.params)
        if len(cases) != 1:
            raise InvalidArgument("params", case.params, f"expected one case, the scenario gives {len(cases)}")
        (c,) = cases
        traj = run_case(
            c,
            method,
            solvers[0],
            method_params=case.method_params,
            solver_settings=case.solver_settings,
            solver_profile=case.solver_profile,
            on_failure=case.on_failure,
            fallback_solvers=solvers[1:],
            reg=reg,
        )
    except (SolverFailure, ControllerFailure) as exc:
        base.error = f"{type(exc).__name__}: {exc}"
    except PtzcbfError as exc:  # typed errors with custom __init__ do not survive pickling
        base.fatal = f"{type(exc).__name__}: {exc}"
    else:
        traj, stopped = validity_stop(c, traj)  # as verify and simulate do: the model holds only inside its limits
        full = traj.to_frame()
        timing = [c for c in TIMING_COLUMNS if c in full.columns]
        base.times = full[["t", *timing]].copy()
        base.frame = full.drop(columns=timing)
        base.summary = {
            k: v
            for k, v in case_summary(traj, c).items()
            if k not in _TIMING_SUMMARY and k not in ("scenario", "case", "method", "solver")
        }
        base.summary["failed_check"] = failed_check(traj)  # "" or the line simulate warns with
        base.summary["left_validity_t"] = None if stopped is None else stopped["t"]
    return base
