"""Pieces shared by the built-in methods (no entry point): input weights, ``u_ref``, probes, a QP base."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, as_float_array
from ptzcbf_bench.model.errors import InvalidArgument, ShapeError
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.rows import CBF, CLF, Gain, Row, input_rows, linear
from ptzcbf_bench.model.spec import SetFunction, Spec, lie_derivatives
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["URef", "input_weights", "lg_profile", "relative_degree_one_reason", "resolve_u_ref"]

URef = Callable[[FloatArray], FloatArray]
"""``x`` (..., n) -> reference input (..., m)."""

#: ``|L_g h| <= _ZERO_REL * (1 + |dh/dx| |g|)`` counts as zero at a probe state.
_ZERO_REL = 1e-9


def _per_input(system: ControlAffineSystem, name: str, value: Any) -> FloatArray:
    """``value`` as an array, one number repeated for every input."""
    v = np.atleast_1d(as_float_array(name, value))
    return np.full(system.m, v[0]) if v.shape == (1,) else v


def input_weights(system: ControlAffineSystem, value: Any, name: str = "w_u") -> FloatArray:
    """Diagonal input weights ``(m,)`` from one weight or one per input (all > 0)."""
    w = _per_input(system, name, value)
    if w.shape != (system.m,) or np.any(w <= 0):
        raise InvalidArgument(name, value, f"expected one or {system.m} positive weight(s)")
    return w


def resolve_u_ref(system: ControlAffineSystem, value: Any) -> tuple[URef, Any]:
    """The reference input as a function of the state, and its recordable description.

    ``value`` may be a number or ``m`` numbers (a constant reference), the name of a method of
    ``system`` (``x`` (..., n) -> (..., m); ``"resistance_input"`` on ``acc_ames``; the form a TOML
    file can hold) or a callable ``x`` (..., n) -> (..., m).

    Returns
    -------
    fn : callable
        ``x`` (..., n) -> (..., m).
    described : object
        What :meth:`Method.describe` records: the number(s), the name, or the callable's name.
    """
    m = system.m
    if isinstance(value, str):
        fn = getattr(system, value, None)
        if not callable(fn):
            raise InvalidArgument(
                "u_ref", value, f"system {system.name!r} has no method {value!r} giving a reference input"
            )
        where, described = f"{system.name}.{value}(x)", value
    elif callable(value):
        fn, where, described = value, "u_ref(x)", getattr(value, "__name__", repr(value))
    else:
        const = _per_input(system, "u_ref", value)
        if const.shape != (m,):
            raise InvalidArgument("u_ref", value, f"expected a number, {m} numbers, a system method name or a callable")

        def constant(x: FloatArray) -> FloatArray:
            return np.broadcast_to(const, (*np.shape(x)[:-1], m))

        return constant, (const.tolist() if m > 1 else float(const[0]))
    probe = np.asarray(fn(np.zeros((2, system.n))))
    if probe.shape != (2, m):
        raise InvalidArgument("u_ref", value, f"{where} must map (..., n) to (..., {m}), gave {probe.shape}")
    return fn, described


def lg_profile(system: ControlAffineSystem, fn: SetFunction) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``L_g h`` at the system's probe states, with the scale that "zero" is judged against.

    Returns
    -------
    X : ndarray, shape (B, n)
        ``system.sample_states()``.
    lg : ndarray, shape (B, m)
    zero : ndarray of bool, shape (B,)
        ``|L_g h| <= 1e-9 (1 + |dh/dx| |g|)`` at each probe state.
    """
    X = np.asarray(system.sample_states(), dtype=np.float64)
    dh = np.asarray(fn.grad(X))
    g = np.asarray(system.g(X))
    # the same typed errors as Spec.check / check_system, before any arithmetic on bad shapes
    if dh.shape != X.shape:
        raise ShapeError(f"grad {fn.name}(x)", dh.shape, f"expected shape {X.shape}")
    if g.shape != (*X.shape, system.m):
        raise ShapeError(f"{system.name}.g(x)", g.shape, f"expected shape {(*X.shape, system.m)}")
    lg = np.einsum("bi,bij->bj", dh, g)
    scale = 1.0 + np.linalg.norm(dh, axis=-1) * np.linalg.norm(g, axis=(-2, -1))
    zero = np.max(np.abs(lg), axis=-1) <= _ZERO_REL * scale
    return X, lg, zero


def relative_degree_one_reason(system: ControlAffineSystem, spec: Spec, method: str) -> str | None:
    """Why a first-order (relative degree 1) barrier/Lyapunov row cannot act on ``u``, or None.

    A row ``L_f h + L_g h u ...`` constrains ``u`` only where ``L_g h != 0``: with ``L_g h = 0`` at every
    probe state, the safety row is void or infeasible, the CLF row cannot steer.
    """
    for fn, role in ((spec.safe, "safe"), (spec.goal, "goal")):
        X, _, zero = lg_profile(system, fn)
        if np.all(zero):
            hint = " (use 'ecbf' for relative degree 2)" if role == "safe" else ""
            return (
                f"relative-degree mismatch: the {role} function {fn.name} has relative degree >= 2 on system "
                f"{system.name!r} (L_g {fn.name} = 0 at all {len(X)} probe states of sample_states()), so "
                f"{method}'s first-order {fn.name} row cannot act on u{hint}"
            )
    return None


