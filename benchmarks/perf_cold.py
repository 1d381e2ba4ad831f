"""Cold-start wall times: ``import ptzcbf_bench``, ``ptzcbf-bench list``, and the first ``simulate``.

Each command runs in a fresh interpreter (``python -c ...`` / the ``ptzcbf-bench`` script, its
output discarded), so every figure includes interpreter start-up and all imports; best of
``--reps`` runs (cold caches are not forced: the first run warms the OS file cache and the
``__pycache__`` files, best-of takes the warm figure). The 1-minute load average is printed
before and after, since other processes on the machine inflate wall times.
A command that exits non-zero is reported as failed (``--check-imports`` does not exist before
issue 14's change).

Then the first ``simulate`` (issue 14's target: <= 8 s on a cold numba cache) for each solver of
``--solvers`` (``quadprog``: README's command, the generic loop; ``gi``: the compiled loop): in a
fresh process with ``NUMBA_CACHE_DIR`` and ``PTZCBF_BENCH_KERNEL_DIR`` pointed at empty folders
(**cold**), then in a second fresh process on the folders the first one filled (**warm**). Printed
per run: the process's wall and CPU time, the ``simulate`` call's own wall time, and every numba
compilation it made (numba's ``numba:compile`` events: inclusive seconds, nested calls indented,
``self`` excluding them); a warm run should compile nothing. CPU seconds are the steadier figure
on a shared machine. Usage:
``python benchmarks/perf_cold.py [--reps 5] [--solvers quadprog,gi] [--no-list] [--no-simulate]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

_BIN = Path(sys.executable).parent


def _cli() -> list[str]:
    exe = _BIN / "ptzcbf-bench"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("ptzcbf-bench")
    return [found] if found else [sys.executable, "-m", "ptzcbf_bench.cli"]


COMMANDS: dict[str, list[str]] = {
    "python -c pass (interpreter alone)": [sys.executable, "-c", "pass"],
    "import ptzcbf_bench": [sys.executable, "-c", "import ptzcbf_bench"],
    "ptzcbf-bench list": [*_cli(), "list"],
    "ptzcbf-bench list --check-imports": [*_cli(), "list", "--check-imports"],
}

SIMULATE = "simulate --scenario acc_seed_4_2 --method pt_zcbf --set v_f0=30 --dt 0.01 --horizon 20 --quiet"
"""README's first simulate, without ``--solver`` and ``--out`` (added per run)."""

PROBE = """
import json, sys, time
from numba.core import event

rows, stack = [], []


class Listener(event.Listener):
    def on_start(self, ev):
        stack.append((len(rows), time.perf_counter()))
        rows.append(None)

    def on_end(self, ev):
        at, t0 = stack.pop()
        fn = getattr(ev.data.get("dispatcher"), "py_func", None)
        name = f"{fn.__module__}.{fn.__qualname__}" if fn is not None else str(ev.data.get("dispatcher"))
        rows[at] = [len(stack), time.perf_counter() - t0, name]


event.register("numba:compile", Listener())
t0 = time.perf_counter()
from ptzcbf_bench.cli import main

code = main(sys.argv[1:])
seconds = time.perf_counter() - t0
print("PERF_COLD " + json.dumps({"code": code, "simulate_s": seconds, "compiles": rows}))
"""
"""Runs in the measured process: the CLI in-process, numba's compile events recorded (start order)."""


def best_of(cmd: list[str], reps: int) -> tuple[float, bool]:
    """Best wall time (s) of ``reps`` fresh runs of ``cmd``, and whether every run exited 0."""
    best, ok = float("inf"), True
    for _ in range(reps):
        t0 = time.perf_counter()
        rc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False).returncode
        best = min(best, time.perf_counter() - t0)
        ok = ok and rc == 0
    return best, ok


