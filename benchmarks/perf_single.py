"""Where a single-trajectory control step spends its time, and what the framework costs.

Measured in one run, on the QP sequence of one closed-loop ACC PT-ZCBF run
(acc_seed_4_2, v_f(0) = 30, dt = 0.01, 2001 samples):

- raw solver calls on that sequence (``daqp.Model.update + solve``, ``quadprog.solve_qp``);
- the framework's pieces: ``Method.build``, ``SolverBackend.solve`` (update + solve +
  independent check), ``residuals`` alone, one RK4 step;
- whole closed-loop runs per backend (``run_case``), per step.

``overhead = closed-loop step - raw solve`` is everything that is not the solver.
Threads are pinned to 1, gc is off while timing, warm-up runs are discarded;
medians over repetitions. Usage: ``python benchmarks/perf_single.py [--reps 5] [--no-cvxpy]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import gc
import time
from collections.abc import Callable

import numpy as np

from ptzcbf_bench import registry
from ptzcbf_bench.qp import residuals
from ptzcbf_bench.run import make_controller, run_case
from ptzcbf_bench.simulate import rk4_step


def per_call_us(fn: Callable[[], object], n: int, reps: int) -> float:
    for _ in range(min(n, 200)):
        fn()
    best = []
    gc.disable()
    try:
        for _ in range(reps):
            t0 = time.perf_counter_ns()
            for _ in range(n):
                fn()
            best.append((time.perf_counter_ns() - t0) / n / 1e3)
    finally:
        gc.enable()
    return float(np.median(best))


def over_sequence_us(fn: Callable[[int], object], n: int, reps: int) -> float:
    """Median over reps of the mean time per item of fn(i) for i in range(n)."""
    for i in range(min(n, 200)):
        fn(i)
    out = []
    gc.disable()
    try:
        for _ in range(reps):
            t0 = time.perf_counter_ns()
            for i in range(n):
                fn(i)
            out.append((time.perf_counter_ns() - t0) / n / 1e3)
    finally:
        gc.enable()
    return float(np.median(out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--no-cvxpy", action="store_true")
    args = ap.parse_args()
    import daqp
    import quadprog

    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]
    ctrl = make_controller(case, "pt_zcbf", "quadprog", record_qps=True)
    traj = run_case(case, "pt_zcbf", "quadprog", controller=ctrl)
    qps = traj.qps
    n = len(qps)
    X, ts = traj.x, traj.t

    model = daqp.Model()
    q0 = qps[0]
    model.setup(q0.H, q0.q, q0.A, np.minimum(q0.b, 1e30), np.full(q0.n_rows, -1e30), np.zeros(q0.n_rows, np.int32))
    bup = [np.minimum(q.b, 1e30) for q in qps]

    def raw_daqp(i: int) -> object:
        q = qps[i]
        model.update(H=q.H, f=q.q, A=q.A, bupper=bup[i])
        return model.solve()

    qp_args = []
    for q in qps:
        act = np.isfinite(q.b)
        qp_args.append((q.H, -q.q, np.ascontiguousarray(-q.A[act].T), -q.b[act]))

    def raw_quadprog(i: int) -> object:
        H, a, C, b = qp_args[i]
        return quadprog.solve_qp(H, a, C, b, 0)

    rows: list[tuple[str, float]] = []
    rows.append(("raw daqp update+solve", over_sequence_us(raw_daqp, n, args.reps)))
    rows.append(("raw quadprog solve_qp", over_sequence_us(raw_quadprog, n, args.reps)))
    method = ctrl.method
    rows.append(("Method.build (pt_zcbf)", over_sequence_us(lambda i: method.build(X[i], float(ts[i])), n, args.reps)))
    backends = {name: registry().solver(name)() for name in ("daqp", "quadprog")}
    sols = [backends["quadprog"].solve(q) for q in qps]
    rows.append(
        (
            "residuals (independent check)",
            over_sequence_us(lambda i: residuals(qps[i], sols[i].z, sols[i].y), n, args.reps),
        )
    )
    for name, be in backends.items():
        rows.append(
            (f"SolverBackend.solve ({name})", over_sequence_us(lambda i, be=be: be.solve(qps[i]), n, args.reps))
        )
    sysm = case.system
    u = traj.u

    def rk4(i: int) -> object:
        ui = u[i]
        return rk4_step(lambda t, x: sysm.dynamics(x, ui), float(ts[i]), X[i], case.dt)

    rows.append(("RK4 step (4 x dynamics)", over_sequence_us(rk4, n - 1, args.reps)))
    closed: dict[str, float] = {}
    solvers = ["daqp", "quadprog"] + ([] if args.no_cvxpy else ["cvxpy"])
    for name in solvers:
        c = make_controller(case, "pt_zcbf", name)
        reps = args.reps if name != "cvxpy" else 1
        closed[name] = per_call_us(lambda c=c, name=name: run_case(case, "pt_zcbf", name, controller=c), 1, reps) / n
        rows.append((f"closed-loop step, run_case ({name})", closed[name]))
    width = max(len(r[0]) for r in rows)
    print(f"per call, microseconds (median of {args.reps} reps over {n} QPs/steps)")
    for label, us in rows:
        print(f"  {label:<{width}}  {us:9.2f}")
    raw = dict(rows)["raw daqp update+solve"]
    over = closed["daqp"] - raw
    print(
        f"framework overhead per step with daqp (closed-loop step - raw solve): {over:.2f} us "
        f"= {over / raw:.1f} x the raw daqp solve (target <= 3x)"
    )
    if "cvxpy" in closed:
        for name in ("daqp", "quadprog"):
            print(
                f"speed-up of the {name} path over the cvxpy backend: {closed['cvxpy'] / closed[name]:.1f} x "
                "(target >= 30x)"
            )


if __name__ == "__main__":
    main()
