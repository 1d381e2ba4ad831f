"""``ptzcbf-bench report RESULTS_DIR -o reports/NAME.html``: one self-contained HTML report of saved results."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ptzcbf_bench.cli import log
from ptzcbf_bench.model.errors import InvalidArgument

__all__ = ["register", "run"]

# build_report's argument names -> how the user wrote them on the command line.
_CLI_NAMES = {"results_dir": "RESULTS_DIR", "out_html": "-o/--output"}


def register(subparsers: Any) -> None:
    """Add the ``report`` subcommand to ``subparsers`` (an ``argparse`` sub-parser action)."""
    p = subparsers.add_parser(
        "report",
        help="build one self-contained HTML report from a results folder (reproduce, bench or sweep output)",
    )
    p.add_argument(
        "results_dir",
        metavar="RESULTS_DIR",
        help="a folder written by `ptzcbf-bench reproduce`, `bench` or `sweep` with --out (told apart by its files)",
    )
    p.add_argument("-o", "--output", metavar="FILE.html", help="the report to write (default RESULTS_DIR/report.html)")
    p.add_argument("--title", help="page title (default: the results folder's name)")
    p.add_argument(
        "--allow-partial",
        action="store_true",
        help="report a folder some of whose files cannot be read (the report's first screen names them; "
        "default: name them on stderr, exit 2, write nothing)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Build the report; errors are :class:`InvalidArgument` naming ``RESULTS_DIR`` (checked first) or ``-o``."""
    from ptzcbf_bench.report import build_report

    out = Path(args.output) if args.output else Path(args.results_dir) / "report.html"
    try:
        damaged: list[str] = []
        path = build_report(args.results_dir, out, title=args.title, allow_partial=args.allow_partial, damaged=damaged)
    except InvalidArgument as exc:
        if exc.name in _CLI_NAMES:
            raise InvalidArgument(_CLI_NAMES[exc.name], exc.value, exc.reason) from None
        raise
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    if damaged:
        from ptzcbf_bench.report.build import damaged_message

        log.warning("partial report: %s", damaged_message(damaged).split(" (rerun")[0])
    return 0
