"""``model_consistency``: plant vs model, spec gradients vs their functions, applied input vs QP optimum.

Each audit on a fault and its correct twin (``tests/mutation/scratch.py``); the property holds on every
built-in method x scenario (``properties/expected.py``) and is checked here on two.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from mutation import mutation_registry
from mutation.scratch import PostProcessing, ScratchCar, ScratchCarTwin, ScratchPTZCBF, car_spec

from ptzcbf_bench import QPController, SetFunction
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.properties.model_consistency import (
    applied_input_mismatch,
    gradient_mismatch,
    hessian_mismatch,
    plant_mismatch,
)

REG = mutation_registry()
X = np.array([3.0, 1.5])


def test_plant_mismatch_names_the_component_and_size():
    got = plant_mismatch(ScratchCar(), X, np.array([2.0]))
    assert got is not None
    rel, why = got
    # a mass 10 % off: dv/dt = (u - c v)/(1.1 M) vs (u - c v)/M, relative to the terms |u|/M + c |v|/M
    assert rel == pytest.approx((1.0 - 1.0 / 1.1) * (2.0 - 0.4 * 1.5) / (2.0 + 0.4 * 1.5), rel=1e-9)
    assert "dv/dt" in why and "f(x) + g(x) u" in why
    assert plant_mismatch(ScratchCarTwin(), X, np.array([2.0])) is None


def test_gradient_and_hessian_audits():
    bad = car_spec(50.0, 2.0, 2.0, 6.0, 4.0, grad_fault=True).safe
    good = car_spec(50.0, 2.0, 2.0, 6.0, 4.0).safe
    why = gradient_mismatch(bad, X, ("p", "v"))
    assert why is not None and "dh_s/dv = 1 given, 2 from the values" in why
    assert gradient_mismatch(good, X) is None

    def h(x: Any) -> Any:
        return x[..., 0] ** 2 * x[..., 1]

    def grad(x: Any) -> Any:
        return np.stack([2 * x[..., 0] * x[..., 1], x[..., 0] ** 2], axis=-1)

    def hess_ok(x: Any) -> Any:
        return np.array([[2 * x[1], 2 * x[0]], [2 * x[0], 0.0]])

    def hess_bad(x: Any) -> Any:
        return np.array([[2 * x[1], 0.0], [0.0, 0.0]])

    assert hessian_mismatch(SetFunction("h", h, grad, hess_ok), X) is None
    why = hessian_mismatch(SetFunction("h", h, grad, hess_bad), X, ("p", "v"))
    assert why is not None and "hess h" in why
    assert hessian_mismatch(SetFunction("h", h, grad), X) is None  # no Hessian given: nothing to audit


def test_applied_input_vs_qp_optimum():
    case = REG.scenario("scratch_car").cases()[0]
    method = ScratchPTZCBF(case.system, case.spec, gamma1=100.0, gamma2=100.0, w1=1e4, w2=10.0)
    solver = registry().solver("quadprog")
    x = np.array([0.0, 0.5])  # far from the wall: the CLF asks for full throttle
    post = PostProcessing(method, solver())
    why = applied_input_mismatch(post, x, 0.0)
    assert why is not None and "post-processes" in why
    assert applied_input_mismatch(QPController(method, solver()), x, 0.0) is None

    class Twin(PostProcessing):
        CLIP = None

    assert applied_input_mismatch(Twin(method, solver()), x, 0.0) is None


@pytest.mark.parametrize(("method", "scenario"), [("pt_zcbf", "acc_seed_4_2"), ("ecbf", "double_integrator_obstacle")])
def test_builtins_hold(method: str, scenario: str):
    v = registry().get("properties", "model_consistency")(method, scenario, settings="ci")
    assert v.verdict == "holds", v.summary()
    assert "plant = model" in v.note


def test_plant_fault_verdict():
    v = REG.get("properties", "model_consistency")("scratch_pt_zcbf", "scratch_car_plant", settings="ci", reg=REG)
    assert v.verdict == "fails" and v.signatures == ["plant dynamics disagrees with f + g u"], v.summary()


def test_later_cause_names_the_audit():
    """Any other check's failing cause gets ``[model_consistency: ...]`` where the model is inconsistent, only there."""
    qp_feasible = REG.get("properties", "qp_feasible")
    bad = qp_feasible("scratch_pt_zcbf", "scratch_car_plant", settings="ci", reg=REG)
    twin = qp_feasible("scratch_pt_zcbf", "scratch_car", settings="ci", reg=REG)
    assert bad.verdict == twin.verdict == "fails"  # the car's own h_s = 0 infeasibility, on both
    assert "[model_consistency: the plant's dynamics(x, u) disagrees with the model" in bad.cause
    assert all("[model_consistency:" in f["cause"] for f in bad.findings)
    assert "model_consistency" not in twin.cause and all("model_consistency" not in f["cause"] for f in twin.findings)
