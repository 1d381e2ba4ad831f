"""The seed ACC's viability kernel: cold and warm wall times, agreement with the full-braking envelope.

Each timing runs in a fresh process (``python -c``) so that "cold" includes importing jax and
hj-reachability and JIT-compiling the solver, with an empty cache folder; "warm" is a second process
that finds the kernel in that folder. Targets (issue 29): <= 60 s cold, <= 1 s warm; >= 99.5 % of
10,000 uniform points of S_s in v_f in [0, 40], v_l in [0, 30], D in [0, 200] agree with full braking,
every disagreement within the declared error band.

    python benchmarks/viability_acc.py [--grid 41,16,81] [--points 10000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

CHILD = """
import json, sys, time
t0 = time.perf_counter()
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.viability import ViabilitySettings, kernel_for_case
case = registry().scenario("acc_seed_4_2").cases()[0]
grid = tuple(int(v) for v in sys.argv[1].split(",")) if sys.argv[1] else None
t1 = time.perf_counter()
k = kernel_for_case(case, ViabilitySettings(grid=grid))
t2 = time.perf_counter()
print(json.dumps({"total_s": t2 - t0, "kernel_s": t2 - t1, "from_cache": k.meta["from_cache"], "key": k.key,
                  "jax_imported": "jax" in sys.modules, "grid": list(k.shape), "share": k.viable_share()}))
"""


def _child(grid: str, cache: str) -> dict:
    env = {**os.environ, "PTZCBF_BENCH_VIABILITY_DIR": cache}
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD, grid], capture_output=True, text=True, env=env, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    got["process_s"] = time.perf_counter() - start
    return got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", default="", help="nodes per state, e.g. 41,16,81 (default: the system's own)")
    ap.add_argument("--points", type=int, default=10_000, help="uniform points of S_s for the agreement")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        cold = _child(args.grid, cache)
        warm = _child(args.grid, cache)
        print(f"grid {cold['grid']}, key {cold['key']}")
        for name, got in (("cold", cold), ("warm", warm)):
            print(
                f"{name}: kernel {got['kernel_s']:.3f} s (process {got['process_s']:.2f} s, "
                f"from cache {got['from_cache']}, jax imported {got['jax_imported']})"
            )
        print("share of S_s's nodes:", {k: round(v, 4) for k, v in cold["share"].items()})
        os.environ["PTZCBF_BENCH_VIABILITY_DIR"] = cache
        from ptzcbf_bench.model.registry import registry
        from ptzcbf_bench.viability import ViabilitySettings, kernel_for_case, spec_envelope

        case = registry().scenario("acc_seed_4_2").cases()[0]
        grid = tuple(int(v) for v in args.grid.split(",")) if args.grid else None
        kernel = kernel_for_case(case, ViabilitySettings(grid=grid), compute=False)
        assert kernel is not None
        rng = np.random.default_rng(0)
        parts: list[np.ndarray] = []
        while sum(len(p) for p in parts) < args.points:
            X = rng.uniform([0.0, 0.0, 0.0], [40.0, 30.0, 200.0], size=(2 * args.points, 3))
            parts.append(X[1.82 * X[:, 0] - X[:, 2] <= 0.0])
        X = np.concatenate(parts)[: args.points]
        V, bound, _ = kernel.evaluate(X)
        env = spec_envelope(case, X)
        agree = (V >= 0) == (env >= 0)
        dis = ~agree
        labels = kernel.labels(X)
        print(
            f"agreement with full braking: {agree.mean():.4%} of {len(X)} points of S_s; "
            f"{dis.sum()} disagree, {int(np.sum(np.abs(V[dis]) > bound[dis]))} of them outside the band"
        )
        if dis.any():
            worst = np.argmax(np.abs(V[dis]))
            print(f"  largest |V| at a disagreement: {np.abs(V[dis])[worst]:.4f} m (band {bound[dis][worst]:.3f} m)")
        err = np.abs(V - env)
        print(
            f"|V - envelope|: median {np.median(err):.3f} m, 99th percentile {np.quantile(err, 0.99):.3f} m, "
            f"max {err.max():.3f} m; within the band at {np.mean(err <= bound):.2%} of points"
        )
        wrong = int(np.sum((labels == "avoidable") & (env < 0)) + np.sum((labels == "unavoidable") & (env >= 0)))
        shares = {lab: round(float(np.mean(labels == lab)), 4) for lab in ("avoidable", "unavoidable", "undecided")}
        print("labels:", shares, f"(decided labels the envelope contradicts: {wrong})")


if __name__ == "__main__":
    main()
