"""The methods on the viable set in the seed study (issue 29): ``reproduce``'s columns, viability.json, the report's
section, and the conservativeness cost against the same method without its safety row."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.viability import AVOIDABLE, UNAVOIDABLE, UNDECIDED, ViabilitySettings
from ptzcbf_bench.viability.compare import (
    NO_SAFETY_SUFFIX,
    clopper_pearson,
    compare_methods,
    format_table,
    h_g_integral,
    safety_rows,
    without_safety,
)

COARSE = ViabilitySettings(grid=(21, 6, 41))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PTZCBF_BENCH_VIABILITY_DIR", str(tmp_path / "cache"))


def _built(name: str, scenario: str = "acc_seed_4_2"):
    reg = registry()
    case = reg.scenario(scenario).cases()[0]
    cls = reg.method(name)
    return cls(case.system, case.spec, **{k: v for k, v in case.params_for(cls).items() if k in cls.defaults}), case


# -- the safety row and the wrapper without it ---------------------------------------------------------
@pytest.mark.parametrize(
    ("method", "row"), [("pt_zcbf", "safety"), ("clf_cbf", "cbf"), ("fxt_clf_cbf", "cbf"), ("ft_cbf", "cbf")]
)
def test_safety_rows_are_the_declared_cbf_rows_on_h_s(method, row):
    built, _case = _built(method)
    assert safety_rows(built) == (row,)


def test_without_safety_switches_off_exactly_the_safety_row():
    built, case = _built("pt_zcbf")
    bare_cls = without_safety(type(built))
    assert bare_cls.name == "pt_zcbf" + NO_SAFETY_SUFFIX
    bare = bare_cls(case.system, case.spec, **built.params)
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(0, 40, 50), rng.uniform(0, 30, 50), rng.uniform(0, 200, 50)])
    t = rng.uniform(0, 20, 50)
    q0, A0, b0 = built._build(X, t)
    q1, A1, b1 = bare._build(X, t)
    k = built.row_names.index("safety")
    assert np.array_equal(q0, q1) and np.array_equal(A0, A1)
    assert np.all(np.isposinf(b1[:, k]))
    others = [i for i in range(len(built.row_names)) if i != k]
    assert np.array_equal(b0[:, others], b1[:, others])
    # the wrapper keeps the method's own rows declared, so dropping again drops the same row
    assert safety_rows(bare) == ("safety",)


def test_without_safety_refuses_a_method_without_a_safety_row():
    from ptzcbf_bench.model.errors import InvalidArgument

    built, case = _built("clf_cbf")
    with pytest.raises(InvalidArgument, match="no safety row to drop"):
        without_safety(type(built), rows=["nope"])(case.system, case.spec, **built.params)


def test_h_g_integral_is_the_left_riemann_sum_of_the_positive_part():
    class Traj:
        def __init__(self) -> None:
            self.records = {"h_g": np.array([2.0, -1.0, 0.5, 7.0])}  # the last sample is not integrated
            self.x = np.zeros((4, 3))

    assert h_g_integral(Traj(), None, 0.1) == pytest.approx(0.25)


def test_reproduce_cli_has_no_viability_flag():
    from ptzcbf_bench.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["reproduce"]).viability is None  # on unless $PTZCBF_BENCH_GROUND_TRUTH=off
    assert parser.parse_args(["reproduce", "--no-viability"]).viability is False
    assert parser.parse_args(["reproduce", "--viability-samples", "7"]).viability_samples == 7


# -- the cost against the method without its safety row -----------------------------------------------
@pytest.mark.slow
def test_a_method_without_its_safety_row_costs_nothing_against_itself(cache):
    reg = registry()
    bare = without_safety(reg.method("pt_zcbf"))
    reg.register("methods", bare.name, bare, replace=True)
    try:
        res = compare_methods(
            "acc_seed_4_2",
            ["pt_zcbf", bare.name],
            samples=8,
            seed=2,
            settings=COARSE,
            reg=reg,
            cost=True,
            engine="numpy",
        )
    finally:
        reg.unregister("methods", bare.name)
    assert bare.name not in reg.names("methods")
    # the cost's own wrapper of pt_zcbf has the same name: the test's registration was restored after it
    own = res["methods"][bare.name]["cost"]
    assert own["cost_ratio"] == 1.0 and own["cost_ratio_of_sums"] == pytest.approx(1.0, abs=0)
    assert own["goal_time_ratio"] == 1.0 and own["h_g_integral"] == own["h_g_integral_without"]
    pt = res["methods"]["pt_zcbf"]
    # pt_zcbf's safety row binds behind the 10 m/s leader: the goal (v_d = 24) costs more with it
    assert pt["cost"]["safety_rows"] == ["safety"] and pt["cost"]["cost_ratio"] > 1.0
    # without the row the follower runs far past h_s = 0 (it closes on the leader)
    assert pt["cost"]["max_h_s_without"] > 10.0 > pt["worst_max_h_s"]
    assert res["methods"][bare.name]["share_kept_safe"] == 0.0
    table = format_table([res])
    assert "cost ratio (h_g integral, vs no safety row)" in table and f"| {bare.name} |" in table


def test_cost_matches_single_runs_of_both_methods(cache):
    """The batch's h_g integral against the generic single-run simulator, with and without the row."""
    from ptzcbf_bench.engine.run import run_case

    reg = registry()
    res = compare_methods(
        "acc_seed_4_2",
        ["clf_cbf"],
        samples=1,
        seed=5,
        settings=COARSE,
        reg=reg,
        cost=True,
        engine="numpy",
        overrides={"horizon": 6.0},
    )
    c = res["methods"]["clf_cbf"]["cost"]
    x0 = registry().scenario("acc_seed_4_2").sample_initial(np.random.default_rng(5), 1, {})[0]["x0"]
    case = reg.scenario("acc_seed_4_2").cases({"horizon": 6.0, "v_f0": float(x0[0])})[0]
    assert np.allclose(case.x0, x0)
    bare = without_safety(reg.method("clf_cbf"))
    reg.register("methods", bare.name, bare, replace=True)
    try:
        J = [h_g_integral(run_case(case, m, "gi"), case.spec, case.dt) for m in ("clf_cbf", bare.name)]
    finally:
        reg.unregister("methods", bare.name)
    assert c["h_g_integral"] == pytest.approx(J[0], rel=1e-6)
    assert c["h_g_integral_without"] == pytest.approx(J[1], rel=1e-6)
    assert c["cost_ratio"] == pytest.approx(J[0] / J[1], rel=1e-6)


