"""The seed sweep's compiled lean run with LLVM's loop vectorizer off (the package's default) and on.

Each setting gets its own fresh numba cache and kernel directory: one child process compiles
(``NUMBA_LOOP_VECTORIZE=0`` or ``1``), a second one loads the kernels from that cache and measures,
as a user's process would. Prints the CPU time per step on one thread (best and median of
``--reps`` runs of ``--members`` members), the wall-clock steps/s of B = 2000 members on 2 threads
(best of 5), and whether the two settings' metrics are equal bit for bit.

Run: ``python benchmarks/perf_vectorize.py`` (about 3 minutes from empty caches).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, sys, time
import numpy as np
from ptzcbf_bench.engine.batch import prepare_scenario_batch

def setup(B, seed=0):
    rng = np.random.default_rng(seed)
    X0 = np.column_stack([rng.uniform(14, 30, B), np.full(B, 10.0), rng.uniform(30, 200, B)])
    return prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", {}, x0_sweep=X0)

B, reps, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
s = setup(B)
r = s.run(threads=1)
if reps == 0:  # compile only
    sys.exit(0)
steps = int(r.metrics["steps"].sum()) + B
cpu = []
for _ in range(reps):
    c0 = time.thread_time()
    s.run(threads=1)
    cpu.append((time.thread_time() - c0) / steps * 1e6)
big = setup(2000, 1)
big.run(threads=2)
best = 1e9
for _ in range(5):
    t0 = time.perf_counter()
    rb = big.run(threads=2)
    best = min(best, time.perf_counter() - t0)
num = r.metrics.select_dtypes("number")
np.save(out + ".npy", num[[c for c in num.columns if "time" not in c]].to_numpy(dtype=float))
json.dump({"min": min(cpu), "median": float(np.median(cpu)),
           "sweep": (int(rb.metrics["steps"].sum()) + 2000) / best / 1e6}, open(out + ".json", "w"))
"""


def run(setting: str, members: int, reps: int, root: Path) -> dict[str, float]:
    """Compile in one child, measure in another; the measured figures."""
    env = dict(os.environ, NUMBA_LOOP_VECTORIZE=setting)
    env["NUMBA_CACHE_DIR"] = str(root / f"nb{setting}")
    env["PTZCBF_BENCH_KERNEL_DIR"] = str(root / f"k{setting}")
    out = str(root / f"v{setting}")
    for r in (0, reps):
        subprocess.run([sys.executable, "-c", CHILD, str(members), str(r), out], env=env, check=True)
    return json.loads(Path(out + ".json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=300)
    ap.add_argument("--reps", type=int, default=15)
    a = ap.parse_args()
    import numpy as np

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        got = {s: run(s, a.members, a.reps, root) for s in ("0", "1")}
        same = np.array_equal(np.load(root / "v0.npy"), np.load(root / "v1.npy"), equal_nan=True)
    load = os.getloadavg()[0]
    print(f"acc_seed_4_2 pt_zcbf lean run, B = {a.members}, 1 thread; sweep B = 2000, 2 threads (load {load:.2f})")
    print("| NUMBA_LOOP_VECTORIZE | us CPU/step (best) | (median) | sweep M steps/s |")
    print("|---|---|---|---|")
    for s, g in got.items():
        print(f"| {s}{' (default)' if s == '0' else ''} | {g['min']:.3f} | {g['median']:.3f} | {g['sweep']:.2f} |")
    print(f"metrics bit for bit equal: {same}")


if __name__ == "__main__":
    main()
