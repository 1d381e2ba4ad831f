"""Unicycle ``(px, py, theta)`` with inputs ``(v, omega)``, and its look-ahead point.

A position barrier has relative degree 2 in ``omega``; functions of the *look-ahead point*
``q = (px, py) + l (cos theta, sin theta)`` have relative degree 1 in both inputs
(``qdot = R(theta) diag(1, l) (v, omega)``, invertible). The body centre lies within ``l`` of ``q``.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["Unicycle"]


class Unicycle(ControlAffineSystem):
    """``x = (px, py, theta)`` (m, m, rad), ``u = (v, omega)`` (m/s, rad/s).

    ``f = 0``, ``g = [[cos theta, 0], [sin theta, 0], [0, 1]]``.

    Parameters
    ----------
    lookahead : float, default 0.2
        Distance ``l`` (m) of the look-ahead point ahead of the body centre (> 0);
        used by :meth:`lookahead_point` and the specs built on it, not by ``f, g``.
    """

    name: ClassVar[str] = "unicycle"
    state_names: ClassVar[tuple[str, ...]] = ("px", "py", "theta")
    input_names: ClassVar[tuple[str, ...]] = ("v", "omega")
    default_params: ClassVar[dict[str, float]] = {"lookahead": 0.2}

    def _check_params(self) -> None:
        positive_float("lookahead", self.params["lookahead"])

    def f(self, x: FloatArray) -> FloatArray:
        return np.zeros(np.shape(x))

    def g(self, x: FloatArray) -> FloatArray:
        th = np.asarray(x)[..., 2]
        out = np.zeros((*np.shape(x), 2))
        out[..., 0, 0] = np.cos(th)
        out[..., 1, 0] = np.sin(th)
        out[..., 2, 1] = 1.0
        return out

    def lookahead_point(self, x: FloatArray) -> FloatArray:
        """``q = (px, py) + l (cos theta, sin theta)``, shape (..., 2)."""
        x = np.asarray(x)
        ell = self.params["lookahead"]
        return x[..., :2] + ell * np.stack([np.cos(x[..., 2]), np.sin(x[..., 2])], axis=-1)

    def lookahead_jacobian(self, x: FloatArray) -> FloatArray:
        """``dq/dx``, shape (..., 2, 3)."""
        th = np.asarray(x)[..., 2]
        ell = self.params["lookahead"]
        out = np.zeros((*np.shape(x)[:-1], 2, 3))
        out[..., 0, 0] = 1.0
        out[..., 1, 1] = 1.0
        out[..., 0, 2] = -ell * np.sin(th)
        out[..., 1, 2] = ell * np.cos(th)
        return out

    def sample_states(self, count: int = 16) -> FloatArray:
        return np.random.default_rng(0).uniform([-5.0, -5.0, -np.pi], [5.0, 5.0, np.pi], size=(count, 3))
