"""QP-level scaling: solve an equivalent, better-scaled QP and map the answer back exactly.

The ACC PT-ZCBF QP is badly scaled (``u`` in newtons up to 4047 N with weight 7.3e-7 next to slack
weights 100 and 400; the stability row's ``b`` reaches 1e4-1e5, its multiplier 1e6-1e7). With
``z = D z~`` (``D = diag(d) > 0``), row factors ``E = diag(e) > 0`` and an objective factor ``c > 0``,
``min 1/2 z'Hz + q'z  s.t.  A z <= b`` becomes

    ``min 1/2 z~'(c D H D) z~ + (c D q)'z~   s.t.   (E A D) z~ <= E b``,

with the same solutions ``z = D z~`` and multipliers ``y = E y~ / c`` (from the KKT conditions;
``+inf`` rows stay ``+inf``). With ``pow2=True`` every factor is a power of two, so scaling and
mapping back are exact in binary floating point. The answer is always checked on the ORIGINAL QP.

Factors (each optional):

- ``var_scale="bounds"``: ``d_j`` = the largest ``|b_i / A_ij|`` over the active rows that bound
  ``z_j`` alone (the ACC input is normalised by ``u_max``), else 1; ``"hessian"``: ``d_j = 1/sqrt(H_jj)``.
- ``row_scale="norm"``: ``e_i = 1 / ||(A D)_i||_inf`` (rows of zeros keep 1).
- ``cost_scale="auto"``: ``c = 1 / max(1, max_i y_i)``, ``y_i = |b~_i| min_j H~_jj / A~_ij^2`` over the
  active rows: the multiplier row ``i`` would need if its cheapest variable alone satisfied it.

An array (``d``, ``e``) or a float (``c``) sets a factor directly.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, as_float_array
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP, Tolerance
from ptzcbf_bench.model.solution import Solution, finalize
from ptzcbf_bench.model.solver import RawResult, SolverBackend

__all__ = ["PRESETS", "ScaledBackend", "Scaling", "scale_qp", "scaling_preset", "unscale"]

VarScale = str | FloatArray | None
CostScale = str | float | None


def _pow2(v: FloatArray) -> FloatArray:
    return np.asarray(np.exp2(np.round(np.log2(v))), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Scaling:
    """How to scale a QP (see the module docstring).

    Parameters
    ----------
    var_scale : {None, "bounds", "hessian"} or array (nz,)
    row_scale : {None, "norm"} or array (nc,)
    cost_scale : {None, "auto"} or float
    pow2 : bool, default True
        Round every factor to a power of two (exact scaling).
    name : str
        Label in results (``"inputs"``).
    """

    var_scale: VarScale = None
    row_scale: VarScale = None
    cost_scale: CostScale = None
    pow2: bool = True
    name: str = "custom"

    def __post_init__(self) -> None:
        for arg, value, words in (
            ("var_scale", self.var_scale, ("bounds", "hessian")),
            ("row_scale", self.row_scale, ("norm",)),
            ("cost_scale", self.cost_scale, ("auto",)),
        ):
            if isinstance(value, str):
                if value not in words:
                    raise InvalidArgument(arg, value, f"expected one of {list(words)}, an array or None")
            elif value is not None:
                arr = as_float_array(arg, value)
                if np.any(arr <= 0):
                    raise InvalidArgument(arg, value, "scale factors must be > 0")

    @property
    def identity(self) -> bool:
        """True when no factor is set (the QP passes through unchanged)."""
        return self.var_scale is None and self.row_scale is None and self.cost_scale is None

    def factors(self, qp: QP) -> tuple[FloatArray, FloatArray, float]:
        """``(d (nz,), e (nc,), c)`` for ``qp``."""
        nz, nc = qp.n_vars, qp.n_rows
        act = qp.active
        if isinstance(self.var_scale, str):
            d = bound_scale(qp) if self.var_scale == "bounds" else 1.0 / np.sqrt(np.diag(qp.H))
        elif self.var_scale is not None:
            d = as_float_array("var_scale", self.var_scale, (nz,)).copy()
        else:
            d = np.ones(nz)
        if self.pow2:
            d = _pow2(d)
        AD = qp.A * d
        if isinstance(self.row_scale, str):
            norms = np.abs(AD).max(axis=1, initial=0.0)
            e = 1.0 / np.where(norms > 0, norms, 1.0)
        elif self.row_scale is not None:
            e = as_float_array("row_scale", self.row_scale, (nc,)).copy()
        else:
            e = np.ones(nc)
        if self.pow2:
            e = _pow2(e)
        c = 1.0
        if isinstance(self.cost_scale, str):
            A_t = AD[act] * e[act, None]
            b_t = np.abs(qp.b[act] * e[act])
            h_t = np.diag(qp.H) * d * d
            A2 = A_t * A_t
            with np.errstate(divide="ignore"):
                cost = np.where(A2 > 0, h_t / np.where(A2 > 0, A2, 1.0), np.inf).min(axis=1, initial=np.inf)
            y_est = b_t * cost
            y_max = float(np.max(y_est[np.isfinite(y_est)], initial=0.0))
            c = 1.0 / max(1.0, y_max)
        elif self.cost_scale is not None:
            c = float(self.cost_scale)
        if self.pow2:
            c = float(np.exp2(np.round(np.log2(c))))
        return d, e, c


def bound_scale(qp: QP) -> FloatArray:
    """Per variable the largest ``|b_i / A_ij|`` over active rows bounding it alone, else 1."""
    A = qp.A
    nonzero = A != 0
    single = qp.active & (nonzero.sum(axis=1) == 1)
    rows = np.flatnonzero(single)
    cols = nonzero[rows].argmax(axis=1)
    bound = np.zeros(qp.n_vars)
    np.maximum.at(bound, cols, np.abs(qp.b[rows] / A[rows, cols]))
    return np.where(bound > 0, bound, 1.0)


PRESETS: dict[str, Scaling] = {
    "none": Scaling(name="none"),
    "inputs": Scaling(var_scale="bounds", name="inputs"),
    "rows": Scaling(row_scale="norm", name="rows"),
    "cost": Scaling(cost_scale="auto", name="cost"),
    "inputs+cost": Scaling(var_scale="bounds", cost_scale="auto", name="inputs+cost"),
    "full": Scaling(var_scale="bounds", row_scale="norm", cost_scale="auto", name="full"),
}
"""Named scalings (the CLI's ``--scaling``)."""


def scaling_preset(name: str, arg: str = "--scaling") -> Scaling:
    """The preset called ``name``; :class:`InvalidArgument` naming ``arg`` otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise InvalidArgument(arg, name, f"unknown scaling; expected one of {list(PRESETS)}") from None


def scale_qp(qp: QP, d: FloatArray, e: FloatArray, c: float) -> QP:
    """The scaled QP ``(c D H D, c D q, E A D, E b)``, same names."""
    H = c * (d[:, None] * qp.H * d[None, :])
    return QP(H, c * d * qp.q, e[:, None] * qp.A * d[None, :], e * qp.b, qp.var_names, qp.row_names, validate=False)


def unscale(
    z_t: FloatArray | None, y_t: FloatArray | None, d: FloatArray, e: FloatArray, c: float
) -> tuple[FloatArray | None, FloatArray | None]:
    """Map a scaled answer back: ``z = D z~``, ``y = E y~ / c``."""
    z = None if z_t is None else d * z_t
    y = None if y_t is None else e * y_t / c
    return z, y


class ScaledBackend(SolverBackend):
    """Any backend on the scaled QP; the answer mapped back and checked on the original.

    Parameters
    ----------
    inner : SolverBackend
        The backend that solves the scaled QP (its session, settings and warm start are its own).
    scaling : Scaling or str, optional
        A :class:`Scaling` or a preset name; default: built from the keywords below.
    var_scale, row_scale, cost_scale, pow2
        See :class:`Scaling` (used when ``scaling`` is not given).
    tolerance : Tolerance, optional
        Of the check on the original QP (default: the inner backend's).

    The Solution keeps the inner solver's name, version, claim, raw status, iterations and times;
    the transform's own time is kept apart in ``extras["scale_time_s"]``, with the scaling name,
    the factors and whether the inner check (on the scaled QP) passed.
    """

    name: ClassVar[str] = "scaled"
    module: ClassVar[str] = "numpy"
    distribution: ClassVar[str] = "numpy"
    known_settings: ClassVar[frozenset[str] | None] = frozenset()

    def __init__(
        self,
        inner: SolverBackend,
        scaling: Scaling | str | None = None,
        *,
        var_scale: VarScale = None,
        row_scale: VarScale = None,
        cost_scale: CostScale = None,
        pow2: bool = True,
        tolerance: Tolerance | None = None,
    ) -> None:
        if not isinstance(inner, SolverBackend):
            raise InvalidArgument("inner", inner, "expected a SolverBackend instance")
        if isinstance(inner, ScaledBackend):
            raise InvalidArgument("inner", inner, "already scaled; compose the factors in one Scaling instead")
        profile = inner.profile if inner.profile in self.profiles else "default"
        super().__init__(None, profile=profile, warm_start=inner.warm_start, tolerance=tolerance or inner.tolerance)
        if isinstance(scaling, str):
            scaling = scaling_preset(scaling, "scaling")
        elif scaling is None:
            scaling = Scaling(var_scale, row_scale, cost_scale, pow2)
        self.inner = inner
        self.scaling = scaling
        self.version = inner.version
        self.settings = dict(inner.settings)
        self.last_factors: tuple[FloatArray, FloatArray, float] | None = None

    @property
    def label(self) -> str:
        """``"<inner name>+<scaling name>"``."""
        return f"{self.inner.name}+{self.scaling.name}"

    def solve(self, qp: QP) -> Solution:
        """Scale, solve with the inner backend, map back, check on ``qp`` itself."""
        t0 = time.perf_counter_ns()
        d, e, c = self.scaling.factors(qp)
        scaled = scale_qp(qp, d, e, c)
        t1 = time.perf_counter_ns()
        inner_sol = self.inner.solve(scaled)
        z_t = inner_sol.z if np.all(np.isfinite(inner_sol.z)) else None
        z, y = unscale(z_t, inner_sol.y, d, e, c)
        self.last_factors = (d, e, c)
        sol = finalize(
            qp,
            z,
            y,
            inner_sol.claimed,
            inner_sol.raw_status,
            iterations=inner_sol.iterations,
            build_time_s=inner_sol.build_time_s,
            solve_time_s=inner_sol.solve_time_s,
            solver=inner_sol.solver,
            solver_version=inner_sol.solver_version,
            tol=self.tolerance,
        )
        sol.extras.update(inner_sol.extras)
        sol.extras.update(
            scaling=self.scaling.name,
            var_scale=d.tolist(),
            row_scale=e.tolist(),
            cost_scale=c,
            scaled_check_passed=inner_sol.found,
            scale_time_s=(t1 - t0) * 1e-9,
        )
        self.n_setups = self.inner.n_setups
        return sol

    def reset(self) -> None:
        """Forget both sessions (the next solve sets the inner solver up from scratch)."""
        super().reset()
        self.inner.reset()

    def _setup(self, qp: QP) -> None:  # pragma: no cover - never called
        raise NotImplementedError

    def _solve(self, qp: QP) -> RawResult:  # pragma: no cover - never called
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"ScaledBackend({self.inner!r}, scaling={self.scaling.name!r})"
