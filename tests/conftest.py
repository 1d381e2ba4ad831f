"""Shared fixtures.

The Hypothesis profiles (``ci``, ``dev``, ``thorough``) are registered and
loaded by the ptzcbf_bench pytest plugin (``ptzcbf_bench/verify/pytest_plugin.py``):
``HYPOTHESIS_PROFILE=thorough pytest``; ``ci`` when ``CI`` is set, else ``dev``.
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def acc_case():
    """The seed scenario 4.2 at v_f(0) = 30 (one case)."""
    from ptzcbf_bench.model.registry import registry

    return registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
