"""Per-step time of every built-in scenario x method on every engine, batch throughput, cold start.

One run, one printed table (issue 14's targets beside each row). Per scenario (its first case,
its own dt and horizon) and applicable method:

- ``compiled``: ``simulate`` on the compiled loop (solver ``gi``; ``engine="compiled"``), plan included;
- ``loop``: the compiled loop's own call (``run_loop``, records included, no plan);
- ``ref``: a compiled reference loop, build + exact QP (the same Goldfarb-Idnani kernel) + RK4 in
  one numba function, no check, no records (the floor);
- ``generic``: the generic loop with the same solver (``engine="generic"``: one controller call per step,
  the reference the compiled loop is compared with; a solver other than ``gi`` runs only there);
- ``plain``: a plain hand-written Python loop (``Method.build``, ``quadprog.solve_qp``, ``rk4_step``);
- ``batch``: closed-loop steps per second of the public ``run_scenario_batch`` on B members around
  the case's ``x0`` (``x0_sweep``; the whole call timed), with the engine it chose (``C``: the compiled
  loop, ``N``: the numpy batch) and the threads; where ``auto`` keeps the numpy batch (kernels within
  the tolerance only) also ``engine="compiled"``'s figure.

Then the seed sweep (``acc_seed_4_2`` ``pt_zcbf``, B members, ``v_f0 ~ U[14, 30]``, ``D0 ~ U[60, 200]``,
2,000 steps) through ``run_scenario_batch`` on 1 and 2 threads (the compiled loop's lean runs in chunks on
the batch solver's thread pool) and the numpy batch (``engine="numpy"``) beside it: wall-clock steps/s and
CPU time per step (the machine is shared: the CPU figure is the one to compare).

Then the cold start (fresh numba and kernel caches, in a subprocess): ``import ptzcbf_bench``,
the first seed ``simulate`` on the compiled loop; and cbfpy's ACC CLF-CBF loop if cbfpy imports.
Times are the best of ``--reps`` after a warm-up. Usage:
``python benchmarks/perf_all.py [--reps 3] [--batch 512] [--no-cold] [--only SCENARIO]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ptzcbf_bench import registry
from ptzcbf_bench.engine import loop_source as ls
from ptzcbf_bench.engine.batch import run_scenario_batch
from ptzcbf_bench.engine.codegen_cache import import_source
from ptzcbf_bench.engine.loop import loop_plan, run_loop
from ptzcbf_bench.engine.run import make_controller
from ptzcbf_bench.engine.simulate import EngineName, simulate
from ptzcbf_bench.model.kernels import held_input_rhs, rk4_step

REF_LOOP = '''

@njit(cache=True, nogil=True, error_model="numpy")
def ref(x0, ts, dt, mp, sp, pp, dp, Hs, Lt, opts, nc, X, U):
    """The floor: build, gi_range, hold on failure, rk4; nothing recorded but X and U."""
    K = ts.shape[0] - 1
    nz = Hs.shape[1]
    m = U.shape[1]
    wb, wk = member_buffers(nz, nc, m, X.shape[1])
    q, A, b, hg, hs, z, y, st, it, _lg, _o8, _aty, W = wb
    ws = np.zeros((1, nc), dtype=np.int8)
    X[0] = x0
    for k in range(K + 1):
        build(X[k : k + 1], ts[k], mp, sp, q, A, b, hg, hs)
        gi_range(0, 1, (Lt, Hs, q, A, b), (z, y, st, it), ws, wk, opts)
        for j in range(m):
            U[k, j] = z[0, j] if st[0] == 0 else (U[k - 1, j] if k > 0 else 0.0)
        if k < K:
            rk4(X[k : k + 1], U[k : k + 1], dt, sp, X[k + 1 : k + 2], ts[k], pp, dp, W)
    return K
'''


def best(fn: Callable[[], Any], reps: int) -> float:
    """Best wall time of ``fn()`` over ``reps`` runs after one warm-up, seconds."""
    fn()
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def plain_loop(method: Any, system: Any, x0: np.ndarray, dt: float, K: int, dist: Any) -> Callable[[], None]:
    """A hand-written Python closed loop: Method.build, quadprog (or the gi backend), rk4_step."""
    H = method.cost_matrix()
    try:
        import quadprog

        def solve(qp: Any) -> np.ndarray | None:
            on = np.isfinite(qp.b)
            try:
                return np.asarray(quadprog.solve_qp(H, -qp.q, -qp.A[on].T, -qp.b[on])[0])
            except ValueError:
                return None
    except ImportError:  # pragma: no cover - quadprog is a dependency
        solver = registry().solver("gi")()

        def solve(qp: Any) -> np.ndarray | None:
            sol = solver.solve(qp)
            return sol.z if sol.found else None

    def run() -> None:
        x, u = x0.copy(), np.zeros(system.m)
        for k in range(K + 1):
            z = solve(method.build(x, k * dt))
            if z is not None:
                u = z[: system.m]
            x = rk4_step(held_input_rhs(system, u, dist), k * dt, x, dt)

    return run


def reference(plan: Any, ctrl: Any, case: Any, ts: np.ndarray) -> Callable[[], None]:
    """The compiled reference loop over the plan's own kernels (see :data:`REF_LOOP`)."""
    from ptzcbf_bench.engine.loop import _solver_data

    head = (
        ls.PRELUDE
        + "from ptzcbf_bench.engine.loop_kernel import member_buffers\n"
        + "from ptzcbf_bench.solvers._gi_kernel import gi_range\n"
        + f"from {plan.module.__name__} import build, rk4\n"
    )
    mod = import_source(head + REF_LOOP, "ref")
    _H, Hs, Lt, opts, _P = _solver_data(ctrl)
    nc = len(ctrl.method.row_names)
    X, U = np.zeros((len(ts), case.system.n)), np.zeros((len(ts), case.system.m))
    return lambda: mod.ref(case.x0, ts, case.dt, plan.mp, plan.sp, plan.pp, plan.dp, Hs, Lt, opts, nc, X, U)


