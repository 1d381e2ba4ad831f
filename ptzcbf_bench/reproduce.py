"""Reproduce the seed paper's ACC study: both scenarios, figures 2-7, a summary table.

A run into a folder that holds a finished (scenario, method) group of an earlier run with the
same setup reuses it (resume after an interruption): each group's last file,
``OUT/<scenario>/<method>/.group.json``, holds its summary rows, its setup and the SHA-256 of
its trajectories and figures, and is trusted only when they all match.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import logging
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from ptzcbf_bench.engine.io import (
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
from ptzcbf_bench.engine.metrics import (
    case_summary,  # re-exported: it lives with the other metrics
    failed_check,
)
from ptzcbf_bench.engine.run import check_study_memory, make_controller, run_case, watch_parent
from ptzcbf_bench.engine.simulate import DEFAULT_MAX_MEMORY, Trajectory, n_steps
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Case, Scenario
from ptzcbf_bench.model.version import __version__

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

VIABILITY_SAMPLES = 100
"""Starts drawn per scenario for the comparison on the viable set (``viability_samples``)."""
VIABILITY_COLUMNS = (
    "x0_viability",
    "viable_starts",
    "viable_kept_safe_share",
    "viable_kept_safe_ci_low",
    "viable_kept_safe_ci_high",
    "viable_qp_rejected_share",
    "safe_set_viable_share",
    "safety_cost_ratio",
    "goal_time_ratio",
)
"""``summary.csv``'s columns from the comparison on the viable set (:func:`_viability`): the case's own start
labelled by the kernel, then per scenario x method (repeated on each of its cases) the Monte Carlo sample's."""
COST_DEFINITION = (
    "safety_cost_ratio: the median over the viable starts of J(method) / J(the same method with its safety row "
    "switched off, b = +inf), J = integral_0^H max(h_g(x(t)), 0) dt (left Riemann sum over t_k = k dt); "
    "goal_time_ratio: the median per-start ratio of the times to enter the goal band h_g <= 0.01 (+inf where "
    "only the method without its safety row enters it). 1: safety cost nothing on the goal."
)

