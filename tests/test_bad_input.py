"""A catalogue of bad inputs across the Python API, the CLI and scenario files.

Every row must raise a typed error (a :class:`~ptzcbf_bench.model.errors.PtzcbfError` subclass)
whose message names the argument and echoes the value; on the command line it must exit 2
with one line on stderr (no traceback without ``--debug``); and nothing may be left behind
in the output folder.

Print the catalogue as a markdown table (input | where | error type | message)::

    .venv/bin/python tests/test_bad_input.py --table
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import sys
import tempfile
import textwrap
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ptzcbf_bench.cli import main
from ptzcbf_bench.model import errors
from ptzcbf_bench.model.registry import DISABLE_ENV, registry, reset_registry

HAS_TOML = importlib.util.find_spec("ptzcbf_bench.model.scenario_toml") is not None
HAS_DISTRIBUTED = importlib.util.find_spec("distributed") is not None


@dataclass(frozen=True)
class Row:
    """One bad input.

    ``make(tmp, mp)`` creates whatever the row needs under ``tmp`` and returns either a
    callable (a Python API row: calling it must raise) or an argv list (a CLI row).
    ``needle`` must appear in the message (it names the argument and its value).
    """

    id: str
    what: str
    where: str
    error: type[errors.PtzcbfError]
    needle: str
    make: Callable[[Path, pytest.MonkeyPatch], Any]
    needs: str = ""


def _run_batch(**kwargs: Any) -> Any:
    from ptzcbf_bench.engine.batch import run_scenario_batch

    return run_scenario_batch("acc_seed_4_2", "pt_zcbf", **kwargs)


def _case(**overrides: Any) -> Any:
    return registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 1.0, **overrides})[0]


def _acc_variant(method: str, fn: Callable[..., Any]) -> Any:
    from ptzcbf_bench.systems.acc import ACC

    return type("BadACC", (ACC,), {"name": "acc", method: fn})()


def _method_on(system: Any, spec: Any = None, **params: Any) -> Callable[[], Any]:
    from ptzcbf_bench.methods.pt_zcbf import PTZCBF
    from ptzcbf_bench.systems.acc import ACC, acc_spec

    return lambda: PTZCBF(system, spec or acc_spec(ACC()), **params)


def _bad_grad_spec() -> Any:
    from ptzcbf_bench.model.spec import SetFunction, Spec
    from ptzcbf_bench.systems.acc import ACC, acc_spec

    good = acc_spec(ACC())
    safe = SetFunction("h_s", good.safe.value, lambda x: np.zeros(2))
    return Spec(goal=good.goal, safe=safe, inputs=good.inputs, T=5.0)


def _simulate_from(x0: list[float], **kw: Any) -> Callable[[], Any]:
    from ptzcbf_bench.engine.run import make_controller
    from ptzcbf_bench.engine.simulate import simulate

    def go() -> Any:
        case = _case()
        ctrl = make_controller(case, "pt_zcbf", "quadprog")
        return simulate(case.system, ctrl, x0, **{"dt": 0.01, "horizon": 1.0, **kw})

    return go


def _simulate_plain(**kw: Any) -> Callable[[], Any]:
    from ptzcbf_bench.engine.simulate import simulate

    def go() -> Any:
        case = _case()
        return simulate(case.system, lambda x, k, t: (np.zeros(1), {}), case.x0, dt=0.01, horizon=0.1, **kw)

    return go


def _controller(**kw: Any) -> Callable[[], Any]:
    from ptzcbf_bench.engine.run import make_controller

    return lambda: make_controller(_case(), "pt_zcbf", kw.pop("solver", "daqp"), **kw)


def _broken_plugin(tmp: Path, mp: pytest.MonkeyPatch) -> None:
    """A fake installed distribution whose solver plugin raises on import (as tests/test_registry.py)."""
    site = tmp / "site"
    site.mkdir()
    (site / "broken_ptz_solver.py").write_text("raise RuntimeError('boom at import')\n")
    dist = site / "broken_ptz_solver-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-ptz-solver\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[ptzcbf_bench.solvers]\nbroken = broken_ptz_solver:Backend\n")
    mp.delenv(DISABLE_ENV, raising=False)
    mp.syspath_prepend(str(site))
    reset_registry()


def _file(tmp: Path) -> Path:
    """A regular file: a folder 'under' it cannot be created, even by root."""
    f = tmp / "file.txt"
    f.write_text("not a folder\n")
    return f


def _toml(tmp: Path, text: str) -> Path:
    path = tmp / "bad.toml"
    path.write_text(textwrap.dedent(text))
    return path


GOOD_HEAD = '[scenario]\nname = "s"\ntemplate = "acc_seed_4_2"\n'
SWEEP = ["sweep", "--scenario", "acc_seed_4_2", "--set", "v_f0=30", "--horizon", "1"]


def _sweep(tmp: Path, *args: str) -> list[str]:
    return [*SWEEP, *args, "--out", str(tmp / "out")]


def _toml_api(text: str) -> Callable[[Path, pytest.MonkeyPatch], Any]:
    def make(tmp: Path, mp: pytest.MonkeyPatch) -> Any:
        from ptzcbf_bench.model.scenario_toml import load_scenario

        path = _toml(tmp, text)
        return lambda: load_scenario(path)

    return make


# -- issue 28 rows: helpers ---------------------------------------------------------------------
USERMOD = """
import dataclasses

from ptzcbf_bench.methods.pt_zcbf import PTZCBF
from ptzcbf_bench.model.registry import registry


class SameName(PTZCBF):
    pass  # keeps the parent's name pt_zcbf


class NotASolver:
    name = "not_a_solver"


SCEN = dataclasses.replace(registry().scenario("acc_seed_4_2"), name="user_scen")


def raising_factory():
    raise RuntimeError("no scenario today")


TAKEN = dataclasses.replace(registry().scenario("acc_seed_4_2"), description="same name, another object")
"""


def _usermod(tmp: Path, mp: pytest.MonkeyPatch) -> str:
    """A user's module (importable for this test only; no bytecode left behind); its unique name."""
    name = f"usermod_{abs(hash(str(tmp))) % 10**8}"
    site = tmp / "usersite"
    site.mkdir()
    (site / f"{name}.py").write_text(textwrap.dedent(USERMOD))
    mp.setattr(sys, "dont_write_bytecode", True)
    mp.syspath_prepend(str(site))
    return name


def _with_usermod(build: Callable[[str, Path], list[str]]) -> Callable[[Path, pytest.MonkeyPatch], Any]:
    return lambda t, mp: build(_usermod(t, mp), t)


def _folder(tmp: Path, files: dict[str, str | bytes]) -> Path:
    """A results folder holding ``files`` (relative name -> text or bytes)."""
    root = tmp / "results"
    for name, data in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, bytes):
            path.write_bytes(data)
        else:
            path.write_text(data)
    return root


GOOD_SUMMARY = "scenario,case,method,max_h_s\nacc_seed_4_2,v_f0=30,pt_zcbf,-10\n"
BENCH_SUMMARY = "config,tier,solver,n,success_rate\nquadprog/default,native,quadprog,10,1\n"
KEY = "a" * 64
SWEEP_CSV = (
    "key,scenario,label,method,solver,solver_profile,on_failure,error,max_h_s\n"
    f"{KEY},acc_seed_4_2,v_f0=30,pt_zcbf,quadprog,default,hold,,-10\n"
)


