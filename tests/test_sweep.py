"""Sweeps: content keys, resume, force, kill -9 and Ctrl-C mid-run, determinism, executors.

The subprocess tests run the real console script and poll ``OUT/cases`` for the first
finished case before sending the signal. Every sweep here is short (2-4 s horizons).
"""

from __future__ import annotations

import fcntl
import importlib.util
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from ptzcbf_bench.cli import main
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.sweep import compute as sweep_compute
from ptzcbf_bench.sweep import core as sweep_mod
from ptzcbf_bench.sweep import files as sweep_files
from ptzcbf_bench.sweep.core import SOURCE_ID_ENV, SweepError, plan_sweep, run_sweep

EXE = Path(sys.executable).with_name("ptzcbf-bench")
# 17 cases x 1000 steps: about 1.5 s of work, long enough to interrupt after the first case.
LONG = ["--scenario", "acc_seed_4_2", "--solver", "quadprog", "--dt", "0.004", "--horizon", "4"]


@pytest.fixture(autouse=True)
def pinned_source(monkeypatch):
    """Pin the source fingerprint: colleagues editing the tree must not change keys mid-test."""
    monkeypatch.setenv(SOURCE_ID_ENV, "test-sweep")


def small_plan(**kw):
    return plan_sweep(
        "acc_seed_4_2", "pt_zcbf", ["quadprog", "daqp"], overrides={"horizon": 2.0}, grid={"v_f0": [30, 14, 22]}, **kw
    )


def result_files(out: Path) -> dict[str, bytes]:
    """The byte-identical outputs: case Parquet and JSON files, sweep.csv."""
    files = {p.name: p.read_bytes() for p in (out / "cases").iterdir() if not p.name.endswith(".times.parquet")}
    files["sweep.csv"] = (out / "sweep.csv").read_bytes()
    return files


def assert_sound(out: Path, *, killed: bool = False) -> int:
    """Every case file is complete and readable; return the finished count.

    A ``kill -9`` may leave a hidden ``.<name>.<random>.tmp`` (a write in progress): it
    is never taken for a result, and the next run removes it. Otherwise none may remain.
    """
    cases = out / "cases"
    temps = list(cases.glob(".*.tmp"))
    assert killed or not temps, f"temp files left behind: {temps}"
    finished = 0
    for path in cases.iterdir():
        if path in temps:
            continue
        if path.suffix == ".json":
            doc = json.loads(path.read_text())
            assert doc["key"] == path.stem
            finished += 1
        else:
            assert len(pd.read_parquet(path)) > 0
    return finished


def test_key_is_content_and_label_is_not():
    base = small_plan()[0]
    assert len(base.key) == 64
    assert plan_sweep("acc_seed_4_2", "pt_zcbf", "quadprog", overrides={"horizon": 2, "v_f0": 30})[0].key == base.key
    for other in (
        plan_sweep("acc_seed_4_2", "pt_zcbf", "quadprog", overrides={"horizon": 2.0, "v_f0": 30.0}, on_failure="raise"),
        plan_sweep("acc_seed_4_2", "pt_zcbf", "quadprog", overrides={"horizon": 4.0, "v_f0": 30.0}),
        plan_sweep("acc_seed_4_2", "pt_zcbf", "quadprog", overrides={"horizon": 2.0, "v_f0": 30.0}, profiles="matched"),
        plan_sweep("acc_seed_4_2", "pt_zcbf", "daqp", overrides={"horizon": 2.0, "v_f0": 30.0}),
    ):
        assert other[0].key != base.key
    from dataclasses import replace

    assert replace(base, label="renamed").key == base.key
    assert replace(base, versions={**base.versions, "numpy": "0"}).key != base.key
    assert set(base.versions) >= {"ptzcbf-bench", "ptzcbf-bench-source", "numpy", "scipy", "quadprog"}


def test_source_fingerprint_is_in_the_key(monkeypatch):
    monkeypatch.delenv(SOURCE_ID_ENV)
    fp = sweep_mod.source_fingerprint()
    assert len(fp) == 16 and fp == sweep_mod.source_fingerprint()
    real = small_plan()[0]
    assert real.versions["ptzcbf-bench-source"] == fp
    monkeypatch.setenv(SOURCE_ID_ENV, "other")
    assert small_plan()[0].key != real.key


