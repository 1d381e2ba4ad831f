"""qpbenchmark's formats and metrics: reading without unpickling, rows, export, profiles, metrics, CLI.

Tests that run qpbenchmark itself are skipped when it is not installed (``pip install qpbenchmark``
or the ``qpbenchmark`` extra). No timing assertions.
"""

from __future__ import annotations

import io
import json
import pathlib
import pickle
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from ptzcbf_bench.bench.aggregate import summarize_qpbenchmark
from ptzcbf_bench.bench.formats import FIELDS, PICKLED_NONE, load_qp_set, problem_qp, read_problem_npz
from ptzcbf_bench.bench.qpb_export import class_name, export_qpbenchmark, problem_arrays
from ptzcbf_bench.bench.qpb_profiles import QPB_PROFILES, QPB_TOLERANCES, qpsolvers_settings
from ptzcbf_bench.bench.qpb_run import profile_configs
from ptzcbf_bench.bench.replay import load_replay
from ptzcbf_bench.cli import main
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.solvers.quadprog_ import QuadprogBackend

ROOT = Path(__file__).resolve().parents[1]
MPC = ROOT / "benchmarks" / "data" / "mpc_qpbenchmark_dense"
SHIPPED = ROOT / "benchmarks" / "data" / "acc_seed_small.npz"
FEW = ("LIPMWALK0", "LIPMWALK1", "LIPMWALK2", "LIPMWALK10", "WHLIPBAL0")


def _has_qpbenchmark() -> bool:
    try:
        import qpbenchmark  # noqa: F401
    except ImportError:
        return False
    return True


needs_qpbenchmark = pytest.mark.skipif(
    not _has_qpbenchmark(), reason="qpbenchmark not installed: pip install qpbenchmark"
)


@pytest.fixture
def few(tmp_path: Path) -> Path:
    """Five of the shipped MPC problems in a folder of their own."""
    folder = tmp_path / "mpc"
    folder.mkdir()
    for stem in FEW:
        shutil.copy(MPC / f"{stem}.npz", folder / f"{stem}.npz")
    return folder


def _npz(path: Path, **arrays: object) -> Path:
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)  # type: ignore[arg-type]
    return path


def _good(n: int = 2) -> dict[str, object]:
    absent = dict.fromkeys(("A", "b", "lb", "ub"), np.array(None))
    return {"P": np.eye(n), "q": np.ones(n), "G": np.ones((1, n)), "h": np.ones(1), **absent}


# -- reading ---------------------------------------------------------------------------
def test_reads_the_mpc_problems_as_qpsolvers_does(few: Path) -> None:
    from qpsolvers import Problem

    rs = load_qp_set(few)
    assert rs.names == ["LIPMWALK0", "LIPMWALK1", "LIPMWALK2", "LIPMWALK10", "WHLIPBAL0"]  # natural order
    for qp, stem in zip(rs.qps, rs.names):
        ref = Problem.load(str(few / f"{stem}.npz"))
        assert np.array_equal(qp.H, ref.P) and np.array_equal(qp.q, ref.q)
        assert np.array_equal(qp.A, ref.G) and np.array_equal(qp.b, ref.h)
        assert qp.row_names[0] == "G[0]" and qp.var_names[-1] == f"x[{len(ref.q) - 1}]"
    assert rs.provenance["case"].tolist() == rs.names and rs.meta["source"] == "qpbenchmark"
    assert load_qp_set(few / "LIPMWALK2.npz").names == ["LIPMWALK2"]


def test_pickled_none_bytes_are_numpy_1_and_2() -> None:
    buf = io.BytesIO()
    np.save(buf, np.array(None))
    data = buf.getvalue()
    header_end = data.index(b"\n") + 1
    assert data[header_end:] in PICKLED_NONE  # what this numpy writes
    with zipfile.ZipFile(MPC / "LIPMWALK0.npz") as zf:  # what mpc_qpbenchmark's numpy 1.x wrote
        member = zf.read("A.npy")
    assert member[member.index(b"\n") + 1 :] in PICKLED_NONE
    for blob in PICKLED_NONE:
        assert pickle.loads(blob) is None or pickle.loads(blob).item() is None  # our own constants


