"""The quadratic program a method builds and a solver solves.

Convention: minimise ``1/2 z^T H z + q^T z`` subject to ``A z <= b``. A row whose
``b`` entry is ``+inf`` is *inactive* (the method switched it off, e.g. the PT-ZCBF
stability row while the safety-priority switch is on). Keeping switched-off rows
in place keeps the QP's structure fixed over a run, which persistent solver
sessions need; every backend maps ``+inf`` to its own notion of "no bound".
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, as_float_array
from ptzcbf_bench.model.errors import InvalidArgument, NonFiniteError, ShapeError

__all__ = ["QP", "Residuals", "Tolerance", "residuals"]


class QP:
    """One strictly convex QP ``min 1/2 z'Hz + q'z  s.t.  A z <= b``.

    Parameters
    ----------
    H : array_like, shape (nz, nz)
        Symmetric positive definite cost matrix.
    q : array_like, shape (nz,)
        Linear cost.
    A : array_like, shape (nc, nz)
        Constraint matrix.
    b : array_like, shape (nc,)
        Right-hand side; ``+inf`` marks an inactive row, ``-inf`` and NaN are errors.
    var_names : sequence of str, length nz
        Names of the decision variables (``"u"``, ``"delta1"`` ...).
    row_names : sequence of str, length nc
        Names of the constraint rows (``"input_upper"``, ``"safety"`` ...).
    validate : bool, default True
        Check shapes, finiteness, symmetry and positive definiteness. Methods that
        have validated ``H`` once pass ``False`` on the per-step hot path.
    """

    __slots__ = ("A", "H", "b", "q", "row_names", "var_names")

    def __init__(
        self,
        H: FloatArray,
        q: FloatArray,
        A: FloatArray,
        b: FloatArray,
        var_names: Sequence[str],
        row_names: Sequence[str],
        *,
        validate: bool = True,
    ) -> None:
        if validate:
            H = as_float_array("H", H, (None, None))
            nz = H.shape[0]
            if H.shape != (nz, nz):
                raise ShapeError("H", H, f"expected a square matrix, got {H.shape}")
            q = as_float_array("q", q, (nz,))
            A = as_float_array("A", A, (None, nz))
            b = as_float_array("b", b, (A.shape[0],), finite=False)
            if np.any(np.isnan(b)) or np.any(b == -np.inf):
                raise NonFiniteError("b", b, "NaN or -inf in the right-hand side (only +inf is allowed)")
            if len(var_names) != nz:
                raise ShapeError("var_names", var_names, f"expected {nz} names")
            if len(row_names) != A.shape[0]:
                raise ShapeError("row_names", row_names, f"expected {A.shape[0]} names")
            check_positive_definite(H)
        self.H = H
        self.q = q
        self.A = A
        self.b = b
        self.var_names = tuple(var_names)
        self.row_names = tuple(row_names)

    @property
    def n_vars(self) -> int:
        """Number of decision variables ``nz``."""
        return int(self.H.shape[0])

    @property
    def n_rows(self) -> int:
        """Number of constraint rows ``nc`` (active or not)."""
        return int(self.A.shape[0])

    @property
    def active(self) -> np.ndarray:
        """Boolean mask, shape (nc,), of the rows that constrain (``b < inf``)."""
        return np.isfinite(self.b)

    def var_index(self, name: str) -> int:
        """Index of a decision variable by name."""
        try:
            return self.var_names.index(name)
        except ValueError:
            raise InvalidArgument("name", name, f"no such variable; have {self.var_names}") from None

    def row_index(self, name: str) -> int:
        """Index of a constraint row by name."""
        try:
            return self.row_names.index(name)
        except ValueError:
            raise InvalidArgument("name", name, f"no such row; have {self.row_names}") from None

    def copy(self) -> QP:
        """Deep copy (arrays copied), e.g. for recording."""
        return QP(
            self.H.copy(),
            self.q.copy(),
            self.A.copy(),
            self.b.copy(),
            self.var_names,
            self.row_names,
            validate=False,
        )

    def __repr__(self) -> str:
        return f"QP(n_vars={self.n_vars}, n_rows={self.n_rows}, vars={self.var_names}, rows={self.row_names})"


def check_positive_definite(H: FloatArray, name: str = "H") -> None:
    """Raise :class:`InvalidArgument` unless ``H`` is symmetric positive definite."""
    if not np.allclose(H, H.T, rtol=1e-12, atol=1e-14 * max(1.0, float(np.abs(H).max(initial=0.0)))):
        raise InvalidArgument(name, H, "cost matrix is not symmetric")
    try:
        np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        eig = float(np.linalg.eigvalsh(H).min())
        raise InvalidArgument(
            name, H, f"cost matrix is not positive definite (smallest eigenvalue {eig:.3g})"
        ) from None


@dataclass(frozen=True)
class Tolerance:
    """Tolerances of the independent solution check (relative, per row).

    A row's violation is divided by ``1 + max(|b_i|, |A_i| |z|)``; the dual residual
    by ``1 + max(|Hz|, |q|, |A^T y|)``; the gap by ``1 + max(|z'Hz|, |q'z|, |b'y|)``.
    The default 1e-5 is looser than the "matched" solver settings (1e-6), so a
    solver meeting its own tolerance passes, and tight enough that OSQP's shipped
    1e-3 does not on the ACC input row.
    """

    primal: float = 1e-5
    dual: float = 1e-5
    gap: float = 1e-5


@dataclass(frozen=True)
class Residuals:
    """Result of checking a candidate solution, independently of the solver.

    Attributes
    ----------
    primal : float
        Largest absolute row violation ``max(A z - b, 0)`` over active rows.
    primal_rel : float
        Largest scaled row violation (see :class:`Tolerance`).
    dual : float
        ``||H z + q + A^T y||_inf`` (NaN when no duals were given).
    dual_rel : float
        Scaled dual residual (NaN when no duals were given).
    gap : float
        ``|z'Hz + q'z + b'y|`` (NaN when no duals were given).
    gap_rel : float
        Scaled duality gap.
    dual_sign : float
        ``max(-y, 0)``: how negative the multipliers are (NaN without duals).
    passed : bool
        All scaled residuals within tolerance and ``z`` finite.
    """

    primal: float
    primal_rel: float
    dual: float
    dual_rel: float
    gap: float
    gap_rel: float
    dual_sign: float
    passed: bool


_DEFAULT_TOL = Tolerance()
_NAN = float("nan")
_FAILED = Residuals(_NAN, _NAN, _NAN, _NAN, _NAN, _NAN, _NAN, False)


@functools.cache
def _kernel() -> Any:
    """The compiled check (numba), or ``False`` when numba is unavailable (numpy path then)."""
    try:
        from ptzcbf_bench.model._kernels import residuals_kernel
    except ImportError:  # numba missing or broken: the numpy path gives the same numbers
        return False
    return residuals_kernel


def residuals(qp: QP, z: FloatArray, y: FloatArray | None = None, tol: Tolerance | None = None) -> Residuals:
    """Check ``z`` (and duals ``y``, shape (nc,)) against ``qp``: see :class:`Residuals`.

    Runs a compiled kernel (numba) when available — the check is on every control
    step, and at n = 3, m = 4 numpy's per-call cost is ~10x the arithmetic — and the
    numpy reference implementation otherwise; tests hold the two equal.
    """
    tol = tol or _DEFAULT_TOL
    if z.shape != (qp.n_vars,) or (y is not None and y.shape != (qp.n_rows,)):
        return _FAILED
    kernel = _kernel()
    if kernel is False:
        return _residuals_numpy(qp, z, y, tol)
    use_y = y is not None
    out = kernel(qp.H, qp.q, qp.A, qp.b, z, y if use_y else z, use_y, np.empty(8), np.empty(qp.n_vars)).tolist()
    return _verdict(out, use_y, tol)


def _verdict(out: Sequence[float], use_y: bool, tol: Tolerance) -> Residuals:
    """:class:`Residuals` of the kernel's eight numbers (``out[0]`` NaN: non-finite ``z``; ``out[2]`` NaN with
    ``use_y``: a non-finite multiplier on an active row)."""
    r_p, r_p_rel, r_d, d_rel, r_g, g_rel, neg, neg_rel = out
    if r_p != r_p:
        return _FAILED
    passed = r_p_rel <= tol.primal
    if not use_y:
        return Residuals(r_p, r_p_rel, _NAN, _NAN, _NAN, _NAN, _NAN, passed)
    if r_d != r_d:
        return Residuals(r_p, r_p_rel, _NAN, _NAN, _NAN, _NAN, _NAN, False)
    passed = passed and d_rel <= tol.dual and g_rel <= tol.gap and neg_rel <= tol.dual
    return Residuals(r_p, r_p_rel, r_d, d_rel, r_g, g_rel, neg, passed)


def _residuals_numpy(qp: QP, z: FloatArray, y: FloatArray | None, tol: Tolerance) -> Residuals:
    """:func:`residuals` with numpy (the reference the kernel is tested against)."""
    if not np.all(np.isfinite(z)):
        return _FAILED
    act = np.isfinite(qp.b)
    A = qp.A[act]
    b = qp.b[act]
    viol = np.maximum(A @ z - b, 0.0)
    scale = 1.0 + np.maximum(np.abs(b), np.abs(A) @ np.abs(z))
    r_p = float(viol.max(initial=0.0))
    r_p_rel = float((viol / scale).max(initial=0.0))
    if y is None or not np.all(np.isfinite(y[act])):
        return _verdict((r_p, r_p_rel, *(_NAN,) * 6), y is not None, tol)
    ya = y[act]
    Hz = qp.H @ z
    ATy = A.T @ ya
    r_d = float(np.abs(Hz + qp.q + ATy).max(initial=0.0))
    d_scale = 1.0 + max(
        float(np.abs(Hz).max(initial=0.0)),
        float(np.abs(qp.q).max(initial=0.0)),
        float(np.abs(ATy).max(initial=0.0)),
    )
    zHz = float(z @ Hz)
    qz = float(qp.q @ z)
    by = float(b @ ya)
    r_g = abs(zHz + qz + by)
    g_scale = 1.0 + max(abs(zHz), abs(qz), abs(by))
    neg = float(np.maximum(-ya, 0.0).max(initial=0.0))
    return _verdict((r_p, r_p_rel, r_d, r_d / d_scale, r_g, r_g / g_scale, neg, neg / d_scale), True, tol)


class QPBatch:
    """``B`` QPs of one structure: ``H`` shared, ``q``, ``A``, ``b`` per member.

    Attributes
    ----------
    H : ndarray, shape (nz, nz)
    q : ndarray, shape (B, nz)
    A : ndarray, shape (B, nc, nz)
    b : ndarray, shape (B, nc)
    """

    __slots__ = ("A", "H", "b", "q", "row_names", "var_names")

    def __init__(
        self,
        H: FloatArray,
        q: FloatArray,
        A: FloatArray,
        b: FloatArray,
        var_names: Sequence[str],
        row_names: Sequence[str],
    ) -> None:
        self.H, self.q, self.A, self.b = H, q, A, b
        self.var_names = tuple(var_names)
        self.row_names = tuple(row_names)

    def __len__(self) -> int:
        return int(self.b.shape[0])

    def __getitem__(self, i: int) -> QP:
        return QP(self.H, self.q[i], self.A[i], self.b[i], self.var_names, self.row_names, validate=False)
