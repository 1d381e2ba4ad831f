"""Disturbances' compiled twins (re-exported by :mod:`ptzcbf_bench.model.kernels`)."""

from __future__ import annotations

import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from ptzcbf_bench.model._validation import FloatArray

__all__ = ["DISTURBANCE_TRACERS", "DisturbanceKernel", "disturbance_kernel", "with_kernel"]


@dataclass(frozen=True)
class DisturbanceKernel:
    """A disturbance's compiled twin (numba), carried as its ``kernel`` attribute (:func:`with_kernel`).

    The compiled loop uses it in the plant step after comparing it with the Python path bit for bit.

    Attributes
    ----------
    name : str
        Label recorded in ``meta["engine"]``.
    d : callable
        ``d(t, x (n,), dp, out (n,))`` writes ``disturbance(t, x)`` at one state (every
        entry, zeros too), with the same arithmetic; ``t`` in seconds.
    dp : ndarray of float64
        The disturbance's parameters as ``d`` reads them.
    """

    name: str
    d: Callable[..., None]
    dp: FloatArray


_D = TypeVar("_D")


def with_kernel(disturbance: _D, kernel: DisturbanceKernel | Callable[[], DisturbanceKernel | str]) -> _D:
    """Give ``disturbance`` (a function ``d(t, x)``) its compiled twin as ``.kernel``; return it.

    ``kernel``: the :class:`DisturbanceKernel`, or a function of no arguments returning it (or why there is
    none), called only when an engine wants it (building a case imports no numba).
    """
    disturbance.kernel = kernel  # type: ignore[attr-defined]
    return disturbance


DISTURBANCE_TRACERS: list[Callable[[Any, int], DisturbanceKernel | str]] = []
"""Functions ``(disturbance, n) -> DisturbanceKernel | reason`` generating the twin of a disturbance
without one (:mod:`ptzcbf_bench.engine` registers its tracer, ``engine/codegen_disturbance.py``)."""

_TRACED: weakref.WeakKeyDictionary[Any, dict[int, DisturbanceKernel | str]] = weakref.WeakKeyDictionary()


def disturbance_kernel(disturbance: Any, n: int | None = None) -> DisturbanceKernel | str:
    """The :class:`DisturbanceKernel` a disturbance carries (its ``kernel``), or why there is none.

    Without one, and given the state size ``n``, the first of :data:`DISTURBANCE_TRACERS` generates it
    (once per disturbance object and ``n``).
    """
    kern = getattr(disturbance, "kernel", None)
    if kern is None:
        if n is None or not DISTURBANCE_TRACERS:
            return "the disturbance has no compiled kernel"
        return _traced(disturbance, int(n))
    if callable(kern) and not isinstance(kern, DisturbanceKernel):
        try:
            kern = kern()
        except Exception as exc:  # noqa: BLE001 - a plugin's hook: the Python plant instead
            return f"the disturbance's kernel hook raised {exc!r}"
    if isinstance(kern, DisturbanceKernel | str):
        return kern
    return f"the disturbance's kernel is a {type(kern).__name__}, not a DisturbanceKernel"


def _traced(disturbance: Any, n: int) -> DisturbanceKernel | str:
    """:data:`DISTURBANCE_TRACERS`' kernel of ``disturbance`` for ``n`` states, generated once per object."""
    try:
        seen = _TRACED.setdefault(disturbance, {})
    except TypeError:  # not weakly referenceable: generated every time
        seen = {}
    if n not in seen:
        try:
            seen[n] = DISTURBANCE_TRACERS[0](disturbance, n)
        except Exception as exc:  # noqa: BLE001 - tracing user code must never break a run
            seen[n] = f"generating the disturbance's kernel raised {exc!r}"
    return seen[n]
