"""Inverted pendulum stabilised upright from a fast start, with an angle limit ``|theta| <= theta_max``."""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import InitialSet, ParamValue, Scenario
from ptzcbf_bench.model.scenario import number_param as _num
from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec
from ptzcbf_bench.systems.pendulum import InvertedPendulum

__all__ = ["pendulum_angle_limit", "pendulum_spec"]


def pendulum_spec(
    system: InvertedPendulum,
    *,
    theta_max: float = 0.45,
    stopping_decel: float | None = 8.0,
    Kp: float = 6.0,
    Kd: float = 5.0,
    u_max: float = 7.0,
    T: float = 3.0,
) -> Spec:
    """CLF ``V = x' P x`` and an angle-limit barrier.

    ``P`` solves ``A' P + P A = -I`` for ``A = [[0, 1], [-Kp, -Kd]]`` (the CBF-CLF-Helper demo's gains).
    The barrier, by ``stopping_decel``:

    - a number ``a_b`` (rad/s^2): ``h_s = theta_stop^2 - theta_max^2``, ``theta_stop = theta + omega |omega|
      / (2 a_b)`` (relative degree 1 where ``omega != 0``), invariant only if
      ``a_b <= (u_max - m g l sin(theta_max)/2) / I`` (14.6 rad/s^2 at the defaults);
    - ``None``: ``h_s = theta - theta_max``, relative degree 2 everywhere, for ``ecbf`` (the even
      ``theta^2 - theta_max^2`` is no ECBF: at ``theta = 0`` its row is infeasible).
    """
    positive_float("theta_max", theta_max)
    positive_float("u_max", u_max)
    import scipy.linalg  # here, not at the top: loading the scenario registry should not import scipy

    A = np.array([[0.0, 1.0], [-Kp, -Kd]])
    P = scipy.linalg.solve_continuous_lyapunov(A.T, -np.eye(2))

    def V(x: FloatArray) -> FloatArray:
        return np.einsum("...i,ij,...j->...", x, P, x)

    def V_grad(x: FloatArray) -> FloatArray:
        return 2.0 * np.einsum("ij,...j->...i", P, x)

    tm2 = theta_max * theta_max
    if stopping_decel is None:

        def hs(x: FloatArray) -> FloatArray:
            return x[..., 0] - theta_max

        def hs_grad(x: FloatArray) -> FloatArray:
            out = np.zeros(np.shape(x))
            out[..., 0] = 1.0
            return out

        def hs_hess(x: FloatArray) -> FloatArray:
            return np.zeros((*np.shape(x), 2))

        safe = SetFunction("h_s", hs, hs_grad, hs_hess)
    else:
        ab = float(stopping_decel)
        if ab <= 0:
            raise InvalidArgument("stopping_decel", stopping_decel, "must be > 0 (rad/s^2) or None")

        def stop(x: FloatArray) -> FloatArray:
            w = x[..., 1]
            return x[..., 0] + w * np.abs(w) / (2.0 * ab)

        def hs(x: FloatArray) -> FloatArray:
            return stop(x) ** 2 - tm2

        def hs_grad(x: FloatArray) -> FloatArray:
            s = stop(x)
            out = np.empty(np.shape(x))
            out[..., 0] = 2.0 * s
            out[..., 1] = 2.0 * s * np.abs(x[..., 1]) / ab
            return out

        safe = SetFunction("h_s", hs, hs_grad)
    return Spec(
        goal=SetFunction("h_g", V, V_grad),
        safe=safe,
        inputs=InputSet.box(-u_max, u_max, system.input_names),
        T=T,
        extras={"theta_max": theta_max, "u_max": u_max},
    )


def _factory(p: dict[str, ParamValue]) -> dict[str, Any]:
    system = InvertedPendulum(**{k: _num(p, k) for k in ("m", "l", "g", "b")})
    ab = p["stopping_decel"]
    spec = pendulum_spec(
        system,
        theta_max=_num(p, "theta_max"),
        stopping_decel=None if ab is None else float(ab),
        u_max=_num(p, "u_max"),
        T=_num(p, "T"),
    )
    rate_v, rate_h, slack = _num(p, "clf_rate"), _num(p, "cbf_rate"), _num(p, "slack_weight")
    return {
        "system": system,
        "spec": spec,
        "x0": np.array([_num(p, "theta0"), _num(p, "omega0")]),
        "method_params": {
            "*": {"w_u": 1.0},
            "clf_cbf": {"c": rate_v, "gamma": rate_h, "p": slack},
            "ft_cbf": {"c": rate_v, "gamma": rate_h, "p": slack, "rho": 0.5},
            "fxt_clf_cbf": {"p1": slack, "p2": 1.0, "q1": 0.0},
            "pt_zcbf": {"gamma1": 1.0, "gamma2": 1.0, "w1": slack, "w2": 10.0},
            "ecbf": {"c": rate_v, "p": slack, "poles": [_num(p, "pole1"), _num(p, "pole2")]},
        },
    }


pendulum_angle_limit = Scenario(
    name="pendulum_angle_limit",
    description="Inverted pendulum: upright from theta = 0, omega = 2.5 rad/s without passing |theta| = 0.45 rad.",
    system="pendulum",
    defaults={
        "theta0": 0.0,
        "omega0": 2.5,
        "theta_max": 0.45,
        "stopping_decel": 8.0,
        "u_max": 7.0,
        "m": 1.0,
        "l": 1.0,
        "g": 9.81,
        "b": 0.01,
        "T": 3.0,
        "clf_rate": 3.0,
        "cbf_rate": 5.0,
        "slack_weight": 1e4,
        "pole1": 6.0,
        "pole2": 6.0,
        "dt": 0.01,
        "horizon": 5.0,
    },
    factory=_factory,
    reference="CBF-CLF-Helper demos/run_clf_simulation_inverted_pendulum.m (model, gains, u_max); barrier ours",
    # theta in [-0.2, 0.2] rad, omega in [-2.5, 2.5] rad/s, within the stopping-angle safe set
    initial_set=InitialSet(box={"theta": (-0.2, 0.2), "omega": (-2.5, 2.5)}),
)
