"""Where a scenario's model holds (``Case.validity``): a run's start against it, and a run cut where it leaves it.

Numpy only, on purpose: a sweep's workers import it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ptzcbf_bench.model.record import Trajectory
    from ptzcbf_bench.model.scenario import Case

__all__ = ["start_outside", "validity_stop"]


def _limit_text(name: str, lo: float, hi: float) -> str:
    if math.isfinite(lo) and math.isfinite(hi):
        return f"{lo:g} <= {name} <= {hi:g}"
    return f"{name} >= {lo:g}" if math.isfinite(lo) else f"{name} <= {hi:g}"


def start_outside(
    case: Case,
    initial_set: Any = None,
    x0: Any = None,
) -> tuple[str | None, list[str]]:
    """Where a run's start lies against the scenario: ``(outside validity, outside the initial set)``.

    The first is ``None`` or the limit ``x0`` (default ``case.x0``) breaks (``"D = -10 outside D >= 0"``); the
    second lists the states outside the initial set's box (``"v_f = 40 not in [14, 30]"``: worth a warning).
    """
    names = tuple(case.system.state_names)
    x = np.asarray(case.x0 if x0 is None else x0, dtype=np.float64).reshape(-1)
    refused = None
    for name, (lo, hi) in (getattr(case, "validity", None) or {}).items():
        if name in names and not float(lo) <= x[names.index(name)] <= float(hi):
            refused = f"{name} = {x[names.index(name)]:g} outside {_limit_text(name, float(lo), float(hi))}"
            break
    box = getattr(initial_set, "box", None) or {}
    outside = [
        f"{k} = {x[names.index(k)]:g} not in [{lo:g}, {hi:g}]"
        for k, (lo, hi) in box.items()
        if k in names and not lo <= x[names.index(k)] <= hi
    ]
    return refused, outside


def validity_stop(case: Case, traj: Trajectory) -> tuple[Trajectory, dict[str, Any] | None]:
    """``traj`` cut after its first sample outside ``case.validity`` (that sample kept), and where.

    Returns ``(traj, None)`` when the case declares no limits or the run stays inside them.
    """
    limits = getattr(case, "validity", None) or {}
    names = tuple(traj.state_names)
    first: tuple[int, str] | None = None
    for name, (lo, hi) in limits.items():
        if name not in names:
            continue
        col = traj.x[:, names.index(name)]
        out = np.flatnonzero((col < float(lo)) | (col > float(hi)))
        if out.size and (first is None or int(out[0]) < first[0]):
            first = (int(out[0]), _limit_text(name, float(lo), float(hi)))
    if first is None:
        return traj, None
    k, text = first
    keep = k + 1
    cut = dataclasses.replace(
        traj,
        t=traj.t[:keep],
        x=traj.x[:keep],
        u=traj.u[:keep],
        records={n: np.asarray(v)[:keep] for n, v in traj.records.items()},
        qps=list(traj.qps[:keep]),
    )
    stopped = {
        "t": float(traj.t[k]),
        "state": traj.x[k].tolist(),
        "limit": text,
        "samples_dropped": int(len(traj) - keep),
    }
    return cut, stopped
