"""The property checks themselves: each one holds where its claim holds and fails where it must.

A 1-D plant ``xdot = a x + u`` with ``h_g = (x - x_goal)^2``, ``h_s = x - x_max`` and
``|u| <= u_max`` gives cases where each claim holds; deliberately broken methods
and solvers (a safety row with the wrong sign, no ``T/(T - t)`` gain, dropped
input rows, answers pushed outside the input bound, answers that are wrong) give
cases where it must fail. They live in a private :class:`Registry`. Every
failure must come with a counterexample that Hypothesis found and shrank within
the ``ci`` profile, and the seed must reproduce it.
"""

from __future__ import annotations

import json
import shlex
from typing import Any, ClassVar

import numpy as np
import pytest
from hypothesis import settings

from ptzcbf_bench import ControlAffineSystem, InputSet, Method, Registry, Scenario, SetFunction, Spec, lie_derivatives
from ptzcbf_bench.methods.pt_zcbf import PTZCBF
from ptzcbf_bench.model.errors import InvalidArgument, UnknownNameError
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.solvers.base import RawResult
from ptzcbf_bench.solvers.quadprog_ import QuadprogBackend
from ptzcbf_bench.verify.core import CheckContext, verify
from ptzcbf_bench.verify.pytest_plugin import PropertyCase, assert_reproducible, assert_well_formed
from ptzcbf_bench.verify.strategies import profile_settings
from ptzcbf_bench.verify.verdict import Counterexample, Verdict, read_verdicts, to_jsonable, write_verdicts

CI = profile_settings("ci")


# -- a 1-D plant and its scenarios -------------------------------------------------------
class Line(ControlAffineSystem):
    """``xdot = a x + u`` (1-D)."""

    name: ClassVar[str] = "line"
    state_names: ClassVar[tuple[str, ...]] = ("x",)
    input_names: ClassVar[tuple[str, ...]] = ("u",)
    default_params: ClassVar[dict[str, float]] = {"a": -1.0}

    def f(self, x: Any) -> Any:
        return self.params["a"] * np.asarray(x, dtype=float)

    def g(self, x: Any) -> Any:
        return np.ones((*np.shape(x), 1))


def line_spec(x_goal: float, x_max: float, u_max: float, T: float) -> Spec:
    def hg(x: Any) -> Any:
        return (x[..., 0] - x_goal) ** 2

    def hg_grad(x: Any) -> Any:
        return 2.0 * (np.asarray(x, dtype=float) - x_goal)

    def hs(x: Any) -> Any:
        return x[..., 0] - x_max

    def hs_grad(x: Any) -> Any:
        return np.ones(np.shape(x))

    return Spec(
        SetFunction("h_g", hg, hg_grad), SetFunction("h_s", hs, hs_grad), InputSet.box(-u_max, u_max, ("u",)), T
    )


BASE: dict[str, Any] = {
    "x_start": 0.5,  # a scenario parameter ("x0" itself is the initial-state override)
    "x_goal": 0.0,
    "x_max": 1.0,
    "a": -1.0,
    "u_max": 5.0,
    "T": 1.0,
    "gamma1": 2.0,
    "gamma2": 2.0,
    "w_u": 1e-4,
    "w1": 1e4,
    "w2": 1.0,
    "s_bar": None,
    "gain_cap": 1e4,
    "k": 150.0,
    "dt": 0.01,
    "horizon": 2.0,
}


def _factory(p: dict[str, Any]) -> dict[str, Any]:
    shared = {k: p[k] for k in ("gamma1", "gamma2", "w_u", "w1", "w2", "s_bar", "gain_cap", "k")}
    return {
        "system": Line(a=p["a"]),
        "spec": line_spec(p["x_goal"], p["x_max"], p["u_max"], p["T"]),
        "x0": np.array([p["x_start"]]),
        "method_params": {"*": shared},
    }


