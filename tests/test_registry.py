"""Registry: entry points (built-ins included), validation, unknown names, the off switch."""

from __future__ import annotations

import sys
import textwrap

import numpy as np
import pytest

from ptzcbf_bench import Method, PluginError, UnknownNameError
from ptzcbf_bench.model.registry import DISABLE_ENV, Registry

BUILTIN = {
    "methods": {"pt_zcbf"},
    "solvers": {"osqp", "clarabel", "proxsuite", "cvxpy", "quadprog", "daqp"},
    "systems": {"acc"},
    "scenarios": {"acc_seed_4_2", "acc_seed_4_3"},
}


def test_builtins_arrive_through_entry_points():
    reg = Registry()
    for kind, names in BUILTIN.items():
        assert names <= set(reg.names(kind)), kind
        for entry in reg.entries(kind):
            if entry.name in names:
                assert entry.source == "ptzcbf-bench"
    assert not [k for k in reg.broken if k[1] in set().union(*BUILTIN.values())]


def test_unknown_name_lists_what_is_available():
    reg = Registry()
    with pytest.raises(UnknownNameError) as info:
        reg.method("pt_zcfb")
    msg = str(info.value)
    assert "unknown method 'pt_zcfb'" in msg and "pt_zcbf" in msg
    with pytest.raises(UnknownNameError, match="quadprog"):
        reg.solver("gurobi")


def test_validation_at_registration():
    reg = Registry(load_entry_points=False)
    with pytest.raises(PluginError, match="subclass"):
        reg.register("methods", "x", object)

    class Abstract(Method):
        name = "abstract"

    with pytest.raises(PluginError, match="abstract"):
        reg.register("methods", "abstract", Abstract)
    from ptzcbf_bench.methods.pt_zcbf import PTZCBF

    with pytest.raises(PluginError, match="must equal"):
        reg.register("methods", "other_name", PTZCBF)
    reg.register("methods", "pt_zcbf", PTZCBF)
    with pytest.raises(PluginError, match="already registered"):
        reg.register("methods", "pt_zcbf", PTZCBF)
    assert reg.names("methods") == ["pt_zcbf"]


@pytest.fixture
def third_party(tmp_path, monkeypatch):
    """A fake installed distribution with one good and one broken method plugin."""
    (tmp_path / "fake_ptz_plugin.py").write_text(
        textwrap.dedent(
            """
            from ptzcbf_bench.methods.pt_zcbf import PTZCBF

            class Mine(PTZCBF):
                name = "mine"
            """
        )
    )
    (tmp_path / "broken_ptz_plugin.py").write_text("raise RuntimeError('boom at import')\n")
    dist = tmp_path / "fake_ptz_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-ptz-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[ptzcbf_bench.methods]\nmine = fake_ptz_plugin:Mine\nbroken = broken_ptz_plugin:Thing\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    yield
    sys.modules.pop("fake_ptz_plugin", None)


def test_third_party_plugin_loads_and_broken_one_is_reported(third_party, monkeypatch):
    monkeypatch.delenv(DISABLE_ENV, raising=False)
    reg = Registry()
    assert "mine" in reg.names("methods")
    assert reg.entries("methods")[reg.names("methods").index("mine")].source == "fake-ptz-plugin"
    assert ("methods", "broken") in reg.broken
    with pytest.raises(PluginError, match="boom at import"):
        reg.method("broken")
    assert "pt_zcbf" in reg.names("methods")  # one broken plugin hides nothing else


def test_env_var_turns_third_party_plugins_off(third_party, monkeypatch):
    monkeypatch.setenv(DISABLE_ENV, "1")
    reg = Registry()
    assert "mine" not in reg.names("methods")
    assert not reg.broken
    assert BUILTIN["methods"] <= set(reg.names("methods"))


def test_a_renamed_subclass_gets_its_base_methods_scenario_parameters():
    from ptzcbf_bench.engine.run import run_case
    from ptzcbf_bench.methods.pt_zcbf import PTZCBF
    from ptzcbf_bench.model.registry import registry
    from ptzcbf_bench.model.scenario import method_lineage

    class MyPTZCBF(PTZCBF):
        """pt_zcbf under another name (a user's variant)."""

        name = "my_pt_zcbf"

    reg = Registry()
    reg.register("methods", "my_pt_zcbf", MyPTZCBF)
    assert method_lineage(MyPTZCBF) == ["pt_zcbf", "my_pt_zcbf"]
    case = registry().scenario("acc_seed_4_3").cases({"C_delta": 20.0, "horizon": 6.0})[0]
    assert case.params_for(MyPTZCBF)["s_bar"] == case.params_for("pt_zcbf")["s_bar"] == -20.0
    assert "s_bar" not in case.params_for("my_pt_zcbf")  # by name alone: only its own entry
    mine = run_case(case, "my_pt_zcbf", "daqp", reg=reg)
    ref = run_case(case, "pt_zcbf", "daqp")
    assert mine.meta["method"]["s_bar"] == -20.0
    np.testing.assert_array_equal(mine.x, ref.x)


def test_a_solver_whose_package_is_missing_registers_and_is_unavailable():
    from ptzcbf_bench.model.solver import SolverBackend

    class Ghost(SolverBackend):
        """A backend whose package is not installed."""

        name = "ghost"
        module = "ptzcbf_no_such_solver_package"
        distribution = "ptzcbf-no-such-solver"

        def _setup(self, qp):
            raise AssertionError("never set up")

        def _solve(self, qp):
            raise AssertionError("never solved")

    reg = Registry(load_entry_points=False)
    reg.register("solvers", "ghost", Ghost)  # validation reads class attributes, imports nothing
    av = reg.solver("ghost").availability()
    assert not av.available and "ptzcbf_no_such_solver_package" in av.reason and av.checked == "metadata"


def test_loading_the_registry_imports_no_solver_package():
    import json
    import subprocess

    code = (
        "import sys, json\nfrom ptzcbf_bench.model.registry import Registry\nreg = Registry()\n"
        "print(json.dumps([reg.names('solvers'), sorted({m.split('.')[0] for m in sys.modules})]))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    names, modules = json.loads(proc.stdout.splitlines()[-1])
    assert BUILTIN["solvers"] <= set(names)
    assert not {"osqp", "clarabel", "proxsuite", "cvxpy", "quadprog", "daqp"} & set(modules)


def test_each_kind_is_loaded_on_first_use():
    """Looking up a scenario imports no property (hence no verifier, Hypothesis or scipy.optimize); a name taken by
    an installed plugin is still refused to the API, as with an eager load."""
    import json
    import subprocess

    code = (
        "import sys, json\nfrom ptzcbf_bench.model.registry import Registry\nreg = Registry()\n"
        "reg.scenario('acc_seed_4_2').cases()\n"
        "before = [m for m in ('hypothesis', 'ptzcbf_bench.verify', 'scipy.optimize') if m in sys.modules]\n"
        "names = reg.names('properties')\n"
        "print(json.dumps([before, 'forward_invariance' in names, 'hypothesis' in sys.modules]))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.splitlines()[-1]) == [[], True, True]
    reg = Registry()
    with pytest.raises(PluginError, match="already registered"):
        reg.register("scenarios", "acc_seed_4_2", reg.scenario("acc_seed_4_2"))
    fresh = Registry()
    with pytest.raises(PluginError, match="already registered"):  # before any lookup of that kind
        fresh.register("scenarios", "acc_seed_4_2", reg.scenario("acc_seed_4_2"))
