"""ptzcbf_bench: verify and benchmark barrier-QP controllers.

The data flow: a :class:`ControlAffineSystem` and a :class:`Spec` go to a
:class:`Method`, which builds a :class:`QP`; a solver backend
(:class:`SolverBackend`) solves it into a :class:`Solution`; :func:`simulate`
records a :class:`Trajectory`. Plugins of each kind are found through the
:func:`registry`.
"""

import sys

from ptzcbf_bench import _compat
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
from ptzcbf_bench.model.scenario import Case, Scenario
from ptzcbf_bench.model.solution import Solution, Status
from ptzcbf_bench.model.solver import SolverBackend
from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec, lie_derivatives
from ptzcbf_bench.model.system import ControlAffineSystem
from ptzcbf_bench.model.version import __version__

# The 0.1 flat import paths keep working (with a DeprecationWarning); two of them name
# functions of this namespace too, so they are aliased here, where importing them cannot
# replace ``ptzcbf_bench.simulate`` / ``ptzcbf_bench.registry`` by a module.
_compat.install()
sys.modules.setdefault("ptzcbf_bench.simulate", sys.modules["ptzcbf_bench.engine.simulate"])
sys.modules.setdefault("ptzcbf_bench.registry", sys.modules["ptzcbf_bench.model.registry"])

__all__ = [
    "QP",
    "Case",
    "ControlAffineSystem",
    "ControllerFailure",
    "InputSet",
    "InvalidArgument",
    "Method",
    "NonFiniteError",
    "PluginError",
    "PtzcbfError",
    "QPBatch",
    "QPController",
    "Registry",
    "Residuals",
    "Scenario",
    "SetFunction",
    "ShapeError",
    "Solution",
    "SolverBackend",
    "SolverFailure",
    "SolverUnavailable",
    "Spec",
    "Status",
    "Tolerance",
    "Trajectory",
    "UnknownNameError",
    "__version__",
    "lie_derivatives",
    "make_controller",
    "registry",
    "residuals",
    "run_case",
    "simulate",
]
