"""What :func:`~ptzcbf_bench.engine.batch.simulate_batch` keeps per step: the per-member metrics
as running reductions (:class:`Streams`, the keys of :func:`ptzcbf_bench.engine.metrics.summarize`)
and the full trajectories of the kept members (:class:`Kept`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ptzcbf_bench.engine.batch.solve import STATUS_NAMES, BatchSolution
from ptzcbf_bench.model.record import Trajectory, step_records
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.model.system import ControlAffineSystem
from ptzcbf_bench.solvers._gi_kernel import njit

__all__ = ["Kept", "Streams"]


@njit(cache=True, nogil=True)
def _pmax(a: float, b: float) -> float:  # pragma: no cover - compiled
    """``np.maximum`` on scalars (NaN propagates)."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@njit(cache=True, nogil=True)
def _reduce_extra(
    bi: int, U: Any, z: Any, m: int, found: bool, A_all: Any, b_all: Any, max_viol: Any, max_slack_found: Any
) -> None:  # pragma: no cover - compiled
    """Member ``bi``'s scaled input violation and, for a found solve, its slacks (metrics ``summarize`` lacks)."""
    mm = U.shape[1]
    for r in range(A_all.shape[0]):
        acc = 0.0
        for j in range(mm):
            acc += U[bi, j] * A_all[r, j]
        max_viol[bi] = _pmax(max_viol[bi], (acc - b_all[r]) / (1.0 + abs(b_all[r])))
    if found:
        for j in range(max_slack_found.shape[1]):
            max_slack_found[bi, j] = _pmax(max_slack_found[bi, j], z[bi, m + j])


@njit(cache=True, nogil=True)
def _reduce_step(
    k: int,
    kT: int,
    eps: float,
    h_g: Any,
    h_s: Any,
    U: Any,
    z: Any,
    m: int,
    found: Any,
    alive: Any,
    A_pos: Any,
    b_pos: Any,
    max_h_s: Any,
    k_max_h_s: Any,
    goal_k: Any,
    h_g_at_T: Any,
    use: Any,
    max_abs_u: Any,
    max_slack: Any,
    n_fail: Any,
    A_all: Any,
    b_all: Any,
    max_viol: Any,
    max_slack_found: Any,
) -> None:  # pragma: no cover - compiled
    """One step of the streamed metrics, with the semantics of ``metrics.summarize`` (np.max, argmax).

    Also (not in ``summarize``): the largest scaled input violation ``max_i (A_u u - b_u)_i / (1 + |b_u,i|)``
    of the applied input, and each slack's largest value over the steps whose solve was found.
    """
    B = h_g.shape[0]
    ns = max_slack.shape[1]
    npos = A_pos.shape[0]
    mm = U.shape[1]
    for bi in range(B):
        if not alive[bi]:
            continue
        hs = h_s[bi]
        if hs != hs:
            max_h_s[bi] = math.nan
        elif hs > max_h_s[bi]:
            max_h_s[bi] = hs
            k_max_h_s[bi] = k
        if goal_k[bi] < 0 and h_g[bi] <= eps:
            goal_k[bi] = k
        if k == kT:
            h_g_at_T[bi] = h_g[bi]
        if npos > 0:
            uu = -math.inf
            for r in range(npos):
                acc = 0.0
                for j in range(mm):
                    acc += U[bi, j] * A_pos[r, j]
                uu = _pmax(uu, acc / b_pos[r])
            use[bi] = _pmax(use[bi], uu)
        au = -math.inf
        for j in range(mm):
            au = _pmax(au, abs(U[bi, j]))
        max_abs_u[bi] = _pmax(max_abs_u[bi], au)
        for j in range(ns):
            max_slack[bi, j] = _pmax(max_slack[bi, j], z[bi, m + j])
        _reduce_extra(bi, U, z, m, bool(found[bi]), A_all, b_all, max_viol, max_slack_found)
        if not found[bi]:
            n_fail[bi] += 1


