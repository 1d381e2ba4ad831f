"""Scalar helpers the generated kernels call: numpy's ``np.sign``, ``np.maximum``, ``np.minimum`` on floats.

Ordinary numba functions (ruff, mypy and coverage see them), imported by every generated module
(:data:`~ptzcbf_bench.engine.codegen_cache.HELPERS`); ``inline="always"``, so they cost no call.
NaN propagates as numpy's ufuncs propagate it.
"""

from __future__ import annotations

import math

from numba import njit

from ptzcbf_bench.model import _numba  # noqa: F401 - numba's settings before any kernel compiles

__all__ = ["_max", "_min", "_sign"]


@njit(cache=True, nogil=True, inline="always")
def _sign(h: float) -> float:
    """``np.sign(h)`` (NaN for NaN)."""
    if h > 0.0:
        return 1.0
    if h < 0.0:
        return -1.0
    if h == 0.0:
        return 0.0
    return math.nan


@njit(cache=True, nogil=True, inline="always")
def _max(a: float, b: float) -> float:
    """``np.maximum(a, b)`` (NaN if either is)."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@njit(cache=True, nogil=True, inline="always")
def _min(a: float, b: float) -> float:
    """``np.minimum(a, b)`` (NaN if either is)."""
    if a != a or b != b:
        return math.nan
    return a if a <= b else b
