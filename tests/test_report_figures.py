"""The report's newer parts: certified regions with sampled counterexamples, findings and bounds, qpbenchmark tables."""

from __future__ import annotations

import base64
import io
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from ptzcbf_bench.report import build_report
from ptzcbf_bench.report.certify import certify_figure, sampled_points
from ptzcbf_bench.report.load import load_results
from ptzcbf_bench.report.qpbenchmark import qpbenchmark_tables
from ptzcbf_bench.report.verdicts import bound_line, one_line
from ptzcbf_bench.reproduce import reproduce

NAMES = ["v_f", "v_l", "D"]
REGION = {"names": NAMES, "lower": [0.0, 0.0, 0.0], "upper": [40.0, 40.0, 200.0]}
SAMPLE = [30.0, 2.0, 60.0]  # a sampled counterexample, inside the refuted box below
FINDING = [35.0, 1.0, 70.0]  # a second finding's counterexample


def certify_verdict(prop: str = "control_sharing", verdict: str = "fails") -> dict[str, Any]:
    """A certify record as ``ptzcbf-bench verify --certify`` writes it (``statistics.certify``)."""
    block = {
        "mode": "certify",
        "region": REGION,
        "min_width": 1 / 32,
        "budget_s": 2.0,
        "elapsed_s": 1.2,
        "budget_exhausted": False,
        "boxes": 120,
        "counts": {"proved": 60, "vacuous": 40, "refuted": 12, "undecided": 8},
        "proved_fraction": 0.7,
        "refuted_fraction": 0.25,
        "undecided_fraction": 0.05,
        "decided_fraction": 0.95,
        "refuted_boxes": [[[20.0, 0.0, 40.0], [40.0, 10.0, 80.0]]],
        "undecided_boxes": [[[10.0, 0.0, 20.0], [20.0, 10.0, 40.0]], [[1.0, 2.0], [3.0, 4.0]]],  # 2nd malformed
        "witnesses": [{"state": [36.0, 4.0, 66.0], "value": 3.2}],
        "arithmetic": "python-flint arb balls",
    }
    return {
        "method": "pt_zcbf",
        "scenario": "acc_seed_4_2",
        "property": prop,
        "verdict": verdict,
        "cause": "Assumption 2 is refuted on 1 box",
        "counterexample": {"state": [36.0, 4.0, 66.0], "state_names": NAMES, "quantity": "r*", "value": 3.2},
        "statistics": {"certify": block},
    }


def sampled_verdict() -> dict[str, Any]:
    """The non-certify control_sharing verdict: a sampled counterexample, two findings and a bound."""
    cex = {"state": SAMPLE, "state_names": NAMES, "quantity": "r*", "value": 0.5, "threshold": 0.0}
    return {
        "method": "clf_cbf",  # another method: control_sharing is about the system and spec only
        "scenario": "acc_seed_4_2",
        "property": "control_sharing",
        "verdict": "fails",
        "cause": "Assumption 2 fails here",
        "counterexample": cex,
        "findings": [
            {"signature": "input bound active", "cause": "Assumption 2 fails here", "count": 29,
             "counterexample": cex, "reproduce": "ptzcbf-bench verify --property control_sharing --seed 1"},
            {"signature": "rows <b>x</b>", "cause": "another cause", "count": 2,
             "counterexample": {"state": FINDING, "state_names": NAMES, "time": 1.5}, "reproduce": ""},
        ],
        "statistics": {"examples": 40, "failures": 29},
    }  # fmt: skip


