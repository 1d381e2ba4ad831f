"""How a sweep's cost grows with its number of cases, and what a disturbance costs per step (issue 19).

Measured in one run:

- per-case wall time of ``ptzcbf-bench sweep`` (the console script, start-up included) on
  ``benchmarks/scenarios/acc_4_3_random.toml`` (acc_seed_4_3, C_delta = 40 kg/s, the leader
  profile, x0 drawn in v_f0 [14, 30] x v_l0 [9.5, 12] x D0 [100, 200]; 2001 steps a case) with
  its count set to 100, 1,000 and 10,000, ``--method pt_zcbf --solver daqp``, serially and on
  ``--executor processes --workers 2``; each in a fresh folder (deleted afterwards);
- the closed-loop time per step of acc_seed_4_3 (C_delta = 40) against acc_seed_4_2 (same
  method and solver, v_f0 = 30), in this process, and their ratio.

Targets: per-case time at 10,000 within 1.2x of that at 100; the 10,000-case serial sweep under
5 minutes; acc_seed_4_3 within 2x of acc_seed_4_2 per step. The figures are printed as
measured (the machine's load is printed too: on a shared machine they vary run to run).

Usage: ``python benchmarks/perf_sweep.py [--counts 100,1000,10000] [--executors serial,processes]
[--reps 3] [--solver daqp|gi]`` (``daqp``: the generic loop, one controller call per step through
``daqp.Model``; ``gi``: the compiled loop, the whole run in one numba call).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENARIO = HERE / "scenarios" / "acc_4_3_random.toml"
EXE = Path(sys.executable).with_name("ptzcbf-bench")


def sweep_file(folder: Path, count: int) -> Path:
    text = SCENARIO.read_text()
    text, n = re.subn(r"(?m)^count = \d+$", f"count = {count}", text)
    assert n == 1, "the scenario file's [sweep.x0_random] count line"
    path = folder / f"acc_4_3_random_{count}.toml"
    path.write_text(text)
    return path


def run_sweep_cli(scenario: Path, out: Path, executor: str, solver: str) -> tuple[float, dict[str, object]]:
    cmd = [str(EXE), "sweep", "--scenario", str(scenario), "--method", "pt_zcbf", "--solver", solver]
    cmd += ["--executor", executor, "--out", str(out)]
    if executor == "processes":
        cmd += ["--workers", "2"]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr.strip()}")
    return wall, json.loads((out / "run.json").read_text())


def per_step_us(scenario: str, overrides: dict[str, float], reps: int, solver: str) -> tuple[float, str]:
    from ptzcbf_bench import registry
    from ptzcbf_bench.engine.run import run_case

    case = registry().scenario(scenario).cases(overrides)[0]
    run_case(case, "pt_zcbf", solver)  # compile and warm up
    best = []
    for _ in range(reps):
        t0 = time.perf_counter()
        traj = run_case(case, "pt_zcbf", solver)
        best.append((time.perf_counter() - t0) / len(traj) * 1e6)
    return min(best), str(traj.meta["engine"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--counts", default="100,1000,10000", help="comma-separated case counts")
    ap.add_argument("--executors", default="serial,processes", help="serial and/or processes (2 workers)")
    ap.add_argument("--reps", type=int, default=3, help="repetitions of each per-step run (the best is kept)")
    ap.add_argument("--solver", default="daqp", help="daqp (the generic loop) or gi (the compiled loop)")
    args = ap.parse_args()
    counts = [int(c) for c in args.counts.split(",") if c.strip()]
    executors = [e.strip() for e in args.executors.split(",") if e.strip()]
    print(f"load average at start: {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs)")

    s42, e42 = per_step_us("acc_seed_4_2", {"v_f0": 30.0}, args.reps, args.solver)
    s43, e43 = per_step_us("acc_seed_4_3", {"C_delta": 40.0}, args.reps, args.solver)
    print(f"per step, pt_zcbf/{args.solver}: acc_seed_4_2 {s42:.1f} us [{e42}]")
    print(f"{'':>{19 + len(args.solver)}} acc_seed_4_3 {s43:.1f} us [{e43}]")
    print(f"acc_seed_4_3 / acc_seed_4_2 per step: {s43 / s42:.2f}x (target <= 2)")

    print("\nwall: the whole command (start-up and planning included); run: the sweep's own time (run.json)")
    cols = ("wall s", "ms/case", "vs first", "run s", "ms/case", "vs first")
    print(f"{'cases':>7} {'executor':>10} " + " ".join(f"{c:>8}" for c in cols) + "  load")
    first: dict[str, tuple[float, float]] = {}
    serial_wall: dict[int, float] = {}
    with tempfile.TemporaryDirectory(prefix="perf_sweep_") as tmp:
        folder = Path(tmp)
        for count in counts:
            scenario = sweep_file(folder, count)
            for executor in executors:
                out = folder / f"out_{count}_{executor}"
                wall, info = run_sweep_cli(scenario, out, executor, args.solver)
                assert info["total"] == count and info["computed"] == count, info
                run_s = float(info["elapsed_s"])  # type: ignore[arg-type]
                per_case, per_run = wall / count * 1e3, run_s / count * 1e3
                w0, r0 = first.setdefault(executor, (per_case, per_run))
                if executor == "serial":
                    serial_wall[count] = wall
                load = os.getloadavg()[0]
                print(
                    f"{count:>7} {executor:>10} {wall:>8.1f} {per_case:>8.1f} {per_case / w0:>7.2f}x "
                    f"{run_s:>8.1f} {per_run:>8.1f} {per_run / r0:>7.2f}x  {load:.2f}"
                )
                shutil.rmtree(out)
    if len(counts) > 1:
        print(f"per-case time at {max(counts)} cases / at {min(counts)}: 'vs first' above (target <= 1.2x)")
    if 10000 in serial_wall:
        verdict = "met" if serial_wall[10000] < 300 else "missed"
        print(f"10,000-case serial sweep: {serial_wall[10000]:.0f} s (target < 300 s: {verdict})")


if __name__ == "__main__":
    main()
