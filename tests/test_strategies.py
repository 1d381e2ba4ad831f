"""Strategies: states really on/near/in the sets, times really around T, bounds derived, not typed."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ptzcbf_bench import SetFunction
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.systems.acc import ACC, acc_spec
from ptzcbf_bench.verify.strategies import (
    BOUNDARY_TOL,
    PROFILES,
    StateBox,
    boundary_point,
    case_states,
    derive_box,
    disturbances,
    safe_states,
    scenario_params,
    state_box,
    states_in,
    states_near_boundary,
    states_on_boundary,
    times,
    times_near,
)


def _acc():
    sc = registry().scenario("acc_seed_4_2")
    cases = sc.cases()
    return sc, cases, state_box(cases[0].system, cases)


SC, CASES, BOX = _acc()
H_S = CASES[0].spec.safe


def _circle(r: float = 1.0) -> SetFunction:
    return SetFunction(
        "circle",
        lambda x: x[..., 0] ** 2 + x[..., 1] ** 2 - r * r,
        lambda x: 2.0 * np.asarray(x, dtype=float),
    )


CIRCLE = _circle()
SQUARE = StateBox(np.array([-2.0, -2.0]), np.array([2.0, 2.0]), ("p", "q"))


def test_box_is_derived_from_the_scenario():
    assert BOX.lower.tolist() == [0.0, 0.0, 0.0]
    assert BOX.upper.tolist() == [52.0, 20.0, 300.0]
    for c in CASES:
        assert BOX.contains(c.x0)
    b = derive_box([np.array([-1.0, 0.0]), np.array([3.0, 0.0])])
    assert b.lower.tolist() == [-5.0, -1.0] and b.upper.tolist() == [7.0, 1.0]  # mixed signs: no clipping


def test_state_bounds_hook_wins():
    class Bounded(ACC):
        name: ClassVar[str] = "bounded_acc"

        def state_bounds(self) -> Any:
            return np.array([0.0, 0.0, 0.0]), np.array([40.0, 30.0, 200.0])

    box = state_box(Bounded(), [])
    assert box.upper.tolist() == [40.0, 30.0, 200.0]
    assert ACC().state_bounds() is None
    with pytest.raises(InvalidArgument, match="state_bounds"):
        state_box(ACC(), [])
    with pytest.raises(InvalidArgument):
        StateBox(np.array([1.0]), np.array([0.0]))


@given(states_on_boundary(H_S, BOX))
def test_on_boundary_is_on_the_boundary_linear(x):
    assert abs(float(H_S.value(x))) <= BOUNDARY_TOL


@given(states_on_boundary(CIRCLE, SQUARE))
def test_on_boundary_is_on_the_boundary_nonlinear(x):
    assert abs(float(CIRCLE.value(x))) <= BOUNDARY_TOL


def test_on_boundary_is_mostly_exactly_zero():
    hs: list[float] = []

    @settings(max_examples=100, database=None, derandomize=True)
    @given(states_on_boundary(H_S, BOX))
    def collect(x):
        hs.append(float(H_S.value(x)))

    collect()
    assert np.mean(np.array(hs) == 0.0) > 0.5
    assert all(BOX.contains(x, rtol=1e-6) for x in [boundary_point(H_S, np.array([20.0, 10.0, 100.0]), box=BOX)])


@given(states_near_boundary(H_S, BOX, side="inside"))
def test_near_boundary_inside(x):
    h = float(H_S.value(x))
    assert h < 0 and abs(h) <= 0.02 * BOX.scale * np.linalg.norm([1.82, 0, 1])


@given(states_near_boundary(CIRCLE, SQUARE, side="outside"))
def test_near_boundary_outside(x):
    assert 0 < float(CIRCLE.value(x)) < 1.0


@given(states_in(H_S, BOX), states_in(CIRCLE, SQUARE, strict=True))
def test_states_in_the_set(x, y):
    assert float(H_S.value(x)) <= 0
    assert float(CIRCLE.value(y)) < 0


@given(safe_states(H_S, BOX))
def test_safe_states_are_in_the_closed_set(x):
    assert float(H_S.value(x)) <= BOUNDARY_TOL


def test_boundary_point_without_a_root():
    never = SetFunction("never", lambda x: x[..., 0] ** 2 + 1.0, lambda x: 2.0 * np.asarray(x, dtype=float))
    assert boundary_point(never, np.array([0.5]), box=StateBox(np.array([-1.0]), np.array([1.0]))) is None


def test_near_T_times_straddle_T():
    T = 5.0
    seen: list[float] = []

    @settings(max_examples=200, database=None, derandomize=True)
    @given(times_near(T))
    def collect(t):
        seen.append(t)

    collect()
    arr = np.array(seen)
    assert np.all(np.abs(arr - T) <= 1e-2 * T)
    assert T in seen and math.nextafter(T, -math.inf) in seen and math.nextafter(T, math.inf) in seen
    assert np.any((arr < T) & (arr < T - 1e-9)) and np.any(arr > T + 1e-9)
    assert np.any((arr < T) & (arr > T - 1e-6))  # tiny offsets, both sides


@given(times(5.0, 20.0))
def test_times_in_range(t):
    assert 0.0 <= t <= 20.0 * (1 + 1e-2)


@given(scenario_params(SC))
def test_scenario_params_draw_the_initial_set_or_the_grid(p):
    # acc_seed_4_2 declares the paper's set: v_f(0) in [14, 30], v_l(0) = 10, D(0) = 150
    if "x0" in p:
        v_f, v_l, D = p["x0"]
        assert set(p) == {"x0"} and 14.0 <= v_f <= 30.0 and (v_l, D) == (10.0, 150.0)
        assert SC.in_initial_set([p])[0]
    else:
        assert set(p) == {"v_f0"} and p["v_f0"] in SC.sweep_values


def test_scenario_params_without_a_set_stay_in_the_sweep():
    from dataclasses import replace

    bare = replace(SC, initial_set=None)
    for p in _draw_many(scenario_params(bare), 20):
        assert set(p) == {"v_f0"} and 14.0 <= p["v_f0"] <= 30.0


def test_scenario_params_reach_the_whole_set_and_the_grid():
    from ptzcbf_bench.model.scenario import InitialSet

    wide = replace_set(SC, InitialSet(box={"v_f": (14.0, 30.0), "D": (40.0, 150.0)}, params={"C_delta": (0, 40)}))
    seen = _draw_many(scenario_params(wide), 80)
    pts = [p for p in seen if "x0" in p]
    assert pts and len(pts) < len(seen)  # both kinds are drawn
    assert all(wide.in_initial_set(pts))
    X = np.array([p["x0"] for p in pts])
    assert np.all(1.82 * X[:, 0] - X[:, 2] <= 0)  # h_s(x0) <= 0: S_s is intersected
    assert X[:, 2].min() < 80 and X[:, 0].max() > 25 and max(p["C_delta"] for p in pts) > 20


def replace_set(sc: Any, iset: Any) -> Any:
    from dataclasses import replace

    return replace(sc, initial_set=iset)


def _draw_one(strategy: Any) -> Any:
    return _draw_many(strategy, 1)[0]


def _draw_many(strategy: Any, n: int) -> list[Any]:
    out: list[Any] = []

    @settings(max_examples=n, database=None, derandomize=True)
    @given(strategy)
    def grab(v: Any) -> None:
        out.append(v)

    grab()
    return out


def test_scenario_without_sweep_gives_its_one_case():
    from dataclasses import replace

    one = replace(SC, sweep=None, sweep_values=(), initial_set=None)
    assert _draw_one(scenario_params(one)) == {}
    with pytest.raises(InvalidArgument):
        scenario_params(SC, bounds={"nope": (0.0, 1.0)})


@given(case_states(SC, where="boundary", box=BOX))
def test_case_states_boundary(e):
    overrides, x, t = e
    assert abs(float(acc_spec(ACC()).safe.value(x))) <= BOUNDARY_TOL
    assert 14.0 <= overrides["v_f0"] <= 30.0 and t >= 0


@given(disturbances([0.5, 0.0, 2.0]), st.floats(0.0, 100.0))
def test_disturbances_are_bounded(d, t):
    v = d(t, np.zeros(3))
    assert v.shape == (3,) and np.all(np.abs(v) <= np.array([0.5, 0.0, 2.0]) + 1e-12)


def test_bad_arguments_raise_invalid_argument():
    with pytest.raises(InvalidArgument, match="bound"):
        disturbances([-1.0])
    with pytest.raises(InvalidArgument, match="side"):
        _draw_one(states_near_boundary(H_S, BOX, side="up"))
    with pytest.raises(InvalidArgument, match="where"):
        _draw_one(case_states(SC, where="nowhere"))


def test_profiles():
    assert PROFILES["ci"]["derandomize"] is True and PROFILES["ci"]["deadline"] is None
    assert PROFILES["thorough"]["max_examples"] > PROFILES["ci"]["max_examples"]
