"""Reproduce the seed paper's ACC study: both scenarios, figures 2-7, a summary table.

A run into a folder that holds a finished (scenario, method) group of an earlier run with the
same setup reuses it (resume after an interruption): each group's last file,
``OUT/<scenario>/<method>/.group.json``, holds its summary rows, its setup and the SHA-256 of
its trajectories and figures, and is trusted only when they all match.
"""

from __future__ import annotations

import datetime
import json
import logging
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from ptzcbf_bench.engine.metrics import (
    case_summary,  # re-exported: it lives with the other metrics
    failed_check,
)
from ptzcbf_bench.engine.run import check_study_memory, run_case, watch_parent
from ptzcbf_bench.engine.simulate import DEFAULT_MAX_MEMORY, Trajectory, n_steps
from ptzcbf_bench.model.io import (
    atomic_write,
    ensure_dir,
    folders_at,
    json_default,
    plain_json,
    prune_new_folders,
    read_record,
    remove_temp_files,
    write_record,
    write_table,
)
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Case
from ptzcbf_bench.model.version import __version__
from ptzcbf_bench.reproduce.outputs import (
    CERTIFY as CERTIFY,
)
from ptzcbf_bench.reproduce.outputs import (
    FigureSpec as FigureSpec,
)
from ptzcbf_bench.reproduce.outputs import (
    VerifyProgress,
    _cpu_model,
    _figures,
    _markdown,
    _run_info,
    _scenario_info,
    _versions,
    _write_certify,
    _write_verdicts,
)
from ptzcbf_bench.reproduce.viability import COST_DEFINITION as COST_DEFINITION
from ptzcbf_bench.reproduce.viability import (
    VIABILITY_COLUMNS,
    VIABILITY_SAMPLES,
    _viability,
    _viability_on,
)

__all__ = [
    "DEFAULT_OUT",
    "SEED_SCENARIOS",
    "VIABILITY_COLUMNS",
    "VIABILITY_SAMPLES",
    "FigureSpec",
    "case_summary",
    "method_names",
    "reproduce",
]

SEED_SCENARIOS = ("acc_seed_4_2", "acc_seed_4_3")
DEFAULT_OUT = "results/seed"
"""``reproduce``'s default output folder (untracked; ``reports/seed`` is the committed reference)."""
GROUP_FILE = ".group.json"
"""Written last in each ``OUT/<scenario>/<method>/``: the group is finished (see the module docstring)."""

