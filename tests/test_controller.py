"""Failure policies: raise, hold, fallback through solvers, backup input; never a wrong answer as success."""

from __future__ import annotations

import numpy as np
import pytest

from ptzcbf_bench import InvalidArgument, QPController, SolverFailure, registry
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.model.controller import safest_input
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.solvers.base import RawResult
from ptzcbf_bench.solvers.quadprog_ import QuadprogBackend


class LyingEvery3rd(QuadprogBackend):
    """Claims OPTIMAL on every third step with a point pushed outside the input box."""

    name = "liar"

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.calls = 0

    def _solve(self, qp):
        raw = super()._solve(qp)
        self.calls += 1
        if self.calls % 3 == 0 and raw.z is not None:
            z = raw.z.copy()
            z[0] = 2 * qp.b[0] + 1.0  # far beyond u_max
            return RawResult(z, raw.y, Status.OPTIMAL, "lying", raw.iterations)
        return raw


@pytest.fixture
def case():
    return registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]


def controller(case, policy, **kw):
    base = make_controller(case, "pt_zcbf", "quadprog")
    return QPController(base.method, LyingEvery3rd(), on_failure=policy, **kw)


def test_lies_are_caught_and_held(case):
    ctrl = controller(case, "hold")
    tr = run_case(case, "pt_zcbf", "liar", controller=ctrl)
    bad = tr.records["status"] != "optimal"
    assert bad.sum() == len(tr) // 3
    assert np.all(tr.records["claimed"][bad] == "optimal")  # the solver said it was fine
    assert np.all(tr.records["fallback"] == bad)
    assert np.all(tr.records["fallback_kind"][bad] == "hold")
    k = int(np.flatnonzero(bad)[0])
    assert tr.u[k, 0] == tr.u[k - 1, 0]  # held
    assert np.all(np.abs(tr.u[:, 0]) <= case.spec.extras["u_max"] * (1 + 1e-12))


def test_fallback_solver_replaces_the_lie(case):
    ref = run_case(case, "pt_zcbf", "quadprog")
    ctrl = controller(case, "fallback", fallback_solvers=[registry().solver("daqp")()])
    tr = run_case(case, "pt_zcbf", "liar", controller=ctrl)
    bad = tr.records["status"] != "optimal"
    assert bad.any() and np.all(tr.records["fallback_kind"][bad] == "solver:daqp")
    np.testing.assert_allclose(tr.x, ref.x, rtol=1e-7, atol=1e-7)  # daqp gives the same answers


def test_backup_input_is_the_safest_corner(case):
    ctrl = controller(case, "backup")
    tr = run_case(case, "pt_zcbf", "liar", controller=ctrl)
    bad = tr.records["status"] != "optimal"
    u_max = case.spec.extras["u_max"]
    np.testing.assert_allclose(tr.u[bad, 0], -u_max)  # L_g h_s = tau_d / M > 0: brake fully
    assert safest_input(ctrl.method, case.x0)[0] == -u_max


def test_raise_policy(case):
    ctrl = controller(case, "raise")
    with pytest.raises(SolverFailure, match=r"liar returned inaccurate \(claimed optimal"):
        run_case(case, "pt_zcbf", "liar", controller=ctrl)


def test_policy_arguments_are_checked(case):
    base = make_controller(case, "pt_zcbf", "quadprog")
    with pytest.raises(InvalidArgument, match="on_failure='retry'"):
        QPController(base.method, base.solver, on_failure="retry")
    with pytest.raises(InvalidArgument, match="fallback_solvers"):
        QPController(base.method, base.solver, on_failure="fallback")
    with pytest.raises(InvalidArgument, match="fallback_solvers"):
        QPController(base.method, base.solver, on_failure="fallback", fallback_solvers=["daqp"])


@pytest.mark.parametrize("solver", ["quadprog", "daqp"])
def test_exact_backends_drive_the_seed_case_without_failures(solver):
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 8.0})[0]
    tr = run_case(case, "pt_zcbf", solver)
    assert np.all(tr.records["status"] == "optimal")
    assert not tr.records["fallback"].any()


