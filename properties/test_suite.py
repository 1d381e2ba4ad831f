"""The property suite: every registered property, for every registered method, on every scenario.

``pytest properties/`` runs it (``--ptzcbf-verdicts verdicts.json`` keeps the
verdicts; ``--ptzcbf-property KEY`` selects checks). A claim that does not hold
is a *finding*, not a test failure, so each test asserts that the check
machinery worked — a verdict, a counterexample and a cause when it fails, the
same counterexample again from the same seed — and then compares the verdict
with the matrix measured and reviewed below (:data:`EXPECTED`):

- expected ``fails``: the test is marked xfail with the finding (its cause);
- expected ``holds`` / ``not_applicable``: the test passes;
- a verdict that differs from the matrix fails the test (a method, a check or
  a dependency changed: review it, then update the matrix);
- a triple not in the matrix yet (a new method or scenario): a ``fails`` is
  an xfail marked *unreviewed*, anything else passes; an ``error`` always fails.
"""

from __future__ import annotations

import pytest

from ptzcbf_bench.verify.pytest_plugin import PropertyCase, assert_reproducible, assert_well_formed, property_cases

# Measured with the ci profile and quadprog (ptzcbf-bench verify --method pt_zcbf
# --scenario acc_seed_4_2 --scenario acc_seed_4_3); the causes are in the verdicts.
_PT_ZCBF_ACC = {
    "qp_feasible": "fails",  # infeasible on h_s = 0 where Assumption 2 fails (Lemma 3's boundary case)
    "input_bounds": "holds",
    "convergence_by_T": "holds",
    "slack_sign": "fails",  # delta1* > 0 wherever the stability row binds (Theorem 3's premise)
    "control_sharing": "fails",  # min over U of dh_s/dt > 0 on h_s = 0 once v_f - v_l > ~4.6 m/s
    "solution_continuity": "fails",  # z* jumps at h_s = s_bar (the safety-priority switch)
    "kkt_residuals": "holds",
    "settling_bound": "not_applicable",
}
EXPECTED: dict[tuple[str, str], dict[str, str]] = {
    ("pt_zcbf", "acc_seed_4_2"): {
        **_PT_ZCBF_ACC,
        "forward_invariance": "fails",  # max h_s = +0.28..+0.43 m for every v_f(0): input saturated
        "sampled_data_gap": "fails",  # max h_s moves ~0.03 m between dt and dt/4; ~+0.28 persists
    },
    ("pt_zcbf", "acc_seed_4_3"): {
        **_PT_ZCBF_ACC,
        "forward_invariance": "holds",  # s_bar = -20 brakes early enough: max h_s ~ -2.9 m
        "sampled_data_gap": "holds",
    },
}

CASES = property_cases()


def _expected(case: PropertyCase) -> str | None:
    return EXPECTED.get((str(case.method), str(case.scenario)), {}).get(case.key)


@pytest.mark.parametrize("ptzcbf_check", [pytest.param(c, id=c.id) for c in CASES])
def test_property(ptzcbf_check: PropertyCase) -> None:
    v = ptzcbf_check.verdict()
    assert_well_formed(v)
    assert v.verdict != "error", f"{v.summary()}\n{v.statistics.get('traceback', '')}"
    if v.verdict == "fails":
        assert_reproducible(ptzcbf_check, v)
    expected = _expected(ptzcbf_check)
    if expected is not None:
        assert v.verdict == expected, f"verdict changed from the reviewed matrix: {v.summary()}\n{v.note}"
    if v.verdict == "fails":
        tag = "finding" if expected else "unreviewed finding"
        pytest.xfail(f"{tag}: {v.summary()}")
