"""Per-trajectory summary metrics (what the comparison tables show)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.engine.simulate import Trajectory
from ptzcbf_bench.model.scenario import Case
from ptzcbf_bench.model.spec import Spec

__all__ = ["FAILED_CHECK_SHARE", "case_summary", "failed_check", "first_time", "left_safe_set", "summarize", "value_at"]


def first_time(t: np.ndarray, mask: np.ndarray) -> float:
    """First ``t`` where ``mask`` holds (NaN if never)."""
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else float("nan")


def value_at(traj: Trajectory, values: np.ndarray, t: float) -> float:
    """``values`` at the sample nearest to ``t`` (NaN past the end of the run)."""
    k = round(t / traj.meta.get("dt", traj.t[1] - traj.t[0]))
    return float(values[k]) if 0 <= k < len(values) else float("nan")


def summarize(traj: Trajectory, spec: Spec, *, goal_eps: float | None = None) -> dict[str, Any]:
    """Summary of one run.

    Parameters
    ----------
    traj : Trajectory
    spec : Spec
        The run's spec (for ``T`` and the input set).
    goal_eps : float, optional
        Goal band ``h_g <= goal_eps`` for the entry time; default ``0.01``
        (``|v_f - v_d| < 0.1`` m/s for the ACC's ``h_g = (v_f - v_d)^2``).

    Returns
    -------
    dict
        ``h_g_at_T``; ``goal_entry_time_s`` (first ``t`` with ``h_g <= goal_eps``);
        ``max_h_s`` and ``t_max_h_s``; ``input_use`` = max over steps and input rows
        of ``(A_u u)_i / b_u_i`` (``max |u|/u_max`` for a symmetric box); for every
        slack ``max_<name>``; ``n_failures`` (steps not ``optimal``); ``n_fallbacks``;
        ``solve_time_median_s``; ``steps``; ``terminated``.
    """
    eps = 0.01 if goal_eps is None else goal_eps
    rec = traj.records
    h_g, h_s = rec["h_g"], rec["h_s"]
    A_u, b_u = spec.inputs.A_u, spec.inputs.b_u
    pos = b_u > 0
    use = (traj.u @ A_u.T)[:, pos] / b_u[pos] if np.any(pos) else np.zeros((len(traj), 0))
    out: dict[str, Any] = {
        "h_g_at_T": value_at(traj, h_g, spec.T),
        "goal_entry_time_s": first_time(traj.t, h_g <= eps),
        "max_h_s": float(np.max(h_s)),
        "t_max_h_s": float(traj.t[int(np.argmax(h_s))]),
        "input_use": float(np.max(use)) if use.size else float("nan"),
    }
    for key in ("delta1", "delta2"):
        if key in rec:
            out[f"max_{key}"] = float(np.max(rec[key]))
    status = rec["status"]
    out["n_failures"] = int(np.sum(status != "optimal"))
    out["n_fallbacks"] = int(np.sum(rec["fallback"])) if "fallback" in rec else 0
    if "fallback_kind" in rec:
        kinds = rec["fallback_kind"]
        out["n_fallback_solver"] = int(np.sum(np.char.startswith(kinds.astype(str), "solver:")))
        out["n_fallback_hold"] = int(np.sum(kinds == "hold"))
        out["n_fallback_backup"] = int(np.sum(kinds == "backup"))
    out["solve_time_median_s"] = float(np.median(rec["solve_time_s"]))
    out["steps"] = len(traj) - 1
    out["terminated"] = traj.meta.get("terminated", "")
    return out


def case_summary(traj: Trajectory, case: Case) -> dict[str, Any]:
    """Generic summary plus, where the spec has a desired speed, ``|v_f(T) - v_d|`` and the 0.1 m/s entry time."""
    out: dict[str, Any] = {
        "scenario": case.scenario,
        "case": case.label,
        "method": traj.meta["method"]["method"],
        "solver": traj.meta["solver"],
    }
    s = summarize(traj, case.spec)
    v_d = case.spec.extras.get("v_d")
    if v_d is not None and "v_f" in traj.state_names:
        err = np.abs(traj.state("v_f") - v_d)
        out["abs_vf_err_at_T"] = value_at(traj, err, case.spec.T)
        out["t_within_0.1_s"] = first_time(traj.t, err < 0.1)
        out["max_abs_vf_err_after_T"] = (
            float(np.max(err[traj.t >= case.spec.T])) if traj.t[-1] >= case.spec.T else float("nan")
        )
    out.update(s)
    return out


def left_safe_set(traj: Trajectory) -> tuple[float, float] | None:
    """``(max h_s, its time t in s)`` when the run left the safe set (``max h_s > 0``), else ``None``."""
    h_s = traj.records.get("h_s")
    if h_s is None or not len(h_s):
        return None
    h = np.where(np.isfinite(h_s), h_s, -np.inf)
    k = int(np.argmax(h))
    return (float(h[k]), float(traj.t[k])) if h[k] > 0 else None


FAILED_CHECK_SHARE = 0.05
"""A run is called out when more than this share of its steps failed the independent check."""


def failed_check(traj: Trajectory) -> str:
    """``""``, or one line saying that the run's inputs are mostly not the QP's: more than
    :data:`FAILED_CHECK_SHARE` of its steps failed the independent check, or the first one did
    (then the failure policy, not the QP, chose the input from the start)."""
    status = traj.records.get("status")
    if status is None or not len(status):
        return ""
    st = np.asarray(status).astype(str)
    bad = st != "optimal"
    n, K = int(bad.sum()), int(bad.size)
    if n == 0 or (n <= FAILED_CHECK_SHARE * K and not bad[0]):
        return ""
    kinds, counts = np.unique(st[bad], return_counts=True)
    order = np.argsort(-counts)
    what = ", ".join(f"{kinds[i]} {counts[i]}" for i in order[:3])
    ok = np.flatnonzero(~bad)
    if not ok.size:
        start = "; no step was accepted"
    elif ok[0] > 0:
        start = f"; the first {int(ok[0])} before any accepted one"
    else:
        start = ""
    return f"{n} of {K} steps ({100.0 * n / K:.1f} %) failed the independent check ({what}){start}"
