"""``ptzcbf-bench bench``: the solver benchmark (replay; closed loop with ``--closed-loop``).

Examples::

    ptzcbf-bench bench --replay benchmarks/data/acc_seed_small.npz --out results/acc
    ptzcbf-bench bench --replay acc_seed_4_2 --solvers osqp,daqp --tiers native --out results/x
    ptzcbf-bench bench --suite benchmarks/suites/acc_default.toml
    ptzcbf-bench bench --replay benchmarks/data/mpc_qpbenchmark_dense --solvers quadprog,daqp,osqp \
        --tiers cold --settings default,high_accuracy --out results/mpc
    ptzcbf-bench bench export --replay benchmarks/data/acc_seed_small.npz --format qpbenchmark results/acc_qpb

``--replay`` takes a replay file (:mod:`ptzcbf_bench.bench.replay`), a registered scenario (recorded
in closed loop by ``--driver``; ``--save-replay FILE`` keeps the QPs) or a QP set in qpbenchmark's
formats (:mod:`ptzcbf_bench.bench.formats`). A suite (TOML) holds the same options by their long names
with underscores (``cvxpy_inner = ["CLARABEL", "OSQP"]``); paths in it are relative to the suite file;
options given on the command line win. Output files and their columns: :mod:`ptzcbf_bench.bench.core`.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ptzcbf_bench.cli.bench_tables import print_qpbenchmark, print_summary
from ptzcbf_bench.model.errors import InvalidArgument

if TYPE_CHECKING:
    from ptzcbf_bench.bench.configs import BenchConfig
    from ptzcbf_bench.bench.replay import ReplaySet
    from ptzcbf_bench.bench.runner import BenchResult
    from ptzcbf_bench.model.qp import Tolerance
    from ptzcbf_bench.model.registry import Registry
    from ptzcbf_bench.model.scenario import Case

# The benchmark's option values, repeated here so that building the parser imports no benchmark (numpy,
# pandas, solvers); tests/test_cli.py holds them equal to ptzcbf_bench.bench's.
TIERS = ("native", "cold", "qpsolvers", "cvxpy")
SETTINGS = ("default", "matched")
WARM_STARTS = ("on", "off")
CVXPY_INNER = ("CLARABEL", "OSQP")
X_TOL = 1e-5
ALL_SETTINGS = (*SETTINGS, "high_accuracy", "mid_accuracy", "low_accuracy")

__all__ = ["DEFAULTS", "register", "run"]

DEFAULTS: dict[str, Any] = {
    "replay": None,
    "out": None,
    "solvers": "osqp,clarabel,proxsuite,cvxpy,quadprog,daqp",
    "settings": ",".join(SETTINGS),
    "tiers": ",".join(TIERS),
    "warm_start": ",".join(WARM_STARTS),
    "scaling": "none",
    "cvxpy_inner": ",".join(CVXPY_INNER),
    "closed_loop": False,
    "method": "pt_zcbf",
    "driver": "quadprog",
    "driver_profile": "default",
    "set": [],
    "stride": 1,
    "limit": 0,
    "repeat": 1,
    "warmup": 10,
    "x_tol": X_TOL,
    "save_replay": None,
}
"""Every option with its default (also the keys a suite file may set)."""

_LIST_KEYS = ("solvers", "settings", "tiers", "warm_start", "scaling", "cvxpy_inner")
_PATH_KEYS = ("out", "save_replay")


def register(subparsers: Any) -> None:
    """Add the ``bench`` subcommand."""
    p = subparsers.add_parser(
        "bench",
        help="benchmark QP solvers on a replay set (and in closed loop)",
        description="Benchmark QP solvers: every solver x settings x tier on the identical QP sequence "
        "(replay), optionally each solver driving its own closed loop. Writes OUT/solves.parquet, "
        "summary.csv/.parquet, problems.parquet, failures.csv, perf_profile.png, meta.json, and "
        "qpbenchmark.csv (qpbenchmark's metrics). 'bench export' writes a set as a qpbenchmark test set.",
    )
    p.add_argument(
        "--replay",
        help="replay file (.npz), registered scenario name or module:obj (recorded on the fly), or a qpbenchmark set: "
        "folder of qpsolvers Problem .npz files, one such file, or a problem list (.parquet)",
    )
    p.add_argument("--suite", help="TOML file with these options (command-line options win)")
    p.add_argument("--out", help="output folder")
    p.add_argument("--solvers", help=f"comma-separated registry names or module:Class (default {DEFAULTS['solvers']})")
    p.add_argument("--settings", help=f"profiles: {','.join(ALL_SETTINGS)} (the last three: qpbenchmark's)")
    p.add_argument("--tiers", help=f"tiers: {','.join(TIERS)}")
    p.add_argument("--warm-start", help="warm-start variants: on,off (where a solver has one)")
    p.add_argument("--scaling", help="scaling presets: none,inputs,rows,cost,inputs+cost,full")
    p.add_argument("--cvxpy-inner", help="cvxpy inner solvers (default CLARABEL,OSQP)")
    p.add_argument(
        "--closed-loop",
        action="store_const",
        const=True,
        help="also let each native/cvxpy configuration drive its own closed loop",
    )
    p.add_argument("--method", help="method for recording and closed loop (default pt_zcbf)")
    p.add_argument("--driver", help="solver driving the loop when recording a scenario (default quadprog)")
    p.add_argument("--driver-profile", help="its settings profile (default default)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="scenario parameter")
    p.add_argument("--stride", type=int, help="keep every N-th step when recording a scenario (default 1)")
    p.add_argument("--limit", type=int, help="use only the first N QPs of the replay (0: all)")
    p.add_argument("--repeat", type=int, help="timed passes per configuration (default 1)")
    p.add_argument("--warmup", type=int, help="QPs solved first and discarded (default 10)")
    p.add_argument("--x-tol", type=float, help=f"tolerance on x_err_rel (default {X_TOL:g})")
    p.add_argument("--save-replay", help="also write the replay set used to this .npz file")
    p.set_defaults(run=run)
    _register_export(p)


def _register_export(bench_parser: Any) -> None:
    """``bench export``: a QP set written in another tool's format."""
    from ptzcbf_bench.cli import _global_flags

    sub = bench_parser.add_subparsers(dest="bench_command", metavar="{export}")
    e = sub.add_parser(
        "export",
        help="write a QP set in another benchmark's format",
        description="Write a replay set (or any set --replay of bench reads) as a qpbenchmark test set: "
        "OUT/data/*.npz (qpsolvers Problem.save files, in the set's order), OUT/<name>.py (the TestSet "
        "qpbenchmark runs), OUT/index.json (names, provenance), OUT/README.md.",
    )
    e.add_argument("out", metavar="OUT", help="new output folder (must not exist, or be empty)")
    e.add_argument("--replay", required=True, help="replay file (.npz) or qpbenchmark set to export")
    e.add_argument("--format", dest="export_format", choices=["qpbenchmark"], default="qpbenchmark")
    e.add_argument("--name", help="module name of the test set (default: from the replay file's name)")
    e.add_argument("--limit", type=int, default=0, help="only the first N QPs (after --stride; 0: all)")
    e.add_argument("--stride", type=int, default=1, help="keep every N-th QP (default 1)")
    _global_flags(e, argparse.SUPPRESS)
    e.set_defaults(run=run_export)


