"""The compiled closed loop (``engine/loop.py``) and the generated kernels (``engine/codegen*.py``).

- On the seed's ACC (kernels generated from the methods' own builds) the compiled loop equals the
  generic loop (the reference) with the same ``gi`` solver bit for bit:
  every record but the wall-clock columns, the failure policies and a diverging run included.
- Every generated kernel (every built-in scenario x applicable method) is compared with
  ``Method.build`` and ``rk4_step``: run as plain Python (the generated source without numba,
  cheap), it must agree to ``RTOL = 1e-9`` relative; numba-compiled, the engine
  compares it again before each run (checked here on three scenarios).
- A user's system written as the README shows runs compiled; one that branches on the state
  runs on the generic loop and ``meta["compiled_loop"]`` says why.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
import pytest
from test_compiled import assert_same_run

from ptzcbf_bench import InvalidArgument, QPController, SolverFailure, registry
from ptzcbf_bench.engine.codegen_cache import HELPERS
from ptzcbf_bench.engine.codegen_methods import generate
from ptzcbf_bench.engine.loop import RTOL, _generated_mismatch, loop_plan
from ptzcbf_bench.engine.loop_source import GENERATED_PLANT, disturbed_header
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.engine.simulate import simulate
from ptzcbf_bench.model.kernels import disturbance_kernel
from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec
from ptzcbf_bench.model.system import ControlAffineSystem


def seed_case(**kw):
    return registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, **kw})[0]


def generic_and_compiled(case, method="pt_zcbf", controller=None, **kw):
    """The generic loop (the reference) and the compiled loop, both with the ``gi`` solver."""
    runs = {}
    for engine in ("generic", "compiled"):
        ctrl = controller() if controller is not None else make_controller(case, method, "gi", **kw)
        runs[engine] = run_case(case, method, "gi", controller=ctrl, engine=engine)
    assert runs["compiled"].meta["engine"].startswith("compiled (")
    return runs["generic"], runs["compiled"]


@pytest.mark.parametrize(("method", "v_f0"), [("pt_zcbf", 14.0), ("pt_zcbf", 30.0), ("clf_cbf", 22.0)])
def test_the_seed_loop_equals_the_generic_loop_bit_for_bit(method, v_f0):
    f, c = generic_and_compiled(seed_case(v_f0=v_f0), method)
    assert c.meta["engine"] == "compiled (QP: generated kernel, bit for bit, solver: gi kernel, plant: generated rk4)"
    assert f.meta["engine"].startswith("generic")
    assert_same_run(f, c)


@pytest.mark.parametrize("method", ["pt_zcbf"])
def test_the_seed_with_its_disturbance_equals_the_generic_loop(method):
    case = registry().scenario("acc_seed_4_3").cases({"C_delta": 40.0, "horizon": 8.0})[0]
    f, c = generic_and_compiled(case, method)
    label = (
        "compiled (QP: generated kernel, bit for bit, solver: gi kernel, plant: generated rk4 + "
        "generated d(t, x) kernel)"
    )
    assert c.meta["engine"] == label
    assert_same_run(f, c)


def failing(policy):
    """A gi controller whose solver gives up after one iteration: many MAX_ITER steps."""
    case = seed_case(horizon=3.0)
    base = make_controller(case, "pt_zcbf", "gi")
    solver = registry().solver("gi")(settings={"max_iter": 1})
    return case, lambda: QPController(base.method, solver, on_failure=policy)


@pytest.mark.parametrize("policy", ["hold", "backup"])
def test_failure_policies_are_identical(policy):
    case, ctrl = failing(policy)
    f, c = generic_and_compiled(case, controller=ctrl)
    assert_same_run(f, c)
    assert (c.records["status"] == "max_iter").any() and c.records["fallback"].any()
    assert set(c.records["fallback_kind"][c.records["fallback"]]) == {policy}


def test_the_raise_policy_raises_the_same_error():
    case, ctrl = failing("raise")
    msgs = []
    for engine in ("generic", "compiled"):
        with pytest.raises(SolverFailure) as err:
            run_case(case, "pt_zcbf", "gi", controller=ctrl(), engine=engine)
        msgs.append(str(err.value))
    assert msgs[0] == msgs[1]


def test_a_diverging_run_terminates_at_the_same_sample():
    case = seed_case(horizon=2.0)
    case = type(case)(**{**case.__dict__, "x0": np.array([1e153, 10.0, 100.0])})
    f, c = generic_and_compiled(case)
    assert "terminated" in c.meta
    assert_same_run(f, c)


def test_auto_uses_the_loop_for_gi_only_and_says_why_not():
    case = seed_case(horizon=1.0)
    assert run_case(case, "pt_zcbf", "gi").meta["engine"].startswith("compiled (")
    for solver in ("daqp", "quadprog"):
        tr = run_case(case, "pt_zcbf", solver)
        assert tr.meta["engine"].startswith("generic (") and "compiled_loop" not in tr.meta
    ctrl = make_controller(case, "pt_zcbf", "gi", record_qps=True)
    tr = run_case(case, "pt_zcbf", "gi", controller=ctrl)
    assert tr.meta["compiled_loop"] == "not used: recorded QPs or residuals"
    with pytest.raises(InvalidArgument, match="compiled loop does not apply: solver 'quadprog'"):
        run_case(case, "pt_zcbf", "quadprog", engine="compiled")


# -- generated kernels ------------------------------------------------------------------------
def _pairs():
    reg = registry()
    for sc in reg.names("scenarios"):
        case = reg.scenario(sc).cases()[0]
        for name in reg.names("methods"):
            if reg.method(name).not_applicable(case.system, case.spec) is None:
                yield sc, name


class _PyModule:
    """The generated source run as plain Python (numba's decorator a no-op)."""

    def __init__(self, source, disturbance):
        plant = GENERATED_PLANT if disturbance is None else disturbed_header(disturbance_kernel(disturbance).d)
        ns = {"math": math, "np": np, "njit": lambda *a, **kw: lambda f: f}
        exec(compile(HELPERS + source + plant, "<generated>", "exec"), ns)  # our own generated code
        self.build, self.rk4 = ns["build"], ns["rk4"]


@pytest.mark.equivalence  # every scenario x method pair; the default tier keeps the seed cases above
@pytest.mark.parametrize(("scenario", "method"), list(_pairs()))
def test_every_generated_kernel_matches_the_python_path(scenario, method):
    case = registry().scenario(scenario).cases()[0]
    ctrl = make_controller(case, method, "gi")
    gen = generate(ctrl.method, case.system)
    assert not isinstance(gen, str), gen
    x0 = case.x0
    X = np.stack([x0, x0 * 0.5 + 0.25, x0 * 1.5 - 0.5])
    rtol = RTOL
    dist = case.disturbance
    dp = np.zeros(1) if dist is None else disturbance_kernel(dist).dp
    with np.errstate(all="ignore"):
        mod = _PyModule(gen.source, dist)
        worst = _generated_mismatch(mod, gen.sp, dp, ctrl.method, case.system, dist, X, case.dt, rtol)
    assert isinstance(worst, float) and worst <= rtol, worst


@pytest.mark.parametrize(("scenario", "method"), [("fig1_unicycle", "segmented")])
def test_generated_runs_track_the_python_engine(scenario, method):
    sc = registry().scenario(scenario)
    case = sc.cases({"horizon": 100 * sc.cases()[0].dt})[0]
    f, c = generic_and_compiled(case, method)
    assert "generated kernel" in c.meta["engine"]
    assert list(c.records) == list(f.records) and len(c) == len(f)
    # the kernels agree with Method.build exactly here (at the probes and, as it turns out, at
    # every step): the run is the generic loop's bit for bit, and "auto" runs it
    assert_same_run(f, c)
    auto = run_case(case, method, "gi")
    if "differs from the C library" in c.meta["engine"]:  # numpy's SIMD exp/log on this machine: not exact
        assert (
            auto.meta["engine"].startswith("generic (") and "differs from the C library" in auto.meta["compiled_loop"]
        )
    else:
        assert auto.meta["engine"] == c.meta["engine"] and np.array_equal(auto.x, c.x)


def test_auto_keeps_the_python_path_where_generated_kernels_are_not_bit_for_bit():
    # the pendulum's CLF V = x'Px: np.einsum sums one state's terms in another order than the kernel
    sc = registry().scenario("pendulum_angle_limit")
    case = sc.cases({"horizon": 20 * sc.cases()[0].dt})[0]
    tr = run_case(case, "pt_zcbf", "gi")
    assert tr.meta["engine"].startswith("generic (")
    assert "not bit for bit (max rel. diff" in tr.meta["compiled_loop"]
    assert "engine='compiled' runs them" in tr.meta["compiled_loop"]


class Car(ControlAffineSystem):
    """A user's system written as the README shows: numpy on states with leading batch axes."""

    name = "car"
    state_names = ("px", "py", "theta")
    input_names = ("v", "omega")
    default_params: ClassVar[dict[str, float]] = {"ell": 0.3}

    def f(self, x):
        return np.zeros(np.shape(x))

    def g(self, x):
        th = np.asarray(x)[..., 2]
        out = np.zeros((*np.shape(x), 2))
        out[..., 0, 0] = np.cos(th)
        out[..., 1, 0] = np.sin(th)
        out[..., 2, 1] = 1.0
        return out


class BranchingCar(Car):
    def f(self, x):
        x = np.asarray(x)
        return np.zeros(np.shape(x)) if float(np.sum(x)) > -1e300 else x  # branches on the state


def car_spec():
    def hs(x):
        return 1.0 - (x[..., 0] - 2.0) ** 2 - x[..., 1] ** 2

    def hs_grad(x):
        out = np.zeros(np.shape(x))
        out[..., 0] = -2.0 * (x[..., 0] - 2.0)
        out[..., 1] = -2.0 * x[..., 1]
        return out

    def hg(x):
        return (x[..., 0] - 4.0) ** 2 + x[..., 1] ** 2 - 0.1

    def hg_grad(x):
        out = np.zeros(np.shape(x))
        out[..., 0] = 2.0 * (x[..., 0] - 4.0)
        out[..., 1] = 2.0 * x[..., 1]
        return out

    inputs = InputSet.box([-1.0, -2.0], [1.0, 2.0])
    return Spec(SetFunction("h_g", hg, hg_grad), SetFunction("h_s", hs, hs_grad), inputs, 5.0)


@pytest.mark.parametrize(("system", "compiled"), [(Car, True), (BranchingCar, False)])
def test_a_users_system_runs_compiled_or_says_why_not(system, compiled):
    sys_ = system()
    method = registry().method("clf_cbf")(sys_, car_spec())
    ctrl = QPController(method, registry().solver("gi")())
    tr = simulate(sys_, ctrl, np.array([0.0, 0.5, 0.0]), dt=0.01, horizon=1.0)
    runs = []
    for engine in ("generic", "auto"):  # many failed solves: the backup input, compiled too
        backup = QPController(method, registry().solver("gi")(settings={"max_iter": 1}), on_failure="backup")
        runs.append(simulate(sys_, backup, np.array([0.0, 0.5, 0.0]), dt=0.01, horizon=0.2, engine=engine))
    assert runs[1].meta["engine"].startswith("compiled (") == compiled and runs[1].records["fallback"].any()
    assert_same_run(*runs)
    if compiled:
        assert tr.meta["engine"].startswith("compiled (QP: generated kernel")
        ref = simulate(
            sys_,
            QPController(method, registry().solver("gi")()),
            [0.0, 0.5, 0.0],
            dt=0.01,
            horizon=1.0,
            engine="generic",
        )
        assert np.allclose(tr.x, ref.x, rtol=1e-9, atol=1e-12)
    else:
        assert tr.meta["engine"].startswith("generic (")
        assert "converts the state to a float" in tr.meta["compiled_loop"]


def test_the_loop_is_chosen_from_the_solvers_declaration_not_its_class_name():
    from ptzcbf_bench.solvers.gi_ import GIBackend

    case = seed_case(horizon=0.2)

    class Renamed(GIBackend):  # inherits the declaration and every solving method: the loop applies
        name = "renamed_gi"

    class Overriding(GIBackend):  # changes solve_raw: the loop would skip it, so it must not apply
        name = "overriding_gi"

        def solve_raw(self, qp):
            return super().solve_raw(qp)

    base = make_controller(case, "pt_zcbf", "gi")
    ok = run_case(case, "pt_zcbf", "gi", controller=QPController(base.method, Renamed()))
    assert ok.meta["engine"].startswith("compiled (")
    tr = run_case(case, "pt_zcbf", "gi", controller=QPController(base.method, Overriding()))
    assert tr.meta["engine"].startswith("generic (")
    assert "Overriding ('overriding_gi') declares the gi kernel but overrides solve_raw" in tr.meta["compiled_loop"]


def test_the_loop_runs_as_plain_python_and_equals_the_compiled_loop():
    """The loop (``loop_kernel.run``) tested as code: its Python function, run by the interpreter on the
    generated kernels (the gi kernel and the check stay compiled), gives the compiled run's trajectory
    and records bit for bit."""
    import types

    from ptzcbf_bench.engine.loop import compiled_loop, run_loop

    case = seed_case(horizon=0.5)
    ctrl = make_controller(case, "pt_zcbf", "gi")
    plan = loop_plan(ctrl, case.system, case.x0, case.dt, None)
    mod = plan.module
    py_mod = types.SimpleNamespace(build_c=mod.build, rk4_c=mod.rk4, safe_lg_c=mod.safe_lg)
    ts = np.arange(round(case.horizon / case.dt) + 1) * case.dt
    compiled = run_loop(ctrl, plan, case.system, case.x0, ts, case.dt)
    fresh = make_controller(case, "pt_zcbf", "gi")  # the same cold start (a backend keeps its active set)
    with pytest.MonkeyPatch.context() as mp:
        lk = compiled_loop()  # the module the engines call (a compiled copy of loop_kernel)
        calls = []
        run_py = lk.run.py_func
        mp.setattr(lk, "run", lambda *a: calls.append(1) or run_py(*a))
        mp.setattr(lk, "run_whole", lk.run_whole.py_func)
        mp.setattr(lk, "literally", lambda v: v)
        mp.setattr(lk, "member_buffers", lk.member_buffers.py_func)
        plain = run_loop(fresh, dataclasses.replace(plan, module=py_mod), case.system, case.x0, ts, case.dt)
    assert calls == [1]  # the interpreter ran the loop (the engines call this module)
    assert np.array_equal(compiled[0], plain[0]) and np.array_equal(compiled[1], plain[1])
    assert compiled[3] == plain[3] == len(ts) - 1
    for key, col in compiled[2].items():
        if key not in ("solve_time_s", "build_time_s"):
            assert np.array_equal(col, plain[2][key], equal_nan=col.dtype.kind == "f"), key


def test_a_compiled_copy_is_renamed_when_a_callee_or_the_vectorizer_setting_changes(tmp_path, monkeypatch):
    """numba keeps a cached function while its own file is unchanged, with its callees' old machine code:
    the engines' compiled loop is a copy named by its callees' files and numba's vectorizer setting."""
    import importlib

    import numba

    from ptzcbf_bench.engine import codegen_cache

    (tmp_path / "callee_mod2.py").write_text("def f():\n    return 1\n")
    (tmp_path / "caller_mod2.py").write_text("from callee_mod2 import f\n\n\ndef g():\n    return f()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PTZCBF_BENCH_KERNEL_DIR", str(tmp_path / "kernels"))
    monkeypatch.setattr(codegen_cache, "_STAMPS", {})
    caller = importlib.import_module("caller_mod2")
    first = codegen_cache.compiled_copy(caller)
    assert first.g() == 1 and first.__name__.startswith("ptzcbf_gen_copy_")
    (tmp_path / "callee_mod2.py").write_text("def f():\n    return 2\n")
    monkeypatch.setattr(codegen_cache, "_STAMPS", {})  # a new process reads the files again
    second = codegen_cache.compiled_copy(caller)
    assert second.__name__ != first.__name__
    monkeypatch.setattr(numba.config, "LOOP_VECTORIZE", 1 - int(numba.config.LOOP_VECTORIZE))
    assert codegen_cache.compiled_copy(caller).__name__ != second.__name__


def test_a_generated_module_is_renamed_when_a_module_it_imports_from_changes(tmp_path, monkeypatch):
    """numba checks a cached function against its own file only: a callee's edit must make a new module."""
    from ptzcbf_bench.engine import codegen_cache

    (tmp_path / "callee_mod.py").write_text("def f():\n    return 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PTZCBF_BENCH_KERNEL_DIR", str(tmp_path / "kernels"))
    source = "from callee_mod import f\n\ndef g():\n    return f()\n"
    monkeypatch.setattr(codegen_cache, "_STAMPS", {})
    first = codegen_cache.import_source(source, "t")
    (tmp_path / "callee_mod.py").write_text("def f():\n    return 2\n")
    monkeypatch.setattr(codegen_cache, "_STAMPS", {})  # a new process reads the files again
    second = codegen_cache.import_source(source, "t")
    assert first.__name__ != second.__name__
    monkeypatch.setattr(codegen_cache, "_STAMPS", {})
    assert codegen_cache.import_source(source, "t").__name__ == second.__name__  # unchanged: the same module
