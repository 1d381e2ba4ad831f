"""``python -m ptzcbf_bench.engine.warmup`` (run by ``.ci/setup``): the runs it makes take the engines they warm."""

from __future__ import annotations

from ptzcbf_bench.engine.warmup import warm


def test_the_warm_up_runs_the_compiled_loop_for_gi_and_the_generic_loop_for_quadprog():
    runs = dict(warm())
    assert runs.keys() == {
        "acc_seed_4_2 pt_zcbf --solver gi: compiled",
        "acc_seed_4_2 pt_zcbf --solver quadprog: generic",
        "acc_seed_4_2 pt_zcbf batch of 2",
    }
    assert all(seconds >= 0.0 for seconds in runs.values())
