"""Exponential CBF (Nguyen and Sreenath, ACC 2016) for relative degree 2, with a CLF row."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.methods._common import SlackedCLFCBF, lg_profile
from ptzcbf_bench.model._validation import FloatArray, as_float_array, positive_float
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.rows import CLF, HOCBF, Row, input_rows, linear
from ptzcbf_bench.model.spec import SetFunction, Spec, lie_derivatives
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["ECBF", "second_lie_derivatives"]


def second_lie_derivatives(
    system: ControlAffineSystem, fn: SetFunction, x: FloatArray, step: float = 1e-6
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``h``, ``L_f h``, ``L_f^2 h`` and ``L_g L_f h`` at ``x`` (..., n).

    Directional derivatives of ``phi = L_f h`` along ``f, g_1 .. g_m``:
    ``dphi/dx . w = w' (d^2h/dx^2) f + dh/dx . (J_f w)``, the first term exact when ``fn.hess`` is
    given and ``J_f w`` a central difference, else the whole of it; the step along ``w`` is
    ``step (1 + |x|) / |w|`` (error ``O(step^2)`` relative).

    Returns
    -------
    h, lf, lf2 : ndarray, shape (...)
    lglf : ndarray, shape (..., m)
    """
    fx = system.f(x)
    gx = system.g(x)
    dh = fn.grad(x)
    h = fn.value(x)
    lf = np.einsum("...i,...i->...", dh, fx)
    W = np.concatenate([fx[..., None, :], np.swapaxes(gx, -1, -2)], axis=-2)  # (..., m+1, n)
    wn = np.linalg.norm(W, axis=-1)
    scale = step * (1.0 + np.linalg.norm(x, axis=-1))[..., None]
    eps = np.where(wn > 0, scale / np.where(wn > 0, wn, 1.0), 0.0)  # (..., m+1)
    xs = x[..., None, :]
    xp = xs + eps[..., None] * W
    xm = xs - eps[..., None] * W
    inv = np.where(eps > 0, 1.0 / np.where(eps > 0, 2.0 * eps, 1.0), 0.0)
    if fn.hess is not None:
        Hx = np.asarray(fn.hess(x))
        curv = np.einsum("...ki,...ij,...j->...k", W, Hx, fx)
        jf_w = (system.f(xp) - system.f(xm)) * inv[..., None]
        d = curv + np.einsum("...i,...ki->...k", dh, jf_w)
    else:

        def phi(z: FloatArray) -> FloatArray:
            return np.einsum("...i,...i->...", fn.grad(z), system.f(z))

        d = (phi(xp) - phi(xm)) * inv
    return h, lf, d[..., 0], d[..., 1:]


