"""Scenario files (TOML): the shipped files, sweeps, and errors naming file and key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ptzcbf_bench import InvalidArgument, Scenario, UnknownNameError, registry
from ptzcbf_bench.engine.run import run_case
from ptzcbf_bench.model.errors import ScenarioFileError
from ptzcbf_bench.model.scenario_toml import load_scenario

FILES = Path(__file__).resolve().parents[1] / "benchmarks" / "scenarios"
MIRRORS = ("acc_ames", "acc_seed_4_2", "fig1_single_integrator", "fig1_unicycle", "double_integrator_obstacle")


def test_every_shipped_file_loads():
    files = sorted(FILES.glob("*.toml"))
    assert len(files) >= 6
    for f in files:
        sc = load_scenario(f)
        assert isinstance(sc, Scenario) and sc.cases()


@pytest.mark.parametrize("name", MIRRORS)
def test_mirror_files_equal_the_registered_scenarios(name):
    from_file = load_scenario(FILES / f"{name}.toml").cases()
    registered = registry().scenario(name).cases()
    assert [c.label for c in from_file] == [c.label for c in registered]
    for a, b in zip(from_file, registered, strict=True):
        np.testing.assert_array_equal(a.x0, b.x0)
        assert (a.dt, a.horizon, a.spec.T) == (b.dt, b.horizon, b.spec.T)
        assert a.system.params == b.system.params
        for meth in b.method_params:
            for key, value in b.method_params[meth].items():
                if key != "method_params":
                    assert a.method_params[meth][key] == value, (meth, key)


def test_name_or_path(tmp_path):
    assert load_scenario("acc_seed_4_2") is registry().scenario("acc_seed_4_2")
    assert load_scenario(str(FILES / "acc_ames.toml")).name == "acc_ames"
    with pytest.raises(UnknownNameError, match="unknown scenario 'nope'"):
        load_scenario("nope")


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


HEAD = '[scenario]\nname = "t"\ntemplate = "pendulum_angle_limit"\n'


def test_x0_sweeps_and_seed(tmp_path):
    p = write(tmp_path, HEAD + "[sweep]\nx0 = [[0.0, 1.0], [0.1, -1.0], [0.2, 0.0]]\n")
    cases = load_scenario(p).cases()
    assert [c.label for c in cases] == ["x0_index=0", "x0_index=1", "x0_index=2"]
    np.testing.assert_array_equal(cases[1].x0, [0.1, -1.0])
    rnd = HEAD.replace('name = "t"', 'name = "t"\nseed = 3') + (
        "[sweep.x0_random]\ncount = 4\nlow = [-0.1, -1.0]\nhigh = [0.1, 1.0]\n"
    )
    a = [c.x0 for c in load_scenario(write(tmp_path, rnd, "a.toml")).cases()]
    b = [c.x0 for c in load_scenario(write(tmp_path, rnd, "b.toml")).cases()]
    np.testing.assert_array_equal(a, b)
    assert np.all(np.abs(np.array(a)[:, 0]) <= 0.1) and len({tuple(x) for x in a}) == 4
    assert load_scenario(write(tmp_path, rnd.replace("seed = 3", "seed = 4"), "c.toml")).cases()[0].x0[0] != a[0][0]


def test_params_sweep_method_params_and_a_run(tmp_path):
    text = HEAD + (
        '[params]\nhorizon = 0.5\nstopping_decel = "none"\n'
        '[sweep]\nparam = "omega0"\nvalues = [1.0, 2.0]\n'
        "[method_params.ecbf]\npoles = [7.0, 7.0]\n"
        '[method_params."*"]\nw_u = 2.0\n'
    )
    sc = load_scenario(write(tmp_path, text))
    cases = sc.cases()
    assert [c.label for c in cases] == ["omega0=1", "omega0=2"]
    assert cases[0].params_for("ecbf")["poles"] == [7.0, 7.0] and cases[0].params_for("ecbf")["w_u"] == 2.0
    assert cases[0].spec.safe.hess is not None  # stopping_decel = none: the relative-degree-2 barrier
    traj = run_case(cases[1], "ecbf", "quadprog")
    assert len(traj) == 51 and np.all(np.isfinite(traj.x))
    # setting the template's swept parameter in [params] runs that single value
    seed = '[scenario]\nname = "one"\ntemplate = "acc_seed_4_2"\n[params]\nv_f0 = 20.0\n'
    assert [c.label for c in load_scenario(write(tmp_path, seed, "one.toml")).cases()] == ["one"]


BAD = [
    ("[scenario\n", "<syntax>", "not valid TOML"),
    ('[scenario]\nname = "t"\n', "scenario.template", "missing"),
    ('[scenario]\nname = "t"\ntemplate = "nope"\n', "scenario.template", "not a registered scenario"),
    (HEAD + 'system = "acc"\n', "scenario.system", "builds system 'pendulum'"),
    (HEAD + "x0 = [1.0]\n", "scenario.x0", "array of 2 numbers"),
    (HEAD + "colour = 1\n", "scenario.colour", "unknown key"),
    (HEAD + "[params]\nnope = 1.0\n", "params.nope", "not a parameter of template"),
    (HEAD + '[params]\ndt = "fast"\n', "params.dt", "finite number"),
    (HEAD + "[params]\nhorizon = -1.0\n", "params.horizon", "> 0"),
    (HEAD + "[params]\nhorizon = 0.015\n", "params.horizon", "whole multiple of dt"),
    (HEAD + "[params]\ntheta_max = -1.0\n", "params.theta_max", "finite number > 0"),
    (HEAD + '[sweep]\nparam = "omega0"\n', "sweep.values", "non-empty array"),
    (HEAD + '[sweep]\nparam = "omega0"\nvalues = [1.0, "x"]\n', "sweep.values[1]", "finite number"),
    (HEAD + "[sweep]\nx0 = [[0.0, 1.0], [0.0]]\n", "sweep.x0[1]", "array of 2 numbers"),
    (HEAD + "[sweep.x0_random]\ncount = 0\nlow = [0, 0]\nhigh = [1, 1]\n", "sweep.x0_random.count", "positive"),
    (HEAD + "[method_params.nope]\nc = 1.0\n", "method_params.nope", "not a registered method"),
    (HEAD + "[method_params.clf_cbf]\ncc = 1.0\n", "method_params.clf_cbf.cc", "not a parameter of 'clf_cbf'"),
    ("extra = 1\n" + HEAD, "extra", "unknown top-level key"),
]


@pytest.mark.parametrize(("text", "key", "why"), BAD)
def test_malformed_files_name_file_and_key(tmp_path, text, key, why):
    p = write(tmp_path, text)
    with pytest.raises(ScenarioFileError) as info:
        load_scenario(p)
    err = info.value
    assert isinstance(err, InvalidArgument)
    assert err.file == str(p) and err.key == key
    msg = str(err)
    assert msg.startswith(f"{p}: {key}") and why in msg, msg


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioFileError, match=r"<file>.*cannot read"):
        load_scenario(tmp_path / "absent.toml")


@pytest.mark.parametrize("depth", [17, 400, 100_000])
@pytest.mark.parametrize("kind", ["array", "inline table"])
def test_deep_nesting_is_a_scenario_file_error_not_a_recursion_error(tmp_path, depth, kind):
    value = "[" * depth + "1" + "]" * depth if kind == "array" else "{a = " * depth + "1" + "}" * depth
    p = write(tmp_path, HEAD + f"[params]\ndt = {value}\n")
    with pytest.raises(ScenarioFileError) as info:
        load_scenario(p)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{p}: ") and "nested" in msg and len(msg) < 300, msg


def test_an_x0_sweep_file_builds_one_case_when_loaded(tmp_path, monkeypatch):
    from ptzcbf_bench.model import scenario_toml

    calls = []
    real = scenario_toml._Factory.__call__
    monkeypatch.setattr(scenario_toml._Factory, "__call__", lambda self, p: calls.append(p) or real(self, p))
    text = HEAD + "[sweep.x0_random]\ncount = 50\nlow = [-0.1, -1.0]\nhigh = [0.1, 1.0]\n"
    sc = load_scenario(write(tmp_path, text))
    assert len(calls) == 1 and scenario_toml.varies_only_x0(sc)
    assert len(sc.cases()) == 50 and not scenario_toml.varies_only_x0(load_scenario(FILES / "acc_ames.toml"))


# -- [initial_set] and [validity] --------------------------------------------------------------
ACC_HEAD = '[scenario]\nname = "t"\ntemplate = "acc_seed_4_3"\n'


def test_initial_set_and_validity_tables(tmp_path):
    p = write(
        tmp_path,
        ACC_HEAD
        + "[initial_set]\nsafe = true\nA = [[1.0, 0.0, -0.1]]\nb = [20.0]\n"
        + "[initial_set.box]\nv_f = [20.0, 30.0]\nD = [100.0, 160.0]\n"
        + "[initial_set.params]\nC_delta = [0.0, 40.0]\n"
        + "[validity]\nD = [0.0, inf]\nv_f = [-1.0, 60.0]\n",
    )
    sc = load_scenario(p)
    iset = sc.initial_set
    assert iset.box == {"v_f": (20.0, 30.0), "D": (100.0, 160.0)} and iset.params == {"C_delta": (0.0, 40.0)}
    assert iset.A == ((1.0, 0.0, -0.1),) and iset.b == (20.0,) and iset.safe
    assert sc.validity == {"D": (0.0, float("inf")), "v_f": (-1.0, 60.0)}
    assert sc.cases()[0].validity == sc.validity
    pts = sc.sample_initial(np.random.default_rng(3), 200)
    X = np.array([q["x0"] for q in pts])
    assert np.all(X[:, 0] - 0.1 * X[:, 2] <= 20.0 + 1e-12)  # the row holds
    assert np.all(1.82 * X[:, 0] - X[:, 2] <= 0.0)  # within S_s


def test_files_without_the_tables_keep_the_templates():
    sc = load_scenario(FILES / "acc_seed_4_2.toml")
    reg = registry().scenario("acc_seed_4_2")
    assert sc.initial_set == reg.initial_set and sc.validity == reg.validity == {"D": (0.0, float("inf"))}


@pytest.mark.parametrize(
    ("text", "key", "why"),
    [
        ("[initial_set]\nnope = 1\n", "initial_set.nope", "unknown key"),
        ("[initial_set.box]\nspeed = [0.0, 1.0]\n", "initial_set.box.speed", "unknown name"),
        ("[initial_set.box]\nD = [10.0]\n", "initial_set.box.D", r"\[lo, hi\]"),
        ("[initial_set.box]\nD = [10.0, 5.0]\n", "initial_set.box.D", "lo <= hi"),
        ("[initial_set.box]\nD = [10.0, inf]\n", r"initial_set.box.D\[1\]", "finite"),
        ('[initial_set.box]\nD = [0.0, "x"]\n', r"initial_set.box.D\[1\]", "finite"),
        ("[initial_set.params]\nnope = [0.0, 1.0]\n", "initial_set.params.nope", "unknown name"),
        ("[initial_set.params]\ndt = [0.0, 1.0]\n", "initial_set.params.dt", "unknown name"),
        ("[initial_set]\nA = [[1.0, 0.0, 0.0]]\n", "initial_set.A", "go together"),
        ("[initial_set]\nA = [[1.0, 0.0]]\nb = [1.0]\n", r"initial_set.A\[0\]", "3 numbers"),
        ("[initial_set]\nA = [[1.0, 0.0, 0.0]]\nb = [1.0, 2.0]\n", "initial_set.b", "one per row"),
        ('[initial_set]\nsafe = "yes"\n', "initial_set.safe", "true or false"),
        ("[validity]\nspeed = [0.0, 1.0]\n", "validity.speed", "unknown name"),
        ("[validity]\nD = [1.0, 0.0]\n", "validity.D", "lo <= hi"),
        ("[validity]\nD = 3\n", "validity.D", r"\[lo, hi\]"),
    ],
)
def test_malformed_initial_sets_name_file_and_key(tmp_path, text, key, why):
    p = write(tmp_path, ACC_HEAD + text)
    with pytest.raises(ScenarioFileError, match=key) as info:
        load_scenario(p)
    assert str(p) in str(info.value)
    assert info.match(why)
