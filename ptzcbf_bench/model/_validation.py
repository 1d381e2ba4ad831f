"""Small argument checks shared by the data model (they raise typed errors)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ptzcbf_bench.model.errors import InvalidArgument, NonFiniteError, ShapeError

FloatArray = NDArray[np.float64]


def as_float_array(
    name: str, value: Any, shape: tuple[int | None, ...] | None = None, *, finite: bool = True
) -> FloatArray:
    """Convert ``value`` to a float64 array and check its shape and finiteness.

    ``None`` in ``shape`` matches any length on that axis.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidArgument(name, value, f"not convertible to a float array ({exc})") from None
    if shape is not None:
        ok = arr.ndim == len(shape) and all(
            want is None or have == want for have, want in zip(arr.shape, shape, strict=False)
        )
        if not ok:
            want_txt = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
            raise ShapeError(name, value, f"expected shape {want_txt}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise NonFiniteError(name, value, "contains NaN or inf")
    return arr


def refuse_unknown(params: Mapping[str, Any], known: Mapping[str, Any], what: str) -> None:
    """Raise InvalidArgument naming the first of ``params`` not in ``known`` (``what``: ``"method 'x'"``)."""
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise InvalidArgument(unknown[0], params[unknown[0]], f"unknown parameter of {what}; known: {sorted(known)}")


def positive_float(name: str, value: Any, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float that is finite and > 0 (or >= 0); text and bools are refused."""
    v = _number(name, value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidArgument(name, value, f"expected a finite number {bound}")
    return v


def finite_float(name: str, value: Any) -> float:
    """Return ``value`` as a finite float; text and bools are refused."""
    v = _number(name, value)
    if not np.isfinite(v):
        raise InvalidArgument(name, value, "expected a finite number")
    return v


def _number(name: str, value: Any) -> float:
    """``float(value)`` for a real number; text (``"0.01"``), bools and the rest raise InvalidArgument."""
    if isinstance(value, str | bytes | bool | np.bool_):
        raise InvalidArgument(name, value, f"expected a number, got {type(value).__name__}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InvalidArgument(name, value, f"expected a number, got {type(value).__name__}") from None
