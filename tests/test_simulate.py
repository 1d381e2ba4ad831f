"""Simulator: RK4 against analytic solutions, ZOH, time from the step index."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pytest

from ptzcbf_bench import ControlAffineSystem, InvalidArgument, ShapeError, simulate
from ptzcbf_bench.engine.simulate import n_steps, rk4_step


class Decay(ControlAffineSystem):
    """xdot = -a x + b u (scalar)."""

    name = "decay"
    state_names: ClassVar[tuple[str, ...]] = ("x",)
    input_names: ClassVar[tuple[str, ...]] = ("u",)
    default_params: ClassVar[dict[str, float]] = {"a": 0.7, "b": 2.0}

    def f(self, x):
        return -self.params["a"] * x

    def g(self, x):
        return np.full((*np.shape(x), 1), self.params["b"])


def test_rk4_is_the_classic_tableau_on_linear_odes():
    lam, dt = -1.3, 0.1
    z = lam * dt
    x1 = rk4_step(lambda t, x: lam * x, 0.0, np.array([1.0]), dt)
    assert x1[0] == pytest.approx(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24, rel=1e-15)


def test_rk4_fourth_order_against_analytic_with_zoh():
    sys_ = Decay()
    a, b, u0, x0 = 0.7, 2.0, 0.5, 3.0

    def ctrl(x, k, t):
        return np.array([u0]), {}

    errs = []
    for dt in (0.1, 0.05):
        tr = simulate(sys_, ctrl, [x0], dt=dt, horizon=2.0)
        exact = np.exp(-a * tr.t) * x0 + (1 - np.exp(-a * tr.t)) * b * u0 / a
        errs.append(np.max(np.abs(tr.x[:, 0] - exact)))
    assert errs[0] < 1e-5
    assert 12 < errs[0] / errs[1] < 20  # ~2^4: fourth order


def test_input_is_held_over_the_step_and_time_comes_from_the_index():
    sys_ = Decay()
    seen = []

    def ctrl(x, k, t):
        seen.append((k, t))
        return np.array([float(k % 2)]), {"k": k}

    dt = 0.1
    tr = simulate(sys_, ctrl, [0.0], dt=dt, horizon=1.0)
    assert [t for _, t in seen] == [k * dt for k, _ in seen]  # never accumulated
    assert len(tr) == 11 and tr.t[-1] == 10 * dt
    # step 0 held u=0 from x=0: stays exactly 0; step 1 held u=1: moves
    assert tr.x[1, 0] == 0.0 and tr.x[2, 0] > 0.0
    np.testing.assert_array_equal(tr.records["k"], np.arange(11))


def test_disturbance_enters_the_plant():
    sys_ = Decay(a=0.0)

    def ctrl(x, k, t):
        return np.array([0.0]), {}

    tr = simulate(sys_, ctrl, [0.0], dt=0.01, horizon=1.0, disturbance=lambda t, x: np.array([2.0 * t]))
    assert tr.x[-1, 0] == pytest.approx(1.0, rel=1e-12)  # integral of 2t over [0, 1]


def test_non_finite_state_stops_the_run_and_says_when():
    sys_ = Decay(a=-1e3)

    def ctrl(x, k, t):
        return np.array([0.0]), {}

    tr = simulate(sys_, ctrl, [1.0], dt=1.0, horizon=200.0)
    assert "non-finite" in tr.meta["terminated"]
    assert np.all(np.isfinite(tr.x))


def test_bad_simulation_arguments():
    sys_ = Decay()

    def ctrl(x, k, t):
        return np.array([0.0]), {}

    with pytest.raises(InvalidArgument, match=r"^dt="):
        simulate(sys_, ctrl, [0.0], dt=0.0, horizon=1.0)
    with pytest.raises(InvalidArgument, match=r"^horizon="):
        n_steps(0.3, 1.0)
    with pytest.raises(InvalidArgument, match=r"^x0="):
        simulate(sys_, ctrl, [np.inf], dt=0.1, horizon=1.0)
    with pytest.raises(ShapeError, match=r"^x0="):
        simulate(sys_, ctrl, [0.0, 1.0], dt=0.1, horizon=1.0)
    with pytest.raises(ShapeError, match="controller output"):
        simulate(sys_, lambda x, k, t: (np.zeros(2), {}), [0.0], dt=0.1, horizon=1.0)


def test_the_held_input_rhs_is_dynamics_plus_disturbance():
    from ptzcbf_bench.model.kernels import held_input_rhs

    sys_, u, x = Decay(), np.array([0.25]), np.array([1.5])
    assert np.array_equal(held_input_rhs(sys_, u)(0.3, x), sys_.dynamics(x, u))
    rhs = held_input_rhs(sys_, u, lambda t, xs: np.array([t * xs[0]]))
    assert np.array_equal(rhs(0.3, x), sys_.dynamics(x, u) + np.array([0.3 * 1.5]))
    # the generic loop's RK4 step is rk4_step over it
    tr = simulate(sys_, lambda x, k, t: (u, {}), x, dt=0.1, horizon=0.1)
    assert np.array_equal(tr.x[1], rk4_step(held_input_rhs(sys_, u), 0.0, x, 0.1))


def test_records_of_a_controller_with_its_own_keys_keep_them():
    from ptzcbf_bench import QPController, registry
    from ptzcbf_bench.engine.run import make_controller
    from ptzcbf_bench.model.record import STEP_RECORD

    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 0.5})[0]
    base = make_controller(case, "pt_zcbf", "daqp")

    class Tagged(QPController):  # adds a key: not the step-record schema, kept as it is
        def __call__(self, x, k, t):
            u, rec = super().__call__(x, k, t)
            rec["tag"] = k
            return u, rec

    tr = simulate(case.system, Tagged(base.method, base.solver), case.x0, dt=case.dt, horizon=case.horizon)
    assert tr.meta["engine"].startswith("generic")
    names = [*base.slack_names, *(f.name for f in STEP_RECORD[1:]), "tag"]
    assert list(tr.records) == names
    np.testing.assert_array_equal(tr.records["tag"], np.arange(len(tr)))
    assert tr.records["h_g"].dtype == np.float64 and tr.records["fallback"].dtype == bool
