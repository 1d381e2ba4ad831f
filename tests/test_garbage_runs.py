"""A run whose inputs are mostly not the QP's says so (issue 28: garbage runs that look fine).

The rule (:func:`ptzcbf_bench.engine.metrics.failed_check`): more than 5 % of the steps failed the
independent check, or the first step did (the failure policy chose the input before the QP ever
did). ``simulate`` then warns on stderr with the count, the statuses and the fixes to try, and
still exits 0 (the run is a finding, not an error).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ptzcbf_bench.cli import main
from ptzcbf_bench.engine.metrics import failed_check


def run_with(status):
    return SimpleNamespace(records={"status": np.array(status)})


@pytest.mark.parametrize(
    ("status", "said"),
    [
        (["optimal"] * 100, ""),
        (["optimal"] * 96 + ["inaccurate"] * 4, ""),  # 4 %, not at the start: no finding
        (["optimal"] * 94 + ["inaccurate"] * 6, "6 of 100 steps (6.0 %) failed the independent check (inaccurate 6)"),
        (
            ["max_iter"] + ["optimal"] * 99,
            "1 of 100 steps (1.0 %) failed the independent check (max_iter 1); the first 1",
        ),
        (
            ["inaccurate"] * 3,
            "3 of 3 steps (100.0 %) failed the independent check (inaccurate 3); no step was accepted",
        ),
    ],
)
def test_the_rule(status, said):
    got = failed_check(run_with(status))
    assert got.startswith(said) if said else got == ""


def test_simulate_warns_about_a_run_that_is_mostly_held_inputs(tmp_path, capsys):
    out = tmp_path / "run.csv"
    args = ["simulate", "--scenario", "acc_seed_4_2", "--solver", "osqp", "--set", "v_f0=30", "--horizon", "6"]
    assert main([*args, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "steps" in err and "failed the independent check" in err and "before any accepted one" in err
    assert "--profile matched" in err and "--on-failure fallback" in err
    assert out.exists()


def test_a_healthy_run_says_nothing_of_the_kind(tmp_path, capsys):
    out = tmp_path / "run.csv"
    assert (
        main(["simulate", "--scenario", "acc_seed_4_2", "--set", "v_f0=30", "--horizon", "2", "--out", str(out)]) == 0
    )
    assert "failed the independent check" not in capsys.readouterr().err


@pytest.mark.parametrize(
    ("setting", "words"), [("eps_abs=-1", "eps_abs must be nonnegative"), ("max_iter=0", "max_iter")]
)
def test_settings_the_solver_refuses_stop_before_the_run_in_one_line(tmp_path, capfd, setting, words):
    out = tmp_path / "run.csv"
    args = ["simulate", "--scenario", "acc_seed_4_2", "--solver", "osqp", "--set", "v_f0=30", "--horizon", "1"]
    assert main([*args, "--setting", setting, "--out", str(out)]) == 2
    got = capfd.readouterr()
    assert got.out == ""  # the solver's C messages are not on the terminal
    lines = [ln for ln in got.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "refuses these settings" in lines[0] and words in lines[0]
    assert not out.exists()


def test_settings_the_solver_accepts_are_not_refused():
    from ptzcbf_bench import registry

    be = registry().solver("osqp")(settings={"eps_abs": 1e-9, "max_iter": 1})
    assert be.settings["max_iter"] == 1


def test_a_scenario_factory_overflow_is_one_line_not_a_traceback(tmp_path, capsys):
    out = tmp_path / "run.csv"
    args = ["simulate", "--scenario", "acc_seed_4_2", "--set", "M=1e300", "--set", "v_f0=30", "--out", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "cannot be built with them (OverflowError" in err and "Traceback" not in err and not out.exists()


def test_a_start_outside_the_validity_limits_is_refused(tmp_path, capsys):
    out = tmp_path / "run.csv"
    args = ["simulate", "--scenario", "acc_seed_4_2", "--set", "D0=-10", "--set", "v_f0=30", "--out", str(out)]
    assert main(args) == 2
    assert "x0.D=-10.0: outside the scenario's validity limits 0 <= D <= inf" in capsys.readouterr().err
    assert not out.exists()


def test_a_run_that_leaves_the_validity_limits_is_cut_there_and_says_so(tmp_path, capsys):
    import pandas as pd

    out = tmp_path / "run.csv"
    args = ["simulate", "--scenario", "acc_seed_4_2", "--set", "v_f0=45", "--horizon", "8", "--out", str(out)]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "outside the scenario's declared initial set: v_f = 45 not in [14, 30]" in err
    assert "left the model's validity limits (D >= 0) at t = " in err
    df = pd.read_csv(out)
    assert len(df) < 801 and df["D"].iloc[-1] < 0 <= df["D"].iloc[-2]  # cut after the first sample outside


# -- sweep and reproduce say what simulate says; the summary and the report's first screen record it ----------
def test_sweep_stops_at_validity_warns_and_records_failed_checks(tmp_path, capsys):
    import pandas as pd

    out = tmp_path / "sw"
    args = ["sweep", "--scenario", "acc_seed_4_2", "--set", "v_f0=30,45", "--solver", "osqp,quadprog"]
    assert main([*args, "--horizon", "8", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "1 of 2 cases of acc_seed_4_2 start outside the scenario's declared initial set" in err
    assert "v_f = 45 not in [14, 30]" in err
    assert "the run left the safe set" in err
    assert "failed the independent check" in err and "--profile matched" in err
    assert "the run left the model's validity limits" in err
    index = pd.read_csv(out / "sweep.csv", dtype={"failed_check": str})
    said = index["failed_check"].fillna("")
    assert (said[index["solver"] == "osqp"] != "").all() and (said[index["solver"] == "quadprog"] == "").all()
    cut = index[index["label"].str.startswith("v_f0=45") & (index["solver"] == "quadprog")].iloc[0]
    assert cut["left_validity_t"] > 0
    frame = pd.read_parquet(out / "cases" / f"{cut['key']}.parquet")
    assert frame["D"].iloc[-1] < 0 <= frame["D"].iloc[-2]  # cut after the first sample outside D >= 0
    html = tmp_path / "r.html"
    assert main(["report", str(out), "-o", str(html)]) == 0
    first = html.read_text()
    first = first[first.index('<section id="summary">') : first.index("</section>")]
    assert "Inputs mostly not the QP&#39;s" in first and "pt_zcbf / osqp (2/2)" in first


def test_sweep_refuses_a_start_outside_the_validity_limits(tmp_path, capsys):
    out = tmp_path / "sw"
    assert main(["sweep", "--scenario", "acc_seed_4_2", "--set", "v_f0=30", "--set", "D0=-10", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "D = -10 outside D >= 0" in err and not out.exists()


def test_reproduce_warns_like_simulate(caplog):
    import pandas as pd

    from ptzcbf_bench.cli.reproduce import warn_findings

    table = pd.DataFrame(
        {
            "scenario": ["s", "s", "s"],
            "case": ["a", "b", "c"],
            "method": ["m", "m", "m"],
            "max_h_s": [-1.0, 2.5, 0.5],
            "failed_check": ["", "9 of 10 steps (90.0 %) failed the independent check (inaccurate 9)", ""],
        }
    )
    with caplog.at_level("WARNING", logger="ptzcbf_bench.cli"):
        warn_findings(table)
    text = caplog.text
    assert "m on s left the safe set in 2 of 3 cases: max h_s = 2.5 (case b)" in text
    assert "in 1 of 3 cases the inputs are mostly the failure policy's" in text and "(case b: 9 of 10" in text
    caplog.clear()
    with caplog.at_level("WARNING", logger="ptzcbf_bench.cli"):
        warn_findings(table.assign(max_h_s=-1.0, failed_check=""))
    assert caplog.text == ""
