"""The command line: list, simulate, reproduce, and its errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from ptzcbf_bench.cli import list_rows, main
from ptzcbf_bench.model.registry import registry

COLUMNS = ["t", "v_f", "v_l", "D", "u", "delta1", "delta2", "h_g", "h_s", "status", "solve_time_s"]


def test_list_json_agrees_with_registry(capsys):
    assert main(["list", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    reg = registry()
    for kind in ("methods", "solvers", "systems", "scenarios"):
        assert {r["name"] for r in data[kind] if r["source"] != "BROKEN"} == set(reg.names(kind))
    solvers = {r["name"]: r for r in data["solvers"]}
    for name in reg.names("solvers"):
        av = reg.solver(name).availability()
        assert solvers[name]["available"] == ("yes" if av.available else "no")
        assert solvers[name]["version"] == av.version


def test_list_reports_unavailable_solver_with_reason(monkeypatch):
    from ptzcbf_bench.solvers.quadprog_ import QuadprogBackend

    monkeypatch.setattr(QuadprogBackend, "module", "quadprog_not_installed_here")
    rows = {r["name"]: r for r in list_rows()["solvers"]}
    assert rows["quadprog"]["available"] == "no"
    assert "quadprog_not_installed_here" in rows["quadprog"]["reason"]


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_simulate_writes_one_row_per_step(tmp_path, suffix, capsys):
    out = tmp_path / f"run{suffix}"
    rc = main(
        [
            "simulate",
            "--scenario",
            "acc_seed_4_2",
            "--method",
            "pt_zcbf",
            "--solver",
            "quadprog",
            "--set",
            "v_f0=30",
            "--dt",
            "0.01",
            "--horizon",
            "2",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    df = pd.read_csv(out) if suffix == ".csv" else pd.read_parquet(out)
    assert list(df.columns[: len(COLUMNS)]) == COLUMNS
    assert len(df) == 201
    assert df["t"].iloc[-1] == pytest.approx(2.0)
    assert df["v_f"].iloc[0] == 30.0
    assert (df["status"] == "optimal").all()
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--method", "nope"], "unknown method 'nope'; available: "),
        (["--solver", "nope"], "unknown solver 'nope'; available: "),
        (["--set", "v_f1=3"], "v_f1=3.0: unknown parameter of scenario 'acc_seed_4_2'"),
        (["--set", "v_f0=abc"], "--set='v_f0=abc'"),
        (["--set", "T=0"], "T=0.0"),
        (["--set", "T=-1"], "T=-1.0"),
        (["--dt", "0"], "dt=0.0"),
        (["--dt", "0.3"], "whole multiple"),
        (["--set", "v_f0=nan"], "v_f0=nan"),
        (["--set", "u_max_g=0"], "u_max_g=0.0"),
    ],
)
def test_simulate_bad_input_one_line_and_no_file(tmp_path, capsys, args, needle):
    out = tmp_path / "run.csv"
    base = ["simulate", "--scenario", "acc_seed_4_2", "--set", "v_f0=30", "--horizon", "1", "--out", str(out)]
    rc = main(base + args)
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_unknown_scenario_and_bad_suffix(tmp_path, capsys):
    assert main(["simulate", "--scenario", "nope", "--out", str(tmp_path / "a.csv")]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario 'nope'; available: " in err and "acc_seed_4_2" in err
    assert main(["simulate", "--scenario", "acc_seed_4_2", "--set", "v_f0=20", "--out", str(tmp_path / "a.txt")]) == 2
    assert "--out=" in capsys.readouterr().err


def test_simulate_sweep_without_value_is_refused(tmp_path, capsys):
    assert main(["simulate", "--scenario", "acc_seed_4_2", "--out", str(tmp_path / "a.csv")]) == 2
    assert "pick one with --set v_f0=VALUE" in capsys.readouterr().err


def test_debug_shows_the_exception(tmp_path):
    from ptzcbf_bench.model.errors import UnknownNameError

    with pytest.raises(UnknownNameError):
        main(["--debug", "simulate", "--scenario", "nope", "--out", str(tmp_path / "a.csv")])


@pytest.mark.e2e
def test_console_script_runs():
    exe = Path(sys.executable).with_name("ptzcbf-bench")
    proc = subprocess.run([str(exe), "list", "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "pt_zcbf" in proc.stdout


@pytest.mark.e2e
def test_reproduce_writes_figures_and_summary(tmp_path, capsys):
    out = tmp_path / "seed"
    rc = main(["reproduce", "--out", str(out), "--horizon", "6"])
    assert rc == 0
    summary = pd.read_csv(out / "summary.csv")
    reg = registry()
    manifest = json.loads((out / "manifest.json").read_text())
    for sc in ("acc_seed_4_2", "acc_seed_4_3"):
        ran = set(summary.loc[summary["scenario"] == sc, "method"])
        skipped = set(manifest["skipped"].get(sc, {}))
        assert ran | skipped == set(reg.names("methods")) and not ran & skipped
        assert "pt_zcbf" in ran
        for name in skipped:  # a skipped method really refuses the scenario
            case = reg.scenario(sc).cases({"horizon": 6.0})[0]
            assert reg.method(name).not_applicable(case.system, case.spec)
    assert len(summary) == 17 * len(set(summary.loc[summary["scenario"] == "acc_seed_4_2", "method"])) + 9 * len(
        set(summary.loc[summary["scenario"] == "acc_seed_4_3", "method"])
    )
    for sc, nums in (("acc_seed_4_2", (2, 3, 4)), ("acc_seed_4_3", (5, 6, 7))):
        figs = sorted(p.name for p in (out / sc / "pt_zcbf").glob("fig*.png"))
        assert [f[:4] for f in figs] == [f"fig{n}" for n in nums]
        assert all((out / sc / "pt_zcbf" / f).stat().st_size > 5000 for f in figs)
    assert manifest["command"].startswith("ptzcbf-bench reproduce")


def test_simulate_accepts_a_scenario_file_and_method_params(tmp_path):
    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "ames.csv"
    rc = main(
        [
            "simulate",
            "--scenario",
            str(root / "benchmarks/scenarios/acc_ames.toml"),
            "--method",
            "clf_cbf",
            "--solver",
            "daqp",
            "--horizon",
            "2",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    df = pd.read_csv(out)
    assert list(df.columns[:4]) == ["t", "p", "v", "z"] and len(df) == 101
    out2 = tmp_path / "f1.csv"
    rc = main(
        [
            "simulate",
            "--scenario",
            "fig1_single_integrator",
            "--method",
            "segmented",
            "--method-param",
            "base=clf_cbf",
            "--horizon",
            "1",
            "--out",
            str(out2),
        ]
    )
    assert rc == 0 and len(pd.read_csv(out2)) > 1


def test_simulate_method_param_errors(tmp_path, capsys):
    base = [
        "simulate",
        "--scenario",
        "acc_seed_4_2",
        "--set",
        "v_f0=30",
        "--horizon",
        "1",
        "--out",
        str(tmp_path / "a.csv"),
    ]
    assert main([*base, "--method-param", "gama1=3"]) == 2
    assert "gama1=3: unknown parameter of method 'pt_zcbf'" in capsys.readouterr().err
    assert main([*base, "--method-param", "oops"]) == 2
    assert "--method-param='oops': expected KEY=VALUE" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


@pytest.mark.e2e
def test_reproduce_in_processes_matches_serial(tmp_path):
    from ptzcbf_bench.reproduce import reproduce

    kw = dict(methods=["pt_zcbf", "clf_cbf"], scenarios=["acc_seed_4_3"], overrides={"horizon": 2.0}, report=False)
    serial = reproduce(tmp_path / "serial", jobs=1, **kw)
    parallel = reproduce(tmp_path / "parallel", jobs=2, **kw)
    timing = [c for c in serial.columns if "time_median" in c]
    pd.testing.assert_frame_equal(serial.drop(columns=timing), parallel.drop(columns=timing))
    a = pd.read_parquet(tmp_path / "serial/acc_seed_4_3/clf_cbf/trajectories.parquet")
    b = pd.read_parquet(tmp_path / "parallel/acc_seed_4_3/clf_cbf/trajectories.parquet")
    cols = [c for c in a.columns if not c.endswith("time_s")]
    pd.testing.assert_frame_equal(a[cols], b[cols])


# -- what a new user trips over (issue 16) ------------------------------------------------------------
SIM = ["simulate", "--scenario", "acc_seed_4_2", "--horizon", "1"]


def test_simulate_diverged_run_warns_and_exits_1(tmp_path, capsys):
    from ptzcbf_bench.cli.simulate import DIVERGED

    out = tmp_path / "run.csv"
    assert main([*SIM, "--set", "v_f0=1e30", "--out", str(out)]) == DIVERGED == 1
    err = capsys.readouterr().err
    assert "warning: run acc_seed_4_2 v_f0=1e+30 stopped early: non-finite state after step 0" in err
    assert "1 of 101 samples written; exit status 1 (diverged)" in err
    assert len(pd.read_csv(out)) == 1  # what was computed is kept


def test_simulate_warns_when_the_run_leaves_the_safe_set(tmp_path, capsys):
    argv = [*SIM, "--set", "v_f0=30", "--set", "D0=20", "--out", str(tmp_path / "run.csv")]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "warning: the run left the safe set: max h_s = 48.535 at t = 1 s" in err
    assert main(["--quiet", *argv]) == 0 and capsys.readouterr().err == ""  # --quiet: errors only
    assert main([*argv, "-q"]) == 0 and capsys.readouterr().err == ""  # after the subcommand too
    assert main(["-v", *argv]) == 0 and "left the safe set" in capsys.readouterr().err


def test_simulate_max_memory_and_setting_options(tmp_path, capsys):
    out = tmp_path / "run.csv"
    base = [*SIM, "--set", "v_f0=30", "--out", str(out)]
    assert main([*base, "--max-memory", "1KiB"]) == 2
    err = capsys.readouterr().err
    assert "steps=100: 100 steps x 16 columns need about" in err and "over the limit of 1 KiB" in err
    assert "--max-memory" in err and not out.exists()
    assert main([*base, "--max-memory", "0", "--solver", "osqp", "--setting", "eps_abs=1e-7"]) == 0
    assert len(pd.read_csv(out)) == 101


def test_reproduce_takes_comma_lists_defaults_to_an_untracked_folder_and_summarises_verdicts(
    tmp_path, capsys, monkeypatch
):
    import ptzcbf_bench.reproduce as rep
    from ptzcbf_bench.cli import build_parser
    from ptzcbf_bench.verify.verdict import Counterexample, Verdict, write_verdicts

    assert build_parser().parse_args(["reproduce"]).out == "results/seed" == rep.DEFAULT_OUT
    assert "/results/" in (Path(__file__).resolve().parents[1] / ".gitignore").read_text().splitlines()
    seen = {}
    ce = Counterexample("state", "h_s", 1.0, 0.0)
    verdicts = [
        Verdict("pt_zcbf", "acc_seed_4_2", "forward_invariance", "holds", elapsed_s=1.0),
        Verdict("pt_zcbf", "acc_seed_4_2", "convergence_by_T", "fails", counterexample=ce, elapsed_s=2.0),
    ]

    def fake(out, **kw):
        seen.update(kw)
        kw["on_verify"](0, 1, "", "", [])
        kw["on_verify"](1, 1, "pt_zcbf", "acc_seed_4_2", verdicts)
        write_verdicts(Path(out) / "verdicts.json", verdicts)
        return pd.DataFrame({"scenario": ["acc_seed_4_2"], "case": ["v_f0=30"], "method": ["pt_zcbf"]})

    monkeypatch.setattr(rep, "reproduce", fake)
    tmp_path.joinpath("seed").mkdir()
    argv = ["reproduce", "--out", str(tmp_path / "seed"), "--method", "pt_zcbf,clf_cbf", "--method", "ft_cbf"]
    assert main([*argv, "--verify", "--no-resume", "--max-memory", "4GiB"]) == 0
    captured = capsys.readouterr()
    assert seen["methods"] == ["pt_zcbf", "clf_cbf", "ft_cbf"] and seen["verify_profile"] == "ci"
    assert seen["resume"] is False and seen["max_memory"] == 4 * 1024**3
    assert "verify: checking 1 method x scenario pairs" in captured.err
    assert "verify [1/1] pt_zcbf / acc_seed_4_2: 1 holds, 1 fails (3.0 s)" in captured.err
    table = captured.out.split("verdicts (profile ci):")[1]
    assert "holds" in table and "fails" in table and "convergence_by_T" in table


# -- start-up: a command imports only what it runs (issue 28) --------------------------------------
_IMPORTED = (
    "import sys; from ptzcbf_bench.cli import main; rc = main({argv!r}); "
    "print(sorted(m for m in {mods!r} if m in sys.modules))"
)


def _imported_by(argv: list[str], mods: tuple[str, ...]) -> list[str]:
    code = _IMPORTED.format(argv=argv, mods=mods)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1].replace("'", '"'))


def test_list_imports_no_pandas_matplotlib_or_verifier():
    assert _imported_by(["list"], ("pandas", "matplotlib", "ptzcbf_bench.verify", "hypothesis", "numba")) == []


def test_help_imports_no_numpy():
    """Building the parser imports no numpy (nor rich): every subcommand module defines its parser with light
    imports and imports what it runs inside ``run``. A failure names the modules that break the rule."""
    from ptzcbf_bench.cli import _COMMANDS

    code = (
        "import sys\nfrom ptzcbf_bench.cli import build_parser\nbuild_parser()\n"
        "print([m for m in ('numpy', 'rich') if m in sys.modules])"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    if proc.stdout.strip() != "[]":
        heavy = []
        for name in _COMMANDS:
            probe = f"import sys\nimport ptzcbf_bench.cli.{name}\nprint('numpy' in sys.modules)"
            out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
            if out.stdout.strip() == "True":
                heavy.append(f"ptzcbf_bench/cli/{name}.py")
        raise AssertionError(f"building the parser imports {proc.stdout.strip()}: at the top of {heavy}")


def test_list_describes_properties_as_the_registry_does():
    """``list`` reads the properties' descriptions from their source; the imported registry agrees."""
    from ptzcbf_bench.cli.list import _static_properties

    static = _static_properties()
    assert static is not None
    reg = registry()
    assert {r["name"] for r in static} == set(reg.names("properties"))
    for row in static:
        assert row["description"] == reg.get("properties", row["name"]).__doc__.strip().splitlines()[0]