def line_scenario(name: str, sweep_values: tuple[float, ...] = (-0.5, 0.0, 0.5), **over: Any) -> Scenario:
    return Scenario(
        name=name,
        description=name,
        system="line",
        defaults={**BASE, **over},
        factory=_factory,
        sweep="x_start",
        sweep_values=sweep_values,
    )


LINE_GOAL = line_scenario("line_goal", (-0.8, 0.3, 0.8))  # goal inside S_s, input never saturates
LINE_SAFE = line_scenario("line_safe", x_goal=2.0, a=0.0, u_max=1.0, horizon=3.0)  # goal beyond the boundary
LINE_UNSTABLE = line_scenario("line_unstable", (-0.6, 0.0, 0.6), a=2.0, u_max=1.0)  # Assumption 2 fails at x = 1
LINE_DRIFT = line_scenario("line_drift", a=-5.0, gamma1=1.0, gamma2=1.0, gain_cap=1.0, w2=1e-6, x_max=10.0)
LINE_SWITCH = line_scenario("line_switch", (-0.8, 0.3, 0.8), s_bar=-0.5)  # stability row off for x > 0.5


# -- broken methods and solvers ------------------------------------------------------------
class WrongSignSafety(PTZCBF):
    """PT-ZCBF with the safety row's sign flipped: ``-(L_f h_s + L_g h_s u) + delta2 h_s <= 0``."""

    name: ClassVar[str] = "wrong_sign_safety"

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        m = self.system.m
        A[..., self._row_safe, :m] *= -1.0
        b[..., self._row_safe] *= -1.0
        return q, A, b


class NoGain(PTZCBF):
    """PT-ZCBF without the prescribed-time gain: ``T/(T - t)`` capped at 1 (a plain exponential CLF)."""

    name: ClassVar[str] = "no_gain"

    def _validate_params(self) -> None:
        self.params["gain_cap"] = 1.0
        super()._validate_params()


class DroppedInputRows(PTZCBF):
    """PT-ZCBF whose input rows are switched off."""

    name: ClassVar[str] = "dropped_input_rows"

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        b[..., : self.spec.inputs.A_u.shape[0]] = np.inf
        return q, A, b


class WithBound(PTZCBF):
    """PT-ZCBF exposing a fixed-time bound (a test double for ``settling_bound``)."""

    name: ClassVar[str] = "with_bound"
    bound: ClassVar[float] = 100.0

    def settling_bound(self, delta1: float = 0.0) -> float:
        return self.bound


class TooSmallBound(WithBound):
    name: ClassVar[str] = "too_small_bound"
    bound: ClassVar[float] = 0.05


class Claims(PTZCBF):
    name: ClassVar[str] = "claims_safety_only"
    claims: ClassVar[frozenset[str]] = frozenset({"forward_invariance"})


class HighGainZCBF(Method):
    """``min (u - u_ref)^2`` s.t. U and ``L_f h_s + L_g h_s u <= -k h_s`` with ``u_ref = -L_g h_g``.

    Safe in continuous time; with ``k dt > 1`` the zero-order hold overshoots the boundary.
    """

    name: ClassVar[str] = "high_gain_zcbf"
    defaults: ClassVar[dict[str, Any]] = {"k": 150.0, "w_u": 1.0}

    def _var_names(self) -> tuple[str, ...]:
        return tuple(self.system.input_names)

    def _row_names(self) -> tuple[str, ...]:
        return (*self.spec.inputs.row_names, "safety")

    def cost_matrix(self) -> Any:
        return np.eye(self.system.m)

    def _build(self, x: Any, t: Any) -> Any:
        _, _, lg_g = lie_derivatives(self.system, self.spec.goal, x)
        h, lf, lg = lie_derivatives(self.system, self.spec.safe, x)
        lead = x.shape[:-1]
        U = self.spec.inputs
        A = np.zeros((*lead, U.A_u.shape[0] + 1, self.system.m))
        b = np.zeros((*lead, U.A_u.shape[0] + 1))
        A[..., :-1, :] = U.A_u
        b[..., :-1] = U.b_u
        A[..., -1, :] = lg
        b[..., -1] = -lf - self.params["k"] * h
        return lg_g, A, b  # q = -u_ref = L_g h_g


