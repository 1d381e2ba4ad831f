"""Control-affine systems ``xdot = f(x) + g(x) u (+ d(t, x))``.

Every function here takes states with leading batch axes: ``x`` of shape
``(..., n)`` gives ``f(x)`` of shape ``(..., n)`` and ``g(x)`` of shape
``(..., n, m)``, so one state and a batch of states use the same code.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, as_float_array, refuse_unknown
from ptzcbf_bench.model.errors import InvalidArgument, ShapeError

__all__ = ["ControlAffineSystem", "check_system"]


class ControlAffineSystem(ABC):
    """A control-affine system with named states, inputs and parameters.

    Subclasses set ``name``, ``state_names``, ``input_names``, ``default_params``
    (SI units, documented per system) and implement :meth:`f` and :meth:`g`.

    Parameters
    ----------
    **params
        Overrides of ``default_params``; unknown names raise
        :class:`~ptzcbf_bench.model.errors.InvalidArgument`.
    """

    name: ClassVar[str]
    state_names: ClassVar[tuple[str, ...]]
    input_names: ClassVar[tuple[str, ...]]
    default_params: ClassVar[Mapping[str, float]] = {}

    def __init__(self, **params: Any) -> None:
        refuse_unknown(params, self.default_params, f"system {self.name!r}")
        merged: dict[str, float] = dict(self.default_params)
        for key, value in params.items():
            v = as_float_array(key, value, ())
            merged[key] = float(v)
        self.params = merged
        self._check_params()

    def _check_params(self) -> None:
        """Hook: raise InvalidArgument for physically meaningless parameters."""

    @property
    def n(self) -> int:
        """State dimension."""
        return len(self.state_names)

    @property
    def m(self) -> int:
        """Input dimension."""
        return len(self.input_names)

    @abstractmethod
    def f(self, x: FloatArray) -> FloatArray:
        """Drift ``f(x)``: ``x`` (..., n) -> (..., n)."""

    @abstractmethod
    def g(self, x: FloatArray) -> FloatArray:
        """Input matrix ``g(x)``: ``x`` (..., n) -> (..., n, m)."""

    def state_bounds(self) -> tuple[FloatArray, FloatArray] | None:
        """Optional hook: a box ``(lower, upper)``, each (n,), of meaningful states (property checks sample it).

        ``None`` (the default): they derive a box from the scenario's initial states.
        """
        return None

    def dynamics(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """``f(x) + g(x) u`` for ``x`` (..., n) and ``u`` (..., m); an override must equal it (tests compare)."""
        if x.ndim == 1:
            return self.f(x) + self.g(x) @ u
        out: FloatArray = self.f(x) + np.einsum("...ij,...j->...i", self.g(x), u)
        return out

    def sample_states(self, count: int = 16) -> FloatArray:
        """Representative states, shape (count, n), where methods probe structure (``L_g h = 0`` everywhere ...).

        Default: the zero state and ``count - 1`` fixed-seed standard normal draws.
        """
        rng = np.random.default_rng(0)
        return np.vstack([np.zeros((1, self.n)), rng.standard_normal((max(count - 1, 0), self.n))])

    def check_state(self, x: Any, name: str = "x") -> FloatArray:
        """Validate a state (n,) or batch (B, n): shape and finiteness."""
        arr = as_float_array(name, x, None)
        if arr.ndim not in (1, 2) or arr.shape[-1] != self.n:
            raise ShapeError(name, x, f"expected shape ({self.n},) or (B, {self.n}), got {arr.shape}")
        return arr

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.params.items())})"


def check_system(system: ControlAffineSystem, x: FloatArray | None = None) -> None:
    """Evaluate ``f`` and ``g`` once (and on a batch of two) and check their shapes.

    Raises
    ------
    ShapeError
        If ``f`` or ``g`` returns the wrong shape or does not broadcast over a batch.
    """
    n, m = system.n, system.m
    if len(system.state_names) != len(set(system.state_names)):
        raise InvalidArgument("state_names", system.state_names, "names must be unique")
    x1 = np.zeros(n) if x is None else np.asarray(x, dtype=float)
    for xs, lead in ((x1, ()), (np.stack([x1, x1]), (2,))):
        fx = np.asarray(system.f(xs))
        if fx.shape != (*lead, n):
            raise ShapeError(f"{system.name}.f(x)", fx.shape, f"expected shape {(*lead, n)}")
        gx = np.asarray(system.g(xs))
        if gx.shape != (*lead, n, m):
            raise ShapeError(f"{system.name}.g(x)", gx.shape, f"expected shape {(*lead, n, m)}")
