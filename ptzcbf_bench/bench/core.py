"""Solver benchmark: every solver on the identical QP sequence (replay), and in closed loop.

Methodology: ``benchmarks/README.md``. Each *configuration* is one solver x settings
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

from ptzcbf_bench.bench.aggregate import (
    failure_breakdown,
    performance_profile,
    plot_performance_profiles,
    shifted_geometric_mean,
    summarize,
)
from ptzcbf_bench.bench.backends import QpsolversBackend, make_backend
from ptzcbf_bench.bench.closed_loop import run_closed_loop
from ptzcbf_bench.bench.configs import (
    CLOSED_LOOP_COLUMNS,
    CVXPY_INNER,
    QPSOLVERS_NAMES,
    SETTINGS,
    SHIFT_US,
    SOLVES_COLUMNS,
    SUMMARY_COLUMNS,
    TIERS,
    WARM_STARTS,
    X_TOL,
    BenchConfig,
    plan_configs,
)
from ptzcbf_bench.bench.output import bench_meta as bench_meta
from ptzcbf_bench.bench.output import machine_meta, write_results
from ptzcbf_bench.bench.reference import Reference, reference_solutions
from ptzcbf_bench.bench.runner import BenchResult, pinned_threads, run_replay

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
