"""DAQP backend (dual active set, dense): exact, persistent ``daqp.Model`` update + solve.

Only DAQP's public Python API is used (``daqp.Model``: ``setup``, ``update``, ``solve``), so any
installed DAQP the project allows works; a closed loop with ``daqp`` runs on the generic loop.

``A z <= b`` is given as ``-DAQP_INF <= A z <= b`` with ``+inf`` replaced by DAQP's own
infinity ``DAQP_INF = 1e30`` (``include/constants.h``; a bound at or beyond it is never
activated), so an inactive row keeps its place and the structure never changes.
DAQP's ``lam`` is positive at an active upper bound and negative at an active lower
bound; with no finite lower bounds it is ``y >= 0`` as is (passed on unclipped, so a
wrong sign would show in the check). ``H`` must be positive definite (the QP class
checks it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.solvers.base import RawResult, SolverBackend

__all__ = ["DAQPBackend", "flag_error"]

DAQP_INF = 1e30
"""DAQP's infinity (``DAQP_INF`` in its ``constants.h``)."""

# DAQP exit flags (constants.h, DAQP_EXIT_*; 0.11 has -7 and -8 as well).
_EXITFLAG: dict[int, tuple[Status, str]] = {
    1: (Status.OPTIMAL, "optimal"),
    2: (Status.INACCURATE, "soft optimal"),  # only with soft rows; the check decides
    -1: (Status.PRIMAL_INFEASIBLE, "infeasible"),
    -2: (Status.NUMERICAL_ERROR, "cycling"),
    -3: (Status.DUAL_INFEASIBLE, "unbounded"),
    -4: (Status.MAX_ITER, "iteration limit"),
    -5: (Status.ERROR, "nonconvex"),
    -6: (Status.PRIMAL_INFEASIBLE, "initial active set overdetermined"),
    -7: (Status.TIME_LIMIT, "time limit"),
    -8: (Status.ERROR, "unsupported"),
}

_F64 = np.dtype(np.float64)
_PRIMAL_INF, _DUAL_INF = Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE
_RAW = {flag: f"{flag} ({text})" for flag, (_s, text) in _EXITFLAG.items()}  # raw_status strings, made once


def daqp_setting_names() -> frozenset[str]:
    """Keys of the installed ``daqp.Model().settings`` (DAQP ignores unknown keys silently)."""
    import daqp

    return frozenset(daqp.Model().settings)


