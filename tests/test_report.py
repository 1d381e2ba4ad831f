"""The HTML report: its sections, escaping, self-containedness, the CLI, and a real headless browser."""

from __future__ import annotations

import base64
import io
import json
import shutil
import subprocess
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from ptzcbf_bench.cli import main
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.report import build_report
from ptzcbf_bench.reproduce import reproduce

EVIL = "<script>"  # a method name from a plugin; must render as text
EVIL_VERDICT = "<script>alert(1)</script>"
SECTIONS = {"summary", "verdicts", "closed-loop", "bench", "figures", "limitations", "setup"}
ORDER = ["summary", "verdicts", "closed-loop", "bench", "figures", "limitations", "setup"]  # what is read first, first
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _add_evil_method(root: Path) -> None:
    """A second method named ``<script>`` (copied from pt_zcbf, with one slack ``delta`` instead of two)."""
    src = root / "acc_seed_4_2" / "pt_zcbf" / "trajectories.parquet"
    df = pd.read_parquet(src).drop(columns=["delta2"]).rename(columns={"delta1": "delta"})
    df["u"] *= 0.9
    (root / "acc_seed_4_2" / EVIL).mkdir()
    df.to_parquet(root / "acc_seed_4_2" / EVIL / "trajectories.parquet", index=False)
    summary = pd.read_csv(root / "summary.csv")
    extra = summary[(summary["scenario"] == "acc_seed_4_2") & (summary["method"] == "pt_zcbf")].copy()
    extra["method"] = EVIL
    extra["n_failures"] = 2
    pd.concat([summary, extra], ignore_index=True).to_csv(root / "summary.csv", index=False)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["methods"].append(EVIL)
    manifest["scenario_info"]["acc_seed_4_2"]["methods"][EVIL] = {
        "params": {"method": EVIL, "gain": "<b>bold</b>"},
        "solver": {"name": "quadprog", "settings": {"<i>": 1}},
    }
    (root / "manifest.json").write_text(json.dumps(manifest))