def test_parser_constants_equal_the_library_ones():
    """The option defaults the parser repeats (so that it imports nothing heavy) are the library's."""
    from ptzcbf_bench import reproduce
    from ptzcbf_bench.bench import configs, qpb_run
    from ptzcbf_bench.cli import DEFAULT_MAX_MEMORY
    from ptzcbf_bench.cli import bench as cli_bench
    from ptzcbf_bench.cli import reproduce as cli_reproduce
    from ptzcbf_bench.engine import simulate

    assert DEFAULT_MAX_MEMORY == simulate.DEFAULT_MAX_MEMORY
    assert cli_reproduce.DEFAULT_OUT == reproduce.DEFAULT_OUT
    for name in ("TIERS", "SETTINGS", "WARM_STARTS", "CVXPY_INNER", "X_TOL"):
        assert getattr(cli_bench, name) == getattr(configs, name), name
    assert cli_bench.ALL_SETTINGS == qpb_run.ALL_SETTINGS


# -- module:obj / module:Class in every subcommand (issue 28) --------------------------------------
USER_PLUGINS = """
import dataclasses

from ptzcbf_bench.methods.pt_zcbf import PTZCBF
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.solvers.quadprog_ import QuadprogBackend


class MyCBF(PTZCBF):
    name = "my_cbf"


class MyQP(QuadprogBackend):
    name = "my_qp"


SCEN = dataclasses.replace(registry().scenario("acc_seed_4_2"), name="my_scen", description="a user's scenario")


def make():
    return SCEN
"""


