"""The Hypothesis profiles (``ci``, ``dev``, ``thorough``) the pytest plugin and ``ptzcbf-bench verify`` share."""

from __future__ import annotations

from typing import Any

from hypothesis import HealthCheck
from hypothesis import settings as hyp_settings
from hypothesis.errors import InvalidArgument as HypothesisInvalidArgument

from ptzcbf_bench.model.errors import InvalidArgument

__all__ = ["PROFILES", "profile_settings", "register_profiles"]

PROFILES: dict[str, dict[str, Any]] = {
    # deterministic and bounded: what CI runs (and `ptzcbf-bench verify` by default)
    "ci": {
        "derandomize": True,
        "max_examples": 40,
        "deadline": None,
        "print_blob": True,
        "suppress_health_check": [HealthCheck.too_slow],
    },
    # opt-in random exploration (HYPOTHESIS_PROFILE=dev): random even where CI is set
    "dev": {"derandomize": False, "max_examples": 80, "deadline": None},
    # a deep local check: HYPOTHESIS_PROFILE=thorough / --profile thorough
    "thorough": {
        "derandomize": False,
        "max_examples": 1000,
        "deadline": None,
        "suppress_health_check": [HealthCheck.too_slow],
    },
}


def register_profiles(*, replace: bool = False) -> None:
    """Register :data:`PROFILES` with Hypothesis.

    A profile of the same name that someone else registered is kept unless
    ``replace``; Hypothesis' own built-in ``ci`` (100 examples) is always replaced.
    """
    import hypothesis._settings as hyp_internal

    builtin_ci = getattr(hyp_internal, "CI", None)
    for name, kwargs in PROFILES.items():
        if not replace:
            try:
                existing = hyp_settings.get_profile(name)
            except HypothesisInvalidArgument:  # not registered yet
                existing = None
            if existing is not None and existing is not builtin_ci:
                continue
        hyp_settings.register_profile(name, **kwargs)


def profile_settings(name: str) -> hyp_settings:
    """The settings of a registered profile (ours are registered on first use)."""
    register_profiles()
    try:
        return hyp_settings.get_profile(name)
    except HypothesisInvalidArgument:  # not registered, or not a string
        raise InvalidArgument(
            "profile", name, f"unknown Hypothesis profile; known include {sorted(PROFILES)}"
        ) from None
