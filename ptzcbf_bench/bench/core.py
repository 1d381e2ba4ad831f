"""Solver benchmark: every solver on the identical QP sequence (replay), and in closed loop.

Methodology: ``shared/BENCHMARKING.md``. Each *configuration* is one solver x settings
profile x warm-start variant x scaling in one *tier*; tiers are never mixed in one table
(every table below has a ``tier`` column: compare rows of one tier only).

Tiers
-----
``native``
    (a) one persistent backend instance: set up on the first QP, then update + solve.
``cold``
    (b) a fresh session per QP (``backend.reset()``): ``build_us`` is the setup.
``qpsolvers``
    (c) ``qpsolvers.solve_problem`` per QP (it builds the solver on every call); its
    solver names differ (``proxsuite`` is ``proxqp``), see :data:`QPSOLVERS_NAMES`.
``cvxpy``
    (d) the ``cvxpy`` backend (a DPP problem) with inner solvers (``inner``).

Settings are the backends' profiles: ``default`` (as shipped; cvxpy's defaults for its
inner solvers) and ``matched`` (eps_abs = 1e-6, eps_rel = 0, duality-gap checks on). Warm
start ``on``/``off`` is run where the solver has one (:data:`WARM_STARTABLE`), else ``n/a``.
Scaling (``ptzcbf_bench.bench.scaling``) wraps any backend; ``none`` is the QP as built.

One solve
---------
The backend's own claim is ``claimed``; the independent check on the ORIGINAL QP
(:func:`ptzcbf_bench.model.qp.residuals`) gives the absolute residuals ``r_p``, ``r_d``, ``r_g``
(qpbenchmark's definitions for ``A z <= b``: ``r_p = max(Az - b, 0)``, ``r_d = ||Hz + q + A'y||_inf``,
``r_g = |z'Hz + q'z + b'y|``) and their scaled forms ``*_rel``; ``found`` = claimed solved
and the scaled check passed. ``x_err = ||z - z_ref||_inf`` against an exact reference
(quadprog; daqp is solved too and must agree, ``problems.ref_diff``); ``x_err_rel`` measures
each variable's error relative to ``scale_j + |z_ref_j|`` where ``scale_j`` is its box bound
in the QP (``u_max`` for the ACC input) or 1. ``x_ok = x_err_rel <= x_tol`` (default 1e-5,
the check's own tolerance). ``success = found and x_ok``. ``status_correct``: a claim of
"solved" is correct iff ``success``; a claim of infeasibility iff the reference found the
QP infeasible; any other claim (inaccurate, max_iter, error) iff not ``success``.

Timing: ``time.perf_counter_ns`` inside the backend around exactly the update/setup
(``build_us``) and the solve (``solve_us``); ``time_us = build_us + solve_us``; ``gc``
disabled during each timed pass; the first ``warmup`` QPs are solved once by a throw-away
instance and discarded; BLAS/OpenMP threads pinned to 1 (:func:`pinned_threads`). Failures
are counted apart and never charged a time: time statistics are over successful solves.

Output files (``write_results``)
--------------------------------
``OUT/solves.parquet``, one row per solve: ``tier, config, solver, inner, settings,
warm_start, scaling, version, rep, qp, name, status, claimed, raw_status, found, x_ok,
success, status_correct, r_p, r_d, r_g, r_p_rel, r_d_rel, r_g_rel, dual_sign, x_err,
x_err_rel, iterations, setup, build_us, solve_us, time_us, scale_us`` (``scale_us``: the
scaling transform, kept out of ``time_us``).

``OUT/problems.parquet``, one row per QP: ``qp, name, scenario, case, driver, step, t, h_g,
h_s, n_vars, n_rows, n_active, b_absmax, b_decade`` (decade of the largest ``|b|`` over
active rows that are not simple bounds), ``A_absmax, ref_status, ref_diff, ref_y_absmax,
y_decade`` (decade of the reference's largest multiplier), ``ref_active`` (active rows at
the reference), ``t_minus_T``.

``OUT/summary.csv`` and ``OUT/summary.parquet``, one row per configuration
(:data:`SUMMARY_COLUMNS`):

- identity: ``tier, config, solver, inner, settings, warm_start, scaling, version``;
- counts: ``n`` (QPs), ``n_success``, ``success_rate``, ``n_fail``, ``check_pass_rate``
  (``found``), ``correct_status_rate``, ``n_claimed_optimal``, ``n_false_optimal``
  (claimed solved, not a success), ``n_false_infeasible`` (claimed infeasible, the QP is
  feasible), ``n_admitted`` (claimed inaccurate/max_iter/error);
- time over successful solves, microseconds: ``time_median_us, time_p90_us, time_p99_us,
  time_max_us``, ``time_sgm_us`` (shifted geometric mean ``exp(mean(log(t + s))) - s`` with
  shift ``s = 10 us``, :data:`SHIFT_US`: on the scale of the data, so it neither collapses
  into failure counts as qpbenchmark's 10 s shift would on us runtimes nor lets 1 us
  noise dominate), ``time_sgm_ratio`` (to the fastest configuration of the same tier),
  ``build_median_us, solve_median_us, scale_median_us``;
- accuracy over solves that returned a point: ``r_p_p50, r_p_p99, r_p_max, r_d_p50,
  r_d_p99, r_d_max, r_g_p50, r_g_p99, r_g_max`` (absolute), ``r_p_rel_max, r_d_rel_max,
  r_g_rel_max`` (scaled), ``x_err_p50, x_err_p99, x_err_max, x_err_rel_max``;
  ``iter_median``; ``repeat``.

With ``repeat > 1`` accuracy comes from the first repetition and each QP's time is its
median over repetitions.

``OUT/failures.csv``: per configuration, failures broken down by a feature of the QP
(``feature`` in ``b_decade``, ``y_decade``, ``ref_active``, ``driver``, ``near_T``; columns
``tier, config, feature, value, n, n_fail, fail_rate, claims``).

``OUT/perf_profile.png``: Dolan-More performance profiles, one panel per tier x settings
(:func:`performance_profile`: ``rho_s(tau)`` = share of QPs solved successfully within
``tau`` times the fastest successful configuration of the panel; failures never count).

``OUT/closed_loop.csv`` (one row per configuration x case) and
``OUT/closed_loop_summary.csv`` (per configuration), with ``--closed-loop``: each
configuration drives its own run; see :data:`CLOSED_LOOP_COLUMNS`.

``OUT/meta.json``: ``command``, ``created``, ``machine`` (``cpu_model`` from /proc/cpuinfo,
``cpu_count``, ``platform``, ``python``, ``thread_env``, ``threadpools``), ``versions``,
``configs`` (each configuration's effective solver settings), ``replay`` (source, sha256,
number of QPs, its own meta), ``reference`` (agreement of the two exact references),
``shift_us``, ``x_tol``, ``tolerance``, ``warmup``, ``repeat``, ``skipped``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import gc
import json
import os
import platform
import sys
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar, cast

import numpy as np
import pandas as pd

from ptzcbf_bench.bench.replay import ReplaySet, package_versions
from ptzcbf_bench.bench.scaling import ScaledBackend, Scaling, scaling_preset
from ptzcbf_bench.engine.io import atomic_write, ensure_dir, write_table
from ptzcbf_bench.engine.metrics import summarize as summarize_run
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument, PtzcbfError, UnknownNameError
from ptzcbf_bench.model.qp import QP, Tolerance
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Case
from ptzcbf_bench.model.solution import Solution, Status
from ptzcbf_bench.model.solver import RawResult, SolverBackend

__all__ = [
    "CLOSED_LOOP_COLUMNS",
    "CVXPY_INNER",
    "QPSOLVERS_NAMES",
    "SETTINGS",
    "SHIFT_US",
    "SOLVES_COLUMNS",
    "SUMMARY_COLUMNS",
    "TIERS",
    "WARM_STARTS",
    "X_TOL",
    "BenchConfig",
    "BenchResult",
    "QpsolversBackend",
    "Reference",
    "failure_breakdown",
    "machine_meta",
    "make_backend",
    "performance_profile",
    "pinned_threads",
    "plan_configs",
    "plot_performance_profiles",
    "reference_solutions",
    "run_closed_loop",
    "run_replay",
    "shifted_geometric_mean",
    "summarize",
    "write_results",
]

TIERS = ("native", "cold", "qpsolvers", "cvxpy")
SETTINGS = ("default", "matched")
WARM_STARTS = ("on", "off")
SHIFT_US = 10.0
"""Shift of the shifted geometric mean, microseconds."""
X_TOL = 1e-5
"""Default tolerance on ``x_err_rel``."""
REFERENCES = ("quadprog", "daqp")
CVXPY_INNER = ("CLARABEL", "OSQP")
QPSOLVERS_NAMES: dict[str, str] = {
    "osqp": "osqp",
    "clarabel": "clarabel",
    "proxsuite": "proxqp",
    "quadprog": "quadprog",
    "daqp": "daqp",
}
"""Registry name -> qpsolvers name."""
WARM_STARTABLE = frozenset({"osqp", "proxsuite", "daqp", "cvxpy"})
"""Backends whose ``warm_start`` changes what they do (others run once, ``n/a``)."""
CLOSED_LOOP_TIERS = ("native", "cvxpy")
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

_IDENTITY = ["tier", "config", "solver", "inner", "settings", "warm_start", "scaling"]
# fmt: off
SOLVES_COLUMNS = [
    *_IDENTITY,
    "version", "rep", "qp", "name", "status", "claimed", "raw_status", "found", "x_ok", "success",
    "status_correct", "r_p", "r_d", "r_g", "r_p_rel", "r_d_rel", "r_g_rel", "dual_sign", "x_err", "x_err_rel",
    "iterations", "setup", "build_us", "solve_us", "time_us", "scale_us",
]
SUMMARY_COLUMNS = [
    *_IDENTITY,
    "version", "n", "n_success", "success_rate", "n_fail", "check_pass_rate", "correct_status_rate",
    "n_claimed_optimal", "n_false_optimal", "n_false_infeasible", "n_admitted", "time_median_us", "time_p90_us",
    "time_p99_us", "time_max_us", "time_sgm_us", "time_sgm_ratio", "build_median_us", "solve_median_us",
    "scale_median_us",
    "r_p_p50", "r_p_p99", "r_p_max", "r_d_p50", "r_d_p99", "r_d_max", "r_g_p50", "r_g_p99", "r_g_max",
    "r_p_rel_max", "r_d_rel_max", "r_g_rel_max", "x_err_p50", "x_err_p99", "x_err_max", "x_err_rel_max",
    "iter_median", "repeat",
]
CLOSED_LOOP_COLUMNS = [
    *_IDENTITY,
    "scenario", "case", "steps", "check_pass_rate", "success_rate", "correct_status_rate", "claimed_optimal_rate",
    "claimed_infeasible_rate", "fallback_rate", "max_h_s", "ref_max_h_s", "h_g_at_T", "input_use", "max_dx_ref",
    "b_absmax", "time_median_us", "time_p99_us", "terminated",
]
# fmt: on
"""Columns of ``closed_loop.csv`` (``closed_loop_summary.csv`` has the same, without
``scenario`` and ``case``, plus ``cases``). Rates are per control step; ``max_dx_ref`` is
the largest ``|x - x_ref|`` over states and steps against the quadprog-driven run;
``input_use`` is ``max (A_u u)_i / b_u_i`` (1 = at the bound); times cover build + solve of
each step after the first five."""

Progress = Callable[[int], None]


# -- configurations ------------------------------------------------------------------
@dataclass(frozen=True)
class BenchConfig:
    """One solver configuration in one tier.

    Attributes
    ----------
    tier : str
        One of :data:`TIERS`.
    solver : str
        Registry name of the backend (``"osqp"``, ``"cvxpy"``).
    settings : str
        Profile, one of :data:`SETTINGS`.
    warm_start : str
        ``"on"``, ``"off"`` or ``"n/a"``.
    scaling : str
        A preset of :data:`ptzcbf_bench.bench.scaling.PRESETS`.
    inner : str
        cvxpy's inner solver (``"CLARABEL"``) or the qpsolvers name; ``""`` otherwise.
    """

    tier: str
    solver: str
    settings: str
    warm_start: str = "n/a"
    scaling: str = "none"
    inner: str = ""

    @property
    def label(self) -> str:
        """Unique within a tier: ``"osqp/matched/ws-on"``, ``"cvxpy:OSQP/default/ws-off/inputs"``."""
        parts = [self.solver + (f":{self.inner}" if self.inner and self.tier != "qpsolvers" else "")]
        parts.append(self.settings)
        if self.warm_start != "n/a":
            parts.append(f"ws-{self.warm_start}")
        if self.scaling != "none":
            parts.append(self.scaling)
        return "/".join(parts)


def _split(value: str | Sequence[str], name: str) -> list[str]:
    items = [s.strip() for s in value.split(",")] if isinstance(value, str) else [str(s).strip() for s in value]
    items = [s for s in items if s]
    if not items:
        raise InvalidArgument(name, value, "expected at least one name")
    return list(dict.fromkeys(items))


def plan_configs(
    solvers: str | Sequence[str],
    settings: str | Sequence[str] = SETTINGS,
    tiers: str | Sequence[str] = ("native",),
    scalings: str | Sequence[str] = ("none",),
    warm_starts: str | Sequence[str] = WARM_STARTS,
    cvxpy_inner: str | Sequence[str] = CVXPY_INNER,
    *,
    reg: Registry | None = None,
) -> list[BenchConfig]:
    """Every configuration of the given names, validated (errors name the CLI argument).

    ``cvxpy`` runs only in the ``cvxpy`` tier (once per inner solver); the ``qpsolvers``
    tier runs the solvers it knows (:data:`QPSOLVERS_NAMES`); the other tiers run every
    solver but ``cvxpy``.

    Raises
    ------
    InvalidArgument
        Naming ``--solvers``, ``--settings``, ``--tiers``, ``--scaling``, ``--warm-start``
        or ``--cvxpy-inner``.
    """
    reg = reg or registry()
    solver_list = _split(solvers, "--solvers")
    for s in solver_list:
        try:
            cls = reg.solver(s)
        except UnknownNameError as exc:
            raise InvalidArgument("--solvers", s, str(exc)) from None
        except PtzcbfError as exc:
            raise InvalidArgument("--solvers", s, str(exc)) from None
        avail = cls.availability()
        if not avail.available:
            raise InvalidArgument("--solvers", s, f"not available: {avail.reason}; pip install {cls.distribution}")
    settings_list = _split(settings, "--settings")
    for p in settings_list:
        if p not in SETTINGS:
            raise InvalidArgument("--settings", p, f"unknown settings profile; expected one of {list(SETTINGS)}")
    tier_list = _split(tiers, "--tiers")
    for t in tier_list:
        if t not in TIERS:
            raise InvalidArgument("--tiers", t, f"unknown tier; expected one of {list(TIERS)}")
    scaling_list = _split(scalings, "--scaling")
    for sc in scaling_list:
        scaling_preset(sc, "--scaling")
    warm_list = _split(warm_starts, "--warm-start")
    for w in warm_list:
        if w not in WARM_STARTS:
            raise InvalidArgument("--warm-start", w, f"expected one of {list(WARM_STARTS)}")
    inner_list = [s.upper() for s in _split(cvxpy_inner, "--cvxpy-inner")]
    if "cvxpy" in tier_list and "cvxpy" in solver_list:
        import cvxpy

        installed = list(cvxpy.installed_solvers())
        for inner in inner_list:
            if inner not in installed:
                raise InvalidArgument("--cvxpy-inner", inner, f"not an installed cvxpy solver; installed: {installed}")
    qps_available: list[str] = []
    if "qpsolvers" in tier_list:
        try:
            import qpsolvers
        except ImportError:
            raise InvalidArgument("--tiers", "qpsolvers", "qpsolvers is not installed; pip install qpsolvers") from None
        qps_available = list(qpsolvers.available_solvers)

    out: list[BenchConfig] = []
    for tier in tier_list:
        for solver in solver_list:
            if tier == "cvxpy":
                if solver != "cvxpy":
                    continue
                inners = inner_list
            elif solver == "cvxpy":
                continue
            elif tier == "qpsolvers":
                name = QPSOLVERS_NAMES.get(solver, "")
                if name not in qps_available:
                    continue
                inners = [name]
            else:
                inners = [""]
            for inner in inners:
                for prof in settings_list:
                    ws_list = warm_list if (tier in ("native", "cvxpy") and solver in WARM_STARTABLE) else ["n/a"]
                    for ws in ws_list:
                        for sc in scaling_list:
                            out.append(BenchConfig(tier, solver, prof, ws, sc, inner))
    return out


# -- qpsolvers as a backend ------------------------------------------------------------
_QPSOLVERS_MATCHED: dict[str, dict[str, Any]] = {
    "osqp": {"eps_abs": 1e-6, "eps_rel": 0.0},
    "clarabel": {"tol_gap_abs": 1e-6, "tol_gap_rel": 0.0, "tol_feas": 1e-6},
    "proxqp": {
        "eps_abs": 1e-6,
        "eps_rel": 0.0,
        "check_duality_gap": True,
        "eps_duality_gap_abs": 1e-6,
        "eps_duality_gap_rel": 0.0,
    },
    "daqp": {"primal_tol": 1e-6},
    "quadprog": {},
}
_QPSOLVERS_SPARSE = frozenset({"osqp", "clarabel"})
_QPSOLVERS_DIST = {"proxqp": "proxsuite", "highs": "highspy"}


def _qpsolvers_claim(solver: str, sol: Any) -> tuple[Status, str, int]:
    """The solver's own status from a qpsolvers Solution's ``extras`` (else from ``found``)."""
    info = sol.extras.get("info")
    try:
        if solver == "osqp" and info is not None:
            import osqp

            from ptzcbf_bench.solvers.osqp_ import _STATUS as OSQP_STATUS

            name = osqp.SolverStatus(int(info.status_val)).name
            return OSQP_STATUS.get(name, Status.ERROR), name, int(info.iter)
        if solver == "clarabel" and "status" in sol.extras:
            from ptzcbf_bench.solvers.clarabel_ import _STATUS as CLARABEL_STATUS

            raw = str(sol.extras["status"])
            return CLARABEL_STATUS.get(raw, Status.ERROR), raw, -1
        if solver == "proxqp" and info is not None:
            from ptzcbf_bench.solvers.proxsuite_ import _STATUS as PROXQP_STATUS

            raw = str(getattr(info.status, "name", info.status))
            return PROXQP_STATUS.get(raw, Status.ERROR), raw, int(info.iter)
        if solver == "quadprog" and "iterations" in sol.extras:
            iters = int(np.asarray(sol.extras["iterations"]).reshape(-1)[0])
            return (Status.OPTIMAL if sol.found else Status.ERROR), f"found={sol.found}", iters
    except (AttributeError, TypeError, ValueError):
        pass  # an unexpected extras layout: fall back on ``found``
    return (Status.OPTIMAL if sol.found else Status.ERROR), f"found={sol.found}", -1


class QpsolversBackend(SolverBackend):
    """``qpsolvers.solve_problem`` per call (tier c): it builds the solver on every call.

    Parameters
    ----------
    settings : mapping
        ``solver``: the qpsolvers name (``"proxqp"``); every other key is passed to
        ``solve_problem`` (the solver's own setting names).
    profile : {"default", "matched"}
        ``matched`` uses the same settings as the native backend's matched profile.

    Inactive rows (``b = +inf``) are dropped; ``build_us`` is building the
    ``qpsolvers.Problem`` (CSC matrices for OSQP and Clarabel, dense otherwise);
    ``solve_us`` is the ``solve_problem`` call.
    """

    name: ClassVar[str] = "qpsolvers"
    module: ClassVar[str] = "qpsolvers"
    distribution: ClassVar[str] = "qpsolvers"

    def _post_init(self) -> None:
        opts = dict(self.settings)
        solver = str(opts.pop("solver", ""))
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise InvalidArgument(
                "solver", solver, f"not a qpsolvers solver installed here; available: {qpsolvers.available_solvers}"
            )
        merged = dict(_QPSOLVERS_MATCHED.get(solver, {})) if self.profile == "matched" else {}
        merged.update(opts)
        self.solver_name = solver
        self.options = merged
        self.settings = {"solver": solver, **merged}
        import importlib.metadata

        try:
            inner_version = importlib.metadata.version(_QPSOLVERS_DIST.get(solver, solver))
        except importlib.metadata.PackageNotFoundError:
            inner_version = "?"
        self.version = f"{self.version} ({solver} {inner_version})"
        self._problem: Any = None
        self._mask: np.ndarray | None = None

    def _setup(self, qp: QP) -> None:
        import scipy.sparse as sp
        from qpsolvers import Problem

        mask = qp.active
        P: Any = qp.H
        G: Any = qp.A[mask] if mask.any() else None
        h = qp.b[mask] if mask.any() else None
        if self.solver_name in _QPSOLVERS_SPARSE:
            P = sp.csc_matrix(P)
            G = None if G is None else sp.csc_matrix(G)
        self._problem = Problem(P, qp.q, G, h)
        self._mask = mask

    def _solve(self, qp: QP) -> RawResult:
        from qpsolvers import solve_problem

        sol = solve_problem(self._problem, solver=self.solver_name, **self.options)
        claimed, raw, iters = _qpsolvers_claim(self.solver_name, sol)
        if claimed in (Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE) or sol.x is None:
            return RawResult(None, None, claimed, raw, iters)
        y: FloatArray | None = np.zeros(qp.n_rows)
        assert self._mask is not None
        if self._mask.any():
            if sol.z is None:
                y = None
            else:
                assert y is not None
                y[self._mask] = np.asarray(sol.z, dtype=np.float64)
        return RawResult(np.asarray(sol.x, dtype=np.float64), y, claimed, raw, iters)


def make_backend(cfg: BenchConfig, reg: Registry | None = None, tolerance: Tolerance | None = None) -> SolverBackend:
    """A fresh backend for ``cfg`` (wrapped in :class:`ScaledBackend` unless ``scaling="none"``)."""
    reg = reg or registry()
    ws = cfg.warm_start != "off"
    backend: SolverBackend
    if cfg.tier == "qpsolvers":
        backend = QpsolversBackend({"solver": cfg.inner}, profile=cfg.settings, tolerance=tolerance)
    elif cfg.tier == "cvxpy":
        cls = reg.solver(cfg.solver)
        backend = cls({"inner": cfg.inner}, profile=cfg.settings, warm_start=ws, tolerance=tolerance)
    else:
        cls = reg.solver(cfg.solver)
        backend = cls(profile=cfg.settings, warm_start=ws, tolerance=tolerance)
    scaling: Scaling = scaling_preset(cfg.scaling, "--scaling")
    if scaling.identity:
        return backend
    return ScaledBackend(backend, scaling)


# -- the exact reference ---------------------------------------------------------------
@dataclass
class Reference:
    """Exact reference solutions of a QP sequence.

    Attributes
    ----------
    z : list of ndarray
        Per QP the first reference's ``z`` (the second's if the first failed; NaN if both did).
    y : list of ndarray or None
    status : list of str
        ``"optimal"``, ``"infeasible"`` (both references claim it) or ``"failed"``.
    diff : ndarray, shape (N,)
        ``||z_1 - z_2||_inf / (1 + ||z_1||_inf)`` between the two references (NaN if either failed).
    solvers : tuple of str
    """

    z: list[FloatArray]
    y: list[FloatArray | None]
    status: list[str]
    diff: FloatArray
    solvers: tuple[str, ...]

    def summary(self) -> dict[str, Any]:
        """For ``meta.json``: how far the references are apart and how many failed."""
        finite = self.diff[np.isfinite(self.diff)]
        return {
            "solvers": list(self.solvers),
            "max_rel_diff": float(finite.max(initial=0.0)),
            "n_disagree_1e-9": int(np.sum(finite > 1e-9)),
            "n_failed": int(sum(s == "failed" for s in self.status)),
            "n_infeasible": int(sum(s == "infeasible" for s in self.status)),
        }


def reference_solutions(
    qps: Sequence[QP], *, references: Sequence[str] = REFERENCES, reg: Registry | None = None
) -> Reference:
    """Solve every QP with the exact references (cold, no warm start)."""
    reg = reg or registry()
    backends = [reg.solver(name)(warm_start=False) for name in references]
    zs: list[FloatArray] = []
    ys: list[FloatArray | None] = []
    status: list[str] = []
    diff = np.full(len(qps), np.nan)
    for i, qp in enumerate(qps):
        sols = []
        for b in backends:
            b.reset()
            sols.append(b.solve(qp))
        good = [s for s in sols if s.found]
        if good:
            zs.append(good[0].z)
            ys.append(good[0].y)
            status.append("optimal")
        else:
            zs.append(np.full(qp.n_vars, np.nan))
            ys.append(None)
            infeasible = all(s.claimed is Status.PRIMAL_INFEASIBLE for s in sols)
            status.append("infeasible" if infeasible else "failed")
        if len(sols) > 1 and sols[0].found and sols[1].found:
            z1, z2 = sols[0].z, sols[1].z
            diff[i] = float(np.max(np.abs(z1 - z2), initial=0.0) / (1.0 + np.max(np.abs(z1), initial=0.0)))
    return Reference(zs, ys, status, diff, tuple(references))


_BOUNDS = Scaling(var_scale="bounds", pow2=False, name="bounds")


def _x_scale(qp: QP) -> FloatArray:
    """Each variable's scale for ``x_err_rel``: its box bound in the QP (at least 1), else 1."""
    d, _e, _c = _BOUNDS.factors(qp)
    return np.maximum(d, 1.0)


