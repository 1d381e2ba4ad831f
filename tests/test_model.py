"""Data model: Lie derivatives, the ACC QP rows, the gain near T, validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ptzcbf_bench import QP, InputSet, InvalidArgument, ShapeError, Spec, lie_derivatives
from ptzcbf_bench.methods.pt_zcbf import PTZCBF
from ptzcbf_bench.model.errors import NonFiniteError
from ptzcbf_bench.model.spec import SetFunction
from ptzcbf_bench.systems.acc import ACC, acc_spec

M, G = 1650.0, 9.81
F0, F1, F2 = 0.1, 5.0, 0.25


def fd_grad(fn, x, eps=1e-6):
    out = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = eps
        out[i] = (fn(x + e) - fn(x - e)) / (2 * eps)
    return out


states = st.tuples(st.floats(0.0, 40.0), st.floats(0.0, 40.0), st.floats(0.5, 300.0)).map(
    lambda t: np.array(t, dtype=float)
)


@given(states)
def test_lie_derivatives_match_finite_differences(x):
    sys_ = ACC()
    spec = acc_spec(sys_)
    for fn in (spec.goal, spec.safe):
        h, lf, lg = lie_derivatives(sys_, fn, x)
        grad = fd_grad(fn.value, x)
        np.testing.assert_allclose(lf, grad @ sys_.f(x), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(lg, grad @ sys_.g(x), rtol=1e-6, atol=1e-9)
        assert np.isclose(h, fn.value(x))


def test_lie_derivatives_batch_equals_single(rng):
    sys_ = ACC()
    spec = acc_spec(sys_)
    X = rng.uniform([10, 5, 20], [30, 20, 200], size=(7, 3))
    h, lf, lg = lie_derivatives(sys_, spec.safe, X)
    assert h.shape == (7,) and lf.shape == (7,) and lg.shape == (7, 1)
    for i in range(7):
        hi, lfi, lgi = lie_derivatives(sys_, spec.safe, X[i])
        assert np.allclose([hi, lfi], [h[i], lf[i]]) and np.allclose(lgi, lg[i])


def hand_rows(vf, vl, D, t, *, T=5.0, gamma=1000.0, vd=22.0, tau=1.82):
    """The ACC PT-ZCBF rows derived by hand from (46)-(49) and (30)-(31)."""
    Fr = F0 + F1 * vf + F2 * vf**2
    e = vf - vd
    gain = T / (T - t) if t < T else 1.0
    A = np.array(
        [
            [1.0, 0, 0],
            [-1.0, 0, 0],
            [2 * e / M, -1.0, 0],
            [tau / M, 0, tau * vf - D],
        ]
    )
    b = np.array(
        [
            0.25 * M * G,
            0.25 * M * G,
            -(2 * e * (-Fr / M)) - gamma * e**2 * gain,
            -(tau * (-Fr / M) - (vl - vf)),
        ]
    )
    return A, b


@pytest.mark.parametrize("state", [(30.0, 10.0, 150.0), (14.0, 10.0, 150.0), (22.0, 12.0, 40.0), (25, 10, 45.5)])
@pytest.mark.parametrize("t", [0.0, 2.5, 4.99, 5.0, 7.0])
def test_acc_qp_rows_match_hand_derivation(state, t):
    sys_ = ACC()
    spec = acc_spec(sys_)
    method = PTZCBF(sys_, spec, w_u=2 / M**2)
    qp = method.build(np.array(state), t)
    A, b = hand_rows(*state, t)
    np.testing.assert_allclose(qp.A, A, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(qp.b, b, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(np.diag(qp.H), [2 / M**2, 100, 400])
    assert qp.row_names == ("input_upper", "input_lower", "stability", "safety")
    assert qp.var_names == ("u", "delta1", "delta2")


def test_safety_switch_deactivates_stability_row():
    sys_ = ACC()
    spec = acc_spec(sys_)
    method = PTZCBF(sys_, spec, w_u=2 / M**2, s_bar=-10.0)
    far = method.build(np.array([20.0, 10.0, 150.0]), 1.0)  # h_s = 36.4 - 150 < -10
    near = method.build(np.array([20.0, 10.0, 40.0]), 1.0)  # h_s = -3.6 > -10
    assert np.isfinite(far.b[2]) and near.b[2] == np.inf
    assert np.isfinite(near.b[3])


def test_gain_before_and_after_T_and_cap():
    sys_ = ACC()
    spec = acc_spec(sys_)
    m = PTZCBF(sys_, spec, gain_cap=1e4)
    dt = 0.01
    ks = np.arange(495, 506)
    g = m.gain(ks * dt)
    before = ks * dt < 5.0
    np.testing.assert_allclose(g[before], 5.0 / (5.0 - ks[before] * dt), rtol=1e-9)
    assert np.all(np.isnan(g[~before]))
    assert m.gain(5.0 - 1e-12) == 1e4  # capped, finite
    # rows just before and after T: finite, and the t >= T row uses gamma2 (28d)
    x = np.array([23.0, 10.0, 150.0])
    for t in (4.99, 5.0 - 1e-13, 5.0, 5.01):
        qp = m.build(x, t)
        assert np.all(np.isfinite(qp.b))
    e2 = 1.0
    assert np.isclose(m.build(x, 5.0).b[2] - m.build(x, 6.0).b[2], 0.0)
    lf = 2.0 * 1.0 * (-(F0 + F1 * 23 + F2 * 23**2) / M)
    assert np.isclose(m.build(x, 5.0).b[2], -lf - 1000.0 * e2)
    assert np.isclose(m.build(x, 5.0 - 1e-13).b[2], -lf - 1000.0 * e2 * 1e4)


def test_delta2_nonneg_option_adds_row():
    sys_ = ACC()
    m = PTZCBF(sys_, acc_spec(sys_), delta2_nonneg=True)
    qp = m.build(np.array([20.0, 10.0, 100.0]), 0.0)
    assert qp.row_names[-1] == "delta2_nonneg"
    np.testing.assert_array_equal(qp.A[-1], [0, 0, -1.0])


def test_method_batch_equals_single(rng):
    sys_ = ACC()
    m = PTZCBF(sys_, acc_spec(sys_), s_bar=-10.0)
    X = rng.uniform([10, 5, 20], [30, 20, 200], size=(5, 3))
    t = np.array([0.0, 1.0, 4.99, 5.0, 9.0])
    batch = m.build_batch(X, t)
    for i in range(5):
        one = m.build(X[i], t[i])
        np.testing.assert_array_equal(batch[i].A, one.A)
        np.testing.assert_array_equal(batch[i].b, one.b)


# --- bad input -------------------------------------------------------------------------------


def test_T_must_be_positive():
    sys_ = ACC()
    for T in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(InvalidArgument, match=r"^T="):
            acc_spec(sys_, T=T)


def test_input_box_inverted_or_empty():
    with pytest.raises(InvalidArgument, match="u_min"):
        InputSet.box(1.0, -1.0)
    with pytest.raises(NonFiniteError):
        InputSet.box(-np.inf, 1.0)
    with pytest.raises(InvalidArgument, match="empty"):
        InputSet.polytope([[1.0], [-1.0]], [-1.0, -1.0])


def test_non_positive_definite_H_rejected():
    with pytest.raises(InvalidArgument, match="positive definite"):
        QP(np.diag([1.0, -1.0]), np.zeros(2), np.zeros((1, 2)), np.zeros(1), ("a", "b"), ("r",))
    sys_ = ACC()
    with pytest.raises(InvalidArgument, match="w1"):
        PTZCBF(sys_, acc_spec(sys_), w1=0.0)


def test_qp_shape_and_nan_errors():
    with pytest.raises(ShapeError, match=r"^q="):
        QP(np.eye(2), np.zeros(3), np.zeros((1, 2)), np.zeros(1), ("a", "b"), ("r",))
    with pytest.raises(NonFiniteError, match=r"^b="):
        QP(np.eye(2), np.zeros(2), np.zeros((1, 2)), np.array([np.nan]), ("a", "b"), ("r",))


def test_wrong_gradient_shape_is_caught():
    sys_ = ACC()
    good = acc_spec(sys_)
    bad = Spec(
        goal=good.goal,
        safe=SetFunction("h_s", good.safe.value, lambda x: np.zeros(2)),
        inputs=good.inputs,
        T=5.0,
    )
    with pytest.raises(ShapeError, match="grad h_s"):
        PTZCBF(sys_, bad)


def test_wrong_f_shape_is_caught():
    class Bad(ACC):
        name = "acc"

        def f(self, x):
            return np.zeros(2)

    with pytest.raises(ShapeError, match=r"acc\.f"):
        PTZCBF(Bad(), acc_spec(ACC()))


def test_state_validation():
    sys_ = ACC()
    with pytest.raises(NonFiniteError, match=r"^x="):
        sys_.check_state([1.0, np.nan, 2.0])
    with pytest.raises(ShapeError):
        sys_.check_state([1.0, 2.0])


def test_unknown_parameters_rejected():
    with pytest.raises(InvalidArgument, match="mass"):
        ACC(mass=3.0)
    sys_ = ACC()
    with pytest.raises(InvalidArgument, match="gama1"):
        PTZCBF(sys_, acc_spec(sys_), gama1=3.0)
    with pytest.raises(InvalidArgument, match="gain_cap"):
        PTZCBF(sys_, acc_spec(sys_), gain_cap=0.5)


def test_input_set_nearest_zero() -> None:
    """The box point nearest 0 (the hold input before any solve), per input; zero for a polytope."""
    box = InputSet.box([0.5, -3.0, -1.0], [2.0, -1.0, 1.0])
    assert box.nearest_zero().tolist() == [0.5, -1.0, 0.0]
    poly = InputSet.polytope([[1.0, 1.0], [-1.0, 0.0]], [-1.0, 5.0])
    assert poly.nearest_zero().tolist() == [0.0, 0.0]
