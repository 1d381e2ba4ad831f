"""Sweep case files are verified before they are trusted (issue 16), and sweeps scale (issue 19).

Every output of a case carries a hash: the ``.json`` holds the ``.parquet``'s sha256 and a digest
of itself, the ``.times.parquet`` a hash of its content. A rerun recomputes a case whose files
do not match (and says so); a corrupt case file outside the plan is left out of ``sweep.csv``.
"""

from __future__ import annotations

import io
import json
import logging
from pathlib import Path

import pytest

from ptzcbf_bench.cli import main
from ptzcbf_bench.model import scenario_toml
from ptzcbf_bench.model.errors import ScenarioFileError
from ptzcbf_bench.sweep import cases as sweep_cases
from ptzcbf_bench.sweep import compute as sweep_compute
from ptzcbf_bench.sweep.core import SOURCE_ID_ENV, plan_sweep, run_sweep
from ptzcbf_bench.sweep.keys import KEY_DISTRIBUTIONS

HEAD = '[scenario]\nname = "r"\ntemplate = "acc_seed_4_3"\nseed = 1\n[params]\nC_delta = 40.0\nhorizon = 1.0\n'


@pytest.fixture(autouse=True)
def pinned_source(monkeypatch):
    monkeypatch.setenv(SOURCE_ID_ENV, "test-sweep-integrity")


def random_file(tmp_path: Path, count: int) -> Path:
    path = tmp_path / f"random_{count}.toml"
    path.write_text(
        HEAD + f"[sweep.x0_random]\ncount = {count}\nlow = [14.0, 9.5, 100.0]\nhigh = [30.0, 12.0, 200.0]\n"
    )
    return path


def small_plan():
    return plan_sweep("acc_seed_4_2", "pt_zcbf", "daqp", overrides={"horizon": 1.0}, grid={"v_f0": [14, 30]})


def outputs(out: Path) -> dict[str, bytes]:
    files = {p.name: p.read_bytes() for p in (out / "cases").iterdir() if not p.name.endswith(".times.parquet")}
    files["sweep.csv"] = (out / "sweep.csv").read_bytes()
    return files


def counting(monkeypatch) -> list[str]:
    calls: list[str] = []
    real = sweep_compute.compute_case

    def count(case):
        calls.append(case.key)
        return real(case)

    monkeypatch.setattr(sweep_compute, "compute_case", count)
    return calls


def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def flip_a_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x01  # inside the column data, not the footer: the file still reads
    path.write_bytes(bytes(data))


def edit_summary(path: Path) -> None:
    doc = json.loads(path.read_text())
    key = next(k for k, v in doc["summary"].items() if isinstance(v, float))
    doc["summary"][key] = doc["summary"][key] + 1.0
    path.write_text(json.dumps(doc, sort_keys=True, indent=1) + "\n")


@pytest.mark.parametrize(
    ("damage", "suffix", "why"),
    [
        (truncate, ".parquet", "the .parquet does not match its sha256"),
        (flip_a_byte, ".parquet", "the .parquet does not match its sha256"),
        (edit_summary, ".json", "the .json does not match its digest"),
        (truncate, ".times.parquet", "the .times.parquet does not match its hash"),
    ],
    ids=["truncated-parquet", "byte-flipped-parquet", "edited-json", "truncated-times"],
)
def test_a_corrupt_case_file_is_recomputed_and_the_run_says_so(tmp_path, monkeypatch, caplog, damage, suffix, why):
    cases = small_plan()
    run_sweep(cases, tmp_path, executor="serial")
    clean = outputs(tmp_path)
    victim = cases[1].key
    damage(tmp_path / "cases" / f"{victim}{suffix}")
    calls = counting(monkeypatch)
    with caplog.at_level(logging.WARNING, logger="ptzcbf_bench.sweep"):
        r = run_sweep(cases, tmp_path, executor="serial")
    assert calls == [victim] and (r.computed, r.skipped) == (1, 1)
    assert [k for k, _ in r.corrupt] == [victim] and why in r.corrupt[0][1]
    assert any(victim[:12] in rec.getMessage() and why in rec.getMessage() for rec in caplog.records)
    info = json.loads((tmp_path / "run.json").read_text())
    assert [c["key"] for c in info["recomputed_corrupt"]] == [victim]
    assert outputs(tmp_path) == clean  # recomputed to the same bytes, sweep.csv from the good files
    assert run_sweep(cases, tmp_path, executor="serial").corrupt == []  # and trusted again