log = logging.getLogger(__name__)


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
    report: bool = True,
    jobs: int = 1,
    verify_profile: str | None = None,
    resume: bool = True,
    max_memory: float | None = DEFAULT_MAX_MEMORY,
    on_verify: VerifyProgress | None = None,
    on_stage: Callable[[str], None] | None = None,
    viability: bool | None = None,
    viability_samples: int = VIABILITY_SAMPLES,
) -> pd.DataFrame:
    """Run every case of ``scenarios`` with each method and write figures and tables under ``out``.

    ``methods`` (comma lists allowed) defaults to every registered method; one that refuses a scenario
    (``Method.not_applicable``) is skipped and listed with its reason under ``skipped`` in the manifest.
    Writes, atomically, ``OUT/summary.csv``, ``summary.md``, ``manifest.json``, per scenario and method
    ``<scenario>/<method>/trajectories.parquet`` and the figures ``figN_<what>.png``, and with ``report``
    ``OUT/report.html``. ``jobs > 1`` runs the (scenario, method) groups in that many processes (same
    results). ``verify_profile`` (``"ci"``, ``"dev"``, ``"thorough"``) also checks every property of every
    method that ran into ``OUT/verdicts.json`` (``on_verify`` after each method x scenario) and certifies
    :data:`CERTIFY` on ``acc_seed_4_2`` into ``OUT/certify.json``.

    ``resume`` reuses the intact finished groups (and verdicts) of an earlier run with the same setup.
    ``max_memory`` (bytes, ``None``: no limit) refuses, before anything runs, a study whose concurrent
    groups would need more. On an error the folders this call created and left empty are removed.

    ``viability`` (default: on unless ``$PTZCBF_BENCH_GROUND_TRUTH`` is ``off``) grades every method on the
    viable part of each scenario's initial set (:func:`ptzcbf_bench.viability.compare.compare_methods`,
    ``viability_samples`` starts, with the cost against the method without its safety row): the columns
    :data:`VIABILITY_COLUMNS` of ``summary.csv``, ``OUT/viability.json`` and the kernel slices
    ``OUT/viability/<scenario>/*.png``. A scenario whose kernel cannot be computed (more than 4 states,
    an input set that is not a box) gets empty columns and its reason in ``viability.json``.

    Returns
    -------
    DataFrame
        The summary table (one row per scenario x method x case).
    """

    from ptzcbf_bench.model.plugins import plugin_name

    reg = reg or registry()
    methods = [plugin_name(reg, "methods", m) for m in method_names(methods)] or reg.names("methods")
    for name in methods:
        reg.method(name)
    solver = plugin_name(reg, "solvers", solver)
    reg.solver(solver)
    if verify_profile is not None:
        from ptzcbf_bench.verify.profiles import profile_settings

        profile_settings(verify_profile)  # an unknown profile fails now, not after the simulations
    plan, skipped = _plan(reg, scenarios, methods, overrides)
    groups = [(sc_name, method) for sc_name, _cases, runnable in plan for method in runnable]
    jobs = max(1, min(jobs or 1, len(groups)))
    check_study_memory([(cases, runnable) for _sc, cases, runnable in plan], solver, max_memory, jobs, reg)
    if on_total is not None:
        on_total(sum(n_steps(c.dt, c.horizon) * len(runnable) for _, cases, runnable in plan for c in cases))
    existed = folders_at(Path(out))
    try:
        root = ensure_dir(out)
        started = time.perf_counter()
        info = {sc_name: _scenario_info(reg.scenario(sc_name), cases) for sc_name, cases, _runnable in plan}
        results = _results(plan, groups, solver, overrides, root, progress, jobs, resume)
        rows: list[dict[str, Any]] = []
        for key in groups:  # plan order, whatever order the workers finished in
            group_rows, run_info = results[key]
            rows.extend(group_rows)
            info[key[0]]["methods"][key[1]] = run_info
        table = pd.DataFrame(rows)
        if _viability_on(viability):
            if on_stage is not None:
                on_stage("viability: the methods on the viable part of each initial set ...")
            table = _viability(root, plan, overrides, reg, table, samples=viability_samples, jobs=jobs)
        write_table(table, root / "summary.csv")
        atomic_write(root / "summary.md", lambda p: p.write_text(_markdown(table), encoding="utf-8"))
        run = {"command": command, "scenarios": list(scenarios), "methods": methods, "skipped": skipped}
        _write_manifest(root, run, solver=solver, overrides=overrides, started=started, info=info)
        if verify_profile is not None:
            ran = sorted({m for _sc, _c, runnable in plan for m in runnable})
            _write_verdicts(
                root, ran, list(scenarios), solver, verify_profile,
                reg=reg, jobs=jobs, command=command, resume=resume, on_verify=on_verify,
            )  # fmt: skip
            _write_certify(
                root, ran, list(scenarios), solver, verify_profile,
                reg=reg, command=command, resume=resume, on_stage=on_stage,
            )  # fmt: skip
        if report:
            from ptzcbf_bench.report import build_report  # the report is the outer layer: imported only here

            build_report(root, root / "report.html")
    except BaseException:
        prune_new_folders(Path(out), existed)
        raise
    return table


def method_names(methods: Sequence[str] | str | None) -> list[str]:
    """Method names from a list whose items may be comma lists (``["pt_zcbf,clf_cbf", "ft_cbf"]``)."""
    if methods is None:
        return []
    items = [methods] if isinstance(methods, str) else list(methods)
    names = [part.strip() for item in items for part in str(item).split(",")]
    return list(dict.fromkeys(n for n in names if n))


_Plan = list[tuple[str, list[Case], list[str]]]
"""Per scenario: its name, its cases and the methods that run on it."""