log = logging.getLogger(__name__)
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

    ``methods`` defaults to every registered method; a method that refuses a scenario
    (``Method.not_applicable``, e.g. a relative-degree-2 CBF on the ACC) is skipped and
    listed with its reason under ``skipped`` in the manifest.

    Writes ``OUT/summary.csv``, ``OUT/summary.md``, ``OUT/manifest.json`` and, per
    scenario and method, ``OUT/<scenario>/<method>/trajectories.parquet`` and the
    PNG figures ``figN_<what>.png``; then, with ``report``, the HTML report
    ``OUT/report.html`` of all that. Every file is written atomically. ``jobs > 1``
    runs the (scenario, method) groups in that many processes; results are identical.
    ``verify_profile`` (``"ci"``, ``"dev"``, ``"thorough"``) also checks every property of
    every method that ran, on every scenario, and writes ``OUT/verdicts.json`` for the report
    (``on_verify`` is called after each method x scenario), and certifies :data:`CERTIFY` on
    ``acc_seed_4_2`` into ``OUT/certify.json`` (the report's figure of certified regions).

    ``resume``: reuse the finished groups (and verdicts) of an earlier run into ``out`` with the
    same setup whose files are intact; the rest is computed. ``max_memory`` (bytes, ``None``: no
    limit) refuses, before anything runs, a study whose concurrent groups would need more.
    Methods may be given as comma lists (``["pt_zcbf,clf_cbf"]``). On an error the folders
    this call created and left empty are removed.

    ``viability`` (default: on unless ``$PTZCBF_BENCH_GROUND_TRUTH`` is ``off``) grades every method on the
    viable part of each scenario's initial set (:func:`ptzcbf_bench.viability.compare.compare_methods`,
    ``viability_samples`` starts, with the conservativeness cost against the method without its safety
    row): the columns :data:`VIABILITY_COLUMNS` of ``summary.csv``, ``OUT/viability.json`` and the kernel
    slices ``OUT/viability/<scenario>/*.png`` for the report's section "Methods on the viable set". The
    kernel is computed once (about 8 s per system and horizon) and cached on disk; a scenario whose kernel
    cannot be computed (more than 4 states, an input set that is not a box) gets empty columns and its
    reason in ``viability.json``.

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


def _viability_on(flag: bool | None) -> bool:
    """``flag``, or (None) on unless the ground-truth mode is ``off`` (``$PTZCBF_BENCH_GROUND_TRUTH``)."""
    if flag is not None:
        return flag
    from ptzcbf_bench.verify.ground_truth import mode

    return mode() != "off"


def _viability(
    root: Path,
    plan: _Plan,
    overrides: dict[str, Any] | None,
    reg: Registry,
    table: pd.DataFrame,
    *,
    samples: int,
    seed: int = 0,
    jobs: int = 1,
) -> pd.DataFrame:
    """Grade each scenario's methods on its viable initial set; write ``viability.json`` and the slices.

    With ``jobs > 1`` (and fork), the scenarios run in that many forked processes. Returns ``table`` with
    the columns :data:`VIABILITY_COLUMNS`.
    """
    import multiprocessing

    if samples < 1:
        raise InvalidArgument("viability_samples", samples, "must be >= 1")
    t_all = time.perf_counter()
    record: dict[str, Any] = {"samples": samples, "seed": seed, "cost_definition": COST_DEFINITION, "scenarios": {}}
    todo = [(sc_name, runnable) for sc_name, _cases, runnable in plan if runnable]
    args = [(root, sc_name, runnable, overrides, samples, seed) for sc_name, runnable in todo]
    jobs = max(1, min(jobs, len(todo)))
    if jobs > 1 and "fork" in multiprocessing.get_all_start_methods():
        import concurrent.futures

        global _VIABILITY_REG
        _VIABILITY_REG = reg  # the forked workers inherit it (plugins registered through the API too)
        try:
            ctx = multiprocessing.get_context("fork")
            with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
                done = list(pool.map(_viability_scenario, args))
        finally:
            _VIABILITY_REG = None
    else:
        done = [_viability_scenario(a, reg) for a in args]
    columns: dict[tuple[str, str], dict[str, Any]] = {}
    labels: dict[tuple[str, str], str] = {}
    for (sc_name, _runnable), (res, case_labels) in zip(todo, done, strict=True):
        record["scenarios"][sc_name] = res
        labels.update({(sc_name, case): lab for case, lab in case_labels.items()})
        if "error" in res:
            log.warning("viability: no comparison on %s: %s", sc_name, res["error"])
            continue
        share = res["kernel"]["share_of_safe_set"]["viable"]
        for name, m in res["methods"].items():
            if "not_applicable" in m:
                continue
            cost = m.get("cost") or {}
            columns[(sc_name, name)] = {
                "viable_starts": m["viable_starts"],
                "viable_kept_safe_share": m["share_kept_safe"],
                "viable_kept_safe_ci_low": m["ci95"][0],
                "viable_kept_safe_ci_high": m["ci95"][1],
                "viable_qp_rejected_share": m["share_failed_steps"],
                "safe_set_viable_share": share,
                "safety_cost_ratio": cost.get("cost_ratio", float("nan")),
                "goal_time_ratio": cost.get("goal_time_ratio", float("nan")),
            }
    record["wall_s"] = round(time.perf_counter() - t_all, 2)
    text = json.dumps(plain_json(record), indent=2, default=json_default)
    atomic_write(root / "viability.json", lambda p: p.write_text(text, encoding="utf-8"))
    out = table.copy()
    if not len(out):
        return out
    keys = list(zip(out["scenario"], out["method"], strict=True))
    out["x0_viability"] = [labels.get((sc, case), "") for sc, case in zip(out["scenario"], out["case"], strict=True)]
    for col in VIABILITY_COLUMNS[1:]:
        out[col] = [columns.get(k, {}).get(col, float("nan")) for k in keys]
    return out


_VIABILITY_REG: Registry | None = None
"""The registry :func:`_viability`'s forked workers use."""


def _viability_scenario(arg: tuple[Any, ...], reg: Registry | None = None) -> tuple[dict[str, Any], dict[str, str]]:
    """One scenario's comparison (plain JSON data), its slice written, and its cases' start labels by case."""
    import numpy as np

    from ptzcbf_bench.viability import kernel_for_case
    from ptzcbf_bench.viability.compare import compare_methods

    root, sc_name, runnable, overrides, samples, seed = arg
    reg = reg or _VIABILITY_REG or registry()
    t0 = time.perf_counter()
    cases = reg.scenario(sc_name).cases(overrides)
    try:  # the numpy batch engine: same numbers here, and no kernel to compile for the no-safety wrappers
        res = compare_methods(
            sc_name, runnable, overrides=overrides, samples=samples, seed=seed, reg=reg, cost=True, engine="numpy"
        )
        kernel = kernel_for_case(cases[0])
    except (InvalidArgument, ImportError) as exc:
        return {"error": str(exc)}, {}
    assert kernel is not None
    X0 = np.array([np.asarray(c.x0, dtype=np.float64) for c in cases])
    labels = {case.label: str(lab) for case, lab in zip(cases, kernel.labels(X0), strict=True)}
    res["slices"] = _viability_slices(root, sc_name, cases[0], kernel, res)
    res["wall_s"] = round(time.perf_counter() - t0, 2)
    return plain_json(res), labels


def _viability_slices(root: Path, sc_name: str, case: Case, kernel: Any, res: dict[str, Any]) -> list[dict[str, Any]]:
    """``OUT/viability/<scenario>/slice_<X>_<Y>.png``: the kernel's slice with every method's unsafe starts."""
    from ptzcbf_bench.viability.slices import fixed_values, slice_axes, write_slice

    folder = ensure_dir(root / "viability" / sc_name)
    names = case.system.state_names
    axes = slice_axes(case)
    fixed = fixed_values(case, kernel, [], axes)
    stem = f"slice_{names[axes[0]]}_{names[axes[1]]}"
    unsafe = {f"{n}: unsafe starts": m["unsafe_starts"] for n, m in res["methods"].items() if m.get("unsafe_starts")}
    write_slice(kernel, case, axes, fixed, folder / f"{stem}.png", points=unsafe)
    return [{"file": f"viability/{sc_name}/{stem}.png", "axes": [names[i] for i in axes], "at": fixed,
             "overlay": sorted(unsafe)}]  # fmt: skip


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
            steps = {sc: sum(n_steps(c.dt, c.horizon) for c in cases) for sc, cases, _ in plan}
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
    steps = {sc: sum(n_steps(c.dt, c.horizon) for c in cases) for sc, cases, _ in plan}
    ctx = multiprocessing.get_context("fork") if "fork" in multiprocessing.get_all_start_methods() else None
    counted = ctx is not None and progress is not None  # forked workers share the counter; else a group at a time
    _STEPS_DONE = multiprocessing.get_context("fork").Value("q", 0) if counted else None
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=jobs, mp_context=ctx, initializer=watch_parent, initargs=(os.getpid(),)
    )
    futures: dict[Any, tuple[str, str]] = {}
    shown = 0

    def show(total: int) -> None:
        nonlocal shown
        if progress is not None and total > shown:
            progress(total - shown)
            shown = total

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
            show(max(finished, int(counter.value)) if counter is not None else finished)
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
    """Check every property of ``methods`` on ``scenarios``; write ``OUT/verdicts.json`` for the report.

    With ``resume``, a ``verdicts.json`` already there for the same profile, solver, methods,
    scenarios and properties is kept.
    """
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
    for case in cases:
        controller = make_controller(case, method, solver)
        # the study's memory was checked as a whole (reproduce's max_memory)
        trajs.append(run_case(case, method, solver, controller=controller, progress=progress, max_memory=None))
        rows.append({**case_summary(trajs[-1], case), "failed_check": failed_check(trajs[-1])})
    folder = ensure_dir(root / sc_name / method)
    (folder / GROUP_FILE).unlink(missing_ok=True)  # the group is not finished until it is written again
    frames = []
    for case, traj in zip(cases, trajs, strict=True):
        df = traj.to_frame()
        df.insert(0, "case", case.label)
        frames.append(df)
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
    import importlib.metadata as md

    out = {}
    for dist in ("ptzcbf-bench", "numpy", "scipy", "quadprog", "daqp", "osqp", "clarabel", "proxsuite", "cvxpy"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = "not installed"
    return out
