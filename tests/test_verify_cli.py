"""``ptzcbf-bench verify``: --set, --method-param, module:Class names and reproduce commands that work."""

from __future__ import annotations

import json
import shlex
import sys
import textwrap
from pathlib import Path

import pytest

from ptzcbf_bench.cli import main
from ptzcbf_bench.verify.context import CheckContext


def _verdicts(path: Path) -> list[dict]:
    return json.loads(path.read_text())["verdicts"]


def _rerun(command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> list[dict]:
    """Run a printed reproduce command in ``tmp_path`` (its own ``--out``) and read what it wrote."""
    argv = shlex.split(command)
    assert argv[:2] == ["ptzcbf-bench", "verify"]
    monkeypatch.chdir(tmp_path)
    assert main(argv[1:]) == 0
    out = argv[argv.index("--out") + 1]
    assert "/" not in out and out.endswith(".json")
    return _verdicts(tmp_path / out)


def test_set_and_method_param_reach_the_runs_and_the_reproduce_command(tmp_path, monkeypatch):
    out = tmp_path / "v.json"
    base = ["verify", "--method", "pt_zcbf", "--scenario", "acc_seed_4_2", "--property", "input_bounds"]
    assert main([*base, "--set", "v_f0=20", "--method-param", "s_bar=-20", "--out", str(out)]) == 0
    (v,) = _verdicts(out)
    assert "--set v_f0=20.0" in v["reproduce"] and "--method-param s_bar=-20" in v["reproduce"]
    again = _rerun(v["reproduce"], tmp_path, monkeypatch)[0]
    assert (again["verdict"], again["note"], again["seed"]) == (v["verdict"], v["note"], v["seed"])
    # the swept parameter set by --set is one value: every run starts at v_f0 = 20
    ctx = CheckContext("pt_zcbf", "acc_seed_4_2", overrides={"v_f0": 20.0}, method_params={"s_bar": -20.0})
    assert ctx.sweep_overrides() == [{}]
    assert ctx.case().x0[0] == 20.0
    assert ctx.method().params["s_bar"] == -20.0


def test_a_method_set_differs_from_the_default(tmp_path):
    """--method-param is not ignored: the closed loop differs."""
    a = CheckContext("pt_zcbf", "acc_seed_4_2", overrides={"v_f0": 14.0})
    b = CheckContext("pt_zcbf", "acc_seed_4_2", overrides={"v_f0": 14.0}, method_params={"s_bar": -20.0})
    assert float(a.run().h_s.max()) != float(b.run().h_s.max())


_MODULE = """
    from ptzcbf_bench.methods.pt_zcbf import PTZCBF


    class Unregistered(PTZCBF):
        name = "my_unregistered_pt_zcbf"
"""


def test_module_class_names_an_unregistered_method_and_its_reproduce_finds_it(tmp_path, monkeypatch):
    (tmp_path / "my_methods_mod.py").write_text(textwrap.dedent(_MODULE))
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "v.json"
    argv = ["verify", "--method", "my_methods_mod:Unregistered", "--scenario", "acc_seed_4_2"]
    assert main([*argv, "--property", "input_bounds", "--out", str(out)]) == 0
    (v,) = _verdicts(out)
    assert v["method"] == "my_unregistered_pt_zcbf"
    assert "--method my_methods_mod:Unregistered" in v["reproduce"]
    again = _rerun(v["reproduce"], tmp_path, monkeypatch)[0]
    assert (again["method"], again["verdict"], again["note"]) == (v["method"], v["verdict"], v["note"])


def test_unregistered_class_object_gets_an_importable_reproduce_command():
    from ptzcbf_bench.methods.pt_zcbf import PTZCBF

    ctx = CheckContext(PTZCBF, "acc_seed_4_2")
    assert "--method pt_zcbf " in ctx.reproduce("qp_feasible")  # registered: its name
    ours = type("Local", (PTZCBF,), {"name": "local_one", "__module__": __name__, "__qualname__": "Local"})
    cmd = CheckContext(ours, "acc_seed_4_2").reproduce("qp_feasible", overrides={"x0": [1.0, 2.0, 3.0]})
    assert f"--method {__name__}:Local" in cmd
    assert "--set x0=1.0,2.0,3.0" in cmd


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--method", "no_such_module_xyz:Cls"], "cannot import it"),
        (["--method", "ptzcbf_bench.methods.pt_zcbf:NoSuchClass"], "cannot import it"),
        (["--method", "ptzcbf_bench.solvers.quadprog_:QuadprogBackend"], "Method subclass"),
        (["--method", "pt_zcbf", "--set", "no_such_param=1"], "no_such_param"),
        (["--method", "pt_zcbf", "--set", "v_f0=abc"], "not a number"),
        (["--method", "pt_zcbf", "--set", "x0=1,a,3"], "comma-separated numbers"),
        (["--method", "pt_zcbf", "--set", "v_f0=1", "--set", "v_f0=2"], "give each key once"),
        (["--method", "pt_zcbf", "--method-param", "s_bar"], "KEY=VALUE"),
        # refused before any run, not turned into error / not_applicable verdicts
        (["--method", "pt_zcbf", "--set", "x0=1,2"], "expected 3 numbers"),
        (["--method", "pt_zcbf", "--method-param", "gamma1=abc"], "gamma1=abc"),
    ],
)
def test_bad_verify_arguments_one_line_status_2(tmp_path, capsys, extra, needle):
    out = tmp_path / "v.json"
    argv = ["verify", *extra, "--scenario", "acc_seed_4_2", "--property", "input_bounds", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_toml_scenario_reproduce_names_the_file(tmp_path, monkeypatch):
    src = Path(__file__).resolve().parents[1] / "benchmarks" / "scenarios" / "fig1_single_integrator.toml"
    scen = tmp_path / "mine.toml"
    scen.write_text(src.read_text())
    out = tmp_path / "v.json"
    argv = ["verify", "--method", "pt_zcbf", "--scenario", str(scen), "--property", "input_bounds"]
    assert main([*argv, "--out", str(out)]) == 0
    (v,) = _verdicts(out)
    assert f"--scenario {scen}" in v["reproduce"]
    assert sys.modules.get("ptzcbf_bench") is not None


def test_simulate_takes_the_same_x0_vector_as_verify(tmp_path):
    """``--set x0=a,b,c`` is read by one parser for every subcommand: simulate starts there."""
    import pandas as pd

    out = tmp_path / "run.parquet"
    argv = ["simulate", "--scenario", "acc_seed_4_2", "--method", "pt_zcbf", "--solver", "quadprog"]
    assert main([*argv, "--set", "v_f0=20", "--set", "x0=21,9,140", "--horizon", "0.1", "--out", str(out)]) == 0
    first = pd.read_parquet(out).iloc[0]
    assert (first["v_f"], first["v_l"], first["D"]) == (21.0, 9.0, 140.0)
