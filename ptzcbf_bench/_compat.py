"""Deprecated import paths of the flat layout (0.1), kept working with a warning.

Every module of the 0.1 layout (``ptzcbf_bench.simulate``, ``ptzcbf_bench.errors``, ...)
now lives in a subpackage (see ``ARCHITECTURE.md``). Importing an old path imports the
new module, registers it under the old name too and warns once.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType

MOVED: dict[str, str] = {
    "errors": "model.errors",
    "_validation": "model._validation",
    "_kernels": "model._kernels",
    "system": "model.system",
    "spec": "model.spec",
    "qp": "model.qp",
    "solution": "model.solution",
    "method": "model.method",
    "controller": "model.controller",
    "scenario": "model.scenario",
    "scenario_toml": "model.scenario_toml",
    "registry": "model.registry",
    "compiled": "engine.loop",
    "simulate": "engine.simulate",
    "batch": "engine.batch",
    "run": "engine.run",
    "metrics": "engine.metrics",
    "io": "model.io",
    "engine.io": "model.io",
    "interop": "engine.interop",
    "verify": "verify.core",
    "strategies": "verify.strategies",
    "verdict": "verify.verdict",
    "pytest_plugin": "verify.pytest_plugin",
    "bench": "bench.core",
    "replay": "bench.replay",
    "scaling": "bench.scaling",
    "sweep": "sweep.core",
    "plotting": "report.plotting",
    "cli_bench": "cli.bench",
    "cli_report": "cli.report",
    "cli_sweep": "cli.sweep",
    "cli_verify": "cli.verify",
}
"""Old module name (under ``ptzcbf_bench.``) -> new one."""

_PREFIX = "ptzcbf_bench."


class _Alias(importlib.abc.Loader):
    def __init__(self, new: str) -> None:
        self.new = new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(f"{spec.name} is deprecated; import {self.new} instead", DeprecationWarning, stacklevel=2)
        return importlib.import_module(self.new)

    def exec_module(self, module: ModuleType) -> None:  # the new module is already executed
        pass


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        if not fullname.startswith(_PREFIX):
            return None
        new = MOVED.get(fullname[len(_PREFIX) :])
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Alias(_PREFIX + new))


def install() -> None:
    """Put the alias finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())
