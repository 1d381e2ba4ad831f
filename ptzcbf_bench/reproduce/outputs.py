"""What the seed study writes besides its runs: the verdicts (``verdicts.json``), the certificates
(``certify.json``), the paper's figures, ``summary.md`` and the environment (versions, CPU)."""

from __future__ import annotations

import contextlib
import logging
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from ptzcbf_bench.engine.simulate import Trajectory
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.registry import Registry
from ptzcbf_bench.model.scenario import Case, Scenario

log = logging.getLogger("ptzcbf_bench.reproduce")
VerifyProgress = Callable[[int, int, str, str, list[Any]], None]
"""``(done, total, method, scenario, verdicts)`` after each method x scenario is checked."""


@dataclass(frozen=True)
class FigureSpec:
    number: int
    column: str
    ylabel: str
    what: str


_FIGS = {  # scenario -> the paper's figures of it: v_f, h_s, u
    name: (FigureSpec(n, "v_f", "v_f [m/s]", "tracking"), FigureSpec(n + 1, "h_s", "h_s(x) [m]", "h_s"),
           FigureSpec(n + 2, "u", "u [N]", "u"))
    for name, n in (("acc_seed_4_2", 2), ("acc_seed_4_3", 5))
}  # fmt: skip


def _write_verdicts(
    root: Path,
    methods: list[str],
    scenarios: list[str],
    solver: str,
    profile: str,
    *,
    reg: Registry,
    jobs: int,
    command: str,
    resume: bool = False,
    on_verify: VerifyProgress | None = None,
) -> None:
    """Check every property of ``methods`` on ``scenarios`` into ``OUT/verdicts.json`` (with ``resume``, one
    already there for the same profile, solver, methods, scenarios and properties is kept)."""
    from ptzcbf_bench.verify.core import verdict_meta, verify
    from ptzcbf_bench.verify.verdict import Verdict, verdicts_cover, write_verdicts

    path = root / "verdicts.json"
    properties = reg.names("properties")
    if resume and verdicts_cover(path, methods, scenarios, properties, solver=solver, profile=profile):
        log.warning("reusing %s (resume; --no-resume checks again)", path)
        return
    total, seen = len(methods) * len(scenarios), []

    def collect(v: Verdict) -> None:  # verdicts come pair by pair, each pair's properties together
        seen.append(v)
        if on_verify is not None and len(seen) % len(properties) == 0:
            on_verify(len(seen) // len(properties), total, v.method, v.scenario, seen[-len(properties) :])

    if on_verify is not None:
        on_verify(0, total, "", "", [])
    t0 = time.perf_counter()
    verdicts = verify(methods, scenarios, solver=solver, settings=profile, reg=reg, jobs=jobs, on_verdict=collect)
    meta = verdict_meta(profile=profile, solver=solver, command=command, elapsed_s=time.perf_counter() - t0)
    write_verdicts(path, verdicts, meta)


CERTIFY = {"control_sharing": (1 / 32, 3.0), "qp_feasible": (1 / 8, 2.0)}
"""``reproduce --verify`` also certifies these on ``acc_seed_4_2``: property -> (min_width, budget_s); ~3 s."""


def _write_certify(root: Path, methods: list[str], scenarios: list[str], solver: str, profile: str, **kw: Any) -> None:
    """``OUT/certify.json``: :data:`CERTIFY` by interval branch and bound (``verify --certify``), for the report."""
    from ptzcbf_bench.verify.core import verdict_meta
    from ptzcbf_bench.verify.verdict import read_verdicts, write_verdicts

    if "acc_seed_4_2" not in scenarios or not methods:
        return
    path, method, reg = root / "certify.json", "pt_zcbf" if "pt_zcbf" in methods else methods[0], kw["reg"]
    cfg = {k: list(v) for k, v in CERTIFY.items()}
    setup = {"certify": cfg, "method": method, "solver": solver, "profile": profile}
    with contextlib.suppress(InvalidArgument):  # resume: the same setup's file is kept
        if kw["resume"] and all(read_verdicts(path)[0].get(k) == v for k, v in setup.items()):
            return
    t0, out = time.perf_counter(), []
    if kw.get("on_stage") is not None:
        most = sum(budget for _width, budget in CERTIFY.values())
        kw["on_stage"](
            f"certify: {len(CERTIFY)} claims of {method} on acc_seed_4_2, at most {most:g} s (their budgets)"
        )
    for key, (width, budget) in CERTIFY.items():
        check = reg.get("properties", key) if key in reg.names("properties") else None
        if check is not None and "certify" in getattr(check, "options", ()):
            opts = {"certify": True, "min_width": width, "budget_s": budget}
            out.append(check(method, "acc_seed_4_2", solver=solver, settings=profile, reg=reg, **opts))
    meta = verdict_meta(profile=profile, solver=solver, command=kw["command"], elapsed_s=time.perf_counter() - t0)
    write_verdicts(path, out, {**meta, **setup})


def _scenario_info(sc: Scenario, cases: list[Case]) -> dict[str, Any]:
    """What the report draws and lists for a scenario: spec bounds, parameters, the paper's figure numbers."""
    case, spec = cases[0], cases[0].spec
    swept = sc.sweep if len(cases) > 1 else None
    return {
        "description": sc.description, "reference": sc.reference, "system": case.system.name,
        "state_names": list(case.system.state_names), "input_names": list(case.system.input_names),
        "sweep": swept, "cases": [c.label for c in cases],
        "params": {k: v for k, v in case.params.items() if k != swept}, "T": spec.T, "extras": dict(spec.extras),
        "input_lower": None if spec.inputs.lower is None else spec.inputs.lower.tolist(),
        "input_upper": None if spec.inputs.upper is None else spec.inputs.upper.tolist(),
        "s_bar": case.params.get("s_bar"), "dt": case.dt, "horizon": case.horizon,
        "figures": [asdict(f) for f in _FIGS.get(sc.name, ())], "methods": {},
    }  # fmt: skip


def _run_info(traj: Trajectory) -> dict[str, Any]:
    meta = traj.meta
    keys = ("version", "profile", "settings")
    solver = {"name": meta.get("solver"), **{k: meta.get(f"solver_{k}") for k in keys}}
    return {"params": meta.get("method", {}), "solver": {**solver, "on_failure": meta.get("on_failure")}}


def _cpu_model() -> str:
    with contextlib.suppress(OSError), open("/proc/cpuinfo", encoding="utf-8") as fh:
        for line in fh:
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _figures(sc_name: str, method: str, solver: str, cases: list[Case], trajs: list[Trajectory], folder: Path) -> None:
    from ptzcbf_bench.report.plotting import sweep_figure  # matplotlib only where figures are drawn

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
        lines.append("| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in row[cols]) + " |")
    return "\n".join(lines) + "\n"


def _versions() -> dict[str, str]:
    from ptzcbf_bench.model.version import package_versions

    return package_versions(
        ("ptzcbf-bench", "numpy", "scipy", "quadprog", "daqp", "osqp", "clarabel", "proxsuite", "cvxpy")
    )
