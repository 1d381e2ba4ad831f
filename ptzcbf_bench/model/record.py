"""What a closed-loop run records: the :class:`Trajectory`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["Trajectory"]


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

        cols: dict[str, Any] = {"t": self.t}
        for i, name in enumerate(self.state_names):
            cols[name] = self.x[:, i]
        for i, name in enumerate(self.input_names):
            cols[name] = self.u[:, i]
        first = ["h_g", "h_s", "status", "solve_time_s"]
        slacks = [k for k in self.records if k not in first and k not in _TAIL]
        for key in [*slacks, *first, *[k for k in _TAIL if k in self.records]]:
            if key in self.records:
                cols[key] = self.records[key]
        return pd.DataFrame(cols)


_TAIL = (
    "claimed",
    "fallback",
    "fallback_kind",
    "build_time_s",
    "iterations",
    "primal_rel",
    "dual_rel",
    "gap_rel",
    "dual_sign",
)
