"""``ptzcbf-bench verify``: property checks of method x scenario x property, a table and verdicts.json.

::

    ptzcbf-bench verify --method pt_zcbf --scenario acc_seed_4_2 [--property KEY ...]
        [--profile ci|dev|thorough] [--solver quadprog] [--seed N] --out verdicts.json

    ptzcbf-bench verify --certify [--box NAME=LO:HI ...] [--min-width W] [--budget-s S] ...

``--certify`` proves or refutes the pointwise claims (:data:`CERTIFIABLE`) on the whole declared box
by interval branch and bound instead of sampling (:mod:`ptzcbf_bench.verify.certify`); ``--box``
overrides one coordinate of the scenario's box (``t`` too, for ``qp_feasible``).

Exit status 0 when every verdict was produced (a claim that fails is a finding, not an error);
1 with ``--strict`` if any verdict is ``fails`` or ``error``; 2 for a usage error (one line on stderr).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

from ptzcbf_bench.cli import add_kv_option, add_list_option, parse_sets
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.paths import usable_cpus

__all__ = ["register", "run"]

CERTIFIABLE = ("control_sharing", "qp_feasible")
"""Properties with a certify mode (pointwise claims over states)."""

_STYLE = {"holds": "green", "proved": "bold green", "fails": "red", "not_applicable": "dim", "error": "bold magenta"}


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "verify", help="check the paper's claims (properties) of methods on scenarios; write verdicts.json"
    )
    add_list_option(p, "--method", "methods", "method or module:Class (repeatable; default all)")
    add_list_option(
        p, "--scenario", "scenarios", "scenario: a name, a TOML file or module:obj (repeatable; default all)"
    )
    add_list_option(p, "--property", "properties", "property key (repeatable; default all)")
    add_kv_option(p, "--set", "sets", "change a scenario parameter (repeatable; x0=a,b,c sets the initial state)")
    add_kv_option(p, "--method-param", "method_params", "change a method parameter (repeatable)")
    p.add_argument("--profile", default="ci", help="Hypothesis profile: ci (default, deterministic) | dev | thorough")
    p.add_argument("--solver", default="quadprog")
    p.add_argument("--solver-profile", default="default", help="solver settings profile: default | matched")
    p.add_argument("--seed", type=int, help="search seed (default: stable per method x scenario under ci)")
    p.add_argument(
        "--jobs",
        type=int,
        help="processes for the method x scenario pairs (default: the usable CPUs, at most 2; same verdicts)",
    )
    p.add_argument("--out", default="verdicts.json", help="output JSON file (default verdicts.json)")
    p.add_argument("--strict", action="store_true", help="exit 1 if any verdict is 'fails' or 'error'")
    p.add_argument(
        "--certify",
        action="store_true",
        help="prove/refute control_sharing and qp_feasible on the whole box (interval branch and bound)",
    )
    p.add_argument("--box", action="append", metavar="NAME=LO:HI", help="with --certify: one coordinate's range")
    p.add_argument("--min-width", type=float, help="with --certify: smallest relative box width (default 2^-8)")
    p.add_argument("--budget-s", type=float, help="with --certify: seconds per claim (default 60)")
    p.add_argument(
        "--ground-truth",
        nargs="?",
        const="on",
        choices=("auto", "on", "off"),
        help="label safety findings avoidable/unavoidable/undecided from the viability kernel: auto (default: "
        "where the cache holds it), on (bare flag: compute a missing kernel), off",
    )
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
            _shorten(where),
            _shorten(v.cause),
            f"{v.elapsed_s:.1f}",
        )
    return table


def _shorten(text: str, width: int = 220) -> str:
    """``text`` cut to ``width`` characters at a word boundary (`` ...`` marks the cut; verdicts.json has it whole)."""
    text = " ".join(str(text or "").split())
    if len(text) <= width:
        return text
    cut = text[: width - 4]
    space = cut.rfind(" ")
    return (cut[:space] if space > width // 2 else cut) + " ..."  # one long token (a path) is cut inside it


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from ptzcbf_bench.model.registry import registry
    from ptzcbf_bench.model.scenario import parse_options
    from ptzcbf_bench.verify.core import verdict_meta, verify
    from ptzcbf_bench.verify.strategies import profile_settings
    from ptzcbf_bench.verify.verdict import write_verdicts

    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise InvalidArgument("--out", args.out, "expected a .json file name")
    if str(out.parent) and not out.parent.exists():
        raise InvalidArgument("--out", args.out, f"folder {str(out.parent)!r} does not exist")
    settings = profile_settings(args.profile)
    if args.ground_truth is not None:  # read by ptzcbf_bench.verify.ground_truth, in worker processes too
        os.environ["PTZCBF_BENCH_GROUND_TRUTH"] = args.ground_truth
    reg = registry()
    console = Console(width=200, stderr=False)
    t0 = time.perf_counter()
    done: list[Any] = []

    def progress(v: Any) -> None:
        done.append(v)
        console.print(f"[{len(done)}] {v.method} / {v.scenario} / {v.property}: {v.verdict} ({v.elapsed_s:.1f} s)")

    args.scenarios = _scenarios(args.scenarios, reg)
    _check_inputs(args, reg)
    if args.certify:
        verdicts = _certify(args, reg, progress)
    else:
        _no_certify_options(args)
        verdicts = verify(
            args.methods,
            args.scenarios,
            args.properties,
            method_params=parse_options(args.method_params, "--method-param"),
            overrides=parse_sets(args.sets),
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
    counts = Counter(v.verdict for v in verdicts)
    console.print(
        f"wrote {out} ({len(verdicts)} verdicts: "
        + ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))
        + f") in {elapsed:.1f} s"
    )
    return 1 if args.strict and (counts["fails"] or counts["error"]) else 0


def _check_inputs(args: argparse.Namespace, reg: Any) -> None:
    """Refuse a bad ``--set`` or ``--method-param`` before any run (exit 2), not as verdicts.

    An :class:`InvalidArgument` naming a ``--method-param`` key is the user's error; a method that
    cannot be built for another reason (e.g. a relative degree it does not handle) stays ``not_applicable``.
    """
    from ptzcbf_bench.model.scenario import parse_options
    from ptzcbf_bench.verify.core import CheckContext

    overrides = parse_sets(args.sets)
    method_params = parse_options(args.method_params, "--method-param")
    scenarios = args.scenarios or reg.names("scenarios")
    for s in scenarios:
        (reg.scenario(s) if isinstance(s, str) else s).cases(overrides)
    if not method_params:
        return
    keys = {k.rpartition(".")[2] for k in method_params} | set(method_params)
    for m in args.methods or reg.names("methods"):
        for s in scenarios:
            ctx = CheckContext(m, s, solver=args.solver, reg=reg, method_params=method_params, overrides=overrides)
            try:
                ctx.method()
            except InvalidArgument as exc:
                if exc.name in keys:
                    raise InvalidArgument("--method-param", f"{exc.name}={exc.value}", exc.reason) from None


def _no_certify_options(args: argparse.Namespace) -> None:
    for flag, value in (("--box", args.box), ("--min-width", args.min_width), ("--budget-s", args.budget_s)):
        if value is not None:
            raise InvalidArgument(flag, value, "only with --certify")


def _certify(args: argparse.Namespace, reg: Any, progress: Any) -> list[Any]:
    """The certify verdicts of each method x scenario; ``control_sharing`` (system and spec only) is
    certified once per scenario and its verdict repeated for the other methods."""
    from ptzcbf_bench.model.scenario import parse_options
    from ptzcbf_bench.verify.certify import parse_box
    from ptzcbf_bench.verify.core import CheckContext

    props = list(args.properties or CERTIFIABLE)
    for p in props:
        if p not in CERTIFIABLE:
            raise InvalidArgument("--property", p, f"--certify applies to {list(CERTIFIABLE)}")
    if args.min_width is not None and not 0 < args.min_width <= 1:
        raise InvalidArgument("--min-width", args.min_width, "expected a relative width in (0, 1]")
    if args.budget_s is not None and not args.budget_s >= 0:
        raise InvalidArgument("--budget-s", args.budget_s, "expected seconds >= 0")
    box = parse_box(args.box)
    options = {"certify": True, "box": box, "min_width": args.min_width, "budget_s": args.budget_s}
    methods = args.methods or reg.names("methods")
    scenarios = args.scenarios or reg.names("scenarios")
    shared: dict[str, Any] = {}
    out: list[Any] = []
    n_claims = len(methods) * len(scenarios) * len(props)
    budget = 60.0 if args.budget_s is None else args.budget_s
    print(
        f"certify: {n_claims} claim{'s' * (n_claims != 1)}, each given up to --budget-s {budget:g} s "
        f"(about {n_claims * budget / 60:.1f} min at most; a line per claim as it finishes)",
        file=sys.stderr,
        flush=True,
    )
    for m in methods:
        for s in scenarios:
            ctx = CheckContext(
                m,
                s,
                solver=args.solver,
                solver_profile=args.solver_profile,
                reg=reg,
                method_params=parse_options(args.method_params, "--method-param"),
                overrides=parse_sets(args.sets),
            )
            known = [*ctx.state_names, *(["t"] if "qp_feasible" in props else [])]
            for name in box:
                if name not in known:
                    raise InvalidArgument("--box", name, f"not a coordinate of scenario {ctx.scenario_name!r}: {known}")
            for p in props:
                if p == "control_sharing" and s in shared and ctx.not_applicable() is None:
                    v = dataclasses.replace(shared[s], method=ctx.method_name, reproduce=ctx.reproduce(p))
                else:
                    v = reg.get("properties", p)(m, s, context=ctx, **options)
                    if p == "control_sharing" and v.verdict != "not_applicable":
                        shared.setdefault(s, v)
                v.reproduce = _certify_reproduce(v.reproduce, args)
                out.append(v)
                progress(v)
    return out


def _certify_reproduce(command: str, args: argparse.Namespace) -> str:
    """The check's own reproduce command with the certify options (seeds play no part)."""
    extra = ["--certify"] + [f"--box={b}" for b in args.box or []]
    if args.min_width is not None:
        extra.append(f"--min-width={args.min_width}")
    if args.budget_s is not None:
        extra.append(f"--budget-s={args.budget_s}")
    return f"{command} {shlex.join(extra)}"


def _jobs(value: int | None) -> int:
    """``--jobs``: the given number (>= 1), or the usable CPUs, at most 2."""
    if value is None:
        return min(2, usable_cpus())
    if value < 1:
        raise InvalidArgument("--jobs", value, "expected a number of processes >= 1")
    return value


def _scenarios(given: list[str] | None, reg: Any) -> list[Any] | None:
    """Registered scenario names as they are; a scenario file (``*.toml``) loaded as ``simulate`` does."""
    if not given:
        return given
    from ptzcbf_bench.model.plugins import is_import_path, plugin_name
    from ptzcbf_bench.model.scenario_toml import load_scenario

    out: list[Any] = []
    for g in given:
        if is_import_path(g) or g.endswith(".toml"):
            sc = reg.scenario(plugin_name(reg, "scenarios", g)) if is_import_path(g) else load_scenario(g, reg)
            object.__setattr__(sc, "source", g)  # reproduce commands name the file or module:obj (frozen dataclass)
            out.append(sc)
        else:
            out.append(g)
    return out
