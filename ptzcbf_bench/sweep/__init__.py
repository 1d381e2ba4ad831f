"""Parameter sweeps: content-keyed cases, resume, serial / process / Dask executors.

Everything of ``core`` is re-exported here.
"""

from ptzcbf_bench.sweep.core import *  # noqa: F403
from ptzcbf_bench.sweep.core import __all__ as __all__
