"""ptzcbf_bench: verify and benchmark barrier-QP controllers.

The data flow: a :class:`ControlAffineSystem` and a :class:`Spec` go to a
:class:`Method`, which builds a :class:`QP`; a solver backend
(:class:`SolverBackend`) solves it into a :class:`Solution`; :func:`simulate`
records a :class:`Trajectory`. Plugins of each kind are found through the
:func:`registry`.
"""

from ptzcbf_bench.controller import QPController
from ptzcbf_bench.errors import (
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
from ptzcbf_bench.method import Method
from ptzcbf_bench.qp import QP, QPBatch, Residuals, Tolerance, residuals
from ptzcbf_bench.registry import Registry, registry
from ptzcbf_bench.run import make_controller, run_case
from ptzcbf_bench.scenario import Case, Scenario
from ptzcbf_bench.simulate import Trajectory, simulate
from ptzcbf_bench.solution import Solution, Status
from ptzcbf_bench.solvers.base import SolverBackend
from ptzcbf_bench.spec import InputSet, SetFunction, Spec, lie_derivatives
from ptzcbf_bench.system import ControlAffineSystem

__version__ = "0.1.0"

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
    "lie_derivatives",
    "make_controller",
    "registry",
    "residuals",
    "run_case",
    "simulate",
]