class PushedOutSolver(QuadprogBackend):
    """quadprog, then every input at a bound pushed 2e-6 (relative) outside it.

    Small enough to pass the independent check (1e-5), large enough for input_bounds (1e-7).
    """

    name: ClassVar[str] = "pushed_out"

    def _solve(self, qp: Any) -> RawResult:
        raw = super()._solve(qp)
        if raw.z is not None:
            z = np.array(raw.z, dtype=float)
            for i in range(2):
                a, b = qp.A[i], qp.b[i]
                if np.isfinite(b) and a @ z >= b - 1e-9 * (1 + abs(b)):
                    z[: len(a)] += 2e-6 * (1 + abs(b)) * a / (a @ a)
            raw.z = z
        return raw


class LyingSolver(QuadprogBackend):
    """Claims optimal and returns a wrong point."""

    name: ClassVar[str] = "lying"

    def _solve(self, qp: Any) -> RawResult:
        raw = super()._solve(qp)
        z = np.zeros(qp.n_vars) + 1.0 if raw.z is None else np.asarray(raw.z) + 1.0
        return RawResult(z, raw.y, Status.OPTIMAL, "solved (lying)", raw.iterations)


@pytest.fixture(scope="module")
def reg() -> Registry:
    r = Registry(load_entry_points=False)
    for cls in (PTZCBF, WrongSignSafety, NoGain, DroppedInputRows, WithBound, TooSmallBound, Claims, HighGainZCBF):
        r.register("methods", cls.name, cls)
    for s in (QuadprogBackend, PushedOutSolver, LyingSolver):
        r.register("solvers", s.name, s)
    for sc in (LINE_GOAL, LINE_SAFE, LINE_UNSTABLE, LINE_DRIFT, LINE_SWITCH):
        r.register("scenarios", sc.name, sc)
    for e in registry().entries("properties"):
        r.register("properties", e.name, e.obj)
    return r


_CTX: dict[tuple[str, str, str], CheckContext] = {}


def check(reg: Registry, key: str, method: str, scenario: str, solver: str = "quadprog", **opts: Any) -> Verdict:
    """Run one check (sharing runs per method x scenario x solver) and assert it is well formed."""
    ck = (method, scenario, solver)
    if ck not in _CTX:
        _CTX[ck] = CheckContext(method, scenario, solver=solver, settings=CI, reg=reg)
    v = reg.get("properties", key)(method, scenario, context=_CTX[ck], **opts)
    assert_well_formed(v)
    assert v.verdict != "error", v.message + str(v.statistics.get("traceback"))
    return v


def holds(v: Verdict) -> None:
    assert v.verdict == "holds", v.summary()


def fails(v: Verdict) -> Counterexample:
    assert v.verdict == "fails", v.summary() + " " + v.note
    assert v.counterexample is not None and v.cause
    return v.counterexample


# -- each property, both ways --------------------------------------------------------------
def test_control_sharing(reg):
    holds(check(reg, "control_sharing", "pt_zcbf", "line_goal"))
    ce = fails(check(reg, "control_sharing", "pt_zcbf", "line_unstable"))
    assert ce.state == [1.0] and ce.value == pytest.approx(1.0)  # 2 * 1 - u_max
    assert "Assumption 2" in ce.details["best_u_at"] or "input_lower" in ce.details["best_u_at"]


def test_control_sharing_shrinks_to_the_threshold_on_the_seed_acc():
    """On the seed's ACC, Assumption 2 fails once v_f - v_l exceeds ~4.6 m/s; the shrunk case sits there."""
    v = registry().get("properties", "control_sharing")("pt_zcbf", "acc_seed_4_2", settings=CI)
    ce = fails(v)
    v_f, v_l, D = ce.state
    assert abs(1.82 * v_f - D) <= 1e-9
    assert 4.5 < v_f - v_l < 6.0, ce.state  # shrunk towards the failure threshold
    assert ce.excess < 0.5 * -v.statistics["worst_margin"]  # much smaller than the worst case found


