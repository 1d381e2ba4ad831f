"""Certify through the pytest plugin: ``parametrize_with_checks(..., certify=...)`` (issue 15)."""

from __future__ import annotations

from ptzcbf_bench.verify.pytest_plugin import parametrize_with_checks, property_cases

OPTIONS = {"budget_s": 20.0, "min_width": 2.0**-6}


def _expected(case):
    if case.scenario == "acc_seed_4_2":
        return {
            "control_sharing": "Assumption 2 fails where the input bound is active (sampled)",
            "control_sharing/certify": "refuted below v_f - v_l = tau (F_r(v_f) + u_max) / M",
        }
    return {}


@parametrize_with_checks(
    ["pt_zcbf"],
    ["fig1_single_integrator", "acc_seed_4_2"],
    ["control_sharing"],
    certify=OPTIONS,
    expected_failed_checks=_expected,
)
def test_certify_cases_run_through_the_plugin(ptzcbf_check):
    v = ptzcbf_check()
    if ptzcbf_check.certify is not None:
        assert v.verdict == "proved" and v.certify is not None and v.certify["complete"]
    else:
        assert v.verdict == "holds"


def test_certify_adds_one_case_per_certifiable_property():
    cases = property_cases(
        ["pt_zcbf"], ["acc_seed_4_2"], ["control_sharing", "qp_feasible", "input_bounds"], certify=True
    )
    ids = [c.id for c in cases]
    assert ids == [
        "pt_zcbf-acc_seed_4_2-control_sharing",
        "pt_zcbf-acc_seed_4_2-qp_feasible",
        "pt_zcbf-acc_seed_4_2-input_bounds",
        "pt_zcbf-acc_seed_4_2-control_sharing-certify",
        "pt_zcbf-acc_seed_4_2-qp_feasible-certify",
    ]
    assert [c.certify for c in cases[3:]] == [{}, {}]
    assert all(c.certify is None for c in property_cases(["pt_zcbf"], ["acc_seed_4_2"], ["qp_feasible"]))
