"""Aggregation of the solves: summary per configuration, failures by QP feature, performance profiles."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.bench.configs import _IDENTITY, SHIFT_US, SUMMARY_COLUMNS
from ptzcbf_bench.engine.io import atomic_write
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.solution import Status

__all__ = [
    "failure_breakdown",
    "performance_profile",
    "plot_performance_profiles",
    "shifted_geometric_mean",
    "summarize",
]


def shifted_geometric_mean(values: Sequence[float] | np.ndarray, shift: float = SHIFT_US) -> float:
    """``exp(mean(log(v + shift))) - shift`` (NaN for no values).

    Examples
    --------
    >>> round(shifted_geometric_mean([0.0, 90.0], shift=10.0), 6)  # sqrt(10 * 100) - 10
    21.622777
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0:
        return float("nan")
    if shift < 0 or np.any(v + shift <= 0):
        raise InvalidArgument("shift", shift, "values + shift must be > 0")
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


def _pct(v: pd.Series | np.ndarray, q: float) -> float:
    a = np.asarray(v, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else float("nan")


def _max(v: pd.Series | np.ndarray) -> float:
    a = np.asarray(v, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else float("nan")


_INFEASIBLE = [Status.PRIMAL_INFEASIBLE.value, Status.DUAL_INFEASIBLE.value]


def summarize(solves: pd.DataFrame, shift_us: float = SHIFT_US) -> pd.DataFrame:
    """One row per configuration (tier x config), :data:`SUMMARY_COLUMNS`."""
    out = []
    for key, g in solves.groupby(["tier", "config"], sort=False):
        first = g[g["rep"] == g["rep"].min()].set_index("qp")
        times = g.groupby("qp")[["time_us", "build_us", "solve_us", "scale_us"]].median()
        ok = first["success"].astype(bool)
        t_ok = times.loc[ok[ok].index]
        n = len(first)
        n_success = int(ok.sum())
        claimed = first["claimed"]
        returned = first[np.isfinite(first["x_err"].to_numpy(dtype=np.float64)) | np.isfinite(first["r_p"])]
        row: dict[str, Any] = {c: first[c].iloc[0] for c in _IDENTITY if c in first}
        row["version"] = first["version"].iloc[0]
        row.update(
            n=n,
            n_success=n_success,
            success_rate=n_success / n if n else float("nan"),
            n_fail=n - n_success,
            check_pass_rate=float(first["found"].astype(bool).mean()),
            correct_status_rate=float(first["status_correct"].astype(bool).mean()),
            n_claimed_optimal=int((claimed == Status.OPTIMAL.value).sum()),
            n_false_optimal=int(((claimed == Status.OPTIMAL.value) & ~ok).sum()),
            n_false_infeasible=int(
                (
                    claimed.isin([Status.PRIMAL_INFEASIBLE.value, Status.DUAL_INFEASIBLE.value])
                    & ~first["status_correct"]
                )
                .astype(bool)
                .sum()
            ),
            n_admitted=int((~claimed.isin([Status.OPTIMAL.value, *_INFEASIBLE])).sum()),
            time_median_us=_pct(t_ok["time_us"], 50),
            time_p90_us=_pct(t_ok["time_us"], 90),
            time_p99_us=_pct(t_ok["time_us"], 99),
            time_max_us=_max(t_ok["time_us"]),
            time_sgm_us=shifted_geometric_mean(t_ok["time_us"].to_numpy(), shift_us),
            build_median_us=_pct(t_ok["build_us"], 50),
            solve_median_us=_pct(t_ok["solve_us"], 50),
            scale_median_us=_pct(t_ok["scale_us"], 50),
        )
        for r in ("r_p", "r_d", "r_g"):
            row[f"{r}_p50"] = _pct(returned[r], 50)
            row[f"{r}_p99"] = _pct(returned[r], 99)
            row[f"{r}_max"] = _max(returned[r])
        for r in ("r_p_rel", "r_d_rel", "r_g_rel"):
            row[f"{r}_max"] = _max(returned[r])
        row["x_err_p50"] = _pct(first["x_err"], 50)
        row["x_err_p99"] = _pct(first["x_err"], 99)
        row["x_err_max"] = _max(first["x_err"])
        row["x_err_rel_max"] = _max(first["x_err_rel"])
        it = first["iterations"].to_numpy(dtype=np.float64)
        it = it[it >= 0]
        row["iter_median"] = float(np.median(it)) if it.size else float("nan")
        row["repeat"] = int(g["rep"].nunique())
        row["time_sgm_ratio"] = float("nan")
        del key
        out.append(row)
    summary = pd.DataFrame(out)
    if summary.empty:
        return pd.DataFrame(columns=SUMMARY_COLUMNS)
    best = summary.groupby("tier")["time_sgm_us"].transform("min")
    summary["time_sgm_ratio"] = (summary["time_sgm_us"] + shift_us) / (best + shift_us)
    return summary[SUMMARY_COLUMNS]


def failure_breakdown(solves: pd.DataFrame, problems: pd.DataFrame) -> pd.DataFrame:
    """Failures per configuration by QP feature (``b_decade``, ``y_decade``, ``ref_active``, ``driver``, ``near_T``)."""
    first = solves[solves["rep"] == solves["rep"].min()]
    feats = problems[["qp"]].copy()
    for col in ("b_decade", "y_decade", "ref_active", "driver"):
        if col in problems:
            feats[col] = problems[col].astype(str)
    if "t_minus_T" in problems:
        feats["near_T"] = np.where(np.abs(problems["t_minus_T"]) <= 0.1 + 1e-9, "|t-T|<=0.1", "other")
    df = first.merge(feats, on="qp", how="left")
    rows = []
    for (tier, config), g in df.groupby(["tier", "config"], sort=False):
        for feature in [c for c in ("b_decade", "y_decade", "ref_active", "driver", "near_T") if c in feats]:
            for value, h in g.groupby(feature, sort=True):
                fail = h[~h["success"].astype(bool)]
                claims = fail["claimed"].value_counts()
                rows.append(
                    {
                        "tier": tier,
                        "config": config,
                        "feature": feature,
                        "value": str(value),
                        "n": len(h),
                        "n_fail": len(fail),
                        "fail_rate": len(fail) / len(h),
                        "claims": ", ".join(f"{k}:{v}" for k, v in claims.items()),
                    }
                )
    return pd.DataFrame(rows, columns=["tier", "config", "feature", "value", "n", "n_fail", "fail_rate", "claims"])


def performance_profile(times: pd.DataFrame, taus: Sequence[float] | np.ndarray | None = None) -> pd.DataFrame:
    """Dolan-More performance profile.

    Parameters
    ----------
    times : DataFrame
        Rows: problems; columns: configurations; a time > 0 where the configuration
        succeeded, NaN or inf where it failed.
    taus : sequence of float, optional
        Ratios at which to evaluate (default: 1 and every finite ratio that occurs).

    Returns
    -------
    DataFrame
        Index ``tau``; per configuration ``rho(tau)`` = share of ALL problems it solved
        within ``tau`` times the fastest configuration on that problem (problems nobody
        solved count as failures for everyone).
    """
    t = times.to_numpy(dtype=np.float64, copy=True)
    t[~np.isfinite(t)] = np.inf
    if np.any(t <= 0):
        raise InvalidArgument("times", float(t.min()), "times must be > 0")
    best = t.min(axis=1, initial=np.inf)
    with np.errstate(invalid="ignore"):
        ratio = np.where(np.isfinite(best)[:, None], t / best[:, None], np.inf)
    if taus is None:
        finite = ratio[np.isfinite(ratio)]
        taus = np.unique(np.concatenate([[1.0], finite]))
    tau_arr = np.asarray(taus, dtype=np.float64)
    n = max(1, t.shape[0])
    rho = (ratio[None, :, :] <= tau_arr[:, None, None]).sum(axis=1) / n
    return pd.DataFrame(rho, index=pd.Index(tau_arr, name="tau"), columns=times.columns)


def _profile_times(g: pd.DataFrame) -> pd.DataFrame:
    first = g[g["rep"] == g["rep"].min()]
    med = g.groupby(["config", "qp"])["time_us"].median()
    ok = first.set_index(["config", "qp"])["success"].astype(bool)
    t = med.where(ok.reindex(med.index, fill_value=False), np.inf)
    return t.unstack("config")


def plot_performance_profiles(solves: pd.DataFrame, path: str | os.PathLike[str]) -> Path:
    """Write the performance profiles, one panel per tier x settings, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = list(solves.groupby(["tier", "settings"], sort=False))
    ncols = 2 if len(panels) > 1 else 1
    nrows = max(1, (len(panels) + ncols - 1) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(7.0 * ncols, 4.2 * nrows), squeeze=False)
    for ax in axes.ravel()[len(panels) :]:
        ax.set_visible(False)
    colors = plt.get_cmap("tab20").colors  # type: ignore[attr-defined]
    styles = ("-", "--", ":", "-.")
    for ax, ((tier, settings), g) in zip(axes.ravel(), panels):
        prof = performance_profile(_profile_times(g))
        for k, col in enumerate(prof.columns):
            style = {"color": colors[k % len(colors)], "linestyle": styles[(k // len(colors)) % len(styles)]}
            ax.step(prof.index, prof[col], where="post", label=str(col), linewidth=1.2, **style)
        ax.set_xscale("log")
        ax.set_ylim(0.0, 1.02)
        ax.set_xlabel("tau (time / fastest successful, per QP)")
        ax.set_ylabel("share of QPs solved")
        ax.set_title(f"tier {tier}, settings {settings}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    try:
        return atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=110))
    finally:
        plt.close(fig)