@pytest.fixture
def user_plugins(tmp_path, monkeypatch):
    """A user's module ``cli_user_plugins`` nobody registered; the process-wide registry reset around it."""
    from ptzcbf_bench.model.registry import reset_registry

    (tmp_path / "cli_user_plugins.py").write_text(USER_PLUGINS)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "cli_user_plugins", raising=False)
    reset_registry()
    yield "cli_user_plugins"
    reset_registry()


def test_simulate_takes_a_users_scenario_method_and_solver_by_import_path(user_plugins, tmp_path, capsys):
    out = tmp_path / "run.csv"
    args = ["simulate", "--scenario", f"{user_plugins}:make", "--method", f"{user_plugins}:MyCBF"]
    args += ["--solver", f"{user_plugins}:MyQP", "--set", "v_f0=30", "--horizon", "1", "--out", str(out)]
    assert main(args) == 0
    assert "engine:" in capsys.readouterr().out and len(pd.read_csv(out)) == 101


def test_sweep_takes_import_paths_and_keeps_them_in_its_index(user_plugins, tmp_path):
    out = tmp_path / "sw"
    args = ["sweep", "--scenario", f"{user_plugins}:SCEN", "--method", f"{user_plugins}:MyCBF,pt_zcbf"]
    args += ["--solver", f"{user_plugins}:MyQP", "--set", "v_f0=30", "--horizon", "1", "--out", str(out)]
    assert main(args) == 0
    index = pd.read_csv(out / "sweep.csv")
    assert set(index["method"]) == {f"{user_plugins}:MyCBF", "pt_zcbf"}
    assert set(index["scenario"]) == {f"{user_plugins}:SCEN"} and set(index["solver"]) == {f"{user_plugins}:MyQP"}


