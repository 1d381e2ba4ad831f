"""Cause signatures of control_sharing, slack_sign, sampled_data_gap, settling_bound, solution_continuity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from properties.control_sharing import sharing_signature
from properties.sampled_data_gap import gap_signature
from properties.settling_bound import settling_signature
from properties.slack_sign import slack_signature
from properties.solution_continuity import jump_signature
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.spec import InputSet


def _box() -> InputSet:
    return InputSet.box([-1.0], [2.0])


def test_control_sharing_names_the_bound_or_the_degenerate_case():
    U = _box()
    lower = sharing_signature(U, np.array([-1.0]), np.array([3.0]))
    upper = sharing_signature(U, np.array([2.0]), np.array([-3.0]))
    degenerate = sharing_signature(U, np.array([0.0]), np.array([0.0]))
    assert degenerate == "L_g h_s = 0 (degenerate)"
    assert lower.startswith("best input at ") and upper.startswith("best input at ")
    assert len({lower, upper, degenerate}) == 3
    assert sharing_signature(U, np.array([0.5]), np.array([1e-3])) == "best input inside U"


def test_slack_sign_names_what_binds():
    sat = slack_signature("delta1", ["input_upper", "clf"])
    safety = slack_signature("delta1", ["safety"])
    free = slack_signature("delta1", [])
    assert sat == "delta1 > 0: input saturated (input_upper)"
    assert safety == "delta1 > 0: safety row active" and free == "delta1 > 0: no input bound active"


def test_sampled_data_gap_names_growth_against_the_limit():
    tol = 1e-6
    persists = gap_signature([0.3, 0.29, 0.285], 0.28, 1.0, tol)
    vanishes = gap_signature([0.01, 0.004, 0.001], -0.002, 1.0, tol)
    finer = gap_signature([-0.01, 0.002, 0.004], 0.006, 1.0, tol)
    slow = gap_signature([-0.1, -0.05, -0.03], -0.01, math.nan, tol)
    assert persists == "violation persists as dt -> 0" and vanishes == "violation vanishes as dt -> 0"
    assert finer == "violation only at finer dt"
    assert slow == "no violation: max h_s converges slowly, no fitted order"


def test_settling_bound_names_the_bound_exceeded():
    assert settling_signature(math.inf, 0.3) == "never settles"
    assert settling_signature(4.0, None) == settling_signature(4.0, 0.0) == "after T_bar(0)"
    assert settling_signature(4.0, 0.2) == "after T_bar(delta1)"


def test_solution_continuity_names_the_rows_whose_activity_changes():
    base = {"rows_off_left": [], "rows_off_right": [], "rows_data_jump": [], "cost_jumps": False}
    switch = jump_signature({**base, "rows_off_left": ["stability"], "tight_left": [], "tight_right": []})
    data = jump_signature({**base, "rows_data_jump": ["safety"], "tight_left": [], "tight_right": []})
    active = jump_signature({**base, "tight_left": ["input_upper", "safety"], "tight_right": ["safety"]})
    assert switch == "rows switched off: ['stability']"
    assert data == "QP data jump: rows ['safety']"
    assert active == "active set change: rows ['input_upper']"


@pytest.mark.parametrize(
    ("method", "scenario", "signature"),
    [
        ("clf_cbf", "acc_seed_4_2", "best input at input_lower"),
        ("pt_zcbf", "pendulum_angle_limit", "L_g h_s = 0 (degenerate)"),
    ],
)
def test_control_sharing_verdicts_carry_their_signature(method, scenario, signature):
    v = registry().get("properties", "control_sharing")(method, scenario, settings="ci")
    assert v.verdict == "fails"
    assert v.signatures[0] == signature, v.signatures
    assert v.findings[0]["cause"].startswith("Assumption 2 fails here")
