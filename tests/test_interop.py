"""python-control interop: exported systems agree with the built-in simulator.

What is compared, and why it is an honest comparison:

- open loop, constant input: python-control's ``solve_ivp`` (tight tolerances) and our
  RK4 integrate the same ODE, so they agree to integration error (~1e-8);
- closed loop held at samples (``dt`` given): the exported discrete-time system *is* the
  simulator's ZOH + RK4 step, so the states agree exactly;
- closed loop evaluated continuously (``dt=None``): the ZOH simulator differs from it by
  the sampling error, which must shrink in proportion to ``dt`` (first order).
"""

from __future__ import annotations

import numpy as np
import pytest

control = pytest.importorskip("control")

from ptzcbf_bench import registry  # noqa: E402
from ptzcbf_bench.engine.interop import closed_loop_iosystem, to_iosystem  # noqa: E402
from ptzcbf_bench.engine.run import make_controller, run_case  # noqa: E402
from ptzcbf_bench.engine.simulate import simulate  # noqa: E402

TIGHT = {"rtol": 1e-10, "atol": 1e-10}


def ames_case(**over):
    return registry().scenario("acc_ames").cases({"horizon": 3.0, **over})[0]


def test_open_loop_system_matches_rk4():
    case = ames_case()
    sys_io = to_iosystem(case.system)
    assert sys_io.ninputs == 1 and sys_io.noutputs == 3
    assert sys_io.output_labels == ["p", "v", "z"] and sys_io.input_labels == ["u"]
    T = np.arange(151) * 0.02
    resp = control.input_output_response(sys_io, T, np.full((1, T.size), 800.0), case.x0, solve_ivp_kwargs=TIGHT)
    ours = simulate(case.system, lambda x, k, t: (np.array([800.0]), {}), case.x0, dt=0.02, horizon=3.0)
    np.testing.assert_allclose(resp.states.T, ours.x, atol=1e-6)


def test_sampled_closed_loop_is_the_simulator():
    case = ames_case()
    ctrl = make_controller(case, "clf_cbf", "quadprog")
    ours = run_case(case, "clf_cbf", "quadprog", controller=ctrl)
    sys_d = closed_loop_iosystem(case.system, ctrl, dt=case.dt)
    assert sys_d.dt == case.dt and sys_d.ninputs == 0
    resp = control.input_output_response(sys_d, ours.t, 0, case.x0)
    np.testing.assert_allclose(resp.states.T, ours.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(resp.outputs[3], ours.u[:, 0], rtol=0, atol=1e-9)


def test_continuous_closed_loop_vs_zoh_is_first_order_in_dt():
    case = ames_case()
    ctrl = make_controller(case, "clf_cbf", "quadprog")
    sys_c = closed_loop_iosystem(case.system, ctrl)
    T = np.arange(151) * 0.02
    cont = control.input_output_response(sys_c, T, 0, case.x0, solve_ivp_kwargs={"rtol": 1e-9, "atol": 1e-9})
    errs = []
    for dt in (0.02, 0.004):
        zoh = run_case(ames_case(dt=dt), "clf_cbf", "quadprog")
        every = round(0.02 / dt)
        errs.append(np.abs(zoh.x[::every] - cont.states.T).max(axis=0))
    assert errs[1][1] < 5e-3  # speed within 5 mm/s of the continuous loop at dt = 4 ms
    ratio = errs[0][1] / errs[1][1]
    assert 3.5 < ratio < 6.5  # dt shrank 5x: the gap shrinks ~5x
