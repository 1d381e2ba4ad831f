"""A method written from scratch on the public API is compiled and run as a built-in is (issue 26).

``examples/own_method.py`` writes PT-ZCBF (28) without subclassing or importing any built-in. Its
``_build`` is traced into the same generated kernels a built-in gets: the compiled loop (``gi``) and
the fast engine (any other solver) run it, and its trajectory equals the built-in ``pt_zcbf``'s bit
for bit on the seed. A build that branches in Python on the state keeps the Python build, and
``meta`` names the line. Tracing swaps numpy's functions only for the tracing thread: another
thread calling them meanwhile gets numpy's own results.
"""

from __future__ import annotations

import importlib.util
import math
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from ptzcbf_bench import registry, run_case
from ptzcbf_bench.engine.codegen_methods import generate

_PATH = Path(__file__).resolve().parents[1] / "examples" / "own_method.py"
_spec = importlib.util.spec_from_file_location("own_method", _PATH)
assert _spec is not None and _spec.loader is not None
own = importlib.util.module_from_spec(_spec)
sys.modules["own_method"] = own
_spec.loader.exec_module(own)


def seed(**kw):
    return registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 6.0, **kw})[0]


@pytest.mark.parametrize(("solver", "engine"), [("gi", "compiled (QP: generated kernel"), ("quadprog", "generic (")])
def test_a_from_scratch_method_runs_compiled_and_equals_the_built_in(solver, engine):
    case = seed()
    mine = run_case(case, "my_pt_zcbf", solver, controller=own.controller(case, solver))
    builtin = run_case(case, "pt_zcbf", solver)
    assert mine.meta["engine"].startswith(engine), mine.meta["engine"]
    assert mine.meta["engine"] == builtin.meta["engine"]
    assert np.array_equal(mine.x, builtin.x) and np.array_equal(mine.u, builtin.u)
    assert np.array_equal(mine.records["h_s"], builtin.records["h_s"])


def test_without_s_bar_the_run_differs_so_the_comparison_can_fail():
    case = seed(horizon=20.0)
    mine = run_case(case, "my_pt_zcbf", "gi", controller=own.controller(case, "gi", s_bar=None))
    builtin = run_case(case, "pt_zcbf", "gi")
    assert not np.array_equal(mine.x, builtin.x)


class Branchy(own.MyPTZCBF):
    """The same QP, with the safety priority written as a Python ``if`` on the state."""

    name = "branchy"

    def _build(self, x, t):
        q, A, b = super()._build(x, t)
        if self.spec.safe.value(x) > -5.0:  # a branch on the state: not traceable
            b = b * 1.0
        return q, A, b


def test_a_python_branch_on_the_state_keeps_the_python_build_and_names_the_line():
    case = seed(horizon=0.5)
    ctrl = own.controller(case, "gi")
    ctrl.method = Branchy(case.system, case.spec, **ctrl.method.params)
    tr = run_case(case, "branchy", "gi", controller=ctrl)
    assert tr.meta["engine"].startswith("generic (")
    why = tr.meta["compiled_loop"]
    assert "branches on the state" in why and "test_own_method.py" in why and "if self.spec.safe.value(x)" in why


def test_tracing_leaves_other_threads_numpy_alone():
    case = seed()
    method = own.controller(case, "gi").method
    stop = threading.Event()
    bad: list[str] = []

    def worker():
        while not stop.is_set():
            z = np.zeros(3)
            m = np.maximum(np.arange(3.0), 1.0)
            w = np.where(np.arange(3.0) > 1.0, 1.0, 0.0)
            s = math.sin(0.5)
            if z.dtype != np.float64 or m.dtype != np.float64 or w.dtype != np.float64 or not isinstance(s, float):
                bad.append(f"{z.dtype} {m.dtype} {w.dtype} {type(s)}")

    th = threading.Thread(target=worker)
    th.start()
    try:
        for _ in range(30):
            assert not isinstance(generate(method, case.system), str)
    finally:
        stop.set()
        th.join()
    assert bad == []
    assert np.zeros(2).dtype == np.float64 and np.where is np.where  # restored after the traces


class Lagged(own.MyPTZCBF):
    """The same QP built for the previous step's time (``t - dt``): a one-step lag no run-based margin shows."""

    name = "my_pt_zcbf_lagged"

    def _build(self, x, t):
        return super()._build(x, np.asarray(t) - 0.01)


def test_its_declared_rows_are_audited_with_no_lineage_and_a_lag_is_caught():
    from ptzcbf_bench.verify.core import verify

    (ok,) = verify([own.MyPTZCBF], ["acc_seed_4_2"], ["qp_encodes_conditions"], solver="gi", settings="ci")
    assert ok.verdict == "holds", (ok.verdict, ok.cause)
    assert "declared row" in ok.note
    (bad,) = verify([Lagged], ["acc_seed_4_2"], ["qp_encodes_conditions"], solver="gi", settings="ci")
    assert bad.verdict == "fails"
    assert "stability" in bad.cause and "declared condition" in bad.cause, bad.cause
