"""``ptzcbf-bench simulate``: one closed-loop run, written as CSV or Parquet."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ptzcbf_bench.cli import _overrides, _progress
from ptzcbf_bench.model.errors import InvalidArgument

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``simulate`` subcommand to ``subparsers`` (an ``argparse`` sub-parser action)."""
    p = subparsers.add_parser("simulate", help="run one closed-loop simulation and write it as CSV or Parquet")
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
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Check the arguments, run the one case and write its trajectory to ``--out``."""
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
