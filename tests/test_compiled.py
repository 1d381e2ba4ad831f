"""The compiled single-trajectory engine reproduces the generic loop bit for bit.

Every record except the wall-clock columns must be equal (same keys, order, dtypes,
values, NaN where NaN), the states and inputs too, for every failure policy and for
runs that end in a non-finite state; where the engine cannot run, ``engine="fast"``
says why and ``"auto"`` falls back with the reason in ``meta["engine"]``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_controller import LyingEvery3rd  # the lying backend of the policy tests

from ptzcbf_bench import InvalidArgument, QPController, SolverFailure, registry
from ptzcbf_bench.engine.codegen_methods import generated_step_kernels
from ptzcbf_bench.engine.fast import StepKernels, compiled_applicable
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.engine.simulate import simulate
from ptzcbf_bench.methods.pt_zcbf import PTZCBF

TIMES = ("solve_time_s", "build_time_s")


def assert_same_run(a, b):
    assert np.array_equal(a.t, b.t)
    assert np.array_equal(a.x, b.x, equal_nan=True)
    assert np.array_equal(a.u, b.u, equal_nan=True)
    assert list(a.records) == list(b.records)
    for key in a.records:
        ra, rb = a.records[key], b.records[key]
        assert ra.dtype == rb.dtype, key
        assert ra.shape == rb.shape, key
        if key in TIMES:
            continue
        if ra.dtype.kind == "f":
            assert np.array_equal(ra, rb, equal_nan=True), key
            assert np.array_equal(np.signbit(ra), np.signbit(rb)), key
        else:
            assert np.array_equal(ra, rb), key
    assert a.meta.get("terminated") == b.meta.get("terminated")


SEED_FAST = "fast (QP: generated kernel, plant: generated kernel)"


def both(case, solver="daqp", controller=None, method="pt_zcbf", label=SEED_FAST, **kw):
    runs = {}
    for engine in ("generic", "fast"):
        ctrl = controller() if controller is not None else make_controller(case, method, solver, **kw)
        runs[engine] = run_case(case, method, solver, controller=ctrl, engine=engine)
    if label is not None:
        assert runs["fast"].meta["engine"] == label
    assert runs["fast"].meta["engine"].startswith("fast (")
    assert runs["generic"].meta["engine"].startswith("generic")
    return runs["generic"], runs["fast"]


@pytest.mark.parametrize("v_f0", [14.0, 22.0, 30.0])
@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_seed_runs_are_identical(solver, v_f0):
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": v_f0})[0]
    g, c = both(case, solver)
    assert_same_run(g, c)
    assert (g.records["h_s"] > 0).any()  # the run reaches the regime where forward invariance fails


@pytest.mark.parametrize("solver", ["osqp", "clarabel", "proxsuite"])
def test_inexact_backends_with_failures_are_identical(solver):
    # these backends fail the check on many steps (hold policy): the failure path is exercised
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 8.0})[0]
    g, c = both(case, solver)
    assert_same_run(g, c)


@pytest.mark.parametrize("policy", ["hold", "fallback", "backup"])
def test_failure_policies_are_identical(policy):
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 3.0})[0]
    base = make_controller(case, "pt_zcbf", "quadprog")
    kw = {"fallback_solvers": [registry().solver("daqp")()]} if policy == "fallback" else {}
    g, c = both(case, "liar", controller=lambda: QPController(base.method, LyingEvery3rd(), on_failure=policy, **kw))
    assert_same_run(g, c)
    bad = c.records["status"] != "optimal"
    assert bad.sum() == len(c) // 3 and np.all(c.records["claimed"][bad] == "optimal")


def test_raise_policy_raises_the_same_error():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]
    base = make_controller(case, "pt_zcbf", "quadprog")
    msgs = []
    for engine in ("generic", "fast"):
        ctrl = QPController(base.method, LyingEvery3rd(), on_failure="raise")
        with pytest.raises(SolverFailure) as err:
            run_case(case, "pt_zcbf", "liar", controller=ctrl, engine=engine)
        msgs.append(str(err.value))
    assert msgs[0] == msgs[1] and "step 2," in msgs[0]


def test_a_diverging_run_terminates_at_the_same_sample():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 2.0})[0]
    case = type(case)(**{**case.__dict__, "x0": np.array([1e153, 10.0, 100.0])})
    g, c = both(case, "daqp")
    assert "terminated" in c.meta
    assert_same_run(g, c)


@given(
    v_f0=st.floats(0.0, 40.0),
    v_l0=st.floats(0.0, 20.0),
    D0=st.floats(1.0, 300.0),
)
def test_random_initial_states_are_identical(v_f0, v_l0, D0):
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 6.0})[0]
    case = type(case)(**{**case.__dict__, "x0": np.array([v_f0, v_l0, D0])})
    g, c = both(case, "daqp")
    assert_same_run(g, c)


def test_progress_counts_every_step():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 3.0})[0]
    done = []
    tr = run_case(case, "pt_zcbf", "daqp", progress=done.append, engine="fast")
    assert sum(done) == len(tr) - 1


# -- every scenario and method: the lean loop with whatever is compiled ----------------------
def _scenario_method_pairs():
    reg = registry()
    for sc in reg.names("scenarios"):
        case = reg.scenario(sc).cases()[0]
        for name in reg.names("methods"):
            if reg.method(name).not_applicable(case.system, case.spec) is None:
                yield sc, name


@pytest.mark.equivalence  # every scenario x method pair; the default tier keeps the seed and policy cases above
@pytest.mark.parametrize(("scenario", "method"), list(_scenario_method_pairs()))
def test_every_scenario_and_method_is_identical_on_both_engines(scenario, method):
    sc = registry().scenario(scenario)
    case = sc.cases()[0]
    case = sc.cases({"horizon": min(case.horizon, 100 * case.dt)})[0]
    g, c = both(case, "daqp", method=method, label=None)
    assert_same_run(g, c)


@pytest.mark.parametrize("method", ["clf_cbf", "ft_cbf", "fxt_clf_cbf"])
def test_the_compared_methods_kernels_on_the_acc(method):
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 14.0, "horizon": 8.0})[0]
    g, c = both(case, "quadprog", method=method, label=SEED_FAST)
    assert_same_run(g, c)


def test_a_state_dependent_u_ref_is_traced_with_the_method():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 8.0})[0]

    def u_ref(x):  # a state-dependent reference, written in numpy: traced with the method's build
        return -0.1 * np.asarray(x)[..., :1]

    g, c = both(case, "quadprog", method="clf_cbf", label=SEED_FAST, method_params={"u_ref": u_ref})
    assert_same_run(g, c)


@pytest.mark.parametrize("method", ["pt_zcbf", "clf_cbf", "ft_cbf", "fxt_clf_cbf"])
def test_the_batch_paths_agree_whichever_kernels_pass_the_guard(method):
    from ptzcbf_bench.engine.batch import prepare_scenario_batch

    rng = np.random.default_rng(1)
    X0 = np.column_stack([rng.uniform(14, 30, 24), np.full(24, 10.0), rng.uniform(30, 200, 24)])
    setup = prepare_scenario_batch("acc_seed_4_2", method, {"horizon": 6.0}, x0_sweep=X0)
    fused, generic = setup.run(keep=[0, 23], engine="numpy"), setup.run(keep=[0, 23], fast=False)
    # fxt_clf_cbf's batch build raises V to a power over arrays, which numpy may round apart
    # from the scalar pow of the kernel: then the guard keeps the generic path
    assert fused.meta["path"] == "fused-generated" or fused.meta["path"].startswith("generic (fused check")
    assert fused.metrics.equals(generic.metrics)
    for i in (0, 23):
        assert np.array_equal(fused.kept[i].x, generic.kept[i].x)


DISTURBED = "plant: generated kernel + generated d(t, x) kernel"
DISTURBED_FAST = f"fast (QP: generated kernel, {DISTURBED})"


def test_a_disturbance_with_a_kernel_runs_compiled():
    # issue 19: acc_seed_4_3's disturbance carries a kernel, so the plant step is compiled too
    case = registry().scenario("acc_seed_4_3").cases({"C_delta": 20.0, "horizon": 8.0})[0]
    assert case.disturbance is not None
    g, c = both(case, "daqp", label=DISTURBED_FAST)
    assert_same_run(g, c)
    g, c = both(case, "daqp", method="clf_cbf", label=DISTURBED_FAST)
    assert_same_run(g, c)


def test_recorded_qps_are_the_same():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]
    for method in ("pt_zcbf", "clf_cbf"):
        g, c = both(case, "daqp", method=method, label=None, record_qps=True)
        assert len(g.qps) == len(c.qps) == len(g)
        for a, b in zip(g.qps, c.qps, strict=True):
            for key in ("H", "q", "A", "b"):
                assert np.array_equal(getattr(a, key), getattr(b, key)), key
            assert a.var_names == b.var_names and a.row_names == b.row_names


# -- where it does not apply ---------------------------------------------------------------
def test_overridden_controllers_keep_the_generic_engine():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]

    class Counting(QPController):
        def solve(self, x, t):
            self.n = getattr(self, "n", 0) + 1
            return super().solve(x, t)

    base = make_controller(case, "pt_zcbf", "daqp")
    ctrl = Counting(base.method, base.solver)
    tr = run_case(case, "pt_zcbf", "daqp", controller=ctrl)
    assert ctrl.n == len(tr) and tr.meta["engine"] == "generic (Counting overrides the per-step call)"
    with pytest.raises(InvalidArgument, match="fast engine does not apply: Counting overrides the per-step call"):
        run_case(case, "pt_zcbf", "daqp", controller=ctrl, engine="fast")
    with pytest.raises(InvalidArgument, match="not a QPController"):
        simulate(case.system, lambda x, k, t: (np.zeros(1), {}), case.x0, dt=0.01, horizon=0.1, engine="fast")
    with pytest.raises(InvalidArgument, match="engine='turbo'"):
        simulate(case.system, ctrl, case.x0, dt=0.01, horizon=0.1, engine="turbo")


def test_a_subclass_that_changes_build_gets_kernels_of_its_own_build():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]

    class Tweaked(PTZCBF):  # changes _build: its kernels must be its own, not its parent's
        name = "tweaked"

        def _build(self, x, t):
            q, A, b = super()._build(x, t)
            b[..., -1] = b[..., -1] - 0.5 * np.abs(np.asarray(x)[..., 2])
            return q, A, b

    ctrl = make_controller(case, "pt_zcbf", "daqp")
    parent = ctrl.method
    ctrl.method = Tweaked(case.system, case.spec, **parent.params)
    plan = compiled_applicable(ctrl, case.system, case.x0, 0.01, None)
    assert plan.kernels is not None and plan.label == "QP: generated kernel, plant: generated kernel"
    q, A, b = np.zeros((1, 3)), np.zeros((1, 4, 3)), np.zeros((1, 4))
    plan.kernels.build(
        case.x0[None, :].copy(), 0.0, plan.kernels.mp, plan.kernels.sp, q, A, b, np.zeros(1), np.zeros(1)
    )
    assert b[0, -1] == ctrl.method.build(case.x0, 0.0).b[-1] != parent.build(case.x0, 0.0).b[-1]
    g = run_case(case, "pt_zcbf", "daqp", controller=ctrl, engine="generic")
    ctrl.solver.reset()
    c = run_case(case, "pt_zcbf", "daqp", controller=ctrl)
    assert_same_run(g, c)


def test_kernels_that_differ_from_build_are_refused():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]

    class WrongKernels(PTZCBF):
        name = "wrong_kernels"

        def step_kernels(self, system, disturbance=None):  # a method's own kernels, a few ulp off
            k = generated_step_kernels(self.as_ptzcbf(), system)
            return StepKernels("own", k.build, k.advance, k.mp, k.sp * (1.0 + 1e-15), k.advance_build)

        def as_ptzcbf(self):
            return PTZCBF(self.system, self.spec, **self.params)

    ctrl = make_controller(case, "pt_zcbf", "daqp")
    ctrl.method = WrongKernels(case.system, case.spec, **ctrl.method.params)
    plan = compiled_applicable(ctrl, case.system, case.x0, 0.01, None)
    assert plan.kernels is None
    assert plan.label.startswith(
        "QP: Method.build, plant: generated kernel; the kernels differ from the generic path ("
    )
    g = run_case(case, "pt_zcbf", "daqp", controller=ctrl, engine="generic")
    ctrl.solver.reset()  # the DAQP session keeps its working set across runs otherwise
    c = run_case(case, "pt_zcbf", "daqp", controller=ctrl)
    assert c.meta["engine"] == f"fast ({plan.label})"
    assert_same_run(g, c)


def test_a_plant_kernel_that_differs_is_refused():
    from ptzcbf_bench.engine.codegen_methods import generated_plant_kernel
    from ptzcbf_bench.engine.fast import PlantKernel
    from ptzcbf_bench.systems.acc import ACC

    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]
    pk = generated_plant_kernel(case.system)
    sp = pk.sp * (1.0 + 1e-9)  # every constant of the plant a little off

    class OffACC(ACC):
        def plant_kernel(self):
            return PlantKernel("off", pk.advance, sp)

    def u_ref(x):  # converts the state to a float: no generated kernels, so the plant kernel is asked
        return np.full((*np.shape(x)[:-1], 1), 0.0 * float(np.sum(x)))

    system = OffACC(**case.system.params)
    ctrl = make_controller(case, "clf_cbf", "daqp", method_params={"u_ref": u_ref})
    plan = compiled_applicable(ctrl, system, case.x0, 0.01, None)
    assert plan.plant is None and "the plant kernel differs from rk4_step (rk4 step)" in plan.label


def test_the_batch_path_uses_the_same_kernels_and_the_same_guard():
    from ptzcbf_bench.engine.batch import simulate_batch

    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]
    X0 = np.array([[30.0, 10.0, 100.0], [20.0, 10.0, 60.0]])
    good = make_controller(case, "pt_zcbf", "gi").method
    res = simulate_batch(case.system, good, X0, dt=0.01, horizon=1.0, engine="numpy")  # auto: the compiled loop
    assert res.meta["path"] == "fused-generated"

    class WrongKernels(PTZCBF):
        name = "wrong_kernels"

        def step_kernels(self, system, disturbance=None):
            k = generated_step_kernels(PTZCBF(self.system, self.spec, **self.params), system)
            sp = k.sp * (1.0 + 1e-15)  # every constant off by a few ulp: the RK4 step and the QP differ
            return StepKernels("own", k.build, k.advance, k.mp, sp, k.advance_build)

    bad = WrongKernels(case.system, case.spec, **good.params)
    res = simulate_batch(case.system, bad, X0, dt=0.01, horizon=1.0, engine="numpy")
    assert res.meta["path"].startswith("generic (fused check failed: ")
    with pytest.raises(InvalidArgument, match="the fused path differs from the generic one"):
        simulate_batch(case.system, bad, X0, dt=0.01, horizon=1.0, fast=True, engine="numpy")


def test_a_solve_replaced_on_the_instance_is_called():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]
    ctrl = make_controller(case, "pt_zcbf", "daqp")
    inner, calls = ctrl.solver.solve, []

    def solve(qp):
        calls.append(qp.copy())
        return inner(qp)

    ctrl.solver.solve = solve
    tr = run_case(case, "pt_zcbf", "daqp", controller=ctrl)
    assert tr.meta["engine"] == SEED_FAST and len(calls) == len(tr)
    ref = run_case(case, "pt_zcbf", "daqp", engine="generic")
    assert_same_run(ref, tr)
    ctrl.solve = lambda x, t: None
    assert compiled_applicable(ctrl, case.system, case.x0, 0.01, None) == (
        "the controller's per-step call is replaced on the instance"
    )


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_recorded_residuals_are_the_same(solver):
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 6.0})[0]
    for method in ("pt_zcbf", "clf_cbf"):
        g, c = both(case, solver, method=method, label=None, record_residuals=True)
        assert_same_run(g, c)
        assert all(k in c.records for k in ("primal_rel", "dual_rel", "gap_rel", "dual_sign"))
        assert list(c.to_frame().columns)[-4:] == ["primal_rel", "dual_rel", "gap_rel", "dual_sign"]


@pytest.mark.parametrize("record_residuals", [False, True])
def test_both_engines_record_the_step_record_schema(record_residuals):
    from ptzcbf_bench.model.record import RESIDUAL_RECORDS, STEP_RECORD

    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]
    base = make_controller(case, "pt_zcbf", "quadprog")

    def ctrl():  # failures on every third step: the hold path records too
        return QPController(base.method, LyingEvery3rd(), on_failure="hold", record_residuals=record_residuals)

    g, c = both(case, "liar", controller=ctrl)
    slacks = ctrl().slack_names
    assert slacks == base.method.var_names[case.system.m :] and slacks
    extra = RESIDUAL_RECORDS if record_residuals else ()
    names = [*slacks, *(f.name for f in STEP_RECORD[1:]), *extra]
    assert list(g.records) == list(c.records) == names == list(ctrl().record_names)
    kinds = {"float64": "f", "str": "U", "bool": "b", "int64": "iO"}
    want = {name: "f" for name in (*slacks, *extra)} | {f.name: kinds[f.dtype] for f in STEP_RECORD[1:]}
    for key in names:
        assert g.records[key].dtype == c.records[key].dtype, key
        assert g.records[key].dtype.kind in want[key], key
        assert g.records[key].shape == c.records[key].shape == (len(g),), key
    assert (g.records["fallback_kind"] == "hold").any()
    assert_same_run(g, c)


# -- disturbances with kernels (issue 19) -----------------------------------------------------
def _with_disturbance(case, d):
    return type(case)(**{**case.__dict__, "disturbance": d})


@pytest.mark.parametrize("method", ["pt_zcbf", "clf_cbf", "ft_cbf", "fxt_clf_cbf"])
def test_the_leader_profile_and_the_disturbance_are_identical_on_both_engines(method):
    ov = {"C_delta": 40.0, "leader_a_amp": 1.5, "leader_a_period": 3.0, "horizon": 6.0, "v_f0": 25.0}
    case = registry().scenario("acc_seed_4_3").cases(ov)[0]
    g, c = both(case, "quadprog", method=method, label=None)
    assert DISTURBED in c.meta["engine"]
    assert_same_run(g, c)
    assert np.ptp(np.diff(c.x[:, 1])) > 0  # the leader's speed really follows the profile


def test_a_disturbance_without_a_kernel_keeps_the_python_plant_and_says_why():
    case = registry().scenario("acc_seed_4_3").cases({"C_delta": 20.0, "horizon": 3.0})[0]
    inner = case.disturbance
    plain = _with_disturbance(case, lambda t, x: inner(t, x) if t >= 0.0 else -inner(t, x))  # branches on t
    label = (
        "fast (QP: generated kernel, plant: rk4_step with the disturbance (the disturbance has no compiled kernel "
        "and cannot be traced (the code branches on t or x (a comparison used as a bool; use np.where))))"
    )
    g, c = both(plain, "daqp", label=label)
    assert_same_run(g, c)
    compiled = run_case(case, "pt_zcbf", "daqp")
    assert_same_run(compiled, c)  # compiled or not: the same trajectory


def test_a_disturbance_kernel_that_differs_is_refused():
    from ptzcbf_bench.model.kernels import DisturbanceKernel, with_kernel

    case = registry().scenario("acc_seed_4_3").cases({"C_delta": 20.0, "horizon": 2.0})[0]
    from ptzcbf_bench.engine.codegen_disturbance import traced_disturbance

    inner = case.disturbance
    good = traced_disturbance(inner, 3)  # the kernel the engines generate for it
    dp = good.dp * (1.0 + 1e-15)  # every constant a few ulp off

    def d(t, x):
        return inner(t, x)

    off = _with_disturbance(case, with_kernel(d, DisturbanceKernel("off", good.d, dp)))
    ctrl = make_controller(off, "pt_zcbf", "daqp")
    plan = compiled_applicable(ctrl, off.system, off.x0, off.dt, off.disturbance)
    assert plan.disturbed is None and plan.kernels is not None
    assert "the compiled f + g u + d differs from rk4_step (the disturbance at t=0)" in plan.label
    g, c = both(off, "daqp", label=None)
    assert_same_run(g, c)


def test_a_method_without_kernels_gets_the_compiled_disturbed_plant():
    case = registry().scenario("acc_seed_4_3").cases({"C_delta": 40.0, "leader_a_amp": 1.0, "horizon": 4.0})[0]

    def u_ref(x):  # a reference that converts the state to a float: the build cannot be traced
        return np.full((*np.shape(x)[:-1], 1), 0.0 * float(np.sum(x)))

    label = f"fast (QP: Method.build, {DISTURBED}; "
    g, c = both(case, "quadprog", method="clf_cbf", label=None, method_params={"u_ref": u_ref})
    assert c.meta["engine"].startswith(label) and "converts the state to a float" in c.meta["engine"]
    assert "test_compiled.py" in c.meta["engine"]  # the line that stopped the trace is named
    assert_same_run(g, c)


def test_a_system_whose_plant_kernel_has_no_rhs_keeps_the_python_plant():
    from ptzcbf_bench.engine.fast import PlantKernel
    from ptzcbf_bench.systems.acc import ACC

    case = registry().scenario("acc_seed_4_3").cases({"C_delta": 20.0, "horizon": 1.0})[0]

    class NoRhsACC(ACC):
        def plant_kernel(self):  # a plant kernel of the system's own, without the rhs a disturbance needs
            from ptzcbf_bench.engine.codegen_methods import generated_plant_kernel

            pk = generated_plant_kernel(ACC(**self.params))
            return PlantKernel("acc", pk.advance, pk.sp)

    system = NoRhsACC(**case.system.params)
    ctrl = make_controller(case, "pt_zcbf", "daqp")
    plan = compiled_applicable(ctrl, system, case.x0, case.dt, case.disturbance)
    assert plan.disturbed is None
    assert "plant: rk4_step with the disturbance (the system's plant kernel 'acc' has no rhs)" in plan.label


def test_a_diverging_disturbed_run_terminates_at_the_same_sample():
    case = registry().scenario("acc_seed_4_3").cases({"C_delta": 40.0, "leader_a_amp": 1.0, "horizon": 2.0})[0]
    case = type(case)(**{**case.__dict__, "x0": np.array([1e153, 10.0, 100.0])})
    g, c = both(case, "daqp", label=None)
    assert "terminated" in c.meta and DISTURBED in c.meta["engine"]
    assert_same_run(g, c)


@given(v_f0=st.floats(0.0, 40.0), v_l0=st.floats(0.0, 20.0), D0=st.floats(1.0, 300.0), c=st.floats(0.0, 60.0))
def test_random_disturbed_runs_are_identical(v_f0, v_l0, D0, c):
    case = registry().scenario("acc_seed_4_3").cases({"C_delta": c, "leader_a_amp": 0.7, "horizon": 3.0})[0]
    case = type(case)(**{**case.__dict__, "x0": np.array([v_f0, v_l0, D0])})
    g, c = both(case, "daqp", label=None)
    assert_same_run(g, c)