def bounded_verdict() -> dict[str, Any]:
    return {
        "method": "pt_zcbf",
        "scenario": "acc_seed_4_2",
        "property": "forward_invariance",
        "verdict": "holds",
        "statistics": {"examples": 300, "bound": {"n": 300, "violations": 0, "upper": 0.00994, "confidence": 0.95}},
    }


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("figures")
    reproduce(
        root, methods=["pt_zcbf"], scenarios=["acc_seed_4_2"], overrides={"v_f0": 30.0, "horizon": 2.0, "dt": 0.05}
    )
    verdicts = [sampled_verdict(), bounded_verdict()]
    (root / "verdicts.json").write_text(json.dumps({"meta": {"profile": "ci"}, "verdicts": verdicts}))
    na = {**certify_verdict("qp_feasible", "not_applicable"), "statistics": {}, "counterexample": None, "cause": ""}
    certify = [certify_verdict(), {**na, "message": "rows cannot be evaluated on intervals"}]
    (root / "certify.json").write_text(json.dumps({"meta": {"profile": "ci"}, "verdicts": certify}))
    return root


def _colours(uri: str) -> np.ndarray:
    from PIL import Image

    assert uri.startswith("data:image/png;base64,")
    with Image.open(io.BytesIO(base64.b64decode(uri.split(",", 1)[1]))) as img:
        return np.asarray(img.convert("RGB")).reshape(-1, 3)


def _has(pixels: np.ndarray, hex_colour: str, tol: int = 12) -> bool:
    rgb = np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)])
    return bool((np.abs(pixels.astype(int) - rgb).max(axis=1) <= tol).any())


def test_certify_figure_draws_regions_and_samples():
    block = certify_verdict()["statistics"]["certify"]
    pixels = _colours(certify_figure(block, [dict(zip(NAMES, SAMPLE))], title="control_sharing") or "")
    for colour in ("#cfe9d6", "#d64545", "#f2c14e", "#2857b8"):  # proved, refuted, undecided, the sample
        assert _has(pixels, colour), colour
    flat = {**block, "region": {"names": ["x", "y"], "lower": [0.0, 1.0], "upper": [1.0, 1.0]}}
    assert certify_figure(flat, [], title="t") is None  # one varying coordinate: no 2-D view


def test_sampled_counterexamples_come_from_the_non_certify_verdicts(results):
    res = load_results(results)
    assert res.certify is not None and len(res.certify) == 2
    points = sampled_points(res, res.certify[0])
    assert points == [dict(zip(NAMES, SAMPLE)), {**dict(zip(NAMES, FINDING)), "t": 1.5}]
    qp = {**res.certify[0], "property": "qp_feasible"}
    assert sampled_points(res, qp) == []  # a method's claim: only its own samples


def test_report_shows_certified_regions_findings_and_bounds(results):
    html_path = build_report(results, results / "figures.html")
    html = html_path.read_text()
    section = html[html.index('id="certified-regions"') : html.index('id="closed-loop"')]
    assert section.count("<img") == 1  # the not_applicable verdict has no region to draw
    text = re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", section))
    assert "decided / proved / refuted / undecided 95 % / 70 % / 25 % / 5 %" in text
    assert "sampled counterexamples drawn 2" in text and "v_f in [0, 40]" in text
    assert 'id="certify-2"' in section and "not applicable" in text and "cannot be evaluated on intervals" in text
    verdicts = html[html.index('id="verdicts"') : html.index('id="certified-regions"')]
    assert verdicts.count('<ul class="found">') == 1 and verdicts.count("<li>") == 2
    assert "rows &lt;b&gt;x&lt;/b&gt;" in verdicts  # a signature is text
    assert "at v_f = 35, v_l = 1, D = 70, t = 1.5" in re.sub(r"<[^>]+>", "", verdicts)
    assert "ptzcbf-bench verify --property control_sharing --seed 1" in verdicts
    assert "no counterexample in 300 runs; P(violation) &lt;= 0.00994 (95%)" in html


def test_bound_in_words():
    stats = bounded_verdict()["statistics"]
    assert bound_line(stats) == "no counterexample in 300 runs; P(violation) <= 0.00994 (95%)"
    assert (
        bound_line({"bound": {"n": 50, "violations": 2, "upper": 0.13}})
        == "2 violations in 50 runs; P(violation) <= 0.13"
    )
    assert bound_line({}) == "" and bound_line({"bound": {"n": "x"}}) == ""
    assert one_line({**bounded_verdict(), "stats": stats}).startswith("no counterexample in 300 runs")