# -- reproduce: summary.csv, viability.json, the report --------------------------------------------------
COLUMNS = (
    "x0_viability",
    "viable_starts",
    "viable_kept_safe_share",
    "viable_kept_safe_ci_low",
    "viable_kept_safe_ci_high",
    "viable_qp_rejected_share",
    "safe_set_viable_share",
    "boundary_assumption2_share",
    "boundary_a2_fails_unavoidable_share",
    "boundary_a2_holds_unavoidable_share",
    "safety_cost_ratio",
    "goal_time_ratio",
)


@pytest.fixture(scope="module")
def seed_run(tmp_path_factory):
    from ptzcbf_bench.reproduce import reproduce

    root = tmp_path_factory.mktemp("viable")
    mp = pytest.MonkeyPatch()
    mp.setenv("PTZCBF_BENCH_VIABILITY_DIR", str(root / "cache"))
    try:
        table = reproduce(
            root / "out",
            methods=["pt_zcbf", "clf_cbf"],
            scenarios=["acc_seed_4_2"],
            overrides={"horizon": 4.0, "dt": 0.02},
            viability=True,
            viability_samples=10,
            jobs=1,
        )
    finally:
        mp.undo()
    return root / "out", table


@pytest.mark.slow
def test_reproduce_summary_has_consistent_viability_columns(seed_run):
    from ptzcbf_bench.reproduce import VIABILITY_COLUMNS

    out, table = seed_run
    assert VIABILITY_COLUMNS == COLUMNS
    saved = pd.read_csv(out / "summary.csv")
    assert all(c in saved.columns for c in COLUMNS)
    record = json.loads((out / "viability.json").read_text())
    sc = record["scenarios"]["acc_seed_4_2"]
    assert record["samples"] == 10 and sc["starts"]["drawn"] == 10
    assert sc["starts"][AVOIDABLE] + sc["starts"][UNDECIDED] + sc["starts"][UNAVOIDABLE] == 10
    for method, g in saved.groupby("method"):
        row = g.iloc[0]
        m = sc["methods"][method]
        n, k = int(row["viable_starts"]), m["kept_safe"]
        assert n == sc["starts"][AVOIDABLE] == m["viable_starts"]
        assert row["viable_kept_safe_share"] == pytest.approx(k / n)
        lo, hi = clopper_pearson(k, n)
        assert row["viable_kept_safe_ci_low"] == pytest.approx(lo) and row["viable_kept_safe_ci_high"] == pytest.approx(
            hi
        )
        assert lo <= row["viable_kept_safe_share"] <= hi
        assert 0.0 <= row["viable_qp_rejected_share"] <= 1.0
        assert len(m["unsafe_starts"]) == n - k
        assert 0.5 < row["safe_set_viable_share"] < 1.0
        assert row["safety_cost_ratio"] == pytest.approx(m["cost"]["cost_ratio"])
        assert math.isfinite(row["safety_cost_ratio"]) and row["safety_cost_ratio"] >= 1.0 - 1e-9
        a2 = sc["assumption2"]
        assert row["boundary_assumption2_share"] == pytest.approx(a2["holds_share"])
        assert row["boundary_a2_fails_unavoidable_share"] == pytest.approx(a2["fails_unavoidable_share"])
        assert row["boundary_a2_holds_unavoidable_share"] == pytest.approx(a2["holds_unavoidable_share"])
        # repeated on every case of the scenario x method
        assert g["viable_kept_safe_share"].nunique() == 1 and g["safety_cost_ratio"].nunique() == 1
    # each case's own start, labelled: the seed's starts (D0 = 150 m) are all viable with margin
    assert set(saved["x0_viability"]) == {AVOIDABLE}
    assert table["viable_starts"].notna().all()


