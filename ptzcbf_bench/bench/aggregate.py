"""Aggregation of the solves: summary per configuration, failures by QP feature, performance profiles."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.bench.configs import _IDENTITY, SHIFT_US, SUMMARY_COLUMNS
from ptzcbf_bench.bench.qpb_profiles import QPB_SHIFT, QPB_SUMMARY_COLUMNS, QPB_TOLERANCES, TOLERANCE_OF
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.io import atomic_write
from ptzcbf_bench.model.solution import Status

__all__ = [
    "QPB_SUCCESS",
    "SUCCESS",
    "check_vs_qpbenchmark",
    "failure_breakdown",
    "performance_profile",
    "plot_performance_profiles",
    "shifted_geometric_mean",
    "summarize",
    "summarize_qpbenchmark",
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
    for _key, g in solves.groupby(["tier", "config"], sort=False):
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
            n_false_infeasible=int((claimed.isin(_INFEASIBLE) & ~first["status_correct"]).astype(bool).sum()),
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
        for col, values in (("r_p", returned), ("r_d", returned), ("r_g", returned), ("x_err", first)):
            row[f"{col}_p50"] = _pct(values[col], 50)
            row[f"{col}_p99"] = _pct(values[col], 99)
            row[f"{col}_max"] = _max(values[col])
            row[f"{col}_rel_max"] = _max(values[f"{col}_rel"])
        it = first["iterations"].to_numpy(dtype=np.float64)
        it = it[it >= 0]
        row["iter_median"] = float(np.median(it)) if it.size else float("nan")
        row["repeat"] = int(g["rep"].nunique())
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
                claims = ", ".join(f"{k}:{v}" for k, v in fail["claimed"].value_counts().items())
                rows.append((tier, config, feature, str(value), len(h), len(fail), len(fail) / len(h), claims))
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


# -- qpbenchmark's metrics ------------------------------------------------------------------
def _qpb_sgm(values: np.ndarray, found: np.ndarray, not_found: float, floor: float | None) -> float:
    """qpbenchmark's ``Results.get_shgeom_for_metric_and_settings`` for one solver (shift 10)."""
    v = np.where(found, values, not_found)
    v = np.where(np.isnan(v), np.inf, v)  # qpsolvers reports inf for a residual it cannot compute
    if floor is not None:
        v = np.maximum(v, floor)
    return shifted_geometric_mean(v, QPB_SHIFT) if v.size else float("nan")


SUCCESS = "success (check)"
"""The name of ``summary.csv``'s ``success_rate`` wherever it is shown (terminal, report): the share of solves
the independent check accepts (residuals scaled per row) whose answer is within ``x_tol`` of the exact reference."""
QPB_SUCCESS = "qpb success"
"""The name of ``qpbenchmark.csv``'s ``success_rate``: qpbenchmark's definition, the solver's claim plus
*absolute* (unscaled) residuals below its profile's tolerance. The two are different quantities."""


def check_vs_qpbenchmark(summary: pd.DataFrame, qpb: pd.DataFrame, solves: pd.DataFrame) -> list[str]:
    """One line per configuration whose :data:`SUCCESS` and :data:`QPB_SUCCESS` differ, saying why (which
    residual, against which tolerance, how large); both the terminal and the report print these lines."""
    out: list[str] = []
    if qpb.empty or summary.empty:
        return out
    ours = summary.set_index(["tier", "config"])["success_rate"]
    for _, row in qpb.iterrows():
        key = (row["tier"], row["config"])
        if key not in ours.index:
            continue
        a, b = float(ours.loc[key]), float(row["success_rate"])
        if not (np.isfinite(a) and np.isfinite(b)) or abs(a - b) < 0.5 / max(int(row["n"]), 1):
            continue
        g = solves[(solves["tier"] == key[0]) & (solves["config"] == key[1])]
        first = g[g["rep"] == g["rep"].min()]
        tol = {"r_p": row["tol_primal"], "r_d": row["tol_dual"], "r_g": row["tol_gap"]}
        names = {"r_p": "primal residual", "r_d": "dual residual", "r_g": "duality gap"}
        ok = first["success"].astype(bool)
        over = []
        for col, t in tol.items():
            r = first[col].to_numpy(dtype=np.float64)
            with np.errstate(invalid="ignore"):
                big = ok.to_numpy() & (r >= t)
            if big.any():
                over.append(f"{int(big.sum())} with an absolute {names[col]} >= {t:g} (up to {np.nanmax(r[big]):.2g})")
        why = (
            f"of the solves the check accepts, {'; '.join(over)}: qpbenchmark's {row['qpb_profile']} tolerance is "
            "absolute, the check scales each residual by its row (1 + |b_i|, the cost's size)"
            if over
            else f"qpbenchmark's {row['qpb_profile']} tolerances ({tol['r_p']:g}) are looser than the check and x_tol"
        )
        out.append(f"{key[1]} ({key[0]}): {QPB_SUCCESS} {100 * b:.1f} % vs {SUCCESS} {100 * a:.1f} %: {why}")
    return out