def batch_rate(
    scenario: str, method: str, X0: np.ndarray, threads: int, engine: str = "auto"
) -> tuple[float, str, Any, float]:
    """Steps/s (B x (K+1) / wall) of ``run_scenario_batch`` on ``X0``, best of 2 after a warm-up; engine, threads,
    and the steps/s that many free cores would give at the CPU time per step measured (all threads)."""
    run_scenario_batch(scenario, method, x0_sweep=X0[:2], engine=engine, threads=threads)  # compile or cache load
    best, cpu, frame = np.inf, np.inf, None
    for _ in range(2):
        t0, c0 = time.perf_counter(), time.process_time()
        frame = run_scenario_batch(scenario, method, x0_sweep=X0, engine=engine, threads=threads)
        best, cpu = min(best, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    assert frame is not None
    steps = X0.shape[0] * (int(frame.attrs["steps"]) + 1)
    nt = frame.attrs.get("threads") or 1
    eng = "C" if frame.attrs["engine"] == "compiled-loop" else "N"
    return steps / best, eng, frame.attrs.get("threads"), nt * steps / cpu


def measure(
    scenario: str, method: str, reps: int, B: int, threads: int = 2, batch_only: bool = False
) -> dict[str, Any]:
    """Per-step microseconds of each engine and the batch throughput for one pair."""
    case = registry().scenario(scenario).cases()[0]
    K = round(case.horizon / case.dt)
    ts = np.arange(K + 1) * case.dt
    ctrl = make_controller(case, method, "gi")
    plan = loop_plan(ctrl, case.system, case.x0, case.dt, case.disturbance)
    row: dict[str, Any] = {"scenario": scenario, "method": method, "K": K}
    if isinstance(plan, str):
        row["note"] = plan
        return row
    row["kernel"] = "generated" if "generated" in plan.label else "hand-written"

    def sim(engine: EngineName) -> Callable[[], None]:
        def go() -> None:
            ctrl.reset()
            simulate(
                case.system,
                ctrl,
                case.x0,
                dt=case.dt,
                horizon=case.horizon,
                disturbance=case.disturbance,
                engine=engine,
            )

        return go

    def loop() -> None:
        ctrl.reset()
        run_loop(ctrl, plan, case.system, case.x0, ts, case.dt)

    rng = np.random.default_rng(0)
    X0 = case.x0 * (1.0 + 0.02 * rng.standard_normal((B, case.system.n)))
    row["batch"], row["engine"], row["threads"], row["batch_cpu"] = batch_rate(scenario, method, X0, threads)
    if row["engine"] == "N":  # kernels within the tolerance: what engine="compiled" gives (CPU figure)
        row["batch_c"] = batch_rate(scenario, method, X0, threads, engine="compiled")[3]
    if batch_only:
        return row
    per = 1e6 / (K + 1)
    row["compiled"] = best(sim("compiled"), reps) * per
    row["loop"] = best(loop, reps) * per
    row["ref"] = best(reference(plan, ctrl, case, ts), reps) * per
    row["generic"] = best(sim("generic"), max(1, reps - 1)) * per
    row["plain"] = best(plain_loop(ctrl.method, case.system, case.x0, case.dt, K, case.disturbance), 1) * per
    return row


def seed_sweep(B: int, threads: int) -> list[str]:
    """The seed sweep (issue 14's 3 M target): run_scenario_batch on 1 and ``threads`` threads and the numpy batch."""
    import numba

    from ptzcbf_bench.engine.batch import prepare_scenario_batch

    rng = np.random.default_rng(0)
    X0 = np.column_stack([rng.uniform(14.0, 30.0, B), np.full(B, 10.0), rng.uniform(60.0, 200.0, B)])
    setup = prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", x0_sweep=X0)
    K = round(setup.horizon / setup.dt)
    steps = B * (K + 1)

    def timed(fn: Callable[[], Any]) -> tuple[float, float, Any]:
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        return time.perf_counter() - t0, time.process_time() - c0, out

    def line(label: str, wall: float, cpu: float) -> str:
        return f"| {label} | {steps / wall / 1e6:.2f} | {cpu / steps * 1e6:.3f} | {2e-6 * steps / cpu:.2f} |"

    out = [
        f"\nseed sweep: acc_seed_4_2 pt_zcbf, B={B}, {K} steps (v_f0 ~ U[14, 30], D0 ~ U[60, 200]); "
        f"numba {numba.__version__}, load avg {os.getloadavg()[0]:.2f}",
        "| run | M steps/s (wall) | CPU us/step (all threads) | M steps/s on 2 free cores (2 / CPU per step) |",
        "|---|---|---|---|",
    ]
    setup.run(threads=threads)  # compile or cache load
    for nt in sorted({1, threads}):
        wall, cpu, res = timed(lambda nt=nt: setup.run(threads=nt))
        out.append(
            line(
                f"run_scenario_batch / simulate_batch, {res.meta['engine']}, {res.meta['threads']} thread(s)", wall, cpu
            )
        )
    warm = prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", {"horizon": 0.02}, x0_sweep=X0[:4])
    warm.run(engine="numpy", threads=threads)  # compile or cache load
    wall, cpu, res = timed(lambda: setup.run(engine="numpy", threads=threads))
    out.append(line(f"numpy batch (engine={res.meta['engine']!r}), {threads} thread(s)", wall, cpu))
    return out


COLD = """
import time
t0 = time.perf_counter()
import ptzcbf_bench
t1 = time.perf_counter()
from ptzcbf_bench.engine.run import run_case
from ptzcbf_bench import registry
case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]
tr = run_case(case, "pt_zcbf", "gi")
t2 = time.perf_counter()
tr = run_case(case, "pt_zcbf", "gi")
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, tr.meta["engine"])
"""


def cold_start() -> dict[str, float]:
    """Fresh numba and kernel caches in a subprocess: import, first simulate, second simulate (s)."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=f"{tmp}/numba", PTZCBF_BENCH_KERNEL_DIR=f"{tmp}/kernels")
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", COLD], env=env, capture_output=True, text=True, check=True)
        wall = time.perf_counter() - t0
        imp, first, second, *_ = out.stdout.split()
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import ptzcbf_bench"], check=True)
        warm_import = time.perf_counter() - t0
    return {"import": float(imp), "first": float(first), "second": float(second), "wall": wall, "proc": warm_import}


CBFPY = """
import time
import jax
import jax.numpy as jnp
from jax import lax
from cbfpy.cbfs.clf_cbf import CLFCBF
from cbfpy.config.clf_cbf_config import CLFCBFConfig

M, G, C = 1650.0, 9.81, (0.1, 5.0, 0.25)  # acc_ames's m, g, f0, f1, f2


class Acc(CLFCBFConfig):  # the classic ACC CLF-CBF: state (v_f, v_l, D), input the wheel force
    def __init__(self):
        super().__init__(n=3, m=1, u_min=-0.3 * M * G, u_max=0.3 * M * G, relax_qp=False)

    def f(self, z):
        drag = C[0] + C[1] * z[0] + C[2] * z[0] ** 2
        return jnp.array([-drag / M, 0.0, z[1] - z[0]])

    def g(self, z):
        return jnp.array([[1.0 / M], [0.0], [0.0]])

    def h_1(self, z):
        return jnp.array([z[2] - 1.8 * z[0] - 0.5 * (z[1] - z[0]) ** 2 / (0.3 * G)])

    def V_1(self, z, z_des):
        return jnp.array([(z[0] - 24.0) ** 2])

    def H(self, z):
        return jnp.eye(1) * (2.0 / M**2)

    def F(self, z):
        return jnp.array([-2.0 * (C[0] + C[1] * z[0] + C[2] * z[0] ** 2) / M**2])


cfg = Acc()
ctrl = CLFCBF.from_config(cfg)
dt, K = 0.02, 1000
z_des = jnp.zeros(3)


def rhs(z, u):
    return cfg.f(z) + cfg.g(z) @ u


def step(z, _):
    u = ctrl.controller(z, z_des)
    k1 = rhs(z, u)
    k2 = rhs(z + 0.5 * dt * k1, u)
    k3 = rhs(z + 0.5 * dt * k2, u)
    k4 = rhs(z + dt * k3, u)
    return z + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4), u


