"""The runner: :func:`verify` checks every property of every method x scenario (in processes if asked)."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from hypothesis import settings as hyp_settings

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Scenario
from ptzcbf_bench.model.solver import SolverBackend
from ptzcbf_bench.verify.context import CheckContext
from ptzcbf_bench.verify.verdict import Verdict

__all__ = ["verify"]


def _names(reg: Registry, kind: str, given_: Sequence[Any] | None) -> list[Any]:
    if not given_:
        return reg.names(kind)
    out = []
    for g in given_:
        if isinstance(g, str) and ":" not in g:  # module:Class names are imported by the context
            reg.get(kind, g)  # UnknownNameError lists what exists
        out.append(g)
    return out


def verify(
    methods: Sequence[str | type[Method]] | None = None,
    scenarios: Sequence[str | Scenario] | None = None,
    properties: Sequence[str] | None = None,
    *,
    solver: str | type[SolverBackend] = "quadprog",
    solver_profile: str = "default",
    settings: hyp_settings | str | None = "ci",
    seed: int | None = None,
    reg: Registry | None = None,
    on_verdict: Callable[[Verdict], None] | None = None,
    jobs: int = 1,
    method_params: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> list[Verdict]:
    """Run every property on every method x scenario; one :class:`Verdict` each.

    ``None`` selects every registered method / scenario / property; a method or solver may
    also be named ``module:Class``. ``method_params`` change every method's parameters
    (``--method-param``), ``overrides`` every scenario's defaults (``--set``). Runs are shared
    between the properties of one method x scenario. ``jobs > 1`` checks the method x
    scenario pairs in that many forked processes (where the platform can fork); the
    verdicts are the same and come back in the same order.

    Raises
    ------
    UnknownNameError
        For a name that is not registered (the message lists the registered ones).
    """
    reg = reg or registry()
    ms = _names(reg, "methods", methods)
    ss = _names(reg, "scenarios", scenarios)
    ps = _names(reg, "properties", properties)
    if isinstance(solver, str) and ":" not in solver:
        reg.solver(solver)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise InvalidArgument("jobs", jobs, "expected a number of processes >= 1")
    pairs = [(m, s) for m in ms for s in ss]
    kwargs = {
        "solver": solver,
        "solver_profile": solver_profile,
        "settings": settings,
        "seed": seed,
        "method_params": method_params,
        "overrides": overrides,
    }
    import multiprocessing

    if not (jobs > 1 and len(pairs) > 1 and "fork" in multiprocessing.get_all_start_methods()):
        return _collect((_check_pair(reg, m, s, ps, kwargs) for m, s in pairs), on_verdict)
    import concurrent.futures
    import os

    from ptzcbf_bench.engine.run import watch_parent

    global _FORKED
    _FORKED = (reg, ms, ss, ps, kwargs)  # read by the forked workers (nothing of it is pickled)
    try:
        ctx = multiprocessing.get_context("fork")
        # watch_parent: after a kill -9 of this process its workers exit instead of waiting forever
        with concurrent.futures.ProcessPoolExecutor(
            max_workers=min(jobs, len(pairs)), mp_context=ctx, initializer=watch_parent, initargs=(os.getpid(),)
        ) as pool:
            return _collect(pool.map(_verify_pair, range(len(pairs))), on_verdict)
    finally:
        _FORKED = None


def _collect(groups: Iterable[list[Verdict]], on_verdict: Callable[[Verdict], None] | None) -> list[Verdict]:
    """The verdicts of every group, in order, each passed to ``on_verdict`` as it comes."""
    out: list[Verdict] = []
    for v in itertools.chain.from_iterable(groups):
        out.append(v)
        if on_verdict is not None:
            on_verdict(v)
    return out


_FORKED: tuple[Any, ...] | None = None


def _check_pair(reg: Registry, m: Any, s: Any, ps: Sequence[str], kwargs: Mapping[str, Any]) -> list[Verdict]:
    """Every property of one method x scenario, sharing their runs."""
    ctx = CheckContext(m, s, reg=reg, **kwargs)
    return [reg.get("properties", p)(m, s, context=ctx) for p in ps]


def _verify_pair(i: int) -> list[Verdict]:
    """:func:`_check_pair` for pair ``i``, in a forked worker of :func:`verify`."""
    assert _FORKED is not None
    reg, ms, ss, ps, kwargs = _FORKED
    m, s = [(m, s) for m in ms for s in ss][i]
    return _check_pair(reg, m, s, ps, kwargs)