def _write_verdicts(root: Path) -> None:
    cex = {"state": [30.0, 10.0, 150.0], "time": 5.0, "parameters": {"v_f0": 30.0}, "quantity": "h_g"}
    verdicts = [
        {
            "method": "pt_zcbf",
            "scenario": "acc_seed_4_2",
            "property": "forward_invariance",
            "verdict": "holds",
            "counterexample": None,
            "cause": "",
            "seed": 1,
            "stats": {
                "examples": 17,
                "worst_margin": 0.5,
                "worst": {"quantity": "max_t h_s", "value": -0.5, "threshold": 1e-6},
                "bound": {"n": 300, "violations": 0, "upper": 0.00994, "confidence": 0.95},
            },
            "elapsed_s": 0.1,
        },
        {
            "method": "pt_zcbf",
            "scenario": "acc_seed_4_2",
            "property": "convergence_by_T",
            "verdict": "fails",
            "counterexample": {**cex, "value": 0.2, "margin": -0.19},
            "cause": "h_g(T) above the goal band",
            "findings": [
                {
                    "signature": "stability row off",
                    "cause": "h_g(T) above the goal band",
                    "count": 3,
                    "counterexample": {**cex, "state_names": ["v_f", "v_l", "D"]},
                    "reproduce": "ptzcbf-bench verify --method pt_zcbf --property convergence_by_T --seed 3",
                },
                {"signature": EVIL_VERDICT, "cause": "a second cause", "count": 1, "counterexample": None},
            ],
            "seed": 3,
            "stats": {"examples": 17, "worst_margin": -0.19},
            "elapsed_s": 0.2,
            "an_extra_key": [1, 2],
        },
        {
            "method": EVIL_VERDICT,
            "scenario": "acc_seed_4_2",
            "property": "slack_sign",
            "verdict": "fails",
            "counterexample": {"state": [20.0, 10.0, 90.0], "time": 1.0, "quantity": "delta1", "value": 3.0},
            "cause": "delta1 > 0 at <b>this</b> state",
        },
        {  # the verifier's own spelling: "statistics", "threshold"/"excess", "state_names", "NaN" as a string
            "method": "pt_zcbf",
            "scenario": "acc_seed_4_3",
            "property": "input_bounds",
            "verdict": "fails",
            "claim": "A_u u <= b_u + tol at every step",
            "reproduce": "ptzcbf-bench verify --method pt_zcbf --seed 7",
            "counterexample": {
                "kind": "run",
                "state": [25.0, 10.0, 100.0],
                "state_names": ["v_f", "v_l", "D"],
                "time": 2.0,
                "parameters": {"C_delta": 40.0, "x0": [30.0, 10.0, 150.0]},
                "quantity": "max_t u",
                "value": 4100.0,
                "threshold": 4046.6,
                "excess": "NaN",
                "details": {"rows": ["input_upper"]},
            },
            "cause": "the input bound is exceeded",
            "statistics": {"examples": 9, "failures": 1, "worst_margin": "-Infinity"},
        },
        {
            "method": "pt_zcbf",
            "scenario": "acc_seed_4_3",
            "property": "control_sharing",
            "verdict": "not_applicable",
            "message": "no box input set",
        },
        {"method": "pt_zcbf", "scenario": None, "property": "kkt_residuals", "verdict": "error", "cause": "boom"},
        {"method": "pt_zcbf", "scenario": "acc_seed_4_3", "property": "forward_invariance", "verdict": "weird"},
    ]
    meta = {"command": "ptzcbf-bench verify", "seed": 0}
    (root / "verdicts.json").write_text(json.dumps({"meta": meta, "verdicts": verdicts}))
    region = {"names": ["v_f", "v_l", "D"], "lower": [0.0, 0.0, 0.0], "upper": [52.0, 20.0, 300.0]}
    block = {
        "region": region, "boxes": 9, "counts": {"proved": 5, "refuted": 2, "undecided": 2}, "decided_fraction": 0.9,
        "refuted_boxes": [[[26.0, 0.0, 0.0], [52.0, 10.0, 150.0]]],
        "undecided_boxes": [[[13.0, 0.0, 0.0], [26.0, 5.0, 75.0]]],
        "witnesses": [{"state": [39.0, 5.0, 70.98]}], "elapsed_s": 0.5, "budget_s": 3.0,
    }  # fmt: skip
    certify = {"method": "pt_zcbf", "scenario": "acc_seed_4_2", "property": "control_sharing", "verdict": "fails",
               "cause": "Assumption 2 fails on whole boxes", "statistics": {"certify": block}}  # fmt: skip
    (root / "certify.json").write_text(json.dumps({"meta": meta, "verdicts": [certify]}))


def _write_bench(root: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bench = root / "bench"
    bench.mkdir()
    rows = []
    for solver, fails in (("quadprog", 0), ("osqp", 3)):
        for tier in ("seed", "random"):
            rows.append(
                {
                    "solver": solver,
                    "settings": "default",
                    "tier": tier,
                    "n": 100,
                    "success_rate": 1 - fails / 100,
                    "correct_status_rate": 1.0,
                    "time_median_us": 12.5,
                    "time_p90_us": 20.0,
                    "time_p99_us": 40.0,
                    "time_max_us": 90.0,
                    "sgm_time_us": 13.0,
                    "failures": fails,
                    "an_extra_column": "x",
                }
            )
    pd.DataFrame(rows).to_csv(bench / "summary.csv", index=False)
    qpb = [
        {"tier": "native", "solver": s, "settings": p, "warm_start": "n/a", "scaling": "none", "n": 100,
         "success_rate": r, "correct_status_rate": 1.0, "runtime_sgm_s": 1e-5, "runtime_ratio": 1.0 + r,
         "primal_ratio": 1.0, "dual_ratio": 1.0, "gap_ratio": 1.0}
        for s, r in (("quadprog", 1.0), ("<i>osqp</i>", 0.97)) for p in ("default", "high_accuracy")
    ]  # fmt: skip
    pd.DataFrame(qpb).to_csv(bench / "qpbenchmark.csv", index=False)
    (bench / "meta.json").write_text(json.dumps({"cpu": "Test CPU 9000", "repeats": 5}))
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0, 1], [0, 1])
    fig.savefig(bench / "perf_profile.png", dpi=50)
    plt.close(fig)


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("results")
    reproduce(root, methods=["pt_zcbf"], overrides={"horizon": 6.0, "dt": 0.02})
    assert (root / "report.html").is_file()  # reproduce ends by writing the seed study's report
    _add_evil_method(root)
    _write_verdicts(root)
    _write_bench(root)
    return root


