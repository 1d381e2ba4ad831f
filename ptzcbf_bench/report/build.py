"""Build one self-contained HTML report from a results folder (reproduce, bench or sweep).

No scripts, nothing referenced outside the page (figures are ``data:`` URIs, styles inline); the
templates are rendered with autoescaping on, so every name from a config or a plugin shows as text.
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path
from typing import Any

import jinja2
import pandas as pd

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.io import atomic_write
from ptzcbf_bench.model.paths import usable_cpus
from ptzcbf_bench.report.benchmark import bench
from ptzcbf_bench.report.load import check_folder, load_results
from ptzcbf_bench.report.results import Results
from ptzcbf_bench.report.sections import DELTA1_PREMISE, closed_loop, plural, scenario_section, setup, skipped
from ptzcbf_bench.report.summary import summary
from ptzcbf_bench.report.verdicts import MAX_COUNTEREXAMPLE_PLOTS, verdicts
from ptzcbf_bench.report.viability import viability_section

__all__ = ["MAX_COUNTEREXAMPLE_PLOTS", "build_report", "render_report"]

STATIC_LIMITATIONS = (
    "The paper gives neither the step dt, the horizon nor the leader's acceleration profile; the "
    "scenarios use dt = 0.01 s, a 20 s horizon and a_L = 0 unless the parameters above say otherwise.",
    "Runs are sampled-data (zero-order hold, fixed-step RK4): the paper's continuous-time guarantees "
    "(Theorems 1 and 3) are checked at the samples t_k = k dt only; violations between samples are not seen.",
    "The prescribed-time gain T/(T - t) is unbounded as t -> T; pt_zcbf caps it (gain_cap, recorded in "
    "the method parameters). On the grid t_k = k dt the cap engages only when dt < T / gain_cap.",
    "The safety-priority switch (s_bar) drops the stability rows while h_s > s_bar, so convergence by T "
    "is not claimed for runs that come near the safe-set boundary.",
    "A property that 'holds' means that no counterexample was found in the examples tried (see each "
    "verdict's statistics), not a proof.",
    "Solve times are wall-clock times on the machine recorded in the setup; compare them within one report only.",
)


def _limitations(res: Results) -> list[str]:
    """What the reader must know about these results: skipped methods, failed claims, failed steps, benchmark."""
    out: list[str] = [f"Method {m} was not run on {sc}: {reason}" for sc, m, reason in skipped(res)]
    out += _verdict_limitations(res)
    for (sc, mth), g in res.summary.groupby(["scenario", "method"], sort=False):
        out += _run_limitations(res, sc, mth, g)
    out += _bench_limitations(res)
    out += [f"Not read (the report leaves it out): {d}" for d in res.damaged]
    return out + res.notes


def _verdict_limitations(res: Results) -> list[str]:
    if res.verdicts is None:
        if res.kind == "bench":
            return []
        return ["No verdicts.json in the results folder: no property was checked for this report."]
    out = []
    for v in res.verdicts:
        where = f" on {v['scenario']}" if v["scenario"] else ""
        where += f": {v['cause']}" if v.get("cause") else ""
        if v["verdict"] == "fails":
            out.append(f"Claim {v['property']} fails for method {v['method']}{where}")
        elif v["verdict"] == "error":
            out.append(f"Check {v['property']} could not run for method {v['method']}{where}")
    return out


def _run_limitations(res: Results, sc: Any, mth: Any, g: pd.DataFrame) -> list[str]:
    """Limitations of one method's closed-loop runs on one scenario (``g``: their summary rows)."""
    out = []
    if "n_failures" in g.columns and (bad := int(pd.to_numeric(g["n_failures"], errors="coerce").fillna(0).sum())):
        out.append(f"{mth} on {sc}: {bad} controller steps did not get an optimal QP solution.")
    if "terminated" in g.columns:
        term = g["terminated"].dropna().astype(str)
        term = term[term.str.strip() != ""]
        if len(term):
            out.append(f"{mth} on {sc}: {len(term)} run(s) stopped early ({term.iloc[0]}).")
    if "max_h_s" in g.columns:
        hs = pd.to_numeric(g["max_h_s"], errors="coerce")
        if (hs > 0).any():
            out.append(
                f"{mth} on {sc}: h_s > 0 (outside the safe set) in {int((hs > 0).sum())} of {len(g)} cases "
                f"(max {hs.max():.4g} m)."
            )
    d1 = pd.to_numeric(g.get("max_delta1", pd.Series([], dtype=float)), errors="coerce")
    if mth in DELTA1_PREMISE and d1.gt(0).any():
        out.append(
            f"{mth} on {sc}: delta1 > 0 at some step in {int(d1.gt(0).sum())} of {len(g)} cases "
            f"(max {d1.max():.4g}), so Theorem 3's premise delta1 <= 0 does not hold along these runs."
        )
    info = res.scenarios.get(str(sc))
    if "goal_entry_time_s" in g.columns and info is not None and info.T is not None:
        te = pd.to_numeric(g["goal_entry_time_s"], errors="coerce")
        late = int((~(te <= info.T)).sum())
        if late:
            out.append(f"{mth} on {sc}: the goal band is not reached by T = {info.T:g} s in {late} of {len(g)} cases.")
    return out


def _bench_limitations(res: Results) -> list[str]:
    if res.bench is None:
        if res.kind != "reproduce":
            return []
        return ["No bench/summary.csv in the results folder: no solver benchmark in this report."]
    out = []
    df = res.bench.summary
    if "solver" in df.columns:
        for solver, g in df.groupby("solver", sort=False):
            msgs = []
            for col in ("failures", "n_fail"):
                if col in g.columns and (f := pd.to_numeric(g[col], errors="coerce").fillna(0).sum()):
                    msgs.append(f"{int(f)} failures")
            for col in ("success_rate", "correct_status_rate"):
                if col in g.columns and (low := pd.to_numeric(g[col], errors="coerce").min()) < 1:
                    msgs.append(f"{col} down to {low:.4g}")
            if msgs:
                out.append(f"Solver {solver}: {', '.join(msgs)} in the benchmark.")
    return out


