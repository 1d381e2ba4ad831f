"""``verify`` labels safety findings avoidable / unavoidable / undecided from the viability kernel (issue 29).

The labels are checked against an independent braking run (scipy, ``tests/test_viability.py``), never
against the grid alone. The seeded faults are written on the public Method API: a ``clf_cbf`` subclass
that switches its CBF row off wherever the kernel says safety is possible (flagged avoidable), and its
twin that switches it off only where the kernel says no input can keep the state safe (flagged
unavoidable, and correct wherever safety is possible).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np
import pytest
from test_viability import braking_max_h

from ptzcbf_bench.methods.clf_cbf import CLFCBF
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.scenario import InitialSet
from ptzcbf_bench.verify import ground_truth
from ptzcbf_bench.verify.jobs import verify
from ptzcbf_bench.verify.pytest_plugin import _expected
from ptzcbf_bench.viability import kernel_for_case

LABELS = ("[avoidable]", "[unavoidable]", "[undecided]")

# -- fast: the machinery -----------------------------------------------------------------------


def test_signatures_and_modes(monkeypatch):
    assert ground_truth.labelled_signature("zero-order hold", "avoidable") == "zero-order hold [avoidable]"
    assert ground_truth.labelled_signature("", "undecided") == "[undecided]"
    monkeypatch.setenv(ground_truth.ENV, "sometimes")
    with pytest.raises(Exception, match="expected one of auto, on, off"):
        ground_truth.mode()
    monkeypatch.delenv(ground_truth.ENV)
    assert ground_truth.mode() == "auto"


def test_an_unlabelled_expected_signature_matches_every_label():
    assert _expected("assumption2 fails [unavoidable]", ("assumption2 fails",))
    assert _expected("assumption2 fails [unavoidable]", ("assumption2 fails [unavoidable]",))
    # known findings all unavoidable: an avoidable one is new
    assert not _expected("assumption2 fails [avoidable]", ("assumption2 fails [unavoidable]",))
    assert not _expected("method infeasible: rows ['a']", ("method infeasible: rows ['b']",))


def test_without_a_cached_kernel_findings_are_unlabelled_and_the_verdict_says_why(tmp_path, monkeypatch):
    monkeypatch.setenv("PTZCBF_BENCH_VIABILITY_DIR", str(tmp_path))
    monkeypatch.setenv(ground_truth.ENV, "auto")
    v = verify(["pt_zcbf"], ["acc_seed_4_2"], ["qp_feasible"], settings="ci")[0]
    assert v.verdict == "fails"
    assert not any(s.endswith(LABELS) for s in v.signatures) and all("ground_truth" not in f for f in v.findings)
    assert "ptzcbf-bench viability --scenario acc_seed_4_2" in v.statistics["ground_truth"]["note"]


class _RuleKernel:
    """A stand-in kernel: avoidable where ``D > 12`` m, unavoidable below (no grid: the mechanism only)."""

    key, names = "rule", ("v_f", "v_l", "D")

    def query(self, x):
        from ptzcbf_bench.viability import GroundTruth

        v = float(x[2]) - 12.0
        return GroundTruth("avoidable" if v > 0 else "unavoidable", v, 0.0, abs(v))


def test_control_sharing_findings_are_split_by_label_in_the_search(monkeypatch):
    """control_sharing runs its own survey and search: the label joins the signature there too, so each label
    gets its own finding (and its own restricted search), with the value and margin in the JSON and the cause."""
    import ptzcbf_bench.viability as viability

    monkeypatch.setenv(ground_truth.ENV, "auto")
    monkeypatch.setattr(viability, "kernel_for_case", lambda case, compute=False, progress=None: _RuleKernel())
    v = verify(["pt_zcbf"], ["acc_seed_4_2"], ["control_sharing"], settings="ci")[0]
    assert v.verdict == "fails"
    by_label = {f["ground_truth"]["label"]: f for f in v.findings}
    assert set(by_label) == {"avoidable", "unavoidable"}, v.signatures
    for label, f in by_label.items():
        assert f["signature"] == f"best input at input_lower [{label}]"
        D = f["counterexample"]["state"][2]
        assert (D > 12.0) == (label == "avoidable"), (label, D)
        assert f["ground_truth"]["value"] == pytest.approx(D - 12.0)
        assert f["ground_truth"]["margin"] == pytest.approx(abs(D - 12.0))
        assert f"ground truth: {label} (V = " in f["cause"]
    # the survey's counts are per labelled signature, so the statistics name both
    assert set(v.statistics["findings"]) == {f["signature"] for f in v.findings}
    assert v.statistics["ground_truth"]["labels"] == {"avoidable": 1, "unavoidable": 1}
    # an avoidable Assumption 2 failure beside known unavoidable ones is a new finding for the pytest plugin
    assert not _expected(by_label["avoidable"]["signature"], ("best input at input_lower [unavoidable]",))


# -- slow: with the default-grid ACC kernel ------------------------------------------------------
@pytest.fixture(scope="module")
def acc_kernel(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PTZCBF_BENCH_VIABILITY_DIR", str(tmp_path_factory.mktemp("gt_cache")))
        mp.setenv(ground_truth.ENV, "auto")
        GATE["kernel"] = kernel_for_case(registry().scenario("acc_seed_4_2").cases()[0])
        yield GATE["kernel"]
        GATE.clear()


GATE: dict[str, Any] = {}


class DropWhereViable(CLFCBF):
    """Fault: the CBF row is switched off (``b = +inf``) wherever the kernel says ``V >= 0`` (safety possible)."""

    name: ClassVar[str] = "gt_drop_where_viable"
    WHERE: ClassVar[str] = "viable"

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        X = np.asarray(x, dtype=np.float64)  # a symbolic trace stops here: the run keeps the Python build
        value, bound, _ = GATE["kernel"].evaluate(X.reshape(-1, X.shape[-1]))
        drop = ((value >= 0) if self.WHERE == "viable" else (value < -bound)).reshape(X.shape[:-1])
        i = self.row_names.index(self.cbf_row)
        b = np.array(b, dtype=np.float64, copy=True)
        b[..., i] = np.where(drop, np.inf, b[..., i])
        return q, A, b


class DropWhereDoomed(DropWhereViable):
    """Twin: the CBF row is switched off only where the kernel says no input keeps the state safe (``V < -bound``)."""

    name: ClassVar[str] = "gt_drop_where_doomed"
    WHERE: ClassVar[str] = "doomed"


# Starts v_f in [26, 30] m/s, D in [48, 60] m behind a 10 m/s leader: in S_s, but no braking keeps h_s <= 0.
DOOMED = dataclasses.replace(
    registry().scenario("acc_seed_4_2"),
    name="acc_gt_doomed",
    initial_set=InitialSet(box={"v_f": (26.0, 30.0), "D": (48.0, 60.0)}),
)


def _x0(f: dict[str, Any]) -> np.ndarray:
    return np.asarray(f["counterexample"]["parameters"]["x0"], dtype=np.float64)


@pytest.mark.slow
def test_sec_4_2_violation_is_avoidable_and_assumption_2_failures_unavoidable(acc_kernel):
    """pt_zcbf's Sec. 4.2 violation starts where full braking keeps it safe; its infeasible QPs at v_l = 0 do not."""
    case = registry().scenario("acc_seed_4_2").cases()[0]
    vs = {
        v.property: v
        for v in verify(["pt_zcbf"], ["acc_seed_4_2"], ["forward_invariance", "qp_feasible"], settings="ci")
    }
    fi = vs["forward_invariance"]
    assert fi.verdict == "fails" and fi.findings
    for f in fi.findings:
        gt = f["ground_truth"]
        assert gt["label"] == "avoidable" and f["signature"].endswith("[avoidable]"), f["signature"]
        assert gt["margin"] > 0 and gt["value"] > gt["bound"]
        assert braking_max_h(case, _x0(f)) <= 0.0  # the independent check: full braking keeps x0 safe
        pnr = gt["point_of_no_return"]
        assert pnr is not None and pnr["last_avoidable_t"] < pnr["t"] < pnr["first_h_s_positive_t"]
        # bracketed independently: full braking still saves the last avoidable state (the violation is small,
        # 0.3 m, so the run may never get outside the kernel by more than the grid's error)
        assert braking_max_h(case, np.asarray(pnr["last_avoidable_state"])) <= 0.0
        if pnr["first_unavoidable_state"] is not None:
            assert braking_max_h(case, np.asarray(pnr["first_unavoidable_state"])) > 0.0
        assert "ground truth: avoidable" in f["cause"] and "point of no return" in f["cause"]
    assert fi.statistics["ground_truth"]["kernels"] == [acc_kernel.key]
    qp = vs["qp_feasible"]
    unavoidable = [f for f in qp.findings if f.get("ground_truth", {}).get("label") == "unavoidable"]
    assert unavoidable, qp.signatures
    for f in unavoidable:
        x = np.asarray(f["counterexample"]["state"])
        assert x[1] < 1.0  # the leader (nearly) stopped
        assert braking_max_h(case, x) > 0.0


