"""Falsification benchmark, ARCH-COMP style: our falsifier against PSY-TaLiRo on the same problems.

Property: forward invariance of ``pt_zcbf``, ``max_t h_s(x(t)) <= 1e-6`` m over the 20 s run;
robustness (margin) ``1e-6 - max_t h_s``, the robustness of ``G (h_s <= 1e-6)``; a sample with
robustness < 0 falsifies. Both tools get the same initial set (the scenario's declared
``initial_set``: box states and parameter ranges), the same budget of simulations and the same
simulator (the fast engine with the ``gi`` solver for single runs, the batch engine, with the
same Goldfarb-Idnani solver, for populations: both give the same trajectory).

Problems:

1. ``benchmarks/scenarios/acc_4_3_rare.toml``: Sec. 4.3 (disturbance (51), s_bar = -20),
   v_f(0) = 30 m/s, v_l(0) in [9.1, 10.9] m/s, D(0) in [140, 160] m, C_delta in [0, 40] kg/s,
   where violations are rare (the violation rate is measured here by Monte Carlo, with its
   Clopper-Pearson bound at 95 %);
2. ``acc_seed_4_2``: the seed's own Sec. 4.2 set, v_f(0) in [14, 30] m/s (v_l(0) = 10, D(0) = 150);
3. ``benchmarks/scenarios/acc_4_3_rare_4d.toml``: problem 1 in four dimensions, v_f(0) in [28, 30] m/s
   searched too. Its box has 16 vertices, more than differential evolution's default population
   in 4-D (12): our falsifier runs them first as a vertex stage, then the optimiser
   (``FalsifyResult.design``, printed); before issue 27 it silently skipped them from 4-D on,
   which is what ``vertices=False`` (Latin hypercube only) still measures.

Tools: ours (:func:`ptzcbf_bench.verify.falsify.falsify`, differential evolution, populations
through the batch engine), PSY-TaLiRo (PyPI ``psy-taliro``) with its own optimisers
``UniformRandom`` and ``DualAnnealing`` (both stop at the first cost < 0). ``--reps`` seeded
repetitions per tool (seed ``r`` for ours, ``r + 1`` for PSY-TaLiRo, which needs seeds > 0).
"Simulations to falsify" is the 1-based position of the first falsifying simulation in the
tool's evaluation order (for ours: population members in order, what a sequential run of the
same optimiser would need); a batch runs its whole population, reported as "sims run".

Usage: ``python benchmarks/falsify.py [--budget 300] [--reps 10] [--mc 30000] [--problem rare|seed|rare4d|both|all]``
(``both``: rare and seed; ``all``: the three).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import statistics
import time
from pathlib import Path
from typing import Any

from ptzcbf_bench.model.scenario import Scenario
from ptzcbf_bench.model.scenario_toml import load_scenario
from ptzcbf_bench.verify.falsify import MarginFn, batch_margin, falsify
from ptzcbf_bench.verify.montecarlo import monte_carlo

ROOT = Path(__file__).resolve().parent
PROBLEMS = {
    "rare": str(ROOT / "scenarios" / "acc_4_3_rare.toml"),
    "seed": "acc_seed_4_2",
    "rare4d": str(ROOT / "scenarios" / "acc_4_3_rare_4d.toml"),
}
METHOD = "pt_zcbf"


DESIGNS: dict[str, str] = {}
"""What each of our configurations ran (``FalsifyResult.design``), by tool name, for the printout."""


def ours(
    scenario: Scenario, margin: MarginFn, budget: int, seed: int, vertices: bool = True, tool: str = ""
) -> tuple[int | None, int]:
    """``(simulations to falsify or None, simulations run)`` of one seeded run of our falsifier."""
    res = falsify(scenario, margin, budget=budget, seed=seed, vertices=vertices)
    DESIGNS.setdefault(tool, res.design)
    return res.first_counterexample, res.simulations


def psy_taliro(scenario: Scenario, margin: MarginFn, budget: int, seed: int, optimizer: str) -> tuple[int | None, int]:
    """``(simulations to falsify or None, simulations run)`` of one seeded PSY-TaLiRo run."""
    import staliro
    from staliro.optimizers import DualAnnealing, UniformRandom

    iset = scenario.initial_set
    assert iset is not None
    names, bounds = iset.space(scenario)
    free = [i for i in range(len(names)) if bounds[i, 1] > bounds[i, 0]]
    sims = {"n": 0}

    @staliro.costfunc
    def cost(inputs: Any) -> float:
        row = bounds[:, 0].copy()
        row[free] = [inputs.static[names[i]] for i in free]
        point = iset.points(scenario, row[None, :])[0]
        if not iset.contains(scenario, [point])[0]:
            return 1e30  # outside the set: not simulated (as for ours)
        sims["n"] += 1
        return float(margin([point])[0])

    opt = UniformRandom(min_cost=0.0) if optimizer == "UniformRandom" else DualAnnealing(min_cost=0.0)
    options = staliro.TestOptions(
        runs=1,
        iterations=budget,
        seed=seed,
        static_inputs={names[i]: (float(bounds[i, 0]), float(bounds[i, 1])) for i in free},
    )
    run = staliro.staliro(cost, opt, options)[0]
    costs = [e.cost for e in run.evaluations if e.cost < 1e29]
    first = next((i + 1 for i, c in enumerate(costs) if c < 0.0), None)
    return first, sims["n"]


def _row(tool: str, results: list[tuple[int | None, int]], seconds: float, budget: int) -> dict[str, Any]:
    hits = [f for f, _ in results if f is not None]
    return {
        "tool": tool,
        "rate": f"{len(hits)}/{len(results)}",
        "mean": f"{statistics.fmean(hits):.1f}" if hits else "-",
        "median": f"{statistics.median(hits):g}" if hits else "-",
        "sims_run": sum(s for _, s in results),
        "seconds": f"{seconds:.0f}",
        "_rate": len(hits) / len(results),
        "_median": statistics.median(hits) if hits else float(budget + 1),
    }


def run_problem(key: str, budget: int, reps: int, mc: int) -> list[dict[str, Any]]:
    """Monte Carlo rate, then every tool's ``reps`` runs on one problem; prints and returns the rows."""
    scenario = load_scenario(PROBLEMS[key])
    margin = batch_margin(scenario, METHOD)
    print(f"\n## {key}: {scenario.name} ({scenario.description})")
    print(f"initial set: {scenario.initial_set}")
    if mc:
        t0 = time.perf_counter()
        res = monte_carlo(scenario, margin, mc, seed=12345)
        print(
            f"Monte Carlo: {res.violations} violations in {res.n} runs, rate {100 * res.rate:.4f}%, "
            f"Clopper-Pearson 95% upper bound {100 * res.bound:.4f}% ({time.perf_counter() - t0:.0f} s)"
        )
    rows = []
    t_v, t_l = "ours (DE, vertices first: the default)", "ours (DE, Latin hypercube only)"
    tools: list[tuple[str, Any]] = [(t_v, lambda r: ours(scenario, margin, budget, r, tool=t_v))]
    tools.append((t_l, lambda r: ours(scenario, margin, budget, r, vertices=False, tool=t_l)))
    for opt in ("UniformRandom", "DualAnnealing"):
        tools.append((f"PSY-TaLiRo {opt}", lambda r, o=opt: psy_taliro(scenario, margin, budget, r + 1, o)))
    for name, fn in tools:
        t0 = time.perf_counter()
        results = [fn(r) for r in range(reps)]
        rows.append(_row(name, results, time.perf_counter() - t0, budget))
        print(f"  {name}: simulations to falsify per rep {[f for f, _ in results]}", flush=True)
        if name in DESIGNS:
            print(f"    design: {DESIGNS[name]}")
    print("\n| tool | falsified | mean sims to falsify | median | sims run | s |\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['tool']} | {r['rate']} | {r['mean']} | {r['median']} | {r['sims_run']} | {r['seconds']} |")
    best = max(rows[2:], key=lambda r: (r["_rate"], -r["_median"]))
    ok_rate = rows[0]["_rate"] >= best["_rate"]
    ok_median = rows[0]["_median"] <= 0.5 * best["_median"]
    print(
        f"targets vs PSY-TaLiRo's best ({best['tool']}): rate {'met' if ok_rate else 'MISSED'}, "
        f"median <= half of its median {'met' if ok_median else 'MISSED'}"
        + (" (its median counts unfalsified as budget + 1)" if best["_rate"] == 0 else "")
    )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=300, help="simulations per run (300)")
    ap.add_argument("--reps", type=int, default=10, help="seeded repetitions per tool (10)")
    ap.add_argument("--mc", type=int, default=30000, help="Monte Carlo runs for the violation rate (0: skip)")
    ap.add_argument("--problem", choices=("rare", "seed", "rare4d", "both", "all"), default="both")
    args = ap.parse_args()
    keys = {"both": ["rare", "seed"], "all": ["rare", "seed", "rare4d"]}.get(args.problem, [args.problem])
    for key in keys:
        run_problem(key, args.budget, args.reps, args.mc if key != "seed" else min(args.mc, 200))


if __name__ == "__main__":
    main()