class Coasting(QPController):
    """A user policy through the public hook: coast (u = 0) after every failed solve."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.seen = []  # (t, last_input) at each failure

    def replacement_input(self, qp, x, t):
        assert qp.n_vars == len(self.method.var_names) and x.shape == (self.method.system.n,)
        last = self.last_input
        self.seen.append((t, None if last is None else last.copy()))
        if t > 0.5:  # late failures: the built-in policy (hold)
            u, kind = super().replacement_input(qp, x, t)
            return u, f"late-{kind}"
        return np.zeros(self.m), "coast"


@pytest.mark.parametrize("engine", ["generic", "auto"])  # auto: the liar is no gi, so the generic loop
def test_a_subclass_replaces_failed_solves_through_the_public_hook(case, engine):
    base = make_controller(case, "pt_zcbf", "quadprog")
    ctrl = Coasting(base.method, LyingEvery3rd(), on_failure="hold")
    tr = run_case(case, "pt_zcbf", "liar", controller=ctrl, engine=engine)
    assert tr.meta["engine"].startswith("generic")
    bad = np.flatnonzero(tr.records["status"] != "optimal")
    assert len(bad) == len(tr) // 3 == len(ctrl.seen)
    kinds = tr.records["fallback_kind"]
    early, late = bad[tr.t[bad] <= 0.5], bad[tr.t[bad] > 0.5]
    assert early.size and late.size
    assert np.all(kinds[early] == "coast") and np.all(tr.u[early] == 0.0)
    assert np.all(kinds[late] == "late-hold") and np.all(tr.u[late] == tr.u[late - 1])
    for k, (t, last) in zip(bad, ctrl.seen, strict=True):  # the hook sees the previous step's input
        assert t == tr.t[k] and np.array_equal(last, tr.u[k - 1])
    assert np.array_equal(ctrl.last_input, tr.u[-1])  # left as the last applied input
    ctrl.reset()
    assert ctrl.last_input is None


def test_the_public_hook_reads_the_controller_state(case):
    ctrl = controller(case, "hold")
    assert ctrl.slack_names == ctrl.method.var_names[ctrl.m :]
    assert ctrl.record_names[: len(ctrl.slack_names)] == ctrl.slack_names
    assert ctrl.record_names[len(ctrl.slack_names) :][:3] == ("h_g", "h_s", "status")
    assert ctrl.goal_value(case.x0) == float(case.spec.goal.value(case.x0))
    assert ctrl.safe_value(case.x0) == float(case.spec.safe.value(case.x0))
    qp = ctrl.method.build(case.x0, 0.0)
    u, kind = ctrl.replacement_input(qp, case.x0, 0.0)  # nothing applied yet: the point of U nearest 0
    assert kind == "hold" and np.array_equal(u, np.zeros(ctrl.m))
    ctrl.last_input = np.array([123.0])
    u, kind = ctrl.replacement_input(qp, case.x0, 0.0)
    assert kind == "hold" and u[0] == 123.0 and u is not ctrl.last_input
    backup = controller(case, "backup", backup=lambda x, t: [7.0])
    assert backup.replacement_input(qp, case.x0, 0.0)[1] == "backup"
    assert backup.replacement_input(qp, case.x0, 0.0)[0].tolist() == [7.0]


def test_the_raise_message_is_the_shared_one(case):
    from ptzcbf_bench.model.record import failure_message

    held = run_case(case, "pt_zcbf", "liar", controller=controller(case, "hold"))  # the first lie is at step 2
    want = failure_message("liar", Status.INACCURATE, Status.OPTIMAL, "lying", 2, held.t[2], held.x[2])
    with pytest.raises(SolverFailure) as err:
        run_case(case, "pt_zcbf", "liar", controller=controller(case, "raise"))
    assert str(err.value) == want