@pytest.mark.slow
def test_assumption_2_failures_at_a_stopped_leader_are_unavoidable(acc_kernel):
    """control_sharing's findings on the seed ACC: every decided one is unavoidable, at a (nearly) stopped leader,
    and a braking simulation independent of the grid confirms it: full braking from that state still violates."""
    case = registry().scenario("acc_seed_4_2").cases()[0]
    v = verify(["pt_zcbf"], ["acc_seed_4_2"], ["control_sharing"], settings="ci")[0]
    assert v.verdict == "fails" and v.findings
    labels = [f["ground_truth"]["label"] for f in v.findings]
    assert "unavoidable" in labels and "avoidable" not in labels, v.signatures
    for f in v.findings:
        gt, x = f["ground_truth"], np.asarray(f["counterexample"]["state"])
        assert f["signature"].endswith(f"[{gt['label']}]") and gt["kernel"] == acc_kernel.key
        assert x[1] < 1.0  # the leader (nearly) stopped
        if gt["label"] == "unavoidable":
            assert gt["margin"] > 0 and gt["value"] < -gt["bound"]
            assert braking_max_h(case, x) > 0.0  # the independent check
            assert "no admissible input keeps the state safe" in f["cause"]
        else:  # undecided: within the grid's error of the boundary, and braking says it is close
            assert gt["margin"] <= 0 and abs(braking_max_h(case, x)) <= gt["bound"]


