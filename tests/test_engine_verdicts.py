"""A verdict does not depend on the engine (issue 26: equivalence by a stated rule).

The engines follow the rules of ARCHITECTURE.md ("Which engine equals which"): the fast engine and
the compiled loop run kernels generated from the method's own build, checked against it, where the
generic loop calls ``Method.build`` every step. Here cells of the reviewed property matrix
(``properties/expected.py``) are verified again with every run on the generic loop
(``PTZCBF_BENCH_ENGINE=generic``): each verdict must be the reviewed one, the same the default
engines give in ``properties/test_suite.py``. One cell per scenario, with a run-based property
(``forward_invariance``) and a pointwise one (``qp_feasible``).
"""

from __future__ import annotations

import pytest

from ptzcbf_bench.engine.simulate import REFERENCE_ENV
from ptzcbf_bench.properties.expected import expected_verdict
from ptzcbf_bench.verify.jobs import verify

pytestmark = pytest.mark.slow

CELLS = [
    ("pt_zcbf", "acc_seed_4_2"),
    ("clf_cbf", "acc_seed_4_3"),
    ("fxt_clf_cbf", "acc_ames"),
    ("segmented", "fig1_unicycle"),
    ("ecbf", "double_integrator_obstacle"),
    ("ft_cbf", "pendulum_angle_limit"),
]


@pytest.mark.parametrize(("method", "scenario"), CELLS)
def test_the_generic_engine_gives_the_reviewed_verdicts(method, scenario, monkeypatch):
    monkeypatch.setenv(REFERENCE_ENV, "generic")
    props = ["forward_invariance", "qp_feasible"]
    for v in verify([method], [scenario], props, settings="ci"):
        want = expected_verdict(method, scenario, v.property)
        assert want is not None
        assert v.verdict == want[0], f"{method} x {scenario} x {v.property} on the generic engine: {v.summary()}"
        if v.verdict == "fails":
            assert v.counterexample is not None


def test_the_reference_switch_reaches_the_runs(monkeypatch):
    from ptzcbf_bench import registry, run_case

    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 0.2})[0]
    assert run_case(case, "pt_zcbf", "gi").meta["engine"].startswith("compiled (")
    monkeypatch.setenv(REFERENCE_ENV, "generic")
    assert run_case(case, "pt_zcbf", "gi").meta["engine"].startswith("generic")