def simulate_once(solver: str, cache: Path, out: Path) -> dict[str, Any]:
    """One fresh process running the first simulate with numba's and the kernels' caches under ``cache``.

    Returns the probe's record (``code``, ``simulate_s``, ``compiles``: ``[depth, seconds, name]`` in
    start order) plus ``wall_s`` and ``cpu_s`` (user + system) of the whole process.
    """
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache / "numba"), PTZCBF_BENCH_KERNEL_DIR=str(cache / "kernels"))
    argv = [*SIMULATE.split(), "--solver", solver, "--out", str(out)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, *argv], env=env, capture_output=True, text=True, check=False, timeout=900
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("PERF_COLD ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"simulate --solver {solver} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    rec: dict[str, Any] = json.loads(lines[-1][len("PERF_COLD ") :])
    rec["wall_s"] = wall
    rec["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return rec


def compile_lines(compiles: list[list[Any]], floor: float = 0.02) -> list[str]:
    """The compile tree, one line per compilation of at least ``floor`` s: inclusive and self seconds."""
    lines = []
    for i, (depth, secs, name) in enumerate(compiles):
        nested = 0.0
        for d2, s2, _ in compiles[i + 1 :]:
            if d2 <= depth:
                break
            if d2 == depth + 1:
                nested += s2
        if secs >= floor:
            lines.append(f"    {'  ' * depth}{secs:6.2f} s (self {secs - nested:5.2f}) {name}")
    return lines


def top_level_compile(compiles: list[list[Any]]) -> float:
    """Seconds spent compiling (top-level compilations: nested ones are inside them)."""
    return sum(secs for depth, secs, _ in compiles if depth == 0)


def report_simulate(solver: str, reps: int) -> None:
    """Print the cold and the warm first simulate for ``solver`` (``reps`` cold/warm pairs, best of)."""
    cold: list[dict[str, Any]] = []
    warm: list[dict[str, Any]] = []
    for _ in range(reps):
        with tempfile.TemporaryDirectory(prefix="ptzcbf_perf_cold_") as tmp:
            cache, out = Path(tmp) / "cache", Path(tmp) / "run.csv"
            cold.append(simulate_once(solver, cache, out))
            warm.append(simulate_once(solver, cache, out))
    print(f"\nptzcbf-bench {SIMULATE} --solver {solver}  (load {os.getloadavg()[0]:.2f})")
    for label, runs in (("cold cache (empty NUMBA_CACHE_DIR)", cold), ("warm cache (second process)", warm)):
        rec = min(runs, key=lambda r: r["cpu_s"])
        walls = ", ".join(f"{r['wall_s']:.2f}" for r in runs)
        print(
            f"  {label:<36} process {min(r['wall_s'] for r in runs):6.2f} s wall (runs: {walls}), "
            f"{rec['cpu_s']:6.2f} s CPU; simulate call {rec['simulate_s']:6.2f} s; "
            f"compiling {top_level_compile(rec['compiles']):6.2f} s in {len(rec['compiles'])} compilations"
        )
        for line in compile_lines(rec["compiles"]):
            print(line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5, help="runs per command; the best is printed")
    parser.add_argument("--sim-reps", type=int, default=1, help="cold/warm simulate pairs per solver (best of)")
    parser.add_argument("--solvers", default="quadprog,gi", help="first simulate with these solvers")
    parser.add_argument("--no-list", action="store_true", help="skip import / list")
    parser.add_argument("--no-simulate", action="store_true", help="skip the first simulate")
    args = parser.parse_args()
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cpus, load {os.getloadavg()[0]:.2f}, best of {args.reps}")
    if not args.no_list:
        for label, cmd in COMMANDS.items():
            best, ok = best_of(cmd, args.reps)
            print(f"{label:<40} {best:7.3f} s" + ("" if ok else "  (exited non-zero)"))
    if not args.no_simulate:
        for solver in [s.strip() for s in args.solvers.split(",") if s.strip()]:
            report_simulate(solver, args.sim_reps)
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
