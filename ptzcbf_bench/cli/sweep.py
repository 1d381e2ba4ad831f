"""``ptzcbf-bench sweep``: many cases, resumable, on one core, local processes or a Dask cluster.

Every argument is checked here (numbers too), so a bad one gives a one-line typed error.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import shlex
import sys
from pathlib import Path
from typing import Any

from ptzcbf_bench.cli import add_kv_option, log
from ptzcbf_bench.model.errors import InvalidArgument

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``sweep`` subcommand to the main parser's ``subparsers``."""
    p = subparsers.add_parser(
        "sweep",
        help="run scenario x method x solver x parameter cases; resumable, serial/processes/dask",
        description=(
            "Run every case and store it under OUT/cases/<content key>; a rerun skips finished cases. "
            "OUT/sweep.csv (one row per finished case) is rebuilt at the end. Comma lists give products."
        ),
    )
    # --scenario and --out are checked in run() (argparse would print its usage: two lines)
    p.add_argument("--scenario", help="scenario name(s) or TOML file(s), comma-separated (required)")
    p.add_argument("--method", default="pt_zcbf", help="method name(s), comma-separated")
    p.add_argument("--solver", default="quadprog", help="solver name(s), comma-separated")
    p.add_argument("--profile", default="default", help="solver profile(s): default | matched, comma-separated")
    add_kv_option(
        p,
        "--set",
        "sets",
        "scenario parameter (repeatable); several values sweep it (Cartesian product)",
        "KEY=VALUE[,VALUE...]",
    )
    add_kv_option(
        p, "--setting", "settings", "solver setting by the solver's name (repeatable; number, true/false or text)"
    )
    p.add_argument("--dt", help="step, s")
    p.add_argument("--horizon", help="horizon, s")
    p.add_argument("--on-failure", default="hold", help="raise | hold | fallback | backup (see QPController)")
    p.add_argument("--fallback-solvers", default="", help="comma-separated solvers for --on-failure fallback")
    p.add_argument("--executor", default="auto", help="auto | serial | processes | dask (default auto)")
    p.add_argument("--workers", help="worker processes of the processes executor (default: the usable CPUs)")
    p.add_argument("--dask-local", metavar="N", help="start a local Dask cluster of N workers")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="use a running Dask scheduler")
    p.add_argument("--connect-timeout", default="10", metavar="S", help="seconds to wait for --scheduler")
    p.add_argument("--tls-ca-file", metavar="PEM", help="CA certificate of a tls:// scheduler")
    p.add_argument("--tls-cert", metavar="PEM", help="client certificate for a tls:// scheduler")
    p.add_argument("--tls-key", metavar="PEM", help="client private key for a tls:// scheduler")
    p.add_argument("--force", action="store_true", help="recompute finished cases too")
    p.add_argument("--out", help="results folder (required)")
    p.set_defaults(run=run)


def _number(name: str, text: str | None, *, integer: bool = False) -> Any:
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise InvalidArgument(name, text, "expected a number") from None
    if integer:
        if not value.is_integer():
            raise InvalidArgument(name, text, "expected a whole number")
        return int(value)
    return value


def _names(text: str) -> list[str]:
    return [s.strip() for s in text.split(",")]


def _parse_sets(items: list[str]) -> tuple[dict[str, Any], dict[str, list[Any]]]:
    """``KEY=V`` into overrides, ``KEY=V1,V2`` into grid axes (each value a number or none)."""
    from ptzcbf_bench.model.scenario import parse_set

    fixed: dict[str, Any] = {}
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise InvalidArgument("--set", item, "expected KEY=VALUE")
        values: list[Any] = []
        for part in text.split(","):
            try:
                values.extend(parse_set([f"{key}={part}"]).values())
            except InvalidArgument:
                raise InvalidArgument("--set", item, f"value {part.strip()!r} is not a number (or 'none')") from None
        if len(values) == 1:
            fixed[key.strip()] = values[0]
        else:
            grid[key.strip()] = values
    return fixed, grid


