"""qpbenchmark's settings profiles and tolerances, for ptzcbf-bench's backends.

qpbenchmark 2.7 (``qpbenchmark/test_set.py``: ``TestSet.define_tolerances`` and
``define_solver_settings``; ``solver_settings.py``: ``SolverSettings.set_eps_abs``,
``set_eps_rel``, ``set_time_limit``) defines four profiles:

=================  ==========================================  ===============================
profile            solver settings                             validation tolerance (primal,
                                                               dual, gap; runtime limit)
=================  ==========================================  ===============================
``default``        as shipped (+ time limits)                  1, 1, 1; 10 s
``high_accuracy``  eps_abs 1e-9, eps_rel 0, gap checks on      1e-9; 10 s
``mid_accuracy``   eps_abs 1e-6, eps_rel 0, gap checks on      1e-6; 10 s
``low_accuracy``   eps_abs 1e-3, eps_rel 0, gap checks on      1e-3; 10 s
=================  ==========================================  ===============================

Each solver's spelling of these settings: :func:`qpsolvers_settings`. ptzcbf-bench's ``--settings default``
stays "as shipped" *without* qpbenchmark's 10 s OSQP time limit (it never binds on QPs that solve in
milliseconds).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from ptzcbf_bench.bench.backends import QpsolversBackend, make_backend
from ptzcbf_bench.bench.configs import _IDENTITY, QPSOLVERS_NAMES, BenchConfig
from ptzcbf_bench.bench.scaling import ScaledBackend, scaling_preset
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import Tolerance
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.solver import SolverBackend

__all__ = [
    "QPB_PROFILES",
    "QPB_SETTINGS_ONLY",
    "QPB_SHIFT",
    "QPB_SUMMARY_COLUMNS",
    "QPB_TIME_LIMIT",
    "QPB_TOLERANCES",
    "TOLERANCE_OF",
    "QpbTolerance",
    "backend_settings",
    "make_profile_backend",
    "qpb_meta",
    "qpsolvers_settings",
]

QPB_PROFILES = ("default", "high_accuracy", "mid_accuracy", "low_accuracy")
"""qpbenchmark's settings profiles."""
QPB_SETTINGS_ONLY = ("high_accuracy", "mid_accuracy", "low_accuracy")
"""The profiles that are not also ptzcbf-bench's own (``default`` is both)."""
QPB_SHIFT = 10.0
"""qpbenchmark's shift of the shifted geometric mean (``report.py``: ``shift=10.0``), in the metric's unit."""
QPB_TIME_LIMIT = 10.0
"""qpbenchmark's runtime limit, seconds (``define_tolerances(runtime=10.0)``), charged to a failure."""

_EPS_ABS = {"high_accuracy": 1e-9, "mid_accuracy": 1e-6, "low_accuracy": 1e-3}


@dataclass(frozen=True)
class QpbTolerance:
    """qpbenchmark's ``Tolerance``: a solve succeeds when found and each residual is ``<`` its tolerance."""

    primal: float
    dual: float
    gap: float
    runtime: float


QPB_TOLERANCES: dict[str, QpbTolerance] = {
    "default": QpbTolerance(1.0, 1.0, 1.0, QPB_TIME_LIMIT),
    "high_accuracy": QpbTolerance(1e-9, 1e-9, 1e-9, QPB_TIME_LIMIT),
    "low_accuracy": QpbTolerance(1e-3, 1e-3, 1e-3, QPB_TIME_LIMIT),
    "mid_accuracy": QpbTolerance(1e-6, 1e-6, 1e-6, QPB_TIME_LIMIT),
}
"""qpbenchmark's ``TestSet.define_tolerances`` (qpbenchmark 2.7)."""

TOLERANCE_OF: dict[str, str] = {**{p: p for p in QPB_PROFILES}, "matched": "mid_accuracy"}
"""Settings profile -> the qpbenchmark tolerance profile its solves are judged by."""

# fmt: off
QPB_SUMMARY_COLUMNS = [
    *_IDENTITY, "qpb_profile", "n", "n_found", "n_found_invalid", "success_rate", "correct_status_rate",
    "runtime_sgm_s", "runtime_ratio", "primal_sgm", "primal_ratio", "dual_sgm", "dual_ratio", "gap_sgm", "gap_ratio",
    "tol_primal", "tol_dual", "tol_gap", "time_limit_s",
]
# fmt: on
"""Columns of ``qpbenchmark.csv`` (``aggregate.summarize_qpbenchmark``): qpbenchmark's metrics per configuration."""


