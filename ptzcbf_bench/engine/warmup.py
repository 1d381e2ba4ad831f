"""Compile, once, the numba kernels most runs share, so that no first run pays for them (``.ci/setup`` runs it).

numba compiles a function on its first call and keeps it on disk (``cache=True``); a cold first
``simulate`` with the compiled loop spends most of its time there (``benchmarks/perf_cold.py``).
This runs a few short seed runs, one per engine path (the compiled loop with ``gi``, the generic
loop with ``quadprog``, a small batch), which builds and caches the shared pieces: the
``gi`` kernel, the independent check, the compiled loop itself (``loop_kernel.run`` and
``run_chunk``, one compilation for every method and system) and the seed's kernels. Any other
(method, system) pair compiles only its own generated kernels on its first run.

Usage: ``python -m ptzcbf_bench.engine.warmup`` (prints what it ran and how long each took).
"""

from __future__ import annotations

import time

__all__ = ["main", "warm"]


def warm() -> list[tuple[str, float]]:
    """Run the warm-up runs; ``[(what, seconds)]``."""
    from ptzcbf_bench import registry
    from ptzcbf_bench.engine.batch import run_scenario_batch
    from ptzcbf_bench.engine.run import run_case

    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": 0.05})[0]
    out = []
    for solver in ("gi", "quadprog"):
        t0 = time.perf_counter()
        tr = run_case(case, "pt_zcbf", solver)
        out.append(
            (f"acc_seed_4_2 pt_zcbf --solver {solver}: {tr.meta['engine'].split(' (')[0]}", time.perf_counter() - t0)
        )
    t0 = time.perf_counter()
    X0 = [[14.0, 10.0, 100.0], [30.0, 10.0, 150.0]]
    run_scenario_batch("acc_seed_4_2", "pt_zcbf", {"horizon": 0.05}, x0_sweep=X0)
    out.append(("acc_seed_4_2 pt_zcbf batch of 2", time.perf_counter() - t0))
    return out


def main() -> None:
    """Print each warm-up run and its time."""
    t0 = time.perf_counter()
    for what, seconds in warm():
        print(f"{seconds:7.2f} s  {what}")
    print(f"{time.perf_counter() - t0:7.2f} s  in all (numba's caches are now warm)")


if __name__ == "__main__":
    main()