def _report(files: dict[str, str | bytes], *extra: str) -> Callable[[Path, pytest.MonkeyPatch], Any]:
    return lambda t, mp: ["report", str(_folder(t, files)), *extra]


# -- robustness rows (issue 16): helpers -----------------------------------------------------
SIM = ["simulate", "--scenario", "acc_seed_4_2", "--set", "v_f0=30", "--horizon", "1"]
REPRO = ["reproduce", "--method", "pt_zcbf", "--horizon", "0.1", "--jobs", "1"]


def _full_disk(mp: pytest.MonkeyPatch, method: str) -> None:
    """``DataFrame.<method>`` writes a few bytes, then the disk is full (``OSError(ENOSPC)``)."""
    import errno
    import os

    import pandas as pd

    def full(self: Any, path: Any, *args: Any, **kwargs: Any) -> None:
        Path(path).write_bytes(b"t,v_f\n0,")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    mp.setattr(pd.DataFrame, method, full)


def _read_only_fs(mp: pytest.MonkeyPatch) -> None:
    """Creating a file fails as on a read-only file system (``OSError(EROFS)``), even for root."""
    import errno
    import os
    import tempfile

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    mp.setattr(tempfile, "mkstemp", refuse)


def _not_writable(tmp: Path, mp: pytest.MonkeyPatch) -> Path:
    """A folder the user may not write to (``os.access`` says so: root could write anyway)."""
    import os

    folder = tmp / "ro"
    folder.mkdir()
    real = os.access
    mp.setattr(os, "access", lambda path, mode, **kw: False if Path(path) == folder else real(path, mode, **kw))
    return folder


def _osqp_tiny() -> Callable[[], Any]:
    from ptzcbf_bench.solvers.osqp_ import OSQPBackend

    return lambda: OSQPBackend({"eps_abs": "tiny"})


def _run_case_long() -> Callable[[], Any]:
    from ptzcbf_bench.engine.run import run_case

    return lambda: run_case(_case(horizon=1e6), "pt_zcbf", "quadprog")


def _malformed_verdicts(tmp: Path) -> Callable[[], Any]:
    from ptzcbf_bench.verify.verdict import read_verdicts

    path = tmp / "verdicts.json"
    path.write_text('{"meta": {}, "verdicts": [')
    return lambda: read_verdicts(path)


