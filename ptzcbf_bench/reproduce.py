"""Reproduce the seed paper's ACC study: both scenarios, figures 2-7, a summary table."""

from __future__ import annotations

import json
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.io import atomic_write, ensure_dir, write_table
from ptzcbf_bench.metrics import first_time, summarize, value_at
from ptzcbf_bench.plotting import sweep_figure
from ptzcbf_bench.registry import Registry, registry
from ptzcbf_bench.run import make_controller, run_case
from ptzcbf_bench.scenario import Case
from ptzcbf_bench.simulate import Trajectory, n_steps

__all__ = ["SEED_SCENARIOS", "FigureSpec", "case_summary", "reproduce"]

SEED_SCENARIOS = ("acc_seed_4_2", "acc_seed_4_3")


@dataclass(frozen=True)
class FigureSpec:
    number: int
    column: str
    ylabel: str
    what: str


_FIGS = {
    "acc_seed_4_2": (
        FigureSpec(2, "v_f", "v_f [m/s]", "tracking"),
        FigureSpec(3, "h_s", "h_s(x) [m]", "h_s"),
        FigureSpec(4, "u", "u [N]", "u"),
    ),
    "acc_seed_4_3": (
        FigureSpec(5, "v_f", "v_f [m/s]", "tracking"),
        FigureSpec(6, "h_s", "h_s(x) [m]", "h_s"),
        FigureSpec(7, "u", "u [N]", "u"),
    ),
}


def case_summary(traj: Trajectory, case: Case) -> dict[str, Any]:
    """Generic summary plus, where the spec has a desired speed, ``|v_f(T) - v_d|`` and the 0.1 m/s entry time."""
    out: dict[str, Any] = {
        "scenario": case.scenario,
        "case": case.label,
        "method": traj.meta["method"]["method"],
        "solver": traj.meta["solver"],
    }
    s = summarize(traj, case.spec)
    v_d = case.spec.extras.get("v_d")
    if v_d is not None and "v_f" in traj.state_names:
        err = np.abs(traj.state("v_f") - v_d)
        out["abs_vf_err_at_T"] = value_at(traj, err, case.spec.T)
        out["t_within_0.1_s"] = first_time(traj.t, err < 0.1)
        out["max_abs_vf_err_after_T"] = (
            float(np.max(err[traj.t >= case.spec.T])) if traj.t[-1] >= case.spec.T else float("nan")
        )
    out.update(s)
    return out


def reproduce(
    out: str | Path,
    *,
    methods: Sequence[str] | None = None,
    solver: str = "quadprog",
    scenarios: Sequence[str] = SEED_SCENARIOS,
    overrides: dict[str, Any] | None = None,
    progress: Callable[[int], None] | None = None,
    on_total: Callable[[int], None] | None = None,
    reg: Registry | None = None,
    command: str = "",
) -> pd.DataFrame:
    """Run every case of ``scenarios`` with each method and write figures and tables under ``out``.

    Writes ``OUT/summary.csv``, ``OUT/summary.md``, ``OUT/manifest.json`` and, per
    scenario and method, ``OUT/<scenario>/<method>/trajectories.parquet`` and the
    PNG figures ``figN_<what>.png``. Every file is written atomically.

    Returns
    -------
    DataFrame
        The summary table (one row per scenario x method x case).
    """
    reg = reg or registry()
    methods = list(methods) if methods else reg.names("methods")
    for name in methods:
        reg.method(name)
    reg.solver(solver)
    plan: list[tuple[str, list[Case]]] = []
    for sc_name in scenarios:
        sc = reg.scenario(sc_name)
        plan.append((sc_name, sc.cases(overrides)))
    if on_total is not None:
        on_total(sum(n_steps(c.dt, c.horizon) for _, cases in plan for c in cases) * len(methods))
    root = ensure_dir(out)
    rows: list[dict[str, Any]] = []
    started = time.perf_counter()
    for sc_name, cases in plan:
        for method in methods:
            trajs: list[Trajectory] = []
            controller = None
            for case in cases:
                controller = make_controller(case, method, solver)
                trajs.append(run_case(case, method, solver, controller=controller, progress=progress))
                rows.append(case_summary(trajs[-1], case))
            folder = ensure_dir(root / sc_name / method)
            frames = []
            for case, traj in zip(cases, trajs, strict=True):
                df = traj.to_frame()
                df.insert(0, "case", case.label)
                frames.append(df)
            write_table(pd.concat(frames, ignore_index=True), folder / "trajectories.parquet")
            _figures(sc_name, method, solver, cases, trajs, folder)
    table = pd.DataFrame(rows)
    write_table(table, root / "summary.csv")
    atomic_write(root / "summary.md", lambda p: p.write_text(_markdown(table), encoding="utf-8"))
    manifest = {
        "command": command,
        "scenarios": list(scenarios),
        "methods": methods,
        "solver": solver,
        "overrides": overrides or {},
        "elapsed_s": round(time.perf_counter() - started, 3),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "versions": _versions(),
    }
    atomic_write(root / "manifest.json", lambda p: p.write_text(json.dumps(manifest, indent=2), encoding="utf-8"))
    return table


def _figures(sc_name: str, method: str, solver: str, cases: list[Case], trajs: list[Trajectory], folder: Path) -> None:
    spec = cases[0].spec
    labels = [c.label for c in cases]
    for fig in _FIGS.get(sc_name, ()):
        hlines: list[tuple[float, str]] = []
        if fig.column == "v_f" and "v_d" in spec.extras:
            hlines = [(spec.extras["v_d"], "v_d")]
        elif fig.column == "h_s":
            hlines = [(0.0, "h_s = 0 (safe-set boundary)")]
            s_bar = cases[0].params.get("s_bar")
            if s_bar is not None:
                hlines.append((float(s_bar), f"s_bar = {s_bar:g}"))
        elif fig.column == "u" and "u_max" in spec.extras:
            hlines = [(spec.extras["u_max"], "+u_max"), (-spec.extras["u_max"], "-u_max")]
        sweep_figure(
            trajs,
            labels,
            fig.column,
            folder / f"fig{fig.number}_{fig.what}.png",
            title=f"Fig. {fig.number} ({sc_name}): {fig.what}, method {method}, solver {solver}",
            ylabel=fig.ylabel,
            T=spec.T,
            hlines=hlines,
            cmap="coolwarm" if sc_name == "acc_seed_4_3" else "viridis",
            reverse=sc_name == "acc_seed_4_3",
        )


def _markdown(table: pd.DataFrame) -> str:
    cols = [c for c in table.columns if c not in ("terminated",)]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in table.iterrows():
        cells = []
        for c in cols:
            v = row[c]
            cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {}
    for dist in ("ptzcbf-bench", "numpy", "scipy", "quadprog", "daqp", "osqp", "clarabel", "proxsuite", "cvxpy"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = "not installed"
    return out
