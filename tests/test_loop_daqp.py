"""DAQP's C functions from numba (``solvers/_daqp_c.py``) and the compiled loop with DAQP (``engine/loop_daqp.py``).

- Three paths give the same run bit for bit: ``daqp.Model`` (``use_c_api=False``), the backend on
  the C path driven by the fast engine, and the compiled loop: every record but the wall-clock
  columns, on the seed (imported kernels), with its disturbance, on the unicycle (generated
  kernels), cold-started, with a failing iteration limit under each failure policy.
- A second run on the same backend continues its working set the same way on both engines.
- Where the C path cannot be trusted (unknown DAQP version, a self-test that differs) the
  backend runs ``daqp.Model`` and the run says why it is not compiled.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_compiled import assert_same_run

from ptzcbf_bench import QPController, SolverFailure, registry
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.solvers import _daqp_c

pytestmark = pytest.mark.skipif(bool(_daqp_c.c_api_reason()), reason=f"DAQP C path off: {_daqp_c.c_api_reason()}")


def case_of(scenario, **over):
    return registry().scenario(scenario).cases(over or None)[0]


def three_runs(case, method, controller=None):
    """``(daqp.Model on the fast engine, C path on the fast engine, C path on the compiled loop)``."""
    runs = []
    for engine, c_api in (("fast", False), ("fast", True), ("auto", True)):
        ctrl = controller() if controller is not None else make_controller(case, method, "daqp")
        ctrl.solver.use_c_api = c_api
        runs.append(run_case(case, method, "daqp", controller=ctrl, engine=engine))
    assert runs[0].meta["engine"].startswith("fast (")
    assert runs[2].meta["engine"].startswith("compiled (") and "DAQP's C functions" in runs[2].meta["engine"]
    return runs


@pytest.mark.parametrize(
    ("scenario", "method", "over"),
    [
        ("acc_seed_4_2", "pt_zcbf", {"v_f0": 30.0, "horizon": 8.0}),
        ("acc_seed_4_2", "clf_cbf", {"v_f0": 14.0, "horizon": 8.0}),
        ("acc_seed_4_3", "pt_zcbf", {"C_delta": 40.0, "horizon": 8.0}),
        ("fig1_unicycle", "segmented", {}),
    ],
)
def test_model_c_path_and_compiled_loop_agree_bit_for_bit(scenario, method, over):
    model, c_fast, c_loop = three_runs(case_of(scenario, **over), method)
    assert_same_run(model, c_fast)
    assert_same_run(c_fast, c_loop)
    assert (c_loop.records["iterations"] >= 0).all()


def test_cold_starts_agree():
    case = case_of("acc_seed_4_2", v_f0=22.0, horizon=4.0)

    def ctrl():
        base = make_controller(case, "pt_zcbf", "daqp")
        return QPController(base.method, registry().solver("daqp")(warm_start=False))

    model, c_fast, c_loop = three_runs(case, "pt_zcbf", ctrl)
    assert_same_run(model, c_fast)
    assert_same_run(c_fast, c_loop)


@pytest.mark.parametrize("policy", ["hold", "backup"])
def test_an_iteration_limit_fails_the_same_way(policy):
    case = case_of("acc_seed_4_2", v_f0=30.0, horizon=3.0)

    def ctrl():
        base = make_controller(case, "pt_zcbf", "daqp")
        return QPController(base.method, registry().solver("daqp")(settings={"iter_limit": 2}), on_failure=policy)

    model, c_fast, c_loop = three_runs(case, "pt_zcbf", ctrl)
    assert_same_run(model, c_fast)
    assert_same_run(c_fast, c_loop)
    st = c_loop.records["status"]
    assert (st == "max_iter").any() and (st == "optimal").any()
    assert set(c_loop.records["fallback_kind"][c_loop.records["fallback"]]) == {policy}


def test_the_raise_policy_raises_the_same_error():
    case = case_of("acc_seed_4_2", v_f0=30.0, horizon=3.0)
    base = make_controller(case, "pt_zcbf", "daqp")
    msgs = []
    for engine in ("fast", "auto"):
        ctrl = QPController(base.method, registry().solver("daqp")(settings={"iter_limit": 1}), on_failure="raise")
        with pytest.raises(SolverFailure) as err:
            run_case(case, "pt_zcbf", "daqp", controller=ctrl, engine=engine)
        msgs.append(str(err.value))
    assert msgs[0] == msgs[1] and "raw '-4 (iteration limit)'" in msgs[0]


def test_a_second_run_continues_the_working_set_alike():
    case = case_of("acc_seed_4_2", v_f0=30.0, horizon=4.0)
    later = type(case)(**{**case.__dict__, "x0": np.array([20.0, 11.0, 80.0])})
    out = {}
    for engine in ("fast", "auto"):
        ctrl = make_controller(case, "pt_zcbf", "daqp")
        first = run_case(case, "pt_zcbf", "daqp", controller=ctrl, engine=engine)
        second = run_case(later, "pt_zcbf", "daqp", controller=ctrl, engine=engine)
        out[engine] = (first, second, ctrl.solver.n_setups, ctrl.solver._last_z.copy())
    assert_same_run(out["fast"][0], out["auto"][0])
    assert_same_run(out["fast"][1], out["auto"][1])
    assert out["fast"][2] == out["auto"][2] == 1
    assert np.array_equal(out["fast"][3], out["auto"][3])


def test_an_unknown_daqp_version_keeps_daqp_model(monkeypatch):
    monkeypatch.setattr("importlib.metadata.version", lambda name: "9.9.9")
    reason, lib = _daqp_c._register()
    assert lib is None and reason.startswith("daqp 9.9.9: struct layout not known")
    monkeypatch.undo()
    monkeypatch.setattr(_daqp_c, "REASON", reason)
    case = case_of("acc_seed_4_2", v_f0=30.0, horizon=1.0)
    ctrl = make_controller(case, "pt_zcbf", "daqp")
    tr = run_case(case, "pt_zcbf", "daqp", controller=ctrl)
    assert ctrl.solver._raw is None and ctrl.solver._model is not None
    assert tr.meta["compiled_loop"].startswith("not used: DAQP's C path is off (daqp 9.9.9")


def test_the_self_test_catches_a_c_path_that_differs(monkeypatch):
    solve = _daqp_c.RawDAQP.solve

    def off_by_one_ulp(self):
        out = solve(self)
        self.x[0] = np.nextafter(self.x[0], np.inf)
        return out

    monkeypatch.setattr(_daqp_c.RawDAQP, "solve", off_by_one_ulp)
    assert _daqp_c._self_test() == "the C path differs from daqp.Model at self-test step 0"
    monkeypatch.undo()
    assert _daqp_c._self_test() == ""


def test_a_used_backend_refuses_pickling_until_reset():
    import pickle

    case = case_of("acc_seed_4_2", v_f0=30.0, horizon=0.5)
    ctrl = make_controller(case, "pt_zcbf", "daqp")
    first = run_case(case, "pt_zcbf", "daqp", controller=ctrl)
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(ctrl.solver)
    ctrl.solver.reset()
    ctrl.solver = pickle.loads(pickle.dumps(ctrl.solver))
    again = run_case(case, "pt_zcbf", "daqp", controller=ctrl)
    assert_same_run(first, again)