def test_qp_feasible_method_and_solver_failures(reg):
    holds(check(reg, "qp_feasible", "pt_zcbf", "line_goal"))
    v = check(reg, "qp_feasible", "pt_zcbf", "line_unstable")
    ce = fails(v)
    assert ce.details["kind"] == "method" and ce.state == [1.0]
    assert "Assumption 2" in v.cause
    v = check(reg, "qp_feasible", "pt_zcbf", "line_goal", solver="lying")
    ce = fails(v)
    assert ce.details["kind"] == "solver" and "solver failure" in v.cause


def test_input_bounds(reg):
    holds(check(reg, "input_bounds", "pt_zcbf", "line_safe"))
    v = check(reg, "input_bounds", "dropped_input_rows", "line_goal")
    ce = fails(v)
    assert ce.details["missing_rows"] == ["input_upper", "input_lower"] and "lacks" in v.cause
    v = check(reg, "input_bounds", "pt_zcbf", "line_safe", solver="pushed_out")
    ce = fails(v)
    assert not ce.details["missing_rows"] and "solver" in v.cause
    assert ce.value == pytest.approx(2e-6, rel=0.2)


def test_forward_invariance(reg):
    holds(check(reg, "forward_invariance", "pt_zcbf", "line_safe"))
    v = check(reg, "forward_invariance", "wrong_sign_safety", "line_safe")
    ce = fails(v)
    assert ce.kind == "run" and ce.value > 0.5
    assert ce.parameters["x0"] == [-0.5]  # shrunk to the first sweep value
    v = check(reg, "forward_invariance", "pt_zcbf", "line_unstable")
    fails(v)
    assert "control_sharing fails here" in v.cause


def test_convergence_by_T(reg):
    holds(check(reg, "convergence_by_T", "pt_zcbf", "line_goal"))
    v = check(reg, "convergence_by_T", "no_gain", "line_goal")
    ce = fails(v)
    assert ce.time is not None and ce.time >= 1.0 and ce.value > 0.01
    v = check(reg, "convergence_by_T", "claims_safety_only", "line_goal")
    assert v.verdict == "not_applicable" and "does not claim" in v.message


def test_slack_sign(reg):
    holds(check(reg, "slack_sign", "pt_zcbf", "line_drift"))
    v = check(reg, "slack_sign", "pt_zcbf", "line_goal")
    ce = fails(v)
    assert ce.quantity == "delta1*" and ce.value > 1e-6
    assert v.statistics["points"]["fraction_failed"] > 0
    v = check(reg, "slack_sign", "high_gain_zcbf", "line_goal")
    assert v.verdict == "not_applicable"


def test_solution_continuity(reg):
    holds(check(reg, "solution_continuity", "pt_zcbf", "line_goal"))
    v = check(reg, "solution_continuity", "pt_zcbf", "line_switch")
    ce = fails(v)
    assert ce.state is not None and abs(ce.state[0] - 0.5) < 1e-9  # the jump sits at h_s = s_bar
    assert "stability" in v.cause


def test_kkt_residuals(reg):
    holds(check(reg, "kkt_residuals", "pt_zcbf", "line_goal"))
    v = check(reg, "kkt_residuals", "pt_zcbf", "line_goal", solver="lying")
    ce = fails(v)
    assert ce.value > 1.0 and "lying claimed" in v.cause


def test_sampled_data_gap(reg):
    holds(check(reg, "sampled_data_gap", "pt_zcbf", "line_safe"))
    v = check(reg, "sampled_data_gap", "high_gain_zcbf", "line_safe")
    ce = fails(v)
    assert ce.details["max_h_s"][0] > 0 >= ce.details["max_h_s"][-1]
    assert "sampling" in v.note
    fv = check(reg, "forward_invariance", "high_gain_zcbf", "line_safe")
    assert fv.verdict == "fails" and "zero-order hold" in fv.cause


