"""The replay runner with qpbenchmark's settings profiles (``high_accuracy``, ``mid_accuracy``, ``low_accuracy``).

:func:`run_replay_profiles` is :func:`ptzcbf_bench.bench.runner.run_replay` with backends made by
:func:`ptzcbf_bench.bench.qpb_profiles.make_profile_backend`: the same passes, timing, exact
reference, verdicts and columns (``SOLVES_COLUMNS``), so every table of ``core`` applies;
the ``settings`` column holds the profile's name. :func:`profile_configs` extends the
configurations of :func:`ptzcbf_bench.bench.configs.plan_configs` to those profiles.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Sequence
from dataclasses import asdict, replace
from typing import Any

import pandas as pd

from ptzcbf_bench.bench.configs import REFERENCES, SETTINGS, SOLVES_COLUMNS, X_TOL, BenchConfig, Progress, plan_configs
from ptzcbf_bench.bench.qpb_profiles import QPB_SETTINGS_ONLY, backend_settings, make_profile_backend
from ptzcbf_bench.bench.reference import _x_scale, reference_solutions
from ptzcbf_bench.bench.replay import ReplaySet
from ptzcbf_bench.bench.runner import BenchResult, _jsonable, _pass, _problem_table, _solve_row
from ptzcbf_bench.bench.scaling import ScaledBackend
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP, Tolerance
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.solver import SolverBackend

__all__ = ["ALL_SETTINGS", "profile_configs", "run_replay_profiles", "split_settings"]

log = logging.getLogger(__name__)

ALL_SETTINGS = (*SETTINGS, *QPB_SETTINGS_ONLY)
"""Every settings profile ``bench`` accepts: ptzcbf-bench's and qpbenchmark's."""


def split_settings(settings: str | Sequence[str]) -> tuple[list[str], list[str]]:
    """``(ptzcbf-bench profiles, qpbenchmark-only profiles)`` of a ``--settings`` list, validated."""
    items = [s.strip() for s in settings.split(",")] if isinstance(settings, str) else [str(s) for s in settings]
    items = list(dict.fromkeys(s for s in items if s))
    if not items:
        raise InvalidArgument("--settings", settings, "expected at least one name")
    for item in items:
        if item not in ALL_SETTINGS:
            raise InvalidArgument("--settings", item, f"unknown settings profile; expected one of {list(ALL_SETTINGS)}")
    return [s for s in items if s in SETTINGS], [s for s in items if s in QPB_SETTINGS_ONLY]


def profile_configs(
    solvers: str | Sequence[str],
    settings: str | Sequence[str],
    tiers: str | Sequence[str] = ("native",),
    scalings: str | Sequence[str] = ("none",),
    warm_starts: str | Sequence[str] = ("on", "off"),
    cvxpy_inner: str | Sequence[str] = ("CLARABEL", "OSQP"),
    *,
    reg: Registry | None = None,
) -> list[BenchConfig]:
    """:func:`plan_configs`, with qpbenchmark's profiles too (``cvxpy`` runs only ptzcbf-bench's own).

    Raises
    ------
    InvalidArgument
        As :func:`plan_configs`; naming ``--solvers`` for a solver qpbenchmark defines no
        settings for, when only qpbenchmark profiles are asked.
    """
    own, qpb = split_settings(settings)
    first = own[0] if own else "default"
    base = plan_configs(solvers, own or [first], tiers, scalings, warm_starts, cvxpy_inner, reg=reg)
    out = [c for c in base if c.settings in own]
    if qpb:
        if any(c.tier == "cvxpy" for c in base):
            log.warning("bench: qpbenchmark profiles are not defined for the cvxpy tier; skipped there")
        for cfg in base:
            if cfg.settings != first or cfg.tier == "cvxpy":
                continue
            if cfg.tier != "qpsolvers":
                backend_settings(cfg.solver, qpb[0])  # raises for a solver without qpbenchmark settings
            out += [replace(cfg, settings=p) for p in qpb]
    if not out:
        raise InvalidArgument("--settings", settings, "no configuration left to run (qpbenchmark profiles skip cvxpy)")
    return out


def run_replay_profiles(
    replay: ReplaySet | Sequence[QP],
    configs: Sequence[BenchConfig],
    *,
    reg: Registry | None = None,
    repeat: int = 1,
    warmup: int = 10,
    x_tol: float = X_TOL,
    tolerance: Tolerance | None = None,
    references: Sequence[str] = REFERENCES,
    progress: Progress | None = None,
) -> BenchResult:
    """Solve the QP sequence with every configuration (any profile of :data:`ALL_SETTINGS`).

    Parameters and result as :func:`ptzcbf_bench.bench.runner.run_replay`.
    """
    reg = reg or registry()
    if repeat < 1:
        raise InvalidArgument("--repeat", repeat, "must be >= 1")
    if warmup < 0:
        raise InvalidArgument("--warmup", warmup, "must be >= 0")
    if isinstance(replay, ReplaySet):
        qps, names, prov = list(replay.qps), list(replay.names), replay.provenance
    else:
        qps, names, prov = list(replay), [f"qp{i}" for i in range(len(replay))], None
    if not qps:
        raise InvalidArgument("--replay", len(qps), "the replay set holds no QPs")
    ref = reference_solutions(qps, references=references, reg=reg)
    problems = _problem_table(qps, names, prov, ref)
    x_scales = [_x_scale(qp) for qp in qps]
    rows: list[dict[str, Any]] = []
    effective: dict[str, Any] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # qpsolvers and the solvers warn on every conversion/failure
        for cfg in configs:

            def factory(cfg: BenchConfig = cfg) -> SolverBackend:
                return make_profile_backend(cfg, reg, tolerance)

            probe = factory()
            effective[f"{cfg.tier}|{cfg.label}"] = _effective(cfg, probe)
            cold = cfg.tier in ("cold", "qpsolvers")
            for qp in qps[:warmup]:
                if cold:
                    probe.reset()
                probe.solve(qp)
            del probe
            for rep in range(repeat):
                sols, setups = _pass(factory, qps, cold, progress)
                for i, (sol, setup) in enumerate(zip(sols, setups)):
                    rows.append(_solve_row(cfg, rep, i, names[i], sol, setup, ref, x_scales[i], x_tol))
    solves = pd.DataFrame(rows, columns=SOLVES_COLUMNS)
    return BenchResult(solves, problems, ref, effective)


def _effective(cfg: BenchConfig, probe: SolverBackend) -> dict[str, Any]:
    """A configuration's effective settings, for ``meta.json``."""
    inner = probe.inner if isinstance(probe, ScaledBackend) else probe
    return {
        **asdict(cfg),
        "backend": type(inner).__name__,
        "version": probe.version,
        "solver_settings": _jsonable(inner.settings),
        **({"solve_options": _jsonable(inner.solve_options)} if hasattr(inner, "solve_options") else {}),
    }
