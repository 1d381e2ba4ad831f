"""Precise causes (issue 27): each property names what it measured and which part is at fault.

- ``kkt_residuals``: the part of a solver's answer that fails (primal violation, a feasible
  point off the optimum, or the multipliers), not the largest residual ratio;
- ``input_bounds`` / ``qp_feasible``: a row of U that is loosened or tightened is said to be so
  (by how much), not "missing";
- ``sampled_data_gap``: the quantity, the rule and ``max h_s`` per dt with whether it is inside S_s;
- the daqp finding: the replay file of a QP that real daqp calls infeasible, which is feasible.
"""

from __future__ import annotations

import sys
from fractions import Fraction
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from ptzcbf_bench.methods.pt_zcbf import PTZCBF
from ptzcbf_bench.model.qp import QP, Tolerance, residuals
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.verify.context import CheckContext
from ptzcbf_bench.verify.core import verify
from ptzcbf_bench.verify.evaluation import Evaluation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from properties.input_bounds import describe_rows, input_row_status  # noqa: E402
from properties.kkt_residuals import PARTS, answer_diagnosis  # noqa: E402
from properties.sampled_data_gap import _cause as gap_cause  # noqa: E402
from properties.sampled_data_gap import richardson, richardson_fit  # noqa: E402

TOL = Tolerance()


# -- kkt_residuals: which part of the answer ---------------------------------------------------
def box_qp() -> QP:
    """``min 1/2 |z|^2 - z_0`` s.t. ``z_0 <= 0.5``, ``z_1 <= 2``: optimum ``(0.5, 0)``, multiplier 0.5 on row 0."""
    return QP(np.eye(2), np.array([-1.0, 0.0]), np.eye(2), np.array([0.5, 2.0]), ["a", "b"], ["cap", "far"])


def test_diagnosis_names_the_part_that_is_wrong():
    qp = box_qp()
    z, y = np.array([0.5, 0.0]), np.array([0.5, 0.0])
    assert residuals(qp, z, y, TOL).passed and answer_diagnosis(qp, z, y, TOL)["part"] == "none"
    # the point moved across the active row: infeasible (the dual residual comes along with it)
    d = answer_diagnosis(qp, z + 1e-3, y, TOL)
    assert d["part"] == PARTS[0] == "primal violation" and d["row"] == "cap"
    # scaled by 1 + max(|b|, |A| |z|) = 1.501
    assert d["components"]["dual"] > 1 and d["primal_rel"] == pytest.approx(1e-3 / 1.501, rel=1e-9)
    # moved inside the set: feasible, but no multipliers >= 0 make it stationary
    d = answer_diagnosis(qp, np.array([0.4, 0.0]), y, TOL)
    assert d["part"] == "primal not optimal" and d["primal_rel"] == 0.0 and d["stationarity_rel"] > 1e-2
    # the point is the optimum, the multipliers are flipped
    d = answer_diagnosis(qp, z, -y, TOL)
    assert d["part"] == "multipliers" and {"dual", "dual_sign"} <= set(d["components"])
    # no multipliers given: only the point is judged
    assert answer_diagnosis(qp, z, None, TOL)["part"] == "none"


def test_sign_violation_is_scaled_as_the_check_scales_it():
    """Multipliers slightly negative against a large scale: the check passes them, so kkt_residuals must too."""
    from properties.kkt_residuals import _sign_rel, residual_ratio

    H = np.diag([1e6, 1e6])
    qp = QP(H, np.array([-1e6, 0.0]), np.eye(2), np.array([0.5, 2.0]), ["a", "b"], ["cap", "far"])
    z, y = np.array([0.5, 0.0]), np.array([5e5, -1e-3])  # y on the inactive row 'far' slightly negative
    r = residuals(qp, z, y, TOL)
    assert r.passed and r.dual_sign / TOL.dual == pytest.approx(100.0)  # unscaled: 100 x the tolerance
    vec = np.array([r.primal_rel, r.dual_rel, r.gap_rel, _sign_rel(qp, z, y, r.dual_sign)])
    assert residual_ratio(vec, TOL)[0] <= 1.0  # scaled: within it, as the check says
    y[1] = -1e3  # now beyond the scaled tolerance too: both fail
    r = residuals(qp, z, y, TOL)
    vec = np.array([r.primal_rel, r.dual_rel, r.gap_rel, _sign_rel(qp, z, y, r.dual_sign)])
    assert not r.passed and residual_ratio(vec, TOL)[0] > 1.0


@pytest.fixture(scope="module")
def mutants() -> Registry:
    from tests.mutation import mutation_registry

    return mutation_registry()