def test_settling_bound(reg):
    assert check(reg, "settling_bound", "pt_zcbf", "line_goal").verdict == "not_applicable"
    holds(check(reg, "settling_bound", "with_bound", "line_goal"))
    ce = fails(check(reg, "settling_bound", "too_small_bound", "line_goal"))
    assert ce.details["T_bar"] == 0.05 and ce.value > 0.05


# -- machinery ------------------------------------------------------------------------------
def test_seed_reproduces_the_counterexample_from_scratch(reg):
    case = PropertyCase("wrong_sign_safety", "line_safe", "forward_invariance", reg=reg)
    v = case.verdict(settings=CI, record=False)
    assert v.verdict == "fails"
    assert_reproducible(case, v, fresh=True)
    case = PropertyCase("pt_zcbf", "line_unstable", "qp_feasible", reg=reg)
    v = case.verdict(settings=CI, record=False)
    assert_reproducible(case, v, fresh=True)


def test_a_check_that_raises_is_an_error_verdict(reg):
    class Broken(PTZCBF):
        name: ClassVar[str] = "broken"

        def _build(self, x: Any, t: Any) -> Any:
            raise RuntimeError("boom")

    v = registry().get("properties", "control_sharing")(Broken, LINE_GOAL, settings=CI)
    assert v.verdict == "holds"  # control_sharing never builds a QP
    v = registry().get("properties", "qp_feasible")(Broken, LINE_GOAL, settings=CI)
    assert v.verdict == "error" and "boom" in v.message
    assert_well_formed(v)


def test_unknown_names_and_options_raise(reg):
    with pytest.raises(UnknownNameError, match="available"):
        verify(["nope"], ["line_goal"], reg=reg)
    with pytest.raises(UnknownNameError):
        verify(["pt_zcbf"], ["line_goal"], ["nope"], reg=reg)
    with pytest.raises(InvalidArgument, match="unknown option"):
        registry().get("properties", "forward_invariance")(PTZCBF, LINE_GOAL, settings=CI, tolerance=1)
    with pytest.raises(InvalidArgument, match="profile"):
        CheckContext(PTZCBF, LINE_GOAL, settings="no_such_profile")


def test_verify_runner_and_json_round_trip(reg, tmp_path):
    vs = verify(["pt_zcbf"], ["line_unstable"], ["control_sharing", "settling_bound"], settings=CI, reg=reg)
    assert [v.verdict for v in vs] == ["fails", "not_applicable"]
    path = write_verdicts(tmp_path / "verdicts.json", vs, {"profile": "ci", "command": "test"})
    doc = json.loads(path.read_text())
    assert doc["meta"]["schema"] == 1 and len(doc["verdicts"]) == 2
    meta, back = read_verdicts(path)
    assert meta["profile"] == "ci"
    assert [b.to_dict() for b in back] == [v.to_dict() for v in vs]
    nan = Verdict("m", "s", "p", "holds", statistics={"x": float("nan"), "y": float("inf")})
    again = Verdict.from_json(nan.to_json())
    assert np.isnan(again.statistics["x"]) and again.statistics["y"] == np.inf
    with pytest.raises(InvalidArgument):
        Verdict("m", "s", "p", "fails")  # a failure needs its counterexample
    with pytest.raises(InvalidArgument):
        Verdict("m", "s", "p", "maybe")


