"""Falsification by optimisation: finds known violations within budget, counts honestly, stays in the set."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.scenario import InitialSet
from ptzcbf_bench.model.scenario_toml import load_scenario
from ptzcbf_bench.verify.falsify import OPTIMIZERS, batch_margin, falsify, per_run_margin

RARE = Path(__file__).resolve().parents[1] / "benchmarks" / "scenarios" / "acc_4_3_rare.toml"
# the seed ACC with a 3-D set: v_f(0), D(0) and C_delta (S_s cuts the box: 1.82 v_f <= D)
SC = replace(
    registry().scenario("acc_seed_4_3"),
    initial_set=InitialSet(box={"v_f": (14.0, 30.0), "D": (30.0, 60.0)}, params={"C_delta": (0.0, 40.0)}),
)


def corner_margin(calls: list[int] | None = None):
    """Analytic margin, negative only in a thin strip (about 3e-4 of the set): h_s(x0) near 0, C_delta near 40."""

    def margin(p):
        v_f, _, D = p["x0"]
        assert 1.82 * v_f - D <= 0.0, "a point outside S_s was simulated"
        return (D - 1.82 * v_f) / 5.0 + (40.0 - p["C_delta"]) / 40.0 - 0.05

    fn = per_run_margin(margin)

    def counted(points):
        if calls is not None:
            calls.append(len(points))
        return fn(points)

    return counted


def test_finds_a_rare_corner_within_budget():
    calls: list[int] = []
    res = falsify(SC, corner_margin(calls), budget=300, seed=0)
    assert res.falsified and res.first_counterexample is not None and res.first_counterexample <= 300
    assert res.best_margin < 0 and res.best_point is not None
    assert [e.index for e in res.evaluations] == list(range(1, res.simulations + 1))
    assert sum(calls) == res.simulations <= 300  # every simulation recorded, none beyond the budget
    first = res.evaluations[res.first_counterexample - 1]
    assert first.margin < 0 and all(e.margin >= 0 for e in res.evaluations[: res.first_counterexample - 1])
    assert SC.in_initial_set([e.point for e in res.evaluations]).all()
    assert res.rejected > 0  # S_s cut the box: candidates outside were not simulated
    assert res.names == ["x0.v_f", "x0.D", "C_delta"]
    # uniform sampling hits the strip in 300 draws with probability 8%: the search is guided
    rnd = falsify(SC, corner_margin(), budget=300, seed=0, optimizer="uniform_random")
    assert not rnd.falsified


@pytest.mark.parametrize("optimizer", OPTIMIZERS)
def test_the_budget_is_spent_exactly_when_nothing_fails(optimizer):
    calls: list[int] = []
    res = falsify(SC, per_run_margin(lambda p: 1.0 + p["C_delta"]), budget=40, seed=1, optimizer=optimizer)
    assert not res.falsified and res.first_counterexample is None
    assert res.simulations == 40 == len(res.evaluations) and res.best_margin >= 1.0
    assert res.best_margin == min(e.margin for e in res.evaluations)
    assert "no counterexample in 40 simulations" in res.summary()
    res2 = falsify(SC, corner_margin(calls), budget=25, seed=1, optimizer=optimizer, stop_at_first=False)
    assert res2.simulations == 25 == sum(calls)


def test_same_seed_same_search_and_seeds_go_first():
    a = falsify(SC, corner_margin(), budget=60, seed=3)
    b = falsify(SC, corner_margin(), budget=60, seed=3)
    assert [e.point for e in a.evaluations] == [e.point for e in b.evaluations]
    seeds = [{"x0": (29.9, 10.0, 55.0), "C_delta": 39.9}, {"x0": (15.0, 10.0, 59.0), "C_delta": 1.0}]
    c = falsify(SC, corner_margin(), budget=60, seed=3, seeds=seeds[::-1])
    assert c.evaluations[0].point["C_delta"] == 1.0 and c.evaluations[1].point["C_delta"] == 39.9
    d = falsify(SC, corner_margin(), budget=60, seed=3, seeds=[{"x0": (28.0, 10.0, 51.0), "C_delta": 39.0}])
    assert d.first_counterexample == 1 and d.simulations == 1
    assert d.to_dict()["best_point"]["x0"] == [28.0, 10.0, 51.0]


def test_nan_margins_count_as_counterexamples():
    res = falsify(SC, per_run_margin(lambda p: float("nan")), budget=10, seed=0)
    assert res.first_counterexample == 1 and res.best_margin == -np.inf


def test_bad_arguments():
    m = corner_margin()
    with pytest.raises(InvalidArgument, match="optimizer"):
        falsify(SC, m, optimizer="cma-es")
    with pytest.raises(InvalidArgument, match="budget"):
        falsify(SC, m, budget=0)
    with pytest.raises(InvalidArgument, match="no initial set"):
        falsify(replace(SC, initial_set=None), m)
    with pytest.raises(InvalidArgument, match="margins"):
        falsify(SC, lambda pts: [0.0], budget=20)


def test_batch_and_single_runs_agree_and_a_real_violation_is_found():
    sc = load_scenario(RARE)
    margin = batch_margin(sc, "pt_zcbf")
    pts = [
        {"x0": (30.0, 9.13, 140.9), "C_delta": 39.4},  # a known violation (max h_s = 0.13 m)
        {"x0": (30.0, 10.0, 150.0), "C_delta": 20.0},
        {"x0": (30.0, 10.5, 155.0), "C_delta": 5.0},
        {"x0": (30.0, 9.5, 145.0), "C_delta": 35.0},
    ]
    batched = np.asarray(margin(pts))  # one batch of 4
    single = np.array([margin([p])[0] for p in pts])  # fast engine, one by one
    np.testing.assert_allclose(batched, single, rtol=0, atol=1e-9)
    assert batched[0] < 0 and np.all(batched[1:] > 0)
    res = falsify(sc, margin, budget=300, seed=0)
    assert res.falsified and res.first_counterexample <= 300
    assert res.best_point["x0"][1] < 9.3 and res.best_point["C_delta"] > 35.0  # the rare corner


def test_evaluation_margin_follows_failed():
    from types import SimpleNamespace

    from ptzcbf_bench.verify.falsify import OUTSIDE, evaluation_margin

    evs = {
        1.0: SimpleNamespace(failed=True, value=2.0, threshold=1.0),
        2.0: SimpleNamespace(failed=False, value=0.5, threshold=1.0),
        3.0: SimpleNamespace(failed=True, value=0.5, threshold=1.0),  # the check's own judgement wins
        4.0: None,
    }
    m = evaluation_margin(lambda p: evs[p["k"]])([{"k": k} for k in (1.0, 2.0, 3.0, 4.0)])
    assert m[0] == -1.0 and m[1] == 0.5 and m[2] < 0 and m[3] == OUTSIDE


# -- corners first, whatever the population (issue 27) ---------------------------------------------
SC4 = replace(
    registry().scenario("acc_seed_4_3"),
    initial_set=InitialSet(
        box={"v_f": (14.0, 30.0), "v_l": (9.0, 11.0), "D": (60.0, 80.0)}, params={"C_delta": (0.0, 40.0)}
    ),
)


def corner4_margin(calls: list[int] | None = None):
    """4-D: negative only near the vertex (v_f, v_l, D, C_delta) = (30, 9, 60, 40), in 0.1^4 / 24 = 4e-6 of the box."""

    def margin(p):
        v_f, v_l, D = p["x0"]
        return (30.0 - v_f) / 16.0 + (v_l - 9.0) / 2.0 + (D - 60.0) / 20.0 + (40.0 - p["C_delta"]) / 40.0 - 0.1

    fn = per_run_margin(margin)

    def counted(points):
        if calls is not None:
            calls.append(len(points))
        return fn(points)

    return counted


def test_vertices_first_in_4d_where_they_do_not_fit_the_population():
    calls: list[int] = []
    res = falsify(SC4, corner4_margin(calls), budget=300, seed=0)
    assert res.names == ["x0.v_f", "x0.v_l", "x0.D", "C_delta"]
    assert "vertices of the 4-D box first: all 16" in res.design and "population 12" in res.design
    assert calls[0] == 16  # the vertex stage: one batch of the 16 vertices, before any optimiser
    first16 = {(*e.point["x0"], e.point["C_delta"]) for e in res.evaluations[:16]}
    assert first16 == {
        (a, b, c, d) for a in (14.0, 30.0) for b in (9.0, 11.0) for c in (60.0, 80.0) for d in (0.0, 40.0)
    }
    assert res.falsified and res.first_counterexample <= 16
    assert res.to_dict()["design"] == res.design
    # without the stage (what the falsifier did from 4-D on before): a Latin hypercube start
    lhs = falsify(SC4, corner4_margin(), budget=300, seed=0, vertices=False)
    assert lhs.design.startswith("no vertex stage") and (lhs.first_counterexample or 301) > 16


def test_vertex_stage_is_not_simulated_twice():
    """The optimiser's first population holds the best vertices already simulated: they cost nothing again."""
    res = falsify(SC4, per_run_margin(lambda p: 1.0 + p["C_delta"]), budget=80, seed=2)
    pts = [(*e.point["x0"], e.point["C_delta"]) for e in res.evaluations]
    assert res.simulations == 80 == len(pts)
    assert len(set(pts[:16])) == 16 and not set(pts[:16]) & set(pts[16:])
    assert "holding the best 5 vertices" in res.design


