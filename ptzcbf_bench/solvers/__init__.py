"""QP solver backends, one file each (``<key>_.py``; the underscore keeps
``quadprog_.py`` from shadowing the ``quadprog`` package)."""

from ptzcbf_bench.solvers.base import Availability, RawResult, SolverBackend

__all__ = ["Availability", "RawResult", "SolverBackend"]
