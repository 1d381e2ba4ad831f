"""What a new user trips over (issue 16): kills, resumes, full disks, memory, logging, settings.

The bad inputs among these are rows of ``tests/test_bad_input.py``; here are the behaviours
that are not a single refused input: ``kill -9`` of ``reproduce`` and its resume, atomic
writes (fsync, no temp file left), the size guard's arithmetic and override, the library's
logging, solver-setting types, ``read_verdicts``' reasons, and ``bench`` without a solver.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from ptzcbf_bench.cli import main, memory_size
from ptzcbf_bench.engine.simulate import DEFAULT_MAX_MEMORY, STEP_OVERHEAD_BYTES, check_memory, estimate_memory
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.io import OutputError, atomic_write, write_table
from ptzcbf_bench.model.registry import registry

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "benchmarks" / "data" / "acc_seed_small.npz"


# -- atomic writes ------------------------------------------------------------------------------
def test_atomic_write_fsyncs_the_file_before_the_rename_and_the_folder_after(tmp_path, monkeypatch):
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append("fsync-dir" if os.path.isdir(f"/proc/self/fd/{fd}") else "fsync-file")
        real_fsync(fd)

    def replace(src, dst) -> None:
        events.append("rename")
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    atomic_write(tmp_path / "a.txt", lambda p: p.write_text("hello"))
    assert events == ["fsync-file", "rename", "fsync-dir"]
    assert (tmp_path / "a.txt").read_text() == "hello"


def test_a_full_disk_is_an_output_error_and_leaves_nothing(tmp_path):
    def full(p: Path) -> None:
        p.write_bytes(b"half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with pytest.raises(OutputError, match=r"a\.csv': cannot write \(No space left on device \[ENOSPC\]\)"):
        atomic_write(tmp_path / "a.csv", full)
    assert not list(tmp_path.iterdir())
    with pytest.raises(InvalidArgument, match="unsupported file type"):
        write_table(pd.DataFrame({"a": [1]}), tmp_path / "a.txt")


# -- the size guard -----------------------------------------------------------------------------
def test_memory_estimate_limit_and_override(acc_case):
    from ptzcbf_bench.engine.run import run_case

    assert estimate_memory(99, 10) == 100 * (80 + STEP_OVERHEAD_BYTES)
    assert check_memory(10**9, 16, None) == estimate_memory(10**9, 16)  # None: no limit
    assert check_memory(10**9, 16, 0) == estimate_memory(10**9, 16)  # 0: no limit
    with pytest.raises(InvalidArgument, match=r"^steps=1000000000: .* over the limit of 2 GiB"):
        check_memory(10**9, 16, DEFAULT_MAX_MEMORY)
    acc_case.horizon = 1.0
    with pytest.raises(InvalidArgument, match="over the limit of 1 KiB"):
        run_case(acc_case, "pt_zcbf", "quadprog", max_memory=1024)
    assert len(run_case(acc_case, "pt_zcbf", "quadprog", max_memory=None)) == 101


def test_max_memory_sizes():
    assert memory_size("2GiB") == 2 * 1024**3
    assert memory_size("500MB") == 500e6
    assert memory_size("8G") == 8 * 1024**3
    assert memory_size("1e9") == 1e9
    assert memory_size("0") is None and memory_size("none") is None
    with pytest.raises(Exception, match="not a size"):
        memory_size("lots")


def test_reproduce_refuses_a_study_past_the_limit_before_creating_anything(tmp_path):
    from ptzcbf_bench.reproduce import reproduce

    with pytest.raises(InvalidArgument, match=r"^steps=2000: 9 runs of 2000 steps"):
        reproduce(tmp_path / "seed", methods=["pt_zcbf"], scenarios=["acc_seed_4_3"], max_memory=1e6)
    assert not (tmp_path / "seed").exists()


# -- logging ----------------------------------------------------------------------------------------
def test_the_library_logs_a_diverged_run_and_adds_no_handler(acc_case, caplog):
    from ptzcbf_bench.engine.run import run_case

    logger = logging.getLogger("ptzcbf_bench")
    assert logger.handlers == []
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 1e30, "horizon": 1.0})[0]
    with caplog.at_level(logging.WARNING, logger="ptzcbf_bench"):
        traj = run_case(case, "pt_zcbf", "quadprog")
    assert traj.meta["terminated"] and len(traj) == 1
    assert any("stopped early: non-finite state" in r.getMessage() for r in caplog.records)
    assert main(["-q", "list", "--json"]) == 0
    assert logger.handlers == [] and logger.level == logging.NOTSET  # the CLI's handler is gone again


# -- solver settings ----------------------------------------------------------------------------
def test_solver_setting_types_are_checked_at_construction():
    from ptzcbf_bench.solvers.osqp_ import OSQPBackend

    with pytest.raises(InvalidArgument, match=r"^eps_abs='tiny': solver 'osqp' setting 'eps_abs' expects a number"):
        OSQPBackend({"eps_abs": "tiny"})
    with pytest.raises(InvalidArgument, match=r"^max_iter=10\.5: .* expects an integer"):
        OSQPBackend({"max_iter": 10.5})
    with pytest.raises(InvalidArgument, match=r"^verbose=1: .* expects true or false"):
        OSQPBackend({"verbose": 1})
    with pytest.raises(InvalidArgument, match=r"^eps_rel=True: .* expects a number"):
        OSQPBackend({"eps_rel": True})
    ok = OSQPBackend({"eps_abs": 1e-4, "eps_rel": 0, "max_iter": 100, "verbose": False}, profile="matched")
    assert ok.settings["eps_abs"] == 1e-4


# -- verdict files ------------------------------------------------------------------------------
def test_read_verdicts_says_missing_or_malformed(tmp_path):
    from ptzcbf_bench.verify.verdict import read_verdicts

    with pytest.raises(InvalidArgument, match="no such file"):
        read_verdicts(tmp_path / "none.json")
    bad = tmp_path / "v.json"
    bad.write_text(json.dumps({"meta": {}, "verdicts": [{"scenario": "s", "property": "p", "verdict": "holds"}]}))
    with pytest.raises(InvalidArgument, match=r"malformed: verdicts\[0\] has no 'method'"):
        read_verdicts(bad)
    bad.write_text(json.dumps({"meta": {}}))
    with pytest.raises(InvalidArgument, match="malformed: not a verdicts file"):
        read_verdicts(bad)


# -- bench without a solver -----------------------------------------------------------------------
def test_bench_skips_an_unavailable_solver_with_a_note(tmp_path, capsys, monkeypatch):
    from ptzcbf_bench.solvers.cvxpy_ import CvxpyBackend

    monkeypatch.setattr(CvxpyBackend, "module", "cvxpy_not_installed_here")
    out = tmp_path / "o"
    base = ["bench", "--replay", str(SHIPPED), "--limit", "6", "--warmup", "1", "--settings", "default"]
    code = main([*base, "--solvers", "quadprog,cvxpy", "--tiers", "native,cvxpy", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "skipping solver 'cvxpy': not available" in err and "pip install cvxpy" in err
    meta = json.loads((out / "meta.json").read_text())
    assert [s.split(":")[0] for s in meta["skipped"]] == ["cvxpy"]
    assert set(pd.read_csv(out / "summary.csv")["solver"]) == {"quadprog"}
    code = main([*base, "--solvers", "cvxpy", "--out", str(tmp_path / "none")])
    assert code == 2 and "error: --solvers='cvxpy': no solver can run here" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


# -- reproduce: resume ------------------------------------------------------------------------------
def test_reproduce_resumes_only_intact_groups(tmp_path, caplog):
    from ptzcbf_bench.reproduce import reproduce

    kw = dict(methods=["pt_zcbf"], scenarios=["acc_seed_4_3"], overrides={"horizon": 0.2}, report=False)
    first = reproduce(tmp_path / "seed", **kw)
    group = tmp_path / "seed" / "acc_seed_4_3" / "pt_zcbf"
    assert (group / ".group.json").is_file()
    with caplog.at_level(logging.WARNING, logger="ptzcbf_bench"):
        again = reproduce(tmp_path / "seed", **kw)
    assert "reusing 1 of 1 finished" in caplog.text
    pd.testing.assert_frame_equal(first, again)
    caplog.clear()
    with (group / "fig5_tracking.png").open("ab") as fh:  # a damaged file: the group is computed again
        fh.write(b"x")
    with caplog.at_level(logging.WARNING, logger="ptzcbf_bench"):
        reproduce(tmp_path / "seed", **kw)
    assert "reusing" not in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="ptzcbf_bench"):
        reproduce(tmp_path / "seed", **{**kw, "overrides": {"horizon": 0.3}})  # another setup: not reused
    assert "reusing" not in caplog.text
    assert not list((tmp_path / "seed").rglob("*.tmp"))


_SLOW_AFTER_FIRST = """
import sys, time
import ptzcbf_bench.reproduce as r
_figures = r._figures
def slow(sc_name, method, *args, **kwargs):  # every group but pt_zcbf's hangs before it is finished
    _figures(sc_name, method, *args, **kwargs)
    if method != "pt_zcbf":
        time.sleep(600)