def run_export(args: argparse.Namespace) -> int:
    """``bench export``: load, thin, write the test set; print what was written."""
    from ptzcbf_bench.bench.qpb_export import export_from

    out, n, name = export_from(args.replay, args.out, name=args.name, limit=args.limit, stride=args.stride)
    print(f"wrote {n} problems to {out}/data/, the test set {out}/{name}.py, index.json and README.md")
    print(f"run it: cd {out} && python {name}.py run --author NAME")
    return 0


# -- options ---------------------------------------------------------------------------
def load_suite(path: str) -> dict[str, Any]:
    """Options from a suite file (TOML), paths made relative to the current folder."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        raise InvalidArgument("--suite", path, "suites need Python >= 3.11 (tomllib)") from None
    p = Path(path)
    if not p.is_file():
        raise InvalidArgument("--suite", path, "no such suite file")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InvalidArgument("--suite", path, f"cannot read the suite ({exc})") from None
    data.pop("name", None)
    data.pop("description", None)
    unknown = sorted(set(data) - set(DEFAULTS))
    if unknown:
        raise InvalidArgument("--suite", path, f"unknown key(s) {unknown}; known: {sorted(DEFAULTS)}")
    here = p.parent
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in _LIST_KEYS and isinstance(value, list):
            value = ",".join(str(v) for v in value)
        if key == "set" and isinstance(value, dict):
            value = [f"{k}={v}" for k, v in value.items()]
        if isinstance(value, str) and (
            key in _PATH_KEYS or (key == "replay" and (value.endswith(".npz") or "/" in value))
        ):
            value = str(here / value)
        out[key] = value
    return out


def options(args: argparse.Namespace) -> dict[str, Any]:
    """Defaults, then the suite, then what the command line gave."""
    opts = dict(DEFAULTS)
    if getattr(args, "suite", None):
        opts.update(load_suite(args.suite))
    for key in DEFAULTS:
        value = getattr(args, key, None)
        if value is not None:
            opts[key] = value
    for key, low in (("stride", 1), ("limit", 0), ("repeat", 1), ("warmup", 0)):
        value = opts[key]
        if not isinstance(value, int) or isinstance(value, bool):
            raise InvalidArgument(f"--{key}", value, "expected an integer")
        if value < low:
            raise InvalidArgument(f"--{key}", value, f"must be >= {low}")
    if not isinstance(opts["x_tol"], int | float) or not opts["x_tol"] > 0:
        raise InvalidArgument("--x-tol", opts["x_tol"], "must be a number > 0")
    if not isinstance(opts["set"], list):
        raise InvalidArgument("--set", opts["set"], "expected a list of KEY=VALUE")
    if not opts["replay"]:
        raise InvalidArgument("--replay", opts["replay"], "required: a replay file or a scenario name (or --suite)")
    if not opts["out"]:
        raise InvalidArgument("--out", opts["out"], "required: the output folder (or --suite)")
    return opts


def command_line(opts: dict[str, Any]) -> str:
    """The canonical command reproducing ``opts``."""
    parts = ["ptzcbf-bench", "bench"]
    for key, value in opts.items():
        if value is None or value is False or (key not in ("replay", "out") and value == DEFAULTS.get(key)):
            continue
        flag = "--" + key.replace("_", "-")
        if value is True:
            parts.append(flag)
        elif key == "set":
            for item in value:
                parts += [flag, str(item)]
        else:
            parts += [flag, str(value)]
    return shlex.join(parts)


# -- replay sources --------------------------------------------------------------------
def resolve_replay(opts: dict[str, Any], reg: Registry, progress: Callable[[int], None] | None) -> ReplaySet:
    """Load the replay file, or record the scenario named by ``--replay``."""
    from ptzcbf_bench.bench.formats import load_qp_set
    from ptzcbf_bench.bench.replay import record
    from ptzcbf_bench.model.scenario import parse_set

    source = str(opts["replay"])
    if source in reg.names("scenarios"):
        stride = int(opts["stride"])

        def select(traj: Any, case: Case) -> Any:
            import numpy as np

            return np.arange(0, len(traj.qps), stride)

        rs = record(
            source,
            method=opts["method"],
            solver=opts["driver"],
            profile=opts["driver_profile"],
            overrides=parse_set(opts["set"]) or None,
            select=select if stride > 1 else None,
            reg=reg,
            progress=progress,
        )
    elif Path(source).exists() or source.endswith(".npz"):
        rs = load_qp_set(source, "--replay")
    else:
        raise InvalidArgument(
            "--replay", source, f"neither a replay file nor a registered scenario; scenarios: {reg.names('scenarios')}"
        )
    if opts["limit"]:
        rs = rs.select(range(min(len(rs), int(opts["limit"]))))
    if not len(rs):
        raise InvalidArgument("--replay", source, "the replay set holds no QPs")
    return rs


def closed_loop_cases(opts: dict[str, Any], rs: ReplaySet, reg: Registry) -> list[Case]:
    """The cases to run in closed loop: the scenario's, or those the replay file came from."""
    from ptzcbf_bench.model.errors import PtzcbfError
    from ptzcbf_bench.model.scenario import parse_set

    overrides = parse_set(opts["set"])
    source = str(opts["replay"])
    if source in reg.names("scenarios"):
        return reg.scenario(source).cases(overrides or None)
    cases: list[Case] = []
    prov = rs.provenance
    if "scenario" not in prov or "params" not in prov:
        raise InvalidArgument("--closed-loop", source, "the replay file has no scenario provenance")
    for (scenario, params), _g in prov.groupby(["scenario", "params"], sort=False):
        try:
            sc = reg.scenario(str(scenario))
            found = sc.cases({**json.loads(str(params)), **overrides})
        except (PtzcbfError, ValueError) as exc:
            raise InvalidArgument("--replay", source, f"cannot rebuild case of {scenario!r}: {exc}") from None
        cases += [c for c in found if all(c.label != k.label or c.scenario != k.scenario for k in cases)]
    return cases


