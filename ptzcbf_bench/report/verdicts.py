"""The report's verdicts: per property what was checked, on how many simulations, against which bound.

Every verdict gets a row ``v-N`` in its property's table; a failure also gets a collapsible
counterexample ``cex-N`` (its point, the statistics and a plot). :func:`one_line` is the short
reason the summary matrix shows in each cell.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

from ptzcbf_bench.report import figures
from ptzcbf_bench.report.certify import certify_section
from ptzcbf_bench.report.results import Results, as_dict, as_list, num
from ptzcbf_bench.report.sections import fmt, kv_rows

__all__ = [
    "MAX_COUNTEREXAMPLE_PLOTS",
    "bound_line",
    "evidence",
    "findings",
    "links",
    "one_line",
    "prop_anchor",
    "verdicts",
]

MAX_COUNTEREXAMPLE_PLOTS = 40
COUNTS = ("proved", "holds", "fails", "not_applicable", "error")
LINE = 62  # characters of a summary cell's reason

# statistics part -> what its examples are (the verifier nests them: points, runs, survey, search)
PARTS = {
    "": "states",
    "points": "states",
    "runs": "runs",
    "survey": "case runs",
    "search": "searched runs",
}
_SEPARATORS = re.compile(r"(?:; |: | — |, )")


def _parts(stats: dict[str, Any], path: str = "") -> Iterator[tuple[str, dict[str, Any]]]:
    """(part name, its statistics) for every nested dict of ``stats`` that counts examples.

    A top level beside ``points``, ``survey`` or ``search`` parts only sums them (the verifier's
    overall count), so it is skipped; beside ``runs`` alone it is the sampled states.
    """
    n = stats.get("examples")
    nested = any(isinstance(stats.get(k), dict) for k in ("points", "survey", "search"))
    if isinstance(n, int | float) and not isinstance(n, bool) and not (nested and path in ("", "runs")):
        yield path, stats
    for key in ("points", "runs", "survey", "search"):
        if isinstance(stats.get(key), dict):
            yield from _parts(stats[key], key)


def evidence(stats: dict[str, Any]) -> dict[str, str]:
    """Per part of a check: failed/tried examples, the bound, the worst value."""
    tried, bounds, worst = [], [], []
    parts = list(_parts(stats))
    for name, part in parts:
        n = int(part["examples"])
        what = PARTS.get(name, name)
        bad = part.get("failures")
        tried.append(f"{int(bad)}/{n} {what}" if isinstance(bad, int | float) else f"{n} {what}")
        w = as_dict(part.get("worst"))
        if w.get("quantity"):
            bound = f"{w['quantity']} <= {fmt(w.get('threshold'))}" if w.get("threshold") is not None else ""
            if bound and bound not in bounds:
                bounds.append(bound)
            worst.append(fmt(w.get("value")) + (f" ({what})" if len(parts) > 1 else ""))
    return {"tried": "; ".join(tried) or "—", "bound": "; ".join(bounds) or "—", "worst": "; ".join(worst) or "—"}


def _clause(text: str, limit: int = LINE) -> str | None:
    """``text`` if short; else up to its last clause separator (past 30 characters, outside brackets); else None."""
    if len(text) <= limit:
        return text
    cuts = [
        m.start()
        for m in _SEPARATORS.finditer(text[: limit + 1])
        if m.start() >= 30 and text[: m.start()].count("(") == text[: m.start()].count(")")
    ]
    return text[: cuts[-1]] if cuts else None


def _clip(text: str, limit: int = LINE) -> str:
    return text if len(text) <= limit else text[: limit - 1].rstrip() + "…"


def bound_line(stats: dict[str, Any]) -> str:
    """``statistics.bound`` (Clopper-Pearson) in words (``no counterexample in 300 runs; P(violation) <= 0.00994
    (95%)``); "" without a bound."""
    b = as_dict(stats.get("bound"))
    n, upper = num(b.get("n")), num(b.get("upper"))
    if n is None or upper is None:
        return ""
    bad = num(b.get("violations")) or 0.0
    conf = num(b.get("confidence"))
    level = "" if conf is None else f" ({100 * conf:.4g}%)"
    head = f"no counterexample in {n:.0f} runs" if bad == 0 else f"{bad:.0f} violations in {n:.0f} runs"
    return f"{head}; P(violation) <= {upper:.3g}{level}"


def findings(v: dict[str, Any]) -> list[dict[str, str]]:
    """The verdict's distinct ``findings`` (signature, count, cause, counterexample, reproduce) as text."""
    out = []
    for f in as_list(v.get("findings")):
        f = as_dict(f)
        if not f:
            continue
        cex = as_dict(f.get("counterexample"))
        state = as_list(cex.get("state"))
        where = _state(state, [str(n) for n in as_list(cex.get("state_names"))]) if state else ""
        if where and num(cex.get("time")) is not None:
            where += f", t = {fmt(cex['time'])}"
        out.append(
            {
                "signature": str(f.get("signature") or "(no signature)"),
                "count": fmt(f.get("count")) if f.get("count") is not None else "",
                "cause": str(f.get("cause") or ""),
                "where": where,
                "reproduce": str(f.get("reproduce") or ""),
            }
        )
    return out


