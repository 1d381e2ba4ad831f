"""Batch path throughput: B ACC PT-ZCBF trajectories advanced together (issues 7 and 14).

A sweep of ``B`` closed-loop runs of ``acc_seed_4_2`` (``v_f(0)`` uniform over [14, 30] m/s,
``D(0)`` uniform over [60, 200] m, 2,000 steps of 10 ms by default) through
:func:`ptzcbf_bench.engine.batch.simulate_batch`: its default engine (the compiled loop, every
member a whole compiled run keeping only the metrics, in chunks on ``--threads`` threads) and the
numpy batch (``engine="numpy"``: ``Method.build_batch`` + the compiled exact batched solver + its
independent check + batched RK4, one vectorized step at a time).
Printed:

- closed-loop steps per second (member-steps / wall time) and the time per phase;
- peak memory: ``ru_maxrss`` of the process (everything: Python, numpy, numba/LLVM) and
  its growth during the sweep;
- agreement with the exact per-trajectory path through the ``gi`` backend (the batch
  path's own kernel on one QP, run by ``run_case``) on ``--check`` members, or on every
  member with ``--check all`` (in chunks of ``--chunk`` members re-run with full
  trajectories kept, each chunk's metrics checked identical to the big sweep's rows):
  bit-identical members and the max relative deviation (target 1e-8);
- agreement with the per-trajectory path on ``--sample`` members (kept in full):
  max relative deviation vs ``run_case(case, "pt_zcbf", "quadprog")`` (per column,
  ``|a - b| / max|b|`` over states and input), the time it first exceeds 1e-8, and the
  same figure for ``daqp`` vs ``quadprog`` (two exact solvers on the per-trajectory path)
  as the baseline of what rounding alone does to this closed loop;
- the per-trajectory path's steps per second (``run_case``: gi on the compiled loop, quadprog and
  daqp on the generic loop), and the ratios.

Targets (issue 7): >= 1,000,000 steps/s, <= 2 GiB peak, deviation <= 1e-8; issue 14: >= 3,000,000
steps/s on 2 cores.

Usage::

    .venv/bin/python benchmarks/perf_batch.py [--quick] [--B 10000] [--steps 2000] [--sample 20]
        [--threads auto|N] [--single 3] [--check 200|all] [--chunk 1000]
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import resource
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from ptzcbf_bench import registry
from ptzcbf_bench.engine.batch import default_threads, prepare_scenario_batch
from ptzcbf_bench.engine.run import run_case

SCENARIO = "acc_seed_4_2"


def rss_mib() -> float:
    """Peak resident set size of this process so far (Linux: KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def deviation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per sample: max over columns of ``|a - b| / max_k |b|`` (column scale of the reference)."""
    a = a.reshape(len(a), -1)
    b = b.reshape(len(b), -1)
    n = min(len(a), len(b))
    scale = np.maximum(np.abs(b).max(axis=0), 1e-300)
    return np.max(np.abs(a[:n] - b[:n]) / scale, axis=1)


def traj_dev(t1, t2) -> np.ndarray:
    return np.maximum(deviation(t1.x, t2.x), deviation(t1.u, t2.u))


def check_gi(args, scen, params, res, X0, vf0, D0, horizon, threads) -> None:
    """Every checked member against ``run_case(case, "pt_zcbf", "gi")``: bit-identical or how far off."""
    B = len(X0)
    spec = args.check if args.check is not None else ("50" if args.quick else "200")
    members = np.arange(B) if spec == "all" else np.unique(np.linspace(0, B - 1, min(B, int(spec))).astype(np.int64))
    cols = [c for c in res.metrics.columns if res.metrics[c].dtype.kind in "fiub"]
    n_same = n_within = 0
    worst = 0.0
    engines = set()
    t0 = time.perf_counter()
    for lo in range(0, members.size, args.chunk):
        chunk = members[lo : lo + args.chunk]
        sub = prepare_scenario_batch(SCENARIO, "pt_zcbf", {"horizon": horizon}, x0_sweep=X0[chunk])
        r = sub.run(keep=np.arange(chunk.size), threads=threads)
        big = res.metrics.iloc[chunk][cols].to_numpy(dtype=np.float64)
        mine = r.metrics[cols].to_numpy(dtype=np.float64)
        if not np.array_equal(big, mine, equal_nan=True):
            raise SystemExit(f"chunk at {lo}: its metrics differ from the full sweep's rows")
        for j, i in enumerate(chunk.tolist()):
            case = scen.cases({"horizon": horizon, "v_f0": float(vf0[i]), "D0": float(D0[i])})[0]
            tg = run_case(case, "pt_zcbf", "gi")
            engines.add(tg.meta["engine"])
            tb = r.kept[j]
            same = (
                np.array_equal(tb.x, tg.x)
                and np.array_equal(tb.u, tg.u)
                and np.array_equal(tb.records["h_s"], tg.records["h_s"])
                and np.array_equal(tb.records["status"], tg.records["status"])
            )
            dev = 0.0 if same else float(traj_dev(tb, tg).max())
            n_same += int(same)
            n_within += int(dev <= 1e-8)
            worst = max(worst, dev)
    print()
    print(
        f"batch vs the exact per-trajectory path (run_case with the gi backend; engine {sorted(engines)}), "
        f"{members.size} of {B} members ({'all' if members.size == B else 'evenly spaced'}), full trajectories "
        f"(x, u, h_s, status) over {horizon:g} s: bit-identical {n_same}/{members.size}, within 1e-8 (relative) "
        f"{n_within}/{members.size}, max deviation {worst:.2e} ({time.perf_counter() - t0:.1f} s; each chunk's "
        f"metrics identical to the full sweep's rows)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="B=1000, 500 steps, 8 sampled members, 1 single run")
    ap.add_argument("--B", type=int, default=None, help="members (default 10000)")
    ap.add_argument("--steps", type=int, default=None, help="steps of dt = 0.01 s (default 2000)")
    ap.add_argument("--sample", type=int, default=None, help="members compared with run_case (default 20)")
    ap.add_argument("--single", type=int, default=None, help="run_case runs per solver timed (default 3)")
    ap.add_argument(
        "--threads",
        default="auto",
        help="threads, or 'auto': the faster of 1 and the usable cores on a 50-step trial (default)",
    )
    ap.add_argument(
        "--check",
        default=None,
        help="members compared bit for bit with the per-trajectory gi path: N or 'all' (default 200; --quick 50)",
    )
    ap.add_argument("--chunk", type=int, default=1000, help="members per re-run chunk for --check (default 1000)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    B = args.B or (1000 if args.quick else 10000)
    steps = args.steps or (500 if args.quick else 2000)
    n_sample = min(B, args.sample if args.sample is not None else (8 if args.quick else 20))
    n_single = args.single if args.single is not None else (1 if args.quick else 3)
    dt = 0.01
    horizon = steps * dt

    import numba

    print("# ptzcbf_bench batch path benchmark")
    print("command:", " ".join([os.path.relpath(sys.executable), *sys.argv]))
    print(
        f"cpu: {cpu_model()} x{os.cpu_count()}; python {platform.python_version()}, numpy {np.__version__}, "
        f"numba {numba.__version__}; load avg {os.getloadavg()[0]:.2f} at start"
    )
    rng = np.random.default_rng(args.seed)
    vf0 = rng.uniform(14.0, 30.0, B)
    D0 = rng.uniform(60.0, 200.0, B)
    X0 = np.column_stack([vf0, np.full(B, 10.0), D0])
    sample = np.unique(np.linspace(0, B - 1, n_sample).astype(np.int64))
    print(
        f"sweep: {SCENARIO}, B={B}, {steps} steps of {dt} s (horizon {horizon:g} s), "
        f"v_f0 ~ U[14, 30], D0 ~ U[60, 200], keep {sample.size} members"
    )

    # compile / load the numba cache once, outside the timing
    t0 = time.perf_counter()
    warm = prepare_scenario_batch(SCENARIO, "pt_zcbf", {"horizon": 0.02}, x0_sweep=X0[:4])
    warm.run()
    warm.run(engine="numpy")
    print(f"warm-up (numba compile or cache load): {time.perf_counter() - t0:.2f} s")

    if args.threads == "auto":
        trial = prepare_scenario_batch(SCENARIO, "pt_zcbf", {"horizon": 50 * dt}, x0_sweep=X0)
        rates = {}
        for nt in sorted({1, default_threads()}):
            t0 = time.perf_counter()
            trial.run(threads=nt, metrics=False)
            rates[nt] = B * 50 / (time.perf_counter() - t0)
        threads = max(rates, key=lambda n: rates[n])
        print(
            "threads: auto ->",
            threads,
            "(50-step trial: " + ", ".join(f"{n} thread(s) {r:,.0f} steps/s" for n, r in rates.items()) + ")",
        )
    else:
        threads = int(args.threads)
        print("threads:", threads)

    setup = prepare_scenario_batch(SCENARIO, "pt_zcbf", {"horizon": horizon}, x0_sweep=X0)
    runs = {}
    rss_start = rss_mib()
    paths: list[tuple[str, dict]] = [("compiled loop (default)", {}), ("numpy batch", {"engine": "numpy"})]
    for label, kw in paths:
        gc.collect()
        gc.disable()
        t0 = time.perf_counter()
        c0 = time.process_time()
        r = setup.run(keep=sample, threads=threads, **kw)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        gc.enable()
        runs[label] = (r, wall, cpu, rss_mib())
    label0 = next(iter(runs))
    res = runs[label0][0]
    K = res.meta["steps"]
    sps = B * K / runs[label0][1]
    print()
    print(
        "| batch sweep | "
        + " | ".join(f"{lab}: {r.meta.get('path', r.meta['engine'])}" for lab, (r, *_rest) in runs.items())
        + " |"
    )
    print("|---|" + "---|" * len(runs))

    def row(name, fn):
        print(f"| {name} | " + " | ".join(fn(*v) for v in runs.values()) + " |")

    row("member-steps", lambda r, w, c, m: f"{B * K:,}")
    row("wall time", lambda r, w, c, m: f"{w:.2f} s")
    row("**closed-loop steps/s**", lambda r, w, c, m: f"**{B * K / w:,.0f}**")
    row("CPU time (all threads)", lambda r, w, c, m: f"{c:.2f} s = {B * K / c:,.0f} steps per CPU-second")
    for key in ("build_s", "solve_s", "check_s", "integrate_s", "metrics_s"):
        row(
            key[:-2],
            lambda r, w, c, m, key=key: (
                f"{r.meta[key]:.2f} s ({r.meta[key] / K * 1e3:.2f} ms/step)" if key in r.meta else "- (one numba call)"
            ),
        )
    row("statuses", lambda r, w, c, m: str(r.meta["status_counts"]))
    row("**peak RSS (ru_maxrss) so far**", lambda r, w, c, m: f"**{m:,.0f} MiB**")
    row("threads", lambda r, w, c, m: str(r.meta.get("threads", threads)))
    print(f"target: >= 3,000,000 steps/s (2 cores), <= 2048 MiB; RSS before the sweeps {rss_start:,.0f} MiB")
    print(f"metrics frame: {res.metrics.memory_usage(deep=True).sum() / 2**20:.1f} MiB, {len(res.metrics)} rows")
    (ra, *_a), *others = runs.values()
    for lab, (rb, *_b) in zip(list(runs)[1:], others, strict=True):
        same = all(
            np.array_equal(ra.kept[i].x, rb.kept[i].x) and np.array_equal(ra.kept[i].u, rb.kept[i].u) for i in sample
        ) and ra.metrics.equals(rb.metrics)
        print(f"{label0} and {lab} bit-identical (kept trajectories and all {B} metric rows): {same}")

    reg = registry()
    scen = reg.scenario(SCENARIO)
    check_gi(args, scen, setup.method.params, res, X0, vf0, D0, horizon, threads)

    # agreement with the per-trajectory path
    print()
    print(
        "| member | v_f0 | D0 | batch vs quadprog | first > 1e-8 at t | switch flip before? "
        "| daqp vs quadprog | first > 1e-8 at t | batch vs daqp |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    n_match = 0
    worst = 0.0
    worst_pre = 0.0
    for i in sample.tolist():
        case = scen.cases({"horizon": horizon, "v_f0": float(vf0[i]), "D0": float(D0[i])})[0]
        tq = run_case(case, "pt_zcbf", "quadprog")
        td = run_case(case, "pt_zcbf", "daqp")
        tb = res.kept[i]
        db = traj_dev(tb, tq)
        dd = traj_dev(td, tq)
        kb = np.flatnonzero(db > 1e-8)
        kd = np.flatnonzero(dd > 1e-8)
        s_bar = setup.method.params["s_bar"]
        flip = ""
        if kb.size and s_bar is not None:
            side_b = tb.records["h_s"][: kb[0] + 1] > s_bar
            side_q = tq.records["h_s"][: kb[0] + 1] > s_bar
            flip = "yes" if np.any(side_b != side_q) else "no"
        worst = max(worst, float(db.max()))
        worst_pre = max(worst_pre, float(db[: kb[0]].max()) if kb.size else float(db.max()))
        n_match += int(kb.size == 0)
        fb = f"{tq.t[kb[0]]:.2f}" if kb.size else "-"
        fd = f"{tq.t[kd[0]]:.2f}" if kd.size else "-"
        print(
            f"| {i} | {vf0[i]:.2f} | {D0[i]:.1f} | {db.max():.2e} | {fb} | {flip or '-'} | {dd.max():.2e} | {fd} "
            f"| {traj_dev(tb, td).max():.2e} |"
        )
    print()
    print(
        f"matched to 1e-8 over the whole horizon: {n_match}/{sample.size} members; max deviation {worst:.2e}; "
        f"max deviation before each member's first exceedance {worst_pre:.2e}"
    )

    # the per-trajectory path
    print()
    print("| path | steps/s | batch speed-up |")
    print("|---|---|---|")
    for solver in ("gi", "quadprog", "daqp"):
        times = []
        engine = ""
        for i in sample[:n_single].tolist():
            case = scen.cases({"horizon": horizon, "v_f0": float(vf0[i]), "D0": float(D0[i])})[0]
            gc.disable()
            t0 = time.perf_counter()
            tr = run_case(case, "pt_zcbf", solver)
            times.append(time.perf_counter() - t0)
            gc.enable()
            engine = str(tr.meta["engine"]).split(" ", 1)[0]
        single = K / float(np.median(times))
        print(f"| run_case {solver} (1 trajectory, {engine} loop) | {single:,.0f} | {sps / single:,.0f}x |")
    print(f"| simulate_batch (B={B}, {label0}) | {sps:,.0f} | 1x |")
    print(f"load avg {os.getloadavg()[0]:.2f} at the end (other processes share the 2 cores: timings are noisy)")


if __name__ == "__main__":
    main()