def _plan(
    reg: Registry, scenarios: Sequence[str], methods: list[str], overrides: dict[str, Any] | None
) -> tuple[_Plan, dict[str, dict[str, str]]]:
    """Every scenario's cases and runnable methods; ``skipped[scenario][method]`` = why a method refused it."""
    plan: _Plan = []
    skipped: dict[str, dict[str, str]] = {}
    for sc_name in scenarios:
        sc = reg.scenario(sc_name)
        cases = sc.cases(overrides)
        runnable = []
        for name in methods:
            reason = reg.method(name).not_applicable(cases[0].system, cases[0].spec)
            if reason:
                skipped.setdefault(sc_name, {})[name] = reason
            else:
                runnable.append(name)
        plan.append((sc_name, cases, runnable))
    return plan, skipped


_GroupResult = tuple[list[dict[str, Any]], dict[str, Any]]


def _plan_steps(plan: _Plan) -> dict[str, int]:
    """Closed-loop steps per scenario of the plan (one group's share of the progress bar)."""
    return {sc: sum(n_steps(c.dt, c.horizon) for c in cases) for sc, cases, _ in plan}


def _results(
    plan: _Plan,
    groups: list[tuple[str, str]],
    solver: str,
    overrides: dict[str, Any] | None,
    root: Path,
    progress: Callable[[int], None] | None,
    jobs: int,
    resume: bool,
) -> dict[tuple[str, str], _GroupResult]:
    """Every group's result: reused from ``root`` where finished and intact (``resume``), else computed."""
    results: dict[tuple[str, str], _GroupResult] = {}
    remove_temp_files(root)  # what a killed run left half-written
    if resume:
        for key in groups:  # a group's record: its rows and run info, trusted if its files are intact
            doc = read_record(root / key[0] / key[1] / GROUP_FILE, _signature(key, solver, overrides, plan))
            if doc is not None and isinstance(doc.get("rows"), list) and isinstance(doc.get("run_info"), dict):
                results[key] = doc["rows"], doc["run_info"]
    if results:
        log.warning(
            "reusing %d of %d finished (scenario, method) groups in %s (resume; --no-resume recomputes them)",
            *(len(results), len(groups), root),
        )
        if progress is not None:
            steps = _plan_steps(plan)
            progress(sum(steps[sc] for sc, _m in results))
    todo = [key for key in groups if key not in results]
    results.update(_run_groups(plan, todo, solver, overrides, root, progress, max(1, min(jobs, len(todo)))))
    return results


def _run_groups(
    plan: _Plan,
    groups: list[tuple[str, str]],
    solver: str,
    overrides: dict[str, Any] | None,
    root: Path,
    progress: Callable[[int], None] | None,
    jobs: int,
) -> dict[tuple[str, str], _GroupResult]:
    """Every (scenario, method) group's summary rows and run info; in ``jobs`` processes if > 1."""
    results: dict[tuple[str, str], _GroupResult] = {}
    if jobs == 1 or len(groups) <= 1:
        cases_of = {sc_name: cases for sc_name, cases, _ in plan}
        for sc_name, method in groups:
            sig = _signature((sc_name, method), solver, overrides, plan)
            results[(sc_name, method)] = _run_group(sc_name, method, solver, cases_of[sc_name], root, sig, progress)
            log.info("finished %s / %s", sc_name, method)
        return results
    # Each (scenario, method) group runs in its own process; cases hold closures, so a
    # worker rebuilds them from the registry by scenario name and overrides.
    import concurrent.futures
    import multiprocessing

    global _STEPS_DONE
    steps = _plan_steps(plan)
    ctx = multiprocessing.get_context("fork") if "fork" in multiprocessing.get_all_start_methods() else None
    counted = ctx is not None and progress is not None  # forked workers share the counter; else a group at a time
    _STEPS_DONE = multiprocessing.get_context("fork").Value("q", 0) if counted else None
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=jobs, mp_context=ctx, initializer=watch_parent, initargs=(os.getpid(),)
    )
    futures: dict[Any, tuple[str, str]] = {}
    shown = 0
    try:
        for key in groups:
            sig = _signature(key, solver, overrides, plan)
            futures[pool.submit(_run_group_by_name, *key, solver, overrides, root, sig)] = key
        finished = 0
        pending = set(futures)
        while pending:
            done, pending = concurrent.futures.wait(pending, timeout=0.5, return_when="FIRST_COMPLETED")
            for fut in done:
                key = futures[fut]
                results[key] = fut.result()
                log.info("finished %s / %s", *key)
                finished += steps[key[0]]
            counter = _STEPS_DONE
            total = max(finished, int(counter.value)) if counter is not None else finished
            if progress is not None and total > shown:
                progress(total - shown)
                shown = total
    except BaseException:
        for fut in futures:
            fut.cancel()
        for proc in list((getattr(pool, "_processes", None) or {}).values()):  # no public terminate before 3.14
            proc.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        _STEPS_DONE = None
    return results


