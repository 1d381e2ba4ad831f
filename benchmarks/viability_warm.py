"""``ptzcbf-bench viability --scenario S --out DIR`` with a warm cache: wall time end to end, and what it imports.

Issue 29's target: a warm rerun within 1 s. The first run fills the cache (the kernel, the envelope's agreement,
the slice's figure) in ``--cache`` (default: a fresh temporary folder, so the first run computes the kernel, about
10 s on the seed ACC); then ``--repeat`` runs, each a fresh process, are timed from the process's start to its end
(``subprocess.run``, so the interpreter's start-up is included). Each warm run also reports whether jax,
matplotlib, pandas, Hypothesis or scipy.optimize were imported (they should not be: the kernel is read from an
``.npz``, the figure copied, the registry loads the scenarios' and systems' plugins only).

    python benchmarks/viability_warm.py [--scenario acc_seed_4_2] [--repeat 5] [--cache DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

CHILD = """
import json, sys
from ptzcbf_bench.cli import main
code = main(["viability", "--scenario", sys.argv[1], "--out", sys.argv[2]])
heavy = ("jax", "matplotlib", "pandas", "hypothesis", "scipy.optimize", "numba")
print(json.dumps({"code": code, "imported": [m for m in heavy if m in sys.modules]}), file=sys.stderr)
"""


def _run(scenario: str, out: str, cache: str) -> tuple[float, dict]:
    env = {**os.environ, "PTZCBF_BENCH_VIABILITY_DIR": cache}
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, scenario, out], capture_output=True, text=True, env=env, check=True
    )
    wall = time.perf_counter() - start
    got = json.loads(proc.stderr.strip().splitlines()[-1])
    if got["code"] != 0:
        raise SystemExit(f"ptzcbf-bench viability exited {got['code']}: {proc.stderr.strip()}")
    return wall, got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="acc_seed_4_2")
    ap.add_argument("--repeat", type=int, default=5, help="warm runs (each a fresh process)")
    ap.add_argument("--cache", default=None, help="the viability cache folder (default: a fresh temporary one)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cache = args.cache or os.path.join(tmp, "cache")
        first, _ = _run(args.scenario, os.path.join(tmp, "out0"), cache)
        print(f"first run (fills the cache {'given' if args.cache else 'from empty'}): {first:.2f} s")
        walls, imported = [], set()
        for i in range(args.repeat):
            wall, got = _run(args.scenario, os.path.join(tmp, f"out{i + 1}"), cache)
            walls.append(wall)
            imported.update(got["imported"])
        print(
            f"warm, {args.repeat} fresh processes: median {statistics.median(walls):.3f} s, "
            f"min {min(walls):.3f} s, max {max(walls):.3f} s (target <= 1 s)"
        )
        print(f"heavy modules imported by a warm run: {', '.join(sorted(imported)) or 'none'}")


if __name__ == "__main__":
    main()
