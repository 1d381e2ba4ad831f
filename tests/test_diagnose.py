"""The independent audit (verify/diagnose.py) and the validity stop of runs (verify/runs.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from mutation.methods import DroppedSafetyRow, FlippedSafetyRow, HalvedLieDerivative

from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.spec import lie_derivatives
from ptzcbf_bench.verify.context import CheckContext
from ptzcbf_bench.verify.diagnose import (
    audit_safety_row,
    best_rate,
    classify_rejected,
    describe_audit,
    fd_lie,
    feasibility,
    project_to_boundary,
    safety_row,
)
from ptzcbf_bench.verify.runs import validity_stop

X = np.array([14.0, 10.0, 22.0])  # v_f, v_l, D: h_s = 1.8 v_f - D ~ +3.2 ... near the boundary after projection


@pytest.fixture(scope="module")
def case():
    return registry().scenario("acc_seed_4_3").cases({})[0]


def _method(cls, case):
    ctx = CheckContext(cls, "acc_seed_4_3", settings="ci")
    return ctx.method_for(case)


def test_fd_lie_matches_the_spec(case):
    h, lf, lg = fd_lie(case.system, case.spec.safe, X)
    h0, lf0, lg0 = lie_derivatives(case.system, case.spec.safe, X)
    assert h == pytest.approx(float(h0)) and lf == pytest.approx(float(lf0), rel=1e-6)
    assert lg == pytest.approx(np.asarray(lg0).ravel(), rel=1e-6)


def test_projection_reaches_the_boundary(case):
    xb = project_to_boundary(case.spec.safe, X)
    assert abs(float(case.spec.safe.value(xb))) < 1e-9


def _audit(cls, case, x=X):
    method = _method(cls, case)
    qp = method.build(x, 1.0)
    return audit_safety_row(method, x, 1.0, qp, np.zeros(qp.n_vars))


def test_builtin_safety_row_passes(case):
    from ptzcbf_bench.methods.pt_zcbf import PTZCBF

    a = _audit(PTZCBF, case)
    assert a["status"] == "ok" and a["row"] == "safety" and a["found_by"] == "name"
    assert abs(a["boundary_rate"]) < 1e-6 and describe_audit(a, "here") == ""


@pytest.mark.parametrize(
    "cls, status, words",
    [
        (DroppedSafetyRow, "off", "switched off"),
        (FlippedSafetyRow, "direction", "wrong side"),
        (HalvedLieDerivative, "mismatch", "does not encode"),
    ],
)
def test_faulty_rows_are_named(case, cls, status, words):
    a = _audit(cls, case)
    assert a["status"] == status
    text = describe_audit(a, "here")
    assert "'safety'" in text and words in text


def test_halved_row_numbers(case):
    a = _audit(HalvedLieDerivative, case)
    assert a["row_L_f"] == pytest.approx(0.5 * a["boundary_L_f"], rel=1e-6)
    assert a["boundary_rate"] == pytest.approx(0.5 * a["boundary_L_f"], rel=1e-6)


def test_safety_row_by_structure(case):
    """A row not named as safety is still found when it encodes the claim."""
    from ptzcbf_bench.methods.pt_zcbf import PTZCBF

    method = _method(PTZCBF, case)
    qp = method.build(X, 1.0)
    names = [("row7" if n == "safety" else n) for n in qp.row_names]
    renamed = QP(qp.H, qp.q, qp.A, qp.b, qp.var_names, names)
    i, how = safety_row(method, renamed, X)
    assert how == "structure" and names[i] == "row7"


def test_best_rate_is_assumption2(case):
    r, u, lf, lg = best_rate(case.system, case.spec, project_to_boundary(case.spec.safe, X))
    assert r == pytest.approx(lf + float(lg @ u))


def test_feasibility_and_rejected_steps():
    H = np.eye(1)
    ok = QP(H, np.zeros(1), np.array([[1.0], [-1.0]]), np.array([1.0, 1.0]), ["u"], ["up", "lo"])
    bad = QP(H, np.zeros(1), np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0]), ["u"], ["up", "lo"])
    assert feasibility(ok)["status"] == "feasible"
    f = feasibility(bad)
    assert f["status"] == "infeasible" and set(f["conflict"]) == {"up", "lo"}
    out = classify_rejected([ok, bad, ok], np.array(["optimal", "primal_infeasible", "max_iter"]))
    assert (out["rejected"], out["solver"], out["method"]) == (2, 1, 1)
    assert out["solver_steps"] == [2] and out["method_steps"] == [1]


def test_validity_stop_cuts_the_run(case):
    from ptzcbf_bench.engine.run import run_case

    traj = run_case(dataclasses.replace(case, horizon=1.0), "pt_zcbf", "quadprog")
    d = traj.x[:, traj.state_names.index("D")]
    assert np.all(np.diff(d) < 0)  # v_f(0) = 30 > v_l = 10: the gap closes
    c2 = dataclasses.replace(case, validity={"D": (float(d[10]) - 1e-9, np.inf)})  # valid only down to sample 10
    cut, stopped = validity_stop(c2, traj)
    assert stopped is not None and len(cut) == 12 and stopped["limit"].startswith("D >=")  # the first outside kept
    assert stopped["t"] == pytest.approx(float(traj.t[11])) and stopped["samples_dropped"] == len(traj) - 12
    assert set(cut.records) == set(traj.records) and all(len(v) == 12 for v in cut.records.values())
    same, none = validity_stop(dataclasses.replace(case, validity={}), traj)
    assert none is None and same is traj
