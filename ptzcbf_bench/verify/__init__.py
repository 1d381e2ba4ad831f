"""Verification: properties checked by search over states and closed-loop runs.

``core`` (the property protocol, checks and searches; it re-exports ``evaluation``,
``search``, ``runs``, ``context``, ``checks``, ``jobs`` and ``meta``), ``strategies``
(Hypothesis strategies; with ``boxes`` and ``profiles``), ``verdict`` (the verdict
record and its JSON), ``pytest_plugin`` (the conformance checks a user runs on a
method). Everything of ``core`` is re-exported here, so ``from ptzcbf_bench.verify
import property_check`` keeps working.
"""

from ptzcbf_bench.verify.core import *  # noqa: F403
from ptzcbf_bench.verify.core import __all__ as __all__
