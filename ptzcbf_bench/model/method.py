"""The contract of a barrier-QP method: (system, spec, x, t) -> QP. It never solves."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, refuse_unknown
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP, QPBatch, check_positive_definite
from ptzcbf_bench.model.spec import Spec
from ptzcbf_bench.model.system import ControlAffineSystem, check_system

if TYPE_CHECKING:
    from ptzcbf_bench.model.rows import Row, Switched

__all__ = ["Method"]


class Method(ABC):
    """Base class of method plugins.

    Subclasses set ``name``, ``defaults`` (every parameter with its default and a
    line of documentation in the class docstring) and implement :meth:`_build`,
    which works on states with leading batch axes.

    Parameters
    ----------
    system : ControlAffineSystem
    spec : Spec
    **params
        Method parameters; unknown names raise :class:`InvalidArgument`.
    """

    name: ClassVar[str]
    defaults: ClassVar[Mapping[str, Any]] = {}

    def __init__(self, system: ControlAffineSystem, spec: Spec, **params: Any) -> None:
        refuse_unknown(params, self.defaults, f"method {self.name!r}")
        reason = self.not_applicable(system, spec)
        if reason:
            raise InvalidArgument("system", system.name, f"method {self.name!r} does not apply: {reason}")
        check_system(system)
        spec.check(system, np.zeros(system.n))
        self.system = system
        self.spec = spec
        self.params: dict[str, Any] = {**self.defaults, **params}
        self._validate_params()
        self.var_names: tuple[str, ...] = self._var_names()
        self.row_names: tuple[str, ...] = self._row_names()
        check_positive_definite(self.cost_matrix())

    # -- what a method implements --------------------------------------------------
    @classmethod
    def not_applicable(cls, system: ControlAffineSystem, spec: Spec) -> str | None:
        """Why the method cannot be used on this system/spec (``None`` if it can)."""
        return None

    def _validate_params(self) -> None:
        """Hook: check ``self.params``; raise InvalidArgument naming the parameter."""

    @abstractmethod
    def _var_names(self) -> tuple[str, ...]: ...

    @abstractmethod
    def _row_names(self) -> tuple[str, ...]: ...

    @abstractmethod
    def cost_matrix(self) -> FloatArray:
        """``H``, shape (nz, nz) (constant over a run)."""

    @abstractmethod
    def _build(self, x: FloatArray, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``q`` (..., nz), ``A`` (..., nc, nz), ``b`` (..., nc) for ``x`` (..., n), ``t`` (...)."""

    # -- public API ----------------------------------------------------------------
    def build(self, x: FloatArray, t: float) -> QP:
        """The QP at state ``x`` (n,) and time ``t`` (s)."""
        q, A, b = self._build(x, np.asarray(t, dtype=np.float64))
        return QP(self.cost_matrix(), q, A, b, self.var_names, self.row_names, validate=False)

    def build_batch(self, X: FloatArray, t: FloatArray | float) -> QPBatch:
        """The QPs at states ``X`` (B, n) and times ``t`` (B,) or a scalar."""
        tt = np.broadcast_to(np.asarray(t, dtype=np.float64), X.shape[:-1])
        q, A, b = self._build(X, tt)
        return QPBatch(self.cost_matrix(), q, A, b, self.var_names, self.row_names)

    def row_meanings(self) -> Mapping[str, Row] | Switched | None:
        """What each QP row encodes, by row name (:mod:`ptzcbf_bench.model.rows`), or None (the default).

        Data the engines never run: ``qp_encodes_conditions`` rebuilds every declared row and compares it
        with :meth:`build` (an undeclared row that cuts the feasible set is a finding). Example::

            def row_meanings(self):
                return {**input_rows(self.spec), "cbf": CBF("h_s", alpha=linear(self.params["gamma"]))}
        """
        return None

    def describe(self) -> dict[str, Any]:
        """Method name and every parameter value (recorded with every result)."""
        return {"method": self.name, **self.params}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.params.items())})"
