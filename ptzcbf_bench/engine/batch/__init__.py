"""The batch path: B closed-loop trajectories advanced together, one vectorized step at a time.

Verification means many closed-loop runs (a sweep of initial states or of a scenario
parameter). This package advances all ``B`` members of a sweep per step:

1. the method builds all ``B`` QPs at once (:meth:`Method.build_batch`, numpy);
2. :func:`solve_qp_batch` solves them *exactly* with a dual active-set method
   (Goldfarb-Idnani, :mod:`ptzcbf_bench.solvers._gi_kernel`) compiled with numba and run
   in parallel over the batch;
3. the independent check (:func:`batch_residuals`: the definitions of
   :func:`ptzcbf_bench.model.qp.residuals`, vectorized) marks every answer, so no
   unchecked answer counts;
4. the plant advances with the same zero-order hold and classic RK4 as
   :func:`ptzcbf_bench.engine.simulate.simulate`;
5. per-member metrics are kept as running reductions (the keys of
   :func:`ptzcbf_bench.engine.metrics.summarize`), and full trajectories only for the
   members listed in ``keep``, so a 10,000-member sweep needs a few MB, not GB.

The solver
----------
For ``min 1/2 z'Hz + q'z s.t. A z <= b`` with ``H = L L'`` (Cholesky), the change of
variables ``w = L' z`` gives ``min 1/2 |w|^2 + c'w s.t. G w <= b`` with ``c = L^-1 q``,
``G = A L^-T``: badly scaled costs (the ACC's ``w_u = 2/M^2`` against ``w2 = 400``)
become a well-scaled projection. From the unconstrained minimiser ``w = -c`` the
Goldfarb-Idnani iteration adds the most violated row (violation scaled as in the
independent check), moves primal and dual along the step that keeps the active rows
tight, drops a row whose multiplier reaches zero (partial step), and reports primal
infeasibility when a violated row is a non-negative combination of the active ones.
The active normals are kept orthonormalised (Gram-Schmidt twice, recomputed on a
drop), and the final point and multipliers are re-solved from the final active set.
Rows with ``b = +inf`` are inactive and get multiplier 0.

Per-member parameters
---------------------
A disturbance of the batch path is a callable ``d(t, X)`` with ``X`` of shape
``(B, n)``; per-member parameters are arrays of shape ``(B,)`` aligned with ``X``'s rows.
:func:`prepare_scenario_batch` builds one from a scenario's per-member cases by
rebinding the numeric closure variables of their disturbance functions to such
arrays (checked against the per-member function on probe points, with a per-member
loop as the fallback), so a sweep over e.g. ``C_delta`` of ``acc_seed_4_3`` is batched.

Modules: :mod:`.check` (the independent check), :mod:`.solve` (the batched solver and its
threads), :mod:`.stream` (streamed metrics, kept trajectories), :mod:`.simulate`
(:func:`simulate_batch`), :mod:`.scenario` (scenario sweeps as one batch).
"""

from __future__ import annotations

from ptzcbf_bench.engine.batch.check import BatchResiduals, batch_residuals
from ptzcbf_bench.engine.batch.scenario import BatchSetup, prepare_scenario_batch, run_scenario_batch
from ptzcbf_bench.engine.batch.simulate import BatchDisturbance, BatchResult, simulate_batch
from ptzcbf_bench.engine.batch.solve import (
    STATUS_CODES,
    BatchSolution,
    default_threads,
    solve_batch,
    solve_qp_batch,
)
from ptzcbf_bench.solvers._gi_kernel import HAVE_NUMBA as HAVE_NUMBA  # not in __all__, as before

__all__ = [
    "STATUS_CODES",
    "BatchDisturbance",
    "BatchResiduals",
    "BatchResult",
    "BatchSetup",
    "BatchSolution",
    "batch_residuals",
    "default_threads",
    "prepare_scenario_batch",
    "run_scenario_batch",
    "simulate_batch",
    "solve_batch",
    "solve_qp_batch",
]
