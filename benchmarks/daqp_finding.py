"""The daqp finding of issue 27: ``primal_infeasible`` on a QP that Lemma 3 certifies feasible (acc_seed_4_3).

``qp_feasible`` with ``--solver daqp`` on ``pt_zcbf`` x ``acc_seed_4_3`` (``ci`` profile) reports a
solver failure at ``x = (v_f, v_l, D) = (4.999973129497009, 0, 9.100014764012633)``, ``t = 0``,
``C_delta = 0`` (``h_s = -6.37e-5``, just inside S_s). This script rebuilds that QP from the
scenario, saves it as a one-QP replay file (:mod:`ptzcbf_bench.bench.replay`,
``benchmarks/data/daqp_false_infeasible.npz``; replay it with ``ptzcbf-bench bench --replay``), and
prints what decides who is wrong:

- the Lemma 3 certificate and quadprog's optimum checked row by row in exact rational arithmetic
  (:class:`fractions.Fraction` of the stored doubles): the QP is feasible;
- every installed backend's answer on it;
- daqp's LDL' pivot of the ``safety`` row after ``input_lower`` (DAQP factors the working set's
  rows of ``M = A R^-1``, ``H = R'R``) against its ``sing_tol``, and daqp's answer with
  ``sing_tol`` lowered, with the ``delta2`` column scaled, and with each of its other tolerances
  changed one at a time.

Usage: ``python benchmarks/daqp_finding.py [--write]`` (``--write`` rewrites the replay file).
"""

from __future__ import annotations

import argparse
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.bench.replay import ReplaySet, load_replay, package_versions, save_replay
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.registry import registry

FILE = Path(__file__).resolve().parent / "data" / "daqp_false_infeasible.npz"
SCENARIO, METHOD = "acc_seed_4_3", "pt_zcbf"
STATE = (4.999973129497009, 0.0, 9.100014764012633)
TIME, PARAMS = 0.0, {"C_delta": 0.0}


def rebuild() -> QP:
    """The QP at :data:`STATE`, :data:`TIME` built by ``pt_zcbf`` on the scenario (as ``qp_feasible`` built it)."""
    from ptzcbf_bench.verify.context import CheckContext

    ctx = CheckContext(METHOD, SCENARIO, solver="daqp", settings="ci")
    return ctx.method(PARAMS).build(np.array(STATE), TIME)


def replay_set(qp: QP) -> ReplaySet:
    """The one-QP replay set, with its provenance."""
    name = f"{SCENARIO}/C_delta=0/daqp/qp_feasible_ci"
    prov = pd.DataFrame(
        [
            {
                "name": name,
                "scenario": SCENARIO,
                "case": "C_delta=0",
                "params": '{"C_delta": 0.0}',
                "method": METHOD,
                "method_params": "{}",
                "solver": "daqp",
                "solver_profile": "default",
                "solver_version": package_versions(["daqp"])["daqp"],
                "step": -1,
                "t": TIME,
                "h_g": float("nan"),
                "h_s": -6.366832807458422e-05,
                "driver_status": "primal_infeasible",
            }
        ]
    )
    meta = {
        "what": "qp_feasible counterexample (solver failure: daqp), issue 27",
        "state": list(STATE),
        "command": "python benchmarks/daqp_finding.py --write",
        "versions": package_versions(),
    }
    return ReplaySet([qp], [name], prov, meta)


def exact_violation(qp: QP, z: np.ndarray) -> dict[str, float]:
    """``A_i z - b_i`` per active row, computed exactly (rationals of the stored doubles), then rounded."""
    out = {}
    for i in np.flatnonzero(np.isfinite(qp.b)):
        lhs = sum((Fraction(float(a)) * Fraction(float(v)) for a, v in zip(qp.A[i], z)), Fraction(0))
        out[qp.row_names[i]] = float(lhs - Fraction(float(qp.b[i])))
    return out


def daqp_solve(qp: QP, settings: dict[str, Any] | None = None, scale: np.ndarray | None = None) -> tuple[int, Any]:
    """daqp's exit flag and ``z`` (in the QP's own variables) with optional settings and column scaling."""
    import daqp

    S = np.diag(np.ones(qp.n_vars) if scale is None else scale)
    model = daqp.Model()
    if settings:
        model.settings = {**model.settings, **settings}
    n = qp.n_rows
    model.setup(S @ qp.H @ S, S @ qp.q, qp.A @ S, np.minimum(qp.b, 1e30), np.full(n, -1e30), np.zeros(n, np.int32))
    z, _f, flag, _info = model.solve()
    return int(flag), np.diag(S) * np.asarray(z)


