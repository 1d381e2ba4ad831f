"""Where a single-trajectory control step spends its time, and what the framework costs.

Measured in one run, on the QP sequence of one closed-loop ACC PT-ZCBF run
(acc_seed_4_2, v_f(0) = 30, dt = 0.01, 2001 samples):

- raw solver calls on that sequence (``daqp.Model.update + solve`` with and without
  passing ``H``, ``quadprog.solve_qp``, and the gi backend's ``solve_raw``);
- the framework's pieces: ``Method.build``, ``SolverBackend.solve`` (update + solve +
  independent check), ``residuals`` alone, one RK4 step, and the compiled loop's pieces
  (the kernels generated from the method's own build: ``build``, ``rk4``, and the one
  residual check every engine runs, ``ptzcbf_bench.model._kernels.passes``);
- whole closed-loop runs per backend (``run_case``), per step: the compiled loop
  (``engine="compiled"``, solver ``gi``: all K steps in one numba call; what ``auto`` runs
  here) and the generic loop (``engine="generic"``: one controller call per step, the
  reference, and the only loop a solver other than ``gi`` runs on).

``overhead = closed-loop step - raw solve`` is everything that is not the solver; the
raw solve is the fastest raw call of that solver (DAQP without the ``H`` update, as the backend calls it).
Threads are pinned to 1, gc is off while timing, warm-up runs are discarded;
medians over repetitions. Usage: ``python benchmarks/perf_single.py [--reps 5] [--no-cvxpy]
[--solvers daqp,quadprog,osqp]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import gc
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ptzcbf_bench import registry
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.engine.simulate import rk4_step
from ptzcbf_bench.model.qp import residuals


def per_call_us(fn: Callable[[], object], n: int, reps: int, cpu: list[float] | None = None) -> float:
    """Median over reps of the wall time per call of fn(), us; the median CPU time per call is appended to cpu."""
    for _ in range(min(n, 200)):
        fn()
    best, used = [], []
    gc.disable()
    try:
        for _ in range(reps):
            t0, c0 = time.perf_counter_ns(), time.process_time_ns()
            for _ in range(n):
                fn()
            best.append((time.perf_counter_ns() - t0) / n / 1e3)
            used.append((time.process_time_ns() - c0) / n / 1e3)
    finally:
        gc.enable()
    if cpu is not None:
        cpu.append(float(np.median(used)))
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


def compiled_pieces(
    case: Any, qps: list[Any], sols: list[Any], X: np.ndarray, ts: np.ndarray, u: np.ndarray, reps: int
) -> list[tuple[str, float]]:
    """The compiled loop's pieces on the QP sequence: the kernels generated from the method's own build."""
    from ptzcbf_bench.engine.loop import loop_plan
    from ptzcbf_bench.model._kernels import passes

    sysm = case.system
    n = len(qps)
    rows: list[tuple[str, float]] = []
    gctrl = make_controller(case, "pt_zcbf", "gi")
    plan = loop_plan(gctrl, sysm, case.x0, case.dt, case.disturbance)
    assert not isinstance(plan, str), plan
    mod = plan.module
    nz, nc = qps[0].n_vars, qps[0].n_rows
    qb, Ab, bb = np.zeros((1, nz)), np.zeros((1, nc, nz)), np.zeros((1, nc))
    hg, hs = np.zeros(1), np.zeros(1)
    Xc = np.ascontiguousarray(X)
    rows.append(
        (
            "compiled build kernel",
            over_sequence_us(
                lambda i: mod.build(Xc[i : i + 1], float(ts[i]), plan.mp, plan.sp, qb, Ab, bb, hg, hs), n, reps
            ),
        )
    )
    gi = registry().solver("gi")()
    for name, be in (("daqp", registry().solver("daqp")()), ("gi", gi)):
        rows.append(
            (f"SolverBackend.solve_raw ({name})", over_sequence_us(lambda i, be=be: be.solve_raw(qps[i]), n, reps))
        )
    tol = gi.tolerance
    H = np.ascontiguousarray(qps[0].H)
    o8, aty = np.empty(8), np.empty(nz)
    args_p = [(q.q, q.A, q.b, sol.z, sol.y) for q, sol in zip(qps, sols, strict=True)]

    def check(i: int) -> object:
        q, A, b, z, y = args_p[i]
        return passes(H, q, A, b, z, y, True, tol.primal, tol.dual, tol.gap, o8, aty)

    assert all(check(i) for i in range(n)), "passes() rejects a quadprog solution residuals() accepted"
    rows.append(("compiled check (passes, buffers passed in)", over_sequence_us(check, n, reps)))
    Uc = np.ascontiguousarray(u)
    out, W6 = np.zeros((1, sysm.n)), np.empty((6, sysm.n))
    rows.append(
        (
            "compiled RK4 kernel",
            over_sequence_us(
                lambda i: mod.rk4(
                    Xc[i : i + 1], Uc[i : i + 1], case.dt, plan.sp, out, float(ts[i]), plan.pp, plan.dp, W6
                ),
                n - 1,
                reps,
            ),
        )
    )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--no-cvxpy", action="store_true")
    ap.add_argument(
        "--solvers", default="daqp,quadprog,osqp", help="backends on the generic loop (cvxpy added unless --no-cvxpy)"
    )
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
    rows += compiled_pieces(case, qps, sols, X, ts, u, args.reps)
    closed: dict[str, float] = {}
    cpus: dict[str, float] = {}
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()] + ([] if args.no_cvxpy else ["cvxpy"])
    runs = [("compiled", "gi"), ("generic", "gi")] + [("generic", name) for name in solvers]
    for engine, name in runs:
        c = make_controller(case, "pt_zcbf", name)
        reps = args.reps if name != "cvxpy" else 1
        t = run_case(case, "pt_zcbf", name, controller=c, engine=engine)
        assert t.meta["engine"].startswith(engine), t.meta["engine"]

        def one_run(c: object = c, name: str = name, engine: str = engine) -> object:
            return run_case(case, "pt_zcbf", name, controller=c, engine=engine)

        cpu: list[float] = []
        closed[f"{engine} {name}"] = per_call_us(one_run, 1, reps, cpu) / n
        cpus[f"closed-loop step, {engine} loop ({name})"] = cpu[0] / n
        rows.append((f"closed-loop step, {engine} loop ({name})", closed[f"{engine} {name}"]))
    width = max(len(r[0]) for r in rows)
    print(f"per call, microseconds (median of {args.reps} reps over {n} QPs/steps); load {os.getloadavg()[0]:.2f}")
    print(f"  {'':<{width}}  {'wall':>9}  {'CPU':>9}")
    for label, us in rows:
        cpu_us = f"{cpus[label]:9.2f}" if label in cpus else ""
        print(f"  {label:<{width}}  {us:9.2f}  {cpu_us}")
    raw = dict(rows)["raw daqp update+solve"]
    if "generic daqp" in closed:
        over = closed["generic daqp"] - raw
        print(
            f"generic loop: framework overhead per step with daqp (closed-loop step - raw solve): "
            f"{over:.2f} us = {over / raw:.2f} x the raw daqp solve (target <= 3x)"
        )
    print(
        f"compiled loop (gi): {closed['compiled gi']:.2f} us per closed-loop step = "
        f"{closed['compiled gi'] / raw:.2f} x one raw daqp solve; the generic loop with gi "
        f"{closed['generic gi'] / closed['compiled gi']:.1f} x slower"
    )
    if "generic cvxpy" in closed:
        for key in closed:
            if key != "generic cvxpy":
                print(
                    f"speed-up of the {key.replace(' ', ' loop, ')} path over the generic cvxpy path: "
                    f"{closed['generic cvxpy'] / closed[key]:.1f} x (target >= 30x)"
                )


if __name__ == "__main__":
    main()