def _judge(
    sol: Solution, z_ref: FloatArray, ref_status: str, x_scale: FloatArray, x_tol: float
) -> tuple[float, float, bool, bool, bool]:
    """``(x_err, x_err_rel, x_ok, success, status_correct)`` of one solve."""
    z = sol.z
    nan = float("nan")
    x_err = x_rel = nan
    if ref_status == "optimal" and z.shape == z_ref.shape and np.all(np.isfinite(z)):
        dz = np.abs(z - z_ref)
        x_err = float(dz.max(initial=0.0))
        x_rel = float((dz / (x_scale + np.abs(z_ref))).max(initial=0.0))
    x_ok = bool(x_rel <= x_tol)  # NaN compares False
    success = bool(sol.found and x_ok)
    if sol.claimed is Status.OPTIMAL:
        correct = success
    elif sol.claimed is Status.PRIMAL_INFEASIBLE:
        correct = ref_status == "infeasible"
    elif sol.claimed is Status.DUAL_INFEASIBLE:
        correct = False  # a strictly convex QP is never unbounded
    else:
        correct = not success
    return x_err, x_rel, x_ok, success, correct


# -- the replay runner -----------------------------------------------------------------
@dataclass
class BenchResult:
    """What :func:`run_replay` measured.

    Attributes
    ----------
    solves : DataFrame
        One row per solve, :data:`SOLVES_COLUMNS`.
    problems : DataFrame
        One row per QP (features and the reference).
    reference : Reference
    configs : dict
        Per configuration label (``"<tier>|<label>"``) its effective settings.
    """

    solves: pd.DataFrame
    problems: pd.DataFrame
    reference: Reference
    configs: dict[str, Any] = field(default_factory=dict)