def test_resume_skips_finished_cases_and_force_recomputes(tmp_path, monkeypatch):
    calls = []
    real = sweep_compute.compute_case

    def counting(case):
        calls.append(case.key)
        return real(case)

    monkeypatch.setattr(sweep_compute, "compute_case", counting)
    cases = small_plan()
    assert len(cases) == 6
    r1 = run_sweep(cases, tmp_path, executor="serial")
    assert (r1.computed, r1.skipped, len(calls)) == (6, 0, 6)
    first = result_files(tmp_path)
    r2 = run_sweep(cases, tmp_path, executor="serial")
    assert (r2.computed, r2.skipped, len(calls)) == (0, 6, 6)
    (tmp_path / "cases" / f"{cases[2].key}.json").unlink()  # as if it never finished
    r3 = run_sweep(cases, tmp_path, executor="serial")
    assert (r3.computed, r3.skipped) == (1, 5) and calls[-1] == cases[2].key
    r4 = run_sweep(cases, tmp_path, executor="serial", force=True)
    assert (r4.computed, r4.skipped, len(calls)) == (6, 0, 13)
    assert result_files(tmp_path) == first
    index = pd.read_csv(tmp_path / "sweep.csv")
    assert len(index) == 6 and list(index.columns[:8]) == list(sweep_files._ID_COLS)
    assert list(index["v_f0"]) == [14.0, 22.0, 30.0, 14.0, 22.0, 30.0]  # sorted, not in plan order
    assert list(index["solver"]) == ["daqp"] * 3 + ["quadprog"] * 3
    assert "solve_time_median_s" not in index.columns and "solve_time_s" not in pd.read_parquet(
        tmp_path / "cases" / f"{cases[0].key}.parquet"
    )
    assert "solve_time_s" in pd.read_parquet(tmp_path / "cases" / f"{cases[0].key}.times.parquet")
    assert len(pd.read_csv(tmp_path / "timings.csv")) == 6


def test_two_serial_runs_are_byte_identical(tmp_path):
    cases = small_plan()
    run_sweep(cases, tmp_path / "a", executor="serial")
    run_sweep(list(reversed(cases)), tmp_path / "b", executor="serial")
    a, b = result_files(tmp_path / "a"), result_files(tmp_path / "b")
    assert a == b and len(a) == 2 * 6 + 1


@pytest.mark.e2e
def test_processes_match_serial(tmp_path):
    cases = small_plan()
    run_sweep(cases, tmp_path / "serial", executor="serial")
    r = run_sweep(cases, tmp_path / "proc", executor="processes", workers=2)
    assert r.computed == 6
    assert result_files(tmp_path / "proc") == result_files(tmp_path / "serial")


@pytest.mark.e2e
@pytest.mark.skipif(importlib.util.find_spec("distributed") is None, reason="distributed is not installed")
def test_dask_local_cluster_matches_serial(tmp_path):
    cases = small_plan()
    run_sweep(cases, tmp_path / "serial", executor="serial")
    r = run_sweep(cases, tmp_path / "dask", dask_local=2)
    assert (r.computed, json.loads((tmp_path / "dask" / "run.json").read_text())["executor"]) == (6, "dask")
    assert result_files(tmp_path / "dask") == result_files(tmp_path / "serial")


@pytest.mark.e2e
@pytest.mark.skipif(importlib.util.find_spec("distributed") is None, reason="distributed is not installed")
def test_existing_scheduler_matches_serial(tmp_path):
    import distributed

    cases = small_plan()[:4]
    run_sweep(cases, tmp_path / "serial", executor="serial")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:  # as `dask scheduler` + `dask worker` would be
        r = run_sweep(cases, tmp_path / "remote", scheduler=cluster.scheduler_address)
    info = json.loads((tmp_path / "remote" / "run.json").read_text())
    assert (r.computed, info["scheduler"], info["workers"]) == (4, cluster.scheduler_address, 1)
    assert result_files(tmp_path / "remote") == result_files(tmp_path / "serial")


def test_a_failing_case_is_a_finished_result(tmp_path):
    # OSQP's shipped tolerance fails the independent check on the ACC: "raise" stops that case.
    cases = plan_sweep(
        "acc_seed_4_2", "pt_zcbf", ["osqp", "quadprog"], overrides={"horizon": 2.0, "v_f0": 30.0}, on_failure="raise"
    )
    r = run_sweep(cases, tmp_path, executor="serial")
    assert (r.computed, r.failed) == (2, 1)
    index = pd.read_csv(tmp_path / "sweep.csv", keep_default_na=False)
    errors = dict(zip(index["solver"], index["error"], strict=True))
    assert errors["osqp"].startswith("SolverFailure: osqp returned inaccurate") and errors["quadprog"] == ""
    assert not (tmp_path / "cases" / f"{cases[0].key}.parquet").exists()
    assert run_sweep(cases, tmp_path, executor="serial").skipped == 2


def test_worker_with_other_versions_is_refused(tmp_path, monkeypatch):
    cases = small_plan()[:1]
    real = sweep_compute.compute_case

    def elsewhere(case):
        res = real(case)
        res.versions = {**res.versions, "numpy": "0.0"}
        return res

    monkeypatch.setattr(sweep_compute, "compute_case", elsewhere)
    with pytest.raises(SweepError, match="install the same versions"):
        run_sweep(cases, tmp_path / "out", executor="serial")
    assert not (tmp_path / "out").exists()  # created by this run, nothing finished: removed again


def test_folder_in_use_is_refused(tmp_path):
    cases = small_plan()[:1]
    run_sweep(cases, tmp_path, executor="serial")
    with open(tmp_path / ".sweep.lock", "a+") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(SweepError, match="another sweep is writing"):
            run_sweep(cases, tmp_path, executor="serial", force=True)


