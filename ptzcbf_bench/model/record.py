"""What a closed-loop run records: the :class:`Trajectory`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "RESIDUAL_RECORDS",
    "STEP_RECORD",
    "RecordField",
    "Trajectory",
    "code_strings",
    "failure_message",
    "step_records",
]


@dataclass
class Trajectory:
    """A recorded closed-loop run, one row per sample ``t_k = k dt``, ``k = 0..K``.

    Row ``k`` holds the state at ``t_k`` and the controller's output there; the
    input of row ``k < K`` was held over ``[t_k, t_{k+1})``; the last row's input was
    computed but not applied.

    Attributes
    ----------
    t : ndarray, shape (K+1,)
        Seconds.
    x : ndarray, shape (K+1, n)
    u : ndarray, shape (K+1, m)
    records : dict of str to ndarray, each shape (K+1,)
        The controller's per-step records (slacks, h_g, h_s, status, solve_time_s ...).
    meta : dict
        Everything needed to reproduce the run (method, solver, parameters ...).
    qps : list of QP
        Every QP, when the controller recorded them.
    """

    t: FloatArray
    x: FloatArray
    u: FloatArray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    records: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)
    qps: list[Any] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def state(self, name: str) -> FloatArray:
        """One state's column by name."""
        if name not in self.state_names:
            raise InvalidArgument("name", name, f"no such state; have {self.state_names}")
        return self.x[:, self.state_names.index(name)]

    def to_frame(self) -> pd.DataFrame:
        """Columns: ``t``, states, inputs, slacks, ``h_g``, ``h_s``, ``status``, ``solve_time_s``, then the rest."""
        import pandas as pd  # imported here: `import ptzcbf_bench` stays light without it

        cols: dict[str, Any] = {
            "t": self.t,
            **dict(zip(self.state_names, self.x.T)),
            **dict(zip(self.input_names, self.u.T)),
        }
        slacks = [k for k in self.records if k not in _FIRST and k not in _TAIL]
        for key in [*slacks, *_FIRST, *[k for k in _TAIL if k in self.records]]:
            if key in self.records:
                cols[key] = self.records[key]
        return pd.DataFrame(cols)


# -- the step record ----------------------------------------------------------------------
@dataclass(frozen=True)
class RecordField:
    """One per-step record column: its name, numpy dtype kind and meaning (with units)."""

    name: str
    dtype: str
    meaning: str


STEP_RECORD: tuple[RecordField, ...] = (
    RecordField("<slack>", "float64", "each slack variable of the method's QP, by its name (z[m:])"),
    RecordField("h_g", "float64", "goal function h_g(x_k) (<= 0: in the goal set)"),
    RecordField("h_s", "float64", "safe function h_s(x_k) (<= 0: in the safe set)"),
    RecordField("status", "str", "the common Status after the independent check (Status.value)"),
    RecordField("claimed", "str", "the solver's own claim (Status.value)"),
    RecordField("fallback", "bool", "True when the applied input did not come from the primary solver"),
    RecordField("fallback_kind", "str", "what replaced it: '', 'hold', 'backup' or 'solver:<name>'"),
    RecordField("solve_time_s", "float64", "the backend's solve time, seconds"),
    RecordField("build_time_s", "float64", "the backend's setup/update time, seconds"),
    RecordField("iterations", "int64", "the solver's iteration count (object array when unknown)"),
)
"""The step-record schema every engine fills (through :func:`step_records`), in column order."""

RESIDUAL_RECORDS = ("primal_rel", "dual_rel", "gap_rel", "dual_sign")
"""Optional records of ``QPController(record_residuals=True)``: the check's scaled residuals."""

_FIRST = ("h_g", "h_s", "status", "solve_time_s")  # to_frame's order: slacks, these, then the rest
_TAIL = (*(f.name for f in STEP_RECORD[1:] if f.name not in _FIRST), *RESIDUAL_RECORDS)


def step_records(
    slack_names: Sequence[str],
    slacks: Any,
    h_g: Any,
    h_s: Any,
    status: Any,
    claimed: Any,
    fallback: Any,
    fallback_kind: Any,
    solve_time_s: Any,
    build_time_s: Any,
    iterations: Any,
    residuals: Any = None,
) -> dict[str, np.ndarray]:
    """The per-step records of one run in the :data:`STEP_RECORD` schema (every engine builds them here).

    Parameters
    ----------
    slack_names : sequence of str, length ns
    slacks : array_like, shape (rows, ns)
        The slack variables per step.
    h_g, h_s : array_like, shape (rows,)
    status, claimed : array_like of str, shape (rows,)
        :class:`~ptzcbf_bench.model.solution.Status` values.
    fallback : array_like of bool, shape (rows,)
    fallback_kind : array_like of str, shape (rows,)
    solve_time_s, build_time_s : array_like of float, shape (rows,)
        Seconds.
    iterations : array_like, shape (rows,)
        Integers, or ``None`` where the solver reports none (then an object array).
    residuals : array_like, shape (rows, 4), optional
        :data:`RESIDUAL_RECORDS` per step.

    Returns
    -------
    dict of str to ndarray, each shape (rows,)
    """
    slacks = np.asarray(slacks, dtype=np.float64)
    recs: dict[str, np.ndarray] = {name: slacks[:, i].copy() for i, name in enumerate(slack_names)}
    columns = (h_g, h_s, status, claimed, fallback, fallback_kind, solve_time_s, build_time_s, iterations)
    dtypes = (np.float64, np.float64, None, None, bool, None, None, None, None)
    for spec, column, dtype in zip(STEP_RECORD[1:], columns, dtypes):
        recs[spec.name] = np.array(column, dtype=dtype)
    if residuals is not None:
        res = np.asarray(residuals, dtype=np.float64).reshape(-1, len(RESIDUAL_RECORDS))
        for j, name in enumerate(RESIDUAL_RECORDS):
            recs[name] = res[:, j].copy()
    return recs


def code_strings(names: list[str], codes: np.ndarray) -> np.ndarray:
    """``names[codes]`` (``codes``: an int array), typed ``<U`` of the longest string present."""
    present = np.unique(codes)
    width = max(1, *(len(names[int(c)]) for c in present))
    return np.array(names, dtype=f"<U{width}")[codes] if present.size else np.array([], dtype="<U1")


def failure_message(solver: str, status: Any, claimed: Any, raw_status: Any, k: int, t: float, x: Any) -> str:
    """The one message of :class:`~ptzcbf_bench.model.errors.SolverFailure` (``on_failure="raise"``)."""
    return (
        f"{solver} returned {status} (claimed {claimed}, raw {raw_status!r}) "
        f"at step {k}, t={t:.6g}, x={np.asarray(x).tolist()}"
    )
