"""The seed's Fig. 1 task: enter ``G_1`` by ``T_1``, then ``G_2`` by ``T_2``, ... avoiding obstacles.

The paper only sketches the task; the geometry is ours: three overlapping goal discs and two circular
obstacles, for a single integrator and a unicycle (functions of its look-ahead point).

- Goals ``h_g^k(q) = |q - c_k|^2 - r_k^2`` (m^2), with deadlines ``T_k`` per segment.
- Safe set: ``h_j(q) = (r_j + margin) - |q - o_j|`` (m) combined by the log-sum-exp
  ``h_s = (1/kappa) log sum_j exp(kappa h_j) >= max_j h_j``, so ``{h_s <= 0}`` lies inside the true safe
  set (by at most ``log 2 / kappa``); the unicycle's ``margin`` is its look-ahead distance.
- Run with the method ``segmented``, which resets the prescribed time per segment (a plain method sees
  the last goal and the total time).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ptzcbf_bench.methods.segmented import Segment, SegmentedSpec
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import InitialSet, ParamValue, Scenario
from ptzcbf_bench.model.scenario import number_param as _num
from ptzcbf_bench.model.spec import InputSet, SetFunction
from ptzcbf_bench.model.system import ControlAffineSystem
from ptzcbf_bench.systems.single_integrator import SingleIntegrator
from ptzcbf_bench.systems.unicycle import Unicycle

__all__ = ["GOALS", "OBSTACLES", "fig1_single_integrator", "fig1_spec", "fig1_unicycle"]

#: Goal discs ``(cx, cy, r)``, m, in the order they must be entered.
GOALS: tuple[tuple[float, float, float], ...] = ((2.5, 0.5, 0.8), (3.4, 1.7, 0.8), (2.4, 2.9, 0.8))
#: Obstacles ``(ox, oy, r)``, m.
OBSTACLES: tuple[tuple[float, float, float], ...] = ((1.3, 0.3, 0.45), (2.75, 2.05, 0.3))

PointMap = Callable[[FloatArray], tuple[FloatArray, FloatArray]]


def _point_map(system: ControlAffineSystem) -> tuple[PointMap, float]:
    """``x -> (q (..., 2), dq/dx (..., 2, n))`` and the obstacle margin for ``system``."""
    if isinstance(system, Unicycle):

        def look(x: FloatArray) -> tuple[FloatArray, FloatArray]:
            return system.lookahead_point(x), system.lookahead_jacobian(x)

        return look, system.params["lookahead"]

    def ident(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        x = np.asarray(x)
        return x[..., :2], np.broadcast_to(np.eye(2, system.n), (*x.shape[:-1], 2, system.n))

    return ident, 0.0


def disc_goal(point: PointMap, c: tuple[float, float], r: float, name: str) -> SetFunction:
    """``|q - c|^2 - r^2`` (<= 0 inside the disc) as a function of the state."""
    center = np.asarray(c, dtype=np.float64)

    def value(x: FloatArray) -> FloatArray:
        q, _ = point(x)
        d = q - center
        return np.einsum("...i,...i->...", d, d) - r * r

    def grad(x: FloatArray) -> FloatArray:
        q, J = point(x)
        return np.einsum("...i,...ij->...j", 2.0 * (q - center), J)

    return SetFunction(name, value, grad)


def obstacles_safe(
    point: PointMap, obstacles: tuple[tuple[float, float, float], ...], margin: float, kappa: float
) -> SetFunction:
    """Log-sum-exp of ``(r_j + margin) - |q - o_j|`` (<= 0 clear of every obstacle)."""
    centers = np.array([o[:2] for o in obstacles], dtype=np.float64)  # (J, 2)
    radii = np.array([o[2] for o in obstacles], dtype=np.float64) + margin

    def parts(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        q, J = point(x)
        d = q[..., None, :] - centers  # (..., J, 2)
        dist = np.sqrt(np.einsum("...ji,...ji->...j", d, d))
        hj = radii - dist
        dhj = -d / np.maximum(dist, 1e-12)[..., None]  # d h_j / dq
        return hj, dhj, J

    def value(x: FloatArray) -> FloatArray:
        hj, _, _ = parts(x)
        top = np.max(hj, axis=-1)
        return top + np.log(np.sum(np.exp(kappa * (hj - top[..., None])), axis=-1)) / kappa

    def grad(x: FloatArray) -> FloatArray:
        hj, dhj, J = parts(x)
        w = np.exp(kappa * (hj - np.max(hj, axis=-1, keepdims=True)))
        w = w / np.sum(w, axis=-1, keepdims=True)
        dq = np.einsum("...j,...ji->...i", w, dhj)
        return np.einsum("...i,...ij->...j", dq, J)

    return SetFunction("h_s", value, grad)


def fig1_spec(
    system: ControlAffineSystem,
    durations: tuple[float, ...],
    inputs: InputSet,
    *,
    kappa: float = 20.0,
    goals: tuple[tuple[float, float, float], ...] = GOALS,
    obstacles: tuple[tuple[float, float, float], ...] = OBSTACLES,
) -> SegmentedSpec:
    """The waypoint spec: one segment per goal disc with its duration ``T_k`` (s)."""
    if len(durations) != len(goals):
        raise InvalidArgument("durations", durations, f"expected one duration per goal ({len(goals)})")
    point, margin = _point_map(system)
    segs = tuple(
        Segment(disc_goal(point, (cx, cy), r, "h_g"), float(T), f"G{k + 1}")
        for k, ((cx, cy, r), T) in enumerate(zip(goals, durations, strict=True))
    )
    safe = obstacles_safe(point, obstacles, margin, kappa)
    return SegmentedSpec.from_segments(segs, safe, inputs, {"kappa": kappa, "margin": margin})


_COMMON: dict[str, ParamValue] = {
    "T1": 4.0,
    "T2": 4.0,
    "T3": 4.0,
    "kappa": 20.0,
    # pt_zcbf (per segment)
    "gamma1": 1.0,
    "gamma2": 1.0,
    "w1": 10.0,
    "w2": 10.0,
    # clf_cbf / ft_cbf
    "clf_rate": 1.0,
    "cbf_rate": 2.0,
    "slack_weight": 1.0,
    "dt": 0.01,
    "horizon": 14.0,
}


def _method_params(p: dict[str, ParamValue], w_u: Any) -> dict[str, dict[str, Any]]:
    pt_zcbf = {k: _num(p, k) for k in ("gamma1", "gamma2", "w1", "w2")}
    clf_cbf = {"c": _num(p, "clf_rate"), "gamma": _num(p, "cbf_rate"), "p": _num(p, "slack_weight")}
    table: dict[str, dict[str, Any]] = {
        "*": {"w_u": w_u},
        "pt_zcbf": pt_zcbf,
        "clf_cbf": clf_cbf,
        "ft_cbf": {**clf_cbf, "rho": 0.5},
        "fxt_clf_cbf": {"p1": _num(p, "slack_weight"), "p2": _num(p, "w2"), "q1": 1.0},
    }
    return {**table, "segmented": {"method_params": {k: dict(v) for k, v in table.items()}}}


def _durations(p: dict[str, ParamValue]) -> tuple[float, ...]:
    return (_num(p, "T1"), _num(p, "T2"), _num(p, "T3"))


def _factory_si(p: dict[str, ParamValue]) -> dict[str, Any]:
    system = SingleIntegrator()
    u_max = _num(p, "u_max")
    spec = fig1_spec(
        system,
        _durations(p),
        InputSet.box([-u_max] * 2, [u_max] * 2, system.input_names),
        kappa=_num(p, "kappa"),
    )
    return {
        "system": system,
        "spec": spec,
        "x0": np.array([_num(p, "start_x"), _num(p, "start_y")]),
        "method_params": _method_params(p, 1.0),
    }


def _factory_uni(p: dict[str, ParamValue]) -> dict[str, Any]:
    system = Unicycle(lookahead=_num(p, "lookahead"))
    v_max, w_max = _num(p, "v_max"), _num(p, "omega_max")
    spec = fig1_spec(
        system,
        _durations(p),
        InputSet.box([-v_max, -w_max], [v_max, w_max], system.input_names),
        kappa=_num(p, "kappa"),
    )
    ell = system.params["lookahead"]
    return {
        "system": system,
        "spec": spec,
        "x0": np.array([_num(p, "start_x"), _num(p, "start_y"), _num(p, "theta0")]),
        # omega moves the look-ahead point at l*omega: weight it by l^2 to price both alike
        "method_params": _method_params(p, [1.0, ell * ell]),
    }


fig1_single_integrator = Scenario(
    name="fig1_single_integrator",
    description="Seed Fig. 1 task: single integrator enters G1, G2, G3 by T1, T1+T2, T1+T2+T3 around two obstacles.",
    system="single_integrator",
    defaults={**_COMMON, "start_x": 0.0, "start_y": 0.0, "u_max": 1.5},
    factory=_factory_si,
    reference="Wang et al., Electronics 2023, 12, 2053, Fig. 1 (geometry ours)",
    # starts within 0.25 m of the origin (clear of both obstacles)
    initial_set=InitialSet(box={"px": (-0.25, 0.25), "py": (-0.25, 0.25)}),
)

fig1_unicycle = Scenario(
    name="fig1_unicycle",
    description="Seed Fig. 1 task, unicycle (look-ahead point): G1, G2, G3 by their deadlines around two obstacles.",
    system="unicycle",
    defaults={
        **_COMMON,
        "start_x": 0.0,
        "start_y": 0.0,
        "theta0": 0.0,
        "lookahead": 0.2,
        "v_max": 1.5,
        "omega_max": 3.0,
    },
    factory=_factory_uni,
    reference="Wang et al., Electronics 2023, 12, 2053, Fig. 1 (geometry ours)",
    # starts within 0.25 m of the origin, heading within 45 degrees of the x axis
    initial_set=InitialSet(box={"px": (-0.25, 0.25), "py": (-0.25, 0.25), "theta": (-0.785, 0.785)}),
)