# -- resume: a finished group's record ------------------------------------------------------
def _signature(key: tuple[str, str], solver: str, overrides: dict[str, Any] | None, plan: _Plan) -> dict[str, Any]:
    """What a group's results depend on (a finished group is reused only for the same)."""
    labels = next([c.label for c in cases] for sc, cases, _ in plan if sc == key[0])
    sig = {"version": __version__, "scenario": key[0], "method": key[1], "solver": solver, "cases": labels}
    return plain_json({**sig, "overrides": overrides or {}})


def _write_manifest(
    root: Path,
    run: dict[str, Any],
    *,
    solver: str,
    overrides: dict[str, Any] | None,
    started: float,
    info: dict[str, dict[str, Any]],
) -> None:
    """``OUT/manifest.json``: the run (command, scenarios, methods, skipped), its setup and ``scenario_info``."""
    manifest = {
        **run, "solver": solver, "overrides": overrides or {}, "elapsed_s": round(time.perf_counter() - started, 3),
        "python": sys.version.split()[0], "platform": platform.platform(), "versions": _versions(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "cpu": _cpu_model(),
        "scenario_info": info,
    }  # fmt: skip
    text = json.dumps(manifest, indent=2, default=json_default)
    atomic_write(root / "manifest.json", lambda p: p.write_text(text, encoding="utf-8"))


def _run_group(
    sc_name: str,
    method: str,
    solver: str,
    cases: list[Case],
    root: Path,
    signature: dict[str, Any],
    progress: Callable[[int], None] | None = None,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run one method on every case of one scenario; write its trajectories, figures and (last) ``.group.json``."""
    trajs: list[Trajectory] = []
    rows = []
    for case in cases:  # the study's memory was checked as a whole (reproduce's max_memory)
        trajs.append(run_case(case, method, solver, progress=progress, max_memory=None))
        rows.append({**case_summary(trajs[-1], case), "failed_check": failed_check(trajs[-1])})
    folder = ensure_dir(root / sc_name / method)
    (folder / GROUP_FILE).unlink(missing_ok=True)  # the group is not finished until it is written again
    frames = [traj.to_frame() for traj in trajs]
    for case, df in zip(cases, frames, strict=True):
        df.insert(0, "case", case.label)
    write_table(pd.concat(frames, ignore_index=True), folder / "trajectories.parquet")
    _figures(sc_name, method, solver, cases, trajs, folder)
    rows, run_info = plain_json(rows), plain_json(_run_info(trajs[0]))  # what a resumed run reads back, exactly
    files = ["trajectories.parquet", *sorted(p.name for p in folder.glob("fig*.png"))]
    write_record(folder / GROUP_FILE, signature, {"rows": rows, "run_info": run_info}, files)
    return rows, run_info


_STEPS_DONE: Any = None
"""A shared counter of the steps the worker processes simulated (``multiprocessing.Value``, inherited by the
forked workers): the parent's progress bar moves with the runs, not only when a group ends."""


def _count_steps(n: int) -> None:
    counter = _STEPS_DONE
    if counter is not None:
        with counter.get_lock():
            counter.value += n


def _run_group_by_name(
    sc_name: str, method: str, solver: str, overrides: dict[str, Any] | None, root: Path, signature: dict[str, Any]
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """:func:`_run_group` in a worker process (cases rebuilt there); its steps counted in :data:`_STEPS_DONE`."""
    cases = registry().scenario(sc_name).cases(overrides)
    count = _count_steps if _STEPS_DONE is not None else None
    return _run_group(sc_name, method, solver, cases, root, signature, count)