class BarrierQP(Method):
    """Plumbing shared by the built-in barrier QPs: ``z = (u, slacks)``, the spec's input rows first, a fixed ``H``.

    Subclasses call :meth:`_init_weights` and :meth:`_init_rows` from ``_validate_params``.
    """

    @classmethod
    def not_applicable(cls, system: ControlAffineSystem, spec: Spec) -> str | None:
        """Refuse an ``h_s`` or ``h_g`` of relative degree >= 2 (:func:`relative_degree_one_reason`)."""
        return relative_degree_one_reason(system, spec, cls.name)

    def _init_weights(self, with_u_ref: bool = True) -> None:
        """Validate ``w_u`` (and ``u_ref``) and record them in ``params`` as a number or a list."""
        p = self.params
        self._w_u = input_weights(self.system, p["w_u"])
        p["w_u"] = self._w_u.tolist() if self._w_u.size > 1 else float(self._w_u[0])
        if with_u_ref:
            self._u_ref, p["u_ref"] = resolve_u_ref(self.system, p["u_ref"])

    def _init_rows(self, slack_weights: list[float], n_rows: int) -> int:
        """``H = diag(w_u, slack_weights)`` and the constant rows: the spec's input rows, then ``n_rows`` zero rows.

        Returns
        -------
        int
            The index of the first row after the input rows.
        """
        m = self.system.m
        n_in = self.spec.inputs.A_u.shape[0]
        self._H = np.diag(np.concatenate([self._w_u, slack_weights]))
        self._A0 = np.zeros((n_in + n_rows, m + len(slack_weights)))
        self._b0 = np.zeros(n_in + n_rows)
        self._A0[:n_in, :m] = self.spec.inputs.A_u
        self._b0[:n_in] = self.spec.inputs.b_u
        return n_in

    def cost_matrix(self) -> FloatArray:
        return self._H

    def _constant_rows(self, lead: tuple[int, ...]) -> tuple[FloatArray, FloatArray]:
        """Writable copies of the constant ``A`` (..., nc, nz) and ``b`` (..., nc) for leading axes ``lead``."""
        A = np.broadcast_to(self._A0, (*lead, *self._A0.shape)).copy()
        b = np.broadcast_to(self._b0, (*lead, *self._b0.shape)).copy()
        return A, b

    def _reference_cost(self, x: FloatArray, nz: int) -> FloatArray:
        """``q`` (..., nz): ``-W_u u_ref(x)`` on the inputs, 0 on the slacks."""
        m = self.system.m
        q = np.zeros((*x.shape[:-1], nz))
        q[..., :m] = -self._w_u * np.asarray(self._u_ref(x))
        return q


class SlackedCLFCBF(BarrierQP):
    """Shared structure of ``clf_cbf``, ``ft_cbf`` and ``ecbf``: ``z = (u, delta)``.

    Cost ``1/2 (u - u_ref)' diag(w_u) (u - u_ref) + 1/2 p delta^2``; rows: the spec's
    input rows, ``clf`` (``[L_g V, -1] z <= ...``), then the barrier row named
    :attr:`cbf_row`. Subclasses call :meth:`_init_structure` from ``_validate_params``.
    """

    cbf_row: ClassVar[str] = "cbf"

    def _init_structure(self) -> None:
        self._init_weights()
        n_in = self._init_rows([self.params["p"]], 2)
        self._A0[n_in, self.system.m] = -1.0
        self._row_clf, self._row_cbf = n_in, n_in + 1

    def _var_names(self) -> tuple[str, ...]:
        return (*self.system.input_names, "delta")

    def _row_names(self) -> tuple[str, ...]:
        return (*self.spec.inputs.row_names, "clf", self.cbf_row)

    cbf_reference: ClassVar[str] = "the CBF condition"

    def alpha_gain(self) -> Gain:
        """The declared ``alpha(h_s, t)`` of the CBF row (the same function as :meth:`alpha_fn`)."""
        raise NotImplementedError

    def row_meanings(self) -> dict[str, Row]:
        """The input rows, ``clf`` (``L_f V + L_g V u + c V <= delta``) and the CBF row with :meth:`alpha_gain`."""
        return {
            **input_rows(self.spec),
            "clf": CLF("goal", rate=linear(self.params["c"]), slack="delta", reference="the exponential CLF condition"),
            self.cbf_row: CBF("safe", alpha=self.alpha_gain(), reference=self.cbf_reference),
        }

    def alpha_fn(self, h: FloatArray) -> FloatArray:
        """The CBF row's class-K function ``alpha(h_s)``, shape of ``h``; each method defines it."""
        raise NotImplementedError

    def _safe_terms(self, x: FloatArray) -> tuple[FloatArray, ...]:
        """``h_s``, ``L_f h_s``, ``L_g h_s`` at ``x`` (..., n): what :meth:`_cbf_entries` takes."""
        return lie_derivatives(self.system, self.spec.safe, x)

    def _cbf_entries(self, terms: tuple[FloatArray, ...]) -> tuple[FloatArray, FloatArray]:
        """The barrier row's input coefficients ``L_g h_s`` (..., m) and right-hand side ``-L_f h_s - alpha(h_s)``."""
        h, lf, lg = terms
        return lg, -lf - self.alpha_fn(h)

    def _build(self, x: FloatArray, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The CLF row ``L_g V u - delta <= -L_f V - c V`` and the barrier row from :meth:`_cbf_entries`."""
        m = self.system.m
        V, lf_v, lg_v = lie_derivatives(self.system, self.spec.goal, x)
        safe = self._safe_terms(x)
        A, b = self._constant_rows(x.shape[:-1])
        rv, rh = self._row_clf, self._row_cbf
        A[..., rv, :m] = lg_v
        b[..., rv] = -lf_v - self.params["c"] * V
        A[..., rh, :m], b[..., rh] = self._cbf_entries(safe)
        return self._reference_cost(x, m + 1), A, b
