"""``ptzcbf-bench viability``: the share, the key, the JSON and the slice; errors are one line, exit 2."""

from __future__ import annotations

import json

import pytest

from ptzcbf_bench.cli import main


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PTZCBF_BENCH_VIABILITY_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_viability_writes_json_and_slice_and_reuses_the_cache(tmp_path, cache, capsys):
    out = tmp_path / "out"
    argv = ["viability", "--scenario", "acc_seed_4_2", "--grid", "21,6,41", "--out", str(out)]
    assert main(argv) == 0
    first = capsys.readouterr().out
    assert "of S_s is viable" in first and "cache key:" in first and "computed in" in first
    assert "closed-form envelope: agrees on" in first
    record = json.loads((out / "viability.json").read_text())
    assert record["grid"] == [21, 6, 41]
    assert 0.8 < record["share_of_safe_set"]["viable"] < 0.92
    assert record["envelope"]["agree"] >= 0.99 and record["envelope"]["disagree_outside_band"] == 0
    assert (out / record["slices"][0]["file"]).stat().st_size > 10_000
    assert record["slices"][0]["axes"] == ["v_f", "D"] and record["slices"][0]["at"] == {"v_l": 10.0}
    assert main([*argv, "--slice", "v_l,D", "--at", "v_f=25"]) == 0
    second = capsys.readouterr().out
    assert "from the cache" in second and record["key"] in second
    assert (out / "slice_v_l_D.png").exists()


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--box", "D=5"], "expected NAME=LO:HI"),
        (["--box", "speed=0:1"], "not a state"),
        (["--grid", "3,3,3"], "at least 5 nodes"),
        (["--grid", "9,9"], "expected 3 sizes"),
        (["--slice", "v_f,v_f"], "two different states"),
    ],
)
def test_bad_arguments_are_one_line_exit_2(tmp_path, cache, capsys, extra, words):
    argv = ["viability", "--scenario", "acc_seed_4_2", "--grid", "9,5,9", *extra, "--out", str(tmp_path / "o")]
    if extra[0] == "--grid":
        argv = ["viability", "--scenario", "acc_seed_4_2", *extra, "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1
