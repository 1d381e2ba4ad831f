"""Compare the barrier-QP methods on the same scenarios: a table and side-by-side figures.

For every scenario and method (one closed loop per case, the scenario's own parameters,
``quadprog``), printed as one Markdown table:

- ``converged``: cases whose goal function reached ``h_g <= eps`` (ACC: ``|v - v_d| < 0.1`` m/s);
  ``t_conv`` the latest such first-entry time over those cases (s);
- for the Fig. 1 task, ``converged`` counts goal discs entered by their deadlines;
- ``max h_s`` over all cases and steps (``> 0``: the safe set was left);
- ``u range``: smallest and largest input (first input; all inputs via ``input use`` = max
  ``(A_u u)_i / b_i``, 1 = on a bound);
- ``fail``: steps whose QP was not solved (``status != optimal``, then the input was held);
- ``fxt``: the fixed-time method's latest settling time against its bound ``T_bar(0)``.

Figures (PNG) go to ``OUT/<scenario>.png``: one column per method.

Usage::

    python benchmarks/compare_methods.py [OUT] [--solver quadprog] [--quick]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ptzcbf_bench import InvalidArgument, registry
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.methods.segmented import SegmentedSpec, segment_report
from ptzcbf_bench.scenarios.fig1 import GOALS, OBSTACLES

METHODS = ("pt_zcbf", "clf_cbf", "ft_cbf", "fxt_clf_cbf", "ecbf")
SCENARIOS: tuple[tuple[str, dict[str, Any], str], ...] = (
    ("acc_seed_4_2", {}, "v_f"),
    ("acc_ames", {}, "v"),
    ("fig1_single_integrator", {}, ""),
    ("fig1_unicycle", {}, ""),
    ("double_integrator_obstacle", {}, "px"),
    ("pendulum_angle_limit", {}, "theta"),
    ("pendulum_angle_limit", {"stopping_decel": None}, "theta"),
)
EPS = 0.01


def run_all(name: str, over: dict[str, Any], solver: str, quick: bool) -> dict[str, Any]:
    sc = registry().scenario(name)
    cases = sc.cases(over)
    if quick:
        cases = cases[:: max(1, len(cases) // 3)]
    out: dict[str, Any] = {}
    segmented = isinstance(cases[0].spec, SegmentedSpec)
    for meth in METHODS:
        runs = []
        try:
            for case in cases:
                if segmented:
                    ctrl = make_controller(case, "segmented", solver, method_params={"base": meth})
                else:
                    ctrl = make_controller(case, meth, solver)
                runs.append((case, ctrl, run_case(case, ctrl.method.name, solver, controller=ctrl)))
        except InvalidArgument as exc:
            out[meth] = {"refused": exc.reason}
            continue
        out[meth] = {"runs": runs}
    return out


def summarize(name: str, meth: str, res: dict[str, Any]) -> dict[str, Any]:
    if "refused" in res:
        reason = res["refused"]
        short = "relative degree" if "relative-degree" in reason else reason[:40]
        return {"scenario": name, "method": meth, "refused": short}
    runs = res["runs"]
    row: dict[str, Any] = {"scenario": name, "method": meth, "cases": len(runs)}
    t_conv, n_conv, n_goals, max_hs, u_lo, u_hi, use, fails, settle = [], 0, 0, -np.inf, np.inf, -np.inf, 0.0, 0, []
    for case, ctrl, tr in runs:
        rec = tr.records
        max_hs = max(max_hs, float(np.max(rec["h_s"])))
        u_lo, u_hi = min(u_lo, float(tr.u[:, 0].min())), max(u_hi, float(tr.u[:, 0].max()))
        A, b = case.spec.inputs.A_u, case.spec.inputs.b_u
        use = max(use, float(np.max((tr.u @ A.T) / np.abs(b))))
        fails += int(np.sum(rec["status"] != "optimal"))
        if isinstance(case.spec, SegmentedSpec):
            rep = segment_report(tr.t, tr.x, case.spec)
            n_goals += len(rep)
            n_conv += sum(r["met"] for r in rep)
            t_conv += [r["entry_time_s"] - r["deadline_s"] for r in rep if r["met"]]
        else:
            n_goals += 1
            hit = np.flatnonzero(rec["h_g"] <= EPS)
            if hit.size:
                n_conv += 1
                t_conv.append(float(tr.t[hit[0]]))
                if meth == "fxt_clf_cbf":
                    d1 = float(np.max(rec["delta1"][: hit[0] + 1]))
                    settle.append((float(tr.t[hit[0]]), ctrl.method.settling_bound(), ctrl.method.settling_bound(d1)))
    row.update(
        converged=f"{n_conv}/{n_goals}",
        t_conv=(max(t_conv) if t_conv else float("nan")),
        max_h_s=max_hs,
        u_min=u_lo,
        u_max=u_hi,
        input_use=use,
        fail=fails,
    )
    if settle:
        worst = max(settle)
        row["fxt"] = f"{worst[0]:.2f} <= T_bar(0)={worst[1]:.2f} (T_bar(max delta1)={worst[2]:.3g})"
    return row


def figure(name: str, label: str, results: dict[str, Any], column: str, out: Path) -> Path:
    meths = [m for m in METHODS if "runs" in results[m]]
    seg = bool(meths) and isinstance(results[meths[0]]["runs"][0][0].spec, SegmentedSpec)
    nrow = 1 if seg else 3
    fig, axes = plt.subplots(nrow, len(meths), figsize=(3.6 * len(meths), 2.6 * nrow + 0.6), squeeze=False)
    for j, meth in enumerate(meths):
        runs = results[meth]["runs"]
        colors = plt.cm.viridis(np.linspace(0, 1, max(len(runs), 2)))
        if seg:
            ax = axes[0, j]
            for cx, cy, r in GOALS:
                ax.add_patch(plt.Circle((cx, cy), r, fill=False, color="tab:green"))
            for ox, oy, r in OBSTACLES:
                ax.add_patch(plt.Circle((ox, oy), r, color="0.6"))
            for _, _, tr in runs:
                ax.plot(tr.x[:, 0], tr.x[:, 1], color="tab:blue")
            ax.set_aspect("equal")
            ax.set_title(meth)
            continue
        for (_, _, tr), col in zip(runs, colors[: len(runs)], strict=True):
            axes[0, j].plot(tr.t, tr.state(column), color=col, lw=0.8)
            axes[1, j].plot(tr.t, tr.records["h_s"], color=col, lw=0.8)
            axes[2, j].plot(tr.t, tr.u[:, 0], color=col, lw=0.8)
        axes[0, j].set_title(meth)
        axes[1, j].axhline(0.0, color="k", ls="--", lw=0.7)
        axes[2, j].set_xlabel("t (s)")
        if j == 0:
            axes[0, j].set_ylabel(column)
            axes[1, j].set_ylabel("h_s")
            axes[2, j].set_ylabel(runs[0][2].input_names[0])
    fig.suptitle(f"{label}: methods side by side")
    fig.tight_layout()
    path = out / f"{label}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", nargs="?", default="out/compare", help="folder for the PNG figures")
    ap.add_argument("--solver", default="quadprog")
    ap.add_argument("--quick", action="store_true", help="a third of each sweep (smoke test)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    started = time.perf_counter()
    for name, over, column in SCENARIOS:
        label = name + ("_rd2" if over.get("stopping_decel", 0) is None else "")
        results = run_all(name, over, args.solver, args.quick)
        rows += [{**summarize(name, m, results[m]), "scenario": label} for m in METHODS]
        print(f"wrote {figure(name, label, results, column, out)}", flush=True)
    cols = ["scenario", "method", "converged", "t_conv", "max_h_s", "u_min", "u_max", "input_use", "fail", "fxt"]
    print()
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        if "refused" in r:
            print(f"| {r['scenario']} | {r['method']} | refused: {r['refused']} |" + " |" * (len(cols) - 3))
            continue
        print("| " + " | ".join(fmt(r.get(c, "")) for c in cols) + " |")
    print(f"\n({time.perf_counter() - started:.1f} s; t_conv: latest first entry, s; Fig. 1: entry minus deadline, s)")


if __name__ == "__main__":
    main()
