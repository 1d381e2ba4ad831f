"""ptzcbf-bench against qpbenchmark on the same problem set and settings.

Runs qpbenchmark (its own ``run`` on its own TestSet: the exported module of a set written by
``ptzcbf-bench bench export``, or a TestSet over a folder of ``qpsolvers.Problem`` files such as
mpc_qpbenchmark's ``data/``), then ptzcbf-bench on the same problems with the same settings
profiles (``run_replay_profiles``), and prints per settings and solver:

- both tools' success rate and correct-status rate in qpbenchmark's definitions (found by the
  solver and primal/dual residual and duality gap below the profile's tolerance), qpbenchmark's
  numbers computed by qpbenchmark itself (``Results.build_success_rate_df`` ...);
- both tools' shifted-geometric-mean runtime ratio (shift 10 s, over the best solver of the
  same tool and settings) and median runtimes;
- ptzcbf-bench's own success rate (its scaled check and the error to the exact reference);
- where the success rates differ by more than 2 percentage points: the problems whose verdicts
  differ, why (the status or the residual that decided), and what differs in the solver call.

Then the ranking of the exact solvers (quadprog, daqp) by runtime in each tool.

Usage::

    python benchmarks/vs_qpbenchmark.py [SET] [--solvers osqp,clarabel,proxsuite,quadprog,daqp]
        [--settings default,high_accuracy,mid_accuracy,low_accuracy] [--tiers cold,qpsolvers,native]
        [--repeat 3] [--limit N] [--out results/vs_qpbenchmark]

SET defaults to ``benchmarks/data/mpc_qpbenchmark_dense``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pandas as pd

from ptzcbf_bench.bench.aggregate import summarize, summarize_qpbenchmark
from ptzcbf_bench.bench.configs import QPSOLVERS_NAMES
from ptzcbf_bench.bench.formats import load_qp_set, natural_key
from ptzcbf_bench.bench.qpb_profiles import QPB_SHIFT, QPB_TOLERANCES
from ptzcbf_bench.bench.qpb_run import profile_configs, run_replay_profiles
from ptzcbf_bench.bench.replay import package_versions
from ptzcbf_bench.bench.runner import pinned_threads

HERE = Path(__file__).resolve().parent
DIFF_PP = 2.0

# What differs between qpbenchmark's solver call (qpsolvers.solve_problem, a new solver per
# problem) and ptzcbf-bench's native backends, by solver (read from both sources).
NATIVE_DIFFERENCES = {
    "osqp": "native: G as CSC with every entry explicit (zeros included: a fixed pattern for updates), "
    "qpsolvers: scipy CSC (zeros dropped); on ACC QPs that alone changes OSQP's iterates (measured: 28 vs 34 "
    "of the first 40 exported seed-ACC QPs solved at low_accuracy, osqp 1.1.3)",
    "clarabel": "native: CSC with explicit zeros (a denser KKT factorisation), inactive rows dropped; "
    "qpsolvers: scipy CSC without zeros",
    "proxsuite": "native: proxqp.dense.QP object, rows -1e20 <= Gx <= min(h, 1e20); qpsolvers: proxqp.dense.solve "
    "with -inf lower bounds",
    "daqp": "native: daqp.Model (setup + solve), blower -1e30; qpsolvers: daqp.solve, blower -1e30",
    "quadprog": "the same quadprog.solve_qp call on the same data",
}

TIER_NOTES = {
    "qpsolvers": "qpsolvers.solve_problem per problem, the call qpbenchmark makes",
    "cold": "a fresh native session per problem (setup + solve)",
    "native": "one persistent native session per structure (update + solve): solver state such as OSQP's "
    "adapted rho or ProxQP's preconditioner carries over from problem to problem",
}
RUNTIME_NOTE = (
    "runtimes: qpbenchmark times one qpsolvers.solve_problem call per problem and run (CSC conversion excluded for "
    "sparse-only solvers); ptzcbf-bench times its backend's build + solve (time_us). With the shift of 10 s the "
    "shifted geometric mean of us-ms times is about their arithmetic mean, so one slow call moves a ratio, and a "
    "problem not found is charged 10 s (ratios of ~1e3-1e5 for solvers with failures); medians are printed beside."
)


# -- qpbenchmark -----------------------------------------------------------------------
def _folder_test_set(folder: Path, limit: int):
    """A qpbenchmark TestSet over the ``*.npz`` problems of ``folder``, in natural order."""
    import qpbenchmark
    from qpbenchmark import Problem

    files = sorted(folder.glob("*.npz"), key=lambda p: natural_key(p.stem))
    files = files[:limit] if limit else files

    class FolderTestSet(qpbenchmark.TestSet):
        description = f"problems of {folder}"
        title = folder.name
        sparse_only = False

        def __iter__(self):
            for f in files:
                yield Problem.load(str(f))

    return FolderTestSet()


def qpbenchmark_test_set(path: Path, limit: int):
    """The exported TestSet module of ``path`` (``<name>.py``, qpbenchmark's loader), else a folder TestSet."""
    from qpbenchmark.benchmark import load_test_set

    modules = sorted(p for p in path.glob("*.py")) if path.is_dir() else []
    if modules and not limit:
        return load_test_set(str(modules[0])), f"{modules[0].name} (qpbenchmark.benchmark.load_test_set)"
    data = path / "data" if (path / "data").is_dir() and not any(path.glob("*.npz")) else path
    return _folder_test_set(data, limit), f"TestSet over {data} (first {limit or 'all'})"


def run_qpbenchmark(path: Path, solvers: list[str], settings: list[str], limit: int, out: Path, repeat: int):
    """qpbenchmark's results (``Results.df``), its tables, the test set's description and the run time."""
    import qpbenchmark

    test_set, how = qpbenchmark_test_set(path, limit)
    names = [QPSOLVERS_NAMES[s] for s in solvers]
    missing = sorted(set(names) - set(test_set.solvers))
    if missing:
        sys.exit(f"qpbenchmark cannot run {missing} here (its solvers: {sorted(test_set.solvers)})")
    test_set.solvers = set(names)
    frames = []
    t0 = time.perf_counter()
    for rep in range(repeat):
        csv = out / f"qpbenchmark_results_{rep}.csv"
        csv.unlink(missing_ok=True)
        results = qpbenchmark.Results(str(csv), test_set)
        for s in settings:
            qpbenchmark.run(test_set, results, only_settings=s, verbose=False)
        frames.append(results.df.set_index(["problem", "solver", "settings"]).sort_index())
    elapsed = time.perf_counter() - t0
    first = frames[0].copy()
    first["runtime"] = pd.concat([f["runtime"] for f in frames], axis=1).median(axis=1)  # median over runs
    results.df = first.reset_index()
    tol = {s: QPB_TOLERANCES[s] for s in settings}
    limits = [{s: getattr(t, k) for s, t in tol.items()} for k in ("primal", "dual", "gap")]
    tables = {
        "success": results.build_success_rate_df(*limits),
        "correct": results.build_correct_rate_df(*limits),
        "runtime": results.build_shgeom_df("runtime", QPB_SHIFT, {s: t.runtime for s, t in tol.items()}),
    }
    return results.df, tables, how, elapsed


# -- ptzcbf-bench ------------------------------------------------------------------------
def run_ptzcbf(path: Path, solvers: list[str], settings: list[str], tiers: list[str], limit: int, repeat: int):
    rs = load_qp_set(path, "SET")
    stems = list(rs.meta.get("problem_files") or rs.names)  # qpbenchmark names problems by file stem
    if limit:
        rs = rs.select(range(min(limit, len(rs))))
    configs = profile_configs(solvers, settings, tiers, warm_starts="off")
    t0 = time.perf_counter()
    with pinned_threads(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_replay_profiles(rs, configs, repeat=repeat, warmup=min(5, len(rs)))
    res.solves["name"] = [stems[i] for i in res.solves["qp"]]
    return res, summarize_qpbenchmark(res.solves), summarize(res.solves), time.perf_counter() - t0


# -- comparison ----------------------------------------------------------------------------
def _valid(df: pd.DataFrame, settings_col: str, found: pd.Series, r: tuple[str, str, str]) -> pd.Series:
    tol = df[settings_col].map(lambda s: QPB_TOLERANCES[s])
    ok = found.copy()
    for col, key in zip(r, ("primal", "dual", "gap")):
        ok &= df[col].astype(float) < tol.map(lambda t, k=key: getattr(t, k))
    return ok


def per_problem(qpb: pd.DataFrame, solves: pd.DataFrame, tier: str) -> pd.DataFrame:
    """One row per (problem, solver, settings): both tools' found, residuals and verdict."""
    a = qpb.rename(columns={"problem": "name"}).copy()
    a["solver"] = a["solver"].map({v: k for k, v in QPSOLVERS_NAMES.items()})
    a["valid"] = _valid(a, "settings", a["found"].astype(bool), ("primal_residual", "dual_residual", "duality_gap"))
    b = solves[(solves["tier"] == tier) & (solves["rep"] == 0)].copy()
    b["found"] = b["claimed"] == "optimal"
    b["valid"] = _valid(b, "settings", b["found"], ("r_p", "r_d", "r_g"))
    b = b[["name", "solver", "settings", "found", "valid", "raw_status", "r_p", "r_d", "r_g", "time_us"]]
    return a.merge(b, on=["name", "solver", "settings"], suffixes=("_qpb", "_ptz"))


def _reason(row: pd.Series) -> tuple[str, str]:
    """Why the two verdicts on one problem differ: ``(reason, the residuals that show it)``."""
    tol = QPB_TOLERANCES[row["settings"]]
    for side, key, res in (
        ("qpbenchmark", "qpb", (row["primal_residual"], row["dual_residual"], row["duality_gap"])),
        ("ptzcbf-bench", "ptz", (row["r_p"], row["r_d"], row["r_g"])),
    ):
        if row[f"valid_{key}"]:
            continue
        if not row[f"found_{key}"]:
            extra = f" ({row['raw_status']})" if key == "ptz" else ""
            return f"{side}: the solver reported no solution{extra}", ""
        names = [n for n, v, t in zip(("primal", "dual", "gap"), res, (tol.primal, tol.dual, tol.gap)) if not v < t]
        values = ", ".join(f"{n} {v:.2g}" for n, v in zip(("primal", "dual", "gap"), res))
        return f"{side}: found, but {'/'.join(names)} >= {tol.primal:g}", values
    return "?", ""


def explain(rows: pd.DataFrame, solver: str, tier: str) -> list[str]:
    """Lines explaining a difference of success rates: problems, reasons, the call difference."""
    diff = rows[rows["valid_qpb"] != rows["valid_ptz"]]
    reasons = pd.DataFrame([_reason(r) for _, r in diff.iterrows()], columns=["why", "values"], index=diff.index)
    lines = []
    for why, g in reasons.groupby("why"):
        names = ", ".join(diff.loc[g.index, "name"].astype(str).head(2)) + (" ..." if len(g) > 2 else "")
        example = f"; e.g. {g['values'].iloc[0]}" if g["values"].iloc[0] else ""
        lines.append(f"    {len(g)} problem(s): {why} [{names}]{example}")
    if tier != "qpsolvers":
        lines.append(f"    solver call: {NATIVE_DIFFERENCES.get(solver, 'see the backend')}")
    lines.append(f"    tier: {TIER_NOTES.get(tier, tier)}")
    return lines


def _pct(v: float) -> str:
    return "-" if v != v else f"{100 * v:5.1f}"


def compare(qpb_df: pd.DataFrame, tables: dict, qsum: pd.DataFrame, own: pd.DataFrame, solves, tier: str) -> list:
    """Print the per-solver comparison for one ptzcbf-bench tier; return the rows (for the CSV)."""
    rows_out = []
    both = per_problem(qpb_df, solves, tier)
    print(f"\n== ptzcbf-bench tier {tier} vs qpbenchmark (rates in %, ratios: sgm over the best of its tool) ==")
    head = f"{'settings':<14} {'solver':<10} {'qpb succ':>8} {'ptz succ':>8} {'diff pp':>7} {'qpb corr':>8} "
    head += f"{'ptz corr':>8} {'qpb ratio':>9} {'ptz ratio':>9} {'qpb med us':>10} {'ptz med us':>10} {'own succ':>8}"
    print(head)
    for (settings, solver), g in both.groupby(["settings", "solver"], sort=True):
        name = QPSOLVERS_NAMES[solver]
        s = qsum[(qsum["tier"] == tier) & (qsum["solver"] == solver) & (qsum["settings"] == settings)].iloc[0]
        o = own[(own["tier"] == tier) & (own["solver"] == solver) & (own["settings"] == settings)].iloc[0]
        q_succ = tables["success"].loc[name, settings] / 100
        q_corr = tables["correct"].loc[name, settings] / 100
        q_ratio = tables["runtime"].loc[name, settings]
        d = 100 * (s["success_rate"] - q_succ)
        row = {"tier": tier, "settings": settings, "solver": solver, "qpb_success": q_succ}
        row.update(
            ptz_success=s["success_rate"],
            diff_pp=d,
            qpb_correct=q_corr,
            ptz_correct=s["correct_status_rate"],
            qpb_ratio=q_ratio,
        )
        row.update(ptz_ratio=s["runtime_ratio"], qpb_median_us=1e6 * g["runtime"].median())
        row.update(ptz_median_us=g["time_us"].median(), own_success=o["success_rate"])
        rows_out.append(row)
        print(
            f"{settings:<14} {solver:<10} {_pct(q_succ):>8} {_pct(s['success_rate']):>8} {d:7.1f} {_pct(q_corr):>8} "
            f"{_pct(s['correct_status_rate']):>8} {q_ratio:9.2f} {s['runtime_ratio']:9.2f} "
            f"{row['qpb_median_us']:10.1f} {row['ptz_median_us']:10.1f} {_pct(o['success_rate']):>8}"
        )
        if abs(d) > DIFF_PP or (g["valid_qpb"] != g["valid_ptz"]).any():
            print("\n".join(explain(g, solver, tier)))
    return rows_out


def ranking(rows: list[dict], exact: tuple[str, ...] = ("quadprog", "daqp")) -> None:
    """Order of the exact solvers by runtime ratio, per tool, tier and settings."""
    df = pd.DataFrame(rows, columns=["tier", "settings", "solver", "qpb_ratio", "ptz_ratio", "ptz_median_us"])
    df = df[df["solver"].isin(exact)]
    if df["solver"].nunique() < 2:
        return
    print(f"\n== ranking of the exact solvers {list(exact)} by runtime (fastest first) ==")
    for (tier, settings), g in df.groupby(["tier", "settings"], sort=False):
        q = list(g.sort_values("qpb_ratio")["solver"])
        p = list(g.sort_values("ptz_ratio")["solver"])
        m = list(g.sort_values("ptz_median_us")["solver"])
        verdict = "agree" if q == p else "DIFFER"
        print(f"{tier:<10} {settings:<14} qpbenchmark {q}  ptzcbf-bench {p} ({verdict}; by median time {m})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("set", nargs="?", default=str(HERE / "data" / "mpc_qpbenchmark_dense"))
    ap.add_argument("--solvers", default="osqp,clarabel,proxsuite,quadprog,daqp")
    ap.add_argument("--settings", default="default,high_accuracy,mid_accuracy,low_accuracy")
    ap.add_argument("--tiers", default="cold,qpsolvers", help="ptzcbf-bench tiers to compare (cold,qpsolvers,native)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each tool; runtimes are medians over them")
    ap.add_argument("--limit", type=int, default=0, help="first N problems only")
    ap.add_argument("--out", default="results/vs_qpbenchmark")
    args = ap.parse_args()
    try:
        import qpbenchmark  # noqa: F401
    except ImportError:
        sys.exit("qpbenchmark is not installed: pip install qpbenchmark (or ptzcbf-bench's 'qpbenchmark' extra)")
    path, out = Path(args.set), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    solvers = [s for s in args.solvers.split(",") if s]
    settings = [s for s in args.settings.split(",") if s]
    tiers = [t for t in args.tiers.split(",") if t]
    qpb_df, tables, how, t_qpb = run_qpbenchmark(path, solvers, settings, args.limit, out, args.repeat)
    res, qsum, own, t_ptz = run_ptzcbf(path, solvers, settings, tiers, args.limit, args.repeat)
    v = package_versions(("qpbenchmark", "qpsolvers", "osqp", "clarabel", "proxsuite", "quadprog", "daqp", "numpy"))
    print(f"set {path}: {qpb_df['problem'].nunique()} problems; qpbenchmark ran {how} in {t_qpb:.1f} s, ")
    print(f"ptzcbf-bench in {t_ptz:.1f} s ({args.repeat} run(s) each); versions {v}")
    rows = []
    for tier in tiers:
        rows += compare(qpb_df, tables, qsum, own, res.solves, tier)
    ranking(rows)
    print(f"\n{RUNTIME_NOTE}")
    df = pd.DataFrame(rows)
    off = df[np.abs(df["diff_pp"]) > DIFF_PP]
    print(f"\nsuccess rates within {DIFF_PP:g} pp: {len(df) - len(off)}/{len(df)} (tier x settings x solver)")
    df.to_csv(out / "comparison.csv", index=False)
    qpb_df.to_csv(out / "qpbenchmark_results.csv", index=False)
    res.solves.to_parquet(out / "ptzcbf_solves.parquet")
    qsum.to_csv(out / "ptzcbf_qpbenchmark.csv", index=False)
    print(f"wrote {out}/comparison.csv, qpbenchmark_results.csv, ptzcbf_solves.parquet, ptzcbf_qpbenchmark.csv")


if __name__ == "__main__":
    main()
