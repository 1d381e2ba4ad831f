"""Planar single integrator ``pdot = u`` (the seed's Fig. 1 robot, simplest form)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["SingleIntegrator"]


class SingleIntegrator(ControlAffineSystem):
    """``x = (px, py)`` (m), ``u = (ux, uy)`` (m/s): ``f = 0``, ``g = I``. No parameters."""

    name: ClassVar[str] = "single_integrator"
    state_names: ClassVar[tuple[str, ...]] = ("px", "py")
    input_names: ClassVar[tuple[str, ...]] = ("ux", "uy")

    def f(self, x: FloatArray) -> FloatArray:
        return np.zeros(np.shape(x))

    def g(self, x: FloatArray) -> FloatArray:
        return np.broadcast_to(np.eye(2), (*np.shape(x)[:-1], 2, 2)).copy()

    def sample_states(self, count: int = 16) -> FloatArray:
        return np.random.default_rng(0).uniform(-5.0, 5.0, size=(count, 2))