@pytest.fixture(scope="module")
def report(results: Path) -> Path:
    return build_report(results, results / "full.html", title="test report")


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def test_reproduce_records_what_the_report_draws(results):
    manifest = json.loads((results / "manifest.json").read_text())
    for key in ("date", "cpu", "scenario_info"):
        assert manifest[key]
    info = manifest["scenario_info"]["acc_seed_4_2"]
    assert info["T"] == 5.0 and info["extras"]["v_d"] == 22.0 and info["s_bar"] == -10.0
    assert info["input_upper"] == [pytest.approx(0.25 * 1650 * 9.81)]
    assert [f["number"] for f in info["figures"]] == [2, 3, 4]
    assert info["methods"]["pt_zcbf"]["solver"]["name"] == "quadprog"


def test_report_has_every_section_and_is_self_contained(report):
    page = _parse(report)
    ids = {a.get("id") for _, a in page.tags}
    assert ids >= SECTIONS
    assert not [t for t, _ in page.tags if t in ("script", "link", "iframe", "object", "embed")]
    imgs = [a["src"] or "" for t, a in page.tags if t == "img"]
    assert len(imgs) >= 6  # 2 overlays, 3 method figures, counterexamples, the performance profile
    assert all(src.startswith("data:image/") for src in imgs)
    for _, attrs in page.tags:
        for key in ("src", "href"):
            value = attrs.get(key) or ""
            assert not value.startswith(("http://", "https://", "//")), value
    hrefs = [a["href"] or "" for t, a in page.tags if t == "a"]
    assert all(h.startswith("#") for h in hrefs)
    assert {h[1:] for h in hrefs} <= ids  # every in-page link lands
    html = report.read_text()
    assert "http://" not in html and "https://" not in html
    assert report.stat().st_size < 3_000_000


def test_names_from_plugins_are_escaped(report):
    html = report.read_text()
    page = _parse(report)
    text = "".join(page.text)
    assert EVIL in text and EVIL_VERDICT in text and "<b>bold</b>" in text
    assert "&lt;script&gt;" in html and "<b>bold</b>" not in html and "<b>this</b>" not in html
    assert html.count("<script") == 0


def test_setup_verdicts_comparison_bench_and_limitations(report, results):
    page = _parse(report)
    text = " ".join(" ".join(page.text).split())
    manifest = json.loads((results / "manifest.json").read_text())
    assert "command" in text and "platform" in text and manifest["platform"] in text
    assert manifest["cpu"] in text and manifest["date"] in text
    for dist, version in manifest["versions"].items():
        assert dist in text and version in text
    assert "paper Figs. 2, 3, 4" in text and "paper Figs. 5, 6, 7" in text
    # verdict matrix: every property a column, failures linked to their counterexample with a plot
    for prop in ("forward_invariance", "convergence_by_T", "slack_sign", "control_sharing", "kkt_residuals"):
        assert prop in text
    anchors = {a.get("id"): i for i, (_, a) in enumerate(page.tags) if a.get("id")}
    links = [a["href"] for t, a in page.tags if t == "a" and (a.get("href") or "").startswith("#cex-")]
    assert sorted(set(links)) == ["#cex-1", "#cex-2", "#cex-3"]
    start = anchors["cex-1"]
    assert any(t == "img" for t, _ in page.tags[start : anchors["cex-2"]])
    assert "h_g(T) above the goal band" in text and "v_f = 30" in text
    assert "ptzcbf-bench verify --method pt_zcbf --seed 7" in text
    assert "examples (states) 9" in text and "worst margin (states) -inf" in text
    assert "1/9 states" in text  # failed / tried, per property and method
    # closed-loop comparison, from summary.csv
    assert "converged by T = 5 s" in text and "max h_s [m]" in text
    # bench: tables per tier, the saved performance profile, meta
    assert "tier seed" in text and "tier random" in text and "Test CPU 9000" in text
    assert "performance profile (bench/perf_profile.png)" in text
    # known limitations: static and derived from these results
    assert "Claim convergence_by_T fails for method pt_zcbf on acc_seed_4_2" in text
    assert "Solver osqp: 6 failures" in text
    assert f"{EVIL} on acc_seed_4_2: " in text