def test_bench_takes_import_paths(user_plugins, tmp_path):
    out = tmp_path / "b"
    args = ["bench", "--replay", f"{user_plugins}:SCEN", "--method", f"{user_plugins}:MyCBF"]
    args += ["--driver", f"{user_plugins}:MyQP", "--solvers", f"{user_plugins}:MyQP,quadprog", "--tiers", "native"]
    args += ["--settings", "default", "--warm-start", "on", "--set", "v_f0=30", "--set", "horizon=0.5"]
    assert main([*args, "--out", str(out)]) == 0
    summary = pd.read_csv(out / "summary.csv")
    assert {"my_qp", "quadprog"} <= set(summary["solver"])
    assert f"{user_plugins}:MyQP" in json.loads((out / "meta.json").read_text())["command"]


def test_verify_takes_a_scenario_by_import_path(user_plugins, tmp_path):
    out = tmp_path / "v.json"
    args = ["verify", "--scenario", f"{user_plugins}:SCEN", "--method", f"{user_plugins}:MyCBF"]
    assert main([*args, "--property", "kkt_residuals", "--set", "v_f0=30", "--out", str(out)]) == 0
    (verdict,) = json.loads(out.read_text())["verdicts"]
    assert verdict["scenario"] == "my_scen" and f"--scenario {user_plugins}:SCEN" in verdict["reproduce"]