def _decade(v: float) -> int:
    """``floor(log10(v))``; -99 for 0 and NaN."""
    return int(np.floor(np.log10(v))) if np.isfinite(v) and v > 0 else -99


def _problem_table(qps: Sequence[QP], names: Sequence[str], prov: pd.DataFrame | None, ref: Reference) -> pd.DataFrame:
    rows = []
    for i, qp in enumerate(qps):
        act = qp.active
        b_max = float(np.abs(qp.b[act]).max(initial=0.0))
        rows_only = act & (np.count_nonzero(qp.A, axis=1) > 1)  # not a simple bound
        b_rows = float(np.abs(qp.b[rows_only]).max(initial=0.0))
        y = ref.y[i]
        z = ref.z[i]
        if y is not None and np.all(np.isfinite(z)):
            slack = qp.b - qp.A @ z
            on = act & ((y > 0) | (np.abs(slack) <= 1e-9 * (1.0 + np.abs(np.where(act, qp.b, 0.0)))))
            active = ",".join(n for n, a in zip(qp.row_names, on) if a) or "-"
            y_max = float(np.abs(y).max(initial=0.0))
        else:
            active, y_max = "?", float("nan")
        rows.append(
            {
                "qp": i,
                "name": names[i],
                "n_vars": qp.n_vars,
                "n_rows": qp.n_rows,
                "n_active": int(act.sum()),
                "b_absmax": b_max,
                "b_decade": _decade(b_rows),
                "A_absmax": float(np.abs(qp.A).max(initial=0.0)),
                "ref_status": ref.status[i],
                "ref_diff": float(ref.diff[i]),
                "ref_y_absmax": y_max,
                "y_decade": _decade(y_max),
                "ref_active": active,
            }
        )
    df = pd.DataFrame(rows)
    if prov is not None and len(prov) == len(df):
        p = prov.reset_index(drop=True)
        for col in ("scenario", "case", "step", "t", "h_g", "h_s"):
            if col in p:
                df[col] = p[col].to_numpy()
        if "solver" in p:
            df["driver"] = p["solver"].to_numpy()
        if "params" in p and "t" in p:
            T = []
            for text in p["params"]:
                try:
                    T.append(float(json.loads(text).get("T", np.nan)))
                except (TypeError, ValueError, AttributeError):
                    T.append(np.nan)
            df["t_minus_T"] = p["t"].to_numpy(dtype=np.float64) - np.asarray(T, dtype=np.float64)
    return df


