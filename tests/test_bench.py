"""The solver benchmark: columns, verdicts, aggregation math, profiles, closed loop, CLI errors.

No timing assertions: times are measured, never judged, in tests.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ptzcbf_bench.bench import core as bench
from ptzcbf_bench.bench.core import BenchConfig, plan_configs, run_replay, shifted_geometric_mean, summarize
from ptzcbf_bench.bench.replay import ReplaySet, load_replay
from ptzcbf_bench.cli import main
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP, Tolerance
from ptzcbf_bench.model.registry import Registry
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.solvers.base import RawResult
from ptzcbf_bench.solvers.daqp_ import DAQPBackend
from ptzcbf_bench.solvers.quadprog_ import QuadprogBackend

SHIPPED = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "acc_seed_small.npz"


class LiarBackend(QuadprogBackend):
    """Claims OPTIMAL with a perturbed answer: every solve must count as a failure."""

    name = "liar"

    def _solve(self, qp: QP) -> RawResult:
        raw = super()._solve(qp)
        assert raw.z is not None
        return RawResult(raw.z + 1e-2 * (1.0 + np.abs(raw.z)), raw.y, Status.OPTIMAL, "solved (lying)", 1)


class DoubterBackend(QuadprogBackend):
    """Always claims the (feasible) QP is infeasible."""

    name = "doubter"

    def _solve(self, qp: QP) -> RawResult:
        return RawResult(None, None, Status.PRIMAL_INFEASIBLE, "infeasible (wrong)", 1)


@pytest.fixture(scope="module")
def tiny() -> ReplaySet:
    """30 QPs of the shipped ACC set, spread over both scenarios."""
    rs = load_replay(SHIPPED)
    return rs.select(np.linspace(0, len(rs) - 1, 30).astype(int))


@pytest.fixture(scope="module")
def reg() -> Registry:
    r = Registry(load_entry_points=False)
    for cls in (QuadprogBackend, DAQPBackend, LiarBackend, DoubterBackend):
        r.register("solvers", cls.name, cls)
    return r


@pytest.fixture(scope="module")
def result(tiny: ReplaySet, reg: Registry) -> bench.BenchResult:
    configs = plan_configs("quadprog,daqp,liar,doubter", "default", "native,cold", "none,inputs", reg=reg)
    return run_replay(tiny, configs, reg=reg, warmup=2)


def test_columns_are_the_documented_ones(result: bench.BenchResult) -> None:
    assert list(result.solves.columns) == bench.SOLVES_COLUMNS
    summary = summarize(result.solves)
    assert list(summary.columns) == bench.SUMMARY_COLUMNS
    for col in bench.SOLVES_COLUMNS + bench.SUMMARY_COLUMNS:
        assert re.search(rf"\b{re.escape(col)}\b", bench.__doc__ or ""), f"{col} not documented"
    for col in ("ref_status", "ref_diff", "b_decade", "y_decade", "ref_active", "driver", "t_minus_T"):
        assert col in result.problems


def test_verdicts(result: bench.BenchResult) -> None:
    summary = summarize(result.solves).set_index(["tier", "config"])
    for tier in ("native", "cold"):
        for cfg in ("quadprog/default", "daqp/default/ws-on", "daqp/default/ws-off/inputs"):
            if (tier, cfg) not in summary.index:
                continue
            row = summary.loc[(tier, cfg)]
            assert row["success_rate"] == 1.0 and row["correct_status_rate"] == 1.0, (tier, cfg)
        liar = summary.loc[(tier, "liar/default")]
        assert liar["success_rate"] == 0.0
        assert liar["correct_status_rate"] == 0.0
        assert liar["n_false_optimal"] == liar["n"] == 30
        assert liar["n_claimed_optimal"] == 30
        assert math.isnan(liar["time_median_us"])  # failures are never charged a time
        doubter = summary.loc[(tier, "doubter/default")]
        assert doubter["success_rate"] == 0.0 and doubter["correct_status_rate"] == 0.0
        assert doubter["n_false_infeasible"] == 30
    cold = result.solves[(result.solves["tier"] == "cold") & (result.solves["config"] == "daqp/default")]
    assert cold["setup"].all()  # a fresh session per QP in the cold tier
    native = result.solves[(result.solves["tier"] == "native") & (result.solves["config"] == "daqp/default/ws-on")]
    assert native["setup"].tolist() == [True] + [False] * 29
    assert result.reference.summary()["max_rel_diff"] < 1e-9  # the two exact references agree


def test_shifted_geometric_mean() -> None:
    assert shifted_geometric_mean([0.0, 90.0], shift=10.0) == pytest.approx(math.sqrt(10 * 100) - 10)
    assert shifted_geometric_mean([5.0, 5.0, 5.0], shift=10.0) == pytest.approx(5.0)
    assert shifted_geometric_mean([1.0, 100.0], shift=0.0) == pytest.approx(10.0)
    # a shift far above the data (qpbenchmark's 10 s on microseconds) flattens to the mean
    assert shifted_geometric_mean([1.0, 3.0], shift=1e7) == pytest.approx(2.0, rel=1e-6)
    assert math.isnan(shifted_geometric_mean([]))
    with pytest.raises(InvalidArgument):
        shifted_geometric_mean([-20.0], shift=10.0)


def test_performance_profile_hand_made() -> None:
    times = pd.DataFrame({"A": [1.0, 2.0, 4.0, np.nan], "B": [2.0, 1.0, np.inf, np.nan]})
    prof = bench.performance_profile(times, taus=[1.0, 1.5, 2.0, 100.0])
    assert prof.loc[1.0].tolist() == [0.5, 0.25]  # A fastest on QPs 0 and 2, B on 1; nobody on 3
    assert prof.loc[1.5].tolist() == [0.5, 0.25]
    assert prof.loc[2.0].tolist() == [0.75, 0.5]
    assert prof.loc[100.0].tolist() == [0.75, 0.5]  # rho(inf) = success rate
    auto = bench.performance_profile(times)
    assert auto.index.tolist() == [1.0, 2.0]


def test_plan_configs_tiers_and_variants() -> None:
    configs = plan_configs("osqp,quadprog,cvxpy", "default,matched", "native,cold,qpsolvers,cvxpy", "none")
    by_tier: dict[str, list[BenchConfig]] = {}
    for c in configs:
        by_tier.setdefault(c.tier, []).append(c)
    assert {c.label for c in by_tier["native"]} == {
        "osqp/default/ws-on",
        "osqp/default/ws-off",
        "osqp/matched/ws-on",
        "osqp/matched/ws-off",
        "quadprog/default",
        "quadprog/matched",
    }
    assert all(c.warm_start == "n/a" for c in by_tier["cold"])
    assert {c.inner for c in by_tier["cvxpy"]} == {"CLARABEL", "OSQP"}
    assert all(c.solver == "cvxpy" for c in by_tier["cvxpy"])
    assert {c.inner for c in by_tier["qpsolvers"]} == {"osqp", "quadprog"}
    assert len({(c.tier, c.label) for c in configs}) == len(configs)


@pytest.mark.parametrize(
    ("kwargs", "arg"),
    [
        ({"solvers": "nope"}, "--solvers"),
        ({"settings": "fast"}, "--settings"),
        ({"tiers": "gpu"}, "--tiers"),
        ({"scalings": "huge"}, "--scaling"),
        ({"warm_starts": "maybe"}, "--warm-start"),
        ({"solvers": "cvxpy", "tiers": "cvxpy", "cvxpy_inner": "NOPE"}, "--cvxpy-inner"),
    ],
)
def test_plan_configs_errors_name_the_argument(kwargs: dict[str, str], arg: str) -> None:
    args = {"solvers": "quadprog", **kwargs}
    with pytest.raises(InvalidArgument, match=f"^{arg}="):
        plan_configs(**args)  # type: ignore[arg-type]


def test_qpsolvers_tier_and_scaled_outputs(tiny: ReplaySet, tmp_path: Path) -> None:
    pytest.importorskip("qpsolvers")
    configs = plan_configs("quadprog,daqp", "default", "qpsolvers", "none,inputs+cost")
    res = run_replay(tiny.select(range(12)), configs, warmup=1)
    summary = summarize(res.solves)
    assert (summary["success_rate"] == 1.0).all()
    assert (res.solves.loc[res.solves["scaling"] != "none", "scale_us"] > 0).all()
    meta = bench.bench_meta(
        res,
        command="test",
        replay_info={"source": "tiny"},
        threads={},
        x_tol=bench.X_TOL,
        tolerance=Tolerance(),
        warmup=1,
        repeat=1,
    )
    written = bench.write_results(tmp_path / "out", res, summary, meta)
    names = {p.name for p in written}
    assert {"solves.parquet", "summary.csv", "summary.parquet", "meta.json", "perf_profile.png"} <= names
    back = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert list(back.columns) == bench.SUMMARY_COLUMNS
    m = json.loads((tmp_path / "out" / "meta.json").read_text())
    assert m["machine"]["cpu_count"] >= 1 and "numpy" in m["versions"] and m["shift_us"] == 10.0
    assert m["configs"]["qpsolvers|quadprog/default"]["solver_settings"] == {"solver": "quadprog"}


def test_closed_loop(reg: Registry, acc_case) -> None:
    from ptzcbf_bench.model.registry import registry

    acc_case.horizon = 0.3
    full = registry()
    configs = [
        BenchConfig("native", "daqp", "default", "on"),
        BenchConfig("native", "daqp", "matched", "off", "inputs"),
    ]
    per_case, summary = bench.run_closed_loop([acc_case], configs, reg=full)
    assert list(per_case.columns) == bench.CLOSED_LOOP_COLUMNS
    assert len(per_case) == 2 and len(summary) == 2
    assert (per_case["steps"] == 31).all()
    assert (per_case["success_rate"] == 1.0).all() and (per_case["max_dx_ref"] < 1e-6).all()


# -- the command line ------------------------------------------------------------------
def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(["bench", *argv])
    captured = capsys.readouterr()
    return code, captured.err


@pytest.mark.parametrize(
    ("extra", "arg"),
    [
        (["--solvers", "quadprog,nope"], "--solvers"),
        (["--settings", "fast"], "--settings"),
        (["--tiers", "native,warp"], "--tiers"),
        (["--scaling", "x"], "--scaling"),
        (["--repeat", "0"], "--repeat"),
    ],
)
def test_cli_bad_arguments(extra: list[str], arg: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    code, err = _cli(["--replay", str(SHIPPED), "--out", str(out), *extra], capsys)
    assert code == 2
    assert f"error: {arg}=" in err
    assert not out.exists()


def test_cli_bad_replay(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"garbage")
    for source in (str(bad), str(tmp_path / "missing.npz"), "no_such_scenario"):
        code, err = _cli(["--replay", source, "--solvers", "quadprog", "--out", str(tmp_path / "o")], capsys)
        assert code == 2 and "error: --replay=" in err, err
    assert not (tmp_path / "o").exists()  # refused before anything is created (not even an empty --out)


def test_cli_unwritable_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, err = _cli(["--replay", str(SHIPPED), "--solvers", "quadprog", "--out", str(blocker / "sub")], capsys)
    assert code == 2 and "error: --out=" in err


def test_cli_suite_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    suite = tmp_path / "s.toml"
    suite.write_text('replay = "x.npz"\nspeed = "ludicrous"\n')
    code, err = _cli(["--suite", str(suite)], capsys)
    assert code == 2 and "error: --suite=" in err and "speed" in err
    code, err = _cli(["--suite", str(tmp_path / "none.toml")], capsys)
    assert code == 2 and "error: --suite=" in err
    code, err = _cli(["--solvers", "quadprog", "--out", str(tmp_path)], capsys)
    assert code == 2 and "error: --replay=" in err


def test_cli_suite_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    suite = tmp_path / "suites" / "tiny.toml"
    suite.parent.mkdir()
    suite.write_text(
        f'replay = "{SHIPPED}"\nsolvers = ["quadprog", "daqp"]\nsettings = ["default"]\n'
        'tiers = ["native"]\nwarm_start = ["on"]\nlimit = 15\nwarmup = 2\nout = "../results"\n'
    )
    code = main(["bench", "--suite", str(suite), "--scaling", "none,inputs"])
    printed = capsys.readouterr().out
    assert code == 0
    out = tmp_path / "results"
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == 4 and (summary["success_rate"] == 1.0).all()
    assert "tier native" in printed and "daqp/default/ws-on/inputs" in printed
    meta = json.loads((out / "meta.json").read_text())
    assert meta["command"].startswith("ptzcbf-bench bench --replay ")
    assert "--scaling none,inputs" in meta["command"] and "--limit 15" in meta["command"]
    assert meta["replay"]["n_qps"] == 15 and len(meta["replay"]["sha256"]) == 64
    assert (out / "perf_profile.png").stat().st_size > 0


def test_cli_records_a_scenario(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    saved = tmp_path / "rec.npz"
    argv = ["--replay", "acc_seed_4_2", "--set", "v_f0=20", "--set", "horizon=0.5", "--stride", "5"]
    argv += ["--solvers", "daqp", "--tiers", "native", "--settings", "matched", "--warm-start", "off"]
    code, err = _cli([*argv, "--save-replay", str(saved), "--out", str(tmp_path / "o")], capsys)
    assert code == 0, err
    rs = load_replay(saved)
    assert len(rs) == 11 and rs.provenance["step"].tolist() == list(range(0, 51, 5))


def test_cli_replay_takes_a_scenario_file_like_simulate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    toml = tmp_path / "mine.toml"
    # the same name as a built-in: the file's scenario is the one recorded, the registry stays untouched
    toml.write_text('[scenario]\nname = "acc_seed_4_2"\ntemplate = "acc_seed_4_2"\n\n[params]\nhorizon = 2.0\n')
    out = tmp_path / "o"
    argv = ["--replay", str(toml), "--solvers", "quadprog", "--set", "v_f0=30", "--stride", "20", "--out", str(out)]
    code, err = _cli(argv, capsys)
    assert code == 0, err
    problems = pd.read_parquet(out / "problems.parquet")
    assert len(problems) == 11  # the file's horizon, 2 s at dt = 0.01 s: steps 0, 20, ..., 200
    from ptzcbf_bench.model.registry import registry

    assert registry().scenario("acc_seed_4_2").defaults["horizon"] != 2.0
