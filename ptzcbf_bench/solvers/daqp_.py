"""DAQP backend (dual active set, dense): exact, persistent ``daqp.Model`` update + solve.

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

from ptzcbf_bench.qp import QP
from ptzcbf_bench.solution import Status
from ptzcbf_bench.solvers.base import RawResult, SolverBackend

__all__ = ["DAQPBackend"]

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
        unknown names raise :class:`~ptzcbf_bench.errors.InvalidArgument` (DAQP itself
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
            _status, text = _EXITFLAG.get(int(flag), (Status.ERROR, "unknown"))
            raise RuntimeError(f"daqp setup exitflag {flag} ({text})")
        self._model = model
        self._H_bytes = qp.H.tobytes()

    def _update(self, qp: QP) -> None:
        kwargs: dict[str, Any] = {
            "f": np.ascontiguousarray(qp.q, dtype=np.float64),
            "A": np.ascontiguousarray(qp.A, dtype=np.float64),
            "bupper": np.minimum(qp.b, DAQP_INF),
        }
        # An H update makes DAQP refactorise; methods keep H constant, so skip it when
        # the bytes are unchanged (a 72-byte compare, cheaper than the refactorisation).
        h_bytes = qp.H.tobytes()
        if h_bytes != self._H_bytes:
            kwargs["H"] = np.ascontiguousarray(qp.H, dtype=np.float64)
            self._H_bytes = h_bytes
        if not self.warm_start:
            kwargs["sense"] = np.zeros(qp.n_rows, dtype=np.int32)
        flag = self._model.update(**kwargs)
        if flag < 0:
            _status, text = _EXITFLAG.get(int(flag), (Status.ERROR, "unknown"))
            raise RuntimeError(f"daqp update exitflag {flag} ({text})")

    def _solve(self, qp: QP) -> RawResult:
        x, _fval, exitflag, info = self._model.solve()
        flag = int(exitflag)
        raw = _RAW.get(flag)
        if raw is None:
            claimed, raw = Status.ERROR, f"{flag} (unknown exitflag)"
        else:
            claimed = _EXITFLAG[flag][0]
        iters = int(info.get("iterations", -1))
        if claimed in (Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE):
            return RawResult(None, None, claimed, raw, iters)
        z = np.array(x, dtype=np.float64)
        if z.shape != (qp.n_vars,):
            return RawResult(None, None, claimed, raw, iters)
        y = np.array(info["lam"], dtype=np.float64)
        b = qp.b
        if not math.isfinite(float(b.sum())):  # some row is inactive (+inf): no multiplier there
            y[b == np.inf] = 0.0
        return RawResult(z, y, claimed, raw, iters)