class _Trap:
    """Unpickling it creates a file: the reader must refuse it without running it."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (pathlib.Path.touch, (self.marker,))


def test_refuses_other_pickles_without_running_them(tmp_path: Path) -> None:
    import scipy.sparse as sp

    marker = tmp_path / "ran"
    bad = _npz(tmp_path / "TRAP.npz", **{**_good(), "G": np.array(_Trap(marker), dtype=object)})
    with pytest.raises(InvalidArgument) as exc:
        read_problem_npz(bad)
    msg = str(exc.value)
    assert "TRAP.npz" in msg and "field 'G'" in msg and "pickled object" in msg and "\n" not in msg
    assert not marker.exists()
    sparse = _npz(tmp_path / "SPARSE.npz", **{**_good(), "G": np.array(sp.csc_matrix(np.ones((1, 2))))})
    with pytest.raises(InvalidArgument, match=r"SPARSE\.npz.*field 'G'.*sparse matrices dense"):
        read_problem_npz(sparse)


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"P": None}, "P", "missing"),
        ({"q": np.ones(3)}, "P", "shape"),
        ({"G": np.ones((1, 3))}, "G", "shape"),
        ({"h": np.array([np.nan])}, "h", "NaN"),
        ({"h": np.array([-np.inf])}, "h", "-inf"),
        ({"h": np.array(None)}, "h", "both or neither"),
        ({"P": np.array([[1.0, 0.0], [0.0, -1.0]])}, "P", "positive definite"),
        ({"lb": np.array([np.inf, 0.0])}, "lb", "no feasible point"),
        ({"q": np.array(["a", "b"])}, "q", "real numbers"),
    ],
)
def test_bad_fields_name_the_file_and_the_field(tmp_path: Path, change: dict, field: str, words: str) -> None:
    arrays = {**_good(), **change}
    arrays = {k: v for k, v in arrays.items() if v is not None}
    path = _npz(tmp_path / "BAD.npz", **arrays)
    with pytest.raises(InvalidArgument) as exc:
        problem_qp(read_problem_npz(path, "--replay"), path, "--replay")
    msg = str(exc.value)
    assert msg.startswith("--replay=") and "BAD.npz" in msg and f"field {field!r}" in msg and words in msg, msg
    assert "\n" not in msg


def test_not_a_problem_file(tmp_path: Path) -> None:
    garbage = tmp_path / "X.npz"
    garbage.write_bytes(b"garbage")
    with pytest.raises(InvalidArgument, match=r"X\.npz.*not a qpsolvers Problem file"):
        read_problem_npz(garbage)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InvalidArgument, match="no problem files"):
        load_qp_set(empty)


def test_equalities_and_bounds_become_named_rows(tmp_path: Path) -> None:
    from qpsolvers import Problem, solve_problem

    rng = np.random.default_rng(3)
    M = rng.normal(size=(4, 4))
    p = Problem(M @ M.T + np.eye(4), rng.normal(size=4), rng.normal(size=(2, 4)), np.ones(2))
    p.A, p.b = rng.normal(size=(1, 4)), np.array([0.5])
    p.lb, p.ub = np.array([-1.0, -np.inf, -1.0, -1.0]), np.array([1.0, 1.0, np.inf, 1.0])
    p.save(str(tmp_path / "EQ.npz"))
    qp = load_qp_set(tmp_path / "EQ.npz").qps[0]
    bounds = (*(f"ub[{j}]" for j in range(4)), *(f"lb[{j}]" for j in range(4)))
    assert qp.row_names == ("G[0]", "G[1]", "A[0]<=", "A[0]>=", *bounds)
    assert qp.b[qp.row_index("ub[2]")] == np.inf and qp.b[qp.row_index("lb[1]")] == np.inf  # infinite bounds: inactive
    sol = QuadprogBackend().solve(qp)
    ref = solve_problem(p, solver="quadprog")
    assert sol.found and np.allclose(sol.z, ref.x, atol=1e-9)
    assert abs(sol.residuals.primal - ref.primal_residual()) < 1e-9
    assert abs(sol.residuals.dual - ref.dual_residual()) < 1e-9 and abs(sol.residuals.gap - ref.duality_gap()) < 1e-9


def test_parquet_problem_list(tmp_path: Path, few: Path) -> None:
    from qpsolvers import Problem

    rows = []
    for stem in FEW[:2]:
        p = Problem.load(str(few / f"{stem}.npz"))
        rows.append({k: (None if getattr(p, k) is None else getattr(p, k).flatten()) for k in FIELDS})
        rows[-1]["name"] = stem
    pd.DataFrame(rows).to_parquet(tmp_path / "list.parquet")  # qpbenchmark.ProblemList.to_parquet's layout
    rs = load_qp_set(tmp_path / "list.parquet")
    direct = load_qp_set(few)
    assert rs.names == list(FEW[:2])
    assert all(np.array_equal(a.A, b.A) and np.array_equal(a.H, b.H) for a, b in zip(rs.qps, direct.qps))


# -- export -----------------------------------------------------------------------------
def test_export_round_trip_keeps_order_names_and_bits(tmp_path: Path) -> None:
    from qpsolvers import Problem

    rs = load_replay(SHIPPED).select(range(0, 1521, 130))
    out = export_qpbenchmark(rs, tmp_path / "set", name="acc_tiny", source={"path": str(SHIPPED)})
    files = sorted((out / "data").iterdir())
    index = json.loads((out / "index.json").read_text())
    assert [e["file"] for e in index["problems"]] == [f.name for f in files]
    assert [e["name"] for e in index["problems"]] == rs.names
    for f, qp in zip(files, rs.qps):
        p = Problem.load(str(f))
        act = qp.active
        assert np.array_equal(p.P, qp.H) and np.array_equal(p.G, qp.A[act]) and np.array_equal(p.h, qp.b[act])
        assert p.A is None and p.lb is None
    back = load_qp_set(out)
    assert back.names == rs.names
    assert back.provenance["step"].tolist() == rs.provenance["step"].tolist()
    for a, b in zip(back.qps, rs.qps):
        assert a.row_names == tuple(r for r, on in zip(b.row_names, b.active) if on) and np.array_equal(a.q, b.q)
    module = (out / "acc_tiny.py").read_text()
    assert f"class {class_name('acc_tiny')}(qpbenchmark.TestSet)" in module and class_name("acc_tiny") == "AccTiny"
    assert "1521" not in (out / "README.md").read_text().split("\n")[2]  # this set's size, not the source's
    assert set(problem_arrays(rs.qps[0])) == {"P", "q", "G", "h", "A", "b", "lb", "ub"}


def test_export_refusals(tmp_path: Path) -> None:
    rs = load_replay(SHIPPED).select(range(3))
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(InvalidArgument, match="not an empty folder"):
        export_qpbenchmark(rs, tmp_path / "full", name="ok_name")
    for bad in ("json", "Bad-Name", "1set"):
        with pytest.raises(InvalidArgument, match=r"^--name="):
            export_qpbenchmark(rs, tmp_path / "new", name=bad)
    assert not (tmp_path / "new").exists()


# -- profiles and metrics ------------------------------------------------------------------
def _qpb_test_set():  # type: ignore[no-untyped-def]
    import qpbenchmark

    class Empty(qpbenchmark.TestSet):
        description = title = "empty"
        sparse_only = False

        def __iter__(self):  # type: ignore[no-untyped-def]
            return iter(())

    return Empty()


@needs_qpbenchmark
def test_profiles_are_qpbenchmarks() -> None:
    ts = _qpb_test_set()
    assert set(ts.tolerances) == set(QPB_PROFILES) == set(ts.solver_settings)
    for profile in QPB_PROFILES:
        t = ts.tolerances[profile]
        assert (t.primal, t.dual, t.gap, t.runtime) == tuple(vars(QPB_TOLERANCES[profile]).values())
        ours = qpsolvers_settings(profile)
        for solver, settings in ours.items():
            assert ts.solver_settings[profile][solver] == settings, (profile, solver)


@needs_qpbenchmark
def test_metrics_are_qpbenchmarks(rng: np.random.Generator) -> None:
    from qpbenchmark import Results

    rows, qrows = [], []
    for settings in ("default", "mid_accuracy"):
        for solver, qname in (("osqp", "osqp"), ("daqp", "daqp")):
            for i in range(40):
                found = bool(rng.random() < 0.85)
                r = 10.0 ** rng.uniform(-9, 0.5, size=3)
                t = float(rng.uniform(5.0, 500.0))
                ident = {"tier": "cold", "config": f"{solver}/{settings}", "solver": solver, "inner": ""}
                ident.update(settings=settings, warm_start="n/a", scaling="none", rep=0, qp=i)
                claimed = "optimal" if found else "max_iter"
                rows.append({**ident, "claimed": claimed, "r_p": r[0], "r_d": r[1], "r_g": r[2], "time_us": t})
                nan = np.inf
                qrows.append(
                    {"problem": f"p{i}", "solver": qname, "settings": settings, "runtime": t * 1e-6, "found": found,
                     "primal_residual": r[0] if found else nan, "dual_residual": r[1] if found else nan,
                     "duality_gap": r[2] if found else nan}
                )  # fmt: skip
    ours = summarize_qpbenchmark(pd.DataFrame(rows)).set_index(["solver", "settings"])
    results = Results(None, [SimpleNamespace(name=f"p{i}") for i in range(40)])  # type: ignore[arg-type]
    results.df = pd.DataFrame(qrows)
    tol = {s: QPB_TOLERANCES[s] for s in ("default", "mid_accuracy")}
    args = [{s: getattr(t, k) for s, t in tol.items()} for k in ("primal", "dual", "gap")]
    success, correct = results.build_success_rate_df(*args), results.build_correct_rate_df(*args)
    runtime = results.build_shgeom_df("runtime", 10.0, {s: t.runtime for s, t in tol.items()})
    primal = results.build_shgeom_df("primal_residual", 10.0, args[0], floors=args[0])
    gap = results.build_shgeom_df("duality_gap", 10.0, args[2], floors=args[2])
    for (solver, settings), row in ours.iterrows():
        assert row["success_rate"] * 100 == pytest.approx(success.loc[solver, settings])
        assert row["correct_status_rate"] * 100 == pytest.approx(correct.loc[solver, settings])
        assert row["runtime_ratio"] == pytest.approx(runtime.loc[solver, settings], rel=1e-9)
        assert row["primal_ratio"] == pytest.approx(primal.loc[solver, settings], rel=1e-9)
        assert row["gap_ratio"] == pytest.approx(gap.loc[solver, settings], rel=1e-9)


def test_profile_configs() -> None:
    configs = profile_configs("quadprog,osqp,cvxpy", "matched,high_accuracy", "cold,cvxpy", warm_starts="off")
    labels = {(c.tier, c.label) for c in configs}
    assert ("cold", "osqp/high_accuracy") in labels and ("cold", "quadprog/matched") in labels
    assert not any(c.tier == "cvxpy" and c.settings == "high_accuracy" for c in configs)
    with pytest.raises(InvalidArgument, match=r"^--settings='fast'.*high_accuracy"):
        profile_configs("quadprog", "fast")


# -- the command line ----------------------------------------------------------------------------
def test_cli_bench_on_a_qpbenchmark_folder(few: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    argv = ["bench", "--replay", str(few), "--solvers", "quadprog,daqp,osqp", "--tiers", "cold,qpsolvers"]
    code = main([*argv, "--settings", "default,high_accuracy", "--warmup", "1", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0
    qpb = pd.read_csv(out / "qpbenchmark.csv")
    assert len(qpb) == 12 and set(qpb["qpb_profile"]) == {"default", "high_accuracy"}
    exact = qpb[qpb["solver"].isin(["quadprog", "daqp"])]
    assert (exact["success_rate"] == 1.0).all() and (exact["correct_status_rate"] == 1.0).all()
    summary = pd.read_csv(out / "summary.csv")
    assert set(summary["settings"]) == {"default", "high_accuracy"}
    meta = json.loads((out / "meta.json").read_text())
    assert meta["qpbenchmark"]["tolerances"]["high_accuracy"]["gap"] == 1e-9
    assert meta["configs"]["cold|osqp/high_accuracy"]["solver_settings"]["eps_abs"] == 1e-9
    assert "qpbenchmark's metrics" in printed


def test_cli_bad_problem_folder(few: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _npz(few / "LIPMWALK3.npz", **{**_good(), "h": np.array([np.nan])})
    code = main(["bench", "--replay", str(few), "--solvers", "quadprog", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "error: --replay=" in err and "LIPMWALK3.npz" in err and "field 'h'" in err
    assert not (tmp_path / "o").exists()


@needs_qpbenchmark
def test_cli_export_runs_under_qpbenchmark(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "acc"
    code = main(["bench", "export", "--replay", str(SHIPPED), "--format", "qpbenchmark", "--stride", "150", str(out)])
    assert code == 0 and "wrote 11 problems" in capsys.readouterr().out
    # the exported module's own __main__ (qpbenchmark.benchmark.main), every settings profile, one solver
    run = [sys.executable, str(out / "acc_seed_small.py"), "run", "--solver", "quadprog", "--author", "test"]
    done = subprocess.run(run, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    df = pd.read_csv(out / "results" / "qpbenchmark_results.csv")
    assert len(df) == 44 and df["found"].all() and (out / "results" / "acc_seed_small.md").is_file()
    csv = tmp_path / "entry.csv"  # qpbenchmark's console entry point on the same module
    entry = [sys.executable, "-m", "qpbenchmark.benchmark", str(out / "acc_seed_small.py"), "--results-path", str(csv)]
    done = subprocess.run(
        [*entry, "run", "--solver", "daqp", "--author", "test"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr[-2000:]
    df = pd.read_csv(csv)
    assert len(df) == 44 and df["found"].all()


@needs_qpbenchmark
def test_vs_qpbenchmark_script(tmp_path: Path) -> None:
    script = ROOT / "benchmarks" / "vs_qpbenchmark.py"
    argv = [sys.executable, str(script), str(MPC), "--limit", "4", "--solvers", "quadprog,daqp"]
    argv += ["--settings", "default", "--tiers", "cold", "--repeat", "1", "--out", str(tmp_path / "vs")]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "success rates within 2 pp: 2/2" in done.stdout
    comparison = pd.read_csv(tmp_path / "vs" / "comparison.csv")
    assert (comparison["qpb_success"] == comparison["ptz_success"]).all()
