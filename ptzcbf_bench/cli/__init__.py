"""The ``ptzcbf-bench`` command line: list, simulate, reproduce, verify, bench, report, sweep.

Exit statuses: 0 done; 1 done, but the result needs attention (``simulate``: the run
diverged, i.e. stopped early at a non-finite state; the file is written); 2 an error: one
line on stderr, nothing half-written left behind (``--debug`` shows the traceback); 130
interrupted.

``--quiet`` (errors only, no progress bars) and ``--verbose`` (also what is being done) set
the level of the library's ``ptzcbf_bench`` logger, whose records the command line prints to
stderr as ``ptzcbf-bench: warning: ...``; progress bars go to stderr when it is a terminal.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import re
import sys
from collections.abc import Iterator, Sequence
from types import ModuleType
from typing import Any, NoReturn

from ptzcbf_bench.cli.list import list_rows as list_rows
from ptzcbf_bench.model.errors import InvalidArgument, PtzcbfError

# NB: importing the submodule ``ptzcbf_bench.cli.list`` binds the name ``list`` in this
# module's namespace to it, so the builtin ``list`` is not used in this file.

__all__ = ["LOGGER", "build_parser", "main", "memory_size"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit status 2), like every other error here."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


# Each subcommand is a module ``ptzcbf_bench.cli.<name>`` with ``register(subparsers)``, which sets
# ``run(args) -> int``; a missing module adds nothing. The order here is the order of ``--help``.
_COMMANDS = ("list", "simulate", "reproduce", "verify", "bench", "report", "sweep", "viability")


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


def _global_flags(parser: argparse.ArgumentParser, default: Any) -> None:
    """``--debug``, ``--quiet``, ``--verbose`` (before or after the subcommand)."""
    parser.add_argument("--debug", action="store_true", default=default, help="show tracebacks on errors")
    parser.add_argument(
        "-q", "--quiet", action="count", default=default, help="print errors only (no warnings, no progress)"
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=default, help="also say what is being done (-vv: debug)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="ptzcbf-bench", description="Verify and benchmark barrier-QP controllers (PT-ZCBF and friends)."
    )
    _global_flags(parser, None)
    sub = parser.add_subparsers(dest="command", required=True)
    for mod in _command_modules():
        mod.register(sub)
    for subparser in {id(p): p for p in sub.choices.values()}.values():
        _global_flags(subparser, argparse.SUPPRESS)  # given after the subcommand: the same flags
    return parser


LOGGER = "ptzcbf_bench"
"""The library's logger (the command line prints its records to stderr)."""
log = logging.getLogger(f"{LOGGER}.cli")


class _StderrHandler(logging.Handler):
    """``ptzcbf-bench: warning: ...`` lines on whatever ``sys.stderr`` is when a record comes."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            level = "" if record.levelno == logging.INFO else f"{record.levelname.lower()}: "
            sys.stderr.write(f"ptzcbf-bench: {level}{record.getMessage()}\n")
        except Exception:  # noqa: BLE001 - logging must never break the command
            self.handleError(record)


@contextlib.contextmanager
def _logging(verbosity: int) -> Iterator[None]:
    """The CLI's handler on the library's logger for one command (removed afterwards)."""
    logger = logging.getLogger(LOGGER)
    level = {-1: logging.ERROR, 0: logging.WARNING, 1: logging.INFO}.get(max(-1, min(verbosity, 2)), logging.DEBUG)
    handler, old_level = _StderrHandler(), logger.level
    logger.addHandler(handler)
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)


def main(argv: Sequence[str] | None = None) -> int:
    arguments = [*(sys.argv[1:] if argv is None else argv)]
    parser = build_parser()
    args = parser.parse_args(arguments)
    args.argv = arguments
    args.debug = bool(args.debug)
    with _logging((args.verbose or 0) - (args.quiet or 0)):
        try:
            return int(args.run(args))
        except PtzcbfError as exc:
            if args.debug:
                raise
            return _fail(str(exc))
        except OSError as exc:  # the system refused something no check foresaw: still one line
            if args.debug:
                raise
            where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
            return _fail(f"{exc.strerror or exc}{where}")
        except MemoryError:
            if args.debug:
                raise
            return _fail("out of memory (shorten the run; see --max-memory)")
        except KeyboardInterrupt:
            print("ptzcbf-bench: interrupted", file=sys.stderr)
            return 130


def _fail(message: str) -> int:
    print(f"ptzcbf-bench: error: {' '.join(message.split())}", file=sys.stderr)
    return 2


def quiet() -> bool:
    """``--quiet`` is in force (the library's logger shows errors only)."""
    return logging.getLogger(LOGGER).getEffectiveLevel() >= logging.ERROR


def progress_console() -> Any:
    """The rich console progress bars draw on: stderr; ``None`` when it is not a terminal or with ``--quiet``."""
    from rich.console import Console

    console = Console(stderr=True)
    return console if console.is_terminal and not quiet() else None


_SIZE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:e[+-]?[0-9]+)?)\s*([kmgt]?i?b?)?\s*$", re.IGNORECASE)


