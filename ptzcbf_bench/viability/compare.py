"""Methods graded on the same ground: how much of the viable initial set each keeps safe (issue 29).

Per method x scenario: draw starts uniformly from the scenario's initial set, keep those the viability
kernel labels ``avoidable`` (some admissible input keeps them safe), run them all as one batch
(:func:`ptzcbf_bench.engine.batch.run_scenario_batch`, the exact ``gi`` solver) and report the share kept
safe (``max_t h_s <= tol``) with its Clopper-Pearson interval, and the share of runs with steps whose QP
answer failed the independent check (an infeasible QP or a solver failure: the controller held its input,
a fallback). A method that "fails" only from starts where safety is impossible is not graded down: those
starts are not in the sample.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.viability.kernel import AVOIDABLE, UNAVOIDABLE, UNDECIDED, ViabilitySettings, kernel_for_case

__all__ = ["SEED_METHODS", "clopper_pearson", "compare_methods", "format_table"]

log = logging.getLogger(__name__)

MAX_LISTED = 200
"""At most this many unsafe starts are listed per method (``unsafe_starts``, for the slice's overlay)."""

SEED_METHODS = ("pt_zcbf", "clf_cbf", "fxt_clf_cbf", "ft_cbf")
"""The seed study's four methods (the default of ``ptzcbf-bench viability --compare``)."""


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The two-sided Clopper-Pearson interval of a binomial share ``k / n`` at ``level``."""
    from scipy.stats import beta

    if n <= 0:
        return (float("nan"), float("nan"))
    a = 1.0 - level
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def _draws(scenario: Any, overrides: Mapping[str, Any], samples: int, seed: int) -> list[dict[str, Any]]:
    """``samples`` starts from the scenario's initial set (its own cases when it declares none)."""
    if scenario.initial_set is None:
        return [{"x0": tuple(float(v) for v in c.x0)} for c in scenario.cases(dict(overrides))]
    return scenario.sample_initial(np.random.default_rng(seed), samples, dict(overrides))


def _batch_args(points: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """``x0_sweep`` and/or ``param_sweep`` for the batch (a set moving both x0 and parameters is refused)."""
    X0 = np.array([p["x0"] for p in points], dtype=np.float64)
    params = sorted({k for p in points for k in p if k != "x0"})
    moving = [k for k in params if len({p.get(k) for p in points}) > 1]
    x0_moves = bool(len(X0) > 1 and np.ptp(X0, axis=0).max() > 0)
    if moving and x0_moves:
        raise InvalidArgument("initial_set", moving, "a batch sweeps x0 or scenario parameters, not both at once")
    if moving:
        return {"param_sweep": {k: np.array([p[k] for p in points], dtype=np.float64) for k in moving}}
    return {"x0_sweep": X0}


def compare_methods(
    scenario_name: str,
    methods: Sequence[str] = SEED_METHODS,
    *,
    overrides: Mapping[str, Any] | None = None,
    samples: int = 200,
    seed: int = 0,
    tol: float = 1e-6,
    settings: ViabilitySettings | None = None,
    box: Mapping[str, tuple[float, float]] | None = None,
    reg: Any = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Each method's share of viable starts kept safe on ``scenario_name`` (see the module's docstring).

    Parameters
    ----------
    scenario_name : str
        A registered scenario.
    methods : sequence of str
        Registry names; a method that cannot be built for the scenario gets ``not_applicable``.
    overrides : mapping, optional
        Scenario parameters (as ``--set``).
    samples : int
        Starts drawn from the initial set (before keeping the avoidable ones).
    seed : int
        The draw's seed.
    tol : float
        ``max_t h_s <= tol`` is kept safe (m for the ACC; ``forward_invariance``'s default).
    settings, box
        The kernel's (:func:`~ptzcbf_bench.viability.kernel_for_case`; computed if not cached).
    progress : callable, optional
        Called with a line of text after each stage.

    Returns
    -------
    dict
        ``scenario``, ``kernel`` (key, share of S_s viable), ``starts`` (drawn, per label), ``methods``: per method
        ``viable_starts``, ``kept_safe``, ``share_kept_safe``, ``ci95``, ``share_failed_steps`` (runs with a QP
        answer rejected: infeasible or a solver failure), ``share_unsafe``, ``worst_max_h_s`` and ``median_max_h_s``
        (units of h_s), ``unsafe_starts`` (x0 of unsafe runs, at most :data:`MAX_LISTED`), ``engine``, ``wall_s``.
    """
    from ptzcbf_bench.engine.batch import run_scenario_batch
    from ptzcbf_bench.model.registry import registry

    reg = reg or registry()
    scenario = reg.scenario(scenario_name)
    overrides = dict(overrides or {})
    case = scenario.cases(overrides)[0]
    kernel = kernel_for_case(case, settings, box=box)
    assert kernel is not None
    points = _draws(scenario, overrides, samples, seed)
    labels = kernel.labels(np.array([p["x0"] for p in points], dtype=np.float64))
    viable = [p for p, lab in zip(points, labels) if lab == AVOIDABLE]
    out: dict[str, Any] = {
        "scenario": scenario_name,
        "kernel": {"key": kernel.key, "share_of_safe_set": kernel.viable_share()},
        "starts": {
            "drawn": len(points),
            AVOIDABLE: len(viable),
            UNDECIDED: int(np.sum(labels == UNDECIDED)),
            UNAVOIDABLE: int(np.sum(labels == UNAVOIDABLE)),
            "seed": seed,
        },
        "tol": tol,
        "methods": {},
    }
    if progress:
        progress(f"{scenario_name}: {len(viable)} of {len(points)} starts avoidable (viable with margin)")
    if not viable:
        return out
    batch = _batch_args(viable)
    for name in methods:
        t0 = time.perf_counter()
        try:
            frame = run_scenario_batch(scenario_name, name, overrides, reg=reg, **batch)
        except InvalidArgument as exc:
            out["methods"][name] = {"not_applicable": str(exc)}
            continue
        n = len(frame)
        safe = np.asarray(frame["max_h_s"], dtype=np.float64) <= tol
        failed = np.asarray(frame["n_failures"]) > 0
        k = int(safe.sum())
        lo, hi = clopper_pearson(k, n)
        out["methods"][name] = {
            "viable_starts": n,
            "kept_safe": k,
            "share_kept_safe": k / n,
            "ci95": [lo, hi],
            "share_failed_steps": float(failed.mean()),
            "share_unsafe": 1.0 - k / n,
            "worst_max_h_s": float(np.max(frame["max_h_s"])),
            "median_max_h_s": float(np.median(frame["max_h_s"])),
            "unsafe_starts": [list(map(float, p["x0"])) for p, ok in zip(viable, safe) if not ok][:MAX_LISTED],
            "engine": str(frame.attrs.get("engine", "")),
            "wall_s": round(time.perf_counter() - t0, 2),
        }
        if progress:
            progress(f"{scenario_name} / {name}: {k}/{n} viable starts kept safe ({time.perf_counter() - t0:.1f} s)")
    return out


def format_table(results: Sequence[Mapping[str, Any]]) -> str:
    """A Markdown table of :func:`compare_methods` results (one row per scenario x method)."""
    head = (
        "| scenario | method | viable starts | kept safe | share kept safe (95 % CI) | max h_s: median, worst | "
        "runs with rejected QP answers | S_s viable |\n|---|---|---|---|---|---|---|---|"
    )
    rows = [head]
    for res in results:
        share = res["kernel"]["share_of_safe_set"]["viable"]
        for name, m in res["methods"].items():
            if "not_applicable" in m:
                rows.append(f"| {res['scenario']} | {name} | not applicable | | | | | {share:.1%} |")
                continue
            lo, hi = m["ci95"]
            rows.append(
                f"| {res['scenario']} | {name} | {m['viable_starts']} | {m['kept_safe']} | "
                f"{m['share_kept_safe']:.1%} ({lo:.1%} .. {hi:.1%}) | {m['median_max_h_s']:.3g}, "
                f"{m['worst_max_h_s']:.3g} | {m['share_failed_steps']:.1%} | {share:.1%} |"
            )
    return "\n".join(rows)