@contextlib.contextmanager
def pinned_threads() -> Iterator[dict[str, Any]]:
    """Pin BLAS/OpenMP threads to 1: the env variables (for libraries loaded later) and
    threadpoolctl (for those already loaded, e.g. numpy's OpenBLAS). Yields what was done."""
    for var in THREAD_ENV:
        os.environ[var] = "1"
    info: dict[str, Any] = {"thread_env": {v: os.environ[v] for v in THREAD_ENV}}
    try:
        from threadpoolctl import threadpool_info, threadpool_limits
    except ImportError:
        info["threadpools"] = "threadpoolctl not installed"
        yield info
        return
    with threadpool_limits(limits=1):
        info["threadpools"] = [
            {k: p.get(k) for k in ("user_api", "internal_api", "num_threads", "version")} for p in threadpool_info()
        ]
        yield info


def _pass(
    backend_factory: Callable[[], SolverBackend], qps: Sequence[QP], cold: bool, progress: Progress | None
) -> tuple[list[Solution], list[bool]]:
    """One timed pass (gc off); returns the solutions and whether each solve set up."""
    backend = backend_factory()
    sols: list[Solution] = []
    setups: list[bool] = []
    chunk = 256
    gc.collect()
    gc.disable()
    try:
        for i, qp in enumerate(qps):
            if cold:
                backend.reset()
            n0 = backend.n_setups
            sols.append(backend.solve(qp))
            setups.append(backend.n_setups != n0)
            if progress is not None and (i + 1) % chunk == 0:
                progress(chunk)
    finally:
        gc.enable()
    if progress is not None:
        progress(len(qps) % chunk)
    return sols, setups


