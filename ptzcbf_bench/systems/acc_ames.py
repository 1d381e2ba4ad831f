"""The classic adaptive cruise control of Ames et al. (CDC 2014 / TAC 2017; the CBF-CLF-Helper demo)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["AmesACC", "acc_ames_spec"]


class AmesACC(ControlAffineSystem):
    """Follower behind a leader at constant speed: ``x = (p, v, z)`` (m, m/s, m), ``u`` in newtons.

    ``f(x) = (v, -F_r(v)/m, v0 - v)``, ``g(x) = (0, 1/m, 0)``, ``F_r(v) = f0 + f1 v + f2 v^2``;
    ``z`` is the gap to the leader, ``v0`` the leader's speed.

    Parameters
    ----------
    m : float, default 1650
        Mass, kg.
    g : float, default 9.81
        Gravity, m/s^2.
    f0, f1, f2 : float, default 0.1, 5, 0.25
        Road-load coefficients (N, N s/m, N s^2/m^2).
    v0 : float, default 14
        Leader speed, m/s.
    """

    name: ClassVar[str] = "acc_ames"
    state_names: ClassVar[tuple[str, ...]] = ("p", "v", "z")
    input_names: ClassVar[tuple[str, ...]] = ("u",)
    default_params: ClassVar[dict[str, float]] = {
        "m": 1650.0,
        "g": 9.81,
        "f0": 0.1,
        "f1": 5.0,
        "f2": 0.25,
        "v0": 14.0,
    }

    def _check_params(self) -> None:
        positive_float("m", self.params["m"])
        positive_float("g", self.params["g"])

    def resistance(self, v: FloatArray) -> FloatArray:
        """``F_r(v)``, newtons."""
        p = self.params
        return p["f0"] + p["f1"] * v + p["f2"] * v * v

    def resistance_input(self, x: FloatArray) -> FloatArray:
        """The input cancelling the road load, ``F_r(v)`` (..., 1): the demo's ``u_ref``."""
        return self.resistance(np.asarray(x)[..., 1])[..., None]

    # -- the viability ground truth's optional hooks (ptzcbf_bench.viability) --------------------
    def viability_box(self) -> tuple[FloatArray, FloatArray]:
        """The grid's box: ``p`` in [0, 4000] m (no state depends on it), ``v`` in [0, 40] m/s, ``z`` in [0, 250] m."""
        return np.array([0.0, 0.0, 0.0]), np.array([4000.0, 40.0, 250.0])

    def viability_grid(self) -> tuple[int, int, int]:
        """Default grid nodes ``(p, v, z)``: 5 along ``p`` (nothing depends on it), 1 m/s, 2.5 m."""
        return (5, 41, 101)

    def f(self, x: FloatArray) -> FloatArray:
        x = np.asarray(x, dtype=np.float64)
        out = np.empty(x.shape)
        v = x[..., 1]
        out[..., 0] = v
        out[..., 1] = -self.resistance(v) / self.params["m"]
        out[..., 2] = self.params["v0"] - v
        return out

    def g(self, x: FloatArray) -> FloatArray:
        out = np.zeros((*np.shape(x), 1))
        out[..., 1, 0] = 1.0 / self.params["m"]
        return out

    def sample_states(self, count: int = 16) -> FloatArray:
        return np.random.default_rng(0).uniform([0.0, 0.0, 5.0], [500.0, 35.0, 200.0], size=(count, 3))


def acc_ames_spec(
    system: AmesACC,
    *,
    v_d: float = 24.0,
    T_h: float = 1.8,
    c_a: float = 0.3,
    c_d: float = 0.3,
    T: float = 5.0,
) -> Spec:
    """CLF ``h_g = (v - v_d)^2`` and the braking-aware barrier, in the ``h <= 0``-safe convention.

    The demo's barrier ``B = z - T_h v - (v - v0)^2 / (2 c_d g) >= 0`` becomes
    ``h_s = -B = T_h v + (v - v0)^2 / (2 c_d g) - z``. Inputs ``u in [-c_d m g, c_a m g]``.
    ``T`` (s) is only read by prescribed/fixed-time methods; the demo has none.
    """
    for key, val in (("T_h", T_h), ("c_a", c_a), ("c_d", c_d)):
        positive_float(key, val)
    m, grav, v0 = system.params["m"], system.params["g"], system.params["v0"]

    def hg(x: FloatArray) -> FloatArray:
        e = x[..., 1] - v_d
        return e * e

    def hg_grad(x: FloatArray) -> FloatArray:
        out = np.zeros(np.shape(x))
        out[..., 1] = 2.0 * (x[..., 1] - v_d)
        return out

    k = 1.0 / (2.0 * c_d * grav)

    def hs(x: FloatArray) -> FloatArray:
        v = x[..., 1]
        return T_h * v + k * (v - v0) ** 2 - x[..., 2]

    def hs_grad(x: FloatArray) -> FloatArray:
        out = np.zeros(np.shape(x))
        out[..., 1] = T_h + 2.0 * k * (x[..., 1] - v0)
        out[..., 2] = -1.0
        return out

    return Spec(
        goal=SetFunction("h_g", hg, hg_grad),
        safe=SetFunction("h_s", hs, hs_grad),
        inputs=InputSet.box(-c_d * m * grav, c_a * m * grav, system.input_names),
        T=T,
        extras={"v_d": v_d, "T_h": T_h, "u_min": -c_d * m * grav, "u_max": c_a * m * grav},
    )
