"""Closed-loop seed study with every solver backend: agreement and per-step time.

Each solver drives its own closed loop on every case of a seed scenario (the
"closed loop" comparison of benchmarks/README.md). Printed per solver:

- the largest difference of its trajectory from the exact reference (quadprog):
  ``max |v_f - v_f_ref|``, ``max |D - D_ref|``, ``max |u - u_ref| / u_max``;
- steps not ``optimal`` (failed the independent check) and fallbacks;
- per-step wall time of the whole control step (build + solve + check) and of the
  solver call alone (median and p99, microseconds).

Usage::

    python benchmarks/seed_solvers.py [--scenario acc_seed_4_2] [--profile default|matched] [--horizon 20]
"""

from __future__ import annotations

import argparse
import gc
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from ptzcbf_bench import registry
from ptzcbf_bench.engine.run import make_controller
from ptzcbf_bench.engine.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="acc_seed_4_2")
    ap.add_argument("--method", default="pt_zcbf")
    ap.add_argument("--profile", default="default")
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--solvers", default="quadprog,daqp,osqp,clarabel,proxsuite,cvxpy")
    ap.add_argument("--reference", default="quadprog")
    args = ap.parse_args()
    reg = registry()
    cases = reg.scenario(args.scenario).cases({"horizon": args.horizon})
    solvers = [s for s in args.solvers.split(",") if s]
    if args.reference not in solvers:
        solvers.insert(0, args.reference)
    results: dict[str, list] = {}
    for solver in solvers:
        runs = []
        for case in cases:
            ctrl = make_controller(case, args.method, solver, solver_profile=args.profile)
            step_ns: list[int] = []

            def timed(x, k, t, _c=ctrl, _s=step_ns):
                t0 = time.perf_counter_ns()
                out = _c(x, k, t)
                _s.append(time.perf_counter_ns() - t0)
                return out

            gc.disable()
            try:
                traj = simulate(
                    case.system, timed, case.x0, dt=case.dt, horizon=case.horizon, disturbance=case.disturbance
                )
            finally:
                gc.enable()
            runs.append((case, traj, np.array(step_ns[5:])))
        results[solver] = runs
    ref = results[args.reference]
    u_max = cases[0].spec.extras.get("u_max", 1.0)
    print(
        f"scenario {args.scenario}, method {args.method}, profile {args.profile}, {len(cases)} cases x "
        f"{len(ref[0][1])} samples; reference {args.reference}"
    )
    hdr = (
        f"{'solver':<10} {'version':<16} {'max|dv_f|':>10} {'max|dD|':>10} {'max|du|/umax':>12} "
        f"{'non-opt':>8} {'fallback':>8} {'step med us':>11} {'step p99 us':>11} {'solve med us':>12} "
        f"{'solve p99 us':>12}"
    )
    print(hdr)
    for solver, runs in results.items():
        dv = dD = du = 0.0
        nonopt = fb = 0
        steps = np.concatenate([r[2] for r in runs]) / 1e3
        solves = (
            np.concatenate([r[1].records["solve_time_s"][5:] + r[1].records["build_time_s"][5:] for r in runs]) * 1e6
        )
        for (_, tr, _), (_, tr_ref, _) in zip(runs, ref, strict=True):
            n = min(len(tr), len(tr_ref))
            dv = max(dv, float(np.max(np.abs(tr.state("v_f")[:n] - tr_ref.state("v_f")[:n]))))
            dD = max(dD, float(np.max(np.abs(tr.state("D")[:n] - tr_ref.state("D")[:n]))))
            du = max(du, float(np.max(np.abs(tr.u[:n, 0] - tr_ref.u[:n, 0]))) / u_max)
            nonopt += int(np.sum(tr.records["status"] != "optimal"))
            fb += int(np.sum(tr.records["fallback"]))
        version = runs[0][1].meta.get("solver_version", "")
        print(
            f"{solver:<10} {version:<16} {dv:>10.3g} {dD:>10.3g} {du:>12.3g} {nonopt:>8d} {fb:>8d} "
            f"{np.median(steps):>11.1f} {np.percentile(steps, 99):>11.1f} {np.median(solves):>12.1f} "
            f"{np.percentile(solves, 99):>12.1f}"
        )
        statuses: dict[str, int] = {}
        for _, tr, _ in runs:
            for s, c in zip(*np.unique(tr.records["status"], return_counts=True), strict=True):
                statuses[str(s)] = statuses.get(str(s), 0) + int(c)
        claimed: dict[str, int] = {}
        for _, tr, _ in runs:
            for s, c in zip(*np.unique(tr.records["claimed"], return_counts=True), strict=True):
                claimed[str(s)] = claimed.get(str(s), 0) + int(c)
        print(f"{'':<10} status after check {statuses}; solver claimed {claimed}")


if __name__ == "__main__":
    main()
