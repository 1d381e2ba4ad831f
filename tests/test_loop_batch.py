"""The batch engine on the compiled loop (``engine/batch/compiled.py``, ``run_chunk`` in ``engine/loop_kernel.py``).

- Where a single run takes the compiled loop bit for bit (``engine="auto"``), ``simulate_batch`` /
  ``run_scenario_batch`` run every member there: each member's metrics equal ``summarize`` of the
  single run from a fresh controller, and its kept trajectory equals that run, bit for bit; the
  numpy batch gives the same metrics.
- Members with their own disturbance (``acc_seed_4_3``'s ``C_delta``) run their kernels, grouped.
- Elsewhere the numpy batch runs and ``meta["compiled_loop"]`` says why.
- The one compiled check decides as the numpy reference of ``qp.residuals``.

Only the seed's kernels are compiled here (plus the disturbed ACC plant), to keep numba's compile time small.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_batch import Contradiction, toy

from ptzcbf_bench import InvalidArgument, registry
from ptzcbf_bench.engine.batch import prepare_scenario_batch, run_scenario_batch, simulate_batch
from ptzcbf_bench.engine.metrics import summarize
from ptzcbf_bench.engine.run import make_controller
from ptzcbf_bench.engine.simulate import simulate

X0 = np.array([[14.0, 10.0, 150.0], [30.0, 10.0, 40.0], [22.0, 10.0, 60.0], [26.0, 11.0, 90.0], [18.5, 9.0, 200.0]])


def single(scenario, params, method="pt_zcbf"):
    """The single run of a member (fresh controller, engine="auto") and its case."""
    case = registry().scenario(scenario).cases(params)[0]
    ctrl = make_controller(case, method, "gi")
    tr = simulate(case.system, ctrl, case.x0, dt=case.dt, horizon=case.horizon, disturbance=case.disturbance)
    assert tr.meta["engine"].startswith("compiled (")
    return tr, case


def assert_row_is_summary(row, tr, spec):
    for key, value in summarize(tr, spec).items():
        if key == "solve_time_median_s":
            continue
        if key.startswith("n_fallback_"):
            assert key not in row.index
            continue
        got = row[key]
        if isinstance(value, float) and math.isnan(value):
            assert math.isnan(got), key
        else:
            assert got == value, (key, got, value)


def test_members_equal_single_runs_bit_for_bit():
    setup = prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", {"horizon": 6.0}, x0_sweep=X0)
    res = setup.run(keep=[1, 4])
    assert res.meta["engine"] == "compiled-loop" and res.meta["path"].startswith(
        "compiled-loop (compiled (QP: generated kernel"
    )
    assert sorted(res.kept) == [1, 4]
    counts: dict[str, int] = {}
    for i, x0 in enumerate(X0):
        tr, case = single("acc_seed_4_2", {"horizon": 6.0, "v_f0": x0[0], "v_l0": x0[1], "D0": x0[2]})
        assert_row_is_summary(res.metrics.loc[i], tr, case.spec)
        for s in tr.records["status"]:
            counts[str(s)] = counts.get(str(s), 0) + 1
        if i in res.kept:
            kept = res.kept[i]
            assert np.array_equal(kept.t, tr.t) and np.array_equal(kept.x, tr.x) and np.array_equal(kept.u, tr.u)
            for key in ("delta1", "delta2", "h_g", "h_s", "status", "claimed", "iterations"):
                assert np.array_equal(kept.records[key], tr.records[key]), key
            assert_row_is_summary(res.metrics.loc[i], kept, case.spec)
    assert res.meta["status_counts"] == counts
    # the numpy batch: the same metrics; 1 and 2 threads: the same
    numpy_res = setup.run(engine="numpy")
    assert numpy_res.meta["engine"] == "numpy" and numpy_res.meta["compiled_loop"] == "engine='numpy'"
    assert numpy_res.metrics.equals(res.metrics)
    assert setup.run(threads=1).metrics.equals(res.metrics)
    assert setup.run(threads=2, keep=[1, 4]).metrics.equals(res.metrics)


def test_run_scenario_batch_says_what_ran():
    frame = run_scenario_batch("acc_seed_4_2", "pt_zcbf", {"horizon": 0.5}, threads=2)
    assert frame.attrs["engine"] == "compiled-loop" and frame.attrs["threads"] >= 1
    numpy_frame = run_scenario_batch("acc_seed_4_2", "pt_zcbf", {"horizon": 0.5}, engine="numpy")
    assert numpy_frame.attrs["engine"] == "numpy"
    assert frame.equals(numpy_frame)
    assert len(frame) == 17 and (frame["steps"] == 50).all()


def test_members_with_their_own_disturbance():
    c = [0.0, 10.0, 40.0]  # C_delta = 0: no disturbance (its own loop); the others: one group
    setup = prepare_scenario_batch("acc_seed_4_3", "pt_zcbf", {"horizon": 2.0}, param_sweep={"C_delta": c})
    res = setup.run(keep=[2])
    assert res.meta["engine"] == "compiled-loop" and "generated d(t, x) kernel" in res.meta["path"]
    for i, cd in enumerate(c):
        tr, case = single("acc_seed_4_3", {"horizon": 2.0, "C_delta": cd})
        assert_row_is_summary(res.metrics.loc[i], tr, case.spec)
    assert np.array_equal(res.kept[2].x, tr.x)
    # the batched callable alone carries no kernel: the numpy batch, saying why
    alone = simulate_batch(
        setup.system, setup.method, setup.X0, dt=setup.dt, horizon=2.0, disturbance=setup.disturbance
    )
    assert alone.meta["engine"] == "numpy" and "no compiled kernel" in alone.meta["compiled_loop"]
    assert alone.metrics.drop(columns="C_delta", errors="ignore").equals(res.metrics.drop(columns="C_delta"))


class _Untraceable(Contradiction):
    """The toy method with a build that converts the state to a float: it cannot be traced."""

    name = "untraceable"

    def _build(self, x, t):
        q, A, b = super()._build(x, t)
        return q + 0.0 * float(np.sum(x)), A, b


def test_where_the_loop_does_not_apply_the_numpy_batch_says_why():
    sys_, traceable = toy()
    meth = _Untraceable(sys_, traceable.spec)  # nothing to compile
    X0_toy = np.array([[-10.0], [0.5]])
    res = simulate_batch(sys_, meth, X0_toy, dt=0.1, horizon=1.0)
    assert res.meta["engine"] == "numpy" and res.meta["compiled_loop"]
    with pytest.raises(InvalidArgument, match="the compiled loop does not apply") as info:
        simulate_batch(sys_, meth, X0_toy, dt=0.1, horizon=1.0, engine="compiled")
    assert info.value.name == "engine"
    with pytest.raises(InvalidArgument) as info:
        simulate_batch(sys_, meth, X0_toy, dt=0.1, horizon=1.0, engine="gpu")
    assert info.value.name == "engine"


def test_the_compiled_check_decides_as_the_numpy_reference():
    """``passes`` (the one compiled check of the loop, the batch solver and ``qp.residuals``) against the
    numpy reference ``_residuals_numpy``, on answers near every threshold."""
    from ptzcbf_bench.model._kernels import passes
    from ptzcbf_bench.model.qp import QP, Tolerance, _residuals_numpy

    rng = np.random.default_rng(3)
    nz, nc = 3, 4
    seen = set()
    for trial in range(400):
        L = rng.standard_normal((nz, nz))
        H = L @ L.T + 0.1 * np.eye(nz)
        q, A = rng.standard_normal(nz), rng.standard_normal((nc, nz))
        z, y = rng.standard_normal(nz), np.abs(rng.standard_normal(nc)) * (rng.random(nc) < 0.5)
        b = A @ z + rng.choice([0.0, 1e-10, 1e-3, -1e-9], nc) * rng.random(nc)
        if trial % 3 == 0:  # dual feasible: q from stationarity, then nudged
            q = -(H @ z + A.T @ y) + rng.choice([0.0, 1e-12, 1e-6]) * rng.standard_normal(nz)
        if trial % 7 == 0:
            b[rng.integers(nc)] = np.inf
        if trial % 11 == 0:
            y[rng.integers(nc)] = np.nan
        if trial % 13 == 0:
            z[rng.integers(nz)] = np.nan
        tol = Tolerance(1e-9, 1e-9, 1e-9)
        want = _residuals_numpy(QP(H, q, A, b, "abc", "rstu", validate=False), z, y, tol).passed
        got = passes(H, q, A, b, z, y, True, tol.primal, tol.dual, tol.gap, np.empty(8), np.empty(nz))
        assert got == want, trial
        seen.add(bool(want))
    assert seen == {True, False}


def test_failures_hold_and_raise_as_the_numpy_batch():
    from ptzcbf_bench.model.errors import SolverFailure
    from ptzcbf_bench.model.qp import Tolerance

    tol = Tolerance(1e-5, -1.0, 1e-5)  # every check fails: each step holds (from the input closest to 0)
    setup = prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", {"horizon": 1.0}, x0_sweep=X0[:3])
    got, want = setup.run(tol=tol, keep=[1]), setup.run(tol=tol, keep=[1], engine="numpy")
    assert got.meta["engine"] == "compiled-loop" and got.meta["status_counts"] == {"inaccurate": 303}
    assert got.metrics.equals(want.metrics) and (got.metrics["n_failures"] == 101).all()
    assert np.array_equal(got.kept[1].u, want.kept[1].u) and np.array_equal(got.kept[1].x, want.kept[1].x)
    messages = []
    for engine in ("auto", "numpy"):
        with pytest.raises(SolverFailure) as info:
            setup.run(tol=tol, on_failure="raise", engine=engine)
        messages.append(str(info.value))
    assert messages[0] == messages[1] and "member 0 at step 0" in messages[0]
