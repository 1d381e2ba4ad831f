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

__all__ = ["Kept", "Streams", "stream_step"]


_NSTAT = len(STATUS_NAMES)


@njit(cache=True, nogil=True, inline="always")
def stream_step(
    k: int,
    stat: int,
    z: Any,
    hg: float,
    hs: float,
    u: Any,
    lim: Any,
    A_pos: Any,
    b_pos: Any,
    A_all: Any,
    b_all: Any,
    mf: Any,
    mi: Any,
) -> None:
    """One member's streamed metrics at step ``k``, with the semantics of ``metrics.summarize`` (``np.max``,
    ``np.argmax``: the first NaN wins): the compiled loop's lean run and the numpy batch both call it.

    ``stat``: the step's status code (``STATUS_CODES`` index); ``z`` (nz,): the answer; ``u`` (m,): the
    applied input; ``lim`` = ``[kT, goal eps]``, ``A_pos``, ``b_pos`` (the input rows with ``b_u > 0``),
    ``A_all``, ``b_all`` (every row of ``U``); ``mf`` (5 + 2 ns,) = [max h_s, h_g
    at kT, input use, max |u|, max input violation, max slack (ns), max slack of found solves (ns)] and
    ``mi`` (5 + 5,) = [k of max h_s, goal entry k, failures, status counts (5), last status, last claimed],
    initialised by :meth:`Streams.new`. The input violation ``max_i (A_u u - b_u)_i / (1 + |b_u,i|)`` and
    the found-solve slacks are not in ``summarize``.
    """  # pragma: no cover - compiled
    m = u.shape[0]
    ns = z.shape[0] - m
    if hs != hs:
        if mf[0] == mf[0]:
            mi[0] = k
        mf[0] = math.nan
    elif hs > mf[0]:
        mf[0] = hs
        mi[0] = k
    if mi[1] < 0 and hg <= lim[1]:
        mi[1] = k
    if k == int(lim[0]):
        mf[1] = hg
    if A_pos.shape[0] > 0:
        uu = -math.inf
        for r in range(A_pos.shape[0]):
            acc = 0.0
            for j in range(m):
                acc += u[j] * A_pos[r, j]
            uu = _pmax(uu, acc / b_pos[r])
        mf[2] = _pmax(mf[2], uu)
    au = -math.inf
    for j in range(m):
        au = _pmax(au, abs(u[j]))
    mf[3] = _pmax(mf[3], au)
    for r in range(A_all.shape[0]):
        acc = 0.0
        for j in range(m):
            acc += u[j] * A_all[r, j]
        mf[4] = _pmax(mf[4], (acc - b_all[r]) / (1.0 + abs(b_all[r])))
    for j in range(ns):
        mf[5 + j] = _pmax(mf[5 + j], z[m + j])
        if stat == 0:
            mf[5 + ns + j] = _pmax(mf[5 + ns + j], z[m + j])
    if stat != 0:
        mi[2] += 1
    mi[3 + stat] += 1


@njit(cache=True, nogil=True, inline="always")
def _pmax(a: float, b: float) -> float:  # pragma: no cover - compiled
    """``np.maximum`` on scalars (NaN propagates)."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@njit(cache=True, nogil=True)
def _update(
    k: int, hg: Any, hs: Any, U: Any, z: Any, status: Any, alive: Any, red: Any, MF: Any, MI: Any
) -> None:  # pragma: no cover - compiled
    """:func:`stream_step` for every alive member."""
    lim, A_pos, b_pos, A_all, b_all = red
    for bi in range(hg.shape[0]):
        if alive[bi]:
            stream_step(k, status[bi], z[bi], hg[bi], hs[bi], U[bi], lim, A_pos, b_pos, A_all, b_all, MF[bi], MI[bi])


@dataclass
class Streams:
    """The running reductions of the per-member metrics: ``MF`` (B, 5 + 2 ns) and ``MI`` (B, 10), the rows
    :func:`stream_step` updates, and ``red``, what it reads (see there)."""

    MF: np.ndarray
    MI: np.ndarray
    red: tuple[np.ndarray, ...]

    @classmethod
    def new(cls, B: int, ns: int, kT: int, eps: float, A_pos: Any, b_pos: Any, A_all: Any, b_all: Any) -> Streams:
        """Fresh accumulators for ``B`` members with ``ns`` slacks (the input set's rows with ``b_u > 0``
        and their bounds ``A_pos``, ``b_pos``; every row ``A_all``, ``b_all``)."""
        MF = np.full((B, 5 + 2 * ns), -np.inf)
        MF[:, 1] = np.nan
        MI = np.zeros((B, 5 + _NSTAT), dtype=np.int64)
        MI[:, 1] = -1
        f = np.float64
        red = (np.array([float(kT), float(eps)]), *(np.ascontiguousarray(a, f) for a in (A_pos, b_pos, A_all, b_all)))
        return cls(MF, MI, red)

    def update(self, k: int, h_g: Any, h_s: Any, U: Any, sol: BatchSolution, alive: Any) -> None:
        """Step ``k`` of every alive member (``U`` the applied inputs, ``sol`` the step's solves)."""
        f = np.float64
        hg, hs = np.ascontiguousarray(h_g, f), np.ascontiguousarray(h_s, f)
        _update(k, hg, hs, U, sol.z, sol.status, alive, self.red, self.MF, self.MI)

    def table(
        self, ts: np.ndarray, kT: int, last: np.ndarray, term_msg: dict[int, str], slack_names: Sequence[str]
    ) -> dict[str, Any]:
        """The metric columns of :class:`~ptzcbf_bench.engine.batch.BatchResult` (``last``: each member's last step)."""
        MF, MI, B, ns = self.MF, self.MI, last.shape[0], len(slack_names)
        table: dict[str, Any] = {}
        table["h_g_at_T"] = np.where(last >= kT, MF[:, 1], np.nan) if kT >= 0 else np.full(B, np.nan)
        table["goal_entry_time_s"] = np.where(MI[:, 1] >= 0, ts[np.maximum(MI[:, 1], 0)], np.nan)
        table["max_h_s"] = MF[:, 0]
        table["t_max_h_s"] = ts[MI[:, 0]]
        table["input_use"] = MF[:, 2] if self.red[1].shape[0] else np.full(B, np.nan)
        table["max_abs_u"] = MF[:, 3]
        for j, name in enumerate(slack_names):
            table[f"max_{name}"] = MF[:, 5 + j]
        table["max_input_violation"] = MF[:, 4] if self.red[3].shape[0] else np.full(B, np.nan)
        for j, name in enumerate(slack_names):
            table[f"max_{name}_found"] = MF[:, 5 + ns + j]
        table["n_failures"] = MI[:, 2]
        table["n_fallbacks"] = MI[:, 2].copy()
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