def memory_size(text: str) -> float | None:
    """``--max-memory`` values: ``4GiB``, ``500MB``, ``2G``, ``1e9`` (bytes); ``0``/``none``: no limit."""
    if text.strip().lower() in ("0", "none", "off", "unlimited"):
        return None
    match = _SIZE.match(text)
    if not match:
        raise argparse.ArgumentTypeError(f"{text!r} is not a size (e.g. 4GiB, 500MB, or 0 for no limit)")
    number, unit = float(match.group(1)), (match.group(2) or "").lower()
    power = {"": 0, "k": 1, "m": 2, "g": 3, "t": 4}[unit[:1] if unit[:1] != "b" else ""]
    base = 1000 if unit in ("kb", "mb", "gb", "tb") else 1024
    return number * base**power


DEFAULT_MAX_MEMORY = 2 * 1024**3
"""``--max-memory``'s default: :data:`ptzcbf_bench.engine.simulate.DEFAULT_MAX_MEMORY`, repeated here so that
building the parser imports no engine (``tests/test_cli.py`` holds the two equal)."""


def add_max_memory(p: argparse.ArgumentParser) -> None:
    """The ``--max-memory`` option of the commands that simulate."""
    p.add_argument(
        "--max-memory",
        type=memory_size,
        default=DEFAULT_MAX_MEMORY,
        metavar="SIZE",
        help=f"refuse a run whose estimated memory is larger (default {DEFAULT_MAX_MEMORY / 1024**3:g} GiB; "
        "e.g. 8GiB; 0: no limit)",
    )


def add_list_option(p: argparse.ArgumentParser, flag: str, dest: str, help: str) -> None:
    """A repeatable option collected into the list ``args.<dest>`` (``None`` when not given)."""
    p.add_argument(flag, dest=dest, action="append", help=help)


def add_kv_option(p: argparse.ArgumentParser, flag: str, dest: str, help: str, metavar: str = "KEY=VALUE") -> None:
    """A repeatable ``KEY=VALUE`` option collected into the list ``args.<dest>``."""
    p.add_argument(flag, dest=dest, action="append", default=[], metavar=metavar, help=help)


def parse_sets(items: list[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` items: numbers or ``none`` as ``simulate`` reads them; ``a,b,c`` a vector (``x0``)."""
    from ptzcbf_bench.model.scenario import parse_set

    scalars = [i for i in items if "," not in i.partition("=")[2]]
    out: dict[str, Any] = dict(parse_set(scalars))
    for item in items:
        key, _, text = item.partition("=")
        if "," not in text:
            continue
        key = key.strip()
        if key in out:
            raise InvalidArgument("--set", item, f"{key!r} is already set; give each key once")
        try:
            out[key] = [float(t) for t in text.split(",")]
        except ValueError:
            raise InvalidArgument("--set", item, "expected comma-separated numbers") from None
    return out


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    ov: dict[str, Any] = parse_sets(args.sets)
    for key in ("dt", "horizon"):
        value = getattr(args, key)
        if value is None:
            continue
        if key in ov:
            raise InvalidArgument(f"--{key}", value, f"--set {key}={ov[key]!r} gives it too; give it once")
        ov[key] = value
    return ov


@contextlib.contextmanager
def progress_bar(
    description: str, unit: str = "steps", *, fields: str = "", auto_refresh: bool = True, **values: Any
) -> Iterator[Any]:
    """The progress bar every long stage draws (simulate, reproduce, bench, sweep): what, a bar, done/total
    ``unit``, elapsed time and the estimate of the time left; on stderr, only on a terminal, not with ``--quiet``.

    Yields ``(progress, task)``; set the total with ``progress.update(task, total=N)`` once it is known.
    ``fields`` is a format string of extra task fields (``"{task.fields[failed]} failed"``) given in ``values``.
    ``auto_refresh=False`` (``bench``: no refresh thread while timing) leaves the redraws to the caller.
    """
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = progress_console()
    columns: list[Any] = [
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn(unit),
    ]
    if fields:
        columns.append(TextColumn(fields))
    columns += [TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn()]
    with Progress(
        *columns,
        console=console,
        disable=console is None,
        auto_refresh=auto_refresh,
        refresh_per_second=2,
    ) as prog:
        yield prog, prog.add_task(description, total=None, **values)


def scenario_file_registry(path: str, reg: Any) -> tuple[str, Any]:
    """A scenario file (``*.toml``) loaded as ``simulate`` does, in a registry of its own under its name.

    For subcommands that look scenarios up by name: returns ``(name, registry)``; the file's
    scenario replaces a registered one of the same name there only, never in ``reg``.
    """
    from ptzcbf_bench.model.registry import Registry
    from ptzcbf_bench.model.scenario_toml import load_scenario

    sc = load_scenario(path, reg)
    own = Registry()
    own.register("scenarios", sc.name, sc, source=path, replace=True)
    return sc.name, own


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