def test_rare_primal_violation_is_named_primal(mutants):
    """z + 1e-3 on 5% of the QPs: the run's worst step is a primal violation of the safety row, not a dual residual."""
    (v,) = verify(["pt_zcbf"], ["acc_seed_4_2"], ["kkt_residuals"], solver="mut_z_intermittent", reg=mutants)
    assert v.verdict == "fails"
    sigs = [f["signature"] for f in v.findings]
    assert "mut_z_intermittent: primal violation" in sigs, sigs
    cause = next(f["cause"] for f in v.findings if f["signature"].endswith("primal violation"))
    assert "primal violation: row 'safety'" in cause and "the point is not feasible" in cause
    assert "no evidence against the multipliers" in cause  # the dual residual is named as a consequence
    assert not any("dual residual" in s for s in sigs)


def test_flipped_duals_are_named_multipliers(mutants):
    (v,) = verify(["pt_zcbf"], ["acc_seed_4_2"], ["kkt_residuals"], solver="mut_duals_flipped", reg=mutants)
    assert v.verdict == "fails" and {f["signature"] for f in v.findings} == {"mut_duals_flipped: multipliers"}
    assert "the point is feasible and optimal" in v.cause and "dual_sign" in v.cause


# -- input rows: loosened / tightened / switched off / missing ---------------------------------
@pytest.fixture(scope="module")
def acc() -> tuple[Any, QP]:
    m = CheckContext("pt_zcbf", "acc_seed_4_2", settings="ci").method()
    return m, m.build(np.array([20.0, 10.0, 100.0]), 1.0)


def _edited(qp: QP, row: str, *, b: float | None = None, a: np.ndarray | None = None) -> QP:
    out = qp.copy()
    i = out.row_index(row)
    if b is not None:
        out.b[i] = b
    if a is not None:
        out.A[i] = a
    return out


def test_input_row_status(acc):
    method, qp = acc
    u_max = float(method.spec.inputs.b_u[0])
    st = input_row_status(method, qp)
    assert {n: s["status"] for n, s in st.items()} == {"input_upper": "present", "input_lower": "present"}
    assert describe_rows(st) == ""
    loose = input_row_status(method, _edited(qp, "input_upper", b=1.1 * u_max))["input_upper"]
    assert loose["status"] == "loosened" and loose["percent"] == pytest.approx(10.0)
    tight = input_row_status(method, _edited(qp, "input_lower", b=0.9 * u_max))["input_lower"]
    assert tight["status"] == "tightened" and tight["percent"] == pytest.approx(-10.0)
    assert "'input_lower' tightened by 10%" in describe_rows({"input_lower": tight})
    off = input_row_status(method, _edited(qp, "input_upper", b=np.inf))["input_upper"]
    assert off["status"] == "switched off"
    # scaled by 2 (the same half-space): present; another direction: missing
    assert (
        input_row_status(method, _edited(qp, "input_upper", b=2 * u_max, a=np.array([2.0, 0, 0])))["input_upper"][
            "status"
        ]
        == "present"
    )
    gone = input_row_status(method, _edited(qp, "input_upper", a=np.array([1.0, 1.0, 0])))["input_upper"]
    assert gone["status"] == "missing"


class LooseInput(PTZCBF):
    """PT-ZCBF whose throttle row allows 1.5 u_max (loosened, not dropped)."""

    name: ClassVar[str] = "loose_input_upper"

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        b[..., self.row_names.index("input_upper")] *= 1.5
        return q, A, b


class CappedBraking(PTZCBF):
    """PT-ZCBF whose braking row stops at 0.9 u_max (an extra cap on the input the claim does not know)."""

    name: ClassVar[str] = "capped_braking"

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        b[..., self.row_names.index("input_lower")] *= 0.9
        return q, A, b


@pytest.fixture(scope="module")
def own() -> Registry:
    r = Registry()
    for cls in (LooseInput, CappedBraking):
        r.register("methods", cls.name, cls)
    return r


@pytest.mark.slow  # ~25 s: input_bounds' Monte Carlo stage over the initial set (1,000 runs)
def test_loosened_input_row_is_not_called_missing(own):
    (v,) = verify(["loose_input_upper"], ["acc_seed_4_2"], ["input_bounds"], reg=own)
    assert v.verdict == "fails"
    sigs = [f["signature"] for f in v.findings]
    assert "input rows loosened: ['input_upper']" in sigs and not any("missing" in s for s in sigs), sigs
    assert "'input_upper' loosened by 50%" in v.cause and "lacks or loosens" in v.cause


def test_capped_input_row_is_named_in_the_conflict(own):
    (v,) = verify(["capped_braking"], ["acc_seed_4_2"], ["qp_feasible"], reg=own)
    assert v.verdict == "fails"
    cause = next(f["cause"] for f in v.findings if f["signature"].startswith("method infeasible"))
    assert "U's rows in this QP: 'input_lower' tightened by 10%" in cause, cause


