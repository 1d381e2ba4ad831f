"""The classic ACC of Ames et al., with the CBF-CLF-Helper demo's parameters (for ``clf_cbf``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ptzcbf_bench.model.scenario import InitialSet, ParamValue, Scenario
from ptzcbf_bench.model.scenario import number_param as _num
from ptzcbf_bench.systems.acc_ames import AmesACC, acc_ames_spec

__all__ = ["acc_ames"]

_DEFAULTS: dict[str, ParamValue] = {
    # initial state (p, v, z)
    "p_init": 0.0,
    "v_init": 20.0,
    "z_init": 100.0,
    # vehicle and leader
    "m": 1650.0,
    "g": 9.81,
    "f0": 0.1,
    "f1": 5.0,
    "f2": 0.25,
    "v_lead": 14.0,
    # spec
    "v_d": 24.0,
    "T_h": 1.8,
    "c_a": 0.3,
    "c_d": 0.3,
    "T": 5.0,
    # clf_cbf as the demo configures it (rates 1/s, slack weight)
    "clf_rate": 5.0,
    "cbf_rate": 5.0,
    "slack_weight": 2e-2,
    # pt_zcbf (the seed's Sec. 4.1 values)
    "gamma1": 1000.0,
    "gamma2": 1000.0,
    "w1": 100.0,
    "w2": 400.0,
    "s_bar": -10.0,
    # simulation (the demo's)
    "dt": 0.02,
    "horizon": 20.0,
}


def _factory(p: dict[str, ParamValue]) -> dict[str, Any]:
    system = AmesACC(**{k: _num(p, k) for k in ("m", "g", "f0", "f1", "f2")}, v0=_num(p, "v_lead"))
    spec = acc_ames_spec(system, **{k: _num(p, k) for k in ("v_d", "T_h", "c_a", "c_d", "T")})
    m = system.params["m"]
    rate_v, rate_h, slack = _num(p, "clf_rate"), _num(p, "cbf_rate"), _num(p, "slack_weight")
    return {
        "system": system,
        "spec": spec,
        "x0": np.array([_num(p, "p_init"), _num(p, "v_init"), _num(p, "z_init")]),
        "method_params": {
            # the demo: H_u = 2/m^2 around u_ref = F_r(v); pt_zcbf has no u_ref (its q = 0)
            "*": {"w_u": 2.0 / m**2, "u_ref": "resistance_input"},
            "clf_cbf": {"c": rate_v, "gamma": rate_h, "p": slack, "alpha": "linear"},
            "ft_cbf": {"c": rate_v, "gamma": rate_h, "p": slack, "rho": 0.5},
            # p1 = 1: with the demo's slack weight (2e-2) delta1 relaxes the FxT row away entirely
            "fxt_clf_cbf": {"T_ud": _num(p, "T"), "mu": 5.0, "p1": 1.0, "p2": 1.0, "q1": 1.0},
            "pt_zcbf": {**{k: _num(p, k) for k in ("gamma1", "gamma2", "w1", "w2")}, "s_bar": p["s_bar"]},
        },
    }


acc_ames = Scenario(
    name="acc_ames",
    description="Classic ACC of Ames et al. (CBF-CLF-Helper demo): x0 = (0, 20, 100), leader 14 m/s, v_d = 24, 20 s.",
    system="acc_ames",
    defaults=_DEFAULTS,
    factory=_factory,
    reference="Ames et al., CDC 2014 Table 1 / TAC 2017; CBF-CLF-Helper demos/run_cbf_clf_simulation_acc.m",
    # around the demo's x0 = (0, 20, 100): speeds between the leader's and the desired (16..24 m/s),
    # gaps 80..120 m, within the braking-aware safe set; the position p does not enter f, g or h
    initial_set=InitialSet(box={"v": (16.0, 24.0), "z": (80.0, 120.0)}),
    validity={"z": (0.0, math.inf)},  # gap to the leader (m): below 0, a collision
)
