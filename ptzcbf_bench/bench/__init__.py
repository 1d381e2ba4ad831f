"""Solver benchmarks: QP replay sets, solver configurations, timing and accuracy tables.

Everything of ``core``'s ``__all__`` (whose docstring documents every output file and column) is
re-exported here; ``replay`` records and loads QP sequences, ``scaling`` wraps backends with problem scaling.
"""

from ptzcbf_bench.bench.core import *  # noqa: F403
from ptzcbf_bench.bench.core import __all__ as __all__