def test_certified_regions_findings_bounds_and_qpbenchmark(report):
    html = report.read_text()
    verdicts = html[html.index('id="verdicts"') : html.index('id="closed-loop"')]
    assert 'id="certified-regions"' in verdicts and verdicts.count('alt="certified regions of control_sharing') == 1
    assert '<ul class="found">' in verdicts and "stability row off" in verdicts
    assert EVIL_VERDICT not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in verdicts  # a signature is text
    assert "no counterexample in 300 runs; P(violation) &lt;= 0.00994 (95%)" in verdicts
    bench = html[html.index('id="bench"') : html.index('id="figures"')]
    assert 'id="qpbenchmark"' in bench and "qpb success [%]" in bench and "&lt;i&gt;osqp&lt;/i&gt;" in bench
    assert '<td class="bad">97.0</td>' in bench


def test_minimal_results_folder_still_builds(tmp_path, results):
    shutil.copy(results / "summary.csv", tmp_path / "summary.csv")
    out = build_report(tmp_path, tmp_path / "r.html")  # no manifest, no trajectories, no verdicts: still a report
    text = " ".join(" ".join(_parse(out).text).split())
    assert "not recorded" in text and "No verdicts.json" in text
    assert "no saved trajectories" in text and "No bench/summary.csv" in text
    assert "Partial report" not in text


def test_an_unreadable_part_is_refused_or_named_on_the_first_screen(tmp_path, results):
    """Strict by default: a file that is there but cannot be read stops the report, naming it (issue 28)."""
    shutil.copy(results / "summary.csv", tmp_path / "summary.csv")
    (tmp_path / "verdicts.json").write_text("{not json")
    with pytest.raises(InvalidArgument, match=r"1 part cannot be read: verdicts\.json: .*--allow-partial"):
        build_report(tmp_path, tmp_path / "r.html")
    assert not (tmp_path / "r.html").exists()
    damaged: list[str] = []
    out = build_report(tmp_path, tmp_path / "r.html", allow_partial=True, damaged=damaged)
    assert len(damaged) == 1 and damaged[0].startswith("verdicts.json: ")
    html = out.read_text(encoding="utf-8")
    first_screen = html[html.index('<section id="summary">') : html.index("</section>")]
    text = " ".join(" ".join(_parse_text(first_screen)).split())
    assert "Partial report: 1 part of the results folder cannot be read" in text and "verdicts.json: " in text


def _parse_text(html: str) -> list[str]:
    page = _Page()
    page.feed(html)
    return page.text


def test_build_report_errors_name_the_argument(tmp_path, results):
    with pytest.raises(InvalidArgument, match="results_dir"):
        build_report(tmp_path / "nope", tmp_path / "r.html")
    with pytest.raises(InvalidArgument, match=r"results_dir.*summary\.csv"):
        build_report(tmp_path, tmp_path / "r.html")
    with pytest.raises(InvalidArgument, match="out_html"):
        build_report(results, tmp_path / "missing" / "r.html")
    with pytest.raises(InvalidArgument, match="out_html"):
        build_report(results, tmp_path / "r.txt")


def test_cli_report(tmp_path, results, capsys):
    small = tmp_path / "small"  # no trajectories: no figures to draw, so this stays quick
    small.mkdir()
    for name in ("summary.csv", "manifest.json", "verdicts.json"):
        shutil.copy(results / name, small / name)
    out = tmp_path / "NAME.html"
    assert main(["report", str(small), "-o", str(out), "--title", "cli <title>"]) == 0
    assert str(out) in capsys.readouterr().out
    assert "cli &lt;title&gt;" in out.read_text()
    assert main(["report", str(tmp_path / "nope"), "-o", str(out)]) == 2
    assert "RESULTS_DIR" in capsys.readouterr().err
    assert main(["report", str(tmp_path), "-o", str(out)]) == 2
    assert "summary.csv" in capsys.readouterr().err
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main(["report", str(results), "-o", str(blocker / "r.html")]) == 2
    err = capsys.readouterr().err
    assert "-o" in err and err.count("\n") == 1


def _text(path: Path) -> str:
    return " ".join(" ".join(_parse(path).text).split())


