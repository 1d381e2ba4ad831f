"""What every solver backend builds on: the :class:`SolverBackend` contract and shared helpers.

The contract itself lives with the model (:mod:`ptzcbf_bench.model.solver`), below every
engine, so that a controller can hold a backend without importing any backend's package.
"""

from ptzcbf_bench.model.solver import BIG, Availability, RawResult, SolverBackend

__all__ = ["BIG", "Availability", "RawResult", "SolverBackend"]