def run_replay(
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
    """Solve the QP sequence with every configuration; see the module docstring.

    Parameters
    ----------
    replay : ReplaySet or sequence of QP
    configs : sequence of BenchConfig
        From :func:`plan_configs`.
    repeat : int, default 1
        Timed passes per configuration (a fresh backend each).
    warmup : int, default 10
        QPs solved first by a throw-away backend, discarded.
    x_tol : float
        Tolerance on ``x_err_rel``.
    progress : callable, optional
        Called with the number of solves just done.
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
                return make_backend(cfg, reg, tolerance)

            probe = factory()
            inner = probe.inner if isinstance(probe, ScaledBackend) else probe
            effective[f"{cfg.tier}|{cfg.label}"] = {
                **asdict(cfg),
                "backend": type(inner).__name__,
                "version": probe.version,
                "solver_settings": _jsonable(inner.settings),
                **({"solve_options": _jsonable(inner.solve_options)} if hasattr(inner, "solve_options") else {}),
            }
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


def _solve_row(
    cfg: BenchConfig,
    rep: int,
    i: int,
    name: str,
    sol: Solution,
    setup: bool,
    ref: Reference,
    x_scale: FloatArray,
    x_tol: float,
) -> dict[str, Any]:
    x_err, x_rel, x_ok, success, correct = _judge(sol, ref.z[i], ref.status[i], x_scale, x_tol)
    r = sol.residuals
    build_us = sol.build_time_s * 1e6
    solve_us = sol.solve_time_s * 1e6
    return {
        "tier": cfg.tier,
        "config": cfg.label,
        "solver": cfg.solver,
        "inner": cfg.inner,
        "settings": cfg.settings,
        "warm_start": cfg.warm_start,
        "scaling": cfg.scaling,
        "version": sol.solver_version,
        "rep": rep,
        "qp": i,
        "name": name,
        "status": sol.status.value,
        "claimed": sol.claimed.value,
        "raw_status": sol.raw_status,
        "found": sol.found,
        "x_ok": x_ok,
        "success": success,
        "status_correct": correct,
        "r_p": r.primal,
        "r_d": r.dual,
        "r_g": r.gap,
        "r_p_rel": r.primal_rel,
        "r_d_rel": r.dual_rel,
        "r_g_rel": r.gap_rel,
        "dual_sign": r.dual_sign,
        "x_err": x_err,
        "x_err_rel": x_rel,
        "iterations": sol.iterations,
        "setup": setup,
        "build_us": build_us,
        "solve_us": solve_us,
        "time_us": build_us + solve_us,
        "scale_us": float(sol.extras.get("scale_time_s", 0.0)) * 1e6,  # type: ignore[arg-type]
    }


def _identity(cfg: BenchConfig) -> dict[str, str]:
    return {k: (cfg.label if k == "config" else getattr(cfg, k)) for k in _IDENTITY}


def _jsonable(obj: Any) -> Any:
    """Settings as JSON-able values (enums and numpy scalars by their str/py value)."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, bool | int | float | str) or obj is None:
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)