run = jax.jit(lambda z0: lax.scan(step, z0, None, length=K))
z0 = jnp.array([20.0, 13.89, 100.0])
run(z0)[0].block_until_ready()
best = 1e9
for _ in range(REPS):
    t0 = time.perf_counter()
    run(z0)[0].block_until_ready()
    best = min(best, time.perf_counter() - t0)
print(best / (K + 1) * 1e6)
"""
"""cbfpy's ACC CLF-CBF loop (its solver, qpax), RK4 with the input held, all in one ``lax.scan``."""


def cbfpy_row(reps: int, ours: float | None) -> str:
    """cbfpy's ACC CLF-CBF loop in a subprocess (float64, single-threaded XLA), if cbfpy imports."""
    try:
        import cbfpy  # noqa: F401
    except ImportError as exc:
        return f"cbfpy: not installed ({exc}); pip install cbfpy==0.1.0 to compare"
    env = dict(os.environ, JAX_ENABLE_X64="1", XLA_FLAGS="--xla_cpu_multi_thread_eigen=false")
    code = CBFPY.replace("REPS", str(max(1, reps)))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        return f"cbfpy: the loop failed ({out.stderr.strip().splitlines()[-1:]})"
    us = float(out.stdout.split()[-1])
    vs = (
        f"; acc_ames clf_cbf on the compiled loop {ours:.2f} us/step: {us / ours:.1f}x faster (target >= 2x)"
        if ours
        else ""
    )
    return f"cbfpy 0.1.0 (JAX lax.scan, qpax, RK4, dt 0.02): {us:.2f} us/step{vs}"