def test_the_cli_names_the_recomputed_case(tmp_path, capsys):
    args = ["sweep", "--scenario", "acc_seed_4_2", "--solver", "daqp", "--horizon", "1", "--set", "v_f0=14,30"]
    args += ["--out", str(tmp_path)]
    assert main(args) == 0
    capsys.readouterr()
    victim = sorted((tmp_path / "cases").glob("*.json"))[0].stem
    flip_a_byte(tmp_path / "cases" / f"{victim}.parquet")
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "sweep: 2 cases (1 computed, 1 skipped, 0 failed)" in out
    assert f"sweep: 1 corrupt case(s) recomputed: {victim[:12]}: the .parquet does not match its sha256" in out


def test_a_corrupt_case_outside_the_plan_is_left_out_of_the_index(tmp_path):
    cases = small_plan()
    run_sweep(cases, tmp_path, executor="serial")
    edit_summary(tmp_path / "cases" / f"{cases[0].key}.json")
    r = run_sweep(cases[1:], tmp_path, executor="serial")  # cases[0] is not planned now
    assert r.corrupt == [] and [k for k, _ in r.excluded] == [cases[0].key]
    assert list(r.index["key"]) == [cases[1].key]
    assert json.loads((tmp_path / "run.json").read_text())["excluded_corrupt"][0]["key"] == cases[0].key


def test_the_json_holds_the_hashes(tmp_path):
    import hashlib

    cases = small_plan()
    run_sweep(cases[:1], tmp_path, executor="serial")
    key = cases[0].key
    doc = json.loads((tmp_path / "cases" / f"{key}.json").read_text())
    parquet = (tmp_path / "cases" / f"{key}.parquet").read_bytes()
    assert doc["format"] == 2 and doc["outputs"]["parquet"] == hashlib.sha256(parquet).hexdigest()
    assert len(doc["digest"]) == 64


def test_the_key_holds_pandas_pyarrow_and_numba_versions():
    from dataclasses import replace
    from importlib.metadata import version

    base = small_plan()[0]
    assert {"pandas", "pyarrow", "numba"} <= set(KEY_DISTRIBUTIONS)
    for dist in ("pandas", "pyarrow", "numba"):
        assert base.versions[dist] == version(dist)
        assert replace(base, versions={**base.versions, dist: "0.0"}).key != base.key