def test_vertex_sample_when_there_are_too_many():
    from ptzcbf_bench.verify.falsify import vertex_sample

    lo, hi = np.zeros(10), np.arange(1.0, 11.0)
    V = vertex_sample(lo, hi, 75, seed=3)
    assert V.shape == (75, 10) and len({tuple(v) for v in V}) == 75
    assert np.array_equal(V[0], lo) and np.array_equal(V[1], hi)
    assert np.all(np.isin(V - lo, [0.0]) | np.isin(V - hi, [0.0]))
    assert np.array_equal(V, vertex_sample(lo, hi, 75, seed=3))
    assert vertex_sample(lo[:3], hi[:3], 75, seed=3).shape == (8, 3)  # all of them when they fit
    d3 = replace(
        SC4, initial_set=InitialSet(box={"v_f": (14.0, 30.0), "v_l": (9.0, 11.0), "D": (60.0, 80.0)}, params={})
    )
    res = falsify(d3, per_run_margin(lambda p: 1.0), budget=60, seed=0, vertex_budget=5)
    assert "vertices of the 3-D box in the first population" in res.design  # 8 fit in a population of 9
    res = falsify(SC4, per_run_margin(lambda p: 1.0), budget=60, seed=0, vertex_budget=6)
    assert "6 of the 16 (a seeded sample" in res.design and res.simulations == 60
