"""The seed study's comparison of the methods on the viable set (``viability.compare.compare_methods``):
``summary.csv``'s columns, ``OUT/viability.json`` and the kernel slices, after the simulations."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.io import atomic_write, ensure_dir, json_default, plain_json
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Case

if TYPE_CHECKING:
    from ptzcbf_bench.reproduce import _Plan

__all__ = [
    "ASSUMPTION2_DEFINITION",
    "BOUNDARY_SAMPLES",
    "COST_DEFINITION",
    "VIABILITY_COLUMNS",
    "VIABILITY_SAMPLES",
    "assumption2_on_boundary",
]

log = logging.getLogger("ptzcbf_bench.reproduce")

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
    "boundary_assumption2_share",
    "boundary_a2_fails_unavoidable_share",
    "boundary_a2_holds_unavoidable_share",
    "safety_cost_ratio",
    "goal_time_ratio",
)
"""``summary.csv``'s columns from the comparison on the viable set (:func:`_viability`): the case's own start
labelled by the kernel, then per scenario x method (repeated on each of its cases) the Monte Carlo sample's."""
COST_DEFINITION = (
    "safety_cost_ratio: the median over the viable starts of J(method) / J(the same method with its safety row "
    "switched off, b = +inf), J = integral_0^H max(h_g(x(t)), 0) dt (left Riemann sum over t_k = k dt); "
    "goal_time_ratio: the median per-start ratio of the times to first enter the goal band h_g <= 0.01 (+inf where "
    "only the method without its safety row enters it). 1: safety cost nothing on the goal. The first entry is not "
    "settling: a safety row that is active far inside S_s can bring it forward (ACC starts faster than v_d, braked "
    "harder, pass v_d sooner), a ratio below 1, while the h_g integral still counts the time spent off the goal after."
)
BOUNDARY_SAMPLES = 500
"""Boundary states per scenario for "where Assumption 2 holds" (:func:`assumption2_on_boundary`)."""
ASSUMPTION2_DEFINITION = (
    "Where Assumption 2 holds: uniform states of the kernel's box projected onto h_s = 0 (as control_sharing's "
    "boundary strategy projects them), each judged by control_sharing's exact min_{u in U} dh_s/dt < 0 "
    "(boundary_assumption2_share: the share where it holds) and by the kernel (on h_s = 0, V <= 0: a boundary state "
    "is viable within the grid's error or unavoidable, never avoidable with margin); "
    "boundary_a2_fails_unavoidable_share: of the states where it fails, the share outside the kernel with margin "
    "(1: the failures coincide with the non-viable part); boundary_a2_holds_unavoidable_share: of the states where "
    "it holds, the share outside the kernel (h_s can decrease there now, yet no input keeps it safe later)."
)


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
    """Grade each scenario's methods on its viable initial set (``jobs`` forked processes); write
    ``viability.json`` and the slices; return ``table`` with the columns :data:`VIABILITY_COLUMNS`."""
    import multiprocessing

    if samples < 1:
        raise InvalidArgument("viability_samples", samples, "must be >= 1")
    t_all = time.perf_counter()
    record: dict[str, Any] = {
        "samples": samples,
        "seed": seed,
        "cost_definition": COST_DEFINITION,
        "assumption2_definition": ASSUMPTION2_DEFINITION,
        "scenarios": {},
    }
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
        a2 = res.get("assumption2") or {}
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
                "boundary_assumption2_share": a2.get("holds_share", float("nan")),
                "boundary_a2_fails_unavoidable_share": a2.get("fails_unavoidable_share", float("nan")),
                "boundary_a2_holds_unavoidable_share": a2.get("holds_unavoidable_share", float("nan")),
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
    res["assumption2"] = assumption2_on_boundary(cases[0], kernel, seed=seed)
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


def assumption2_on_boundary(case: Case, kernel: Any, count: int = BOUNDARY_SAMPLES, seed: int = 0) -> dict[str, Any]:
    """Where the case's Assumption 2 holds on ``h_s = 0`` in the kernel's box, and whether that matches the kernel.

    Parameters
    ----------
    case : Case
        Its system and spec: ``h_s``, the input box (control_sharing's claim).
    kernel : ViabilityKernel
        The case's kernel (its box is the sampling box; its labels judge viability).
    count : int
        Uniform states of the box drawn (seeded), each projected onto ``h_s = 0`` along ``grad h_s``
        (:func:`~ptzcbf_bench.verify.boxes.boundary_point`, as control_sharing's boundary strategy); those with no
        root in the box are dropped.
    seed : int

    Returns
    -------
    dict
        ``points`` (boundary states judged), ``holds`` / ``fails`` (counts of ``r* < 0`` / ``r* >= 0``, ``r*`` from
        :func:`~ptzcbf_bench.properties.control_sharing.best_safety_rate`), ``holds_share``, the kernel's labels
        of each group (``fails_labels``, ``holds_labels``: avoidable / unavoidable / undecided counts),
        ``fails_unavoidable_share`` and ``holds_unavoidable_share`` (NaN for an empty group), ``coincide`` (every
        failing state is unavoidable or undecided, i.e. none is viable with margin, and no holding state is
        unavoidable) and ``definition``.
    """
    import numpy as np

    from ptzcbf_bench.properties.control_sharing import best_safety_rate
    from ptzcbf_bench.verify.boxes import StateBox, boundary_point

    box = StateBox(np.asarray(kernel.lower), np.asarray(kernel.upper), tuple(kernel.names))
    rng = np.random.default_rng(seed)
    found = []
    for x in rng.uniform(box.lower, box.upper, size=(count, box.n)):
        y = boundary_point(case.spec.safe, x, box=box)
        if y is not None and box.contains(y):
            found.append(np.clip(y, box.lower, box.upper))
    if not found:
        note = "no state of h_s = 0 found in the kernel's box"
        return {"points": 0, "note": note, "definition": ASSUMPTION2_DEFINITION}
    X = np.array(found)
    holds = np.array([best_safety_rate(case.system, case.spec, x)[0] < 0.0 for x in X])
    labels = kernel.labels(X)

    def tally(mask: np.ndarray) -> dict[str, int]:
        return {lab: int(np.sum(labels[mask] == lab)) for lab in ("avoidable", "unavoidable", "undecided")}

    def share(mask: np.ndarray) -> float:
        return float(np.mean(labels[mask] == "unavoidable")) if mask.any() else float("nan")

    fails_labels, holds_labels = tally(~holds), tally(holds)
    return {
        "points": len(X),
        "holds": int(holds.sum()),
        "fails": int((~holds).sum()),
        "holds_share": float(holds.mean()),
        "fails_labels": fails_labels,
        "holds_labels": holds_labels,
        "fails_unavoidable_share": share(~holds),
        "holds_unavoidable_share": share(holds),
        "coincide": bool(fails_labels["avoidable"] == 0 and holds_labels["unavoidable"] == 0),
        "seed": seed,
        "definition": ASSUMPTION2_DEFINITION,
    }
