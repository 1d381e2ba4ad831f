"""Shared fixtures and the Hypothesis profiles.

Profiles: ``ci`` (deterministic, bounded: what CI runs), ``dev`` (the local
default, a little more), ``thorough`` (many examples, for a local deep check):
``HYPOTHESIS_PROFILE=thorough pytest``.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    derandomize=True,
    max_examples=40,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", max_examples=80, deadline=None)
settings.register_profile("thorough", max_examples=1000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))


@pytest.fixture
def acc_case():
    """The seed scenario 4.2 at v_f(0) = 30 (one case)."""
    from ptzcbf_bench.registry import registry

    return registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