def _state(state: Any, names: list[str]) -> str:
    """``x = 1, v = 2`` when every coordinate has a name, else the values."""
    if isinstance(state, list) and len(names) == len(state):
        return ", ".join(f"{n} = {fmt(x)}" for n, x in zip(names, state, strict=True))
    return fmt(state)


def one_line(v: dict[str, Any]) -> str:
    """The verdict's reason in one short line: a whole clause of the cause, else of the note, else the cause cut."""
    cause = " ".join(str(v.get("cause") or v.get("message") or "").split())
    note = " ".join(str(v.get("note") or "").split()).split(" at {")[0]
    note = note.replace(" of the scenario's own cases", " cases")
    if v["verdict"] in ("holds", "proved"):
        if bound := bound_line(v.get("stats") or {}):
            return _clause(bound) or _clip(bound)
        if note:
            return _clause(note) or _clip(note)
        parts = list(_parts(v.get("stats") or {}))
        n = sum(int(p["examples"]) for _, p in parts)
        return f"no counterexample in {n} examples" if parts else "no counterexample found"
    for text in (cause, note):
        if text and (line := _clause(text)):
            return line
    return _clip(cause or note) or v["verdict"].replace("_", " ")


def prop_anchor(name: str) -> str:
    """The in-page anchor of a property's section."""
    return "prop-" + (re.sub(r"[^A-Za-z0-9_-]+", "-", name) or "unnamed")


def links(vs: list[dict[str, Any]]) -> list[str]:
    """Each verdict's in-page link: a failure's counterexample ``#cex-N``, else its row ``#v-N``."""
    out, n = [], 0
    for i, v in enumerate(vs):
        if v["verdict"] == "fails":
            n += 1
            out.append(f"#cex-{n}")
        else:
            out.append(f"#v-{i + 1}")
    return out


