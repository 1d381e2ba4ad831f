"""``ptzcbf-bench viability --scenario S [--grid N,N,N] [--box NAME=LO:HI] --out DIR``: the viable set of S_s.

The viability kernel of the scenario's safe set (:mod:`ptzcbf_bench.viability`, cached): the share of S_s
that is viable, the cache key, the check against a closed-form envelope where one is declared,
``DIR/viability.json`` and a slice ``DIR/slice_<X>_<Y>.png``; ``--compare`` adds the methods' comparison.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from ptzcbf_bench.cli import add_kv_option
from ptzcbf_bench.model.errors import InvalidArgument

__all__ = ["register", "run"]

log = logging.getLogger(__name__)


def register(subparsers: Any) -> None:
    """Add the ``viability`` subcommand to ``subparsers`` (an ``argparse`` sub-parser action)."""
    p = subparsers.add_parser(
        "viability",
        help="the viability kernel of a scenario's safe set (hj-reachability): share viable, slices, cache key",
    )
    p.add_argument("--scenario", required=True, help="a registered scenario, a scenario file (.toml) or module:obj")
    add_kv_option(p, "--set", "sets", "scenario parameter")
    p.add_argument("--grid", metavar="N,N,N", help="grid nodes per state (default: the system's own)")
    add_kv_option(p, "--box", "box", "a state's grid range (state units)", "NAME=LO:HI")
    p.add_argument("--horizon", type=float, metavar="SECONDS", help="default: the scenario's horizon")
    p.add_argument(
        "--accuracy", default="high", choices=("low", "medium", "high", "very_high"), help="hj-reachability's scheme"
    )
    p.add_argument("--robust", action="store_true", help="robust to the system's declared bounded disturbance")
    p.add_argument("--error-cells", type=float, default=0.5, help="undecided band in grid cells (default 0.5)")
    p.add_argument("--slice", metavar="X,Y", help="the slice's axes (default: the first two with dynamics)")
    add_kv_option(p, "--at", "at", "a sliced-away state's value (default x0)", "NAME=VALUE")
    p.add_argument("--no-cache", action="store_true", help="recompute and do not write the cache")
    p.add_argument("--compare", action="store_true", help="also compare methods over the viable initial set")
    p.add_argument("--method", help="with --compare: methods, comma-separated (default: the seed 4)")
    p.add_argument("--samples", type=int, default=200, help="with --compare: Monte Carlo starts per scenario")
    p.add_argument("--seed", type=int, default=0, help="with --compare: the sampling seed")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for viability.json and the slice PNG(s)")
    p.set_defaults(run=run)


def _progress_fn(label: str) -> tuple[Any, Any]:
    """A rich progress bar of horizon seconds on stderr (drawn on a terminal only) and its callback."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from ptzcbf_bench.cli import progress_console

    console = progress_console()
    prog = Progress(
        TextColumn(label),
        BarColumn(),
        TextColumn("{task.completed:.1f}/{task.total:.1f} s of horizon"),
        TimeElapsedColumn(),
        console=console,
        disable=console is None,
    )
    task = prog.add_task(label, total=None)

    def update(done: float, total: float) -> None:
        prog.update(task, completed=done, total=total)
        log.info("%s: %.1f of %.1f s of horizon", label, done, total)

    return prog, update


