"""DAQP through its C functions (``ptzcbf_bench/solvers/_daqp_c.py``): what a step costs, in one run.

Rows (acc_seed_4_2, v_f0 = 30, pt_zcbf, 2,001 steps; best of ``--reps`` runs, us per call/step):

- the raw solver calls on one QP of that run: ``daqp.Model.update(f, A, bupper) + solve()``
  (the Cython wrapper) against ``RawDAQP.update + solve`` (the same C calls from numba);
- the closed-loop step on the fast engine (Python drives each step) with ``daqp.Model``
  (``use_c_api=False``) and with the C path, and on the compiled loop (DAQP inside the numba
  loop), with ``gi`` on the compiled loop for reference; every run's trajectory is checked equal
  bit for bit to the ``daqp.Model`` one.

Usage: ``python benchmarks/perf_daqp.py [--reps 5]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def raw_calls(reps: int) -> tuple[float, float]:
    """us per ``update + solve``: ``daqp.Model`` and the C path, on the seed's first QP."""
    import daqp

    from ptzcbf_bench import registry
    from ptzcbf_bench.engine.run import make_controller
    from ptzcbf_bench.solvers import _daqp_c as c

    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]
    qp = make_controller(case, "pt_zcbf", "daqp").method.build(case.x0, 0.0)
    b = np.minimum(qp.b, c.DAQP_INF)
    model = daqp.Model()
    model.setup(qp.H.copy(), qp.q.copy(), qp.A.copy(), b, np.full(b.size, -c.DAQP_INF), np.zeros(b.size, np.int32))
    raw = c.RawDAQP(qp.n_vars, qp.n_rows)
    raw.H[:], raw.f[:], raw.A[:], raw.bupper[:] = qp.H, qp.q, qp.A, b
    raw.setup()
    n = 20000
    best_m = best_r = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(n):
            model.update(f=qp.q, A=qp.A, bupper=b)
            model.solve()
        best_m = min(best_m, (time.perf_counter() - t0) / n)
        t0 = time.perf_counter()
        for _ in range(n):
            raw.f[:], raw.A[:], raw.bupper[:] = qp.q, qp.A, b
            raw.update(c.UPDATE_M | c.UPDATE_V | c.UPDATE_D)
            raw.solve()
        best_r = min(best_r, (time.perf_counter() - t0) / n)
    return best_m * 1e6, best_r * 1e6


def loop_steps(reps: int) -> dict[str, tuple[float, str]]:
    """us per closed-loop step (``run_case`` wall / samples) of each engine and path."""
    from ptzcbf_bench import registry
    from ptzcbf_bench.engine.run import make_controller, run_case

    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]
    rows = {
        "fast engine, daqp.Model": ("daqp", "fast", False),
        "fast engine, DAQP C path": ("daqp", "fast", True),
        "compiled loop, DAQP C path": ("daqp", "auto", True),
        "compiled loop, gi kernel": ("gi", "auto", True),
    }
    out: dict[str, tuple[float, str]] = {}
    ref = None
    for label, (solver, engine, c_api) in rows.items():
        best = np.inf
        for _ in range(reps):
            ctrl = make_controller(case, "pt_zcbf", solver)
            if solver == "daqp":
                ctrl.solver.use_c_api = c_api  # type: ignore[attr-defined]
            t0 = time.perf_counter()
            tr = run_case(case, "pt_zcbf", solver, controller=ctrl, engine=engine)  # type: ignore[arg-type]
            best = min(best, (time.perf_counter() - t0) / tr.t.size)
        if solver == "daqp":
            ref = tr.x if ref is None else ref
            same = "equal to daqp.Model bit for bit" if np.array_equal(ref, tr.x) else "DIFFERS from daqp.Model"
        else:
            same = "(another solver)"
        out[label] = (best * 1e6, same)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    m, r = raw_calls(args.reps)
    print(f"raw update + solve: daqp.Model {m:.2f} us, C path from Python {r:.2f} us ({m / r:.2f}x)")
    steps = loop_steps(args.reps)
    base = steps["fast engine, daqp.Model"][0]
    for label, (us, same) in steps.items():
        print(f"  {label:28s} {us:7.2f} us/step  {base / us:6.2f}x  {same}")


if __name__ == "__main__":
    main()
