"""Planar double integrator ``pddot = u``: a position barrier has relative degree 2."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["DoubleIntegrator"]


class DoubleIntegrator(ControlAffineSystem):
    """``x = (px, py, vx, vy)`` (m, m/s), ``u = (ax, ay)`` (m/s^2).

    ``f = (vx, vy, 0, 0)``, ``g = [[0, 0], [0, 0], [1, 0], [0, 1]]``. No parameters.
    """

    name: ClassVar[str] = "double_integrator"
    state_names: ClassVar[tuple[str, ...]] = ("px", "py", "vx", "vy")
    input_names: ClassVar[tuple[str, ...]] = ("ax", "ay")

    def f(self, x: FloatArray) -> FloatArray:
        x = np.asarray(x)
        out = np.zeros(x.shape)
        out[..., 0:2] = x[..., 2:4]
        return out

    def g(self, x: FloatArray) -> FloatArray:
        out = np.zeros((*np.shape(x), 2))
        out[..., 2, 0] = 1.0
        out[..., 3, 1] = 1.0
        return out

    def sample_states(self, count: int = 16) -> FloatArray:
        return np.random.default_rng(0).uniform([-5.0, -5.0, -2.0, -2.0], [5.0, 5.0, 2.0, 2.0], size=(count, 4))