@contextmanager
def _progress(description: str, unit: str = "QPs") -> Iterator[tuple[Any, Any, Callable[[int], None]]]:
    """The shared progress bar (:func:`ptzcbf_bench.cli.progress_bar`, with the estimate of the time left)
    redrawn at most twice a second by the advance it yields: no refresh thread while timing."""
    from ptzcbf_bench.cli import progress_bar

    with progress_bar(description, unit, auto_refresh=False) as (prog, task):
        last = [0.0]

        def advance(n: int) -> None:
            prog.advance(task, n)
            now = time.monotonic()
            if now - last[0] > 0.5:
                last[0] = now
                prog.refresh()

        yield prog, task, advance
        prog.refresh()


# -- the command -----------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    """Run the benchmark; print the summary per tier."""
    from ptzcbf_bench.bench.aggregate import check_vs_qpbenchmark, summarize_qpbenchmark
    from ptzcbf_bench.bench.configs import unavailable_solvers
    from ptzcbf_bench.bench.core import bench_meta, pinned_threads, write_results
    from ptzcbf_bench.bench.qpb_profiles import qpb_meta
    from ptzcbf_bench.bench.qpb_run import profile_configs
    from ptzcbf_bench.bench.replay import file_sha256
    from ptzcbf_bench.cli import scenario_file_registry
    from ptzcbf_bench.model.io import check_writable, ensure_dir, write_table
    from ptzcbf_bench.model.plugins import is_import_path, plugin_name
    from ptzcbf_bench.model.qp import Tolerance
    from ptzcbf_bench.model.registry import registry

    opts = options(args)
    given = dict(opts)  # as the user named them (module:Class too), for the command line in meta.json
    reg = registry()
    if str(opts.get("replay") or "").endswith(".toml"):  # a scenario file, as simulate takes
        opts["replay"], reg = scenario_file_registry(str(opts["replay"]), reg)
    elif is_import_path(opts["replay"]):
        opts["replay"] = plugin_name(reg, "scenarios", str(opts["replay"]), "--replay")
    opts["method"] = plugin_name(reg, "methods", str(opts["method"]))
    opts["driver"] = plugin_name(reg, "solvers", str(opts["driver"]), "--driver")
    names = [plugin_name(reg, "solvers", s.strip(), "--solvers") for s in str(opts["solvers"]).split(",") if s.strip()]
    opts["solvers"] = ",".join(names)
    configs = profile_configs(
        opts["solvers"],
        opts["settings"],
        opts["tiers"],
        opts["scaling"],
        opts["warm_start"],
        opts["cvxpy_inner"],
        reg=reg,
    )
    reg.method(opts["method"])
    if opts["save_replay"] and not str(opts["save_replay"]).endswith(".npz"):
        raise InvalidArgument("--save-replay", opts["save_replay"], "a replay file must end in .npz")
    check_writable(opts["out"], "--out")  # created once the replay is accepted: a refusal leaves nothing
    skipped = [f"{s}: {why}" for s, why in unavailable_solvers(names, reg).items()]
    tolerance = Tolerance()
    with pinned_threads() as threads:
        rs, result, summary, closed = _measure(opts, reg, configs, tolerance)
    out = ensure_dir(opts["out"], "--out")
    source = str(opts["replay"])
    replay_info = {
        "source": source,
        "sha256": file_sha256(source) if Path(source).is_file() else "",
        "n_qps": len(rs),
        "meta": rs.meta,
    }
    meta = bench_meta(
        result,
        command=command_line(given),
        replay_info=replay_info,
        threads=threads,
        x_tol=float(opts["x_tol"]),
        tolerance=tolerance,
        warmup=int(opts["warmup"]),
        repeat=int(opts["repeat"]),
        skipped=skipped,
        extra={"options": opts, "argv": sys.argv, "qpbenchmark": qpb_meta()},
    )
    qpb = summarize_qpbenchmark(result.solves)
    meta["check_vs_qpbenchmark"] = check_vs_qpbenchmark(summary, qpb, result.solves)  # the report prints them too
    write_results(out, result, summary, meta, closed_loop=closed)
    write_table(qpb, out / "qpbenchmark.csv")
    print_summary(summary, closed[1] if closed is not None else None)
    print_qpbenchmark(qpb, meta["check_vs_qpbenchmark"])
    print(
        f"wrote {out}/summary.csv, summary.parquet, solves.parquet, problems.parquet, failures.csv, perf_profile.png, "
        "qpbenchmark.csv"
    )
    return 0