def qpsolvers_settings(profile: str) -> dict[str, dict[str, Any]]:
    """qpbenchmark's solver settings of ``profile`` for the qpsolvers solvers ptzcbf-bench also runs.

    Keys are qpsolvers names (``"proxqp"``); values are the keyword arguments qpbenchmark passes
    to ``qpsolvers.solve_problem`` (``TestSet.define_solver_settings``, qpbenchmark 2.7).
    """
    if profile not in QPB_PROFILES:
        raise InvalidArgument("--settings", profile, f"not a qpbenchmark profile; expected one of {list(QPB_PROFILES)}")
    out: dict[str, dict[str, Any]] = {s: {} for s in ("clarabel", "daqp", "osqp", "proxqp", "quadprog")}
    eps = _EPS_ABS.get(profile)
    if eps is not None:  # set_eps_abs(eps), set_eps_rel(0.0), check_duality_gap
        out["clarabel"].update(tol_feas=eps, tol_gap_abs=eps, tol_gap_rel=0.0)
        out["daqp"].update(dual_tol=eps, primal_tol=eps)
        out["osqp"].update(eps_abs=eps, eps_rel=0.0)
        out["proxqp"].update(eps_abs=eps, eps_duality_gap_abs=eps, eps_duality_gap_rel=0.0, eps_rel=0.0)
        out["proxqp"]["check_duality_gap"] = True
    out["osqp"]["time_limit"] = QPB_TIME_LIMIT  # set_time_limit(runtime), every profile
    return out


def backend_settings(solver: str, profile: str) -> dict[str, Any]:
    """The settings of backend ``solver`` (a registry name) under qpbenchmark's ``profile``.

    Raises
    ------
    InvalidArgument
        Naming ``--solvers`` for a solver qpbenchmark defines no settings for (``cvxpy``, plugins).
    """
    table = qpsolvers_settings(profile)
    if solver == "gi":
        return {}  # exact, no tolerance to set (not a qpbenchmark solver)
    name = QPSOLVERS_NAMES.get(solver)
    if name is None or name not in table:
        known = sorted({*QPSOLVERS_NAMES, "gi"})
        raise InvalidArgument(
            "--solvers", solver, f"qpbenchmark's profiles define settings for {known} only (profile {profile!r})"
        )
    return dict(table[name])


def make_profile_backend(
    cfg: BenchConfig, reg: Registry | None = None, tolerance: Tolerance | None = None
) -> SolverBackend:
    """A fresh backend for ``cfg``; qpbenchmark's profiles (:data:`QPB_SETTINGS_ONLY`) set its settings.

    ``default`` and ``matched`` are ptzcbf-bench's own (:func:`ptzcbf_bench.bench.backends.make_backend`).
    """
    if cfg.settings not in QPB_SETTINGS_ONLY:
        return make_backend(cfg, reg, tolerance)
    backend: SolverBackend
    if cfg.tier == "cvxpy":
        raise InvalidArgument("--settings", cfg.settings, "qpbenchmark's profiles are not defined for the cvxpy tier")
    if cfg.tier == "qpsolvers":
        extra = qpsolvers_settings(cfg.settings).get(cfg.inner, {})
        backend = QpsolversBackend({"solver": cfg.inner, **extra}, profile="default", tolerance=tolerance)
    else:
        cls = (reg or registry()).solver(cfg.solver)
        settings = backend_settings(cfg.solver, cfg.settings)
        backend = cls(settings, profile="default", warm_start=cfg.warm_start != "off", tolerance=tolerance)
    backend.profile = cfg.settings
    scaling = scaling_preset(cfg.scaling, "--scaling")
    return backend if scaling.identity else ScaledBackend(backend, scaling)


def qpb_meta() -> dict[str, Any]:
    """How ``qpbenchmark.csv`` judges the solves (for ``meta.json``): tolerances, profiles, shift, settings."""
    return {
        "tolerances": {k: asdict(v) for k, v in QPB_TOLERANCES.items()},
        "tolerance_of_settings": dict(TOLERANCE_OF),
        "shift": QPB_SHIFT,
        "time_limit_s": QPB_TIME_LIMIT,
        "solver_settings": {p: qpsolvers_settings(p) for p in QPB_PROFILES},
    }
