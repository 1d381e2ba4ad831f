"""Declared row meanings (``ptzcbf_bench.model.rows``): the vocabulary, and the built-ins' declarations
checked against eq. (28) and the SPEC's formulas written out here independently (from the spec's exact
gradients, not the finite differences ``qp_encodes_conditions`` uses)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import ptzcbf_bench
from ptzcbf_bench import CBF, CLF, Input, OffWhile, SlackSign, Switched, input_rows
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.rows import cubic, fixed_time, linear, prescribed_time, resolve_function, signed_power
from ptzcbf_bench.properties.qp_encodes_conditions import declared_rows


def test_gains_are_the_spec_formulas():
    pt = prescribed_time(1000.0, 5.0, 1e4, 700.0)
    assert pt(2.0, 0.0) == 2000.0
    assert pt(2.0, 4.0) == pytest.approx(1000.0 * 2.0 * 5.0)
    assert pt(2.0, 5.0 - 1e-9) == 1000.0 * 2.0 * 1e4  # capped
    assert pt(2.0, 5.0) == 700.0 * 2.0 and pt(2.0, 9.0) == 1400.0  # gamma2 from T on
    assert pt.time_varying and not linear(3.0).time_varying
    assert linear(3.0)(-2.0, 1.0) == -6.0 and cubic(2.0)(-2.0, 0.0) == -16.0
    assert signed_power(5.0, 0.5)(-4.0, 0.0) == -10.0 and signed_power(5.0, 0.5)(0.0, 0.0) == 0.0
    mu, a = 5.0, 0.3
    assert fixed_time(a, a, mu)(2.0, 0.0) == pytest.approx(a * 2.0 ** (1.2) + a * 2.0 ** (0.8))
    assert fixed_time(a, a, mu)(-2.0, 0.0) == 0.0  # max(0, V)


def test_vocabulary_is_public_and_resolves_functions():
    for name in ("CBF", "CLF", "HOCBF", "Extra", "Input", "SlackSign", "OffWhile", "Switched", "input_rows"):
        assert name in ptzcbf_bench.__all__ and getattr(ptzcbf_bench, name) is not None
    case = registry().scenario("acc_seed_4_2").cases()[0]
    assert resolve_function(case.spec, "safe") is case.spec.safe
    assert resolve_function(case.spec, "h_g") is case.spec.goal
    with pytest.raises(ptzcbf_bench.InvalidArgument, match="no spec function 'h_x'"):
        resolve_function(case.spec, "h_x")
    assert input_rows(case.spec) == {"input_upper": Input(0), "input_lower": Input(1)}


# -- the built-ins' declarations against the formulas of eq. (28) and SPEC.md ------------------------
def _lie(fn: Any, system: Any, x: Any) -> tuple[float, float, np.ndarray]:
    dh = np.asarray(fn.grad(x))
    return float(fn.value(x)), float(dh @ system.f(x)), dh @ np.asarray(system.g(x)).reshape(x.size, -1)


def _paper(method: Any, x: Any, t: float) -> dict[str, tuple[dict[str, float], float]]:
    """eq. (28b-e) / SPEC "Methods", row by row: ``{row: (coefficients by variable, rhs)}`` (rhs inf: off)."""
    sys_, spec, p = method.system, method.spec, method.params
    u = sys_.input_names
    U = spec.inputs
    rows = {n: (dict(zip(u, U.A_u[i])), float(U.b_u[i])) for i, n in enumerate(U.row_names)}
    V, lf_v, lg_v = _lie(spec.goal, sys_, x)
    h, lf_h, lg_h = _lie(spec.safe, sys_, x)
    if method.name == "pt_zcbf":
        T = spec.T
        rate = p["gamma1"] * min(T / (T - t), p["gain_cap"]) if t < T else p["gamma2"]
        off = p["s_bar"] is not None and h > p["s_bar"]
        rows["stability"] = ({**dict(zip(u, lg_v)), "delta1": -1.0}, math.inf if off else -lf_v - rate * V)  # (28c/d)
        rows["safety"] = ({**dict(zip(u, lg_h)), "delta2": h}, -lf_h)  # (28e)
    elif method.name in ("clf_cbf", "ft_cbf"):
        rows["clf"] = ({**dict(zip(u, lg_v)), "delta": -1.0}, -lf_v - p["c"] * V)
        if method.name == "ft_cbf":
            alpha = p["gamma"] * math.copysign(abs(h) ** p["rho"], h) if h else 0.0
        else:
            alpha = p["gamma"] * (h if p["alpha"] == "linear" else h**3)
        rows["cbf"] = (dict(zip(u, lg_h)), -lf_h - alpha)
    elif method.name == "fxt_clf_cbf":
        mu, a1, a2, Vp = p["mu"], p["alpha1"], p["alpha2"], max(V, 0.0)
        rate = a1 * Vp ** (1 + 1 / mu) + a2 * Vp ** (1 - 1 / mu)
        rows["fxt_clf"] = ({**dict(zip(u, lg_v)), "delta1": -V}, -lf_v - rate)
        rows["cbf"] = ({**dict(zip(u, lg_h)), "delta2": h}, -lf_h)
    else:
        raise AssertionError(method.name)
    if p.get("delta2_nonneg"):
        rows["delta2_nonneg"] = ({"delta2": -1.0}, 0.0)
    return rows


PAIRS = [
    ("pt_zcbf", "acc_seed_4_2", {}),
    ("pt_zcbf", "acc_seed_4_3", {"delta2_nonneg": True}),
    ("pt_zcbf", "fig1_unicycle", {}),
    ("clf_cbf", "acc_ames", {}),
    ("clf_cbf", "acc_seed_4_2", {"alpha": "cubic"}),
    ("ft_cbf", "acc_seed_4_2", {}),
    ("fxt_clf_cbf", "acc_seed_4_2", {"delta2_nonneg": True}),
    ("fxt_clf_cbf", "fig1_single_integrator", {}),
]


@pytest.mark.parametrize(("method", "scenario", "extra"), PAIRS, ids=[f"{m}-{s}" for m, s, _ in PAIRS])
def test_declarations_are_the_paper_formulas(method: str, scenario: str, extra: dict[str, Any]):
    case = registry().scenario(scenario).cases()[0]
    cls = registry().method(method)
    meth = cls(case.system, case.spec, **{**case.params_for(cls), **extra})
    rng = np.random.default_rng(7)
    T = case.spec.T
    for t in (0.0, 0.37 * T, T - case.dt, T - 1e-7, T, 2.0 * T):
        x = np.asarray(case.x0, dtype=np.float64) * (1.0 + 0.1 * rng.standard_normal(case.x0.size))
        paper = _paper(meth, x, t)
        got = {r.name: r for r in declared_rows(meth, x, t).rows}
        assert set(got) == set(paper) == set(meth.row_names)
        for name, (coef, rhs) in paper.items():
            r = got[name]
            if math.isinf(rhs):
                assert math.isinf(r.rhs), (name, t)
                continue
            assert r.rhs == pytest.approx(rhs, rel=1e-6, abs=1e-6 * (1 + abs(rhs))), (name, t)
            for v in set(coef) | set(r.coefficients):
                want, have = coef.get(v, 0.0), r.coefficients.get(v, 0.0)
                assert have == pytest.approx(want, rel=1e-6, abs=1e-9 * (1 + abs(rhs))), (name, v, t)


def test_pt_zcbf_declares_28_with_its_switch():
    case = registry().scenario("acc_seed_4_2").cases()[0]
    meth = registry().method("pt_zcbf")(case.system, case.spec, **case.params_for("pt_zcbf"))
    rows = meth.row_meanings()
    assert isinstance(rows["stability"], CLF) and rows["stability"].slack == "delta1"
    assert rows["stability"].off_while == OffWhile("safe", -10.0, "s_bar")
    assert rows["stability"].reference(4.0) == "(28c)" and rows["stability"].reference(5.0) == "(28d)"
    assert rows["safety"] == CBF("safe", gain_variable="delta2", reference="(28e)")
    nonneg = registry().method("pt_zcbf")(case.system, case.spec, delta2_nonneg=True).row_meanings()
    assert nonneg["delta2_nonneg"] == SlackSign("delta2", 1.0, "delta2 >= 0 (option)")


def test_ecbf_declares_its_poles():
    case = registry().scenario("double_integrator_obstacle").cases()[0]
    cls = registry().method("ecbf")
    meth = cls(case.system, case.spec, **case.params_for(cls))
    p1, p2 = meth.params["poles"]
    row = meth.row_meanings()["ecbf"]
    assert (row.k1, row.k0) == (p1 + p2, p1 * p2)


def test_segmented_declares_the_active_segment_at_local_time():
    case = registry().scenario("fig1_single_integrator").cases()[0]
    cls = registry().method("segmented")
    meth = cls(case.system, case.spec, **{k: v for k, v in case.params_for(cls).items() if k in cls.defaults})
    decl = meth.row_meanings()
    assert isinstance(decl, Switched) and len(decl.cases) == len(case.spec.segments)
    start1 = float(case.spec.starts[1])
    assert decl.select(start1 + 0.25) == (1, pytest.approx(0.25))
    assert "segment 2, local time 0.25 s" in declared_rows(meth, case.x0, start1 + 0.25).rows[-1].why