class ECBF(SlackedCLFCBF):
    """Exponential CBF QP for a safe function of relative degree 2: ``z = (u, delta)``.

    Cost as ``clf_cbf``: ``1/2 (u - u_ref)' W_u (u - u_ref) + 1/2 p delta^2``. Rows, by name:
    the spec's input rows, then

    - ``clf``: ``L_f V + L_g V u + c V <= delta`` (``V = h_g``, relative degree 1);
    - ``ecbf``: ``L_f^2 h_s + L_g L_f h_s u + k1 L_f h_s + k0 h_s <= 0`` (hard), with
      ``k1 = p1 + p2``, ``k0 = p1 p2`` from the poles ``(p1, p2)``.

    The ECBF condition on ``b = -h_s >= 0`` is this row. It is the cascade ``h1 = L_f h_s + p1 h_s``,
    ``hdot1 + p2 h1 <= 0``: ``h_s`` stays ``<= 0`` only from starts with ``h1 <= 0`` too
    (:meth:`initial_margin`). Second derivatives: :func:`second_lie_derivatives`.

    Parameters
    ----------
    poles : sequence of two floats, default (2, 2)
        ``p1, p2 > 0`` (1/s): the roots ``-p1, -p2`` of ``s^2 + k1 s + k0``.
    c : float, default 1
        CLF rate (> 0).
    p : float, default 2e-2
        Weight of the CLF slack (> 0).
    w_u : float or sequence of float, default 1.0
        Diagonal input weights (> 0).
    u_ref : float, sequence, str or callable, default 0.0
        Reference input (see ``clf_cbf``).
    fd_step : float, default 1e-6
        Relative finite-difference step of the second derivatives (> 0).
    """

    cbf_row: ClassVar[str] = "ecbf"
    name: ClassVar[str] = "ecbf"
    defaults: ClassVar[dict[str, Any]] = {
        "poles": (2.0, 2.0),
        "c": 1.0,
        "p": 2e-2,
        "w_u": 1.0,
        "u_ref": 0.0,
        "fd_step": 1e-6,
    }

    @classmethod
    def not_applicable(cls, system: ControlAffineSystem, spec: Spec) -> str | None:
        X, lg, zero = lg_profile(system, spec.safe)
        name = spec.safe.name
        if not np.all(zero):
            i = int(np.argmax(~zero))
            return (
                f"relative-degree mismatch: ecbf needs a safe function of relative degree 2, but L_g {name} = "
                f"{lg[i].tolist()} != 0 at probe state {X[i].tolist()} of system {system.name!r} "
                f"(relative degree 1: use a first-order method such as clf_cbf or pt_zcbf)"
            )
        dh = np.asarray(spec.safe.grad(X))
        _, _, _, lglf = second_lie_derivatives(system, spec.safe, X)
        g = np.asarray(system.g(X))
        scale = 1.0 + np.linalg.norm(dh, axis=-1) * np.linalg.norm(g, axis=(-2, -1))
        if np.all(np.max(np.abs(lglf), axis=-1) <= 1e-6 * scale):
            return (
                f"relative-degree mismatch: L_g L_f {name} = 0 at all {len(X)} probe states of system "
                f"{system.name!r}: {name} has relative degree > 2 (or u does not reach it)"
            )
        X, _, zero = lg_profile(system, spec.goal)
        if np.all(zero):
            return (
                f"relative-degree mismatch: the goal function {spec.goal.name} has relative degree >= 2 on system "
                f"{system.name!r} (L_g {spec.goal.name} = 0 at all {len(X)} probe states), so the CLF row cannot "
                f"act on u; give a goal function of relative degree 1"
            )
        return None

    def _validate_params(self) -> None:
        p = self.params
        poles = np.atleast_1d(as_float_array("poles", p["poles"]))
        if poles.shape != (2,) or np.any(poles <= 0):
            raise InvalidArgument("poles", p["poles"], "expected two positive numbers (p1, p2), 1/s")
        p["poles"] = poles.tolist()
        self.k1 = float(poles[0] + poles[1])
        self.k0 = float(poles[0] * poles[1])
        for key in ("c", "p", "fd_step"):
            p[key] = positive_float(key, p[key])
        self._init_structure()

    def row_meanings(self) -> dict[str, Row]:
        """The input rows, ``clf`` and ``ecbf`` (:class:`~ptzcbf_bench.model.rows.HOCBF` with ``k1``, ``k0``)."""
        return {
            **input_rows(self.spec),
            "clf": CLF("goal", rate=linear(self.params["c"]), slack="delta", reference="the exponential CLF condition"),
            "ecbf": HOCBF("safe", self.k1, self.k0, reference="the exponential CBF condition (Nguyen & Sreenath)"),
        }

    def initial_margin(self, x: FloatArray) -> FloatArray:
        """``L_f h_s + p1 h_s`` at ``x`` (..., n): the ECBF guarantee needs it ``<= 0`` at the start."""
        h, lf, _ = lie_derivatives(self.system, self.spec.safe, np.asarray(x, dtype=np.float64))
        return lf + self.params["poles"][0] * h

    def _safe_terms(self, x: FloatArray) -> tuple[FloatArray, ...]:
        """``h_s``, ``L_f h_s``, ``L_f^2 h_s``, ``L_g L_f h_s`` at ``x`` (:func:`second_lie_derivatives`)."""
        return second_lie_derivatives(self.system, self.spec.safe, x, self.params["fd_step"])

    def _cbf_entries(self, terms: tuple[FloatArray, ...]) -> tuple[FloatArray, FloatArray]:
        """The ``ecbf`` row: coefficients ``L_g L_f h_s`` (..., m), right-hand side ``-L_f^2 h - k1 L_f h - k0 h``."""
        h, lf, lf2, lglf = terms
        return lglf, -lf2 - self.k1 * lf - self.k0 * h
