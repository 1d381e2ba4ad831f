"""The compared methods: QP rows against hand-derived values, the FxT bound, refusals, short runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from ptzcbf_bench import InvalidArgument, registry
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.methods.clf_cbf import CLFCBF
from ptzcbf_bench.methods.ecbf import ECBF, second_lie_derivatives
from ptzcbf_bench.methods.ft_cbf import FTCBF
from ptzcbf_bench.methods.fxt_clf_cbf import FxTCLFCBF, fxt_settling_bound
from ptzcbf_bench.methods.segmented import SegmentedMethod, SegmentedSpec
from ptzcbf_bench.model.spec import SetFunction, Spec
from ptzcbf_bench.systems.acc import ACC, acc_spec
from ptzcbf_bench.systems.acc_ames import AmesACC, acc_ames_spec

M, G, F0, F1, F2 = 1650.0, 9.81, 0.1, 5.0, 0.25


def fr(v):
    return F0 + F1 * v + F2 * v * v


# -- clf_cbf ---------------------------------------------------------------------------


@pytest.mark.parametrize("x", [(0.0, 20.0, 100.0), (50.0, 24.5, 40.0), (10.0, 13.0, 26.0)])
def test_clf_cbf_rows_on_ames_acc_by_hand(x):
    sys_ = AmesACC()
    spec = acc_ames_spec(sys_)
    meth = CLFCBF(sys_, spec, c=5.0, gamma=5.0, p=2e-2, w_u=2 / M**2, u_ref="resistance_input")
    qp = meth.build(np.array(x), 0.0)
    _, v, z = x
    Fr = fr(v)
    k = 1.0 / (2 * 0.3 * G)
    dh_dv = 1.8 + 2 * k * (v - 14.0)
    h = 1.8 * v + k * (v - 14.0) ** 2 - z
    lf_h = dh_dv * (-Fr / M) - (14.0 - v)
    e = v - 24.0
    A = np.array([[1.0, 0], [-1.0, 0], [2 * e / M, -1.0], [dh_dv / M, 0.0]])
    b = np.array([0.3 * M * G, 0.3 * M * G, -2 * e * (-Fr / M) - 5.0 * e * e, -lf_h - 5.0 * h])
    np.testing.assert_allclose(qp.A, A, rtol=1e-12)
    np.testing.assert_allclose(qp.b, b, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(qp.H, np.diag([2 / M**2, 2e-2]))
    np.testing.assert_allclose(qp.q, [-(2 / M**2) * Fr, 0.0], rtol=1e-12)
    assert qp.row_names == ("input_upper", "input_lower", "clf", "cbf")
    assert qp.var_names == ("u", "delta")


def test_clf_cbf_cubic_alpha_is_the_reciprocal_barrier_form():
    sys_ = AmesACC()
    spec = acc_ames_spec(sys_)
    lin = CLFCBF(sys_, spec, gamma=2.0)
    cub = CLFCBF(sys_, spec, gamma=2.0, alpha="cubic")
    x = np.array([0.0, 20.0, 100.0])
    h = float(spec.safe(x))
    # B = -1/h, Bdot <= gamma/B  <=>  hdot <= -gamma h^3 (h < 0)
    assert cub.build(x, 0.0).b[-1] - lin.build(x, 0.0).b[-1] == pytest.approx(-2.0 * h**3 + 2.0 * h)
    with pytest.raises(InvalidArgument, match="alpha"):
        CLFCBF(sys_, spec, alpha="quartic")


def test_u_ref_forms():
    sys_ = AmesACC()
    spec = acc_ames_spec(sys_)
    X = np.array([[0.0, 20.0, 100.0], [0.0, 10.0, 50.0]])
    by_name = CLFCBF(sys_, spec, u_ref="resistance_input").build_batch(X, 0.0).q[:, 0]
    by_fn = CLFCBF(sys_, spec, u_ref=lambda x: sys_.resistance(x[..., 1])[..., None]).build_batch(X, 0.0).q[:, 0]
    const = CLFCBF(sys_, spec, u_ref=300.0).build_batch(X, 0.0).q[:, 0]
    np.testing.assert_allclose(by_name, -fr(X[:, 1]))
    np.testing.assert_allclose(by_fn, by_name)
    np.testing.assert_allclose(const, [-300.0, -300.0])
    with pytest.raises(InvalidArgument, match="no method 'nope'"):
        CLFCBF(sys_, spec, u_ref="nope")
    with pytest.raises(InvalidArgument, match="u_ref"):
        CLFCBF(sys_, spec, u_ref=[1.0, 2.0])


def test_batch_equals_single_for_every_method():
    sys_ = ACC()
    spec = acc_spec(sys_)
    X = np.array([[30.0, 10.0, 150.0], [18.0, 12.0, 30.0], [22.0, 10.0, 45.0]])
    for cls in (CLFCBF, FxTCLFCBF, FTCBF):
        meth = cls(sys_, spec, w_u=2 / M**2)
        batch = meth.build_batch(X, 1.0)
        for i in range(len(X)):
            one = meth.build(X[i], 1.0)
            np.testing.assert_allclose(batch.A[i], one.A)
            np.testing.assert_allclose(batch.b[i], one.b)
            np.testing.assert_allclose(batch.q[i], one.q)


# -- fxt_clf_cbf ------------------------------------------------------------------------


def test_fxt_settling_bound_numbers_from_spec():
    a = 5 * math.pi / (2 * 10.0)
    assert fxt_settling_bound(5.0, a, a, 0.0) == pytest.approx(10.000, abs=5e-4)
    assert fxt_settling_bound(5.0, a, a, -1.0) == pytest.approx(7.270, abs=5e-4)
    # The spec's "15.396 at delta1 = 0.785" is delta1 = pi/4 = alpha (0.785 itself gives 15.391)
    assert fxt_settling_bound(5.0, a, a, math.pi / 4) == pytest.approx(15.396, abs=5e-4)
    assert fxt_settling_bound(5.0, a, a, 0.785) == pytest.approx(15.391, abs=5e-4)
    # independent check: T_bar = int_0^inf dV / (a V^(1+1/mu) + a V^(1-1/mu) - delta1 V)
    for d1 in (-1.0, 0.5):
        rate = lambda V, d1=d1: 1.0 / (a * V**1.2 + a * V**0.8 - d1 * V)  # noqa: E731
        T_num = quad(rate, 0.0, 1.0, limit=200)[0] + quad(rate, 1.0, np.inf, limit=200)[0]
        assert fxt_settling_bound(5.0, a, a, d1) == pytest.approx(T_num, rel=1e-6)
    # the general formula is continuous at delta1 = 0
    assert fxt_settling_bound(5.0, a, a, 1e-9) == pytest.approx(10.0, rel=1e-6)
    assert fxt_settling_bound(5.0, a, a, 2 * a) == math.inf
    meth = FxTCLFCBF(ACC(), acc_spec(ACC()), T_ud=10.0)
    assert meth.params["alpha1"] == meth.params["alpha2"] == pytest.approx(a)
    assert meth.settling_bound() == pytest.approx(10.0)
    assert meth.settling_bound(-1.0) == pytest.approx(7.270, abs=5e-4)


def test_fxt_parameter_rules():
    sys_ = ACC()
    spec = acc_spec(sys_)
    assert FxTCLFCBF(sys_, spec).settling_bound() == pytest.approx(spec.T)  # T_ud defaults to the spec's T
    with pytest.raises(InvalidArgument, match="both alphas"):
        FxTCLFCBF(sys_, spec, alpha1=1.0)
    with pytest.raises(InvalidArgument, match="either T_ud"):
        FxTCLFCBF(sys_, spec, alpha1=1.0, alpha2=1.0, T_ud=3.0)
    with pytest.raises(InvalidArgument, match="mu"):
        FxTCLFCBF(sys_, spec, mu=1.0)


@pytest.mark.parametrize("x", [(30.0, 10.0, 150.0), (21.0, 12.0, 30.0), (22.0, 10.0, 40.0)])
def test_fxt_rows_on_seed_acc_by_hand(x):
    sys_ = ACC()
    spec = acc_spec(sys_)
    meth = FxTCLFCBF(sys_, spec, T_ud=5.0, mu=5.0, p1=2.0, p2=3.0, q1=0.5, w_u=2 / M**2, delta2_nonneg=True)
    qp = meth.build(np.array(x), 0.0)
    vf, vl, D = x
    Fr = fr(vf)
    V = (vf - 22.0) ** 2
    a = 5 * math.pi / (2 * 5.0)
    h = 1.82 * vf - D
    A = np.array(
        [
            [1.0, 0, 0],
            [-1.0, 0, 0],
            [2 * (vf - 22.0) / M, -V, 0],
            [1.82 / M, 0, h],
            [0, 0, -1.0],
        ]
    )
    b = np.array(
        [
            0.25 * M * G,
            0.25 * M * G,
            -2 * (vf - 22.0) * (-Fr / M) - a * V**1.2 - a * V**0.8,
            1.82 * Fr / M + (vl - vf),
            0.0,
        ]
    )
    np.testing.assert_allclose(qp.A, A, rtol=1e-12)
    np.testing.assert_allclose(qp.b, b, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(qp.H, np.diag([2 / M**2, 2.0, 3.0]))
    np.testing.assert_allclose(qp.q, [0.0, 0.5, 0.0])
    assert qp.row_names[2:] == ("fxt_clf", "cbf", "delta2_nonneg")


# -- ft_cbf --------------------------------------------------------------------------------


def test_ft_cbf_row_sign_convention():
    sys_ = ACC()
    spec = acc_spec(sys_)
    meth = FTCBF(sys_, spec, gamma=2.0, rho=0.5, c=3.0)
    for x in ((30.0, 10.0, 150.0), (20.0, 10.0, 30.0)):  # h_s < 0, then h_s > 0
        vf, vl, D = x
        h = 1.82 * vf - D
        lf = 1.82 * (-fr(vf) / M) - (vl - vf)
        qp = meth.build(np.array(x), 0.0)
        assert qp.b[-1] == pytest.approx(-lf - 2.0 * np.sign(h) * abs(h) ** 0.5)
        np.testing.assert_allclose(qp.A[-1], [1.82 / M, 0.0])
        e = vf - 22.0
        assert qp.b[-2] == pytest.approx(-2 * e * (-fr(vf) / M) - 3.0 * e * e)
    # inside the set the row allows approach (b above -L_f h); outside it forces a return
    with pytest.raises(InvalidArgument, match="rho"):
        FTCBF(sys_, spec, rho=1.0)


# -- ecbf ------------------------------------------------------------------------------------


def _double_integrator_case():
    return registry().scenario("double_integrator_obstacle").cases()[0]


@pytest.mark.parametrize("x", [(-2.0, 0.5, 1.0, -0.3), (1.5, -1.2, -0.4, 0.8), (0.0, 1.3, 2.0, 0.0)])
def test_ecbf_rows_on_double_integrator_by_hand(x):
    case = _double_integrator_case()
    x = np.array(x)
    p, v = x[:2], x[2:]
    h = 1.0 - p @ p
    k1, k0 = 2.0 + 3.0, 2.0 * 3.0
    want_A = -2.0 * p
    want_b = 2.0 * v @ v + k1 * 2.0 * (p @ v) - k0 * h
    no_hess = Spec(
        case.spec.goal,
        SetFunction("h_s", case.spec.safe.value, case.spec.safe.grad),
        case.spec.inputs,
        case.spec.T,
    )
    for spec in (case.spec, no_hess):  # exact Hessian, then central differences of L_f h
        qp = ECBF(case.system, spec, poles=(2.0, 3.0)).build(x, 0.0)
        np.testing.assert_allclose(qp.A[-1], [*want_A, 0.0], rtol=1e-7, atol=1e-8)
        assert qp.b[-1] == pytest.approx(want_b, rel=1e-7, abs=1e-8)
        assert qp.row_names[-2:] == ("clf", "ecbf")


def test_second_lie_derivatives_on_the_pendulum():
    case = registry().scenario("pendulum_angle_limit").cases({"stopping_decel": None})[0]
    sys_ = case.system
    inertia = sys_.inertia
    X = np.array([[0.1, 2.0], [-0.3, -1.0], [0.4, 0.0]])
    h, lf, lf2, lglf = second_lie_derivatives(sys_, case.spec.safe, X)
    np.testing.assert_allclose(h, X[:, 0] - 0.45)
    np.testing.assert_allclose(lf, X[:, 1])
    np.testing.assert_allclose(lf2, (9.81 * np.sin(X[:, 0]) / 2 - 0.01 * X[:, 1]) / inertia, rtol=1e-8)
    np.testing.assert_allclose(lglf[:, 0], 1.0 / inertia, rtol=1e-8)


def test_ecbf_initial_margin():
    case = registry().scenario("pendulum_angle_limit").cases({"stopping_decel": None})[0]
    meth = ECBF(case.system, case.spec, poles=(6.0, 6.0))
    assert meth.initial_margin(case.x0) == pytest.approx(2.5 + 6.0 * (0.0 - 0.45))


# -- refusals ---------------------------------------------------------------------------------


def test_ecbf_refuses_relative_degree_one():
    reason = ECBF.not_applicable(ACC(), acc_spec(ACC()))
    assert reason is not None and "relative degree 2" in reason and "L_g h_s" in reason
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]
    with pytest.raises(InvalidArgument, match="method 'ecbf' does not apply: relative-degree mismatch"):
        make_controller(case, "ecbf", "quadprog")


@pytest.mark.parametrize("method", ["clf_cbf", "pt_zcbf", "fxt_clf_cbf", "ft_cbf"])
def test_first_order_methods_refuse_the_double_integrator(method):
    case = _double_integrator_case()
    with pytest.raises(InvalidArgument) as info:
        make_controller(case, method, "quadprog")
    msg = str(info.value)
    assert f"method {method!r} does not apply" in msg
    assert "h_s has relative degree >= 2" in msg and "L_g h_s = 0 at all 16 probe states" in msg


def test_segmented_refuses_a_plain_spec():
    assert "SegmentedSpec" in (SegmentedMethod.not_applicable(ACC(), acc_spec(ACC())) or "")


# -- segmented ----------------------------------------------------------------------------------


def test_segment_times_reset_at_boundaries():
    case = registry().scenario("fig1_single_integrator").cases()[0]
    spec = case.spec
    assert isinstance(spec, SegmentedSpec)
    t = np.array([0.0, 3.99, 4.0, 4.0 - 1e-12, 8.5, 12.0, 13.0])
    idx, local = spec.segment_at(t)
    assert idx.tolist() == [0, 0, 1, 1, 2, 2, 2]
    np.testing.assert_allclose(local, [0.0, 3.99, 0.0, 0.0, 0.5, 4.0, 5.0], atol=1e-9)
    assert spec.T == 12.0 and spec.goal is spec.segments[-1].goal


def test_segmented_builds_the_base_qp_on_the_active_segment():
    case = registry().scenario("fig1_single_integrator").cases()[0]
    seg = make_controller(case, "segmented", "quadprog").method
    base = registry().method("pt_zcbf")
    x = np.array([1.0, -0.5])
    for t, k, local in ((1.0, 0, 1.0), (5.5, 1, 1.5), (13.0, 2, 5.0)):
        ref = base(case.system, case.spec.segment_spec(k), **seg.params["base_params"]).build(x, local)
        got = seg.build(x, t)
        np.testing.assert_array_equal(got.A, ref.A)
        np.testing.assert_array_equal(got.b, ref.b)
        assert got.row_names == ref.row_names
    batch = seg.build_batch(np.array([x, x, x]), np.array([1.0, 5.5, 13.0]))
    np.testing.assert_array_equal(batch.b[1], seg.build(x, 5.5).b)
    other = make_controller(case, "segmented", "quadprog", method_params={"base": "clf_cbf"}).method
    assert other.describe()["base"] == "clf_cbf" and other.var_names == ("ux", "uy", "delta")


# -- closed loop ---------------------------------------------------------------------------------


def _check_run(traj, spec, tol=1e-6):
    assert np.all(np.isfinite(traj.x)) and not traj.meta.get("terminated")
    A, b = spec.inputs.A_u, spec.inputs.b_u
    assert np.all(traj.u @ A.T <= b + tol * (1 + np.abs(b)))


def test_clf_cbf_on_ames_acc_as_the_demo():
    case = registry().scenario("acc_ames").cases()[0]
    traj = run_case(case, "clf_cbf", "quadprog", on_failure="raise")
    _check_run(traj, case.spec)
    assert traj.records["h_s"].max() <= 1e-3  # sampled-data slack only
    assert traj.state("v").max() > 22.9  # accelerates towards v_d = 24 ...
    assert abs(traj.state("v")[-1] - 14.0) < 0.1  # ... then settles behind the 14 m/s leader


@pytest.mark.parametrize("method", ["clf_cbf", "ft_cbf", "fxt_clf_cbf"])
def test_methods_on_seed_acc_short_runs(method):
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 26.0, "horizon": 6.0})[0]
    traj = run_case(case, method, "quadprog")
    _check_run(traj, case.spec)
    assert np.all(traj.records["status"] == "optimal")
    assert traj.records["h_s"].max() <= 1e-3


def test_fxt_settles_within_its_bound_on_seed_acc():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 26.0, "horizon": 6.0})[0]
    ctrl = make_controller(case, "fxt_clf_cbf", "quadprog")
    traj = run_case(case, "fxt_clf_cbf", "quadprog", controller=ctrl)
    settle = traj.t[np.flatnonzero(traj.records["h_g"] <= 0.01)[0]]
    assert settle <= ctrl.method.settling_bound() == pytest.approx(5.0)
