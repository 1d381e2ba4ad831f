"""Adaptive Cruise Control of the seed paper, eq. (46)-(49)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["ACC", "acc_spec"]


class ACC(ControlAffineSystem):
    """Follower/leader cruise control: ``x = (v_f, v_l, D)`` (m/s, m/s, m), ``u`` in newtons.

    ``f(x) = (-F_r(v_f)/M, a_L, v_l - v_f)``, ``g(x) = (1/M, 0, 0)``,
    ``F_r(v) = f0 + f1 v + f2 v^2``.

    Parameters
    ----------
    M : float, default 1650
        Follower mass, kg.
    g : float, default 9.81
        Gravity, m/s^2.
    f0, f1, f2 : float, default 0.1, 5, 0.25
        Rolling/aerodynamic resistance coefficients (N, N s/m, N s^2/m^2).
    a_L : float, default 0
        Constant leader acceleration in the model ``f``, m/s^2; a time profile is
        a disturbance of the simulation (see the scenarios).
    a_l : float, default 0.3
        Bound of the leader's acceleration, ``|a_L| <= a_l g``.
    """

    name: ClassVar[str] = "acc"
    state_names: ClassVar[tuple[str, ...]] = ("v_f", "v_l", "D")
    input_names: ClassVar[tuple[str, ...]] = ("u",)
    default_params: ClassVar[dict[str, float]] = {
        "M": 1650.0,
        "g": 9.81,
        "f0": 0.1,
        "f1": 5.0,
        "f2": 0.25,
        "a_L": 0.0,
        "a_l": 0.3,
    }

    def _check_params(self) -> None:
        p = self.params
        positive_float("M", p["M"])
        positive_float("g", p["g"])
        positive_float("a_l", p["a_l"], allow_zero=True)
        if abs(p["a_L"]) > p["a_l"] * p["g"]:
            raise InvalidArgument(
                "a_L",
                p["a_L"],
                f"leader acceleration must lie in [-a_l g, a_l g] = "
                f"[{-p['a_l'] * p['g']:.4g}, {p['a_l'] * p['g']:.4g}]",
            )
        self._M, self._f0, self._f1, self._f2 = p["M"], p["f0"], p["f1"], p["f2"]
        self._aL = p["a_L"]
        g1 = np.array([[1.0 / self._M], [0.0], [0.0]])
        g1.flags.writeable = False
        self._g1 = g1

    def resistance(self, v: FloatArray) -> FloatArray:
        """``F_r(v)``, newtons."""
        return self._f0 + self._f1 * v + self._f2 * v * v

    def f(self, x: FloatArray) -> FloatArray:
        if x.ndim == 1:  # the single-trajectory hot path: plain floats beat numpy at n = 3
            v = float(x[0])
            return np.array([-(self._f0 + self._f1 * v + self._f2 * v * v) / self._M, self._aL, float(x[1]) - v])
        out = np.empty(np.shape(x))
        vf = x[..., 0]
        out[..., 0] = -(self._f0 + self._f1 * vf + self._f2 * vf * vf) / self._M
        out[..., 1] = self._aL
        out[..., 2] = x[..., 1] - vf
        return out

    def g(self, x: FloatArray) -> FloatArray:
        if x.ndim == 1:
            return self._g1  # constant, read-only
        out = np.zeros((*np.shape(x), 1))
        out[..., 0, 0] = 1.0 / self._M
        return out

    def dynamics(self, x: FloatArray, u: FloatArray) -> FloatArray:
        if x.ndim == 1:
            vf = float(x[0])
            fr = self._f0 + self._f1 * vf + self._f2 * vf * vf
            # the same rounding as f(x) + g(x) u, so the batch path can match bit for bit
            return np.array([-fr / self._M + (1.0 / self._M) * float(u[0]), self._aL, float(x[1]) - vf])
        return super().dynamics(x, u)

    # -- the viability ground truth's optional hooks (ptzcbf_bench.viability) --------------------
    def viability_box(self) -> tuple[FloatArray, FloatArray]:
        """The grid's box: ``v_f`` in [0, 40] m/s, ``v_l`` in [0, 30] m/s, ``D`` in [0, 200] m."""
        return np.array([0.0, 0.0, 0.0]), np.array([40.0, 30.0, 200.0])

    def viability_grid(self) -> tuple[int, int, int]:
        """Default grid nodes ``(v_f, v_l, D)``: spacing 1 m/s, 2 m/s, 2.5 m over :meth:`viability_box`."""
        return (41, 16, 81)

    def viability_disturbance(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The leader's acceleration as a bounded disturbance: ``a_L + d`` in ``[-a_l g, a_l g]``.

        Returns ``(G_d, lower, upper)``: shapes (3, 1), (1,), (1,); m/s^2.
        """
        bound = self.params["a_l"] * self.params["g"]
        return np.array([[0.0], [1.0], [0.0]]), np.array([-bound - self._aL]), np.array([bound - self._aL])

    def viability_envelope(self, x: FloatArray, spec: Spec, dt: float = 0.005) -> FloatArray | None:
        """The full-braking envelope (SPEC "Viability"), in the kernel's units (``>= 0`` viable).

        ``-max_t (tau_d v_f(t) - D(t))`` (m) along ``u = -u_max`` until ``v_f <= v_l`` (optimal: braking lowers
        ``v_f`` and raises ``Ddot``), by RK4; ``None`` unless ``h_s = tau_d v_f - D`` and ``a_L = 0``.

        Parameters
        ----------
        x : ndarray, shape (B, 3)
            States ``(v_f, v_l, D)`` (m/s, m/s, m).
        spec : Spec
            Needs ``extras["tau_d"]`` and ``extras["u_max"]`` (N).
        dt : float
            Integration step, s.

        Returns
        -------
        ndarray, shape (B,) or None
        """
        tau, u_max = spec.extras.get("tau_d"), spec.extras.get("u_max")
        if tau is None or u_max is None or self._aL != 0.0:
            return None
        X = np.atleast_2d(np.asarray(x, dtype=np.float64))
        probe = np.array([[10.0, 5.0, 30.0], [25.0, 0.0, 3.0]])
        if not np.allclose(spec.safe.value(probe), tau * probe[:, 0] - probe[:, 2], rtol=1e-12, atol=1e-9):
            return None
        v, vl, D = X[:, 0].copy(), X[:, 1], X[:, 2].copy()
        worst = tau * v - D

        def rhs(v_: FloatArray, D_: FloatArray) -> tuple[FloatArray, FloatArray]:
            return (-self.resistance(v_) - u_max) / self._M, vl - v_

        active = v > vl
        for _ in range(int(1e6)):
            if not active.any():
                break
            k1 = rhs(v, D)
            k2 = rhs(v + 0.5 * dt * k1[0], D + 0.5 * dt * k1[1])
            k3 = rhs(v + 0.5 * dt * k2[0], D + 0.5 * dt * k2[1])
            k4 = rhs(v + dt * k3[0], D + dt * k3[1])
            v = np.where(active, v + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]), v)
            D = np.where(active, D + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]), D)
            worst = np.where(active, np.maximum(worst, tau * v - D), worst)
            active = active & (v > vl)
        out: FloatArray = -worst
        return out


def acc_spec(system: ACC, *, v_d: float = 22.0, tau_d: float = 1.82, u_max_g: float = 0.25, T: float = 5.0) -> Spec:
    """The seed's specification: ``h_g = (v_f - v_d)^2`` (48), ``h_s = tau_d v_f - D`` (49).

    Parameters
    ----------
    v_d : float
        Desired speed, m/s.
    tau_d : float
        Desired time headway, s.
    u_max_g : float
        Input bound as a fraction of ``M g``: ``|u| <= u_max_g M g`` (N).
    T : float
        Prescribed time, s.
    """
    positive_float("tau_d", tau_d)
    positive_float("u_max_g", u_max_g)
    u_max = u_max_g * system.params["M"] * system.params["g"]

    def hg(x: FloatArray) -> FloatArray:
        e = x[..., 0] - v_d
        return e * e

    def hg_grad(x: FloatArray) -> FloatArray:
        if x.ndim == 1:
            return np.array([2.0 * (float(x[0]) - v_d), 0.0, 0.0])
        out = np.zeros(np.shape(x))
        out[..., 0] = 2.0 * (x[..., 0] - v_d)
        return out

    def hs(x: FloatArray) -> FloatArray:
        return tau_d * x[..., 0] - x[..., 2]

    grad_s = np.array([tau_d, 0.0, -1.0])
    grad_s.flags.writeable = False

    def hs_grad(x: FloatArray) -> FloatArray:
        if x.ndim == 1:
            return grad_s  # constant, read-only
        return np.broadcast_to(grad_s, np.shape(x)).copy()

    return Spec(
        goal=SetFunction("h_g", hg, hg_grad),
        safe=SetFunction("h_s", hs, hs_grad),
        inputs=InputSet.box(-u_max, u_max, system.input_names),
        T=T,
        extras={"v_d": v_d, "tau_d": tau_d, "u_max": u_max},
    )
