"""The report's solver-benchmark section: the key columns per tier, every column on demand, the run's facts."""

from __future__ import annotations

from typing import Any

import pandas as pd

from ptzcbf_bench.bench.aggregate import SUCCESS
from ptzcbf_bench.report import figures
from ptzcbf_bench.report.qpbenchmark import qpbenchmark_tables
from ptzcbf_bench.report.results import Bench, Results, as_dict
from ptzcbf_bench.report.sections import cell, fmt, kv_rows

__all__ = ["KEY_COLUMNS", "bench", "heading"]

# The columns an engineer compares (bench's summary.csv has ~45); the rest are one click away.
KEY_COLUMNS = (
    "config",
    "solver",
    "settings",
    "n",
    "success_rate",
    "correct_status_rate",
    "check_pass_rate",
    "n_fail",
    "failures",
    "n_false_optimal",
    "n_false_infeasible",
    "time_median_us",
    "time_p90_us",
    "time_p99_us",
    "time_max_us",
    "time_sgm_us",
    "sgm_time_us",
    "time_sgm_ratio",
    "iter_median",
)
_COUNTS = ("n_fail", "failures", "n_false_optimal", "n_false_infeasible")
_META = (
    ("command", ("command",)),
    ("created", ("created",)),
    ("CPU", ("machine", "cpu_model")),
    ("CPU", ("cpu",)),
    ("cores", ("machine", "cpu_count")),
    ("platform", ("machine", "platform")),
    ("python", ("machine", "python")),
    ("replay", ("replay", "source")),
    ("replay QPs", ("replay", "n_qps")),
    ("replay sha256", ("replay", "sha256")),
    ("reference solvers", ("reference", "solvers")),
    ("reference max rel. diff", ("reference", "max_rel_diff")),
    ("x_tol", ("x_tol",)),
    ("tolerance", ("tolerance",)),
    ("warm-up QPs", ("warmup",)),
    ("timed passes", ("repeat",)),
    ("skipped", ("skipped",)),
    ("timing", ("timing_note",)),
)


def heading(column: str) -> str:
    """A key column's name as a table heading (``time_median_us`` -> ``time median [µs]``, ``success_rate`` ->
    the terminal's name ``success (check) [%]``); any other as it is."""
    if column not in KEY_COLUMNS:
        return column
    if column in _RATE_NAMES:
        return f"{_RATE_NAMES[column]} [%]"
    unit = " [µs]" if column.endswith("_us") else ""
    return column.removesuffix("_us").replace("_", " ") + unit


_RATE_NAMES = {"success_rate": SUCCESS, "correct_status_rate": "correct status", "check_pass_rate": "check"}
"""The rates by the names ``ptzcbf-bench bench`` prints them with (shown in percent, as there)."""


def _cell(column: str, value: Any, above_zero: tuple[str, ...]) -> dict[str, str]:
    """A rate in percent (below 100 bad); a column of ``above_zero`` bad above 0."""
    v = pd.to_numeric(pd.Series([value]), errors="coerce").iloc[0]
    if pd.isna(v):
        return cell(value)
    if column in _RATE_NAMES:
        return {"text": f"{100 * float(v):.1f}", "cls": "bad" if v < 1 else ""}
    return cell(value, bad=bool(column in above_zero and v > 0))


def _table(g: pd.DataFrame, cols: list[str], above_zero: tuple[str, ...] = _COUNTS) -> dict[str, Any]:
    rows = [[_cell(c, r[c], above_zero) for c in cols] for _, r in g.iterrows()]
    return {"header": [heading(c) for c in cols], "rows": rows}


def _meta_rows(meta: dict[str, Any]) -> list[tuple[str, str]]:
    out: dict[str, str] = {}
    for label, path in _META:
        value: Any = meta
        for key in path:
            value = as_dict(value).get(key)
        if value not in (None, "", [], {}) and label not in out:
            out[label] = fmt(value)
    return list(out.items())


def _configs(meta: dict[str, Any]) -> list[tuple[str, str]]:
    rows = []
    for name, cfg in as_dict(meta.get("configs")).items():
        c = as_dict(cfg)
        settings = as_dict(c.get("solver_settings"))
        what = [f"{c['backend']} {c.get('version', '')}".strip()] if c.get("backend") else []
        what += [f"{k} = {fmt(v)}" for k, v in settings.items()]
        rows.append((str(name), "; ".join(what) or "defaults"))
    return rows


def _figure(b: Bench, df: pd.DataFrame, prefix: str) -> tuple[str | None, str]:
    if b.profile_png is not None:
        return figures.bytes_uri(b.profile_png, "image/png"), f"performance profile ({prefix}perf_profile.png)"
    if b.profile_svg is not None:
        uri = figures.bytes_uri(b.profile_svg.encode("utf-8"), "image/svg+xml")
        return uri, f"performance profile ({prefix}perf_profile.svg)"
    return figures.bench_figure(df), f"solve times drawn from {prefix}summary.csv"


def bench(res: Results) -> dict[str, Any] | None:
    """Per tier the key columns (every column in a collapsed table), the closed loop, meta, the profile."""
    b = res.bench
    if b is None:
        return None
    df = b.summary
    key = [c for c in KEY_COLUMNS if c in df.columns]
    if "config" in key:  # the configuration's label already names its solver and settings
        key = [c for c in key if c not in ("solver", "settings")]
    extra = ["tier"] if "tier" in df.columns else []
    every = extra + key + [c for c in df.columns if c not in key and c not in extra]
    groups: list[tuple[str, pd.DataFrame]] = (
        [(f"tier {t}", g) for t, g in df.groupby("tier", sort=False)] if "tier" in df.columns else [("", df)]
    )
    tables = [{"label": label, **_table(g, key or list(df.columns))} for label, g in groups]
    closed = None
    if b.closed_loop is not None and not b.closed_loop.empty:
        closed = _table(b.closed_loop, list(b.closed_loop.columns), (*_COUNTS, "max_h_s"))
    prefix = f"{b.folder}/" if b.folder else ""
    fig, caption = _figure(b, df, prefix)
    return {
        "tables": tables,
        "all": _table(df, every),
        "closed_loop": closed,
        "meta": _meta_rows(b.meta),
        "configs": _configs(b.meta),
        "versions": kv_rows(as_dict(b.meta.get("versions"))),
        "figure": fig,
        "caption": caption,
        "notes": b.notes,
        "prefix": prefix,
        "qpbenchmark": qpbenchmark_tables(b.qpbenchmark),
        "check_vs_qpbenchmark": [str(x) for x in b.meta.get("check_vs_qpbenchmark", []) or [] if isinstance(x, str)],
    }
