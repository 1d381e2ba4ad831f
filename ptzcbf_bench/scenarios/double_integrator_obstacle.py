"""A planar double integrator passing a circular obstacle: a relative-degree-2 barrier (for ``ecbf``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.scenario import InitialSet, ParamValue, Scenario
from ptzcbf_bench.model.scenario import number_param as _num
from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec
from ptzcbf_bench.systems.double_integrator import DoubleIntegrator

__all__ = ["double_integrator_obstacle", "double_integrator_spec"]


def double_integrator_spec(
    *,
    goal: tuple[float, float] = (4.0, 0.0),
    obstacle: tuple[float, float, float] = (0.0, 0.0, 1.0),
    k: float = 1.0,
    a: float = 1.0,
    a_max: float = 2.0,
    T: float = 10.0,
) -> Spec:
    """Goal ``V = a/2 |e|^2 + 1/2 |v + k e|^2`` (``e = p - p_goal``), safe ``h_s = r^2 - |p - o|^2``.

    ``V`` is a CLF of relative degree 1 (``L_g V = (v + k e)'``; where that vanishes,
    ``Vdot = -2k V``), so CLF rows with rate ``c < 2k`` are satisfiable. ``h_s`` has
    relative degree 2 (``L_g h_s = 0``, ``L_g L_f h_s = -2 (p - o)'``); its Hessian
    ``diag(-2, -2, 0, 0)`` is given (``SetFunction.hess``). Inputs ``|a_x|, |a_y| <= a_max``.
    """
    pg = np.asarray(goal, dtype=np.float64)
    oc = np.asarray(obstacle[:2], dtype=np.float64)
    r = float(obstacle[2])
    for key, val in (("obs_r", r), ("k", k), ("a", a), ("a_max", a_max)):
        positive_float(key, val)

    def V(x: FloatArray) -> FloatArray:
        e = x[..., 0:2] - pg
        s = x[..., 2:4] + k * e
        return 0.5 * a * np.einsum("...i,...i->...", e, e) + 0.5 * np.einsum("...i,...i->...", s, s)

    def V_grad(x: FloatArray) -> FloatArray:
        e = x[..., 0:2] - pg
        s = x[..., 2:4] + k * e
        return np.concatenate([a * e + k * s, s], axis=-1)

    def hs(x: FloatArray) -> FloatArray:
        d = x[..., 0:2] - oc
        return r * r - np.einsum("...i,...i->...", d, d)

    def hs_grad(x: FloatArray) -> FloatArray:
        out = np.zeros(np.shape(x))
        out[..., 0:2] = -2.0 * (x[..., 0:2] - oc)
        return out

    hess = np.diag([-2.0, -2.0, 0.0, 0.0])

    def hs_hess(x: FloatArray) -> FloatArray:
        return np.broadcast_to(hess, (*np.shape(x)[:-1], 4, 4)).copy()

    return Spec(
        goal=SetFunction("h_g", V, V_grad),
        safe=SetFunction("h_s", hs, hs_grad, hs_hess),
        inputs=InputSet.box([-a_max] * 2, [a_max] * 2, ("ax", "ay")),
        T=T,
        extras={"a_max": a_max, "r": r},
    )


def _factory(p: dict[str, ParamValue]) -> dict[str, Any]:
    system = DoubleIntegrator()
    spec = double_integrator_spec(
        goal=(_num(p, "goal_x"), _num(p, "goal_y")),
        obstacle=(_num(p, "obs_x"), _num(p, "obs_y"), _num(p, "obs_r")),
        k=_num(p, "k"),
        a=_num(p, "a"),
        a_max=_num(p, "a_max"),
        T=_num(p, "T"),
    )
    x0 = np.array([_num(p, "px0"), _num(p, "py0"), _num(p, "vx0"), _num(p, "vy0")])
    return {
        "system": system,
        "spec": spec,
        "x0": x0,
        "method_params": {
            "*": {"w_u": 1.0},
            "ecbf": {
                "poles": [_num(p, "pole1"), _num(p, "pole2")],
                "c": _num(p, "clf_rate"),
                "p": _num(p, "slack_weight"),
            },
        },
    }


double_integrator_obstacle = Scenario(
    name="double_integrator_obstacle",
    description="Double integrator from (-4, 0.3) to (4, 0) past a unit disc at the origin (relative degree 2; ecbf).",
    system="double_integrator",
    defaults={
        "px0": -4.0,
        "py0": 0.3,
        "vx0": 0.0,
        "vy0": 0.0,
        "goal_x": 4.0,
        "goal_y": 0.0,
        "obs_x": 0.0,
        "obs_y": 0.0,
        "obs_r": 1.0,
        "k": 1.0,
        "a": 1.0,
        "a_max": 2.0,
        "T": 10.0,
        "pole1": 2.0,
        "pole2": 2.0,
        "clf_rate": 1.0,
        "slack_weight": 100.0,
        "dt": 0.01,
        "horizon": 15.0,
    },
    factory=_factory,
    reference="Nguyen & Sreenath, ACC 2016 (exponential CBF); geometry ours",
    # starts at rest around (-4, 0.3): px in [-4.5, -3.5] m, py in [-0.5, 0.5] m (outside the disc)
    initial_set=InitialSet(box={"px": (-4.5, -3.5), "py": (-0.5, 0.5)}),
)
