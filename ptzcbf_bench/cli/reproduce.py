"""``ptzcbf-bench reproduce``: the seed paper's ACC study (Figs. 2-7, a summary table, the report)."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path
from typing import Any

from ptzcbf_bench.cli import _overrides, _progress
from ptzcbf_bench.model.errors import InvalidArgument

__all__ = ["register", "run"]

# The summary columns printed at the end (those the table has).
_SHOWN = (
    "scenario",
    "case",
    "method",
    "abs_vf_err_at_T",
    "t_within_0.1_s",
    "max_h_s",
    "input_use",
    "max_delta1",
    "n_failures",
)


def register(subparsers: Any) -> None:
    """Add the ``reproduce`` subcommand to ``subparsers`` (an ``argparse`` sub-parser action)."""
    p = subparsers.add_parser("reproduce", help="run both seed scenarios and write Figs. 2-7 and a summary table")
    p.add_argument("--out", default="reports/seed", help="output folder (default reports/seed)")
    p.add_argument(
        "--method",
        dest="methods",
        action="append",
        default=None,
        help="method(s) to run (repeatable; default: every registered method)",
    )
    p.add_argument("--solver", default="quadprog")
    p.add_argument(
        "--verify",
        nargs="?",
        const="ci",
        default=None,
        metavar="PROFILE",
        help="also check every property (hypothesis profile ci|dev|thorough; default ci) for the report",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="processes for the (scenario, method) groups (default: the CPU count, at most 2)",
    )
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--dt", type=float, default=None)
    p.add_argument("--horizon", type=float, default=None)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the study into ``--out`` and print its summary; ``args.argv`` (set by ``main``) is the command."""
    import os

    from ptzcbf_bench.reproduce import reproduce

    if args.jobs is not None and args.jobs < 1:
        raise InvalidArgument("--jobs", args.jobs, "expected a number of processes >= 1")
    jobs = args.jobs if args.jobs is not None else max(1, min(2, os.cpu_count() or 1))

    with _progress("reproduce seed study") as (prog, task):
        table = reproduce(
            args.out,
            methods=args.methods,
            solver=args.solver,
            overrides=_overrides(args) or None,
            progress=lambda n: prog.advance(task, n),
            on_total=lambda n: prog.update(task, total=n),
            command="ptzcbf-bench " + shlex.join(args.argv),
            jobs=jobs,
            verify_profile=args.verify,
        )
    cols = [c for c in _SHOWN if c in table.columns]
    print(table[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(
        f"wrote {args.out}/summary.csv, summary.md, figures and trajectories; report: {Path(args.out) / 'report.html'}"
    )
    return 0