def test_stale_temp_files_are_removed_on_resume(tmp_path):
    cases = small_plan()[:2]
    run_sweep(cases, tmp_path, executor="serial")
    stale = tmp_path / "cases" / f".{cases[0].key}.json.abc123.tmp"
    stale.write_text("{half")
    run_sweep(cases, tmp_path, executor="serial")
    assert not stale.exists()


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"executor": "threads"}, "--executor='threads'"),
        ({"executor": "serial", "workers": 4}, "--workers=4"),
        ({"workers": 0}, "--workers=0"),
        ({"scheduler": "tcp://h:1", "dask_local": 2}, "--scheduler='tcp://h:1'"),
        ({"scheduler": "localhost:8786"}, "--scheduler='localhost:8786'"),
        ({"dask_local": 0}, "--dask-local=0"),
    ],
)
def test_executor_arguments_are_checked_before_anything_is_written(tmp_path, kw, needle):
    with pytest.raises(InvalidArgument) as info:
        run_sweep(small_plan()[:1], tmp_path / "out", **kw)
    assert str(info.value).startswith(needle)
    assert not (tmp_path / "out").exists()


def test_cli_sweep_runs_and_resumes(tmp_path, capsys):
    args = ["sweep", "--scenario", "acc_seed_4_2", "--solver", "quadprog,daqp", "--horizon", "2"]
    args += ["--set", "v_f0=14,30", "--out", str(tmp_path)]
    assert main(args) == 0
    assert "sweep: 4 cases (4 computed, 0 skipped, 0 failed)" in capsys.readouterr().out
    assert main(args) == 0
    assert "sweep: 4 cases (0 computed, 4 skipped, 0 failed)" in capsys.readouterr().out
    labels = pd.read_csv(tmp_path / "sweep.csv")["label"].tolist()
    assert labels == ["v_f0=14,horizon=2", "v_f0=30,horizon=2"] * 2


# -- real processes, real signals ------------------------------------------------------------


def start(out: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [str(EXE), "sweep", *LONG, *extra, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for_first_case(proc: subprocess.Popen[str], out: Path, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list((out / "cases").glob("*.json")) if (out / "cases").is_dir() else []:
            return
        if proc.poll() is not None:
            pytest.fail(f"sweep ended before any case finished: {proc.communicate()}")
        time.sleep(0.01)
    proc.kill()
    pytest.fail("no case finished in time")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of the LONG sweep (17 cases), in this process (same code path as the CLI)."""
    out = tmp_path_factory.mktemp("reference")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(SOURCE_ID_ENV, "test-sweep")
        assert main(["sweep", *LONG, "--out", str(out)]) == 0
    return out


@pytest.mark.e2e
def test_kill_9_midway_then_resume_is_identical_to_an_uninterrupted_run(tmp_path, reference):
    # killed while two worker processes compute; resumed serially
    proc = start(tmp_path, "--workers", "2")
    wait_for_first_case(proc, tmp_path)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)  # returns only once every worker is gone too (they hold the pipes)
    assert proc.returncode == -signal.SIGKILL
    done = assert_sound(tmp_path, killed=True)
    assert 1 <= done < 17, done
    assert not (tmp_path / "sweep.csv").exists()
    again = subprocess.run([str(EXE), "sweep", *LONG, "--out", str(tmp_path)], capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert f"({17 - done} computed, {done} skipped, 0 failed)" in again.stdout
    assert assert_sound(tmp_path) == 17
    assert result_files(tmp_path) == result_files(reference)


@pytest.mark.e2e
def test_ctrl_c_stops_cleanly_keeps_finished_cases_and_exits_130(tmp_path, reference):
    proc = start(tmp_path)
    wait_for_first_case(proc, tmp_path)
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.count("\n") == 1, err
    assert "sweep interrupted" in err and "rerun the same command to resume" in err
    done = assert_sound(tmp_path)
    assert 1 <= done < 17, done
    again = subprocess.run([str(EXE), "sweep", *LONG, "--out", str(tmp_path)], capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert result_files(tmp_path) == result_files(reference)


@pytest.mark.e2e
def test_an_x0_file_sweep_with_a_disturbance_on_processes_matches_serial(tmp_path):
    # issue 19: workers load the file once each and run the disturbance compiled; same bytes
    path = tmp_path / "random.toml"
    path.write_text(
        '[scenario]\nname = "r"\ntemplate = "acc_seed_4_3"\n[params]\nC_delta = 40.0\nhorizon = 1.0\n'
        "[sweep.x0_random]\ncount = 6\nlow = [14.0, 9.5, 100.0]\nhigh = [30.0, 12.0, 200.0]\n"
    )
    cases = plan_sweep(str(path), "pt_zcbf", "daqp")
    run_sweep(cases, tmp_path / "serial", executor="serial")
    r = run_sweep(cases, tmp_path / "proc", executor="processes", workers=2)
    assert r.computed == 6
    assert result_files(tmp_path / "proc") == result_files(tmp_path / "serial")