@pytest.mark.slow
def test_reproduce_report_has_the_viable_set_section(seed_run):
    out, _table = seed_run
    html = (out / "report.html").read_text()
    i = html.index('<section id="viable-set">')
    section = html[i : html.index("</section>", i)]
    assert "<h2>Methods on the viable set</h2>" in section and 'href="#viable-set"' in html
    assert "J = integral_0^H max(h_g(x(t)), 0) dt" in section  # the cost's definition is stated
    assert section.count("<tr>") >= 3  # header + the two methods
    assert 'src="data:image/png;base64,' in section
    record = json.loads((out / "viability.json").read_text())
    a2 = record["scenarios"]["acc_seed_4_2"]["assumption2"]
    assert "<b>Where Assumption 2 holds.</b>" in section
    assert f"holds at {a2['holds_share']:.1%} of {a2['points']} sampled states of the boundary" in section
    png = out / record["scenarios"]["acc_seed_4_2"]["slices"][0]["file"]
    assert png.is_file() and png.stat().st_size > 10_000


@pytest.mark.slow
def test_where_assumption_2_holds_on_the_boundary_matches_braking(cache):
    """The boundary states are on h_s = 0 in the box; Assumption 2's verdict agrees with the ACC's closed form
    (checked here, not in the code: v_f - v_l < tau_d (F_r(v_f) + u_max) / M); every failing state the kernel
    decides is unavoidable, and a braking run independent of the grid confirms each one."""
    from test_viability import braking_max_h

    from ptzcbf_bench.reproduce.viability import assumption2_on_boundary
    from ptzcbf_bench.viability import kernel_for_case

    case = registry().scenario("acc_seed_4_2").cases()[0]
    kernel = kernel_for_case(case, COARSE)
    got = assumption2_on_boundary(case, kernel, count=80, seed=1)
    assert got["points"] >= 60 and got["holds"] + got["fails"] == got["points"]
    assert 0.2 < got["holds_share"] < 0.8  # over v_l in [0, 30] it fails where the follower is much faster
    assert got["fails_labels"]["avoidable"] == 0 and got["holds_labels"]["unavoidable"] == 0 and got["coincide"]
    assert got["fails_labels"]["unavoidable"] > 0
    assert got["fails_unavoidable_share"] == pytest.approx(got["fails_labels"]["unavoidable"] / got["fails"])
    # the same draw, judged here by the closed form and braking
    from ptzcbf_bench.verify.boxes import StateBox, boundary_point

    box = StateBox(kernel.lower, kernel.upper, kernel.names)
    rng = np.random.default_rng(1)
    X = [boundary_point(case.spec.safe, x, box=box) for x in rng.uniform(box.lower, box.upper, size=(80, 3))]
    X = np.array([np.clip(y, box.lower, box.upper) for y in X if y is not None and box.contains(y)])
    assert len(X) == got["points"] and np.allclose(case.spec.safe.value(X), 0.0, atol=1e-6)
    p, ex = case.system.params, case.spec.extras
    Fr = p["f0"] + p["f1"] * X[:, 0] + p["f2"] * X[:, 0] ** 2
    holds = X[:, 0] - X[:, 1] < ex["tau_d"] * (Fr + ex["u_max"]) / p["M"]
    assert int(holds.sum()) == got["holds"]
    labels = kernel.labels(X)
    for x in X[~holds & (labels == UNAVOIDABLE)]:
        assert braking_max_h(case, x) > 0.0


def test_reproduce_without_viability_writes_no_columns_and_no_section(tmp_path):
    from ptzcbf_bench.reproduce import reproduce

    kw = dict(methods=["clf_cbf"], scenarios=["acc_seed_4_2"], overrides={"v_f0": 20.0, "horizon": 1.0, "dt": 0.05})
    table = reproduce(tmp_path / "off", viability=False, **kw)
    assert not any(c in table.columns for c in COLUMNS)
    assert not (tmp_path / "off" / "viability.json").exists()
    assert 'id="viable-set"' not in (tmp_path / "off" / "report.html").read_text()
