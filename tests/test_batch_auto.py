"""``engine="auto"`` batches on the compiled loop where they are bit for bit with single runs.

- ``ecbf``'s generated kernels repeat ``second_lie_derivatives``'s central differences operation for
  operation (numpy's summation order included): on ``double_integrator_obstacle`` they equal
  ``Method.build`` bit for bit, with and without the spec's Hessian, so ``auto`` runs a single run
  on the compiled loop (equal to the generic loop) and a batch there (each member equal to its
  single run).
- ``pendulum_angle_limit``: numpy's ``einsum`` sums the CLF ``x' P x`` of one state in another order
  than of a batch, so the generated kernels are within ``RTOL`` of single runs only: ``auto`` keeps
  the numpy batch and says why; ``engine="compiled"`` runs them (``meta["bit_for_bit"]``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_compiled import assert_same_run
from test_compiled_loop import _PyModule
from test_loop_batch import assert_row_is_summary

from ptzcbf_bench import registry
from ptzcbf_bench.engine.batch import prepare_scenario_batch, simulate_batch
from ptzcbf_bench.engine.codegen_methods import generate
from ptzcbf_bench.engine.loop import _generated_mismatch, loop_plan
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.engine.simulate import simulate
from ptzcbf_bench.model.spec import SetFunction


def di_case(steps=100):
    sc = registry().scenario("double_integrator_obstacle")
    return sc.cases({"horizon": steps * sc.cases()[0].dt})[0]


@pytest.mark.parametrize("hess", [True, False])
def test_ecbf_kernels_equal_method_build_bit_for_bit(hess):
    case = di_case()
    method = make_controller(case, "ecbf", "gi").method
    if not hess:  # second_lie_derivatives' other branch: central differences of L_f h
        safe = SetFunction("h_s", case.spec.safe.value, case.spec.safe.grad)
        method = type(method)(case.system, dataclasses.replace(case.spec, safe=safe), **method.params)
    gen = generate(method, case.system)
    assert not isinstance(gen, str), gen
    rng = np.random.default_rng(5)
    X = np.concatenate([case.x0[None], case.x0 + rng.normal(scale=[2.0, 2.0, 1.0, 1.0], size=(40, 4))])
    X[1, 2:] = 0.0  # f = 0: the step along f is 0 and np.where picks its other branch
    with np.errstate(all="ignore"):
        worst = _generated_mismatch(_PyModule(gen.source, None), gen.sp, np.zeros(1), method, case.system, None,
                                    X, case.dt, 0.0)  # fmt: skip
    assert worst == 0.0, worst


@pytest.mark.slow  # compiles its generated loop: ~30 s on a fresh kernel cache
def test_an_ecbf_run_and_batch_are_the_compiled_loop_bit_for_bit():
    case = di_case()
    plan = loop_plan(make_controller(case, "ecbf", "gi"), case.system, case.x0, case.dt, None)
    assert not isinstance(plan, str) and plan.exact, plan
    generic = run_case(case, "ecbf", "gi", engine="generic")
    auto = run_case(case, "ecbf", "gi")
    assert auto.meta["engine"].startswith("compiled (QP: generated kernel")
    assert_same_run(generic, auto)
    X0 = case.x0 * np.array([[1.0], [0.97], [1.03]])
    res = simulate_batch(case.system, make_controller(case, "ecbf", "gi").method, X0, dt=case.dt,
                         horizon=case.horizon, keep=[2])  # fmt: skip
    assert res.meta["engine"] == "compiled-loop" and res.meta["bit_for_bit"] == "single runs"
    for i, x0 in enumerate(X0):
        tr = simulate(case.system, make_controller(case, "ecbf", "gi"), x0, dt=case.dt, horizon=case.horizon)
        assert_row_is_summary(res.metrics.loc[i], tr, case.spec)
    assert np.array_equal(res.kept[2].x, tr.x) and np.array_equal(res.kept[2].u, tr.u)


def pendulum_setup(method="pt_zcbf"):
    X0 = np.array([[0.0, 2.5], [0.05, 2.4], [-0.1, 2.55], [0.12, 1.9], [0.0, -2.2], [0.2, 0.3]])
    return prepare_scenario_batch("pendulum_angle_limit", method, {"horizon": 1.0}, x0_sweep=X0)


@pytest.mark.slow  # compiles its generated loop: ~20 s on a fresh kernel cache
def test_a_pendulum_batch_within_the_tolerance_runs_compiled_only_when_asked():
    setup = pendulum_setup("clf_cbf")
    ctrl = make_controller(registry().scenario("pendulum_angle_limit").cases()[0], "clf_cbf", "gi")
    plan = loop_plan(ctrl, setup.system, setup.X0[0], setup.dt, None)
    assert not isinstance(plan, str) and not plan.exact  # within RTOL of single runs only
    res = setup.run(keep=[1, 4])
    assert res.meta["engine"] == "numpy"
    assert "within the tolerance, not bit for bit with single runs" in res.meta["compiled_loop"]
    forced = setup.run(engine="compiled", keep=[1, 4])
    assert forced.meta["engine"] == "compiled-loop"
    assert forced.meta["bit_for_bit"] == "neither (within the tolerance)"
    # within the tolerance: the same metrics to rounding where the closed loop does not amplify it
    np.testing.assert_allclose(forced.metrics["max_h_s"], res.metrics["max_h_s"], rtol=1e-6, atol=1e-9)