@pytest.mark.e2e
def test_verify_in_processes_gives_the_same_verdicts(reg):
    args = (["pt_zcbf", "wrong_sign_safety"], ["line_unstable", "line_safe"], ["control_sharing", "forward_invariance"])
    seen: list[str] = []
    one = verify(*args, settings=CI, reg=reg)
    two = verify(*args, settings=CI, reg=reg, jobs=2, on_verdict=lambda v: seen.append(v.property))
    assert len(one) == 8 and {v.verdict for v in one} >= {"fails", "holds"}

    def same(v):
        d = v.to_dict()
        d.pop("elapsed_s", None)
        return d

    assert [same(v) for v in one] == [same(v) for v in two]
    assert seen == [v.property for v in two]
    with pytest.raises(InvalidArgument, match="jobs=0"):
        verify(*args, settings=CI, reg=reg, jobs=0)


def test_ci_profile_is_registered_by_the_plugin():
    ci = settings.get_profile("ci")
    assert ci.derandomize and ci.max_examples == 40 and ci.deadline is None
    assert settings.get_profile("thorough").max_examples == 1000


# -- command line and pytest plugin --------------------------------------------------------
def test_cli_verify(tmp_path, capsys, monkeypatch):
    from ptzcbf_bench.cli import main

    out = tmp_path / "verdicts.json"
    args = ["verify", "--method", "pt_zcbf", "--scenario", "acc_seed_4_2", "--out", str(out)]
    rc = main([*args, "--property", "control_sharing", "--property", "settling_bound"])
    assert rc == 0
    meta, vs = read_verdicts(out)
    assert meta["profile"] == "ci" and meta["settings"]["derandomize"] is True
    assert {"ptzcbf_bench", "hypothesis", "numpy", "solvers"} <= set(meta["versions"]) and meta["date"]
    assert [(v.property, v.verdict) for v in vs] == [("control_sharing", "fails"), ("settling_bound", "not_applicable")]
    assert "--seed" in vs[0].reproduce and "fails" in capsys.readouterr().out
    assert main([*args, "--property", "control_sharing", "--strict"]) == 1
    capsys.readouterr()
    assert main([*args, "--property", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown property 'nope'" in err
    assert main([*args[:-1], str(tmp_path / "v.txt")]) == 2
    capsys.readouterr()
    # the printed reproduce command names its own --out: it never overwrites ./verdicts.json
    repro = shlex.split(vs[0].reproduce)
    assert repro[:2] == ["ptzcbf-bench", "verify"] and "--out" in repro
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    assert main(repro[1:]) == 0
    _, again = read_verdicts(repro[repro.index("--out") + 1])
    assert [(v.property, v.verdict, v.seed) for v in again] == [("control_sharing", "fails", vs[0].seed)]
    ce, ce_again = vs[0].counterexample, again[0].counterexample
    assert ce is not None and ce_again is not None
    assert to_jsonable(ce_again.to_dict()) == to_jsonable(ce.to_dict())
    assert not (tmp_path / "cwd" / "verdicts.json").exists()


def test_expected_matrix_lists_exactly_the_registered_cases():
    from ptzcbf_bench.properties.expected import matrix_problems
    from ptzcbf_bench.verify.pytest_plugin import property_cases

    problems = matrix_problems([c.id for c in property_cases()])
    assert not problems, "\n".join(problems)


USER_TEST = """
import pytest
from ptzcbf_bench.methods.pt_zcbf import PTZCBF
from ptzcbf_bench.verify.pytest_plugin import parametrize_with_checks


class MyCBF(PTZCBF):
    name = "my_cbf"  # registered nowhere


@parametrize_with_checks([MyCBF], ["acc_seed_4_3"], ["control_sharing", "settling_bound"],
                         expected_failed_checks={"control_sharing": "Assumption 2 fails on the seed ACC"})
def test_conformance(ptzcbf_check):
    ptzcbf_check()


@pytest.mark.ptzcbf_property("settling_bound")
@parametrize_with_checks([MyCBF], ["acc_seed_4_3"], ["control_sharing", "settling_bound"])
def test_selected(ptzcbf_check):
    ptzcbf_check()


@parametrize_with_checks([MyCBF], ["acc_seed_4_3"], ["control_sharing"])
def test_unexpected(ptzcbf_check):
    ptzcbf_check()
"""


@pytest.mark.e2e
def test_parametrize_with_checks_from_a_users_test_file(tmp_path):
    import os
    import subprocess
    import sys

    (tmp_path / "test_user.py").write_text(USER_TEST)
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "test_user.py", "-q", "-p", "no:cacheprovider", "--ptzcbf-verdicts", "v.json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "HYPOTHESIS_PROFILE": "ci"},
        timeout=300,
    )
    out = proc.stdout
    assert "1 failed, 2 passed, 1 deselected, 1 xfailed" in out, out[-3000:]
    assert "PropertyFailed" in out and "reproduce: ptzcbf-bench verify --method test_user:MyCBF" in out
    assert "ptzcbf_bench verdicts" in out
    _, vs = read_verdicts(tmp_path / "v.json")
    assert sorted(v.verdict for v in vs) == ["fails", "fails", "not_applicable", "not_applicable"]


# -- the default profile is deterministic (issue: the README's command gave random verdicts) --
def test_default_profile_is_the_deterministic_one():
    from ptzcbf_bench.verify.pytest_plugin import default_profile

    assert default_profile({}) == "ci"  # no CI variable: a new user's run
    assert default_profile({"CI": "true"}) == "ci"
    assert default_profile({"HYPOTHESIS_PROFILE": "dev"}) == "dev"
    assert profile_settings(default_profile({})).derandomize is True
    assert profile_settings("dev").derandomize is False  # random exploration stays available


def _stable(path) -> list[dict[str, Any]]:
    """A verdicts.json without what legitimately differs between runs (times, dates)."""
    doc = json.loads(path.read_text())
    out = []
    for v in doc["verdicts"]:
        v = {k: val for k, val in v.items() if k not in ("elapsed_s",)}
        v["statistics"] = {k: val for k, val in v.get("statistics", {}).items() if "time" not in k and "_s" not in k}
        out.append(v)
    return out


@pytest.mark.e2e
def test_the_readme_command_gives_the_same_verdicts_without_ci(tmp_path):
    """Two runs of the property suite with no CI variable give identical verdicts.

    The case is the one that flipped under the old random default: pt_zcbf's reviewed
    solution_continuity finding on acc_seed_4_2, plus the run-based forward_invariance.
    """
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "HYPOTHESIS_PROFILE")}
    runs = []
    for i in range(2):
        out = tmp_path / f"v{i}.json"
        proc = subprocess.run(
            [
                sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "properties/test_suite.py",
                "-k", "pt_zcbf-acc_seed_4_2-solution_continuity or pt_zcbf-acc_seed_4_2-forward_invariance",
                f"--ptzcbf-verdicts={out}",
            ],
            cwd=root, env=env, capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        assert "2 xfailed" in proc.stdout, proc.stdout[-2000:]
        runs.append(_stable(out))
    assert runs[0] == runs[1]
    assert {v["verdict"] for v in runs[0]} == {"fails"}


def test_cli_verify_takes_a_scenario_file_like_simulate(tmp_path):
    from pathlib import Path

    from ptzcbf_bench.cli import main

    toml = tmp_path / "mine.toml"
    toml.write_text('[scenario]\nname = "mine"\ntemplate = "acc_seed_4_3"\n\n[params]\nC_delta = 20\n')
    out = tmp_path / "v.json"
    args = ["verify", "--method", "pt_zcbf", "--scenario", str(toml), "--property", "input_bounds"]
    rc = main([*args, "--out", str(out)])
    assert rc == 0
    _meta, vs = read_verdicts(out)
    assert [(v.scenario, v.property, v.verdict) for v in vs] == [("mine", "input_bounds", "holds")]
    shipped = Path(__file__).resolve().parents[1] / "benchmarks" / "scenarios" / "acc_seed_4_2.toml"
    assert main(["verify", "--method", "pt_zcbf", "--scenario", str(shipped), "--property", "input_bounds",
                 "--out", str(tmp_path / "w.json")]) == 0  # fmt: skip