def summarize_qpbenchmark(solves: pd.DataFrame) -> pd.DataFrame:
    """qpbenchmark's metrics per configuration (``qpbenchmark.csv``; columns ``qpb_profiles.QPB_SUMMARY_COLUMNS``).

    qpbenchmark's definitions (``qpbenchmark/results.py``, ``report.py``), each configuration judged
    with the tolerance of its settings profile (``qpb_profiles.TOLERANCE_OF``; other profiles
    are left out):

    - ``found``: the solver's own claim of success (``claimed == "optimal"``; qpsolvers'
      ``Solution.found``), not the project's check;
    - ``success_rate``: found and ``r_p < tol_primal``, ``r_d < tol_dual``, ``r_g < tol_gap``
      (absolute residuals, qpsolvers' ``primal_residual``, ``dual_residual``, ``duality_gap``);
    - ``correct_status_rate``: share of solves where ``found`` equals that success;
    - ``runtime_sgm_s``: shifted geometric mean (shift 10) of the time in seconds
      (``time_us``, median over repetitions), a solve not found charged the 10 s limit;
      ``primal_sgm``, ``dual_sgm``, ``gap_sgm`` the same of the residuals floored at their
      tolerance, a solve not found charged the tolerance;
    - ``*_ratio``: each mean over the smallest of its tier and settings (1 is the best).

    Fractions are 0..1 (qpbenchmark's report prints percent).
    """
    rows = []
    for (_tier, _config), g in solves.groupby(["tier", "config"], sort=False):
        profile = TOLERANCE_OF.get(str(g["settings"].iloc[0]))
        if profile is None:
            continue
        tol = QPB_TOLERANCES[profile]
        first = g[g["rep"] == g["rep"].min()].set_index("qp").sort_index()
        time_s = g.groupby("qp")["time_us"].median().reindex(first.index).to_numpy(dtype=np.float64) * 1e-6
        found = (first["claimed"] == Status.OPTIMAL.value).to_numpy()
        r = {k: first[k].to_numpy(dtype=np.float64) for k in ("r_p", "r_d", "r_g")}
        with np.errstate(invalid="ignore"):
            valid = found & (r["r_p"] < tol.primal) & (r["r_d"] < tol.dual) & (r["r_g"] < tol.gap)
        row: dict[str, Any] = {c: first[c].iloc[0] for c in _IDENTITY if c in first}
        row.update(
            qpb_profile=profile,
            n=len(first),
            n_found=int(found.sum()),
            n_found_invalid=int((found & ~valid).sum()),
            success_rate=float(valid.mean()) if len(first) else float("nan"),
            correct_status_rate=float((found == valid).mean()) if len(first) else float("nan"),
            runtime_sgm=_qpb_sgm(time_s, found, tol.runtime, None),
            primal_sgm=_qpb_sgm(r["r_p"], found, tol.primal, tol.primal),
            dual_sgm=_qpb_sgm(r["r_d"], found, tol.dual, tol.dual),
            gap_sgm=_qpb_sgm(r["r_g"], found, tol.gap, tol.gap),
            tol_primal=tol.primal,
            tol_dual=tol.dual,
            tol_gap=tol.gap,
            time_limit_s=tol.runtime,
        )
        rows.append(row)
    out = pd.DataFrame(rows)
    if out.empty:
        return pd.DataFrame(columns=QPB_SUMMARY_COLUMNS)
    for metric in ("runtime", "primal", "dual", "gap"):
        best = out.groupby(["tier", "settings"])[f"{metric}_sgm"].transform("min")
        out[f"{metric}_ratio"] = out[f"{metric}_sgm"] / best
    return out.rename(columns={"runtime_sgm": "runtime_sgm_s"})[QPB_SUMMARY_COLUMNS]
