"""Provenance: the ``meta`` block of ``verdicts.json`` (versions, profile, command, date)."""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import settings as hyp_settings

from ptzcbf_bench.model.errors import PtzcbfError
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.verify.profiles import profile_settings

__all__ = ["verdict_meta"]


def verdict_meta(
    *,
    profile: str,
    settings: hyp_settings | None = None,
    solver: str = "quadprog",
    solver_profile: str = "default",
    command: str = "",
    elapsed_s: float | None = None,
    reg: Registry | None = None,
) -> dict[str, Any]:
    """The ``meta`` block of ``verdicts.json``: versions, profile, command, date."""
    import datetime
    import platform

    import hypothesis
    import scipy

    import ptzcbf_bench

    reg = reg or registry()
    solvers = {}
    for e in reg.entries("solvers"):
        try:
            av = e.obj.availability()
            solvers[e.name] = av.version if av.available else "unavailable"
        except PtzcbfError:
            solvers[e.name] = "unavailable"
    s = settings if settings is not None else profile_settings(profile)
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": command,
        "profile": profile,
        "settings": {"max_examples": s.max_examples, "derandomize": s.derandomize},
        "solver": solver,
        "solver_profile": solver_profile,
        "versions": {
            "ptzcbf_bench": ptzcbf_bench.__version__,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "hypothesis": hypothesis.__version__,
            "solvers": solvers,
        },
        **({"elapsed_s": elapsed_s} if elapsed_s is not None else {}),
    }
