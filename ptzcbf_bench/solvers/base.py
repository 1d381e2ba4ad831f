"""What every solver backend builds on: the :class:`SolverBackend` contract and shared helpers.

The contract itself lives with the model (:mod:`ptzcbf_bench.model.solver`), below every
engine, so that a controller can hold a backend without importing any backend's package.

Backends never import each other; what more than one of them needs lives here:

- sparse matrices with a fixed, full pattern (:func:`dense_csc`, :func:`triu_csc`,
  :func:`triu_data`), used by the OSQP and Clarabel backends;
- the setting names of the installed OSQP and Clarabel (:func:`osqp_setting_names`,
  :func:`clarabel_setting_names`) and their "matched" profiles (:data:`OSQP_MATCHED`,
  :data:`CLARABEL_MATCHED`), used by those backends and by cvxpy's inner solvers.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from ptzcbf_bench.model.solver import BIG, Availability, RawResult, SolverBackend

if TYPE_CHECKING:
    import scipy.sparse as sp

__all__ = [
    "BIG",
    "CLARABEL_MATCHED",
    "OSQP_MATCHED",
    "Availability",
    "RawResult",
    "SolverBackend",
    "clarabel_setting_names",
    "dense_csc",
    "osqp_setting_names",
    "triu_csc",
    "triu_data",
]

OSQP_MATCHED: Mapping[str, Any] = {"eps_abs": 1e-6, "eps_rel": 0.0}
"""OSQP's "matched" settings: eps_rel = 0 makes the test purely absolute, like the other
solvers' matched settings (benchmarks/README.md). Polishing stays at OSQP's default (off): with
it on, OSQP 1.1 prints "Polishing not needed" to stdout on every such solve even with
verbose=False. Pass {"polishing": True} to get it."""

CLARABEL_MATCHED: Mapping[str, Any] = {"tol_gap_abs": 1e-6, "tol_gap_rel": 0.0, "tol_feas": 1e-6}
"""Clarabel's "matched" settings. Clarabel stops when the absolute OR the relative gap is
small, so tol_gap_rel = 0 leaves the absolute test alone (eps_rel = 0). Its feasibility
test is always relative (to 1 + |b| + |x| + |s|): tol_feas = 1e-6 is the nearest
equivalent of eps_abs = 1e-6. Note that Clarabel's shipped 1e-8 tolerances are tighter
than "matched"."""

# Accepted by ``OSQP.setup``/``update_settings`` besides the OSQPSettings fields.
_OSQP_EXTRA_SETTINGS = frozenset({"rho", "solver_type", "cg_preconditioner", "polish", "warm_start"})

_csc_matrix: Any = None  # scipy.sparse.csc_matrix, imported on first use (not every backend needs scipy)


def _csc(data: tuple[np.ndarray, np.ndarray, np.ndarray], shape: tuple[int, int]) -> sp.csc_matrix:
    global _csc_matrix
    if _csc_matrix is None:
        from scipy.sparse import csc_matrix

        _csc_matrix = csc_matrix
    return _csc_matrix(data, shape=shape)


def dense_csc(M: np.ndarray) -> sp.csc_matrix:
    """Every entry of ``M`` (shape (m, n)) as an explicit CSC entry, zeros included.

    A fixed, full pattern lets ``update(Ax=M.ravel(order="F"))`` work whatever the
    values become (scipy's own conversions drop zeros).
    """
    m, n = M.shape
    indptr = m * np.arange(n + 1, dtype=np.int64)
    indices = np.tile(np.arange(m, dtype=np.int64), n)
    return _csc((M.ravel(order="F").astype(np.float64), indices, indptr), (m, n))


def triu_csc(H: np.ndarray) -> sp.csc_matrix:
    """Upper triangle of ``H`` (shape (n, n)), every entry explicit (see :func:`dense_csc`)."""
    n = H.shape[0]
    indptr = np.concatenate(([0], np.cumsum(np.arange(1, n + 1)))).astype(np.int64)
    indices = np.concatenate([np.arange(j + 1) for j in range(n)]).astype(np.int64)
    return _csc((triu_data(H), indices, indptr), (n, n))


def triu_data(H: np.ndarray) -> np.ndarray:
    """Values of :func:`triu_csc`'s pattern, shape (n (n+1) / 2,), column by column."""
    return np.concatenate([H[: j + 1, j] for j in range(H.shape[0])]).astype(np.float64)


def osqp_setting_names() -> frozenset[str]:
    """Setting names the installed OSQP accepts (the OSQPSettings fields and a few extras)."""
    import osqp

    fields = {k for k in osqp.OSQP().ext.OSQPSettings.__dict__ if not k.startswith("_")}
    return frozenset(fields) | _OSQP_EXTRA_SETTINGS


def clarabel_setting_names() -> frozenset[str]:
    """Field names of the installed ``clarabel.DefaultSettings``."""
    import clarabel

    s = clarabel.DefaultSettings()
    return frozenset(k for k in dir(s) if not k.startswith("_") and not callable(getattr(s, k)))
