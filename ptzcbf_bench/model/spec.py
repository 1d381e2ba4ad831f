"""What the controller must achieve: goal and safe sets, the input set, the time T.

Sets follow the paper: ``S = {x : h(x) <= 0}``, so ``h <= 0`` means inside/safe.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, as_float_array, positive_float
from ptzcbf_bench.model.errors import InvalidArgument, ShapeError
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["InputSet", "SetFunction", "Spec", "lie_derivatives"]

ArrayFn = Callable[[FloatArray], FloatArray]


@dataclass(frozen=True)
class SetFunction:
    """A C^1 function ``h`` with its gradient, defining ``{x : h(x) <= 0}``.

    Attributes
    ----------
    name : str
        ``"h_g"``, ``"h_s"`` ...
    value : callable
        ``x`` (..., n) -> ``h(x)`` (...).
    grad : callable
        ``x`` (..., n) -> ``dh/dx`` (..., n).
    hess : callable or None, default None
        Optional ``x`` (..., n) -> ``d^2h/dx^2`` (..., n, n) (``ecbf``; without it, the gradient is differenced).
    """

    name: str
    value: ArrayFn
    grad: ArrayFn
    hess: ArrayFn | None = None

    def __call__(self, x: FloatArray) -> FloatArray:
        return self.value(x)


@dataclass(frozen=True)
class InputSet:
    """Polyhedral input set ``U = {u : A_u u <= b_u}``.

    Attributes
    ----------
    A_u : ndarray, shape (p, m)
    b_u : ndarray, shape (p,)
    row_names : tuple of str, length p
    lower, upper : ndarray, shape (m,) or None
        The box bounds when the set was made by :meth:`box`.
    """

    A_u: FloatArray
    b_u: FloatArray
    row_names: tuple[str, ...]
    lower: FloatArray | None = None
    upper: FloatArray | None = None

    @classmethod
    def box(cls, lower: object, upper: object, input_names: tuple[str, ...] | None = None) -> InputSet:
        """Box ``lower <= u <= upper``; rows ``input_upper[:name]`` then ``input_lower[:name]``.

        Raises
        ------
        InvalidArgument
            If a bound is not finite or the box is empty/inverted (``lower > upper``).
        """
        lo = np.atleast_1d(as_float_array("u_min", lower))
        hi = np.atleast_1d(as_float_array("u_max", upper))
        if lo.shape != hi.shape or lo.ndim != 1:
            raise ShapeError("u_min", lower, f"u_min shape {lo.shape} does not match u_max shape {hi.shape}")
        if np.any(lo > hi):
            raise InvalidArgument("u_min", lower, f"input box is empty: u_min > u_max ({lo.tolist()} > {hi.tolist()})")
        m = lo.shape[0]
        names = input_names or tuple(f"u{i}" for i in range(m))
        rows: tuple[str, ...]
        if m == 1:
            rows = ("input_upper", "input_lower")
        else:
            rows = tuple(f"input_upper:{n}" for n in names) + tuple(f"input_lower:{n}" for n in names)
        eye = np.eye(m)
        return cls(np.vstack([eye, -eye]), np.concatenate([hi, -lo]), rows, lo, hi)

    @classmethod
    def polytope(cls, A_u: object, b_u: object, row_names: tuple[str, ...] | None = None) -> InputSet:
        """General ``A_u u <= b_u`` (non-emptiness is checked with an LP)."""
        A = as_float_array("A_u", A_u, (None, None))
        b = as_float_array("b_u", b_u, (A.shape[0],))
        from scipy.optimize import linprog

        res = linprog(np.zeros(A.shape[1]), A_ub=A, b_ub=b, bounds=[(None, None)] * A.shape[1])
        if res.status == 2:
            raise InvalidArgument("A_u, b_u", (A.tolist(), b.tolist()), "input set is empty")
        names = row_names or tuple(f"input_{i}" for i in range(A.shape[0]))
        return cls(A, b, tuple(names))

    @property
    def m(self) -> int:
        return int(self.A_u.shape[1])

    def nearest_zero(self) -> FloatArray:
        """The point of a box ``U`` nearest 0, shape (m,); zero for a polytope (no LP)."""
        zero = np.zeros(self.m)
        return zero if self.lower is None or self.upper is None else np.clip(zero, self.lower, self.upper)

    def contains(self, u: FloatArray, tol: float = 0.0) -> bool:
        """``A_u u <= b_u + tol * (1 + |b_u|)`` for ``u`` (m,)."""
        return bool(np.all(self.A_u @ u <= self.b_u + tol * (1.0 + np.abs(self.b_u))))


@dataclass(frozen=True)
class Spec:
    """The specification handed to a method.

    Attributes
    ----------
    goal : SetFunction
        ``h_g``; goal set ``{h_g <= 0}``.
    safe : SetFunction
        ``h_s``; safe set ``{h_s <= 0}``.
    inputs : InputSet
        ``U``.
    T : float
        Prescribed time, seconds (> 0).
    """

    goal: SetFunction
    safe: SetFunction
    inputs: InputSet
    T: float
    extras: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "T", positive_float("T", self.T))

    def check(self, system: ControlAffineSystem, x: FloatArray) -> None:
        """Check that ``h``, ``dh/dx`` and ``U`` have shapes matching ``system`` at ``x`` (n,)."""
        if self.inputs.m != system.m:
            raise ShapeError("inputs", self.inputs.A_u.shape, f"input set has m={self.inputs.m}, system m={system.m}")
        for fn in (self.goal, self.safe):
            for xs, lead in ((x, ()), (np.stack([x, x]), (2,))):
                v = np.asarray(fn.value(xs))
                if v.shape != lead:
                    raise ShapeError(f"{fn.name}(x)", v.shape, f"expected shape {lead}")
                gr = np.asarray(fn.grad(xs))
                if gr.shape != (*lead, system.n):
                    raise ShapeError(f"grad {fn.name}(x)", gr.shape, f"expected shape {(*lead, system.n)}")


def lie_derivatives(
    system: ControlAffineSystem, fn: SetFunction, x: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``h(x)``, ``L_f h(x)`` and ``L_g h(x)`` from the function's gradient.

    Parameters
    ----------
    x : ndarray, shape (..., n)

    Returns
    -------
    h : ndarray, shape (...)
    Lf : ndarray, shape (...)
        ``dh/dx . f(x)``.
    Lg : ndarray, shape (..., m)
        ``dh/dx . g(x)``.
    """
    return lie_derivatives_at(fn, x, system.f(x), system.g(x))


def lie_derivatives_at(
    fn: SetFunction, x: FloatArray, fx: FloatArray, gx: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`lie_derivatives` with ``f(x)`` (..., n) and ``g(x)`` (..., n, m) already evaluated."""
    dh = fn.grad(x)
    if x.ndim == 1:
        return fn.value(x), dh @ fx, dh @ gx
    return fn.value(x), np.einsum("...i,...i->...", dh, fx), np.einsum("...i,...ij->...j", dh, gx)
