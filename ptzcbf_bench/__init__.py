"""ptzcbf_bench: verify and benchmark barrier-QP controllers.

The data flow: a :class:`ControlAffineSystem` and a :class:`Spec` go to a
:class:`Method`, which builds a :class:`QP`; a solver backend
(:class:`SolverBackend`) solves it into a :class:`Solution`; :func:`simulate`
records a :class:`Trajectory`. Plugins of each kind are found through the
:func:`registry`.

Importing the package is cheap: the names below are loaded on first use (module
``__getattr__``), so ``import ptzcbf_bench`` imports neither numpy nor any solver package;
``from ptzcbf_bench import simulate, QP`` imports what those two need.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import threading
import types
from typing import TYPE_CHECKING, Any

from ptzcbf_bench import _compat
from ptzcbf_bench.model.version import __version__

if TYPE_CHECKING:  # what static tools see; at run time these load on first use (``__getattr__``)
    from ptzcbf_bench.engine.run import make_controller, run_case
    from ptzcbf_bench.engine.simulate import Trajectory, simulate
    from ptzcbf_bench.model.controller import QPController
    from ptzcbf_bench.model.errors import (
        ControllerFailure,
        InvalidArgument,
        NonFiniteError,
        PluginError,
        PtzcbfError,
        ShapeError,
        SolverFailure,
        SolverUnavailable,
        UnknownNameError,
    )
    from ptzcbf_bench.model.method import Method
    from ptzcbf_bench.model.qp import QP, QPBatch, Residuals, Tolerance, residuals
    from ptzcbf_bench.model.registry import Registry, registry
    from ptzcbf_bench.model.rows import (
        CBF,
        CLF,
        HOCBF,
        Extra,
        Gain,
        Input,
        OffWhile,
        SlackSign,
        Switched,
        cubic,
        fixed_time,
        input_rows,
        linear,
        prescribed_time,
        signed_power,
    )
    from ptzcbf_bench.model.scenario import Case, Scenario
    from ptzcbf_bench.model.solution import Solution, Status
    from ptzcbf_bench.model.solver import SolverBackend
    from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec, lie_derivatives
    from ptzcbf_bench.model.system import ControlAffineSystem

_ERRORS = (
    "ControllerFailure", "InvalidArgument", "NonFiniteError", "PluginError", "PtzcbfError", "ShapeError",
    "SolverFailure", "SolverUnavailable", "UnknownNameError",
)  # fmt: skip
_ROWS = (
    "CBF", "CLF", "HOCBF", "Extra", "Gain", "Input", "OffWhile", "SlackSign", "Switched", "cubic", "fixed_time",
    "input_rows", "linear", "prescribed_time", "signed_power",
)  # fmt: skip
_WHERE: dict[str, str] = {
    "make_controller": "engine.run",
    "run_case": "engine.run",
    "Trajectory": "engine.simulate",
    "simulate": "engine.simulate",
    "QPController": "model.controller",
    **dict.fromkeys(_ERRORS, "model.errors"),
    "Method": "model.method",
    **dict.fromkeys(("QP", "QPBatch", "Residuals", "Tolerance", "residuals"), "model.qp"),
    "Registry": "model.registry",
    "registry": "model.registry",
    **dict.fromkeys(_ROWS, "model.rows"),
    "Case": "model.scenario",
    "Scenario": "model.scenario",
    "Solution": "model.solution",
    "Status": "model.solution",
    "SolverBackend": "model.solver",
    **dict.fromkeys(("InputSet", "SetFunction", "Spec", "lie_derivatives"), "model.spec"),
    "ControlAffineSystem": "model.system",
}
"""Public name -> the module (under ``ptzcbf_bench.``) it is loaded from on first use."""


def __getattr__(name: str) -> Any:
    """Load a public name on first use (then it is an ordinary attribute of the package)."""
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{where}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


# -- the two 0.1 flat paths that are also names of this namespace --------------------------------
_LOCKS: dict[int, threading.RLock] = {}
_LOADING: set[int] = set()


class _Deferred(types.ModuleType):
    """A module created but not executed yet: the first attribute access executes it, in place.

    Like :class:`importlib.util.LazyLoader`, but other threads wait until the module has run
    (3.11's LazyLoader lets them see it half-executed); each module has its own lock, so two
    threads can wait on each other only where the import graph has a cycle (it has none).
    """

    def __getattribute__(self, attr: str) -> Any:
        key = id(self)
        with _LOCKS[key]:  # re-entrant: the thread executing the module reads its attributes meanwhile
            if type(self) is _Deferred and key not in _LOADING:
                _LOADING.add(key)
                try:
                    types.ModuleType.__getattribute__(self, "__spec__").loader.exec_module(self)
                    object.__setattr__(self, "__class__", types.ModuleType)
                finally:
                    _LOADING.discard(key)
        return types.ModuleType.__getattribute__(self, attr)


def _deferred(name: str) -> types.ModuleType:
    """``sys.modules[name]``, created (not executed: :class:`_Deferred`) if it is not there yet."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    if spec is None or spec.loader is None:  # pragma: no cover - the package is broken
        raise ImportError(f"cannot find {name}", name=name)
    module = importlib.util.module_from_spec(spec)
    _LOCKS[id(module)] = threading.RLock()
    module.__class__ = _Deferred
    sys.modules[name] = module
    parent, _, child = name.rpartition(".")
    setattr(sys.modules[parent], child, module)
    return module


# The 0.1 flat import paths keep working (with a DeprecationWarning); two of them name functions
# of this namespace too, so they are aliased here, where importing them cannot replace
# ``ptzcbf_bench.simulate`` / ``ptzcbf_bench.registry`` by a module. The modules behind them run
# on first use, not here.
_compat.install()
sys.modules.setdefault("ptzcbf_bench.simulate", _deferred("ptzcbf_bench.engine.simulate"))
sys.modules.setdefault("ptzcbf_bench.registry", _deferred("ptzcbf_bench.model.registry"))

__all__ = [
    "CBF",
    "CLF",
    "HOCBF",
    "QP",
    "Case",
    "ControlAffineSystem",
    "ControllerFailure",
    "Extra",
    "Gain",
    "Input",
    "InputSet",
    "InvalidArgument",
    "Method",
    "NonFiniteError",
    "OffWhile",
    "PluginError",
    "PtzcbfError",
    "QPBatch",
    "QPController",
    "Registry",
    "Residuals",
    "Scenario",
    "SetFunction",
    "ShapeError",
    "SlackSign",
    "Solution",
    "SolverBackend",
    "SolverFailure",
    "SolverUnavailable",
    "Spec",
    "Status",
    "Switched",
    "Tolerance",
    "Trajectory",
    "UnknownNameError",
    "__version__",
    "cubic",
    "fixed_time",
    "input_rows",
    "lie_derivatives",
    "linear",
    "make_controller",
    "prescribed_time",
    "registry",
    "residuals",
    "run_case",
    "signed_power",
    "simulate",
]