def fmt(row: dict[str, Any]) -> str:
    if "note" in row:
        return f"| {row['scenario']} | {row['method']} | - | {row['note'][:70]} |"
    bt = f"{row['batch'] / 1e6:.2f} / {row['batch_cpu'] / 1e6:.2f} ({row['engine']}, {row['threads']} thr)"
    if "batch_c" in row:
        bt += f"; compiled {row['batch_c'] / 1e6:.2f}"
    bok = "ok" if max(row["batch"], row["batch_cpu"], row.get("batch_c", 0.0)) >= 1e6 else "MISS"
    if "compiled" not in row:  # --batch-only
        return f"| {row['scenario']} | {row['method']} | {row['kernel']} |" + " - |" * 8 + f" {bt} | - | {bok} |"
    c, r, py, pl = row["compiled"], row["ref"], row["generic"], row["plain"]
    ok = "ok" if c <= 5.0 and pl / c >= 10.0 else "MISS"
    return (
        f"| {row['scenario']} | {row['method']} | {row['kernel']} | {c:.2f} | {row['loop']:.2f} | {r:.2f} | "
        f"{c / r:.1f} | {py:.1f} | {pl:.1f} | {pl / c:.0f}x | {bt} | {ok} | {bok} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--no-cold", action="store_true")
    ap.add_argument("--only", default="")
    ap.add_argument("--threads", type=int, default=2, help="batch threads (default 2)")
    ap.add_argument("--batch-only", action="store_true", help="only the batch columns and the seed sweep")
    ap.add_argument("--sweep", type=int, default=2000, help="members of the seed sweep (0: skip it)")
    args = ap.parse_args()
    reg = registry()
    rows = []
    for sc in reg.names("scenarios"):
        if args.only and sc != args.only:
            continue
        case = reg.scenario(sc).cases()[0]
        for name in reg.names("methods"):
            if reg.method(name).not_applicable(case.system, case.spec) is None:
                rows.append(measure(sc, name, args.reps, args.batch, args.threads, args.batch_only))
                print(fmt(rows[-1]), file=sys.stderr, flush=True)
    head = (
        "| scenario | method | kernel | compiled us/step | loop us/step | ref us/step | compiled/ref | generic us/step"
    )
    print(head + " | plain us/step | plain/compiled | batch M steps/s | <=5 us and >=10x | batch >= 1 M |")
    print("|" + "---|" * 13)
    for row in rows:
        print(fmt(row))
    print("\ntargets: seed ACC compiled <= 3x ref (~1 us); every pair <= 5 us/step and >= 10x plain;")
    print("batch >= 3 M steps/s (seed sweep), >= 1 M (every scenario); first simulate on a cold cache <= 8 s")
    print(
        f"(batch M steps/s: wall / at the CPU time per step on the threads' free cores; B={args.batch} members; "
        f"C = compiled loop, N = numpy batch; load avg {os.getloadavg()[0]:.2f}: the machine is shared)"
    )
    if args.sweep:
        for line in seed_sweep(args.sweep, args.threads):
            print(line, flush=True)
    if not args.no_cold:
        cs = cold_start()
        print(
            f"\ncold start (fresh numba + kernel caches): import ptzcbf_bench {cs['import']:.2f} s, "
            f"first seed simulate {cs['first']:.2f} s, second {cs['second'] * 1e3:.0f} ms; "
            f"whole process {cs['wall']:.2f} s; "
            f"`python -c 'import ptzcbf_bench'` (warm) {cs['proc']:.2f} s"
        )
    ours = next((r.get("compiled") for r in rows if (r["scenario"], r["method"]) == ("acc_ames", "clf_cbf")), None)
    if ours is not None:  # --batch-only measures no single-trajectory rows to compare with cbfpy
        print(cbfpy_row(args.reps, ours))


if __name__ == "__main__":
    main()