@dataclass
class Streams:
    """The running reductions of the per-member metrics, arrays of shape (B,) (``max_slack`` (B, ns))."""

    max_h_s: np.ndarray
    k_max_h_s: np.ndarray
    goal_k: np.ndarray
    h_g_final: np.ndarray
    """``h_g`` at the step of ``T`` (NaN until reached)."""
    use: np.ndarray
    max_abs_u: np.ndarray
    max_slack: np.ndarray
    n_fail: np.ndarray
    A_pos: np.ndarray
    """Rows of the input set ``A_u u <= b_u`` with ``b_u > 0`` (``input_use``), and their ``b_u``."""
    b_pos: np.ndarray
    A_all: np.ndarray
    """Every row of the input set and its ``b_u`` (``max_input_violation``)."""
    b_all: np.ndarray
    max_viol: np.ndarray
    max_slack_found: np.ndarray
    """Each slack's largest value over the steps whose solve was found (B, ns)."""

    @classmethod
    def new(
        cls,
        B: int,
        ns: int,
        A_pos: np.ndarray,
        b_pos: np.ndarray,
        A_all: np.ndarray | None = None,
        b_all: np.ndarray | None = None,
    ) -> Streams:
        mm = A_pos.shape[1] if A_pos.ndim == 2 else 0
        A_all = np.zeros((0, mm)) if A_all is None else np.ascontiguousarray(A_all, dtype=np.float64)
        b_all = np.zeros(0) if b_all is None else np.ascontiguousarray(b_all, dtype=np.float64)
        return cls(
            np.full(B, -np.inf),
            np.zeros(B, dtype=np.int64),
            np.full(B, -1, dtype=np.int64),
            np.full(B, np.nan),
            np.full(B, -np.inf),
            np.full(B, -np.inf),
            np.full((B, ns), -np.inf),
            np.zeros(B, dtype=np.int64),
            A_pos,
            b_pos,
            A_all,
            b_all,
            np.full(B, -np.inf),
            np.full((B, ns), -np.inf),
        )

    def update(
        self,
        k: int,
        kT: int,
        eps: float,
        h_g: Any,
        h_s: Any,
        U: Any,
        sol: BatchSolution,
        m: int,
        found: Any,
        alive: Any,
    ) -> None:
        """Step ``k`` of every alive member (``U`` the applied inputs, ``sol`` the step's solves)."""
        _reduce_step(
            k,
            kT,
            eps,
            np.ascontiguousarray(h_g, dtype=np.float64),
            np.ascontiguousarray(h_s, dtype=np.float64),
            U,
            sol.z,
            m,
            found,
            alive,
            self.A_pos,
            self.b_pos,
            self.max_h_s,
            self.k_max_h_s,
            self.goal_k,
            self.h_g_final,
            self.use,
            self.max_abs_u,
            self.max_slack,
            self.n_fail,
            self.A_all,
            self.b_all,
            self.max_viol,
            self.max_slack_found,
        )

    def table(
        self, ts: np.ndarray, kT: int, last: np.ndarray, term_msg: dict[int, str], slack_names: Sequence[str]
    ) -> dict[str, Any]:
        """The metric columns of :class:`~ptzcbf_bench.engine.batch.BatchResult` (``last``: each member's last step)."""
        B = last.shape[0]
        table: dict[str, Any] = {}
        table["h_g_at_T"] = np.where(last >= kT, self.h_g_final, np.nan) if kT >= 0 else np.full(B, np.nan)
        table["goal_entry_time_s"] = np.where(self.goal_k >= 0, ts[np.maximum(self.goal_k, 0)], np.nan)
        table["max_h_s"] = self.max_h_s
        table["t_max_h_s"] = ts[self.k_max_h_s]
        table["input_use"] = self.use if self.A_pos.shape[0] else np.full(B, np.nan)
        table["max_abs_u"] = self.max_abs_u
        for j, name in enumerate(slack_names):
            table[f"max_{name}"] = self.max_slack[:, j]
        table["max_input_violation"] = self.max_viol if self.A_all.shape[0] else np.full(B, np.nan)
        for j, name in enumerate(slack_names):
            table[f"max_{name}_found"] = self.max_slack_found[:, j]
        table["n_failures"] = self.n_fail
        table["n_fallbacks"] = self.n_fail.copy()
        table["steps"] = last
        table["terminated"] = np.array([term_msg.get(i, "") for i in range(B)], dtype=object)
        return table


