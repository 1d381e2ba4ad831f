"""``ptzcbf-bench verify``: property checks of method x scenario x property, a table and verdicts.json.

::

    ptzcbf-bench verify --method pt_zcbf --scenario acc_seed_4_2 [--property KEY ...]
        [--profile ci|dev|thorough] [--solver quadprog] [--seed N] --out verdicts.json

``--method``, ``--scenario`` and ``--property`` repeat; left out, every registered
one is checked. Exit status 0 when every verdict was produced (a claim that fails
is a finding, not an error); 1 with ``--strict`` if any verdict is ``fails`` or
``error``; 2 for a usage error (one line on stderr).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["register", "run"]

_STYLE = {"holds": "green", "fails": "red", "not_applicable": "dim", "error": "bold magenta"}


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "verify", help="check the paper's claims (properties) of methods on scenarios; write verdicts.json"
    )
    p.add_argument("--method", dest="methods", action="append", default=None, help="method (repeatable; default all)")
    p.add_argument(
        "--scenario", dest="scenarios", action="append", default=None, help="scenario (repeatable; default all)"
    )
    p.add_argument(
        "--property", dest="properties", action="append", default=None, help="property key (repeatable; default all)"
    )
    p.add_argument("--profile", default="ci", help="Hypothesis profile: ci (default, deterministic) | dev | thorough")
    p.add_argument("--solver", default="quadprog")
    p.add_argument("--solver-profile", default="default", help="solver settings profile: default | matched")
    p.add_argument(
        "--seed", type=int, default=None, help="search seed (default: stable per method x scenario under ci)"
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="processes for the method x scenario pairs (default: the CPU count, at most 2; same verdicts)",
    )
    p.add_argument("--out", default="verdicts.json", help="output JSON file (default verdicts.json)")
    p.add_argument("--strict", action="store_true", help="exit 1 if any verdict is 'fails' or 'error'")
    p.set_defaults(run=run)


def _table(verdicts: list[Any]) -> Any:
    from rich.table import Table

    table = Table(title="verdicts", title_justify="left", show_lines=False)
    for col in ("method", "scenario", "property", "verdict", "counterexample / note", "cause", "s"):
        table.add_column(col, overflow="fold")
    for v in verdicts:
        if v.verdict == "fails" and v.counterexample is not None:
            where = v.counterexample.short()
        elif v.verdict in ("not_applicable", "error"):
            where = v.message
        else:
            where = v.note
        table.add_row(
            v.method,
            v.scenario,
            v.property,
            f"[{_STYLE.get(v.verdict, '')}]{v.verdict}[/]",
            where[:220],
            v.cause[:220],
            f"{v.elapsed_s:.1f}",
        )
    return table


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from ptzcbf_bench.model.errors import InvalidArgument
    from ptzcbf_bench.model.registry import registry
    from ptzcbf_bench.verify.core import verdict_meta, verify
    from ptzcbf_bench.verify.strategies import profile_settings
    from ptzcbf_bench.verify.verdict import write_verdicts

    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise InvalidArgument("--out", args.out, "expected a .json file name")
    if str(out.parent) and not out.parent.exists():
        raise InvalidArgument("--out", args.out, f"folder {str(out.parent)!r} does not exist")
    settings = profile_settings(args.profile)
    reg = registry()
    console = Console(width=200, stderr=False)
    t0 = time.perf_counter()
    done: list[Any] = []

    def progress(v: Any) -> None:
        done.append(v)
        console.print(f"[{len(done)}] {v.method} / {v.scenario} / {v.property}: {v.verdict} ({v.elapsed_s:.1f} s)")

    verdicts = verify(
        args.methods,
        args.scenarios,
        args.properties,
        solver=args.solver,
        solver_profile=args.solver_profile,
        settings=args.profile,
        seed=args.seed,
        reg=reg,
        on_verdict=progress,
        jobs=_jobs(args.jobs),
    )
    elapsed = time.perf_counter() - t0
    command = "ptzcbf-bench " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["verify"] else "ptzcbf-bench verify"
    meta = verdict_meta(
        profile=args.profile,
        settings=settings,
        solver=args.solver,
        solver_profile=args.solver_profile,
        command=command,
        elapsed_s=elapsed,
        reg=reg,
    )
    write_verdicts(out, verdicts, meta)
    console.print(_table(verdicts))
    counts: dict[str, int] = {}
    for v in verdicts:
        counts[v.verdict] = counts.get(v.verdict, 0) + 1
    console.print(
        f"wrote {out} ({len(verdicts)} verdicts: "
        + ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))
        + f") in {elapsed:.1f} s"
    )
    if args.strict and (counts.get("fails") or counts.get("error")):
        return 1
    return 0


def _jobs(value: int | None) -> int:
    """``--jobs``: the given number (>= 1), or the usable CPUs, at most 2."""
    import os

    from ptzcbf_bench.model.errors import InvalidArgument

    if value is None:
        try:
            return max(1, min(2, len(os.sched_getaffinity(0))))
        except AttributeError:  # pragma: no cover - not on Linux
            return max(1, min(2, os.cpu_count() or 1))
    if value < 1:
        raise InvalidArgument("--jobs", value, "expected a number of processes >= 1")
    return value
