"""Solver benchmarks: QP replay sets, solver configurations, timing and accuracy tables.

``core`` runs the benchmark, ``replay`` records and loads QP sequences, ``scaling`` wraps
backends with problem scaling. Everything of ``core`` is re-exported here.
"""

from ptzcbf_bench.bench.core import *  # noqa: F403
from ptzcbf_bench.bench.core import __all__ as __all__