# -- scenario files: nesting, and loaded once (issue 19) -----------------------------------------
@pytest.mark.parametrize("depth", [40, 5000])
def test_a_deeply_nested_file_is_a_one_line_error(tmp_path, capsys, depth):
    path = tmp_path / "deep.toml"
    path.write_text(HEAD + "[method_params.pt_zcbf]\nw1 = " + "[" * depth + "1" + "]" * depth + "\n")
    with pytest.raises(ScenarioFileError, match="nested"):
        scenario_toml.load_scenario(path)
    assert main(["sweep", "--scenario", str(path), "--solver", "daqp", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nested" in err and str(path) in err
    assert not (tmp_path / "o").exists()


def test_a_file_is_loaded_once_per_process_and_its_cases_built_once(tmp_path, monkeypatch):
    path = random_file(tmp_path, 12)
    loads, builds = [], []
    real_load, real_call = scenario_toml.load_scenario, scenario_toml._Factory.__call__
    monkeypatch.setattr(sweep_cases, "_LOADED", {})
    monkeypatch.setattr(scenario_toml, "load_scenario", lambda *a, **k: loads.append(a[0]) or real_load(*a, **k))

    def build(self, params):
        builds.append(params["x0_index"])
        return real_call(self, params)

    monkeypatch.setattr(scenario_toml._Factory, "__call__", build)
    cases = plan_sweep(str(path), "pt_zcbf", "daqp")
    assert len(cases) == 12 and len(loads) == 1
    assert len(builds) == 2  # the file's check and the plan's validation: one case each
    assert [c.label for c in cases] == [f"x0_index={i}" for i in range(12)]
    r = run_sweep(cases, tmp_path / "out", executor="serial")
    assert r.computed == 12 and len(loads) == 1  # the workers' loads hit the cache
    assert len(builds) == 2 + 12  # one case built per computed case, never the whole file
    path.write_text(path.read_text().replace("seed = 1", "seed = 2"))  # an edited file is loaded again
    assert plan_sweep(str(path), "pt_zcbf", "daqp")[0].key not in {c.key for c in cases} and len(loads) == 2


def test_an_x0_file_sweep_plans_what_building_every_case_gives(tmp_path):
    from ptzcbf_bench.engine.run import run_case

    path = random_file(tmp_path, 3)
    sc = scenario_toml.load_scenario(path)
    planned = plan_sweep(str(path), "pt_zcbf", "daqp", grid={"C_delta": [10, 40]})
    assert len(planned) == 6 and len({c.key for c in planned}) == 6
    built = [c for cd in (10.0, 40.0) for c in sc.cases({"C_delta": cd})]
    assert [c.params for c in planned] == [{k: float(v) for k, v in c.params.items()} for c in built]
    assert [c.label for c in planned] == [f"{c.label},C_delta={c.params['C_delta']:g}" for c in built]
    r = run_sweep(planned[:2], tmp_path / "out", executor="serial")
    frame = run_case(built[1], "pt_zcbf", "daqp").to_frame().drop(columns=["solve_time_s", "build_time_s"])
    buf = io.BytesIO()
    frame.to_parquet(buf, index=False)  # what model.io.write_table writes
    assert (r.out / "cases" / f"{planned[1].key}.parquet").read_bytes() == buf.getvalue()


# -- Dask over TLS: the --tls-* options (no certificates are generated here: the configuration is checked)
def test_tls_options_become_dask_configuration(tmp_path):
    import argparse

    import dask

    from ptzcbf_bench.cli.sweep import _tls

    ca, cert, key = (tmp_path / n for n in ("ca.pem", "cert.pem", "key.pem"))
    for f in (ca, cert, key):
        f.write_text("-----BEGIN CERTIFICATE-----\n")
    args = argparse.Namespace(scheduler="tls://host:8786", tls_ca_file=str(ca), tls_cert=str(cert), tls_key=str(key))
    with _tls(args):
        assert dask.config.get("distributed.comm.tls.ca-file") == str(ca.resolve())
        assert dask.config.get("distributed.comm.tls.client.cert") == str(cert.resolve())
        assert dask.config.get("distributed.comm.tls.client.key") == str(key.resolve())
    assert dask.config.get("distributed.comm.tls.client.cert", None) != str(cert.resolve())  # only for the run


@pytest.mark.parametrize(
    ("scheduler", "which", "needle"),
    [
        ("tcp://host:8786", "ca", "go with --scheduler tls://"),
        ("tls://host:8786", "missing", "no such file"),
        ("tls://host:8786", "cert-only", "together"),
    ],
)
def test_bad_tls_options_are_one_line_errors(tmp_path, capsys, scheduler, which, needle):
    from ptzcbf_bench.cli import main

    ca = tmp_path / "ca.pem"
    ca.write_text("x")
    extra = {
        "ca": ["--tls-ca-file", str(ca)],
        "missing": ["--tls-ca-file", str(tmp_path / "nope.pem")],
        "cert-only": ["--tls-ca-file", str(ca), "--tls-cert", str(ca)],
    }[which]
    out = tmp_path / "out"
    argv = ["sweep", "--scenario", "acc_seed_4_2", "--solver", "quadprog", "--set", "v_f0=30", "--horizon", "1"]
    code = main([*argv, "--executor", "dask", "--scheduler", scheduler, *extra, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("fails_at", [".parquet", ".json"])
def test_a_full_disk_leaves_no_orphan_case_file_and_one_line(tmp_path, monkeypatch, capsys, fails_at):
    """ENOSPC while a case's files are written: status 2, one line, no ``.times.parquet`` without its ``.json``."""
    import errno
    import os

    from ptzcbf_bench.sweep import files as sweep_files

    real = sweep_files._replace_into

    def full(path, write):
        if path.name.endswith(fails_at) and not path.name.endswith(".times.parquet"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, write)

    monkeypatch.setattr(sweep_files, "_replace_into", full)
    out = tmp_path / "o"
    argv = ["sweep", "--scenario", str(random_file(tmp_path, 3)), "--solver", "daqp", "--executor", "serial"]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "No space left on device" in err and len(err.splitlines()) == 1, err
    left = sorted(p.name for p in (out / "cases").iterdir()) if (out / "cases").exists() else []
    jsons = {n[: -len(".json")] for n in left if n.endswith(".json")}
    orphans = [n for n in left if n.endswith(".parquet") and n.split(".")[0] not in jsons]
    assert orphans == [], left
    monkeypatch.setattr(sweep_files, "_replace_into", real)  # the disk has room again: the sweep resumes
    assert main([*argv, "--out", str(out)]) == 0
    assert len(list((out / "cases").glob("*.json"))) == 3
