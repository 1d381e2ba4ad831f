"""Planar double integrator ``pddot = u``: a position barrier has relative degree 2."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.spec import Spec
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

    # -- the viability ground truth's optional hooks (ptzcbf_bench.viability) --------------------
    def viability_box(self) -> tuple[FloatArray, FloatArray]:
        """The grid's box: ``px, py`` in [-5, 5] m, ``vx, vy`` in [-2, 2] m/s (as :meth:`sample_states`)."""
        return np.array([-5.0, -5.0, -2.0, -2.0]), np.array([5.0, 5.0, 2.0, 2.0])

    def viability_envelope(self, x: FloatArray, spec: Spec) -> FloatArray | None:
        """A closed-form check of the grid's value (SPEC "Viability"), in the kernel's units (``-h_s``; >= 0 viable).

        - **A wall** (``h_s = n . p - c``): exact. Full braking along ``n`` lowers ``n . p(t)`` at every ``t``,
          so it is optimal; the value is ``-(h_s + s^2 / (2 A))`` for a speed ``s = n . v > 0`` towards the
          wall (deceleration ``A = -min_u n . u``), else ``-h_s``.
        - **A disc obstacle** (``h_s = r^2 - |p - o|^2``): no closed form (braking and swerving mix), so a
          bracket, ``NaN`` between: *viable* (returned where ``>= 0``) if one of 17 constant inputs on the
          box's boundary (and zero) keeps ``|p(t) - o| >= r`` for all ``t >= 0``; *not viable* (returned where
          ``< 0``) if at some ``t`` the whole reachable square ``p + v t + [-a t^2 / 2, a t^2 / 2]^2`` lies in
          the disc. Both assume the horizon exceeds the stopping and evasion times.

        Parameters
        ----------
        x : ndarray, shape (B, 4)
            States ``(px, py, vx, vy)`` (m, m/s).
        spec : Spec
            ``h_s`` and a box input set (m/s^2).

        Returns
        -------
        ndarray, shape (B,) or None
            ``None`` for another ``h_s`` or a non-box input set; for a disc, ``NaN`` where the bracket leaves
            the state undecided.
        """
        U = spec.inputs
        if U.lower is None or U.upper is None:
            return None
        X = np.atleast_2d(np.asarray(x, dtype=np.float64))
        lo, hi = np.asarray(U.lower, dtype=np.float64), np.asarray(U.upper, dtype=np.float64)
        wall = _wall_of(spec)
        if wall is not None:
            n, c = wall
            u = np.where(n > 0, lo, hi)  # the input minimising n . u
            A = -float(n @ u)
            if A <= 0:
                return None  # no input decelerates towards the wall: not this envelope's case
            h, s = X[:, :2] @ n - c, X[:, 2:] @ n
            return -(h + np.where(s > 0, s * s / (2.0 * A), 0.0))
        disc = _disc_of(spec)
        if disc is None:
            return None
        o, r = disc
        lower = _escape_value(X, o, r, _box_inputs(lo, hi))
        upper = _trapped_value(X, o, r, 0.5 * (hi - lo), 0.5 * (hi + lo))
        return np.where(lower >= 0.0, lower, np.where(upper < 0.0, upper, np.nan))


_PROBE = np.array(
    [
        [0.3, -1.7, 0.4, 1.1],
        [-2.2, 0.9, -1.3, 0.2],
        [1.6, 2.4, 0.7, -0.8],
        [-0.4, -2.9, 1.9, 1.4],
        [3.1, 0.2, -0.5, -1.6],
    ]
)


_P = np.column_stack([_PROBE[:, :2], np.ones(len(_PROBE))])


def _position_only(spec: Spec) -> FloatArray | None:
    """``h_s`` at the probe states (5,) when it does not change with the velocity there, else None."""
    h = np.asarray(spec.safe.value(_PROBE), dtype=np.float64)
    moved = _PROBE.copy()
    moved[:, 2:] += np.array([0.9, -0.6])
    return h if np.allclose(spec.safe.value(moved), h, rtol=1e-12, atol=1e-12) else None


def _wall_of(spec: Spec) -> tuple[FloatArray, float] | None:
    """``(n (2,), c)`` when ``h_s(x) = n . p - c`` on probe states (affine in p, free of v), else None."""
    h = _position_only(spec)
    if h is None:
        return None
    coef, *_ = np.linalg.lstsq(_P, h, rcond=None)
    n, c = coef[:2], -float(coef[2])
    if not np.any(n != 0) or not np.allclose(_P @ coef, h, rtol=1e-10, atol=1e-10):
        return None
    return n, c


