"""The optimisation search and the Monte Carlo bound inside ``forward_invariance`` (issue 13)."""

from __future__ import annotations

import pytest

from ptzcbf_bench.methods.pt_zcbf import PTZCBF
from ptzcbf_bench.verify.context import CheckContext
from ptzcbf_bench.verify.montecarlo import clopper_pearson_upper
from ptzcbf_bench.verify.optimise import batchable, falsify_budget, monte_carlo_runs


def _verdict(method, scenario, reg=None):
    from ptzcbf_bench.model.registry import registry

    reg = reg or registry()
    return reg.get("properties", "forward_invariance")(method, scenario, settings="ci", reg=reg)


def test_holds_reads_no_counterexample_in_n_runs_with_a_clopper_pearson_bound():
    v = _verdict("pt_zcbf", "acc_seed_4_3")
    assert v.verdict == "holds"
    b = v.statistics["bound"]
    assert b["n"] == 1000 and b["violations"] == 0
    assert b["upper"] == pytest.approx(clopper_pearson_upper(0, 1000), rel=1e-12)
    assert f"no counterexample in 1000 runs; P(violation) <= {b['upper']:.3g} (95%)" in v.note
    opt = v.statistics["optimisation"]
    assert opt["simulations"] == 100 and opt["first_counterexample"] is None and opt["best_margin"] > 0


def test_the_initial_set_stages_find_what_the_hypothesis_stage_missed():
    """clf_cbf on the pendulum: the cases and the Hypothesis runs stay in S_s; the draws over the set do not."""
    from properties.forward_invariance import _eval
    from ptzcbf_bench.verify.findings import find_runs

    ctx = CheckContext("clf_cbf", "pendulum_angle_limit", settings="ci")
    hyp, _ = find_runs(ctx, lambda o: _eval(ctx, o, 1e-6, {}))
    assert hyp == []
    v = _verdict("clf_cbf", "pendulum_angle_limit")
    assert v.verdict == "fails" and v.counterexample is not None
    opt, bound = v.statistics["optimisation"], v.statistics["bound"]
    assert opt["simulations"] <= opt["budget"] == 100
    assert bound["violations"] >= 1 and bound["confirmed"]  # 1000 uniform draws meet the rare violation
    found_by = v.counterexample.details["found_by"]
    assert found_by.startswith(("optimisation (differential_evolution", "Monte Carlo over the initial set")), found_by
    assert v.counterexample.value > 1e-6  # the confirming run (quadprog) leaves S_s


def test_budgets_follow_the_profile_and_unregistered_methods_are_skipped_with_a_reason():
    ci = CheckContext("pt_zcbf", "acc_seed_4_3", settings="ci")
    thorough = CheckContext("pt_zcbf", "acc_seed_4_3", settings="thorough")
    assert (falsify_budget(ci), monte_carlo_runs(ci)) == (100, 1000)
    assert (falsify_budget(thorough), monte_carlo_runs(thorough)) == (300, 20000)
    unregistered = type("Unreg", (PTZCBF,), {"name": "not_in_the_registry"})
    why = batchable(CheckContext(unregistered, "acc_seed_4_3", settings="ci"))
    assert why is not None and "not registered" in why
