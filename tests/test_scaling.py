"""QP scaling: exact (power-of-two) transform, exact map back, the check on the ORIGINAL QP."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ptzcbf_bench.bench.replay import load_replay
from ptzcbf_bench.bench.scaling import PRESETS, ScaledBackend, Scaling, bound_scale, scale_qp, scaling_preset, unscale
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP, residuals
from ptzcbf_bench.model.solution import Solution, Status
from ptzcbf_bench.solvers.base import RawResult, SolverBackend
from ptzcbf_bench.solvers.daqp_ import DAQPBackend
from ptzcbf_bench.solvers.quadprog_ import QuadprogBackend

SHIPPED = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "acc_seed_small.npz"


@pytest.fixture(scope="module")
def acc_qps() -> list[QP]:
    """Every 8th QP of the shipped ACC replay set (~190 QPs, both scenarios, t near T)."""
    return load_replay(SHIPPED).qps[::8]


def _is_pow2(v: np.ndarray) -> bool:
    mant, _exp = np.frexp(np.asarray(v, dtype=np.float64))
    return bool(np.all(mant == 0.5))


@pytest.mark.parametrize("preset", [p for p in PRESETS if p != "none"])
@pytest.mark.parametrize("exact", [QuadprogBackend, DAQPBackend], ids=["quadprog", "daqp"])
def test_scaled_exact_solve_matches_unscaled(acc_qps: list[QP], exact: type[SolverBackend], preset: str) -> None:
    plain = exact()
    scaled = ScaledBackend(exact(), preset)
    for qp in acc_qps:
        ref = plain.solve(qp)
        sol = scaled.solve(qp)
        assert ref.found and sol.found
        np.testing.assert_allclose(sol.z, ref.z, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(ref.z).max()))
        assert sol.y is not None and ref.y is not None
        np.testing.assert_allclose(sol.y, ref.y, rtol=1e-7, atol=1e-9 * (1.0 + np.abs(ref.y).max()))
        # the verdict is the check on the ORIGINAL QP, not on the scaled one the solver saw
        assert sol.residuals == residuals(qp, sol.z, sol.y, scaled.tolerance)
        assert sol.extras["scaling"] == preset
        assert sol.solver == exact.name


def test_factors_are_powers_of_two_and_the_map_is_exact(acc_qps: list[QP], rng: np.random.Generator) -> None:
    qp = acc_qps[0]
    d, e, c = PRESETS["full"].factors(qp)
    assert _is_pow2(d) and _is_pow2(e) and _is_pow2(np.array([c]))
    assert d[0] == 4096.0  # u normalised by u_max = 4046.6 N, rounded to a power of two
    s = scale_qp(qp, d, e, c)
    np.testing.assert_array_equal(s.H, c * np.diag(d) @ qp.H @ np.diag(d))
    np.testing.assert_array_equal(s.b[np.isfinite(s.b)] / e[np.isfinite(s.b)], qp.b[np.isfinite(qp.b)])
    z_t = rng.normal(size=qp.n_vars)
    z, y = unscale(z_t, np.ones(qp.n_rows), d, e, c)
    assert z is not None and y is not None
    np.testing.assert_array_equal(z / d, z_t)  # exponent shifts only: bit-exact both ways
    np.testing.assert_array_equal(y * c / e, np.ones(qp.n_rows))


def test_kkt_map_of_duals() -> None:
    """z = D z~, y = E y~ / c turns a KKT point of the scaled QP into one of the original."""
    qp = QP(
        np.diag([1e-6, 100.0]),
        [0.0, 0.0],
        [[1.0, 0.0], [-1.0, 0.0], [0.01, -1.0]],
        [4000.0, 4000.0, -5e4],
        ("u", "s"),
        ("up", "lo", "row"),
    )
    for preset in ("inputs", "inputs+cost", "full"):
        d, e, c = PRESETS[preset].factors(qp)
        s = QuadprogBackend().solve(scale_qp(qp, d, e, c))
        z, y = unscale(s.z, s.y, d, e, c)
        assert z is not None and y is not None
        assert residuals(qp, z, y).passed


def test_bound_scale() -> None:
    qp = QP(
        np.eye(3),
        np.zeros(3),
        [[1.0, 0, 0], [-2.0, 0, 0], [1.0, 1.0, 0], [0, 0, -1.0]],
        [3.0, 8.0, 1.0, 0.0],
        ("a", "b", "c"),
        ("r1", "r2", "r3", "r4"),
    )
    np.testing.assert_array_equal(bound_scale(qp), [4.0, 1.0, 1.0])  # c's bound is 0: kept at 1


class _Spy(SolverBackend):
    """Returns a fixed scaled answer and keeps the QP it was given."""

    name = "spy"
    module = "numpy"
    distribution = "numpy"

    def __init__(self, z: np.ndarray, y: np.ndarray) -> None:
        super().__init__()
        self.z, self.y = z, y
        self.seen: list[QP] = []

    def _setup(self, qp: QP) -> None:
        self.seen.append(qp)

    def _update(self, qp: QP) -> None:
        self.seen.append(qp)

    def _solve(self, qp: QP) -> RawResult:
        return RawResult(self.z.copy(), self.y.copy(), Status.OPTIMAL, "spy")


def test_check_runs_on_the_original_qp() -> None:
    """An answer good enough for the scaled QP but not for the original one is not found."""
    qp = QP(np.eye(2), [-1.0, 0.0], [[0.0, 1.0]], [10.0], ("a", "b"), ("r",))  # optimum (1, 0)
    spy = _Spy(np.zeros(2), np.zeros(1))
    wrapped = ScaledBackend(spy, Scaling(var_scale=np.array([2.0, 1.0]), cost_scale=2.0**-20))
    sol: Solution = wrapped.solve(qp)
    assert spy.seen[0].H[0, 0] == 4.0 * 2.0**-20  # the solver saw the scaled QP ...
    assert sol.extras["scaled_check_passed"] is True  # ... where z~ = 0 passes (dual residual 2e-6)
    assert sol.residuals == residuals(qp, sol.z, sol.y)  # the verdict is the original QP's check:
    assert not sol.found and sol.status is Status.INACCURATE and sol.claimed is Status.OPTIMAL
    assert sol.residuals.dual == 1.0


def test_reset_forgets_the_inner_session(acc_qps: list[QP]) -> None:
    inner = DAQPBackend()
    wrapped = ScaledBackend(inner, "inputs")
    wrapped.solve(acc_qps[0])
    wrapped.solve(acc_qps[1])
    assert inner.n_setups == 1 and wrapped.n_setups == 1
    wrapped.reset()
    wrapped.solve(acc_qps[2])
    assert inner.n_setups == 2


def test_scaling_errors() -> None:
    with pytest.raises(InvalidArgument, match="var_scale"):
        Scaling(var_scale="bogus")
    with pytest.raises(InvalidArgument, match="> 0"):
        Scaling(row_scale=np.array([1.0, -1.0]))
    with pytest.raises(InvalidArgument, match=r"^--scaling="):
        scaling_preset("nope")
    with pytest.raises(InvalidArgument, match="inner"):
        ScaledBackend(object())  # type: ignore[arg-type]
    with pytest.raises(InvalidArgument, match="already scaled"):
        ScaledBackend(ScaledBackend(QuadprogBackend(), "inputs"), "rows")
