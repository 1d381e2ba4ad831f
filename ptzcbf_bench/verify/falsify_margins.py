"""Margin functions for :func:`~ptzcbf_bench.verify.falsify.falsify` (and Monte Carlo): points in, margins out.

Re-exported by :mod:`ptzcbf_bench.verify.falsify`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import Scenario

__all__ = ["OUTSIDE", "MarginFn", "batch_margin", "evaluation_margin", "forward_invariance_margin", "per_run_margin"]

MarginFn = Callable[[Sequence[Mapping[str, Any]]], Sequence[float]]
"""``points -> margins``: one float per override mapping; ``< 0`` marks a counterexample."""

OUTSIDE = 1e30
"""The margin given to a candidate outside the initial set (not simulated)."""


def per_run_margin(fn: Callable[[Mapping[str, Any]], float]) -> MarginFn:
    """A :data:`MarginFn` from a per-run function ``point -> margin`` (one simulation per point)."""

    def margins(points: Sequence[Mapping[str, Any]]) -> list[float]:
        return [float(fn(p)) for p in points]

    return margins


def evaluation_margin(evaluate: Callable[[dict[str, Any]], Any]) -> MarginFn:
    """A :data:`MarginFn` from a run check's ``evaluate(overrides) -> Evaluation | None`` (as ``check_runs`` takes).

    The margin is the evaluation's ``threshold - value``, with its sign made to agree with
    ``failed`` (which decides): a failed evaluation gives a negative margin, a passing one a
    non-negative margin; ``None`` (nothing to judge, e.g. ``x0`` outside S_s) gives ``OUTSIDE``.
    """

    def one(point: Mapping[str, Any]) -> float:
        ev = evaluate(dict(point))
        if ev is None:
            return OUTSIDE
        m = float(ev.threshold - ev.value)
        if ev.failed:
            return m if m < 0 else -max(abs(m), 1e-300)
        return abs(m)

    return per_run_margin(one)


class _OneScenario:
    """A registry view that also knows one (possibly unregistered, e.g. TOML) scenario by its name."""

    def __init__(self, scenario: Scenario, reg: Any) -> None:
        self._scenario, self._reg = scenario, reg

    def scenario(self, name: str) -> Scenario:
        return self._scenario if name == self._scenario.name else self._reg.scenario(name)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._reg, name)


def forward_invariance_margin(frame: Any, tol: float = 1e-6) -> FloatArray:
    """``tol - max_t h_s`` per member of a batch metrics frame (m for the ACC), shape (B,)."""
    return tol - np.asarray(frame["max_h_s"], dtype=np.float64)


def batch_margin(
    scenario: Scenario,
    method: str,
    *,
    margin_of: Callable[[Any], FloatArray] | None = None,
    tol: float = 1e-6,
    overrides: Mapping[str, Any] | None = None,
    method_params: Mapping[str, Any] | None = None,
    single_solver: str = "gi",
    batch_from: int = 4,
    reg: Any = None,
) -> MarginFn:
    """A :data:`MarginFn` that simulates each list of points as batches of the batch engine.

    Parameters
    ----------
    scenario : Scenario
        Registered or not (a TOML scenario works: it is looked up by this object).
    method : str
        Registry name of the method.
    margin_of : callable, optional
        ``metrics frame (B rows) -> margins (B,)`` over :class:`~ptzcbf_bench.engine.batch.BatchResult`
        metrics (``max_h_s``, ``h_g_at_T``, ``max_abs_u``, ...); default
        :func:`forward_invariance_margin` with ``tol``.
    overrides, method_params : mapping, optional
        Fixed scenario parameters; method parameters over the scenario's.
    single_solver : str
        Solver for groups smaller than ``batch_from``, run one by one on the fast engine
        (default ``"gi"``: the batch engine's own Goldfarb-Idnani method, so both paths give
        the same trajectory), summarised by :func:`~ptzcbf_bench.engine.metrics.summarize`.
    batch_from : int
        Smallest group run as one batch (a batch of one costs more than a fast run).

    Points sharing every parameter outside the initial set's ranges form one batch; a group the batch
    engine refuses (``InvalidArgument``/``NotImplementedError``) is run point by point instead.
    """
    from ptzcbf_bench.engine.batch import prepare_scenario_batch
    from ptzcbf_bench.model.registry import registry

    reg = reg or registry()
    view = _OneScenario(scenario, reg)
    ranged = tuple(scenario.initial_set.params) if scenario.initial_set is not None else ()
    fixed = dict(overrides or {})

    def margin_fn(frame: Any) -> FloatArray:
        return forward_invariance_margin(frame, tol) if margin_of is None else np.asarray(margin_of(frame))

    def _single_frame(sc: Scenario, point: dict[str, Any]) -> Any:
        import pandas as pd

        from ptzcbf_bench.engine.metrics import summarize
        from ptzcbf_bench.engine.run import run_case

        case = sc.cases(point)[0]
        traj = run_case(case, method, single_solver, method_params=method_params, reg=reg)
        return pd.DataFrame([summarize(traj, case.spec)])

    def margins(points: Sequence[Mapping[str, Any]]) -> list[float]:
        out = np.empty(len(points))
        groups: dict[tuple[tuple[str, Any], ...], list[tuple[int, FloatArray, dict[str, Any]]]] = {}
        base = scenario.resolve(fixed)[0]  # validated once; points then only change x0 and ranged parameters
        for i, p in enumerate(points):
            free = {k: v for k, v in p.items() if k != "x0" and k not in ranged}
            if "x0" in p and all(base.get(k) == v for k, v in free.items()):
                x0 = np.asarray(p["x0"], dtype=np.float64)
                params = {**base, **{k: p[k] for k in ranged if k in p}}
            else:  # a point that sets other parameters (or no x0): build its case to read them
                case = scenario.cases({**fixed, **dict(p)})[0]
                x0, params = case.x0, case.params
            rest = tuple(sorted((k, v) for k, v in params.items() if k not in ranged and k != "x0"))
            groups.setdefault(rest, []).append((i, x0, {k: params[k] for k in ranged}))
        for rest, members in groups.items():
            idx = [i for i, _, _ in members]
            frame = None
            if len(members) >= batch_from:
                try:
                    frame = prepare_scenario_batch(
                        scenario.name,
                        method,
                        dict(rest),
                        x0_sweep=np.stack([x0 for _, x0, _ in members]),
                        param_sweep={k: [float(pv[k]) for _, _, pv in members] for k in ranged} or None,
                        method_params=method_params,
                        reg=view,
                    ).run()
                except (InvalidArgument, NotImplementedError):  # not batchable (method, members): per run
                    frame = None
            if frame is not None:
                out[idx] = margin_fn(frame.metrics)
                continue
            for i in idx:
                out[i] = float(margin_fn(_single_frame(scenario, {**fixed, **dict(points[i])}))[0])
        return [float(v) for v in out]

    return margins
