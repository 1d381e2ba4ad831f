"""The ``ptzcbf-bench`` command line: list, simulate, reproduce.

Errors print one line to stderr and exit with status 2 (``--debug`` shows the traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import shlex
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from ptzcbf_bench.model.errors import InvalidArgument, PtzcbfError

__all__ = ["build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit status 2), like every other error here."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="ptzcbf-bench", description="Verify and benchmark barrier-QP controllers (PT-ZCBF and friends)."
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("list", help="list registered methods, solvers, systems and scenarios")
    p.add_argument("--json", action="store_true", help="machine-readable output")

    p = sub.add_parser("simulate", help="run one closed-loop simulation and write it as CSV or Parquet")
    p.add_argument("--scenario", required=True, help="registered scenario name, or a scenario TOML file")
    p.add_argument("--method", default="pt_zcbf")
    p.add_argument("--solver", default="quadprog")
    p.add_argument("--profile", default="default", help="solver settings profile: default | matched")
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario parameter (repeatable); setting the swept one runs a single case",
    )
    p.add_argument(
        "--method-param",
        dest="method_params",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a method parameter (repeatable; e.g. base=clf_cbf for segmented)",
    )
    p.add_argument("--dt", type=float, default=None, help="step, s")
    p.add_argument("--horizon", type=float, default=None, help="horizon, s")
    p.add_argument(
        "--on-failure",
        default="hold",
        choices=["hold", "raise", "fallback", "backup"],
        help="policy when a solve fails the independent check (see QPController)",
    )
    p.add_argument("--fallback-solvers", default="", help="comma-separated solvers for --on-failure fallback")
    p.add_argument(
        "--engine",
        default="auto",
        choices=["auto", "fast", "generic"],
        help="closed-loop engine (auto: the fast engine where it applies; the same trajectory bit for bit)",
    )
    p.add_argument("--out", required=True, help="output file (.csv or .parquet)")

    p = sub.add_parser("reproduce", help="run both seed scenarios and write Figs. 2-7 and a summary table")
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
    for mod in _command_modules():
        mod.register(sub)
    return parser


# Further subcommands live in their own modules ``ptzcbf_bench.cli.<name>``, each with
# ``register(subparsers)`` (adds its parser, with ``set_defaults(run=...)``) and the
# ``run(args) -> int`` it names. A module that is not there simply adds nothing.
_EXTRA_COMMANDS = ("verify", "bench", "report", "sweep")


def _command_modules() -> list[Any]:
    import importlib

    mods = []
    for name in _EXTRA_COMMANDS:
        modname = f"ptzcbf_bench.cli.{name}"
        try:
            mods.append(importlib.import_module(modname))
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise
    return mods


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(args_list)
    try:
        if args.command == "list":
            return _cmd_list(args)
        if args.command == "simulate":
            return _cmd_simulate(args)
        if args.command == "reproduce":
            return _cmd_reproduce(args, args_list)
        return int(args.run(args))
    except PtzcbfError as exc:
        if args.debug:
            raise
        print(f"ptzcbf-bench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ptzcbf-bench: interrupted", file=sys.stderr)
        return 130


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    from ptzcbf_bench.model.scenario import parse_set

    ov: dict[str, Any] = parse_set(args.sets)
    if args.dt is not None:
        ov["dt"] = args.dt
    if args.horizon is not None:
        ov["horizon"] = args.horizon
    return ov


def list_rows() -> dict[str, list[dict[str, str]]]:
    """What ``ptzcbf-bench list`` shows, as data (the meta-tests compare it with the registry)."""
    from ptzcbf_bench.model.registry import KINDS, registry

    reg = registry()
    out: dict[str, list[dict[str, str]]] = {}
    for kind in KINDS:
        rows = []
        for entry in reg.entries(kind):
            row = {"name": entry.name, "source": entry.source}
            obj = entry.obj
            if kind == "solvers":
                av = obj.availability()
                row.update(available="yes" if av.available else "no", version=av.version, reason=av.reason)
            elif kind == "scenarios":
                row["description"] = obj.description
            else:
                doc = (getattr(obj, "__doc__", "") or "").strip().splitlines()
                row["description"] = doc[0] if doc else ""
            rows.append(row)
        for (k, name), err in sorted(reg.broken.items()):
            if k == kind:
                rows.append({"name": name, "source": "BROKEN", "description": err, "available": "no"})
        out[kind] = rows
    return out


def _cmd_list(args: argparse.Namespace) -> int:
    rows = list_rows()
    if args.json:
        import json

        print(json.dumps(rows, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    console = Console(width=160)
    for kind, items in rows.items():
        if not items:
            continue
        table = Table(title=kind, title_justify="left")
        cols = list(dict.fromkeys(k for r in items for k in r))
        for c in cols:
            table.add_column(c, overflow="fold")
        for r in items:
            table.add_row(*(r.get(c, "") for c in cols))
        console.print(table)
    return 0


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


def _cmd_simulate(args: argparse.Namespace) -> int:
    from ptzcbf_bench.engine.io import write_table
    from ptzcbf_bench.engine.run import run_case
    from ptzcbf_bench.engine.simulate import n_steps
    from ptzcbf_bench.model.registry import registry

    out = Path(args.out)
    if out.suffix.lower() not in (".csv", ".parquet"):
        raise InvalidArgument("--out", args.out, "expected a .csv or .parquet file name")
    if out.parent and not out.parent.is_dir():
        what = "is not a folder" if out.parent.exists() else "does not exist"
        raise InvalidArgument("--out", args.out, f"{str(out.parent)!r} {what}")
    from ptzcbf_bench.model.scenario import parse_options
    from ptzcbf_bench.model.scenario_toml import load_scenario

    reg = registry()
    scenario = load_scenario(args.scenario, reg)
    reg.method(args.method)
    reg.solver(args.solver)
    fallbacks = [s.strip() for s in args.fallback_solvers.split(",") if s.strip()]
    for name in fallbacks:
        reg.solver(name)
    if args.on_failure == "fallback" and not fallbacks:
        raise InvalidArgument("--fallback-solvers", args.fallback_solvers, "--on-failure fallback needs solvers")
    cases = scenario.cases(_overrides(args))
    if len(cases) != 1:
        raise InvalidArgument(
            "--set",
            args.sets,
            f"scenario {scenario.name!r} sweeps {scenario.sweep!r} over {len(cases)} values; "
            f"pick one with --set {scenario.sweep}=VALUE (simulate writes one run)",
        )
    case = cases[0]
    with _progress(f"{scenario.name} {case.label} {args.method}/{args.solver}") as (prog, task):
        prog.update(task, total=n_steps(case.dt, case.horizon))
        traj = run_case(
            case,
            args.method,
            args.solver,
            solver_profile=args.profile,
            on_failure=args.on_failure,
            fallback_solvers=fallbacks,
            method_params=parse_options(args.method_params, "--method-param"),
            progress=lambda n: prog.advance(task, n),
            engine=args.engine,
        )
    df = traj.to_frame()
    write_table(df, out)
    fails = int((df["status"] != "optimal").sum())
    print(
        f"wrote {out} ({len(df)} rows); max h_s = {df['h_s'].max():.6g}; non-optimal steps: {fails}; "
        f"engine: {traj.meta['engine']}"
    )
    return 0


def _cmd_reproduce(args: argparse.Namespace, argv: list[str]) -> int:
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
            command="ptzcbf-bench " + shlex.join(argv),
            jobs=jobs,
            verify_profile=args.verify,
        )
    cols = [
        c
        for c in (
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
        if c in table.columns
    ]
    print(table[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(
        f"wrote {args.out}/summary.csv, summary.md, figures and trajectories; report: {Path(args.out) / 'report.html'}"
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
