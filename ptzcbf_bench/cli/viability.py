"""``ptzcbf-bench viability --scenario S [--grid N,N,N] [--box NAME=LO:HI] --out DIR``: the viable set of S_s.

Computes (or loads from the cache) the viability kernel of the scenario's safe set over its state box
(:mod:`ptzcbf_bench.viability`), prints the share of S_s that is viable and the cache key, cross-checks the
grid against the system's closed-form envelope where one is declared, and writes ``DIR/viability.json``
and a 2-D slice ``DIR/slice_<X>_<Y>.png`` (the kernel, the undecided band, S_s's boundary). ``--compare``
adds the method comparison over the viable part of the initial set (``DIR/compare.json``).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ptzcbf_bench.model.errors import InvalidArgument

if TYPE_CHECKING:
    import numpy as np

__all__ = ["register", "run", "write_slice"]

log = logging.getLogger(__name__)


def register(subparsers: Any) -> None:
    """Add the ``viability`` subcommand to ``subparsers`` (an ``argparse`` sub-parser action)."""
    p = subparsers.add_parser(
        "viability",
        help="the viability kernel of a scenario's safe set (hj-reachability): share viable, slices, cache key",
    )
    p.add_argument("--scenario", required=True, help="a registered scenario, a scenario file (.toml) or module:obj")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE", help="scenario parameter")
    p.add_argument("--grid", default=None, metavar="N,N,N", help="grid nodes per state (default: the system's own)")
    p.add_argument(
        "--box", action="append", default=[], metavar="NAME=LO:HI", help="a state's grid range (state units)"
    )
    p.add_argument("--horizon", type=float, default=None, metavar="SECONDS", help="default: the scenario's horizon")
    p.add_argument(
        "--accuracy", default="high", choices=("low", "medium", "high", "very_high"), help="hj-reachability's scheme"
    )
    p.add_argument("--robust", action="store_true", help="robust to the system's declared bounded disturbance")
    p.add_argument("--error-cells", type=float, default=0.5, help="undecided band in grid cells (default 0.5)")
    p.add_argument(
        "--slice", default=None, metavar="X,Y", help="the slice's axes (default: the first two with dynamics)"
    )
    p.add_argument(
        "--at", action="append", default=[], metavar="NAME=VALUE", help="a sliced-away state's value (default x0)"
    )
    p.add_argument("--no-cache", action="store_true", help="recompute and do not write the cache")
    p.add_argument("--compare", action="store_true", help="also compare methods over the viable initial set")
    p.add_argument("--method", default=None, help="with --compare: methods, comma-separated (default: the seed 4)")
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
    from ptzcbf_bench.engine.io import atomic_write, ensure_dir, plain_json
    from ptzcbf_bench.model.plugins import plugin_name
    from ptzcbf_bench.model.registry import registry
    from ptzcbf_bench.model.scenario_toml import load_scenario
    from ptzcbf_bench.viability import ViabilitySettings, envelope_agreement, kernel_for_case, parse_box, parse_grid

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
        print(
            f"closed-form envelope: agrees on {envelope['agree']:.2%} of {envelope['points']} uniform points of S_s; "
            f"{envelope['disagree']} disagree, {envelope['disagree_outside_band']} of them outside the error band"
        )
    axes = _slice_axes(case, args.slice)
    fixed = _fixed_values(case, kernel, args.at, axes)
    png = out / f"slice_{case.system.state_names[axes[0]]}_{case.system.state_names[axes[1]]}.png"
    write_slice(kernel, case, axes, fixed, png)
    record["slices"] = [{"file": png.name, "axes": [case.system.state_names[i] for i in axes], "at": fixed}]
    print(f"wrote {png}")
    if args.compare:
        record["compare"] = _compare(args, reg, scenario, overrides, settings, box)
        unsafe = {
            f"{name}: unsafe starts": m["unsafe_starts"]
            for name, m in record["compare"]["methods"].items()
            if m.get("unsafe_starts")
        }
        if unsafe:
            png = out / f"slice_{case.system.state_names[axes[0]]}_{case.system.state_names[axes[1]]}_unsafe.png"
            write_slice(kernel, case, axes, fixed, png, points=unsafe)
            record["slices"].append({**record["slices"][0], "file": png.name, "overlay": sorted(unsafe)})
            print(f"wrote {png}")
    path = out / "viability.json"
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(plain_json(record), indent=2)))
    print(f"wrote {path}")
    return 0


def _compare(args: argparse.Namespace, reg: Any, scenario: Any, overrides: Any, settings: Any, box: Any) -> Any:
    """``--compare``: the methods over the viable part of the initial set; prints the table, writes compare.md."""
    from ptzcbf_bench.engine.io import atomic_write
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


def _slice_axes(case: Any, text: str | None) -> tuple[int, int]:
    import numpy as np

    names = tuple(case.system.state_names)
    if text:
        parts = [t.strip() for t in text.split(",")]
        if len(parts) != 2 or any(p not in names for p in parts) or parts[0] == parts[1]:
            raise InvalidArgument("--slice", text, f"expected two different states of {', '.join(names)}")
        return names.index(parts[0]), names.index(parts[1])
    if len(names) < 2:
        raise InvalidArgument("--slice", text, "a slice needs two states")
    probe = np.asarray(case.x0, dtype=np.float64)[None, :]
    f = np.abs(np.asarray(case.system.f(probe))[0])
    g = np.abs(np.asarray(case.system.g(probe))[0]).sum(axis=1)
    active = [i for i in range(len(names)) if f[i] > 0 or g[i] > 0]
    active += [i for i in range(len(names)) if i not in active]
    return active[0], active[1]


def _fixed_values(case: Any, kernel: Any, items: list[str], axes: tuple[int, int]) -> dict[str, float]:
    import numpy as np

    names = tuple(case.system.state_names)
    fixed = {names[i]: float(np.clip(case.x0[i], kernel.lower[i], kernel.upper[i])) for i in range(len(names))}
    for item in items:
        key, _, text = item.partition("=")
        key = key.strip()
        if key not in names:
            raise InvalidArgument("--at", item, f"not a state; states: {', '.join(names)}")
        try:
            fixed[key] = float(text)
        except ValueError:
            raise InvalidArgument("--at", item, "expected NAME=VALUE") from None
    return {k: v for k, v in fixed.items() if names.index(k) not in axes}


def write_slice(
    kernel: Any,
    case: Any,
    axes: tuple[int, int],
    fixed: dict[str, float],
    path: Path,
    points: dict[str, np.ndarray] | None = None,
    resolution: int = 241,
) -> Path:
    """A PNG of the kernel's slice: avoidable / undecided / unavoidable, S_s's boundary, optional overlays.

    Parameters
    ----------
    axes : (int, int)
        State indices on the horizontal and vertical axis.
    fixed : dict of str to float
        The other states' values (state units).
    points : dict of str to ndarray (k, n), optional
        Overlaid states by legend label (e.g. a method's unsafe starts, counterexamples).
    """
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    from ptzcbf_bench.engine.io import atomic_write

    names = tuple(case.system.state_names)
    i, j = axes
    xs = np.linspace(kernel.lower[i], kernel.upper[i], resolution)
    ys = np.linspace(kernel.lower[j], kernel.upper[j], resolution)
    XX, YY = np.meshgrid(xs, ys)
    X = np.zeros((XX.size, len(names)))
    for k, name in enumerate(names):
        X[:, k] = fixed.get(name, 0.0)
    X[:, i], X[:, j] = XX.ravel(), YY.ravel()
    value, bound, _ = kernel.evaluate(X)
    hs = np.asarray(case.spec.safe.value(X), dtype=np.float64).reshape(XX.shape)
    code = np.where(value > bound, 2, np.where(value < -bound, 0, 1)).reshape(XX.shape).astype(float)
    code[hs > 0] = np.nan
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=110)
    cmap = ListedColormap(["#e58e8e", "#f2d38a", "#8fcf9a"])
    ax.pcolormesh(XX, YY, code, cmap=cmap, vmin=-0.5, vmax=2.5, shading="auto")
    ax.contour(XX, YY, hs, levels=[0.0], colors="black", linewidths=1.5)
    ax.contour(XX, YY, value.reshape(XX.shape), levels=[0.0], colors="#1f5fa8", linewidths=1.0, linestyles="--")
    handles = [
        plt.Rectangle((0, 0), 1, 1, color="#8fcf9a", label="avoidable (viable)"),
        plt.Rectangle((0, 0), 1, 1, color="#f2d38a", label="undecided (grid error)"),
        plt.Rectangle((0, 0), 1, 1, color="#e58e8e", label="unavoidable"),
        plt.Line2D([], [], color="black", label="h_s = 0 (S_s's boundary)"),
        plt.Line2D([], [], color="#1f5fa8", linestyle="--", label="V = 0 (kernel's boundary)"),
    ]
    for (label, P), marker in zip((points or {}).items(), ("x", "o", "^", "s", "v", "D")):
        P = np.atleast_2d(np.asarray(P, dtype=np.float64))
        if P.size:
            (h,) = ax.plot(P[:, i], P[:, j], marker, ms=5, ls="none", label=label, color="black", mfc="none")
            handles.append(h)
    ax.set_xlabel(names[i])
    ax.set_ylabel(names[j])
    at = ", ".join(f"{k} = {v:g}" for k, v in fixed.items())
    ax.set_title(f"{case.scenario}: viability kernel of S_s" + (f" at {at}" if at else ""), fontsize=9)
    ax.legend(handles=handles, fontsize=7, loc="best")
    fig.tight_layout()

    def write(tmp: Path) -> None:
        fig.savefig(tmp, format="png")

    try:
        atomic_write(path, write)
    finally:
        plt.close(fig)
    return path
