"""Solver benchmarks: QP replay sets, solver configurations, timing and accuracy tables.

``core`` gathers the benchmark (its docstring documents every output file and column) from
``configs``, ``backends``, ``reference``, ``runner``, ``aggregate``, ``closed_loop`` and
``output``; ``replay`` records and loads QP sequences, ``scaling`` wraps backends with
problem scaling. Everything of ``core``'s ``__all__`` is re-exported here.
"""

from ptzcbf_bench.bench.core import *  # noqa: F403
from ptzcbf_bench.bench.core import __all__ as __all__
