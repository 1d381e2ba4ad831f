"""The viability ground truth: which states some admissible input can keep in S_s (SPEC "Viability").

:mod:`~ptzcbf_bench.viability.kernel` computes the viability kernel of ``S_s = {h_s <= 0}`` on a grid with
hj-reachability (optionally robust to the system's declared bounded disturbance), caches it on disk by content
and labels states ``avoidable`` / ``unavoidable`` / ``undecided``; :mod:`~ptzcbf_bench.viability.compare`
grades methods over the viable part of the initial set. jax is imported only when a kernel is computed.
"""

from __future__ import annotations

from ptzcbf_bench.viability.kernel import (
    AVOIDABLE,
    DEFAULT_POINTS,
    MAX_STATES,
    UNAVOIDABLE,
    UNDECIDED,
    GroundTruth,
    ViabilityKernel,
    ViabilitySettings,
    cache_dir,
    envelope_agreement,
    kernel_for_case,
    kernel_for_scenario,
    parse_box,
    parse_grid,
    spec_envelope,
)

__all__ = [
    "AVOIDABLE",
    "DEFAULT_POINTS",
    "MAX_STATES",
    "UNAVOIDABLE",
    "UNDECIDED",
    "GroundTruth",
    "ViabilityKernel",
    "ViabilitySettings",
    "cache_dir",
    "envelope_agreement",
    "kernel_for_case",
    "kernel_for_scenario",
    "parse_box",
    "parse_grid",
    "spec_envelope",
]
