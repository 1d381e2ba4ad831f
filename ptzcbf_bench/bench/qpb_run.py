"""The replay runner with qpbenchmark's settings profiles (``high_accuracy``, ``mid_accuracy``, ``low_accuracy``).

The same passes, timing, reference, verdicts and columns as :func:`ptzcbf_bench.bench.runner.run_replay`;
the ``settings`` column holds the profile's name.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from ptzcbf_bench.bench.configs import SETTINGS, BenchConfig, _choices, plan_configs
from ptzcbf_bench.bench.qpb_profiles import QPB_SETTINGS_ONLY, backend_settings, make_profile_backend
from ptzcbf_bench.bench.replay import ReplaySet
from ptzcbf_bench.bench.runner import BenchResult, run_replay
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.registry import Registry

__all__ = ["ALL_SETTINGS", "profile_configs", "run_replay_profiles", "split_settings"]

log = logging.getLogger(__name__)

ALL_SETTINGS = (*SETTINGS, *QPB_SETTINGS_ONLY)
"""Every settings profile ``bench`` accepts: ptzcbf-bench's and qpbenchmark's."""


def split_settings(settings: str | Sequence[str]) -> tuple[list[str], list[str]]:
    """``(ptzcbf-bench profiles, qpbenchmark-only profiles)`` of a ``--settings`` list, validated."""
    items = _choices(settings, "--settings", ALL_SETTINGS, "unknown settings profile; ")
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
    replay: ReplaySet | Sequence[QP], configs: Sequence[BenchConfig], **options: Any
) -> BenchResult:
    """:func:`ptzcbf_bench.bench.runner.run_replay` (the same keyword options) with backends built by
    :func:`~ptzcbf_bench.bench.qpb_profiles.make_profile_backend`: any profile of :data:`ALL_SETTINGS`."""
    return run_replay(replay, configs, backend=make_profile_backend, **options)
