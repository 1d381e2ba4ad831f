"""Closed loop: each configuration drives its own run of every case, judged step by step."""

from __future__ import annotations

import gc
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, cast

import numpy as np
import pandas as pd

from ptzcbf_bench.bench.aggregate import _pct
from ptzcbf_bench.bench.backends import make_backend
from ptzcbf_bench.bench.configs import (
    _IDENTITY,
    CLOSED_LOOP_COLUMNS,
    CLOSED_LOOP_TIERS,
    REFERENCES,
    X_TOL,
    BenchConfig,
    Progress,
)
from ptzcbf_bench.bench.reference import _judge, _x_scale
from ptzcbf_bench.bench.runner import _identity
from ptzcbf_bench.engine.metrics import summarize as summarize_run
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.model.qp import QP, Tolerance
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Case
from ptzcbf_bench.model.solution import Solution, Status
from ptzcbf_bench.model.solver import SolverBackend

__all__ = ["run_closed_loop"]

_POOL_KEYS = ("found", "ok", "correct", "claim", "fb", "t")
_WORST_OF_CASES = ("max_h_s", "ref_max_h_s", "h_g_at_T", "input_use", "max_dx_ref", "b_absmax")


class _Tap:
    """A backend proxy that keeps every Solution (the controller sees the backend itself)."""

    def __init__(self, backend: SolverBackend) -> None:
        self.backend = backend
        self.solutions: list[Solution] = []

    def solve(self, qp: QP) -> Solution:
        sol = self.backend.solve(qp)
        self.solutions.append(sol)
        return sol

    def __getattr__(self, name: str) -> Any:
        return getattr(self.backend, name)


def _drive(
    case: Case, cfg: BenchConfig, method: str, reference: str, reg: Registry, tolerance: Tolerance | None
) -> tuple[Any, _Tap]:
    """One run of ``case`` driven by ``cfg`` (gc off), and the tap that saw every solve."""
    ctrl = make_controller(case, method, reference, record_qps=True, reg=reg)
    tap = _Tap(make_backend(cfg, reg, tolerance))
    ctrl.solver = cast(SolverBackend, tap)
    gc.collect()
    gc.disable()
    try:
        traj = run_case(case, method, cfg.solver, controller=ctrl)
    finally:
        gc.enable()
    return traj, tap


def _judge_steps(
    qps: Sequence[QP], solutions: Sequence[Solution], ref_b: SolverBackend, x_tol: float
) -> dict[str, list[Any]]:
    """Per step ``found``, ``ok`` (success), ``correct`` (status) and ``claim``, against the reference."""
    out: dict[str, list[Any]] = {"found": [], "ok": [], "correct": [], "claim": []}
    for qp, sol in zip(qps, solutions):
        ref_b.reset()
        r = ref_b.solve(qp)
        status = "optimal" if r.found else ("infeasible" if r.claimed is Status.PRIMAL_INFEASIBLE else "failed")
        _e, _r, _x, success, corr = _judge(sol, r.z, status, _x_scale(qp), x_tol)
        out["found"].append(sol.found)
        out["ok"].append(success)
        out["correct"].append(corr)
        out["claim"].append(sol.claimed.value)
    return out


def _rates(steps: Mapping[str, Sequence[Any]]) -> dict[str, float]:
    """The per-step rates of ``closed_loop.csv`` over ``steps`` (one case's, or a configuration's pooled)."""
    claim_arr = np.array(steps["claim"])
    return {
        "check_pass_rate": float(np.mean(steps["found"])),
        "success_rate": float(np.mean(steps["ok"])),
        "correct_status_rate": float(np.mean(steps["correct"])),
        "claimed_optimal_rate": float(np.mean(claim_arr == Status.OPTIMAL.value)),
        "claimed_infeasible_rate": float(np.mean(claim_arr == Status.PRIMAL_INFEASIBLE.value)),
        "fallback_rate": float(np.mean(steps["fb"])),
    }