ROWS: list[Row] = [
    Row(
        "batch-x0-sweep-empty",
        "run_scenario_batch with x0_sweep of shape (0, 3)",
        "API run_scenario_batch",
        errors.InvalidArgument,
        "x0_sweep=",
        lambda t, mp: lambda: _run_batch(x0_sweep=np.zeros((0, 3))),
    ),
    Row(
        "batch-horizon-huge",
        "run_scenario_batch(horizon=1e7): 1.7e10 closed-loop steps, refused before it runs",
        "API run_scenario_batch",
        errors.InvalidArgument,
        "exceed max_steps=1e+09; shorten the horizon, or pass max_steps=None",
        lambda t, mp: lambda: _run_batch(overrides={"horizon": 1e7}),
    ),
    Row(
        "batch-max-steps-bad",
        "run_scenario_batch(max_steps=-1)",
        "API run_scenario_batch",
        errors.InvalidArgument,
        "max_steps=-1",
        lambda t, mp: lambda: _run_batch(overrides={"horizon": 1.0}, max_steps=-1),
    ),
    # -- Python API: systems, specs, methods -------------------------------------------
    Row(
        "f-shape",
        "system f(x) returns shape (2,) for n = 3",
        "API PTZCBF(system, spec)",
        errors.ShapeError,
        "acc.f(x)=(2,)",
        lambda t, mp: _method_on(_acc_variant("f", lambda self, x: np.zeros(2))),
    ),
    Row(
        "g-shape",
        "system g(x) returns shape (3,) instead of (3, 1)",
        "API PTZCBF(system, spec)",
        errors.ShapeError,
        "acc.g(x)=(3,)",
        lambda t, mp: _method_on(_acc_variant("g", lambda self, x: np.zeros(3))),
    ),
    Row(
        "grad-shape",
        "grad h_s returns shape (2,) for n = 3",
        "API PTZCBF(system, spec)",
        errors.ShapeError,
        "grad h_s(x)=(2,)",
        lambda t, mp: _method_on(_acc_variant("name", "acc"), _bad_grad_spec()),
    ),
    Row(
        "x0-nan",
        "NaN in the initial state",
        "API simulate(x0=...)",
        errors.NonFiniteError,
        "x0=[nan, 10.0, 150.0]",
        lambda t, mp: _simulate_from([np.nan, 10.0, 150.0]),
    ),
    Row(
        "state-inf",
        "inf in a state",
        "API ACC().check_state",
        errors.NonFiniteError,
        "x=[inf, 10.0, 150.0]",
        lambda t, mp: lambda: _acc_variant("name", "acc").check_state([np.inf, 10.0, 150.0]),
    ),
    Row(
        "state-shape",
        "state of length 2 for n = 3",
        "API ACC().check_state",
        errors.ShapeError,
        "x=[1.0, 2.0]",
        lambda t, mp: lambda: _acc_variant("name", "acc").check_state([1.0, 2.0]),
    ),
    Row(
        "T-zero",
        "prescribed time T = 0",
        "API acc_spec(T=0)",
        errors.InvalidArgument,
        "T=0",
        lambda t, mp: (
            lambda: __import__("ptzcbf_bench.systems.acc", fromlist=["x"]).acc_spec(_acc_variant("name", "acc"), T=0.0)
        ),
    ),
    Row(
        "T-negative",
        "prescribed time T = -1",
        "API Scenario.cases({'T': -1})",
        errors.InvalidArgument,
        "T=-1.0",
        lambda t, mp: lambda: registry().scenario("acc_seed_4_2").cases({"T": -1.0}),
    ),
    Row(
        "dt-zero",
        "step dt = 0",
        "API simulate(dt=0)",
        errors.InvalidArgument,
        "dt=0",
        lambda t, mp: _simulate_from([30.0, 10.0, 150.0], dt=0.0),
    ),
    Row(
        "dt-negative",
        "step dt = -0.01",
        "API n_steps(dt, horizon)",
        errors.InvalidArgument,
        "dt=-0.01",
        lambda t, mp: lambda: __import__("ptzcbf_bench.engine.simulate", fromlist=["x"]).n_steps(-0.01, 1.0),
    ),
    Row(
        "horizon-not-multiple",
        "horizon 1.005 s with dt 0.01 s",
        "API simulate(horizon=1.005)",
        errors.InvalidArgument,
        "horizon=1.005",
        lambda t, mp: _simulate_from([30.0, 10.0, 150.0], horizon=1.005),
    ),
    Row(
        "box-inverted",
        "input bounds u_min = 1 > u_max = -1",
        "API InputSet.box(1, -1)",
        errors.InvalidArgument,
        "u_min=1.0",
        lambda t, mp: lambda: __import__("ptzcbf_bench.model.spec", fromlist=["x"]).InputSet.box(1.0, -1.0),
    ),
    Row(
        "weight-negative",
        "slack weight w1 = -1 (cost not positive definite)",
        "API PTZCBF(w1=-1)",
        errors.InvalidArgument,
        "w1=-1.0",
        lambda t, mp: _method_on(_acc_variant("name", "acc"), w1=-1.0),
    ),
    Row(
        "weight-zero-u",
        "input weight w_u = 0",
        "API PTZCBF(w_u=0)",
        errors.InvalidArgument,
        "w_u=0.0",
        lambda t, mp: _method_on(_acc_variant("name", "acc"), w_u=0.0),
    ),
    Row(
        "H-not-pd",
        "QP cost H = diag(1, -1)",
        "API QP(H, ...)",
        errors.InvalidArgument,
        "H=array([[ 1., 0.], [ 0., -1.]])",
        lambda t, mp: (
            lambda: __import__("ptzcbf_bench.model.qp", fromlist=["x"]).QP(
                np.diag([1.0, -1.0]), np.zeros(2), np.zeros((1, 2)), np.zeros(1), ("a", "b"), ("r",)
            )
        ),
    ),
    Row(
        "method-param-unknown",
        "unknown method parameter gama1",
        "API PTZCBF(gama1=3)",
        errors.InvalidArgument,
        "gama1=3",
        lambda t, mp: _method_on(_acc_variant("name", "acc"), gama1=3),
    ),
    # -- Python API: names, settings, policies, plugins -----------------------------------
    Row(
        "method-unknown",
        "unknown method name",
        "API registry().method",
        errors.UnknownNameError,
        "unknown method 'pt_zcfb'",
        lambda t, mp: lambda: registry().method("pt_zcfb"),
    ),
    Row(
        "solver-unknown",
        "unknown solver name",
        "API registry().solver",
        errors.UnknownNameError,
        "unknown solver 'gurobi'",
        lambda t, mp: lambda: registry().solver("gurobi"),
    ),
    Row(
        "scenario-unknown",
        "unknown scenario name",
        "API registry().scenario",
        errors.UnknownNameError,
        "unknown scenario 'acc_seed_9'",
        lambda t, mp: lambda: registry().scenario("acc_seed_9"),
    ),
    Row(
        "system-unknown",
        "unknown system name",
        "API registry().system",
        errors.UnknownNameError,
        "unknown system 'acx'",
        lambda t, mp: lambda: registry().system("acx"),
    ),
    Row(
        "property-kind-unknown",
        "unknown plugin kind",
        "API registry().get",
        errors.UnknownNameError,
        "unknown plugin kind 'property'",
        lambda t, mp: lambda: registry().get("property", "forward_invariance"),
    ),
    Row(
        "property-unknown",
        "unknown property name",
        "API registry().get",
        errors.UnknownNameError,
        "unknown property 'invariance'",
        lambda t, mp: lambda: registry().get("properties", "invariance"),
    ),
    Row(
        "setting-unknown",
        "solver setting that does not exist",
        "API make_controller(solver_settings=)",
        errors.InvalidArgument,
        "settings={'primal_tolerance': 1e-09}",
        lambda t, mp: _controller(solver_settings={"primal_tolerance": 1e-9}),
    ),
    Row(
        "profile-unknown",
        "unknown solver profile",
        "API make_controller(solver_profile=)",
        errors.InvalidArgument,
        "profile='fast'",
        lambda t, mp: _controller(solver_profile="fast"),
    ),
    Row(
        "on-failure-unknown",
        "unknown failure policy",
        "API make_controller(on_failure=)",
        errors.InvalidArgument,
        "on_failure='retry'",
        lambda t, mp: _controller(on_failure="retry"),
    ),
    Row(
        "plugin-raises",
        "a plugin that raises on import",
        "API registry().solver",
        errors.PluginError,
        "solver 'broken' failed to load",
        lambda t, mp: (_broken_plugin(t, mp), lambda: registry().solver("broken"))[1],
    ),
    Row(
        "sweep-out-under-file",
        "results folder under a regular file",
        "API run_sweep(out=)",
        errors.InvalidArgument,
        "/file.txt/sub'",
        lambda t, mp: (
            lambda f: (
                lambda: __import__("ptzcbf_bench.sweep.core", fromlist=["x"]).run_sweep(
                    __import__("ptzcbf_bench.sweep.core", fromlist=["x"]).plan_sweep(
                        "acc_seed_4_2", "pt_zcbf", "quadprog", overrides={"v_f0": 30.0, "horizon": 1.0}
                    ),
                    f / "sub",
                )
            )
        )(_file(t)),
    ),
    Row(
        "sweep-grid-empty",
        "a grid axis with no values",
        "API plan_sweep(grid=)",
        errors.InvalidArgument,
        "v_f0=[]",
        lambda t, mp: (
            lambda: __import__("ptzcbf_bench.sweep.core", fromlist=["x"]).plan_sweep(
                "acc_seed_4_2", "pt_zcbf", "quadprog", grid={"v_f0": []}
            )
        ),
    ),
    Row(
        "param-not-number",
        "scenario parameter given as text",
        "API Scenario.cases({'v_f0': 'fast'})",
        errors.InvalidArgument,
        "v_f0='fast'",
        lambda t, mp: lambda: registry().scenario("acc_seed_4_2").cases({"v_f0": "fast"}),
    ),
    # -- command line ------------------------------------------------------------------------
    Row(
        "cli-set-unknown",
        "--set nope=1",
        "CLI sweep",
        errors.InvalidArgument,
        "nope=1.0: unknown parameter of scenario 'acc_seed_4_2'",
        lambda t, mp: _sweep(t, "--set", "nope=1"),
    ),
    Row(
        "cli-set-text",
        "--set v_f0=abc",
        "CLI sweep",
        errors.InvalidArgument,
        "--set='v_f0=abc'",
        lambda t, mp: _sweep(t, "--set", "v_f0=abc"),
    ),
    Row(
        "cli-set-T-zero",
        "--set T=0",
        "CLI sweep",
        errors.InvalidArgument,
        "T=0.0",
        lambda t, mp: _sweep(t, "--set", "T=0"),
    ),
    Row("cli-dt-zero", "--dt 0", "CLI sweep", errors.InvalidArgument, "--dt='0'", lambda t, mp: _sweep(t, "--dt", "0")),
    Row(
        "cli-dt-text",
        "--dt abc",
        "CLI sweep",
        errors.InvalidArgument,
        "--dt='abc'",
        lambda t, mp: _sweep(t, "--dt", "abc"),
    ),
    Row(
        "cli-dt-simulate",
        "--dt 0.3 (horizon 1 s is not a multiple)",
        "CLI simulate",
        errors.InvalidArgument,
        "horizon=1.0: must be a whole multiple of dt=0.3",
        lambda t, mp: [
            *["simulate", "--scenario", "acc_seed_4_2", "--set", "v_f0=30", "--horizon", "1", "--dt", "0.3"],
            *["--out", str(t / "run.csv")],
        ],
    ),
    Row(
        "cli-horizon-not-multiple",
        "--horizon 1.005 (dt 0.01)",
        "CLI sweep",
        errors.InvalidArgument,
        "horizon=1.005",
        lambda t, mp: _sweep(t, "--horizon", "1.005"),
    ),
    Row(
        "cli-out-missing",
        "no --out",
        "CLI sweep",
        errors.InvalidArgument,
        "--out=None: required",
        lambda t, mp: SWEEP,
    ),
    Row(
        "cli-scenario-unknown",
        "--scenario nope",
        "CLI sweep",
        errors.UnknownNameError,
        "unknown scenario 'nope'",
        lambda t, mp: ["sweep", "--scenario", "nope", "--out", str(t / "out")],
    ),
    Row(
        "cli-method-unknown",
        "--method nope",
        "CLI sweep",
        errors.UnknownNameError,
        "unknown method 'nope'",
        lambda t, mp: _sweep(t, "--method", "nope"),
    ),
    Row(
        "cli-solver-unknown",
        "--solver quadprog,nope",
        "CLI sweep",
        errors.UnknownNameError,
        "unknown solver 'nope'",
        lambda t, mp: _sweep(t, "--solver", "quadprog,nope"),
    ),
    Row(
        "cli-solver-broken",
        "--solver broken (plugin raises on import)",
        "CLI sweep",
        errors.PluginError,
        "solver 'broken' failed to load: import of 'broken_ptz_solver:Backend'",
        lambda t, mp: (_broken_plugin(t, mp), _sweep(t, "--solver", "broken"))[1],
    ),
    Row(
        "cli-setting-unknown",
        "--setting nope=1 (quadprog has no settings)",
        "CLI sweep",
        errors.InvalidArgument,
        "settings={'nope': 1}",
        lambda t, mp: _sweep(t, "--setting", "nope=1"),
    ),
    Row(
        "cli-profile-unknown",
        "--profile fast",
        "CLI sweep",
        errors.InvalidArgument,
        "profile='fast'",
        lambda t, mp: _sweep(t, "--profile", "fast"),
    ),
    Row(
        "cli-on-failure-unknown",
        "--on-failure retry",
        "CLI sweep",
        errors.InvalidArgument,
        "--on-failure='retry'",
        lambda t, mp: _sweep(t, "--on-failure", "retry"),
    ),
    Row(
        "cli-fallback-without-solvers",
        "--on-failure fallback without --fallback-solvers",
        "CLI sweep",
        errors.InvalidArgument,
        "fallback_solvers=[]",
        lambda t, mp: _sweep(t, "--on-failure", "fallback"),
    ),
    Row(
        "cli-out-under-file",
        "--out under a regular file (fails even as root)",
        "CLI sweep",
        errors.InvalidArgument,
        "/file.txt/sub': cannot create the folder",
        lambda t, mp: [*SWEEP, "--out", str(_file(t) / "sub")],
    ),
    Row(
        "engine-fast-gone",
        "engine='fast', the engine merged into the compiled loop",
        "API simulate(engine=)",
        errors.InvalidArgument,
        "engine='fast': the fast engine is gone: 'auto' runs the compiled loop where it can",
        lambda t, mp: _simulate_plain(engine="fast"),
    ),
    Row(
        "engine-unknown",
        "unknown closed-loop engine",
        "API simulate(engine=)",
        errors.InvalidArgument,
        "engine='turbo': expected one of ('auto', 'compiled', 'generic')",
        lambda t, mp: _simulate_from([30.0, 10.0, 100.0], engine="turbo"),
    ),
    Row(
        "cli-simulate-out-under-file",
        "--out FILE/run.csv under a regular file",
        "CLI simulate",
        errors.InvalidArgument,
        "/file.txt/run.csv'",
        lambda t, mp: [
            *["simulate", "--scenario", "acc_seed_4_2", "--set", "v_f0=30", "--horizon", "1"],
            *["--out", str(_file(t) / "run.csv")],
        ],
    ),
    Row(
        "cli-workers-zero",
        "--workers 0",
        "CLI sweep",
        errors.InvalidArgument,
        "--workers=0",
        lambda t, mp: _sweep(t, "--workers", "0"),
    ),
    Row(
        "cli-workers-text",
        "--workers two",
        "CLI sweep",
        errors.InvalidArgument,
        "--workers='two'",
        lambda t, mp: _sweep(t, "--workers", "two"),
    ),
    Row(
        "cli-executor-unknown",
        "--executor threads",
        "CLI sweep",
        errors.InvalidArgument,
        "--executor='threads'",
        lambda t, mp: _sweep(t, "--executor", "threads"),
    ),
    Row(
        "cli-scheduler-no-scheme",
        "--scheduler localhost:8786 (no tcp://)",
        "CLI sweep",
        errors.InvalidArgument,
        "--scheduler='localhost:8786'",
        lambda t, mp: _sweep(t, "--scheduler", "localhost:8786"),
    ),
    Row(
        "cli-scheduler-and-local",
        "--scheduler with --dask-local",
        "CLI sweep",
        errors.InvalidArgument,
        "--scheduler='tcp://127.0.0.1:8786': give either",
        lambda t, mp: _sweep(t, "--scheduler", "tcp://127.0.0.1:8786", "--dask-local", "2"),
    ),
    Row(
        "cli-scheduler-unreachable",
        "--scheduler tcp://127.0.0.1:9 (nothing listens)",
        "CLI sweep",
        errors.InvalidArgument,
        "--scheduler='tcp://127.0.0.1:9': cannot connect within 1 s",
        lambda t, mp: _sweep(t, "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1"),
        needs="distributed",
    ),
    # -- robustness (issue 16) --------------------------------------------------------------
    Row(
        "setting-wrong-type",
        "solver setting of the wrong type: OSQPBackend({'eps_abs': 'tiny'})",
        "API OSQPBackend(settings)",
        errors.InvalidArgument,
        "eps_abs='tiny': solver 'osqp' setting 'eps_abs' expects a number",
        lambda t, mp: _osqp_tiny(),
    ),
    Row(
        "cli-setting-wrong-type",
        "--setting eps_abs=tiny (OSQP)",
        "CLI simulate",
        errors.InvalidArgument,
        "eps_abs='tiny'",
        lambda t, mp: [*SIM, "--solver", "osqp", "--setting", "eps_abs=tiny", "--out", str(t / "run.csv")],
    ),
    Row(
        "dt-text",
        "step given as text: simulate(dt='0.01')",
        "API simulate(dt=)",
        errors.InvalidArgument,
        "dt='0.01': expected a number, got str",
        lambda t, mp: _simulate_from([30.0, 10.0, 150.0], dt="0.01"),
    ),
    Row(
        "max-memory-negative",
        "simulate(max_memory=-1)",
        "API simulate(max_memory=)",
        errors.InvalidArgument,
        "max_memory=-1",
        lambda t, mp: _simulate_from([30.0, 10.0, 150.0], max_memory=-1),
    ),
    Row(
        "horizon-too-long-api",
        "run_case of a 1e6 s horizon (100 million steps, about 107 GiB)",
        "API run_case(max_memory=)",
        errors.InvalidArgument,
        "steps=100000000",
        lambda t, mp: _run_case_long(),
    ),
    Row(
        "cli-horizon-too-long",
        "--horizon 1e6 (grows past 8 GB otherwise)",
        "CLI simulate",
        errors.InvalidArgument,
        "steps=100000000",
        lambda t, mp: [*SIM[:-1], "1e6", "--out", str(t / "run.csv")],
    ),
    Row(
        "cli-dt-tiny",
        "--dt 1e-300 (1e300 steps)",
        "CLI simulate",
        errors.InvalidArgument,
        "steps=9.999999999999999e+299",
        lambda t, mp: [*SIM, "--dt", "1e-300", "--out", str(t / "run.csv")],
    ),
    Row(
        "cli-set-twice",
        "--set v_f0=30 --set v_f0=14 (the last would win silently)",
        "CLI simulate",
        errors.InvalidArgument,
        "--set='v_f0=14': 'v_f0' is already set by --set v_f0=30",
        lambda t, mp: [*SIM, "--set", "v_f0=14", "--out", str(t / "run.csv")],
    ),
    Row(
        "cli-dt-and-set-dt",
        "--dt 0.01 with --set dt=0.02",
        "CLI simulate",
        errors.InvalidArgument,
        "--dt=0.01: --set dt=0.02 gives it too",
        lambda t, mp: [*SIM, "--set", "dt=0.02", "--dt", "0.01", "--out", str(t / "run.csv")],
    ),
    Row(
        "cli-simulate-out-not-writable",
        "--out in a folder the user may not write to",
        "CLI simulate",
        errors.InvalidArgument,
        "/ro/run.csv': folder",
        lambda t, mp: [*SIM, "--out", str(_not_writable(t, mp) / "run.csv")],
    ),
    Row(
        "cli-simulate-read-only-fs",
        "--out on a read-only file system (EROFS when the file is created)",
        "CLI simulate",
        errors.InvalidArgument,
        "run.csv': cannot write (Read-only file system [EROFS])",
        lambda t, mp: (_read_only_fs(mp), [*SIM, "--out", str(t / "run.csv")])[1],
    ),
    Row(
        "cli-simulate-disk-full",
        "the disk fills up while simulate writes its CSV (ENOSPC)",
        "CLI simulate",
        errors.InvalidArgument,
        "run.csv': cannot write (No space left on device [ENOSPC])",
        lambda t, mp: (_full_disk(mp, "to_csv"), [*SIM, "--out", str(t / "run.csv")])[1],
    ),
    Row(
        "cli-reproduce-disk-full",
        "the disk fills up while reproduce writes trajectories (ENOSPC): no empty tree left",
        "CLI reproduce",
        errors.InvalidArgument,
        "trajectories.parquet': cannot write (No space left on device [ENOSPC])",
        lambda t, mp: (_full_disk(mp, "to_parquet"), [*REPRO, "--out", str(t / "seed")])[1],
    ),
    Row(
        "cli-reproduce-dt-tiny",
        "reproduce --dt 1e-300",
        "CLI reproduce",
        errors.InvalidArgument,
        "steps=",
        lambda t, mp: [*REPRO, "--dt", "1e-300", "--out", str(t / "seed")],
    ),
    Row(
        "cli-reproduce-verify-unknown",
        "reproduce --verify nope (refused before any simulation)",
        "CLI reproduce",
        errors.InvalidArgument,
        "--verify='nope': unknown profile",
        lambda t, mp: ["reproduce", "--verify", "nope", "--out", str(t / "seed")],
    ),
    Row(
        "cli-reproduce-method-list-unknown",
        "reproduce --method pt_zcbf,nope",
        "CLI reproduce",
        errors.UnknownNameError,
        "unknown method 'nope'",
        lambda t, mp: ["reproduce", "--method", "pt_zcbf,nope", "--out", str(t / "seed")],
    ),
    Row(
        "cli-bench-replay-refused",
        "bench --replay nope: refused, and --out is not created",
        "CLI bench",
        errors.InvalidArgument,
        "--replay='nope'",
        lambda t, mp: ["bench", "--replay", "nope", "--solvers", "quadprog", "--out", str(t / "o")],
    ),
    Row(
        "verdicts-malformed",
        "a truncated verdicts.json",
        "API read_verdicts",
        errors.InvalidArgument,
        "verdicts.json': malformed: not JSON",
        lambda t, mp: _malformed_verdicts(t),
    ),
    # -- scenario files (ptzcbf_bench.model.scenario_toml) ------------------------------------------
    Row(
        "toml-syntax",
        "malformed TOML (unclosed table header)",
        "scenario file, API load_scenario",
        errors.InvalidArgument,
        "bad.toml: <syntax>=None: not valid TOML",
        _toml_api("[scenario\nname = 's'\n"),
        needs="toml",
    ),
    Row(
        "toml-no-scenario-table",
        "no [scenario] table",
        "scenario file, API load_scenario",
        errors.InvalidArgument,
        "bad.toml: scenario=None",
        _toml_api("[params]\ndt = 0.01\n"),
        needs="toml",
    ),
    Row(
        "toml-template-unknown",
        "template that is not a registered scenario",
        "scenario file, API load_scenario",
        errors.InvalidArgument,
        "bad.toml: scenario.template='acc_seed_9'",
        _toml_api('[scenario]\nname = "s"\ntemplate = "acc_seed_9"\n'),
        needs="toml",
    ),
    Row(
        "toml-dt-negative",
        "params.dt = -0.01",
        "scenario file, API load_scenario",
        errors.InvalidArgument,
        "bad.toml: params.dt=-0.01",
        _toml_api(GOOD_HEAD + "[params]\ndt = -0.01\n"),
        needs="toml",
    ),
    Row(
        "toml-param-unknown",
        "params.mass (not a template parameter)",
        "scenario file, API load_scenario",
        errors.InvalidArgument,
        "bad.toml: params.mass=1650",
        _toml_api(GOOD_HEAD + "[params]\nmass = 1650\n"),
        needs="toml",
    ),
    Row(
        "toml-x0-shape",
        "scenario.x0 with 2 numbers for n = 3",
        "scenario file, API load_scenario",
        errors.InvalidArgument,
        "bad.toml: scenario.x0=[1.0, 2.0]",
        _toml_api(GOOD_HEAD + "x0 = [1.0, 2.0]\n"),
        needs="toml",
    ),
    Row(
        "toml-sweep-empty",
        "sweep.values = []",
        "scenario file, API load_scenario",
        errors.InvalidArgument,
        "bad.toml: sweep.values=[]",
        _toml_api(GOOD_HEAD + '[sweep]\nparam = "v_f0"\nvalues = []\n'),
        needs="toml",
    ),
    Row(
        "toml-horizon-not-multiple-cli",
        "params.horizon = 1.005 with dt = 0.01, through the CLI",
        "scenario file, CLI sweep",
        errors.InvalidArgument,
        "bad.toml: params.horizon=1.005",
        lambda t, mp: [
            *["sweep", "--scenario", str(_toml(t, GOOD_HEAD + "[params]\nhorizon = 1.005\n"))],
            *["--out", str(t / "out")],
        ],
        needs="toml",
    ),
    Row(
        "toml-missing-cli",
        "--scenario missing.toml (no such file)",
        "scenario file, CLI sweep",
        errors.InvalidArgument,
        "missing.toml: <file>='",
        lambda t, mp: ["sweep", "--scenario", str(t / "missing.toml"), "--out", str(t / "out")],
        needs="toml",
    ),
    # -- issue 28: module:obj / module:Class in every subcommand ------------------------------------
    Row(
        "cli-method-import-name-clash",
        "simulate --method mod:SameName (a subclass that kept the name pt_zcbf)",
        "CLI simulate",
        errors.InvalidArgument,
        ":SameName': its name 'pt_zcbf' is already the registered method",
        _with_usermod(lambda m, t: [*SIM, "--method", f"{m}:SameName", "--out", str(t / "run.csv")]),
    ),
    Row(
        "cli-scenario-import-missing-attr",
        "simulate --scenario mod:nope (no such attribute)",
        "CLI simulate",
        errors.InvalidArgument,
        ":nope': cannot import it (AttributeError",
        _with_usermod(lambda m, t: [*SIM[:2], f"{m}:nope", *SIM[3:], "--out", str(t / "run.csv")]),
    ),
    Row(
        "cli-scenario-import-no-module",
        "sweep --scenario nomod_xyz:SCEN (no such module)",
        "CLI sweep",
        errors.InvalidArgument,
        "--scenario='nomod_xyz:SCEN': cannot import it (ModuleNotFoundError",
        lambda t, mp: ["sweep", "--scenario", "nomod_xyz:SCEN", "--set", "v_f0=30", "--out", str(t / "out")],
    ),
    Row(
        "cli-scenario-import-not-a-scenario",
        "verify --scenario mod:SameName (a method class, not a Scenario)",
        "CLI verify",
        errors.InvalidArgument,
        ":SameName': expected a Scenario (or a function returning one)",
        _with_usermod(lambda m, t: ["verify", "--scenario", f"{m}:SameName", "--out", str(t / "v.json")]),
    ),
    Row(
        "cli-scenario-factory-raises",
        "simulate --scenario mod:raising_factory (the function raises)",
        "CLI simulate",
        errors.InvalidArgument,
        ":raising_factory': calling it raised RuntimeError: no scenario today",
        _with_usermod(lambda m, t: [*SIM[:2], f"{m}:raising_factory", *SIM[3:], "--out", str(t / "run.csv")]),
    ),
    Row(
        "cli-solver-import-not-a-backend",
        "bench --solvers mod:NotASolver (not a SolverBackend)",
        "CLI bench",
        errors.InvalidArgument,
        ":NotASolver': solver plugin 'not_a_solver'",
        _with_usermod(
            lambda m, t: [
                "bench",
                "--replay",
                str(Path(__file__).resolve().parents[1] / "benchmarks/data/acc_seed_small.npz"),
                "--solvers",
                f"{m}:NotASolver",
                "--out",
                str(t / "b"),
            ]
        ),
    ),
    Row(
        "cli-reproduce-method-import-no-module",
        "reproduce --method nomod_xyz:MyCBF",
        "CLI reproduce",
        errors.InvalidArgument,
        "--method='nomod_xyz:MyCBF': cannot import it",
        lambda t, mp: [*REPRO[:2], "nomod_xyz:MyCBF", *REPRO[3:], "--out", str(t / "r")],
    ),
    Row(
        "cli-bench-driver-import-no-module",
        "bench --replay acc_seed_4_2 --driver nomod_xyz:QP",
        "CLI bench",
        errors.InvalidArgument,
        "--driver='nomod_xyz:QP': cannot import it",
        lambda t, mp: ["bench", "--replay", "acc_seed_4_2", "--driver", "nomod_xyz:QP", "--out", str(t / "b")],
    ),
    # -- issue 28: scenario files ------------------------------------------------------------------
    Row(
        "toml-initial-set-empty-box",
        "[initial_set] box = {}",
        "scenario file, API load_scenario",
        errors.InvalidArgument,
        "bad.toml: initial_set.box={}",
        _toml_api(GOOD_HEAD + "[initial_set]\nbox = {}\n"),
        needs="toml",
    ),
    Row(
        "toml-initial-set-empty-box-cli",
        "[initial_set.box] with no state, through simulate",
        "scenario file, CLI simulate",
        errors.InvalidArgument,
        "bad.toml: initial_set.box={}",
        lambda t, mp: [
            *["simulate", "--scenario", str(_toml(t, GOOD_HEAD + "[initial_set.box]\n"))],
            *["--set", "v_f0=30", "--out", str(t / "run.csv")],
        ],
        needs="toml",
    ),
    # -- issue 28: report is strict about what it cannot read ------------------------------------------
    Row(
        "report-garbage-summary",
        "summary.csv of garbage",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: summary.csv: not a run summary",
        _report({"summary.csv": "garbage;;;\n1;2;3\n", "manifest.json": "{}"}),
    ),
    Row(
        "report-empty-summary",
        "summary.csv with a header and no rows",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: summary.csv: no rows",
        _report({"summary.csv": "scenario,case,method,max_h_s\n"}),
    ),
    Row(
        "report-broken-manifest",
        "manifest.json that is not JSON",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: manifest.json: Expecting",
        _report({"summary.csv": GOOD_SUMMARY, "manifest.json": "{broken"}),
    ),
    Row(
        "report-manifest-not-object",
        "manifest.json holding a list",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: manifest.json: not a JSON object",
        _report({"summary.csv": GOOD_SUMMARY, "manifest.json": "[1, 2]"}),
    ),
    Row(
        "report-truncated-trajectories",
        "a truncated <scenario>/<method>/trajectories.parquet",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: acc_seed_4_2/pt_zcbf/trajectories.parquet: not a readable Parquet file",
        _report({"summary.csv": GOOD_SUMMARY, "acc_seed_4_2/pt_zcbf/trajectories.parquet": b"PAR1\x00\x01"}),
    ),
    Row(
        "report-broken-verdicts",
        "verdicts.json that is not JSON",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: verdicts.json: Expecting",
        _report({"summary.csv": GOOD_SUMMARY, "verdicts.json": "{"}),
    ),
    Row(
        "report-verdicts-no-list",
        "verdicts.json without a verdicts list",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: verdicts.json: has no 'verdicts' list",
        _report({"summary.csv": GOOD_SUMMARY, "verdicts.json": '{"meta": {}}'}),
    ),
    Row(
        "report-truncated-solves",
        "a bench folder with a truncated solves.parquet",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: solves.parquet: not a readable Parquet file",
        _report({"summary.csv": BENCH_SUMMARY, "solves.parquet": b"PAR1garbage"}),
    ),
    Row(
        "report-broken-bench-meta",
        "a bench folder with a broken meta.json",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: meta.json: Expecting",
        _report({"summary.csv": BENCH_SUMMARY, "meta.json": "{"}),
    ),
    Row(
        "report-sweep-case-missing",
        "sweep.csv naming a case whose files are gone",
        "CLI report",
        errors.InvalidArgument,
        f"': 1 part cannot be read: cases/{KEY}: the .json is missing",
        _report({"sweep.csv": SWEEP_CSV, "cases/README": ""}),
    ),
    Row(
        "report-sweep-case-edited",
        "a case .json that does not match its digest",
        "CLI report",
        errors.InvalidArgument,
        f"': 1 part cannot be read: cases/{KEY}: the .json is unreadable or of another case-file format",
        _report({"sweep.csv": SWEEP_CSV, f"cases/{KEY}.json": '{"format": "other"}'}),
    ),
    Row(
        "report-broken-bench-in-reproduce",
        "a reproduce folder whose bench/summary.csv is not a benchmark's",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: bench/summary.csv: not a benchmark summary",
        _report({"summary.csv": GOOD_SUMMARY, "bench/summary.csv": "a,b\n1,2\n"}),
    ),
    # -- issue 28: further bad inputs of the same classes ------------------------------------------------
    Row(
        "cli-sweep-method-import-no-module",
        "sweep --method nomod_xyz:MyCBF",
        "CLI sweep",
        errors.InvalidArgument,
        "--method='nomod_xyz:MyCBF': cannot import it",
        lambda t, mp: [*SWEEP, "--method", "nomod_xyz:MyCBF", "--out", str(t / "out")],
    ),
    Row(
        "cli-sweep-solver-import-a-method",
        "sweep --solver mod:SameName (a method class as solver)",
        "CLI sweep",
        errors.InvalidArgument,
        ":SameName': solver plugin 'pt_zcbf'",
        _with_usermod(lambda m, t: [*SWEEP, "--solver", f"{m}:SameName", "--out", str(t / "out")]),
    ),
    Row(
        "cli-fallback-import-no-module",
        "simulate --on-failure fallback --fallback-solvers nomod_xyz:QP",
        "CLI simulate",
        errors.InvalidArgument,
        "--fallback-solvers='nomod_xyz:QP': cannot import it",
        lambda t, mp: [
            *[*SIM, "--on-failure", "fallback", "--fallback-solvers", "nomod_xyz:QP"],
            *["--out", str(t / "run.csv")],
        ],
    ),
    Row(
        "cli-method-import-a-function",
        "simulate --method mod:raising_factory (a function, not a Method class)",
        "CLI simulate",
        errors.InvalidArgument,
        ":raising_factory': ",
        _with_usermod(lambda m, t: [*SIM, "--method", f"{m}:raising_factory", "--out", str(t / "run.csv")]),
    ),
    Row(
        "cli-scenario-import-name-clash",
        "simulate --scenario mod:TAKEN (another object named acc_seed_4_2)",
        "CLI simulate",
        errors.InvalidArgument,
        ":TAKEN': its name 'acc_seed_4_2' is already the registered scenario",
        _with_usermod(lambda m, t: [*SIM[:2], f"{m}:TAKEN", *SIM[3:], "--out", str(t / "run.csv")]),
    ),
    Row(
        "cli-bench-replay-factory-raises",
        "bench --replay mod:raising_factory",
        "CLI bench",
        errors.InvalidArgument,
        "--replay='",
        _with_usermod(lambda m, t: ["bench", "--replay", f"{m}:raising_factory", "--out", str(t / "b")]),
    ),
    Row(
        "cli-bench-method-import-not-a-method",
        "bench --replay acc_seed_4_2 --method mod:NotASolver",
        "CLI bench",
        errors.InvalidArgument,
        ":NotASolver': method plugin 'not_a_solver'",
        _with_usermod(
            lambda m, t: ["bench", "--replay", "acc_seed_4_2", "--method", f"{m}:NotASolver", "--out", str(t / "b")]
        ),
    ),
    Row(
        "cli-verify-scenario-import-no-module",
        "verify --scenario nomod_xyz:S",
        "CLI verify",
        errors.InvalidArgument,
        "--scenario='nomod_xyz:S': cannot import it",
        lambda t, mp: ["verify", "--scenario", "nomod_xyz:S", "--out", str(t / "v.json")],
    ),
    Row(
        "cli-reproduce-solver-import-no-module",
        "reproduce --solver nomod_xyz:QP",
        "CLI reproduce",
        errors.InvalidArgument,
        "--solver='nomod_xyz:QP': cannot import it",
        lambda t, mp: [*REPRO, "--solver", "nomod_xyz:QP", "--out", str(t / "r")],
    ),
    Row(
        "cli-bench-solvers-list-import-no-module",
        "bench --solvers quadprog,nomod_xyz:QP",
        "CLI bench",
        errors.InvalidArgument,
        "--solvers='nomod_xyz:QP': cannot import it",
        lambda t, mp: [
            "bench",
            "--replay",
            "acc_seed_4_2",
            "--solvers",
            "quadprog,nomod_xyz:QP",
            "--out",
            str(t / "b"),
        ],
    ),
    Row(
        "cli-sweep-start-outside-validity",
        "sweep --set D0=-10 (in collision: the ACC's D >= 0)",
        "CLI sweep",
        errors.InvalidArgument,
        "x0='v_f0=30': D = -10 outside D >= 0",
        lambda t, mp: [*SWEEP, "--set", "D0=-10", "--out", str(t / "out")],
    ),
    Row(
        "toml-x0-sweep-outside-validity",
        "a scenario file's x0 list with a point at D = -5, through sweep",
        "scenario file, CLI sweep",
        errors.InvalidArgument,
        "x0='x0[1]': D = -5 outside D >= 0",
        lambda t, mp: [
            *["sweep", "--scenario", str(_toml(t, GOOD_HEAD + "[sweep]\nx0 = [[20, 10, 100], [25, 10, -5]]\n"))],
            *["--horizon", "1", "--out", str(t / "out")],
        ],
        needs="toml",
    ),
    Row(
        "report-binary-summary",
        "summary.csv of binary bytes",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: summary.csv: ",
        _report({"summary.csv": b"\x00\xff\xfe\x00garbage\x00"}),
    ),
    Row(
        "report-manifest-null",
        "manifest.json holding null",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: manifest.json: not a JSON object",
        _report({"summary.csv": GOOD_SUMMARY, "manifest.json": "null"}),
    ),
    Row(
        "report-broken-certify",
        "certify.json that is not JSON",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: certify.json: Expecting",
        _report({"summary.csv": GOOD_SUMMARY, "certify.json": "{"}),
    ),
    Row(
        "report-sweep-no-rows",
        "sweep.csv with a header and no rows",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: sweep.csv: no rows",
        _report({"sweep.csv": SWEEP_CSV.splitlines()[0] + "\n", "cases/README": ""}),
    ),
    Row(
        "report-broken-qpbenchmark-csv",
        "a bench folder whose qpbenchmark.csv is binary garbage",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: qpbenchmark.csv: unreadable",
        _report({"summary.csv": BENCH_SUMMARY, "qpbenchmark.csv": b"\x00\x01\x02\xff"}),
    ),
    Row(
        "report-broken-bench-meta-in-reproduce",
        "a reproduce folder whose bench/meta.json is not JSON",
        "CLI report",
        errors.InvalidArgument,
        "': 1 part cannot be read: bench/meta.json: Expecting",
        _report({"summary.csv": GOOD_SUMMARY, "bench/summary.csv": BENCH_SUMMARY, "bench/meta.json": "{"}),
    ),
]