@pytest.mark.slow
def test_reproduce_takes_a_method_and_solver_by_import_path(user_plugins, tmp_path):
    out = tmp_path / "r"
    args = ["reproduce", "--method", f"{user_plugins}:MyCBF", "--solver", f"{user_plugins}:MyQP", "--horizon", "0.5"]
    assert main([*args, "--jobs", "1", "--out", str(out)]) == 0
    assert set(pd.read_csv(out / "summary.csv")["method"]) == {"my_cbf"}


# -- one number per quantity (issue 28) ---------------------------------------------------------------------
def test_bench_terminal_and_report_name_the_two_success_rates_apart_and_agree(tmp_path, capsys):
    """The check's success and qpbenchmark's differ on the same run (absolute vs scaled residuals): both are
    printed under their own names, in percent, with the same explanation in the terminal and the report."""
    from ptzcbf_bench.bench.aggregate import QPB_SUCCESS, SUCCESS

    out = tmp_path / "b"
    replay = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "acc_seed_small.npz"
    args = ["bench", "--replay", str(replay), "--solvers", "quadprog", "--tiers", "native", "--warm-start", "on"]
    assert main([*args, "--limit", "300", "--warmup", "0", "--out", str(out)]) == 0
    terminal = " ".join(capsys.readouterr().out.split())
    assert SUCCESS in terminal and QPB_SUCCESS in terminal
    (line,) = json.loads((out / "meta.json").read_text())["check_vs_qpbenchmark"]
    assert line.startswith(f"quadprog/matched (native): {QPB_SUCCESS} ") and f"% vs {SUCCESS} 100.0 %" in line
    assert "absolute duality gap" in line and " ".join(line.split()) in terminal
    summary = pd.read_csv(out / "summary.csv").set_index("config")
    qpb = pd.read_csv(out / "qpbenchmark.csv").set_index("config")
    assert f"{QPB_SUCCESS} {100 * qpb.loc['quadprog/matched', 'success_rate']:.1f} %" in line
    assert summary.loc["quadprog/matched", "success_rate"] == 1.0
    html = tmp_path / "b.html"
    assert main(["report", str(out), "-o", str(html)]) == 0
    import html as html_lib

    text = " ".join(html_lib.unescape(html.read_text()).split())
    assert line in text and f"{SUCCESS} [%]" in text and f"{QPB_SUCCESS} [%]" in text
    assert "success rate" not in text.lower().replace(f"{QPB_SUCCESS} rate", "")


