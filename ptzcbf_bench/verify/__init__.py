"""Verification: properties checked by search over states and closed-loop runs.

Everything of :mod:`ptzcbf_bench.verify.core` is re-exported here (``from ptzcbf_bench.verify import property_check``).
"""

from ptzcbf_bench.verify.core import *  # noqa: F403
from ptzcbf_bench.verify.core import __all__ as __all__