def run(args: argparse.Namespace) -> int:
    """Compute or load the kernel; print the share and key; write the JSON and slices (and the comparison)."""
    from ptzcbf_bench.cli import parse_sets
    from ptzcbf_bench.model.io import atomic_write, ensure_dir, plain_json
    from ptzcbf_bench.model.plugins import plugin_name
    from ptzcbf_bench.model.registry import registry
    from ptzcbf_bench.model.scenario_toml import load_scenario
    from ptzcbf_bench.viability import ViabilitySettings, envelope_agreement, kernel_for_case, parse_box, parse_grid
    from ptzcbf_bench.viability.slices import fixed_values, slice_axes, write_slice

    out = ensure_dir(args.out)
    reg = registry()
    scenario = load_scenario(plugin_name(reg, "scenarios", args.scenario), reg)
    overrides = parse_sets(args.sets)
    case = scenario.cases(overrides)[0]
    settings = ViabilitySettings(
        grid=parse_grid(args.grid, case.system.n) if args.grid else None,
        horizon=args.horizon,
        accuracy=args.accuracy,
        robust=args.robust,
        error_cells=args.error_cells,
    )
    box = parse_box(args.box)
    prog, update = _progress_fn(f"viability {scenario.name}")
    with prog:
        kernel = kernel_for_case(case, settings, box=box, cache=not args.no_cache, progress=update)
    assert kernel is not None
    share = kernel.viable_share()
    source = "from the cache" if kernel.meta.get("from_cache") else f"computed in {kernel.meta['compute_s']:.1f} s"
    print(
        f"{scenario.name}: {share['viable']:.2%} of S_s is viable over the box "
        f"({share['avoidable']:.2%} avoidable, {share['unavoidable']:.2%} unavoidable, "
        f"{share['undecided']:.2%} undecided; grid {'x'.join(map(str, kernel.shape))}, horizon {kernel.horizon:g} s, "
        f"{source})"
    )
    print(f"cache key: {kernel.key}")
    record: dict[str, Any] = {"scenario": scenario.name, "case": case.label, **kernel.to_dict()}
    envelope = None if settings.robust else envelope_agreement(case, kernel)  # an envelope is for the nominal model
    if envelope is not None:
        record["envelope"] = envelope
        decided = envelope.get("envelope_decided", envelope["points"])
        print(
            f"closed-form envelope: agrees on {envelope['agree']:.2%} of {decided} uniform points of S_s"
            + (f" it decides (of {envelope['points']})" if decided != envelope["points"] else "")
            + f"; {envelope['disagree']} disagree, {envelope['disagree_outside_band']} of them outside the error band"
        )
    axes = slice_axes(case, args.slice)
    fixed = fixed_values(case, kernel, args.at, axes)
    axis_names = [case.system.state_names[i] for i in axes]
    png = out / f"slice_{axis_names[0]}_{axis_names[1]}.png"
    write_slice(kernel, case, axes, fixed, png)
    record["slices"] = [{"file": png.name, "axes": axis_names, "at": fixed}]
    print(f"wrote {png}")
    if args.compare:
        record["compare"] = _compare(args, reg, scenario, overrides, settings, box)
        unsafe = {
            f"{name}: unsafe starts": m["unsafe_starts"]
            for name, m in record["compare"]["methods"].items()
            if m.get("unsafe_starts")
        }
        if unsafe:
            png = out / f"slice_{axis_names[0]}_{axis_names[1]}_unsafe.png"
            write_slice(kernel, case, axes, fixed, png, points=unsafe)
            record["slices"].append({**record["slices"][0], "file": png.name, "overlay": sorted(unsafe)})
            print(f"wrote {png}")
    path = out / "viability.json"
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(plain_json(record), indent=2)))
    print(f"wrote {path}")
    return 0


def _compare(args: argparse.Namespace, reg: Any, scenario: Any, overrides: Any, settings: Any, box: Any) -> Any:
    """``--compare``: the methods over the viable part of the initial set; prints the table, writes compare.md."""
    from ptzcbf_bench.model.io import atomic_write
    from ptzcbf_bench.model.plugins import plugin_name
    from ptzcbf_bench.viability.compare import SEED_METHODS, compare_methods, format_table

    methods = [plugin_name(reg, "methods", m.strip(), "--method") for m in (args.method or "").split(",") if m.strip()]
    if args.samples < 1:
        raise InvalidArgument("--samples", args.samples, "must be >= 1")
    res = compare_methods(
        scenario.name,
        methods or SEED_METHODS,
        overrides=overrides,
        samples=args.samples,
        seed=args.seed,
        settings=settings,
        box=box,
        reg=reg,
        progress=lambda line: print(line, flush=True),
    )
    table = format_table([res])
    print(table)
    path = Path(args.out) / "compare.md"
    atomic_write(path, lambda tmp: tmp.write_text(table + "\n"))
    print(f"wrote {path}")
    return res