def run(args: argparse.Namespace) -> int:
    """Plan, run and summarise a sweep; 0 on success, 130 if interrupted (finished cases kept)."""
    from ptzcbf_bench.cli import progress_bar
    from ptzcbf_bench.model.controller import FAILURE_POLICIES
    from ptzcbf_bench.model.scenario import parse_options
    from ptzcbf_bench.sweep.core import plan_sweep, run_sweep

    for flag, value in (("--scenario", args.scenario), ("--out", args.out)):
        if value is None or not str(value).strip():
            raise InvalidArgument(flag, value, "required")
    fixed, grid = _parse_sets(args.sets)
    for flag, attr in (("--dt", "dt"), ("--horizon", "horizon")):
        value = _number(flag, getattr(args, attr))
        if value is not None:
            if not math.isfinite(value) or value <= 0:
                raise InvalidArgument(flag, getattr(args, attr), "expected a finite number > 0 (seconds)")
            fixed[attr] = value
            grid.pop(attr, None)
    workers = _number("--workers", args.workers, integer=True)
    dask_local = _number("--dask-local", args.dask_local, integer=True)
    timeout = _number("--connect-timeout", args.connect_timeout)
    if args.on_failure not in FAILURE_POLICIES:
        raise InvalidArgument("--on-failure", args.on_failure, f"expected one of {FAILURE_POLICIES}")
    cases = plan_sweep(
        _names(args.scenario),
        _names(args.method),
        _names(args.solver),
        overrides=fixed,
        grid=grid,
        profiles=_names(args.profile),
        solver_settings=parse_options(args.settings, "--setting"),
        on_failure=args.on_failure,
        fallback_solvers=[s for s in _names(args.fallback_solvers) if s],
    )
    counts = {"done": 0, "skipped": 0, "failed": 0}
    bar = progress_bar(
        "sweep", "cases", fields="{task.fields[skipped]} skipped, {task.fields[failed]} failed", skipped=0, failed=0
    )
    progress: Any = None

    def on_event(event: str, case: Any) -> None:
        counts[event] += 1
        progress.update(task, advance=1, skipped=counts["skipped"], failed=counts["failed"])

    try:
        with _tls(args), bar as (progress, task):
            progress.update(task, total=len(cases))
            result = run_sweep(
                cases,
                args.out,
                executor=args.executor,
                workers=workers,
                scheduler=args.scheduler,
                dask_local=dask_local,
                connect_timeout=timeout,
                force=args.force,
                progress=on_event,
                command=shlex.join(sys.argv),  # this process's command line (for run.json)
            )
    except KeyboardInterrupt:
        finished = sum(counts.values())
        print(
            f"ptzcbf-bench: sweep interrupted; {finished} of {len(cases)} cases are finished in {args.out}/cases "
            "(rerun the same command to resume)",
            file=sys.stderr,
        )
        return 130
    print(
        f"sweep: {result.total} cases ({result.computed} computed, {result.skipped} skipped, "
        f"{result.failed} failed) in {result.elapsed_s:.2f} s -> {result.out / 'sweep.csv'}"
    )
    _report_corrupt(result)
    _warn_findings(result.out / "sweep.csv")
    return 0


def _warn_findings(index_path: Any) -> None:
    """What ``simulate`` warns about, once per kind over the sweep's cases (finished now or before)."""
    import pandas as pd

    try:
        index = pd.read_csv(index_path, dtype={"failed_check": str})
    except (OSError, ValueError):
        return
    if not len(index):
        return

    def where(rows: Any) -> str:
        r = rows.iloc[0]
        return f"{len(rows)} of {len(index)} cases (first: {r['method']}/{r['solver']} on {r['scenario']} {r['label']}"

    if "max_h_s" in index.columns:
        hs = pd.to_numeric(index["max_h_s"], errors="coerce")
        if (hs > 0).any():
            rows = index[hs > 0]
            log.warning("%s, max h_s = %.6g): the run left the safe set", where(rows), float(hs[hs > 0].iloc[0]))
    if "failed_check" in index.columns:
        bad = index["failed_check"].fillna("").astype(str).str.strip() != ""
        if bad.any():
            rows = index[bad]
            log.warning(
                "%s: %s): their inputs are mostly the failure policy's, not the QP's. Try --profile matched, "
                "--on-failure fallback --fallback-solvers quadprog, or an exact solver",
                where(rows),
                rows["failed_check"].iloc[0],
            )
    if "left_validity_t" in index.columns:
        t = pd.to_numeric(index["left_validity_t"], errors="coerce")
        if t.notna().any():
            rows = index[t.notna()]
            log.warning(
                "%s, at t = %.6g s): the run left the model's validity limits; its case file ends at that sample",
                where(rows),
                float(t[t.notna()].iloc[0]),
            )


def _report_corrupt(result: Any) -> None:
    """One line each for the case files that failed their hashes: recomputed, or left out of the index."""
    for what, items in (("recomputed", result.corrupt), ("left out of sweep.csv", result.excluded)):
        if items:
            shown = "; ".join(f"{key[:12]}: {why}" for key, why in items[:5])
            more = f"; and {len(items) - 5} more (run.json lists them)" if len(items) > 5 else ""
            print(f"sweep: {len(items)} corrupt case(s) {what}: {shown}{more}")


def _tls(args: Any) -> Any:
    """Dask's TLS settings for ``--scheduler tls://...`` from the ``--tls-*`` options, checked first.

    The certificates go into Dask's own configuration (``distributed.comm.tls.*``) for the run,
    so the client connects with them; without options Dask's configuration is used as it is.
    """
    options = {"--tls-ca-file": args.tls_ca_file, "--tls-cert": args.tls_cert, "--tls-key": args.tls_key}
    given = {k: v for k, v in options.items() if v is not None}
    if not given:
        return contextlib.nullcontext()
    scheduler = args.scheduler or ""
    if not scheduler.startswith("tls://"):
        name, value = next(iter(given.items()))
        raise InvalidArgument(name, value, "TLS options go with --scheduler tls://HOST:PORT")
    for name, value in given.items():
        if not Path(value).is_file():
            raise InvalidArgument(name, value, "no such file (a PEM certificate or key)")
    if ("--tls-cert" in given) != ("--tls-key" in given):
        name = "--tls-cert" if "--tls-cert" in given else "--tls-key"
        raise InvalidArgument(name, given[name], "give --tls-cert and --tls-key together")
    import dask

    keys = {"--tls-ca-file": "ca-file", "--tls-cert": "client.cert", "--tls-key": "client.key"}
    return dask.config.set({f"distributed.comm.tls.{keys[k]}": str(Path(v).resolve()) for k, v in given.items()})