def report(qp: QP) -> dict[str, Any]:
    """Print and return the figures of the finding."""
    from ptzcbf_bench.properties.qp_feasible import certificate
    from ptzcbf_bench.verify.context import CheckContext

    m = CheckContext(METHOD, SCENARIO, solver="daqp", settings="ci").method(PARAMS)
    cert = certificate(m, qp)
    print(f"QP: {qp}\nH diag {np.diag(qp.H)}\nA\n{qp.A}\nb {qp.b}")
    print(f"certificate: {cert['status']} by {cert['by']}, z = {cert['z']}")
    print(f"  exact A z - b of the certificate: {exact_violation(qp, np.asarray(cert['z']))}")
    answers: dict[str, Any] = {}
    for name in ("daqp", "quadprog", "gi", "clarabel", "osqp", "proxsuite", "cvxpy"):
        try:
            sol = registry().get("solvers", name)().solve(qp)
        except Exception as exc:  # noqa: BLE001 - a backend not installed here: say so and go on
            print(f"  {name}: not run ({type(exc).__name__}: {exc})")
            continue
        answers[name] = sol
        print(f"  {name}: {sol.status.value} (raw {sol.raw_status!r}) z = {sol.z}")
    qz = answers["quadprog"].z
    print(f"  exact A z - b of quadprog's optimum: {exact_violation(qp, qz)}")
    i_l, i_s = qp.row_index("input_lower"), qp.row_index("safety")
    y = np.zeros(qp.n_rows)
    y[i_s], y[i_l] = 1.0, qp.A[i_s, 0]  # cancels u: A'y = (0, 0, A_safety,delta2)
    act = np.isfinite(qp.b)
    farkas = float(np.abs(qp.A[act].T @ y[act]).max()) / abs(float(qp.b[act] @ y[act]))
    print(
        f"near-Farkas y >= 0 on (input_lower, safety): A'y = {qp.A[act].T @ y[act]}, b'y = {qp.b[act] @ y[act]:.4g}: "
        f"||A'y||_inf / |b'y| = {farkas:.3g} (an exact certificate needs 0: the QP is feasible, but only "
        "through delta2's coefficient h_s = -6.4e-5)"
    )
    R = np.sqrt(np.diag(qp.H))
    ml, ms = qp.A[qp.row_index("input_lower")] / R, qp.A[qp.row_index("safety")] / R
    pivot = float(ms @ ms - (ms @ ml) ** 2 / (ml @ ml))
    import daqp

    sing_tol = float(daqp.Model().settings["sing_tol"])
    print(f"daqp LDL' pivot of 'safety' after 'input_lower': {pivot:.4g} (||m_safety||^2 = {ms @ ms:.4g})")
    print(f"  daqp's sing_tol: {sing_tol:g}: the pivot is below it, so daqp treats the two rows as dependent")
    fixes = {
        "default": daqp_solve(qp),
        "sing_tol=1e-14": daqp_solve(qp, {"sing_tol": 1e-14}),
        "delta2 column x 100": daqp_solve(qp, scale=np.array([1.0, 1.0, 100.0])),
    }
    for k, (flag, z) in fixes.items():
        print(f"  daqp {k}: exit flag {flag}, z = {z}")
    others = {  # the other settings tried: none changes the answer
        "zero_tol": 1e-16,
        "pivot_tol": 1e-12,
        "primal_tol": 1e-9,
        "dual_tol": 1e-16,
        "progress_tol": 1e-20,
        "refactor_tol": 1e-14,
        "eps_prox": 0.0,
        "presolve": 0,
    }
    tried = {k: daqp_solve(qp, {k: v})[0] for k, v in others.items()}
    print(f"  daqp exit flag with one other setting changed: {tried}")
    fixes.update({k: (flag, None) for k, flag in tried.items()})
    return {
        "certificate": cert,
        "answers": answers,
        "pivot": pivot,
        "sing_tol": sing_tol,
        "fixes": fixes,
        "farkas_ratio": farkas,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="rewrite the replay file from the scenario")
    args = ap.parse_args()
    qp = rebuild()
    if args.write:
        save_replay(replay_set(qp), FILE)
        print(f"wrote {FILE}")
    saved = load_replay(FILE)[0]
    same = all(np.array_equal(getattr(saved, k), getattr(qp, k)) for k in ("H", "q", "A", "b"))
    print(f"replay file {FILE.name}: the rebuilt QP bit for bit: {same}")
    report(saved)


if __name__ == "__main__":
    main()
