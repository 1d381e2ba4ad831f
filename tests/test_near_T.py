"""Numerics near the prescribed time T: stepping through t = T with several dt.

On acc_seed_4_2 (T = 5 s) for a few v_f(0), with the exact solvers (quadprog, daqp) and
with osqp, proxsuite and clarabel on profile "matched", every recorded QP and state must
be free of NaN and -inf (``b = +inf`` only where the safety switch turns the stability row
off), an accepted (optimal) step must respect the input bounds to 1e-9 relative, and a step
the backend calls optimal must pass :func:`ptzcbf_bench.model.qp.residuals` recomputed here on a
copy of the QP taken before the solver saw it. The gain cap engages exactly when
``T - t < T / gain_cap``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.model.qp import residuals
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.spec import lie_derivatives

EXACT = (("quadprog", "default"), ("daqp", "default"), ("gi", "default"))

# 1/300 s: 1500 steps to T, an inexact binary fraction; 0.003 s: T is not on the grid at all.
DTS = (0.01, 0.005, 0.002, 1 / 300, 0.02, 0.003)
# The exact solvers (and clarabel, fast) on every dt and three v_f(0). OSQP and ProxQP on
# "matched" spend thousands of iterations on the saturated first second (ProxQP ~60 ms a step
# at its 10^4 iteration limit), which has nothing to do with T: fewer runs for them.
PLAN = [
    *((solver, profile, dt, (14.0, 26.0, 30.0)) for solver, profile in EXACT for dt in DTS),
    *(("clarabel", "matched", dt, (14.0, 26.0, 30.0)) for dt in DTS),
    *(("osqp", "matched", dt, (30.0,)) for dt in (0.01, 1 / 300, 0.02, 0.003)),
    *(("proxsuite", "matched", dt, (26.0,)) for dt in (0.01, 0.02, 0.003)),
]
PAST_T = 5.3  # run a little past T = 5 s


def horizon_for(dt: float) -> float:
    return math.ceil(PAST_T / dt - 1e-9) * dt


def available(name: str) -> bool:
    return bool(registry().solver(name).availability().available)


def run_logged(v_f0: float, dt: float, solver: str, profile: str, **params: float):
    """Run one case, keeping (QP copy before the solve, Solution) for every step."""
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": v_f0, "dt": dt, "horizon": horizon_for(dt), **params})[0]
    ctrl = make_controller(case, "pt_zcbf", solver, solver_profile=profile, record_qps=True)
    log = []
    inner = ctrl.solver.solve

    def solve(qp):
        before = qp.copy()
        sol = inner(qp)
        log.append((before, sol))
        return sol

    ctrl.solver.solve = solve  # type: ignore[method-assign]
    traj = run_case(case, "pt_zcbf", solver, controller=ctrl)
    return case, ctrl, traj, log


def check_gain_cap(method, t: np.ndarray) -> int:
    """``gain(t) == gain_cap`` exactly where ``T - t < T / gain_cap`` (t < T); returns how many engaged."""
    T, cap = method.spec.T, method.params["gain_cap"]
    g = method.gain(t)
    before = t < T
    engaged = before & (T - t < T / cap)
    free = before & ~engaged
    assert np.all(g[engaged] == cap)
    np.testing.assert_array_equal(g[free], T / (T - t[free]))
    assert np.all(g[free] <= cap)
    assert np.all(np.isnan(g[~before]))
    return int(engaged.sum())


@pytest.mark.parametrize(
    ("solver", "profile", "dt", "v_f0s"),
    # the default tier keeps the coarsest grid (dt = 0.02) of every solver; the finer grids are `slow`
    [pytest.param(*p, marks=() if p[2] == 0.02 else pytest.mark.slow) for p in PLAN],
    ids=[f"{s}-{p}-dt={dt:.6g}" for s, p, dt, _ in PLAN],
)
def test_stepping_through_T(solver, profile, dt, v_f0s):
    if not available(solver):
        pytest.skip(f"{solver} is not installed")
    for v_f0 in v_f0s:
        case, ctrl, traj, log = run_logged(v_f0, dt, solver, profile)
        method = ctrl.method
        T = case.spec.T
        assert "terminated" not in traj.meta
        assert traj.t[-1] > T and np.all(np.isfinite(traj.x)) and np.all(np.isfinite(traj.u))
        assert len(log) == len(traj) == len(ctrl.qps)
        rows = method.row_names
        stab = rows.index("stability")
        A_u, b_u = case.spec.inputs.A_u, case.spec.inputs.b_u
        s_bar = method.params["s_bar"]
        n_opt = 0
        for k, ((qp, sol), recorded) in enumerate(zip(log, ctrl.qps, strict=True)):
            where = f"{solver} dt={dt:.6g} v_f0={v_f0:g} k={k} t={traj.t[k]!r}"
            for name in ("H", "q", "A"):
                assert np.all(np.isfinite(getattr(qp, name))), where
            assert not np.any(np.isnan(qp.b)) and not np.any(qp.b == -np.inf), where
            off = np.isinf(qp.b)
            assert not off[np.arange(len(rows)) != stab].any(), where
            h_s = float(case.spec.safe.value(traj.x[k]))
            assert off[stab] == (s_bar is not None and h_s > s_bar), where
            np.testing.assert_array_equal(recorded.b, qp.b, err_msg=where)  # the solver did not alter the QP
            if not off[stab]:
                t = traj.t[k]
                h_g, lf_g, _lg = lie_derivatives(case.system, case.spec.goal, traj.x[k])
                coef = method.params["gamma1"] * method.gain(t) if t < T else method.params["gamma2"]
                np.testing.assert_allclose(qp.b[stab], -lf_g - coef * h_g, rtol=1e-12, atol=1e-9, err_msg=where)
            if sol.status.value != "optimal":
                continue
            n_opt += 1
            assert np.all(np.isfinite(sol.z)), where
            assert residuals(qp, sol.z, sol.y).passed, f"{where}: claimed optimal, fails the check"
            u = sol.z[: case.system.m]
            np.testing.assert_array_equal(traj.u[k], u, err_msg=where)
            assert np.all(A_u @ u <= b_u + 1e-9 * np.abs(b_u)), f"{where}: u={u} outside U"
        if ctrl.solver.exact:
            assert n_opt == len(log), f"{solver} dt={dt:.6g} v_f0={v_f0:g}: {len(log) - n_opt} steps not optimal"
        check_gain_cap(method, traj.t)


@pytest.mark.parametrize("dt", DTS, ids=[f"dt={dt:.6g}" for dt in DTS])
def test_gain_cap_engages_exactly_when_T_minus_t_below_T_over_cap(dt):
    # gain_cap = 100: T/cap = 0.05 s, so the cap engages on the last steps before T on every grid here.
    _case, ctrl, traj, log = run_logged(30.0, dt, "quadprog", "default", gain_cap=100.0)
    method = ctrl.method
    assert method.params["gain_cap"] == 100.0
    engaged = check_gain_cap(method, traj.t)
    expected = int(np.sum((traj.t < 5.0) & (5.0 - traj.t < 0.05)))
    assert engaged == expected >= 1
    # and on a dense set of times around T, the boundary T - T/cap and the last double before T
    T, cap = 5.0, 100.0
    edge = T - T / cap
    t = np.concatenate(
        [
            np.linspace(4.9, 5.1, 2001),
            [np.nextafter(edge, -np.inf), edge, np.nextafter(edge, np.inf), np.nextafter(T, 0.0), T],
        ]
    )
    check_gain_cap(method, t)
    assert method.gain(np.nextafter(T, 0.0)) == cap  # finite, capped, right before T
    assert all(np.isfinite(qp.b[qp.b < np.inf]).all() for qp, _ in log)