def _environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.PackageLoader("ptzcbf_bench.report", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )


_FORK_RESULTS: Results | None = None


def _section_in_child(arg: tuple[int, str]) -> dict[str, Any]:
    assert _FORK_RESULTS is not None
    return scenario_section(_FORK_RESULTS, *arg)


def _scenario_sections(res: Results) -> list[dict[str, Any]]:
    """Every scenario's section; with two or more scenarios and cores, drawn in forked processes (which
    inherit ``res`` and return only strings: the figures are most of a report's time)."""
    import multiprocessing

    names = list(res.scenarios)
    jobs = min(len(names), usable_cpus(), 2)
    if jobs < 2 or "fork" not in multiprocessing.get_all_start_methods():
        return [scenario_section(res, i, name) for i, name in enumerate(names)]
    import concurrent.futures

    global _FORK_RESULTS
    _FORK_RESULTS = res
    try:
        ctx = multiprocessing.get_context("fork")
        with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            return list(pool.map(_section_in_child, list(enumerate(names))))
    finally:
        _FORK_RESULTS = None


MAX_NAMED = 5
"""How many damaged parts the error message names (the rest are counted)."""


def damaged_message(damaged: list[str]) -> str:
    """One line naming the parts that could not be read (the first :data:`MAX_NAMED`, then a count)."""
    shown = "; ".join(damaged[:MAX_NAMED])
    more = f"; and {len(damaged) - MAX_NAMED} more" if len(damaged) > MAX_NAMED else ""
    return (
        f"{plural(len(damaged), 'part')} cannot be read: {shown}{more} (rerun the command that "
        "wrote them, or pass --allow-partial for a report of the rest that names them)"
    )


def render_report(
    results_dir: str | Path, *, title: str | None = None, allow_partial: bool = False, damaged: list[str] | None = None
) -> str:
    """The report's HTML for ``results_dir`` (see :func:`build_report`)."""
    res = load_results(results_dir)
    if damaged is not None:
        damaged.extend(res.damaged)
    if res.damaged and not allow_partial:
        raise InvalidArgument("results_dir", str(results_dir), damaged_message(res.damaged))
    verdict_section = verdicts(res)  # first, as before the split (it draws the counterexample figures)
    ctx = {
        "title": title or f"ptzcbf_bench results: {Path(results_dir).resolve().name}",
        "generated": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "kind": res.kind,
        "summary": summary(res),
        "setup": setup(res),
        "scenarios": _scenario_sections(res),
        "closed_loop": closed_loop(res),
        "viability": viability_section(res),
        "verdicts": verdict_section,
        "bench": bench(res),
        "static_limitations": STATIC_LIMITATIONS,
        "limitations": _limitations(res),
        "damaged": list(res.damaged),
    }
    return _environment().get_template("report.html.j2").render(**ctx)


def build_report(
    results_dir: str | Path,
    out_html: str | Path,
    *,
    title: str | None = None,
    allow_partial: bool = False,
    damaged: list[str] | None = None,
) -> Path:
    """Write one self-contained HTML report of ``results_dir`` to ``out_html`` (atomically).

    Parameters
    ----------
    results_dir : path
        A folder written by ``reproduce`` (``summary.csv``, ``manifest.json``,
        ``<scenario>/<method>/trajectories.parquet``; optionally ``verdicts.json`` and
        ``bench/summary.csv`` + ``bench/meta.json``, ``bench/perf_profile.png``), by ``bench``
        (``summary.csv`` per solver configuration, ``meta.json``, ``perf_profile.png``) or by
        ``sweep`` (``sweep.csv``, ``cases/<key>.json`` and ``.parquet``).
    out_html : path
        The ``.html`` file to write; its folder must exist.
    title : str, optional
        Page title (default: the results folder's name).
    allow_partial : bool, default False
        Write a report although some parts cannot be read (a summary that is not one, a broken manifest,
        case or Parquet file); its first screen names them and no finding counts them. Without it
        those parts are an :class:`InvalidArgument` naming them, and nothing is written.
    damaged : list, optional
        Filled with those parts (``"FILE: why"``).

    Returns
    -------
    Path
        ``out_html``.

    Raises
    ------
    InvalidArgument
        Naming ``results_dir`` (missing, none of those folders, or parts of it unreadable) or ``out_html``
        (wrong suffix, folder missing or not writable).
    """
    check_folder(results_dir)  # the input first: a missing RESULTS_DIR is not the output's fault
    out = Path(out_html)
    if out.suffix.lower() not in (".html", ".htm"):
        raise InvalidArgument("out_html", str(out_html), "expected a file name ending in .html")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InvalidArgument("out_html", str(out_html), f"folder {str(parent)!r} does not exist")
    if out.is_dir():
        raise InvalidArgument("out_html", str(out_html), "is a folder; give a file name ending in .html")
    if not os.access(parent, os.W_OK):
        raise InvalidArgument("out_html", str(out_html), f"folder {str(parent)!r} is not writable")
    html = render_report(results_dir, title=title, allow_partial=allow_partial, damaged=damaged)

    def write(path: Path) -> None:
        path.write_text(html, encoding="utf-8")
        path.chmod(0o644)  # a report is for reading; mkstemp's 0600 would hide it from a web server

    try:
        return atomic_write(out, write)
    except OSError as exc:
        raise InvalidArgument("out_html", str(out_html), f"cannot write the file ({exc.strerror or exc})") from None