r._figures = slow
from ptzcbf_bench.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _wait_for(predicate, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.2)
    return predicate()


@pytest.mark.e2e
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
def test_kill_9_of_reproduce_ends_its_workers_and_a_rerun_resumes(tmp_path, caplog):
    from ptzcbf_bench.reproduce import reproduce

    out, ref = tmp_path / "seed", tmp_path / "ref"
    args = ["reproduce", "--out", str(out), "--method", "pt_zcbf,clf_cbf", "--horizon", "2", "--jobs", "2"]
    script = tmp_path / "slow.py"
    script.write_text(_SLOW_AFTER_FIRST)
    proc = subprocess.Popen([sys.executable, str(script), *args], start_new_session=True, stderr=subprocess.PIPE)
    workers: list[int] = []
    try:
        done = [out / sc / "pt_zcbf" / ".group.json" for sc in ("acc_seed_4_2", "acc_seed_4_3")]
        assert _wait_for(lambda: all(p.is_file() for p in done), 240), "the pt_zcbf groups never finished"
        assert _wait_for(lambda: len(list(out.glob("*/clf_cbf/fig*.png"))) == 6, 120)  # both hang, half written
        workers = _children(proc.pid)
        assert len(workers) >= 2
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        assert _wait_for(lambda: not any(_alive(w) for w in workers), 15), "orphaned workers kept running"
    finally:
        if proc.poll() is None or any(_alive(w) for w in workers):
            os.killpg(proc.pid, signal.SIGKILL)  # the session this test started, if the watchdog failed
            proc.wait(timeout=30)
    assert not (out / "summary.csv").exists()
    assert not list(out.glob("*/clf_cbf/.group.json"))
    kw = dict(methods=["pt_zcbf", "clf_cbf"], overrides={"horizon": 2.0}, jobs=2, report=False)
    with caplog.at_level(logging.WARNING, logger="ptzcbf_bench"):
        resumed = reproduce(out, **kw)
    assert "reusing 2 of 4 finished" in caplog.text
    fresh = reproduce(ref, **kw)
    timing = ["solve_time_median_s"]  # the one measured (not computed) summary column
    assert [c for c in fresh.columns if "solve_time" in c or "build_time" in c] == timing
    pd.testing.assert_frame_equal(resumed.drop(columns=timing), fresh.drop(columns=timing))
    a, b = pd.read_csv(out / "summary.csv"), pd.read_csv(ref / "summary.csv")
    pd.testing.assert_frame_equal(a.drop(columns=timing), b.drop(columns=timing))
    for folder in sorted(ref.glob("*/*/")):
        rel = folder.relative_to(ref)
        x = pd.read_parquet(out / rel / "trajectories.parquet")
        y = pd.read_parquet(folder / "trajectories.parquet")
        cols = [c for c in y.columns if not c.endswith("time_s")]
        pd.testing.assert_frame_equal(x[cols], y[cols])
        assert sorted(p.name for p in (out / rel).iterdir()) == sorted(p.name for p in folder.iterdir())
    assert not list(out.rglob("*.tmp"))


