"""Inverted pendulum (a rod about its end; the CBF-CLF-Helper model), torque input."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["InvertedPendulum"]


class InvertedPendulum(ControlAffineSystem):
    """``x = (theta, omega)`` (rad from upright, rad/s), ``u`` torque (N m).

    ``thetadot = omega``, ``omegadot = (m g l sin(theta) / 2 - b omega + u) / I``,
    ``I = m l^2 / 3`` (uniform rod pivoting at one end).

    Parameters
    ----------
    m : float, default 1
        Mass, kg.
    l : float, default 1
        Length, m.
    g : float, default 9.81
        Gravity, m/s^2.
    b : float, default 0.01
        Viscous friction, N m s/rad.
    """

    name: ClassVar[str] = "pendulum"
    state_names: ClassVar[tuple[str, ...]] = ("theta", "omega")
    input_names: ClassVar[tuple[str, ...]] = ("u",)
    default_params: ClassVar[dict[str, float]] = {"m": 1.0, "l": 1.0, "g": 9.81, "b": 0.01}

    def _check_params(self) -> None:
        for key in ("m", "l", "g"):
            positive_float(key, self.params[key])
        positive_float("b", self.params["b"], allow_zero=True)

    @property
    def inertia(self) -> float:
        """``I = m l^2 / 3``, kg m^2."""
        return self.params["m"] * self.params["l"] ** 2 / 3.0

    def f(self, x: FloatArray) -> FloatArray:
        x = np.asarray(x)
        p = self.params
        out = np.empty(x.shape)
        out[..., 0] = x[..., 1]
        out[..., 1] = (p["m"] * p["g"] * p["l"] * np.sin(x[..., 0]) / 2.0 - p["b"] * x[..., 1]) / self.inertia
        return out

    def g(self, x: FloatArray) -> FloatArray:
        out = np.zeros((*np.shape(x), 1))
        out[..., 1, 0] = 1.0 / self.inertia
        return out

    def sample_states(self, count: int = 16) -> FloatArray:
        return np.random.default_rng(0).uniform([-1.0, -3.0], [1.0, 3.0], size=(count, 2))