# -- sampled_data_gap: the quantity, the rule, the values per dt -------------------------------
def test_richardson_fit_reports_the_order_it_fitted():
    limit, order, fitted = richardson_fit(-13.42, -6.04, 0.61)  # fxt_clf_cbf's sequence: order 0.15 fitted
    assert order == 1.0 and fitted == pytest.approx(np.log2(7.38 / 6.65), rel=1e-3)
    assert limit == pytest.approx(0.61 + 6.65, rel=1e-6)
    assert richardson(-13.42, -6.04, 0.61) == (limit, order)
    assert np.isnan(richardson_fit(1.0, 1.0, 2.0)[1])  # no shrinking differences: no order


def _gap_ev(maxes: list[float]) -> Evaluation:
    limit, order, fitted = richardson_fit(*maxes)
    d = {
        "dts": [0.01, 0.005, 0.0025],
        "max_h_s": maxes,
        "limit": limit,
        "order": order,
        "order_fitted": fitted,
        "shown_dt": 0.0025,
        "h_s_shown": max(maxes),
    }
    return Evaluation(True, "|max h_s(dt) - max h_s(dt -> 0)|", abs(maxes[0] - limit), 0.01, details=d)


def test_gap_cause_states_quantity_rule_and_safety():
    c = gap_cause(_gap_ev([-13.42, -6.04, 0.61]), 1e-6)
    assert "measured |max h_s(dt) - L| = " in c and "(the rule)" in c
    assert "-13.42 at dt = 0.01 (inside S_s)" in c and "+0.61 at dt = 0.0025 (outside S_s)" in c
    assert "fitted order 0.15 raised to 1" in c and "the scenario's dt hides a violation" in c
    c = gap_cause(_gap_ev([-2.0, -1.5, -1.3]), 1e-6)  # inside S_s at every dt, converging slowly
    assert "inside S_s at every dt" in c and "no safety conclusion changes with dt" in c


@pytest.mark.slow
def test_fxt_clf_cbf_gap_shows_where_h_s_is_positive():
    (v,) = verify(["fxt_clf_cbf"], ["acc_seed_4_2"], ["sampled_data_gap"])
    assert v.verdict == "fails"
    ce = v.counterexample
    # the counterexample is the largest h_s of the three runs (positive, at dt/4), not the scenario dt's
    assert ce.details["shown_dt"] == 0.0025 and ce.details["h_s_shown"] > 0 and ce.details["max_h_s"][0] < 0
    assert "(outside S_s)" in v.cause and "(the rule)" in v.cause


# -- the daqp finding --------------------------------------------------------------------------
REPLAY = ROOT / "benchmarks" / "data" / "daqp_false_infeasible.npz"


def _exact(qp: QP, z: np.ndarray) -> list[Fraction]:
    act = np.flatnonzero(np.isfinite(qp.b))
    return [
        sum((Fraction(float(a)) * Fraction(float(v)) for a, v in zip(qp.A[i], z)), Fraction(0))
        - Fraction(float(qp.b[i]))
        for i in act
    ]


def test_daqp_finding_replays():
    """Real daqp calls the replayed QP infeasible; it is feasible (exactly), and quadprog solves it."""
    pytest.importorskip("daqp")
    from ptzcbf_bench.bench.replay import load_replay

    rs = load_replay(REPLAY)
    (qp,) = rs.qps
    assert rs.provenance["scenario"][0] == "acc_seed_4_3" and rs.provenance["driver_status"][0] == "primal_infeasible"
    # the same QP as the scenario builds now, bit for bit (else the file replays something else)
    m = CheckContext("pt_zcbf", "acc_seed_4_3", settings="ci").method({"C_delta": 0.0})
    rebuilt = m.build(np.array(rs.meta["state"]), 0.0)
    assert all(np.array_equal(getattr(rebuilt, k), getattr(qp, k)) for k in ("H", "q", "A", "b"))
    from properties.qp_feasible import certificate

    cert = certificate(m, qp)
    assert cert["status"] == "feasible" and cert["by"] == "lemma3"
    assert all(v <= 0 for v in _exact(qp, np.asarray(cert["z"])))  # every row holds in exact arithmetic
    quad = registry().get("solvers", "quadprog")().solve(qp)
    assert quad.status.value == "optimal" and quad.residuals.passed
    assert all(v <= 0 for v in _exact(qp, quad.z))
    daqp_sol = registry().get("solvers", "daqp")().solve(qp)
    assert daqp_sol.status.value == "primal_infeasible", "daqp now solves it: update benchmarks/README.md's finding"
    # the cause: daqp's singularity tolerance on the LDL' pivot of the two nearly parallel rows
    import daqp

    R = np.sqrt(np.diag(qp.H))
    ml, ms = qp.A[qp.row_index("input_lower")] / R, qp.A[qp.row_index("safety")] / R
    pivot = ms @ ms - (ms @ ml) ** 2 / (ml @ ml)
    assert pivot < daqp.Model().settings["sing_tol"] < 1e3 * pivot
    tuned = registry().get("solvers", "daqp")(settings={"sing_tol": 1e-14}).solve(qp)
    assert tuned.status.value == "optimal" and np.allclose(tuned.z, quad.z, rtol=1e-9, atol=1e-9)
