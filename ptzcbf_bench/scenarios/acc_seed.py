"""The seed paper's two ACC studies (Sec. 4.2, Figs. 2-4; Sec. 4.3, Figs. 5-7)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import InitialSet, ParamValue, Scenario
from ptzcbf_bench.model.scenario import number_param as _num
from ptzcbf_bench.systems.acc import ACC, acc_spec

__all__ = ["acc_seed_4_2", "acc_seed_4_3"]

Disturbance = Callable[[float, FloatArray], FloatArray]

_COMMON: dict[str, ParamValue] = {
    # initial state
    "v_f0": 30.0,
    "v_l0": 10.0,
    "D0": 150.0,
    # spec (48)-(49), T
    "v_d": 22.0,
    "tau_d": 1.82,
    "u_max_g": 0.25,
    "T": 5.0,
    # vehicle
    "M": 1650.0,
    "g": 9.81,
    "f0": 0.1,
    "f1": 5.0,
    "f2": 0.25,
    "a_l": 0.3,
    "a_L": 0.0,
    # leader acceleration profile a_amp sin(2 pi t / a_period), unknown to the controller
    "leader_a_amp": 0.0,
    "leader_a_period": 10.0,
    # disturbance (51)
    "C_delta": 0.0,
    # method (Sec. 4.1)
    "gamma1": 1000.0,
    "gamma2": 1000.0,
    "w1": 100.0,
    "w2": 400.0,
    "s_bar": -10.0,
    "gain_cap": 1e4,
    # simulation (the paper gives neither)
    "dt": 0.01,
    "horizon": 20.0,
}


def _factory(p: dict[str, ParamValue]) -> dict[str, Any]:
    system = ACC(**{k: _num(p, k) for k in ("M", "g", "f0", "f1", "f2", "a_l", "a_L")})
    spec = acc_spec(system, **{k: _num(p, k) for k in ("v_d", "tau_d", "u_max_g", "T")})
    M = system.params["M"]
    c_delta = _num(p, "C_delta")
    if c_delta < 0:
        raise InvalidArgument("C_delta", c_delta, "disturbance constant must be >= 0 (kg/s)")
    amp, period = _num(p, "leader_a_amp"), _num(p, "leader_a_period")
    if abs(amp) + abs(system.params["a_L"]) > system.params["a_l"] * system.params["g"]:
        raise InvalidArgument("leader_a_amp", amp, "leader acceleration would leave [-a_l g, a_l g]")
    if period <= 0:
        raise InvalidArgument("leader_a_period", period, "must be > 0 (s)")
    v_d = _num(p, "v_d")
    disturbance = None
    if c_delta != 0.0 or amp != 0.0:
        disturbance = _disturbance(c_delta, M, v_d, amp, 2.0 * np.pi / period)

    x0 = np.array([_num(p, "v_f0"), _num(p, "v_l0"), _num(p, "D0")])
    if not np.all(np.isfinite(x0)):
        raise InvalidArgument("x0", x0.tolist(), "initial state must be finite")
    return {
        "system": system,
        "spec": spec,
        "x0": x0,
        "disturbance": disturbance,
        "method_params": {
            "*": {"w_u": 2.0 / M**2},
            "pt_zcbf": {
                **{k: _num(p, k) for k in ("gamma1", "gamma2", "w1", "w2")},
                "s_bar": p["s_bar"],
                "gain_cap": _num(p, "gain_cap"),
            },
            # The compared methods (the paper has none): p = pt_zcbf's w1; of the CBF gains tried (0.1 .. 2), ones
            # keeping the hard CBF row feasible from every v_f(0) of Sec. 4.2 under |u| <= 0.25 M g (clf_cbf: 0.1
            # is infeasible at t = 0 for v_f(0) >= 26, 1.0 near the leader; ft_cbf: 0.5 and 1.0 at t = 0).
            "clf_cbf": {"c": 5.0, "alpha": "linear", "gamma": 0.5, "p": 100.0},
            "ft_cbf": {"c": 5.0, "gamma": 2.0, "rho": 0.5, "p": 100.0},
            # T_ud = T. No (p1, p2) tried gives both convergence and safety on the whole sweep (delta1 V vanishes
            # at V = 0); this safe one does not converge from v_f(0) < 22. With p2 = 1e4 h_s reaches 4.4 m
            # (v_f(0) = 25); with p1 = 100, p2 = 400 (pt_zcbf's w1, w2) the follower runs into the leader.
            "fxt_clf_cbf": {"T_ud": _num(p, "T"), "mu": 5.0, "p1": 1.0, "p2": 3e4, "q1": 1.0},
        },
    }


def _disturbance(c_delta: float, M: float, v_d: float, amp: float, w: float) -> Disturbance:
    """``d(t, x) = (C_delta/M |v_f - v_d|, amp sin(w t), 0)``: eq. (51) and the leader's profile.

    Unknown to the controller. ``math.sin`` (the C library's, as the generated kernel calls it: the
    engines trace the batch branch into one, ``engine/codegen_disturbance.py``); one state in plain
    floats, a batch ``(..., 3)`` in numpy, with the same arithmetic.
    """

    def disturbance(t: float, x: FloatArray) -> FloatArray:
        if x.ndim == 1:
            return np.array([c_delta / M * abs(float(x[0]) - v_d), amp * math.sin(w * t), 0.0])
        d = np.zeros(np.shape(x))
        d[..., 0] = c_delta / M * np.abs(x[..., 0] - v_d)  # eq. (51)
        d[..., 1] = amp * math.sin(w * t)
        return d

    return disturbance


_VALID = {"D": (0.0, math.inf)}
"""The model holds while the follower is behind the leader (gap D >= 0 m): beyond it, a collision."""

acc_seed_4_2 = Scenario(
    name="acc_seed_4_2",
    description="Seed Sec. 4.2 (Figs. 2-4): no disturbance, s_bar = -10, v_f(0) swept over 14..30 m/s.",
    system="acc",
    defaults={**_COMMON, "s_bar": -10.0},
    factory=_factory,
    sweep="v_f0",
    sweep_values=tuple(float(v) for v in range(14, 31)),
    reference="Wang et al., Electronics 2023, 12, 2053, Sec. 4.2",
    # the paper's set: v_f(0) in [14, 30] m/s, v_l(0) = 10 m/s, D(0) = 150 m (all in S_s)
    initial_set=InitialSet(box={"v_f": (14.0, 30.0)}),
    validity=_VALID,
)

acc_seed_4_3 = Scenario(
    name="acc_seed_4_3",
    description="Seed Sec. 4.3 (Figs. 5-7): disturbance (51), v_f(0) = 30, s_bar = -20, C_delta swept over 0..40 kg/s.",
    system="acc",
    defaults={**_COMMON, "s_bar": -20.0, "v_f0": 30.0},
    factory=_factory,
    sweep="C_delta",
    sweep_values=tuple(float(v) for v in range(0, 41, 5)),
    reference="Wang et al., Electronics 2023, 12, 2053, Sec. 4.3",
    # the paper's set: x0 = (30, 10, 150), C_delta in [0, 40] kg/s
    initial_set=InitialSet(params={"C_delta": (0.0, 40.0)}),
    validity=_VALID,
)
