"""Monte Carlo over the initial set and the Clopper-Pearson bound: known numbers, honest counts."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.scenario import InitialSet
from ptzcbf_bench.verify.falsify import batch_margin, per_run_margin
from ptzcbf_bench.verify.montecarlo import clopper_pearson_upper, monte_carlo


@pytest.mark.parametrize(
    ("k", "n", "conf", "expected"),
    [
        (0, 3000, 0.95, 0.000998),  # 1 - 0.05^(1/3000); the "rule of three" gives 0.001
        (0, 10, 0.95, 0.258866),  # 1 - 0.05^(1/10)
        (0, 100, 0.99, 0.045007),  # 1 - 0.01^(1/100)
        (9, 10, 0.95, 0.994884),  # 0.95^(1/10)
        (10, 10, 0.95, 1.0),
        (1, 10, 0.95, 0.394163),  # tabulated one-sided exact bound
        (5, 10, 0.95, 0.777559),
        (11, 20000, 0.95, 0.000911),
    ],
)
def test_clopper_pearson_known_values(k, n, conf, expected):
    assert clopper_pearson_upper(k, n, conf) == pytest.approx(expected, abs=2e-6)


def test_clopper_pearson_is_monotone_and_covers_the_rate():
    bounds = [clopper_pearson_upper(k, 200) for k in range(0, 201, 10)]
    assert all(a < b for a, b in itertools.pairwise(bounds))
    assert all(b >= k / 200 for b, k in zip(bounds, range(0, 201, 10)))
    assert clopper_pearson_upper(3, 100, 0.99) > clopper_pearson_upper(3, 100, 0.95)


@pytest.mark.parametrize(
    ("k", "n", "conf"), [(-1, 10, 0.95), (11, 10, 0.95), (0, 0, 0.95), (1.5, 10, 0.95), (0, 10, 1.0), (0, 10, 0.0)]
)
def test_clopper_pearson_refuses_bad_input(k, n, conf):
    with pytest.raises(InvalidArgument):
        clopper_pearson_upper(k, n, conf)


SC = replace(registry().scenario("acc_seed_4_2"), initial_set=InitialSet(box={"v_f": (14.0, 30.0), "D": (40, 150)}))


def test_monte_carlo_counts_and_bounds():
    # violation iff v_f > 28: P = 2/16 of v_f's range, independent of D (all of it in S_s for v_f <= 21.9)
    res = monte_carlo(SC, per_run_margin(lambda p: 28.0 - p["x0"][0]), 2000, seed=5, chunk=300)
    X = np.array([p["x0"] for p in res.points])
    assert res.n == 2000 == len(res.points) == res.margins.size
    assert res.violations == int(np.sum(X[:, 0] > 28.0)) and res.rate == res.violations / 2000
    assert abs(res.rate - res.violations / 2000) < 1e-12 and 0.06 < res.rate < 0.13  # 2/16 of the v_f range,
    # less where S_s (D >= 1.82 v_f) removes fast starts
    assert res.bound == pytest.approx(clopper_pearson_upper(res.violations, 2000))
    assert res.bound > res.rate
    assert np.all(1.82 * X[:, 0] - X[:, 2] <= 0) and SC.in_initial_set(res.points).all()
    assert len(res.counterexamples()) == res.violations
    assert res.statement().startswith(f"{res.violations} violations in 2000 runs; P(violation) <= ")
    again = monte_carlo(SC, per_run_margin(lambda p: 28.0 - p["x0"][0]), 2000, seed=5)
    np.testing.assert_array_equal(again.margins, res.margins)  # chunking does not change the draw


def test_a_clean_run_reads_as_a_bound():
    res = monte_carlo(SC, per_run_margin(lambda p: 1.0), 3000, seed=0)
    assert res.violations == 0 and res.bound == pytest.approx(0.000998, abs=1e-6)
    assert res.statement() == "no counterexample in 3000 runs; P(violation) <= 0.000998 (95%)"
    assert res.to_dict()["n"] == 3000


def test_through_the_batch_engine():
    sc = registry().scenario("acc_seed_4_2")  # pt_zcbf overshoots h_s = 0 by about 0.3 m from every start
    res = monte_carlo(sc, batch_margin(sc, "pt_zcbf"), 12, seed=0)
    assert res.violations == 12 and res.bound == 1.0
    assert np.all(res.margins < -0.1)


def test_bad_arguments():
    m = per_run_margin(lambda p: 1.0)
    with pytest.raises(InvalidArgument, match="positive"):
        monte_carlo(SC, m, 0)
    with pytest.raises(InvalidArgument, match="chunk"):
        monte_carlo(SC, m, 10, chunk=0)
    with pytest.raises(InvalidArgument, match="no initial set"):
        monte_carlo(replace(SC, initial_set=None), m, 10)
    with pytest.raises(InvalidArgument, match="margins"):
        monte_carlo(SC, lambda pts: [1.0], 10)