class DAQPBackend(SolverBackend):
    """DAQP through ``daqp.Model``: ``setup`` once per structure, then ``update`` + ``solve``.

    Parameters
    ----------
    settings : mapping, optional
        DAQP settings by name (``primal_tol``, ``iter_limit``, ``eps_prox`` ...);
        unknown names raise :class:`~ptzcbf_bench.model.errors.InvalidArgument` (DAQP itself
        would ignore them).
    profile, warm_start, tolerance
        See :class:`~ptzcbf_bench.solvers.base.SolverBackend`. ``warm_start=True`` keeps
        the previous working set between solves (DAQP's behaviour on ``update``);
        ``False`` resets it with ``sense = 0`` on every update.
    """

    name: ClassVar[str] = "daqp"
    module: ClassVar[str] = "daqp"
    distribution: ClassVar[str] = "daqp"
    exact: ClassVar[bool] = True
    profiles: ClassVar[Mapping[str, Mapping[str, Any]]] = {
        "default": {},
        # Shipped primal_tol is already 1e-6 (absolute) and an active-set solver has no
        # duality gap to test: matched equals default, spelled out for the record.
        "matched": {"primal_tol": 1e-6},
    }

    @classmethod
    def setting_names(cls) -> frozenset[str]:
        return daqp_setting_names()

    def _post_init(self) -> None:
        self._model: Any = None
        self._H_bytes = b""
        self._inf_rows: tuple[int, ...] = ()

    def reset(self) -> None:
        """Forget the session and drop its ``daqp.Model`` (a reset backend pickles)."""
        super().reset()
        self._model = None

    def _setup(self, qp: QP) -> None:
        import daqp

        model = daqp.Model()
        if self.settings:
            model.settings = dict(self.settings)
        m = qp.n_rows
        flag, _t = model.setup(
            np.ascontiguousarray(qp.H, dtype=np.float64),
            np.ascontiguousarray(qp.q, dtype=np.float64),
            np.ascontiguousarray(qp.A, dtype=np.float64),
            np.minimum(qp.b, DAQP_INF),
            np.full(m, -DAQP_INF),
            np.zeros(m, dtype=np.int32),
        )
        if flag < 0:
            raise RuntimeError(flag_error("setup", flag))
        self._model = model
        self._H_bytes = qp.H.tobytes()
        self._inf_rows = _inf_rows(qp.b)

    def _update(self, qp: QP) -> None:
        b = qp.b
        # +inf (a switched-off row) becomes DAQP_INF; a list scan is cheaper than np.isinf at m = 4
        self._inf_rows = inf_rows = _inf_rows(b)
        bup = _bupper(_contiguous(b), inf_rows)
        # An H update makes DAQP refactorise; methods keep H constant, so skip it when
        # the bytes are unchanged (a 72-byte compare, cheaper than the refactorisation).
        h_bytes = qp.H.tobytes()
        if h_bytes == self._H_bytes and self.warm_start:  # the per-step case
            flag = self._model.update(f=_contiguous(qp.q), A=_contiguous(qp.A), bupper=bup)
        else:
            kwargs: dict[str, Any] = {"f": _contiguous(qp.q), "A": _contiguous(qp.A), "bupper": bup}
            if h_bytes != self._H_bytes:
                kwargs["H"] = _contiguous(qp.H)
                self._H_bytes = h_bytes
            if not self.warm_start:
                kwargs["sense"] = np.zeros(qp.n_rows, dtype=np.int32)
            flag = self._model.update(**kwargs)
        if flag < 0:
            raise RuntimeError(flag_error("update", flag))

    def _solve(self, qp: QP) -> RawResult:
        x, _fval, exitflag, info = self._model.solve()
        return self._result(qp, int(exitflag), int(info.get("iterations", -1)), _owned(x), _owned(info["lam"]))

    def _result(self, qp: QP, flag: int, iters: int, z: np.ndarray, y: np.ndarray) -> RawResult:
        """The :class:`RawResult` of a solve's exit flag and answer (``z``, ``y``: owned copies)."""
        raw = _RAW.get(flag)
        if raw is None:
            claimed, raw = Status.ERROR, f"{flag} (unknown exitflag)"
        else:
            claimed = _EXITFLAG[flag][0]
        if claimed is _PRIMAL_INF or claimed is _DUAL_INF:
            return RawResult(None, None, claimed, raw, iters)
        if z.shape != (qp.n_vars,):
            return RawResult(None, None, claimed, raw, iters)
        for i in self._inf_rows:  # an inactive row (+inf) has no multiplier
            y[i] = 0.0
        return RawResult(z, y, claimed, raw, iters)


def flag_error(stage: str, flag: int) -> str:
    """The error text of a failed DAQP ``stage`` (``"setup"`` or ``"update"``) with exit flag ``flag``."""
    text = _EXITFLAG.get(int(flag), (Status.ERROR, "unknown"))[1]
    return f"daqp {stage} exitflag {flag} ({text})"


def _inf_rows(b: np.ndarray) -> tuple[int, ...]:
    """Indices of the ``+inf`` entries of ``b`` (a list scan: cheaper than numpy at m = 4)."""
    bl = b.tolist()
    if math.inf not in bl:
        return ()
    return tuple(i for i, v in enumerate(bl) if v == math.inf)


def _bupper(b: np.ndarray, inf_rows: tuple[int, ...]) -> np.ndarray:
    """``b`` with its ``+inf`` rows at ``DAQP_INF`` (``b`` itself when there are none)."""
    if not inf_rows:
        return b
    bup = b.copy()
    for i in inf_rows:
        bup[i] = DAQP_INF
    return bup


def _owned(a: Any) -> np.ndarray:
    """``a`` when it is a 1-d float64 array owning its data, else a float64 copy."""
    if type(a) is np.ndarray and a.dtype is _F64 and a.flags.owndata:
        return a
    return np.array(a, dtype=np.float64)


def _contiguous(a: np.ndarray) -> np.ndarray:
    """``a`` itself when it is a C-contiguous float64 array (the QP's usual case), else a copy."""
    if a.dtype is _F64 and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.float64)
