"""The added systems and scenarios: dynamics, gradients, the look-ahead point, closed-loop runs."""

from __future__ import annotations

import numpy as np
import pytest

from ptzcbf_bench import registry
from ptzcbf_bench.engine.run import run_case
from ptzcbf_bench.methods.segmented import segment_report
from ptzcbf_bench.model.system import check_system
from ptzcbf_bench.scenarios.fig1 import OBSTACLES
from ptzcbf_bench.systems.acc_ames import AmesACC
from ptzcbf_bench.systems.pendulum import InvertedPendulum
from ptzcbf_bench.systems.unicycle import Unicycle

NEW_SYSTEMS = ("acc_ames", "single_integrator", "unicycle", "double_integrator", "pendulum")
NEW_SCENARIOS = (
    "acc_ames",
    "fig1_single_integrator",
    "fig1_unicycle",
    "double_integrator_obstacle",
    "pendulum_angle_limit",
)


def fd_grad(fn, x, eps=1e-6):
    out = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = eps
        out[i] = (fn(x + e) - fn(x - e)) / (2 * eps)
    return out


@pytest.mark.parametrize("name", NEW_SYSTEMS)
def test_systems_shapes_and_probe_states(name):
    sys_ = registry().system(name)()
    check_system(sys_)
    X = sys_.sample_states()
    assert X.shape == (16, sys_.n) and np.all(np.isfinite(X))
    np.testing.assert_array_equal(X, sys_.sample_states())  # deterministic
    F, Gm = sys_.f(X), sys_.g(X)
    for i in (0, 7):
        np.testing.assert_allclose(F[i], sys_.f(X[i]))
        np.testing.assert_allclose(Gm[i], sys_.g(X[i]))


def test_dynamics_by_hand():
    ames = AmesACC()
    x = np.array([3.0, 20.0, 80.0])
    Fr = 0.1 + 5 * 20 + 0.25 * 400
    np.testing.assert_allclose(ames.dynamics(x, np.array([1650.0])), [20.0, (1650.0 - Fr) / 1650.0, 14.0 - 20.0])
    np.testing.assert_allclose(ames.resistance_input(x), [Fr])
    pend = InvertedPendulum()
    inertia = 1.0 / 3.0
    np.testing.assert_allclose(
        pend.dynamics(np.array([0.3, -1.0]), np.array([2.0])),
        [-1.0, (9.81 * np.sin(0.3) / 2 + 0.01 + 2.0) / inertia],
    )
    uni = Unicycle()
    np.testing.assert_allclose(
        uni.dynamics(np.array([0.0, 0.0, np.pi / 2]), np.array([2.0, 0.5])), [0.0, 2.0, 0.5], atol=1e-15
    )


@pytest.mark.parametrize("name", NEW_SCENARIOS)
def test_spec_gradients_match_finite_differences(name, rng):
    for over in ({}, {"stopping_decel": None}) if name == "pendulum_angle_limit" else ({},):
        case = registry().scenario(name).cases(over)[0]
        X = case.system.sample_states()[:6] + 0.01 * rng.standard_normal((6, case.system.n))
        for fn in (case.spec.goal, case.spec.safe):
            G = fn.grad(X)
            for i in range(len(X)):
                np.testing.assert_allclose(G[i], fd_grad(fn.value, X[i]), rtol=1e-5, atol=1e-6)
                if fn.hess is not None:
                    H = np.array([fd_grad(lambda z, j=j, fn=fn: fn.grad(z)[j], X[i]) for j in range(case.system.n)])
                    np.testing.assert_allclose(fn.hess(X[i]), H, atol=1e-6)


def test_unicycle_lookahead_makes_relative_degree_one():
    uni = Unicycle(lookahead=0.2)
    x = np.array([0.4, -0.3, 0.7])
    J = uni.lookahead_jacobian(x)
    np.testing.assert_allclose(J, np.array([fd_grad(lambda z, j=j: uni.lookahead_point(z)[j], x) for j in range(2)]))
    B = J @ uni.g(x)  # qdot = B u = R(theta) diag(1, l) u
    assert abs(np.linalg.det(B)) == pytest.approx(0.2)
    case = registry().scenario("fig1_unicycle").cases()[0]
    lg = case.spec.safe.grad(x) @ case.system.g(x)
    assert np.all(np.abs(lg) > 1e-3)  # both v and omega act on h_s


def test_obstacle_log_sum_exp_is_a_conservative_smooth_max(rng):
    case = registry().scenario("fig1_single_integrator").cases()[0]
    P = rng.uniform(-1.0, 5.0, size=(200, 2))
    hj = np.stack([r - np.linalg.norm(P - np.array([ox, oy]), axis=1) for ox, oy, r in OBSTACLES], axis=1)
    hs = case.spec.safe.value(P)
    assert np.all(hs >= hj.max(axis=1) - 1e-12)
    assert np.all(hs <= hj.max(axis=1) + np.log(len(OBSTACLES)) / 20.0 + 1e-12)


def test_fig1_single_integrator_meets_every_deadline_with_pt_zcbf():
    case = registry().scenario("fig1_single_integrator").cases()[0]
    traj = run_case(case, "segmented", "quadprog", on_failure="raise")
    report = segment_report(traj.t, traj.x, case.spec)
    assert [r["segment"] for r in report] == ["G1", "G2", "G3"]
    for r in report:
        assert r["met"] and r["entry_time_s"] <= r["deadline_s"], r
    assert traj.records["h_s"].max() <= 0.0
    assert np.all(np.abs(traj.u) <= 1.5 + 1e-9)


def test_fig1_unicycle_with_fxt_base():
    case = registry().scenario("fig1_unicycle").cases({"horizon": 8.0})[0]
    traj = run_case(case, "segmented", "quadprog", method_params={"base": "fxt_clf_cbf"})
    report = segment_report(traj.t, traj.x, case.spec)
    assert report[0]["met"] and report[1]["met"]  # G1 by 4 s, G2 by 8 s
    assert traj.records["h_s"].max() <= 0.0
    assert np.all(np.abs(traj.u[:, 0]) <= 1.5 + 1e-9) and np.all(np.abs(traj.u[:, 1]) <= 3.0 + 1e-9)
    assert np.all(traj.records["status"] == "optimal")


def test_double_integrator_ecbf_stays_clear_and_arrives():
    case = registry().scenario("double_integrator_obstacle").cases()[0]
    traj = run_case(case, "ecbf", "quadprog", on_failure="raise")
    assert traj.records["h_s"].max() < 0.0  # never inside the unit disc
    assert np.linalg.norm(traj.x[-1, :2] - [4.0, 0.0]) < 0.1
    assert np.all(np.abs(traj.u) <= 2.0 + 1e-9)


@pytest.mark.parametrize(("method", "over"), [("clf_cbf", {}), ("ecbf", {"stopping_decel": None})])
def test_pendulum_respects_the_angle_limit(method, over):
    case = registry().scenario("pendulum_angle_limit").cases(over)[0]
    traj = run_case(case, method, "quadprog", on_failure="raise")
    assert traj.state("theta").max() <= 0.45 + 1e-3
    assert abs(traj.x[-1, 0]) < 0.05  # back near upright
    assert np.all(np.abs(traj.u) <= 7.0 + 1e-9)
