"""The ``ptzcbf-bench`` command line: list, simulate, reproduce, verify, bench, report, sweep.

Errors print one line to stderr and exit with status 2 (``--debug`` shows the traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import sys
from collections.abc import Iterator, Sequence
from types import ModuleType
from typing import Any, NoReturn

from ptzcbf_bench.cli.list import list_rows as list_rows
from ptzcbf_bench.model.errors import PtzcbfError

# NB: importing the submodule ``ptzcbf_bench.cli.list`` binds the name ``list`` in this
# module's namespace to it, so the builtin ``list`` is not used in this file.

__all__ = ["build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit status 2), like every other error here."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


# Every subcommand lives in its own module ``ptzcbf_bench.cli.<name>``, with
# ``register(subparsers)`` (adds its parser, with ``set_defaults(run=...)``) and the
# ``run(args) -> int`` it names; ``main`` also puts the arguments it parsed on ``args.argv``.
# A module that is not there simply adds nothing. The order here is the order of ``--help``.
_COMMANDS = ("list", "simulate", "reproduce", "verify", "bench", "report", "sweep")


def _command_modules() -> Iterator[ModuleType]:
    for name in _COMMANDS:
        modname = f"ptzcbf_bench.cli.{name}"
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise
            continue
        yield mod


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="ptzcbf-bench", description="Verify and benchmark barrier-QP controllers (PT-ZCBF and friends)."
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)
    for mod in _command_modules():
        mod.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    arguments = [*(sys.argv[1:] if argv is None else argv)]
    parser = build_parser()
    args = parser.parse_args(arguments)
    args.argv = arguments
    try:
        return int(args.run(args))
    except PtzcbfError as exc:
        if args.debug:
            raise
        print(f"ptzcbf-bench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ptzcbf-bench: interrupted", file=sys.stderr)
        return 130


# Shared by the subcommands (``simulate``, ``reproduce``).


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    from ptzcbf_bench.model.scenario import parse_set

    ov: dict[str, Any] = parse_set(args.sets)
    if args.dt is not None:
        ov["dt"] = args.dt
    if args.horizon is not None:
        ov["horizon"] = args.horizon
    return ov


@contextlib.contextmanager
def _progress(description: str) -> Iterator[Any]:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} steps"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        transient=False,
    ) as prog:
        yield prog, prog.add_task(description, total=None)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