def test_reproduce_verify_reports_each_pair_and_resumes_its_verdicts(tmp_path, monkeypatch, caplog):
    import ptzcbf_bench.verify.core as core
    from ptzcbf_bench.reproduce import _write_verdicts
    from ptzcbf_bench.verify.verdict import Verdict

    reg = registry()
    props = reg.names("properties")
    calls = []

    def fake_verify(methods, scenarios, *, on_verdict, **kw):
        out = [Verdict(m, s, p, "holds") for m in methods for s in scenarios for p in props]
        for v in out:
            on_verdict(v)
        calls.append(len(out))
        return out

    monkeypatch.setattr(core, "verify", fake_verify)
    lines = []
    kw = dict(reg=reg, jobs=1, command="test", resume=True)
    _write_verdicts(
        tmp_path,
        ["pt_zcbf", "clf_cbf"],
        ["acc_seed_4_2"],
        "quadprog",
        "ci",
        on_verify=lambda *a: lines.append(a[:4]),
        **kw,
    )
    assert lines == [(0, 2, "", ""), (1, 2, "pt_zcbf", "acc_seed_4_2"), (2, 2, "clf_cbf", "acc_seed_4_2")]
    with caplog.at_level(logging.WARNING, logger="ptzcbf_bench"):
        _write_verdicts(tmp_path, ["pt_zcbf", "clf_cbf"], ["acc_seed_4_2"], "quadprog", "ci", **kw)
    assert calls == [2 * len(props)] and "reusing" in caplog.text  # the same checks: kept
    _write_verdicts(tmp_path, ["pt_zcbf"], ["acc_seed_4_2"], "quadprog", "ci", **kw)  # others: checked again
    assert calls == [2 * len(props), len(props)]


@pytest.mark.e2e
def test_kill_9_of_verify_ends_its_workers(tmp_path):
    """``verify --jobs 2``: after a kill -9 of the parent its forked workers exit (watch_parent)."""
    args = [sys.executable, "-m", "ptzcbf_bench.cli", "verify", "--jobs", "2", "--out", str(tmp_path / "v.json")]
    for m in ("pt_zcbf", "clf_cbf"):
        args += ["--method", m]
    for s in ("acc_seed_4_2", "acc_seed_4_3"):
        args += ["--scenario", s]
    proc = subprocess.Popen(args, start_new_session=True, stderr=subprocess.PIPE, stdout=subprocess.PIPE)
    workers: list[int] = []
    try:
        assert _wait_for(lambda: len(_children(proc.pid)) >= 2, 120), "verify never started its workers"
        workers = _children(proc.pid)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        assert _wait_for(lambda: not any(_alive(w) for w in workers), 15), "orphaned verify workers kept running"
    finally:
        if proc.poll() is None or any(_alive(w) for w in workers):
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
