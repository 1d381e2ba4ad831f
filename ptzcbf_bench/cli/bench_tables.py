"""The tables ``ptzcbf-bench bench`` prints: the summary per tier, the closed loop, qpbenchmark's metrics.

Split from :mod:`ptzcbf_bench.cli.bench` (which re-exports :func:`print_summary` and
:func:`print_qpbenchmark`); rich is imported only when a table is printed.
"""

from __future__ import annotations

from typing import Any

__all__ = ["print_qpbenchmark", "print_summary"]

# (header, column, format) of the printed tables.
# fmt: off
_SUMMARY_TABLE = [
    ("config", "config", "s"), ("n", "n", "d"), ("success (check)", "success_rate", ".1%"),
    ("correct status", "correct_status_rate", ".1%"), ("check", "check_pass_rate", ".1%"),
    ("false opt", "n_false_optimal", "d"), ("false infeas", "n_false_infeasible", "d"),
    ("median us", "time_median_us", ".1f"), ("p99 us", "time_p99_us", ".1f"), ("sgm us", "time_sgm_us", ".1f"),
    ("x_err max", "x_err_max", ".2g"), ("iters", "iter_median", ".0f"),
]
_QPB_TABLE = [
    ("config", "config", "s"), ("tolerance", "qpb_profile", "s"), ("n", "n", "d"),
    ("qpb success", "success_rate", ".1%"), ("qpb correct status", "correct_status_rate", ".1%"),
    ("runtime sgm s", "runtime_sgm_s", ".3g"),
    ("runtime", "runtime_ratio", ".1f"), ("primal", "primal_ratio", ".1f"), ("dual", "dual_ratio", ".1f"),
    ("gap", "gap_ratio", ".1f"),
]
_CLOSED_TABLE = [
    ("tier", "tier", "s"), ("config", "config", "s"), ("steps", "steps", "d"), ("success", "success_rate", ".1%"),
    ("check", "check_pass_rate", ".1%"), ("claimed infeas", "claimed_infeasible_rate", ".1%"),
    ("fallback", "fallback_rate", ".1%"), ("max h_s", "max_h_s", ".3g"), ("max |dx|", "max_dx_ref", ".3g"),
    ("median us", "time_median_us", ".1f"), ("p99 us", "time_p99_us", ".1f"),
]
# fmt: on


def _num(v: Any, fmt: str) -> str:
    try:
        return "-" if v != v else format(v, fmt)
    except (TypeError, ValueError):
        return str(v)


def _table(title: str, cols: list[tuple[str, str, str]], rows: Any, left: tuple[str, ...]) -> Any:
    """A rich table of ``rows`` (a DataFrame), one column per ``(header, key, format)``."""
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    for head, _key, _fmt in cols:
        table.add_column(head, justify="left" if head in left else "right")
    for _, row in rows.iterrows():
        table.add_row(*(_num(row[key], fmt) for _h, key, fmt in cols))
    return table


def print_summary(summary: Any, closed: Any = None) -> None:
    """One table per tier (tiers are never mixed), then the closed-loop table."""
    from rich.console import Console

    console = Console(width=200)
    for tier, g in summary.groupby("tier", sort=False):
        title = f"tier {tier} (times over successful solves; sgm shift 10 us)"
        console.print(_table(title, _SUMMARY_TABLE, g, ("config",)))
    if closed is not None and len(closed):
        title = "closed loop (each configuration drives its own runs)"
        console.print(_table(title, _CLOSED_TABLE, closed, ("tier", "config")))


def print_qpbenchmark(qpb: Any, differences: list[str] | None = None) -> None:
    """qpbenchmark's metrics, one table per tier (ratios: shifted geometric means over the best, shift 10),
    then why its success differs from the check's where it does (``aggregate.check_vs_qpbenchmark``)."""
    from rich.console import Console

    console = Console(width=200)
    for tier, g in qpb.groupby("tier", sort=False):
        title = (
            f"tier {tier}, qpbenchmark's metrics (qpb success: claimed found and absolute residuals < the profile's "
            "tolerance, qpbenchmark's definition, not the check's; sgm shift 10)"
        )
        console.print(_table(title, _QPB_TABLE, g, ("config", "tolerance")))
    for line in differences or ():
        console.print(line, markup=False, highlight=False)
