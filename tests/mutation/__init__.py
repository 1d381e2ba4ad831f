"""Seeded faults for "verifying the verifier": method and solver plugins with one fault each, and twins.

See ``README.md`` here. :func:`mutation_registry` registers every class through the public
registry API, as a user's code would (entry points cannot be installed from a test).
"""

from __future__ import annotations

from ptzcbf_bench import Registry

from . import methods, scratch, solvers

__all__ = ["METHODS", "SCRATCH_METHODS", "SOLVERS", "methods", "mutation_registry", "scratch", "solvers"]

METHODS = tuple(getattr(methods, n) for n in methods.__all__)
SCRATCH_METHODS = tuple(
    c for c in (getattr(scratch, n) for n in scratch.__all__) if isinstance(c, type) and issubclass(c, scratch.Method)
)
SCRATCH_SYSTEMS = (scratch.ScratchCar, scratch.ScratchCarTwin)
SCRATCH_SCENARIOS = (scratch.CAR, scratch.CAR_PLANT, scratch.CAR_GRAD)
SOLVERS = tuple(getattr(solvers, n) for n in solvers.__all__ if isinstance(getattr(solvers, n), type))


def mutation_registry() -> Registry:
    """A fresh registry: the installed plugins (built-ins included) plus every mutant and twin.

    A private registry, so the process-wide one that other tests read stays untouched.
    """
    reg = Registry()
    for cls in METHODS:
        reg.register("methods", cls.name, cls)
    for cls in SOLVERS:
        reg.register("solvers", cls.name, cls)
    for cls in SCRATCH_METHODS:  # from scratch on the public APIs (tests/mutation/scratch.py)
        reg.register("methods", cls.name, cls)
    for sys_cls in SCRATCH_SYSTEMS:
        reg.register("systems", sys_cls.name, sys_cls)
    for sc in SCRATCH_SCENARIOS:
        reg.register("scenarios", sc.name, sc)
    return reg
