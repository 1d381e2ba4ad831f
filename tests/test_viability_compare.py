"""Methods compared over the viable part of the initial set (issue 29): shares, Clopper-Pearson bounds, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import binomtest

from ptzcbf_bench.viability import ViabilitySettings
from ptzcbf_bench.viability.compare import clopper_pearson, compare_methods, format_table

COARSE = ViabilitySettings(grid=(21, 6, 41))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PTZCBF_BENCH_VIABILITY_DIR", str(tmp_path / "cache"))


@pytest.mark.parametrize(("k", "n"), [(0, 10), (3, 10), (10, 10), (57, 200)])
def test_clopper_pearson_matches_scipy(k, n):
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    assert np.allclose(clopper_pearson(k, n), (ci.low, ci.high), atol=1e-12)


@pytest.mark.slow
def test_compare_keeps_only_viable_starts_and_grades_each_method(cache):
    res = compare_methods("acc_seed_4_2", ["clf_cbf", "pt_zcbf"], samples=12, seed=1, settings=COARSE)
    starts = res["starts"]
    assert starts["drawn"] == 12 and starts["avoidable"] + starts["undecided"] + starts["unavoidable"] == 12
    assert starts["avoidable"] == 12  # the seed's set (v_f0 in [14, 30], D0 = 150) is viable throughout
    clf, pt = res["methods"]["clf_cbf"], res["methods"]["pt_zcbf"]
    assert clf["viable_starts"] == 12 and clf["kept_safe"] == 12 and clf["ci95"][1] == 1.0
    # pt_zcbf (s_bar = -10) leaves S_s by about 0.3 m behind the 10 m/s leader from every start (Sec. 4.2)
    assert pt["kept_safe"] == 0 and 0.2 < pt["median_max_h_s"] < 0.6 and pt["ci95"][0] == 0.0
    table = format_table([res])
    assert "| acc_seed_4_2 | clf_cbf | 12 | 12 | 100.0% (73.5% .. 100.0%) |" in table


@pytest.mark.slow
def test_viability_cli_compare(tmp_path, cache, capsys):
    from ptzcbf_bench.cli import main

    out = tmp_path / "out"
    argv = ["viability", "--scenario", "acc_seed_4_2", "--grid", "21,6,41", "--compare", "--method", "clf_cbf"]
    assert main([*argv, "--samples", "10", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| acc_seed_4_2 | clf_cbf | 10 | 10 |" in text
    record = json.loads((out / "viability.json").read_text())
    assert record["compare"]["methods"]["clf_cbf"]["share_kept_safe"] == 1.0
    assert (out / "compare.md").exists()
    # pt_zcbf leaves S_s from every start: its unsafe starts are overlaid on a second slice
    assert main([*argv[:-2], "--method", "pt_zcbf", "--samples", "6", "--out", str(out)]) == 0
    record = json.loads((out / "viability.json").read_text())
    assert len(record["compare"]["methods"]["pt_zcbf"]["unsafe_starts"]) == 6
    assert record["slices"][1]["overlay"] == ["pt_zcbf: unsafe starts"]
    assert (out / record["slices"][1]["file"]).stat().st_size > 10_000
