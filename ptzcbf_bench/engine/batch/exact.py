"""Whether a compiled loop's kernels repeat the numpy batch's own arithmetic bit for bit.

A single run's reference is ``Method.build`` on one state and :func:`rk4_step` on ``(n,)``; the
numpy batch's is ``Method.build_batch`` and :func:`rk4_step` on ``(B, n)``. They need not agree:
``np.einsum`` sums in an order that depends on the operands' shapes (``x' P x`` of one 2-vector
row by row, of a batch left to right), so e.g. ``pendulum_angle_limit``'s CLF ``h_g = x' P x``
differs in the last bit between a single run and a batch member (about one state in ten), and
the closed loop makes that an O(1) difference later on. Generated kernels that agree with the
single runs only to :data:`~ptzcbf_bench.engine.loop.RTOL` may still equal the numpy batch bit
for bit: :func:`numpy_batch_mismatch` checks that, and where they do ``engine="auto"`` runs the
batch on the compiled loop, each member then equal to that member of the numpy batch (the
results ``auto`` gave before), not to a single run.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.kernels import held_input_rhs, rk4_step

__all__ = ["numpy_batch_mismatch", "probe_states"]


def probe_states(X0: FloatArray, count: int = 8) -> FloatArray:
    """Up to ``count`` members of ``X0`` (B, n) (first, last and spread between), and two states off each."""
    B = X0.shape[0]
    idx = np.unique(np.linspace(0, B - 1, min(B, count)).round().astype(np.int64))
    X = X0[idx]
    return np.concatenate([X, X * 0.5 + 0.25, X * 1.5 - 0.5])


def _same(got: FloatArray, want: Any) -> bool:
    want = np.asarray(want, dtype=np.float64).reshape(got.shape)
    return bool(np.array_equal(got, want, equal_nan=True))


def _build_mismatch(plan: Any, method: Any, X: FloatArray, dt: float) -> str:
    """Where the plan's ``build`` differs from ``Method.build_batch`` and the batched ``h_g``, ``h_s``."""
    nz, nc = len(method.var_names), len(method.row_names)
    B = X.shape[0]
    spec = method.spec
    T = float(spec.T)
    times = [0.0, T - 0.5 * dt, T + 1.0, *[float(s) + 0.5 * dt for s in getattr(spec, "starts", [])]]
    for t in times:
        qps = method.build_batch(X, t)
        wants = (qps.q, qps.A, qps.b, spec.goal.value(X), spec.safe.value(X))
        got = [np.zeros((B, nz)), np.zeros((B, nc, nz)), np.zeros((B, nc)), np.zeros(B), np.zeros(B)]
        for i in range(B):
            bufs = [np.zeros((1, nz)), np.zeros((1, nc, nz)), np.zeros((1, nc)), np.zeros(1), np.zeros(1)]
            plan.module.build(X[i : i + 1].copy(), t, plan.mp, plan.sp, *bufs)
            for g, b in zip(got, bufs, strict=True):
                g[i] = b[0]
        for name, g, w in zip(("q", "A", "b", "h_g", "h_s"), got, wants, strict=True):
            if not _same(g, w):
                return f"{name} at t={t:g}"
    return ""


def numpy_batch_mismatch(plan: Any, method: Any, system: Any, X0: FloatArray, dt: float) -> str:
    """Where ``plan``'s kernels differ from the numpy batch's arithmetic (``""``: nowhere probed).

    At :func:`probe_states` of ``X0`` taken as one batch (one state at a time for a batch of one,
    as the numpy batch would see it), at the times :func:`~ptzcbf_bench.engine.loop.loop_plan`
    compares: ``build`` against ``Method.build_batch`` and the spec's batched ``h_g``, ``h_s``;
    ``rk4`` against :func:`rk4_step` of ``system.dynamics`` on the batch with inputs spread over
    the input box, every entry bit for bit. No disturbance (the numpy batch's ``d(t, X)`` is
    another function than the kernel's).
    """
    X = probe_states(np.asarray(X0, dtype=np.float64))
    batches = [X] if X0.shape[0] > 1 else [X[i : i + 1] for i in range(X.shape[0])]
    b_u = method.spec.inputs.b_u
    scale = float(b_u[0]) if b_u.size and np.isfinite(b_u[0]) else 1.0
    with np.errstate(all="ignore"):
        for Xb in batches:
            why = _build_mismatch(plan, method, Xb, dt)
            if why:
                return why
            B, m = Xb.shape[0], system.m
            U = np.repeat(scale * np.linspace(-1.0, 1.0, max(B, 2))[:B, None], m, axis=1)
            for t in (0.0, 0.37 * dt + 0.5):
                want = rk4_step(held_input_rhs(system, U), t, Xb, dt)
                for i in range(B):
                    got = np.zeros((1, system.n))
                    plan.module.rk4(Xb[i : i + 1].copy(), U[i : i + 1].copy(), dt, plan.sp, got, t, plan.pp, plan.dp)
                    if not _same(got[0], want[i]):
                        return f"rk4 step at t={t:g}"
    return ""
