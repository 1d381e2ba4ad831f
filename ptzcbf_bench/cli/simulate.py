"""``ptzcbf-bench simulate``: one closed-loop run, written as CSV or Parquet.

Exit status 0; 1 when the run diverged (stopped early at a non-finite state: the rows up to there are
written); 2 on an error (nothing written). Leaving the safe set and steps that mostly failed the
independent check (:func:`~ptzcbf_bench.engine.metrics.failed_check`) are warnings.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from ptzcbf_bench.cli import _overrides, add_kv_option, add_max_memory, log, progress_bar
from ptzcbf_bench.model.errors import InvalidArgument

__all__ = ["DIVERGED", "register", "run"]

DIVERGED = 1
"""Exit status of a run that stopped early (non-finite state)."""


def register(subparsers: Any) -> None:
    """Add the ``simulate`` subcommand to ``subparsers`` (an ``argparse`` sub-parser action)."""
    p = subparsers.add_parser("simulate", help="run one closed-loop simulation and write it as CSV or Parquet")
    p.add_argument(
        "--scenario", required=True, help="registered scenario name, a scenario TOML file, or module:obj (a Scenario)"
    )
    p.add_argument("--method", default="pt_zcbf", help="registered method name, or module:Class")
    p.add_argument("--solver", default="quadprog", help="registered solver name, or module:Class")
    p.add_argument("--profile", default="default", help="solver settings profile: default | matched")
    add_kv_option(
        p, "--setting", "settings", "solver setting by the solver's name (repeatable; number, true/false or text)"
    )
    add_kv_option(
        p, "--set", "sets", "override a scenario parameter (repeatable); setting the swept one runs a single case"
    )
    add_kv_option(
        p,
        "--method-param",
        "method_params",
        "override a method parameter (repeatable; e.g. base=clf_cbf for segmented)",
    )
    p.add_argument("--dt", type=float, help="step, s")
    p.add_argument("--horizon", type=float, help="horizon, s")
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
        choices=["auto", "compiled", "generic"],
        help=(
            "closed-loop engine (auto: the compiled loop (solver gi) where it gives the generic loop's "
            "trajectory bit for bit, else the generic loop; compiled: the whole loop in one numba call, also "
            "where it is not bit for bit, or refuse; generic: one controller call per step, the reference)"
        ),
    )
    add_max_memory(p)
    p.add_argument("--out", required=True, help="output file (.csv or .parquet)")
    p.set_defaults(run=run)


def _check_out(text: str) -> Path:
    """``--out``: a .csv/.parquet name in a writable folder that exists (checked before the run)."""
    out = Path(text)
    if out.suffix.lower() not in (".csv", ".parquet"):
        raise InvalidArgument("--out", text, "expected a .csv or .parquet file name")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        what = "is not a folder" if parent.exists() else "does not exist"
        raise InvalidArgument("--out", text, f"{str(out.parent)!r} {what}")
    if not os.access(parent, os.W_OK):
        raise InvalidArgument("--out", text, f"folder {str(parent)!r} is not writable")
    if out.is_dir():
        raise InvalidArgument("--out", text, "is a folder; give a file name")
    return out


def run(args: argparse.Namespace) -> int:
    """Check the arguments, run the one case and write its trajectory to ``--out``."""
    from ptzcbf_bench.engine.run import make_controller, run_case
    from ptzcbf_bench.engine.simulate import n_steps
    from ptzcbf_bench.model.io import write_table
    from ptzcbf_bench.model.plugins import plugin_name
    from ptzcbf_bench.model.registry import registry
    from ptzcbf_bench.model.scenario import parse_options
    from ptzcbf_bench.model.scenario_toml import load_scenario
    from ptzcbf_bench.model.validity import validity_stop

    out = _check_out(args.out)
    reg = registry()
    scenario = load_scenario(plugin_name(reg, "scenarios", args.scenario), reg)
    args.method = plugin_name(reg, "methods", args.method)
    args.solver = plugin_name(reg, "solvers", args.solver)
    reg.method(args.method)
    reg.solver(args.solver)
    fallbacks = [plugin_name(reg, "solvers", s.strip(), "--fallback-solvers") for s in args.fallback_solvers.split(",")
                 if s.strip()]  # fmt: skip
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
    _check_start(case, scenario)
    method_params = parse_options(args.method_params, "--method-param")
    controller = make_controller(
        case,
        args.method,
        args.solver,
        solver_settings=parse_options(args.settings, "--setting"),
        solver_profile=args.profile,
        on_failure=args.on_failure,
        fallback_solvers=fallbacks,
        method_params=method_params,
    )
    with progress_bar(f"{scenario.name} {case.label} {args.method}/{args.solver}") as (prog, task):
        prog.update(task, total=n_steps(case.dt, case.horizon))
        traj = run_case(
            case,
            args.method,
            args.solver,
            controller=controller,
            progress=lambda n: prog.advance(task, n),
            engine=args.engine,
            max_memory=args.max_memory,
        )
    traj, stopped = validity_stop(case, traj)  # as verify does: the model holds only inside its limits
    df = traj.to_frame()
    write_table(df, out)
    if stopped is not None:
        log.warning(
            "the run left the model's validity limits (%s) at t = %.6g s: the rows after that sample are not "
            "written (the model does not hold there)",
            stopped["limit"],
            stopped["t"],
        )
    return _report(traj, df, out)


def _check_start(case: Any, scenario: Any) -> None:
    """Refuse an initial state outside the scenario's validity limits (one line, exit 2); warn when it lies
    outside the scenario's declared initial set's box."""
    import numpy as np

    names = tuple(case.system.state_names)
    x0 = np.asarray(case.x0, dtype=np.float64)
    for name, (lo, hi) in (getattr(case, "validity", None) or {}).items():
        if name in names and not lo <= x0[names.index(name)] <= hi:
            raise InvalidArgument(
                f"x0.{name}",
                float(x0[names.index(name)]),
                f"outside the scenario's validity limits {lo:g} <= {name} <= {hi:g} (the model does not hold there)",
            )
    box = getattr(getattr(scenario, "initial_set", None), "box", None) or {}
    outside = [f"{k} = {x0[names.index(k)]:g} not in [{lo:g}, {hi:g}]" for k, (lo, hi) in box.items()
               if k in names and not lo <= x0[names.index(k)] <= hi]  # fmt: skip
    if outside:
        log.warning("x0 lies outside the scenario's declared initial set: %s", "; ".join(outside))


def _report(traj: Any, df: Any, out: Path) -> int:
    """Print what was written and warn about a diverged run or one that left the safe set; the exit status."""
    from ptzcbf_bench.engine.metrics import failed_check, left_safe_set

    fails = int((df["status"] != "optimal").sum())
    print(
        f"wrote {out} ({len(df)} rows); max h_s = {df['h_s'].max():.6g}; non-optimal steps: {fails}; "
        f"engine: {traj.meta['engine']}"
    )
    garbage = failed_check(traj)
    if garbage:
        policy = traj.meta.get("on_failure", "hold")
        log.warning(
            "%s: the inputs of those steps are the failure policy's (%s; before any accepted input, 'hold' holds "
            "the point of U nearest 0), not the QP's. Try --profile matched (comparable accuracy), "
            "--on-failure fallback --fallback-solvers quadprog, or an exact solver (--solver quadprog)",
            garbage,
            policy,
        )
    left = left_safe_set(traj)
    if left is not None:
        log.warning("the run left the safe set: max h_s = %.6g at t = %.6g s", *left)
    if traj.meta.get("terminated"):  # the library has warned with the reason
        steps = int(traj.meta.get("steps", len(df) - 1))
        log.warning("%d of %d samples written; exit status %d (diverged)", len(df), steps + 1, DIVERGED)
        return DIVERGED
    return 0