def _skip_reason(row: Row) -> str:
    if row.needs == "toml" and not HAS_TOML:
        return "ptzcbf_bench.model.scenario_toml is not there yet"
    if row.needs == "distributed" and not HAS_DISTRIBUTED:
        return "distributed is not installed"
    return ""


def _snapshot(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@contextlib.contextmanager
def _fresh_registry() -> Iterator[None]:
    reset_registry()
    try:
        yield
    finally:
        reset_registry()


def run_target(row: Row, target: Any) -> tuple[errors.PtzcbfError, str | None, int | None]:
    """Run one row's target: the typed error, and for a CLI row its stderr and exit code."""
    if callable(target):
        try:
            target()
        except errors.PtzcbfError as exc:
            return exc, None, None
        raise AssertionError(f"{row.id}: no error raised")
    quiet = contextlib.redirect_stdout(io.StringIO())  # progress bars
    try:
        with quiet:
            main(["--debug", *target])
    except errors.PtzcbfError as exc:
        err: errors.PtzcbfError = exc
    else:
        raise AssertionError(f"{row.id}: no error raised")
    buf = io.StringIO()
    with contextlib.redirect_stderr(buf), contextlib.redirect_stdout(io.StringIO()):
        rc = main(target)
    return err, buf.getvalue(), rc


@pytest.mark.parametrize("row", ROWS, ids=[r.id for r in ROWS])
def test_bad_input(row, tmp_path, monkeypatch):
    reason = _skip_reason(row)
    if reason:
        pytest.skip(reason)
    with _fresh_registry():
        target = row.make(tmp_path, monkeypatch)
        before = _snapshot(tmp_path)
        err, stderr, rc = run_target(row, target)
    assert isinstance(err, row.error), f"{type(err).__name__}: {err}"
    msg = str(err)
    assert row.needle in msg, msg
    assert "=" in row.needle or "'" in row.needle, "a needle names the argument and its value"
    if stderr is not None:
        assert rc == 2
        assert stderr.startswith("ptzcbf-bench: error: ") and stderr.count("\n") == 1, stderr
        assert "Traceback" not in stderr and row.needle in stderr
    assert _snapshot(tmp_path) == before, "something was left behind"


def test_catalogue_is_large_and_covers_every_place():
    assert len(ROWS) >= 25 and len({r.id for r in ROWS}) == len(ROWS)
    wheres = {r.where.split()[0] for r in ROWS}
    assert {"API", "CLI", "scenario"} <= wheres


def table() -> str:
    """The catalogue as a markdown table (what the closing note shows)."""
    lines = ["| # | input | where | error type | message |", "|---|---|---|---|---|"]
    for i, row in enumerate(ROWS, 1):
        reason = _skip_reason(row)
        if reason:
            lines.append(f"| {i} | {row.what} | {row.where} | (skipped) | {reason} |")
            continue
        with tempfile.TemporaryDirectory() as d, pytest.MonkeyPatch.context() as mp, _fresh_registry():
            err, stderr, _rc = run_target(row, row.make(Path(d), mp))
            msg = " ".join((stderr or str(err)).split()).replace(d, "TMP")
        msg = msg.replace("|", "\\|")
        if len(msg) > 160:
            msg = msg[:157] + "..."
        lines.append(f"| {i} | {row.what} | {row.where} | `{type(err).__name__}` | `{msg}` |")
    return "\n".join(lines)


if __name__ == "__main__":
    if "--table" not in sys.argv[1:]:
        raise SystemExit("usage: python tests/test_bad_input.py --table")
    print(table())


# -- issue 28: inputs whose run is a finding: exit 0 with a loud warning, the output written ------------------
@dataclass(frozen=True)
class WarnRow:
    """A run that is a finding, not an error: exit 0, a ``ptzcbf-bench: warning:`` line holding ``needle``."""

    id: str
    what: str
    needle: str
    make: Callable[[Path], list[str]]
    output: str  # what must exist afterwards (relative to tmp)


WARN_ROWS = [
    WarnRow(
        "sim-osqp-defaults-garbage",
        "simulate --solver osqp with default settings (most steps fail the check)",
        "failed the independent check",
        lambda t: [*SIM[:5], "--horizon", "6", "--solver", "osqp", "--out", str(t / "run.csv")],
        "run.csv",
    ),
    WarnRow(
        "sim-gap-1e308",
        "simulate --set D0=1e308 (no step is accepted)",
        "no step was accepted",
        lambda t: [*SIM, "--set", "D0=1e308", "--out", str(t / "run.csv")],
        "run.csv",
    ),
    WarnRow(
        "sim-reversing-start",
        "simulate --set v_f0=-5 (outside the declared initial set)",
        "outside the scenario's declared initial set: v_f = -5 not in [14, 30]",
        lambda t: [
            "simulate",
            "--scenario",
            "acc_seed_4_2",
            "--set",
            "v_f0=-5",
            "--horizon",
            "1",
            "--out",
            str(t / "run.csv"),
        ],
        "run.csv",
    ),
    WarnRow(
        "sim-leaves-validity",
        "simulate --set v_f0=45 (the run crosses D = 0)",
        "left the model's validity limits (D >= 0)",
        lambda t: [
            "simulate",
            "--scenario",
            "acc_seed_4_2",
            "--set",
            "v_f0=45",
            "--horizon",
            "8",
            "--out",
            str(t / "run.csv"),
        ],
        "run.csv",
    ),
    WarnRow(
        "sweep-outside-initial-set",
        "sweep --set v_f0=14,45",
        "1 of 2 cases of acc_seed_4_2 start outside the scenario's declared initial set",
        lambda t: [
            "sweep",
            "--scenario",
            "acc_seed_4_2",
            "--set",
            "v_f0=14,45",
            "--horizon",
            "1",
            "--out",
            str(t / "sw"),
        ],
        "sw/sweep.csv",
    ),
    WarnRow(
        "sweep-osqp-garbage",
        "sweep --solver osqp (most steps fail the check)",
        "their inputs are mostly the failure policy's",
        lambda t: [*SWEEP[:5], "--horizon", "6", "--solver", "osqp", "--out", str(t / "sw")],
        "sw/sweep.csv",
    ),
    WarnRow(
        "sweep-leaves-safe-set",
        "sweep --solver osqp --set v_f0=30 (the follower hits the leader)",
        "the run left the safe set",
        lambda t: [*SWEEP[:5], "--horizon", "8", "--solver", "osqp", "--out", str(t / "sw")],
        "sw/sweep.csv",
    ),
    WarnRow(
        "report-allow-partial",
        "report --allow-partial of a folder whose verdicts.json is broken",
        "partial report: 1 part cannot be read: verdicts.json",
        lambda t: ["report", str(_folder(t, {"summary.csv": GOOD_SUMMARY, "verdicts.json": "{"})), "--allow-partial"],
        "results/report.html",
    ),
]


@pytest.mark.parametrize("row", WARN_ROWS, ids=[r.id for r in WARN_ROWS])
def test_a_run_that_is_a_finding_warns_loudly_and_exits_0(row, tmp_path, capsys):
    with _fresh_registry():
        rc = main(row.make(tmp_path))
    err = capsys.readouterr().err
    assert rc == 0, err
    warnings = [ln for ln in err.splitlines() if ln.startswith("ptzcbf-bench: warning: ")]
    assert any(row.needle in ln for ln in warnings), err
    assert "Traceback" not in err and (tmp_path / row.output).exists()