@pytest.mark.slow
def test_seeded_fault_is_avoidable_and_its_twin_unavoidable(acc_kernel):
    case = registry().scenario("acc_seed_4_2").cases()[0]
    fault = verify([DropWhereViable], ["acc_seed_4_2"], ["forward_invariance"], settings="ci")[0]
    assert fault.verdict == "fails"
    assert "safety row switched off [avoidable]" in fault.signatures, fault.signatures
    for f in fault.findings:
        assert f["ground_truth"]["label"] == "avoidable"
        assert braking_max_h(case, _x0(f)) <= 0.0
    # the twin is correct wherever safety is possible: clf_cbf's verdict on the seed's initial set
    twin = verify([DropWhereDoomed], ["acc_seed_4_2"], ["forward_invariance"], settings="ci")[0]
    assert twin.verdict == "holds", twin.summary()
    # ... and fails only from starts no input can save
    doomed = verify([DropWhereDoomed], [DOOMED], ["forward_invariance"], settings="ci")[0]
    assert doomed.verdict == "fails"
    labels = [f["ground_truth"]["label"] for f in doomed.findings]
    assert "unavoidable" in labels and "avoidable" not in labels, doomed.signatures
    for f in doomed.findings:
        if f["ground_truth"]["label"] == "unavoidable":
            assert braking_max_h(case, _x0(f)) > 0.0


@pytest.mark.slow
def test_verify_cli_takes_ground_truth(tmp_path, monkeypatch):
    import json

    from ptzcbf_bench.cli import main

    monkeypatch.setenv(ground_truth.ENV, "auto")  # restored afterwards (the CLI sets it for its workers)
    monkeypatch.setenv("PTZCBF_BENCH_VIABILITY_DIR", str(tmp_path / "cache"))
    out = tmp_path / "v.json"
    argv = ["verify", "--method", "pt_zcbf", "--scenario", "acc_seed_4_2", "--property", "qp_feasible"]
    assert main([*argv, "--ground-truth", "off", "--out", str(out)]) == 0
    v = json.loads(out.read_text())
    v = v["verdicts"][0] if isinstance(v, dict) else v[0]
    assert "ground_truth" not in v["statistics"]
    assert main([*argv, "--ground-truth", "auto", "--out", str(out)]) == 0
    v = json.loads(out.read_text())
    v = v["verdicts"][0] if isinstance(v, dict) else v[0]
    assert "no viability kernel in the cache" in v["statistics"]["ground_truth"]["note"]


def test_qp_feasible_findings_are_judged_by_their_own_state(monkeypatch):
    """qp_feasible's findings carry the label of their own state (never of a run's start), with the value and margin,
    split by label as control_sharing's are (the seed's runs have no rejected step, so these are sampled states)."""
    import ptzcbf_bench.viability as viability

    monkeypatch.setenv(ground_truth.ENV, "auto")
    monkeypatch.setattr(viability, "kernel_for_case", lambda case, compute=False, progress=None: _RuleKernel())
    v = verify(["pt_zcbf"], ["acc_seed_4_2"], ["qp_feasible"], settings="ci")[0]
    assert v.verdict == "fails" and v.findings
    for f in v.findings:
        gt = f["ground_truth"]
        D = f["counterexample"]["state"][2]
        assert gt["judged"] == "state" and gt["value"] == pytest.approx(D - 12.0)
        assert f["signature"].endswith(f"[{gt['label']}]") and f"ground truth: {gt['label']}" in f["cause"]
        assert "point_of_no_return" not in gt
    assert {f["ground_truth"]["label"] for f in v.findings} == {"avoidable", "unavoidable"}
