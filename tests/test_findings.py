"""Every distinct finding: grouping by cause signature, restricted searches, the verdict schema, the plugin."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import strategies as st

from ptzcbf_bench.verify.checks import _verdict
from ptzcbf_bench.verify.context import CheckContext
from ptzcbf_bench.verify.evaluation import Evaluation, Finding, Outcome, SearchStats
from ptzcbf_bench.verify.findings import find_points, merge_findings, restricted
from ptzcbf_bench.verify.pytest_plugin import (
    PropertyCase,
    PropertyFailed,
    PropertyNewFinding,
    assert_well_formed,
    parametrize_with_checks,
)
from ptzcbf_bench.verify.verdict import Verdict, read_verdicts, write_verdicts


def _ev(value: float, failed: bool, sig: str = "", at: float = 0.0) -> Evaluation:
    return Evaluation(failed, "q", float(value), 0.0, state=np.array([at]), signature=sig)


def _two_causes(x: float) -> Evaluation:
    """Fails as "low" below 0.2 and as "high" above 0.8 (value: distance into the failing band)."""
    if x < 0.2:
        return _ev(0.2 - x, True, "low", x)
    if x > 0.8:
        return _ev(x - 0.8, True, "high", x)
    return _ev(-0.1, False, "", x)


@pytest.fixture(scope="module")
def ctx() -> CheckContext:
    return CheckContext("pt_zcbf", "acc_seed_4_2", settings="ci")


def test_restricted_counts_only_its_signature():
    ev = restricted(_two_causes, "high")
    assert ev(0.9).failed and not ev(0.1).failed and not ev(0.5).failed
    assert ev(0.1).signature == "low"  # the evaluation is kept, only its failure is cleared


def test_search_stats_group_by_signature():
    s = SearchStats()
    for x in (0.05, 0.1, 0.5, 0.9):
        s.add(_two_causes(x))
    assert s.by_signature == {"low": 2, "high": 1}
    assert s.worst_by_signature["low"].value == pytest.approx(0.15)
    assert s.to_dict()["signatures"] == {"low": 2, "high": 1}


def test_find_points_gives_each_signature_its_own_counterexample(ctx):
    findings, stats = find_points(ctx, st.floats(0.0, 1.0), _two_causes)
    sigs = {f.signature: f for f in findings}
    assert set(sigs) == {"low", "high"}, stats
    assert float(sigs["low"].evaluation.state[0]) < 0.2 and float(sigs["high"].evaluation.state[0]) > 0.8
    assert all(f.count >= 1 for f in findings)
    assert stats["findings"] == {f.signature: f.count for f in findings}


def test_find_points_one_cause_one_finding(ctx):
    findings, _ = find_points(ctx, st.floats(0.0, 1.0), lambda x: _ev(x - 0.5, x > 0.5, "only"))
    assert [f.signature for f in findings] == ["only"]
    assert find_points(ctx, st.floats(0.0, 1.0), lambda x: _ev(-1.0, False))[0] == []


def test_merge_findings_adds_counts_and_orders():
    a = [Finding("zero-order hold", _ev(1, True, "zero-order hold"), 2)]
    b = [
        Finding("safety row mismatch", _ev(1, True, "safety row mismatch"), 1),
        Finding("zero-order hold", a[0].evaluation, 3),
    ]
    out = merge_findings(a, b, order=("safety row", "zero-order hold"))
    assert [f.signature for f in out] == ["safety row mismatch", "zero-order hold"]
    assert out[1].count == 5 and a[0].count == 2  # the inputs are not changed


def _fails_verdict(ctx: CheckContext) -> Verdict:
    out = Outcome(
        "fails",
        findings=[
            Finding("safety row switched off", _ev(2.0, True, "safety row switched off"), 4, "the safety row is off"),
            Finding("zero-order hold", _ev(0.5, True, "zero-order hold"), 1, "h_s grew between samples"),
        ],
        statistics={"failures": 5},
    )
    return _verdict(ctx, "forward_invariance", "claim", "ref", out, 0.0)


def test_verdict_primary_is_the_first_finding(ctx):
    v = _fails_verdict(ctx)
    assert v.signatures == ["safety row switched off", "zero-order hold"]
    assert v.cause == "the safety row is off" and v.counterexample is not None and v.counterexample.value == 2.0
    f = v.findings[0]
    assert set(f) == {"signature", "cause", "count", "counterexample", "reproduce"}
    assert f["count"] == 4 and f["reproduce"].startswith("ptzcbf-bench verify")
    assert_well_formed(v)


def test_verdict_without_findings_gets_one(ctx):
    out = Outcome("fails", counterexample=_ev(1.0, True, "x"), cause="c", statistics={"failures": 3})
    v = _verdict(ctx, "kkt_residuals", "claim", "ref", out, 0.0)
    assert v.signatures == ["x"] and v.findings[0]["count"] == 3 and v.findings[0]["cause"] == "c"
    held = _verdict(ctx, "kkt_residuals", "claim", "ref", Outcome("holds"), 0.0)
    assert held.findings == []


def test_findings_round_trip(ctx, tmp_path):
    v = _fails_verdict(ctx)
    back = Verdict.from_json(v.to_json())
    assert back.to_dict() == v.to_dict() and back.signatures == v.signatures
    path = write_verdicts(tmp_path / "verdicts.json", [v])
    _, [again] = read_verdicts(path)
    assert again.findings == json.loads(v.to_json())["findings"]
    old = {k: x for k, x in v.to_dict().items() if k != "findings"}  # a file from before the field
    assert Verdict.from_dict(old).findings == []


def test_expected_signature_marks():
    mark = parametrize_with_checks(
        ["pt_zcbf"],
        ["acc_seed_4_2"],
        ["qp_feasible", "forward_invariance"],
        expected_failed_checks={"qp_feasible:method infeasible: rows ['a']": "known", "forward_invariance": "any"},
    )
    params = {p.values[0].key: p for p in mark.args[1]}
    qp = params["qp_feasible"].values[0]
    assert qp.expected_signatures == ("method infeasible: rows ['a']",)
    assert params["qp_feasible"].marks and params["forward_invariance"].marks
    assert params["forward_invariance"].values[0].expected_signatures is None


def test_new_signature_raises(monkeypatch, ctx):
    v = _fails_verdict(ctx)
    monkeypatch.setattr(PropertyCase, "verdict", lambda self, **kw: v)
    known = ("safety row switched off", "zero-order hold")
    with pytest.raises(PropertyFailed):
        PropertyCase("pt_zcbf", "acc_seed_4_2", "forward_invariance", expected_signatures=known)()
    with pytest.raises(PropertyFailed):
        PropertyCase("pt_zcbf", "acc_seed_4_2", "forward_invariance")()  # "property": any signature
    with pytest.raises(PropertyNewFinding, match="zero-order hold"):
        PropertyCase("pt_zcbf", "acc_seed_4_2", "forward_invariance", expected_signatures=known[:1])()