def test_verify_table_cuts_long_text_at_a_word_not_inside_one():
    from ptzcbf_bench.cli.verify import _shorten

    text = "the safety row is switched off where h_s > s_bar " * 10
    short = _shorten(text)
    assert len(short) <= 220 and short.endswith(" ...")
    assert text.startswith(short.removesuffix(" ...")) and text[len(short) - 4] == " "  # the cut is at a space
    assert _shorten("a few words") == "a few words" and _shorten("") == ""


# -- progress with an estimate (issue 28) ---------------------------------------------------------------------
def test_the_shared_progress_bar_shows_the_time_left(monkeypatch):
    import io

    from rich.console import Console

    import ptzcbf_bench.cli as cli

    buf = io.StringIO()
    monkeypatch.setattr(cli, "progress_console", lambda: Console(file=buf, force_terminal=True, width=150))
    with cli.progress_bar("sweep", "cases", fields="{task.fields[failed]} failed", failed=0) as (prog, task):
        prog.update(task, total=4)
        for i in range(4):
            prog.update(task, advance=1, failed=i)
    text = buf.getvalue()
    assert "4/4" in text and "cases" in text and "3 failed" in text and "left" in text


def test_the_progress_bar_is_silent_off_a_terminal(capsys):
    from ptzcbf_bench.cli import progress_bar

    with progress_bar("x") as (prog, task):
        prog.update(task, total=2, advance=2)
    assert capsys.readouterr().err == ""  # pytest's stderr is not a terminal


def test_reproduce_verify_lines_estimate_the_time_left(capsys, monkeypatch):
    from types import SimpleNamespace

    from ptzcbf_bench.cli import reproduce as cli_reproduce

    clock = iter([100.0, 160.0])
    monkeypatch.setattr("time.monotonic", lambda: next(clock))
    cli_reproduce._verify_line(0, 4, "", "", [])
    cli_reproduce._verify_line(1, 4, "pt_zcbf", "acc_seed_4_2", [SimpleNamespace(verdict="holds", elapsed_s=60.0)])
    err = capsys.readouterr().err
    assert "verify [1/4] pt_zcbf / acc_seed_4_2: 1 holds (60.0 s; 1:00 elapsed, about 3:00 left)" in err


def test_reproduce_in_processes_moves_its_progress_with_the_runs(tmp_path, monkeypatch):
    """With --jobs 2 the bar moves as the workers simulate, not only when a (scenario, method) group ends:
    each run is held 1.5 s after its steps are counted (the forked workers inherit the patch), longer than
    the parent's 0.5 s poll, so the parent sees the counter move while both groups are still running."""
    import time

    import ptzcbf_bench.reproduce as rep

    real = rep.run_case

    def slow(*args, **kwargs):
        out = real(*args, **kwargs)
        time.sleep(1.5)
        return out

    monkeypatch.setattr(rep, "run_case", slow)
    calls: list[tuple[float, int]] = []
    totals: list[int] = []
    rep.reproduce(
        tmp_path / "r", methods=["pt_zcbf", "clf_cbf"], scenarios=["acc_seed_4_2"],
        overrides={"horizon": 2.0, "v_f0": 30.0}, jobs=2, report=False, viability=False,
        progress=lambda n: calls.append((time.time(), n)), on_total=totals.append,
    )  # fmt: skip
    assert sum(n for _t, n in calls) == totals[0] == 400
    ended = min(p.stat().st_mtime for p in (tmp_path / "r").rglob(rep.GROUP_FILE))  # written last in a group
    assert len(list((tmp_path / "r").rglob(rep.GROUP_FILE))) == 2
    assert calls[0][0] < ended, (calls, ended)  # the bar moved before any group had ended
