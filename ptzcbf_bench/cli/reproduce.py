"""``ptzcbf-bench reproduce``: the seed paper's ACC study (Figs. 2-7, a summary table, the report).

The default ``--out`` is ``results/seed`` (untracked); ``reports/seed`` is the committed reference.
A rerun into the same ``--out`` resumes: finished (scenario, method) groups whose files are
intact are reused (``--no-resume`` recomputes everything).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from ptzcbf_bench.cli import _overrides, add_list_option, add_max_memory, log, progress_bar, quiet
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.paths import usable_cpus

__all__ = ["register", "run", "verdict_table", "warn_findings"]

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
_VERDICTS = ("holds", "fails", "not_applicable", "error")
DEFAULT_OUT = "results/seed"
"""``--out``'s default: :data:`ptzcbf_bench.reproduce.DEFAULT_OUT`, repeated so that ``--help`` imports no
pandas (``tests/test_cli.py`` holds the two equal)."""


def register(subparsers: Any) -> None:
    """Add the ``reproduce`` subcommand to ``subparsers`` (an ``argparse`` sub-parser action)."""
    p = subparsers.add_parser("reproduce", help="run both seed scenarios and write Figs. 2-7 and a summary table")
    p.add_argument(
        "--out",
        default=DEFAULT_OUT,
        help=f"output folder (default {DEFAULT_OUT}; reports/seed is the committed reference); a rerun into it resumes",
    )
    add_list_option(
        p,
        "--method",
        "methods",
        "method(s) to run (names or module:Class): a comma list, or repeat the option (default: every "
        "registered method)",
    )
    p.add_argument("--solver", default="quadprog", help="registered solver name, or module:Class")
    p.add_argument(
        "--verify",
        nargs="?",
        const="ci",
        metavar="PROFILE",
        help="also check every property (hypothesis profile ci|dev|thorough; default ci) for the report",
    )
    p.add_argument(
        "--jobs", type=int, help="processes for the (scenario, method) groups (default: the usable CPUs, at most 2)"
    )
    p.add_argument(
        "--no-resume",
        dest="resume",
        action="store_false",
        help="recompute every group even where --out holds finished ones",
    )
    p.add_argument(
        "--no-viability",
        dest="viability",
        action="store_false",
        default=None,
        help="skip the methods' comparison on the viable part of each initial set (viability.json, the report's "
        "section 'Methods on the viable set', the viable_* columns of summary.csv)",
    )
    p.add_argument(
        "--viability-samples", type=int, metavar="N", help="starts drawn per scenario for that comparison (default 100)"
    )
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--dt", type=float)
    p.add_argument("--horizon", type=float)
    add_max_memory(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the study into ``--out`` and print its summary; ``args.argv`` (set by ``main``) is the command."""
    from ptzcbf_bench.reproduce import method_names, reproduce

    if args.jobs is not None and args.jobs < 1:
        raise InvalidArgument("--jobs", args.jobs, "expected a number of processes >= 1")
    if args.verify is not None:
        _check_profile(args.verify)
    if args.viability_samples is not None and args.viability_samples < 1:
        raise InvalidArgument("--viability-samples", args.viability_samples, "expected a number of starts >= 1")
    jobs = args.jobs if args.jobs is not None else min(2, usable_cpus())
    methods = method_names(args.methods) or None
    with progress_bar("reproduce seed study") as (prog, task):
        table = reproduce(
            args.out,
            methods=methods,
            solver=args.solver,
            overrides=_overrides(args) or None,
            progress=lambda n: prog.advance(task, n),
            on_total=lambda n: prog.update(task, total=n),
            command="ptzcbf-bench " + shlex.join(args.argv),
            jobs=jobs,
            verify_profile=args.verify,
            resume=args.resume,
            max_memory=args.max_memory,
            on_verify=None if quiet() else _verify_line,
            on_stage=None if quiet() else _stage_line,
            viability=args.viability,
            **({} if args.viability_samples is None else {"viability_samples": args.viability_samples}),
        )
    cols = [c for c in _SHOWN if c in table.columns]
    print(table[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    warn_findings(table)
    if args.verify is not None:
        from ptzcbf_bench.verify.verdict import read_verdicts

        _meta, verdicts = read_verdicts(Path(args.out) / "verdicts.json")
        print(f"\nverdicts (profile {args.verify}):")
        print(verdict_table(verdicts))
    print(
        f"wrote {args.out}/summary.csv, summary.md, figures and trajectories; report: {Path(args.out) / 'report.html'}"
    )
    return 0


def warn_findings(table: Any) -> None:
    """What ``simulate`` warns about, per scenario and method: runs that left the safe set, runs whose inputs
    are mostly the failure policy's (``failed_check``). Findings, not errors: the exit status stays 0."""
    import pandas as pd

    for (sc, method), g in table.groupby(["scenario", "method"], sort=False):
        hs = pd.to_numeric(g.get("max_h_s"), errors="coerce") if "max_h_s" in g else pd.Series(dtype=float)
        if (hs > 0).any():
            worst = g.loc[hs.idxmax()]
            log.warning(
                "%s on %s left the safe set in %d of %d cases: max h_s = %.6g (case %s)",
                method, sc, int((hs > 0).sum()), len(g), float(hs.max()), worst["case"],
            )  # fmt: skip
        checks = g["failed_check"].fillna("").astype(str) if "failed_check" in g else pd.Series(dtype=str)
        bad = checks[checks.str.strip() != ""]
        if len(bad):
            log.warning(
                "%s on %s: in %d of %d cases the inputs are mostly the failure policy's, not the QP's (case %s: %s)",
                method, sc, len(bad), len(g), g.loc[bad.index[0], "case"], bad.iloc[0],
            )  # fmt: skip


def _check_profile(profile: str) -> None:
    """``--verify PROFILE`` names a Hypothesis profile (checked before anything runs)."""
    from ptzcbf_bench.verify.profiles import PROFILES, profile_settings

    try:
        profile_settings(profile)
    except InvalidArgument:
        raise InvalidArgument("--verify", profile, f"unknown profile; expected one of {sorted(PROFILES)}") from None


_STARTED: list[float] = []


def _stage_line(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _verify_line(done: int, total: int, method: str, scenario: str, verdicts: list[Any]) -> None:
    """One stderr line per method x scenario checked (the verify phase takes minutes), with the time left
    estimated from the pairs done so far."""
    if done == 0:
        _STARTED[:] = [time.monotonic()]
        print(f"verify: checking {total} method x scenario pairs ...", file=sys.stderr, flush=True)
        return
    counts = {v: sum(1 for x in verdicts if x.verdict == v) for v in _VERDICTS}
    shown = ", ".join(f"{n} {v}" for v, n in counts.items() if n)
    seconds = sum(x.elapsed_s for x in verdicts)
    eta = ""
    if _STARTED and done < total:
        elapsed = time.monotonic() - _STARTED[0]
        left = elapsed / done * (total - done)
        eta = f"; {_clock(elapsed)} elapsed, about {_clock(left)} left"
    print(f"verify [{done}/{total}] {method} / {scenario}: {shown} ({seconds:.1f} s{eta})", file=sys.stderr, flush=True)


def _clock(seconds: float) -> str:
    """``1:05:09``, ``4:10``."""
    s = round(seconds)
    h, m = divmod(s // 60, 60)
    return f"{h}:{m:02d}:{s % 60:02d}" if h else f"{m}:{s % 60:02d}"


def verdict_table(verdicts: list[Any]) -> str:
    """Per method x scenario: how many properties hold, fail, do not apply or errored, and which fail."""
    import pandas as pd

    rows: dict[tuple[str, str], dict[str, Any]] = {}
    for v in verdicts:
        row = rows.setdefault(
            (v.method, v.scenario), {"method": v.method, "scenario": v.scenario, **dict.fromkeys(_VERDICTS, 0)}
        )
        row[v.verdict] += 1
        if v.verdict in ("fails", "error"):
            row["failing"] = ", ".join(filter(None, (row.get("failing", ""), v.property)))
    if not rows:
        return "(no verdicts)"
    table = pd.DataFrame(list(rows.values())).fillna("")
    return table.to_string(index=False)