def _measure(
    opts: dict[str, Any], reg: Registry, configs: list[BenchConfig], tolerance: Tolerance
) -> tuple[ReplaySet, BenchResult, Any, Any]:
    """The replay set, the replay run and its summary, and the closed loop (``None`` without it)."""
    from ptzcbf_bench.bench.core import run_closed_loop, summarize
    from ptzcbf_bench.bench.qpb_profiles import QPB_SETTINGS_ONLY
    from ptzcbf_bench.bench.qpb_run import run_replay_profiles
    from ptzcbf_bench.bench.replay import save_replay

    with _progress("recording / loading replay", "steps") as (_p, _t, tick):
        rs = resolve_replay(opts, reg, tick)
    if opts["save_replay"]:
        save_replay(rs, opts["save_replay"])
    total = len(configs) * int(opts["repeat"]) * len(rs)
    with _progress(f"replay: {len(configs)} configurations x {len(rs)} QPs") as (prog, task, tick):
        prog.update(task, total=total)
        result = run_replay_profiles(
            rs,
            configs,
            reg=reg,
            repeat=int(opts["repeat"]),
            warmup=int(opts["warmup"]),
            x_tol=float(opts["x_tol"]),
            tolerance=tolerance,
            progress=tick,
        )
    summary = summarize(result.solves)
    closed: Any = None
    if opts["closed_loop"]:
        configs = [c for c in configs if c.settings not in QPB_SETTINGS_ONLY]  # its own profiles only
        cases = closed_loop_cases(opts, rs, reg)
        with _progress(f"closed loop: {len(cases)} cases", "steps") as (_p, _t, tick):
            closed = run_closed_loop(
                cases, configs, method=opts["method"], reg=reg, x_tol=float(opts["x_tol"]), progress=tick
            )
    return rs, result, summary, closed
