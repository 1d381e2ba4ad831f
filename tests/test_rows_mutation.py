"""From-scratch faults (``tests/mutation/scratch.py``, ``catalogue.SCRATCH_FAULTS``): caught, blamed right, fast.

A user's own method (declaring its rows, subclassing no built-in), system and spec, one fault each:

- ``test_scratch_fault_is_caught_and_blamed``: the intended property ``fails`` at ``ci`` and the first
  finding's cause contains every word of ``blame``; a ``qp_encodes_conditions`` catch takes <= 5 s
  (the verdict's own ``elapsed_s``, the issue's target);
- ``test_scratch_twin_raises_no_alarm``: the twin holds ``qp_encodes_conditions`` and
  ``model_consistency`` (as every built-in does on every scenario);
- ``test_scratch_twin_is_the_built_in``: the twin method's QP is the built-in ``pt_zcbf``'s (same
  parameters), so the twin is a correct PT-ZCBF and not a second fault.

These run in the default tier (about 5 s in all); ``tests/test_mutation.py`` drives the subclass faults.
"""

from __future__ import annotations

import numpy as np
import pytest
from mutation import mutation_registry
from mutation.catalogue import SCRATCH_FAULTS, SCRATCH_TWIN_PROPERTIES, ScratchFault
from mutation.scratch import ScratchPTZCBF

from ptzcbf_bench.verify.core import verify

REG = mutation_registry()
TARGET_S = 5.0
"""The issue's target: each qp_encodes_conditions catch of a from-scratch fault within 5 s at ci."""


@pytest.mark.parametrize("fault", [pytest.param(f, id=f.key) for f in SCRATCH_FAULTS])
def test_scratch_fault_is_caught_and_blamed(fault: ScratchFault):
    (v,) = verify([fault.method], [fault.scenario], [fault.prop], solver="quadprog", settings="ci", reg=REG)
    assert v.verdict == "fails", f"{fault.key} escaped {fault.prop}: {v.summary()}"
    cause = v.findings[0]["cause"]
    missing = [w for w in fault.blame if w not in cause]
    assert not missing, f"{fault.key} ({fault.why}): cause lacks {missing}: {cause}"
    if fault.prop == "qp_encodes_conditions":
        assert v.elapsed_s <= TARGET_S, f"{fault.key}: caught in {v.elapsed_s:.2f} s > {TARGET_S} s"


_TWINS = sorted({(f.twin_method, f.twin_scenario) for f in SCRATCH_FAULTS})


@pytest.mark.parametrize(("method", "scenario"), _TWINS, ids=[f"{m}-{s}" for m, s in _TWINS])
def test_scratch_twin_raises_no_alarm(method: str, scenario: str):
    vs = verify([method], [scenario], list(SCRATCH_TWIN_PROPERTIES), solver="quadprog", settings="ci", reg=REG)
    assert [(v.property, v.verdict) for v in vs] == [(p, "holds") for p in SCRATCH_TWIN_PROPERTIES], [
        v.summary() for v in vs
    ]


def test_scratch_twin_is_the_built_in():
    case = REG.scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]
    given = {k: v for k, v in case.params_for("pt_zcbf").items() if k in ScratchPTZCBF.defaults}
    mine = ScratchPTZCBF(case.system, case.spec, **given)
    builtin = REG.method("pt_zcbf")(case.system, case.spec, **{**case.params_for("pt_zcbf"), "s_bar": None})
    for t in (0.0, 1.23, 4.99, 5.0, 7.5):
        a, b = mine.build(case.x0, t), builtin.build(case.x0, t)
        assert a.row_names == b.row_names and a.var_names == b.var_names
        np.testing.assert_allclose(a.A, b.A, rtol=1e-12)
        np.testing.assert_allclose(a.b, b.b, rtol=1e-12)
        np.testing.assert_array_equal(a.H, b.H)
