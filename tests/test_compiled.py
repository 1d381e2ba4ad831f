"""The compiled loop reproduces the generic loop (the reference) bit for bit where ``auto`` runs it.

Every record except the wall-clock columns must be equal (same keys, order, dtypes,
values, NaN where NaN), the states and inputs too, for runs that end in a non-finite state
and with disturbances; where the compiled loop cannot run, ``auto`` runs the generic loop and
``meta`` says why. (The fast engine these tests once held to the generic loop is merged into the
compiled loop; ``tests/test_compiled_loop.py`` holds the failure policies.)
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ptzcbf_bench import InvalidArgument, QPController, registry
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


SEED = "compiled (QP: generated kernel, bit for bit, solver: gi kernel, plant: generated rk4)"
DISTURBED = (
    "compiled (QP: generated kernel, bit for bit, solver: gi kernel, plant: generated rk4 + generated d(t, x) kernel)"
)


def both(case, controller=None, method="pt_zcbf", label=SEED, **kw):
    """The generic loop and ``auto`` (the compiled loop where it applies) with the ``gi`` solver."""
    runs = {}
    for engine in ("generic", "auto"):
        ctrl = controller() if controller is not None else make_controller(case, method, "gi", **kw)
        runs[engine] = run_case(case, method, "gi", controller=ctrl, engine=engine)
    if label is not None:
        assert runs["auto"].meta["engine"] == label
    assert runs["generic"].meta["engine"].startswith("generic")
    return runs["generic"], runs["auto"]


@pytest.mark.parametrize("v_f0", [14.0, 22.0, 30.0])
def test_seed_runs_are_identical(v_f0):
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": v_f0})[0]
    g, c = both(case)
    assert_same_run(g, c)
    assert (g.records["h_s"] > 0).any()  # the run reaches the regime where forward invariance fails


def test_a_diverging_run_terminates_at_the_same_sample():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 2.0})[0]
    case = type(case)(**{**case.__dict__, "x0": np.array([1e153, 10.0, 100.0])})
    g, c = both(case)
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
    g, c = both(case)
    assert_same_run(g, c)


def test_progress_counts_every_step():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 3.0})[0]
    done = []
    tr = run_case(case, "pt_zcbf", "gi", progress=done.append)
    assert tr.meta["engine"] == SEED
    assert sum(done) == len(tr) - 1


# -- every scenario and method: the compiled loop where auto runs it --------------------------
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
    g, c = both(case, method=method, label=None)
    assert_same_run(g, c)


@pytest.mark.parametrize("method", ["clf_cbf", "ft_cbf", "fxt_clf_cbf"])
def test_the_compared_methods_kernels_on_the_acc(method):
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 14.0, "horizon": 8.0})[0]
    g, c = both(case, method=method, label=None)
    assert c.meta["engine"] == SEED or "not bit for bit" in c.meta["compiled_loop"]
    assert_same_run(g, c)


def test_a_state_dependent_u_ref_is_traced_with_the_method():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 8.0})[0]

    def u_ref(x):  # a state-dependent reference, written in numpy: traced with the method's build
        return -0.1 * np.asarray(x)[..., :1]

    g, c = both(case, method="clf_cbf", label=SEED, method_params={"u_ref": u_ref})
    assert_same_run(g, c)


def test_a_disturbance_with_a_kernel_runs_compiled():
    # issue 19: acc_seed_4_3's disturbance carries a kernel, so the plant step is compiled too
    case = registry().scenario("acc_seed_4_3").cases({"C_delta": 20.0, "horizon": 8.0})[0]
    assert case.disturbance is not None
    g, c = both(case, label=DISTURBED)
    assert_same_run(g, c)
    g, c = both(case, method="clf_cbf", label=DISTURBED)
    assert_same_run(g, c)


# -- where it does not apply ---------------------------------------------------------------
def test_overridden_controllers_keep_the_generic_engine():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]

    class Counting(QPController):
        def solve(self, x, t):
            self.n = getattr(self, "n", 0) + 1
            return super().solve(x, t)

    base = make_controller(case, "pt_zcbf", "gi")
    ctrl = Counting(base.method, base.solver)
    tr = run_case(case, "pt_zcbf", "gi", controller=ctrl)
    assert ctrl.n == len(tr) and tr.meta["engine"] == "generic (Counting overrides solve)"
    with pytest.raises(InvalidArgument, match="compiled loop does not apply: Counting overrides solve"):
        run_case(case, "pt_zcbf", "gi", controller=ctrl, engine="compiled")
    with pytest.raises(InvalidArgument, match="not a QPController"):
        simulate(case.system, lambda x, k, t: (np.zeros(1), {}), case.x0, dt=0.01, horizon=0.1, engine="compiled")
    with pytest.raises(InvalidArgument, match="engine='turbo'"):
        simulate(case.system, ctrl, case.x0, dt=0.01, horizon=0.1, engine="turbo")
    with pytest.raises(InvalidArgument, match="fast engine is gone"):
        simulate(case.system, ctrl, case.x0, dt=0.01, horizon=0.1, engine="fast")


def test_a_subclass_that_changes_build_gets_kernels_of_its_own_build():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]

    class Tweaked(PTZCBF):  # changes _build: its kernels must be its own, not its parent's
        name = "tweaked"

        def _build(self, x, t):
            q, A, b = super()._build(x, t)
            b[..., -1] = b[..., -1] - 0.5 * np.abs(np.asarray(x)[..., 2])
            return q, A, b

    parent = make_controller(case, "pt_zcbf", "gi").method
    tweaked = Tweaked(case.system, case.spec, **parent.params)
    assert tweaked.build(case.x0, 0.0).b[-1] != parent.build(case.x0, 0.0).b[-1]
    g, c = both(case, controller=lambda: QPController(tweaked, registry().solver("gi")()))
    assert_same_run(g, c)
    p = run_case(case, "pt_zcbf", "gi", controller=QPController(parent, registry().solver("gi")()))
    slack = parent.var_names[-1]  # its own build, not its parent's: the safety row's slack differs
    assert not np.array_equal(p.records[slack], c.records[slack])


def test_a_solve_replaced_on_the_instance_is_called():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]
    ctrl = make_controller(case, "pt_zcbf", "gi")
    inner, calls = ctrl.solver.solve, []

    def solve(qp):
        calls.append(qp.copy())
        return inner(qp)

    ctrl.solver.solve = solve
    tr = run_case(case, "pt_zcbf", "gi", controller=ctrl)
    assert tr.meta["engine"] == "generic (the gi backend's methods are replaced on the instance)"
    assert len(calls) == len(tr)
    assert_same_run(run_case(case, "pt_zcbf", "gi"), tr)


def test_both_engines_record_the_step_record_schema():
    from ptzcbf_bench.model.record import STEP_RECORD

    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0})[0]
    base = make_controller(case, "pt_zcbf", "gi")

    def ctrl():  # a solver that gives up after one iteration: the hold path records too
        return QPController(base.method, registry().solver("gi")(settings={"max_iter": 1}), on_failure="hold")

    g, c = both(case, controller=ctrl)
    slacks = ctrl().slack_names
    assert slacks == base.method.var_names[case.system.m :] and slacks
    names = [*slacks, *(f.name for f in STEP_RECORD[1:])]
    assert list(g.records) == list(c.records) == names == list(ctrl().record_names)
    kinds = {"float64": "f", "str": "U", "bool": "b", "int64": "iO"}
    want = {name: "f" for name in slacks} | {f.name: kinds[f.dtype] for f in STEP_RECORD[1:]}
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
    g, c = both(case, method=method, label=None)
    assert c.meta["engine"] == DISTURBED or "not bit for bit" in c.meta["compiled_loop"]
    assert_same_run(g, c)
    assert np.ptp(np.diff(c.x[:, 1])) > 0  # the leader's speed really follows the profile


def test_a_disturbance_without_a_kernel_keeps_the_python_plant_and_says_why():
    case = registry().scenario("acc_seed_4_3").cases({"C_delta": 20.0, "horizon": 3.0})[0]
    inner = case.disturbance
    plain = _with_disturbance(case, lambda t, x: inner(t, x) if t >= 0.0 else -inner(t, x))  # branches on t
    g, c = both(plain, label=None)
    assert c.meta["engine"].startswith("generic")
    assert "the disturbance has no compiled kernel and cannot be traced" in c.meta["compiled_loop"]
    assert_same_run(g, c)
    compiled = run_case(case, "pt_zcbf", "gi")
    assert compiled.meta["engine"] == DISTURBED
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
    g, c = both(off, label=None)
    # a few ulp: within RTOL; where the probes see it, auto keeps the generic loop, else the runs are equal
    assert c.meta["engine"].startswith("generic") == ("not bit for bit" in c.meta.get("compiled_loop", ""))
    assert_same_run(g, c)


def test_a_diverging_disturbed_run_terminates_at_the_same_sample():
    case = registry().scenario("acc_seed_4_3").cases({"C_delta": 40.0, "leader_a_amp": 1.0, "horizon": 2.0})[0]
    case = type(case)(**{**case.__dict__, "x0": np.array([1e153, 10.0, 100.0])})
    g, c = both(case, label=DISTURBED)
    assert "terminated" in c.meta
    assert_same_run(g, c)


@given(v_f0=st.floats(0.0, 40.0), v_l0=st.floats(0.0, 20.0), D0=st.floats(1.0, 300.0), c=st.floats(0.0, 60.0))
def test_random_disturbed_runs_are_identical(v_f0, v_l0, D0, c):
    case = registry().scenario("acc_seed_4_3").cases({"C_delta": c, "leader_a_amp": 0.7, "horizon": 3.0})[0]
    case = type(case)(**{**case.__dict__, "x0": np.array([v_f0, v_l0, D0])})
    g, c = both(case, label=None)
    assert_same_run(g, c)
