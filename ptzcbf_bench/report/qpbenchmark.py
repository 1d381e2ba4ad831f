"""The report's qpbenchmark-style tables of ``bench --out``'s ``qpbenchmark.csv`` (one row per configuration).

As qpbenchmark's own report: one table per metric (:data:`METRICS`), a row per solver, a column per
settings profile.
"""

from __future__ import annotations

from typing import Any

import pandas as pd

from ptzcbf_bench.bench.aggregate import QPB_SUCCESS, SUCCESS
from ptzcbf_bench.report.results import num
from ptzcbf_bench.report.sections import fmt

__all__ = ["METRICS", "qpbenchmark_tables"]

METRICS = (
    (
        "success_rate",
        f"{QPB_SUCCESS} [%]",
        "qpbenchmark's success: the solver claims found and every absolute (unscaled) residual is below the "
        f"profile's tolerance; not {SUCCESS}, the independent check's (residuals scaled per row)",
    ),
    ("correct_status_rate", "qpb correct status [%]", "the solver's claim (found or not) agrees with qpb success"),
    ("runtime_ratio", "Solve time: shifted geometric mean, ratio to the best", "shift 10 s; not found: time limit"),
    ("primal_ratio", "Primal residual: shifted geometric mean, ratio to the best", "not found: the tolerance"),
    ("dual_ratio", "Dual residual: shifted geometric mean, ratio to the best", "not found: the tolerance"),
    ("gap_ratio", "Duality gap: shifted geometric mean, ratio to the best", "not found: the tolerance"),
)
"""``qpbenchmark.csv`` column, the table's title, what it measures."""

_SOLVER_KEYS = ("tier", "solver", "inner", "warm_start", "scaling")


def _label(row: pd.Series, tiers: int) -> str:
    """``osqp (warm start off)``, with inner solver, scaling and tier where they tell rows apart."""
    name = str(row.get("solver", ""))
    inner = row.get("inner")
    if isinstance(inner, str) and inner:
        name += f"[{inner}]"
    extra = []
    ws = row.get("warm_start")
    if isinstance(ws, str) and ws not in ("", "n/a"):
        extra.append(f"warm start {ws}")
    sc = row.get("scaling")
    if isinstance(sc, str) and sc not in ("", "none"):
        extra.append(f"scaling {sc}")
    if tiers > 1:
        extra.append(f"tier {row.get('tier')}")
    return name + (f" ({', '.join(extra)})" if extra else "")


def _seconds(s: float) -> str:
    """``20 µs``, ``3.1 ms``, ``2.8 s``."""
    if s < 1e-3:
        return f"{fmt(s * 1e6)} µs"
    return f"{fmt(s * 1e3)} ms" if s < 1 else f"{fmt(s)} s"


def _cell(metric: str, row: pd.Series | None) -> dict[str, str]:
    if row is None:
        return {"text": "—", "cls": ""}
    v = num(row.get(metric))
    if v is None:
        return {"text": "—", "cls": ""}
    if metric.endswith("_rate"):
        return {"text": f"{100 * v:.1f}", "cls": "bad" if v < 1 else ""}
    text = f"{v:.3g}"
    if metric == "runtime_ratio" and (s := num(row.get("runtime_sgm_s"))) is not None:
        text += f" ({_seconds(s)})"
    return {"text": text, "cls": ""}


def qpbenchmark_tables(df: pd.DataFrame | None) -> dict[str, Any] | None:
    """One table per metric of ``qpbenchmark.csv`` (rows: solvers; columns: settings profiles); None if empty."""
    if df is None or df.empty or "settings" not in df.columns or "solver" not in df.columns:
        return None
    df = df.copy()
    for c in _SOLVER_KEYS:
        if c not in df.columns:
            df[c] = ""
        df[c] = df[c].astype(object).where(df[c].notna(), "").astype(str)
    settings = list(dict.fromkeys(df["settings"].astype(str)))
    tiers = df["tier"].nunique()
    solvers: dict[tuple[str, ...], dict[str, pd.Series]] = {}
    for _, r in df.iterrows():
        solvers.setdefault(tuple(r[c] for c in _SOLVER_KEYS), {})[str(r["settings"])] = r
    labels = {k: _label(next(iter(by.values())), tiers) for k, by in solvers.items()}
    tables = []
    for metric, title, what in METRICS:
        if metric not in df.columns:
            continue
        rows = [
            [{"text": labels[k], "cls": ""}, *[_cell(metric, by.get(s)) for s in settings]] for k, by in solvers.items()
        ]
        tables.append({"title": title, "what": what, "header": ["solver", *settings], "rows": rows})
    profiles = []
    if "qpb_profile" in df.columns:
        for s in settings:
            g = df[df["settings"] == s].iloc[0]
            tol = ", ".join(f"{k} {fmt(num(g.get(f'tol_{k}')))}" for k in ("primal", "dual", "gap"))
            profiles.append((s, f"judged as qpbenchmark's {g['qpb_profile']}: tolerances {tol}"))
    return {"tables": tables, "profiles": profiles, "n": int(df["n"].max()) if "n" in df.columns else None}
