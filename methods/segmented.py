"""Waypoint tasks (the seed's Fig. 1): a sequence of goal sets with deadlines, one base method.

A :class:`SegmentedSpec` holds a goal ``h_g^k`` and duration ``T_k`` per segment (one safe set and
input set); the method ``segmented`` returns, at ``(x, t)``, the QP of any registered base method
built on the active segment's spec at the segment-local time ``t - t_k`` (so PT-ZCBF's gain restarts
at every waypoint). Switching is by time only; every segment's QP has the same variables, rows and
``H``. A plain method sees an ordinary :class:`Spec`: the last goal and the total time ``T = sum T_k``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.rows import Switched
from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["Segment", "SegmentedMethod", "SegmentedSpec", "segment_report"]


@dataclass(frozen=True)
class Segment:
    """One waypoint: reach ``{goal <= 0}`` within ``T`` seconds of the segment's start."""

    goal: SetFunction
    T: float
    name: str = ""


@dataclass(frozen=True)
class SegmentedSpec(Spec):
    """A :class:`Spec` with a sequence of goal segments (build it with :meth:`from_segments`)."""

    segments: tuple[Segment, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.segments:
            raise InvalidArgument("segments", self.segments, "need at least one segment")
        for k, seg in enumerate(self.segments):
            positive_float(f"segments[{k}].T", seg.T)

    @classmethod
    def from_segments(
        cls, segments: tuple[Segment, ...], safe: SetFunction, inputs: InputSet, extras: dict[str, float] | None = None
    ) -> SegmentedSpec:
        """``goal`` = the last segment's, ``T`` = the total time."""
        segs = tuple(segments)
        if not segs:
            raise InvalidArgument("segments", segs, "need at least one segment")
        total = float(sum(s.T for s in segs))
        return cls(segs[-1].goal, safe, inputs, total, dict(extras or {}), segs)

    @property
    def starts(self) -> FloatArray:
        """Segment start times ``t_k`` (s), shape (K,)."""
        return np.concatenate([[0.0], np.cumsum([s.T for s in self.segments])[:-1]])

    def segment_at(self, t: FloatArray) -> tuple[np.ndarray, FloatArray]:
        """Active segment index and segment-local time for ``t`` (...); within ``1e-9 T`` of a boundary: the later."""
        t = np.asarray(t, dtype=np.float64)
        starts = self.starts
        idx = np.searchsorted(starts[1:], t + 1e-9 * self.T, side="right")
        local = np.maximum(t - starts[idx], 0.0)
        return idx, local

    def segment_spec(self, k: int) -> Spec:
        """Segment ``k``'s ordinary spec (its goal and ``T_k``; the common safe and input sets)."""
        seg = self.segments[k]
        return Spec(seg.goal, self.safe, self.inputs, seg.T, dict(self.extras))


class SegmentedMethod(Method):
    """Any base method, per waypoint segment, with the time reset per segment (see the module).

    Parameters
    ----------
    base : str, default "pt_zcbf"
        Registry name of the base method.
    method_params : mapping, default {}
        A scenario's per-method table (``{"*": {...}, "pt_zcbf": {...}, ...}``, the
        :attr:`Case.method_params` convention): the base gets ``{**table["*"], **table[base]}``
        restricted to its own parameters.
    base_params : mapping, default {}
        Parameters for the base method on top of ``method_params`` (all must be known to it).
    """

    name: ClassVar[str] = "segmented"
    defaults: ClassVar[dict[str, Any]] = {"base": "pt_zcbf", "method_params": {}, "base_params": {}}

    @classmethod
    def not_applicable(cls, system: ControlAffineSystem, spec: Spec) -> str | None:
        if not isinstance(spec, SegmentedSpec):
            return (
                "segmented needs a SegmentedSpec (goal segments with deadlines), e.g. scenario fig1_single_integrator"
            )
        return None

    def _validate_params(self) -> None:
        from ptzcbf_bench.model.registry import registry

        p = self.params
        base = p["base"]
        if not isinstance(base, str) or base == self.name:
            raise InvalidArgument("base", base, "expected the registry name of another method")
        base_cls = registry().method(base)
        table = p["method_params"]
        extra = p["base_params"]
        if not isinstance(table, Mapping) or not isinstance(extra, Mapping):
            raise InvalidArgument("method_params", table, "method_params and base_params must be mappings")
        known = set(getattr(base_cls, "defaults", {}))
        merged = {**dict(table.get("*", {})), **dict(table.get(base, {}))}
        params = {k: v for k, v in merged.items() if k in known}
        params.update(extra)
        spec: SegmentedSpec = self.spec  # type: ignore[assignment]  # checked by not_applicable
        self.bases: list[Method] = [
            base_cls(self.system, spec.segment_spec(k), **params) for k in range(len(spec.segments))
        ]
        first = self.bases[0]
        for k, other in enumerate(self.bases[1:], start=1):
            if (
                other.var_names != first.var_names
                or other.row_names != first.row_names
                or not np.array_equal(other.cost_matrix(), first.cost_matrix())
            ):
                raise InvalidArgument(
                    "base", base, f"segment {k}'s QP structure differs from segment 0's: it must be fixed over a run"
                )
        p["base_params"] = dict(first.params)

    def _var_names(self) -> tuple[str, ...]:
        return self.bases[0].var_names

    def _row_names(self) -> tuple[str, ...]:
        return self.bases[0].row_names

    def cost_matrix(self) -> FloatArray:
        return self.bases[0].cost_matrix()

    def describe(self) -> dict[str, Any]:
        return {"method": self.name, "base": self.params["base"], "base_params": self.params["base_params"]}

    def row_meanings(self) -> Switched | None:
        """The active segment's base declarations, read at segment-local time (:meth:`SegmentedSpec.segment_at`)."""
        spec: SegmentedSpec = self.spec  # type: ignore[assignment]
        cases = []
        for base in self.bases:
            rows = base.row_meanings()
            if rows is None or isinstance(rows, Switched):
                return None
            cases.append((base.spec, rows))

        def select(t: float) -> tuple[int, float]:
            k, local = spec.segment_at(np.asarray(t, dtype=np.float64))
            return int(k), float(local)

        return Switched(select, tuple(cases))

    def _build(self, x: FloatArray, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Each segment's base QP at its local time; the active one (as :meth:`SegmentedSpec.segment_at`) by where."""
        spec: SegmentedSpec = self.spec  # type: ignore[assignment]
        starts = spec.starts
        t = np.asarray(t, dtype=np.float64)
        tt = t + 1e-9 * spec.T
        q, A, b = self.bases[0]._build(x, np.maximum(t - starts[0], 0.0))
        for k in range(1, len(self.bases)):
            on = tt >= starts[k]
            qk, Ak, bk = self.bases[k]._build(x, np.maximum(t - starts[k], 0.0))
            q = np.where(on[..., None], qk, q)
            A = np.where(on[..., None, None], Ak, A)
            b = np.where(on[..., None], bk, b)
        return q, A, b


def segment_report(t: FloatArray, x: FloatArray, spec: SegmentedSpec) -> list[dict[str, Any]]:
    """Per segment: its window, the first time inside its goal, and whether that was by the deadline.

    Parameters
    ----------
    t : ndarray, shape (K+1,)
    x : ndarray, shape (K+1, n)

    Returns
    -------
    list of dict
        ``segment``, ``start_s``, ``deadline_s``, ``entry_time_s`` (first sample in
        ``[start, deadline]`` with ``h_g^k <= 0``; NaN if none), ``met`` (entered by the
        deadline), ``h_g_at_deadline`` (at the last sample ``<= deadline``).
    """
    out = []
    for k, (seg, start) in enumerate(zip(spec.segments, spec.starts, strict=True)):
        deadline = start + seg.T
        hg = np.asarray(seg.goal.value(x))
        win = (t >= start - 1e-9) & (t <= deadline + 1e-9)
        inside = np.flatnonzero(win & (hg <= 0.0))
        last = np.flatnonzero(t <= deadline + 1e-9)
        out.append(
            {
                "segment": seg.name or f"G{k + 1}",
                "start_s": float(start),
                "deadline_s": float(deadline),
                "entry_time_s": float(t[inside[0]]) if inside.size else float("nan"),
                "met": bool(inside.size),
                "h_g_at_deadline": float(hg[last[-1]]) if last.size else float("nan"),
            }
        )
    return out