def _disc_of(spec: Spec) -> tuple[FloatArray, float] | None:
    """``(o (2,), r)`` when ``h_s(x) = r^2 - |p - o|^2`` on probe states, else None."""
    h = _position_only(spec)
    if h is None:
        return None
    # r^2 - |p|^2 + 2 o . p - |o|^2 = h  =>  h + |p|^2 is affine in p with slope 2 o
    y = h + np.sum(_PROBE[:, :2] ** 2, axis=1)
    coef, *_ = np.linalg.lstsq(_P, y, rcond=None)
    if not np.allclose(_P @ coef, y, rtol=1e-10, atol=1e-10):
        return None
    o = 0.5 * coef[:2]
    r2 = float(coef[2] + o @ o)
    return (o, float(np.sqrt(r2))) if r2 > 0 else None


def _box_inputs(lo: FloatArray, hi: FloatArray) -> FloatArray:
    """17 constant inputs (K, 2): zero (clipped into the box) and 16 points around the box's boundary."""
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    k = np.arange(16) * (2.0 * np.pi / 16)
    d = np.column_stack([np.cos(k), np.sin(k)])
    d = d / np.max(np.abs(d), axis=1, keepdims=True)  # on the square's boundary: corners, midpoints, between
    return np.vstack([np.clip(np.zeros(2), lo, hi), mid + d * half])


def _escape_value(X: FloatArray, o: FloatArray, r: float, inputs: FloatArray) -> FloatArray:
    """``max_u min_{t >= 0} (|p(t) - o|^2 - r^2)`` over constant inputs ``u``, ``p(t) = p + v t + u t^2 / 2`` (B,)."""
    d, v = X[:, None, :2] - o, X[:, None, 2:]
    u = np.broadcast_to(inputs[None, :, :], (len(X), len(inputs), 2))
    # q(t) = |d|^2 + 2 d.v t + (|v|^2 + d.u) t^2 + v.u t^3 + |u|^2 t^4 / 4; q'(t) = c0 + c1 t + c2 t^2 + c3 t^3
    shape = (len(X), len(inputs))
    dd, dv, vv = (np.broadcast_to((a * b).sum(-1), shape) for a, b in ((d, d), (d, v), (v, v)))
    du, vu, uu = (d * u).sum(-1), (v * u).sum(-1), (u * u).sum(-1)
    c0, c1, c2, c3 = 2.0 * dv, 2.0 * (vv + du), 3.0 * vu, uu
    best = dd.copy()  # t = 0
    cubic = c3 > 1e-12
    comp = np.zeros((*c0.shape, 3, 3))  # companion matrix of t^3 + (c2/c3) t^2 + (c1/c3) t + c0/c3
    with np.errstate(divide="ignore", invalid="ignore"):
        comp[..., 0, :] = -np.stack([c2, c1, c0], axis=-1) / np.where(cubic, c3, 1.0)[..., None]
    comp[..., 1, 0] = comp[..., 2, 1] = 1.0
    roots = np.linalg.eigvals(comp[cubic])
    t = np.where((np.abs(roots.imag) < 1e-9) & (roots.real > 0), roots.real, 0.0)
    q = lambda tt, i: (  # noqa: E731 - q at times tt (k, 3) for the members i
        dd[i][:, None]
        + 2.0 * dv[i][:, None] * tt
        + (vv[i] + du[i])[:, None] * tt**2
        + vu[i][:, None] * tt**3
        + uu[i][:, None] * tt**4 / 4.0
    )
    idx = np.nonzero(cubic)
    best[idx] = np.minimum(best[idx], q(t, idx).min(axis=1))
    lin = ~cubic  # u = 0: straight line, closest approach at t = -d.v / |v|^2 if positive
    with np.errstate(divide="ignore", invalid="ignore"):
        t_lin = np.where(vv > 0, np.maximum(-dv / np.where(vv > 0, vv, 1.0), 0.0), 0.0)
    best[lin] = np.minimum(best[lin], (dd + 2.0 * dv * t_lin + vv * t_lin**2)[lin])
    return np.max(best, axis=1) - r * r


def _trapped_value(X: FloatArray, o: FloatArray, r: float, half: FloatArray, mid: FloatArray) -> FloatArray:
    """``min_t max over the reachable square at t of (|p - o|^2 - r^2)``: an upper bound on the value (B,).

    Only ``t <= t_max = sqrt(2 r / |half|)`` can trap (the square's diagonal must fit in the disc); 241 samples.
    """
    t_max = float(np.sqrt(2.0 * r / max(float(np.linalg.norm(half)), 1e-12)))
    ts = np.linspace(0.0, t_max, 241)
    c = X[:, None, :2] + X[:, None, 2:] * ts[None, :, None] + mid * (ts**2 / 2.0)[None, :, None] - o
    w = half * (ts**2 / 2.0)[:, None]  # (T, 2)
    far = (np.abs(c) + w[None]) ** 2  # the farthest corner, per axis
    return np.min(far.sum(-1), axis=1) - r * r