# -- aggregation -----------------------------------------------------------------------
def shifted_geometric_mean(values: Sequence[float] | np.ndarray, shift: float = SHIFT_US) -> float:
    """``exp(mean(log(v + shift))) - shift`` (NaN for no values).

    Examples
    --------
    >>> round(shifted_geometric_mean([0.0, 90.0], shift=10.0), 6)  # sqrt(10 * 100) - 10
    21.622777
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0:
        return float("nan")
    if shift < 0 or np.any(v + shift <= 0):
        raise InvalidArgument("shift", shift, "values + shift must be > 0")
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


def _pct(v: pd.Series | np.ndarray, q: float) -> float:
    a = np.asarray(v, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else float("nan")


def _max(v: pd.Series | np.ndarray) -> float:
    a = np.asarray(v, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else float("nan")


_INFEASIBLE = [Status.PRIMAL_INFEASIBLE.value, Status.DUAL_INFEASIBLE.value]


def summarize(solves: pd.DataFrame, shift_us: float = SHIFT_US) -> pd.DataFrame:
    """One row per configuration (tier x config), :data:`SUMMARY_COLUMNS`."""
    out = []
    for key, g in solves.groupby(["tier", "config"], sort=False):
        first = g[g["rep"] == g["rep"].min()].set_index("qp")
        times = g.groupby("qp")[["time_us", "build_us", "solve_us", "scale_us"]].median()
        ok = first["success"].astype(bool)
        t_ok = times.loc[ok[ok].index]
        n = len(first)
        n_success = int(ok.sum())
        claimed = first["claimed"]
        returned = first[np.isfinite(first["x_err"].to_numpy(dtype=np.float64)) | np.isfinite(first["r_p"])]
        row: dict[str, Any] = {c: first[c].iloc[0] for c in _IDENTITY if c in first}
        row["version"] = first["version"].iloc[0]
        row.update(
            n=n,
            n_success=n_success,
            success_rate=n_success / n if n else float("nan"),
            n_fail=n - n_success,
            check_pass_rate=float(first["found"].astype(bool).mean()),
            correct_status_rate=float(first["status_correct"].astype(bool).mean()),
            n_claimed_optimal=int((claimed == Status.OPTIMAL.value).sum()),
            n_false_optimal=int(((claimed == Status.OPTIMAL.value) & ~ok).sum()),
            n_false_infeasible=int(
                (
                    claimed.isin([Status.PRIMAL_INFEASIBLE.value, Status.DUAL_INFEASIBLE.value])
                    & ~first["status_correct"]
                )
                .astype(bool)
                .sum()
            ),
            n_admitted=int((~claimed.isin([Status.OPTIMAL.value, *_INFEASIBLE])).sum()),
            time_median_us=_pct(t_ok["time_us"], 50),
            time_p90_us=_pct(t_ok["time_us"], 90),
            time_p99_us=_pct(t_ok["time_us"], 99),
            time_max_us=_max(t_ok["time_us"]),
            time_sgm_us=shifted_geometric_mean(t_ok["time_us"].to_numpy(), shift_us),
            build_median_us=_pct(t_ok["build_us"], 50),
            solve_median_us=_pct(t_ok["solve_us"], 50),
            scale_median_us=_pct(t_ok["scale_us"], 50),
        )
        for r in ("r_p", "r_d", "r_g"):
            row[f"{r}_p50"] = _pct(returned[r], 50)
            row[f"{r}_p99"] = _pct(returned[r], 99)
            row[f"{r}_max"] = _max(returned[r])
        for r in ("r_p_rel", "r_d_rel", "r_g_rel"):
            row[f"{r}_max"] = _max(returned[r])
        row["x_err_p50"] = _pct(first["x_err"], 50)
        row["x_err_p99"] = _pct(first["x_err"], 99)
        row["x_err_max"] = _max(first["x_err"])
        row["x_err_rel_max"] = _max(first["x_err_rel"])
        it = first["iterations"].to_numpy(dtype=np.float64)
        it = it[it >= 0]
        row["iter_median"] = float(np.median(it)) if it.size else float("nan")
        row["repeat"] = int(g["rep"].nunique())
        row["time_sgm_ratio"] = float("nan")
        del key
        out.append(row)
    summary = pd.DataFrame(out)
    if summary.empty:
        return pd.DataFrame(columns=SUMMARY_COLUMNS)
    best = summary.groupby("tier")["time_sgm_us"].transform("min")
    summary["time_sgm_ratio"] = (summary["time_sgm_us"] + shift_us) / (best + shift_us)
    return summary[SUMMARY_COLUMNS]


def failure_breakdown(solves: pd.DataFrame, problems: pd.DataFrame) -> pd.DataFrame:
    """Failures per configuration by QP feature (``b_decade``, ``y_decade``, ``ref_active``, ``driver``, ``near_T``)."""
    first = solves[solves["rep"] == solves["rep"].min()]
    feats = problems[["qp"]].copy()
    for col in ("b_decade", "y_decade", "ref_active", "driver"):
        if col in problems:
            feats[col] = problems[col].astype(str)
    if "t_minus_T" in problems:
        feats["near_T"] = np.where(np.abs(problems["t_minus_T"]) <= 0.1 + 1e-9, "|t-T|<=0.1", "other")
    df = first.merge(feats, on="qp", how="left")
    rows = []
    for (tier, config), g in df.groupby(["tier", "config"], sort=False):
        for feature in [c for c in ("b_decade", "y_decade", "ref_active", "driver", "near_T") if c in feats]:
            for value, h in g.groupby(feature, sort=True):
                fail = h[~h["success"].astype(bool)]
                claims = fail["claimed"].value_counts()
                rows.append(
                    {
                        "tier": tier,
                        "config": config,
                        "feature": feature,
                        "value": str(value),
                        "n": len(h),
                        "n_fail": len(fail),
                        "fail_rate": len(fail) / len(h),
                        "claims": ", ".join(f"{k}:{v}" for k, v in claims.items()),
                    }
                )
    return pd.DataFrame(rows, columns=["tier", "config", "feature", "value", "n", "n_fail", "fail_rate", "claims"])


def performance_profile(times: pd.DataFrame, taus: Sequence[float] | np.ndarray | None = None) -> pd.DataFrame:
    """Dolan-More performance profile.

    Parameters
    ----------
    times : DataFrame
        Rows: problems; columns: configurations; a time > 0 where the configuration
        succeeded, NaN or inf where it failed.
    taus : sequence of float, optional
        Ratios at which to evaluate (default: 1 and every finite ratio that occurs).

    Returns
    -------
    DataFrame
        Index ``tau``; per configuration ``rho(tau)`` = share of ALL problems it solved
        within ``tau`` times the fastest configuration on that problem (problems nobody
        solved count as failures for everyone).
    """
    t = times.to_numpy(dtype=np.float64, copy=True)
    t[~np.isfinite(t)] = np.inf
    if np.any(t <= 0):
        raise InvalidArgument("times", float(t.min()), "times must be > 0")
    best = t.min(axis=1, initial=np.inf)
    with np.errstate(invalid="ignore"):
        ratio = np.where(np.isfinite(best)[:, None], t / best[:, None], np.inf)
    if taus is None:
        finite = ratio[np.isfinite(ratio)]
        taus = np.unique(np.concatenate([[1.0], finite]))
    tau_arr = np.asarray(taus, dtype=np.float64)
    n = max(1, t.shape[0])
    rho = (ratio[None, :, :] <= tau_arr[:, None, None]).sum(axis=1) / n
    return pd.DataFrame(rho, index=pd.Index(tau_arr, name="tau"), columns=times.columns)


def _profile_times(g: pd.DataFrame) -> pd.DataFrame:
    first = g[g["rep"] == g["rep"].min()]
    med = g.groupby(["config", "qp"])["time_us"].median()
    ok = first.set_index(["config", "qp"])["success"].astype(bool)
    t = med.where(ok.reindex(med.index, fill_value=False), np.inf)
    return t.unstack("config")


def plot_performance_profiles(solves: pd.DataFrame, path: str | os.PathLike[str]) -> Path:
    """Write the performance profiles, one panel per tier x settings, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = list(solves.groupby(["tier", "settings"], sort=False))
    ncols = 2 if len(panels) > 1 else 1
    nrows = max(1, (len(panels) + ncols - 1) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(7.0 * ncols, 4.2 * nrows), squeeze=False)
    for ax in axes.ravel()[len(panels) :]:
        ax.set_visible(False)
    colors = plt.get_cmap("tab20").colors  # type: ignore[attr-defined]
    styles = ("-", "--", ":", "-.")
    for ax, ((tier, settings), g) in zip(axes.ravel(), panels):
        prof = performance_profile(_profile_times(g))
        for k, col in enumerate(prof.columns):
            style = {"color": colors[k % len(colors)], "linestyle": styles[(k // len(colors)) % len(styles)]}
            ax.step(prof.index, prof[col], where="post", label=str(col), linewidth=1.2, **style)
        ax.set_xscale("log")
        ax.set_ylim(0.0, 1.02)
        ax.set_xlabel("tau (time / fastest successful, per QP)")
        ax.set_ylabel("share of QPs solved")
        ax.set_title(f"tier {tier}, settings {settings}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    try:
        return atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=110))
    finally:
        plt.close(fig)


# -- closed loop -----------------------------------------------------------------------
class _Tap:
    """A backend proxy that keeps every Solution (the controller sees the backend itself)."""

    def __init__(self, backend: SolverBackend) -> None:
        self.backend = backend
        self.solutions: list[Solution] = []

    def solve(self, qp: QP) -> Solution:
        sol = self.backend.solve(qp)
        self.solutions.append(sol)
        return sol

    def __getattr__(self, name: str) -> Any:
        return getattr(self.backend, name)


def run_closed_loop(
    cases: Sequence[Case],
    configs: Sequence[BenchConfig],
    *,
    method: str = "pt_zcbf",
    reg: Registry | None = None,
    x_tol: float = X_TOL,
    tolerance: Tolerance | None = None,
    reference: str = REFERENCES[0],
    skip_steps: int = 5,
    progress: Progress | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Each configuration of the ``native`` and ``cvxpy`` tiers drives its own run of every case.

    Every QP the configuration saw is also solved by the exact ``reference``, so per-step
    ``success`` and ``status_correct`` mean what they mean in the replay. Returns
    ``(per case, per configuration)`` tables, :data:`CLOSED_LOOP_COLUMNS`.
    """
    reg = reg or registry()
    ref_cls = reg.solver(reference)
    configs = [c for c in configs if c.tier in CLOSED_LOOP_TIERS]
    refs = {}
    for case in cases:
        refs[case.label, case.scenario] = run_case(case, method, reference, reg=reg)
    rows: list[dict[str, Any]] = []
    pooled: dict[tuple[str, str], dict[str, list[Any]]] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for cfg in configs:
            pool = pooled.setdefault(
                (cfg.tier, cfg.label), {k: [] for k in ("found", "ok", "correct", "claim", "fb", "t")}
            )
            for case in cases:
                ctrl = make_controller(case, method, reference, record_qps=True, reg=reg)
                tap = _Tap(make_backend(cfg, reg, tolerance))
                ctrl.solver = cast(SolverBackend, tap)
                gc.collect()
                gc.disable()
                try:
                    traj = run_case(case, method, cfg.solver, controller=ctrl)
                finally:
                    gc.enable()
                ref_b = ref_cls(warm_start=False)
                found, ok, correct, claim = [], [], [], []
                for qp, sol in zip(traj.qps, tap.solutions):
                    ref_b.reset()
                    r = ref_b.solve(qp)
                    status = (
                        "optimal" if r.found else ("infeasible" if r.claimed is Status.PRIMAL_INFEASIBLE else "failed")
                    )
                    _e, _r, _x, success, corr = _judge(sol, r.z, status, _x_scale(qp), x_tol)
                    found.append(sol.found)
                    ok.append(success)
                    correct.append(corr)
                    claim.append(sol.claimed.value)
                steps_t = np.array([s.build_time_s + s.solve_time_s for s in tap.solutions[skip_steps:]]) * 1e6
                ref_traj = refs[case.label, case.scenario]
                n = min(len(traj), len(ref_traj))
                s = summarize_run(traj, case.spec)
                b_max = max((float(np.abs(qp.b[qp.active]).max(initial=0.0)) for qp in traj.qps), default=float("nan"))
                fb = np.asarray(traj.records.get("fallback", np.zeros(len(traj), dtype=bool)), dtype=bool)
                claim_arr = np.array(claim)
                rows.append(
                    {
                        **{
                            k: getattr(cfg, k) for k in ("tier", "solver", "inner", "settings", "warm_start", "scaling")
                        },
                        "config": cfg.label,
                        "scenario": case.scenario,
                        "case": case.label,
                        "steps": len(found),
                        "check_pass_rate": float(np.mean(found)),
                        "success_rate": float(np.mean(ok)),
                        "correct_status_rate": float(np.mean(correct)),
                        "claimed_optimal_rate": float(np.mean(claim_arr == Status.OPTIMAL.value)),
                        "claimed_infeasible_rate": float(np.mean(claim_arr == Status.PRIMAL_INFEASIBLE.value)),
                        "fallback_rate": float(np.mean(fb)),
                        "max_h_s": s["max_h_s"],
                        "ref_max_h_s": float(np.max(ref_traj.records["h_s"])),
                        "h_g_at_T": s["h_g_at_T"],
                        "input_use": s["input_use"],
                        "max_dx_ref": float(np.max(np.abs(traj.x[:n] - ref_traj.x[:n]))),
                        "b_absmax": b_max,
                        "time_median_us": _pct(steps_t, 50),
                        "time_p99_us": _pct(steps_t, 99),
                        "terminated": s["terminated"],
                    }
                )
                pool["found"] += found
                pool["ok"] += ok
                pool["correct"] += correct
                pool["claim"] += claim
                pool["fb"] += list(fb)
                pool["t"] += list(steps_t)
                if progress is not None:
                    progress(len(found))
    per_case = pd.DataFrame(rows, columns=CLOSED_LOOP_COLUMNS)
    summary_rows = []
    for (tier, label), g in per_case.groupby(["tier", "config"], sort=False):
        pool = pooled[(str(tier), str(label))]
        claim_arr = np.array(pool["claim"])
        t = np.array(pool["t"], dtype=np.float64)
        summary_rows.append(
            {
                **{k: g[k].iloc[0] for k in _IDENTITY},
                "cases": len(g),
                "steps": int(g["steps"].sum()),
                "check_pass_rate": float(np.mean(pool["found"])),
                "success_rate": float(np.mean(pool["ok"])),
                "correct_status_rate": float(np.mean(pool["correct"])),
                "claimed_optimal_rate": float(np.mean(claim_arr == Status.OPTIMAL.value)),
                "claimed_infeasible_rate": float(np.mean(claim_arr == Status.PRIMAL_INFEASIBLE.value)),
                "fallback_rate": float(np.mean(pool["fb"])),
                "max_h_s": float(g["max_h_s"].max()),
                "ref_max_h_s": float(g["ref_max_h_s"].max()),
                "h_g_at_T": float(g["h_g_at_T"].max()),
                "input_use": float(g["input_use"].max()),
                "max_dx_ref": float(g["max_dx_ref"].max()),
                "b_absmax": float(g["b_absmax"].max()),
                "time_median_us": _pct(t, 50),
                "time_p99_us": _pct(t, 99),
                "terminated": "; ".join(x for x in g["terminated"] if x),
            }
        )
    cols = [c for c in CLOSED_LOOP_COLUMNS if c not in ("scenario", "case")]
    cols.insert(len(_IDENTITY), "cases")
    return per_case, pd.DataFrame(summary_rows, columns=cols)


# -- metadata and output ---------------------------------------------------------------
def machine_meta() -> dict[str, Any]:
    """CPU model (/proc/cpuinfo), core count, platform, Python, thread settings."""
    cpu = ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu_model": cpu or platform.processor() or "unknown",
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "thread_env": {v: os.environ.get(v, "") for v in THREAD_ENV},
    }


def bench_meta(
    result: BenchResult | None,
    *,
    command: str,
    replay_info: Mapping[str, Any],
    threads: Mapping[str, Any],
    x_tol: float,
    tolerance: Tolerance,
    warmup: int,
    repeat: int,
    skipped: Sequence[str] = (),
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The content of ``meta.json`` (see the module docstring)."""
    machine = machine_meta()
    machine.update(threads)
    meta: dict[str, Any] = {
        "command": command,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine,
        "versions": package_versions(),
        "configs": result.configs if result is not None else {},
        "replay": dict(replay_info),
        "reference": result.reference.summary() if result is not None else {},
        "shift_us": SHIFT_US,
        "x_tol": x_tol,
        "tolerance": asdict(tolerance),
        "warmup": warmup,
        "repeat": repeat,
        "skipped": list(skipped),
        "timing_note": "perf_counter_ns, gc off, warm-up discarded, threads pinned to 1; "
        "a shared 2-core machine is noisy: compare ratios within one run",
    }
    meta.update(extra or {})
    return _jsonable(meta)


def write_results(
    out: str | os.PathLike[str],
    result: BenchResult | None,
    summary: pd.DataFrame | None,
    meta: Mapping[str, Any],
    *,
    closed_loop: tuple[pd.DataFrame, pd.DataFrame] | None = None,
) -> list[Path]:
    """Write every output file into ``out`` (each one atomically); returns the paths."""
    root = ensure_dir(out)
    written = []
    if result is not None and summary is not None:
        written.append(write_table(result.solves, root / "solves.parquet"))
        written.append(write_table(result.problems, root / "problems.parquet"))
        written.append(write_table(summary, root / "summary.csv"))
        written.append(write_table(summary, root / "summary.parquet"))
        written.append(write_table(failure_breakdown(result.solves, result.problems), root / "failures.csv"))
        written.append(plot_performance_profiles(result.solves, root / "perf_profile.png"))
    if closed_loop is not None:
        written.append(write_table(closed_loop[0], root / "closed_loop.csv"))
        written.append(write_table(closed_loop[0], root / "closed_loop.parquet"))
        written.append(write_table(closed_loop[1], root / "closed_loop_summary.csv"))
    text = json.dumps(meta, indent=2, sort_keys=False)
    written.append(atomic_write(root / "meta.json", lambda p: p.write_text(text + "\n", encoding="utf-8")))
    return written