def _section_order(path: Path) -> list[str]:
    return [a["id"] or "" for t, a in _parse(path).tags if t == "section" and a.get("id")]


def test_summary_first_with_reasons_then_properties(report):
    assert _section_order(report) == ORDER
    html = report.read_text()
    summary = html[html.index('id="summary"') : html.index('id="verdicts"')]
    assert "<img" not in summary  # one screen of text: no figure before the verdicts
    # the matrix: a row per property, each verdict with its one-line reason, failures linked to the counterexample
    assert 'href="#prop-convergence_by_T"' in summary and "h_g(T) above the goal band" in summary
    assert 'href="#cex-1"' in summary and "no box input set" in summary
    # key findings per scenario, from summary.csv
    assert "acc_seed_4_2" in summary and "failed QP steps" in summary  # the copied method has failed steps
    # per property: the claim, failed / tried, the bound
    text = _text(report)
    assert "Checked: A_u u <= b_u + tol at every step" in text and "Bound: max_t h_s <= 1e-06" in text


def test_h_s_figures_have_a_zoom_near_zero(results):
    from ptzcbf_bench.report.figures import panels_for
    from ptzcbf_bench.report.load import load_results
    from ptzcbf_bench.report.plotting import zoom_limits

    res = load_results(results)
    info = res.scenarios["acc_seed_4_2"]
    df = res.trajectories("acc_seed_4_2", "pt_zcbf")
    zoomed = [p for p in panels_for(info, [df], info.s_bar) if p.zoom is not None]
    assert [p.column for p in zoomed] == ["h_s"] and zoomed[0].zoom == (-5.0, 1.0)
    import numpy as np

    assert zoom_limits((-5.0, 1.0), [np.array([-120.0, -3.0])]) == (-5.0, 1.0)
    lo, hi = zoom_limits((-5.0, 1.0), [np.array([-120.0, 2.5, np.nan])])
    assert lo == -5.0 and hi > 2.5  # widened so that a large excess stays in view


def test_reproduce_with_a_single_run_per_scenario(tmp_path):
    from PIL import Image

    out = tmp_path / "one"
    table = reproduce(
        out, methods=["pt_zcbf"], scenarios=["acc_seed_4_2"], overrides={"v_f0": 30.0, "horizon": 2.0, "dt": 0.05}
    )
    assert len(table) == 1 and (out / "manifest.json").is_file() and (out / "report.html").is_file()
    folder = out / "acc_seed_4_2" / "pt_zcbf"
    with Image.open(folder / "fig3_h_s.png") as hs, Image.open(folder / "fig2_tracking.png") as vf:
        assert hs.size[0] > 1.4 * vf.size[0]  # h_s has a second panel, zoomed near h_s = 0


def test_report_of_a_bench_folder(tmp_path, capsys):
    out = tmp_path / "bench"
    replay = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "acc_seed_small.npz"
    argv = ["bench", "--replay", str(replay), "--out", str(out), "--solvers", "quadprog,daqp"]
    argv += ["--settings", "default", "--tiers", "native", "--warm-start", "off", "--limit", "30", "--warmup", "2"]
    assert main(argv) == 0
    html = tmp_path / "bench.html"
    assert main(["report", str(out), "-o", str(html)]) == 0
    capsys.readouterr()
    text = _text(html)
    assert "from a bench folder" in text and "solver benchmark: 2 solver configurations" in text
    assert "closed-loop run" not in text and "No bench/summary.csv" not in text
    assert "quadprog/default" in text and "Fastest with every QP solved correctly" in text
    n_columns = len(pd.read_csv(out / "summary.csv", nrows=0).columns)
    assert "performance profile (perf_profile.png)" in text and f"every column ({n_columns})" in text
    assert _section_order(html) == ["summary", "bench", "limitations", "setup"]
    meta = json.loads((out / "meta.json").read_text())
    assert meta["machine"]["cpu_model"] in text