def test_qpbenchmark_tables_per_solver_and_settings():
    rows = []
    for solver, ws in (("osqp", "off"), ("quadprog", "n/a")):
        for settings, rate in (("default", 1.0), ("high_accuracy", 0.9)):
            rows.append({"tier": "native", "config": f"{solver}/{settings}", "solver": solver, "inner": None,
                         "settings": settings, "warm_start": ws, "scaling": "none", "qpb_profile": settings, "n": 60,
                         "success_rate": rate, "correct_status_rate": 1.0, "runtime_sgm_s": 2e-5,
                         "runtime_ratio": 1.5 if solver == "osqp" else 1.0, "primal_ratio": 1.0, "dual_ratio": 1.0,
                         "gap_ratio": 1.0, "tol_primal": 1e-9, "tol_dual": 1e-9, "tol_gap": 1e-9})  # fmt: skip
    out = qpbenchmark_tables(pd.DataFrame(rows))
    assert out is not None and out["n"] == 60
    titles = [t["title"] for t in out["tables"]]
    assert titles[:2] == ["qpb success [%]", "qpb correct status [%]"] and len(titles) == 6
    success = out["tables"][0]
    assert success["header"] == ["solver", "default", "high_accuracy"]
    assert [[c["text"] for c in r] for r in success["rows"]] == [
        ["osqp (warm start off)", "100.0", "90.0"],
        ["quadprog", "100.0", "90.0"],
    ]
    assert success["rows"][0][2]["cls"] == "bad" and success["rows"][0][1]["cls"] == ""
    time_row = out["tables"][2]["rows"][0]
    assert time_row[1]["text"] == "1.5 (20 µs)"
    assert qpbenchmark_tables(None) is None and qpbenchmark_tables(pd.DataFrame()) is None


def test_report_of_a_bench_folder_with_qpbenchmark_metrics(tmp_path):
    from ptzcbf_bench.cli import main

    out = tmp_path / "bench"
    replay = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "acc_seed_small.npz"
    argv = ["bench", "--replay", str(replay), "--out", str(out), "--solvers", "quadprog,daqp", "-q"]
    argv += ["--settings", "default,high_accuracy", "--tiers", "native", "--warm-start", "off"]
    assert main([*argv, "--limit", "20", "--warmup", "2", "--repeat", "1"]) == 0
    assert (out / "qpbenchmark.csv").is_file()
    html = build_report(out, tmp_path / "b.html").read_text()
    part = html[html.index('id="qpbenchmark"') :]
    text = re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", part))
    assert "qpb success [%] " in text and "solver default high_accuracy" in text
    assert "quadprog" in text and "daqp (warm start off)" in text and "(20 problems)" in text


@pytest.mark.e2e
def test_reproduce_certifies_the_seed_scenario(tmp_path):
    from ptzcbf_bench.model.registry import registry
    from ptzcbf_bench.reproduce import CERTIFY, _write_certify
    from ptzcbf_bench.verify.verdict import read_verdicts

    _write_certify(tmp_path, ["pt_zcbf"], ["acc_seed_4_2"], "quadprog", "ci", reg=registry(), command="t", resume=True)
    meta, vs = read_verdicts(tmp_path / "certify.json")
    assert [v.property for v in vs] == list(CERTIFY) and meta["method"] == "pt_zcbf"
    sharing = vs[0]
    assert sharing.verdict == "fails" and sharing.certify is not None
    assert sharing.certify["refuted_boxes"] and sharing.certify["decided_fraction"] > 0.99
    stamp = (tmp_path / "certify.json").stat().st_mtime_ns
    _write_certify(tmp_path, ["pt_zcbf"], ["acc_seed_4_2"], "quadprog", "ci", reg=registry(), command="t", resume=True)
    assert (tmp_path / "certify.json").stat().st_mtime_ns == stamp  # resume keeps the same setup's file
    block = sharing.certify
    uri = certify_figure(block, [], title="control_sharing")
    assert uri is not None and _has(_colours(uri), "#d64545")