@dataclass
class Kept:
    """Full trajectories of the members ``kidx``, one row per step (NaN / 0 until written)."""

    kidx: np.ndarray
    X: np.ndarray
    U: np.ndarray
    S: np.ndarray
    h_g: np.ndarray
    h_s: np.ndarray
    status: np.ndarray
    claimed: np.ndarray
    iterations: np.ndarray
    build_s: np.ndarray
    solve_s: np.ndarray

    @classmethod
    def new(cls, kidx: np.ndarray, K: int, n: int, m: int, ns: int) -> Kept:
        nk = kidx.size
        return cls(
            kidx,
            np.full((K + 1, nk, n), np.nan),
            np.full((K + 1, nk, m), np.nan),
            np.full((K + 1, nk, ns), np.nan),
            np.full((K + 1, nk), np.nan),
            np.full((K + 1, nk), np.nan),
            np.zeros((K + 1, nk), dtype=np.int8),
            np.zeros((K + 1, nk), dtype=np.int8),
            np.zeros((K + 1, nk), dtype=np.int32),
            np.zeros(K + 1),
            np.zeros(K + 1),
        )

    def record(self, k: int, X: Any, U: Any, sol: BatchSolution, m: int, h_g: Any, h_s: Any, build_s: float) -> None:
        """Row ``k``: state, applied input, slacks, ``h_g``, ``h_s``, statuses; times per member (``/ B``)."""
        kidx = self.kidx
        B = X.shape[0]
        self.X[k] = X[kidx]
        self.U[k] = U[kidx]
        self.S[k] = sol.z[kidx, m:]
        self.h_g[k] = h_g[kidx]
        self.h_s[k] = h_s[kidx]
        self.status[k] = sol.status[kidx]
        self.claimed[k] = sol.claimed[kidx]
        self.iterations[k] = sol.iterations[kidx]
        self.build_s[k] = build_s / B
        self.solve_s[k] = sol.solve_time_s / B

    def trajectories(
        self,
        ts: np.ndarray,
        last: np.ndarray,
        term_msg: dict[int, str],
        info: dict[str, Any],
        system: ControlAffineSystem,
        slack_names: Sequence[str],
    ) -> dict[int, Trajectory]:
        """The kept members' :class:`Trajectory` (rows up to each one's last step)."""
        kept: dict[int, Trajectory] = {}
        for j, i in enumerate(self.kidx.tolist()):
            rows = int(last[i]) + 1
            st = STATUS_NAMES[self.status[:rows, j]]
            fallback = st != Status.OPTIMAL.value
            recs = step_records(
                slack_names,
                self.S[:rows, j],
                self.h_g[:rows, j],
                self.h_s[:rows, j],
                st,
                STATUS_NAMES[self.claimed[:rows, j]],
                fallback,
                np.where(fallback, "hold", ""),  # the only policy of the batch path: hold the last input
                self.solve_s[:rows],
                self.build_s[:rows],
                self.iterations[:rows, j].astype(np.int64),
            )
            # The batch metrics have no n_fallback_<kind> columns, and summarize() of a kept member
            # must equal its metrics row (tests/test_batch.py::test_streamed_metrics_equal_summarize_on_kept_members):
            # the kind column stays out, as before (every batch fallback is a hold: it equals `fallback`).
            del recs["fallback_kind"]
            tmeta = {**info, "member": i}
            tmeta.pop("status_counts", None)
            if i in term_msg:
                tmeta["terminated"] = term_msg[i]
            kept[i] = Trajectory(
                ts[:rows].copy(),
                self.X[:rows, j].copy(),
                self.U[:rows, j].copy(),
                system.state_names,
                system.input_names,
                recs,
                tmeta,
            )
        return kept