def _case_row(
    cfg: BenchConfig, case: Case, traj: Any, ref_traj: Any, steps: Mapping[str, Any], steps_t: np.ndarray
) -> dict[str, Any]:
    """One row of ``closed_loop.csv``."""
    n = min(len(traj), len(ref_traj))
    s = summarize_run(traj, case.spec)
    b_max = max((float(np.abs(qp.b[qp.active]).max(initial=0.0)) for qp in traj.qps), default=float("nan"))
    return {
        **_identity(cfg),
        "scenario": case.scenario,
        "case": case.label,
        "steps": len(steps["found"]),
        **_rates(steps),
        "max_h_s": s["max_h_s"],
        "ref_max_h_s": float(np.max(ref_traj.records["h_s"])),
        "h_g_at_T": s["h_g_at_T"],
        "input_use": s["input_use"],
        "max_dx_ref": float(np.max(np.abs(traj.x[:n] - ref_traj.x[:n]))),
        "b_absmax": b_max,
        "time_median_us": _pct(steps_t, 50),
        "time_p99_us": _pct(steps_t, 99),
        "terminated": s["terminated"],
    }


def _summary(per_case: pd.DataFrame, pooled: Mapping[tuple[str, str], Mapping[str, list[Any]]]) -> pd.DataFrame:
    """``closed_loop_summary.csv``: one row per configuration, rates over the pooled steps."""
    summary_rows = []
    for (tier, label), g in per_case.groupby(["tier", "config"], sort=False):
        pool = pooled[(str(tier), str(label))]
        t = np.array(pool["t"], dtype=np.float64)
        summary_rows.append(
            {
                **{k: g[k].iloc[0] for k in _IDENTITY},
                "cases": len(g),
                "steps": int(g["steps"].sum()),
                **_rates(pool),
                **{c: float(g[c].max()) for c in _WORST_OF_CASES},
                "time_median_us": _pct(t, 50),
                "time_p99_us": _pct(t, 99),
                "terminated": "; ".join(x for x in g["terminated"] if x),
            }
        )
    cols = [c for c in CLOSED_LOOP_COLUMNS if c not in ("scenario", "case")]
    cols.insert(len(_IDENTITY), "cases")
    return pd.DataFrame(summary_rows, columns=cols)


def run_closed_loop(
    cases: Sequence[Case],
    configs: Sequence[BenchConfig],
    *,
    method: str = "pt_zcbf",
    reg: Registry | None = None,
    x_tol: float = X_TOL,
    tolerance: Tolerance | None = None,
    reference: str = REFERENCES[0],
    skip_steps: int = 5,
    progress: Progress | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Each configuration of the ``native`` and ``cvxpy`` tiers drives its own run of every case.

    Every QP the configuration saw is also solved by the exact ``reference``, so per-step
    ``success`` and ``status_correct`` mean what they mean in the replay. Returns
    ``(per case, per configuration)`` tables, :data:`CLOSED_LOOP_COLUMNS`.
    """
    reg = reg or registry()
    ref_cls = reg.solver(reference)
    configs = [c for c in configs if c.tier in CLOSED_LOOP_TIERS]
    refs = {(case.label, case.scenario): run_case(case, method, reference, reg=reg) for case in cases}
    rows: list[dict[str, Any]] = []
    pooled: dict[tuple[str, str], dict[str, list[Any]]] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for cfg in configs:
            pool = pooled.setdefault((cfg.tier, cfg.label), {k: [] for k in _POOL_KEYS})
            for case in cases:
                traj, tap = _drive(case, cfg, method, reference, reg, tolerance)
                steps = _judge_steps(traj.qps, tap.solutions, ref_cls(warm_start=False), x_tol)
                steps["fb"] = list(
                    np.asarray(traj.records.get("fallback", np.zeros(len(traj), dtype=bool)), dtype=bool)
                )
                steps_t = np.array([s.build_time_s + s.solve_time_s for s in tap.solutions[skip_steps:]]) * 1e6
                rows.append(_case_row(cfg, case, traj, refs[case.label, case.scenario], steps, steps_t))
                steps["t"] = list(steps_t)
                for k in _POOL_KEYS:
                    pool[k] += steps[k]
                if progress is not None:
                    progress(len(steps["found"]))
    per_case = pd.DataFrame(rows, columns=CLOSED_LOOP_COLUMNS)
    return per_case, _summary(per_case, pooled)
