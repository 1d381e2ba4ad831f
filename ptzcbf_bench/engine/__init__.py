"""Closed-loop engines: ``simulate`` (the generic loop, the reference), ``loop`` (all steps in one
numba call, kernels generated from the method's own build by ``codegen*``), ``batch`` (many
trajectories at once: the numpy reference and the compiled loop's lean runs), plus ``run`` (a scenario case as a
run), ``metrics`` and ``interop`` (python-control). Atomic files and tables are :mod:`ptzcbf_bench.model.io`."""

from typing import Any

from ptzcbf_bench.model.disturbance_kernels import DISTURBANCE_TRACERS


def _trace_disturbance(disturbance: Any, n: int) -> Any:
    """:func:`~ptzcbf_bench.engine.codegen_disturbance.traced_disturbance`, imported when first needed."""
    from ptzcbf_bench.engine.codegen_disturbance import traced_disturbance

    return traced_disturbance(disturbance, n)


if _trace_disturbance not in DISTURBANCE_TRACERS:
    DISTURBANCE_TRACERS.append(_trace_disturbance)
