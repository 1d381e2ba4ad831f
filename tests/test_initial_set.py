"""Initial sets: sampling stays in the set (box, rows, ranges, S_s), x0 overrides are validated."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.scenario import InitialSet

SC = registry().scenario("acc_seed_4_2")


def test_every_builtin_scenario_declares_a_set_that_samples_inside_itself():
    reg = registry()
    for name in reg.names("scenarios"):
        sc = reg.scenario(name)
        assert sc.initial_set is not None, name
        pts = sc.sample_initial(np.random.default_rng(0), 50)
        assert len(pts) == 50 and np.all(sc.in_initial_set(pts)), name
        case = sc.cases(pts[0])[0]
        assert float(case.spec.safe.value(case.x0)) <= 0.0, name  # within S_s
        np.testing.assert_array_equal(case.x0, pts[0]["x0"])


def test_the_seed_sets_are_the_papers():
    assert SC.initial_set == InitialSet(box={"v_f": (14.0, 30.0)})
    assert SC.validity == {"D": (0.0, math.inf)} and SC.cases()[0].validity == {"D": (0.0, math.inf)}
    s43 = registry().scenario("acc_seed_4_3")
    assert s43.initial_set.params == {"C_delta": (0.0, 40.0)} and not s43.initial_set.box
    pts = SC.sample_initial(np.random.default_rng(1), 100)
    X = np.array([p["x0"] for p in pts])
    assert np.all((X[:, 0] >= 14.0) & (X[:, 0] <= 30.0)) and np.all(X[:, 1:] == [10.0, 150.0])
    assert X[:, 0].min() < 16.0 and X[:, 0].max() > 28.0  # the whole range, not the sweep grid


def test_sampling_respects_box_rows_ranges_and_the_safe_set():
    # h_s = 1.82 v_f - D <= 0 cuts the box; the row v_f + 0.05 D <= 31 cuts it again
    iset = InitialSet(
        box={"v_f": (14.0, 40.0), "D": (20.0, 80.0)}, A=((1.0, 0.0, 0.05),), b=(31.0,), params={"C_delta": (5, 6)}
    )
    sc = replace(SC, initial_set=iset)
    pts = sc.sample_initial(np.random.default_rng(2), 400)
    X = np.array([p["x0"] for p in pts])
    C = np.array([p["C_delta"] for p in pts])
    assert np.all((X[:, 0] >= 14.0) & (X[:, 0] <= 40.0) & (X[:, 2] >= 20.0) & (X[:, 2] <= 80.0))
    assert np.all(X[:, 0] + 0.05 * X[:, 2] <= 31.0) and np.all(1.82 * X[:, 0] - X[:, 2] <= 0.0)
    assert np.all((C >= 5.0) & (C <= 6.0)) and np.all(X[:, 1] == 10.0)
    # membership: each constraint on its own
    inside = {"x0": (20.0, 10.0, 60.0), "C_delta": 5.5}
    assert sc.in_initial_set([inside]).tolist() == [True]
    for bad in (
        {"x0": (20.0, 10.0, 30.0), "C_delta": 5.5},  # h_s > 0
        {"x0": (30.0, 10.0, 79.0), "C_delta": 5.5},  # the row
        {"x0": (13.0, 10.0, 60.0), "C_delta": 5.5},  # the box
        {"x0": (20.0, 10.0, 60.0), "C_delta": 7.0},  # the parameter range
        {"x0": (20.0, 10.0, 60.0)},  # the ranged parameter missing
    ):
        assert sc.in_initial_set([bad]).tolist() == [False], bad
    unsafe = replace(SC, initial_set=replace(iset, safe=False))
    assert unsafe.in_initial_set([{"x0": (20.0, 10.0, 30.0), "C_delta": 5.5}]).tolist() == [True]


def test_an_empty_set_says_so():
    sc = replace(SC, initial_set=InitialSet(box={"v_f": (30.0, 40.0), "D": (0.0, 10.0)}))  # all h_s > 0
    with pytest.raises(InvalidArgument, match="draws fell in the set"):
        sc.sample_initial(np.random.default_rng(0), 5)
    with pytest.raises(InvalidArgument, match="declares no initial set"):
        replace(SC, initial_set=None).sample_initial(np.random.default_rng(0), 5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"box": {"D": (5.0, 1.0)}}, "lo <= hi"),
        ({"box": {"D": (0.0, math.inf)}}, "finite"),
        ({"box": {"D": 3.0}}, "pair"),
        ({"params": {"C_delta": (0.0, math.nan)}}, "finite"),
        ({"A": ((1.0, 0.0, 0.0),), "b": ()}, "equal count"),
    ],
)
def test_malformed_sets_raise(kwargs, match):
    with pytest.raises(InvalidArgument, match=match):
        InitialSet(**kwargs)


def test_a_set_must_fit_its_scenario():
    with pytest.raises(InvalidArgument, match="not a parameter"):
        replace(SC, initial_set=InitialSet(params={"nope": (0.0, 1.0)}))
    with pytest.raises(InvalidArgument, match="not a state"):
        InitialSet(box={"speed": (0.0, 1.0)}).check(("v_f", "v_l", "D"), list(SC.defaults))
    with pytest.raises(InvalidArgument, match="validity"):
        replace(SC, validity={"D": (1.0, 0.0)})


def test_x0_override_replaces_every_cases_state():
    cases = SC.cases({"x0": [20.0, 9.0, 120.0]})
    assert len(cases) == len(SC.sweep_values)
    for c in cases:
        np.testing.assert_array_equal(c.x0, [20.0, 9.0, 120.0])
        assert "x0=(20, 9, 120)" in c.label
    one = SC.cases({"x0": (20.0, 9.0, 120.0), "v_f0": 14.0})
    assert len(one) == 1 and one[0].x0.tolist() == [20.0, 9.0, 120.0]
    assert "x0" not in SC.resolve({"x0": (1.0, 2.0, 3.0)})[0]


@pytest.mark.parametrize(
    ("x0", "match"),
    [
        ([20.0, 10.0], "expected 3 numbers"),
        ([20.0, 10.0, 150.0, 1.0], "expected 3 numbers"),
        ([20.0, math.nan, 150.0], "finite"),
        ([20.0, math.inf, 150.0], "finite"),
        ("abc", "sequence of numbers"),
        (3.0, "sequence of numbers"),
        ([[1.0, 2.0, 3.0]], "sequence of numbers"),
        ([1.0, "x", 2.0], "sequence of numbers"),
    ],
)
def test_x0_override_is_validated(x0, match):
    with pytest.raises(InvalidArgument, match=match):
        SC.cases({"x0": x0})
