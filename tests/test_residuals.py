"""The independent check: the float fast path equals the numpy path, and it catches what it must."""

from __future__ import annotations

import numpy as np
import pytest

from ptzcbf_bench.model.qp import QP, Tolerance, _kernel, _residuals_numpy, residuals


def random_qp(rng, nz, nc, inactive=0):
    L = rng.normal(size=(nz, nz))
    H = L @ L.T + nz * np.eye(nz)
    b = rng.normal(size=nc) * 10.0 ** rng.integers(-2, 6, size=nc)
    b[:inactive] = np.inf
    return QP(
        H, rng.normal(size=nz), rng.normal(size=(nc, nz)), b, [f"z{i}" for i in range(nz)], [f"r{i}" for i in range(nc)]
    )


@pytest.mark.parametrize("seed", range(30))
def test_compiled_and_numpy_paths_agree(seed):
    assert _kernel() is not False, "numba kernel should be available in this environment"
    rng = np.random.default_rng(seed)
    qp = random_qp(rng, int(rng.integers(1, 6)), int(rng.integers(1, 9)), inactive=int(rng.integers(0, 2)))
    z = rng.normal(size=qp.n_vars) * 100
    y = rng.normal(size=qp.n_rows)
    for yy in (None, y, np.abs(y)):
        a = residuals(qp, z, yy, Tolerance())
        b = _residuals_numpy(qp, z, yy, Tolerance())
        assert a.passed == b.passed
        np.testing.assert_allclose(
            [a.primal, a.primal_rel, a.dual, a.dual_rel, a.gap, a.gap_rel, a.dual_sign],
            [b.primal, b.primal_rel, b.dual, b.dual_rel, b.gap, b.gap_rel, b.dual_sign],
            rtol=1e-9,
            atol=1e-12,
            equal_nan=True,
        )


def test_check_catches_violation_bad_duals_and_nan():
    qp = QP(
        np.eye(2),
        np.array([-1.0, -1.0]),
        np.array([[1.0, 0.0], [0.0, 1.0]]),
        np.array([0.5, np.inf]),
        ("a", "b"),
        ("r0", "r1"),
    )
    z = np.array([0.5, 1.0])  # optimum: row 0 active with multiplier 0.5
    y = np.array([0.5, 0.0])
    assert residuals(qp, z, y).passed
    assert not residuals(qp, z + np.array([1e-3, 0.0]), y).passed  # primal violation
    assert not residuals(qp, z, np.array([-0.5, 0.0])).passed  # wrong sign: dual residual and sign
    assert not residuals(qp, z - np.array([0.1, 0.0]), y).passed  # feasible but not optimal: gap/dual residual
    assert not residuals(qp, np.array([np.nan, 1.0]), y).passed
    assert not residuals(qp, z[:1], y).passed
    r = residuals(qp, z, np.array([0.5, 123.0]))  # multiplier on an inactive row is ignored
    assert r.passed
