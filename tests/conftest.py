"""Shared fixtures.

The Hypothesis profiles (``ci``, ``dev``, ``thorough``) are registered and
loaded by the ptzcbf_bench pytest plugin (``ptzcbf_bench/verify/pytest_plugin.py``):
``ci`` unless ``HYPOTHESIS_PROFILE`` names another (``HYPOTHESIS_PROFILE=thorough pytest``).

The suite runs under pytest-xdist (``-n 2``, the README's test command): tests write under their
own ``tmp_path`` (the wheel build's setuptools ``build/`` in the checkout has one test to itself),
the kernel and numba caches on disk are written atomically
(a temp file renamed into place), and the default ``ci`` profile is derandomized, which implies no
Hypothesis example database (the verifier's searches never use one), so two workers share nothing
that one could see half-written. The tiers (markers ``slow``, ``matrix``,
``mutation``, ``e2e``, ``equivalence``) are in ``tests/README.md``.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

# verify's ground-truth labels (issue 29) join the cause signatures wherever the viability cache holds a
# kernel; the suite's signature checks must not depend on what a machine's cache holds, so they are off
# here unless asked for (tests/test_viability_verify.py turns them on with a cache of its own).
os.environ.setdefault("PTZCBF_BENCH_GROUND_TRUTH", "off")


@pytest.fixture
def acc_case():
    """The seed scenario 4.2 at v_f(0) = 30 (one case)."""
    from ptzcbf_bench.model.registry import registry

    return registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
