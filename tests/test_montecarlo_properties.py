"""Monte Carlo bounds for every run-based property (issue 13): one shared batch of draws, a bound each."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pytest

from ptzcbf_bench.engine.batch import prepare_scenario_batch
from ptzcbf_bench.methods.clf_cbf import CLFCBF
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.verify.context import CheckContext
from ptzcbf_bench.verify.montecarlo import clopper_pearson_upper, monte_carlo_from
from ptzcbf_bench.verify.optimise import bound_stage, monte_carlo_draws, monte_carlo_runs

REGION = (29.6, 29.8)
"""Initial speeds v_f0 at which the leaky method's first QP lacks its lower input row (1/80 of the initial set)."""


class LeakyCLFCBF(CLFCBF):
    """A user's CLF-CBF QP with a bug: at t = 0 and v_f in REGION it switches its input_lower row off.

    Its CLF brakes harder than U allows there, so wherever the row is off the answer leaves U.
    """

    name: ClassVar[str] = "leaky_clf_cbf"

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        x = np.asarray(x, dtype=np.float64)
        off = (x[..., 0] > REGION[0]) & (x[..., 0] < REGION[1]) & (np.asarray(t) < 0.005)
        i = self.row_names.index("input_lower")
        b = np.array(b, dtype=np.float64, copy=True)
        b[..., i] = np.where(off, np.inf, b[..., i])
        return q, A, b


@pytest.fixture(scope="module")
def leaky_reg() -> Registry:
    reg = Registry()
    reg.register("methods", LeakyCLFCBF.name, LeakyCLFCBF)
    return reg


def _check(key: str, method: str, scenario: str, reg: Registry | None = None, context: Any = None) -> Any:
    r = reg or registry()
    return r.get("properties", key)(method, scenario, settings="ci", reg=r, context=context)


def test_streamed_input_violation_and_found_slacks_equal_the_kept_trajectories():
    rng = np.random.default_rng(3)
    X0 = np.column_stack([rng.uniform(14, 30, 6), np.full(6, 10.0), rng.uniform(40, 200, 6)])
    setup = prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", {"horizon": 6.0}, x0_sweep=X0)
    res = setup.run(keep=list(range(6)))
    U = setup.method.spec.inputs
    for i, tr in res.kept.items():
        viol = np.max((tr.u @ U.A_u.T - U.b_u) / (1.0 + np.abs(U.b_u)))
        assert res.metrics.loc[i, "max_input_violation"] == pytest.approx(viol, rel=1e-12, abs=1e-15)
        ok = np.asarray(tr.records["status"]) == "optimal"
        d1 = np.asarray(tr.records["delta1"], dtype=np.float64)
        assert res.metrics.loc[i, "max_delta1_found"] == (np.max(d1[ok]) if ok.any() else -np.inf)


def test_monte_carlo_from_counts_nan_as_violation_and_matches_clopper_pearson():
    pts = [{"x0": (float(i),)} for i in range(10)]
    mc = monte_carlo_from(pts, [1.0] * 8 + [-1.0, float("nan")], seed=4)
    assert (mc.n, mc.violations, mc.rate) == (10, 2, 0.2)
    assert mc.bound == pytest.approx(clopper_pearson_upper(2, 10))
    assert mc.counterexamples() == pts[8:]
    with pytest.raises(Exception, match="one margin per point"):
        monte_carlo_from(pts, [1.0])


def test_one_batch_of_draws_is_shared_by_the_properties_of_a_context(monkeypatch):
    import ptzcbf_bench.engine.batch as batch

    calls = []
    real = batch.prepare_scenario_batch
    monkeypatch.setattr(batch, "prepare_scenario_batch", lambda *a, **k: calls.append(a) or real(*a, **k))
    ctx = CheckContext("pt_zcbf", "acc_seed_4_2", settings="ci")
    a = monte_carlo_draws(ctx)
    b = monte_carlo_draws(ctx)
    assert not isinstance(a, str) and a is b and len(calls) == 1
    points, frame = a
    assert len(points) == len(frame) == monte_carlo_runs(ctx) == 1000
    # each property judges the same runs by its own margin
    fi, _ = bound_stage(ctx, lambda o: None, tol=1e-6)
    ib, _ = bound_stage(ctx, lambda o: None, margin_of=lambda f: 1e-7 - f["max_input_violation"], event="input")
    assert fi is not None and ib is not None and fi["n"] == ib["n"] == 1000 and len(calls) == 1
    assert ib["violations"] == 0 and ib["event"] == "input"


def test_a_user_method_leaving_U_on_a_small_region_is_found_and_bounded(leaky_reg):
    v = _check("input_bounds", LeakyCLFCBF.name, "acc_seed_4_2", leaky_reg)
    b = v.statistics["bound"]
    assert b["n"] == 1000 and 0 < b["violations"] < 60  # ~1/80 of the initial set
    assert b["upper"] == pytest.approx(clopper_pearson_upper(b["violations"], 1000))
    assert b["confirmed"] is True
    assert v.verdict == "fails"
    assert "input rows missing: ['input_lower']" in v.signatures
    assert f"Monte Carlo over the initial set: {b['violations']} violations in 1000 runs" in v.note
    mc = [f for f in v.findings if "Monte Carlo" in str(f["counterexample"].get("details", {}).get("found_by", ""))]
    for f in mc:
        x0 = f["counterexample"]["parameters"]["x0"]
        assert REGION[0] < x0[0] < REGION[1]


def test_holds_carries_the_bound_in_forward_invariances_words():
    ctx = CheckContext("pt_zcbf", "acc_seed_4_3", settings="ci")
    v = _check("input_bounds", "pt_zcbf", "acc_seed_4_3", context=ctx)
    assert v.verdict == "holds"
    b = v.statistics["bound"]
    assert (b["n"], b["violations"]) == (1000, 0)
    assert (
        f"Monte Carlo over the initial set: no counterexample in 1000 runs; P(violation) <= {b['upper']:.3g} (95%)"
        in (v.note)
    )
    fi = _check("forward_invariance", "pt_zcbf", "acc_seed_4_3", context=ctx)
    assert fi.statistics["bound"]["n"] == 1000  # the same draws (cached in the context)
    assert len([k for k in ctx.shared if k[0] == "monte_carlo"]) == 1


@pytest.mark.parametrize("key", ["convergence_by_T", "kkt_residuals"])
def test_properties_without_a_bound_say_why(key):
    v = _check(key, "clf_cbf", "acc_ames")
    assert "no Monte Carlo bound: " in v.note and v.statistics["bound_skipped"]
    assert "bound" not in v.statistics
