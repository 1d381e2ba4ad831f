"""The viability ground truth: which states some admissible input can keep in S_s (issue 29, SPEC "Viability").

A layer below ``verify`` and above ``engine``: :mod:`~ptzcbf_bench.viability.kernel` computes the viability
kernel of ``S_s = {h_s <= 0}`` on a grid over a state box with hj-reachability (from the system's ``f``,
``g``, the spec's input box and ``h_s``; optionally robust to the system's declared bounded disturbance),
caches it on disk by content, and labels states ``avoidable`` / ``unavoidable`` / ``undecided`` with their
value and margin; :mod:`~ptzcbf_bench.viability.compare` grades methods over the viable part of the initial
set. jax is imported only when a kernel is computed.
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