def test_report_of_a_sweep_folder(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["sweep", "--scenario", "acc_seed_4_2", "--solver", "quadprog", "--set", "v_f0=14,30"]
    assert main([*argv, "--horizon", "2", "--dt", "0.05", "--out", str(out)]) == 0
    html = tmp_path / "sweep.html"
    assert main(["report", str(out), "-o", str(html)]) == 0
    capsys.readouterr()
    text = _text(html)
    assert "from a sweep folder" in text and "sweep: 1 method, 1 solver on 1 scenario, 2 closed-loop runs" in text
    assert "v_f0=14" in text and "v_f0=30" in text and "v_f0 over 2 cases" in text
    assert "T = 5 s" in text  # the scenario's spec, from the registry with the cases' parameters
    assert _section_order(html) == ["summary", "closed-loop", "figures", "limitations", "setup"]
    imgs = [a["src"] or "" for t, a in _parse(html).tags if t == "img"]
    assert len(imgs) == 2 and all(src.startswith("data:image/png") for src in imgs)  # overlay + the method's


def test_a_sweep_report_counts_methods_and_solvers_and_no_case_it_cannot_read(tmp_path, capsys):
    """1 method x 2 solvers is "1 method, 2 solvers"; a truncated case file stops the report (exit 2, named on
    stderr), and with --allow-partial no finding says "in every case" over it (issue 28)."""
    out = tmp_path / "sweep"
    argv = ["sweep", "--scenario", "acc_seed_4_2", "--solver", "quadprog,daqp", "--set", "v_f0=14,30"]
    assert main([*argv, "--horizon", "2", "--dt", "0.05", "--out", str(out)]) == 0
    html = tmp_path / "sweep.html"
    assert main(["report", str(out), "-o", str(html)]) == 0
    text = _text(html)
    assert "sweep: 1 method, 2 solvers on 1 scenario, 4 closed-loop runs" in text
    assert "Safe in every case: pt_zcbf / daqp, pt_zcbf / quadprog." in text
    victim = sorted(p for p in (out / "cases").glob("*.parquet") if not p.name.endswith(".times.parquet"))[0]
    victim.write_bytes(victim.read_bytes()[:200])
    html.unlink()
    capsys.readouterr()
    assert main(["report", str(out), "-o", str(html)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"cases/{victim.stem}: the .parquet does not match its sha256" in err
    assert not html.exists()
    assert main(["report", str(out), "-o", str(html), "--allow-partial"]) == 0
    assert "partial report: 1 part cannot be read" in capsys.readouterr().err
    text = _text(html)
    assert "Partial report: 1 part of the results folder cannot be read" in text and victim.stem in text
    assert "Safe in every case:" not in text and "Safe in every case read:" in text
    assert "(1 read, 1 unreadable)" in text and "3 closed-loop runs" in text


def test_cli_report_names_a_missing_input_folder(tmp_path, capsys):
    missing = tmp_path / "NONEXISTENT"
    assert main(["report", str(missing)]) == 2  # the default output lies inside it: still the input's fault
    err = capsys.readouterr().err
    assert "RESULTS_DIR" in err and "no such folder" in err and "-o/--output" not in err


# -- the report in a real headless browser, driven over the DevTools protocol ----------------------------------


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        if path := shutil.which(name):
            return path
    return None


class _DevTools:
    """A minimal DevTools-protocol client over one page's websocket."""

    def __init__(self, url: str) -> None:
        import websocket

        self.ws = websocket.create_connection(url, timeout=30, suppress_origin=True)
        self.next_id = 0
        self.events: list[dict[str, Any]] = []

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                assert "error" not in msg, msg
                return msg.get("result", {})
            self.events.append(msg)

    def wait_for(self, event: str, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not any(e.get("method") == event for e in self.events):
            assert time.monotonic() < deadline, f"no {event} within {timeout} s"
            self.events.append(json.loads(self.ws.recv()))

    def drain(self, seconds: float) -> None:
        import websocket

        self.ws.settimeout(seconds)
        try:
            while True:
                self.events.append(json.loads(self.ws.recv()))
        except websocket.WebSocketTimeoutException:
            pass
        finally:
            self.ws.settimeout(30)


def _page_websocket(profile: Path, proc: subprocess.Popen[bytes]) -> str:
    port_file = profile / "DevToolsActivePort"
    deadline = time.monotonic() + 30
    while not port_file.is_file() or not port_file.read_text().strip():
        assert proc.poll() is None, "chromium exited at start"
        assert time.monotonic() < deadline, "chromium wrote no DevToolsActivePort within 30 s"
        time.sleep(0.1)
    port = int(port_file.read_text().split()[0])
    while True:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as resp:
            pages = [t for t in json.load(resp) if t.get("type") == "page"]
        if pages:
            return str(pages[0]["webSocketDebuggerUrl"])
        assert time.monotonic() < deadline, "chromium opened no page"
        time.sleep(0.1)


_PAGE_CHECK = """({
    n: document.images.length,
    ok: [...document.images].every(i => i.complete && i.naturalWidth > 0 && i.naturalHeight > 0),
    bad: [...document.images].filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt),
    sections: [...document.querySelectorAll('section[id]')].map(s => s.id),
    scripts: document.scripts.length,
    summaryTop: document.getElementById('summary').getBoundingClientRect().top + window.scrollY,
    innerWidth: window.innerWidth,
    innerHeight: window.innerHeight,
    scrollWidth: document.documentElement.scrollWidth,
    clientWidth: document.documentElement.clientWidth,
    height: document.documentElement.scrollHeight,
    wide: [...document.querySelectorAll('table')].filter(t => {
        const box = t.closest('.scroll') || t;
        return box.getBoundingClientRect().right > document.documentElement.clientWidth + 1;
    }).length,
})"""


def _open_at_widths(
    exe: str, page: Path, profile: Path, widths: tuple[int, ...], height: int
) -> tuple[list[tuple[int, dict[str, Any], bytes]], list[dict[str, Any]]]:
    """Per width: (width, the page check above, a screenshot as PNG bytes); and every DevTools event seen."""
    profile.mkdir()
    cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0", "about:blank"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out: list[tuple[int, dict[str, Any], bytes]] = []
    try:
        dt = _DevTools(_page_websocket(profile, proc))
        for domain in ("Page", "Runtime", "Log", "Network"):
            dt.call(f"{domain}.enable")
        for width in widths:
            dt.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
            dt.events = [e for e in dt.events if e.get("method") != "Page.loadEventFired"]
            dt.call("Page.navigate", url=page.resolve().as_uri())
            dt.wait_for("Page.loadEventFired")
            dt.drain(0.5)
            check = dt.call("Runtime.evaluate", expression=_PAGE_CHECK, returnByValue=True)["result"]["value"]
            shot = base64.b64decode(dt.call("Page.captureScreenshot", format="png")["data"])
            out.append((width, check, shot))
        dt.ws.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return out, dt.events


@pytest.mark.e2e
def test_report_in_headless_chromium(report, tmp_path):
    """At 1400 and 900 px: the summary on the first screen, no table wider than the page, every image drawn."""
    exe = _chromium()
    if exe is None:
        pytest.skip("chromium not found (Debian: apt-get install chromium; .ci/run installs it)")
    from PIL import Image

    height = 900
    pages, events = _open_at_widths(exe, report, tmp_path / "profile", (1400, 900), height)
    errors = [
        e
        for e in events
        if e.get("method") == "Runtime.exceptionThrown"
        or (e.get("method") == "Runtime.consoleAPICalled" and e["params"].get("type") in ("error", "assert"))
        or (e.get("method") == "Log.entryAdded" and e["params"]["entry"].get("level") == "error")
    ]
    assert not errors, errors
    requests = [e["params"]["request"]["url"] for e in events if e.get("method") == "Network.requestWillBeSent"]
    assert all(u.startswith(("file:", "data:")) for u in requests), requests  # nothing from the network
    for width, check, shot in pages:
        assert check["n"] >= 6 and check["ok"], check["bad"]
        assert check["sections"] == ORDER and check["scripts"] == 0
        assert check["innerWidth"] == width
        assert check["summaryTop"] < height / 4, check  # the summary opens the first screen
        assert check["scrollWidth"] <= check["clientWidth"] <= width, check  # nothing widens the page...
        assert check["wide"] == 0, check  # ...and every table fits or scrolls inside its own box
        path = tmp_path / f"report_{width}.png"
        path.write_bytes(shot)
        with Image.open(io.BytesIO(shot)) as img:
            assert img.size == (width, height)
            lo, hi = img.convert("L").getextrema()
            assert hi - lo > 100  # not a blank page
        print(f"screenshot at {width} px: {path} (page {check['height']} px tall)")