def verdicts(res: Results) -> dict[str, Any] | None:
    """Per property: its claim and a row per (method, scenario); the counterexamples; the counts; certify's regions."""
    regions = certify_section(res)
    if res.verdicts is None and regions is None:
        return None
    vs = res.verdicts or []
    hrefs = links(vs)
    order = {m: i for i, m in enumerate(res.methods)}
    props: dict[str, dict[str, Any]] = {}
    n_plots = 0
    for i, v in enumerate(vs):
        p = props.setdefault(v["property"], _property(v["property"]))
        for key in ("claim", "reference"):
            p[key] = p[key] or str(v.get(key) or "")
        row = _row(v, i, hrefs[i])
        if v["verdict"] == "fails":
            plot = n_plots < MAX_COUNTEREXAMPLE_PLOTS
            n_plots += plot
            row["failure"] = _failure(res, v, hrefs[i][1:], plot=plot)
        p["rows"].append(row)
        p["counts"][v["verdict"]] += 1
    for p in props.values():
        p["rows"].sort(key=lambda r: (order.get(r["method"], len(order)), r["scenario"]))
        bounds = sorted({r["bound"] for r in p["rows"]} - {"—"})
        p["bound"] = bounds[0] if len(bounds) == 1 else ""  # one bound for every row: said once, above
        p["bound_column"] = len(bounds) > 1
    counts = {k: sum(v["verdict"] == k for v in vs) for k in COUNTS}
    n_fail = counts["fails"]
    return {
        "properties": list(props.values()),
        "counts": counts,
        "meta": kv_rows({k: v for k, v in res.verdicts_meta.items() if not isinstance(v, dict)}),
        "settings": kv_rows(as_dict(res.verdicts_meta.get("settings"))),
        "plots_capped": max(0, n_fail - MAX_COUNTEREXAMPLE_PLOTS),
        "certify": regions,
    }


def _property(name: str) -> dict[str, Any]:
    anchor = prop_anchor(name)
    counts = dict.fromkeys(COUNTS, 0)
    return {"name": name, "anchor": anchor, "claim": "", "reference": "", "rows": [], "counts": counts}


def _row(v: dict[str, Any], i: int, href: str) -> dict[str, Any]:
    ev = evidence(v.get("stats") or {})
    reason = str(v.get("cause") or "") if v["verdict"] not in ("holds", "proved") else ""
    note = str(v.get("note") or "")
    bound = bound_line(v.get("stats") or {})
    return {
        "id": f"v-{i + 1}",
        "method": v["method"],
        "scenario": v["scenario"] or "—",
        "verdict": v["verdict"],
        "label": v["verdict"].replace("_", " "),
        **ev,
        "reason": reason,
        "note": note if note != reason else "",
        "href": href if v["verdict"] == "fails" else "",
        "failure": None,
        "bound_text": bound,
        "findings": findings(v),
    }


def _plain(v: dict[str, Any]) -> dict[str, Any]:
    stats = v.get("stats") or {}
    about = [(k, str(v[k])) for k in ("claim", "reference", "note", "reproduce") if v.get(k)]
    parts = list(_parts(stats))
    return {
        "method": v["method"],
        "scenario": v["scenario"] or "—",
        "property": v["property"],
        "cause": str(v.get("cause") or "—"),
        "about": about,
        "stats": [
            ("seed", fmt(v.get("seed"))),
            *[(f"examples ({PARTS.get(k, k)})", fmt(p.get("examples"))) for k, p in parts],
            *[(f"worst margin ({PARTS.get(k, k)})", fmt(p.get("worst_margin"))) for k, p in parts],
            *[(str(k), fmt(stats[k])) for k in ("failures", "fraction_failed") if k in stats],
            ("elapsed [s]", fmt(v.get("elapsed_s"))),
        ],
    }


def _failure(res: Results, v: dict[str, Any], anchor: str, *, plot: bool) -> dict[str, Any]:
    cex = v.get("counterexample")
    info = res.scenarios.get(v["scenario"])
    rows: list[tuple[str, str]] = []
    if cex:
        names = [str(n) for n in cex.get("state_names") or []] or (info.state_names if info else [])
        if cex.get("state") is not None:
            rows.append(("state", _state(cex["state"], names)))
        first = ("time", "quantity", "value", "threshold", "excess", "margin", "kind", "parameters")
        rows += [(key, fmt(cex[key])) for key in first if key in cex]
        rows += [(str(k), fmt(val)) for k, val in cex.items() if k not in (*first, "state", "state_names")]
    figure = None
    if plot and cex:
        df = res.trajectories(v["scenario"], v["method"]) if v["scenario"] and v["method"] else None
        figure = figures.counterexample_figure(v, df, info)
    return {"anchor": anchor, "v": _plain(v), "rows": rows, "figure": figure}
