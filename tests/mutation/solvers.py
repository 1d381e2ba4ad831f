"""Solver mutants: the built-in quadprog backend with ONE seeded fault each, and a correct twin of each.

Written as a third party writes a solver plugin: subclass the public built-in
:class:`~ptzcbf_bench.solvers.quadprog_.QuadprogBackend` (``module``/``distribution`` are
inherited, the registry validates them), override ``_solve`` — the backend's own answer before
the framework's independent check (:func:`ptzcbf_bench.model.solution.finalize`) sees it — and
give the class its own registry ``name``.

As for the methods, the fault is a class attribute and the twin is the same code path with the
neutral value (``EPS = 0.0``, ``FRACTION = 0.0``, ``DUAL_SIGN = 1.0``): the twin's answers are
bit-identical to quadprog's.
"""

from __future__ import annotations

import dataclasses
import zlib
from typing import ClassVar

import numpy as np

from ptzcbf_bench import QP, Status
from ptzcbf_bench.solvers.base import RawResult
from ptzcbf_bench.solvers.quadprog_ import QuadprogBackend

__all__ = [
    "FalseInfeasible",
    "FalseInfeasibleTwin",
    "FlippedDuals",
    "FlippedDualsTwin",
    "IntermittentPerturbed",
    "IntermittentPerturbedTwin",
    "PerturbedAnswer",
    "PerturbedAnswerTwin",
    "qp_digest",
]


def qp_digest(qp: QP) -> int:
    """A deterministic 32-bit hash of the QP's data (``q``, ``A``, ``b``): the same QP, the same value."""
    data = b"".join(np.ascontiguousarray(a, dtype=np.float64).tobytes() for a in (qp.q, qp.A, qp.b))
    return zlib.crc32(data)


class PerturbedAnswer(QuadprogBackend):
    """Fault: every primal answer is off by ``EPS`` in every coordinate (``z + 1e-3``), claimed optimal."""

    name: ClassVar[str] = "mut_z_perturbed"
    EPS: ClassVar[float] = 1e-3

    def _solve(self, qp: QP) -> RawResult:
        raw = super()._solve(qp)
        if raw.z is None:
            return raw
        return dataclasses.replace(raw, z=raw.z + self.EPS)


class PerturbedAnswerTwin(PerturbedAnswer):
    name: ClassVar[str] = "twin_z_perturbed"
    EPS: ClassVar[float] = 0.0


class FalseInfeasible(QuadprogBackend):
    """Fault: claims ``primal_infeasible`` on a deterministic ``FRACTION`` of QPs (by :func:`qp_digest`)."""

    name: ClassVar[str] = "mut_false_infeasible"
    FRACTION: ClassVar[float] = 0.1

    def _solve(self, qp: QP) -> RawResult:
        if qp_digest(qp) % 1000 < self.FRACTION * 1000:
            return RawResult(None, None, Status.PRIMAL_INFEASIBLE, "mutant: false infeasibility")
        return super()._solve(qp)


class FalseInfeasibleTwin(FalseInfeasible):
    name: ClassVar[str] = "twin_false_infeasible"
    FRACTION: ClassVar[float] = 0.0


class FlippedDuals(QuadprogBackend):
    """Fault: the multipliers come back with the wrong sign (``y -> -y``), the primal answer is right."""

    name: ClassVar[str] = "mut_duals_flipped"
    DUAL_SIGN: ClassVar[float] = -1.0

    def _solve(self, qp: QP) -> RawResult:
        raw = super()._solve(qp)
        if raw.y is None:
            return raw
        return dataclasses.replace(raw, y=self.DUAL_SIGN * raw.y)


class FlippedDualsTwin(FlippedDuals):
    name: ClassVar[str] = "twin_duals_flipped"
    DUAL_SIGN: ClassVar[float] = 1.0


class IntermittentPerturbed(QuadprogBackend):
    """Fault: on a deterministic ``FRACTION`` of QPs (by :func:`qp_digest`) the answer is ``z + EPS``."""

    name: ClassVar[str] = "mut_z_intermittent"
    FRACTION: ClassVar[float] = 0.05
    EPS: ClassVar[float] = 1e-3

    def _solve(self, qp: QP) -> RawResult:
        raw = super()._solve(qp)
        if raw.z is None or qp_digest(qp) % 1000 >= self.FRACTION * 1000:
            return raw
        return dataclasses.replace(raw, z=raw.z + self.EPS)


class IntermittentPerturbedTwin(IntermittentPerturbed):
    name: ClassVar[str] = "twin_z_intermittent"
    FRACTION: ClassVar[float] = 0.0
