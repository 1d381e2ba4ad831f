"""Where a single-trajectory control step spends its time, and what the framework costs.

Measured in one run, on the QP sequence of one closed-loop ACC PT-ZCBF run
(acc_seed_4_2, v_f(0) = 30, dt = 0.01, 2001 samples):

- raw solver calls on that sequence (``daqp.Model.update + solve`` with and without
  passing ``H``, ``quadprog.solve_qp``);
- the framework's pieces: ``Method.build``, ``SolverBackend.solve`` (update + solve +
  independent check), ``residuals`` alone, one RK4 step, and the fast engine's
  compiled pieces (build kernel, ``solve_raw``, compiled check + record, RK4 kernel);
- whole closed-loop runs per backend (``run_case``), per step, on the fast engine
  (the default; for this method and system everything but the solver is compiled) and
  on the generic one (``engine="generic"``: one controller call per
  step, the way a hand-written loop drives a QP controller).

``overhead = closed-loop step - raw solve`` is everything that is not the solver; the
raw solve is the fastest raw call (DAQP without the ``H`` update, as the backend calls it).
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
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.engine.simulate import rk4_step
from ptzcbf_bench.model.qp import residuals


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

    def raw_daqp_H(i: int) -> object:
        q = qps[i]
        model.update(H=q.H, f=q.q, A=q.A, bupper=bup[i])
        return model.solve()

    def raw_daqp(i: int) -> object:
        q = qps[i]
        model.update(f=q.q, A=q.A, bupper=bup[i])
        return model.solve()

    qp_args = []
    for q in qps:
        act = np.isfinite(q.b)
        qp_args.append((q.H, -q.q, np.ascontiguousarray(-q.A[act].T), -q.b[act]))

    def raw_quadprog(i: int) -> object:
        H, a, C, b = qp_args[i]
        return quadprog.solve_qp(H, a, C, b, 0)

    rows: list[tuple[str, float]] = []
    rows.append(("raw daqp update(H,f,A,b)+solve", over_sequence_us(raw_daqp_H, n, args.reps)))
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
    # the fast engine's compiled pieces on the same sequence
    from ptzcbf_bench.engine.codegen_methods import generated_step_kernels
    from ptzcbf_bench.engine.fast import _post

    kern = generated_step_kernels(method, sysm)  # the kernels generated from the method's own build
    assert not isinstance(kern, str), kern
    nz, nc = qps[0].n_vars, qps[0].n_rows
    W = np.zeros(nz + nc * nz + nc + 2)
    o = nz + nc * nz
    qb, Ab, bb = W[:nz].reshape(1, nz), W[nz:o].reshape(1, nc, nz), W[o : o + nc].reshape(1, nc)
    hg, hs = W[o + nc : o + nc + 1], W[o + nc + 1 : o + nc + 2]
    Xc = np.ascontiguousarray(X)
    rows.append(
        (
            "compiled build kernel",
            over_sequence_us(
                lambda i: kern.build(Xc[i : i + 1], float(ts[i]), kern.mp, kern.sp, qb, Ab, bb, hg, hs), n, args.reps
            ),
        )
    )
    be = registry().solver("daqp")()
    rows.append(("SolverBackend.solve_raw (daqp)", over_sequence_us(lambda i: be.solve_raw(qps[i]), n, args.reps)))
    R = np.zeros((n, nz - 1 + 2))
    P = np.array([1e-5, 1e-5, 1e-5, 1.0])
    H = qps[0].H
    rows.append(
        (
            "compiled check + record",
            over_sequence_us(lambda i: _post(i, True, H, W, sols[i].z, sols[i].y, R, P), n, args.reps),
        )
    )
    Uc = np.ascontiguousarray(u)
    out = np.zeros((1, 3))
    rows.append(
        (
            "compiled RK4 kernel",
            over_sequence_us(
                lambda i: kern.advance(Xc[i : i + 1], Uc[i : i + 1], case.dt, kern.sp, out), n - 1, args.reps
            ),
        )
    )
    closed: dict[str, float] = {}
    solvers = ["daqp", "quadprog"] + ([] if args.no_cvxpy else ["cvxpy"])
    for engine in ("fast", "generic"):
        for name in solvers:
            c = make_controller(case, "pt_zcbf", name)
            reps = args.reps if name != "cvxpy" else 1
            t = run_case(case, "pt_zcbf", name, controller=c, engine=engine)
            assert t.meta["engine"].startswith(engine), t.meta["engine"]

            def one_run(c: object = c, name: str = name, engine: str = engine) -> object:
                return run_case(case, "pt_zcbf", name, controller=c, engine=engine)

            closed[f"{engine} {name}"] = per_call_us(one_run, 1, reps) / n
            rows.append((f"closed-loop step, {engine} engine ({name})", closed[f"{engine} {name}"]))
    width = max(len(r[0]) for r in rows)
    print(f"per call, microseconds (median of {args.reps} reps over {n} QPs/steps)")
    for label, us in rows:
        print(f"  {label:<{width}}  {us:9.2f}")
    raw = dict(rows)["raw daqp update+solve"]
    for engine in ("fast", "generic"):
        over = closed[f"{engine} daqp"] - raw
        print(
            f"{engine} engine: framework overhead per step with daqp (closed-loop step - raw solve): "
            f"{over:.2f} us = {over / raw:.2f} x the raw daqp solve (target <= 3x)"
        )
    if "generic cvxpy" in closed:
        for engine in ("fast", "generic"):
            for name in ("daqp", "quadprog"):
                print(
                    f"speed-up of the {engine} {name} path over the generic cvxpy path: "
                    f"{closed['generic cvxpy'] / closed[f'{engine} {name}']:.1f} x; over the fast-engine cvxpy path: "
                    f"{closed['fast cvxpy'] / closed[f'{engine} {name}']:.1f} x (target >= 30x)"
                )


if __name__ == "__main__":
    main()
